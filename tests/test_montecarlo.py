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

from ssmr_codegen import build, layout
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


def test_signals_of_successive_samples_equal_each_samples_own_schedules() -> None:
    # BaseSignals rewrites only what changes from one sample to the next; every sample must
    # still get, bit for bit, what its own scenario's schedules give (simulate re-runs it)
    s, extras = config.load_with_extras("paper_mc", ["simulation.T=24"])
    spec = sampling.parse_spec(s.source, extras["montecarlo"])
    # windows inside one block, across two, outside the run; a negative amplitude (-0.0)
    windows = [(20.0, 5.0, 2.0), (-3.0, 8.0, 4.0), (7.0, 30.0, 1.0), (0.0, 12.0, 9.0)]
    signals = batch.BaseSignals(s)
    for i, (amplitude, start, duration) in enumerate(windows * 2):
        values = sampling.draw(spec, 4, i) | {
            "disturbance.amplitude": amplitude,
            "disturbance.start": start,
            "disturbance.duration": duration,
            # both signs of the X_ICR offset: its zero rate is signed like its text
            "plant.x_icr": -0.18 + (0.01 if i % 2 else -0.01),
        }
        blocks, end = signals.for_sample(values)
        own = sampling.apply(s, values).scenario
        want = list(config.exogenous_blocks(own))
        assert len(blocks) == len(want) == 3
        for got, expected in zip(blocks, want, strict=True):
            assert got.flags.c_contiguous  # row-major: the checked loop gathers (ldw)
            assert got.tobytes() == expected.tobytes(), i
        t_end = np.array([own.n_steps * own.simulation.dt])
        assert end.tobytes() == config.exogenous(own, t_end).tobytes()


def test_row_metrics_equal_the_full_metrics_bit_for_bit() -> None:
    # Metrics(full=False) computes the row's metrics its own way; the values must not move.
    # A transient inside the first block, and one past the first block
    for overrides in (["simulation.T=23.456"], ["simulation.T=23.456", "simulation.transient=12"]):
        s = config.load("paper_sin", overrides)
        full, row = analysis.Metrics(s), analysis.Metrics(s, full=False)

        def both(
            b: engine.Block, full: analysis.Metrics = full, row: analysis.Metrics = row
        ) -> None:
            full.update(b)
            row.update(b)

        engine.run(s, build.load(), both)
        a, b = full.result(), row.result()
        assert repr(batch._flatten(a)) == repr(batch._flatten(b))
        assert {k: repr(v) for k, v in b.items()} == {k: repr(a[k]) for k in b}
        assert "iae_m_s" in a and "iae_m_s" not in b


MULTI = ["--controllers", "ntsmc,smc,kanayama_pi"]


def test_several_controllers_one_row_per_sample_and_controller(tmp_path: Path) -> None:
    one, multi, two = tmp_path / "one", tmp_path / "multi", tmp_path / "two"
    base = ["--n", "7", "--seed", "3", *FAST]
    assert main([*base, "--workers", "0", "--out", str(one)]) == 0
    assert main([*base, *MULTI, "--workers", "0", "--out", str(multi)]) == 0
    assert main([*base, *MULTI, "--workers", "2", "--batch-size", "2", "--out", str(two)]) == 0
    got = rows(multi)
    assert rows(two) == got  # 1 process or 2 workers: the same rows
    assert [(r["index"], r["controller"]) for r in got] == [
        (str(i), c) for i in range(7) for c in ("ntsmc", "smc", "kanayama_pi")
    ]
    # ntsmc's rows are those of the study of ntsmc alone; every controller sees the same
    # sample (plant, disturbance, start pose)
    assert [r for r in got if r["controller"] == "ntsmc"] == rows(one)
    params = [k for k in got[0] if k.startswith(("plant.", "disturbance.", "initial."))]
    for i in range(7):
        same = {tuple(r[p] for p in params) for r in got if r["index"] == str(i)}
        assert len(same) == 1
    # kanayama_pi has no sliding surface: no reaching time, no max |S|
    ks = [r for r in got if r["controller"] == "kanayama_pi"]
    assert all(r["reaching_time_1_s"] == "" and r["max_abs_S_2_after_transient"] == "" for r in ks)
    assert all(r["reaching_time_1_s"] != "" for r in got if r["controller"] == "smc")
    summary = json.loads((multi / "summary.json").read_text())
    assert summary["controllers"] == ["ntsmc", "smc", "kanayama_pi"]
    assert set(summary["by_controller"]) == set(summary["controllers"])
    single = json.loads((one / "summary.json").read_text())
    for key in ("metrics", "share_meeting_criterion", "rank_correlation", "diverged"):
        assert summary["by_controller"]["ntsmc"][key] == single[key] == summary[key]
    smc = summary["by_controller"]["smc"]
    assert smc["metrics"] != single["metrics"] and smc["runs"] == 7
    for c in summary["controllers"]:
        worst = summary["by_controller"][c]["worst_run"]
        assert worst["toml"] == f"worst_run_{c}.toml" and (multi / worst["toml"]).exists()
        assert f'type = "{c}"' in (multi / worst["toml"]).read_text()
    assert not (multi / "worst_run.toml").exists() and (one / "worst_run.toml").exists()


