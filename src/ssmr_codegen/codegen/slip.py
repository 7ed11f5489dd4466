"""The slip plant's generated set (generated/ssmr_slip.c): CasADi Functions from
:mod:`ssmr_codegen.plants.slip.model`, the closed loop with the paper's controller, and a
checked C loop over its RK4 step.

One closed loop per friction law (plants.slip.Tyre, decided at generation time); every
number, the drive and the source of the lateral and rolling coefficients are inputs:
``ps`` (plants.slip.PARAMS). The controller is the generic one of ssmr_control.c (every
option a run-time input), reading the measured (q, eta) with eta = [v_x, omega].
"""

from __future__ import annotations

import casadi as ca
import sympy as sp

from ssmr_codegen import layout
from ssmr_codegen import model as mdl
from ssmr_codegen.codegen import functions as fn
from ssmr_codegen.codegen.emit import _sane_test, _work_arrays
from ssmr_codegen.codegen.translate import Translator
from ssmr_codegen.controllers import BASELINES
from ssmr_codegen.controllers.base import FunctionSpec, Law
from ssmr_codegen.plants import slip as decl
from ssmr_codegen.plants.slip import model as sm

NX0 = len(layout.STATE)
NXS = len(decl.STATES)
NX = NX0 + NXS
NZ = len(decl.OUTPUTS)
_ETA = layout.STATE_BLOCK.slice(*fn.ETA)


def _plant_core(
    tyre: sm.TyreKind,
    xs: ca.SX,
    tau: ca.SX,
    tau_d: ca.SX,
    world: ca.SX,
    robot: ca.SX,
    plant: ca.SX,
    ps: ca.SX,
) -> tuple[ca.SX, ca.SX]:
    """(xs_dot (7), outputs (21)) of the slip plant as SX, in stages: the
    per-load forces, the axle and side load sums from them, the wheel loads, then the
    accelerations."""
    P = decl.PARAMS
    robot_syms = fn.block_symbols(layout.ROBOT_BLOCK)
    table: dict[sp.Basic, ca.SX] = {s: xs[i] for i, s in enumerate(sm.STATE)}
    table |= {s: robot[i] for i, s in enumerate(robot_syms) if s not in (mdl.m, mdl.I)}
    # tau: the motor torque; the wheels get it through the true drive train
    wheel = tau * fn.gear(robot) * (1 + fn.efficiency_mismatch(robot, plant))
    table |= {sm.tau_left: wheel[0], sm.tau_right: wheel[1], sm.tau_d[0]: tau_d[0],
              sm.tau_d[1]: tau_d[1], sm.m: plant[2], sm.I: plant[3]}  # fmt: skip
    at = {n: ps[P.index(n)] for n in P.names}
    # the lateral and rolling coefficients: the world's mu_y(t), mu_x(t) (the scenario's
    # nominal values plus their uncertainty schedules) unless the scenario sets them
    # (a blend, exact for the flags 0 and 1)
    lat, rol = at["lateral_from_world"], at["rolling_from_world"]
    table[sm.mu_l] = lat * world[1] + (1 - lat) * at["mu_lateral"]
    table[sm.rolling] = rol * world[0] + (1 - rol) * at["rolling"]
    for s, name in ((sm.mu_t, "mu_traction"), (sm.h, "com_height"), (sm.J, "wheel_inertia"),
                    (sm.v_s, "slip_velocity"), (sm.drive, "drive")):  # fmt: skip
        table[s] = at[name]
    plant_sym = sm.slip_plant(tyre)
    tr = Translator(table)
    phi = tr.matrix(plant_sym.phi)
    table |= {s: phi[i] for i, s in enumerate([*sm.phi_x, *sm.phi_y])}
    sums = Translator(table).matrix(plant_sym.sums)
    table |= {sm.N_front: sums[0], sm.N_left: sums[1]}
    loads = Translator(table).matrix(plant_sym.loads)
    table |= {s: loads[i] for i, s in enumerate(sm.N)}
    tr3 = Translator(table)
    return tr3.matrix(plant_sym.xs_dot), tr3.matrix(plant_sym.outputs)


