"""The generated functions, as CasADi Functions built from the SymPy derivation.

Every parameter, gain and controller option is an input (see :mod:`ssmr_codegen.layout`),
so changing any of them never needs regeneration. Option-dependent parts are selected at
run time by selector inputs.
"""

from __future__ import annotations

import importlib
import itertools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import cache

import casadi as ca
import sympy as sp

from ssmr_codegen import control as ctl
from ssmr_codegen import layout
from ssmr_codegen import model as mdl
from ssmr_codegen.blocks import Block
from ssmr_codegen.codegen.translate import Translator
from ssmr_codegen.controllers import BASELINES
from ssmr_codegen.controllers.base import Law


@cache
def law() -> Law:
    """The symbolic law of the layout's controller (its ``law`` module's ``build``)."""
    module = importlib.import_module(layout.CONTROLLER.law)
    built: Law = module.build(ctl.selectable_nominal())
    return built


plant_friction_sel = sp.Symbol("plant_friction", real=True)
TAU_D_T = sp.Matrix(sp.symbols("tau_d_t1 tau_d_t2", real=True))


@cache
def symbols() -> dict[str, sp.Symbol]:
    """Layout entry name -> the SymPy symbol the derivation uses for it."""
    shared = (*mdl.q, *ctl.q_ref, *mdl.eta, mdl.a, mdl.b, mdl.c, mdl.r, mdl.m, mdl.I, mdl.g,
              ctl.mu_x0, ctl.mu_y0, ctl.x_icr0, ctl.k_x, ctl.k_y, ctl.k_theta, mdl.eps,
              mdl.mu_x, mdl.mu_y, mdl.x_icr, mdl.x_icr_dot, ctl.v_ref, ctl.omega_ref,
              ctl.v_ref_dot, ctl.omega_ref_dot, ctl.point_x, ctl.icr_margin,
              ctl.icr_obs_gain, ctl.icr_adapt_gain, ctl.command_bandwidth, ctl.v_c_max,
              ctl.omega_c_max, ctl.v_c_rate_max, ctl.omega_c_rate_max)  # fmt: skip
    out = {s.name: s for s in shared}
    # option selectors whose symbol names differ from the entry names (names are kept: they
    # order SymPy's canonical sums, and so the floating-point operations of the C)
    out |= {"nominal_model": ctl.opt_nominal, "friction": ctl.opt_friction,
            "kinematics": ctl.opt_kinematics, "plant_friction": plant_friction_sel,
            "command_filter": ctl.opt_command_filter,
            # the plant's tanh width: the model's epsilon symbol, bound to the plant's own
            # input in the plant functions (controller and plant never share a function)
            "plant_epsilon": mdl.eps,
            # the true mass and inertia: the plant model's own symbols (model.plant_model)
            "plant_m": mdl.m_plant, "plant_I": mdl.I_plant,
            "gear_ratio": mdl.gear_ratio, "gear_efficiency": mdl.gear_efficiency,
            "plant_gear_efficiency": mdl.gear_efficiency_plant}  # fmt: skip
    return out | law().symbols


def block_symbols(block: Block, *names: str) -> tuple[sp.Symbol, ...]:
    """The symbols of ``names`` (default: all) of a layout block, in block order."""
    table = symbols()
    return tuple(table[n] for n in (names or block.names))


_S = layout.STATE_BLOCK
_W = layout.EXOGENOUS_BLOCK
#: names of the sub-vectors of x and w
Q, Q_REF, ETA = ("X", "Y", "theta"), ("X_ref", "Y_ref", "theta_ref"), ("v", "omega")
XC = tuple(e.name for e in layout.CONTROLLER.states)
WORLD, TAU_D = ("mu_x", "mu_y", "x_icr", "x_icr_dot"), ("tau_d1", "tau_d2")
REF = ("v_ref", "omega_ref", "v_ref_dot", "omega_ref_dot")


