"""Kanayama's kinematic law (17) feeding a per-side wheel-speed PI loop, torque out.

What a ROS 2 robot running ``diff_drive_controller`` with a PID per wheel (effort
interface) does: the command eta_c = [v_c, omega_c] of (17) becomes wheel-speed set points
by the differential-drive inverse kinematics, w_c = T eta_c with
T = (1/r) [[1, -c], [1, c]] (left, right; rad/s), the measured body velocities become the
wheel speeds w = T eta the encoders report (no longitudinal slip, as the paper's plant), and
each side's PI loop commands its torque

    tau_side = K_p,side (w_c - w)_side + K_i,side (T e_z)_side,

T e_z being the integral of the wheel-speed error (e_z the integral of eta_c - eta, (19); T
is constant). No model: no mass, inertia, Coriolis or friction term, no sliding surface, no
Lyapunov function (the recorded S is the velocity error e_z_dot). Declaration only (standard
library); the law is :mod:`.law`. Defaults: tuned by :mod:`ssmr_codegen.tuning` (same peak
torque as the NTSMC on ``paper``).
"""

from __future__ import annotations

from typing import Any

from ssmr_codegen.blocks import Entry
from ssmr_codegen.controllers import baseline

NAME = "wheel_pi"
SURFACE = False  # its recorded S is the velocity error e_z_dot

GAINS: tuple[Entry, ...] = (
    Entry("wheel_kp_1", "N m s/rad", 1e-6, 1e7, "gains.wheel_kp[0]", default=82.6,
          doc="proportional gain of a side's wheel-speed loop, torque per wheel-speed error"),
    Entry("wheel_kp_2", "N m s/rad", 1e-6, 1e7, "gains.wheel_kp[1]", default=82.6),
    Entry("wheel_ki_1", "N m/rad", 0.0, 1e9, "gains.wheel_ki[0]", default=479.9,
          doc="integral gain of a side's wheel-speed loop, torque per wheel-angle error"),
    Entry("wheel_ki_2", "N m/rad", 0.0, 1e9, "gains.wheel_ki[1]", default=479.9),
)  # fmt: skip
OPTIONS: tuple[Entry, ...] = ()
STATES, SIGNALS, RECORD = baseline.STATES, baseline.SIGNALS, baseline.RECORD


def reflected_inertia(m0: tuple[float, float], robot: Any) -> float:
    """The inertia one side's wheels see, kg m^2: J = r^2 (M0_11 + M0_22 / c^2) / 4, the
    diagonal of T^-T M0 T^-1 (the coupling between the sides left out, as a per-wheel PID
    tuning does)."""
    return robot.r**2 * (m0[0] + m0[1] / robot.c**2) / 4.0


def tuning(
    w: float, m0: tuple[float, float], k: tuple[float, float], robot: Any
) -> dict[str, tuple[float, float]]:
    """Each side's loop critically damped at bandwidth w on its reflected inertia J:
    K_p = 2 w J, K_i = w^2 J, the same for both sides."""
    j = reflected_inertia(m0, robot)
    return {"wheel_kp": (2 * w * j, 2 * w * j), "wheel_ki": (w * w * j, w * w * j)}
