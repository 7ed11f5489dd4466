"""The X_ICR that the model's own friction admits in steady turning, against the printed
X_ICR0 = -0.18 m.

The paper's plant imposes X_ICR; its friction model (per-wheel Coulomb with mu_y on the
static axle loads, ssmr_codegen.model) says where the no-slip point must be for the lateral
force and yaw moment to balance while the robot circles at constant (v, omega):

* lateral balance (body frame, v_y = -X_ICR omega constant): m v omega = sum_i F_iy, with
  F_iy = -mu_y N_i f(v_iy) and v_iy = omega (x_i - X_ICR);
* yaw balance: 0 = sum_i (x_i F_iy - y_i F_ix); the longitudinal forces are the side
  torques (and rolling resistance), so it fixes tau_R - tau_L, not X_ICR.

Three friction functions f: set-valued Coulomb (sign; a wheel with v_iy = 0 sticks and
takes any |F_iy| <= mu_y N_i), tanh(v_iy / epsilon) (the plant's regularised option), and
the slip plant of ssmr_codegen.plants.slip (forces from combined slip in a friction
ellipse, wheel spin states), whose steady state is solved from its derived equations.
"""

from __future__ import annotations

from functools import cache

import sympy as sp
from scipy.optimize import fsolve

from ssmr_codegen import model as mdl
from ssmr_codegen.paper.compare import Comparison
from ssmr_codegen.plants import slip as slip_decl
from ssmr_codegen.plants.slip import model as sm

#: the paper's robot and operating point (Section 5: v_ref = 0.5 m/s, omega_ref = 0.2 rad/s)
PAPER = {mdl.a: 0.55, mdl.b: 0.37, mdl.c: 0.315, mdl.r: 0.2, mdl.m: 116.0, mdl.g: 9.81,
         mdl.mu_x: 0.15, mdl.mu_y: 0.35}  # fmt: skip
V_PAPER, OMEGA_PAPER = 0.5, 0.2
PRINTED_X_ICR0 = -0.18
#: the plant's tanh width of the paper scenario, m/s
EPSILON_PAPER = 0.01
#: measured in MuJoCo (steady circling, the paper's convention), m
MUJOCO_MEASURED = 0.34

X = sp.Symbol("X_ICR", real=True)
F_stick = sp.Symbol("F_stick", real=True)


def _lateral_terms() -> list[tuple[sp.Expr, sp.Expr, sp.Expr]]:
    """Per wheel (x_i, N_i, v_iy) at X_ICR = X, from the model's kinematics and loads."""
    kin = mdl.kinematics()
    return [
        (x_i, n_i, kin.wheel_velocities[i, 1].subs(mdl.x_icr, X))
        for i, ((x_i, _), n_i) in enumerate(
            zip(mdl.WHEEL_POSITIONS, mdl.wheel_loads(), strict=True)
        )
    ]


@cache
def sign_friction_cases() -> list[tuple[str, sp.Expr, sp.Expr]]:
    """(case, X_ICR, condition on v omega) for omega > 0 under set-valued Coulomb friction.

    Strictly inside or outside (-a, b) every wheel slides and sum F_iy is a constant, so the
    balance holds only on a set of measure zero of v omega. On an axle (X = b or -a) that
    axle's wheels stick and carry the force F_stick the balance asks for, admissible while
    |F_stick| <= mu_y N_axle: an interval of v omega, derived here.
    """
    m, mu = mdl.m, mdl.mu_y
    w = sp.Symbol("omega", positive=True)
    terms = [(x, n, vy.subs(mdl.omega, w)) for x, n, vy in _lateral_terms()]
    out = []
    for label, axle in (("front axle sticks", mdl.b), ("rear axle sticks", -mdl.a)):
        sliding = sum(-mu * n * sp.sign(sp.factor(vy.subs(X, axle)))
                      for x, n, vy in terms if x != axle)  # fmt: skip
        capacity = mu * sum(n for x, n, _ in terms if x == axle)
        force = sp.solve(sp.Eq(m * mdl.v * w, sliding + F_stick), F_stick)[0]
        lo = sp.solve(sp.Eq(force, -capacity), mdl.v)[0] * w
        hi = sp.solve(sp.Eq(force, capacity), mdl.v)[0] * w
        cond = sp.And(sp.factor(lo) <= mdl.v * w, mdl.v * w <= sp.factor(hi))
        out.append((label, axle, cond.subs(w, mdl.omega)))
    return out


def admitted_x_icr_sign() -> sp.Piecewise:
    """X_ICR(v, omega > 0, mu_y, a, b, m) admitted by the balance under sign friction."""
    cases = sign_friction_cases()
    return sp.Piecewise(*[(x, cond) for _, x, cond in cases], (sp.nan, True))


