"""The robust design on the contact plants: the slip plant (robust.toml) and MuJoCo
(robust_mujoco.toml), from the paper's start and from a start on the reference; the X_ICR
estimate against the no-slip point the plant's own velocities give; the float firmware
step against the double one; the Monte Carlo study's plant box checked before it runs."""

from __future__ import annotations

import importlib
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from ssmr_codegen.runtime import config, engine

pytest.importorskip("mujoco")

montecarlo = importlib.import_module("ssmr_codegen.montecarlo")  # the package's is the API's

#: a start on the reference, at its speed (no initial error)
ON_TRACK = ("initial.q=[0.0, 0.0, 0.0]", "initial.eta=[0.5, 0.2]")
#: the paper's uncertainty steps off: the emergent X_ICR is then constant once circling
STEADY = tuple(
    f'uncertainty.{k}="0"' for k in ("delta_mu_x", "delta_mu_y", "delta_x_icr", "delta_tau_d")
)


@cache
def run(name: str, *overrides: str) -> engine.Result:
    return engine.simulate(config.load(name, list(overrides)))


def error(r: engine.Result) -> np.ndarray:
    return np.hypot(r.signal("e_x"), r.signal("e_y"))


def rms_after(r: engine.Result, t0: float = 15.0) -> float:
    return float(np.sqrt(np.mean(error(r)[r.t >= t0] ** 2)))


def plant_row(r: engine.Result, name: str) -> np.ndarray:
    assert r.plant is not None
    return r.plant[:, r.plant_names.index(name)]


@pytest.mark.parametrize("name", ["robust", "robust_mujoco"])
def test_from_the_papers_start_the_robust_design_tracks_within_the_targets(name: str) -> None:
    r = run(name)
    assert rms_after(r) <= 0.020 and error(r)[-1] <= 0.010
    if name == "robust_mujoco":  # MuJoCo models the chassis' tilt; the slip plant is planar
        assert np.degrees(np.abs(plant_row(r, "tilt")).max()) < 5.0


@pytest.mark.parametrize("name", ["robust", "robust_mujoco"])
def test_from_a_start_on_the_reference_rms_is_within_ten_millimetres(name: str) -> None:
    """On the reference at its speed. From the nominal estimate (-0.18 m) the tracked point
    moves about 0.45 m forward while the estimate converges (2-3 s), and the error of that
    move is the transient: RMS after it (5 s) within 10 mm. A robot that starts from the
    estimate it stored (here the emergent value) tracks within 10 mm over the whole run."""
    assert rms_after(run(name, *ON_TRACK), 5.0) <= 0.010
    stored = {"robust": 0.16, "robust_mujoco": 0.31}[name]
    r = run(name, f"initial.q=[{-stored - 0.05!r}, 0.0, 0.0]", ON_TRACK[1],
            f"initial.x_icr_hat={stored!r}")  # fmt: skip
    assert rms_after(r, 0.0) <= 0.010


@pytest.mark.parametrize(("name", "by"), [("robust", 15.0), ("robust_mujoco", 10.0)])
def test_the_estimate_reaches_the_emergent_no_slip_point(name: str, by: float) -> None:
    """X_ICR emerges from the contact (about +0.16 m on the slip plant, +0.31 m on MuJoCo;
    the controller starts from the nominal -0.18 m). Compared as 1 s means: the emergent
    value is -v_y/omega, noisy wherever omega passes through zero in the start's turn.
    Within 0.03 m by 10 s on MuJoCo; on the slip plant by 15 s, because its emergent value
    itself swings by +-0.017 m (1 s means) while circling at constant conditions."""
    r = run(name, *ON_TRACK, *STEADY)
    d = r.state("x_icr_hat") - plant_row(r, "x_icr_emergent")
    d = np.where(np.isfinite(d), d, 0.0)
    w = round(1.0 / (r.t[1] - r.t[0]))
    mean = np.convolve(d, np.ones(w) / w, "valid")
    after = r.t[w - 1 :] >= by
    assert np.abs(mean[after]).max() <= 0.03
    assert abs(r.state("x_icr_hat")[0] - -0.18) < 1e-12  # it did start at the nominal value


def test_the_float_firmware_step_on_mujoco_stays_within_a_millimetre_of_double() -> None:
    double = run("robust_mujoco")
    single = run("robust_mujoco", 'mujoco.firmware_real="float"')
    gap = np.hypot(double.state("X") - single.state("X"), double.state("Y") - single.state("Y"))
    assert 0.0 < gap.max() <= 1e-3  # not bit-identical (it is single precision), but close


def test_a_study_whose_plant_box_breaks_a_scenario_check_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """1.3 x traction with 40 kg more load makes the slip plant's wheel-spin mode too stiff
    for RK4 at dt = 1 ms: refused before any run, naming the corner."""
    out = tmp_path / "mc"
    code = montecarlo.main(["--config", "robust_mc", "--n", "2", "--workers", "0",
                            "--set", "simulation.dt=0.001", "--out", str(out)])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and not out.exists()
    assert "plant.mu_traction = 1.3" in err and "simulation.dt" in err and "\n" not in err.strip()


def test_traction_is_sampled_only_on_a_plant_that_has_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["--config", "robust_mc", "--n", "2", "--workers", "0"]
    code = montecarlo.main([*args, "--set", 'plant.model="constrained"', "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2 and 'needs [plant] model = "slip"' in err


@pytest.mark.parametrize("cc", ["gcc", "clang"])
@pytest.mark.parametrize("scenario", ["robust_mujoco", "robust_mujoco_realistic"])
def test_the_robust_firmware_builds_under_the_strict_flags(
    cc: str, scenario: str, tmp_path: Path
) -> None:
    """The robust design's firmware (its options folded into the frozen build), in double
    and in float, with no warning."""
    import shutil
    import subprocess

    from ssmr_codegen.firmware import native as nt

    if not shutil.which(cc):
        pytest.skip(f"{cc} not installed (.ci/run installs it)")
    src = nt.source_dir(scenario)
    for real in ("double", "float"):
        for file in ("ssmr_controller.c", "ssmr_controller_frozen.c", "main.c"):
            cmd = [cc, *nt.STRICT, "-O2", f"-DSSMR_REAL={real}", "-c", str(src / file)]
            r = subprocess.run([*cmd, "-o", str(tmp_path / "x.o")], capture_output=True, text=True)
            assert r.returncode == 0 and not r.stderr, f"{cc} {real} {file}:\n{r.stderr}"
