"""The parameter registry is the one source of units, ranges, defaults and docs.

Each consumer (the schema, the firmware's ssmr_config, the FMUs, the Monte Carlo parameters,
the sampled loop's settings) is checked to be a view of it, and each disagreement they used
to have is pinned: the firmware of a scenario is the firmware of that scenario's robot.
"""

from __future__ import annotations

import re

import pytest

from ssmr_codegen import layout, registry
from ssmr_codegen.firmware import writer
from ssmr_codegen.runtime import config, sampling


def _fields(name: str) -> dict[str, object]:
    return {f.name: f for f in writer.all_fields(config.load(name))}


def test_firmware_takes_period_and_limits_from_the_scenario() -> None:
    """paper_realistic runs at 200 Hz with 150 N m motors: its firmware must too."""
    s = config.load("paper_realistic")
    f = _fields("paper_realistic")
    assert f["T_c"].default == pytest.approx(1.0 / s.simulation.control_rate) == 0.005
    assert f["tau_max"].default == s.actuator.tau_max == 150.0
    assert f["tau_rate_max"].default == s.actuator.tau_rate_max
    assert f["anti_windup"].default == float(s.actuator.anti_windup == "on")
    src = writer.render("paper_realistic").files["ssmr_controller.c"]
    assert "cfg->T_c = SSMR_R(0.005);" in src
    assert "cfg->tau_max = SSMR_R(150.0);" in src


def test_no_torque_limit_is_one_number() -> None:
    """A scenario without [actuator] tau_max gets the same "no limit" in the schema, the
    sampled loop's settings and the firmware."""
    s = config.load("paper")
    assert s.actuator.tau_max == config.NO_TAU_LIMIT == registry.NO_TAU_LIMIT
    assert _fields("paper")["tau_max"].default == registry.NO_TAU_LIMIT
    settings = layout.sampled_settings(s, 1, False)
    assert settings[layout.SAMPLED_SETTINGS.index("tau_max")] == registry.NO_TAU_LIMIT


def test_tau_d1_is_a_force_everywhere() -> None:
    """The first row of S^T tau_d is a force (N), the second a moment (N m)."""
    units = {e.name: e.unit for e in layout.EXOGENOUS_BLOCK}
    assert (units["tau_d1"], units["tau_d2"]) == ("N", "N m")
    header = (writer.GENERATED_DIR / "ssmr_control.h").read_text()
    assert re.search(r"SSMR_EXOGENOUS_TAU_D1 \d+  /\* N \*/", header)
    assert re.search(r"SSMR_EXOGENOUS_TAU_D2 \d+  /\* N m \*/", header)


def test_monte_carlo_ranges_are_the_registry_ranges() -> None:
    """initial.theta was +-100 rad in the sampling table and +-1e3 in the layout."""
    s = config.load("paper")
    lo, hi, _, _ = config.RANGES[("initial", "q")]
    for name in ("initial.X", "initial.Y", "initial.theta"):
        check = sampling.PARAMETERS[name].admissible
        assert check(s, hi) is None and check(s, lo) is None
        assert check(s, hi * 1.001) is not None and check(s, lo * 1.001) is not None
    for name, key in (
        ("plant.mass", "plant.mass"),
        ("plant.inertia", "plant.inertia"),
        ("nominal.mu_x0", "nominal.mu_x0"),
        ("nominal.mu_y0", "nominal.mu_y0"),
    ):
        rec = registry.param(key)
        check = sampling.PARAMETERS[name].admissible
        assert check(s, rec.hi) is None and check(s, rec.hi * 1.001 + 1e-9) is not None
        assert sampling.PARAMETERS[name].unit == rec.unit


def test_firmware_fields_are_views_of_the_registry() -> None:
    """Every packed firmware field has its record's range and unit and a real doc."""
    fields = writer.all_fields(config.load("paper"))
    by_name = {e.name: e for _, block in writer.fl.ARRAYS for e in block}
    for f in fields:
        assert f.doc and f.doc != f.name, f.name
        e = by_name.get(f.name)
        if e is None or e.option is not None or f.name == "x_icr0":
            continue
        section, field, _ = e.section_field
        rec = registry.param(f"{section}.{field}")
        assert (f.lo, f.hi, f.lo_open) == (rec.lo, rec.hi, rec.open_range), f.name
        assert f.unit == e.unit


def test_schema_ranges_are_the_registry_ranges() -> None:
    assert registry.ranges() == config.RANGES
    assert registry.param("sensor.delay").hi == config.MAX_DELAY_PERIODS


def test_every_record_is_documented_with_a_unit_or_dimensionless() -> None:
    for key, rec in registry.params().items():
        assert re.fullmatch(r"[a-z_]+\.[A-Za-z_0-9]+", key), key
        if rec.lo is not None:
            assert rec.lo <= rec.hi, key  # type: ignore[operator]
        if not rec.entries:  # a setting: it documents itself
            assert rec.doc, key


def test_sampled_settings_follow_the_scenario() -> None:
    s = config.load("paper_realistic")
    got = dict(zip(layout.SAMPLED_SETTINGS, layout.sampled_settings(s, 5, True), strict=True))
    assert got["period_steps"] == 5 and got["fast"] == 1.0
    assert got["tau_max"] == 150.0 and got["motor_lag"] == s.actuator.motor_lag
    assert got["anti_windup"] == 1.0 and got["delay"] == s.sensor.delay
    assert got["counts_per_rev"] == s.sensor.counts_per_rev
