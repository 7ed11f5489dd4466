"""Independently typed NumPy hand formulas: the corrected physics and the control law.

Typed from first principles, not generated from the SymPy derivation, so that agreement is
evidence. Conventions as in ssmr_codegen.model: wheels 1, 2 left (y=+c), 3, 4 right
(y=-c); 2, 3 front (x=+b), 1, 4 rear (x=-a); eta = [v, omega]; tau = [tau_L, tau_R].

Parameter vectors (the generated functions use the same packing):
robot   = [a, b, c, r, m, I, g, N, eta_g]  (N, eta_g: gear ratio and efficiency)
nominal = [mu_x0, mu_y0, x_icr0]
gains   = [k_x, k_y, k_theta, beta1, beta2, gamma1, gamma2, k11, k12, k21, k22,
           sigma1, sigma2, alpha0, alpha1, phi, kappa, delta]
options = [nominal_model, compensation, adaptation, friction, epsilon, kinematics,
           point_x, icr_margin, icr_observer_gain, icr_adaptation_gain,
           command_filter, command_bandwidth, v_c_max, omega_c_max, v_c_rate_max,
           omega_c_rate_max]
(kinematics and what follows may be left off: 0, the centre of mass, no filter)
plant   = [plant_friction, plant_epsilon, plant_m, plant_I, plant_eta_g]
p       = [robot, nominal, gains, options, plant] (51)
xc      = [e_z (2), b0_hat (2), b1_hat (2), X_hat, Y_hat, x_icr_hat, v_cf, omega_cf] (11)

The controller's model uses robot's m and I; the plant moves with plant_m and plant_I (the
true mass and yaw inertia), in its inertia and in its wheel loads alike.

The drive train: each side's wheels get N eta_g times its motor's torque. The laws are
written in wheel torque (the paper's model); the generated controllers output, and the
plants take, the motor torque tau_m = tau_wheel / (N eta_g).
"""

from __future__ import annotations

import numpy as np

PAPER_ROBOT = np.array([0.55, 0.37, 0.315, 0.2, 116.0, 20.0, 9.81, 1.0, 1.0])
N_P = 51  #: len(p)
PAPER_NOMINAL = np.array([0.15, 0.35, -0.18])
PAPER_GAINS = np.array(
    [1.5, 20.5, 2.5, 2.4, 2.4, 1.5, 1.5, 4.5, 4.5, 20.0, 20.0, 0.5, 0.5, 22.0, 22.0,
     0.05, 0.01, 0.01]
)  # fmt: skip


def fsign(x: np.ndarray | float, mode: float, eps: float) -> np.ndarray:
    return np.sign(x) if mode < 0.5 else np.tanh(np.asarray(x) / eps)


def wheel_velocities(v: float, w: float, x_icr: float, a: float, b: float, c: float) -> np.ndarray:
    """4x2: (v_ix, v_iy). Lateral body velocity is -x_icr * omega."""
    vy = -x_icr * w
    pos = [(-a, c), (b, c), (b, -c), (-a, -c)]
    return np.array([[v - w * y, vy + w * x] for x, y in pos])


def S_matrix(theta: float, x_icr: float) -> np.ndarray:
    ct, st = np.cos(theta), np.sin(theta)
    return np.array([[ct, x_icr * st], [st, -x_icr * ct], [0.0, 1.0]])


def S_dot_matrix(theta: float, omega: float, x_icr: float, x_icr_dot: float) -> np.ndarray:
    ct, st = np.cos(theta), np.sin(theta)
    return np.array(
        [
            [-st * omega, x_icr_dot * st + x_icr * ct * omega],
            [ct * omega, -x_icr_dot * ct + x_icr * st * omega],
            [0.0, 0.0],
        ]
    )


def friction_body(v, w, x_icr, robot, mu_x, mu_y, mode=0.0, eps=0.01):
    """Resistive force and moment in the body frame: (F_x, F_y, M_r), N and N m."""
    a, b, c, _r, m, _I, g = robot[:7]
    n_front = m * g * a / (a + b) / 2  # per wheel
    n_rear = m * g * b / (a + b) / 2
    loads = [n_rear, n_front, n_front, n_rear]
    pos = [(-a, c), (b, c), (b, -c), (-a, -c)]
    vel = wheel_velocities(v, w, x_icr, a, b, c)
    fx = fy = mz = 0.0
    for (x, y), n, (vx, vy) in zip(pos, loads, vel, strict=True):
        rx = mu_x * n * fsign(vx, mode, eps)  # resisting force on this wheel, body x
        ry = mu_y * n * fsign(vy, mode, eps)
        fx += rx
        fy += ry
        mz += x * ry - y * rx
    return fx, fy, mz


