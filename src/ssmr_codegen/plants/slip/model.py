"""Symbolic slip plant, derived from primitives (the model stage, like ssmr_codegen.model).

A planar rigid body (mass m, yaw inertia I about the CoM) on four wheels of radius r that
spin about their axles (inertia J each). Nothing is constrained: the body has the velocities
(v_x, v_y, omega) in its own frame, and each wheel's ground force comes from its slip
velocity through a friction law with a traction limit. X_ICR is an output, -v_y/omega.

Derivation steps (each a function below):

1. Body dynamics: Newton's law for the inertial momentum m R(theta) [v_x, v_y] and Euler's
   for the yaw, written in the body frame (:func:`body_accelerations`).
2. Contact-point velocities: the time derivative of each wheel's contact point
   [X, Y] + R(theta) [x_i, y_i], rotated into the body frame (:func:`contact_velocities`).
3. Slip velocities: the contact point's velocity relative to the ground, minus the wheel's
   rolling speed r spin_i along x (:func:`slip_velocities`).
4. Friction law per unit normal load (:func:`force_per_load`), with u = s / v_s:
   ``ellipse``  F = -N [mu_t u_x, mu_l u_y] / sqrt(1 + |u|^2) (regularised Coulomb: linear
                for |s| << v_s, on the friction ellipse (F_x/mu_t)^2 + (F_y/mu_l)^2 = N^2
                for |s| >> v_s, never outside it);
   ``pacejka``  F = -N [mu_t u_x, mu_l u_y] f(|u|)/|u|, f(s) = sin(C atan(B s - E (B s -
                atan(B s)))) with C = 1.9, E = 0.97, B = 1/C (the same initial slope as the
                ellipse law; peak 1 at |u| = 3.4, 0.988 as |u| -> oo).
5. Normal loads: vertical force balance, roll and pitch moment balance about the CoM at
   height h with the ground forces F_i = N_i phi_i, and a rigid chassis on equally stiff
   wheels (no warp: N_1 + N_3 = N_2 + N_4); solved exactly, through the front-axle and
   left-side sums (:func:`axle_side_loads`, :func:`load_split`, :func:`normal_loads`).
   With h = 0 these are the static loads of ssmr_codegen.model.wheel_loads.
6. Wheel spin: J spin_i_dot = tau_i - r F_xi - r rolling N_i sat(r spin_i) with
   sat(x) = x / sqrt(x^2 + v_s^2) (rolling resistance as a moment on the wheel). Side drive:
   the two wheels of a side are one body of inertia 2J driven by the side torque; wheel
   drive: each wheel gets half of its side's torque (:func:`spin_accelerations`).

The disturbance tau_d~ = [tau_d_t1 (N), tau_d_t2 (N m)] enters like in the paper's plant:
subtracted from the longitudinal force and the yaw moment.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from typing import Literal

import sympy as sp

from ssmr_codegen import model as mdl

TyreKind = Literal["ellipse", "pacejka"]
TYRES: tuple[TyreKind, ...] = ("ellipse", "pacejka")

# --- primitives -------------------------------------------------------------------------------
a, b, c, r, g = mdl.a, mdl.b, mdl.c, mdl.r, mdl.g
m, I = mdl.m_plant, mdl.I_plant  # the true plant's mass and inertia
v_x, omega = mdl.v, mdl.omega
v_y = sp.Symbol("v_y", real=True)
spins = sp.Matrix(sp.symbols("spin_1:5", real=True))
tau_left, tau_right = mdl.tau_left, mdl.tau_right
tau_d = sp.Matrix(sp.symbols("tau_d_t1 tau_d_t2", real=True))
mu_t = sp.Symbol("mu_traction", positive=True)
mu_l = sp.Symbol("mu_lateral", positive=True)
rolling = sp.Symbol("rolling", nonnegative=True)
h = sp.Symbol("com_height", nonnegative=True)
J = sp.Symbol("wheel_inertia", positive=True)
v_s = sp.Symbol("slip_velocity", positive=True)
drive = sp.Symbol("drive", real=True)  # 0: side (coupled), 1: wheel; a selector
#: per-unit-load forces and normal loads as intermediate symbols (staged evaluation)
phi_x = sp.Matrix(sp.symbols("phi_x1:5", real=True))
phi_y = sp.Matrix(sp.symbols("phi_y1:5", real=True))
N = sp.Matrix(sp.symbols("N_1:5", real=True))

#: Pacejka magic-formula shape (D = 1: the peak is the friction coefficient)
PACEJKA_C = sp.Rational(19, 10)
PACEJKA_E = sp.Rational(97, 100)
PACEJKA_B = 1 / PACEJKA_C
#: |u|^2 floor of the magic formula's f(|u|)/|u| (it tends to B C D = 1 at 0)
PACEJKA_FLOOR = sp.Rational(1, 10**18)
OMEGA_0 = sp.Rational(1, 1000)  # plants.slip.OMEGA_0

WHEELS = mdl.WHEEL_POSITIONS
#: wheels of each side (left: 1, 2; right: 3, 4), 0-based
SIDES = ((0, 1), (2, 3))


def _rot(angle: sp.Expr) -> sp.Matrix:
    return sp.Matrix([[sp.cos(angle), -sp.sin(angle)], [sp.sin(angle), sp.cos(angle)]])


_t = mdl.t
_th = sp.Function("theta", real=True)(_t)
_vx = sp.Function("v_x", real=True)(_t)
_vy = sp.Function("v_y", real=True)(_t)
_X = sp.Function("X", real=True)(_t)
_Y = sp.Function("Y", real=True)(_t)


def _body_frame(expr: sp.Matrix) -> sp.Matrix:
    """Substitute the time functions' derivatives and values by the plain symbols."""
    return (
        expr.subs(
            {
                sp.Derivative(_X, _t): sp.cos(_th) * _vx - sp.sin(_th) * _vy,
                sp.Derivative(_Y, _t): sp.sin(_th) * _vx + sp.cos(_th) * _vy,
            }
        )
        .subs({sp.Derivative(_th, _t): omega})
        .subs({_vx: v_x, _vy: v_y, _th: mdl.theta})
    )


