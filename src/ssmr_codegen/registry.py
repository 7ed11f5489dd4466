"""The one registry of parameter records: units, ranges, defaults and docs (standard library).

Every number a scenario can set has one :class:`Param` here, looked up by its scenario key
(``"section.field"``). Its facts are declared once:

* a packed parameter (robot, nominal, gains, options, plant, initial state) by its layout
  entries (:mod:`ssmr_codegen.layout` and the law declarations): the record is built from them
  and lists them in :attr:`Param.entries`;
* a setting that is not packed (``[simulation]``, ``[output]``, ``[actuator]``, ``[sensor]``)
  by a record in :data:`SETTINGS` below.

The consumers are views of it: the schema's range checks (:func:`ranges`), the firmware's
``ssmr_config`` fields (:func:`firmware_settings` and the entries' docs), the FMU's variables
and the Monte Carlo parameters (:func:`param`). So a unit, a range or a default has one place,
and a test (tests/test_registry.py) checks that no consumer keeps a copy.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from typing import Any

from ssmr_codegen import layout
from ssmr_codegen.blocks import Entry

#: [actuator] tau_max when absent: no limit (far above the 1e7 N m divergence bound). The
#: one "no limit" of the toolkit: the schema, the sampled loop and the firmware use it.
NO_TAU_LIMIT = 1e9


@dataclass(frozen=True)
class Param:
    """One scenario number (or word): what it is and what it may be.

    key : ``"section.field"`` of the scenario file.
    unit : SI unit ("" dimensionless); the entries' units joined with ", " if they differ.
    lo, hi : admissible range, closed unless ``open_range``; None if checked elsewhere.
    default : the documented default, None where a scenario must give it.
    doc : one line on what it is.
    entries : the packed layout entries filled from this key, in order (none for a setting).
    """

    key: str
    unit: str
    lo: float | None
    hi: float | None
    doc: str
    default: Any = None
    open_range: bool = False
    entries: tuple[Entry, ...] = ()

    @property
    def section_field(self) -> tuple[str, str]:
        section, _, field = self.key.partition(".")
        return section, field

    def admits(self, value: float) -> bool:
        """Whether ``value`` lies in the range (True when there is none)."""
        if self.lo is None or self.hi is None:
            return True
        if self.open_range:
            return self.lo < value < self.hi
        return self.lo <= value <= self.hi

    def range_text(self) -> str:
        """``[lo, hi] (unit)`` or ``(lo, hi) (unit)``: what the range allows, in words."""
        if self.lo is None or self.hi is None:
            return ""
        lo, hi = ("(", ")") if self.open_range else ("[", "]")
        return f"{lo}{self.lo:g}, {self.hi:g}{hi}" + (f" ({self.unit})" if self.unit else "")


def _setting(key: str, unit: str, lo: float, hi: float, default: Any, doc: str) -> Param:
    return Param(key, unit, float(lo), float(hi), doc, default)


#: the settings that are not packed into the generated functions' parameters
SETTINGS: tuple[Param, ...] = (
    _setting("simulation.T", "s", 1e-6, 1e6, None, "simulated horizon"),
    _setting("simulation.dt", "s", 1e-6, 1.0, None, "plant (RK4) step"),
    _setting("simulation.transient", "s", 0.0, 1e6, None,
             "error and torque metrics are taken after it"),
    _setting("simulation.reaching_tolerance", "", 1e-12, 1e6, None,
             "|S_i| below which the sliding surface counts as reached"),
    _setting("simulation.control_rate", "Hz", 1e-3, 1e6, 1000.0,
             "rate of the sampled controller; 1/control_rate a whole number of dt"),
    _setting("output.every", "steps", 1, 1e6, 1, "record every k-th step of the series"),
    _setting("actuator.tau_max", "N m", 0.0, NO_TAU_LIMIT, NO_TAU_LIMIT,
             "per-side motor torque limit (saturation; at the wheels N eta_g times it)"),
    _setting("actuator.tau_rate_max", "N m/s", 0.0, 1e9, 0.0,
             "per-side motor torque rate limit, 0 = off"),
    _setting("actuator.motor_lag", "s", 0.0, 10.0, 0.0,
             "first-order motor lag time constant, 0 = off"),
    _setting("actuator.mu_traction", "", 0.0, 10.0, 0.0,
             "traction coefficient of the per-side limit mu m g r / (2 N eta_g), 0 = none"),
    _setting("sensor.pos_noise", "m", 0.0, 10.0, 0.0, "standard deviation of X, Y"),
    _setting("sensor.theta_noise", "rad", 0.0, 10.0, 0.0, "standard deviation of theta"),
    _setting("sensor.v_noise", "m/s", 0.0, 10.0, 0.0, "standard deviation of v"),
    _setting("sensor.omega_noise", "rad/s", 0.0, 10.0, 0.0, "standard deviation of omega"),
    _setting("sensor.counts_per_rev", "counts", 0, 1e9, 0,
             "wheel encoder counts per revolution, 0 = exact velocities"),
    _setting("sensor.delay", "periods", 0, 1000, 0, "measurement delay in control periods"),
    _setting("sensor.seed", "", 0, 2**63 - 1, 0, "seed of the sensor noise"),
    # a path, table or waypoint reference (runtime/trajectory.py)
    _setting("reference.smoothing", "m", 0.0, 10.0, 0.0, "smoothing of a table's X, Y"),
    _setting("reference.theta_smoothing", "rad", 0.0, 10.0, 0.0,
             "smoothing of a table's theta"),
    _setting("reference.v_max", "m/s, 0 = no limit", 0.0, 50.0, 0.0, "speed limit"),
    _setting("reference.a_max", "m/s^2, 0 = no limit", 0.0, 1e3, 0.0, "acceleration limit"),
    _setting("reference.omega_max", "rad/s, 0 = no limit", 0.0, 50.0, 0.0, "yaw-rate limit"),
    _setting("reference.alpha_max", "rad/s^2, 0 = no limit", 0.0, 1e3, 0.0,
             "yaw-acceleration limit"),
    # the MuJoCo plant: MuJoCo's own limits (mjMINVAL, mjMINIMP..mjMAXIMP) and what a 1 kHz
    # loop needs (docs/mujoco.md gives each default's reason)
    _setting("mujoco.timestep", "s", 1e-6, 0.01, None, "MuJoCo step; divides dt"),
    _setting("mujoco.impratio", "", 1e-3, 1e3, None,
             "frictional-to-normal constraint impedance ratio (creep under a push)"),
    _setting("mujoco.iterations", "", 1, 10_000, None, "solver iterations per step"),
    _setting("mujoco.tolerance", "", 0.0, 1e-2, None, "solver tolerance"),
    _setting("mujoco.wheel_width", "m", 1e-3, 1.0, None, "wheel capsule width"),
    _setting("mujoco.wheel_mass", "kg", 1e-3, 1e3, None, "mass of each wheel (inside m)"),
    _setting("mujoco.max_tilt", "deg", 0.1, 90.0, None, "tilt that ends a run as tipped"),
    _setting("mujoco.airborne", "s", 0.0, 10.0, None,
             "time every wheel may be off the ground before the run ends"),
)  # fmt: skip


def _joined(values: list[Any]) -> Any:
    """The one value all entries of a key share, or None if they differ."""
    first = values[0]
    return first if all(v == first for v in values) else None


def _from_entries(key: str, group: list[Entry]) -> Param:
    lo, hi = _joined([e.lo for e in group]), _joined([e.hi for e in group])
    units = [e.unit for e in group]
    # each unit once, in entry order (initial.eta also starts the command filter's states)
    unit = ", ".join(dict.fromkeys(units))
    docs = [e.doc for e in group if e.doc]
    return Param(
        key,
        unit,
        None if lo is None else float(lo),
        None if hi is None else float(hi),
        docs[0] if docs else "",
        _joined([e.default for e in group]),
        group[0].open_range,
        tuple(group),
    )


def _packed_blocks() -> tuple[Any, ...]:
    return (layout.PARAMS_BLOCK, layout.STATE_BLOCK, *layout.LAW_GAINS_BLOCKS.values())


@cache
def params() -> dict[str, Param]:
    """Every record, by key: the packed ones (from the layout) first, then :data:`SETTINGS`."""
    groups: dict[str, list[Entry]] = {}
    for block in _packed_blocks():
        for e in block:
            if e.source and e.option is None:
                section, field, _ = e.section_field
                groups.setdefault(f"{section}.{field}", []).append(e)
    out = {key: _from_entries(key, group) for key, group in groups.items()}
    for p in SETTINGS:
        assert p.key not in out, f"{p.key} is declared twice"
        out[p.key] = p
    return out


def param(key: str) -> Param:
    """The record of ``key`` (KeyError naming the key if there is none)."""
    try:
        return params()[key]
    except KeyError:
        raise KeyError(f"no parameter record for {key!r}") from None


def ranges() -> dict[tuple[str, str], tuple[float, float, str, bool]]:
    """(lo, hi, unit, open) of every record with a range, by (section, field): the schema's
    range table."""
    return {
        p.section_field: (p.lo, p.hi, p.unit, p.open_range)
        for p in params().values()
        if p.lo is not None and p.hi is not None
    }


def entry_doc(e: Entry) -> str:
    """The doc of a packed entry: its own or its key's, with the channel it is when the key is
    a two-channel vector (forward, yaw)."""
    if not e.source:
        return e.doc or e.name
    section, field, i = e.section_field
    rec = params().get(f"{section}.{field}")
    doc = e.doc or (rec.doc if rec is not None else "") or e.name
    if i is None or rec is None or len(rec.entries) != 2:
        return doc
    return f"{doc}, {('forward', 'yaw')[i]} channel"


# --- the firmware step's own settings -----------------------------------------------------
@dataclass(frozen=True)
class FirmwareSetting:
    """A field of the firmware's ``ssmr_config`` that is not a packed parameter.

    name : the C field. kind : "real", "int" or "long". lo, hi, lo_open : the range ssmr_init
    checks. value : its default for a scenario, taken from the scenario's own settings where
    it has them (so the firmware and the FMU are those of the scenario's robot).
    """

    name: str
    kind: str
    unit: str
    lo: float
    hi: float
    doc: str
    value: Callable[[Any], float]
    lo_open: bool = False


def _hi(key: str) -> float:
    hi = param(key).hi
    assert hi is not None, key
    return hi


def firmware_settings() -> tuple[FirmwareSetting, ...]:
    """The step's own settings, their ranges from the records above and the layout."""
    pos, vel = _hi("initial.q"), _hi("initial.eta")
    sig = {e.name: e.hi for e in layout.EXOGENOUS_BLOCK}
    v_ref, omega_ref = float(sig["v_ref"]), float(sig["omega_ref"])  # type: ignore[arg-type]
    tau, rate = param("actuator.tau_max"), param("actuator.tau_rate_max")

    def const(x: float) -> Callable[[Any], float]:
        return lambda s: x

    def F(*a: Any, **kw: Any) -> FirmwareSetting:
        return FirmwareSetting(*a, **kw)

    return (
        F("T_c", "real", "s", 0.0, 1.0, "control period: call ssmr_step every T_c seconds",
          lambda s: 1.0 / s.simulation.control_rate, lo_open=True),
        F("tau_max", "real", "N m", 1e-6, float(tau.hi), tau.doc,  # type: ignore[arg-type]
          lambda s: s.actuator.tau_max),
        F("tau_rate_max", "real", "N m/s", 0.0, float(rate.hi), rate.doc,  # type: ignore[arg-type]
          lambda s: s.actuator.tau_rate_max),
        F("hold_periods", "long", "periods", 0, 1e9,
          "rejected periods during which the last torque is held before zero", const(5)),
        F("anti_windup", "int", "", 0, 1,
          "1: conditional integration while saturated, 0: plain integration",
          lambda s: float(s.actuator.anti_windup == "on")),
        F("meas_pos_max", "real", "m", 1e-3, pos,
          "limit of |X|, |Y| (measurement and reference)", const(pos)),
        F("meas_theta_max", "real", "rad", 1e-3, pos,
          "limit of |theta| (measurement and reference)", const(pos)),
        F("meas_v_max", "real", "m/s", 1e-3, vel, "limit of the measured |v|", const(vel)),
        F("meas_omega_max", "real", "rad/s", 1e-3, vel, "limit of the measured |omega|",
          const(vel)),
        F("ref_v_max", "real", "m/s", 1e-3, v_ref, "limit of the reference |v|", const(v_ref)),
        F("ref_omega_max", "real", "rad/s", 1e-3, omega_ref, "limit of the reference |omega|",
          const(omega_ref)),
        F("ref_acc_max", "real", "m/s^2", 1e-3, 1e6, "limit of the reference |v_dot|",
          const(1e3)),
        F("ref_alpha_max", "real", "rad/s^2", 1e-3, 1e6, "limit of the reference |omega_dot|",
          const(1e3)),
    )  # fmt: skip