def R_tilde(v, w, x_icr, robot, mu_x, mu_y, mode=0.0, eps=0.01) -> np.ndarray:
    fx, fy, mz = friction_body(v, w, x_icr, robot, mu_x, mu_y, mode, eps)
    return np.array([fx, -x_icr * fy + mz])


def R_inertial(v, w, theta, x_icr, robot, mu_x, mu_y, mode=0.0, eps=0.01) -> np.ndarray:
    fx, fy, mz = friction_body(v, w, x_icr, robot, mu_x, mu_y, mode, eps)
    ct, st = np.cos(theta), np.sin(theta)
    return np.array([ct * fx - st * fy, st * fx + ct * fy, mz])


def printed_R_tilde(v, w, theta, x_icr, robot, mu_x, mu_y, mode=0.0, eps=0.01) -> np.ndarray:
    """(9) with (10)-(12) exactly as printed."""
    a, b, c, _r, m, _I, g = robot[:7]
    s = lambda x: fsign(x, mode, eps)  # noqa: E731
    v2x, v4x = v - c * w, v + c * w
    v3y, v4y = (b - x_icr) * w, (-x_icr - a) * w
    ct, st = np.cos(theta), np.sin(theta)
    lat = (a * s(v3y) + b * s(v4y)) / (a + b)
    F_rx = m * g * mu_x * ct * (s(v2x) + s(v4x)) / 2 - m * g * mu_y * st * lat
    F_ry = m * g * mu_x * st * (s(v2x) + s(v4x)) / 2 + m * g * mu_y * ct * lat
    M_r = (
        m * g * a * b * mu_y * (s(v3y) - s(v4y)) / (a + b)
        - m * g * c * mu_x * (s(v2x) + s(v4x)) / 2
    )
    return np.array([F_rx, x_icr * F_ry + M_r])


def M_tilde(x_icr: float, robot) -> np.ndarray:
    m, I = robot[4], robot[5]
    return np.diag([m, m * x_icr**2 + I])


def C_tilde(omega: float, x_icr: float, x_icr_dot: float, robot) -> np.ndarray:
    m = robot[4]
    return m * x_icr * np.array([[0.0, omega], [-omega, x_icr_dot]])


def B_tilde(robot) -> np.ndarray:
    c, r = robot[2], robot[3]
    return np.array([[1.0, 1.0], [-c, c]]) / r


def eta_dot(eta, tau, tau_d_t, x_icr, x_icr_dot, mu_x, mu_y, robot, mode=0.0, eps=0.01):
    v, w = eta
    rhs = (
        B_tilde(robot) @ tau
        - C_tilde(w, x_icr, x_icr_dot, robot) @ eta
        - R_tilde(v, w, x_icr, robot, mu_x, mu_y, mode, eps)
        - tau_d_t
    )
    return np.linalg.solve(M_tilde(x_icr, robot), rhs)


def nominal_terms(q, eta, robot, nominal, options):
    """M0, C0, R0 of the controller's nominal model (21) for the chosen option."""
    mu_x0, mu_y0, x0 = nominal
    v, w = eta
    M0 = M_tilde(x0, robot)
    C0 = C_tilde(w, x0, 0.0, robot)
    if options[0] < 0.5:
        R0 = R_tilde(v, w, x0, robot, mu_x0, mu_y0, options[3], options[4])
    else:
        R0 = printed_R_tilde(v, w, q[2], x0, robot, mu_x0, mu_y0, options[3], options[4])
    return M0, C0, R0


def tracks_icr_point(options) -> bool:
    return kinematics_choice(options) == 1


def kinematics_choice(options) -> int:
    """0 com, 1 icr_point, 2 point (at point_x), 3 icr_estimate (lead point)."""
    return round(float(options[5])) if len(options) > 5 else 0


def estimator_rates(q, eta, est, options):
    """d/dt [X_hat, Y_hat, x_icr_hat] of the adaptive X_ICR observer: the CoM position from
    the ICR kinematics with the estimate plus L (p - p_hat); the estimate moves with the
    lateral part of the observer's error, weighted by omega."""
    X, Y, th = q
    v, w = eta
    Xh, Yh, xh = est
    L, gam = options[8], options[9]
    dX, dY = X - Xh, Y - Yh
    Xh_dot = v * np.cos(th) + xh * w * np.sin(th) + L * dX
    Yh_dot = v * np.sin(th) - xh * w * np.cos(th) + L * dY
    xh_dot = gam * w * (np.sin(th) * dX - np.cos(th) * dY)
    return np.array([Xh_dot, Yh_dot, xh_dot])


