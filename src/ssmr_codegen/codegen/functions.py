"""The generated functions, as CasADi Functions built from the SymPy derivation.

Every parameter, gain and controller option is an input (see :mod:`ssmr_codegen.layout`),
so changing any of them never needs regeneration. Option-dependent parts are selected at
run time by selector inputs.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import cache

import casadi as ca
import sympy as sp

from ssmr_codegen import control as ctl
from ssmr_codegen import layout
from ssmr_codegen import model as mdl
from ssmr_codegen.codegen.translate import Translator
from ssmr_codegen.paper.printed_control import printed_nominal_model

ROBOT_SYMS = (mdl.a, mdl.b, mdl.c, mdl.r, mdl.m, mdl.I, mdl.g)
NOMINAL_SYMS = (ctl.mu_x0, ctl.mu_y0, ctl.x_icr0)
GAIN_SYMS = (
    ctl.k_x,
    ctl.k_y,
    ctl.k_theta,
    *ctl.beta,
    *ctl.gamma,
    *ctl.k1,
    *ctl.k2,
    *ctl.sigma,
    ctl.alpha0,
    ctl.alpha1,
    ctl.phi,
    ctl.leakage,
    ctl.dead_zone,
)
OPTION_SYMS = (
    ctl.opt_nominal,
    ctl.opt_compensation,
    ctl.opt_adaptation,
    ctl.opt_friction,
    mdl.eps,
    ctl.opt_kinematics,
)
REF_SYMS = (ctl.v_ref, ctl.omega_ref, ctl.v_ref_dot, ctl.omega_ref_dot)
XC_SYMS = (*ctl.e_z, *ctl.b0_hat, *ctl.b1_hat)
PLANT_WORLD_SYMS = (mdl.mu_x, mdl.mu_y, mdl.x_icr, mdl.x_icr_dot)
plant_friction_sel = sp.Symbol("plant_friction", real=True)
TAU_D_T = sp.Matrix(sp.symbols("tau_d_t1 tau_d_t2", real=True))

#: every vector argument of the generated functions, by name, with the symbols it holds
ARGS: dict[str, tuple[sp.Symbol, ...]] = {
    "q": tuple(mdl.q), "eta": tuple(mdl.eta), "q_ref": tuple(ctl.q_ref), "ref": REF_SYMS,
    "xc": XC_SYMS, "robot": ROBOT_SYMS, "nominal": NOMINAL_SYMS, "gains": GAIN_SYMS,
    "options": OPTION_SYMS, "tau": tuple(mdl.tau), "tau_d": tuple(TAU_D_T),
    "world": PLANT_WORLD_SYMS, "friction": (plant_friction_sel, mdl.eps),
    "eta_dot": tuple(ctl.eta_dot_sym), "x_icr": (mdl.x_icr,), "S": tuple(ctl.S_sym),
    "S_dot": tuple(ctl.S_dot_sym),
    "xc_dot": (*ctl.e_z_dot_sym, *ctl.b0_hat_dot_sym, *ctl.b1_hat_dot_sym),
    "bounds": (*ctl.b0, *ctl.b1), "alpha": (ctl.alpha0, ctl.alpha1),
}  # fmt: skip


def sig(*names: str) -> list[tuple[str, tuple[sp.Symbol, ...]]]:
    """A signature from argument names of :data:`ARGS`."""
    return [(n, ARGS[n]) for n in names]


assert len(ROBOT_SYMS) == len(layout.ROBOT) and len(GAIN_SYMS) == len(layout.GAINS)
assert len(OPTION_SYMS) == len(layout.OPTIONS) and len(NOMINAL_SYMS) == len(layout.NOMINAL)

Signature = Sequence[tuple[str, Sequence[sp.Symbol]]]


Outputs = Sequence[tuple[str, sp.MatrixBase]]

# sin/cos of the heading error e_theta = theta_ref - theta from those of theta and theta_ref,
# which every evaluation needs anyway: two libm calls fewer per closed-loop evaluation.
_e_theta = ctl.theta_ref - mdl.theta
_HEADING_ERROR_TRIG = {
    sp.sin(_e_theta): sp.sin(ctl.theta_ref) * sp.cos(mdl.theta)
    - sp.cos(ctl.theta_ref) * sp.sin(mdl.theta),
    sp.cos(_e_theta): sp.cos(ctl.theta_ref) * sp.cos(mdl.theta)
    + sp.sin(ctl.theta_ref) * sp.sin(mdl.theta),
}
_HEADING_ERROR_TRIG[sp.sin(-_e_theta)] = -_HEADING_ERROR_TRIG[sp.sin(_e_theta)]
_HEADING_ERROR_TRIG[sp.cos(-_e_theta)] = _HEADING_ERROR_TRIG[sp.cos(_e_theta)]

#: name -> (inputs, outputs) of every Function built from SymPy, for direct evaluation in tests
SYMPY_SPECS: dict[str, tuple[Signature, Outputs]] = {}


#: exponents that lie in (0, 1) for every accepted configuration (config checks 1 < gamma < 2)
UNIT_EXPONENTS = tuple(g - 1 for g in ctl.gamma)

#: the fast variant: options and exponents fixed before code generation (layout.FAST_FIXED)
FAST_FIXED: dict[sp.Symbol, sp.Expr] = {
    **{s: sp.Integer(int(layout.FAST_FIXED[n])) for s, n in zip(
        (ctl.opt_nominal, ctl.opt_compensation, ctl.opt_adaptation, ctl.opt_friction,
         plant_friction_sel),
        ("nominal_model", "compensation", "adaptation", "friction", "plant_friction"),
        strict=True)},
    **{s: sp.Rational(layout.FAST_FIXED[str(s)]) for s in (*ctl.gamma, *ctl.sigma)},
}  # fmt: skip


def sx_function(
    name: str,
    inputs: Signature,
    outputs: Outputs,
    fixed: Mapping[sp.Symbol, sp.Expr] | None = None,
) -> ca.Function:
    """A CasADi SX Function whose vector inputs hold the given SymPy symbols, in order.

    ``fixed`` substitutes values for some symbols before translation (their inputs stay in
    the signature, unused), so the SymPy side can fold selectors and exact powers.
    """
    if fixed:
        outputs = [(n, expr.xreplace(fixed)) for n, expr in outputs]
    SYMPY_SPECS[name] = (inputs, outputs)
    outputs = [(n, expr.xreplace(_HEADING_ERROR_TRIG)) for n, expr in outputs]
    sx_in = [ca.SX.sym(n, len(syms)) for n, syms in inputs]
    mapping = {
        s: sx[i] for (_, syms), sx in zip(inputs, sx_in, strict=True) for i, s in enumerate(syms)
    }
    tr = Translator(mapping)
    tr.share_powers((expr for _, out in outputs for expr in out), UNIT_EXPONENTS)
    sx_out = ca.cse([tr.matrix(expr) for _, expr in outputs])
    return ca.Function(
        name,
        sx_in,
        sx_out,
        [n for n, _ in inputs],
        [n for n, _ in outputs],
        {"cse": True},
    )


def _stack(*ms: sp.MatrixBase) -> sp.Matrix:
    return sp.Matrix.vstack(*[sp.Matrix(m) for m in ms])


def friction_direction(selector: sp.Symbol) -> Callable[[sp.Expr], sp.Expr]:
    """fsgn(x) -> sgn(x) or tanh(x/eps) by ``selector``.

    The tanh branch divides by an epsilon that is 1e-300 while the sgn branch is selected:
    the (unused) tanh then runs on a huge argument, which libm returns at once, instead of
    costing a full evaluation. The selected value is exact either way.
    """
    eps_eff = ctl.select(selector, sp.Float(1e-300), mdl.eps)
    return lambda x: ctl.select(selector, sp.sign(x), sp.tanh(x / eps_eff))


def _decide_friction(m: sp.Matrix, selector: sp.Symbol) -> sp.Matrix:
    return m.replace(mdl.fsgn, friction_direction(selector))


@cache
def selectable_nominal() -> ctl.NominalModel:
    """The controller's nominal model, chosen by opt_nominal and opt_friction."""
    models = (ctl.nominal_model("generic"), printed_nominal_model("generic"))

    def pick(attr: str) -> sp.Matrix:
        chosen = ctl.select_matrix(ctl.opt_nominal, *(getattr(m, attr) for m in models))
        return _decide_friction(chosen, ctl.opt_friction)

    return ctl.NominalModel(pick("M0"), pick("C0"), pick("R0"), pick("B"), pick("e_dot"))


