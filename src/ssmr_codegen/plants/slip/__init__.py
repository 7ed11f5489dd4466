"""The slip plant's declaration: parameters, extra states, extra outputs (standard library).

A planar rigid body with body velocities (v_x, v_y, omega) and four wheel spin states, the
wheel-ground forces from each wheel's slip velocity through a friction law with a traction
limit. The derivation is :mod:`.model`; the generated C is generated/ssmr_slip.c.
Wheels as in ssmr_codegen.model: 1, 2 left, 3, 4 right; 2, 3 front, 1, 4 rear.
"""

from __future__ import annotations

from ssmr_codegen.blocks import Block, Entry, Option
from ssmr_codegen.plants import PlantDeclaration


class Tyre(Option):
    """The wheel-ground friction law (chosen at generation time: one closed loop each)."""

    ELLIPSE = 0  # regularised Coulomb inside the friction ellipse
    PACEJKA = 1  # Pacejka's magic formula on the combined slip, same ellipse


class Drive(Option):
    """How the side torques reach the wheels."""

    SIDE = 0  # front and rear wheel of a side coupled (one spin per side), as the paper
    WHEEL = 1  # one motor per wheel, each side's torque split equally between its two


#: the per-wheel disc the default wheel inertia assumes: 0.5 * 5 kg * r^2
WHEEL_MASS_KG = 5.0
#: default regularisation width of the friction laws (m/s)
SLIP_VELOCITY = 0.05

#: ps, the slip plant's parameter vector (the second parameter argument of its functions)
PARAMS = Block(
    "slip",
    (
        Entry(
            "mu_traction",
            "",
            1e-3,
            5.0,
            "plant.mu_traction",
            default=1.0,
            doc="longitudinal friction coefficient (traction limit, ellipse x semi-axis)",
        ),
        Entry(
            "mu_lateral",
            "",
            0.0,
            5.0,
            "plant.mu_lateral",
            doc="lateral friction coefficient; default: the world's mu_y(t)",
        ),
        Entry(
            "rolling",
            "",
            0.0,
            1.0,
            "plant.rolling",
            doc="rolling-resistance coefficient; default: the world's mu_x(t)",
        ),
        Entry(
            "com_height",
            "m",
            0.0,
            10.0,
            "plant.com_height",
            default=0.0,
            doc="CoM height above the ground (load transfer; 0 = none)",
        ),
        Entry(
            "wheel_inertia",
            "kg m^2",
            1e-6,
            100.0,
            "plant.wheel_inertia",
            doc="spin inertia of one wheel; default 0.5 * 5 kg * r^2",
        ),
        Entry(
            "slip_velocity",
            "m/s",
            1e-4,
            10.0,
            "plant.slip_velocity",
            default=SLIP_VELOCITY,
            doc="regularisation width of the friction law",
        ),
        Entry("drive", source="plant.drive", option=Drive, default="side"),
        Entry("lateral_from_world", doc="1: the lateral coefficient is w's mu_y(t)"),
        Entry("rolling_from_world", doc="1: the rolling coefficient is w's mu_x(t)"),
    ),
)
#: states appended to layout.STATE (x of the slip closed loop)
STATES = Block(
    "slip_state",
    (
        Entry("v_y", "m/s", -100.0, 100.0, doc="lateral body velocity of the CoM"),
        *(Entry(f"spin_{i}", "rad/s", -1e4, 1e4, doc=f"spin rate of wheel {i}")
          for i in range(1, 5)),
    ),
)  # fmt: skip
#: outputs recorded besides layout.SIGNALS
OUTPUTS = Block(
    "slip_out",
    (
        *(Entry(f"N_{i}", "N", doc=f"normal load of wheel {i}") for i in range(1, 5)),
        *(Entry(f"slip_x{i}", "m/s", doc=f"longitudinal slip velocity v_x{i} - r spin_{i}")
          for i in range(1, 5)),
        *(Entry(f"slip_y{i}", "m/s", doc=f"lateral slip velocity of wheel {i}")
          for i in range(1, 5)),
        *(Entry(f"F_x{i}", "N", doc=f"longitudinal ground force on wheel {i}")
          for i in range(1, 5)),
        *(Entry(f"F_y{i}", "N", doc=f"lateral ground force on wheel {i}") for i in range(1, 5)),
        Entry("x_icr_emergent", "m", doc="-v_y omega / (omega^2 + omega_0^2), omega_0 = 1e-3"),
    ),
)  # fmt: skip

#: the plant alone (its generated slip_plant_<tyre>): xs = [v_x, v_y, omega, spin_1..4]
PLANT_STATE = Block(
    "slip_plant_state",
    (
        Entry("v_x", "m/s", doc="longitudinal body velocity of the CoM"),
        STATES.entry("v_y"),
        Entry("omega", "rad/s", doc="yaw rate"),
        *(STATES.entry(f"spin_{i}") for i in range(1, 5)),
    ),
)
#: named views of the plant's arrays
SPINS = PLANT_STATE.slice(*(f"spin_{i}" for i in range(1, 5)))
LOADS = OUTPUTS.slice(*(f"N_{i}" for i in range(1, 5)))
SLIP_X = OUTPUTS.slice(*(f"slip_x{i}" for i in range(1, 5)))
SLIP_Y = OUTPUTS.slice(*(f"slip_y{i}" for i in range(1, 5)))

#: |omega| below which the emergent X_ICR is regularised (rad/s): -v_y/omega is undefined
#: when the robot does not turn
OMEGA_0 = 1e-3

#: the generated file and the names of its functions per tyre law
GENERATED = "ssmr_slip"
LOOP = "slip_loop"


def suffix(tyre: Tyre) -> str:
    return "_" + tyre.label


DECLARATION = PlantDeclaration(
    "slip",
    "planar rigid body on four wheels, forces from slip through a friction law (ellipse or "
    "magic formula), wheel spin inertia, load transfer; X_ICR an output",
    PARAMS,
    STATES,
    OUTPUTS,
    GENERATED,
    runner="ssmr_codegen.runtime.slip",
    signals=tuple((e.name, e.unit, e.doc) for block in (STATES, OUTPUTS) for e in block),
)