@cache
def args() -> dict[str, tuple[sp.Symbol, ...]]:
    """Every vector argument of the generated functions, by name, with the symbols it holds,
    looked up by the layout's entry names."""
    return {
        "q": block_symbols(_S, *Q), "eta": block_symbols(_S, *ETA),
        "q_ref": block_symbols(_S, *Q_REF), "ref": block_symbols(_W, *REF),
        "xc": block_symbols(_S, *XC), "robot": block_symbols(layout.ROBOT_BLOCK),
        "nominal": block_symbols(layout.NOMINAL_BLOCK),
        "gains": block_symbols(layout.GAINS_BLOCK),
        "options": block_symbols(layout.OPTIONS_BLOCK), "tau": tuple(mdl.tau),
        "tau_d": tuple(TAU_D_T), "world": block_symbols(_W, *WORLD),
        "plant": block_symbols(layout.PLANT_BLOCK), "eta_dot": tuple(ctl.eta_dot_sym),
        "x_icr": (mdl.x_icr,), **law().args,
    }  # fmt: skip


def sig(*names: str) -> list[tuple[str, tuple[sp.Symbol, ...]]]:
    """A signature from argument names of :func:`args`."""
    table = args()
    return [(n, table[n]) for n in names]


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


#: exponents that lie in (0, 1) for every accepted configuration (config checks 1 < gamma < 2)
def unit_exponents() -> tuple[sp.Expr, ...]:
    """Exponents gamma_i - 1 of the law, in (0, 1) for every accepted configuration."""
    table = symbols()
    return tuple(table[n] - 1 for n in ("gamma_1", "gamma_2") if n in table)


def fast_fixed() -> dict[sp.Symbol, sp.Expr]:
    """The fast variant: options and exponents fixed before code generation
    (layout.FAST_FIXED), by entry name."""
    table = symbols()
    return {
        table[n]: sp.Integer(int(v)) if layout.PARAMS_BLOCK.entry(n).option else sp.Rational(v)
        for n, v in layout.FAST_FIXED.items()
    }


#: name -> (inputs, outputs) of Functions built from SymPy; filled only when passed in
Specs = dict[str, tuple["Signature", "Outputs"]]


def sx_function(
    name: str,
    inputs: Signature,
    outputs: Outputs,
    fixed: Mapping[sp.Symbol, sp.Expr] | None = None,
    specs: Specs | None = None,
    chosen: Mapping[sp.Symbol, sp.Expr] | None = None,
) -> ca.Function:
    """A CasADi SX Function whose vector inputs hold the given SymPy symbols, in order.

    ``fixed`` substitutes values for some symbols before translation (their inputs stay in
    the signature, unused), so the SymPy side can fold selectors and exact powers.
    ``specs``, if given, receives (inputs, outputs) under ``name`` (tests evaluate them).
    """
    if fixed:
        outputs = [(n, expr.xreplace(fixed)) for n, expr in outputs]
    if specs is not None:
        specs[name] = (inputs, outputs)
    outputs = [(n, expr.xreplace(_HEADING_ERROR_TRIG)) for n, expr in outputs]
    sx_in = [ca.SX.sym(n, len(syms)) for n, syms in inputs]
    mapping = {
        s: sx[i] for (_, syms), sx in zip(inputs, sx_in, strict=True) for i, s in enumerate(syms)
    }
    tr = Translator(mapping, chosen)
    tr.share_powers((expr for _, out in outputs for expr in out), unit_exponents())
    sx_out = ca.cse([tr.matrix(expr) for _, expr in outputs])
    return ca.Function(
        name,
        sx_in,
        sx_out,
        [n for n, _ in inputs],
        [n for n, _ in outputs],
        {"cse": True},
    )


def gear(robot: ca.SX) -> ca.SX:
    """N eta_g, wheel torque per motor torque, of a ``robot`` argument (layout.ROBOT): the
    drive train the controller converts with."""
    R = layout.ROBOT
    return robot[R.index("gear_ratio")] * robot[R.index("gear_efficiency")]


