"""Verdicts for the printed control equations (13)-(48) and the proof steps (31)-(37)."""

from __future__ import annotations

import dataclasses

import numpy as np
import sympy as sp

from ssmr_codegen import control as ctl
from ssmr_codegen import model as mdl
from ssmr_codegen.controllers.ntsmc import law as nt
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
    law_printed_comp = nt.torque_law(
        nominal, nt.compensation(nt.sliding_surface())[nt.Compensation.AS_PRINTED]
    )
    w_dot = sp.Matrix(sp.symbols("w_dot_1 w_dot_2", real=True))
    d0, d1 = nt.derived_adaptive_laws()
    # simplified for display; the comparison itself does not depend on it
    S_dot_cl = nt.closed_loop_surface_rate(nominal, law_printed_comp).applyfunc(simplify_nonsmooth)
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
            nt.sliding_surface(),
            pc.eq24,
            "",
            "A definition; the toolkit's surface is the printed one.",
        ),
        compare(
            "25",
            "Derivative of the sliding surface",
            nt.sliding_surface_rate(w_dot),
            pc.eq25(w_dot),
            "(25) is not the time derivative of (24).",
            "Differentiating (24) gives (25): d/dt(|x|^gamma sgn x) = gamma |x|^(gamma-1) "
            "x_dot, the delta term of sgn vanishing against |x|^gamma.",
        ),
        compare(
            "28",
            "Equivalent control (virtual input M0^-1 B tau_eq)",
            nt.torque_law(nominal).u_eq,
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
            nt.lyapunov_rate(),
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
    term = s * sp.Abs(s) ** nt.sigma[0] * sp.sign(s)
    xs = np.linspace(-3, 3, 61)
    f = sp.lambdify((s, nt.sigma[0]), term, "numpy")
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


# --- beyond the paper: the ICR-point kinematic loop --------------------------------------------
def _claimed_vk_rate(extra: sp.Expr = sp.S.Zero) -> sp.Expr:
    """-k_x e_x^2 - (k_theta v_ref / k_y) sin^2 e_theta + extra."""
    return (
        -ctl.k_x * ctl.e_x**2 - ctl.k_theta * ctl.v_ref / ctl.k_y * sp.sin(ctl.e_theta) ** 2 + extra
    )


def icr_point_claims() -> list[Comparison]:
    """Machine checks of the ICR-point loop and of the kinematic Lyapunov function V_k.

    Each entry compares a derivation with a claim stated in closed form (not a printed
    equation); keys are ``icr_point.*`` and ``kinematic_lyapunov.*``.
    """
    lateral = sp.Matrix([0, 1, 0])
    z_c = ctl.backstepping_law()
    w = ctl.e_z_dot_sym
    e_x, e_y, e_theta = ctl.e_sym
    unicycle_rate = ctl.nominal_point_error_rate()
    mismatch = (mdl.x_icr - ctl.x_icr0) * mdl.omega
    return [
        compare(
            "icr_point.kinematics",
            "Kinematics of the ICR point P from S(q)",
            ctl.tracked_point_rates(mdl.x_icr),
            sp.Matrix([mdl.v * sp.cos(mdl.theta), mdl.v * sp.sin(mdl.theta), mdl.omega]),
            "P's velocity is not that of a unicycle.",
            "Differentiating p = [X + X_ICR cos(theta), Y + X_ICR sin(theta)] along "
            "q_dot = S(q) eta gives p_dot = v [cos(theta), sin(theta)] exactly: P has no "
            "lateral velocity, so (p, theta) is a unicycle with the robot's own inputs "
            "(v, omega) and the dynamic loop in eta is unchanged. A body point at x = d "
            "slides sideways at (d - X_ICR) omega; the centre of mass (d = 0) at "
            "-X_ICR omega.",
        ),
        compare(
            "icr_point.error",
            "Tracking error (14) of the point P at X_ICR0",
            ctl.point_tracking_error(ctl.x_icr0),
            ctl.tracking_error() - sp.Matrix([ctl.x_icr0, 0, 0]),
            "P's error is not the centre-of-mass error shifted along the body x axis.",
            "T(theta) (q_ref - p) is the centre-of-mass error minus [X_ICR0, 0, 0]: the offset "
            "lies on the body x axis, in which T(theta) expresses the error. This is how the "
            'controller computes it (`kinematics = "icr_point"`); with `com` the offset is 0.',
        ),
        compare(
            "icr_point.16",
            "Error dynamics of P at X_ICR = X_ICR0 against (16)",
            unicycle_rate,
            pc.eq16,
            "P's error dynamics differ from (16) even at the nominal X_ICR.",
            "Differentiating P's error along the true kinematics at X_ICR = X_ICR0 gives the "
            "printed (16) exactly: the unicycle error dynamics the paper designs (17) on are "
            "exact for P (for the centre of mass they miss X_ICR omega, see (16) above).",
        ),
        compare(
            "icr_point.16_mismatch",
            "Error dynamics of P when X_ICR differs from X_ICR0",
            ctl.true_point_error_rate(),
            pc.eq16 + mismatch * lateral,
            "P's error dynamics are not (16) plus a lateral slip term.",
            "With the true X_ICR different from the nominal X_ICR0 at which P sits, the error "
            "dynamics are (16) plus (X_ICR - X_ICR0) omega in e_y_dot: P then slides sideways "
            "at -(X_ICR - X_ICR0) omega, the only kinematic mismatch left.",
        ),
        compare(
            "kinematic_lyapunov.icr_point",
            "V_k_dot for the ICR point with eta = eta_c",
            ctl.kinematic_lyapunov_rate(unicycle_rate, z_c),
            _claimed_vk_rate(),
            "V_k_dot is not the claimed negative semi-definite form.",
            "With V_k = (e_x^2 + e_y^2)/2 + (1 - cos e_theta)/k_y, the law (17) and eta = "
            "eta_c, V_k_dot = -k_x e_x^2 - (k_theta v_ref / k_y) sin^2 e_theta <= 0 for "
            "v_ref >= 0: the e_y omega cross terms cancel and so does k_y v_ref e_y sin e_theta.",
        ),
        compare(
            "kinematic_lyapunov.com",
            "V_k_dot for the centre of mass with eta = eta_c",
            ctl.kinematic_lyapunov_rate(ctl.tracking_error_rate(), z_c),
            _claimed_vk_rate(e_y * mdl.x_icr * z_c[1]),
            "V_k_dot for the centre of mass is not the claimed form.",
            "For the centre of mass V_k_dot picks up e_y X_ICR omega (omega = omega_c), which "
            "has no sign: at e = 0 it vanishes but e_y_dot = X_ICR omega does not, so e = 0 is "
            "not an equilibrium while the robot turns. This is the structural 8.8 mm / 0.0716 "
            "rad offset of the printed design, for every gain.",
        ),
        compare(
            "kinematic_lyapunov.icr_point_mismatch",
            "V_k_dot for the ICR point with eta = eta_c and X_ICR != X_ICR0",
            ctl.kinematic_lyapunov_rate(ctl.true_point_error_rate(), z_c),
            _claimed_vk_rate(e_y * (mdl.x_icr - ctl.x_icr0) * z_c[1]),
            "V_k_dot with an X_ICR mismatch is not the claimed form.",
            "A mismatch X_ICR != X_ICR0 adds e_y (X_ICR - X_ICR0) omega: only ultimate "
            "boundedness while the true X_ICR differs from the nominal.",
        ),
        compare(
            "kinematic_lyapunov.coupling",
            "V_k_dot for the ICR point with eta = eta_c - e_z_dot (the cascade)",
            ctl.kinematic_lyapunov_rate(unicycle_rate, z_c - w),
            _claimed_vk_rate(e_x * w[0] + sp.sin(e_theta) * w[1] / ctl.k_y),
            "The coupling of the two loops is not the claimed form.",
            "While the torque loop has not converged (eta = eta_c - e_z_dot), V_k_dot gains "
            "e_x e_z1_dot + sin(e_theta) e_z2_dot / k_y: the kinematic argument applies once "
            "e_z_dot = 0, which the terminal sliding surface reaches in finite time after S = 0.",
        ),
        _error_acceleration_claim(),
    ]


def _error_acceleration_claim() -> Comparison:
    """e_z_ddot in closed loop: why e_z_dot = 0 is not an attractor while S != 0."""
    nominal = ctl.nominal_model("sign")
    law = nt.torque_law(nominal, nt.compensation(nt.sliding_surface())[nt.Compensation.SIGN])
    w = ctl.e_z_dot_sym
    claimed = sp.Matrix(
        [
            -(nt.beta[i] / nt.gamma[i]) * sp.Abs(w[i]) ** (2 - nt.gamma[i]) * sp.sign(w[i])
            - law.u_r[i]
            for i in range(2)
        ]
    ) + nominal.M0.LUsolve(ctl.rho)
    return compare(
        "ntsmc.error_acceleration",
        "Closed-loop e_z_ddot with the law (30), `sign` compensation",
        nt.error_dynamics(nominal, law.tau),
        claimed,
        "The closed-loop error acceleration is not the claimed form.",
        "Substituting (30) into (23): e_z_ddot = -(beta/gamma)|e_z_dot|^(2-gamma) sgn(e_z_dot) - "
        "u_r + M0^-1 rho. At e_z_dot_i = 0 it is -(k1 S + k2 |S|^sigma sgn S + compensation)_i + "
        "(M0^-1 rho)_i, nonzero wherever the reaching terms dominate the uncertainty and S_i != "
        "0: e_z_dot_i = 0 is crossed, not approached, so g_i = gamma_i |e_z_dot_i|^(gamma_i - 1) "
        "vanishes only at isolated instants during reaching. This is what the finite reaching "
        "statement of the corrected design needs in place of a uniform eta in (48).",
    )


ICR_POINT_INTRO = """
Checks of the design that fixes the printed one's kinematic shortfall, derived the same way
(`ssmr_codegen.control`: `tracked_point`, `point_tracking_error`, `point_tracking_error_rate`,
`kinematic_lyapunov`). The right-hand sides are closed-form claims, not printed equations.
Select it with `[controller] kinematics = "icr_point"` (default `"com"`, as printed): the law
then tracks P, the body point at x = X_ICR0, so the reference trajectory is P's and the centre
of mass follows at the fixed body offset -X_ICR0 along the heading. Nothing else changes: the
dynamic loop in eta, the surface, the adaptive laws and every option are as before. In the
generated code P's error is the centre-of-mass error minus `[X_ICR0 opt_kinematics, 0, 0]`
(exact for the selector values 0 and 1) and the error rate used in z_c_ddot is chosen by a
Piecewise selector: (16) for P, the derived rate for the centre of mass. The last entry,
`ntsmc.error_acceleration`, belongs to the torque loop; the corrected design's reaching
statement rests on it.
"""

CORRECTED_DESIGN = """
`scenarios/corrected.toml` (base `paper`) combines the ICR-point loop with the `sign`
compensation and the adaptive laws (38)-(41) (the `as_printed` adaptation). The measured
comparison with the printed design is in `docs/side_by_side.md`
(`python -m ssmr_codegen.side_by_side`). What the combination lets one prove, and what it
does not:

* **Kinematic loop: shown.** For P at X_ICR = X_ICR0 the error dynamics are (16) exactly
  (`icr_point.16`), so with eta = eta_c the Kanayama function gives V_k_dot = -k_x e_x^2 -
  (k_theta v_ref / k_y) sin^2 e_theta <= 0 (`kinematic_lyapunov.icr_point`). With v_ref > 0
  and bounded reference rates, Barbalat's lemma gives e_x -> 0 and sin e_theta -> 0, and
  then e_y -> 0 from e_theta_dot -> 0. The centre-of-mass design cannot have this: its V_k_dot
  carries e_y X_ICR omega (`kinematic_lyapunov.com`) and e = 0 is not an equilibrium while
  the robot turns.
* **Kinematic loop under an X_ICR mismatch: ultimate boundedness only.** While the true X_ICR
  differs from X_ICR0 (25-30 s in the paper scenario), V_k_dot gains e_y (X_ICR - X_ICR0) omega
  (`kinematic_lyapunov.icr_point_mismatch`): the error stays bounded by a size set by
  |X_ICR - X_ICR0| omega and the gains, and decays again when the mismatch ends. P is defined by
  the nominal X_ICR0; no choice of P removes an unknown mismatch.
* **Cascade: shown once the torque loop has converged.** With eta = eta_c - e_z_dot the two loops
  couple through e_x e_z1_dot + sin(e_theta) e_z2_dot / k_y (`kinematic_lyapunov.coupling`). On
  S = 0, e_z_dot = -|beta e_z|^(1/gamma) sgn(e_z) drives e_z and e_z_dot to 0 in finite time, so
  after that eta = eta_c and the first item applies. Before it the coupling is bounded on
  the finite interval; no ISS gain of the kinematic loop is claimed.
* **Torque loop: V_dot <= 0 shown, without b_hat <= b.** With `sign` compensation and (38)-(41),
  for any bound |(M0^-1 rho)_i| <= b0_i + |eta_i| b1_i, V_dot = sum_i g_i [-k1_i S_i^2 -
  k2_i |S_i|^(1+sigma_i) + (b0_i + |eta_i| b1_i)(S_i theta_i - |S_i|)] <= 0 with |theta_i| <= 1
  (tests/test_control.py checks the identity). It holds for every b_hat, so the assumption
  b_hat <= b of (36) is not needed. V non-increasing bounds |b_hat - b|^2 by 2 V(0)/alpha, so
  the estimates stay bounded; whether b_hat <= b holds depends on which valid bound b one
  names, and b must bound M0^-1 rho, the quantity b_hat estimates, not rho as (22) prints it.
  The side-by-side table reports it against the smallest such bound fitted along the run.
  Along the runs V_dot <= 0 at every sample, but mostly through the estimation term: started at
  0, the estimates stay far below |M0^-1 rho| (their rate is proportional to |S|, tiny after
  reaching), so the compensation does not dominate the uncertainty and S^T S_dot <= 0 holds only
  part of the time. Started at a bound on |M0^-1 rho| it dominates and S^T S_dot <= 0 holds at
  (nearly) every sample after reaching, but then b_hat >= b: the assumption of (36) and a
  dominating compensation pull in opposite directions, and only the latter helps the reaching
  argument below.
  `dead_zone` or `leakage` adaptation keep the estimates bounded also under noise but give up
  V_dot <= 0 inside the zone (uniform ultimate boundedness); `saturation` gives the same
  argument outside the layer |S_i| >= phi and a continuous torque.
* **Finite-time reaching (48): not shown, and no option closes the gap.** eta = min Gamma_i
  vanishes whenever any S_i, e_z_dot_i, v or omega does, at t = 0 in particular, because every
  Gamma_i carries g_i |S_i| with g_i = gamma_i |e_z_dot_i|^(gamma_i - 1), and Gamma_5, Gamma_6
  also |v| or |omega|. What can be shown instead,
  per channel and wherever the compensation dominates the uncertainty: d/dt |S_i|^(1-sigma_i)
  <= -(1 - sigma_i) k2_i g_i, so reaching |S_i| <= tol needs int_0^T g_i dt <=
  (|S_i(0)|^(1-sigma_i) - tol^(1-sigma_i)) / ((1 - sigma_i) k2_i), a finite bound on the
  g-weighted time. It becomes a time bound T <= that value / g_bar under the assumption that
  the mean of g_i over the reaching phase is at least g_bar > 0: e_z_dot_i = 0 is crossed, not
  approached, while S_i != 0 and the reaching terms dominate (`ntsmc.error_acceleration`), but
  no a priori g_bar follows from the design. `ssmr_codegen.runtime.tracking.reaching_check`
  evaluates both sides along a run; the side-by-side table lists them.
"""


# --- the robust kinematic loop: a point at x = d, the true ICR at X_ICR, the estimator ---------
#: d - X_ICR, the tracked point's lead over the true no-slip point (m)
lead = sp.Symbol("delta_P", real=True)


def zero_dynamics() -> dict[str, sp.Expr]:
    """The internal dynamics of exact output tracking of the body point x = d.

    Output p_d (2 entries), inputs eta = [v, omega] (2), state q (3): relative degree
    {1, 1} where the decoupling matrix d p_d_dot / d eta = R(theta) diag(1, d - X_ICR) is
    invertible (d != X_ICR); one internal state, the heading error e_theta = theta_ref -
    theta. Holding p_d on a unicycle reference (p_d_dot = v_ref [cos theta_ref, sin
    theta_ref]) and solving for eta gives omega*, and e_theta_dot = omega_ref - omega*.
    """
    d = ctl.point_offset
    p_dot = ctl.tracked_point_rates(d)[:2, :]
    decoupling = p_dot.jacobian(mdl.eta)
    ref_vel = sp.Matrix([ctl.v_ref * sp.cos(ctl.theta_ref), ctl.v_ref * sp.sin(ctl.theta_ref)])
    sol = sp.solve(list(p_dot - ref_vel), list(mdl.eta), dict=True)[0]
    omega_star = sp.simplify(
        sp.expand_trig(sol[mdl.omega].subs(ctl.theta_ref, mdl.theta + ctl.e_theta))
    )
    f = sp.simplify(ctl.omega_ref - omega_star)
    f_lead = sp.simplify(f.subs(d, mdl.x_icr + lead))
    jac = sp.diff(f_lead, ctl.e_theta)
    straight = sp.simplify(jac.subs({ctl.e_theta: 0, ctl.omega_ref: 0}))
    # straight = -v_ref / delta: its sign for v_ref > 0 is that of v_ref = 1 (a positive factor)
    assert sp.simplify(straight * lead / ctl.v_ref) == -1
    stable = sp.solve_univariate_inequality(straight.subs(ctl.v_ref, 1) < 0, lead, relational=False)
    return {
        "decoupling_det": sp.trigsimp(sp.factor(decoupling.det())),
        "e_theta_dot": f_lead,
        "jacobian": sp.simplify(jac),
        "jacobian_straight": straight,
        "stable_set": stable,
    }


def kanayama_linearisation() -> dict[str, sp.Expr]:
    """The closed kinematic loop (17) on the point x = d, eta = eta_c, true X_ICR, linearised
    at e = 0 on a straight reference (omega_ref = 0, v_ref > 0, its equilibrium): the
    characteristic polynomial and the lead d - X_ICR at which it loses stability."""
    d = ctl.point_offset
    rate = ctl.point_tracking_error_rate(d)
    z_c = ctl.backstepping_law()
    closed = rate.xreplace(dict(zip(mdl.eta, z_c, strict=True))).subs(ctl.omega_ref, 0)
    A = closed.jacobian(ctl.e_sym).subs({ctl.e_x: 0, ctl.e_y: 0, ctl.e_theta: 0})
    A = sp.simplify(A.subs(d, mdl.x_icr + lead))
    s = sp.Symbol("s")
    poly = sp.Poly(sp.factor(A.charpoly(s).as_expr()), s)
    # Routh-Hurwitz of the (e_y, e_theta) factor s^2 + a1 s + a0 (e_x decouples at -k_x)
    quad = sp.Poly(sp.cancel(poly.as_expr() / (s + ctl.k_x)), s)
    a1, a0 = quad.all_coeffs()[1:]
    # a1 / v_ref is affine in delta with a positive slope: a1 > 0 (v_ref > 0) above its root
    slope = sp.diff(sp.cancel(a1 / ctl.v_ref), lead)
    root = sp.solve(a1, lead)[0]
    assert slope.is_positive and not sp.diff(slope, lead).free_symbols - {ctl.k_y}
    stable = sp.Interval.open(root, sp.oo)
    return {
        "A": A,
        "charpoly": sp.factor(poly.as_expr()),
        "a1": sp.expand(a1),
        "a0": sp.expand(a0),
        "critical": root,
        "stable_set": stable,
    }


def estimator_lyapunov_rate() -> sp.Expr:
    """V_e_dot of the X_ICR estimator along the true kinematics (constant true X_ICR)."""
    L, g = ctl.icr_obs_gain, ctl.icr_adapt_gain
    rates = ctl.icr_estimator_rates()
    true_p_dot = (mdl.kinematics().S * mdl.eta)[:2, :]
    pe = sp.Matrix([mdl.q[0] - ctl.X_hat, mdl.q[1] - ctl.Y_hat])
    xt = mdl.x_icr - ctl.x_icr_hat
    V_dot = (pe.T * (true_p_dot - rates[:2, :]))[0] + xt * (-rates[2]) / g
    return sp.expand(sp.simplify(V_dot)), -L * (pe.T * pe)[0]


def robust_claims() -> list[Comparison]:
    """Machine checks of the robust kinematic loop (``point``, ``icr_estimate``)."""
    zd = zero_dynamics()
    kl = kanayama_linearisation()
    V_dot, V_dot_claim = estimator_lyapunov_rate()
    k_ratio = ctl.k_theta / ctl.k_y
    out = [
        compare(
            "point.zero_dynamics",
            "Internal dynamics of exact tracking of the point x = d",
            sp.Matrix([zd["e_theta_dot"], zd["jacobian_straight"]]),
            sp.Matrix([ctl.omega_ref - ctl.v_ref * sp.sin(ctl.e_theta) / lead, -ctl.v_ref / lead]),
            "The internal dynamics are not the claimed form.",
            "Holding the point x = d on a unicycle reference leaves the heading error as the "
            "internal state: e_theta_dot = omega_ref - v_ref sin(e_theta) / (d - X_ICR) "
            "(derived by solving p_d_dot = p_ref_dot for eta; the decoupling matrix has "
            f"det = {sp.sstr(zd['decoupling_det'])}, singular at d = X_ICR). Linearised on a "
            "straight line its rate is -v_ref/(d - X_ICR): solving the stability inequality "
            f"for v_ref > 0 gives d - X_ICR in {sp.sstr(zd['stable_set'])}, i.e. the point must "
            "lie ahead of the no-slip point (behind it, the heading diverges like a reversed "
            "trailer; for v_ref < 0 the opposite). On a circle the equilibria are sin e_theta* "
            "= omega_ref (d - X_ICR)/v_ref, which exist only while |omega_ref (d - X_ICR)| <= "
            "|v_ref|; the one with cos e_theta* > 0 is stable under the same sign condition.",
        ),
        compare(
            "point.kanayama_condition",
            "The loop (17) on the point x = d with the true X_ICR: stability boundary",
            sp.Matrix([kl["a1"], kl["a0"], kl["critical"]]),
            sp.Matrix(
                [ctl.v_ref * (ctl.k_theta + ctl.k_y * lead), ctl.k_y * ctl.v_ref**2, -k_ratio]
            ),
            "The linearised loop is not the claimed form.",
            "With eta = eta_c and the point's true error dynamics ((16) plus (X_ICR - d) omega "
            "in e_y_dot), linearised at e = 0 on a straight reference, e_x decouples at -k_x "
            "and (e_y, e_theta) has s^2 + a1 s + a0 with the entries above (a1, a0, and the "
            f"root of a1 in d - X_ICR). Routh-Hurwitz: a0 = k_y v_ref^2 > 0 always, a1 > 0 iff "
            f"d - X_ICR in {sp.sstr(kl['stable_set'])} for v_ref > 0, i.e. d > X_ICR - "
            "k_theta/k_y. The law's heading gain buys a margin of k_theta/k_y (0.122 m at the "
            "paper's gains) behind the no-slip point; as k_y grows it shrinks to the zero "
            "dynamics' d > X_ICR. At the paper's gains: com (d = 0) is unstable for X_ICR > "
            "0.122 m (measured: 10 mm at X_ICR0 = 0.1, 0.31 m RMS at 0.34); icr_point at "
            "X_ICR0 = -0.18 is unstable once the true X_ICR exceeds -0.058 m.",
        ),
        compare(
            "icr_estimator.lyapunov",
            "V_e_dot of the X_ICR estimator (constant X_ICR)",
            V_dot,
            V_dot_claim,
            "The estimator's Lyapunov rate is not the claimed form.",
            "V_e = |p - p_hat|^2/2 + (X_ICR - x_icr_hat)^2/(2 gamma_icr) with p_hat_dot = "
            "S(theta, x_icr_hat) eta + L (p - p_hat) and x_icr_hat_dot = gamma_icr omega "
            "[sin theta, -cos theta] (p - p_hat): V_e_dot = -L |p - p_hat|^2 <= 0, the X_ICR "
            "cross terms cancel. So p_hat -> p, and x_icr_hat -> X_ICR under persistent "
            "excitation: the regressor omega [sin theta, -cos theta] must satisfy "
            "int_t^{t+T} omega^2 dt >= eps > 0 for some T, eps. On straight lines (omega = 0) "
            "X_ICR is unobservable (it multiplies omega in the kinematics) and the law "
            "freezes the estimate: it neither learns nor drifts.",
        ),
    ]
    return out


ROBUST_DESIGN = """
`kinematics = "point"` with `point_x = d` tracks the body point x = d (`com` is d = 0,
`icr_point` d = X_ICR0; both keep their numbers). `kinematics = "icr_estimate"` tracks the
point `icr_margin` ahead of the online estimate `x_icr_hat`, against the same point of a
reference robot whose estimated ICR point runs on the reference, so the error vanishes on
curves too (no crab offset). What is shown, by the checks above:

* **Where the tracked point may sit** (`point.zero_dynamics`, `point.kanayama_condition`).
  Exact tracking of the point x = d leaves the heading as internal dynamics, stable on
  straight lines iff v_ref (d - X_ICR) > 0: forward, ahead of the no-slip point. The
  kinematic law (17) itself tolerates d > X_ICR - k_theta/k_y. Both conditions are derived,
  not assumed; the issue with the printed design and the corrected one on a plant whose
  no-slip point lies near the front axle is exactly their violation.
* **The estimator** (`icr_estimator.lyapunov`): V_e_dot = -L |p - p_hat|^2 <= 0 for a
  constant X_ICR, convergence of x_icr_hat under persistent excitation of omega; frozen
  (neither learning nor drifting) on straight lines. A time-varying X_ICR adds
  -(X_ICR - x_icr_hat) X_ICR_dot / gamma_icr: ultimate boundedness, set by gamma_icr.
* **The margin.** With the estimate lagging the truth by e_x = X_ICR - x_icr_hat, the point
  leads the true ICR by icr_margin - e_x, so (17) stays stable while e_x < icr_margin +
  k_theta/k_y (0.05 + 0.122 m at the defaults) and the exact-tracking condition holds while
  e_x < icr_margin. The default margin 0.05 m is what the paper's constrained plant can
  afford without losing accuracy; on a contact plant, where the estimate must also ride
  through transients, a larger margin trades a little curve accuracy for robustness.
* **Not shown.** The combination (estimator + loop + torque loop) is argued in cascade only:
  each part has its Lyapunov function, the coupling terms are bounded on finite intervals.
"""