@cache
def contact_velocities() -> sp.Matrix:
    """4x2: the body-frame velocity (x, y) of each wheel's contact point, m/s."""
    rows = []
    for x_i, y_i in WHEELS:
        p = sp.Matrix([_X, _Y]) + _rot(_th) * sp.Matrix([x_i, y_i])
        v_in = _body_frame(p.diff(_t))
        body = (_rot(mdl.theta).T * v_in).applyfunc(lambda e: sp.expand(mdl.pythagoras(e)))
        rows.append(list(body))
    return sp.Matrix(rows)


@cache
def body_accelerations() -> tuple[sp.Matrix, sp.Symbol, sp.Symbol, sp.Symbol]:
    """[v_x_dot, v_y_dot, omega_dot] for a body-frame force (F_x, F_y) at the CoM and a yaw
    moment M_z: from d/dt (m R(theta) [v_x, v_y]) = R(theta) [F_x, F_y] and I omega_dot = M_z.
    Returns (accelerations, F_x, F_y, M_z)."""
    F_x, F_y, M_z = sp.symbols("F_x F_y M_z", real=True)
    vx_d, vy_d = sp.symbols("vx_d vy_d", real=True)
    momentum = m * _rot(_th) * sp.Matrix([_vx, _vy])
    lhs = momentum.diff(_t).subs({sp.Derivative(_vx, _t): vx_d, sp.Derivative(_vy, _t): vy_d})
    lhs = _body_frame(lhs)
    rhs = _rot(mdl.theta) * sp.Matrix([F_x, F_y])
    sol = sp.solve(list(lhs - rhs), [vx_d, vy_d], dict=True)[0]
    acc = sp.Matrix([sp.simplify(sol[vx_d]), sp.simplify(sol[vy_d]), M_z / I])
    return acc, F_x, F_y, M_z


@cache
def slip_velocities() -> sp.Matrix:
    """4x2: (s_x, s_y) of each wheel, the contact point's sliding velocity on the ground:
    its body-frame velocity minus the rolling speed r spin_i along x, m/s."""
    vel = contact_velocities()
    return sp.Matrix([[vel[i, 0] - r * spins[i], vel[i, 1]] for i in range(4)])


