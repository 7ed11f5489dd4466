"""The robust kinematic loop: the derived stability conditions, the X_ICR estimator, the
command filter and the traction limit, in closed loop on the paper's constrained plant."""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from ssmr_codegen import control as ctl
from ssmr_codegen import layout
from ssmr_codegen.paper import control_checks as cc
from ssmr_codegen.runtime import config, engine

ROOT = Path(__file__).resolve().parents[1]
#: the true X_ICR at +0.34 m while the nominal stays -0.18 m
MISMATCH = 'uncertainty.delta_x_icr="0.52"'
CONSTRAINED = 'plant.model="constrained"'


@cache
def run(name: str, *overrides: str) -> engine.Result:
    # robust.toml runs on the slip plant; this file checks the loop on the paper's plant
    return engine.simulate(config.load(name, [CONSTRAINED, *overrides]))


def rms_after(r: engine.Result, t0: float = 15.0) -> float:
    e = np.hypot(r.signal("e_x"), r.signal("e_y"))
    return float(np.sqrt(np.mean(e[r.t >= t0] ** 2)))


def state(r: engine.Result, name: str) -> np.ndarray:
    return r.x[:, layout.STATE.index(name)]


# --- the derived conditions ---------------------------------------------------------------------
def test_zero_dynamics_need_the_point_ahead_of_the_no_slip_point() -> None:
    zd = cc.zero_dynamics()
    assert zd["stable_set"] == sp.Interval.open(0, sp.oo)  # d - X_ICR > 0 for v_ref > 0
    # the internal dynamics evaluated independently: e_theta_dot at a point, d ahead / behind
    f = sp.lambdify((cc.lead, ctl.v_ref, ctl.omega_ref, ctl.e_theta), zd["e_theta_dot"])
    for delta, stable in ((0.2, True), (-0.2, False)):
        slope = (f(delta, 0.5, 0.0, 1e-6) - f(delta, 0.5, 0.0, -1e-6)) / 2e-6
        assert (slope < 0) == stable
        assert slope == pytest.approx(-0.5 / delta, rel=1e-6)


def test_the_law_on_a_point_tolerates_k_theta_over_k_y_behind_it() -> None:
    kl = cc.kanayama_linearisation()
    assert sp.simplify(kl["critical"] + ctl.k_theta / ctl.k_y) == 0
    # the paper's gains: eigenvalues of the linearisation either side of -k_theta/k_y
    A = sp.lambdify((cc.lead, ctl.v_ref, ctl.k_x, ctl.k_y, ctl.k_theta), kl["A"])
    crit = -2.5 / 20.5
    for delta, stable in ((crit + 0.01, True), (crit - 0.01, False), (-0.34, False)):
        eig = np.linalg.eigvals(np.array(A(delta, 0.5, 1.5, 20.5, 2.5), dtype=float))
        assert (eig.real.max() < 0) == stable


def test_estimator_lyapunov_rate_is_minus_L_times_the_observer_error() -> None:
    V_dot, claim = cc.estimator_lyapunov_rate()
    assert sp.simplify(V_dot - claim) == 0


def test_verdicts_record_the_robust_checks() -> None:
    verdicts = json.loads((ROOT / "derivations" / "verdicts.json").read_text())
    for key in ("point.zero_dynamics", "point.kanayama_condition", "icr_estimator.lyapunov"):
        assert verdicts[key]["verdict"] == "matches", key
        assert verdicts[key]["method"] == "symbolic"
    assert "Interval.open(0, oo)" in verdicts["point.zero_dynamics"]["note"]
    assert "The robust kinematic loop" in (ROOT / "derivations" / "control.md").read_text()


# --- the tracked point ---------------------------------------------------------------------------
def test_point_at_zero_and_at_x_icr0_are_com_and_icr_point() -> None:
    for word, d in (("com", "0.0"), ("icr_point", "-0.18")):
        ref = run("paper", f"controller.kinematics={word}")
        pt = run("paper", "controller.kinematics=point", f"controller.point_x={d}")
        np.testing.assert_allclose(pt.signal("e_x"), ref.signal("e_x"), atol=1e-9)
        np.testing.assert_allclose(pt.signal("e_y"), ref.signal("e_y"), atol=1e-9)


def test_a_fixed_point_ahead_of_the_true_icr_is_stable_one_behind_is_not() -> None:
    # true X_ICR = 0.34: d = 0.45 leads it, com (d = 0) trails it by more than k_theta/k_y
    ahead = run("corrected", MISMATCH, "controller.kinematics=point", "controller.point_x=0.45")
    behind = run("corrected", MISMATCH, "controller.kinematics=point", "controller.point_x=0.0")
    assert rms_after(ahead) < 0.01
    assert rms_after(behind) > 0.1


# --- the estimator in closed loop ---------------------------------------------------------------
def test_robust_design_tracks_with_the_true_icr_far_from_the_nominal() -> None:
    """The target case: today's designs give 0.31 m (com) and 0.49 m (icr_point) RMS."""
    assert rms_after(run("corrected", MISMATCH)) > 0.3
    r = run("robust", MISMATCH)
    assert rms_after(r) <= 0.010
    x_hat = state(r, "x_icr_hat")
    assert np.all(np.abs(x_hat[r.t >= 10.0] - 0.34) <= 0.03)
    assert abs(x_hat[-1] - 0.34) < 1e-3


