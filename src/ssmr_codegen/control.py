"""Symbolic control law: backstepping kinematic loop + adaptive NTSMC torque loop.

Stage 2 of the pipeline, built on :mod:`ssmr_codegen.model`. Section 4, eqs (13)-(48).
Gains, parameters and the controller options stay symbols, so the generated code takes
them as inputs. The options are encoded as selector symbols (0, 1, 2) and the option-
dependent parts as ``Piecewise`` expressions, so one generated function covers them all.

Controller options
------------------
nominal model   0 ``derived`` (default)   1 ``as_printed`` (printed R~, (10)-(12) and (16))
compensation    0 ``as_printed`` (default) 1 ``sign``  2 ``saturation``
adaptation      0 ``as_printed`` (default) 1 ``leakage`` 2 ``dead_zone``
friction        0 ``sign`` (default)       1 ``tanh``  (the controller's nominal friction)
kinematics      0 ``com`` (default, as printed: the law tracks the centre of mass)
                1 ``icr_point`` (the law tracks the body point P at x = X_ICR0)

Why the ICR point: the body point P on the longitudinal axis at x = X_ICR has no lateral
velocity, so (P, theta) is an exact unicycle with the inputs (v, omega). Designing (17) on
P's error makes the printed unicycle error dynamics (16) exact at X_ICR = X_ICR0, which
they are not for the centre of mass (the robot crabs at -X_ICR omega).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import sympy as sp

from ssmr_codegen import model as mdl
from ssmr_codegen.model import eta, omega, q, theta, v

# --- symbols ------------------------------------------------------------------------------
X_ref, Y_ref, theta_ref = sp.symbols("X_ref Y_ref theta_ref", real=True)
q_ref = sp.Matrix([X_ref, Y_ref, theta_ref])
v_ref, omega_ref, v_ref_dot, omega_ref_dot = sp.symbols(
    "v_ref omega_ref v_ref_dot omega_ref_dot", real=True
)
e_x, e_y, e_theta = sp.symbols("e_x e_y e_theta", real=True)
e_sym = sp.Matrix([e_x, e_y, e_theta])
e_dot_sym = sp.Matrix(sp.symbols("e_x_dot e_y_dot e_theta_dot", real=True))

k_x, k_y, k_theta = sp.symbols("k_x k_y k_theta", positive=True)
beta = sp.Matrix(sp.symbols("beta_1 beta_2", positive=True))
gamma = sp.Matrix(sp.symbols("gamma_1 gamma_2", positive=True))
k1 = sp.Matrix(sp.symbols("k_11 k_12", positive=True))
k2 = sp.Matrix(sp.symbols("k_21 k_22", positive=True))
sigma = sp.Matrix(sp.symbols("sigma_1 sigma_2", positive=True))
alpha0, alpha1 = sp.symbols("alpha_0 alpha_1", positive=True)
phi, leakage, dead_zone = sp.symbols("phi kappa delta", positive=True)

mu_x0, mu_y0, x_icr0 = sp.symbols("mu_x0 mu_y0 x_icr0", real=True)

e_z = sp.Matrix(sp.symbols("e_z1 e_z2", real=True))
e_z_dot_sym = sp.Matrix(sp.symbols("e_z1_dot e_z2_dot", real=True))  # intermediate
z_c_ddot_sym = sp.Matrix(sp.symbols("v_c_dot omega_c_dot", real=True))  # intermediate
b0_hat = sp.Matrix(sp.symbols("b0_hat1 b0_hat2", real=True))
b1_hat = sp.Matrix(sp.symbols("b1_hat1 b1_hat2", real=True))
b0 = sp.Matrix(sp.symbols("b_01 b_02", positive=True))  # true bounds, analysis only
b1 = sp.Matrix(sp.symbols("b_11 b_12", positive=True))
rho = sp.Matrix(sp.symbols("rho_1 rho_2", real=True))
eta_dot_sym = sp.Matrix(sp.symbols("v_dot omega_dot", real=True))

opt_nominal, opt_compensation, opt_adaptation, opt_friction = sp.symbols(
    "opt_nominal opt_compensation opt_adaptation opt_friction", real=True
)
opt_kinematics = sp.Symbol("opt_kinematics", real=True)
#: body x (m) of a tracked point on the longitudinal axis, a symbol for the derivation
point_offset = sp.Symbol("d_P", real=True)

NOMINAL_MODELS = ("derived", "as_printed")
COMPENSATIONS = ("as_printed", "sign", "saturation")
ADAPTATIONS = ("as_printed", "leakage", "dead_zone")
KINEMATICS = ("com", "icr_point")


def select(selector: sp.Symbol, *choices: sp.Expr) -> sp.Expr:
    """Piecewise choice by an integer-valued selector symbol (0, 1, 2, ...)."""
    pieces = [(ch, selector < sp.Rational(2 * i + 1, 2)) for i, ch in enumerate(choices[:-1])]
    return sp.Piecewise(*pieces, (choices[-1], True))


def select_matrix(selector: sp.Symbol, *choices: sp.Matrix) -> sp.Matrix:
    rows, cols = choices[0].shape
    return sp.Matrix(rows, cols, lambda i, j: select(selector, *(ch[i, j] for ch in choices)))


def diag(vec: sp.Matrix) -> sp.Matrix:
    return sp.diag(*vec)


def abs_pow_sign(x: sp.Expr, p: sp.Expr) -> sp.Expr:
    """|x|^p sgn(x), continuous for p > 0."""
    return sp.Abs(x) ** p * sp.sign(x)


# --- kinematic loop -------------------------------------------------------------------------
def reference_rates() -> sp.Matrix:
    """(13) derived: the reference is a unicycle at heading theta_ref, 3x1."""
    return sp.Matrix([v_ref * sp.cos(theta_ref), v_ref * sp.sin(theta_ref), omega_ref])


def rotation_T(angle: sp.Expr) -> sp.Matrix:
    """(15): inertial -> body rotation, 3x3."""
    return sp.Matrix(
        [[sp.cos(angle), sp.sin(angle), 0], [-sp.sin(angle), sp.cos(angle), 0], [0, 0, 1]]
    )


def tracking_error() -> sp.Matrix:
    """(14): e = T(theta) (q_ref - q), 3x1 in (m, m, rad)."""
    return rotation_T(theta) * (q_ref - q)


@cache
def tracking_error_rate() -> sp.Matrix:
    """e_dot along q_dot = S(q) eta and q_ref_dot = (13), written in e, 3x1.

    Depends on x_icr through S; (16) is the special case x_icr = 0.
    """
    t = mdl.t
    funcs = {s: sp.Function(s.name, real=True)(t) for s in (*q, *q_ref)}
    e_t = tracking_error().xreplace(funcs)
    q_dot = mdl.kinematics().S * eta
    rates = {sp.Derivative(funcs[s], t): q_dot[i] for i, s in enumerate(q)}
    rates |= {sp.Derivative(funcs[s], t): reference_rates()[i] for i, s in enumerate(q_ref)}
    e_dot = e_t.diff(t).xreplace(rates).xreplace({f: s for s, f in funcs.items()})
    # Express in e: q_ref = q + T(theta)^T e.
    back = rotation_T(theta).T * e_sym
    in_e = {X_ref: q[0] + back[0], Y_ref: q[1] + back[1], theta_ref: theta + e_theta}
    return e_dot.xreplace(in_e).applyfunc(
        lambda x: sp.factor_terms(sp.simplify(sp.expand_trig(sp.expand(x))))
    )


# --- the tracked point: centre of mass or the ICR point P -------------------------------------
def tracked_point(offset: sp.Expr = point_offset) -> sp.Matrix:
    """[X_P, Y_P, theta] of the body point at x = ``offset`` on the longitudinal axis, 3x1."""
    return q + sp.Matrix([offset * sp.cos(theta), offset * sp.sin(theta), 0])


@cache
def tracked_point_rates(offset: sp.Expr = point_offset) -> sp.Matrix:
    """d/dt tracked_point along q_dot = S(q) eta (X_ICR may vary), 3x1.

    At offset = X_ICR the lateral slip cancels: p_dot = [v cos(theta), v sin(theta), omega].
    """
    t = mdl.t
    funcs = {s: sp.Function(s.name, real=True)(t) for s in q}
    p_t = tracked_point(offset).xreplace(funcs)
    q_dot = mdl.kinematics().S * eta
    rates = {sp.Derivative(funcs[s], t): q_dot[i] for i, s in enumerate(q)}
    p_dot = p_t.diff(t).xreplace(rates).xreplace({f: s for s, f in funcs.items()})
    return p_dot.applyfunc(lambda x: sp.factor_terms(sp.expand(x)))


def point_tracking_error(offset: sp.Expr = point_offset) -> sp.Matrix:
    """(14) for the tracked point: e_P = T(theta) (q_ref - p), 3x1 (m, m, rad).

    Simplifies to the centre-of-mass error minus [offset, 0, 0]: the offset is along the
    body x axis, in which T(theta) expresses the error.
    """
    e_p = rotation_T(theta) * (q_ref - tracked_point(offset))
    return e_p.applyfunc(lambda x: sp.expand(sp.trigsimp(sp.expand(x))))


@cache
def point_tracking_error_rate(offset: sp.Expr = point_offset) -> sp.Matrix:
    """e_P_dot along the true kinematics (true X_ICR) and (13), written in e_P, 3x1.

    At offset = 0 this is :func:`tracking_error_rate`; at offset = X_ICR it is (16).
    """
    t = mdl.t
    funcs = {s: sp.Function(s.name, real=True)(t) for s in (*q, *q_ref)}
    e_t = point_tracking_error(offset).xreplace(funcs)
    q_dot = mdl.kinematics().S * eta
    rates = {sp.Derivative(funcs[s], t): q_dot[i] for i, s in enumerate(q)}
    rates |= {sp.Derivative(funcs[s], t): reference_rates()[i] for i, s in enumerate(q_ref)}
    e_dot = e_t.diff(t).xreplace(rates).xreplace({f: s for s, f in funcs.items()})
    # Express in e_P: q_ref = p + T(theta)^T e_P.
    back = rotation_T(theta).T * e_sym
    p = tracked_point(offset)
    in_e = {X_ref: p[0] + back[0], Y_ref: p[1] + back[1], theta_ref: theta + e_theta}
    return e_dot.xreplace(in_e).applyfunc(
        lambda x: sp.factor_terms(sp.simplify(sp.expand_trig(sp.expand(x))))
    )


def selected_offset() -> sp.Expr:
    """Body x of the point the law tracks: 0 (``com``) or X_ICR0 (``icr_point``), m.

    A 0/1 weight rather than a Piecewise, and exact for the selector values 0 and 1: the
    offset ends up inside the dead zone's relational |S| >= delta, where SymPy would fold
    a Piecewise into ITE conditions that its printers (lambdify) rewrite unsafely
    (|x|^g sgn x as x^(g+1)/|x|). The rates are selected by Piecewise as usual.
    """
    return x_icr0 * opt_kinematics


def selected_tracking_error() -> sp.Matrix:
    """The controller's error (14) for the selected point, 3x1.

    Written as the centre-of-mass error minus [offset, 0, 0] (:func:`point_tracking_error`):
    with ``com`` the offset is an exact 0.0, so the printed design's numbers do not change.
    """
    return tracking_error() - sp.Matrix([selected_offset(), 0, 0])


def nominal_point_error_rate() -> sp.Matrix:
    """The ICR point's error dynamics at X_ICR = X_ICR0, in e_P, 3x1: exactly (16)."""
    return point_tracking_error_rate(x_icr0).xreplace({mdl.x_icr: x_icr0})


