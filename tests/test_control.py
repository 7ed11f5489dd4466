"""The symbolic control law: agreement with a NumPy transcription, the closed-loop identity,
nonsingularity, and where V_dot is (and is not) provably non-positive."""

from __future__ import annotations

import itertools

import numpy as np
import sympy as sp
from hypothesis import given
from hypothesis import strategies as st

import hand
from conftest import numeric
from ssmr_codegen import control as ctl
from ssmr_codegen import layout
from ssmr_codegen import model as mdl
from ssmr_codegen.codegen import functions
from ssmr_codegen.controllers.ntsmc import law as nt
from ssmr_codegen.paper import control_checks
from ssmr_codegen.paper.compare import simplify_nonsmooth

finite = st.floats(-2.0, 2.0, allow_nan=False, allow_subnormal=False)
vec2 = st.tuples(finite, finite)
#: (nominal_model, compensation, adaptation, friction, kinematics)
OPTION_GRID = list(itertools.product((0, 1), (0, 1, 2), (0, 1, 2), (0, 1), (0, 1)))


def _options(opts: tuple[int, ...], eps: float = 0.05) -> tuple[float, ...]:
    """The packed options (layout.OPTIONS) from an OPTION_GRID entry."""
    return (*opts[:4], eps, *opts[4:])


# every option selectable, exactly as the code generator assembles it
CONTROLLER = nt.assemble(ctl.selectable_nominal())
FIELDS = ("tau", "e_z_dot", "b0_hat_dot", "b1_hat_dot", "S", "z_c_dot", "z_c_ddot", "e")
COMPILED = {f: numeric(getattr(CONTROLLER, f)) for f in FIELDS}


def values(q, eta, q_ref, ref, e_z, b0h, b1h, options, gains=hand.PAPER_GAINS) -> dict:
    """{symbol: value}, each symbol found by its layout name (functions.block_symbols)."""
    options = (*options, 0.0) if len(options) == len(layout.OPTIONS) - 11 else options
    # the robust loop's entries at their defaults (kinematics com: unused, filter off)
    tail = (0.0, 0.05, 4.0, 5.0, 0.0, 20.0, 1e6, 1e6, 1e6, 1e6)
    options = (*options, *tail[len(options) - 6 :]) if len(options) < len(tail) + 6 else options
    blocks = {layout.ROBOT_BLOCK: hand.PAPER_ROBOT, layout.NOMINAL_BLOCK: hand.PAPER_NOMINAL,
              layout.GAINS_BLOCK: gains, layout.OPTIONS_BLOCK: options}  # fmt: skip
    out = {}
    for block, vals in blocks.items():
        out |= dict(zip(functions.block_symbols(block), vals, strict=True))
    S = layout.STATE_BLOCK
    state = {
        ("X", "Y", "theta"): q,
        ("v", "omega"): eta,
        ("X_ref", "Y_ref", "theta_ref"): q_ref,
        ("e_z1", "e_z2"): e_z,
        ("b0_hat1", "b0_hat2"): b0h,
        ("b1_hat1", "b1_hat2"): b1h,
        ("X_hat", "Y_hat", "x_icr_hat"): (q[0], q[1], hand.PAPER_NOMINAL[2]),
        ("v_cf", "omega_cf"): eta,
    }
    for names, vals in state.items():
        out |= dict(zip(functions.block_symbols(S, *names), vals, strict=True))
    ref_names = ("v_ref", "omega_ref", "v_ref_dot", "omega_ref_dot")
    out |= dict(zip(functions.block_symbols(layout.EXOGENOUS_BLOCK, *ref_names), ref, strict=True))
    return out


