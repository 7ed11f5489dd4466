"""The tuner (``ssmr tune``): bad input, the outputs, re-runs, determinism, resume."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("cma", reason="the tune extra (cma, pymoo) is not installed")
pytest.importorskip("pymoo", reason="the tune extra (cma, pymoo) is not installed")

from ssmr_codegen import __main__ as ssmr
from ssmr_codegen import tune
from ssmr_codegen.runtime import analysis, batch, config, engine
from ssmr_codegen.simulate import main as simulate_main

#: short runs: a 3 s horizon (the transient then covers the whole run: metrics use all of it)
FAST = ["--set", "simulation.T=3", "--workers", "0"]


def run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    code = tune.main(args)
    return code, capsys.readouterr().err


def history(folder: Path) -> list[dict[str, str]]:
    with (folder / "history.csv").open() as fh:
        return list(csv.DictReader(fh))


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--controller", "smc", "--bounds", "smc_k_1=5:1"], "is not below the upper bound"),
        (["--controller", "smc", "--gains", "smc_lambda_1,beta_1"], "'beta_1' is not a gain"),
        (["--budget", "0"], "--budget 0: must be at least 1"),
        (["--constraint", "wobble<=3"], "unknown metric 'wobble'"),
        (["--constraint", "tv<3"], "write METRIC<=LIMIT"),
        (["--controller", "smc", "--bounds", "smc_k_1=2:5"], "infeasible start: smc_k_1 = 1.505"),
        (["--controller", "smc", "--bounds", "smc_k_1=0:5"], "must stay in [1e-06, 1e+07]"),
        (["--controller", "ntsmc", "--bounds", "gamma_1=1:1.9"], "must stay in (1, 2)"),
        (["--controller", "pid"], "--controller pid: one of"),
        (["--draws", "0"], "--draws 0: must be at least 1"),
        (["--tau-max", "-3"], "--tau-max -3: must be a positive"),
        (["--config", "paper_realistic", "--tau-max", "100"], "runs in sampled mode"),
        (["--config", "paper_realistic", "--controller", "smc"], "not applicable"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    args: list[str], needle: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "t"
    code, err = run([*args, *FAST, "--out", str(out)], capsys)
    if needle == "not applicable" and code == 0:  # every law runs in sampled mode by now
        return
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("error: ") and needle in err, err
    assert "Traceback" not in err
    assert not out.exists()  # nothing written


def test_resume_of_a_folder_that_is_no_tuning_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "x").mkdir()
    code, err = run(["--resume", str(tmp_path / "x"), "--workers", "0"], capsys)
    assert code == 2 and "not a tuning folder" in err and err.count("\n") == 1, err


def test_the_ssmr_command_runs_it(capsys: pytest.CaptureFixture[str]) -> None:
    assert ssmr.main(["tune", "--help"]) == 0
    assert "CMA-ES" in capsys.readouterr().out


def test_default_gains_follow_the_declaration_and_the_options() -> None:
    s = config.load("paper")
    assert tune.default_gains("ntsmc", s) == [
        "beta_1",
        "beta_2",
        "gamma_1",
        "gamma_2",
        "k_11",
        "k_12",
        "k_21",
        "k_22",
        "sigma_1",
        "sigma_2",
        "alpha_0",
        "alpha_1",
    ]
    sat = config.load("paper", ['controller.compensation="saturation"'])
    assert "phi" in tune.default_gains("ntsmc", sat)
    assert tune.default_gains("smc", s) == [
        "smc_lambda_1",
        "smc_lambda_2",
        "smc_k_1",
        "smc_k_2",
        "smc_phi_1",
        "smc_phi_2",
    ]


def test_search_variables_map_to_the_bounds_and_back() -> None:
    g = tune.Gain("beta_1", "beta", 0, 0.24, 24.0, 2.4, True)
    assert g.decode(0.0) == 0.24 and g.decode(1.0) == 24.0
    assert math.isclose(g.decode(0.5), 2.4) and math.isclose(g.encode(2.4), 0.5)
    lin = tune.Gain("gamma_1", "gamma", 0, 1.0, 2.0, 1.5, False)
    assert lin.decode(0.25) == 1.25 and lin.decode(7.0) == 2.0  # clipped into the bounds


def _problem(robust: str, constraints: tuple[tune.Constraint, ...] = ()) -> tune.Problem:
    s = config.load("paper")
    g = tune.Gain("smc_k_1", "smc_k", 0, 0.1, 10.0, 1.0, True)
    case = tune.Case("paper", s, None, 3)
    return tune.Problem("k", "smc", (case,), (g,), "final_position_error_m", constraints, robust, 1)


def _row(final: float, tv: float = 1.0, diverged: bool = False) -> dict[str, object]:
    row: dict[str, object] = dict.fromkeys(tune.METRICS, 0.5)
    row.update(final_position_error_m=final, tv_Nm_per_s=tv, diverged=diverged)
    return row


def test_mean_or_worst_over_the_runs_and_infeasible_ranks_last() -> None:
    rows = [_row(0.1), _row(0.4), _row(0.1)]
    assert tune.aggregate(_problem("mean"), [0.5], rows).objective == pytest.approx(0.2)
    assert tune.aggregate(_problem("worst"), [0.5], rows).objective == 0.4
    limit = (tune.Constraint("tv_Nm_per_s", 2.0),)
    ok = tune.aggregate(_problem("mean", limit), [0.5], [_row(9.0, tv=1.0)] * 3)
    over = tune.aggregate(_problem("mean", limit), [0.5], [_row(0.01, tv=3.0)] * 3)
    far = tune.aggregate(_problem("mean", limit), [0.5], [_row(0.01, tv=5.0)] * 3)
    div = tune.aggregate(_problem("mean", limit), [0.5], [_row(0.01), _row(0, diverged=True)])
    assert ok.feasible and not over.feasible and not div.feasible
    assert ok.penalised < over.penalised < far.penalised  # feasible first, then by the miss
    assert math.isnan(div.objective) and div.penalised > ok.penalised


def test_saturation_duty_is_the_share_beyond_the_torque_limit() -> None:
    from ssmr_codegen import build

    s = config.load("paper", ["simulation.T=3"])
    r = engine.simulate(s)
    tau = np.abs(r.y[:, :2])
    want = float(np.mean((tau > 150.0).any(axis=1)))
    problem = tune.Problem(
        "sat",
        "ntsmc",
        (tune.Case("paper", s, None, 1),),
        (),
        "final_position_error_m",
        (),
        "mean",
        1,
        150.0,
    )
    row = tune.run_case(problem, (), 0, 0, build.load(), [])
    assert 0.0 < want < 1.0 and row["saturation_duty"] == want
    unlimited = tune.run_case(
        dataclasses.replace(problem, tau_max=None), (), 0, 0, build.load(), []
    )
    assert unlimited["saturation_duty"] == 0.0


def test_a_run_has_the_metrics_of_a_study_row_bit_for_bit() -> None:
    s = config.load("paper", ["simulation.T=3"])
    problem = tune.Problem(
        "bits",
        "ntsmc",
        (tune.Case("paper", s, None, 1),),
        (),
        "final_position_error_m",
        (),
        "mean",
        1,
    )
    from ssmr_codegen import build

    row = tune.run_case(problem, (), 0, 0, build.load(), [])
    want = batch._flatten(analysis.metrics(s, engine.simulate(s)))
    for k, v in want.items():
        assert (math.isnan(v) and math.isnan(row[k])) or row[k] == v, k


def test_tuning_improves_and_its_toml_reruns_under_simulate_bit_for_bit(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "t"
    args = [
        "--config",
        "paper",
        "--controller",
        "computed_torque",
        "--budget",
        "12",
        "--objective",
        "final",
        "--constraint",
        "tv<=1e5",
        *FAST,
        "--out",
        str(out),
    ]
    code, err = run(args, capsys)
    assert code == 0, err
    h = history(out)
    assert len(h) == 12 and h[0]["generation"] == "0"
    summary = json.loads((out / "summary.json").read_text())
    best = summary["best"]
    assert best["objective"] <= summary["start"]["objective"]
    assert float(h[-1]["best_feasible"]) == best["objective"]
    for f in ("convergence.png", "tuned.toml", "evaluations.jsonl", "tune.json"):
        assert (out / f).is_file(), f
    s = config.load(str(out / "tuned.toml"))
    assert s.controller.type == "computed_torque" and s.simulation.T == 3.0
    assert s.gains.ct_kp == (best["gains"]["ct_kp_1"], best["gains"]["ct_kp_2"])
    again = tmp_path / "sim"
    assert (
        simulate_main(["--config", str(out / "tuned.toml"), "--out", str(again), "--no-plots"]) == 0
    )
    metrics = json.loads((again / "summary.json").read_text())["metrics"]
    assert metrics["final_position_error_m"] == best["objective"]
    assert (
        metrics["position_error_rms_after_transient_m"]
        == (best["metrics"]["position_error_rms_after_transient_m"])
    )
    assert metrics["max_abs_torque_Nm"] == best["metrics"]["max_abs_torque_Nm"]


def test_same_seed_same_candidates_whatever_the_workers_and_resume_replays(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    base = [
        "--config",
        "paper_mc",
        "--controller",
        "smc",
        "--draws",
        "3",
        "--budget",
        "9",
        "--set",
        "simulation.T=3",
        "--seed",
        "4",
    ]
    here, there, cut = tmp_path / "here", tmp_path / "there", tmp_path / "cut"
    assert run([*base, "--workers", "0", "--out", str(here)], capsys)[0] == 0
    assert run([*base, "--workers", "2", "--out", str(there)], capsys)[0] == 0
    log = (here / "evaluations.jsonl").read_text().splitlines()
    assert sorted(log) == sorted((there / "evaluations.jsonl").read_text().splitlines())
    assert history(here) == history(there)
    # the tuned paper_mc keeps its study section: montecarlo checks it on other draws
    s, extras = config.load_with_extras(str(here / "tuned.toml"))
    assert extras["montecarlo"]["parameters"] and s.controller.type == "smc"
    # an interrupted tuning: the first candidates logged, the rest run on --resume
    assert run([*base, "--workers", "0", "--out", str(cut)], capsys)[0] == 0
    (cut / "evaluations.jsonl").write_text("\n".join(log[:4]) + "\n" + log[4][:10])
    code, err = run(["--resume", str(cut), "--workers", "0"], capsys)
    assert code == 0, err
    assert history(cut) == history(here)
    summary = json.loads((cut / "summary.json").read_text())
    assert summary["engine"]["candidates_run_now"] == 9 - 4
    assert summary["engine"]["runs_run_now"] == (9 - 4) * 3


def test_ctrl_c_keeps_the_finished_candidates(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "t"
    real, calls = tune.run_jobs, [0]

    def stop_at_the_second(*a: object, **k: object) -> tune.JobsResult:
        calls[0] += 1  # the start, then the first generation (one task in this process)
        if calls[0] == 2:
            raise KeyboardInterrupt
        return real(*a, **k)  # type: ignore[arg-type]

    monkeypatch.setattr(tune, "run_jobs", stop_at_the_second)
    code, err = run(
        ["--config", "paper", "--controller", "smc", "--budget", "9", *FAST, "--out", str(out)],
        capsys,
    )
    assert code == 130 and f"--resume {out}" in err and "Traceback" not in err, err
    assert json.loads((out / "tune.json").read_text())["status"] == "interrupted"
    saved = len((out / "evaluations.jsonl").read_text().splitlines())
    assert 1 <= saved < 9
    monkeypatch.setattr(tune, "run_jobs", real)
    assert run(["--resume", str(out), "--workers", "0"], capsys)[0] == 0
    assert len(history(out)) == 9
    summary = json.loads((out / "summary.json").read_text())
    assert summary["engine"]["candidates_run_now"] == 9 - saved


def test_pareto_front_is_feasible_and_non_dominated(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "p"
    args = [
        "--config",
        "paper",
        "--controller",
        "kanayama_pi",
        "--pareto",
        "--budget",
        "16",
        "--popsize",
        "8",
        *FAST,
        "--out",
        str(out),
    ]
    code, err = run(args, capsys)
    assert code == 0, err
    with (out / "front.csv").open() as fh:
        front = [(float(r["objective"]), float(r["tv_Nm_per_s"])) for r in csv.DictReader(fh)]
    assert front and (out / "front.png").is_file()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["start"]["gains"]["pi_kp_1"] == pytest.approx(2848.0)  # in the first population
    assert len(summary["front"]) == len(front)
    for a in front:
        assert not any(b[0] <= a[0] and b[1] <= a[1] and b != a for b in front)
    feasible = [
        (float(r["objective"]), float(r["tv_Nm_per_s"]))
        for r in history(out)
        if r["feasible"] == "1"
    ]
    for a in feasible:  # every candidate is on the front or dominated by a point of it
        assert a in front or any(b[0] <= a[0] and b[1] <= a[1] for b in front)


def test_without_the_tune_extra_one_line_says_how_to_install_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "cma" else real(name, *a))  # fmt: skip
    code, err = run([*FAST, "--out", str(tmp_path / "t")], capsys)
    assert code == 2 and "ssmr-codegen[tune]" in err and err.count("\n") == 1, err
    assert not (tmp_path / "t").exists()


def test_several_scenarios_each_with_its_draws() -> None:
    args = tune.parse_args(["--config", "paper_mc,paper_sin", "--controller", "smc",
                            "--draws", "5"])  # fmt: skip
    problem = tune.load_problem(tune.settings_of(args), "lib")
    assert [(c.name, c.draws) for c in problem.cases] == [("paper_mc", 5), ("paper_sin", 1)]
    assert problem.runs == [(0, d) for d in range(5)] + [(1, 0)]
    assert all(c.base.controller.type == "smc" for c in problem.cases)


def test_draws_run_as_in_a_monte_carlo_study_on_one_set_of_signals() -> None:
    from ssmr_codegen import build
    from ssmr_codegen.runtime import sampling

    s, extras = config.load_with_extras("paper_mc", ["simulation.T=3"])
    spec = sampling.parse_spec(s.source, extras["montecarlo"])
    problem = tune.Problem("mc", "ntsmc", (tune.Case("paper_mc", s, spec, 3),), (),
                           "final_position_error_m", (), "mean", 7)  # fmt: skip
    study = batch.Study("mc", (("ntsmc", s),), spec, 7)
    lib, cache, theirs = build.load(), [], []  # type: ignore[var-annotated]
    for d in range(3):
        mine = tune.run_case(problem, (), 0, d, lib, cache)
        row = batch.run_one(study, d, "ntsmc", lib, batch._signals(theirs, s))
        for k in batch.METRICS:
            assert (math.isnan(row[k]) and math.isnan(mine[k])) or mine[k] == row[k], k
    assert len(cache) == 1  # the base's signals, adjusted per draw: not one set per run


@pytest.mark.parametrize(
    ("controller", "tau_max"), [("smc", None), ("ntsmc", None), ("ntsmc", 150.0), ("smc", 60.0)]
)
def test_candidates_in_the_c_batch_give_the_rows_of_run_case_bit_for_bit(
    controller: str, tau_max: float | None, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Several candidates (each its own gains) x draws in one C call, in lanes or not:
    every row is run_case's, and run_case is not called (no silent fallback). With
    --tau-max the saturation duty is counted in C (the NumPy count of run_case: the same
    bits)."""
    from ssmr_codegen import build
    from ssmr_codegen.runtime import sampling
    from ssmr_codegen.runtime.presets import overrides

    s, extras = config.load_with_extras("paper_mc", ["simulation.T=3", *overrides(controller)])
    spec = sampling.parse_spec(s.source, extras["montecarlo"])
    settings = {"controller": controller, "gains": None, "bounds": []}
    gains = tune.make_gains(settings, s)
    problem = tune.Problem("c", controller, (tune.Case("paper_mc", s, spec, 3),), gains,
                           "final_position_error_m", (), "mean", 7, tau_max)  # fmt: skip
    assert problem.in_c(0)
    cands = [problem.values(u) for u in np.random.default_rng(3).random((3, len(gains)))]
    jobs = [(k, v, 0, d) for k, v in enumerate(cands) for d in range(3)]
    lib, cache = build.load(), []  # type: ignore[var-annotated]
    want = [tune.run_case(problem, v, c, d, lib, cache) for _, v, c, d in jobs]
    real, calls = tune.run_case, [0]

    def counted(*a: object, **k: object) -> dict[str, object]:
        calls[0] += 1
        return real(*a, **k)  # type: ignore[arg-type]

    monkeypatch.setattr(tune, "run_case", counted)
    for lanes in (True, False):
        got = tune.run_in_c(problem, jobs, lib, cache, lanes=lanes)
        assert [(k, c, d) for k, c, d, _ in got] == [(k, c, d) for k, _, c, d in jobs]
        for (_, _, _, row), ref in zip(got, want, strict=True):
            assert set(row) == set(ref)
            for key, v in ref.items():
                nan = isinstance(v, float) and math.isnan(v) and math.isnan(row[key])
                assert nan or row[key] == v, (key, v, row[key])
    assert calls[0] == 0
    duties = {row["saturation_duty"] for row in want}
    assert duties == {0.0} if tau_max is None else len(duties - {0.0, 1.0}) > 0, duties