def law_17(e, e_dot, ref, gains):
    """(17) and its time derivative (18 with the reference rates) at e, e_dot."""
    ex, ey, eth = e
    exd, eyd, ethd = e_dot
    v_ref, w_ref, v_ref_dot, w_ref_dot = ref
    kx, ky, kth = gains[0:3]
    zc = np.array(
        [kx * ex + v_ref * np.cos(eth), w_ref + ky * v_ref * ey + kth * v_ref * np.sin(eth)]
    )
    zcdd = np.array(
        [
            kx * exd - v_ref * np.sin(eth) * ethd + v_ref_dot * np.cos(eth),
            w_ref_dot + ky * (v_ref_dot * ey + v_ref * eyd)
            + kth * (v_ref_dot * np.sin(eth) + v_ref * np.cos(eth) * ethd),
        ]
    )  # fmt: skip
    return zc, zcdd


def command_filter(zc, zcdd, options, cmd):
    """The shaped commands and the filter's rates: with command_filter on, the state cmd
    follows the clamped (17) at the bandwidth, its rate clamped; (zc, zcdd) otherwise."""
    if len(options) < 16:
        return zc, zcdd, np.zeros(2)
    lam, vmax, wmax, vrate, wrate = options[11:16]
    target = np.clip(zc, [-vmax, -wmax], [vmax, wmax])
    rates = np.clip(lam * (target - np.asarray(cmd)), [-vrate, -wrate], [vrate, wrate])
    if options[10] >= 0.5:
        return np.asarray(cmd, dtype=float), rates, rates
    return zc, zcdd, rates


def selected_loop(q, eta, q_ref, ref, gains, nominal, options, est, x_icr=None, icr_w=None):
    """e, e_dot, z_c_dot, z_c_ddot of the selected kinematics. ``x_icr`` None: the
    controller's nominal rates; else the true X_ICR (the true rates). ``icr_w``: the true
    rates from X_ICR omega itself (-v_y of a plant with lateral velocity, no X_ICR)."""
    k = kinematics_choice(options)
    x0, w = nominal[2], eta[1]
    if icr_w is not None:  # the lateral slip of the body point at x = d is X_ICR omega - d omega
        d = (0.0, x0, options[6] if len(options) > 6 else 0.0, est[2])[k]
        if k < 3:
            return kinematic_loop(q, eta, q_ref, ref, gains, d, icr_w - d * w)
        return _lead_loop(q, eta, q_ref, ref, gains, options, est, icr_w - d * w)
    true = x_icr is not None
    if k == 0:
        slip = (x_icr * w) if true else (x0 * w if options[0] < 0.5 else 0.0)
        return kinematic_loop(q, eta, q_ref, ref, gains, 0.0, slip)
    if k == 1:
        return kinematic_loop(q, eta, q_ref, ref, gains, x0, (x_icr - x0) * w if true else 0.0)
    if k == 2:
        d = options[6]
        return kinematic_loop(q, eta, q_ref, ref, gains, d, ((x_icr if true else x0) - d) * w)
    xh = est[2]
    return _lead_loop(q, eta, q_ref, ref, gains, options, est, (x_icr - xh) * w if true else 0.0)


def _lead_loop(q, eta, q_ref, ref, gains, options, est, slip):
    """icr_estimate: the lead point m ahead of P_hat (x = x_icr_hat), against the reference
    robot's; ``slip`` P_hat's lateral velocity term."""
    xh, m = est[2], options[7]
    eP, eP_dot, _, _ = kinematic_loop(q, eta, q_ref, ref, gains, xh, slip)
    eP_dot = eP_dot - np.array([estimator_rates(q, eta, est, options)[2], 0.0, 0.0])
    eth = eP[2]
    e = eP + m * np.array([np.cos(eth) - 1.0, np.sin(eth), 0.0])
    e_dot = eP_dot + m * np.array([-np.sin(eth), np.cos(eth), 0.0]) * eP_dot[2]
    zc, zcdd = law_17(e, e_dot, ref, gains)
    return e, e_dot, zc, zcdd


def kinematic_loop(q, eta, q_ref, ref, gains, offset, slip):
    """e (14) of the body point at x = offset, its rate, z_c_dot (17) and z_c_ddot.

    ``slip`` is that point's lateral velocity term in e_y_dot: (X_ICR - offset) omega along
    the true kinematics, what the controller assumes for its own rate.
    """
    X, Y, th = q
    v, w = eta
    v_ref, w_ref, v_ref_dot, w_ref_dot = ref
    kx, ky, kth = gains[0:3]
    ct, st = np.cos(th), np.sin(th)
    # the point P = (X + offset cos th, Y + offset sin th)
    dX, dY = q_ref[0] - X - offset * ct, q_ref[1] - Y - offset * st
    ex, ey, eth = ct * dX + st * dY, -st * dX + ct * dY, q_ref[2] - th
    exd = ey * w - v + v_ref * np.cos(eth)
    eyd = -ex * w + slip + v_ref * np.sin(eth)
    ethd = w_ref - w
    zc = np.array(
        [kx * ex + v_ref * np.cos(eth), w_ref + ky * v_ref * ey + kth * v_ref * np.sin(eth)]
    )
    zcdd = np.array(
        [
            kx * exd - v_ref * np.sin(eth) * ethd + v_ref_dot * np.cos(eth),
            w_ref_dot + ky * (v_ref_dot * ey + v_ref * eyd)
            + kth * (v_ref_dot * np.sin(eth) + v_ref * np.cos(eth) * ethd),
        ]
    )  # fmt: skip
    return np.array([ex, ey, eth]), np.array([exd, eyd, ethd]), zc, zcdd