def pacejka_fraction(s: sp.Expr) -> sp.Expr:
    """The magic formula's friction fraction f(s) (D = 1) at combined slip s >= 0."""
    Bs = PACEJKA_B * s
    return sp.sin(PACEJKA_C * sp.atan(Bs - PACEJKA_E * (Bs - sp.atan(Bs))))


@cache
def force_per_load(tyre: TyreKind = "ellipse") -> sp.Matrix:
    """4x2: (phi_x, phi_y) = F_i / N_i, the ground force on wheel i per unit normal load."""
    if tyre not in TYRES:
        raise ValueError(f"tyre must be one of {TYRES}, got {tyre!r}")
    s = slip_velocities()
    rows = []
    for i in range(4):
        u_x, u_y = s[i, 0] / v_s, s[i, 1] / v_s
        if tyre == "ellipse":
            k = 1 / sp.sqrt(1 + u_x**2 + u_y**2)
        else:
            rho = sp.sqrt(u_x**2 + u_y**2 + PACEJKA_FLOOR)
            k = pacejka_fraction(rho) / rho
        rows.append([-mu_t * u_x * k, -mu_l * u_y * k])
    return sp.Matrix(rows)


#: axle and side sums of the normal loads, an intermediate stage: front axle N_2 + N_3,
#: left side N_1 + N_2
N_front, N_left = sp.symbols("N_front N_left", real=True)


@cache
def load_split() -> sp.Matrix:
    """N_1..N_4 (N) from the front-axle and left-side sums (:data:`N_front`,
    :data:`N_left`), the total m g and a chassis without warp (N_1 + N_3 = N_2 + N_4)."""
    loads = list(N)
    sol = sp.solve(
        [sp.Eq(sum(loads), m * g), sp.Eq(loads[1] + loads[2], N_front),
         sp.Eq(loads[0] + loads[1], N_left), sp.Eq(loads[0] + loads[2], loads[1] + loads[3])],
        loads, dict=True,
    )[0]  # fmt: skip
    return sp.Matrix([sol[n] for n in loads])


@cache
def axle_side_loads() -> sp.Matrix:
    """[N_front, N_left] (N) in terms of the per-load forces phi (the symbols :data:`phi_x`,
    :data:`phi_y`): roll and pitch balance about the CoM at height h.

    The moment of the contact force (F_x, F_y, N) at (x_i, y_i, -h) about the CoM is
    (y_i N + h F_y, -h F_x - x_i N, .); the chassis neither rolls nor pitches. With
    F_i = N_i phi_i and the loads of :func:`load_split` these are two linear equations in
    (N_front, N_left), solved exactly (one common determinant)."""
    loads = load_split()
    roll = sum(y * n + h * n * f for (_, y), n, f in zip(WHEELS, loads, phi_y, strict=True))
    pitch = sum(-h * n * f - x * n for (x, _), n, f in zip(WHEELS, loads, phi_x, strict=True))
    A, rhs = sp.linear_eq_to_matrix([sp.expand(roll), sp.expand(pitch)], [N_front, N_left])
    A = A.applyfunc(sp.factor_terms)
    rhs = rhs.applyfunc(sp.factor_terms)
    # Cramer's rule on the 2x2 as it stands (expanding it would multiply the operations)
    det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    return sp.Matrix(
        [(A[1, 1] * rhs[0] - A[0, 1] * rhs[1]) / det, (A[0, 0] * rhs[1] - A[1, 0] * rhs[0]) / det]
    )


@cache
def normal_loads() -> sp.Matrix:
    """N_1..N_4 (N) in terms of the per-load forces phi: :func:`load_split` of
    :func:`axle_side_loads` (vertical, roll and pitch balance, no warp)."""
    sums = axle_side_loads()
    return load_split().xreplace({N_front: sums[0], N_left: sums[1]}).applyfunc(sp.cancel)


def sat(x: sp.Expr) -> sp.Expr:
    """x / sqrt(x^2 + v_s^2): the regularised sign of the rolling resistance."""
    return x / sp.sqrt(x**2 + v_s**2)