def plant_function(tyre: sm.TyreKind) -> ca.Function:
    """slip_plant_<tyre>: (xs[7], tau[2], tau_d[2], world[4], robot, plant, ps[9]) ->
    (xs_dot[7], z[21]); xs = [v_x, v_y, omega, spin_1..4], z in plants.slip.OUTPUTS order."""
    ins = [ca.SX.sym(n, k) for n, k in (("xs", 7), ("tau", 2), ("tau_d", 2), ("world", 4),
           ("robot", len(layout.ROBOT_BLOCK)), ("plant", len(layout.PLANT_BLOCK)),
           ("ps", len(decl.PARAMS)))]  # fmt: skip
    xs_dot, z = _plant_core(tyre, *ins)
    return ca.Function(
        "slip_plant_" + tyre,
        ins,
        [xs_dot, z],
        ["xs", "tau", "tau_d", "world", "robot", "plant", "ps"],
        ["xs_dot", "z"],
        {"cse": True},
    )


def true_motion_function(
    spec: FunctionSpec, table: dict[str, tuple[sp.Symbol, ...]], fast: bool = False
) -> ca.Function:
    """A law function of the true motion with X_ICR = -v_y / omega: its ``x_icr`` input
    becomes ``v_y``. X_ICR enters the constrained kinematics only as -X_ICR omega, so after
    expansion no division by omega is left (checked). ``table``: the argument symbols by
    name (functions.args and the law's own)."""
    swap = {mdl.x_icr: -sm.v_y / mdl.omega}
    outputs = []
    for name, expr in spec.outputs:
        e = expr.xreplace(swap).applyfunc(sp.expand)
        if any(sp.denom(sp.together(z)).has(mdl.omega) for z in e):
            raise AssertionError(f"{spec.name}: X_ICR does not enter as X_ICR omega")
        outputs.append((name, e))
    inputs = [("v_y", (sm.v_y,)) if n == "x_icr" else (n, table[n]) for n in spec.inputs]
    fixed = fn.fast_fixed() if fast else None
    return fn.sx_function(f"{spec.name}_slip", inputs, outputs, fixed)


def _reference() -> ca.Function:
    return fn.sx_function(
        "reference", [*fn.sig("q_ref"), ("ref", (fn.ctl.v_ref, fn.ctl.omega_ref))],
        [("q_ref_dot", fn.ctl.reference_rates())],
    )  # fmt: skip


def slip_plant(tyre: sm.TyreKind, x: ca.SX, ps: ca.SX, of_law: Law, fast: bool) -> fn.PlantStage:
    """The slip plant's part of the closed loop (functions.PlantStage): its state
    [v_y, spin_1..4] follows layout.STATE in ``x``; eta = [v_x, omega]. The law's functions
    of the true motion (S_dot along it) read the constrained plant's X_ICR, which enters
    only as the lateral velocity -X_ICR omega: here they read v_y itself."""
    core_in = [ca.SX.sym("xs", 7), ca.SX.sym("tau", 2), ca.SX.sym("tau_d", 2),
               ca.SX.sym("world", 4), ca.SX.sym("robot", len(layout.ROBOT_BLOCK)),
               ca.SX.sym("plant", len(layout.PLANT_BLOCK)),
               ca.SX.sym("ps", len(decl.PARAMS))]  # fmt: skip
    core = ca.Function("slip_core", core_in, list(_plant_core(tyre, *core_in)))
    table = fn.args() | of_law.args

    def stage(env: dict[str, ca.SX], funcs: dict[str, ca.Function]) -> fn.PlantRates:
        v_y = x[NX0]
        xs = ca.vertcat(env["eta"][0], v_y, env["eta"][1], x[NX0 + 1 : NX])
        xs_dot, z = core(xs, env["tau"], env["tau_d"], env["world"], env["robot"], env["plant"], ps)
        theta, vx, om = env["q"][2], env["eta"][0], env["eta"][1]
        q_dot = ca.vertcat(ca.cos(theta) * vx - ca.sin(theta) * v_y,
                           ca.sin(theta) * vx + ca.cos(theta) * v_y, om)  # fmt: skip
        env["v_y"] = v_y
        funcs |= {f.name: true_motion_function(f, table, fast) for f in of_law.functions
                  if "x_icr" in f.inputs}  # fmt: skip
        return fn.PlantRates(q_dot, ca.vertcat(xs_dot[0], xs_dot[2]),
                             ca.vertcat(xs_dot[1], xs_dot[decl.SPINS]), (z,))  # fmt: skip

    return stage