def controller(
    q, eta, q_ref, ref, e_z, b0_hat, b1_hat, robot, nominal, gains, options, est=None, cmd=None
):
    """The NTSMC law (30) with the derived corrections; returns a dict of 2- and 3-vectors.
    ``est`` = [X_hat, Y_hat, x_icr_hat], default [X, Y, X_ICR0]; ``cmd`` the command
    filter's state [v_cf, omega_cf], default eta."""
    est = (q[0], q[1], nominal[2]) if est is None else est
    cmd = eta if cmd is None else cmd
    be1, be2, ga1, ga2, k11, k12, k21, k22, si1, si2, al0, al1, phi, kap, dlt = gains[3:]
    beta = np.array([be1, be2])
    gam = np.array([ga1, ga2])
    k1 = np.array([k11, k12])
    k2 = np.array([k21, k22])
    sig = np.array([si1, si2])
    opt_comp, opt_adapt = options[1:3]

    # P at X_ICR0 has no slip in the nominal model, (16); the printed (16) omits the centre
    # of mass' slip X_ICR0 omega (as_printed)
    e, _, zc, zcdd = selected_loop(q, eta, q_ref, ref, gains, nominal, options, est)
    zc, zcdd, cmd_dot = command_filter(zc, zcdd, options, cmd)
    wz = zc - np.asarray(eta)
    S = beta * np.asarray(e_z) + np.abs(wz) ** gam * np.sign(wz)

    M0, C0, R0 = nominal_terms(q, eta, robot, nominal, options)
    u_eq = (
        beta / gam * np.abs(wz) ** (2 - gam) * np.sign(wz)
        + zcdd
        + np.linalg.solve(M0, C0 @ np.asarray(eta) + R0)
    )
    base = np.asarray(b0_hat) + np.abs(eta) * np.asarray(b1_hat)
    if opt_comp < 0.5:
        comp = base
    elif opt_comp < 1.5:
        comp = base * np.sign(S)
    else:
        comp = base * np.clip(S / phi, -1.0, 1.0)
    u_r = k1 * S + k2 * np.abs(S) ** sig * np.sign(S) + comp
    tau = np.linalg.solve(B_tilde(robot), M0 @ (u_eq + u_r)) / gear(robot)  # motor torque

    gS = gam * np.abs(wz) ** (gam - 1) * np.abs(S)
    d0, d1 = gS / al0, gS * np.abs(eta) / al1
    if 0.5 <= opt_adapt < 1.5:
        d0, d1 = d0 - kap * np.asarray(b0_hat), d1 - kap * np.asarray(b1_hat)
    elif opt_adapt >= 1.5:
        on = (np.abs(S) >= dlt).astype(float)
        d0, d1 = d0 * on, d1 * on
    return {
        "tau": tau, "e_z_dot": wz, "b0_hat_dot": d0, "b1_hat_dot": d1, "S": S,
        "z_c_dot": zc, "z_c_ddot": zcdd, "e": e,
        "est_dot": estimator_rates(q, eta, est, options) if len(options) > 9 else np.zeros(3),
        "cmd_dot": cmd_dot,
    }  # fmt: skip


def split_params(p):
    """robot, nominal, gains, options, plant (mode, eps, m, I) from the packed vector."""
    return p[0:9], p[9:12], p[12:30], p[30:46], p[46:51]


def true_robot(robot, plant):
    """The robot the plant is: robot's geometry and gravity with the plant's m and I."""
    a, b, c, r, _m, _I, g, n, eta_g = robot
    return np.array([a, b, c, r, plant[2], plant[3], g, n, eta_g])


def gear(robot, plant=None) -> float:
    """N eta_g: wheel torque per motor torque; eta_g the plant's (plant[4]) if given, else
    the robot's (the one the controller converts with)."""
    return robot[7] * (robot[8] if plant is None else plant[4])


