"""Scenario schema: the typed sections, the allowed words and the range checks.

The unit, range and default of every number come from the parameter registry
(:mod:`ssmr_codegen.registry`: the layout's entries and the law declarations for packed
numbers, its own records for the settings); this module adds the rules that involve several
fields.
Loading is :mod:`ssmr_codegen.runtime.loading`, signal sampling
:mod:`ssmr_codegen.runtime.signals`; :mod:`ssmr_codegen.runtime.config` re-exports all three.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field, fields, make_dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from ssmr_codegen import layout, registry
from ssmr_codegen.controllers import DECLARATIONS, DEFAULT
from ssmr_codegen.plants import DECLARATIONS as PLANTS
from ssmr_codegen.plants import DEFAULT_PLANT
from ssmr_codegen.plants import slip as slip_plant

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
#: [actuator] tau_max when absent: no limit (the registry's one definition)
NO_TAU_LIMIT = registry.NO_TAU_LIMIT
#: longest measurement delay, in control periods (the loop's ring buffer)
MAX_DELAY_PERIODS = int(registry.param("sensor.delay").hi or 0)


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
Vec5 = tuple[float, float, float, float, float]

#: [plant] model: the paper's plant (X_ICR imposed), or MuJoCo (X_ICR emerges from contact)


@dataclass(frozen=True)
class Robot:
    """Geometry (m), mass (kg), yaw inertia (kg m^2), gravity (m/s^2), and the drive train
    between each side's motor and its wheels: gear ratio N (motor turns per wheel turn) and
    efficiency eta_g, so wheel torque = N eta_g motor torque (optional: 1, 1)."""

    a: float
    b: float
    c: float
    r: float
    m: float
    I: float
    g: float
    gear_ratio: float = registry.param("robot.gear_ratio").default
    gear_efficiency: float = registry.param("robot.gear_efficiency").default

    @property
    def gear(self) -> float:
        """N eta_g: wheel torque per motor torque."""
        return self.gear_ratio * self.gear_efficiency


@dataclass(frozen=True)
class Nominal:
    """The controller's nominal friction coefficients and ICR abscissa (m)."""

    mu_x0: float
    mu_y0: float
    x_icr0: float


def _declared_defaults() -> dict[str, Vec2]:
    """Every baseline's two-channel gains, by [gains] field: their declared defaults."""
    out: dict[str, list[float]] = {}
    for name, d in DECLARATIONS.items():
        if name == DEFAULT:
            continue
        for e in d.gains:
            out.setdefault(e.section_field[1], []).append(float(e.default))  # type: ignore[arg-type]
    return {f: (v[0], v[1]) for f, v in out.items()}


#: the baselines' declared defaults, by [gains] field
_DEFAULTS = _declared_defaults()


@dataclass(frozen=True)
class SharedGains:
    """[gains]: the kinematic gains (17) and the NTSMC's. Units: layout.py, controllers/."""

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


def _gains_class() -> type:
    """:class:`SharedGains` plus each baseline's two-channel gains, law-prefixed fields
    (``pi_kp``, ...) taken from the declarations with their declared defaults (optional: a
    file without them gets those), in declaration order: a new law needs no edit here."""
    own = [(name, "Vec2", field(default=value)) for name, value in _DEFAULTS.items()]
    cls = make_dataclass("Gains", own, bases=(SharedGains,), frozen=True)
    cls.__module__ = __name__
    cls.__doc__ = (
        "[gains]: the kinematic gains (17), the NTSMC's, then each baseline's, law-prefixed "
        "(optional: a file without them gets the declared defaults). Units: controllers/."
    )
    return cls


if TYPE_CHECKING:
    Gains = SharedGains
else:
    Gains = _gains_class()