def true_point_error_rate() -> sp.Matrix:
    """The ICR point's (P at X_ICR0) error dynamics along the true X_ICR, in e_P, 3x1:
    (16) + (X_ICR - X_ICR0) omega [0, 1, 0]."""
    return point_tracking_error_rate(x_icr0)


def selected_error_rate(com_rate: sp.Matrix, icr_rate: sp.Matrix | None = None) -> sp.Matrix:
    """e_dot of the selected point: ``com_rate`` (``com``) or, by default, the nominal
    ICR-point rate (16) (``icr_point``), 3x1."""
    icr = nominal_point_error_rate() if icr_rate is None else icr_rate
    return select_matrix(opt_kinematics, com_rate, icr)


# --- kinematic Lyapunov function ---------------------------------------------------------------
def kinematic_lyapunov() -> sp.Expr:
    """V_k = (e_x^2 + e_y^2)/2 + (1 - cos e_theta)/k_y (Kanayama), m^2."""
    return (e_x**2 + e_y**2) / 2 + (1 - sp.cos(e_theta)) / k_y


def kinematic_lyapunov_rate(e_dot: sp.Matrix, eta_value: sp.Matrix | None = None) -> sp.Expr:
    """dV_k/dt along ``e_dot`` (3x1, in e), with eta replaced by ``eta_value`` (2x1) if given."""
    V_k = kinematic_lyapunov()
    rate = sum((sp.diff(V_k, e_sym[i]) * e_dot[i] for i in range(3)), sp.S.Zero)
    if eta_value is not None:
        rate = rate.xreplace(dict(zip(eta, eta_value, strict=True)))
    return sp.expand(rate)


