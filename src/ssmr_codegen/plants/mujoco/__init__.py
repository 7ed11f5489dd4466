"""MuJoCo as an independent engine: the robot as a rigid chassis on four torque-driven wheels
whose contact with the floor has anisotropic Coulomb friction, so that X_ICR, the load split,
tilt and wheel slip emerge instead of being imposed. The controller runs as the firmware
step (sampled mode). See docs/mujoco.md for the modelling choices.

Standard library only here (the declaration); :mod:`.mjcf` builds the model, :mod:`.run`
runs it, :mod:`.probe` drives the bare plant (steady circling, torque steps).
"""

from __future__ import annotations

WHEELS = ("fl", "fr", "rl", "rr")  # front left, front right, rear left, rear right

#: rows recorded besides the shared ones: (name, unit, doc)
SIGNALS: tuple[tuple[str, str, str], ...] = (
    ("roll", "rad", "chassis roll (about the body x axis)"),
    ("pitch", "rad", "chassis pitch (about the body y axis, nose down > 0)"),
    ("tilt", "rad", "angle between the chassis z axis and the vertical"),
    ("v_y", "m/s", "lateral velocity of the CoM in the body frame"),
    ("x_icr_emergent", "m", "X_ICR = -v_y/omega (body x of the point without lateral velocity)"),
    *((f"N_{w}", "N", f"normal force on wheel {w}") for w in WHEELS),
    *((f"slip_x_{w}", "m/s", f"longitudinal slip r phi_dot - v_x of wheel {w}") for w in WHEELS),
    *((f"slip_y_{w}", "m/s", f"lateral velocity of wheel {w}'s contact point") for w in WHEELS),
)


#: MuJoCo's warnings of this process (the last 100): MuJoCo's default handler would append
#: them to MUJOCO_LOG.TXT in the current folder, a file the user did not ask for; the runs
#: read MuJoCo's warning counters instead and end with one line
WARNINGS: list[str] = []


def _warning(message: str) -> None:
    WARNINGS.append(message)
    del WARNINGS[:-100]


def engine() -> object:
    """The ``mujoco`` module, its warnings kept in :data:`WARNINGS` instead of a log file in
    the current folder (the handler is process-wide, and so covers the C loop too)."""
    import mujoco

    mujoco.set_mju_user_warning(_warning)
    return mujoco