@dataclass(frozen=True)
class Controller:
    nominal_model: str
    compensation: str
    adaptation: str
    friction: str
    epsilon: float  # tanh width, m/s
    kinematics: str = "com"  # tracked point; optional in TOML so older files still load
    type: str = DEFAULT  # the control law (controllers/); optional, the paper's NTSMC
    # m, body x of the tracked point (kinematics = point)
    point_x: float = registry.param("controller.point_x").default
    # m, lead of the tracked point ahead of the X_ICR estimate
    icr_margin: float = registry.param("controller.icr_margin").default
    # 1/s, X_ICR estimator's position observer gain L
    icr_observer_gain: float = registry.param("controller.icr_observer_gain").default
    # X_ICR estimator's adaptation gain gamma_icr
    icr_adaptation_gain: float = registry.param("controller.icr_adaptation_gain").default
    command_filter: str = "off"  # off | on: commands (17) limited in magnitude and rate
    # 1/s, the filter's bandwidth
    command_bandwidth: float = registry.param("controller.command_bandwidth").default
    # m/s
    v_c_max: float = registry.param("controller.v_c_max").default
    # rad/s
    omega_c_max: float = registry.param("controller.omega_c_max").default
    # m/s^2
    v_c_rate_max: float = registry.param("controller.v_c_rate_max").default
    # rad/s^2
    omega_c_rate_max: float = registry.param("controller.omega_c_rate_max").default


@dataclass(frozen=True)
class Plant:
    """The true plant where it differs from [robot] and [nominal]: friction model, tanh width
    (m/s), mass (kg), yaw inertia (kg m^2) and drive-train efficiency. mass, inertia and
    gear_efficiency are optional in a file and default to robot.m, robot.I and
    robot.gear_efficiency (:func:`resolve_plant`); a loaded scenario holds numbers.

    ``model`` picks the simulated plant (ssmr_codegen.plants): "constrained" (the paper's) or
    "slip". The slip plant's own keys (ssmr_codegen.plants.slip.PARAMS): mu_traction,
    mu_lateral and rolling (None: the world's mu_y(t), mu_x(t)), com_height (m),
    wheel_inertia (kg m^2, resolved to 0.5 * 5 kg * r^2), tyre, slip_velocity (m/s), drive.
    friction and epsilon belong to the constrained plant only."""

    friction: str
    epsilon: float
    mass: float | None = None
    inertia: float | None = None
    #: the true drive-train efficiency (robot.gear_efficiency is the one the controller
    #: converts its wheel torque with); optional, default robot.gear_efficiency
    gear_efficiency: float | None = None
    #: which plant runs (ssmr_codegen.plants): the paper's "constrained" model, "slip", or
    #: MuJoCo as an independent engine
    model: str = DEFAULT_PLANT
    #: the friction keys shared by the plants that model wheel-ground contact (not read by
    #: the constrained plant): traction limit (longitudinal mu), lateral Coulomb mu (absent:
    #: [nominal] mu_y0, plus delta_mu_y(t)), rolling-resistance coefficient (absent:
    #: [nominal] mu_x0, plus delta_mu_x(t)), CoM height (m; 0 = no load transfer), wheel
    #: spin inertia (kg m^2 per wheel), drive coupling
    mu_traction: float = 1.0
    mu_lateral: float | None = None
    rolling: float | None = None
    com_height: float = 0.0
    wheel_inertia: float | None = None
    tyre: str = "ellipse"
    slip_velocity: float = slip_plant.SLIP_VELOCITY
    drive: str = "side"


#: [reference] kind: the unicycle schedules (the paper's), or a path the toolkit turns into them
REFERENCE_KINDS = ("unicycle", "path", "table", "waypoints")
Points = tuple[Vec2, ...]