def backstepping_law() -> sp.Matrix:
    """(17): command velocities z_c_dot = [v_c, omega_c], 2x1, in e."""
    return sp.Matrix(
        [
            k_x * e_x + v_ref * sp.cos(e_theta),
            omega_ref + k_y * v_ref * e_y + k_theta * v_ref * sp.sin(e_theta),
        ]
    )


def backstepping_rate(e_dot: sp.Matrix = e_dot_sym) -> sp.Matrix:
    """(18) by differentiating (17) in time, reference rates kept, 2x1."""
    t = mdl.t
    funcs = {s: sp.Function(s.name, real=True)(t) for s in (*e_sym, v_ref, omega_ref)}
    law_t = backstepping_law().xreplace(funcs)
    rates = {sp.Derivative(funcs[s], t): e_dot[i] for i, s in enumerate(e_sym)}
    rates |= {
        sp.Derivative(funcs[v_ref], t): v_ref_dot,
        sp.Derivative(funcs[omega_ref], t): omega_ref_dot,
    }
    return law_t.diff(t).xreplace(rates).xreplace({f: s for s, f in funcs.items()})


# --- nominal model (21) -----------------------------------------------------------------------
NOMINAL_SUBS = {mdl.mu_x: mu_x0, mdl.mu_y: mu_y0, mdl.x_icr: x_icr0, mdl.x_icr_dot: 0}