def closed_loop(x, w, p):
    """Closed-loop right-hand side x_dot (14) and the recorded signals y (15)."""
    robot, nominal, gains, options, plant = split_params(p)
    q, q_ref, eta, xc = x[0:3], x[3:6], x[6:8], x[8:19]
    mu_x, mu_y, x_icr, x_icr_dot, td1, td2, v_ref, w_ref, v_ref_dot, w_ref_dot = w
    ref = (v_ref, w_ref, v_ref_dot, w_ref_dot)
    c = controller(
        q,
        eta,
        q_ref,
        ref,
        xc[0:2],
        xc[2:4],
        xc[4:6],
        robot,
        nominal,
        gains,
        options,
        xc[6:9],
        xc[9:11],
    )
    tau = c["tau"]  # the motor torque; the wheels get N eta_g times it
    etad = eta_dot(eta, gear(robot, plant) * tau, np.array([td1, td2]), x_icr, x_icr_dot, mu_x,
                   mu_y, true_robot(robot, plant), *plant[:2])  # fmt: skip
    qd = S_matrix(q[2], x_icr) @ eta
    qrd = np.array([v_ref * np.cos(q_ref[2]), v_ref * np.sin(q_ref[2]), w_ref])
    M0, C0, R0 = nominal_terms(q, eta, robot, nominal, options)
    rho = B_tilde(robot) @ (gear(robot, plant) * tau) - M0 @ etad - C0 @ eta - R0
    # S_dot along the true motion: z_c_ddot from the real kinematics (true x_icr)
    _, _, zc, zcdd = selected_loop(q, eta, q_ref, ref, gains, nominal, options, xc[6:9], x_icr)
    zcdd = command_filter(zc, zcdd, options, xc[9:11])[1]
    beta, gam = gains[3:5], gains[5:7]
    wz = c["e_z_dot"]
    S_dot = beta * wz + gam * np.abs(wz) ** (gam - 1) * (zcdd - etad)
    x_dot = np.concatenate(
        [qd, qrd, etad, wz, c["b0_hat_dot"], c["b1_hat_dot"], c["est_dot"], c["cmd_dot"]]
    )
    y = np.concatenate(
        [tau, c["S"], rho, c["z_c_dot"], c["e"], S_dot, etad, c["b0_hat_dot"], c["b1_hat_dot"]]
    )
    return x_dot, y


def rk4_step(x, W, h, p):
    """One RK4 step; W holds w at t, t + h/2, t + h as columns."""
    k1, y = closed_loop(x, W[:, 0], p)
    k2, _ = closed_loop(x + h / 2 * k1, W[:, 1], p)
    k3, _ = closed_loop(x + h / 2 * k2, W[:, 1], p)
    k4, _ = closed_loop(x + h * k3, W[:, 2], p)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), y


def lyapunov(S, S_dot, xc, xc_dot, bounds, alpha):
    bb0, bb1 = xc[2:4] - bounds[0:2], xc[4:6] - bounds[2:4]
    V = 0.5 * S @ S + 0.5 * alpha[0] * bb0 @ bb0 + 0.5 * alpha[1] * bb1 @ bb1
    V_dot = S @ S_dot + alpha[0] * bb0 @ xc_dot[2:4] + alpha[1] * bb1 @ xc_dot[4:6]
    return V, V_dot


# --- the baselines (controllers/kanayama_pi, computed_torque, smc) -----------------------------
#: their declared default gains, in declaration order (p_law = (p, these))
BASELINE_GAINS = {
    "kanayama_pi": np.array([2848.0, 583.2, 17480.0, 3579.0]),  # Kp (2), Ki (2)
    "computed_torque": np.array([24.21, 24.21, 146.5, 146.5]),  # Kp (2), Ki (2)
    "smc": np.array([23.79, 23.79, 1.505, 3.882, 0.06324, 0.1632]),  # lambda, K, phi
    "wheel_pi": np.array([82.6, 82.6, 479.9, 479.9]),  # Kp (left, right), Ki (left, right)
}


def _tracked(nominal, options, w):
    """(offset, slip) of the tracked point, as in :func:`controller`."""
    x0 = nominal[2]
    if tracks_icr_point(options):
        return x0, 0.0
    return 0.0, (x0 * w if options[0] < 0.5 else 0.0)


