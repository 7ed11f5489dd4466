"""The baselines' generated sets: generated/ssmr_<law>.c, one per baseline law.

Each set holds ``controller_<law>`` (the default controller's inputs plus ``law_gains``; the
same six outputs), ``surface_rate_<law>``, ``closed_loop_<law>``, ``rk4_step_<law>`` and
the C loop ``sim_loop_<law>``. The closed loop is the default's (same x, w, y: see
:mod:`ssmr_codegen.controllers.baseline`) with p_law = (p, law gains); the plant and the
lumped uncertainty are the default set's functions, inlined.
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence
from functools import cache

import casadi as ca

from ssmr_codegen import control as ctl
from ssmr_codegen import layout
from ssmr_codegen.codegen.functions import (
    CONTROLLER_IN,
    GeneratedSet,
    Signature,
    Specs,
    args,
    control_functions,
    plant_functions,
    simulation_functions,
    sx_function,
    with_motor_torque,
)
from ssmr_codegen.controllers import BASELINES, DECLARATIONS
from ssmr_codegen.controllers.base import Law
from ssmr_codegen.controllers.baseline_law import GAINS_ARG


@cache
def baseline_law(name: str) -> Law:
    """The symbolic baseline ``name`` on the selectable nominal model."""
    built: Law = importlib.import_module(DECLARATIONS[name].law).build(ctl.selectable_nominal())
    return built


def _sig(lw: Law, names: Sequence[str]) -> Signature:
    table = args() | lw.args
    return [(n, table[n]) for n in names]


def control_set(name: str, specs: Specs | None = None) -> list[ca.Function]:
    """controller_<name> and its own functions (surface_rate_<name>)."""
    lw = baseline_law(name)
    loop = ctl.kinematic_outputs()
    controller = sx_function(
        f"controller_{name}",
        _sig(lw, (*CONTROLLER_IN, GAINS_ARG)),
        [
            ("tau", lw.tau),
            ("xc_dot", lw.state_rates),
            *lw.outputs,
            ("z_c_dot", loop.z_c_dot),
            ("e", loop.e),
            ("z_c_ddot", loop.z_c_ddot),
        ],
        specs=specs,
    )
    controller = with_motor_torque(controller)
    own = [sx_function(f"{f.name}_{name}", _sig(lw, f.inputs), list(f.outputs), specs=specs)
           for f in lw.functions]  # fmt: skip
    return [controller, *own]


def defines(name: str, prefix: str = "SSMR") -> str:
    """Index constants of the law's own gains in p_law (after the default's p)."""
    block = layout.LAW_GAINS_BLOCKS[name]
    tag = name.upper()
    n0 = len(layout.PARAMS)
    lines = [f"/* {name}: p_law = (p, its gains); index constants of its gains in p_law. */",
             f"#define {prefix}_{tag}_N_PARAM {n0 + len(block)}"]  # fmt: skip
    for i, e in enumerate(block):
        unit = f"  /* {e.unit} */" if e.unit else ""
        lines.append(f"#define {prefix}_{tag}_PARAM_{e.c_name} {n0 + i}{unit}")
    return "\n".join(lines) + "\n"


def baseline_sets(specs: Specs | None = None) -> list[GeneratedSet]:
    """One generated set per baseline; ``specs`` receives the SymPy side of each function."""
    plant = plant_functions()
    lumped = [f for f in control_functions() if f.name() == "lumped_uncertainty"]
    out = []
    for name in BASELINES:
        control = control_set(name, specs)
        sim = simulation_functions(plant, [*control, *lumped], f"_{name}", baseline_law(name))
        note = (
            f"Baseline `{name}` (src/ssmr_codegen/controllers/{name}/): the closed loop of\n"
            "ssmr_sim.c (same x, w, y) with its own controller; p_law = (p, its gains),\n"
            "the NTSMC gains in p are ignored."
        )
        out.append(GeneratedSet(f"ssmr_{name}", (*control, *sim), note, defines(name)))
    return out
