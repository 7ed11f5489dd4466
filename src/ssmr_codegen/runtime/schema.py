"""Scenario schema: the typed sections, the allowed words and the range checks.

The ranges of every packed number come from the layout (:mod:`ssmr_codegen.layout`, and
the control law's declaration); this module adds the rules that involve several fields.
Loading is :mod:`ssmr_codegen.runtime.loading`, signal sampling
:mod:`ssmr_codegen.runtime.signals`; :mod:`ssmr_codegen.runtime.config` re-exports all three.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from ssmr_codegen import layout
from ssmr_codegen.controllers import DECLARATIONS, DEFAULT

#: the step cap; output is streamed, so nothing proportional to T stays in memory
MAX_STEPS = 100_000_000
#: steps per block when schedules are sampled (each costs about 2 kB per step while evaluated)
SAMPLE_BLOCK_STEPS = 10_000
#: a scenario name becomes a folder name: no separators, no leading dot
NAME_PATTERN = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,99}")
NAME_RULE = (
    "1-100 letters, digits, '_', '-' or '.', not starting with '.' (it names the output folder)"
)
SERIES_CHOICES = ("both", "csv", "hdf5", "none")
#: [simulation] control: the law inside every RK4 stage, or once per period with ZOH
CONTROL_CHOICES = ("continuous", "sampled")
#: [actuator] tau_max when absent: no limit (far above the 1e7 N m divergence bound)
NO_TAU_LIMIT = 1e9
#: longest measurement delay, in control periods (the loop's ring buffer)
MAX_DELAY_PERIODS = 1000


def one_line(text: str) -> str:
    """``text`` with control characters (newlines among them) escaped."""
    return _CONTROL.sub(lambda m: m.group().encode("unicode_escape").decode("ascii"), text)


_CONTROL = re.compile(r"[\x00-\x1f\x7f]")


class ConfigError(ValueError):
    """A configuration mistake, worded for the user."""

    def __init__(self, file: str, key: str, value: object, allowed: str) -> None:
        self.file, self.key, self.value, self.allowed = file, key, value, allowed
        shown = repr(value) if not isinstance(value, str) else json.dumps(value, ensure_ascii=False)
        if len(shown) > 120:
            shown = shown[:117] + "..."
        # one line whatever the input holds: control characters are shown escaped
        super().__init__(one_line(f"{file}: {one_line(key)} = {shown}: {allowed}"))


Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Robot:
    """Geometry (m), mass (kg), yaw inertia (kg m^2), gravity (m/s^2)."""

    a: float
    b: float
    c: float
    r: float
    m: float
    I: float
    g: float


@dataclass(frozen=True)
class Nominal:
    """The controller's nominal friction coefficients and ICR abscissa (m)."""

    mu_x0: float
    mu_y0: float
    x_icr0: float


def _default(law: str, field: str) -> Vec2:
    """The declared defaults of a baseline's two-channel gain ``field``."""
    got = [e.default for e in DECLARATIONS[law].gains if e.section_field[1] == field]
    return (float(got[0]), float(got[1]))  # type: ignore[arg-type]


#: the baselines' declared defaults, by [gains] field
_DEFAULTS = {f: _default(law, f) for law, f in (
    ("kanayama_pi", "pi_kp"), ("kanayama_pi", "pi_ki"), ("computed_torque", "ct_kp"),
    ("computed_torque", "ct_ki"), ("smc", "smc_lambda"), ("smc", "smc_k"), ("smc", "smc_phi"),
)}  # fmt: skip


