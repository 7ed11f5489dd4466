"""The paper's NTSMC torque loop, symbolic: (23)-(41) on the shared kinematic loop.

Stage 3 of the pipeline (model -> control -> controllers): the sliding surface (24) and its
rate (25), the equivalent and reaching torques (28)-(30) with the selectable compensation,
the adaptive laws (38)-(41) with the selectable adaptation, the Lyapunov function (32).
The kinematic loop (tracking error (14), backstepping (17)-(18), velocity error (19)) and
the nominal model (21) come from :mod:`ssmr_codegen.control`. :func:`build` is what the
code generator asks for.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import sympy as sp

from ssmr_codegen import model as mdl
from ssmr_codegen.control import (
    ESTIMATOR_STATES,
    FILTER_STATES,
    NominalModel,
    abs_pow_sign,
    backstepping_law,
    backstepping_rate,
    command_shaping,
    diag,
    e_sym,
    e_z_dot_sym,
    eta_dot_sym,
    icr_estimator_rates,
    rho,
    select_option,
    select_option_matrix,
    selected_error_rate,
    selected_tracking_error,
    solve_linear,
    split_by_design,
    tracking_error_rate,
    true_point_error_rate,
    two_point_error_rate,
    z_c_ddot_sym,
)
from ssmr_codegen.controllers.base import FunctionSpec, Law
from ssmr_codegen.controllers.ntsmc import Adaptation, Compensation

__all__ = ["Adaptation", "Compensation"]  # re-exported: the option enums of this law
from ssmr_codegen.model import eta, omega, v

# --- symbols: gains, states, options of this law (names = layout entry names) ----------------
beta = sp.Matrix(sp.symbols("beta_1 beta_2", positive=True))
gamma = sp.Matrix(sp.symbols("gamma_1 gamma_2", positive=True))
k1 = sp.Matrix(sp.symbols("k_11 k_12", positive=True))
k2 = sp.Matrix(sp.symbols("k_21 k_22", positive=True))
sigma = sp.Matrix(sp.symbols("sigma_1 sigma_2", positive=True))
alpha0, alpha1 = sp.symbols("alpha_0 alpha_1", positive=True)
phi, leakage, dead_zone = sp.symbols("phi kappa delta", positive=True)
e_z = sp.Matrix(sp.symbols("e_z1 e_z2", real=True))
b0_hat = sp.Matrix(sp.symbols("b0_hat1 b0_hat2", real=True))
b1_hat = sp.Matrix(sp.symbols("b1_hat1 b1_hat2", real=True))
b0 = sp.Matrix(sp.symbols("b_01 b_02", positive=True))  # true bounds, analysis only
b1 = sp.Matrix(sp.symbols("b_11 b_12", positive=True))
opt_compensation, opt_adaptation = sp.symbols("opt_compensation opt_adaptation", real=True)


# --- torque loop: NTSMC --------------------------------------------------------------------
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


def compensation(S: sp.Matrix) -> dict[Compensation, sp.Matrix]:
    """The bound compensation of (29) for each option, 2x1."""
    base = b0_hat + diag(sp.Matrix([sp.Abs(v), sp.Abs(omega)])) * b1_hat
    sat = sp.Matrix([sp.Max(-1, sp.Min(1, S[i] / phi)) for i in range(2)])
    return {
        Compensation.AS_PRINTED: base,
        Compensation.SIGN: sp.Matrix([base[i] * sp.sign(S[i]) for i in range(2)]),
        Compensation.SATURATION: sp.Matrix([base[i] * sat[i] for i in range(2)]),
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
        comp = select_option_matrix(opt_compensation, compensation(S))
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


def adaptive_laws() -> dict[Adaptation, tuple[sp.Matrix, sp.Matrix]]:
    """b0_hat_dot, b1_hat_dot for each adaptation option."""
    d0, d1 = derived_adaptive_laws()
    S = sliding_surface()
    active = [sp.Piecewise((1, sp.Abs(S[i]) >= dead_zone), (0, True)) for i in range(2)]
    return {
        Adaptation.AS_PRINTED: (d0, d1),
        Adaptation.LEAKAGE: (d0 - leakage * b0_hat, d1 - leakage * b1_hat),
        Adaptation.DEAD_ZONE: (
            sp.Matrix([d0[i] * active[i] for i in range(2)]),
            sp.Matrix([d1[i] * active[i] for i in range(2)]),
        ),
    }


def selectable_adaptive_laws() -> tuple[sp.Matrix, sp.Matrix]:
    """b0_hat_dot, b1_hat_dot (2x1 each) chosen by ``opt_adaptation``: the rates of
    :func:`adaptive_laws` as one expression, d * m - l b_hat.

    m is 1, 1 or the dead zone's 0/1 and l is 0, kappa or 0 (as_printed, leakage,
    dead_zone), so the law's rates are computed once rather than once per option and the
    value is each option's exactly: multiplying by 1 or 0 and subtracting 0 round nothing.
    """
    d0, d1 = derived_adaptive_laws()
    laws = adaptive_laws()
    S = sliding_surface()
    active = [sp.Piecewise((1, sp.Abs(S[i]) >= dead_zone), (0, True)) for i in range(2)]
    # the dead zone's rates are the law's times the 0/1 weight, as the combined form assumes
    for i in range(2):
        dz0, dz1 = laws[Adaptation.DEAD_ZONE][0][i], laws[Adaptation.DEAD_ZONE][1][i]
        assert sp.expand(dz0 - d0[i] * active[i]) == 0 and sp.expand(dz1 - d1[i] * active[i]) == 0
    lk = select_option(opt_adaptation, {Adaptation.AS_PRINTED: sp.S.Zero,
                                        Adaptation.LEAKAGE: leakage,
                                        Adaptation.DEAD_ZONE: sp.S.Zero})  # fmt: skip
    m = [select_option(opt_adaptation, {Adaptation.AS_PRINTED: sp.S.One,
                                        Adaptation.LEAKAGE: sp.S.One,
                                        Adaptation.DEAD_ZONE: active[i]})
         for i in range(2)]  # fmt: skip
    return (
        sp.Matrix([d0[i] * m[i] - lk * b0_hat[i] for i in range(2)]),
        sp.Matrix([d1[i] * m[i] - lk * b1_hat[i] for i in range(2)]),
    )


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
    filter_rates: sp.Matrix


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
    # the commands as shaped for the torque loop (command_filter), e_z_dot = eta_c - eta
    shaped = command_shaping(
        backstepping_law(), backstepping_rate(selected_error_rate(nominal.e_dot))
    )
    z_c_dot = shaped.z_c_dot
    e_z_dot = shaped.z_c_dot - eta
    z_c_ddot = shaped.z_c_ddot
    if adaptation is None:
        d0, d1 = selectable_adaptive_laws()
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
        filter_rates=close(shaped.rates),
    )


# --- the plug-in interface ---------------------------------------------------------------------
#: the Lyapunov function's arguments (the true bounds and the adaptation weights)
S_ARG = tuple(S_sym)
S_DOT_ARG = tuple(S_dot_sym)


def true_surface_rate() -> sp.Matrix:
    """S_dot along the true motion, 2x1: z_c_ddot from the real kinematics (true x_icr),
    (25), for the tracked point; its error and rates depend on x_icr0 and opt_kinematics."""
    e = selected_tracking_error()

    def along(rate: sp.Matrix) -> sp.Matrix:
        shaped = command_shaping(backstepping_law(), backstepping_rate(rate))
        S_dot_true = sliding_surface_rate(shaped.z_c_ddot - eta_dot_sym)
        w = dict(zip(e_z_dot_sym, shaped.z_c_dot - eta, strict=True))
        return S_dot_true.xreplace(w).xreplace(dict(zip(e_sym, e, strict=True)))

    com, icr = tracking_error_rate(), true_point_error_rate()
    return split_by_design(
        along(two_point_error_rate(com, icr)), along(selected_error_rate(com, icr))
    )


def build(nominal: NominalModel) -> Law:
    """The NTSMC as a :class:`Law` on the selectable ``nominal`` model."""
    c = assemble(nominal)
    symbols: dict[str, sp.Symbol] = {
        s.name: s
        for s in (*beta, *gamma, *k1, *k2, *sigma, alpha0, alpha1, phi, leakage, dead_zone,
                  *e_z, *b0_hat, *b1_hat, *ESTIMATOR_STATES, *FILTER_STATES)
    }  # fmt: skip
    symbols |= {"compensation": opt_compensation, "adaptation": opt_adaptation}
    xc_dot_syms = (*e_z_dot_sym, *b0_hat_dot_sym, *b1_hat_dot_sym)
    common = ("q", "eta", "q_ref", "ref", "xc")
    return Law(
        tau=c.tau,
        state_rates=sp.Matrix.vstack(
            c.e_z_dot, c.b0_hat_dot, c.b1_hat_dot, icr_estimator_rates(), c.filter_rates
        ),
        outputs=(("S", c.S),),
        symbols=symbols,
        args={
            "S": S_ARG,
            "S_dot": S_DOT_ARG,
            "xc_dot": xc_dot_syms,
            "bounds": (*b0, *b1),
            "alpha": (alpha0, alpha1),
        },
        functions=(
            FunctionSpec("surface", (*common, "gains", "nominal", "options"), (("S", c.S),)),
            FunctionSpec(
                "surface_rate",
                # xc appended: the tracked point may follow the X_ICR estimate
                (
                    "q",
                    "eta",
                    "q_ref",
                    "ref",
                    "eta_dot",
                    "x_icr",
                    "gains",
                    "nominal",
                    "options",
                    "xc",
                ),
                (("S_dot", true_surface_rate()),),
            ),
            FunctionSpec(
                "lyapunov",
                ("S", "S_dot", "xc", "xc_dot", "bounds", "alpha"),
                (
                    ("V", sp.Matrix([lyapunov()])),
                    ("V_dot", sp.Matrix([lyapunov_rate()])),
                ),
            ),
        ),
        signals={
            "S_1": ("controller", "S", 0),
            "S_2": ("controller", "S", 1),
            "S_1_dot": ("surface_rate", "S_dot", 0),
            "S_2_dot": ("surface_rate", "S_dot", 1),
            "b0_hat1_dot": ("controller", "xc_dot", 2),
            "b0_hat2_dot": ("controller", "xc_dot", 3),
            "b1_hat1_dot": ("controller", "xc_dot", 4),
            "b1_hat2_dot": ("controller", "xc_dot", 5),
        },
    )
