"""Wheel-speed PI, symbolic: tau = K_p T (eta_c - eta) + K_i T e_z, T = (1/r) [[1, -c], [1, c]]."""

from __future__ import annotations

import sympy as sp

from ssmr_codegen import model as mdl
from ssmr_codegen.control import NominalModel
from ssmr_codegen.controllers import wheel_pi
from ssmr_codegen.controllers.base import Law
from ssmr_codegen.controllers.baseline_law import Loop, hadamard, law, vec

#: body velocities [v, omega] -> wheel speeds [left, right] (rad/s) of the differential
#: drive (diff_drive_controller's inverse kinematics with wheel separation 2c)
WHEEL_SPEEDS = sp.Matrix([[1, -mdl.c], [1, mdl.c]]) / mdl.r


def torque(lp: Loop, nominal: NominalModel, g: dict[str, sp.Symbol]) -> sp.Matrix:
    """Per side: K_p (w_c - w) + K_i (integral of w_c - w), 2x1 (N m). No model."""
    speed_error = WHEEL_SPEEDS * lp.e_z_dot
    angle_error = WHEEL_SPEEDS * lp.e_z
    return hadamard(vec(g, "wheel_kp"), speed_error) + hadamard(vec(g, "wheel_ki"), angle_error)


def build(nominal: NominalModel) -> Law:
    return law(wheel_pi.GAINS, nominal, torque)
