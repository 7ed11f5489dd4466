"""Summaries that claim no more than is true: study TOMLs that always re-run, keep-phase
signals, keys and flags that would be ignored, resumes across builds, per-run sensor noise,
tuning only where every law runs, default folders per controller set, one Lyapunov
verdict, firmware rebuilds, and a plant FMU that variable-step solvers can integrate."""

from __future__ import annotations

import hashlib
import importlib
import json
import os
import shutil
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest

from ssmr_codegen import build, montecarlo, tuning
from ssmr_codegen.cli import EXIT_CONFIG, EXIT_FAULT, EXIT_SIGINT, EXIT_SIGTERM
from ssmr_codegen.report import study as out_files
from ssmr_codegen.runtime import analysis, batch, config, engine, sampling

# the command module (the package's ssmr_codegen.simulate is the API function)
simulate = importlib.import_module("ssmr_codegen.simulate")


#: a schedule ending in a comment (with an emoji): a comment swallows what follows it
COMMENTED = "0.15*abs(sin(pi/4)) * (t >= 1) # the step of mu_x"
LONG_NAME = "n" * 97  # valid (at most 100); NAME_mc0 is 102 characters


def study_file(tmp_path: Path, name: str = LONG_NAME, extra: str = "") -> Path:
    """A small study whose scenario holds the hostile strings of a real user's file."""
    f = tmp_path / "study.toml"
    f.write_text(
        f'''base = "paper"
name = "{name}"
description = "a study 🚗 with \\"quotes\\", a tab\\t and # not a comment"

[uncertainty]
delta_mu_x = "{COMMENTED}"
delta_mu_y = "0.0 # no lateral change 😀 (an emoji json.dumps would escape)"

[simulation]
T = 1.5
{extra}
[montecarlo.parameters]
"plant.mu_x" = {{ dist = "uniform", low = 0.1, high = 0.2 }}
"nominal.x_icr0" = {{ dist = "uniform", low = -0.2, high = -0.15 }}
''',
        encoding="utf-8",
    )
    return f


def run_study(args: list[str]) -> int:
    return montecarlo.main(["--workers", "0", *args])


