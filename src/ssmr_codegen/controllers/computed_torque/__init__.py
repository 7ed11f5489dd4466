"""(17) plus a computed-torque velocity loop on the nominal model, no robust term.

tau = B0^-1 [M0 (eta_c_dot + K_p (eta_c - eta) + K_i e_z) + C0 eta + R0] with eta_c = z_c_dot
(17), eta_c_dot = z_c_ddot (18) along the nominal error dynamics, e_z the integral of
eta_c - eta (19). With an exact model the velocity error obeys
e_z'' + K_p e_z' + K_i e_z = 0. Declaration only (standard library); the law is :mod:`.law`.
Defaults: tuned by :mod:`ssmr_codegen.tuning` (same peak torque as the NTSMC on ``paper``).
"""

from __future__ import annotations

from ssmr_codegen.blocks import entries
from ssmr_codegen.controllers import baseline

NAME = "computed_torque"
SURFACE = False  # its recorded S is the velocity error e_z_dot

GAINS = (
    *entries("ct_kp_1 ct_kp_2", "1/s", source="gains.ct_kp", lo=1e-6, hi=1e5, default=24.21,
             doc="proportional gain of the velocity loop"),
    *entries("ct_ki_1 ct_ki_2", "1/s^2", source="gains.ct_ki", lo=0.0, hi=1e9, default=146.5,
             doc="integral gain on e_z"),
)  # fmt: skip
OPTIONS: tuple = ()
STATES, SIGNALS, RECORD = baseline.STATES, baseline.SIGNALS, baseline.RECORD


def tuning(
    w: float, m0: tuple[float, float], k: tuple[float, float], robot: object = None
) -> dict[str, tuple[float, float]]:
    """Critically damped velocity-error dynamics of bandwidth w (the model cancels M0)."""
    return {"ct_kp": (2 * w, 2 * w), "ct_ki": (w * w, w * w)}