@dataclass(frozen=True)
class Gains:
    """[gains]: the kinematic gains (17), the NTSMC's, then each baseline's, law-prefixed
    (optional: a file without them gets the declared defaults). Units: controllers/."""

    k_x: float
    k_y: float
    k_theta: float
    alpha0: float
    alpha1: float
    beta: Vec2
    gamma: Vec2
    k1: Vec2
    k2: Vec2
    sigma: Vec2
    phi: float  # boundary layer of the saturation compensation
    kappa: float  # leakage gain of the sigma-modification
    delta: float  # dead zone of the adaptation
    pi_kp: Vec2 = _DEFAULTS["pi_kp"]  # N s/m, N m s/rad
    pi_ki: Vec2 = _DEFAULTS["pi_ki"]  # N/m, N m/rad
    ct_kp: Vec2 = _DEFAULTS["ct_kp"]  # 1/s
    ct_ki: Vec2 = _DEFAULTS["ct_ki"]  # 1/s^2
    smc_lambda: Vec2 = _DEFAULTS["smc_lambda"]  # 1/s
    smc_k: Vec2 = _DEFAULTS["smc_k"]  # m/s^2, rad/s^2
    smc_phi: Vec2 = _DEFAULTS["smc_phi"]  # m/s, rad/s


@dataclass(frozen=True)
class Controller:
    nominal_model: str
    compensation: str
    adaptation: str
    friction: str
    epsilon: float  # tanh width, m/s
    kinematics: str = "com"  # tracked point; optional in TOML so older files still load
    type: str = DEFAULT  # the control law (controllers/); optional, the paper's NTSMC
    point_x: float = 0.0  # m, body x of the tracked point (kinematics = point)
    icr_margin: float = 0.05  # m, lead of the tracked point ahead of the X_ICR estimate
    icr_observer_gain: float = 4.0  # 1/s, X_ICR estimator's position observer gain L
    icr_adaptation_gain: float = 5.0  # X_ICR estimator's adaptation gain gamma_icr
    command_filter: str = "off"  # off | on: commands (17) limited in magnitude and rate
    command_bandwidth: float = 20.0  # 1/s, the filter's bandwidth
    v_c_max: float = 1e6  # m/s
    omega_c_max: float = 1e6  # rad/s
    v_c_rate_max: float = 1e6  # m/s^2
    omega_c_rate_max: float = 1e6  # rad/s^2


@dataclass(frozen=True)
class Plant:
    """The true plant where it differs from [robot] and [nominal]: friction model, tanh width
    (m/s), mass (kg) and yaw inertia (kg m^2). mass and inertia are optional in a file and
    default to robot.m and robot.I (:func:`resolve_plant`); a loaded scenario holds numbers."""

    friction: str
    epsilon: float
    mass: float | None = None
    inertia: float | None = None


@dataclass(frozen=True)
class Reference:
    v_ref: str  # schedule of t, m/s
    omega_ref: str  # schedule of t, rad/s
    q_ref0: Vec3


@dataclass(frozen=True)
class Initial:
    """Initial state. p_hat (m) and x_icr_hat (m), the X_ICR estimator's observed position
    and estimate, are optional and default to q[0:2] and nominal.x_icr0
    (:func:`resolve_plant`); a loaded scenario holds numbers."""

    q: Vec3
    eta: Vec2
    e_z: Vec2
    b0_hat: Vec2
    b1_hat: Vec2
    p_hat: Vec2 | None = None
    x_icr_hat: float | None = None


@dataclass(frozen=True)
class Uncertainty:
    """Schedules of t added to the nominal values to give the true plant."""

    delta_mu_x: str
    delta_mu_y: str
    delta_x_icr: str
    delta_tau_d: str  # applied as tau_d~ = [delta_tau_d, delta_tau_d]


@dataclass(frozen=True)
class Simulation:
    T: float  # s
    dt: float  # s
    transient: float  # s, metrics are taken after it (the whole run if it is >= T)
    reaching_tolerance: float  # |S_i| below which the surface counts as reached
    control: str = "continuous"  # continuous | sampled (optional: older files still load)
    control_rate: float = 1000.0  # Hz, sampled mode; 1/control_rate a whole number of dt


@dataclass(frozen=True)
class Actuator:
    """Sampled mode: per-side torque limit (N m), rate limit (N m/s, 0 = off), motor lag
    time constant (s, 0 = off) and anti-windup of the firmware step (on | off)."""

    tau_max: float = NO_TAU_LIMIT
    tau_rate_max: float = 0.0
    motor_lag: float = 0.0
    anti_windup: str = "on"
    #: traction coefficient of the per-side limit mu (m g / 2) r (the robot's static load per
    #: side); 0 = no traction limit. The step saturates at min(tau_max, that limit), so its
    #: anti-windup covers it
    mu_traction: float = 0.0

    def limit(self, robot: Robot) -> float:
        """The per-side torque limit of the step, N m: tau_max, or the traction limit
        mu_traction m g r / 2 if it is lower."""
        if self.mu_traction <= 0.0:
            return self.tau_max
        return min(self.tau_max, self.mu_traction * robot.m * robot.g * robot.r / 2.0)


