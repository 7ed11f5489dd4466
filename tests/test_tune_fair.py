"""ssmr tune as the fair comparison of docs/tuning.md uses it: the start is the scenario's
gains bit for bit, and runs of a study's draws on a plug-in plant (MuJoCo) read the same
signals as simulate does."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ssmr_codegen import build, tune
from ssmr_codegen.runtime import analysis, batch, config, engine
from ssmr_codegen.simulate import main as simulate_main

SMC = 'controller.type="smc"'


def _settings(**kw: object) -> dict[str, object]:
    args = tune.parse_args(["--controller", "smc", "--budget", "1"])
    out = tune.settings_of(args)
    out.update(kw)
    return out


def test_the_start_decodes_to_the_scenarios_gains_exactly() -> None:
    """encode then decode on a log scale moves a gain by an ulp (1.505 -> 1.5049999999999997):
    the start candidate must be the scenario itself, not a neighbour of it."""
    gains = ",".join(tune.gains_with_kinematics("smc", "paper_realistic"))
    problem = tune.load_problem(_settings(config="paper_realistic", gains=gains), "lib")
    s = config.load("paper_realistic", [SMC])
    x0 = [g.encode(g.start) for g in problem.gains]
    assert problem.values(x0) == tuple(g.start for g in problem.gains)
    assert problem.with_gains(s, problem.values(x0)).gains == s.gains
    # elsewhere the map is unchanged: a neighbour of the start decodes near it, inside the
    # bounds
    for g in problem.gains:
        u = g.encode(g.start) + 1e-9
        assert g.lo <= g.decode(u) <= g.hi and g.decode(u) != g.start
        assert g.decode(u) == pytest.approx(g.start, rel=1e-7)


def test_the_start_of_a_sampled_tuning_is_the_simulated_scenario(tmp_path: Path) -> None:
    """In sampled mode (quantised encoders, noise) an ulp in a gain changes the run's
    metrics in the third digit: the start's metrics are simulate's exactly."""
    out = tmp_path / "t"
    code = tune.main(["--config", "paper_realistic", "--controller", "smc", "--budget", "1",
                      "--workers", "0", "--no-plots", "--out", str(out)])  # fmt: skip
    assert code == 0
    start = json.loads((out / "summary.json").read_text())["start"]["metrics"]
    sim = tmp_path / "sim"
    assert simulate_main(["--config", "paper_realistic", "--set", SMC, "--no-plots",
                          "--out", str(sim)]) == 0  # fmt: skip
    metrics = json.loads((sim / "summary.json").read_text())["metrics"]
    key = "position_error_rms_after_transient_m"
    assert start[key] == metrics[key]


@pytest.mark.parametrize("law", ["smc", "ntsmc"])
def test_study_signals_on_mujoco_are_the_schedules(law: str) -> None:
    """A study's signals (batch.BaseSignals, row-major blocks) drive the MuJoCo plant as its
    own schedules do: the C loop reads blocks column-major, and a row-major block read as
    one fed it other inputs (0.9 m RMS error where simulate gives 8.5 mm)."""
    s = config.load("robust_mujoco", [f'controller.type="{law}"', "simulation.T=3.0",
                                      "simulation.transient=1.0"])  # fmt: skip
    lib = build.load()
    finals = []
    for signals in (None, batch.BaseSignals(s).for_sample({})):
        m = analysis.Metrics(s, full=False)
        info = engine.run(s, lib, m.update, signals=signals)
        finals.append(
            (info.final_state.tobytes(), m.result()["position_error_rms_after_transient_m"])
        )
    assert finals[0] == finals[1]
    assert np.isfinite(finals[0][1])


def test_a_box_that_montecarlo_refuses_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The tuner draws as a study does, so it refuses what a study refuses: here a slip-plant
    box whose heavy, high-traction corner needs dt <= 0.91 ms (2 of its first 6 draws are
    beyond the RK4 step limit at dt = 1 ms). Accepting it let the tuning run those draws and
    left a tuned.toml whose study on other draws montecarlo refuses."""
    box = tmp_path / "box.toml"
    box.write_text(
        'base = "robust"\nname = "box"\n[montecarlo.parameters]\n'
        '"plant.mu_y" = { dist = "uniform", low = 0.245, high = 0.455 }\n'
        '"plant.mu_traction" = { dist = "uniform", low = 0.7, high = 1.0 }\n'
        '"plant.mass" = { dist = "uniform", low = 116.0, high = 156.0 }\n'
    )
    out = tmp_path / "t"
    code = tune.main(["--config", str(box), "--controller", "smc", "--budget", "1",
                      "--draws", "6", "--workers", "0", "--out", str(out)])  # fmt: skip
    assert code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "montecarlo.parameters" in err and "dt" in err
    assert not out.exists()
