"""Verdicts for the printed control equations (13)-(48) and the proof steps (31)-(37)."""

from __future__ import annotations

import dataclasses

import numpy as np
import sympy as sp

from ssmr_codegen import control as ctl
from ssmr_codegen import model as mdl
from ssmr_codegen.paper import printed_control as pc
from ssmr_codegen.paper.compare import Comparison, compare, simplify_nonsmooth


def _no_reference_rates(m: sp.Matrix) -> sp.Matrix:
    return m.xreplace({ctl.v_ref_dot: 0, ctl.omega_ref_dot: 0})


def settling_time_bound() -> sp.Expr:
    """(47) of Lemma 1 applied to (46): Y = sqrt(2) eta, phi = 1/2."""
    Y_gain, phi_exp = sp.sqrt(2) * pc.eta_min, sp.Rational(1, 2)
    return pc.V0 ** (1 - phi_exp) / (Y_gain * (1 - phi_exp))


def control_comparisons() -> list[Comparison]:
    """Compare every printed control equation with the derivation, in paper order."""
    nominal = ctl.nominal_model("sign")
    law_printed_comp = ctl.torque_law(
        nominal, ctl.compensation(ctl.sliding_surface())["as_printed"]
    )
    w_dot = sp.Matrix(sp.symbols("w_dot_1 w_dot_2", real=True))
    d0, d1 = ctl.derived_adaptive_laws()
    # simplified for display; the comparison itself does not depend on it
    S_dot_cl = ctl.closed_loop_surface_rate(nominal, law_printed_comp).applyfunc(simplify_nonsmooth)
    e16 = ctl.tracking_error_rate()
    agree_at_zero = all(sp.simplify(x) == 0 for x in (e16 - pc.eq16).xreplace({mdl.x_icr: 0}))
    out = [
        compare(
            "13",
            "Reference generator",
            ctl.reference_rates(),
            pc.eq13,
            "The printed matrix rotates the reference velocity by the robot heading theta; a "
            "unicycle reference must use its own heading theta_ref. Read literally, the "
            "reference would depend on the robot it is meant to guide. The toolkit uses "
            "theta_ref.",
        ),
        compare(
            "16",
            "Tracking-error dynamics",
            e16,
            pc.eq16,
            "Differentiating (14) along the robot's real kinematics q_dot = S(q) eta adds "
            "X_ICR omega to e_y_dot: the skid-steer robot slides sideways at -X_ICR omega "
            "whenever it turns, and (16) is the unicycle (no-slip) form that ignores it.",
        ),
        compare(
            "17",
            "Backstepping law",
            ctl.backstepping_law(),
            pc.eq17,
            "",
            "A design choice (Kanayama's law); the toolkit's law is the printed one.",
        ),
        compare(
            "18",
            "Derivative of the backstepping law",
            ctl.backstepping_rate(),
            pc.eq18,
            "(18) differs from the time derivative of (17).",
            "The derivative of (17) agrees with (18) under the paper's assumption that v_ref "
            "and omega_ref are constant. The toolkit keeps the extra terms "
            "v_ref_dot cos(e_theta) and omega_ref_dot + k_y v_ref_dot e_y + "
            "k_theta v_ref_dot sin(e_theta), so time-varying references also work.",
            prepare=_no_reference_rates,
        ),
        compare(
            "24",
            "Nonsingular terminal sliding surface",
            ctl.sliding_surface(),
            pc.eq24,
            "",
            "A definition; the toolkit's surface is the printed one.",
        ),
        compare(
            "25",
            "Derivative of the sliding surface",
            ctl.sliding_surface_rate(w_dot),
            pc.eq25(w_dot),
            "(25) is not the time derivative of (24).",
            "Differentiating (24) gives (25): d/dt(|x|^gamma sgn x) = gamma |x|^(gamma-1) "
            "x_dot, the delta term of sgn vanishing against |x|^gamma.",
        ),
        compare(
            "28",
            "Equivalent control (virtual input M0^-1 B tau_eq)",
            ctl.torque_law(nominal).u_eq,
            pc.eq28_virtual(nominal.M0, nominal.C0, nominal.R0),
            "(28) is not the solution of S_dot = 0 at rho = 0.",
            "Solving S_dot = 0 at rho = 0 gives (28). The raw solution divides by "
            "|e_z_dot|^(gamma-1); rewriting x |x|^(1-gamma) as |x|^(2-gamma) sgn x (equal for "
            "x != 0) gives the printed nonsingular form, finite at e_z_dot = 0 since gamma < 2.",
        ),
        compare(
            "29",
            "Reaching control (virtual input), compensation as printed",
            law_printed_comp.u_r,
            pc.eq29_virtual,
            "",
            "A design choice; the `as_printed` compensation is the printed one. Note the "
            "compensation b0_hat + diag(|v|,|omega|) b1_hat is added without sgn(S): it is a "
            "one-signed bias, not a robustifying term (see the proof section).",
        ),
        compare(
            "30",
            "Total NTSMC law (virtual input)",
            law_printed_comp.u_eq + law_printed_comp.u_r,
            pc.eq30_virtual(nominal.M0, nominal.C0, nominal.R0),
            "(30) is not (28) + (29).",
            "(30) is (28) + (29).",
        ),
        compare(
            "31",
            "Closed-loop S_dot with the law applied",
            S_dot_cl,
            pc.eq31,
            "Substituting (30) into (26) gives S_dot = gamma|e_z_dot|^(gamma-1) [-k1 S - "
            "k2|S|^sigma sgn(S) - (b0_hat + z_rho b1_hat) + M0^-1 rho]. The printed (31) "
            "replaces the unknown M0^-1 rho by the bound b and flips the sign of the "
            "estimates: it is not an identity, at best a bound, and only with the `sign` "
            "compensation and for S_i > 0. (22) bounds rho, but M0^-1 rho is what enters.",
        ),
        compare(
            "33",
            "Lyapunov derivative",
            ctl.lyapunov_rate(),
            pc.eq33,
            "d/dt (alpha/2 |b_hat - b|^2) = alpha (b_hat - b)^T b_hat_dot: the printed (33) has "
            "b_hat where its rate b_hat_dot belongs (probably a lost overdot). The rest of the "
            "proof inherits it.",
        ),
    ]
    for key, derived, printed in (
        ("38", d0[0], pc.eq38),
        ("39", d0[1], pc.eq39),
        ("40", d1[0], pc.eq40),
        ("41", d1[1], pc.eq41),
    ):
        out.append(
            compare(
                key,
                f"Adaptive law for {'b0' if key in ('38', '39') else 'b1'}_hat",
                derived,
                printed,
                "The printed adaptive law is not the one that cancels the estimation errors.",
                "The law that cancels the estimation-error terms of V_dot, derived here for the "
                "`sign` compensation and |M0^-1 rho| <= b0 + z_rho b1, is the printed one. The "
                "paper's own route to it, (37) -> (38), does not follow (see the proof section).",
            )
        )
    out.append(
        compare(
            "48",
            "Finite-time bound",
            settling_time_bound(),
            pc.eq48,
            "Lemma 1 with dV/dt <= -sqrt(2) eta V^(1/2) (Y = sqrt(2) eta, phi = 1/2) gives "
            "T <= V^(1/2)(0) / (Y (1 - phi)) = sqrt(2) V^(1/2)(0) / eta, twice the printed "
            "bound. Moreover eta = min Gamma_i vanishes whenever any S_i, e_z_dot_i, v or "
            "omega is zero, so no uniform positive eta exists and the bound is not usable.",
        )
    )
    extra16 = (
        "with X_ICR = 0 the derived and printed forms agree symbolically"
        if agree_at_zero
        else "they do not agree even at X_ICR = 0"
    )
    out[1] = dataclasses.replace(out[1], extra={"condition": "X_ICR omega = 0", "check": extra16})
    return out