@cache
def selectable_controller() -> ctl.Controller:
    """The controller with every option selectable at run time."""
    return ctl.assemble(selectable_nominal())


@dataclass(frozen=True)
class GeneratedSet:
    """The Functions of one generated C file."""

    file: str
    functions: tuple[ca.Function, ...]
    note: str = ""  # extra header lines


def plant_functions(
    fixed: Mapping[sp.Symbol, sp.Expr] | None = None, suffix: str = ""
) -> list[ca.Function]:
    """plant_mass_forcing, plant_dynamics, kinematics, reference (names + suffix)."""
    red = mdl.reduced_model("generic")
    R_t = _decide_friction(red.R_t, plant_friction_sel)
    plant_in: Signature = sig("eta", "tau", "tau_d", "world", "robot", "friction")
    forcing = red.B_t * mdl.tau - red.C_t * mdl.eta - R_t - TAU_D_T
    mass_forcing = sx_function(
        "plant_mass_forcing" + suffix, plant_in, [("M", red.M_t), ("f", forcing)], fixed
    )
    # eta_dot = M~^-1 f, solved numerically: M~ and the forcing stay separate.
    args = [ca.SX.sym(n, len(s)) for n, s in plant_in]
    M, f = mass_forcing(*args)
    eta_dot = ca.solve(M, f)
    plant = ca.Function(
        "plant_dynamics" + suffix, args, [eta_dot], [n for n, _ in plant_in], ["eta_dot"]
    )
    if suffix:  # kinematics and reference have nothing to specialise
        return [mass_forcing, plant]
    kin = sx_function(
        "kinematics",
        sig("q", "eta", "x_icr"),
        [("q_dot", mdl.kinematics().S * mdl.eta)],
    )
    ref = sx_function(
        "reference",
        [*sig("q_ref"), ("ref", (ctl.v_ref, ctl.omega_ref))],
        [("q_ref_dot", ctl.reference_rates())],
    )
    return [mass_forcing, plant, kin, ref]