@given(
    st.tuples(finite, finite, st.floats(-np.pi, np.pi)), vec2,
    st.tuples(finite, finite, st.floats(-np.pi, np.pi)),
    st.tuples(st.floats(0.0, 1.0), st.floats(-0.5, 0.5), finite, finite),
    vec2, st.tuples(st.floats(0, 2), st.floats(0, 2)), st.tuples(st.floats(0, 2), st.floats(0, 2)),
    st.sampled_from(OPTION_GRID),
)  # fmt: skip
def test_law_matches_numpy_transcription(q, eta, q_ref, ref, e_z, b0h, b1h, opts) -> None:
    options = _options(opts)
    vals = values(q, eta, q_ref, ref, e_z, b0h, b1h, options)
    expected = hand.controller(q, eta, q_ref, ref, e_z, b0h, b1h, hand.PAPER_ROBOT,
                               hand.PAPER_NOMINAL, hand.PAPER_GAINS, options)  # fmt: skip
    for f in FIELDS:
        got = COMPILED[f](vals).ravel()
        np.testing.assert_allclose(got, expected[f], rtol=1e-9, atol=1e-9, err_msg=f)


def test_closed_loop_surface_rate_is_the_reaching_law() -> None:
    # With the law applied and rho = 0:
    # S_dot = gamma |e_z_dot|^(gamma-1) [-k1 S - k2 |S|^sigma sgn(S) - compensation]
    nominal = ctl.nominal_model("sign")
    for name, comp in nt.compensation(nt.sliding_surface()).items():
        law = nt.torque_law(nominal, comp)
        S_dot = nt.closed_loop_surface_rate(nominal, law).xreplace({ctl.rho[0]: 0, ctl.rho[1]: 0})
        diff = (S_dot - nt.reaching_dynamics(comp)).applyfunc(simplify_nonsmooth)
        assert diff == sp.zeros(2, 1), name


def _fractional_powers_are_safe(expr: sp.Basic) -> bool:
    """Every non-integer power has a base that cannot be negative and, if that base can
    vanish, a positive exponent: nothing divides by a quantity that vanishes on S = 0."""
    for p in expr.atoms(sp.Pow):
        if p.exp.is_Integer:
            if p.exp < 0 and p.base.free_symbols & set(ctl.e_z_dot_sym):
                return False
            continue
        if not (isinstance(p.base, sp.Abs) or p.base.is_positive):
            return False
    return True


def test_law_has_no_singular_powers() -> None:
    law = nt.torque_law(ctl.nominal_model("sign"))
    for expr in (*law.u_eq, *law.u_r):
        assert _fractional_powers_are_safe(expr)
    # the raw solution of S_dot = 0 does divide by |e_z_dot|^(gamma-1)
    assert any(
        p.base == sp.Abs(ctl.e_z_dot_sym[0]) and (p.exp - (1 - nt.gamma[0])) == 0
        for p in law.u_eq_raw[0].atoms(sp.Pow)
    )


@given(st.sampled_from(OPTION_GRID))
def test_torque_finite_where_the_surface_is_singular(opts) -> None:
    options = _options(opts)
    # choose q_ref so that e = 0, eta = z_c_dot: e_z_dot = 0, e_z = 0 so S = 0, and eta = 0;
    # q_ref is the tracked point: the centre of mass, or P at X_ICR0 along the heading
    d = hand.PAPER_NOMINAL[2] if opts[4] else 0.0
    q_ref = (1.0 + d * np.cos(0.3), 2.0 + d * np.sin(0.3), 0.3)
    for eta, ref in (((0.0, 0.0), (0.0, 0.0, 0.0, 0.0)), ((0.5, 0.2), (0.5, 0.2, 0.0, 0.0))):
        vals = values((1.0, 2.0, 0.3), eta, q_ref, ref, (0.0, 0.0), (0.3, 0.1),
                      (0.2, 0.1), options)  # fmt: skip
        assert np.allclose(COMPILED["e_z_dot"](vals).ravel(), 0.0)
        assert np.allclose(COMPILED["S"](vals).ravel(), 0.0)
        tau = COMPILED["tau"](vals).ravel()
        assert np.all(np.isfinite(tau))
        for f in ("b0_hat_dot", "b1_hat_dot"):
            assert np.all(np.isfinite(COMPILED[f](vals)))


