"""Feasibility of the reference before a run: the torque the nominal model needs.

The speed, yaw-rate and acceleration limits of [reference] are checked where the signals
are sampled (runtime/trajectory.check_limits). This module adds the torque: along the
reference (eta_ref = [v_ref, omega_ref], eta_ref_dot), the nominal model (the controller's
mass, inertia, friction model and mu_x0, mu_y0, x_icr0; no disturbance) needs
tau = B^-1 (M eta_ref_dot + C eta_ref + R), computed from the compiled plant_mass_forcing
(M eta_dot = B tau - C eta - R - tau_d, affine in tau; tau the motor torque, B with the
gear). Where |tau_i| exceeds [actuator] tau_max the reference cannot be followed even
without errors.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ssmr_codegen import layout
from ssmr_codegen.runtime.schema import NO_TAU_LIMIT, ConfigError, Scenario
from ssmr_codegen.runtime.signals import exogenous

#: s; the reference is checked on this grid (and at t = T)
CHECK_STEP = 0.01


def nominal_torque(s: Scenario, lib: Any, t: np.ndarray) -> np.ndarray:
    """Per-side torque (N m) the nominal model needs along the reference at the times t,
    shape (len(t), 2)."""
    p = s.params()
    P = {n: i for i, n in enumerate(layout.PARAMS)}
    robot = p[: len(layout.ROBOT)]
    # the nominal plant: the controller's friction model, mass, inertia and efficiency
    plant = np.array([p[P["friction"]], p[P["epsilon"]], s.robot.m, s.robot.I,
                      s.robot.gear_efficiency])  # fmt: skip
    world = np.array([s.nominal.mu_x0, s.nominal.mu_y0, s.nominal.x_icr0, 0.0])
    W = exogenous(s, t, s.source)
    row = {n: layout.EXOGENOUS.index(n) for n in layout.EXOGENOUS}
    fn = lib.plant_mass_forcing
    zero = np.zeros(2)
    out = np.empty((len(t), 2))
    for k in range(len(t)):
        eta = np.array([W[row["v_ref"], k], W[row["omega_ref"], k]])
        eta_dot = np.array([W[row["v_ref_dot"], k], W[row["omega_ref_dot"], k]])
        M, f0 = (np.array(a, dtype=float) for a in fn(eta, zero, zero, world, robot, plant))
        M = M.reshape(2, 2, order="F")
        B = np.empty((2, 2))
        for i in range(2):
            e = np.zeros(2)
            e[i] = 1.0
            B[:, i] = np.array(fn(eta, e, zero, world, robot, plant)[1]).ravel() - f0.ravel()
        out[k] = np.linalg.solve(B, M @ eta_dot - f0.ravel())
    return out


def check_torque(s: Scenario, lib: Any) -> None:
    """Raise ConfigError at the first time the nominal torque exceeds tau_max (if set)."""
    tau_max = s.actuator.tau_max
    if not tau_max < NO_TAU_LIMIT:
        return
    T = s.simulation.T
    t = np.append(np.arange(0.0, T, CHECK_STEP), T)
    tau = nominal_torque(s, lib, t)
    over = np.abs(tau) > tau_max
    if over.any():
        k, side = (int(x) for x in np.argwhere(over)[0])
        raise ConfigError(
            s.source,
            "actuator.tau_max",
            tau_max,
            f"infeasible: the nominal model needs {abs(tau[k, side]):.4g} N m on the "
            f"{('left', 'right')[side]} side at t = {t[k]:.6g} s to follow the reference",
        )