def baseline_controller(
    law, q, eta, q_ref, ref, e_z, robot, nominal, gains, options, lg, est=None, cmd=None
):
    """A baseline's torque from its equations, with eta_c = z_c_dot, eta_c_dot = z_c_ddot:

    kanayama_pi: tau = B~^-1 [Kp (eta_c - eta) + Ki e_z];
    computed_torque: tau = B~^-1 [M0 (eta_c_dot + Kp (eta_c - eta) + Ki e_z) + C0 eta + R0];
    smc: S = (eta_c - eta) + lambda e_z,
         tau = B~^-1 [M0 (eta_c_dot + lambda (eta_c - eta) + K sat(S / phi)) + C0 eta + R0];
    wheel_pi: tau = Kp T (eta_c - eta) + Ki T e_z per side, T = [[1, -c], [1, c]] / r.
    S is the surface (smc) or the velocity error eta_c - eta (the others). The torque
    returned is the motor's: the wheel torque above over N eta_g.
    """
    eta, e_z = np.asarray(eta, dtype=float), np.asarray(e_z, dtype=float)
    est = (q[0], q[1], nominal[2]) if est is None else est
    cmd = eta if cmd is None else cmd
    e, _, zc, zcdd = selected_loop(q, eta, q_ref, ref, gains, nominal, options, est)
    zc, zcdd, cmd_dot = command_filter(zc, zcdd, options, cmd)
    wz = zc - eta
    B = B_tilde(robot)
    M0, C0, R0 = nominal_terms(q, eta, robot, nominal, options)
    if law == "kanayama_pi":
        S = wz
        tau = np.linalg.solve(B, lg[0:2] * wz + lg[2:4] * e_z)
    elif law == "computed_torque":
        S = wz
        tau = np.linalg.solve(B, M0 @ (zcdd + lg[0:2] * wz + lg[2:4] * e_z) + C0 @ eta + R0)
    elif law == "smc":
        lam, k, phi = lg[0:2], lg[2:4], lg[4:6]
        S = wz + lam * e_z
        u = zcdd + lam * wz + k * np.clip(S / phi, -1.0, 1.0)
        tau = np.linalg.solve(B, M0 @ u + C0 @ eta + R0)
    elif law == "wheel_pi":
        # per side: Kp (w_c - w) + Ki (integral of w_c - w), wheel speeds w = T eta
        c, r = robot[2], robot[3]
        T = np.array([[1.0, -c], [1.0, c]]) / r
        S = wz
        tau = lg[0:2] * (T @ wz) + lg[2:4] * (T @ e_z)
    else:
        raise ValueError(law)
    tau = tau / gear(robot)  # the motor torque
    est_dot = estimator_rates(q, eta, est, options) if len(options) > 9 else np.zeros(3)
    return {"tau": tau, "e_z_dot": wz, "S": S, "z_c_dot": zc, "z_c_ddot": zcdd, "e": e,
            "est_dot": est_dot, "cmd_dot": cmd_dot}  # fmt: skip


def baseline_closed_loop(law, x, w, p):
    """x_dot and y of a baseline's closed loop; p = (the default's 51 parameters, its gains).

    Same x and y as :func:`closed_loop`: the b_hat states and their rates stay 0-rate.
    """
    robot, nominal, gains, options, plant = split_params(p[:N_P])
    lg = p[N_P:]
    q, q_ref, eta, xc = x[0:3], x[3:6], x[6:8], x[8:19]
    mu_x, mu_y, x_icr, x_icr_dot, td1, td2, v_ref, w_ref, v_ref_dot, w_ref_dot = w
    ref = (v_ref, w_ref, v_ref_dot, w_ref_dot)
    c = baseline_controller(
        law, q, eta, q_ref, ref, xc[0:2], robot, nominal, gains, options, lg, xc[6:9], xc[9:11]
    )
    tau = c["tau"]  # the motor torque; the wheels get N eta_g times it
    etad = eta_dot(eta, gear(robot, plant) * tau, np.array([td1, td2]), x_icr, x_icr_dot, mu_x,
                   mu_y, true_robot(robot, plant), *plant[:2])  # fmt: skip
    qd = S_matrix(q[2], x_icr) @ eta
    qrd = np.array([v_ref * np.cos(q_ref[2]), v_ref * np.sin(q_ref[2]), w_ref])
    M0, C0, R0 = nominal_terms(q, eta, robot, nominal, options)
    rho = B_tilde(robot) @ (gear(robot, plant) * tau) - M0 @ etad - C0 @ eta - R0
    _, _, zc, zcdd = selected_loop(q, eta, q_ref, ref, gains, nominal, options, xc[6:9], x_icr)
    zcdd = command_filter(zc, zcdd, options, xc[9:11])[1]
    S_dot = zcdd - etad + (lg[0:2] * c["e_z_dot"] if law == "smc" else 0.0)
    zero = np.zeros(4)
    x_dot = np.concatenate([qd, qrd, etad, c["e_z_dot"], zero, c["est_dot"], c["cmd_dot"]])
    y = np.concatenate([tau, c["S"], rho, c["z_c_dot"], c["e"], S_dot, etad, zero])
    return x_dot, y


def baseline_rk4_step(law, x, W, h, p):
    k1, y = baseline_closed_loop(law, x, W[:, 0], p)
    k2, _ = baseline_closed_loop(law, x + h / 2 * k1, W[:, 1], p)
    k3, _ = baseline_closed_loop(law, x + h / 2 * k2, W[:, 1], p)
    k4, _ = baseline_closed_loop(law, x + h * k3, W[:, 2], p)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), y