def step_37_counterexample() -> dict[str, float]:
    """Values where the right side of (37) is below that of (36), so (37) is not an upper
    bound. Scalar channel, S < 0: -S g |bbar| > -|S g| |bbar|."""
    S, g, bbar_abs, b_hat, alpha = -1.0, 1.5, 0.5, 0.2, 22.0
    rhs36 = -S * g * bbar_abs - alpha * b_hat * bbar_abs
    rhs37 = (alpha * b_hat - abs(S * g)) * bbar_abs - 2 * alpha * b_hat * bbar_abs
    return {"S": S, "g": g, "abs_bbar0": bbar_abs, "b0_hat": b_hat, "rhs36": rhs36,
            "rhs37": rhs37}  # fmt: skip


def k2_term_nonnegative() -> bool:
    """(36) drops S^T G k2 |S|^sigma sgn(S): each term is g k2 |S|^(1+sigma) >= 0."""
    s = sp.Symbol("s", real=True)
    term = s * sp.Abs(s) ** ctl.sigma[0] * sp.sign(s)
    xs = np.linspace(-3, 3, 61)
    f = sp.lambdify((s, ctl.sigma[0]), term, "numpy")
    return bool(np.all(f(xs, 0.5) >= 0))


PROOF_STEPS = """
Each step of the printed proof is checked against what precedes it.

* **(31) from (26) and (30): does not follow.** Machine verdict above: the true closed
  loop has `-(b0_hat + z_rho b1_hat) + M0^-1 rho` in the bracket; (31) has
  `+(b0_hat - b0) + z_rho (b1_hat - b1)`. Even replacing `M0^-1 rho` by its bound needs the
  compensation multiplied by `sgn(S)` and gives an inequality, not (31).
* **(32): a definition** (a valid candidate: positive definite in `S` and `b_hat - b`).
* **(33) from (32): does not follow.** The derivative of `alpha/2 |b_hat - b|^2` is
  `alpha (b_hat - b)^T b_hat_dot`; (33) has `b_hat`.
* **(34) from (31) and (33): follows** as a substitution, with the exponent `sigma` misprinted
  as `alpha`.
* **(35) from (34): follows** (distributing `S^T gamma |e_z_dot|^(gamma-1)`).
* **(36) from (35): the first inequality follows** - the dropped term
  `S^T G k2 |S|^sigma sgn(S)` is a sum of `g_i k2_i |S_i|^(1+sigma_i) >= 0` (checked:
  {k2_check}). The rewriting with `bbar = -|bbar|` requires `b_hat <= b` at all times; the
  adaptive laws (38)-(41) make `b_hat` non-decreasing without limit, so this assumption is
  not maintained by the design. The split `alpha b_hat^T bbar = -2 alpha b_hat^T |bbar| +
  alpha b_hat^T |bbar|` is an identity under it.
* **(37) from (36): does not follow.** It replaces `-S^T G |bbar0|` by
  `-|S^T G| |bbar0|`, which is smaller whenever some `S_i < 0`, so the right side of (37)
  is not an upper bound of that of (36). Counterexample (one channel): S = {cx_S}, g = {cx_g},
  |bbar0| = {cx_b}, b0_hat = {cx_bh}: (36) gives {cx_36}, (37) gives {cx_37}.
* **(38)-(41) from (37): do not follow.** Setting the bracket `alpha0 b0_hat^T - |S^T G|`
  of (37) to zero fixes the *estimate* `b0_hat`, not its rate; the printed laws are rate
  laws. They are nevertheless the correct laws for the `sign` compensation, derived above
  by cancelling the `bbar` terms of the true `V_dot`.
* **(42)-(46):** with (38)-(41) the bracket terms of (37) do not vanish (they are `alpha b_hat`
  minus a rate). `eta = min(Gamma_1..Gamma_6)` is zero whenever any `S_i`, `e_z_dot_i`, `v` or
  `omega` is zero - for example at the start of the run, where `eta = 0` - so (46) gives no
  finite-time rate. (45) needs `alpha >= 1` to turn `sqrt(alpha) |bbar|` into `alpha |bbar|`
  (true for alpha = 22).
* **(48) from (46) and (47): off by a factor 2** (machine verdict above).

**What does hold.** With the `sign` compensation, the adaptive laws (38)-(41) and the bound
`|(M0^-1 rho)_i| <= b0_i + |eta_i| b1_i`, the true derivative is
`V_dot = sum_i g_i [-k1_i S_i^2 - k2_i |S_i|^(1+sigma_i) + (b0_i + |eta_i| b1_i)
(S_i theta_i - |S_i|)]` with `|theta_i| <= 1`, hence `V_dot <= -sum_i g_i (k1_i S_i^2 +
k2_i |S_i|^(1+sigma_i)) <= 0` (tests/test_control.py checks this identity and the sign).
This gives boundedness and, by Barbalat-type arguments, `g_i S_i -> 0`; since
`g_i = gamma_i |e_z_dot_i|^(gamma_i - 1)` vanishes at `e_z_dot_i = 0`, it does not give the
uniform finite-time bound claimed in (46)-(48). With the printed compensation (no `sgn(S)`),
`V_dot` is positive whenever `S_i < 0` and `2 b_hat` outweighs the uncertainty (the tests
exhibit such a point).
"""