def _vdot_closed_loop(comp_name: str) -> tuple[sp.Expr, sp.Matrix]:
    """True V_dot along the closed loop with (38)-(41); M0^-1 rho written as theta*bound."""
    nominal = ctl.nominal_model("sign")
    S = nt.sliding_surface()
    comp = nt.compensation(S)[nt.Compensation.from_label(comp_name)]
    law = nt.torque_law(nominal, comp)
    S_dot = nt.closed_loop_surface_rate(nominal, law)
    d0, d1 = nt.derived_adaptive_laws()
    theta = sp.Matrix(sp.symbols("theta_1 theta_2", real=True))
    bound = sp.Matrix([nt.b0[i] + sp.Abs((mdl.v, mdl.omega)[i]) * nt.b1[i] for i in range(2)])
    m0_rho = sp.Matrix([theta[i] * bound[i] for i in range(2)])
    rho_of = nominal.M0 * m0_rho
    V_dot = (
        nt.lyapunov_rate()
        .xreplace(
            dict(zip(nt.S_sym, S, strict=True))
            | dict(zip(nt.S_dot_sym, S_dot, strict=True))
            | dict(zip(nt.b0_hat_dot_sym, d0, strict=True))
            | dict(zip(nt.b1_hat_dot_sym, d1, strict=True))
        )
        .xreplace(dict(zip(ctl.rho, rho_of, strict=True)))
    )
    return V_dot, theta


def test_vdot_nonpositive_with_sign_compensation_identity() -> None:
    # V_dot = sum g_i [-k1 S^2 - k2 |S|^(1+sigma)] + sum g_i bound_i (S_i theta_i - |S_i|)
    V_dot, theta = _vdot_closed_loop("sign")
    S = nt.sliding_surface()
    expected = sp.S.Zero
    for i in range(2):
        g_i = nt.gamma[i] * sp.Abs(ctl.e_z_dot_sym[i]) ** (nt.gamma[i] - 1)
        bound_i = nt.b0[i] + sp.Abs((mdl.v, mdl.omega)[i]) * nt.b1[i]
        expected += g_i * (
            -nt.k1[i] * S[i] ** 2
            - nt.k2[i] * S[i] * sp.Abs(S[i]) ** nt.sigma[i] * sp.sign(S[i])
            + bound_i * (S[i] * theta[i] - sp.Abs(S[i]))
        )
    f = numeric(V_dot - expected)
    g = numeric(expected)
    rng = np.random.default_rng(1)
    for _ in range(200):
        vals = {s: rng.uniform(-2, 2) for s in (V_dot - expected).free_symbols}
        vals |= {s: rng.uniform(0.1, 2) for s in (V_dot - expected).free_symbols if s.is_positive}
        vals |= {nt.gamma[0]: rng.uniform(1.05, 1.95), nt.gamma[1]: rng.uniform(1.05, 1.95)}
        vals |= {nt.sigma[0]: rng.uniform(0.05, 0.95), nt.sigma[1]: rng.uniform(0.05, 0.95)}
        vals |= {theta[0]: rng.uniform(-1, 1), theta[1]: rng.uniform(-1, 1)}
        assert abs(float(f(vals))) < 1e-8 * (1 + abs(float(g(vals))))
        assert float(g(vals)) <= 1e-12  # the bound holds, so V_dot <= 0


def test_vdot_can_be_positive_with_printed_compensation() -> None:
    V_dot, theta = _vdot_closed_loop("as_printed")
    f = numeric(V_dot)
    # S_1 slightly negative (e_z1 = -0.1), a large estimate b0_hat1 = 10 > b_01, and the
    # uncertainty inside its bound (theta = 0): the fixed-sign compensation pushes S_1 away
    base = values((0, 0, 0), (0.4, 0.1), (0, 0, 0), (0.5, 0.2, 0, 0), (-0.1, 0.0), (10.0, 0.0),
                  (1.0, 0.0), (0, 0, 0, 0, 0.05))  # fmt: skip
    vals = {s: base.get(s, 0.0) for s in V_dot.free_symbols}
    vals |= {ctl.e_z_dot_sym[0]: 0.3, ctl.e_z_dot_sym[1]: 0.1, theta[0]: 0.0, theta[1]: 0.0}
    vals |= {nt.b0[0]: 0.5, nt.b0[1]: 0.5, nt.b1[0]: 0.1, nt.b1[1]: 0.1}
    assert float(f(vals)) > 0


