"""Scenario configuration: typed dataclasses loaded from TOML and validated.

A scenario file may start with ``base = "paper"`` (a shipped scenario name or a path
relative to the file) and then override only the keys it changes. Every mistake raises
:class:`ConfigError` with the file, the key, the value and what is allowed.

Split by concern; this module re-exports the public names of all three:

* :mod:`ssmr_codegen.runtime.schema` - the sections, allowed words, ranges (from the layout)
* :mod:`ssmr_codegen.runtime.loading` - TOML, inheritance, conversion, ``--set`` overrides
* :mod:`ssmr_codegen.runtime.signals` - sampling the schedules into w(t)
"""

from __future__ import annotations

from ssmr_codegen.runtime.loading import (
    EXTRA_SECTIONS,
    _scenario_path,
    load,
    load_with_extras,
    shipped_scenarios,
)
from ssmr_codegen.runtime.schema import (
    CHOICES,
    CONTROL_CHOICES,
    MAX_DELAY_PERIODS,
    MAX_STEPS,
    NAME_PATTERN,
    NAME_RULE,
    NO_TAU_LIMIT,
    RANGES,
    SAMPLE_BLOCK_STEPS,
    SCHEDULES,
    SECTIONS,
    SERIES_CHOICES,
    SIGNAL_RANGES,
    Actuator,
    ConfigError,
    Controller,
    Gains,
    Initial,
    Nominal,
    Output,
    Plant,
    Reference,
    Robot,
    Scenario,
    Sensor,
    Simulation,
    Uncertainty,
    Vec2,
    Vec3,
    as_dict,
    one_line,
)
from ssmr_codegen.runtime.signals import (
    SOURCE_OF_ROW,
    check_exogenous,
    exogenous,
    exogenous_blocks,
    rk4_exogenous,
    sample_times,
    validate_schedules,
)

__all__ = [
    "CHOICES", "CONTROL_CHOICES", "EXTRA_SECTIONS", "MAX_DELAY_PERIODS", "MAX_STEPS",
    "NAME_PATTERN", "NAME_RULE", "NO_TAU_LIMIT", "RANGES",
    "SAMPLE_BLOCK_STEPS", "SCHEDULES", "SECTIONS", "SERIES_CHOICES", "SIGNAL_RANGES",
    "SOURCE_OF_ROW", "Actuator", "ConfigError", "Controller", "Gains", "Initial", "Nominal",
    "Output", "Plant", "Reference", "Robot", "Scenario", "Sensor", "Simulation", "Uncertainty",
    "Vec2", "Vec3",
    "_scenario_path", "as_dict", "check_exogenous", "exogenous", "exogenous_blocks", "load",
    "load_with_extras", "one_line", "rk4_exogenous", "sample_times", "shipped_scenarios",
    "validate_schedules",
]  # fmt: skip
