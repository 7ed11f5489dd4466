"""Symbolic model of the 4-wheel skid-steer mobile robot, derived from its constraint.

Stage 1 of the pipeline. Everything here is derived from primitives (geometry, mass,
friction coefficients and the ICR abscissa ``x_icr(t)``); nothing is typed from the paper.
Equation numbers refer to Teji, Zou, Zeleke (2024).

Conventions
-----------
* Body frame at the centre of mass, x forward, y to the left.
* Wheels 1, 2 on the left (y = +c), 3, 4 on the right (y = -c); wheels 2, 3 on the front
  axle (x = +b), wheels 1, 4 on the rear axle (x = -a). This is the numbering that makes
  the paper's (1) consistent.
* Generalized coordinates ``q = [X, Y, theta]`` (m, m, rad); pseudo-velocities
  ``eta = [v, omega]`` (m/s, rad/s) with v the longitudinal body velocity.
* Inputs ``tau = [tau_left, tau_right]`` (N m), the summed wheel torques of each side
  (a motor's torque times :data:`gear_ratio` and :data:`gear_efficiency`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from typing import Literal

import sympy as sp

FrictionKind = Literal["sign", "tanh", "generic"]
FRICTION_KINDS: tuple[FrictionKind, ...] = ("sign", "tanh")
#: The friction direction left undecided ("generic"): fsgn(x) is sgn(x) or tanh(x/eps),
#: chosen later (the code generator makes it a run-time option).
fsgn = sp.Function("fsgn", real=True)

# --- primitives -----------------------------------------------------------------------------
t = sp.Symbol("t", real=True)
a, b, c, r = sp.symbols("a b c r", positive=True)
m, I, g = sp.symbols("m I g", positive=True)
mu_x, mu_y = sp.symbols("mu_x mu_y", positive=True)
eps = sp.Symbol("epsilon", positive=True)  # friction smoothing width (m/s), tanh option
#: the true plant's mass and yaw inertia where they differ from the m, I the controller's
#: nominal model assumes (:func:`plant_model`). Named to sort where m and I sort among the
#: plant's symbols, so SymPy's canonical order of sums and products, and with it the order
#: of the generated floating-point operations, is that of the model in m, I.
m_plant, I_plant = sp.symbols("m_plant I_plant", positive=True)

#: the drive train between each side's motor and its wheels: gear ratio N (motor turns per
#: wheel turn, > 0) and efficiency eta_g (0 < eta_g <= 1). A side's wheel torque is
#: N eta_g tau_motor; the model's tau is the wheel torque (the paper's), the generated
#: controller outputs and plant inputs are motor torques (codegen/functions.py converts).
gear_ratio, gear_efficiency = sp.symbols("gear_ratio gear_efficiency", positive=True)
#: the true plant's efficiency where it differs from the one the controller converts with
gear_efficiency_plant = sp.Symbol("plant_gear_efficiency", positive=True)

# Plain symbols used by the code generator and by numerical checks.
X, Y, theta = sp.symbols("X Y theta", real=True)
v, omega = sp.symbols("v omega", real=True)
x_icr, x_icr_dot = sp.symbols("x_icr x_icr_dot", real=True)
tau_left, tau_right = sp.symbols("tau_left tau_right", real=True)
tau_d = sp.Matrix(sp.symbols("tau_d_X tau_d_Y tau_d_theta", real=True))

q = sp.Matrix([X, Y, theta])
eta = sp.Matrix([v, omega])
tau = sp.Matrix([tau_left, tau_right])

# Time-dependent counterparts, used only where a time derivative is taken.
X_t, Y_t, theta_t = (sp.Function(n, real=True)(t) for n in ("X", "Y", "theta"))
x_icr_t = sp.Function("x_icr", real=True)(t)
q_t = sp.Matrix([X_t, Y_t, theta_t])

#: Wheel contact points (x_i, y_i) in the body frame, wheels 1..4.
WHEEL_POSITIONS: tuple[tuple[sp.Expr, sp.Expr], ...] = ((-a, c), (b, c), (b, -c), (-a, -c))


def friction_sign(x: sp.Expr, kind: FrictionKind) -> sp.Expr:
    """The friction direction function: exact ``sgn(x)`` or ``tanh(x / eps)``."""
    if kind == "sign":
        return sp.sign(x)
    if kind == "tanh":
        return sp.tanh(x / eps)
    if kind == "generic":
        return fsgn(x)
    raise ValueError(f"friction kind must be one of {FRICTION_KINDS}, got {kind!r}")


def _rot(angle: sp.Expr) -> sp.Matrix:
    return sp.Matrix([[sp.cos(angle), -sp.sin(angle)], [sp.sin(angle), sp.cos(angle)]])


@dataclass(frozen=True)
class Kinematics:
    """Derived kinematic quantities.

    Attributes
    ----------
    lateral_velocity : body lateral velocity v_y from the constraint (2), m/s.
    wheel_velocities : 4x2 matrix, row i = (v_ix, v_iy) of wheel i+1 in the body frame (1).
    A : 1x3 Pfaffian constraint matrix (3).
    S : 3x2 null-space basis (5), q_dot = S eta.
    S_dot : 3x2 time derivative of S, theta and x_icr both time-varying.
    """

    lateral_velocity: sp.Expr
    wheel_velocities: sp.Matrix
    A: sp.Matrix
    S: sp.Matrix
    S_dot: sp.Matrix


@cache
def kinematics() -> Kinematics:
    """Derive (1)-(5) from the rigid-body twist and the ICR constraint (2)."""
    v_y = sp.Symbol("v_y", real=True)
    # (2): the ICR lies on the body x axis at x_icr, so the body point there has no lateral
    # velocity: v_y + x_icr * omega = 0.
    lateral = sp.solve(sp.Eq(v_y + x_icr * omega, 0), v_y)[0]
    rows = []
    for x_i, y_i in WHEEL_POSITIONS:
        # velocity of a body-fixed point: v_P = v_COM + omega x r_P
        rows.append([v - omega * y_i, lateral + omega * x_i])
    wheel_velocities = sp.Matrix(rows)

    # Inertial -> body: v = cos(th) Xd + sin(th) Yd, v_y = -sin(th) Xd + cos(th) Yd.
    Xd, Yd, thd = sp.symbols("Xd Yd thd", real=True)
    qd = sp.Matrix([Xd, Yd, thd])
    body = _rot(theta).T * sp.Matrix([Xd, Yd])
    constraint = sp.expand(body[1] + x_icr * thd)  # (2) written in q_dot
    A = sp.Matrix([[constraint.coeff(s) for s in qd]])

    # S from A and the choice eta = [v, omega]: solve A q_dot = 0, v = body[0], omega = thd.
    sol = sp.solve([constraint, body[0] - v, thd - omega], [Xd, Yd, thd], dict=True)[0]
    q_dot = sp.Matrix([sp.simplify(sol[s]) for s in qd])
    S = q_dot.jacobian(eta)

    S_t = S.subs({theta: theta_t, x_icr: x_icr_t})
    S_dot = (
        S_t.diff(t)
        .subs(
            {
                sp.Derivative(theta_t, t): omega,
                sp.Derivative(x_icr_t, t): x_icr_dot,
            }
        )
        .subs({theta_t: theta, x_icr_t: x_icr})
    )
    return Kinematics(lateral, wheel_velocities, A, S, S_dot)


def axle_loads() -> tuple[sp.Expr, sp.Expr]:
    """Static normal loads (front, rear) on each axle from force and moment balance, N."""
    n_front, n_rear = sp.symbols("N_front N_rear", positive=True)
    sol = sp.solve(
        [sp.Eq(n_front + n_rear, m * g), sp.Eq(n_front * b - n_rear * a, 0)],
        [n_front, n_rear],
        dict=True,
    )[0]
    return sol[n_front], sol[n_rear]


def wheel_loads() -> tuple[sp.Expr, ...]:
    """Normal load on wheels 1..4, N: each axle's load split equally left/right."""
    front, rear = axle_loads()
    return tuple(front / 2 if x_i == b else rear / 2 for x_i, _ in WHEEL_POSITIONS)