@dataclass(frozen=True)
class Sensor:
    """Sampled mode: Gaussian noise standard deviations (m, rad, m/s, rad/s), wheel encoder
    counts per revolution (0 = absent: exact velocities), delay in control periods, seed."""

    pos_noise: float = 0.0
    theta_noise: float = 0.0
    v_noise: float = 0.0
    omega_noise: float = 0.0
    counts_per_rev: int = 0  # 0: no encoder; else >= 1 (the range check)
    delay: int = 0
    seed: int = 0


@dataclass(frozen=True)
class Output:
    """What the time series output holds; metrics always use every step."""

    every: int = 1  # record every k-th step (the final step is always recorded)
    series: str = "both"  # csv | hdf5 | both | none


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    robot: Robot
    nominal: Nominal
    gains: Gains
    controller: Controller
    plant: Plant
    reference: Reference
    initial: Initial
    uncertainty: Uncertainty
    simulation: Simulation
    output: Output = Output()
    source: str = ""
    actuator: Actuator = Actuator()
    sensor: Sensor = Sensor()

    @property
    def n_steps(self) -> int:
        return round(self.simulation.T / self.simulation.dt)

    def params(self) -> np.ndarray:
        """The packed parameter vector p of the generated functions (layout.PARAMS), every
        entry taken by name from the section and field the layout declares for it."""
        return np.array(layout.pack_params(self), dtype=float)

    def law_params(self) -> np.ndarray:
        """p of the selected law (``[controller] type``): :meth:`params`, then a baseline's
        own gains (layout.law_params names them)."""
        return np.array(layout.pack_law_params(self), dtype=float)

    def initial_state(self) -> np.ndarray:
        """x(0) (layout.STATE), by name from [initial] and reference.q_ref0."""
        return np.array(layout.pack_state(self), dtype=float)


def resolve_plant(s: Scenario) -> Scenario:
    """``s`` with an absent plant.mass / plant.inertia set to robot.m / robot.I, so the
    plant is the robot the controller assumes unless a file says otherwise."""
    p = s.plant
    mass = s.robot.m if p.mass is None else p.mass
    inertia = s.robot.I if p.inertia is None else p.inertia
    i = s.initial
    p_hat = tuple(i.q[:2]) if i.p_hat is None else i.p_hat
    x_icr_hat = s.nominal.x_icr0 if i.x_icr_hat is None else i.x_icr_hat
    return replace(
        s,
        plant=replace(p, mass=mass, inertia=inertia),
        initial=replace(i, p_hat=p_hat, x_icr_hat=x_icr_hat),  # type: ignore[arg-type]
    )


SECTIONS: dict[str, type] = {
    "robot": Robot,
    "nominal": Nominal,
    "gains": Gains,
    "controller": Controller,
    "plant": Plant,
    "reference": Reference,
    "initial": Initial,
    "uncertainty": Uncertainty,
    "simulation": Simulation,
    "output": Output,
    "actuator": Actuator,
    "sensor": Sensor,
}

# The typed [gains] section must hold exactly the fields the layout's gain entries read.
_GAIN_BLOCKS = (layout.GAINS_BLOCK, *layout.LAW_GAINS_BLOCKS.values())
assert {f.name for f in fields(Gains)} == {e.section_field[1] for b in _GAIN_BLOCKS for e in b}, (
    "[gains] fields and the gain declarations of the layout disagree"
)