@cache
def spin_accelerations() -> sp.Matrix:
    """spin_i_dot (rad/s^2) in terms of the ground forces F_xi = N_i phi_xi (symbols), the
    side torques and the drive selector (0: side, 1: wheel; a blend, exact at 0 and 1)."""
    F_x = [N[i] * phi_x[i] for i in range(4)]
    resist = [r * F_x[i] + r * rolling * N[i] * sat(r * spins[i]) for i in range(4)]
    out = [sp.S.Zero] * 4
    for (i, j), tau_side in zip(SIDES, (tau_left, tau_right), strict=True):
        side = (tau_side - resist[i] - resist[j]) / (2 * J)  # one body, inertia 2J
        for k in (i, j):
            wheel = (tau_side / 2 - resist[k]) / J
            out[k] = (1 - drive) * side + drive * wheel
    return sp.Matrix(out)


@dataclass(frozen=True)
class SlipPlant:
    """The slip plant in stages: each stage's symbols are defined from the previous ones.

    phi : 8x1 [phi_x1..4, phi_y1..4] from the state (:func:`force_per_load`).
    sums : 2x1 [N_front, N_left] from phi (:func:`axle_side_loads`).
    loads : 4x1 N_1..4 from the sums (:func:`load_split`).
    xs_dot : 7x1 [v_x_dot, v_y_dot, omega_dot, spin_1..4_dot] from state, phi and N.
    q_dot : 3x1 [X_dot, Y_dot, theta_dot] from the state.
    outputs : 21x1 [N, slip_x, slip_y, F_x, F_y, x_icr] (plants.slip.OUTPUTS order).
    """

    phi: sp.Matrix
    sums: sp.Matrix
    loads: sp.Matrix
    xs_dot: sp.Matrix
    q_dot: sp.Matrix
    outputs: sp.Matrix


#: the slip plant's own state, in plants.slip order: (v_x, v_y, omega, spin_1..4)
STATE = (v_x, v_y, omega, *spins)


@cache
def slip_plant(tyre: TyreKind = "ellipse") -> SlipPlant:
    """Assemble the stages of the slip plant for one friction law."""
    acc, F_x, F_y, M_z = body_accelerations()
    Fx = [N[i] * phi_x[i] for i in range(4)]
    Fy = [N[i] * phi_y[i] for i in range(4)]
    total_x = sum(Fx) - tau_d[0]
    total_y = sum(Fy)
    # yaw moment of the ground forces about the CoM: x_i F_y - y_i F_x
    moment = sum(x * fy - y * fx for (x, y), fx, fy in zip(WHEELS, Fx, Fy, strict=True))
    body = acc.subs({F_x: total_x, F_y: total_y, M_z: moment - tau_d[1]})
    xs_dot = sp.Matrix([*body, *spin_accelerations()])
    phi = force_per_load(tyre)
    s = slip_velocities()
    q_dot = sp.Matrix(
        [sp.cos(mdl.theta) * v_x - sp.sin(mdl.theta) * v_y,
         sp.sin(mdl.theta) * v_x + sp.cos(mdl.theta) * v_y, omega]
    )  # fmt: skip
    x_icr = -v_y * omega / (omega**2 + OMEGA_0**2)
    outputs = sp.Matrix([*N, *s[:, 0], *s[:, 1], *Fx, *Fy, x_icr])
    phis = sp.Matrix([*phi[:, 0], *phi[:, 1]])
    return SlipPlant(phis, axle_side_loads(), load_split(), xs_dot, q_dot, outputs)


def inline(expr: sp.Matrix, tyre: TyreKind = "ellipse") -> sp.Matrix:
    """``expr`` with the stage symbols (N, phi) replaced by their definitions."""
    plant = slip_plant(tyre)
    phis = dict(zip([*phi_x, *phi_y], plant.phi, strict=True))
    sums = {N_front: plant.sums[0], N_left: plant.sums[1]}
    loads = {n: e.xreplace(sums) for n, e in zip(N, plant.loads, strict=True)}
    return expr.xreplace(loads).xreplace(sums).xreplace(phis)