def closed_loop_functions(
    tyre: sm.TyreKind, fast: bool = False, of_law: str | None = None
) -> list[ca.Function]:
    """slip_closed_loop_<tyre> (x[19], w[10], p, ps) -> (x_dot, y, z) and
    slip_rk4_step_<tyre> (x, W[10x3], h, p, ps) -> (x_next, y, z) (y, z at the step start);
    ``fast``: the same with the controller of the fast variant (layout.FAST_FIXED; names
    end in ``_fast``), for the scenarios build.select_variant gives "fast"; ``of_law``: a
    baseline's closed loop instead (names end in ``_<law>``; p = (p, its gains), as in its
    generated set on the paper's plant).

    x = [layout.STATE, plants.slip.STATES]; the wiring is functions.wire_closed_loop, the
    constrained plant's, with :func:`slip_plant` in its place.
    """
    if of_law is None:
        the_law = fn.law()
        suffix = fn.FAST_SUFFIX if fast else ""
        control = fn.control_functions(fn.fast_fixed() if fast else None, suffix)
        n_gains = 0
    else:
        assert not fast, "a baseline has no fast variant"
        from ssmr_codegen.codegen import baselines

        the_law = baselines.baseline_law(of_law)
        suffix = f"_{of_law}"
        lumped = [f for f in fn.control_functions() if f.name() == "lumped_uncertainty"]
        control = [*baselines.control_set(of_law), *lumped]
        n_gains = len(layout.LAW_GAINS_BLOCKS[of_law])
    funcs = {f.name().removesuffix(suffix): f for f in control}
    funcs["reference"] = _reference()
    nw, np_ = len(layout.EXOGENOUS), len(layout.PARAMS) + n_gains
    x, w = ca.SX.sym("x", NX), ca.SX.sym("w", nw)
    p, ps = ca.SX.sym("p", np_), ca.SX.sym("ps", len(decl.PARAMS))
    plant = slip_plant(tyre, x, ps, the_law, fast)
    x_dot, y, (z,) = fn.wire_closed_loop(x, w, p, funcs, the_law, plant, bool(n_gains))
    tag = "_" + tyre + suffix
    closed = ca.Function(
        "slip_closed_loop" + tag, [x, w, p, ps], [x_dot, y, z],
        ["x", "w", "p", "ps"], ["x_dot", "y", "z"], {"cse": True},
    )  # fmt: skip
    return [closed, fn.rk4_function("slip_rk4_step" + tag, closed, x, p, (ps,))]


def checked_loop(tyre: str, step: ca.Function) -> tuple[str, str]:
    """``slip_loop_<tyre>`` (tyre with its variant suffix): n RK4 steps of the slip closed
    loop, stopping at the first whose state, signals or plant outputs are not finite or
    exceed layout.DIVERGENCE_BOUNDS (definition, header declaration)."""
    nw, ny = len(layout.EXOGENOUS), len(layout.SIGNALS)
    name = f"{decl.LOOP}_{tyre}"
    sane = f"{name}_sane"
    doc = (
        f"/* {name}: n steps of {step.name()} from x0[{NX}] with W[{nw}x3n] (the RK4 samples\n"
        f" * of w per step, column-major), h[1], p[{step.size1_in(3)}] and "
        f"ps[{len(decl.PARAMS)}];"
        f" writes X[{NX}xn] (state\n"
        f" * after each step), Y[{ny}xn] and Z[{NZ}xn] (signals and plant outputs at its start).\n"
        " * Stops after the first step k whose X[:, k], Y[:, k] or Z[:, k] is not finite or\n"
        " * exceeds the divergence bounds of sim_loop_checked: returns 0 when all n steps\n"
        " * passed, k + 1 when step k failed, -1 on an evaluation error or n > 2147483646. */\n"
    )
    proto = (
        f"int {name}(const casadi_real* x0, const casadi_real* W, const casadi_real* h,\n"
        "    const casadi_real* p, const casadi_real* ps, casadi_int n, casadi_real* X,\n"
        "    casadi_real* Y, casadi_real* Z)"
    )
    body = (
        f"static int {sane}(const casadi_real* x, const casadi_real* y, const casadi_real* z) {{\n"
        "  casadi_real a0 = 0.0, a1 = 0.0;\n"
        "  int i;\n"
        f"  for (i = 0; i < {NZ}; ++i) a0 += z[i] - z[i];\n"
        + _sane_test(NX, ny)
        + "}\n\n"
        + doc
        + "CASADI_SYMBOL_EXPORT "
        + proto
        + " {\n"
        + _work_arrays(step)
        + "  casadi_int k;\n"
        + "  arg[0] = x0;\n  arg[2] = h;\n  arg[3] = p;\n  arg[4] = ps;\n"
        + "  if (n > 2147483646) return -1;\n"
        + "  for (k = 0; k < n; ++k) {\n"
        + f"    arg[1] = W + {3 * nw} * k;\n"
        + f"    res[0] = X + {NX} * k;\n"
        + f"    res[1] = Y + {ny} * k;\n"
        + f"    res[2] = Z + {NZ} * k;\n"
        + f"    if ({step.name()}(arg, res, iw, w, 0)) return -1;\n"
        + f"    if (!{sane}(res[0], res[1], res[2])) return (int)(k + 1);\n"
        + "    arg[0] = res[0];\n"
        + "  }\n"
        + "  return 0;\n"
        + "}\n"
    )
    return body, doc + proto + ";\n"


