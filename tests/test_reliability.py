"""Bad input, faults, atomic outputs, library rebuilds, and the C harness under valgrind."""

from __future__ import annotations

import os
import shutil
import subprocess
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ssmr_codegen import build
from ssmr_codegen.report import outputs
from ssmr_codegen.runtime import config, engine
from ssmr_codegen.simulate import main

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "src" / "ssmr_codegen" / "scenarios" / "paper.toml"


def run_cli(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(args)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


BAD = [
    ("gains.foo=1", "gains.foo", "unknown key"),
    ('gains.k_x="fast"', "gains.k_x", "must be a number"),
    ("gains.beta=[1.0]", "gains.beta", "list of 2 numbers"),
    ("gains.gamma=[2.5, 1.5]", "gains.gamma", "1 < gamma < 2"),
    ("gains.gamma=[1.0, 1.5]", "gains.gamma", "1 < gamma < 2"),
    ("gains.sigma=[0.5, 1.0]", "gains.sigma", "0 < sigma < 1"),
    ("gains.k1=[4.5, -1]", "gains.k1", "> 0"),
    ("gains.alpha0=0", "gains.alpha0", "> 0"),
    ("nominal.x_icr0=0.5", "nominal.x_icr0", "(-a, b)"),
    ('uncertainty.delta_x_icr="-0.5 * (t >= 3)"', "uncertainty.delta_x_icr", "X_ICR must stay"),
    ('uncertainty.delta_mu_x="x + 1"', "uncertainty.delta_mu_x", "only t"),
    ('uncertainty.delta_mu_y="sin(t"', "uncertainty.delta_mu_y", "does not parse"),
    ('uncertainty.delta_tau_d="__import__(1)"', "uncertainty.delta_tau_d", "unknown function"),
    ('reference.v_ref="1/(t-1)"', "reference.v_ref", "not finite"),
    ("robot.m=-116", "robot.m", "> 0"),
    ("robot.I=0", "robot.I", "> 0"),
    ("simulation.dt=0", "simulation.dt", "> 0"),
    ("simulation.dt=100", "simulation.dt", "<= T"),
    ("simulation.T=inf", "simulation.T", "finite"),
    ("gains.k_y=nan", "gains.k_y", "finite"),
    ('controller.compensation="signum"', "controller.compensation", "one of"),
    ("bogus.key=1", "bogus.key", "section"),
]


@pytest.mark.parametrize("override,key,allowed", BAD)
def test_bad_override_is_one_clear_message(
    override: str, key: str, allowed: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    code, _, err = run_cli(["--out", str(out), "--set", override], capsys)
    assert code == 2
    assert err.count("\n") == 1, err
    assert err.startswith("error: --set: "), err
    assert key in err and allowed in err, err
    assert "Traceback" not in err
    assert not out.exists()


def test_bad_file_names_the_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "mine.toml"
    cfg.write_text('base = "paper"\n[gains]\nsigma = [0.5, 1.5]\n')
    code, _, err = run_cli(["--config", str(cfg), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and str(cfg) in err and "gains.sigma = [0.5, 1.5]" in err
    cfg.write_text("[gains\n")
    code, _, err = run_cli(["--config", str(cfg), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "valid TOML" in err
    code, _, err = run_cli(["--config", str(tmp_path / "missing.toml")], capsys)
    assert code == 2 and "no such file" in err
    code, _, err = run_cli(["--config", "nonesuch"], capsys)
    assert code == 2 and "not a shipped scenario" in err
    code, _, err = run_cli(["--bogus-flag"], capsys)
    assert code == 2 and err.startswith("error: ") and err.count("\n") == 1


def test_output_path_that_is_a_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    target = tmp_path / "taken"
    target.write_text("keep me")
    code, _, err = run_cli(["--out", str(target), "--set", "simulation.T=0.1"], capsys)
    assert code == 2 and "not a folder" in err and err.count("\n") == 1
    assert target.read_text() == "keep me"


def test_diverging_run_stops_with_time_and_signal(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.json").write_text("{}")  # results of an earlier run stay untouched
    code, _, err = run_cli(["--out", str(out), "--set", "simulation.dt=0.2"], capsys)
    assert code == 3
    assert "t = " in err and "X" in err and "no results were written" in err
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]


def test_non_finite_state_is_a_fault() -> None:
    with pytest.raises(engine.SimulationFaultError, match="not finite"):
        engine.simulate(config.load("paper", ["gains.k1=[1e9, 1e9]"]))


def test_interrupted_write_leaves_old_results(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "res"
    assert main(["--out", str(out), "--no-plots", "--set", "simulation.T=0.5"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def interrupted(*args: object, **kwargs: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(outputs.np, "savetxt", interrupted)
    with pytest.raises(KeyboardInterrupt):
        main(["--out", str(out), "--no-plots", "--set", "simulation.T=0.7"])
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]


def test_missing_or_stale_library_is_rebuilt(tmp_path: Path) -> None:
    gen, bld = tmp_path / "generated", tmp_path / "build"
    shutil.copytree(ROOT / "generated", gen)
    with pytest.raises(build.BuildError, match="make generate"):
        build.load(gen, bld, rebuild=False)
    lib = build.load(gen, bld)
    assert lib.path.exists() and build.is_current(gen, bld)
    (gen / "ssmr_model.c").write_text((gen / "ssmr_model.c").read_text() + "\n/* edited */\n")
    assert not build.is_current(gen, bld)
    with pytest.raises(build.BuildError, match="stale"):
        build.load(gen, bld, rebuild=False)
    build.load(gen, bld)
    assert build.is_current(gen, bld)
    shutil.rmtree(gen)
    gen.mkdir()
    with pytest.raises(build.BuildError, match="no generated C"):
        build.build_library(gen, bld)


# --- fuzz: no traceback ever reaches the user --------------------------------------------------
PAPER_DATA = tomllib.loads(PAPER.read_text())
LEAVES = [
    (sec, key) for sec, table in PAPER_DATA.items() if isinstance(table, dict) for key in table
]
junk_values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**6), 10**6),
    st.booleans(),
    st.text(max_size=12),
    st.lists(st.floats(-5, 5), max_size=4),
    st.just("t"),
    st.sampled_from(["0.1*sin(t)", "(t > 1)", "1e400", "t**-1", "abs(", "pi", "sign"]),
)


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if v != v:
            return "nan"
        if v in (float("inf"), float("-inf")):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(v)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(st.sampled_from(LEAVES), junk_values), max_size=3),
    st.lists(
        st.tuples(
            st.sampled_from([*PAPER_DATA, "extra"]),
            st.text("abcxyz_", min_size=1, max_size=6),
            junk_values,
        ),
        max_size=1,
    ),
)
def test_fuzzed_configs_never_show_a_traceback(changes, extras) -> None:
    tmp = Path(os.environ.get("TMPDIR", "/tmp")) / f"ssmr-fuzz-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        lines = ['base = "paper"']
        tables: dict[str, list[str]] = {}
        for (sec, key), value in changes:
            tables.setdefault(sec, []).append(f"{key} = {_toml_value(value)}")
        for sec, key, value in extras:
            tables.setdefault(sec, []).append(f"{key} = {_toml_value(value)}")
        for sec, rows in tables.items():
            lines.append(f"[{sec}]")
            # a repeated key is itself invalid TOML: keep the first
            seen, kept = set(), []
            for row in rows:
                k = row.split(" = ")[0]
                if k not in seen:
                    seen.add(k)
                    kept.append(row)
            lines += kept
        cfg = tmp / "fuzz.toml"
        cfg.write_text("\n".join(lines) + "\n")
        out = tmp / "out"
        proc = subprocess.run(
            [
                os.sys.executable,
                "-m",
                "ssmr_codegen.simulate",
                "--config",
                str(cfg),
                "--out",
                str(out),
                "--no-plots",
                "--set",
                "simulation.T=0.05",
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert "Traceback" not in proc.stderr, proc.stderr
        assert proc.returncode in (0, 2, 3), proc.stderr
        if proc.returncode != 0:
            assert proc.stderr.startswith("error: ") and proc.stderr.count("\n") == 1, proc.stderr
            assert not out.exists()
        else:
            assert (out / "summary.json").exists()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


# --- the C harness ------------------------------------------------------------------------------
def test_harness_under_valgrind_matches_python_runtime(tmp_path: Path) -> None:
    exe = build.build_harness()  # -std=c99 -Wall -Wextra -Werror -pedantic
    valgrind = shutil.which("valgrind")
    if valgrind is None:
        if os.environ.get("CI"):
            pytest.fail("valgrind is required in CI (.ci/run installs it)")
        pytest.skip("valgrind not installed")
    proc = subprocess.run(
        [
            valgrind,
            "--tool=memcheck",
            "--error-exitcode=9",
            "--leak-check=full",
            "--errors-for-leak-kinds=all",
            "-q",
            str(exe),
            "run",
            "50",
        ],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.strip() == "", proc.stderr
    rows = np.array([[float(v) for v in line.split(",")] for line in proc.stdout.splitlines()[1:]])
    r = engine.simulate(config.load("paper"))
    k = np.rint(rows[:, 0] / 1e-3).astype(int)
    python = np.column_stack([r.t[k], r.x[k][:, [0, 1, 2, 6, 7]], r.y[k][:, 0:2]])
    assert rows.shape == python.shape == (5000, 8)
    np.testing.assert_allclose(rows, python, rtol=0, atol=1e-9)