@dataclass(frozen=True)
class Reference:
    """The reference. ``unicycle``: v_ref, omega_ref schedules integrated from q_ref0.
    ``path``: X_ref, Y_ref (m) and optionally theta_ref (rad) expressions of t. ``table``: a
    CSV ``file`` of timed poses (or a ROS 2 log and its ``topic``), smoothed by ``smoothing``
    (m, position noise; 0 interpolates) and ``theta_smoothing`` (rad). ``waypoints``: points
    (m) driven within v_max (m/s), a_max (m/s^2) and omega_max (rad/s). These limits (0 =
    none) and alpha_max (rad/s^2) are checked against every kind before a run. Kinds other
    than unicycle set q_ref0 from the path (runtime/trajectory.py)."""

    v_ref: str = ""  # schedule of t, m/s (unicycle: required)
    omega_ref: str = ""  # schedule of t, rad/s (unicycle: required)
    q_ref0: Vec3 | None = None  # unicycle: required; other kinds: the path's start
    kind: str = "unicycle"
    X_ref: str = ""
    Y_ref: str = ""
    theta_ref: str = ""
    file: str = ""
    topic: str = ""  # table from a ROS 2 log: the topic of the poses
    smoothing: float = 0.0
    theta_smoothing: float = 0.0
    waypoints: Points = ()
    v_max: float = 0.0
    a_max: float = 0.0
    omega_max: float = 0.0
    alpha_max: float = 0.0


#: keys of [reference] that only the unicycle kind had (as_dict shows only these for it)
UNICYCLE_KEYS = ("v_ref", "omega_ref", "q_ref0")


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
    control_rate: float = registry.param("simulation.control_rate").default  # Hz, sampled


