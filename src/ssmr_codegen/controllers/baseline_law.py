"""The baselines' common symbolic assembly (SymPy; not for the runtime).

Each baseline is a torque (2x1, N m) written on the shared kinematic loop of
:mod:`ssmr_codegen.control`: the selected tracking error (14), the backstepping command
eta_c = z_c_dot (17), its rate z_c_ddot (18) along the nominal error dynamics, and the
integral velocity error e_z with e_z_dot = eta_c - eta (19). :func:`law` packs it as a
:class:`~ssmr_codegen.controllers.base.Law` in the layout of
:mod:`ssmr_codegen.controllers.baseline`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import sympy as sp

from ssmr_codegen import model as mdl
from ssmr_codegen.blocks import Entry
from ssmr_codegen.control import (
    ESTIMATOR_STATES,
    FILTER_STATES,
    NominalModel,
    backstepping_law,
    backstepping_rate,
    command_shaping,
    e_sym,
    eta_dot_sym,
    kinematic_outputs,
    selected_error_rate,
    selected_tracking_error,
    tracking_error_rate,
    true_point_error_rate,
)
from ssmr_codegen.controllers.base import FunctionSpec, Law

#: the states, by the default's names (only e_z is integrated by a baseline)
e_z = sp.Matrix(sp.symbols("e_z1 e_z2", real=True))
b0_hat = sp.Matrix(sp.symbols("b0_hat1 b0_hat2", real=True))
b1_hat = sp.Matrix(sp.symbols("b1_hat1 b1_hat2", real=True))
#: name of the extra parameter block of a baseline (appended to p)
GAINS_ARG = "law_gains"


@dataclass(frozen=True)
class Loop:
    """The shared kinematic loop in q, eta, q_ref, ref (selected options), all 2x1.

    eta_c : the command (17); eta_c_dot : its rate (18) along the nominal error dynamics;
    e_z_dot : eta_c - eta (19); e_z : the integral state.
    """

    eta_c: sp.Matrix
    eta_c_dot: sp.Matrix
    e_z_dot: sp.Matrix
    e_z: sp.Matrix


def loop() -> Loop:
    k = kinematic_outputs()
    return Loop(k.z_c_dot, k.z_c_ddot, k.z_c_dot - mdl.eta, e_z)


def true_command_rate() -> sp.Matrix:
    """z_c_ddot along the true kinematics (true x_icr, argument ``x_icr``), 2x1."""
    e = selected_tracking_error()
    rate = backstepping_rate(selected_error_rate(tracking_error_rate(), true_point_error_rate()))
    rate = command_shaping(backstepping_law(), rate).z_c_ddot
    return rate.xreplace(dict(zip(e_sym, e, strict=True)))


def gain_symbols(gains: tuple[Entry, ...]) -> tuple[sp.Symbol, ...]:
    """One positive symbol per declared gain, named as the entry."""
    return tuple(sp.Symbol(g.name, positive=True) for g in gains)


def law(
    gains: tuple[Entry, ...],
    nominal: NominalModel,
    torque: Callable[[Loop, NominalModel, dict[str, sp.Symbol]], sp.Matrix],
    surface: Callable[[Loop, dict[str, sp.Symbol]], sp.Matrix] | None = None,
    surface_rate: Callable[[sp.Matrix, sp.Matrix, dict[str, sp.Symbol]], sp.Matrix] | None = None,
) -> Law:
    """A baseline as a :class:`Law`: ``torque(loop, nominal, g)`` (2x1, N m), the recorded S
    (``surface(loop, g)``, default e_z_dot) and its true rate
    (``surface_rate(e_z_ddot, e_z_dot, g)``, default e_z_ddot), ``g`` the gain symbols by
    name."""
    syms = gain_symbols(gains)
    g = {s.name: s for s in syms}
    lp = loop()
    tau = torque(lp, nominal, g)
    S = surface(lp, g) if surface else lp.e_z_dot
    e_z_ddot = true_command_rate() - eta_dot_sym
    S_dot = surface_rate(e_z_ddot, lp.e_z_dot, g) if surface_rate else e_z_ddot
    zero = sp.zeros(4, 1)
    inputs = ("q", "eta", "q_ref", "ref", "eta_dot", "x_icr", "xc", "gains", "nominal",
              "options", GAINS_ARG)  # fmt: skip
    return Law(
        tau=tau,
        state_rates=sp.Matrix.vstack(lp.e_z_dot, zero, kinematic_outputs().shared_state_rates),
        outputs=(("S", S),),
        symbols={
            s.name: s for s in (*syms, *e_z, *b0_hat, *b1_hat, *ESTIMATOR_STATES, *FILTER_STATES)
        },
        args={GAINS_ARG: syms},
        functions=(FunctionSpec("surface_rate", inputs, (("S_dot", S_dot),)),),
        signals={
            "S_1": ("controller", "S", 0),
            "S_2": ("controller", "S", 1),
            "S_1_dot": ("surface_rate", "S_dot", 0),
            "S_2_dot": ("surface_rate", "S_dot", 1),
            "b0_hat1_dot": ("controller", "xc_dot", 2),
            "b0_hat2_dot": ("controller", "xc_dot", 3),
            "b1_hat1_dot": ("controller", "xc_dot", 4),
            "b1_hat2_dot": ("controller", "xc_dot", 5),
        },
    )


def vec(g: dict[str, sp.Symbol], prefix: str) -> sp.Matrix:
    """The two channel gains ``prefix_1``, ``prefix_2`` as a 2x1 column."""
    return sp.Matrix([g[f"{prefix}_1"], g[f"{prefix}_2"]])


def hadamard(a: sp.Matrix, b: sp.Matrix) -> sp.Matrix:
    return sp.Matrix([a[i] * b[i] for i in range(a.rows)])
