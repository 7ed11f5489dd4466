"""The shared kinematic loop: reference, tracking error, backstepping law and nominal model.

Stage 2 of the pipeline, built on :mod:`ssmr_codegen.model`. Section 4, eqs (13)-(21).
The torque loops built on it are plug-ins (:mod:`ssmr_codegen.controllers`).
Gains, parameters and the controller options stay symbols, so the generated code takes
them as inputs. The options are encoded as selector symbols (0, 1, 2) and the option-
dependent parts as ``Piecewise`` expressions, so one generated function covers them all.

Shared options (enums in :mod:`ssmr_codegen.layout`; the law's own, such as the NTSMC's
compensation and adaptation, are declared in :mod:`ssmr_codegen.controllers`)
-----------------------------------------------------------------------------------------
nominal model   0 ``derived`` (default)   1 ``as_printed`` (printed R~, (10)-(12) and (16))
friction        0 ``sign`` (default)       1 ``tanh``  (the controller's nominal friction)
kinematics      0 ``com`` (default, as printed: the law tracks the centre of mass)
                1 ``icr_point`` (the law tracks the body point P at x = X_ICR0)
                2 ``point`` (the body point at x = point_x; com and icr_point are its
                  special cases point_x = 0 and point_x = X_ICR0)
                3 ``icr_estimate`` (the point icr_margin ahead of the online estimate
                  x_icr_hat of X_ICR, against the same point of the reference robot)

Why the ICR point: the body point P on the longitudinal axis at x = X_ICR has no lateral
velocity, so (P, theta) is an exact unicycle with the inputs (v, omega). Designing (17) on
P's error makes the printed unicycle error dynamics (16) exact at X_ICR = X_ICR0, which
they are not for the centre of mass (the robot crabs at -X_ICR omega).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import cache
from typing import TypeVar

import sympy as sp

from ssmr_codegen import model as mdl
from ssmr_codegen import printed_model as pm
from ssmr_codegen.blocks import Option
from ssmr_codegen.model import eta, omega, q, theta, v
from ssmr_codegen.options import CommandFilter, Friction, Kinematics
from ssmr_codegen.options import NominalModel as NominalOption

T = TypeVar("T")
O = TypeVar("O", bound=Option)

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

mu_x0, mu_y0, x_icr0 = sp.symbols("mu_x0 mu_y0 x_icr0", real=True)

e_z_dot_sym = sp.Matrix(sp.symbols("e_z1_dot e_z2_dot", real=True))  # intermediate
z_c_ddot_sym = sp.Matrix(sp.symbols("v_c_dot omega_c_dot", real=True))  # intermediate
rho = sp.Matrix(sp.symbols("rho_1 rho_2", real=True))
eta_dot_sym = sp.Matrix(sp.symbols("v_dot omega_dot", real=True))

opt_nominal, opt_friction = sp.symbols("opt_nominal opt_friction", real=True)
opt_kinematics = sp.Symbol("opt_kinematics", real=True)
#: body x (m) of a tracked point on the longitudinal axis, a symbol for the derivation
point_offset = sp.Symbol("d_P", real=True)


def select(selector: sp.Symbol, *choices: sp.Expr) -> sp.Expr:
    """Piecewise choice by an integer-valued selector symbol (0, 1, 2, ...)."""
    pieces = [(ch, selector < sp.Rational(2 * i + 1, 2)) for i, ch in enumerate(choices[:-1])]
    return sp.Piecewise(*pieces, (choices[-1], True))


def select_matrix(selector: sp.Symbol, *choices: sp.Matrix) -> sp.Matrix:
    rows, cols = choices[0].shape
    return sp.Matrix(rows, cols, lambda i, j: select(selector, *(ch[i, j] for ch in choices)))


def _by_selector(choices: Mapping[O, T]) -> list[T]:
    """The choices in selector order; every member of the option's enum must be given."""
    members = sorted(choices, key=lambda m: m.value)
    enum_cls = type(members[0])
    if sorted(m.value for m in enum_cls) != list(range(len(enum_cls))) or set(members) != set(
        enum_cls
    ):
        raise ValueError(f"{enum_cls.__name__}: need one choice for each of {list(enum_cls)}")
    return [choices[m] for m in members]


def select_option(selector: sp.Symbol, choices: Mapping[O, sp.Expr]) -> sp.Expr:
    """Piecewise over an option enum: the selector value m.value picks ``choices[m]``."""
    return select(selector, *_by_selector(choices))


