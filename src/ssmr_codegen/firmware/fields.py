"""The fields of the firmware's ssmr_config: names from layout.py, ranges from config.RANGES.

Read at ``make firmware`` time, so a new gain or option in layout.py becomes a named field
(or, if no range is known for it, a generation error rather than an unchecked field).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from ssmr_codegen import layout
from ssmr_codegen.runtime import config


@dataclass(frozen=True)
class Field:
    """One ssmr_config field. ``array``/``index`` locate it in the packed parameters."""

    name: str
    kind: str  # "real", "int" or "long"
    lo: float
    hi: float
    unit: str
    doc: str
    default: float
    array: str = ""  # robot | nominal | gains | options | "" (firmware) | "xc" (initial)
    index: int = 0
    lo_open: bool = False
    hi_open: bool = False

    @property
    def code(self) -> str:
        return "SSMR_E_PARAM_" + self.name.upper()


#: option name -> its choices (int fields); options not listed are real-valued
OPTION_CHOICES = {
    "nominal_model": layout.NOMINAL_MODELS,
    "compensation": layout.COMPENSATIONS,
    "adaptation": layout.ADAPTATIONS,
    "friction": layout.FRICTIONS,
    "kinematics": layout.KINEMATICS,
    "command_filter": layout.COMMAND_FILTERS,
}

DOCS = {
    "a": "distance from the centre of mass back to the rear axle (wheels 1, 4)",
    "b": "distance from the centre of mass forward to the front axle (wheels 2, 3)",
    "c": "half track width: wheel contacts at y = +c (left) and -c (right)",
    "r": "wheel radius",
    "m": "mass of the robot",
    "I": "yaw moment of inertia about the centre of mass",
    "g": "gravitational acceleration",
    "mu_x0": "nominal longitudinal friction coefficient (controller model)",
    "mu_y0": "nominal lateral friction coefficient (controller model)",
    "x_icr0": "nominal ICR offset along body x (controller model), in (-a, b)",
    "k_x": "backstepping gain on e_x",
    "k_y": "backstepping gain on e_y",
    "k_theta": "backstepping gain on e_theta",
    "beta_1": "sliding surface weight of e_z1 (forward channel)",
    "beta_2": "sliding surface weight of e_z2 (yaw channel)",
    "gamma_1": "NTSM exponent, forward channel, 1 < gamma < 2",
    "gamma_2": "NTSM exponent, yaw channel, 1 < gamma < 2",
    "k_11": "linear reaching gain k1, forward channel",
    "k_12": "linear reaching gain k1, yaw channel",
    "k_21": "power reaching gain k2, forward channel",
    "k_22": "power reaching gain k2, yaw channel",
    "sigma_1": "reaching law exponent, forward channel, 0 < sigma < 1",
    "sigma_2": "reaching law exponent, yaw channel, 0 < sigma < 1",
    "alpha_0": "adaptation gain of b0_hat",
    "alpha_1": "adaptation gain of b1_hat",
    "phi": "boundary layer width of the saturation compensation",
    "kappa": "leakage gain (adaptation = leakage)",
    "delta": "dead zone on |S| (adaptation = dead_zone)",
    "nominal_model": "controller model: SSMR_NOMINAL_MODEL_*",
    "compensation": "bound compensation of (29): SSMR_COMPENSATION_*",
    "adaptation": "adaptive law: SSMR_ADAPTATION_*",
    "friction": "friction model of the controller: SSMR_FRICTION_*",
    "epsilon": "tanh width of the controller's friction (friction = tanh)",
    "kinematics": "tracked point: SSMR_KINEMATICS_*",
    "T_c": "control period: call ssmr_step every T_c seconds",
    "tau_max": "per-side torque limit (saturation)",
    "tau_rate_max": "per-side torque rate limit, 0 = off",
    "hold_periods": "rejected periods during which the last torque is held before zero",
    "anti_windup": "1: conditional integration while saturated, 0: plain integration",
    "meas_pos_max": "limit of |X|, |Y| (measurement and reference)",
    "meas_theta_max": "limit of |theta| (measurement and reference; keep both unwrapped)",
    "meas_v_max": "limit of the measured |v|",
    "meas_omega_max": "limit of the measured |omega|",
    "ref_v_max": "limit of the reference |v|",
    "ref_omega_max": "limit of the reference |omega|",
    "ref_acc_max": "limit of the reference |v_dot|",
    "ref_alpha_max": "limit of the reference |omega_dot|",
}


def _gain_range(name: str) -> tuple[float, float, str, bool, bool]:
    if name[:-2] in ("gamma", "sigma"):  # open ranges, checked apart from RANGES in config.py
        lo, hi = (1.0, 2.0) if name.startswith("gamma") else (0.0, 1.0)
        return lo, hi, "", True, True
    if re.fullmatch(r"k_[12][12]", name):  # k_ij: k1 or k2 of side j
        key = "k" + name[2]
    elif re.fullmatch(r"(beta|alpha)_\d", name):
        key = name[:-2] if name.startswith("beta") else name.replace("_", "")
    else:
        key = name
    lo, hi, unit, is_open = config.RANGES[("gains", key)]
    return lo, hi, unit, is_open, is_open


def _range(array: str, name: str) -> tuple[float, float, str, bool, bool]:
    if array == "gains":
        return _gain_range(name)
    if array == "options":
        if name in OPTION_CHOICES:
            return 0, len(OPTION_CHOICES[name]) - 1, "", False, False
        lo, hi, unit, is_open = config.RANGES[("controller", name)]
        return lo, hi, unit, is_open, is_open
    if array == "nominal" and name == "x_icr0":  # (-a, b); the cross check is in ssmr_init
        return -10.0, 10.0, "m", True, True
    lo, hi, unit, is_open = config.RANGES[(array, name)]
    return lo, hi, unit, is_open, is_open


def model_fields(p: list[float]) -> list[Field]:
    """Fields packed into robot/nominal/gains/options, defaults from the packed vector p."""
    out = []
    offset = 0
    for array, names in (
        ("robot", layout.ROBOT),
        ("nominal", layout.NOMINAL),
        ("gains", layout.GAINS),
        ("options", layout.OPTIONS),
    ):
        for i, name in enumerate(names):
            lo, hi, unit, lo_open, hi_open = _range(array, name)
            kind = "int" if array == "options" and name in OPTION_CHOICES else "real"
            doc = DOCS.get(name, name)
            value = p[offset + i]
            out.append(Field(name, kind, lo, hi, unit, doc, value, array, i, lo_open, hi_open))
        offset += len(names)
    return out


def firmware_fields(T_c: float, tau_max: float) -> list[Field]:
    """The step's own settings (not in layout.py), defaults chosen for the paper robot."""
    pos = config.RANGES[("initial", "q")][1]
    vel = config.RANGES[("initial", "eta")][1]
    sig = config.SIGNAL_RANGES["v_ref"][1]

    def f(name: str, kind: str, lo: float, hi: float, unit: str, default: float) -> Field:
        return Field(name, kind, lo, hi, unit, DOCS[name], default, lo_open=name == "T_c")

    return [
        f("T_c", "real", 0.0, 1.0, "s", T_c),
        f("tau_max", "real", 1e-6, 1e9, "N m", tau_max),
        f("tau_rate_max", "real", 0.0, 1e12, "N m/s", 0.0),
        f("hold_periods", "long", 0, 1e9, "periods", 5),
        f("anti_windup", "int", 0, 1, "", 1),
        f("meas_pos_max", "real", 1e-3, pos, "m", pos),
        f("meas_theta_max", "real", 1e-3, pos, "rad", pos),
        f("meas_v_max", "real", 1e-3, vel, "m/s", vel),
        f("meas_omega_max", "real", 1e-3, vel, "rad/s", vel),
        f("ref_v_max", "real", 1e-3, sig, "m/s", sig),
        f("ref_omega_max", "real", 1e-3, sig, "rad/s", sig),
        f("ref_acc_max", "real", 1e-3, 1e6, "m/s^2", 1e3),
        f("ref_alpha_max", "real", 1e-3, 1e6, "rad/s^2", 1e3),
    ]


def initial_fields(xc0: list[float]) -> list[Field]:
    """Initial controller states e_z, b0_hat, b1_hat and the X_ICR estimator's (layout.STATE
    order), name + _0."""
    names = layout.XC_NAMES
    out = []
    for k, name in enumerate(names):
        entry = layout.STATE_BLOCK.entry(name)
        lo, hi, _, _ = config.RANGES[entry.section_field[:2]]
        unit = entry.unit  # its own (a field such as initial.eta holds two units)
        doc = f"initial {name}"
        out.append(Field(name + "_0", "real", lo, hi, unit, doc, xc0[k], "xc", k))
    return out
