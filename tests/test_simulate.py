"""Closed-loop simulation: tracking, agreement with a slow NumPy RK4, determinism, outputs."""

from __future__ import annotations

import itertools
import json
from functools import cache
from pathlib import Path

import numpy as np
import pytest

import hand
from ssmr_codegen import layout
from ssmr_codegen.report import outputs
from ssmr_codegen.runtime import analysis, config, engine
from ssmr_codegen.simulate import main

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@cache
def paper_run() -> engine.Result:
    return engine.simulate(config.load("paper"))


def test_paper_scenario_tracks() -> None:
    r = paper_run()
    after = r.t >= 10.0
    pos_err = np.hypot(r.signal("e_x"), r.signal("e_y"))
    assert pos_err[after].max() < 0.02
    S = r.y[:, 2:4]
    assert np.all(np.isfinite(S))
    assert np.abs(S[after]).max() < 0.5


def test_time_series_layout() -> None:
    r = paper_run()
    s = config.load("paper")
    assert r.t.shape == (s.n_steps + 1,)
    assert r.x.shape == (s.n_steps + 1, len(layout.STATE))
    assert r.y.shape == (s.n_steps + 1, len(layout.SIGNALS))
    np.testing.assert_array_equal(r.x[0], s.initial_state())
    assert r.t[-1] == pytest.approx(50.0)


def _smooth_first_second() -> config.Scenario:
    # exact sgn switching makes a 1e-9 comparison ill-posed: smooth friction on both sides
    return config.load("paper", ['plant.friction="tanh"', 'controller.friction="tanh"',
                                 "simulation.T=1.0"])  # fmt: skip


def test_compiled_simulation_equals_numpy_rk4_step_by_step_over_first_second() -> None:
    """Every step of the compiled run is the NumPy RK4 map of the hand formulas, to 1e-9."""
    s = _smooth_first_second()
    r = engine.simulate(s)
    W = config.rk4_exogenous(s)
    p, h = s.params(), s.simulation.dt
    for k in range(s.n_steps):
        x_next, y = hand.rk4_step(r.x[k], W[:, 3 * k : 3 * k + 3], h, p)
        np.testing.assert_allclose(r.y[k], y, rtol=1e-9, atol=1e-9 * (1 + np.abs(y).max()))
        np.testing.assert_allclose(r.x[k + 1], x_next, rtol=1e-9, atol=1e-9)


def test_compiled_trajectory_equals_numpy_rk4_trajectory() -> None:
    """Free-running trajectories agree to 1e-9 while the loop is well conditioned.

    Once e_z_dot is near zero the law's |e_z_dot|^(2-gamma) term (gain ~ |e_z_dot|^(1-gamma)
    -> infinity) amplifies rounding by about 1.5x per step, so two correct implementations
    drift apart after about 0.33 s in this scenario; the step-by-step test covers the rest.
    """
    s = _smooth_first_second()
    r = engine.simulate(s)
    W = config.rk4_exogenous(s)
    p, h, x = s.params(), s.simulation.dt, s.initial_state()
    for k in range(300):
        x, _ = hand.rk4_step(x, W[:, 3 * k : 3 * k + 3], h, p)
        np.testing.assert_allclose(r.x[k + 1], x, rtol=1e-9, atol=1e-9)


def test_two_runs_are_identical() -> None:
    s = config.load("paper")
    a, b = engine.simulate(s), engine.simulate(s)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.y, b.y)


def test_alternative_schedule_runs_and_differs() -> None:
    r = engine.simulate(config.load("paper_sin"))
    assert np.all(np.isfinite(r.x))
    # the |sin(pi t / 4)| reading varies in time inside the windows
    mu_x = r.w[:, 0]
    assert np.ptp(mu_x[r.t >= 10]) > 0.1


@pytest.mark.parametrize(
    "nominal,comp,adapt,kin",
    list(
        itertools.product(
            layout.NOMINAL_MODELS, layout.COMPENSATIONS, layout.ADAPTATIONS, layout.KINEMATICS
        )
    ),
)
def test_each_controller_option_runs(nominal: str, comp: str, adapt: str, kin: str) -> None:
    s = config.load("paper", [f'controller.nominal_model="{nominal}"',
                              f'controller.compensation="{comp}"',
                              f'controller.adaptation="{adapt}"',
                              f'controller.kinematics="{kin}"', "simulation.T=12.0"])  # fmt: skip
    r = engine.simulate(s)
    assert np.all(np.isfinite(r.x)) and np.all(np.isfinite(r.y))
    pos_err = np.hypot(r.signal("e_x"), r.signal("e_y"))
    assert pos_err[-1] < 0.1, (nominal, comp, adapt, kin)


def test_controller_friction_tanh_runs() -> None:
    s = config.load("paper", ['controller.friction="tanh"', "simulation.T=5.0"])
    assert np.all(np.isfinite(engine.simulate(s).x))


def test_lyapunov_check_reports_consistent_numbers() -> None:
    s = config.load("paper")
    r = paper_run()
    check = analysis.lyapunov_check(s, r)
    lyap = check.summary
    b0, b1 = np.array(lyap["bounds"]["b0"]), np.array(lyap["bounds"]["b1"])
    rho, eta_abs = np.abs(r.y[:, 4:6]), np.abs(r.x[:, 6:8])
    assert np.all(rho <= b0 + eta_abs * b1 + 1e-9)  # the bounds satisfy (22) over the run
    V = check.V
    S, bh = r.y[:, 2:4], r.x[:, 10:14]
    bb = bh - np.concatenate([b0, b1])
    expected = (
        0.5 * (S**2).sum(1)
        + 0.5 * 22 * (bb[:, :2] ** 2).sum(1)
        + 0.5 * 22 * (bb[:, 2:] ** 2).sum(1)
    )
    np.testing.assert_allclose(V, expected, rtol=1e-12)
    assert 0.0 <= lyap["share_V_dot_nonpositive"] <= 1.0


def test_command_writes_results(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert main(["--out", str(out), "--set", "simulation.T=12"]) == 0
    names = {p.name for p in out.iterdir()}
    figures = {"fig3_velocity.png", "fig4_angular_velocity.png", "fig5_pose.png", "fig6_path.png",
               "fig7_torque.png", "fig8_sliding_surface.png", "lyapunov.png"}  # fmt: skip
    assert figures | {"timeseries.csv", "timeseries.h5", "summary.json"} <= names
    for f in figures:
        data = (out / f).read_bytes()
        assert (
            data.startswith(PNG_MAGIC)
            and b"IHDR" in data[:32]
            and data.rstrip().endswith(b"IEND\xaeB`\x82")
        ), f
    summary = json.loads((out / "summary.json").read_text())
    assert {"scenario", "metrics", "lyapunov", "tool_versions", "generated_inputs_sha256"} <= set(
        summary
    )
    assert summary["scenario"]["simulation"]["T"] == 12.0
    series = outputs.load_timeseries(out)
    for key in ("t", "X", "tau_left", "S_1", "b0_hat1", "rho_1", "V", "V_dot", "e_z1"):
        assert series[key].shape == (12001,), key
    csv_head = (out / "timeseries.csv").read_text().splitlines()[0]
    assert csv_head.startswith("t,X,Y,theta")
    assert "scenario paper" in capsys.readouterr().out