def select_option_matrix(selector: sp.Symbol, choices: Mapping[O, sp.Matrix]) -> sp.Matrix:
    """:func:`select_option` entry by entry."""
    return select_matrix(selector, *_by_selector(choices))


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


def _weights() -> tuple[sp.Expr, sp.Expr, sp.Expr]:
    """0/1 weights of icr_point, point and icr_estimate in the selector, exact at 0..3:
    min(k, 1), max(0, min(k - 1, 1)), max(0, k - 2) (the first is k itself for 0 and 1)."""
    k = opt_kinematics
    return sp.Min(k, 1), sp.Max(0, sp.Min(k - 1, 1)), sp.Max(0, k - 2)


def selected_offset() -> sp.Expr:
    """Body x of the point the law tracks (``com`` 0, ``icr_point`` X_ICR0, ``point``
    point_x, ``icr_estimate`` the lead point's part along the body axis), m.

    0/1 weights rather than a Piecewise, exact for the selector values: the offset ends up
    inside the dead zone's relational |S| >= delta, where SymPy would fold a Piecewise into
    ITE conditions that its printers (lambdify) rewrite unsafely (|x|^g sgn x as
    x^(g+1)/|x|). For ``com`` and ``icr_point`` the terms of the other choices are exact
    zeros, so those designs' numbers are those of the two-choice form x_icr0 k.
    The rates are selected by Piecewise as usual.
    """
    assert [m.value for m in Kinematics] == [0, 1, 2, 3]
    w_icr, w_point, w_est = _weights()
    lead = lead_point_offset()
    return x_icr0 * w_icr + (point_x - x_icr0) * w_point + (lead[0] - point_x) * w_est


def selected_tracking_error() -> sp.Matrix:
    """The controller's error (14) for the selected point, 3x1.

    Written as the centre-of-mass error minus [offset_x, offset_y, 0]
    (:func:`point_tracking_error`): with ``com`` the offset is an exact 0.0, so the printed
    design's numbers do not change. Only ``icr_estimate`` has a lateral part.
    """
    w_est = _weights()[2]
    return tracking_error() - sp.Matrix([selected_offset(), lead_point_offset()[1] * w_est, 0])


# --- the lead point ahead of the estimated ICR (kinematics = icr_estimate) ----------------------
#: body x of a fixed tracked point (``point``) and the margin of the lead point ahead of the
#: estimated ICR (``icr_estimate``), m
point_x, icr_margin = sp.symbols("point_x icr_margin", real=True)
#: the estimator's observer gain L (1/s) and adaptation gain gamma_icr (dimensionless)
icr_obs_gain, icr_adapt_gain = sp.symbols("icr_observer_gain icr_adaptation_gain", positive=True)
#: the estimator's states: the observed centre-of-mass position and the X_ICR estimate
X_hat, Y_hat, x_icr_hat = sp.symbols("X_hat Y_hat x_icr_hat", real=True)
ESTIMATOR_STATES = (X_hat, Y_hat, x_icr_hat)


#: the command filter: option selector, bandwidth, magnitude and rate limits, its states
opt_command_filter = sp.Symbol("opt_command_filter", real=True)
command_bandwidth = sp.Symbol("command_bandwidth", positive=True)
v_c_max, omega_c_max = sp.symbols("v_c_max omega_c_max", positive=True)
v_c_rate_max, omega_c_rate_max = sp.symbols("v_c_rate_max omega_c_rate_max", positive=True)
v_cf, omega_cf = sp.symbols("v_cf omega_cf", real=True)
FILTER_STATES = (v_cf, omega_cf)


def clamp(x: sp.Expr, bound: sp.Expr) -> sp.Expr:
    """x limited to [-bound, bound]."""
    return sp.Min(sp.Max(x, -bound), bound)


@dataclass(frozen=True)
class CommandShaping:
    """The commands the torque loop is given, 2x1 each.

    z_c_dot, z_c_ddot : (17) and its rate, or with ``command_filter = on`` the filter's state
        eta_cf and its rate (the raw ones plus an exact 0/1 weight times the difference, so
        ``off`` keeps the raw expressions' operations).
    rates : d/dt of the filter's states, clamp(lambda (clamp(z_raw, max) - eta_cf), rate_max).
    """

    z_c_dot: sp.Matrix
    z_c_ddot: sp.Matrix
    rates: sp.Matrix