CONTROLLER_IN = sig("q", "eta", "q_ref", "ref", "xc", "robot", "nominal", "gains", "options")


def control_functions(
    fixed: Mapping[sp.Symbol, sp.Expr] | None = None, suffix: str = ""
) -> list[ca.Function]:
    """controller, surface, lumped_uncertainty, surface_rate, lyapunov (names + suffix)."""
    c = selectable_controller()
    controller = sx_function(
        "controller" + suffix,
        CONTROLLER_IN,
        [
            ("tau", c.tau),
            ("xc_dot", _stack(c.e_z_dot, c.b0_hat_dot, c.b1_hat_dot)),
            ("S", c.S),
            ("z_c_dot", c.z_c_dot),
            ("e", c.e),
            ("z_c_ddot", c.z_c_ddot),
        ],
        fixed,
    )
    surface = sx_function(
        "surface" + suffix,
        sig("q", "eta", "q_ref", "ref", "xc", "gains", "nominal", "options"),
        [("S", c.S)],
        fixed,
    )
    nominal = selectable_nominal()
    rho = nominal.B * mdl.tau - nominal.M0 * ctl.eta_dot_sym - nominal.C0 * mdl.eta - nominal.R0
    lumped = sx_function(
        "lumped_uncertainty" + suffix,
        sig("q", "eta", "tau", "eta_dot", "robot", "nominal", "options"),
        [("rho", rho)],
        fixed,
    )
    # S_dot along the true motion: z_c_ddot from the real kinematics (true x_icr), (25), for
    # the tracked point; its error and rates depend on x_icr0 and opt_kinematics.
    e = ctl.selected_tracking_error()
    true_rate = ctl.selected_error_rate(ctl.tracking_error_rate(), ctl.true_point_error_rate())
    z_c_ddot_true = ctl.backstepping_rate(true_rate)
    S_dot_true = ctl.sliding_surface_rate(z_c_ddot_true - ctl.eta_dot_sym)
    S_dot_true = S_dot_true.xreplace(
        dict(zip(ctl.e_z_dot_sym, ctl.velocity_error_rate(), strict=True))
    )
    S_dot_true = S_dot_true.xreplace(dict(zip(ctl.e_sym, e, strict=True)))
    surface_rate = sx_function(
        "surface_rate" + suffix,
        sig("q", "eta", "q_ref", "ref", "eta_dot", "x_icr", "gains", "nominal", "options"),
        [("S_dot", S_dot_true)],
        fixed,
    )
    lyap = sx_function(
        "lyapunov" + suffix,
        sig("S", "S_dot", "xc", "xc_dot", "bounds", "alpha"),
        [("V", sp.Matrix([ctl.lyapunov()])), ("V_dot", sp.Matrix([ctl.lyapunov_rate()]))],
        fixed,
    )
    return [controller, surface, lumped, surface_rate, lyap]