@dataclass(frozen=True)
class NominalModel:
    """M0, C0, R0, B of (21) and the e_dot the controller uses, for one option."""

    M0: sp.Matrix
    C0: sp.Matrix
    R0: sp.Matrix
    B: sp.Matrix
    e_dot: sp.Matrix


@cache
def nominal_model(friction: mdl.FrictionKind = "sign") -> NominalModel:
    """The derived model at mu_x0, mu_y0, x_icr0 with x_icr0_dot = 0 (the default option).

    The ``as_printed`` alternative is assembled by :mod:`ssmr_codegen.paper.printed_control`
    from the printed equations; both have this shape.
    """
    red = mdl.reduced_model(friction)
    return nominalize(red.M_t, red.C_t, red.R_t, red.B_t, tracking_error_rate())


def nominalize(
    M: sp.Matrix, C: sp.Matrix, R: sp.Matrix, B: sp.Matrix, e_dot: sp.Matrix
) -> NominalModel:
    """Evaluate a model at the nominal parameters of (21)."""
    sub = NOMINAL_SUBS
    return NominalModel(M.subs(sub), C.subs(sub), R.subs(sub), B, e_dot.subs(sub))


# --- torque loop: NTSMC --------------------------------------------------------------------
def velocity_error_rate() -> sp.Matrix:
    """(19): e_z_dot = z_c_dot - eta, 2x1 (m/s, rad/s); the integrand of the state e_z."""
    return backstepping_law() - eta