def test_worst_run_of_a_baseline_reruns_exactly(tmp_path: Path) -> None:
    out = tmp_path / "s"
    args = ["--n", "4", "--workers", "0", "--set", "simulation.T=6", "--out", str(out)]
    assert main([*args, "--controllers", "ntsmc,computed_torque", "--keep", "1"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    worst = summary["by_controller"]["computed_torque"]["worst_run"]
    s = config.load(str(out / worst["toml"]))
    assert s.controller.type == "computed_torque"
    m = batch._flatten(analysis.metrics(s, engine.simulate(s)))
    row = next(
        r
        for r in rows(out)
        if int(r["index"]) == worst["index"] and r["controller"] == "computed_torque"
    )
    for k in ("final_position_error_m", "max_abs_torque_Nm", "control_energy_N2m2s"):
        assert m[k] == float(row[k]), k
    kept = sorted(p.name for p in (out / "kept").iterdir() if p.is_dir())
    assert kept == sorted(
        f"run_{summary['by_controller'][c]['worst_run']['index']}_{c}"
        for c in ("ntsmc", "computed_torque")
    )


def test_resume_completes_every_controller(tmp_path: Path) -> None:
    ref, cut = tmp_path / "ref", tmp_path / "cut"
    args = ["--n", "5", "--seed", "2", *FAST, "--workers", "0", *MULTI]
    assert main([*args, "--out", str(ref)]) == 0
    assert main([*args, "--out", str(cut)]) == 0
    log = (cut / "runs.jsonl").read_text().splitlines()
    # keep 7 of the 15 runs: sample 2 is cut between its controllers
    (cut / "runs.jsonl").write_text("\n".join(log[:7]) + "\n")
    marker = json.loads((cut / "study.json").read_text())
    marker["status"] = "interrupted"
    (cut / "study.json").write_text(json.dumps(marker))
    assert main(["--resume", str(cut), "--workers", "0"]) == 0
    assert rows(cut) == rows(ref)
    assert json.loads((cut / "summary.json").read_text())["engine"]["runs_run"] == 8


def test_baselines_run_in_sampled_mode(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Each law runs its own firmware step in a sampled study (the same draws for both)."""
    out = tmp_path / "s"
    code, err = cli(
        [
            "--n",
            "2",
            "--workers",
            "0",
            *FAST,
            "--set",
            'simulation.control="sampled"',
            "--controllers",
            "ntsmc,smc",
            "--out",
            str(out),
        ],
        capsys,
    )
    assert code == 0, err
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["by_controller"]) == {"ntsmc", "smc"}
    table = rows(out)
    assert len(table) == 4 and {r["controller"] for r in table} == {"ntsmc", "smc"}
    code, err = cli(["--n", "2", *FAST, "--controllers", "ntsmc,ntsmc"], capsys)
    assert code == 2 and "named twice" in err and err.count("\n") == 1
