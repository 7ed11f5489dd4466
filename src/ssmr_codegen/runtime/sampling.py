"""Monte Carlo specification: distributions per parameter, sampling, and applying a sample.

The ``[montecarlo]`` section of a scenario file declares what varies::

    [montecarlo]
    final_error_criterion_m = 0.02        # a run "meets the criterion" below this final error
    [montecarlo.parameters]
    "plant.mu_x" = { dist = "uniform", low = 0.10, high = 0.25 }
    "plant.x_icr" = { dist = "normal", mean = -0.18, std = 0.03, low = -0.35, high = 0.0 }
    "initial.theta" = { dist = "choice", values = [0.0, 0.785, 1.571] }
    "disturbance.amplitude" = 20.0      # a plain number is a fixed value

Sample i of a study with seed s is drawn from ``numpy.random.default_rng([s, i])`` alone,
so it does not depend on how many workers run the study or in which order.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import lru_cache
from statistics import NormalDist
from typing import Any

import numpy as np

from ssmr_codegen import layout, registry
from ssmr_codegen.blocks import Block
from ssmr_codegen.runtime import expr
from ssmr_codegen.runtime.config import ConfigError, Scenario
from ssmr_codegen.runtime.loading import number


@dataclass(frozen=True)
class Parameter:
    """A parameter a study may vary: what it is, its unit and its physical range."""

    name: str
    unit: str
    description: str
    admissible: Callable[[Scenario, float], str | None]  # None if ok, else what is allowed
    #: what the scenario must be for the parameter to act at all (None if it does)
    requires: Callable[[Scenario], str | None] = lambda s: None


def _between(lo: float, hi: float, unit: str) -> Callable[[Scenario, float], str | None]:
    def check(s: Scenario, v: float) -> str | None:
        return None if lo <= v <= hi else f"must lie in [{lo:g}, {hi:g}] {unit}".rstrip()

    return check


def _icr(s: Scenario, v: float) -> str | None:
    a, b = s.robot.a, s.robot.b
    return None if -a < v < b else f"must lie in (-a, b) = ({-a:g}, {b:g}) m"


def _record(key: str) -> Callable[[Scenario, float], str | None]:
    """The range of the registry record ``key`` (:mod:`ssmr_codegen.registry`)."""
    rec = registry.param(key)
    assert rec.lo is not None and rec.hi is not None, key
    return _between(rec.lo, rec.hi, rec.unit)


def _entry(
    name: str, block: Block = layout.EXOGENOUS_BLOCK, unit: str | None = None
) -> Callable[[Scenario, float], str | None]:
    """The range the layout declares for entry ``name`` (an exogenous signal by default)."""
    e = block.entry(name)
    assert e.lo is not None and e.hi is not None, name
    return _between(e.lo, e.hi, e.unit if unit is None else unit)


def _slip_plant(s: Scenario) -> str | None:
    """Traction acts on a plant that models wheel-ground contact (the paper's has none)."""
    if s.plant.model != "slip":
        return f'needs [plant] model = "slip" (this plant is "{s.plant.model}")'
    return None


def _unicycle_reference(s: Scenario) -> str | None:
    """The unicycle reference's schedules, which a path, table or waypoints reference
    replaces with its own (sampling them would change nothing)."""
    if s.reference.kind != "unicycle":
        return (f'needs [reference] kind = "unicycle" (this reference is '
                f'"{s.reference.kind}", whose speed comes from its path)')  # fmt: skip
    return None


def _unit(key: str) -> str:
    return registry.param(key).unit


PARAMETERS = {
    p.name: p
    for p in (
        Parameter("plant.mu_x", "", "true longitudinal friction coefficient, before the "
                  "scenario's schedule is added", _entry("mu_x")),
        Parameter("plant.mu_y", "", "true lateral friction coefficient, before the schedule",
                  _entry("mu_y")),
        Parameter("plant.x_icr", "m", "true X_ICR, before the schedule", _icr),
        Parameter("plant.mass", _unit("plant.mass"), "true mass (the controller keeps robot.m)",
                  _record("plant.mass")),
        Parameter("plant.inertia", _unit("plant.inertia"),
                  "true yaw inertia (the controller keeps robot.I)", _record("plant.inertia")),
        Parameter("plant.gear_efficiency", _unit("plant.gear_efficiency"),
                  "true drive-train efficiency (the controller converts with "
                  "robot.gear_efficiency)", _record("plant.gear_efficiency")),
        Parameter("plant.mu_traction", "", "true traction coefficient of a contact plant (the "
                  "slip plant's friction-ellipse longitudinal mu)", _between(0.05, 5.0, ""),
                  _slip_plant),
        Parameter("nominal.mu_x0", "", "the controller's nominal mu_x", _record("nominal.mu_x0")),
        Parameter("nominal.mu_y0", "", "the controller's nominal mu_y", _record("nominal.mu_y0")),
        Parameter("nominal.x_icr0", "m", "the controller's nominal X_ICR", _icr),
        # the schedule feeds both rows of S^T tau_d: a force (N) and a moment (N m)
        Parameter("disturbance.amplitude", "N, N m", "tau_d~ applied on both sides in the "
                  "window", _entry("tau_d1", unit="N, N m")),
        Parameter("disturbance.start", "s", "start of the disturbance window",
                  _between(0.0, 1e6, "s")),
        Parameter("disturbance.duration", "s", "length of the disturbance window",
                  _between(0.0, 1e6, "s")),
        Parameter("initial.X", "m", "initial X", _entry("X", layout.STATE_BLOCK)),
        Parameter("initial.Y", "m", "initial Y", _entry("Y", layout.STATE_BLOCK)),
        Parameter("initial.theta", "rad", "initial heading", _entry("theta", layout.STATE_BLOCK)),
        Parameter("reference.v_ref", "m/s", "constant reference speed", _entry("v_ref"),
                  _unicycle_reference),
        Parameter("reference.omega_ref", "rad/s", "constant reference yaw rate",
                  _entry("omega_ref"), _unicycle_reference),
    )
}  # fmt: skip
DISTRIBUTIONS = {
    "uniform": ("low", "high"),
    "normal": ("mean", "std"),  # optional low, high: truncation
    "lognormal": ("median", "sigma"),  # optional low, high: truncation
    "choice": ("values",),
}
OPTIONAL = {"normal": ("low", "high"), "lognormal": ("low", "high")}


@dataclass(frozen=True)
class Distribution:
    """One parameter's distribution; ``draw`` maps a uniform u in (0, 1) to a value."""

    name: str
    kind: str
    args: dict[str, Any]

    def draw(self, u: float) -> float:
        a = self.args
        if self.kind == "fixed":
            return float(a["value"])
        if self.kind == "uniform":
            return a["low"] + u * (a["high"] - a["low"])
        if self.kind == "choice":
            values = a["values"]
            return float(values[min(int(u * len(values)), len(values) - 1)])
        lo_p, hi_p = self._mass()
        z = NormalDist().inv_cdf(lo_p + u * (hi_p - lo_p))
        if self.kind == "normal":
            return a["mean"] + a["std"] * z
        return a["median"] * math.exp(a["sigma"] * z)

    def _mass(self) -> tuple[float, float]:
        """The normal probabilities of the truncation bounds (inverse-CDF sampling)."""
        a, nd = self.args, NormalDist()

        def z(x: float) -> float:
            if self.kind == "normal":
                return (x - a["mean"]) / a["std"]
            return math.log(x / a["median"]) / a["sigma"] if x > 0 else -math.inf

        lo = nd.cdf(z(a["low"])) if "low" in a and z(a["low"]) > -math.inf else 0.0
        hi = nd.cdf(z(a["high"])) if "high" in a else 1.0
        return lo, hi

    def support(self) -> tuple[float, float]:
        """The smallest and largest value the distribution can give (inf if unbounded)."""
        a = self.args
        if self.kind == "fixed":
            return float(a["value"]), float(a["value"])
        if self.kind == "uniform":
            return a["low"], a["high"]
        if self.kind == "choice":
            return min(a["values"]), max(a["values"])
        lo = a.get("low", -math.inf if self.kind == "normal" else 0.0)
        return lo, a.get("high", math.inf)


@dataclass(frozen=True)
class StudySpec:
    """The parsed ``[montecarlo]`` section."""

    distributions: tuple[Distribution, ...]
    final_error_criterion_m: float = 0.02

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(d.name for d in self.distributions)


def _distribution(file: str, name: str, raw: object) -> Distribution:
    key = f"montecarlo.parameters.{name}"
    if isinstance(raw, int | float) and not isinstance(raw, bool):
        return Distribution(name, "fixed", {"value": number(file, key, raw)})
    if not isinstance(raw, dict):
        raise ConfigError(
            file,
            key,
            raw,
            'a number or a table such as { dist = "uniform", low = 0.1, high = 0.2 }',
        )
    kind = raw.get("dist")
    if kind not in DISTRIBUTIONS:
        raise ConfigError(file, f"{key}.dist", kind, f"must be one of {', '.join(DISTRIBUTIONS)}")
    allowed = {"dist", *DISTRIBUTIONS[kind], *OPTIONAL.get(kind, ())}
    for k in raw:
        if k not in allowed:
            raise ConfigError(
                file,
                f"{key}.{k}",
                raw[k],
                f"unknown; {kind} takes {', '.join(sorted(allowed - {'dist'}))}",
            )
    for k in DISTRIBUTIONS[kind]:
        if k not in raw:
            raise ConfigError(file, f"{key}.{k}", "(missing)", f"required for {kind}")
    args: dict[str, Any] = {}
    if kind == "choice":
        values = raw["values"]
        if not isinstance(values, list) or not values:
            raise ConfigError(file, f"{key}.values", values, "must be a non-empty list of numbers")
        args["values"] = [number(file, f"{key}.values[{i}]", x) for i, x in enumerate(values)]
        return Distribution(name, kind, args)
    for k in allowed - {"dist"}:
        if k in raw:
            args[k] = number(file, f"{key}.{k}", raw[k])
    if kind == "uniform" and not args["low"] < args["high"]:
        raise ConfigError(
            file,
            f"{key}.high",
            args["high"],
            f"must be > low = {args['low']:g} (empty or inverted bounds)",
        )
    spread = "std" if kind == "normal" else "sigma"
    if kind in ("normal", "lognormal"):
        if args[spread] <= 0:
            raise ConfigError(file, f"{key}.{spread}", args[spread], "must be > 0")
        if kind == "lognormal" and args["median"] <= 0:
            raise ConfigError(file, f"{key}.median", args["median"], "must be > 0")
        if "low" in args and "high" in args and not args["low"] < args["high"]:
            raise ConfigError(
                file,
                f"{key}.high",
                args["high"],
                f"must be > low = {args['low']:g} (empty or inverted bounds)",
            )
        d = Distribution(name, kind, args)
        lo_p, hi_p = d._mass()
        if hi_p - lo_p < 1e-9:
            raise ConfigError(
                file,
                key,
                raw,
                "the truncation [low, high] leaves no probability "
                "mass; widen it or move it towards the centre",
            )
        return d
    return Distribution(name, kind, args)


def parse_spec(file: str, section: object) -> StudySpec:
    """Parse the ``[montecarlo]`` table of a scenario file (ConfigError on any mistake)."""
    if section is None:
        raise ConfigError(
            file,
            "montecarlo",
            "(missing)",
            "a Monte Carlo study needs a [montecarlo] section with parameters",
        )
    if not isinstance(section, dict):
        raise ConfigError(file, "montecarlo", section, "must be a table")
    for k in section:
        if k not in ("parameters", "final_error_criterion_m"):
            raise ConfigError(
                file,
                f"montecarlo.{k}",
                section[k],
                "unknown key; [montecarlo] takes parameters, final_error_criterion_m",
            )
    params = section.get("parameters", {})
    if not isinstance(params, dict) or not params:
        raise ConfigError(
            file, "montecarlo.parameters", params, "must be a table of at least one parameter"
        )
    for name in params:
        if name not in PARAMETERS:
            raise ConfigError(
                file,
                f"montecarlo.parameters.{name}",
                params[name],
                f"unknown parameter; allowed: {', '.join(PARAMETERS)}",
            )
    window = [n for n in params if n.startswith("disturbance.")]
    if window and len(window) != 3:
        raise ConfigError(
            file,
            f"montecarlo.parameters.{window[0]}",
            params[window[0]],
            "disturbance.amplitude, .start and .duration go together: give all "
            "three (a plain number fixes one)",
        )
    criterion = number(
        file, "montecarlo.final_error_criterion_m", section.get("final_error_criterion_m", 0.02)
    )
    if criterion <= 0:
        raise ConfigError(file, "montecarlo.final_error_criterion_m", criterion, "must be > 0")
    dists = tuple(_distribution(file, n, params[n]) for n in params)
    return StudySpec(dists, criterion)


def check_support(file: str, spec: StudySpec, s: Scenario) -> None:
    """Refuse distributions that can give values outside a parameter's physical range."""
    for d in spec.distributions:
        missing = PARAMETERS[d.name].requires(s)
        if missing is not None:
            raise ConfigError(file, f"montecarlo.parameters.{d.name}", {**d.args}, missing)
        lo, hi = d.support()
        for v in (lo, hi):
            why = PARAMETERS[d.name].admissible(s, v)
            if why is not None:
                raise ConfigError(
                    file,
                    f"montecarlo.parameters.{d.name}",
                    {**d.args},
                    f"can give {v:g}; {d.name} {why} (truncate with low/high)",
                )


#: at most this many sampled plant parameters get their support's corners checked together
CORNER_PARAMETERS = 8


def check_corners(file: str, spec: StudySpec, s: Scenario) -> None:
    """Refuse a study whose sampled plant can fail the scenario's own checks (for example
    the slip plant's RK4 step limit, which heavier loads and higher traction lower): every
    corner of the sampled plant parameters' supports is applied and checked as a file is."""
    from itertools import product

    from ssmr_codegen.runtime.schema import check_plant

    box = [(d.name, d.support()) for d in spec.distributions if d.name.startswith("plant.")]
    if not box or len(box) > CORNER_PARAMETERS:
        return
    for corner in product(*(bounds for _, bounds in box)):
        values = {name: v for (name, _), v in zip(box, corner, strict=True)}
        check_plant(apply(s, values).scenario, _need_at(file, values))


def _need_at(file: str, values: dict[str, float]) -> Callable[[bool, str, object, str], None]:
    """The scenario checks' ``need``, worded for the corner ``values`` of a study's box."""

    def need(cond: bool, key: str, value: object, allowed: str) -> None:
        if not cond:
            at = ", ".join(f"{k} = {v:g}" for k, v in values.items())
            raise ConfigError(file, "montecarlo.parameters", at,
                              f"gives {key} = {value}, which {allowed}")  # fmt: skip

    return need


def draw(spec: StudySpec, seed: int, index: int) -> dict[str, float]:
    """The values of sample ``index`` (depends only on seed and index)."""
    rng = np.random.default_rng([seed, index])
    u = rng.random(len(spec.distributions))
    return {d.name: d.draw(float(x)) for d, x in zip(spec.distributions, u, strict=True)}


@dataclass(frozen=True)
class Applied:
    """A sample applied to a scenario: the scenario the plant and controller see, and the
    constant offsets of the true plant relative to the (possibly sampled) nominal model."""

    scenario: Scenario
    offsets: dict[str, float]  # exogenous row name -> value added to the sampled schedule
    disturbance: tuple[float, float, float] | None  # amplitude, start, duration


#: longest repr of a float offset written in front of a schedule (e.g. -1.2345678901234567e-300)
OFFSET_CHARS = 24


def composed(offset: float, schedule: str) -> str:
    """``offset + (schedule)``: the schedule in its canonical form (its syntax tree printed
    back, so the same operations in the same order), without the comments and line breaks
    that would otherwise swallow the closing parenthesis."""
    return f"{offset!r} + ({_canonical(schedule)})"


#: a study composes every sample's offset with the same few base schedules: parse and
#: print each once (expr.canonical is a function of the text alone)
_canonical = lru_cache(maxsize=64)(expr.canonical)


def sensor_seed(study_seed: int, index: int, base_seed: int) -> int:
    """The [sensor] seed of run ``index``: a function of (study seed, index) and the
    scenario's own seed, so runs draw different noise, written into the run's scenario so
    that its TOML re-runs with the same noise. In [0, 2^63)."""
    state = np.random.SeedSequence([base_seed, study_seed, index]).generate_state(1, np.uint64)
    return int(state[0]) >> 1


def apply(base: Scenario, values: dict[str, float], run: tuple[int, int] | None = None) -> Applied:
    """The scenario of one sample. True-plant values become constant offsets added to the
    exogenous rows (the scenario's own schedule still applies on top of them); the true mass
    and inertia replace plant.mass and plant.inertia (the controller keeps robot.m, robot.I).
    ``run`` = (study seed, index): in sampled mode the sensor noise is seeded by it
    (:func:`sensor_seed`)."""
    s = base
    if run is not None and s.simulation.control == "sampled":
        seed = sensor_seed(run[0], run[1], s.sensor.seed)
        s = replace(s, sensor=replace(s.sensor, seed=seed))
    plant = s.plant
    if "plant.mass" in values:
        plant = replace(plant, mass=values["plant.mass"])
    if "plant.inertia" in values:
        plant = replace(plant, inertia=values["plant.inertia"])
    if "plant.gear_efficiency" in values:
        plant = replace(plant, gear_efficiency=values["plant.gear_efficiency"])
    if "plant.mu_traction" in values:
        plant = replace(plant, mu_traction=values["plant.mu_traction"])
    if plant is not s.plant:
        s = replace(s, plant=plant)
    nominal = {k.split(".")[1]: v for k, v in values.items() if k.startswith("nominal.")}
    if nominal:
        s = replace(s, nominal=replace(s.nominal, **nominal))
    q = list(s.initial.q)
    for i, k in enumerate(("initial.X", "initial.Y", "initial.theta")):
        if k in values:
            q[i] = values[k]
    s = replace(s, initial=replace(s.initial, q=(q[0], q[1], q[2])))
    ref: dict[str, Any] = {
        k.split(".")[1]: repr(v) for k, v in values.items() if k.startswith("reference.")
    }
    if ref:
        s = replace(s, reference=replace(s.reference, **ref))
    offsets = {}
    for name, nominal_value in (
        ("mu_x", s.nominal.mu_x0),
        ("mu_y", s.nominal.mu_y0),
        ("x_icr", s.nominal.x_icr0),
    ):
        if f"plant.{name}" in values:
            offsets[name] = values[f"plant.{name}"] - nominal_value
    disturbance = None
    if "disturbance.amplitude" in values:
        disturbance = (
            values["disturbance.amplitude"],
            values["disturbance.start"],
            values["disturbance.duration"],
        )
        s = replace(
            s,
            uncertainty=replace(
                s.uncertainty,
                delta_tau_d=(
                    f"{disturbance[0]!r} * ({disturbance[1]!r} <= t <= "
                    f"{disturbance[1] + disturbance[2]!r})"
                ),
            ),
        )
    # the true plant's constant offsets, written into the schedules so that the scenario
    # alone reproduces the sample (simulate re-runs it exactly)
    u = s.uncertainty
    for name, field in (("mu_x", "delta_mu_x"), ("mu_y", "delta_mu_y"), ("x_icr", "delta_x_icr")):
        if name in offsets:
            u = replace(u, **{field: composed(offsets[name], getattr(u, field))})
    s = replace(s, uncertainty=u)
    return Applied(s, offsets, disturbance)
