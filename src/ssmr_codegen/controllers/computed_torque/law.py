"""Computed torque, symbolic: tau = B0^-1 [M0 (eta_c_dot + K_p e_z_dot + K_i e_z) + C0 eta + R0]."""

from __future__ import annotations

import sympy as sp

from ssmr_codegen import model as mdl
from ssmr_codegen.control import NominalModel
from ssmr_codegen.controllers import computed_torque
from ssmr_codegen.controllers.base import Law
from ssmr_codegen.controllers.baseline_law import Loop, hadamard, law, vec


def torque(lp: Loop, nominal: NominalModel, g: dict[str, sp.Symbol]) -> sp.Matrix:
    """The nominal inverse dynamics of the commanded acceleration, 2x1 (N m)."""
    u = lp.eta_c_dot + hadamard(vec(g, "ct_kp"), lp.e_z_dot) + hadamard(vec(g, "ct_ki"), lp.e_z)
    return nominal.B.LUsolve(nominal.M0 * u + nominal.C0 * mdl.eta + nominal.R0)


def build(nominal: NominalModel) -> Law:
    return law(computed_torque.GAINS, nominal, torque)