def test_robust_design_costs_at_most_2_mm_on_the_paper_scenario() -> None:
    assert rms_after(run("robust")) <= rms_after(run("corrected")) + 0.002


def test_robust_design_with_realistic_sensors_and_actuators() -> None:
    for extra in ((), (MISMATCH,)):
        r = run("robust_realistic", *extra)
        assert np.all(np.isfinite(r.x))
        assert rms_after(r) <= 0.030


def test_estimate_is_frozen_on_a_straight_line() -> None:
    """omega = 0 carries no information on X_ICR: the compiled estimator neither learns nor
    drifts there, whatever the observer error; with omega != 0 it moves."""
    from ssmr_codegen import build

    f = build.load().controller_function()
    s = config.load("robust", [CONSTRAINED])
    p = s.params()
    parts = [
        p[layout.PARAMS_BLOCK.slice(*b.names)]
        for b in (
            layout.ROBOT_BLOCK,
            layout.NOMINAL_BLOCK,
            layout.GAINS_BLOCK,
            layout.OPTIONS_BLOCK,
        )
    ]
    k = layout.CONTROLLER_STATES.index("x_icr_hat")
    rng = np.random.default_rng(3)
    for _ in range(20):
        q, q_ref = rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3)
        xc = rng.uniform(-0.3, 0.3, len(layout.CONTROLLER_STATES))
        ref = np.array([0.5, 0.0, 0.0, 0.0])
        for omega, moves in ((0.0, False), (0.3, True)):
            eta = np.array([0.4, omega])
            xc_dot = f(q, eta, q_ref, ref, xc, *parts)[1]
            assert (xc_dot[k] != 0.0) == moves


# --- the command filter and the traction limit -----------------------------------------------
def test_command_filter_bounds_commands_their_rates_and_the_start_torque() -> None:
    s = config.load("robust", [CONSTRAINED])
    c = s.controller
    r = run("robust")
    v_c, w_c = r.signal("v_c"), r.signal("omega_c")
    assert np.abs(v_c).max() <= c.v_c_max + 1e-12
    assert np.abs(w_c).max() <= c.omega_c_max + 1e-12
    dt = s.simulation.dt
    assert np.abs(np.diff(v_c)).max() / dt <= c.v_c_rate_max * (1 + 1e-6)
    assert np.abs(np.diff(w_c)).max() / dt <= c.omega_c_rate_max * (1 + 1e-6)
    tau = max(np.abs(r.signal("tau_left")).max(), np.abs(r.signal("tau_right")).max())
    unfiltered = run("robust", "controller.command_filter=off")
    tau_off = np.abs(unfiltered.signal("tau_left")).max()
    assert tau < 200.0 < 1000.0 < tau_off


def test_traction_limit_caps_the_sampled_step() -> None:
    s = config.load("robust_realistic", ["actuator.mu_traction=0.5"])
    limit = 0.5 * s.robot.m * s.robot.g * s.robot.r / 2
    assert s.actuator.limit(s.robot) == pytest.approx(limit)
    r = run("robust_realistic", "actuator.mu_traction=0.5")
    tau = np.concatenate([r.signal("tau_left"), r.signal("tau_right")])
    assert np.abs(tau).max() <= limit * (1 + 1e-12)
    assert np.abs(tau).max() > 0.99 * limit  # it binds at the start
    assert np.all(np.isfinite(r.x))


def test_new_options_default_to_todays_behaviour() -> None:
    p = config.load("paper").params()
    P = layout.PARAMS
    assert p[P.index("command_filter")] == 0.0
    assert p[P.index("kinematics")] == 0.0
    x0 = config.load("paper").initial_state()
    S = layout.STATE
    assert x0[S.index("x_icr_hat")] == -0.18
    assert list(x0[[S.index("X_hat"), S.index("Y_hat")]]) == [2.0, 1.0]
    assert (
        config.load("paper").actuator.limit(config.load("paper").robot)
        == config.load("paper").actuator.tau_max
    )


def test_spec_tracked_point_follows_every_kinematics() -> None:
    """Spec.point_x (the metrics' and exporters' one tracked-point offset): 0, X_ICR0,
    point_x, and the X_ICR estimate's start for icr_estimate."""
    from ssmr_codegen.spec import Spec

    def x(*sets: str) -> float:
        return Spec.of(config.load("paper", list(sets))).point_x

    x0 = config.load("paper").nominal.x_icr0
    assert x() == 0.0
    assert x('controller.kinematics="icr_point"') == x0
    assert x('controller.kinematics="point"', "controller.point_x=0.12") == 0.12
    assert x('controller.kinematics="icr_estimate"') == x0
    est = ('controller.kinematics="icr_estimate"', "initial.x_icr_hat=0.05")
    assert x(*est) == 0.05