OPTIONS = """
* **Nominal model `derived` (default) / `as_printed`.** Only the feed-forward `M0^-1 (C0 eta +
  R0)` and the `e_dot` used in `z_c_ddot` change. With `as_printed` the controller compensates
  a friction that depends on the heading and turns on straight lines; the resulting mismatch
  is simply part of `rho`, so the argument is unchanged but `rho` (and the bounds it needs)
  is larger.
* **Compensation `as_printed` (default).** `b0_hat + z_rho b1_hat` is added with a fixed sign.
  It cancels uncertainty of one sign only and biases `S` negative as the estimates grow; no
  Lyapunov argument covers it (`V_dot > 0` is possible for `S_i < 0`).
* **Compensation `sign`.** The standard robust adaptive SMC term: `S^T G (b_hat terms)` becomes
  `-sum g_i |S_i| (...)`, the estimation errors cancel with (38)-(41), and `V_dot <= 0`
  holds under the bound on `M0^-1 rho`. The control is discontinuous across `S_i = 0`
  (chattering).
* **Compensation `saturation`.** `sat(S/phi)` replaces `sgn(S)`: continuous control; outside the
  boundary layer `|S_i| >= phi` the `sign` argument holds unchanged, inside it only
  ultimate boundedness of `S` to a layer of width about `phi` is guaranteed.
* **Adaptation `as_printed` (default).** `b_hat` is non-decreasing and grows as long as
  `S != 0`; with measurement noise or a boundary layer it drifts without bound.
* **Adaptation `leakage` (sigma-modification).** Adds `-kappa b_hat`: `V_dot` gains
  `-kappa alpha bbar^T b_hat <= -kappa alpha/2 (|bbar|^2 - |b|^2)`, so the estimates stay
  bounded; the price is uniform ultimate boundedness instead of convergence.
* **Adaptation `dead_zone`.** No adaptation while `|S_i| < delta`: inside the zone `V_dot`
  lacks the cancellation but `b_hat` is frozen, so the estimates are bounded; `S` converges
  to the zone rather than to zero.
"""


def proof_section() -> str:
    cx = step_37_counterexample()
    return PROOF_STEPS.format(
        k2_check="true" if k2_term_nonnegative() else "FALSE",
        cx_S=cx["S"], cx_g=cx["g"], cx_b=cx["abs_bbar0"], cx_bh=cx["b0_hat"],
        cx_36=f"{cx['rhs36']:.3f}", cx_37=f"{cx['rhs37']:.3f}",
    )  # fmt: skip