def sliding_surface(w: sp.Matrix = e_z_dot_sym) -> sp.Matrix:
    """(24): S = beta e_z + |e_z_dot|^gamma sgn(e_z_dot), 2x1, with w = e_z_dot."""
    return sp.Matrix([beta[i] * e_z[i] + abs_pow_sign(w[i], gamma[i]) for i in range(2)])


def _clean_derivative(expr: sp.Expr) -> sp.Expr:
    # d/dx sgn(x) = 2 delta(x) appears multiplied by |x|^gamma, gamma > 0: zero as a
    # distribution. sgn(x)^2 = 1 wherever it is not multiplied by a vanishing |x|^(gamma-1).
    expr = expr.replace(sp.DiracDelta, lambda *args: sp.S.Zero)
    expr = expr.replace(
        lambda x: x.is_Pow and isinstance(x.base, sp.sign) and x.exp == 2, lambda x: sp.S.One
    )
    # |x|^gamma / |x| -> |x|^(gamma - 1): the power that stays finite at x = 0
    return sp.powsimp(expr)


def sliding_surface_rate(w_dot: sp.Matrix) -> sp.Matrix:
    """(25) by differentiating (24) along e_z_dot = w, w_dot = e_z_ddot, 2x1."""
    t = mdl.t
    funcs = {s: sp.Function(s.name, real=True)(t) for s in (*e_z, *e_z_dot_sym)}
    S_t = sliding_surface().xreplace(funcs)
    rates = {sp.Derivative(funcs[e_z[i]], t): funcs[e_z_dot_sym[i]] for i in range(2)}
    rates |= {sp.Derivative(funcs[e_z_dot_sym[i]], t): w_dot[i] for i in range(2)}
    S_dot = S_t.diff(t).xreplace(rates).xreplace({f: s for s, f in funcs.items()})
    return S_dot.applyfunc(lambda x: sp.expand(_clean_derivative(sp.expand(x))))


def error_dynamics(nominal: NominalModel, tau: sp.Matrix = mdl.tau) -> sp.Matrix:
    """(23): e_z_ddot = z_c_ddot - M0^-1 (B tau - rho - C0 eta - R0), 2x1."""
    rhs = nominal.B * tau - rho - nominal.C0 * eta - nominal.R0
    return z_c_ddot_sym - nominal.M0.LUsolve(rhs)


def solve_linear(expr: sp.Expr, x: sp.Symbol) -> sp.Expr:
    """Root of ``expr`` in ``x`` for an ``expr`` affine in ``x``, without simplification.

    ``sympy.solve`` would rewrite sgn/Abs into Piecewise case splits; affinity is checked.
    """
    slope = sp.diff(expr, x)
    if slope.has(x) or slope == 0:
        raise ValueError(f"expression is not affine in {x}")
    return -expr.xreplace({x: 0}) / slope


def _nonsingular(expr: sp.Expr, w: sp.Symbol, g: sp.Symbol) -> sp.Expr:
    """Rewrite w |w|^(1-g) as |w|^(2-g) sgn(w): equal for w != 0, continuous at w = 0."""

    def fix(term: sp.Expr) -> sp.Expr:
        factors = list(sp.Mul.make_args(term))
        singular = sp.Abs(w) ** (1 - g)
        if w in factors and singular in factors:
            factors.remove(w)
            factors.remove(singular)
            return sp.Mul(*factors) * sp.Abs(w) ** (2 - g) * sp.sign(w)
        return term

    return sp.Add(*[fix(term) for term in sp.Add.make_args(sp.powsimp(sp.expand(expr)))])