def _split(v: ca.SX, sizes: Sequence[int]) -> list[ca.SX]:
    out, k = [], 0
    for n in sizes:
        out.append(v[k : k + n])
        k += n
    return out


def simulation_functions(
    plant: Sequence[ca.Function], control: Sequence[ca.Function], suffix: str = ""
) -> list[ca.Function]:
    """Closed-loop right-hand side and one RK4 step (names + suffix); without a suffix also
    the multi-step chunk and the Lyapunov map."""
    funcs = {f.name().removesuffix(suffix): f for f in (*plant, *control)}
    nx, nw, np_ = len(layout.STATE), len(layout.EXOGENOUS), len(layout.PARAMS)
    x, w, p = ca.SX.sym("x", nx), ca.SX.sym("w", nw), ca.SX.sym("p", np_)
    q, q_ref, eta, xc = _split(x, (3, 3, 2, 6))
    robot, nominal, gains, options, fric = _split(
        p, (len(layout.ROBOT), len(layout.NOMINAL), len(layout.GAINS), len(layout.OPTIONS), 2)
    )
    world, tau_d, ref = w[0:4], w[4:6], w[6:10]
    x_icr = w[2]
    tau, xc_dot, S, z_c_dot, e, _ = funcs["controller"](
        q, eta, q_ref, ref, xc, robot, nominal, gains, options
    )
    eta_dot = funcs["plant_dynamics"](eta, tau, tau_d, world, robot, fric)
    q_dot = funcs["kinematics"](q, eta, x_icr)
    q_ref_dot = funcs["reference"](q_ref, ref[0:2])
    rho = funcs["lumped_uncertainty"](q, eta, tau, eta_dot, robot, nominal, options)
    S_dot = funcs["surface_rate"](q, eta, q_ref, ref, eta_dot, x_icr, gains, nominal, options)
    x_dot = ca.vertcat(q_dot, q_ref_dot, eta_dot, xc_dot)
    y = ca.vertcat(tau, S, rho, z_c_dot, e, S_dot, eta_dot, xc_dot[2:6])
    assert y.shape[0] == len(layout.SIGNALS)
    closed_loop = ca.Function(
        "closed_loop" + suffix,
        [x, w, p],
        [x_dot, y],
        ["x", "w", "p"],
        ["x_dot", "y"],
        {"cse": True},
    )

    W = ca.SX.sym("W", nw, layout.RK4_SAMPLES)
    h = ca.SX.sym("h")
    k1, y0 = closed_loop(x, W[:, 0], p)
    k2, _ = closed_loop(x + h / 2 * k1, W[:, 1], p)
    k3, _ = closed_loop(x + h / 2 * k2, W[:, 1], p)
    k4, _ = closed_loop(x + h * k3, W[:, 2], p)
    x_next = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    rk4 = ca.Function(
        "rk4_step" + suffix,
        [x, W, h, p],
        [x_next, y0],
        ["x", "W", "h", "p"],
        ["x_next", "y"],
        {"cse": True},
    )
    if suffix:
        return [closed_loop, rk4]

    n = layout.CHUNK_STEPS
    acc = rk4.mapaccum("rk4_acc", n)
    x0m = ca.MX.sym("x0", nx)
    Wm = ca.MX.sym("W", nw, layout.RK4_SAMPLES * n)
    hm = ca.MX.sym("h")
    pm = ca.MX.sym("p", np_)
    Xs, Ys = acc(x0m, Wm, ca.repmat(hm, 1, n), ca.repmat(pm, 1, n))
    chunk = ca.Function("sim_chunk", [x0m, Wm, hm, pm], [Xs, Ys], ["x0", "W", "h", "p"], ["X", "Y"])
    # V and V_dot over a chunk of recorded samples; bounds and alpha shared by all samples.
    lyap_map = funcs["lyapunov"].map("lyapunov_map", "serial", n, [4, 5], [])
    return [closed_loop, rk4, chunk, lyap_map]