def _choices() -> dict[tuple[str, str], tuple[str, ...]]:
    """Allowed words of every option field, from the option enums of the layout."""
    out: dict[tuple[str, str], tuple[str, ...]] = {}
    for e in layout.PARAMS_BLOCK:
        if e.option is not None:
            section, field, _ = e.section_field
            out[(section, field)] = e.option.labels()
    out[("controller", "type")] = tuple(DECLARATIONS)
    out[("output", "series")] = SERIES_CHOICES
    out[("simulation", "control")] = CONTROL_CHOICES
    out[("actuator", "anti_windup")] = ("on", "off")
    return out


CHOICES = _choices()


def _ranges() -> dict[tuple[str, str], tuple[float, float, str, bool]]:
    """[lo, hi] (or (lo, hi) if open), unit of every number: the layout's entries (params,
    initial state) and the simulation and output settings."""
    out: dict[tuple[str, str], tuple[float, float, str, bool]] = {}
    for key, group in layout.ranges().items():
        lo = {e.lo for e in group}
        hi = {e.hi for e in group}
        assert len(lo) == len(hi) == 1, f"{key}: entries of one field share a range"
        unit_set = {e.unit for e in group}
        # each unit once, in entry order (eta's pair also starts the command filter's states)
        units = (
            ", ".join(dict.fromkeys(e.unit for e in group)) if len(unit_set) > 1 else unit_set.pop()
        )
        out[key] = (float(lo.pop()), float(hi.pop()), units, group[0].open_range)  # type: ignore[arg-type]
    out |= {
        ("simulation", "T"): (1e-6, 1e6, "s", False),
        ("simulation", "dt"): (1e-6, 1.0, "s", False),
        ("simulation", "transient"): (0.0, 1e6, "s", False),
        ("simulation", "reaching_tolerance"): (1e-12, 1e6, "", False),
        ("output", "every"): (1, 1e6, "steps", False),
        ("simulation", "control_rate"): (1e-3, 1e6, "Hz", False),
        ("actuator", "tau_rate_max"): (0.0, 1e9, "N m/s", False),
        ("actuator", "motor_lag"): (0.0, 10.0, "s", False),
        ("actuator", "mu_traction"): (0.0, 10.0, "", False),
        ("sensor", "pos_noise"): (0.0, 10.0, "m", False),
        ("sensor", "theta_noise"): (0.0, 10.0, "rad", False),
        ("sensor", "v_noise"): (0.0, 10.0, "m/s", False),
        ("sensor", "omega_noise"): (0.0, 10.0, "rad/s", False),
        ("sensor", "counts_per_rev"): (0, 1e9, "counts", False),
        ("sensor", "delay"): (0, MAX_DELAY_PERIODS, "periods", False),
        ("sensor", "seed"): (0, 2**63 - 1, "", False),
    }
    return out


#: physically meaningful ranges of every number (units of the field); values outside them
#: either make no sense for a skid-steer robot or overflow the model's arithmetic
RANGES = _ranges()
#: admissible values of the exogenous signals the schedules produce (row of EXOGENOUS)
SIGNAL_RANGES = {
    e.name: (float(e.lo), float(e.hi))
    for e in layout.EXOGENOUS_BLOCK
    if e.lo is not None and e.hi is not None
}
#: fields that hold schedules of t
SCHEDULES = {("reference", "v_ref"), ("reference", "omega_ref")} | {
    ("uncertainty", f.name) for f in fields(Uncertainty)
}


def _fmt_range(lo: float, hi: float, unit: str) -> str:
    return f"must lie in [{lo:g}, {hi:g}]" + (f" ({unit})" if unit else "")


