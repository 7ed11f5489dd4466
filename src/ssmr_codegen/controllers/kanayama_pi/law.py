"""Kanayama + PI, symbolic: tau = B~^-1 [K_p (eta_c - eta) + K_i e_z], no model."""

from __future__ import annotations

import sympy as sp

from ssmr_codegen.control import NominalModel
from ssmr_codegen.controllers import kanayama_pi
from ssmr_codegen.controllers.base import Law
from ssmr_codegen.controllers.baseline_law import Loop, hadamard, law, vec


def torque(lp: Loop, nominal: NominalModel, g: dict[str, sp.Symbol]) -> sp.Matrix:
    """[F, M] = K_p e_z_dot + K_i e_z (N, N m) through the geometric input matrix B~."""
    force = hadamard(vec(g, "pi_kp"), lp.e_z_dot) + hadamard(vec(g, "pi_ki"), lp.e_z)
    return nominal.B.LUsolve(force)


def build(nominal: NominalModel) -> Law:
    return law(kanayama_pi.GAINS, nominal, torque)
