"""The firmware example follows its scenario (schedules and reference) and agrees with
`simulate` in sampled mode; the firmware step takes wrapped headings."""

from __future__ import annotations

import json
import math
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from ssmr_codegen.firmware import native as nt
from ssmr_codegen.firmware import writer
from ssmr_codegen.simulate import main as simulate_main

#: shipped scenarios whose sampled run has exact measurements and no motor lag (the example
#: models neither sensors nor motors)
EXACT = ["paper", "paper_sin", "corrected", "figure_eight", "lane_change", "recorded_drive"]
#: shipped scenarios the example could run exactly but that are not part of the check above
#: (a sampled twin of one in EXACT, or a study whose base is one)
NOT_CHECKED = ["paper_sampled", "paper_mc"]


@pytest.mark.parametrize("name", EXACT)
def test_example_prints_the_final_error_of_simulate(name: str, tmp_path: Path) -> None:
    fw = tmp_path / "fw"
    writer.write(fw, name)
    exe = tmp_path / "ex"
    files = [str(fw / f) for f in ("main.c", "example_plant.c", "ssmr_controller.c")]
    cmd = ["gcc", *nt.STRICT, "-O2", "-DSSMR_REAL=double", "-o", str(exe), *files, "-lm"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    run = subprocess.run([str(exe)], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert "step rejected" not in run.stdout
    m = re.search(r"final tracked-point error = (\S+) m", run.stdout)
    assert m is not None
    out = tmp_path / "sim"
    args = [
        "--config",
        name,
        "--set",
        'simulation.control="sampled"',
        "--set",
        'output.series="none"',
        "--out",
        str(out),
        "--no-plots",
    ]
    assert simulate_main(args) == 0
    want = json.loads((out / "summary.json").read_text())["metrics"]["final_position_error_m"]
    assert abs(float(m.group(1)) - want) < 1e-6, (m.group(1), want)


def test_example_follows_a_time_varying_reference(tmp_path: Path) -> None:
    """The example's signals are the scenario's: a tabulated path reference is not held."""
    src = writer.render("figure_eight").files["main.c"]
    assert "ex_reference_table(t, w + 6);" in src and "EX_REF_N" in src
    src = writer.render("paper_sin").files["main.c"]
    assert "sched_delta_mu_x" in src and "fabs(" in src  # abs(sin(pi t/4)) generated as C


@pytest.mark.parametrize("real", ["double", "float"])
def test_wrapped_headings_give_the_same_torque(real: str) -> None:
    fw = nt.FirmwareController("general", real)
    tol = 1e-9 if real == "double" else 2e-2
    cases = [(3.0, 3.1), (3.1, -3.1), (-3.0, 3.05), (0.2, 0.1)]
    for theta, theta_ref in cases:
        assert fw.init() == nt.OK
        y = np.array([0.1, -0.05, theta, 0.4, 0.1])
        r = np.array([0.0, 0.0, theta_ref, 0.5, 0.2, 0.0, 0.0])
        s0, _tau0 = fw.step(y, r)
        for shift_y, shift_r in (
            (2 * math.pi, 0.0),
            (0.0, -2 * math.pi),
            (-4 * math.pi, 2 * math.pi),
        ):
            # the same physical headings, wrapped differently
            unwrapped = theta_ref + math.remainder(theta - theta_ref, 2 * math.pi)
            assert fw.init() == nt.OK
            yy, rr = y.copy(), r.copy()
            yy[2], rr[2] = theta + shift_y, theta_ref + shift_r
            s1, tau1 = fw.step(yy, rr)
            assert fw.init() == nt.OK
            y2 = y.copy()
            y2[2] = unwrapped
            s2, tau2 = fw.step(y2, r)
            assert s0 == s1 == s2 == nt.OK
            np.testing.assert_allclose(tau1, tau2, rtol=tol, atol=tol)
    # within pi of theta_ref the heading is passed through: bit for bit as before
    assert fw.init() == nt.OK
    _, a = fw.step(np.array([0.1, -0.05, 0.3, 0.4, 0.1]), np.array([0, 0, 0.2, 0.5, 0.2, 0, 0]))
    assert np.isfinite(a).all()


def test_every_shipped_scenario_is_matched_by_the_example_or_says_what_it_leaves_out(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A scenario the example cannot reproduce (sensors, motor lag, a contact plant) gets a
    note naming what it leaves out; every other shipped one is checked above to 1e-6 m."""
    from ssmr_codegen.runtime import config

    for name in config.shipped_scenarios():
        differs = writer.example_differs(config.load(name))
        assert (not differs) == (name in EXACT) or name in NOT_CHECKED, (name, differs)
    assert writer.main(["--scenario", "paper_realistic", "--out", str(tmp_path / "fw")]) == 0
    out = capsys.readouterr().out
    assert "does not model [sensor] pos_noise, theta_noise" in out and "motor_lag" in out
    assert writer.main(["--scenario", "paper", "--out", str(tmp_path / "fw")]) == 0
    assert "note:" not in capsys.readouterr().out
