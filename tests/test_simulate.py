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
    # measured: 12.58 mm at most after 10 s, 8.80 mm at the end (the structural offset)
    assert 0.012 < pos_err[after].max() < 0.013
    assert pos_err[-1] == pytest.approx(8.80e-3, abs=0.02e-3)
    S = np.stack([r.signal("S_1"), r.signal("S_2")], axis=1)
    # measured: |S| <= [0.0037, 0.0229] after 10 s; the reaching tolerance is 0.05
    assert np.all(np.abs(S[after]).max(axis=0) < [0.005, 0.03])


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
    # the |sin(pi t / 4)| reading varies in time inside the windows
    mu_x = r.w[:, layout.EXOGENOUS.index("mu_x")]
    assert np.ptp(mu_x[r.t >= 10]) > 0.1
    # ... and moves the robot: 2.36 mm apart from the paper run at most (measured)
    dX = np.abs(r.x[:, layout.STATE.index("X")] - paper_run().x[:, layout.STATE.index("X")])
    assert 1e-3 < dX.max() < 5e-3


OPTION_RUNS = list(
    itertools.product(
        # point and icr_estimate: tests/test_robust.py
        layout.NOMINAL_MODELS,
        layout.COMPENSATIONS,
        layout.ADAPTATIONS,
        ("com", "icr_point"),
    )
)


@cache
def option_run(nominal: str, comp: str, adapt: str, kin: str) -> engine.Result:
    s = config.load("paper", [f'controller.nominal_model="{nominal}"',
                              f'controller.compensation="{comp}"',
                              f'controller.adaptation="{adapt}"',
                              f'controller.kinematics="{kin}"', "simulation.T=12.0"])  # fmt: skip
    return engine.simulate(s)


#: final position error (m) after 12 s, measured, by (kinematics, nominal model): the tracked
#: point and the nominal model decide it; compensation and adaptation move it < 0.01 mm
FINAL_ERROR = {
    ("com", "derived"): 8.791e-3,
    ("com", "as_printed"): 8.895e-3,
    ("icr_point", "derived"): 0.200e-3,
    ("icr_point", "as_printed"): 1.049e-3,
}


@pytest.mark.parametrize("nominal,comp,adapt,kin", OPTION_RUNS)
def test_each_controller_option_runs(nominal: str, comp: str, adapt: str, kin: str) -> None:
    r = option_run(nominal, comp, adapt, kin)
    pos_err = np.hypot(r.signal("e_x"), r.signal("e_y"))
    assert pos_err[-1] == pytest.approx(FINAL_ERROR[(kin, nominal)], abs=0.01e-3)
    # every option word changes the run: it differs from the run with that word at default
    default = {"nominal": "derived", "comp": "as_printed", "adapt": "as_printed", "kin": "com"}
    chosen = {"nominal": nominal, "comp": comp, "adapt": adapt, "kin": kin}
    for key, word in chosen.items():
        if word != default[key]:
            other = option_run(**(chosen | {key: default[key]}))
            assert np.abs(r.y - other.y).max() > 1e-9, (key, word)


def test_sign_compensation_raises_chattering_tenfold() -> None:
    """TV(tau)/T (chattering index): 91.5, 95.7 N m/s as printed; 976, 980 with sgn(S)
    (measured); the saturation boundary layer keeps the printed level."""

    def chattering(comp: str) -> np.ndarray:
        s = config.load("paper", [f'controller.compensation="{comp}"'])
        return np.array(analysis.metrics(s, engine.simulate(s))["chattering_index_Nm_per_s"])

    printed, sign, sat = chattering("as_printed"), chattering("sign"), chattering("saturation")
    np.testing.assert_allclose(printed, [91.5, 95.7], rtol=0.01)
    assert np.all((sign / printed > 9.0) & (sign / printed < 12.0))
    np.testing.assert_allclose(sat, printed, rtol=0.01)


def test_controller_friction_tanh_runs() -> None:
    base = config.load("paper", ["simulation.T=5.0"])
    s = config.load("paper", ['controller.friction="tanh"', "simulation.T=5.0"])
    a, b = engine.simulate(base), engine.simulate(s)
    assert s.params()[layout.PARAMS.index("friction")] == 1.0
    assert np.abs(a.y - b.y).max() > 1e-6  # the controller's friction model changed


def test_lyapunov_check_reports_consistent_numbers() -> None:
    s = config.load("paper")
    r = paper_run()
    check = analysis.lyapunov_check(s, r)
    lyap = check.summary
    b0, b1 = np.array(lyap["bounds"]["b0"]), np.array(lyap["bounds"]["b1"])
    # (22) on M0^-1 rho, the quantity b_hat estimates (m/s^2, rad/s^2)
    m0 = np.array([s.robot.m, s.robot.I + s.robot.m * s.nominal.x_icr0**2])
    rho = np.abs(np.stack([r.signal("rho_1"), r.signal("rho_2")], axis=1)) / m0
    eta_abs = np.abs(np.stack([r.state("v"), r.state("omega")], axis=1))
    assert np.all(rho <= b0 + eta_abs * b1 + 1e-9)  # the bounds satisfy (22) over the run
    V = check.V
    S = np.stack([r.signal("S_1"), r.signal("S_2")], axis=1)
    bh = np.stack([r.state(n) for n in ("b0_hat1", "b0_hat2", "b1_hat1", "b1_hat2")], axis=1)
    bb = bh - np.concatenate([b0, b1])
    expected = (
        0.5 * (S**2).sum(1)
        + 0.5 * 22 * (bb[:, :2] ** 2).sum(1)
        + 0.5 * 22 * (bb[:, 2:] ** 2).sum(1)
    )
    np.testing.assert_allclose(V, expected, rtol=1e-12)
    # the share is the fraction of samples with V_dot <= 0; measured: all but 10 (the start)
    assert lyap["share_V_dot_nonpositive"] == float(np.mean(check.V_dot <= 0)) == 1 - 10 / 50001
    assert lyap["verdict"]["samples_V_dot_positive"] == 10 and not lyap["verdict"]["holds"]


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


@pytest.mark.parametrize("name", ["paper", "paper_sampled"])
def test_kept_run_writes_what_the_streamed_second_pass_writes(
    name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A run that fits in memory is not run a second time; its files are the same bytes."""
    import h5py

    from ssmr_codegen import runner

    args = ["--config", name, "--set", "simulation.T=2.5", "--set", "output.every=3"]
    kept, streamed = tmp_path / "kept", tmp_path / "streamed"
    runs: list[int] = []
    real_run = engine.run

    def counted(*a: object, **k: object) -> engine.RunInfo:
        runs.append(1)
        return real_run(*a, **k)  # type: ignore[arg-type]

    monkeypatch.setattr(engine, "run", counted)
    assert main([*args, "--out", str(kept)]) == 0
    assert len(runs) == 1
    monkeypatch.setattr(runner, "KEEP_BYTES", 0)
    assert main([*args, "--out", str(streamed)]) == 0
    assert len(runs) == 3
    names = sorted(p.name for p in kept.iterdir())
    assert names == sorted(p.name for p in streamed.iterdir())
    csv = outputs.SERIES_CSV
    assert (kept / csv).read_bytes() == (streamed / csv).read_bytes()
    with h5py.File(kept / outputs.SERIES_HDF5) as a, h5py.File(streamed / outputs.SERIES_HDF5) as b:
        assert list(a) == list(b)
        for k in a:
            np.testing.assert_array_equal(a[k][:], b[k][:])
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in (kept, streamed))
    for sm in (sa, sb):
        del sm["timings_s"]
    assert sa == sb