def test_control_verdicts() -> None:
    verdicts = {c.key: c.verdict for c in control_checks.control_comparisons()}
    for key in ("16", "31", "33", "48", "13"):
        assert verdicts[key] == "differs", key
    for key in ("17", "18", "24", "25", "28", "29", "30", "38", "39", "40", "41"):
        assert verdicts[key] == "matches", key


def test_step_37_is_not_an_upper_bound() -> None:
    cx = control_checks.step_37_counterexample()
    assert cx["rhs37"] < cx["rhs36"]


# --- the ICR-point kinematic loop ------------------------------------------------------------
def test_icr_point_claims_hold_symbolically() -> None:
    claims = control_checks.icr_point_claims()
    assert [c.key for c in claims] == [
        "icr_point.kinematics", "icr_point.error", "icr_point.16", "icr_point.16_mismatch",
        "kinematic_lyapunov.icr_point", "kinematic_lyapunov.com",
        "kinematic_lyapunov.icr_point_mismatch", "kinematic_lyapunov.coupling",
        "ntsmc.error_acceleration",
    ]  # fmt: skip
    for c in claims:
        assert (c.verdict, c.method) == ("matches", "symbolic"), c.key


def test_icr_point_is_the_only_point_without_slip() -> None:
    # a body point at x = d moves like a unicycle iff d = X_ICR
    p_dot = ctl.tracked_point_rates()
    unicycle = sp.Matrix([mdl.v * sp.cos(mdl.theta), mdl.v * sp.sin(mdl.theta), mdl.omega])
    slip = sp.simplify(ctl.rotation_T(mdl.theta) * (p_dot - unicycle))
    assert slip == sp.Matrix([0, (ctl.point_offset - mdl.x_icr) * mdl.omega, 0])


def test_point_error_rate_reduces_to_the_centre_of_mass_rate() -> None:
    at_com = ctl.point_tracking_error_rate().xreplace({ctl.point_offset: 0})
    assert sp.simplify(at_com - ctl.tracking_error_rate()) == sp.zeros(3, 1)


def test_kinematic_lyapunov_rate_signs() -> None:
    z_c = ctl.backstepping_law()
    icr = numeric(ctl.kinematic_lyapunov_rate(ctl.nominal_point_error_rate(), z_c))
    com = numeric(ctl.kinematic_lyapunov_rate(ctl.tracking_error_rate(), z_c))
    rng = np.random.default_rng(4)
    positive = 0
    for _ in range(300):
        vals = {ctl.e_x: rng.uniform(-1, 1), ctl.e_y: rng.uniform(-1, 1),
                ctl.e_theta: rng.uniform(-np.pi, np.pi), ctl.v_ref: rng.uniform(0, 1),
                ctl.omega_ref: rng.uniform(-1, 1), ctl.k_x: 1.5, ctl.k_y: 20.5,
                ctl.k_theta: 2.5, mdl.x_icr: -0.18}  # fmt: skip
        assert float(icr(vals)) <= 1e-12  # negative semi-definite for v_ref >= 0
        positive += float(com(vals)) > 0
    assert positive > 0  # the centre of mass' e_y X_ICR omega has no sign


def test_selectable_adaptation_is_each_options_law() -> None:
    """The combined d * m - l b_hat form gives every adaptation option's rates (38)-(41)."""
    d0, d1 = nt.selectable_adaptive_laws()
    for option, (want0, want1) in nt.adaptive_laws().items():
        at = {nt.opt_adaptation: option.value}
        for got, want in ((d0, want0), (d1, want1)):
            diff = (got.xreplace(at) - want).applyfunc(lambda x: sp.expand(sp.piecewise_fold(x)))
            assert diff == sp.zeros(2, 1), option
    # computed once: the law's rates appear outside every option choice
    assert not any(isinstance(a, sp.Piecewise) and a.has(nt.alpha0) for a in d0.atoms(sp.Piecewise))
