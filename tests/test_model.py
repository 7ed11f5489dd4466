"""The symbolic plant: constraint, projection, dissipation, and agreement with hand formulas."""

from __future__ import annotations

import numpy as np
import sympy as sp
from hypothesis import given
from hypothesis import strategies as st

import hand
from conftest import numeric
from ssmr_codegen import model as mdl
from ssmr_codegen import printed_model
from ssmr_codegen.paper import model_checks

finite = st.floats(-3.0, 3.0, allow_nan=False, allow_subnormal=False)
angle = st.floats(-np.pi, np.pi)
frac = st.floats(0.02, 0.98)
kin = mdl.kinematics()


def _robot_values(robot: np.ndarray) -> dict[sp.Symbol, float]:
    a, b, c, r, m, I, g = robot[:7]
    return {mdl.a: a, mdl.b: b, mdl.c: c, mdl.r: r, mdl.m: m, mdl.I: I, mdl.g: g}


def test_constraint_annihilates_S() -> None:
    assert sp.simplify(kin.S.T * kin.A.T) == sp.zeros(2, 1)


def test_S_maps_eta_to_admissible_velocities() -> None:
    # q_dot = S eta satisfies A q_dot = 0 and has longitudinal body velocity v
    q_dot = kin.S * mdl.eta
    assert sp.simplify((kin.A * q_dot)[0]) == 0
    body_v = sp.cos(mdl.theta) * q_dot[0] + sp.sin(mdl.theta) * q_dot[1]
    assert sp.simplify(body_v - mdl.v) == 0


def test_plant_model_is_the_reduced_model_in_the_plants_mass_and_inertia() -> None:
    """The true plant substitutes m_plant, I_plant for m, I everywhere (inertia, Coriolis,
    wheel loads) and is otherwise the derived model; the orders of its sums and products
    are those of the model in m, I (so the generated operations are too)."""
    for kind in ("sign", "generic"):
        red, plant = mdl.reduced_model(kind), mdl.plant_model(kind)
        back = {mdl.m_plant: mdl.m, mdl.I_plant: mdl.I}
        for name in ("M_t", "C_t", "R_t", "B_t", "tau_d_t"):
            got, want = getattr(plant, name), getattr(red, name)
            assert not got.free_symbols & {mdl.m, mdl.I}, name
            assert got.xreplace(back) == want, name
            # the same tree, argument for argument: the renamed symbols sort where m, I do
            renamed = sp.srepr(got).replace("'m_plant'", "'m'").replace("'I_plant'", "'I'")
            assert renamed == sp.srepr(want), name
    assert mdl.plant_model().R_t.has(mdl.m_plant)  # the wheel loads carry the true mass


def test_reduced_inertia_symmetric_positive_definite_symbolically() -> None:
    M = mdl.reduced_model().M_t
    assert M == M.T
    # leading principal minors with m, I > 0 and real x_icr
    assert M[0, 0].is_positive
    assert sp.factor(M.det()).is_positive


@given(frac)
def test_reduced_inertia_pd_over_icr_range(s: float) -> None:
    a, b = hand.PAPER_ROBOT[0], hand.PAPER_ROBOT[1]
    x_icr = -a + s * (a + b)
    f = numeric(mdl.reduced_model().M_t)
    M = f(_robot_values(hand.PAPER_ROBOT) | {mdl.x_icr: x_icr})
    np.testing.assert_allclose(M, M.T)
    assert np.all(np.linalg.eigvalsh(M) > 0)


_power = {k: numeric(mdl.resistive_power(mdl.reduced_model(k))) for k in mdl.FRICTION_KINDS}


@given(
    finite,
    finite,
    frac,
    st.floats(0.0, 1.0),
    st.floats(0.0, 1.0),
    st.sampled_from(mdl.FRICTION_KINDS),
)
def test_friction_only_dissipates(v, w, s, mu_x, mu_y, kind) -> None:
    a, b = hand.PAPER_ROBOT[0], hand.PAPER_ROBOT[1]
    vals = _robot_values(hand.PAPER_ROBOT) | {
        mdl.v: v, mdl.omega: w, mdl.x_icr: -a + s * (a + b), mdl.mu_x: mu_x, mdl.mu_y: mu_y,
        mdl.eps: 0.05,
    }  # fmt: skip
    assert float(_power[kind](vals)) >= -1e-9


def test_printed_friction_can_inject_power() -> None:
    # the finding reported for (9.R)/(12): the printed R~ is not dissipative
    assert model_checks.printed_power_minimum()["power_W"] < 0


_wheel = numeric(kin.wheel_velocities)
_S = numeric(kin.S)
_S_dot = numeric(kin.S_dot)
_red = {k: mdl.reduced_model(k) for k in mdl.FRICTION_KINDS}
_R = {k: numeric(_red[k].R_t) for k in mdl.FRICTION_KINDS}
_C = numeric(_red["sign"].C_t)
_B = numeric(_red["sign"].B_t)
_R_in = numeric(mdl.dynamics("sign").R)
_R_printed = numeric(printed_model.printed_R_tilde())


@given(finite, finite, angle, frac, finite, st.sampled_from(mdl.FRICTION_KINDS))
def test_derived_model_matches_hand_formulas(v, w, theta, s, x_icr_dot, kind) -> None:
    robot = hand.PAPER_ROBOT
    a, b, c = robot[:3]
    x_icr = -a + s * (a + b)
    mu_x, mu_y, eps = 0.2, 0.4, 0.05
    vals = _robot_values(robot) | {
        mdl.v: v, mdl.omega: w, mdl.theta: theta, mdl.x_icr: x_icr,
        mdl.x_icr_dot: x_icr_dot, mdl.mu_x: mu_x, mdl.mu_y: mu_y, mdl.eps: eps,
    }  # fmt: skip
    mode = 0.0 if kind == "sign" else 1.0
    np.testing.assert_allclose(
        _wheel(vals), hand.wheel_velocities(v, w, x_icr, a, b, c), atol=1e-12
    )
    np.testing.assert_allclose(_S(vals), hand.S_matrix(theta, x_icr), atol=1e-12)
    np.testing.assert_allclose(
        _S_dot(vals), hand.S_dot_matrix(theta, w, x_icr, x_icr_dot), atol=1e-12
    )
    np.testing.assert_allclose(_C(vals), hand.C_tilde(w, x_icr, x_icr_dot, robot), atol=1e-9)
    np.testing.assert_allclose(_B(vals), hand.B_tilde(robot), atol=1e-12)
    np.testing.assert_allclose(
        _R[kind](vals).ravel(), hand.R_tilde(v, w, x_icr, robot, mu_x, mu_y, mode, eps), atol=1e-9
    )
    if kind == "sign":
        np.testing.assert_allclose(
            _R_in(vals).ravel(), hand.R_inertial(v, w, theta, x_icr, robot, mu_x, mu_y), atol=1e-9
        )
        np.testing.assert_allclose(
            _R_printed(vals).ravel(),
            hand.printed_R_tilde(v, w, theta, x_icr, robot, mu_x, mu_y),
            atol=1e-9,
        )


def test_model_verdicts() -> None:
    verdicts = {c.key: c.verdict for c in model_checks.model_comparisons()}
    assert set(verdicts) == {"1", "3", "5", "9.M", "9.C", "9.R", "9.B", "10", "11", "12"}
    assert verdicts["12"] == "differs" and verdicts["9.R"] == "differs"
    assert all(verdicts[k] == "matches" for k in ("1", "3", "5", "9.M", "9.C", "9.B", "10", "11"))
