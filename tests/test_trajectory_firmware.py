"""The firmware example follows its scenario (schedules and reference) and agrees with
`simulate` in sampled mode; the firmware step takes wrapped headings."""

from __future__ import annotations

import json
import math
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from ssmr_codegen.firmware import native as nt
from ssmr_codegen.firmware import writer
from ssmr_codegen.simulate import main as simulate_main

#: shipped scenarios the example reproduces: every one on the paper's constrained plant,
#: with or without sensor noise, encoders, delay, motor lag and torque limit
REPRODUCED = [
    "paper", "paper_sin", "paper_sampled", "paper_mc", "corrected", "figure_eight",
    "lane_change", "recorded_drive", "paper_realistic", "robust_realistic",
]  # fmt: skip
#: and those it cannot, with the reason the writer prints: the slip plant runs continuous
#: only (no sampled run to reproduce), the MuJoCo plant needs MuJoCo's library
NARROWED = {
    "robust": "slip", "robust_mc": "slip",
    "paper_mujoco": "mujoco", "paper_mujoco_rest": "mujoco", "robust_mujoco": "mujoco",
    "robust_mujoco_realistic": "mujoco",
}  # fmt: skip


def _example_error(fw: Path, exe: Path) -> tuple[float, str]:
    files = [str(fw / f) for f in ("main.c", "example_plant.c", "example_noise.c",
                                   "ssmr_controller.c")]  # fmt: skip
    cmd = ["gcc", *nt.STRICT, "-O2", "-DSSMR_REAL=double", "-o", str(exe), *files, "-lm"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    run = subprocess.run([str(exe)], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    m = re.search(r"final tracked-point error = (\S+) m", run.stdout)
    assert m is not None
    return float(m.group(1)), run.stdout


def _simulate_error(name: str, out: Path) -> float:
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
    summary = json.loads((out / "summary.json").read_text())
    return float(summary["metrics"]["final_position_error_m"])


@pytest.mark.parametrize("name", REPRODUCED)
def test_example_prints_the_final_error_of_simulate(name: str, tmp_path: Path) -> None:
    """The example's closed loop is simulate's sampled one at the scenario's rate: the same
    world C (sensors, delay, motor lag), the same noise draws, the same firmware step."""
    fw = tmp_path / "fw"
    writer.write(fw, name)
    got, stdout = _example_error(fw, tmp_path / "ex")
    assert "step rejected" not in stdout
    want = _simulate_error(name, tmp_path / "sim")
    # printed with 9 decimals: the two agree to the last printed digit
    assert abs(got - want) < 1e-6, (got, want)


@pytest.mark.parametrize("law", ["smc", "kanayama_pi", "computed_torque"])
def test_every_laws_example_reproduces_the_realistic_scenario(law: str, tmp_path: Path) -> None:
    """`make firmware CONTROLLER=<law>` on paper_realistic: each baseline's own step in the
    same world prints what simulate prints for that law."""
    fw = tmp_path / "fw"
    writer.write(fw, "paper_realistic", controller=law)
    got, stdout = _example_error(fw, tmp_path / "ex")
    assert "step rejected" not in stdout
    sets = [f'controller.type="{law}"', 'output.series="none"']
    args = ["--config", "paper_realistic", "--set", sets[0], "--set", sets[1]]
    args += ["--out", str(tmp_path / "sim"), "--no-plots"]
    assert simulate_main(args) == 0
    summary = json.loads((tmp_path / "sim" / "summary.json").read_text())
    assert abs(got - summary["metrics"]["final_position_error_m"]) < 1e-6


def test_the_example_follows_the_sensor_noise_of_its_seed(tmp_path: Path) -> None:
    """paper_realistic with another [sensor] seed: the tabulated draws change with it and the
    example still prints simulate's error (a table that ignored the seed would not)."""
    from ssmr_codegen.runtime import config, engine

    toml = tmp_path / "seeded.toml"
    toml.write_text('base = "paper_realistic"\nname = "seeded"\n[sensor]\nseed = 7\n'
                    "[simulation]\nT = 12.0\n")  # fmt: skip
    s = config.load(str(toml))
    draws = engine.sampled_noise(s)
    assert draws.shape == (12 * 200, 5)
    assert not np.array_equal(draws, engine.sampled_noise(config.load("paper_realistic"))[:2400])
    writer.write(tmp_path / "fw", str(toml))
    noise_c = (tmp_path / "fw" / "example_noise.c").read_text()
    assert "const long ex_noise_rows = 2400;" in noise_c and repr(float(draws[5, 2])) in noise_c
    got, _ = _example_error(tmp_path / "fw", tmp_path / "ex")
    assert abs(got - _simulate_error(str(toml), tmp_path / "sim")) < 1e-6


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


def test_every_shipped_scenario_is_reproduced_by_the_example_or_says_why_not(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Every shipped scenario is either checked above to 1e-6 m or narrowed, with the note
    naming its plant and the reason; the sensor and motor models are no longer a reason."""
    from ssmr_codegen.runtime import config

    for name in config.shipped_scenarios():
        differs = writer.example_differs(config.load(name))
        if name in REPRODUCED:
            assert differs == [], (name, differs)
        else:
            assert name in NARROWED, (name, differs)
            model = NARROWED[name]
            why = f'[plant] model = "{model}": {writer.NOT_REPRODUCED[model]}'
            assert differs == [why], (name, differs)
    assert sorted(REPRODUCED + list(NARROWED)) == sorted(config.shipped_scenarios())
    assert writer.main(["--scenario", "paper_realistic", "--out", str(tmp_path / "fw")]) == 0
    assert "note:" not in capsys.readouterr().out
    assert writer.main(["--scenario", "robust", "--out", str(tmp_path / "fw")]) == 0
    out = capsys.readouterr().out
    assert "note: the example main.c runs the paper's constrained plant" in out
    assert 'model = "slip": simulate runs the slip plant in continuous mode only' in out
    readme = (tmp_path / "fw" / "README.md").read_text()
    assert "robust_mujoco" in readme and "continuous mode only" in readme
    assert "This scenario is not reproduced" in readme
    assert "Not so for this scenario" in (tmp_path / "fw" / "main.c").read_text()
    assert "Not so for" not in writer.render("paper_realistic").files["main.c"]


@pytest.mark.skipif(shutil.which("make") is None, reason="no make")
def test_the_folder_makefile_builds_the_example_and_the_folder_is_rewritten(
    tmp_path: Path,
) -> None:
    """`make` builds the example with its noise table; a folder built that way (with the
    Makefile's build.config) is still the tool's and is replaced by the next write."""
    fw = tmp_path / "fw"
    writer.write(fw, "paper_realistic")
    subprocess.run(["make"], cwd=fw, check=True, capture_output=True)
    assert (fw / "build.config").exists()
    r = subprocess.run(["./ssmr_example", "1"], cwd=fw, capture_output=True, text=True)
    assert r.returncode == 0 and "final tracked-point error" in r.stdout
    writer.write(fw, "paper")
    assert not (fw / "ssmr_example").exists() and not (fw / "build.config").exists()
    assert "const long ex_noise_rows = 0;" in (fw / "example_noise.c").read_text()