def command_shaping(z_raw: sp.Matrix, z_raw_rate: sp.Matrix) -> CommandShaping:
    """Magnitude and rate limits of the kinematic commands (shared by every law).

    With ``on`` the commands are a state eta_cf that follows the clamped (17) at the filter's
    bandwidth, at most at the rate limits: from a large initial error the torque loop is
    asked for bounded velocities and accelerations, and eta_cf(0) = eta(0) asks for no jump.
    Its rate is known exactly, so z_c_ddot is the filter's rate, not an approximation.
    """
    w = opt_command_filter  # exact 0/1 (CommandFilter.OFF, ON)
    assert [m.value for m in CommandFilter] == [0, 1]
    state = sp.Matrix(FILTER_STATES)
    limits = (v_c_max, omega_c_max)
    rate_limits = (v_c_rate_max, omega_c_rate_max)
    rates = sp.Matrix(
        [
            clamp(command_bandwidth * (clamp(z_raw[i], limits[i]) - state[i]), rate_limits[i])
            for i in range(2)
        ]
    )
    return CommandShaping(z_raw + w * (state - z_raw), z_raw_rate + w * (rates - z_raw_rate), rates)


def lead_point_offset() -> sp.Matrix:
    """[body x, body y] subtracted from the centre-of-mass error for the lead point, 2x1 m.

    The tracked point sits icr_margin ahead of the estimated ICR point P_hat (x = x_icr_hat),
    and is compared with the same point of the reference robot, whose P_hat runs on the
    reference: e_L = e_P_hat + m [cos e_theta - 1, sin e_theta, 0], so e_L = 0 exactly when
    P_hat is on the reference with the reference heading (no crab offset on curves).
    """
    e_theta_com = theta_ref - theta
    m = icr_margin
    return sp.Matrix([x_icr_hat - m * (sp.cos(e_theta_com) - 1), -m * sp.sin(e_theta_com)])


def icr_estimator_rates(x_icr_model: sp.Expr | None = None) -> sp.Matrix:
    """d/dt [X_hat, Y_hat, x_icr_hat] of the adaptive X_ICR observer, 3x1.

    p_hat_dot = S(theta, x_icr_hat) eta + L (p - p_hat) (the ICR kinematic model (5) with the
    estimate), x_icr_hat_dot = gamma_icr omega n^T (p - p_hat), n = [sin theta, -cos theta]
    the regressor d p_dot / d X_ICR / omega. With V_e = |p - p_hat|^2 / 2 + (X_ICR -
    x_icr_hat)^2 / (2 gamma_icr), V_e_dot = -L |p - p_hat|^2 for a constant X_ICR
    (``icr_estimator.lyapunov``). Information enters only through omega: on straight lines
    (omega = 0) the estimate is frozen. ``x_icr_model`` replaces the estimate in the model
    (analysis only).
    """
    xm = x_icr_hat if x_icr_model is None else x_icr_model
    S = mdl.kinematics().S.xreplace({mdl.x_icr: xm})
    p_dot_model = (S * eta)[:2, :]
    p_err = sp.Matrix([q[0] - X_hat, q[1] - Y_hat])
    n = sp.Matrix([sp.sin(theta), -sp.cos(theta)])
    p_hat_dot = p_dot_model + icr_obs_gain * p_err
    x_hat_dot = icr_adapt_gain * omega * (n.T * p_err)[0]
    return sp.Matrix([p_hat_dot[0], p_hat_dot[1], x_hat_dot])


def lead_point_error_rate(true_plant: bool, x_hat_dot: sp.Expr | None = None) -> sp.Matrix:
    """e_dot of the lead point (``icr_estimate``) in e (the lead point's error), 3x1.

    e_P_hat = e - m [cos e_theta - 1, sin e_theta, 0] moves by (16) plus the slip
    (X_ICR - x_icr_hat) omega in e_y (true plant; 0 in the controller's nominal model, which
    takes X_ICR = x_icr_hat) and -x_icr_hat_dot in e_x (the estimate moves the point;
    ``x_hat_dot`` replaces the estimator's rate, analysis only).
    """
    m = icr_margin
    e_P = sp.Matrix([e_x - m * (sp.cos(e_theta) - 1), e_y - m * sp.sin(e_theta), e_theta])
    rate_P = PRINTED_ERROR_RATE.xreplace(dict(zip(e_sym, e_P, strict=True)))
    if x_hat_dot is None:  # the estimator's own rate, which the controller computes
        x_hat_dot = icr_estimator_rates()[2]
    rate_P = rate_P - sp.Matrix([x_hat_dot, 0, 0])
    if true_plant:
        rate_P = rate_P + sp.Matrix([0, (mdl.x_icr - x_icr_hat) * omega, 0])
    e_theta_dot = rate_P[2]
    return rate_P + m * sp.Matrix([-sp.sin(e_theta), sp.cos(e_theta), 0]) * e_theta_dot