def check_ranges(s: Scenario, file: str, overridden: frozenset[str] = frozenset()) -> None:
    def need(cond: bool, key: str, value: object, allowed: str) -> None:
        if not cond:
            raise ConfigError(file, key, value, allowed)

    for (section, name), (lo, hi, unit, is_open) in RANGES.items():
        v = getattr(getattr(s, section), name)
        shown = list(v) if isinstance(v, tuple) else v
        values = v if isinstance(v, tuple) else (v,)
        if is_open:
            ok = all(lo < x < hi for x in values)
            rule = f"must satisfy {lo:g} < {name} < {hi:g}"
        else:
            ok = all(lo <= x <= hi for x in values)
            rule = _fmt_range(lo, hi, unit)
        need(
            ok,
            f"{section}.{name}",
            shown,
            rule if not isinstance(v, tuple) else "each entry " + rule,
        )
    r, n = s.robot, s.nominal
    need(
        -r.a < n.x_icr0 < r.b,
        "nominal.x_icr0",
        n.x_icr0,
        f"must lie in (-a, b) = ({-r.a:g}, {r.b:g})",
    )
    sim = s.simulation
    need(sim.dt <= sim.T, "simulation.dt", sim.dt, f"must be <= T = {sim.T:g}")
    steps = sim.T / sim.dt
    # blame the one of T and dt that the user changed (T when both or neither)
    by_dt = "simulation.dt" in overridden and "simulation.T" not in overridden
    if not by_dt:
        key, value = "simulation.T", sim.T
        too_many = f"gives T/dt = {steps:.4g} steps with dt = {sim.dt:g} s"
        not_whole = f"must be a whole number of steps dt = {sim.dt:g} s (for example " + (
            f"{math.floor(steps) * sim.dt:.10g} or {math.ceil(steps) * sim.dt:.10g})"
        )
    else:
        key, value = "simulation.dt", sim.dt
        too_many = f"gives T/dt = {steps:.4g} steps with T = {sim.T:g} s"
        not_whole = f"must divide T = {sim.T:g} s into a whole number of steps"
    need(steps <= MAX_STEPS, key, value, f"{too_many}; at most {MAX_STEPS:.0e} steps")
    need(abs(steps - round(steps)) <= 1e-9 * max(1.0, steps), key, value, not_whole)
    check_sampled(s, need)


def check_sampled(s: Scenario, need: Any) -> None:
    """The rules of sampled mode: the period a whole number of dt, a positive limit, the
    motor lag 0 or at least dt (RK4 then keeps the lagged torque within the limit), a delay
    shorter than the run; [actuator]/[sensor] only with control = "sampled"."""
    sim, act, sen = s.simulation, s.actuator, s.sensor
    need(
        0 < act.tau_max <= NO_TAU_LIMIT,
        "actuator.tau_max",
        act.tau_max,
        f"must satisfy 0 < tau_max <= {NO_TAU_LIMIT:g} (N m per side)",
    )
    if sim.control != "sampled":
        for name, sec, default in (("actuator", act, Actuator()), ("sensor", sen, Sensor())):
            for f in fields(sec):
                value = getattr(sec, f.name)
                need(
                    value == getattr(default, f.name),
                    f"{name}.{f.name}",
                    value,
                    'needs simulation.control = "sampled"',
                )
        return
    # the sampled loop runs the firmware's discrete step, which implements the NTSMC
    need(
        s.controller.type == "ntsmc",
        "controller.type",
        s.controller.type,
        'simulation.control = "sampled" runs the firmware step, which implements "ntsmc" only',
    )
    per = 1.0 / (sim.control_rate * sim.dt)
    need(
        per >= 1 - 1e-9 and abs(per - round(per)) <= 1e-9 * per,
        "simulation.control_rate",
        sim.control_rate,
        f"1/control_rate must be a whole number of steps dt = {sim.dt:g} s "
        f"(here {per:.6g}; for example {1 / (max(1, round(per)) * sim.dt):.10g} Hz)",
    )
    need(
        act.motor_lag == 0 or act.motor_lag >= sim.dt,
        "actuator.motor_lag",
        act.motor_lag,
        f"must be 0 (off) or >= dt = {sim.dt:g} s",
    )
    periods = s.n_steps // max(1, round(per))
    need(
        sen.delay < periods,
        "sensor.delay",
        sen.delay,
        f"must be shorter than the run ({periods} control periods)",
    )


def as_dict(s: Scenario) -> dict[str, Any]:
    """The scenario as plain data (for summary.json)."""
    out: dict[str, Any] = {"name": s.name, "description": s.description, "source": s.source}
    for name in SECTIONS:
        sec = getattr(s, name)
        out[name] = {
            f.name: (list(v) if isinstance(v := getattr(sec, f.name), tuple) else v)
            for f in fields(sec)
        }
    return out
