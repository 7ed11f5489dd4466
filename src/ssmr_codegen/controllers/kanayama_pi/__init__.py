"""Kanayama's kinematic law (17) followed by a PI loop on the body velocities, no model.

What many robots ship: the velocity loop commands the traction force and yaw moment
[F, M] = K_p (eta_c - eta) + K_i e_z (e_z the integral of eta_c - eta, (19)), and the
wheel torques are tau = B~^-1 [F, M] (B~ is geometry only: r, c). No mass, inertia,
Coriolis or friction term. Declaration only (standard library); the law is :mod:`.law`.
Defaults: tuned by :mod:`ssmr_codegen.tuning` (same peak torque as the NTSMC on ``paper``).
"""

from __future__ import annotations

from ssmr_codegen.blocks import Entry
from ssmr_codegen.controllers import baseline

NAME = "kanayama_pi"
SURFACE = False  # its recorded S is the velocity error e_z_dot

GAINS: tuple[Entry, ...] = (
    Entry("pi_kp_1", "N s/m", 1e-6, 1e7, "gains.pi_kp[0]", default=2848.0,
          doc="proportional gain, force per velocity error"),
    Entry("pi_kp_2", "N m s/rad", 1e-6, 1e7, "gains.pi_kp[1]", default=583.2,
          doc="proportional gain, moment per yaw-rate error"),
    Entry("pi_ki_1", "N/m", 0.0, 1e9, "gains.pi_ki[0]", default=17480.0,
          doc="integral gain on e_z1"),
    Entry("pi_ki_2", "N m/rad", 0.0, 1e9, "gains.pi_ki[1]", default=3579.0,
          doc="integral gain on e_z2"),
)  # fmt: skip
OPTIONS: tuple[Entry, ...] = ()
STATES, SIGNALS, RECORD = baseline.STATES, baseline.SIGNALS, baseline.RECORD


def tuning(
    w: float, m0: tuple[float, float], k: tuple[float, float], robot: object = None
) -> dict[str, tuple[float, float]]:
    """A critically damped velocity loop of bandwidth w on the nominal inertia diag(M0)."""
    return {"pi_kp": (2 * w * m0[0], 2 * w * m0[1]), "pi_ki": (w * w * m0[0], w * w * m0[1])}
