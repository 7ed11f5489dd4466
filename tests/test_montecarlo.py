"""Monte Carlo studies: sampling, determinism across engines, faults, resume, bad input."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from ssmr_codegen import layout
from ssmr_codegen.montecarlo import main
from ssmr_codegen.runtime import analysis, batch, config, engine, sampling

FAST = ["--set", "simulation.T=3"]  # the disturbance window (30-50 s) lies past the end


def rows(folder: Path) -> list[dict[str, str]]:
    with (folder / "runs.csv").open() as fh:
        return list(csv.DictReader(fh))


def cli(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    code = main(args)
    return code, capsys.readouterr().err


def spec_of(text: str) -> sampling.StudySpec:
    import tomllib

    return sampling.parse_spec("t.toml", tomllib.loads(text)["montecarlo"])


def test_distributions_stay_in_their_support() -> None:
    spec = spec_of("""
[montecarlo.parameters]
"plant.mu_x" = { dist = "uniform", low = 0.1, high = 0.2 }
"plant.mu_y" = { dist = "normal", mean = 0.35, std = 0.5, low = 0.3, high = 0.32 }
"plant.x_icr" = { dist = "lognormal", median = 0.1, sigma = 0.5, high = 0.3 }
"initial.theta" = { dist = "choice", values = [0.0, 1.0, 2.0] }
"initial.X" = 2.5
""")
    draws = [sampling.draw(spec, 7, i) for i in range(2000)]
    mu_x = np.array([d["plant.mu_x"] for d in draws])
    mu_y = np.array([d["plant.mu_y"] for d in draws])
    icr = np.array([d["plant.x_icr"] for d in draws])
    assert mu_x.min() >= 0.1 and mu_x.max() <= 0.2 and abs(mu_x.mean() - 0.15) < 0.005
    assert mu_y.min() >= 0.3 and mu_y.max() <= 0.32  # a narrow truncation far off-centre
    assert icr.min() > 0 and icr.max() <= 0.3
    assert {d["initial.theta"] for d in draws} == {0.0, 1.0, 2.0}
    assert {d["initial.X"] for d in draws} == {2.5}
    # sample i depends on (seed, i) only
    assert sampling.draw(spec, 7, 123) == draws[123]
    assert sampling.draw(spec, 8, 123) != draws[123]


BAD_SPECS = [
    ('"plant.foo" = 1.0', "montecarlo.parameters.plant.foo", "unknown parameter"),
    (
        '"plant.mu_x" = { dist = "normal", mean = 0.2, std = -0.1, low = 0.0, high = 1.0 }',
        "montecarlo.parameters.plant.mu_x.std",
        "must be > 0",
    ),
    (
        '"plant.mu_x" = { dist = "uniform", low = 0.3, high = 0.1 }',
        "montecarlo.parameters.plant.mu_x.high",
        "inverted",
    ),
    (
        '"plant.mu_x" = { dist = "uniform", low = 0.3, high = 0.3 }',
        "montecarlo.parameters.plant.mu_x.high",
        "empty",
    ),
    (
        '"plant.mu_x" = { dist = "normal", mean = 0.2, std = 0.01, low = 0.9, high = 1.0 }',
        "montecarlo.parameters.plant.mu_x",
        "no probability mass",
    ),
    (
        '"plant.mu_x" = { dist = "normal", mean = 0.2, std = 0.1 }',
        "montecarlo.parameters.plant.mu_x",
        "can give -inf",
    ),
    (
        '"plant.x_icr" = { dist = "uniform", low = -0.6, high = 0.0 }',
        "montecarlo.parameters.plant.x_icr",
        "(-a, b)",
    ),
    (
        '"plant.x_icr" = { dist = "uniform", low = -0.5, high = 0.0 }',
        "montecarlo.parameters.plant.x_icr",
        "schedule on top",
    ),
    (
        '"plant.mass" = { dist = "normal", mean = 116.0, std = 20.0, high = 150.0 }',
        "montecarlo.parameters.plant.mass",
        "can give -inf; plant.mass must lie in [0.01, 100000] kg",
    ),
    (
        '"plant.inertia" = { dist = "uniform", low = 0.0, high = 25.0 }',
        "montecarlo.parameters.plant.inertia",
        "can give 0; plant.inertia must lie in [0.0001, 1e+06] kg m^2",
    ),
    (
        '"plant.mu_x" = { dist = "beta", a = 1 }',
        "montecarlo.parameters.plant.mu_x.dist",
        "one of uniform",
    ),
    (
        '"disturbance.amplitude" = 10.0',
        "montecarlo.parameters.disturbance.amplitude",
        "go together",
    ),
    (
        '"initial.theta" = { dist = "choice", values = [] }',
        "montecarlo.parameters.initial.theta.values",
        "non-empty",
    ),
]


@pytest.mark.parametrize("line,key,allowed", BAD_SPECS)
def test_bad_study_specs_are_one_line(
    line: str, key: str, allowed: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "mc.toml"
    cfg.write_text(f'base = "paper"\nname = "mc"\n[montecarlo.parameters]\n{line}\n')
    out = tmp_path / "out"
    code, err = cli(["--config", str(cfg), "--n", "3", "--workers", "0", "--out", str(out)], capsys)
    assert code == 2 and err.count("\n") == 1 and key in err and allowed in err, err
    assert not out.exists()


@pytest.mark.parametrize(
    "args,message",
    [
        (["--n", "0"], "--n 0: must be at least 1"),
        (["--controllers", "pid"], "available: ntsmc"),
        (["--keep-by", "nonsense"], "--keep-by nonsense"),
        (["--config", "paper"], "needs a [montecarlo] section"),
        (["--scheduler", "tcp://127.0.0.1:9"], "cannot reach it within 5 s"),
    ],
)
def test_bad_command_lines_are_one_line(
    args: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    t0 = time.monotonic()
    code, err = cli(
        [*args, *FAST, "--n" if "--n" not in args else "--seed", "2", "--out", str(tmp_path / "o")],
        capsys,
    )
    assert code == 2 and message in err and err.count("\n") == 1, err
    assert time.monotonic() - t0 < 30


def test_foreign_study_folder_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("keep")
    code, err = cli(["--n", "2", "--workers", "0", *FAST, "--out", str(out)], capsys)
    assert code == 2 and "not replaced" in err
    assert sorted(p.name for p in out.iterdir()) == ["thesis.tex"]


def test_in_process_and_dask_give_identical_rows(tmp_path: Path) -> None:
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    assert main(["--n", "24", "--seed", "3", "--workers", "0", *FAST, "--out", str(a)]) == 0
    assert main(["--n", "24", "--seed", "3", "--workers", "1", *FAST, "--out", str(b)]) == 0
    assert (
        main(
            [
                "--n",
                "24",
                "--seed",
                "3",
                "--workers",
                "2",
                "--batch-size",
                "5",
                *FAST,
                "--out",
                str(c),
            ]
        )
        == 0
    )
    assert rows(a) == rows(b) == rows(c)
    summary = json.loads((c / "summary.json").read_text())
    assert summary["runs"] == 24 and summary["engine"]["workers"] == 2
    assert summary["metrics"]["final_position_error_m"]["p50"] > 0
    for f in ("ecdf.png", "histogram.png", "worst_run.toml", "study.json"):
        assert (c / f).exists(), f


def test_worst_run_toml_reruns_exactly(tmp_path: Path) -> None:
    out = tmp_path / "s"
    assert main(["--n", "6", "--workers", "0", "--set", "simulation.T=8", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    s = config.load(str(out / "worst_run.toml"))
    m = batch._flatten(analysis.metrics(s, engine.simulate(s)))
    row = next(r for r in rows(out) if int(r["index"]) == summary["worst_run"]["index"])
    for k, v in m.items():
        assert (np.isnan(v) and row[k] == "") or v == float(row[k]), k
    # paper_mc samples the true mass and inertia: the file holds the drawn ones, the
    # controller keeps the robot's (so the exact re-run above covers the plant's m, I)
    drawn = float(row["plant.mass"]), float(row["plant.inertia"])
    assert (s.plant.mass, s.plant.inertia) == drawn
    assert (s.robot.m, s.robot.I) == (116.0, 20.0)
    assert s.plant.mass != s.robot.m and s.plant.inertia != s.robot.I


def test_sampled_plant_mass_and_inertia_reach_the_plant_only() -> None:
    """sampling.apply sets plant.mass, plant.inertia (packed as plant_m, plant_I); robot.m,
    robot.I, which the controller uses, stay."""
    base = config.load("paper")
    applied = sampling.apply(base, {"plant.mass": 131.5, "plant.inertia": 22.75})
    p = dict(zip(layout.PARAMS, applied.scenario.params(), strict=True))
    assert (p["plant_m"], p["plant_I"], p["m"], p["I"]) == (131.5, 22.75, 116.0, 20.0)
    assert applied.offsets == {} and applied.scenario.uncertainty == base.uncertainty
    shipped = resources.files("ssmr_codegen") / "scenarios" / "paper_mc.toml"
    spec = spec_of(shipped.read_text(encoding="utf-8"))
    sampling.check_support("paper_mc.toml", spec, base)
    draws = [sampling.draw(spec, 1, i) for i in range(500)]
    mass = np.array([d["plant.mass"] for d in draws])
    inertia = np.array([d["plant.inertia"] for d in draws])
    assert mass.min() >= 92.8 and mass.max() <= 139.2 and abs(np.median(mass) - 116.0) < 3.0
    assert inertia.min() >= 16.0 and inertia.max() <= 24.0


def test_keep_writes_the_worst_runs_in_full(tmp_path: Path) -> None:
    out = tmp_path / "s"
    assert main(["--n", "5", "--workers", "0", *FAST, "--keep", "2", "--out", str(out)]) == 0
    kept = sorted(p.name for p in (out / "kept").iterdir() if p.is_dir())
    assert len(kept) == 2
    assert (out / "kept" / kept[0] / "timeseries.csv").exists()


def test_divergence_is_a_result(tmp_path: Path) -> None:
    out = tmp_path / "s"
    cfg = tmp_path / "mc.toml"
    cfg.write_text(
        'base = "paper_mc"\nname = "mc"\n[montecarlo.parameters]\n'
        # 5 m/s diverges within 2 s from every start pose and plant paper_mc draws (3.5 m/s
        # survives some of them)
        '"reference.v_ref" = { dist = "choice", values = [0.5, 5.0] }\n'
    )
    assert (
        main(
            [
                "--config",
                str(cfg),
                "--n",
                "16",
                "--workers",
                "0",
                "--set",
                "simulation.T=2",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    got = rows(out)
    fast = [r for r in got if float(r["reference.v_ref"]) == 5.0]
    slow = [r for r in got if float(r["reference.v_ref"]) == 0.5]
    assert fast and slow  # both outcomes occur in these draws
    assert all(r["diverged"] == "true" and r["fault_signal"] for r in fast)
    assert all(r["diverged"] == "false" for r in slow)
    assert json.loads((out / "summary.json").read_text())["diverged"] == len(fast)


def _descendants(pid: int) -> list[int]:
    out = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                ppid = int((p / "stat").read_text().split(")")[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            if ppid == pid:
                out += [int(p.name), *_descendants(int(p.name))]
    return out


def _study(out: Path, extra: list[str]) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "ssmr_codegen.montecarlo",
            "--n",
            "120",
            "--seed",
            "5",
            "--set",
            "simulation.T=20",
            "--batch-size",
            "4",
            "--out",
            str(out),
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _lines(path: Path) -> int:
    return len(path.read_text().splitlines()) if path.exists() else 0


def test_killed_worker_loses_nothing_and_interrupt_resumes(tmp_path: Path) -> None:
    reference = tmp_path / "ref"
    assert (
        main(
            [
                "--n",
                "120",
                "--seed",
                "5",
                "--set",
                "simulation.T=20",
                "--workers",
                "0",
                "--out",
                str(reference),
            ]
        )
        == 0
    )
    # a worker process killed mid-study: its tasks are retried elsewhere
    killed = tmp_path / "killed"
    proc = _study(killed, ["--workers", "2"])
    deadline = time.monotonic() + 120
    while _lines(killed / "runs.jsonl") < 8 and time.monotonic() < deadline:
        time.sleep(0.05)
    workers = [
        p
        for p in _descendants(proc.pid)
        if b"distributed" in Path(f"/proc/{p}/cmdline").read_bytes()
        or b"spawn_main" in Path(f"/proc/{p}/cmdline").read_bytes()
    ]
    assert workers, "no worker process found"
    os.kill(workers[-1], signal.SIGKILL)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    assert rows(killed) == rows(reference)
    # Ctrl-C keeps the finished runs; --resume completes the study without redoing them
    stopped = tmp_path / "stopped"
    proc = _study(stopped, ["--workers", "1"])
    while _lines(stopped / "runs.jsonl") < 8 and time.monotonic() < deadline + 120:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "--resume" in err and "Traceback" not in err, err
    marker = json.loads((stopped / "study.json").read_text())
    saved = _lines(stopped / "runs.jsonl")
    assert marker["status"] == "interrupted" and 8 <= saved < 120
    assert main(["--resume", str(stopped), "--workers", "0"]) == 0
    assert rows(stopped) == rows(reference)
    summary = json.loads((stopped / "summary.json").read_text())
    assert summary["engine"]["runs_run"] == 120 - saved