def _point_velocity_jacobian(x_i: sp.Expr, y_i: sp.Expr) -> sp.Matrix:
    """2x3 map from q_dot to the inertial velocity of body point (x_i, y_i)."""
    p_in = sp.Matrix([X, Y]) + _rot(theta) * sp.Matrix([x_i, y_i])
    Xd, Yd, thd = sp.symbols("Xd Yd thd", real=True)
    p_t = p_in.subs({X: X_t, Y: Y_t, theta: theta_t})
    vel = (
        p_t.diff(t)
        .subs(
            {
                sp.Derivative(X_t, t): Xd,
                sp.Derivative(Y_t, t): Yd,
                sp.Derivative(theta_t, t): thd,
            }
        )
        .subs({X_t: X, Y_t: Y, theta_t: theta})
    )
    return vel.jacobian([Xd, Yd, thd])


def pythagoras(e: sp.Expr) -> sp.Expr:
    """Reduce even powers of sines with sin^2 = 1 - cos^2 (fast and exact, unlike trigsimp)."""

    def reduce(z: sp.Expr) -> sp.Expr:
        n = int(z.exp)
        return sp.sin(z.base.args[0]) ** (n % 2) * (1 - sp.cos(z.base.args[0]) ** 2) ** (n // 2)

    return sp.expand(
        sp.expand(e).replace(
            lambda z: z.is_Pow and isinstance(z.base, sp.sin) and z.exp.is_Integer and z.exp >= 2,
            reduce,
        )
    )


def _tidy(expr: sp.Matrix) -> sp.Matrix:
    return expr.applyfunc(lambda e: sp.factor_terms(pythagoras(e)))


@dataclass(frozen=True)
class Dynamics:
    """Derived dynamic quantities of (8)-(12).

    M : 3x3 inertia matrix, from the kinetic energy.
    B : 3x2 input matrix for tau = [tau_left, tau_right].
    R : 3x1 resistive generalized force [F_rx, F_ry, M_r], inertial frame (10)-(12).
    R_body : [F_rx, F_ry] in the body frame.
    """

    M: sp.Matrix
    B: sp.Matrix
    R: sp.Matrix
    R_body: sp.Matrix


@cache
def dynamics(friction: FrictionKind = "sign") -> Dynamics:
    """Derive M, B and R of (8) by virtual work; R uses the chosen friction function."""
    kin = kinematics()
    Xd, Yd, thd = sp.symbols("Xd Yd thd", real=True)
    T_kin = sp.Rational(1, 2) * m * (Xd**2 + Yd**2) + sp.Rational(1, 2) * I * thd**2
    M = sp.hessian(T_kin, [Xd, Yd, thd])

    # Each side's torque acts at the wheel radius: a longitudinal force tau_side / r
    # along the body x axis at lateral offset +c (left) or -c (right).
    Q_drive = sp.zeros(3, 1)
    for (x_i, y_i), side_tau in zip(((0, c), (0, -c)), (tau_left, tau_right), strict=True):
        f_in = _rot(theta) * sp.Matrix([side_tau / r, 0])
        Q_drive += _point_velocity_jacobian(sp.S(x_i), y_i).T * f_in
    B = Q_drive.jacobian(tau)

    # Coulomb friction at each contact opposes that wheel's sliding velocity.
    Q_fric = sp.zeros(3, 1)
    fx_body = sp.S.Zero
    fy_body = sp.S.Zero
    for (x_i, y_i), n_i, vel in zip(
        WHEEL_POSITIONS, wheel_loads(), kin.wheel_velocities.tolist(), strict=True
    ):
        f_body = sp.Matrix(
            [
                -mu_x * n_i * friction_sign(vel[0], friction),
                -mu_y * n_i * friction_sign(vel[1], friction),
            ]
        )
        fx_body += f_body[0]
        fy_body += f_body[1]
        Q_fric += _point_velocity_jacobian(x_i, y_i).T * (_rot(theta) * f_body)
    R = -Q_fric  # R enters (8) on the left-hand side
    R_body = sp.Matrix([-fx_body, -fy_body])
    return Dynamics(M, _tidy(B), _tidy(R), _tidy(R_body))


@dataclass(frozen=True)
class ReducedModel:
    """The reduced dynamics (9): M_t eta_dot + C_t eta + R_t + tau_d_t = B_t tau.

    M_t : 2x2, C_t : 2x2, R_t : 2x1, B_t : 2x2, tau_d_t : 2x1. Depends on x_icr, x_icr_dot.
    """

    M_t: sp.Matrix
    C_t: sp.Matrix
    R_t: sp.Matrix
    B_t: sp.Matrix
    tau_d_t: sp.Matrix


@cache
def reduced_model(friction: FrictionKind = "sign") -> ReducedModel:
    """Project (8) onto the admissible motions: multiply by S^T, substitute (6)-(7)."""
    kin = kinematics()
    dyn = dynamics(friction)
    S = kin.S
    M_t = _tidy(S.T * dyn.M * S)
    C_t = _tidy(S.T * dyn.M * kin.S_dot)
    R_t = _tidy(S.T * dyn.R)
    B_t = _tidy(S.T * dyn.B)
    tau_d_t = S.T * tau_d
    return ReducedModel(M_t, C_t, R_t, B_t, tau_d_t)


def forcing(model: ReducedModel, tau_d_tilde: sp.Matrix) -> sp.Matrix:
    """Right-hand side f of M_t eta_dot = f, i.e. B_t tau - C_t eta - R_t - tau_d_t, 2x1."""
    return model.B_t * tau - model.C_t * eta - model.R_t - tau_d_tilde


def resistive_power(model: ReducedModel) -> sp.Expr:
    """eta^T R_t, W: the power the friction forces take out of the robot."""
    return sp.expand((eta.T * model.R_t)[0, 0])


@cache
def plant_model(friction: FrictionKind = "sign") -> ReducedModel:
    """The true plant: :func:`reduced_model` with the plant's mass and inertia
    (``m_plant``, ``I_plant``) substituted for m and I, in the inertia terms and in the
    normal loads of the friction alike. Geometry, gravity and wheel radius are shared."""
    swap = {m: m_plant, I: I_plant}
    red = reduced_model(friction)
    return ReducedModel(*(mat.xreplace(swap) for mat in (
        red.M_t, red.C_t, red.R_t, red.B_t, red.tau_d_t)))  # fmt: skip
