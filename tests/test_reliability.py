"""Bad input, faults, atomic outputs, library rebuilds, and the C harness under valgrind."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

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
    ("gains.k1=[4.5, -1]", "gains.k1", "each entry must lie in [1e-06, 1e+06]"),
    ("gains.alpha0=0", "gains.alpha0", "must lie in [1e-06, 1e+09]"),
    ("nominal.x_icr0=0.5", "nominal.x_icr0", "(-a, b)"),
    ('uncertainty.delta_x_icr="-0.5 * (t >= 3)"', "uncertainty.delta_x_icr", "X_ICR must stay"),
    ('uncertainty.delta_mu_x="x + 1"', "uncertainty.delta_mu_x", "only t"),
    ('uncertainty.delta_mu_y="sin(t"', "uncertainty.delta_mu_y", "does not parse"),
    ('uncertainty.delta_tau_d="__import__(1)"', "uncertainty.delta_tau_d", "unknown function"),
    ('reference.v_ref="1/(t-1)"', "reference.v_ref", "not finite"),
    ("robot.m=-116", "robot.m", "must lie in [0.01, 100000] (kg)"),
    ("robot.I=0", "robot.I", "must lie in [0.0001, 1e+06] (kg m^2)"),
    ("plant.mass=0", "plant.mass", "must lie in [0.01, 100000] (kg)"),
    ("plant.mass=1e9", "plant.mass", "must lie in [0.01, 100000] (kg)"),
    ("plant.inertia=-20", "plant.inertia", "must lie in [0.0001, 1e+06] (kg m^2)"),
    ('plant.mass="heavy"', "plant.mass", "must be a number"),
    ("plant.inertia=nan", "plant.inertia", "finite"),
    ("plant.payload=3", "plant.payload", "unknown key; [plant] takes friction, epsilon, mass"),
    ("simulation.dt=0", "simulation.dt", "must lie in [1e-06, 1] (s)"),
    ("simulation.dt=100", "simulation.dt", "must lie in [1e-06, 1] (s)"),
    ("simulation.T=inf", "simulation.T", "finite"),
    ("gains.k_y=nan", "gains.k_y", "finite"),
    ('controller.compensation="signum"', "controller.compensation", "one of"),
    ("bogus.key=1", "bogus.key", "section"),
    # numbers that overflow or are physically meaningless
    ('reference.v_ref="1' + "0" * 400 + '"', "reference.v_ref", "too large"),
    ("robot.m=1" + "0" * 400, "robot.m", "finite number"),
    ("plant.epsilon=1e-320", "plant.epsilon", "must lie in [1e-09, 10] (m/s)"),
    ("controller.epsilon=1e-320", "controller.epsilon", "must lie in [1e-09, 10] (m/s)"),
    ("robot.m=1e-320", "robot.m", "must lie in [0.01, 100000] (kg)"),
    ("gains.alpha0=1e-300", "gains.alpha0", "must lie in [1e-06, 1e+09]"),
    ("gains.k_x=1e300", "gains.k_x", "must lie in [1e-06, 1e+06] (1/s)"),
    ("initial.q=[1e300,0,0]", "initial.q", "each entry must lie in [-1000, 1000]"),
    ('reference.v_ref="200"', "reference.v_ref", "v_ref must stay in [-50, 50]"),
    # pathological nesting
    ('uncertainty.delta_mu_x="' + "-" * 600 + 't"', "uncertainty.delta_mu_x", "levels deep"),
    ("gains.beta=" + "[" * 5000 + "]" * 5000, "gains.beta", "nested too deeply"),
    # the step count: the key that was set is the one named
    ("simulation.T=1e6", "simulation.T", "at most 1e+08 steps"),
    ("simulation.dt=0.003", "simulation.dt", "must divide T = 50 s"),
    ("simulation.T=1.0001", "simulation.T", "whole number of steps dt = 0.001 s"),
    ("output.every=0", "output.every", "must lie in [1, 1e+06]"),
    ('output.series="npz"', "output.series", "one of both, csv, hdf5, none"),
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
    # results of an earlier run stay untouched
    (out / "summary.json").write_text('{"tool": "ssmr-codegen", "format_version": 2}')
    code, _, err = run_cli(["--out", str(out), "--set", "simulation.dt=0.2"], capsys)
    assert code == 3
    assert "t = " in err and "X" in err and "no results were written" in err
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_out_of_bounds_torque_is_a_fault() -> None:
    with pytest.raises(engine.SimulationFaultError, match=r"\|tau_(left|right)\| > 1e\+07") as e:
        engine.simulate(config.load("paper", ["gains.k1=[1e6, 1e6]", "simulation.T=0.1"]))
    assert e.value.t == 0.0 and not e.value.at_start  # finite: the dynamics, not the input


def test_interrupted_write_leaves_old_results(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "res"
    assert main(["--out", str(out), "--no-plots", "--set", "simulation.T=0.5"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def interrupted(*args: object, **kwargs: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(outputs.SeriesWriter, "flush", interrupted)
    # Ctrl-C mid-write: one line, exit 130, the old results untouched, nothing left behind
    assert main(["--out", str(out), "--no-plots", "--set", "simulation.T=0.7"]) == 130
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
    # the harness's "run" is the generic variant (test_fast covers the fast one)
    r = engine.simulate(config.load("paper"), variant="generic")
    k = np.rint(rows[:, 0] / 1e-3).astype(int)
    python = np.column_stack([r.t[k], r.x[k][:, [0, 1, 2, 6, 7]], r.y[k][:, 0:2]])
    assert rows.shape == python.shape == (5000, 8)
    np.testing.assert_allclose(rows, python, rtol=0, atol=1e-9)


# --- issue: no traceback for any input, honest outputs ----------------------------------------
def test_deep_toml_nesting_in_a_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "deep.toml"
    cfg.write_text('base = "paper"\n[gains]\nbeta = ' + "[" * 5000 + "]" * 5000 + "\n")
    code, _, err = run_cli(["--config", str(cfg), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "nested too deeply" in err and err.count("\n") == 1


def test_base_cycle_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "a.toml").write_text('base = "b.toml"\n')
    (tmp_path / "b.toml").write_text('base = "a.toml"\n')
    code, _, err = run_cli(["--config", str(tmp_path / "a.toml")], capsys)
    assert code == 2 and "inheritance cycle (a.toml -> b.toml -> a.toml)" in err, err


def test_power_and_sqrt_schedules_are_the_same(tmp_path: Path) -> None:
    a = config.load("paper", ['reference.v_ref="0.5*t**0.5"', "simulation.T=0.1"])
    b = config.load("paper", ['reference.v_ref="0.5*sqrt(t)"', "simulation.T=0.1"])
    # pow and sqrt round differently in the last bit; what matters is t = 0 is accepted
    np.testing.assert_allclose(config.rk4_exogenous(a), config.rk4_exogenous(b), rtol=1e-15)


@pytest.mark.parametrize("cc", ["/nonexistent/cc", "gcc -O0 -bogus-flag-xyz", "'unbalanced"])
def test_bad_compiler_is_a_build_error(
    cc: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    gen = tmp_path / "generated"
    shutil.copytree(ROOT / "generated", gen)
    monkeypatch.setenv("CC", cc)
    with pytest.raises(build.BuildError):
        build.load(gen, tmp_path / "build")


def test_compiler_with_flags_works(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    gen = tmp_path / "generated"
    shutil.copytree(ROOT / "generated", gen)
    monkeypatch.setenv("CC", f"{build.compiler_command()[0]} -O0")
    lib = build.load(gen, tmp_path / "build")
    assert lib.path.exists()


def test_bad_compiler_from_the_cli_is_exit_4(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    # the library's stamp names the compiler, so a different CC means a rebuild that fails
    monkeypatch.setenv("CC", "/nonexistent/cc")
    out = tmp_path / "o"
    code, _, err = run_cli(["--out", str(out), "--no-plots", "--set", "simulation.T=0.05"], capsys)
    assert code == 4 and "no such compiler" in err and err.count("\n") == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_divergence_names_the_first_violation_in_time(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # omega leaves its bound at 0.023 s; the NaN it leads to comes only at 0.065 s
    code, _, err = run_cli(
        ["--no-plots", "--out", str(tmp_path / "o"), "--set", "reference.v_ref=3.16"], capsys
    )
    assert code == 3 and "t = 0.0230 s: omega = " in err and "|omega| > 100" in err
    with pytest.raises(engine.SimulationFaultError) as info:
        engine.simulate(config.load("paper", ["reference.v_ref=3.16", "simulation.T=1"]))
    assert info.value.signal == "omega" and info.value.t == pytest.approx(0.023)
    assert "|omega| > 100" in str(info.value)


def test_non_finite_first_step_is_bad_input(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from dataclasses import replace

    good = config.load("paper", ["simulation.T=0.05"])
    bad = replace(good, plant=replace(good.plant, friction="tanh", epsilon=1e-320))
    with pytest.raises(engine.SimulationFaultError) as info:
        engine.simulate(bad)
    assert info.value.at_start and info.value.t <= 0.001
    monkeypatch.setattr(config, "load", lambda *a, **k: bad)
    code, _, err = run_cli(["--out", str(tmp_path / "o"), "--no-plots"], capsys)
    assert code == 2 and "not finite at the first step" in err and err.count("\n") == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_summary_is_strict_json_with_reasons(tmp_path: Path) -> None:
    out = tmp_path / "res"
    assert main(["--out", str(out), "--no-plots", "--set", "simulation.T=1"]) == 0

    def no_constants(name: str) -> None:
        raise AssertionError(f"{name} in summary.json")

    summ = json.loads((out / "summary.json").read_text(), parse_constant=no_constants)
    lyap = summ["lyapunov"]
    # v(0) = 0 makes eta = min Gamma_i = 0: no finite bound (48), and the reason is given
    assert lyap["reaching_time_bound_48_printed_s"] is None
    assert "infinite" in lyap["reaching_time_bound_48_note"]
    assert summ["run"]["horizon_s"] == 1.0 and summ["run"]["n_steps"] == 1000


def test_series_wraps_every_heading(tmp_path: Path) -> None:
    out = tmp_path / "res"
    assert main(["--out", str(out), "--no-plots", "--set", "simulation.T=20"]) == 0
    series = outputs.load_timeseries(out)
    for name in ("theta", "theta_ref", "e_theta"):
        assert np.all(np.abs(series[name]) <= np.pi), name
    # the reference heading passes pi at t = pi/0.2 = 15.7 s, so wrapping did something
    assert series["theta_ref"].min() < -3


def test_every_k_records_every_kth_step_and_the_last(tmp_path: Path) -> None:
    full, thin = tmp_path / "full", tmp_path / "thin"
    args = ["--no-plots", "--set", "simulation.T=1.0"]
    assert main([*args, "--out", str(full)]) == 0
    assert main([*args, "--set", "output.every=3", "--out", str(thin)]) == 0
    a, b = outputs.load_timeseries(full), outputs.load_timeseries(thin)
    rows = [*range(0, 1001, 3), 1000]
    for name in outputs.COLUMNS:
        np.testing.assert_array_equal(b[name], a[name][rows], err_msg=name)
    # the CSV holds the same numbers, to its 10 significant digits
    c = outputs.load_timeseries(thin / "timeseries.csv")
    for name in outputs.COLUMNS:
        np.testing.assert_allclose(c[name], b[name], rtol=1e-9, atol=1e-12, err_msg=name)
    # metrics use every step, whatever is recorded
    sa = json.loads((full / "summary.json").read_text())
    sb = json.loads((thin / "summary.json").read_text())
    assert sa["metrics"] == sb["metrics"] and sa["lyapunov"] == sb["lyapunov"]


@pytest.mark.parametrize(
    "series,files", [("csv", ["timeseries.csv"]), ("hdf5", ["timeseries.h5"]), ("none", [])]
)
def test_output_series_choice(series: str, files: list[str], tmp_path: Path) -> None:
    out = tmp_path / "res"
    assert (
        main(
            [
                "--out",
                str(out),
                "--no-plots",
                "--set",
                "simulation.T=0.2",
                "--set",
                f'output.series="{series}"',
            ]
        )
        == 0
    )
    assert sorted(p.name for p in out.iterdir()) == sorted([*files, "summary.json"])


def test_large_output_says_its_size_first(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from ssmr_codegen import runner

    monkeypatch.setattr(runner, "LARGE_OUTPUT_BYTES", 1000)
    code, _, err = run_cli(
        ["--out", str(tmp_path / "o"), "--no-plots", "--set", "simulation.T=0.1"], capsys
    )
    assert code == 0 and err.startswith("note: this run writes about") and "memory" in err