def tanh_front_axle() -> sp.Expr:
    """X_ICR under tanh(v_iy / epsilon) friction, omega > 0, with the rear wheels fully
    sliding (tanh -> -1 there; exact to O(exp(-2 omega (a + b) / epsilon))): the lateral
    balance solved for X in closed form."""
    m, mu, eps = mdl.m, mdl.mu_y, mdl.eps
    w = sp.Symbol("omega", positive=True)
    th = sp.Symbol("tanh_front", real=True)
    terms = [(x, n, vy.subs(mdl.omega, w)) for x, n, vy in _lateral_terms()]
    lateral = sum(-mu * n * (th if x == mdl.b else -1) for x, n, _ in terms)
    t_front = sp.solve(sp.Eq(m * mdl.v * w, lateral), th)[0]
    # tanh(omega (b - X) / eps) = t_front
    sol = sp.solve(sp.Eq(w * (mdl.b - X) / eps, sp.atanh(t_front)), X)[0]
    return sp.simplify(sol.subs(w, mdl.omega))


def tanh_exact(values: dict[sp.Symbol, float], v: float, omega: float, eps: float) -> float:
    """The lateral balance with tanh friction solved numerically (all four wheels)."""
    terms = _lateral_terms()
    balance = mdl.m * mdl.v * mdl.omega + mdl.mu_y * sum(
        n * sp.tanh(vy / mdl.eps) for _, n, vy in terms
    )
    f = sp.lambdify(X, balance.subs(values).subs({mdl.v: v, mdl.omega: omega, mdl.eps: eps}))
    guess = float(tanh_front_axle().subs(values).subs({mdl.v: v, mdl.omega: omega, mdl.eps: eps}))
    return float(fsolve(lambda z: [f(z[0])], [guess], xtol=1e-14)[0])


# --- the slip plant's steady circling ---------------------------------------------------------
def slip_plant_values(
    tyre: sm.TyreKind = "ellipse",
    mu_traction: float = 1.0,
    slip_velocity: float = slip_decl.SLIP_VELOCITY,
    com_height: float = 0.0,
) -> dict[sp.Symbol, float]:
    """The paper robot's numbers for the slip plant (mu_l = mu_y0, rolling = mu_x0)."""
    r = PAPER[mdl.r]
    return {
        sm.a: PAPER[mdl.a], sm.b: PAPER[mdl.b], sm.c: PAPER[mdl.c], sm.r: r, sm.g: PAPER[mdl.g],
        sm.m: PAPER[mdl.m], sm.I: 20.0, sm.mu_t: mu_traction, sm.mu_l: PAPER[mdl.mu_y],
        sm.rolling: PAPER[mdl.mu_x], sm.h: com_height,
        sm.J: 0.5 * slip_decl.WHEEL_MASS_KG * r**2, sm.v_s: slip_velocity, sm.drive: 0.0,
        sm.tau_d[0]: 0.0, sm.tau_d[1]: 0.0,
    }  # fmt: skip


@cache
def _slip_residual(tyre: sm.TyreKind) -> sp.Matrix:
    plant = sm.slip_plant(tyre)
    return sm.inline(plant.xs_dot, tyre)


def slip_steady_state(
    v: float, omega: float, values: dict[sp.Symbol, float], tyre: sm.TyreKind = "ellipse"
) -> dict[str, float]:
    """Steady circling of the slip plant (side drive) at (v, omega): v_y, the side spins
    and torques that make every derivative of its state vanish; X_ICR = -v_y / omega."""
    sL, sR = sp.symbols("s_L s_R", real=True)
    state = {sm.v_x: v, sm.omega: omega, sm.spins[0]: sL, sm.spins[1]: sL, sm.spins[2]: sR,
             sm.spins[3]: sR}  # fmt: skip
    res = _slip_residual(tyre)
    rows = [res[0], res[1], res[2], res[3], res[5]]
    unknowns = (sm.v_y, sL, sR, sm.tau_left, sm.tau_right)
    f = sp.lambdify(unknowns, [e.xreplace(state).xreplace(values) for e in rows], "numpy")
    c, r = values[sm.c], values[sm.r]
    guess = [-values[sm.b] * omega, (v - omega * c) / r, (v + omega * c) / r, -10.0, 10.0]
    sol, _, ok, msg = fsolve(lambda z: f(*z), guess, xtol=1e-13, full_output=True)
    if ok != 1:
        raise RuntimeError(f"steady state not found: {msg}")
    names = ("v_y", "spin_left", "spin_right", "tau_left", "tau_right")
    out = {n: float(x) for n, x in zip(names, sol, strict=True)}
    return out | {"x_icr": -out["v_y"] / omega}