def efficiency_mismatch(robot: ca.SX, plant: ca.SX) -> ca.SX:
    """eta_g,plant / eta_g,robot - 1: the share of the drive force the true drive train
    delivers beyond (or short of) what the controller converts with; exactly 0 by default.

    The plants apply it as an added term s B~ tau (not as a factor of tau), so that with
    equal efficiencies the controller's (tau / k) * k folds to tau (CasADi) and every other
    operation of the closed loop stays as it was: the results are the same to the bit."""
    eff = plant[layout.PLANT_BLOCK.names.index("plant_gear_efficiency")]
    return eff / robot[layout.ROBOT.index("gear_efficiency")] - 1


def with_motor_torque(f: ca.Function, output: str = "tau") -> ca.Function:
    """``f`` with its wheel-torque output ``output`` (the paper's model) divided by the gear
    N eta_g of its ``robot`` argument: the torque a motor must give, which the firmware
    limits and the plant functions take. The law's own operations are unchanged, so with
    N = eta_g = 1 every output is the same to the bit (x / 1 = x)."""
    ins = [ca.SX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
    outs = f.call(ins)
    k = f.index_out(output)
    outs[k] = outs[k] / gear(ins[f.index_in("robot")])
    return ca.Function(f.name(), ins, outs, f.name_in(), f.name_out(), {"cse": True})


@dataclass(frozen=True)
class GeneratedSet:
    """The Functions of one generated C file."""

    file: str
    functions: tuple[ca.Function, ...]
    note: str = ""  # extra header lines
    defines: str = ""  # extra index constants for the .h (a baseline's own gains)
    #: extra C functions appended to the file: (definition, header declaration) pairs
    loops: tuple[tuple[str, str], ...] = ()


def plant_functions(
    fixed: Mapping[sp.Symbol, sp.Expr] | None = None,
    suffix: str = "",
    specs: Specs | None = None,
    chosen: Mapping[sp.Symbol, sp.Expr] | None = None,
) -> list[ca.Function]:
    """plant_mass_forcing, plant_dynamics, kinematics, reference (names + suffix).

    The plant is the true one (model.plant_model): its mass and inertia come from the
    ``plant`` argument (layout.PLANT_BLOCK), the ``robot`` argument gives only the geometry,
    wheel radius, gravity and drive train (its m, I are the controller's and are not read
    here). Its ``tau`` is the motor torque: the wheels get N eta_g tau with the plant's
    efficiency (:func:`gear`, :func:`efficiency_mismatch`).
    """
    red = mdl.plant_model("generic")
    R_t = ctl.decide_friction(red.R_t, plant_friction_sel)
    plant_in: Signature = sig("eta", "tau", "tau_d", "world", "robot", "plant")
    forcing = red.B_t * mdl.tau - red.C_t * mdl.eta - R_t - TAU_D_T
    at_wheels = sx_function(
        "plant_mass_forcing" + suffix,
        plant_in,
        [("M", red.M_t), ("f", forcing)],
        fixed,
        specs,
        chosen,
    )
    # the motor torque through the controller's gear, in front of the unchanged wheel-torque
    # model, and the true drive train's difference as an added drive force
    drive = drive_function()
    mf_in = [ca.SX.sym(n, len(s)) for n, s in plant_in]
    names = [n for n, _ in plant_in]
    at = dict(zip(names, mf_in, strict=True))
    wheel = at["tau"] * gear(at["robot"])
    M_w, f_w = at_wheels.call([wheel if n == "tau" else x for n, x in at.items()])
    f_w = f_w + efficiency_mismatch(at["robot"], at["plant"]) * drive(wheel, at["robot"])
    mass_forcing = ca.Function(
        "plant_mass_forcing" + suffix,
        mf_in,
        [M_w, f_w],
        names,
        ["M", "f"],
        {"cse": True},
    )
    # eta_dot = M~^-1 f, solved numerically: M~ and the forcing stay separate.
    args_ = [ca.SX.sym(n, len(s)) for n, s in plant_in]
    M, f = mass_forcing(*args_)
    eta_dot = ca.solve(M, f)
    plant = ca.Function(
        "plant_dynamics" + suffix, args_, [eta_dot], [n for n, _ in plant_in], ["eta_dot"]
    )
    if suffix:  # kinematics and reference have nothing to specialise
        return [mass_forcing, plant]
    kin = sx_function(
        "kinematics",
        sig("q", "eta", "x_icr"),
        [("q_dot", mdl.kinematics().S * mdl.eta)],
        specs=specs,
    )
    ref = sx_function(
        "reference",
        [*sig("q_ref"), ("ref", (ctl.v_ref, ctl.omega_ref))],
        [("q_ref_dot", ctl.reference_rates())],
        specs=specs,
    )
    return [mass_forcing, plant, kin, ref]


@cache
def drive_function() -> ca.Function:
    """B~ tau (N, N m): the drive force and moment of the wheel torques tau, (9); geometry
    only (r, c of ``robot``)."""
    red = mdl.plant_model("generic")
    inputs = sig("tau", "robot")
    assert red.B_t.free_symbols <= {s for _, syms in inputs for s in syms}, "B~ is geometry"
    return sx_function("drive", inputs, [("B_tau", red.B_t * mdl.tau)])


CONTROLLER_IN = ("q", "eta", "q_ref", "ref", "xc", "robot", "nominal", "gains", "options")


def control_functions(
    fixed: Mapping[sp.Symbol, sp.Expr] | None = None,
    suffix: str = "",
    specs: Specs | None = None,
    chosen: Mapping[sp.Symbol, sp.Expr] | None = None,
) -> list[ca.Function]:
    """controller, the law's own functions (NTSMC: surface, surface_rate, lyapunov) and the
    shared lumped_uncertainty (names + suffix), in the order of the generated file."""
    c = law()
    loop = ctl.kinematic_outputs()
    controller = sx_function(
        "controller" + suffix,
        sig(*CONTROLLER_IN),
        [
            ("tau", c.tau),
            ("xc_dot", c.state_rates),
            *c.outputs,
            ("z_c_dot", loop.z_c_dot),
            ("e", loop.e),
            ("z_c_ddot", loop.z_c_ddot),
        ],
        fixed,
        specs,
        chosen,
    )
    controller = with_motor_torque(controller)
    own = [sx_function(f.name + suffix, sig(*f.inputs), list(f.outputs), fixed, specs, chosen)
           for f in c.functions]  # fmt: skip
    nominal = ctl.selectable_nominal()
    rho = nominal.B * mdl.tau - nominal.M0 * ctl.eta_dot_sym - nominal.C0 * mdl.eta - nominal.R0
    lumped = sx_function(
        "lumped_uncertainty" + suffix,
        sig("q", "eta", "tau", "eta_dot", "robot", "nominal", "options"),
        [("rho", rho)],
        fixed,
        specs,
        chosen,
    )
    # the file order of before the plug-in split: controller, surface, lumped, the rest
    return [controller, *own[:1], lumped, *own[1:]]


def actuator() -> ca.Function:
    """The actuator stage: commanded -> applied torque. Identity (ideal actuators); an
    actuator model replaces this function and nothing else."""
    tau_cmd = ca.SX.sym("tau_cmd", 2)
    return ca.Function("actuator", [tau_cmd], [tau_cmd], ["tau_cmd"], ["tau"])


def sensor() -> ca.Function:
    """The sensor stage: true -> measured (q, eta). Identity (perfect measurement); a
    sensor model replaces this function and nothing else."""
    q, eta = ca.SX.sym("q", 3), ca.SX.sym("eta", 2)
    return ca.Function("sensor", [q, eta], [q, eta], ["q", "eta"], ["q_meas", "eta_meas"])


def _at(v: ca.SX, block: Block, names: Sequence[str]) -> ca.SX:
    """The entries ``names`` (contiguous, in order) of a vector laid out as ``block``."""
    return v[block.slice(*names)]


@dataclass(frozen=True)
class PlantRates:
    """What a plant adds to the closed loop at one state (see :func:`wire_closed_loop`).

    q_dot (3), eta_dot (2): the rates of the shared pose and body velocities; states: the
    rates of the plant's own states, appended to x_dot after the law's (None: it has none);
    outputs: its extra outputs of the closed loop after x_dot and y (the slip plant's z).
    """

    q_dot: ca.SX
    eta_dot: ca.SX
    states: ca.SX | None = None
    outputs: tuple[ca.SX, ...] = ()


#: a plant's part of the closed loop: (env, funcs) -> its rates. ``env`` holds every named
#: sub-vector of x, w, p and the applied torque ``tau``; the plant may add entries to it
#: (and replace functions in ``funcs``, e.g. the law's functions of the true motion)
PlantStage = Callable[[dict[str, ca.SX], dict[str, ca.Function]], PlantRates]


def constrained_plant(env: dict[str, ca.SX], funcs: dict[str, ca.Function]) -> PlantRates:
    """The paper's plant: eta_dot from plant_dynamics, q_dot from the constrained
    kinematics at the world's X_ICR."""
    plant_f = funcs["plant_dynamics"]
    eta_dot = plant_f(*[env[n] for n in plant_f.name_in()])
    q_dot = funcs["kinematics"](env["q"], env["eta"], env["x_icr"])
    return PlantRates(q_dot, eta_dot)


def wire_closed_loop(
    x: ca.SX,
    w: ca.SX,
    p: ca.SX,
    funcs: dict[str, ca.Function],
    the_law: Law,
    plant: PlantStage,
    law_gains: bool = False,
) -> tuple[ca.SX, ca.SX, tuple[ca.SX, ...]]:
    """(x_dot, y, the plant's extra outputs) of the closed loop, any plant, any law.

    Wires sensor -> controller -> actuator -> ``plant`` by argument name; every sub-vector
    of x (layout.STATE first; a plant's own states after it), w and p is looked up by the
    layout's names. ``funcs``: the controller (``controller``), the law's own functions,
    ``lumped_uncertainty`` and ``reference``, by name without suffix, plus whatever the
    plant stage reads. ``law_gains``: a baseline's own gains follow the default's p.
    """
    P = layout.PARAMS_BLOCK
    env: dict[str, ca.SX] = {
        "q": _at(x, _S, Q), "q_ref": _at(x, _S, Q_REF), "eta": _at(x, _S, ETA),
        "xc": _at(x, _S, XC), "robot": _at(p, P, layout.ROBOT),
        "nominal": _at(p, P, layout.NOMINAL), "gains": _at(p, P, layout.GAINS),
        "options": _at(p, P, layout.OPTIONS), "plant": _at(p, P, layout.PLANT_BLOCK.names),
        "world": _at(w, _W, WORLD), "tau_d": _at(w, _W, TAU_D), "ref": _at(w, _W, REF),
        "x_icr": w[_W.index("x_icr")],
    }  # fmt: skip
    if law_gains:  # a baseline's own gains, after the default's p
        env["law_gains"] = p[len(layout.PARAMS) :]
    q_meas, eta_meas = sensor()(env["q"], env["eta"])
    measured = env | {"q": q_meas, "eta": eta_meas}
    ctrl = funcs["controller"]
    outs = dict(zip(ctrl.name_out(), ctrl.call([measured[n] for n in ctrl.name_in()]), strict=True))
    env["tau"] = actuator()(outs["tau"])
    funcs = dict(funcs)
    rates = plant(env, funcs)
    env["eta_dot"] = rates.eta_dot
    q_ref_dot = funcs["reference"](env["q_ref"], _at(w, _W, REF[:2]))

    def call(name: str, **given: ca.SX) -> dict[str, ca.SX]:
        f = funcs[name]
        at = env | given
        return dict(zip(f.name_out(), f.call([at[n] for n in f.name_in()]), strict=True))

    results = {"controller": outs}
    for name in {src[0] for src in the_law.signals.values()} - {"controller"}:
        results[name] = call(name)
    # rho of (22) in the wheel torque the true drive train delivers: the controller's gear
    # (its (tau / k) * k folds back to the law's tau) plus the efficiencies' difference
    wheel = env["tau"] * gear(env["robot"])
    mismatch = efficiency_mismatch(env["robot"], env["plant"])
    rho = call("lumped_uncertainty", tau=wheel)["rho"] + mismatch * drive_function()(
        wheel, env["robot"]
    )
    tau, z_c_dot, e, eta_dot = env["tau"], outs["z_c_dot"], outs["e"], env["eta_dot"]
    value = {
        "tau_left": tau[0], "tau_right": tau[1], "rho_1": rho[0], "rho_2": rho[1],
        "v_c": z_c_dot[0], "omega_c": z_c_dot[1], "e_x": e[0], "e_y": e[1], "e_theta": e[2],
        "v_dot": eta_dot[0], "omega_dot": eta_dot[1],
    }  # fmt: skip
    value |= {n: results[f][o][i] for n, (f, o, i) in the_law.signals.items()}
    parts = [rates.q_dot, q_ref_dot, eta_dot, outs["xc_dot"]]
    x_dot = ca.vertcat(*parts, *([] if rates.states is None else [rates.states]))
    y = ca.vertcat(*[value[n] for n in layout.SIGNALS])
    return x_dot, y, rates.outputs


def rk4_function(
    name: str, closed: ca.Function, x: ca.SX, p: ca.SX, extra: Sequence[ca.SX] = ()
) -> ca.Function:
    """One classical RK4 step of ``closed`` ((x, w, p, *extra) -> (x_dot, *outputs)):
    (x, W, h, p, *extra) -> (x_next, *outputs at the step's start); W holds the RK4 samples
    of w (start, middle, end) as columns."""
    W = ca.SX.sym("W", closed.size1_in(1), layout.RK4_SAMPLES)
    h = ca.SX.sym("h")
    k1, *start = closed(x, W[:, 0], p, *extra)
    k2 = closed(x + h / 2 * k1, W[:, 1], p, *extra)[0]
    k3 = closed(x + h / 2 * k2, W[:, 1], p, *extra)[0]
    k4 = closed(x + h * k3, W[:, 2], p, *extra)[0]
    x_next = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function(
        name,
        [x, W, h, p, *extra],
        [x_next, *start],
        ["x", "W", "h", "p", *closed.name_in()[3:]],
        ["x_next", *closed.name_out()[1:]],
        {"cse": True},
    )


def simulation_functions(
    plant: Sequence[ca.Function],
    control: Sequence[ca.Function],
    suffix: str = "",
    of_law: Law | None = None,
    step: ca.Function | None = None,
) -> list[ca.Function]:
    """Closed-loop right-hand side and one RK4 step (names + suffix); without a suffix also
    the multi-step chunk and the Lyapunov map.

    The closed loop is :func:`wire_closed_loop` with the paper's plant
    (:func:`constrained_plant`). ``of_law`` is a baseline (its signals; its ``law_gains``
    argument is appended to p), default the layout's law. ``step`` replaces the RK4 step of
    this closed loop (same signature; the chunk maps it).
    """
    the_law = of_law or law()
    extra = len(the_law.args.get("law_gains", ())) if of_law is not None else 0
    funcs = {f.name().removesuffix(suffix): f for f in (*plant, *control)}
    nx, nw, np_ = len(layout.STATE), len(layout.EXOGENOUS), len(layout.PARAMS) + extra
    x, w, p = ca.SX.sym("x", nx), ca.SX.sym("w", nw), ca.SX.sym("p", np_)
    x_dot, y, _ = wire_closed_loop(x, w, p, funcs, the_law, constrained_plant, bool(extra))
    closed_loop = ca.Function(
        "closed_loop" + suffix,
        [x, w, p],
        [x_dot, y],
        ["x", "w", "p"],
        ["x_dot", "y"],
        {"cse": True},
    )
    rk4 = step or rk4_function("rk4_step" + suffix, closed_loop, x, p)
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


#: options the generic RK4 step dispatches on: one compiled step per combination, in which
#: their choices are decided at generation time (translate.Translator ``chosen``); the other
#: options stay run-time choices inside every step. Evaluating all branches of these three
#: cost the most (callgrind: ~900 of 7400 instructions per step); each further option would
#: multiply the code by its number of choices for ~100 instructions.
DISPATCHED_OPTIONS = ("nominal_model", "friction", "plant_friction")


def _choice_count(name: str) -> int:
    option = layout.PARAMS_BLOCK.entry(name).option
    assert option is not None, f"{name} is not an option"
    return len(option)


def option_choice(selector: ca.SX, n: int) -> ca.SX:
    """The branch index 0..n-1 that control.select's Piecewise takes for ``selector``:
    the first i with selector < i + 1/2, else the last (NaN included)."""
    return (n - 1) - sum(selector < i + 0.5 for i in range(n - 1))


def dispatched_step(plant: Sequence[ca.Function]) -> ca.Function:
    """rk4_step: the RK4 step of the variant the options in p select (DISPATCHED_OPTIONS).

    Every variant is the generic step with those choices decided, computed by the same
    operations as the choice taken at run time, so the result is the generic step's; the
    step is a conditional call of the variant (CasADi Switch), chosen per call from p.
    """
    table = symbols()
    kin_ref = [f for f in plant if f.name() in ("kinematics", "reference")]
    counts = [_choice_count(n) for n in DISPATCHED_OPTIONS]
    variants = []
    for combo in itertools.product(*(range(n) for n in counts)):
        chosen = {table[n]: sp.Integer(v) for n, v in zip(DISPATCHED_OPTIONS, combo, strict=True)}
        tag = "_" + "_".join(f"{n}{v}" for n, v in zip(DISPATCHED_OPTIONS, combo, strict=True))
        control = control_functions(suffix=tag, chosen=chosen)
        plant_v = [*plant_functions(suffix=tag, chosen=chosen), *kin_ref]
        variants.append(simulation_functions(plant_v, control, tag)[1])
    P = layout.PARAMS_BLOCK
    p = ca.SX.sym("p", len(layout.PARAMS))
    index: ca.SX = ca.SX(0)
    for name, n in zip(DISPATCHED_OPTIONS, counts, strict=True):
        index = index * n + option_choice(p[P.index(name)], n)
    which = ca.Function("rk4_step_variant", [p], [index], ["p"], ["variant"])
    switch = ca.Function.conditional("rk4_step_switch", variants[:-1], variants[-1])
    ins = [ca.MX.sym(variants[0].name_in(i), variants[0].sparsity_in(i)) for i in range(4)]
    return ca.Function(
        "rk4_step", ins, switch(which(ins[3]), *ins), variants[0].name_in(), variants[0].name_out()
    )


FAST_SUFFIX = "_fast"


def fast_functions(plant: Sequence[ca.Function]) -> list[ca.Function]:
    """controller_fast, closed_loop_fast, rk4_step_fast: the same signatures as the generic
    functions, specialised to :data:`FAST_FIXED` (those inputs are ignored).

    With every selector fixed the code has no conditional left but sgn/|.|, which lets
    the C compiler merge each sin/cos pair of one angle into one sincos call.
    """
    fixed = fast_fixed()
    control = control_functions(fixed, FAST_SUFFIX)
    generic_kin = [f for f in plant if f.name() in ("kinematics", "reference")]
    plant_fast = [*plant_functions(fixed, FAST_SUFFIX), *generic_kin]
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
# ... and each baseline's generated set (codegen/baselines.py)
STEP_LOOPS |= {f"ssmr_{n}": (f"sim_loop_{n}", f"rk4_step_{n}") for n in BASELINES}


def all_sets(specs: Specs | None = None) -> list[GeneratedSet]:
    """The four generated files' Functions; ``specs`` receives the SymPy side of each."""
    plant = plant_functions(specs=specs)
    control = control_functions(specs=specs)
    sim = simulation_functions(plant, control, step=dispatched_step(plant))
    return [
        GeneratedSet("ssmr_model", tuple(plant)),
        GeneratedSet("ssmr_control", tuple(control)),
        GeneratedSet("ssmr_sim", tuple(sim)),
        GeneratedSet("ssmr_fast", tuple(fast_functions(plant)), FAST_NOTE),
    ]