@dataclass(frozen=True)
class TorqueLaw:
    """The NTSMC law in terms of the virtual input u = M0^-1 B tau (2x1, m/s^2, rad/s^2).

    u_eq : (28) solved from S_dot = 0 at rho = 0, nonsingular form.
    u_eq_raw : the same before the nonsingular rewrite (divides by |e_z_dot|^(gamma-1)).
    u_r : (29) with the selectable compensation.
    tau : (30) = (M0^-1 B)^-1 (u_eq + u_r), 2x1, N m.
    """

    u_eq: sp.Matrix
    u_eq_raw: sp.Matrix
    u_r: sp.Matrix
    tau: sp.Matrix


def compensation(S: sp.Matrix) -> dict[str, sp.Matrix]:
    """The bound compensation of (29) for each option, 2x1."""
    base = b0_hat + diag(sp.Matrix([sp.Abs(v), sp.Abs(omega)])) * b1_hat
    sat = sp.Matrix([sp.Max(-1, sp.Min(1, S[i] / phi)) for i in range(2)])
    return {
        "as_printed": base,
        "sign": sp.Matrix([base[i] * sp.sign(S[i]) for i in range(2)]),
        "saturation": sp.Matrix([base[i] * sat[i] for i in range(2)]),
    }


def torque_law(nominal: NominalModel, comp: sp.Matrix | None = None) -> TorqueLaw:
    """Derive (28)-(30) in terms of e_z_dot (w) and z_c_ddot symbols.

    ``comp`` defaults to the selectable compensation (``opt_compensation``).
    """
    u = sp.Matrix(sp.symbols("u_1 u_2", real=True))
    w_dot = sp.Matrix(sp.symbols("w_dot_1 w_dot_2", real=True))
    S = sliding_surface()
    S_dot = sliding_surface_rate(w_dot)
    # Step 1: the error acceleration that makes S_dot = 0 (divides by |e_z_dot|^(gamma-1)).
    w_dot_raw = [solve_linear(S_dot[i], w_dot[i]) for i in range(2)]
    w_dot_ns = [_nonsingular(w_dot_raw[i], e_z_dot_sym[i], gamma[i]) for i in range(2)]
    # Step 2: the virtual input u = M0^-1 B tau that produces it at rho = 0, from (23).
    accel = z_c_ddot_sym - u + nominal.M0.LUsolve(nominal.C0 * eta + nominal.R0)
    u_eq_raw = sp.Matrix([solve_linear(accel[i] - w_dot_raw[i], u[i]) for i in range(2)])
    u_eq = sp.Matrix([solve_linear(accel[i] - w_dot_ns[i], u[i]) for i in range(2)])
    if comp is None:
        comp = select_matrix(opt_compensation, *compensation(S).values())
    u_r = sp.Matrix([k1[i] * S[i] + k2[i] * abs_pow_sign(S[i], sigma[i]) for i in range(2)]) + comp
    tau = nominal.B.LUsolve(nominal.M0 * (u_eq + u_r))
    return TorqueLaw(u_eq, u_eq_raw, u_r, tau)


def closed_loop_surface_rate(nominal: NominalModel, law: TorqueLaw) -> sp.Matrix:
    """S_dot of (26) with the law (30) applied and rho kept, 2x1."""
    w_dot = error_dynamics(nominal, law.tau)
    return sliding_surface_rate(w_dot).applyfunc(sp.expand)


def reaching_dynamics(comp: sp.Matrix) -> sp.Matrix:
    """gamma |e_z_dot|^(gamma-1) [-k1 S - k2 |S|^sigma sgn(S) - comp], 2x1."""
    S = sliding_surface()
    return sp.Matrix(
        [
            gamma[i]
            * sp.Abs(e_z_dot_sym[i]) ** (gamma[i] - 1)
            * (-k1[i] * S[i] - k2[i] * abs_pow_sign(S[i], sigma[i]) - comp[i])
            for i in range(2)
        ]
    )