def nominal_point_error_rate() -> sp.Matrix:
    """The ICR point's error dynamics at X_ICR = X_ICR0, in e_P, 3x1: exactly (16)."""
    return point_tracking_error_rate(x_icr0).xreplace({mdl.x_icr: x_icr0})


def true_point_error_rate() -> sp.Matrix:
    """The ICR point's (P at X_ICR0) error dynamics along the true X_ICR, in e_P, 3x1:
    (16) + (X_ICR - X_ICR0) omega [0, 1, 0]."""
    return point_tracking_error_rate(x_icr0)


def two_point_error_rate(com_rate: sp.Matrix, icr_rate: sp.Matrix) -> sp.Matrix:
    """The choice between ``com`` and ``icr_point`` alone, 3x1 (what selected_error_rate was
    before ``point`` and ``icr_estimate``): entries equal for both stay plain expressions.
    Used where a result must keep its floating-point operations for those two designs
    (:func:`split_by_design`)."""
    return select_matrix(opt_kinematics, com_rate, icr_rate)


def split_by_design(two_point: sp.Matrix, general: sp.Matrix) -> sp.Matrix:
    """``two_point`` for ``com`` and ``icr_point``, ``general`` for the others, entry by entry.

    Selecting once at the top keeps the summation order SymPy gives the two-point form, so
    ``com`` and ``icr_point`` results stay bit-identical to that form: selecting inside
    would turn equal entries into Piecewise terms and reorder the sums around them.
    """
    cut = opt_kinematics < sp.Rational(3, 2)
    return sp.Matrix(
        two_point.rows,
        two_point.cols,
        lambda i, j: sp.Piecewise((two_point[i, j], cut), (general[i, j], True)),
    )


def selected_error_rate(com_rate: sp.Matrix, icr_rate: sp.Matrix | None = None) -> sp.Matrix:
    """e_dot of the selected point, 3x1: ``com_rate`` (``com``) and, by default, the nominal
    rates of the others (``icr_point`` (16), ``point`` at X_ICR = X_ICR0, ``icr_estimate``
    at X_ICR = x_icr_hat). With ``icr_rate`` given (the true ICR-point rate), the true rates
    of ``point`` and ``icr_estimate`` (true X_ICR) are taken too."""
    true_plant = icr_rate is not None
    icr = nominal_point_error_rate() if icr_rate is None else icr_rate
    point = point_tracking_error_rate(point_x)
    if not true_plant:
        point = point.xreplace({mdl.x_icr: x_icr0})
    return select_option_matrix(
        opt_kinematics,
        {
            Kinematics.COM: com_rate,
            Kinematics.ICR_POINT: icr,
            Kinematics.POINT: point,
            Kinematics.ICR_ESTIMATE: lead_point_error_rate(true_plant),
        },
    )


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

    The ``as_printed`` alternative is :func:`printed_nominal_model`; both have this shape.
    """
    red = mdl.reduced_model(friction)
    return nominalize(red.M_t, red.C_t, red.R_t, red.B_t, tracking_error_rate())


def nominalize(
    M: sp.Matrix, C: sp.Matrix, R: sp.Matrix, B: sp.Matrix, e_dot: sp.Matrix
) -> NominalModel:
    """Evaluate a model at the nominal parameters of (21)."""
    sub = NOMINAL_SUBS
    return NominalModel(M.subs(sub), C.subs(sub), R.subs(sub), B, e_dot.subs(sub))


# --- the printed alternatives the ``as_printed`` options select ------------------------------
#: (16) as printed, in e: the unicycle error dynamics of the centre of mass (misses X_ICR omega)
PRINTED_ERROR_RATE = sp.Matrix(
    [v_ref * sp.cos(e_theta), v_ref * sp.sin(e_theta), omega_ref]
) + sp.Matrix([[-1, e_y], [0, -e_x], [0, -1]]) * sp.Matrix([v, omega])


def printed_nominal_model(friction: mdl.FrictionKind = "sign") -> NominalModel:
    """The controller's nominal model with the printed R~ (10)-(12) and the printed (16)."""
    R = pm.printed_R_tilde()
    if friction != "sign":
        R = R.replace(sp.sign, lambda x: mdl.friction_sign(x, friction))
    return nominalize(pm.eq9_M, pm.eq9_C, R, pm.eq9_B, PRINTED_ERROR_RATE)


