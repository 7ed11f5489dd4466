"""Scenario configuration: typed dataclasses loaded from TOML and validated.

A scenario file may start with ``base = "paper"`` (a shipped scenario name or a path
relative to the file) and then override only the keys it changes. Every mistake raises
:class:`ConfigError` with the file, the key, the value and what is allowed.
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from collections.abc import Iterator
from dataclasses import MISSING, dataclass, fields
from importlib import resources
from pathlib import Path
from typing import Any, get_args, get_origin

import numpy as np

from ssmr_codegen import layout
from ssmr_codegen.runtime import expr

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


@dataclass(frozen=True)
class Gains:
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


@dataclass(frozen=True)
class Controller:
    nominal_model: str
    compensation: str
    adaptation: str
    friction: str
    epsilon: float  # tanh width, m/s
    kinematics: str = "com"  # tracked point; optional in TOML so older files still load


@dataclass(frozen=True)
class Plant:
    friction: str
    epsilon: float


@dataclass(frozen=True)
class Reference:
    v_ref: str  # schedule of t, m/s
    omega_ref: str  # schedule of t, rad/s
    q_ref0: Vec3


@dataclass(frozen=True)
class Initial:
    q: Vec3
    eta: Vec2
    e_z: Vec2
    b0_hat: Vec2
    b1_hat: Vec2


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

    @property
    def n_steps(self) -> int:
        return round(self.simulation.T / self.simulation.dt)

    def params(self) -> np.ndarray:
        """The packed parameter vector of the generated functions (layout.PARAMS)."""
        r, n, g, c, p = self.robot, self.nominal, self.gains, self.controller, self.plant
        vec = [
            r.a,
            r.b,
            r.c,
            r.r,
            r.m,
            r.I,
            r.g,
            n.mu_x0,
            n.mu_y0,
            n.x_icr0,
            g.k_x,
            g.k_y,
            g.k_theta,
            *g.beta,
            *g.gamma,
            *g.k1,
            *g.k2,
            *g.sigma,
            g.alpha0,
            g.alpha1,
            g.phi,
            g.kappa,
            g.delta,
            layout.NOMINAL_MODELS.index(c.nominal_model),
            layout.COMPENSATIONS.index(c.compensation),
            layout.ADAPTATIONS.index(c.adaptation),
            layout.FRICTIONS.index(c.friction),
            c.epsilon,
            layout.KINEMATICS.index(c.kinematics),
            layout.FRICTIONS.index(p.friction),
            p.epsilon,
        ]
        assert len(vec) == len(layout.PARAMS)
        return np.array(vec, dtype=float)

    def initial_state(self) -> np.ndarray:
        i = self.initial
        x = [*i.q, *self.reference.q_ref0, *i.eta, *i.e_z, *i.b0_hat, *i.b1_hat]
        return np.array(x, dtype=float)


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
}
CHOICES = {
    ("controller", "nominal_model"): layout.NOMINAL_MODELS,
    ("controller", "compensation"): layout.COMPENSATIONS,
    ("controller", "adaptation"): layout.ADAPTATIONS,
    ("controller", "friction"): layout.FRICTIONS,
    ("controller", "kinematics"): layout.KINEMATICS,
    ("plant", "friction"): layout.FRICTIONS,
    ("output", "series"): SERIES_CHOICES,
}
#: physically meaningful closed ranges [lo, hi] of every number (units of the field); values
#: outside them either make no sense for a skid-steer robot or overflow the model's arithmetic
RANGES: dict[tuple[str, str], tuple[float, float, str]] = {
    ("robot", "a"): (1e-3, 10.0, "m"),
    ("robot", "b"): (1e-3, 10.0, "m"),
    ("robot", "c"): (1e-3, 10.0, "m"),
    ("robot", "r"): (1e-3, 5.0, "m"),
    ("robot", "m"): (1e-2, 1e5, "kg"),
    ("robot", "I"): (1e-4, 1e6, "kg m^2"),
    ("robot", "g"): (0.1, 100.0, "m/s^2"),
    ("nominal", "mu_x0"): (0.0, 5.0, ""),
    ("nominal", "mu_y0"): (0.0, 5.0, ""),
    ("gains", "k_x"): (1e-6, 1e6, "1/s"),
    ("gains", "k_y"): (1e-6, 1e6, "1/m^2"),
    ("gains", "k_theta"): (1e-6, 1e6, "1/s"),
    ("gains", "alpha0"): (1e-6, 1e9, ""),
    ("gains", "alpha1"): (1e-6, 1e9, ""),
    ("gains", "beta"): (1e-6, 1e6, ""),
    ("gains", "k1"): (1e-6, 1e6, ""),
    ("gains", "k2"): (1e-6, 1e6, ""),
    ("gains", "phi"): (1e-9, 1e3, ""),
    ("gains", "kappa"): (0.0, 1e6, ""),
    ("gains", "delta"): (0.0, 1e6, ""),
    ("controller", "epsilon"): (1e-9, 10.0, "m/s"),
    ("plant", "epsilon"): (1e-9, 10.0, "m/s"),
    ("reference", "q_ref0"): (-1e3, 1e3, "m, m, rad"),
    ("initial", "q"): (-1e3, 1e3, "m, m, rad"),
    ("initial", "eta"): (-50.0, 50.0, "m/s, rad/s"),
    ("initial", "e_z"): (-1e3, 1e3, "m, rad"),
    ("initial", "b0_hat"): (-1e6, 1e6, ""),
    ("initial", "b1_hat"): (-1e6, 1e6, ""),
    ("simulation", "T"): (1e-6, 1e6, "s"),
    ("simulation", "dt"): (1e-6, 1.0, "s"),
    ("simulation", "transient"): (0.0, 1e6, "s"),
    ("simulation", "reaching_tolerance"): (1e-12, 1e6, ""),
    ("output", "every"): (1, 1e6, "steps"),
}
#: admissible values of the exogenous signals the schedules produce (row of EXOGENOUS)
SIGNAL_RANGES = {
    "mu_x": (0.0, 5.0),
    "mu_y": (0.0, 5.0),
    "tau_d1": (-1e5, 1e5),
    "v_ref": (-50.0, 50.0),
    "omega_ref": (-50.0, 50.0),
}
SCHEDULES = {("reference", "v_ref"), ("reference", "omega_ref")} | {
    ("uncertainty", f.name) for f in fields(Uncertainty)
}


def shipped_scenarios() -> list[str]:
    root = resources.files("ssmr_codegen") / "scenarios"
    return sorted(p.name.removesuffix(".toml") for p in root.iterdir() if p.name.endswith(".toml"))


def _scenario_path(name: str) -> Path:
    return Path(str(resources.files("ssmr_codegen") / "scenarios" / f"{name}.toml"))


def _parse_toml(text: str) -> dict[str, Any]:
    """tomllib.loads, with pathological nesting reported as a TOML error (not a crash)."""
    try:
        return tomllib.loads(text)
    except (RecursionError, MemoryError):
        raise tomllib.TOMLDecodeError("values nested too deeply") from None


def _read_toml(path: Path, shown: str) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(
            shown,
            "(file)",
            str(path),
            "no such file; shipped scenarios are " + ", ".join(shipped_scenarios()),
        ) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(shown, "(file)", str(path), f"cannot be read: {exc}") from None
    try:
        return _parse_toml(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(shown, "(syntax)", str(exc), "the file must be valid TOML") from None


def _merge(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in top.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


MAX_BASE_DEPTH = 8


def _load_raw(path: Path, shown: str, chain: tuple[str, ...] = ()) -> dict[str, Any]:
    data = _read_toml(path, shown)
    base = data.pop("base", None)
    if base is None:
        return data
    if not isinstance(base, str) or not base:
        raise ConfigError(shown, "base", base, "a shipped scenario name or a path to a TOML file")
    is_path = base.endswith(".toml")
    candidate = (path.parent / base) if is_path else _scenario_path(base)
    if not is_path and base not in shipped_scenarios():
        raise ConfigError(
            shown,
            "base",
            base,
            f"not a shipped scenario ({', '.join(shipped_scenarios())}) nor a .toml path",
        )
    here = str(path.resolve())
    there = str(candidate.resolve())
    seen = (*chain, here)
    if there in seen:
        names = " -> ".join(Path(p).name for p in (*seen, there))
        raise ConfigError(shown, "base", base, f"inheritance cycle ({names}); remove one base")
    if len(seen) > MAX_BASE_DEPTH:
        raise ConfigError(shown, "base", base, f"at most {MAX_BASE_DEPTH} levels of base")
    return _merge(_load_raw(candidate, str(candidate) if is_path else base, seen), data)


def _number(file: str, key: str, v: object) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ConfigError(file, key, v, "must be a number")
    try:
        x = float(v)
    except OverflowError:
        x = math.inf
    if not math.isfinite(x):
        raise ConfigError(file, key, v, "must be a finite number")
    return x


def _integer(file: str, key: str, v: object) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ConfigError(file, key, v, "must be a whole number")
    return int(v)


def _convert(file: str, section: str, name: str, tp: object, v: object) -> object:
    key = f"{section}.{name}"
    if (section, name) in SCHEDULES:
        if isinstance(v, bool) or not isinstance(v, str | int | float):
            raise ConfigError(file, key, v, "must be a number or an expression of t in quotes")
        if isinstance(v, int | float):
            v = _number(file, key, v)
        try:
            expr.parse(v)
        except expr.ExpressionError as exc:
            raise ConfigError(file, key, v, f"not a valid schedule: {exc}") from None
        return str(v) if isinstance(v, str) else repr(float(v))
    if tp is float:
        return _number(file, key, v)
    if tp is int:
        return _integer(file, key, v)
    if tp is str:
        choices = CHOICES.get((section, name))
        if not isinstance(v, str):
            raise ConfigError(
                file,
                key,
                v,
                "must be a string" + (f", one of {', '.join(choices)}" if choices else ""),
            )
        if choices and v not in choices:
            raise ConfigError(file, key, v, f"must be one of {', '.join(choices)}")
        return v
    if get_origin(tp) is tuple:
        n = len(get_args(tp))
        if not isinstance(v, list) or len(v) != n:
            raise ConfigError(file, key, v, f"must be a list of {n} numbers")
        return tuple(_number(file, f"{key}[{i}]", x) for i, x in enumerate(v))
    raise AssertionError(tp)  # pragma: no cover


def _section(file: str, name: str, cls: type, table: object) -> object:
    if not isinstance(table, dict):
        raise ConfigError(file, name, table, "must be a table ([" + name + "])")
    names = [f.name for f in fields(cls)]
    for k in table:
        if k not in names:
            raise ConfigError(
                file, f"{name}.{k}", table[k], f"unknown key; [{name}] takes {', '.join(names)}"
            )
    kwargs = {}
    resolved = {"float": float, "int": int, "str": str, "Vec2": Vec2, "Vec3": Vec3}
    for f in fields(cls):
        if f.name not in table:
            if f.default is not MISSING:
                continue
            raise ConfigError(file, f"{name}.{f.name}", "(missing)", "required key is missing")
        tp = resolved.get(str(f.type), f.type)
        kwargs[f.name] = _convert(file, name, f.name, tp, table[f.name])
    return cls(**kwargs)


def _fmt_range(lo: float, hi: float, unit: str) -> str:
    return f"must lie in [{lo:g}, {hi:g}]" + (f" ({unit})" if unit else "")


def _check_ranges(s: Scenario, file: str, overridden: frozenset[str] = frozenset()) -> None:
    def need(cond: bool, key: str, value: object, allowed: str) -> None:
        if not cond:
            raise ConfigError(file, key, value, allowed)

    for (section, name), (lo, hi, unit) in RANGES.items():
        v = getattr(getattr(s, section), name)
        shown = list(v) if isinstance(v, tuple) else v
        values = v if isinstance(v, tuple) else (v,)
        rule = _fmt_range(lo, hi, unit)
        need(
            all(lo <= x <= hi for x in values),
            f"{section}.{name}",
            shown,
            rule if not isinstance(v, tuple) else "each entry " + rule,
        )
    r, n, g = s.robot, s.nominal, s.gains
    need(
        -r.a < n.x_icr0 < r.b,
        "nominal.x_icr0",
        n.x_icr0,
        f"must lie in (-a, b) = ({-r.a:g}, {r.b:g})",
    )
    need(
        all(1 < x < 2 for x in g.gamma),
        "gains.gamma",
        list(g.gamma),
        "each entry must satisfy 1 < gamma < 2",
    )
    need(
        all(0 < x < 1 for x in g.sigma),
        "gains.sigma",
        list(g.sigma),
        "each entry must satisfy 0 < sigma < 1",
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


def sample_times(s: Scenario, k0: int = 0, k1: int | None = None) -> np.ndarray:
    """The RK4 sample times t_k, t_k + h/2, t_k + h for steps k0 <= k < k1, shape (3 (k1-k0),)."""
    h = s.simulation.dt
    t = np.arange(k0, s.n_steps if k1 is None else k1) * h
    return np.stack([t, t + h / 2, t + h], axis=1).ravel()


SOURCE_OF_ROW = (
    "uncertainty.delta_mu_x",
    "uncertainty.delta_mu_y",
    "uncertainty.delta_x_icr",
    "uncertainty.delta_x_icr",
    "uncertainty.delta_tau_d",
    "uncertainty.delta_tau_d",
    "reference.v_ref",
    "reference.omega_ref",
    "reference.v_ref",
    "reference.omega_ref",
)


def exogenous(s: Scenario, t: np.ndarray, file: str = "") -> np.ndarray:
    """w(t) (layout.EXOGENOUS) at the times ``t``, shape (10, len(t)), Fortran order.

    Raises ConfigError if a schedule leaves its admissible range at any of these times.
    """
    u, n = s.uncertainty, s.nominal
    parts = {
        k: expr.parse(getattr(u, k))(t)
        for k in ("delta_mu_x", "delta_mu_y", "delta_x_icr", "delta_tau_d")
    }
    v_ref = expr.parse(s.reference.v_ref)(t)
    w_ref = expr.parse(s.reference.omega_ref)(t)
    x_icr = n.x_icr0 + parts["delta_x_icr"].val
    rows = [
        n.mu_x0 + parts["delta_mu_x"].val,
        n.mu_y0 + parts["delta_mu_y"].val,
        x_icr,
        parts["delta_x_icr"].der,
        parts["delta_tau_d"].val,
        parts["delta_tau_d"].val,
        v_ref.val,
        w_ref.val,
        v_ref.der,
        w_ref.der,
    ]
    W = np.asfortranarray(np.vstack(rows))
    check_exogenous(s, W, t, file)
    return W


def check_exogenous(s: Scenario, W: np.ndarray, t: np.ndarray, file: str = "") -> None:
    """Raise ConfigError if w (10, len(t)) at the times ``t`` leaves its admissible range."""
    u = s.uncertainty
    x_icr = W[layout.EXOGENOUS.index("x_icr")]
    bad = ~np.isfinite(W)
    if bad.any():
        i, k = np.argwhere(bad)[0]
        key = SOURCE_OF_ROW[int(i)]
        what = "its time derivative" if i in (3, 8, 9) else "it"
        raise ConfigError(file, key, _source_of(s, key), f"{what} is not finite at t = {t[k]:g} s")
    r = s.robot
    out = (x_icr <= -r.a) | (x_icr >= r.b)
    if out.any():
        k = int(np.argmax(out))
        raise ConfigError(
            file,
            "uncertainty.delta_x_icr",
            u.delta_x_icr,
            f"makes X_ICR = {x_icr[k]:g} m at t = {t[k]:g} s; X_ICR must stay in "
            f"(-a, b) = ({-r.a:g}, {r.b:g})",
        )
    for name, (lo, hi) in SIGNAL_RANGES.items():
        row = layout.EXOGENOUS.index(name)
        outside = (W[row] < lo) | (W[row] > hi)
        if outside.any():
            k = int(np.argmax(outside))
            key = SOURCE_OF_ROW[row]
            raise ConfigError(
                file,
                key,
                _source_of(s, key),
                f"makes {name} = {W[row, k]:g} at t = {t[k]:g} s; {name} must stay in "
                f"[{lo:g}, {hi:g}]",
            )


def rk4_exogenous(s: Scenario, k0: int = 0, k1: int | None = None) -> np.ndarray:
    """w at the RK4 sample times of steps k0 <= k < k1 (default: the whole run), (10, 3 (k1-k0)).

    Column 3 j + i is stage i (t, t + h/2, t + h) of step k0 + j. Nothing is cached: sampled
    signals are passed explicitly, and long runs sample them block by block.
    """
    return exogenous(s, sample_times(s, k0, k1), s.source)


def exogenous_blocks(s: Scenario, block: int = SAMPLE_BLOCK_STEPS) -> Iterator[np.ndarray]:
    """rk4_exogenous of consecutive blocks of ``block`` steps covering the run."""
    for k0 in range(0, s.n_steps, block):
        yield rk4_exogenous(s, k0, min(k0 + block, s.n_steps))


def validate_schedules(s: Scenario) -> None:
    """Check every value the schedules reach at the RK4 sample times and at t = T."""
    for _ in exogenous_blocks(s):
        pass
    exogenous(s, np.array([s.n_steps * s.simulation.dt]), s.source)


def _source_of(s: Scenario, key: str) -> str:
    section, name = key.split(".")
    return str(getattr(getattr(s, section), name))


def _apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    for item in overrides:
        if "=" not in item:
            raise ConfigError("--set", item, item, "must look like section.key=value")
        key, raw = item.split("=", 1)
        path = key.strip().split(".")
        if len(path) != 2 or path[0] not in SECTIONS:
            raise ConfigError(
                "--set",
                key,
                raw,
                f"key must be section.key with section one of {', '.join(SECTIONS)}",
            )
        try:
            value = _parse_toml(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError as exc:
            if "nested too deeply" in str(exc):
                raise ConfigError("--set", key, raw, "values nested too deeply") from None
            value = raw  # a bare word such as sign or an expression of t
        section = data.setdefault(path[0], {})
        if not isinstance(section, dict):
            raise ConfigError("--set", path[0], section, "must be a table")
        section[path[1]] = value
    return data


#: sections that other commands read from a scenario file (simulate ignores them)
EXTRA_SECTIONS = ("montecarlo",)


def load(config: str | None = None, overrides: list[str] | None = None) -> Scenario:
    """Load a scenario: a shipped name (default ``paper``) or a path to a TOML file.

    ``overrides`` are ``section.key=value`` strings (TOML values); a mistake in one of them
    is reported against ``--set``.
    """
    return load_with_extras(config, overrides)[0]


def load_with_extras(
    config: str | None = None, overrides: list[str] | None = None
) -> tuple[Scenario, dict[str, Any]]:
    """:func:`load`, and the raw tables of :data:`EXTRA_SECTIONS` found in the file."""
    overridden = frozenset(item.split("=", 1)[0].strip() for item in overrides or [])
    try:
        extras: dict[str, Any] = {}
        return _load(config, overrides, overridden, extras), extras
    except ConfigError as exc:
        if exc.key.split("[")[0] in overridden and exc.file != "--set":
            raise ConfigError("--set", exc.key, exc.value, exc.allowed) from None
        raise


def _load(
    config: str | None,
    overrides: list[str] | None,
    overridden: frozenset[str],
    extras: dict[str, Any],
) -> Scenario:
    if config is None or (not config.endswith(".toml") and "/" not in config):
        name = config or "paper"
        if name not in shipped_scenarios():
            raise ConfigError(
                "--config",
                "(scenario)",
                name,
                f"not a shipped scenario ({', '.join(shipped_scenarios())}) nor a .toml path",
            )
        path, shown = _scenario_path(name), f"scenarios/{name}.toml"
    else:
        path, shown = Path(config), config
    data = _load_raw(path, shown)
    data = _apply_overrides(data, list(overrides or []))
    meta = {k: data.pop(k) for k in ("name", "description") if k in data}
    extras.update({k: data.pop(k) for k in EXTRA_SECTIONS if k in data})
    for k in data:
        if k not in SECTIONS:
            raise ConfigError(
                shown,
                k,
                data[k],
                "unknown section; allowed: name, description, base, "
                + ", ".join([*SECTIONS, *EXTRA_SECTIONS]),
            )
    for k in ("name", "description"):
        if k in meta and not isinstance(meta[k], str):
            raise ConfigError(shown, k, meta[k], "must be a string")
    name = str(meta.get("name", path.stem))
    if not NAME_PATTERN.fullmatch(name):
        why = NAME_RULE if "name" in meta else f"{NAME_RULE}; the file name gives it: set name ="
        raise ConfigError(shown, "name", name, why)
    parts = {key: _section(shown, key, cls, data.get(key, {})) for key, cls in SECTIONS.items()}
    scenario = Scenario(
        name=name,
        description=str(meta.get("description", "")),
        source=shown,
        **parts,  # type: ignore[arg-type]
    )
    _check_ranges(scenario, shown, overridden)
    validate_schedules(scenario)
    return scenario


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
