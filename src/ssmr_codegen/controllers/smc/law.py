"""Conventional SMC, symbolic: S = e_z_dot + lambda e_z, reaching law -K sat(S / phi)."""

from __future__ import annotations

import sympy as sp

from ssmr_codegen import model as mdl
from ssmr_codegen.control import NominalModel
from ssmr_codegen.controllers import smc
from ssmr_codegen.controllers.base import Law
from ssmr_codegen.controllers.baseline_law import Loop, hadamard, law, vec


def surface(lp: Loop, g: dict[str, sp.Symbol]) -> sp.Matrix:
    """S = e_z_dot + lambda e_z, 2x1 (m/s, rad/s)."""
    return lp.e_z_dot + hadamard(vec(g, "smc_lambda"), lp.e_z)


def surface_rate(e_z_ddot: sp.Matrix, e_z_dot: sp.Matrix, g: dict[str, sp.Symbol]) -> sp.Matrix:
    """S_dot = e_z_ddot + lambda e_z_dot, 2x1."""
    return e_z_ddot + hadamard(vec(g, "smc_lambda"), e_z_dot)


def torque(lp: Loop, nominal: NominalModel, g: dict[str, sp.Symbol]) -> sp.Matrix:
    """tau from S_dot = -K sat(S / phi) along the nominal model (rho = 0), 2x1 (N m)."""
    S = surface(lp, g)
    k, phi = vec(g, "smc_k"), vec(g, "smc_phi")
    sat = sp.Matrix([sp.Max(-1, sp.Min(1, S[i] / phi[i])) for i in range(2)])
    u = lp.eta_c_dot + hadamard(vec(g, "smc_lambda"), lp.e_z_dot) + hadamard(k, sat)
    return nominal.B.LUsolve(nominal.M0 * u + nominal.C0 * mdl.eta + nominal.R0)


def build(nominal: NominalModel) -> Law:
    return law(smc.GAINS, nominal, torque, surface, surface_rate)
