"""The ICR-point kinematic loop in closed loop, its option plumbing, the corrected scenario,
and the NumPy helpers of runtime/tracking.py."""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import pytest

from ssmr_codegen import layout
from ssmr_codegen.runtime import analysis, config, engine, tracking

X_ICR0 = -0.18


@cache
def run(name: str, *overrides: str) -> tuple[config.Scenario, engine.Result]:
    s = config.load(name, list(overrides))
    return s, engine.simulate(s)


def test_icr_point_tracks_the_reference_and_the_centre_of_mass_keeps_its_offset() -> None:
    s, r = run("paper", "controller.kinematics=icr_point")
    err = tracking.position_errors(r.x[:, 0:3], r.x[:, 3:6], s.nominal.x_icr0)
    late = r.t >= 40.0
    assert err.tracked[late].max() < 0.5e-3
    # the centre of mass runs at the fixed body offset -X_ICR0: the reference is |X_ICR0|
    # away from it, along the body axis
    assert np.abs(err.com[late] - abs(X_ICR0)).max() < 0.5e-3
    assert np.abs(err.com_body[late] - [X_ICR0, 0.0]).max() < 0.5e-3
    # the recorded e (the controller's error) is the tracked point's
    e = np.hypot(r.signal("e_x"), r.signal("e_y"))
    np.testing.assert_allclose(e, err.tracked, atol=1e-12)


def test_icr_point_removes_the_structural_offset() -> None:
    _, printed = run("paper")
    _, icr = run("paper", "controller.kinematics=icr_point")
    final = {k: np.hypot(r.signal("e_x")[-1], r.signal("e_y")[-1]) for k, r in
             (("printed", printed), ("icr", icr))}  # fmt: skip
    assert 8.0e-3 < final["printed"] < 9.5e-3  # the printed design's 8.8 mm
    assert final["icr"] < 2e-5  # micrometres
    assert abs(analysis.wrap(icr.signal("e_theta"))[-1]) < 2e-5  # vs 0.0716 rad, crab angle


def test_corrected_scenario_runs_with_the_documented_options() -> None:
    s, r = run("corrected")
    c = s.controller
    assert (c.kinematics, c.compensation, c.adaptation) == ("icr_point", "sign", "as_printed")
    assert np.hypot(r.signal("e_x")[-1], r.signal("e_y")[-1]) < 2e-5


def test_kinematics_defaults_to_com_and_is_validated(tmp_path: Path) -> None:
    text = config._scenario_path("paper").read_text().replace('kinematics = "com"', "")
    assert "kinematics" not in text.split("[controller]")[1].split("[plant]")[0]
    old = tmp_path / "old.toml"
    old.write_text(text)
    s = config.load(str(old))  # a file written before the option existed
    assert s.controller.kinematics == "com"
    p = s.params()
    assert p[layout.PARAMS.index("kinematics")] == 0.0
    np.testing.assert_array_equal(p, config.load("paper").params())
    icr = config.load("paper", ["controller.kinematics=icr_point"]).params()
    assert icr[layout.PARAMS.index("kinematics")] == 1.0
    with pytest.raises(config.ConfigError, match="must be one of com, icr_point, point"):
        config.load("paper", ["controller.kinematics=centre"])


def test_option_indices_are_unchanged() -> None:
    # appended: everything before it keeps its index in the generated functions' inputs
    assert layout.OPTIONS[:5] == ("nominal_model", "compensation", "adaptation", "friction",
                                  "epsilon")  # fmt: skip
    assert layout.OPTIONS[5] == "kinematics"
    # the robust kinematic loop's entries follow it
    assert layout.OPTIONS[6:] == ("point_x", "icr_margin", "icr_observer_gain",
                                  "icr_adaptation_gain", "command_filter", "command_bandwidth",
                                  "v_c_max", "omega_c_max", "v_c_rate_max",
                                  "omega_c_rate_max")  # fmt: skip


# --- runtime/tracking.py ----------------------------------------------------------------------
def test_position_errors_of_a_point_on_the_axis() -> None:
    th = np.array([0.0, np.pi / 2])
    q = np.column_stack([[1.0, 1.0], [2.0, 2.0], th])
    p = tracking.body_point(q, -0.2)
    np.testing.assert_allclose(p, [[0.8, 2.0], [1.0, 1.8]], atol=1e-15)
    q_ref = np.column_stack([p[:, 0], p[:, 1], th])
    err = tracking.position_errors(q, q_ref, -0.2)
    np.testing.assert_allclose(err.tracked, 0.0, atol=1e-15)
    np.testing.assert_allclose(err.com, 0.2)
    assert np.abs(err.com_body - [-0.2, 0.0]).max() < 1e-15


def test_lyapunov_parts_and_reaching_check() -> None:
    S = np.array([[3.0, 4.0]])
    b_hat = np.array([[1.0, 0.0, 0.0, 2.0]])
    e = np.array([[0.3, 0.4, np.pi]])
    parts = tracking.lyapunov_parts(S, b_hat, np.zeros(2), np.zeros(2), (2.0, 1.0), e, 4.0)
    np.testing.assert_allclose(parts.surface, 12.5)
    np.testing.assert_allclose(parts.estimation, 1.0 + 2.0)
    np.testing.assert_allclose(parts.kinematic, 0.125 + 0.5)
    # |S| falling like the bound: reached, and the g-integral below the bound
    t = np.linspace(0.0, 1.0, 1001)
    S1 = np.maximum(1.0 - 2 * t, 0.0)
    chk = tracking.reaching_check(t, S1, np.ones_like(t), 1.5, 0.5, 1.0, 0.05)
    assert chk.reaching_time_s is not None and 0.47 < chk.reaching_time_s < 0.48
    assert chk.holds and np.isfinite(chk.time_bound_s)
    assert tracking.reaching_check(t, np.ones_like(t), t, 1.5, 0.5, 20.0, 0.05).holds is False


def test_side_by_side_applies_the_corrected_controller_to_any_scenario() -> None:
    from ssmr_codegen import side_by_side

    overrides = side_by_side.corrected_overrides()
    assert sorted(overrides) == ['controller.compensation="sign"',
                                 'controller.kinematics="icr_point"']  # fmt: skip
    s = config.load("paper_sin", overrides)
    assert s.controller == config.load("corrected").controller
    assert s.uncertainty == config.load("paper_sin").uncertainty
    assert side_by_side._cell("|S_i|") == "\\|S_i\\|"


def test_summary_reports_the_tracked_point_and_the_centre_of_mass(tmp_path) -> None:
    import json

    from ssmr_codegen.simulate import main

    out = tmp_path / "c"
    assert main(["--config", "corrected", "--no-plots", "--out", str(out)]) == 0
    m = json.loads((out / "summary.json").read_text())["metrics"]
    assert m["tracked_point"].startswith("icr_point")
    assert m["final_position_error_m"] < 5e-5  # P itself: micrometres
    # the centre of mass runs |X_ICR0| = 0.18 m from the reference point, by design
    assert abs(m["com_final_position_error_m"] - 0.18) < 1e-3
    out2 = tmp_path / "p"
    assert main(["--no-plots", "--out", str(out2)]) == 0
    m2 = json.loads((out2 / "summary.json").read_text())["metrics"]
    assert m2["tracked_point"] == "centre of mass"
    assert abs(m2["com_final_position_error_m"] - m2["final_position_error_m"]) < 1e-12