NOTE = (
    "The slip plant (src/ssmr_codegen/plants/slip/model.py) in closed loop with the\n"
    "generic controller: slip_closed_loop_<tyre>, slip_rk4_step_<tyre>, slip_plant_<tyre>\n"
    "for tyre = ellipse, pacejka; the same with the fast variant's controller (names end\n"
    "in _fast, layout.py FAST_FIXED); slip_loop_<tyre>[_fast]: checked C loops of the steps.\n"
    "Each baseline law's closed loop on the slip plant: slip_closed_loop_<tyre>_<law>,\n"
    "slip_rk4_step_<tyre>_<law>, slip_loop_<tyre>_<law>, with p_law = (p, its gains) as in\n"
    "generated/ssmr_<law>.c."
)


def generated_set() -> fn.GeneratedSet:
    """generated/ssmr_slip.c: for each friction law its plant, closed loop and RK4 step
    with the default law (generic and fast), then those of every baseline law (declared in
    ssmr_codegen.controllers)."""
    functions: list[ca.Function] = []
    for tyre in sm.TYRES:
        functions += [plant_function(tyre), *closed_loop_functions(tyre)]
        functions += closed_loop_functions(tyre, fast=True)
    for tyre in sm.TYRES:
        for law in BASELINES:
            functions += closed_loop_functions(tyre, of_law=law)
    steps = {f.name(): f for f in functions}
    suffixes = ("", fn.FAST_SUFFIX, *(f"_{law}" for law in BASELINES))
    loops = tuple(
        checked_loop(t + suffix, steps[f"slip_rk4_step_{t}{suffix}"])
        for t in sm.TYRES
        for suffix in suffixes
    )
    return fn.GeneratedSet(decl.GENERATED, tuple(functions), NOTE, defines(), loops)


def defines(prefix: str = "SSMR") -> str:
    """Index constants of ps, the extra states (after layout.STATE in x; SSMR_N_SLIP_STATE
    is the length of x) and z."""
    lines = ["/* Index constants of the slip plant (src/ssmr_codegen/plants/slip). */"]
    for tag, block, offset in (("SLIP", decl.PARAMS, 0), ("SLIP_STATE", decl.STATES, NX0),
                               ("SLIP_OUT", decl.OUTPUTS, 0)):  # fmt: skip
        lines.append(f"#define {prefix}_N_{tag} {offset + len(block)}")
        for i, e in enumerate(block):
            unit = f"  /* {e.unit} */" if e.unit else ""
            lines.append(f"#define {prefix}_{tag}_{e.c_name} {offset + i}{unit}")
    for option in (decl.Drive, decl.Tyre):
        for m in option:
            lines.append(f"#define {prefix}_{option.__name__.upper()}_{m.name} {m.value}")
    return "\n".join(lines) + "\n"