def friction_direction(selector: sp.Symbol) -> Callable[[sp.Expr], sp.Expr]:
    """fsgn(x) -> sgn(x) or tanh(x/eps) by ``selector`` (a :class:`Friction` option).

    The tanh branch divides by an epsilon that is 1e-300 while the sgn branch is selected:
    the (unused) tanh then runs on a huge argument, which libm returns at once, instead of
    costing a full evaluation. The selected value is exact either way.
    """
    eps_eff = select_option(selector, {Friction.SIGN: sp.Float(1e-300), Friction.TANH: mdl.eps})
    return lambda x: select_option(
        selector, {Friction.SIGN: sp.sign(x), Friction.TANH: sp.tanh(x / eps_eff)}
    )


def decide_friction(m: sp.Matrix, selector: sp.Symbol) -> sp.Matrix:
    """``m`` with the generic friction direction fsgn chosen by ``selector``."""
    return m.replace(mdl.fsgn, friction_direction(selector))


@cache
def selectable_nominal() -> NominalModel:
    """The controller's nominal model, chosen by opt_nominal and opt_friction."""
    models = {
        NominalOption.DERIVED: nominal_model("generic"),
        NominalOption.AS_PRINTED: printed_nominal_model("generic"),
    }

    def pick(attr: str) -> sp.Matrix:
        chosen = select_option_matrix(opt_nominal, {k: getattr(m, attr) for k, m in models.items()})
        return decide_friction(chosen, opt_friction)

    return NominalModel(pick("M0"), pick("C0"), pick("R0"), pick("B"), pick("e_dot"))


@dataclass(frozen=True)
class KinematicOutputs:
    """The kinematic loop's outputs in q, q_ref, eta and the reference (selectable options).

    e : (14) for the selected point, 3x1 (m, m, rad).
    z_c_dot : (17), [v_c, omega_c], 2x1.
    z_c_ddot : (18) along the nominal error dynamics, 2x1.
    estimator_rates : d/dt of the X_ICR estimator's states (:data:`ESTIMATOR_STATES`), 3x1;
        every law appends them to its own state rates, then ``filter_rates``, 2x1.
    z_c_dot and z_c_ddot are the shaped commands (:func:`command_shaping`).
    """

    e: sp.Matrix
    z_c_dot: sp.Matrix
    z_c_ddot: sp.Matrix
    estimator_rates: sp.Matrix
    filter_rates: sp.Matrix

    @property
    def shared_state_rates(self) -> sp.Matrix:
        """The shared loop's state rates a law appends to its own, 5x1."""
        return sp.Matrix.vstack(self.estimator_rates, self.filter_rates)


@cache
def kinematic_outputs() -> KinematicOutputs:
    """:class:`KinematicOutputs` on :func:`selectable_nominal` (what every law is given)."""
    e = selected_tracking_error()
    in_e = dict(zip(e_sym, e, strict=True))
    z_c_ddot = backstepping_rate(selected_error_rate(selectable_nominal().e_dot))
    shaped = command_shaping(backstepping_law().xreplace(in_e), z_c_ddot.xreplace(in_e))
    return KinematicOutputs(
        e, shaped.z_c_dot, shaped.z_c_ddot, icr_estimator_rates(), shaped.rates.xreplace(in_e)
    )


# --- shared by the torque loops ----------------------------------------------------------------
def velocity_error_rate() -> sp.Matrix:
    """(19): e_z_dot = z_c_dot - eta, 2x1 (m/s, rad/s); the integrand of the state e_z."""
    return backstepping_law() - eta


def solve_linear(expr: sp.Expr, x: sp.Symbol) -> sp.Expr:
    """Root of ``expr`` in ``x`` for an ``expr`` affine in ``x``, without simplification.

    ``sympy.solve`` would rewrite sgn/Abs into Piecewise case splits; affinity is checked.
    """
    slope = sp.diff(expr, x)
    if slope.has(x) or slope == 0:
        raise ValueError(f"expression is not affine in {x}")
    return -expr.xreplace({x: 0}) / slope
