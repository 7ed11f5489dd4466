"""What a symbolic control law hands to the code generator (SymPy; not for the runtime).

The generator wires these pieces into the closed loop by name: the layout entries the law
declared (:class:`ssmr_codegen.controllers.Declaration`) name its symbols, and every signal
it declared is read from one output row of one of its functions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import sympy as sp


@dataclass(frozen=True)
class FunctionSpec:
    """One extra generated function of the law (in ssmr_control.c).

    inputs : argument names of :data:`ssmr_codegen.codegen.functions.ARGS` (or of
        :attr:`Law.args`), in order.
    outputs : (name, matrix) pairs, in order.
    """

    name: str
    inputs: tuple[str, ...]
    outputs: tuple[tuple[str, sp.Matrix], ...]


@dataclass(frozen=True)
class Law:
    """A control law written on the shared kinematic loop.

    tau : the torque command [tau_L, tau_R], 2x1, N m, in the measured state, the reference,
        the law's states and the parameters.
    state_rates : d/dt of the law's states, in the declared order, n x 1.
    outputs : extra outputs of the generated ``controller`` after tau and xc_dot.
    symbols : every declared entry name (gains, options, states) -> its symbol.
    args : extra vector arguments its functions take (name -> symbols).
    functions : its extra generated functions.
    signals : own signal name -> (function, output, row); the function is ``controller``
        or one of :attr:`functions`, called by the closed-loop builder.
    """

    tau: sp.Matrix
    state_rates: sp.Matrix
    outputs: tuple[tuple[str, sp.Matrix], ...]
    symbols: dict[str, sp.Symbol]
    args: dict[str, tuple[sp.Symbol, ...]] = field(default_factory=dict)
    functions: tuple[FunctionSpec, ...] = ()
    signals: dict[str, tuple[str, str, int]] = field(default_factory=dict)