# --- adaptation ------------------------------------------------------------------------------
@cache
def derived_adaptive_laws() -> tuple[sp.Matrix, sp.Matrix]:
    """b0_hat_dot, b1_hat_dot (each 2x1) that cancel the estimation errors in V_dot.

    With the ``sign`` compensation and |(M0^-1 rho)_i| <= b0_i + |eta_i| b1_i,
    S^T S_dot <= sum_i g_i [-k1 S_i^2 - k2 |S_i|^(1+sigma) - |S_i| (bbar0_i + |eta_i| bbar1_i)]
    with g_i = gamma_i |e_z_dot_i|^(gamma_i - 1) and bbar = b_hat - b. Choosing the rates so
    that the coefficient of every bbar in V_dot vanishes gives (38)-(41).
    """
    s = sp.Matrix(sp.symbols("s_1 s_2", real=True))
    bbar0 = sp.Matrix(sp.symbols("bbar_01 bbar_02", real=True))
    bbar1 = sp.Matrix(sp.symbols("bbar_11 bbar_12", real=True))
    d0 = sp.Matrix(sp.symbols("d_01 d_02", real=True))
    d1 = sp.Matrix(sp.symbols("d_11 d_12", real=True))
    abs_eta = sp.Matrix([sp.Abs(v), sp.Abs(omega)])
    bound = sp.S.Zero
    for i in range(2):
        g_i = gamma[i] * sp.Abs(e_z_dot_sym[i]) ** (gamma[i] - 1)
        comp_i = (b0_hat[i] + abs_eta[i] * b1_hat[i]) * sp.sign(s[i])
        bound += g_i * (
            s[i] * (-k1[i] * s[i] - k2[i] * abs_pow_sign(s[i], sigma[i]) - comp_i)
            + sp.Abs(s[i]) * (b0[i] + abs_eta[i] * b1[i])
        )
    V_dot_bound = bound + alpha0 * (bbar0.T * d0)[0] + alpha1 * (bbar1.T * d1)[0]
    subs = {b0_hat[i]: bbar0[i] + b0[i] for i in range(2)}
    subs |= {b1_hat[i]: bbar1[i] + b1[i] for i in range(2)}
    V_dot_bound = sp.expand(V_dot_bound.xreplace(subs))
    V_dot_bound = V_dot_bound.replace(
        lambda x: x.is_Mul and any(isinstance(f, sp.sign) for f in x.args),
        lambda x: x.xreplace({sp.sign(si): sp.Abs(si) / si for si in s}),
    )
    V_dot_bound = sp.expand(V_dot_bound)
    rate0 = [solve_linear(V_dot_bound.coeff(bbar0[i]), d0[i]) for i in range(2)]
    rate1 = [solve_linear(V_dot_bound.coeff(bbar1[i]), d1[i]) for i in range(2)]
    S = sliding_surface()
    back = {s[i]: S[i] for i in range(2)}
    return (
        sp.Matrix(rate0).xreplace(back),
        sp.Matrix(rate1).xreplace(back),
    )


def adaptive_laws() -> dict[str, tuple[sp.Matrix, sp.Matrix]]:
    """b0_hat_dot, b1_hat_dot for each adaptation option."""
    d0, d1 = derived_adaptive_laws()
    S = sliding_surface()
    active = [sp.Piecewise((1, sp.Abs(S[i]) >= dead_zone), (0, True)) for i in range(2)]
    return {
        "as_printed": (d0, d1),
        "leakage": (d0 - leakage * b0_hat, d1 - leakage * b1_hat),
        "dead_zone": (
            sp.Matrix([d0[i] * active[i] for i in range(2)]),
            sp.Matrix([d1[i] * active[i] for i in range(2)]),
        ),
    }