# --- the slip plant (plants/slip) ----------------------------------------------------------------
#: Pacejka shape of the slip plant: D = 1, C = 1.9, E = 0.97, B = 1/C
PAC_C, PAC_E = 1.9, 0.97


def slip_friction(s_x, s_y, mu_t, mu_l, v_s, tyre="ellipse"):
    """Ground force on a wheel per unit normal load from its slip velocity (s_x, s_y)."""
    ux, uy = s_x / v_s, s_y / v_s
    if tyre == "ellipse":
        k = 1.0 / np.sqrt(1.0 + ux * ux + uy * uy)
    else:
        rho = np.sqrt(ux * ux + uy * uy + 1e-18)
        z = rho / PAC_C
        k = np.sin(PAC_C * np.arctan(z - PAC_E * (z - np.arctan(z)))) / rho
    return -mu_t * ux * k, -mu_l * uy * k


def slip_loads(phi_x, phi_y, robot, m, h):
    """Normal loads (4,) from vertical, roll and pitch balance about the CoM at height h,
    with F_i = N_i phi_i and equal diagonal sums (no warp), solved numerically."""
    a, b, c, _r, _m, _I, g = robot[:7]
    xs = np.array([-a, b, b, -a])
    ys = np.array([c, c, -c, -c])
    A = np.array([
        np.ones(4),
        ys + h * phi_y,             # roll: sum (y_i N_i + h F_yi) = 0
        xs + h * phi_x,             # pitch: sum (x_i N_i + h F_xi) = 0
        [1.0, -1.0, 1.0, -1.0],     # N1 + N3 = N2 + N4
    ])  # fmt: skip
    return np.linalg.solve(A, np.array([m * g, 0.0, 0.0, 0.0]))


def slip_plant(xs, tau, tau_d, robot, m, I, sp, tyre="ellipse"):
    """xs_dot (7) and outputs (21: N, s_x, s_y, F_x, F_y, x_icr) of the slip plant.

    xs = [v_x, v_y, omega, spin_1..4]; sp = dict(mu_t, mu_l, rolling, h, J, v_s, drive).
    """
    a, b, c, r = robot[:4]
    vx, vy, w = xs[:3]
    spin = np.asarray(xs[3:7], dtype=float)
    xw = np.array([-a, b, b, -a])
    yw = np.array([c, c, -c, -c])
    # contact point velocity: v + omega x r_i
    cvx = vx - w * yw
    cvy = vy + w * xw
    s_x = cvx - r * spin
    s_y = cvy
    phi_x, phi_y = slip_friction(s_x, s_y, sp["mu_t"], sp["mu_l"], sp["v_s"], tyre)
    N = slip_loads(phi_x, phi_y, robot, m, sp["h"])
    Fx, Fy = N * phi_x, N * phi_y
    vx_dot = (Fx.sum() - tau_d[0]) / m + w * vy
    vy_dot = Fy.sum() / m - w * vx
    w_dot = ((xw * Fy - yw * Fx).sum() - tau_d[1]) / I
    roll = r * sp["rolling"] * N * (r * spin) / np.sqrt((r * spin) ** 2 + sp["v_s"] ** 2)
    resist = r * Fx + roll
    J = sp["J"]
    spin_dot = np.empty(4)
    for (i, j), ts in (((0, 1), tau[0]), ((2, 3), tau[1])):
        if sp["drive"] == "side":
            spin_dot[i] = spin_dot[j] = (ts - resist[i] - resist[j]) / (2 * J)
        else:
            spin_dot[i] = (ts / 2 - resist[i]) / J
            spin_dot[j] = (ts / 2 - resist[j]) / J
    x_icr = -vy * w / (w * w + 1e-6)
    out = np.concatenate([N, s_x, s_y, Fx, Fy, [x_icr]])
    return np.concatenate([[vx_dot, vy_dot, w_dot], spin_dot]), out