@dataclass(frozen=True)
class Actuator:
    """Sampled mode: per-side motor torque limit (N m), rate limit (N m/s, 0 = off), motor
    lag time constant (s, 0 = off) and anti-windup of the firmware step (on | off). The
    torques are the motor's (robot.gear_ratio, gear_efficiency: wheel = N eta_g motor)."""

    tau_max: float = registry.param("actuator.tau_max").default
    tau_rate_max: float = registry.param("actuator.tau_rate_max").default
    motor_lag: float = registry.param("actuator.motor_lag").default
    anti_windup: str = "on"
    #: traction coefficient of the per-side limit mu (m g / 2) r (the robot's static load per
    #: side); 0 = no traction limit. The step saturates at min(tau_max, that limit), so its
    #: anti-windup covers it
    mu_traction: float = registry.param("actuator.mu_traction").default

    def limit(self, robot: Robot) -> float:
        """The per-side motor torque limit of the step, N m: tau_max, or the traction limit
        mu_traction m g r / 2 (a wheel torque) over the gear N eta_g if it is lower."""
        if self.mu_traction <= 0.0:
            return self.tau_max
        traction = self.mu_traction * robot.m * robot.g * robot.r / 2.0
        return min(self.tau_max, traction / robot.gear)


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
class Mujoco:
    """[mujoco]: the MuJoCo plant's contact geometry, solver and limits (docs/mujoco.md).

    timestep (s) must divide the recording step dt (and so the control period); solref =
    [time constant s, damping ratio], solimp = [d0, dwidth, width m, midpoint, power] of
    every wheel-ground contact; wheel_width (m) is the capsule's length (two contact points
    per wheel); wheel_mass (kg, part of robot.m); max_tilt (deg) and airborne (s) stop a run
    that tips over or leaves the ground (exit 3); firmware_real is the real type the
    firmware step is compiled in (float: as on a single-precision microcontroller)."""

    timestep: float = 0.001
    integrator: str = "implicitfast"
    cone: str = "elliptic"
    impratio: float = 10.0
    solver: str = "Newton"
    iterations: int = 100
    tolerance: float = 1e-8
    solref: Vec2 = (0.02, 1.0)
    solimp: Vec5 = (0.0001, 0.95, 0.001, 0.5, 2.0)
    wheel_width: float = 0.05
    wheel_mass: float = 2.0
    max_tilt: float = 10.0
    airborne: float = 0.02
    firmware_real: str = "double"  # the firmware step's real type in the loop: double | float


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
    mujoco: Mujoco = Mujoco()
    #: the resolved non-unicycle reference (runtime.trajectory.Trajectory), else None
    trajectory: Any = field(default=None, compare=False, repr=False)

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
    """``s`` with an absent plant.mass / plant.inertia / plant.gear_efficiency set to
    robot.m / robot.I / robot.gear_efficiency, so the plant is the robot the controller
    assumes unless a file says otherwise."""
    p = s.plant
    mass = s.robot.m if p.mass is None else p.mass
    inertia = s.robot.I if p.inertia is None else p.inertia
    eff = s.robot.gear_efficiency if p.gear_efficiency is None else p.gear_efficiency
    wheel = p.wheel_inertia
    if wheel is None and p.model != DEFAULT_PLANT:  # a solid 5 kg disc of the wheel radius
        wheel = 0.5 * slip_plant.WHEEL_MASS_KG * s.robot.r**2
    i = s.initial
    p_hat = tuple(list(i.q)[layout.XY]) if i.p_hat is None else i.p_hat
    x_icr_hat = s.nominal.x_icr0 if i.x_icr_hat is None else i.x_icr_hat
    return replace(
        s,
        plant=replace(p, mass=mass, inertia=inertia, wheel_inertia=wheel, gear_efficiency=eff),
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
    "mujoco": Mujoco,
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
    out[("plant", "model")] = tuple(PLANTS)
    out[("plant", "tyre")] = slip_plant.Tyre.labels()
    out[("plant", "drive")] = slip_plant.Drive.labels()
    out[("mujoco", "integrator")] = ("implicitfast", "Euler", "implicit", "RK4")
    out[("mujoco", "cone")] = ("elliptic", "pyramidal")
    out[("mujoco", "solver")] = ("Newton", "CG", "PGS")
    out[("mujoco", "firmware_real")] = ("double", "float")
    out[("reference", "kind")] = REFERENCE_KINDS
    return out


CHOICES = _choices()


#: physically meaningful ranges of every number (units of the field); values outside them
#: either make no sense for a skid-steer robot or overflow the model's arithmetic
RANGES = registry.ranges()
#: admissible values of the exogenous signals the schedules produce (row of EXOGENOUS)
SIGNAL_RANGES = {
    e.name: (float(e.lo), float(e.hi))
    for e in layout.EXOGENOUS_BLOCK
    if e.lo is not None and e.hi is not None
}
#: fields that hold schedules of t
SCHEDULES = {("reference", k) for k in ("v_ref", "omega_ref", "X_ref", "Y_ref", "theta_ref")} | {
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
        if v is None:  # reference.q_ref0 before a path kind sets it
            continue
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
    # no series, no rows: a thinning would be ignored and recorded
    need(
        s.output.series != "none" or s.output.every == Output.every,
        "output.every",
        s.output.every,
        'thins the recorded series; with output.series = "none" nothing is recorded (drop it)',
    )
    check_sampled(s, need)
    check_plant(s, need)
    check_contact(s, need, file)


#: the slip plant's numeric keys: their ranges (plants.slip.PARAMS) and their defaults
SLIP_KEYS = ("mu_traction", "mu_lateral", "rolling", "com_height", "wheel_inertia",
             "slip_velocity")  # fmt: skip


#: the real stability interval of classical RK4, |h lambda| <= 2.785 (rounded down)
RK4_STABLE = 2.78


def check_plant(s: Scenario, need: Any) -> None:
    """[plant] model: the slip plant's keys within their ranges, and only with the slip
    plant; the slip plant runs every law, in continuous mode."""
    p = s.plant
    default = Plant(p.friction, p.epsilon)
    if p.model != "slip":
        # the shared contact keys belong to the slip and the MuJoCo plant, the tyre law and
        # its regularisation to the slip plant alone
        own = (
            (*SLIP_KEYS, "tyre", "drive") if p.model == DEFAULT_PLANT else ("tyre", "slip_velocity")
        )
        for name in own:
            value = getattr(p, name)
            need(
                value == getattr(default, name),
                f"plant.{name}",
                value,
                'needs plant.model = "slip"'
                + (' or "mujoco"' if name not in ("tyre", "slip_velocity") else ""),
            )
        if p.model == DEFAULT_PLANT:
            return
        for name in SLIP_KEYS:
            value = getattr(p, name)
            if value is None or name == "slip_velocity":
                continue
            e = slip_plant.PARAMS.entry(name)
            assert e.lo is not None and e.hi is not None
            need(e.lo <= value <= e.hi, f"plant.{name}", value, _fmt_range(e.lo, e.hi, e.unit))
        return
    for name in SLIP_KEYS:
        value = getattr(p, name)
        if value is None:
            continue
        e = slip_plant.PARAMS.entry(name)
        assert e.lo is not None and e.hi is not None
        need(e.lo <= value <= e.hi, f"plant.{name}", value, _fmt_range(e.lo, e.hi, e.unit))
    # RK4's real stability interval is |h lambda| <= 2.785; the stiffest mode of the slip
    # plant is a wheel's spin against its contact's regularised friction:
    # lambda = -r^2 mu_t N / (J v_s), with the larger static wheel load N (per wheel drive;
    # a coupled side averages its two wheels' loads and inertias)
    r = s.robot
    wheel_n = p.mass * r.g * max(r.a, r.b) / (2 * (r.a + r.b))  # type: ignore[operator]
    if p.drive == "side":
        wheel_n = p.mass * r.g / 4  # type: ignore[operator]
    rate = r.r**2 * p.mu_traction * wheel_n / (p.wheel_inertia * p.slip_velocity)  # type: ignore[operator]
    limit = RK4_STABLE / rate
    need(
        s.simulation.dt <= limit,
        "simulation.dt",
        s.simulation.dt,
        f"must be <= {limit:.3g} s with the slip plant: its wheel-spin mode has the time "
        f"constant J v_s / (r^2 mu_traction N) = {1 / rate:.3g} s and RK4 is stable for "
        f"dt <= {RK4_STABLE} times it (raise plant.slip_velocity or plant.wheel_inertia, or "
        "lower dt)",
    )
    need(
        s.simulation.control == "continuous",
        "simulation.control",
        s.simulation.control,
        'plant.model = "slip" runs in continuous mode only (the sampled loop is built on '
        "the constrained plant)",
    )


def check_contact(s: Scenario, need: Any, file: str = "") -> None:
    """The optional plant keys: a lateral and rolling coefficient in range; the [mujoco]
    section only with plant.model = "mujoco", its timestep dividing dt (and so the control
    period), its soft-contact parameters inside what MuJoCo accepts, and a model that the
    mass distribution admits and MuJoCo's compiler accepts."""
    p = s.plant
    if p.mu_lateral is not None:
        need(
            1e-3 <= p.mu_lateral <= 5.0, "plant.mu_lateral", p.mu_lateral, "must lie in [0.001, 5]"
        )
    if p.rolling is not None:
        need(0.0 <= p.rolling <= 1.0, "plant.rolling", p.rolling, "must lie in [0, 1]")
    mj = s.mujoco
    if p.model != "mujoco":
        for f in fields(mj):
            value = getattr(mj, f.name)
            need(
                value == getattr(Mujoco(), f.name),
                f"mujoco.{f.name}",
                list(value) if isinstance(value, tuple) else value,
                'needs plant.model = "mujoco"',
            )
        return
    dt = s.simulation.dt
    sub = dt / mj.timestep
    need(
        sub >= 1 - 1e-9 and abs(sub - round(sub)) <= 1e-9 * sub,
        "mujoco.timestep",
        mj.timestep,
        f"must divide simulation.dt = {dt:g} s (and so the control period) into a whole "
        "number of MuJoCo steps",
    )
    tc, damp = mj.solref
    need(
        tc >= 2 * mj.timestep and damp > 0,
        "mujoco.solref",
        list(mj.solref),
        f"needs a time constant >= 2 timestep = {2 * mj.timestep:g} s (MuJoCo clamps a "
        "smaller one) and a damping ratio > 0",
    )
    d0, dwidth, width, mid, power = mj.solimp
    need(
        0.0001 <= d0 <= dwidth <= 0.9999 and width > 0 and 0 < mid < 1 and power >= 1,
        "mujoco.solimp",
        list(mj.solimp),
        "must satisfy 0.0001 <= d0 <= dwidth <= 0.9999, width > 0, 0 < midpoint < 1, power >= 1",
    )
    mass = p.mass if p.mass is not None else s.robot.m
    need(
        4 * mj.wheel_mass < mass,
        "mujoco.wheel_mass",
        mj.wheel_mass,
        f"four wheels must weigh less than the robot ({mass:g} kg)",
    )
    # every law runs on this plant through its own firmware step (plants/mujoco/run.py),
    # with the sensor model, delay and torque limits of sampled mode
    need(
        bool(DECLARATIONS[s.controller.type].firmware),
        "controller.type",
        s.controller.type,
        'has no firmware step, which plant.model = "mujoco" runs (laws with one: '
        + ", ".join(n for n, d in DECLARATIONS.items() if d.firmware)
        + ")",
    )
    need(
        s.actuator.motor_lag == 0,
        "actuator.motor_lag",
        s.actuator.motor_lag,
        'must be 0 with plant.model = "mujoco" (the lag is not modelled there)',
    )
    if s.simulation.control != "sampled":
        per = 1.0 / (s.simulation.control_rate * dt)
        need(
            per >= 1 - 1e-9 and abs(per - round(per)) <= 1e-9 * per,
            "simulation.control_rate",
            s.simulation.control_rate,
            f"1/control_rate must be a whole number of steps dt = {dt:g} s",
        )
    # imported here: the plant plug-in builds on this module
    from ssmr_codegen.plants.mujoco import mjcf

    mjcf.geometry(s, file)  # the wheels leave the chassis a positive yaw inertia
    try:
        mjcf.compile_model(s)
    except ValueError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        need(False, "plant.model", "mujoco", f"MuJoCo does not accept the model: {first}")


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
        # the control rate, like [actuator] and [sensor], means something in sampled mode
        # only: accepted here, it would be ignored and still recorded in summary.json
        need(
            sim.control_rate == Simulation.control_rate,
            "simulation.control_rate",
            sim.control_rate,
            'needs simulation.control = "sampled" (the continuous law has no rate)',
        )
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
    # the sampled loop runs the firmware's discrete step: only laws that declare one
    with_step = [n for n, d in DECLARATIONS.items() if d.firmware]
    need(
        bool(DECLARATIONS[s.controller.type].firmware),
        "controller.type",
        s.controller.type,
        'has no firmware step, which simulation.control = "sampled" runs (laws with one: '
        + ", ".join(with_step)
        + ")",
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
        if name == "mujoco" and s.plant.model != "mujoco":
            continue  # the section is only allowed (and only means anything) with that plant
        sec = getattr(s, name)
        out[name] = {
            f.name: _plain(getattr(sec, f.name))
            for f in fields(sec)
            # a unicycle reference is shown as it always was (stamps stay the same)
            if not (name == "reference" and s.reference.kind == "unicycle"
                    and f.name not in UNICYCLE_KEYS)
        }  # fmt: skip
    if s.trajectory is not None and s.trajectory.info:
        out["reference"]["resolved"] = dict(s.trajectory.info)
    return out


def _plain(v: object) -> object:
    return [_plain(x) for x in v] if isinstance(v, tuple) else v
