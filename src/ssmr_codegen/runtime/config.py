"""Scenario configuration: typed dataclasses loaded from TOML and validated.

A scenario file may start with ``base = "paper"`` (a shipped scenario name or a path
relative to the file) and then override only the keys it changes. Every mistake raises
:class:`ConfigError` with the file, the key, the value and what is allowed.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import MISSING, dataclass, fields
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any, get_args, get_origin

import numpy as np

from ssmr_codegen import layout
from ssmr_codegen.runtime import expr

MAX_STEPS = 5_000_000


class ConfigError(ValueError):
    """A configuration mistake, worded for the user."""

    def __init__(self, file: str, key: str, value: object, allowed: str) -> None:
        self.file, self.key, self.value, self.allowed = file, key, value, allowed
        shown = repr(value) if not isinstance(value, str) else f'"{value}"'
        if len(shown) > 120:
            shown = shown[:117] + "..."
        super().__init__(f"{file}: {key} = {shown}: {allowed}")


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
}
CHOICES = {
    ("controller", "nominal_model"): layout.NOMINAL_MODELS,
    ("controller", "compensation"): layout.COMPENSATIONS,
    ("controller", "adaptation"): layout.ADAPTATIONS,
    ("controller", "friction"): layout.FRICTIONS,
    ("controller", "kinematics"): layout.KINEMATICS,
    ("plant", "friction"): layout.FRICTIONS,
}
SCHEDULES = {("reference", "v_ref"), ("reference", "omega_ref")} | {
    ("uncertainty", f.name) for f in fields(Uncertainty)
}


def shipped_scenarios() -> list[str]:
    root = resources.files("ssmr_codegen") / "scenarios"
    return sorted(p.name.removesuffix(".toml") for p in root.iterdir() if p.name.endswith(".toml"))


def _scenario_path(name: str) -> Path:
    return Path(str(resources.files("ssmr_codegen") / "scenarios" / f"{name}.toml"))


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
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(shown, "(syntax)", str(exc), "the file must be valid TOML") from None


def _merge(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in top.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _load_raw(path: Path, shown: str, depth: int = 0) -> dict[str, Any]:
    data = _read_toml(path, shown)
    base = data.pop("base", None)
    if base is None:
        return data
    if not isinstance(base, str) or depth > 8:
        raise ConfigError(shown, "base", base, "a shipped scenario name or a path to a TOML file")
    candidate = (path.parent / base) if base.endswith(".toml") else _scenario_path(base)
    return _merge(
        _load_raw(candidate, str(candidate) if base.endswith(".toml") else base, depth + 1), data
    )


def _number(file: str, key: str, v: object) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ConfigError(file, key, v, "must be a number")
    if not math.isfinite(v):
        raise ConfigError(file, key, v, "must be a finite number")
    return float(v)


def _convert(file: str, section: str, name: str, tp: object, v: object) -> object:
    key = f"{section}.{name}"
    if (section, name) in SCHEDULES:
        if isinstance(v, bool) or not isinstance(v, str | int | float):
            raise ConfigError(file, key, v, "must be a number or an expression of t in quotes")
        try:
            expr.parse(v)
        except expr.ExpressionError as exc:
            raise ConfigError(file, key, v, f"not a valid schedule: {exc}") from None
        return str(v) if isinstance(v, str) else repr(float(v))
    if tp is float:
        return _number(file, key, v)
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
    hints = {f.name: f.type for f in fields(cls)}
    resolved = {"float": float, "str": str, "Vec2": Vec2, "Vec3": Vec3}
    defaults = {f.name for f in fields(cls) if f.default is not MISSING}
    for f in names:
        if f not in table:
            if f in defaults:  # an optional key added later: the dataclass default
                continue
            raise ConfigError(file, f"{name}.{f}", "(missing)", "required key is missing")
        tp = resolved.get(str(hints[f]), hints[f])
        kwargs[f] = _convert(file, name, f, tp, table[f])
    return cls(**kwargs)


def _check_ranges(s: Scenario, file: str) -> None:
    def need(cond: bool, key: str, value: object, allowed: str) -> None:
        if not cond:
            raise ConfigError(file, key, value, allowed)

    r = s.robot
    for f in fields(Robot):
        need(getattr(r, f.name) > 0, f"robot.{f.name}", getattr(r, f.name), "must be > 0")
    n = s.nominal
    need(n.mu_x0 >= 0, "nominal.mu_x0", n.mu_x0, "must be >= 0")
    need(n.mu_y0 >= 0, "nominal.mu_y0", n.mu_y0, "must be >= 0")
    need(
        -r.a < n.x_icr0 < r.b,
        "nominal.x_icr0",
        n.x_icr0,
        f"must lie in (-a, b) = ({-r.a:g}, {r.b:g})",
    )
    g = s.gains
    for k in ("k_x", "k_y", "k_theta", "alpha0", "alpha1", "phi"):
        need(getattr(g, k) > 0, f"gains.{k}", getattr(g, k), "must be > 0")
    for k in ("kappa", "delta"):
        need(getattr(g, k) >= 0, f"gains.{k}", getattr(g, k), "must be >= 0")
    for k in ("beta", "k1", "k2"):
        need(
            all(x > 0 for x in getattr(g, k)),
            f"gains.{k}",
            list(getattr(g, k)),
            "each entry must be > 0",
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
    need(s.controller.epsilon > 0, "controller.epsilon", s.controller.epsilon, "must be > 0")
    need(s.plant.epsilon > 0, "plant.epsilon", s.plant.epsilon, "must be > 0")
    sim = s.simulation
    need(sim.T > 0, "simulation.T", sim.T, "must be > 0")
    need(sim.dt > 0, "simulation.dt", sim.dt, "must be > 0")
    need(sim.dt <= sim.T, "simulation.dt", sim.dt, f"must be <= T = {sim.T:g}")
    need(s.n_steps <= MAX_STEPS, "simulation.dt", sim.dt, f"T/dt must be at most {MAX_STEPS} steps")
    need(sim.transient >= 0, "simulation.transient", sim.transient, "must be >= 0")
    need(
        sim.reaching_tolerance > 0,
        "simulation.reaching_tolerance",
        sim.reaching_tolerance,
        "must be > 0",
    )


def sample_times(s: Scenario) -> np.ndarray:
    """The RK4 sample times t_k, t_k + h/2, t_k + h for every step, shape (3 N,)."""
    h = s.simulation.dt
    t = np.arange(s.n_steps) * h
    return np.stack([t, t + h / 2, t + h], axis=1).ravel()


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
    source = {
        0: "uncertainty.delta_mu_x",
        1: "uncertainty.delta_mu_y",
        2: "uncertainty.delta_x_icr",
        3: "uncertainty.delta_x_icr",
        4: "uncertainty.delta_tau_d",
        5: "uncertainty.delta_tau_d",
        6: "reference.v_ref",
        7: "reference.omega_ref",
        8: "reference.v_ref",
        9: "reference.omega_ref",
    }
    bad = ~np.isfinite(W)
    if bad.any():
        i, k = np.argwhere(bad)[0]
        key = source[int(i)]
        raise ConfigError(file, key, _source_of(s, key), f"is not finite at t = {t[k]:g} s")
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
    for row, key in ((0, "uncertainty.delta_mu_x"), (1, "uncertainty.delta_mu_y")):
        if (W[row] < 0).any():
            k = int(np.argmax(W[row] < 0))
            raise ConfigError(
                file,
                key,
                _source_of(s, key),
                f"makes the friction coefficient {W[row, k]:g} < 0 at t = {t[k]:g} s",
            )
    return W


@lru_cache(maxsize=4)
def rk4_exogenous(s: Scenario) -> np.ndarray:
    """w at every RK4 sample time of the run, (10, 3 N), read-only.

    Computed once per scenario: ``load`` validates it, the simulation reuses it.
    """
    W = exogenous(s, sample_times(s), s.source)
    W.flags.writeable = False
    return W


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
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw  # a bare word such as sign or an expression of t
        section = data.setdefault(path[0], {})
        if not isinstance(section, dict):
            raise ConfigError("--set", path[0], section, "must be a table")
        section[path[1]] = value
    return data


def load(config: str | None = None, overrides: list[str] | None = None) -> Scenario:
    """Load a scenario: a shipped name (default ``paper``) or a path to a TOML file.

    ``overrides`` are ``section.key=value`` strings (TOML values); a mistake in one of them
    is reported against ``--set``.
    """
    overridden = {item.split("=", 1)[0].strip() for item in overrides or []}
    try:
        return _load(config, overrides)
    except ConfigError as exc:
        if exc.key.split("[")[0] in overridden and exc.file != "--set":
            raise ConfigError("--set", exc.key, exc.value, exc.allowed) from None
        raise


def _load(config: str | None, overrides: list[str] | None) -> Scenario:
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
    for k in data:
        if k not in SECTIONS:
            raise ConfigError(
                shown,
                k,
                data[k],
                f"unknown section; allowed: name, description, base, {', '.join(SECTIONS)}",
            )
    for k in ("name", "description"):
        if k in meta and not isinstance(meta[k], str):
            raise ConfigError(shown, k, meta[k], "must be a string")
    parts = {name: _section(shown, name, cls, data.get(name, {})) for name, cls in SECTIONS.items()}
    scenario = Scenario(
        name=str(meta.get("name", path.stem)),
        description=str(meta.get("description", "")),
        source=shown,
        **parts,  # type: ignore[arg-type]
    )
    _check_ranges(scenario, shown)
    rk4_exogenous(scenario)  # validates every value the schedules reach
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