# --- 7: worst_run.toml and kept/*.toml always re-run ---------------------------------------
def test_study_tomls_re_run_whatever_the_scenario_holds(tmp_path: Path) -> None:
    out = tmp_path / "mc"
    cfg = study_file(tmp_path)
    assert run_study(["--config", str(cfg), "--n", "3", "--out", str(out), "--keep", "2"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    # the kept runs re-ran (none of them diverged in the study: none may "diverge" now)
    assert len(summary["kept_runs"]) == 2 and summary["kept_runs_diverged"] == []
    files = [out / "worst_run.toml", *sorted((out / "kept").glob("*.toml"))]
    assert len(files) == 3
    for f in files:
        s = config.load(str(f))  # valid TOML, a valid name
        assert config.NAME_PATTERN.fullmatch(s.name) and len(s.name) <= 100
        assert s.description.startswith("run ")
        # the schedule is the sample's: the offset, then the scenario's own (comment-free)
        assert s.uncertainty.delta_mu_x.endswith("+ (0.15 * abs(sin(pi / 4)) * (t >= 1))")
        assert s.uncertainty.delta_mu_y.endswith("😀 (an emoji json.dumps would escape)")
    # the worst run re-runs as the study ran it
    w = summary["worst_run"]
    rerun = tmp_path / "rerun"
    assert simulate.main(["--config", str(out / "worst_run.toml"), "--no-plots", "--out",
                          str(rerun)]) == 0  # fmt: skip
    got = json.loads((rerun / "summary.json").read_text())["metrics"]
    assert got["final_position_error_m"] == w["value"]


def test_derived_names_stay_within_the_name_rule() -> None:
    for base in ("a", "n" * 97, "x" * 100, "a.b-c_d" * 14):
        for suffix in ("_mc0", "_mc999999_ntsmc_corrected", "_mc12_kanayama_pi"):
            name = out_files.derived_name(base[:100], suffix)
            assert config.NAME_PATTERN.fullmatch(name) and name.endswith(suffix), name


def test_a_kept_run_that_fails_to_re_run_is_an_error_not_a_divergence(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "mc"
    monkeypatch.setattr(simulate, "main", lambda argv: EXIT_CONFIG)  # e.g. a bad TOML
    code = run_study(["--config", str(study_file(tmp_path, "s")), "--n", "2", "--out",
                      str(out), "--keep", "1"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == EXIT_FAULT and "did not re-run" in err
    assert json.loads((out / "study.json").read_text())["status"] == "failed"
    assert not (out / "summary.json").exists()  # nothing claims the run diverged


def test_kept_runs_that_diverged_re_run_as_diverged(tmp_path: Path) -> None:
    cfg = tmp_path / "mc.toml"
    cfg.write_text(
        'base = "paper_mc"\nname = "mc"\n[simulation]\nT = 2.0\n[montecarlo.parameters]\n'
        '"reference.v_ref" = { dist = "choice", values = [0.5, 5.0] }\n'  # 5 m/s diverges
    )
    out = tmp_path / "mc"
    assert run_study(["--config", str(cfg), "--n", "6", "--out", str(out), "--keep", "6"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    diverged = sorted(summary["kept_runs_diverged"])
    assert diverged and len(diverged) == summary["diverged"]
    assert len(summary["kept_runs"]) + len(diverged) == 6


# --- 8: signals in the keep phase ----------------------------------------------------------
@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_a_signal_while_runs_are_kept_interrupts_the_study(
    sig: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def interrupted(*a: object, **k: object) -> int:
        if sig == "SIGINT":
            raise KeyboardInterrupt  # Ctrl-C inside the re-run
        os.kill(os.getpid(), signal.SIGTERM)
        raise AssertionError("SIGTERM did not interrupt")  # pragma: no cover

    monkeypatch.setattr(simulate, "_run", interrupted)  # simulate.main handles the signal
    out = tmp_path / "mc"
    code = run_study(["--config", str(study_file(tmp_path, "s")), "--n", "2", "--out",
                      str(out), "--keep", "1"])  # fmt: skip
    assert code == (EXIT_SIGINT if sig == "SIGINT" else EXIT_SIGTERM)
    marker = json.loads((out / "study.json").read_text())
    assert marker["status"] == "interrupted" and marker["runs_done"] == 2
    assert not (out / "summary.json").exists()


# --- 9: keys that would be accepted, ignored and recorded ----------------------------------
@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        (["simulation.control_rate=200"], "simulation.control_rate"),
        (["simulation.control_rate=1e3", "simulation.dt=1e-4"], None),  # the default: fine
        (['output.series="none"', "output.every=10"], "output.every"),
        (["actuator.tau_max=100"], "actuator.tau_max"),
    ],
)
def test_keys_that_continuous_mode_would_ignore_are_refused(
    overrides: list[str], key: str | None
) -> None:
    if key is None:
        config.load("paper", overrides)
        return
    with pytest.raises(config.ConfigError) as exc:
        config.load("paper", overrides)
    assert exc.value.key == key and exc.value.file == "--set"
    assert "\n" not in str(exc.value)
    # sampled mode takes the control rate
    assert config.load("paper_sampled", ["simulation.control_rate=200"]).simulation.control_rate


# --- 10, 11: a resume takes nothing it would ignore, and only the same library -------------
@pytest.fixture(scope="module")
def interrupted_study(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished one-run study, marked interrupted (as after Ctrl-C)."""
    tmp = tmp_path_factory.mktemp("resume")
    out = tmp / "mc"
    assert run_study(["--config", str(study_file(tmp, "s")), "--n", "1", "--out", str(out)]) == 0
    return out


@pytest.mark.parametrize(
    "flag",
    [
        ["--set", "simulation.T=1"],
        ["--n", "5"],
        ["--seed", "3"],
        ["--config", "paper"],
        ["--controllers", "smc"],
        ["--out", "x"],
    ],
)
def test_resume_refuses_every_flag_it_would_ignore(
    interrupted_study: Path, flag: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    before = (interrupted_study / "study.json").read_bytes()
    assert run_study(["--resume", str(interrupted_study), *flag]) == EXIT_CONFIG
    err = capsys.readouterr().err
    assert f"drop {flag[0]}" in err and err.count("\n") == 1
    assert (interrupted_study / "study.json").read_bytes() == before


def test_resume_refuses_another_library(
    interrupted_study: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "mc"
    shutil.copytree(interrupted_study, folder)
    marker = json.loads((folder / "study.json").read_text())
    lib = hashlib.sha256(Path(build.load().path).read_bytes()).hexdigest()
    assert marker["library_sha256"] == lib  # the build the runs ran on
    assert run_study(["--resume", str(folder)]) == 0  # the same build resumes
    capsys.readouterr()
    marker["library_sha256"] = "0" * 64  # as if another build (flags, regenerated code)
    (folder / "study.json").write_text(json.dumps(marker))
    assert run_study(["--resume", str(folder)]) == EXIT_CONFIG
    assert "mix two builds" in capsys.readouterr().err


# --- 12: sampled mode draws other sensor noise in every run ---------------------------------
def test_sampled_runs_draw_their_own_noise_and_re_run_with_it(tmp_path: Path) -> None:
    f = tmp_path / "noisy.toml"
    f.write_text(
        """base = "paper_realistic"
name = "noisy"
[simulation]
T = 1.0
[montecarlo.parameters]
"plant.mu_x" = 0.15
""",
        encoding="utf-8",
    )
    out = tmp_path / "mc"
    assert run_study(["--config", str(f), "--n", "3", "--out", str(out)]) == 0
    runs = [json.loads(line) for line in (out / "runs.jsonl").read_text().splitlines()]
    finals = {r["final_position_error_m"] for r in runs}
    assert len(finals) == 3  # same sample, other noise in every run
    w = json.loads((out / "summary.json").read_text())["worst_run"]
    s = config.load(str(out / "worst_run.toml"))
    base = config.load(str(f))
    assert s.sensor.seed == sampling.sensor_seed(1, w["index"], base.sensor.seed)
    assert analysis.metrics(s, engine.simulate(s))["final_position_error_m"] == w["value"]
    # continuous mode keeps [sensor] at its defaults (which the loader requires)
    c = sampling.apply(config.load("paper"), {}, (1, 2)).scenario
    assert c.sensor == config.Sensor()


# --- 13: tuning only where every law really runs ----------------------------------------
def test_tuning_takes_every_scenario_every_law_runs_on(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def no_build() -> None:
        raise AssertionError("tuning started instead of refusing")

    monkeypatch.setattr(build, "load", no_build)
    # every law runs sampled through its own firmware step: sampled scenarios are fine
    for name in ("paper", "paper_realistic", "paper_sampled"):
        assert tuning.runnable_by_every_law(name).name == name
    # every law runs on MuJoCo through its own firmware step, sensor model included: a
    # MuJoCo scenario with sensor noise is one every law runs on
    f = tmp_path / "noisy_mujoco.toml"
    toml = 'base = "paper_mujoco"\n[simulation]\ncontrol = "sampled"\n[sensor]\npos_noise = 0.001\n'
    f.write_text(toml, encoding="utf-8")
    assert tuning.runnable_by_every_law(str(f)).sensor.pos_noise == 0.001


# --- 14: default folders name the controllers -------------------------------------------
def test_default_folders_name_a_non_default_controller_set(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from ssmr_codegen import compare

    monkeypatch.chdir(tmp_path)
    f = study_file(tmp_path, "s")
    assert run_study(["--config", str(f), "--n", "1"]) == 0
    assert run_study(["--config", str(f), "--n", "1", "--controllers", "ntsmc,smc"]) == 0
    names = sorted(p.name for p in (tmp_path / "results").iterdir())
    assert names == ["s-mc-n1-s1", "s-mc-n1-s1-ntsmc+smc"]
    assert compare.main(["--config", str(f), "--controllers", "ntsmc,smc", "--no-plots"]) == 0
    assert (tmp_path / "results" / "compare-s-ntsmc+smc" / "comparison.json").exists()
    presets = list(compare.controller_presets())
    assert compare.default_name("paper", presets, presets, []) == "compare-paper"


# --- 15: one Lyapunov definition, one verdict ---------------------------------------------
@pytest.fixture(scope="module")
def paper_check() -> tuple[config.Scenario, engine.Result, analysis.LyapunovCheck]:
    s = config.load("paper")
    r = engine.simulate(s)
    return s, r, analysis.lyapunov_check(s, r)


def test_the_bound_is_fitted_on_what_b_hat_estimates(
    paper_check: tuple[config.Scenario, engine.Result, analysis.LyapunovCheck],
) -> None:
    s, r, check = paper_check
    lyap = check.summary
    b0, b1 = np.array(lyap["bounds"]["b0"]), np.array(lyap["bounds"]["b1"])
    m0 = np.array([s.robot.m, s.robot.I + s.robot.m * s.nominal.x_icr0**2])
    u = np.abs(np.column_stack([r.signal("rho_1"), r.signal("rho_2")])) / m0
    eta = np.abs(np.column_stack([r.state("v"), r.state("omega")]))
    assert np.all(u <= b0 + eta * b1 + 1e-12)  # (22) on M0^-1 rho, m/s^2 and rad/s^2
    v = lyap["verdict"]
    assert v["samples_V_dot_positive"] == int(np.sum(check.V_dot > 0)) == 10
    assert v["holds"] is False
    assert (
        v["statement"]
        == "V_dot > 0 at 10 of 50001 samples; the recorded V rises at 9 of 50000 steps"
    )
    assert "M0^-1 rho" in v["assumption"] and v["b0"] in v["assumption"]


def test_v_rising_between_samples_breaks_the_continuous_verdict() -> None:
    """The corrected design started at a bound: V_dot < 0 at every sample, yet the sign
    compensation chatters and V rises at most steps; the verdict says both."""
    from ssmr_codegen import side_by_side

    s = config.load("paper", side_by_side.DESIGNS["corrected, b0_hat(0) = bound"]())
    check = analysis.lyapunov_check(s, engine.simulate(s))
    v = check.summary["verdict"]
    assert check.V_dot.max() < 0 and v["samples_V_dot_positive"] == 0
    assert v["steps_V_rises"] == int(np.sum(analysis.rises(check.V))) > 10_000
    assert v["holds"] is False and "but the recorded V rises at" in v["statement"]


def test_side_by_side_reports_the_same_verdict(
    paper_check: tuple[config.Scenario, engine.Result, analysis.LyapunovCheck],
) -> None:
    from ssmr_codegen import side_by_side

    s, _, check = paper_check
    run = side_by_side.evaluate(s)
    assert run.row["samples with V_dot > 0"] == check.summary["verdict"]["samples_V_dot_positive"]
    assert np.array_equal(run.V_dot, check.V_dot)


def test_sampled_verdict_is_on_the_recorded_v(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    s = config.load("paper_realistic", ["simulation.T=5"])
    r = engine.simulate(s)
    check = analysis.lyapunov_check(s, r)
    v = check.summary["verdict"]
    up = int(np.sum(analysis.rises(check.V)))
    assert up > 100  # the recorded V of the realistic robot rises, often
    assert v["steps_V_rises"] == up and v["holds"] is False
    assert v["statement"].startswith(f"the recorded V rises at {up} of")
    assert "not the derivative of the recorded V" in v["meaning"]
    # and the command says so, not "share of time with V_dot <= 0 = 1"
    assert simulate.main(["--config", "paper_realistic", "--set", "simulation.T=5",
                          "--no-plots", "--out", str(tmp_path / "run")]) == 0  # fmt: skip
    text = capsys.readouterr().out
    assert "V_dot <= 0" not in text and f"the recorded V rises at {up} of" in text


def test_the_figure_draws_v_dot_and_its_positive_samples(
    paper_check: tuple[config.Scenario, engine.Result, analysis.LyapunovCheck],
    tmp_path: Path,
) -> None:
    from ssmr_codegen.report import figures

    s, r, check = paper_check
    d = figures.figure_data(s, r, check.V, check.V_dot, check.summary["verdict"])
    t, v = d.V_dot
    assert t.size and (v > 0).sum() >= 1  # the positive samples survive the decimation
    assert d.V_dot_positive_count == 10 and d.V_rise_count == int(np.sum(analysis.rises(check.V)))
    files = figures.write_figures(d, tmp_path, frozenset({"lyapunov.png"}))
    assert [p.name for p in files] == ["lyapunov.png"]


# --- 21: the firmware Makefile rebuilds on REAL / VARIANT ---------------------------------
@pytest.mark.skipif(shutil.which("make") is None, reason="no make")
def test_firmware_makefile_rebuilds_when_the_settings_change(tmp_path: Path) -> None:
    from ssmr_codegen.firmware import writer

    work = tmp_path / "fw"
    writer.write(work, "paper")

    def make(*args: str) -> str:
        return subprocess.run(["make", *args], cwd=work, check=True, capture_output=True,
                              text=True).stdout  # fmt: skip

    def banner() -> str:
        r = subprocess.run(["./ssmr_example", "0.01"], cwd=work, capture_output=True, text=True)
        return r.stdout.splitlines()[0]

    make()
    assert banner().startswith("general build, double")
    make("REAL=float", "VARIANT=frozen")
    assert banner().startswith("frozen build, float")
    assert "cc" not in make("REAL=float", "VARIANT=frozen")  # nothing changed: no rebuild
    make("REAL=float")
    assert banner().startswith("general build, float")
    bad = subprocess.run(["make", "VARIANT=fast"], cwd=work, capture_output=True, text=True)
    assert bad.returncode != 0 and "must be general or frozen" in bad.stderr


# --- 22: the plant FMU in model exchange under FMPy's default CVode ------------------------
@pytest.fixture(scope="module")
def plant_fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("fmpy")
    from ssmr_codegen.fmu import writer

    out = tmp_path_factory.mktemp("fmu")
    return next(p for p in writer.write(out, "paper") if p.stem == "ssmr_plant")


def test_plant_fmu_model_exchange_runs_under_cvode(plant_fmu: Path) -> None:
    import fmpy

    # a turn against the lateral friction (omega sticks at 0 with the exact sgn)
    start = {"tau_left": 60.0, "tau_right": 10.0}
    r = fmpy.simulate_fmu(str(plant_fmu), fmi_type="ModelExchange", stop_time=1.0,
                          start_values=start)  # fmt: skip
    assert r["time"][-1] == pytest.approx(1.0) and np.isfinite(r["v"]).all()
    assert r["v"][-1] > 1.0
    md = fmpy.read_model_description(str(plant_fmu))
    assert "regularises the friction" in md.description
    friction = next(v for v in md.modelVariables if v.name == "friction")
    assert friction.start == "2" and "model exchange" in friction.description
    # co-simulation keeps the exact sgn of the scenario: the default is friction = 0 there
    cs = [
        fmpy.simulate_fmu(
            str(plant_fmu), fmi_type="CoSimulation", stop_time=0.2, start_values={**start, **extra}
        )
        for extra in ({}, {"friction": 0})
    ]
    assert np.array_equal(cs[0]["omega"], cs[1]["omega"])


def test_study_rows_equal_the_batch_runs() -> None:
    """The per-run seed reaches the batch: a row is the run of its own scenario."""
    base = config.load("paper_realistic", ["simulation.T=1.0"])  # past the saturated start
    spec = sampling.parse_spec("t", {"parameters": {"plant.mu_x": 0.2}})
    study = batch.Study("test_honesty-noise", (("ntsmc", base),), spec, 4)
    got = batch.run_batch(study, [(0, "ntsmc"), (1, "ntsmc")]).rows
    for row in got:
        s = sampling.apply(base, sampling.draw(spec, 4, row["index"]), (4, row["index"])).scenario
        m = analysis.metrics(s, engine.simulate(s))
        assert row["final_position_error_m"] == m["final_position_error_m"]
    assert got[0]["final_position_error_m"] != got[1]["final_position_error_m"]
