"""The closed loop as NumPy code lambdified from the SymPy the C is generated from.

``make bench`` times what a researcher gets without the code generator: the same derived
expressions (:mod:`ssmr_codegen.codegen.functions` records them), turned into Python by
``sympy.lambdify`` and wired sensor -> controller -> plant the way the generated closed loop
is wired. So the NumPy and solve_ivp rows run the toolkit's own model, not a second copy of
it, and the installed package needs nothing from tests/.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ssmr_codegen import layout

State = np.ndarray  # (14,) layout.STATE
Rhs = Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, dict[str, Any]]]


def _lambdified(specs: dict[str, Any], name: str) -> Callable[..., dict[str, np.ndarray]]:
    import sympy as sp

    inputs, outputs = specs[name]
    args = [list(syms) for _, syms in inputs]
    f = sp.lambdify(args, [list(expr) for _, expr in outputs], modules="math", cse=True)
    names = [n for n, _ in outputs]

    def call(*vectors: np.ndarray) -> dict[str, np.ndarray]:
        out = f(*vectors)
        return {n: np.asarray(o, dtype=float).ravel() for n, o in zip(names, out, strict=True)}

    return call


def closed_loop(p: np.ndarray) -> Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]:
    """x_dot(x (14,), w (10,), p (layout.PARAMS)) of the default law, in Python floats.

    The options are those of ``p``, substituted before lambdify (as one would port the model
    for one configuration: the selectors fold away); every other entry of p stays an input.
    Slow to build (SymPy, ~20 s) and to call: the point of the rows that use it.
    """
    import sympy as sp

    from ssmr_codegen.codegen import functions

    table = functions.symbols()
    fixed = {
        table[e.name]: sp.Integer(int(p[i]))
        for i, e in enumerate(layout.PARAMS_BLOCK)
        if e.option is not None and e.name in table
    }
    specs: functions.Specs = {}
    functions.plant_functions(fixed=fixed, specs=specs)
    functions.control_functions(fixed=fixed, specs=specs)
    mass_forcing = _lambdified(specs, "plant_mass_forcing")
    kinematics = _lambdified(specs, "kinematics")
    reference = _lambdified(specs, "reference")
    controller = _lambdified(specs, "controller")
    S, W, P = layout.STATE_BLOCK, layout.EXOGENOUS_BLOCK, layout.PARAMS_BLOCK
    q, q_ref, eta = (
        S.slice("X", "Y", "theta"),
        S.slice("X_ref", "Y_ref", "theta_ref"),
        S.slice("v", "omega"),
    )
    xc = layout.XC
    robot, nominal = P.slice(*layout.ROBOT), P.slice(*layout.NOMINAL)
    gains, options = P.slice(*layout.GAINS), P.slice(*layout.OPTIONS)
    plant = P.slice(*layout.PLANT_BLOCK.names)
    world, tau_d = W.slice("mu_x", "mu_y", "x_icr", "x_icr_dot"), W.slice("tau_d1", "tau_d2")
    ref = W.slice("v_ref", "omega_ref", "v_ref_dot", "omega_ref_dot")
    i_icr = W.index("x_icr")

    def rhs(x: np.ndarray, w: np.ndarray, p: np.ndarray) -> np.ndarray:
        c = controller(x[q], x[eta], x[q_ref], w[ref], x[xc], p[robot], p[nominal], p[gains],
                       p[options])  # fmt: skip
        mf = mass_forcing(x[eta], c["tau"], w[tau_d], w[world], p[robot], p[plant])
        eta_dot = np.linalg.solve(mf["M"].reshape(2, 2), mf["f"])
        q_dot = kinematics(x[q], x[eta], w[i_icr : i_icr + 1])["q_dot"]
        q_ref_dot = reference(x[q_ref], w[ref][:2])["q_ref_dot"]
        return np.concatenate([q_dot, q_ref_dot, eta_dot, c["xc_dot"]])

    return rhs


def rk4_step(
    rhs: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray],
    x: np.ndarray,
    W: np.ndarray,
    h: float,
    p: np.ndarray,
) -> np.ndarray:
    """One RK4 step with w at t, t + h/2, t + h (the columns of ``W``, (10, 3))."""
    k1 = rhs(x, W[:, 0], p)
    k2 = rhs(x + h / 2 * k1, W[:, 1], p)
    k3 = rhs(x + h / 2 * k2, W[:, 1], p)
    k4 = rhs(x + h * k3, W[:, 2], p)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