@cache
def verdict_numbers() -> dict[str, float]:
    """The admitted X_ICR at the paper's operating point, by friction law (m)."""
    sign = admitted_x_icr_sign().subs(PAPER).subs({mdl.v: V_PAPER, mdl.omega: OMEGA_PAPER})
    closed = (
        tanh_front_axle()
        .subs(PAPER)
        .subs({mdl.v: V_PAPER, mdl.omega: OMEGA_PAPER, mdl.eps: EPSILON_PAPER})
    )
    out = {
        "sign": float(sign),
        "tanh_closed_form": float(closed),
        "tanh": tanh_exact(PAPER, V_PAPER, OMEGA_PAPER, EPSILON_PAPER),
    }
    for tyre in sm.TYRES:
        out[f"slip_{tyre}"] = slip_steady_state(
            V_PAPER, OMEGA_PAPER, slip_plant_values(tyre), tyre
        )["x_icr"]
    for width in SLIP_WIDTHS:
        out[f"slip_ellipse_vs{width:g}"] = slip_steady_state(
            V_PAPER, OMEGA_PAPER, slip_plant_values(slip_velocity=width)
        )["x_icr"]
    return out


#: regularisation widths (m/s) of the slip plant's sweep: X_ICR tends to b as they shrink
SLIP_WIDTHS = (0.02, 0.01, 0.005)


NOTE = """\
With the model's own per-wheel Coulomb friction and static load split, steady turning admits
no X_ICR inside (-a, b): there every wheel slides, the lateral forces are fixed at mu_y g m
(b - a)/(a + b) sgn(omega), and the centripetal force m v omega can equal that for one value
of v omega only. The balance holds when one axle sticks and carries the lateral force that
is missing; the front axle can do so for -mu_y g (a - b)/(a + b) <= v omega <= mu_y g (omega
> 0), the rear only for v omega <= -mu_y g (a - b)/(a + b) < 0 (reversing into the turn).
For the paper's robot (front axle 60 % of the weight, a > b) turning forwards, the no-slip
point is the front axle, X_ICR = b = +0.37 m, for every lateral acceleration up to mu_y g;
the printed X_ICR0 = -0.18 m (behind the CoM) is admitted by none of them. Regularised
friction moves it only by the width of the regularisation: tanh(v_iy/epsilon) gives b -
(epsilon/omega) atanh(b/a - v omega (a + b)/(mu_y g a)). The slip plant (forces from
combined slip in a friction ellipse, wheel spin) puts it further behind the front axle the
wider its regularisation slip_velocity is compared with the lateral slip speeds omega (x_i -
X_ICR) of the turn (a few cm/s at the paper's 0.2 rad/s), and tends to b as slip_velocity
shrinks; it stays ahead of the centre of mass. The yaw balance does not constrain X_ICR: it
fixes the side torque difference. MuJoCo (the robot of [robot] with mu_y0 lateral friction)
measured about +0.34 m."""


def x_icr_claims() -> list[Comparison]:
    """The verdict ``x_icr0.force_balance``: derived admissible X_ICR vs the printed value."""
    nums = verdict_numbers()
    derived = admitted_x_icr_sign()
    cases = "; ".join(f"{label}: X_ICR = {sp.sstr(x)} for {sp.sstr(cond)}"
                      for label, x, cond in sign_friction_cases())  # fmt: skip
    extra = {
        "operating point": f"v = {V_PAPER:g} m/s, omega = {OMEGA_PAPER:g} rad/s, paper robot "
        "(a = 0.55, b = 0.37, m = 116, mu_y = 0.35, mu_x = 0.15)",
        "cases (omega > 0)": cases,
        "tanh closed form": sp.sstr(tanh_front_axle()),
        "x_icr_sign_m": f"{nums['sign']:.4f}",
        "x_icr_tanh_m": f"{nums['tanh']:.4f} (epsilon = {EPSILON_PAPER:g} m/s; closed form "
        f"{nums['tanh_closed_form']:.4f})",
        "x_icr_slip_ellipse_m": f"{nums['slip_ellipse']:.4f} (mu_traction = 1, slip_velocity "
        f"= {slip_decl.SLIP_VELOCITY:g} m/s)",
        "x_icr_slip_pacejka_m": f"{nums['slip_pacejka']:.4f}",
        "x_icr_slip_ellipse_by_slip_velocity_m": ", ".join(
            f"{w:g} m/s: {nums[f'slip_ellipse_vs{w:g}']:.4f}" for w in SLIP_WIDTHS
        ),
        "printed_x_icr0_m": f"{PRINTED_X_ICR0:g}",
        "mujoco_measured_m": f"about {MUJOCO_MEASURED:g}",
    }
    method = (
        "symbolic case analysis of set-valued Coulomb friction (SymPy); tanh: closed form "
        "with the rear axle saturated, then solved numerically; slip plant: steady state of "
        "its derived equations solved numerically (scipy fsolve)"
    )
    return [
        Comparison(
            "x_icr0.force_balance",
            "X_ICR admitted by the lateral force and yaw balance in steady turning",
            derived,
            sp.Float(PRINTED_X_ICR0),
            "differs",
            sp.Float(nums["sign"] - PRINTED_X_ICR0, 6),
            method,
            NOTE,
            extra,
        )
    ]