def slip_closed_loop(x, w, p, sp, tyre="ellipse"):
    """The closed loop on the slip plant: x (24) = [x of closed_loop (19), v_y, spin_1..4];
    returns x_dot (24), y (15 signals as closed_loop), z (21 plant outputs)."""
    robot, nominal, gains, options, plant = split_params(p)
    q, q_ref, eta, xc = x[0:3], x[3:6], x[6:8], x[8:19]
    vy, spins = x[19], x[20:24]
    mu_x, mu_y, _x_icr, _x_icr_dot, td1, td2, v_ref, w_ref, v_ref_dot, w_ref_dot = w
    sp = dict(sp)
    sp.setdefault("mu_l", mu_y)
    sp.setdefault("rolling", mu_x)
    ref = (v_ref, w_ref, v_ref_dot, w_ref_dot)
    c = controller(q, eta, q_ref, ref, xc[0:2], xc[2:4], xc[4:6], robot, nominal, gains,
                   options, xc[6:9], xc[9:11])  # fmt: skip
    tau = c["tau"]
    xs = np.array([eta[0], vy, eta[1], *spins])
    wheel = gear(robot, plant) * tau
    xs_dot, z = slip_plant(xs, wheel, (td1, td2), robot, plant[2], plant[3], sp, tyre)
    etad = np.array([xs_dot[0], xs_dot[2]])
    th = q[2]
    qd = np.array([np.cos(th) * eta[0] - np.sin(th) * vy, np.sin(th) * eta[0] + np.cos(th) * vy,
                   eta[1]])  # fmt: skip
    qrd = np.array([v_ref * np.cos(q_ref[2]), v_ref * np.sin(q_ref[2]), w_ref])
    M0, C0, R0 = nominal_terms(q, eta, robot, nominal, options)
    rho = B_tilde(robot) @ (gear(robot, plant) * tau) - M0 @ etad - C0 @ eta - R0
    # the law's S_dot along the true motion: the centre of mass' lateral velocity v_y is
    # -X_ICR omega of the constrained model
    _, _, zc, zcdd = selected_loop(q, eta, q_ref, ref, gains, nominal, options, xc[6:9],
                                   icr_w=-vy)  # fmt: skip
    zcdd = command_filter(zc, zcdd, options, xc[9:11])[1]
    beta, gam = gains[3:5], gains[5:7]
    wz = c["e_z_dot"]
    S_dot = beta * wz + gam * np.abs(wz) ** (gam - 1) * (zcdd - etad)
    x_dot = np.concatenate([qd, qrd, etad, wz, c["b0_hat_dot"], c["b1_hat_dot"], c["est_dot"],
                            c["cmd_dot"], [xs_dot[1]], xs_dot[3:7]])  # fmt: skip
    y = np.concatenate(
        [tau, c["S"], rho, c["z_c_dot"], c["e"], S_dot, etad, c["b0_hat_dot"], c["b1_hat_dot"]]
    )
    return x_dot, y, z


def baseline_slip_closed_loop(law, x, w, p, sp, tyre="ellipse"):
    """A baseline's closed loop on the slip plant: x (24) as :func:`slip_closed_loop`, p =
    (the default's 51 parameters, its gains); returns x_dot (24), y, z (21)."""
    robot, nominal, gains, options, plant = split_params(p[:N_P])
    lg = p[N_P:]
    q, q_ref, eta, xc = x[0:3], x[3:6], x[6:8], x[8:19]
    vy, spins = x[19], x[20:24]
    mu_x, mu_y, _x_icr, _x_icr_dot, td1, td2, v_ref, w_ref, v_ref_dot, w_ref_dot = w
    sp = dict(sp)
    sp.setdefault("mu_l", mu_y)
    sp.setdefault("rolling", mu_x)
    ref = (v_ref, w_ref, v_ref_dot, w_ref_dot)
    c = baseline_controller(
        law, q, eta, q_ref, ref, xc[0:2], robot, nominal, gains, options, lg, xc[6:9], xc[9:11]
    )
    tau = c["tau"]
    xs = np.array([eta[0], vy, eta[1], *spins])
    wheel = gear(robot, plant) * tau
    xs_dot, z = slip_plant(xs, wheel, (td1, td2), robot, plant[2], plant[3], sp, tyre)
    etad = np.array([xs_dot[0], xs_dot[2]])
    th = q[2]
    qd = np.array([np.cos(th) * eta[0] - np.sin(th) * vy, np.sin(th) * eta[0] + np.cos(th) * vy,
                   eta[1]])  # fmt: skip
    qrd = np.array([v_ref * np.cos(q_ref[2]), v_ref * np.sin(q_ref[2]), w_ref])
    M0, C0, R0 = nominal_terms(q, eta, robot, nominal, options)
    rho = B_tilde(robot) @ (gear(robot, plant) * tau) - M0 @ etad - C0 @ eta - R0
    # S_dot along the true motion: v_y is the constrained model's -X_ICR omega
    _, _, zc, zcdd = selected_loop(q, eta, q_ref, ref, gains, nominal, options, xc[6:9],
                                   icr_w=-vy)  # fmt: skip
    zcdd = command_filter(zc, zcdd, options, xc[9:11])[1]
    S_dot = zcdd - etad + (lg[0:2] * c["e_z_dot"] if law == "smc" else 0.0)
    zero = np.zeros(4)
    x_dot = np.concatenate([qd, qrd, etad, c["e_z_dot"], zero, c["est_dot"], c["cmd_dot"],
                            [xs_dot[1]], xs_dot[3:7]])  # fmt: skip
    y = np.concatenate([tau, c["S"], rho, c["z_c_dot"], c["e"], S_dot, etad, zero])
    return x_dot, y, z