FAST_SUFFIX = "_fast"


def fast_functions(plant: Sequence[ca.Function]) -> list[ca.Function]:
    """controller_fast, closed_loop_fast, rk4_step_fast: the same signatures as the generic
    functions, specialised to :data:`FAST_FIXED` (those inputs are ignored).

    With every selector fixed the code has no conditional left but sgn/|.|, which lets
    the C compiler merge each sin/cos pair of one angle into one sincos call.
    """
    control = control_functions(FAST_FIXED, FAST_SUFFIX)
    generic_kin = [f for f in plant if f.name() in ("kinematics", "reference")]
    plant_fast = [*plant_functions(FAST_FIXED, FAST_SUFFIX), *generic_kin]
    closed_loop, rk4 = simulation_functions(plant_fast, control, FAST_SUFFIX)
    return [control[0], closed_loop, rk4]


FAST_NOTE = (
    "Fast variant: the closed loop specialised before code generation to\n"
    + "\n".join(
        "  " + ", ".join(f"{k} = {layout.FAST_FIXED[k]:g}" for k in keys)
        for keys in (list(layout.FAST_FIXED)[:4], list(layout.FAST_FIXED)[4:])
    )
    + "\n(src/ssmr_codegen/layout.py FAST_FIXED); those entries of p/options/gains are\n"
    "ignored, every other parameter is an input. Use it only when p holds exactly these\n"
    "values (ssmr_codegen.build.select_variant), else generated/ssmr_sim.c."
)

#: generated files with a plain C loop over their RK4 step: file -> (loop name, step name)
STEP_LOOPS = {"ssmr_sim": ("sim_loop", "rk4_step"), "ssmr_fast": ("sim_loop_fast", "rk4_step_fast")}


def all_sets() -> list[GeneratedSet]:
    plant = plant_functions()
    control = control_functions()
    sim = simulation_functions(plant, control)
    return [
        GeneratedSet("ssmr_model", tuple(plant)),
        GeneratedSet("ssmr_control", tuple(control)),
        GeneratedSet("ssmr_sim", tuple(sim)),
        GeneratedSet("ssmr_fast", tuple(fast_functions(plant)), FAST_NOTE),
    ]