# --- Lyapunov function (32) and its derivative ---------------------------------------------------
S_sym = sp.Matrix(sp.symbols("S_1 S_2", real=True))
S_dot_sym = sp.Matrix(sp.symbols("S_1_dot S_2_dot", real=True))
b0_hat_dot_sym = sp.Matrix(sp.symbols("b0_hat1_dot b0_hat2_dot", real=True))
b1_hat_dot_sym = sp.Matrix(sp.symbols("b1_hat1_dot b1_hat2_dot", real=True))


def lyapunov() -> sp.Expr:
    """(32): V = S^T S / 2 + alpha0 |b0_hat - b0|^2 / 2 + alpha1 |b1_hat - b1|^2 / 2."""
    bb0, bb1 = b0_hat - b0, b1_hat - b1
    return (S_sym.T * S_sym)[0] / 2 + alpha0 * (bb0.T * bb0)[0] / 2 + alpha1 * (bb1.T * bb1)[0] / 2


def lyapunov_rate() -> sp.Expr:
    """dV/dt by differentiating (32), true bounds b0, b1 constant."""
    t = mdl.t
    syms = (*S_sym, *b0_hat, *b1_hat)
    rates = (*S_dot_sym, *b0_hat_dot_sym, *b1_hat_dot_sym)
    funcs = {s: sp.Function(s.name, real=True)(t) for s in syms}
    V_dot = lyapunov().xreplace(funcs).diff(t)
    V_dot = V_dot.xreplace(
        {sp.Derivative(funcs[s], t): r for s, r in zip(syms, rates, strict=True)}
    )
    return sp.expand(V_dot.xreplace({f: s for s, f in funcs.items()}))


# --- the assembled controller ------------------------------------------------------------------
@dataclass(frozen=True)
class Controller:
    """Controller outputs as functions of the measured state and the controller states.

    All 2x1 unless noted: tau (N m), e_z_dot, b0_hat_dot, b1_hat_dot, S, z_c_dot,
    z_c_ddot, e (3x1).
    """

    tau: sp.Matrix
    e_z_dot: sp.Matrix
    b0_hat_dot: sp.Matrix
    b1_hat_dot: sp.Matrix
    S: sp.Matrix
    z_c_dot: sp.Matrix
    z_c_ddot: sp.Matrix
    e: sp.Matrix


def assemble(
    nominal: NominalModel,
    comp: sp.Matrix | None = None,
    adaptation: tuple[sp.Matrix, sp.Matrix] | None = None,
) -> Controller:
    """Substitute the chain e -> z_c_dot -> e_z_dot -> z_c_ddot into the torque law.

    ``comp`` and ``adaptation`` default to the selectable (Piecewise) forms; the tracked
    point is always selectable (``opt_kinematics``).
    """
    law = torque_law(nominal, comp)
    e = selected_tracking_error()
    in_e = dict(zip(e_sym, e, strict=True))
    z_c_dot = backstepping_law()
    e_z_dot = velocity_error_rate()
    z_c_ddot = backstepping_rate(selected_error_rate(nominal.e_dot))
    if adaptation is None:
        options = adaptive_laws().values()
        d0 = select_matrix(opt_adaptation, *(o[0] for o in options))
        d1 = select_matrix(opt_adaptation, *(o[1] for o in options))
    else:
        d0, d1 = adaptation
    chain = {**dict(zip(z_c_ddot_sym, z_c_ddot, strict=True))}
    w = dict(zip(e_z_dot_sym, e_z_dot, strict=True))

    def close(x: sp.Matrix) -> sp.Matrix:
        return x.xreplace(chain).xreplace(w).xreplace(in_e)

    return Controller(
        tau=close(law.tau),
        e_z_dot=close(e_z_dot),
        b0_hat_dot=close(d0),
        b1_hat_dot=close(d1),
        S=close(sliding_surface()),
        z_c_dot=close(z_c_dot),
        z_c_ddot=close(z_c_ddot),
        e=e,
    )
