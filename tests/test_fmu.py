"""FMU export (issue 17): validation, determinism, bad parameters, and the three closed
loops of the paper scenario against the toolkit's sampled-data run (about 30 s)."""

from __future__ import annotations

import ctypes
import importlib.util
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ssmr_codegen import build, layout
from ssmr_codegen.controllers import DEFAULT
from ssmr_codegen.firmware import laws, native
from ssmr_codegen.fmu import cosim, writer
from ssmr_codegen.runtime import config

fmpy = pytest.importorskip("fmpy", reason="the fmu extra (FMPy) is not installed")

T = 50.0  # the full paper scenario: the schedules switch at 10, 15, 20, 25, 30, 35, 45 s


@pytest.fixture(scope="module")
def fmus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("fmu")
    paths = writer.write(out, "paper")
    return {p.stem: p for p in paths}


@pytest.fixture(scope="module")
def native_run() -> dict[str, np.ndarray]:
    return native.closed_loop(_firmware_step(), "paper", T=T)


def _firmware_step() -> native.StepFn:
    fc = native.FirmwareController()
    assert fc.init() == native.OK
    return fc.step


def _pos_diff(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> np.ndarray:
    return np.hypot(a["x"][:, 0] - b["x"][:, 0], a["x"][:, 1] - b["x"][:, 1])


def test_validate(fmus: dict[str, Path]) -> None:
    from fmpy.validation import validate_fmu

    for path in fmus.values():
        assert validate_fmu(str(path)) == [], path.name


def test_model_description(fmus: dict[str, Path]) -> None:
    for name, path in fmus.items():
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
            assert f"binaries/linux64/{name}.so" in names
            xml = z.read("modelDescription.xml").decode()
            for n in names:
                if n.startswith("sources/") or n.endswith(".xml"):
                    head = z.read(n).decode()[:600]
                    assert "do not edit" in head and "inputs sha256" in head, n
                    assert "tools: casadi" in head, n
        root = ET.fromstring(xml)
        assert "generationDateAndTime" not in root.attrib  # deterministic
        outputs = root.find("ModelStructure/Outputs")
        assert outputs is not None
        assert all(u.get("dependencies") == "" for u in outputs)
        units = {u.get("name") for u in root.iter("Unit")}
        vs = {v.get("name"): v for v in root.iter("ScalarVariable")}
        for v in vs.values():
            assert v.get("description")
            child = v[0]
            if child.get("unit"):
                assert child.get("unit") in units
        if name == "ssmr_plant":
            assert vs["m"].get("causality") == "parameter"
            assert vs["m"].get("variability") == "fixed"
            assert vs["m"][0].get("unit") == "kg"
            assert vs["tau_left"].get("causality") == "input"
            assert vs["X"].get("causality") == "output"
            assert vs["der(theta)"][0].get("derivative") is not None
            assert root.find("ModelExchange") is not None
        else:
            assert root.find("ModelExchange") is None
            cs = root.find("CoSimulation")
            assert cs is not None
            assert cs.get("canHandleVariableCommunicationStepSize") == "false"
            assert vs["k_x"].get("causality") == "parameter"
            assert vs["tau_right"].get("causality") == "output"
            assert vs["e_z1"].get("causality") == "local"
            step = root.find("DefaultExperiment")
            assert step is not None and float(step.get("stepSize", "0")) == 1e-3


def test_deterministic(fmus: dict[str, Path], tmp_path: Path) -> None:
    again = {p.stem: p for p in writer.write(tmp_path, "paper")}
    for name, path in fmus.items():
        assert again[name].read_bytes() == path.read_bytes(), name
    a, b = writer.render("paper"), writer.render("paper")
    assert [f.files for f in a] == [f.files for f in b]
    assert a[0].files["modelDescription.xml"].count(writer.guid(a[0].input_hash)) == 1


def _run_with_log(path: Path, start: dict[str, Any], **kw: Any) -> tuple[Exception | None, str]:
    """simulate_fmu with a logger that collects the FMU's messages."""
    msgs: list[str] = []

    def logger(env: Any, name: Any, status: int, category: Any, message: bytes) -> None:
        msgs.append(message.decode())

    try:
        fmpy.simulate_fmu(str(path), stop_time=0.01, start_values=start, logger=logger, **kw)
    except Exception as exc:
        return exc, "\n".join(msgs)
    return None, "\n".join(msgs)


@pytest.mark.parametrize(
    ("fmu", "start", "text"),
    [
        ("ssmr_plant", {"m": -1.0}, "parameter m = -1 is out of its range [0.01, 100000]"),
        ("ssmr_plant", {"X_ICR": 0.6}, "parameter X_ICR = 0.6 is out of its range (-a, b)"),
        ("ssmr_plant", {"epsilon": float("nan")}, "parameter epsilon = nan"),
        ("ssmr_plant", {"friction": 3}, "parameter friction = 3"),
        ("ssmr_plant", {"dt": 0.0}, "parameter dt = 0"),
        ("ssmr_controller", {"k_x": -1.0}, "parameter k_x = -1 is out of its range"),
        ("ssmr_controller", {"gamma_1": 2.0}, "parameter gamma_1 = 2 is out of its range (1, 2)"),
        ("ssmr_controller", {"compensation": 7}, "parameter compensation = 7"),
        ("ssmr_controller", {"T_c": 0.0}, "parameter T_c = 0"),
        ("ssmr_controller", {"x_icr0": 0.5}, "parameter x_icr0 = 0.5"),
    ],
)
def test_bad_parameters_refused(
    fmus: dict[str, Path], fmu: str, start: dict[str, Any], text: str
) -> None:
    for kind in ("CoSimulation", "ModelExchange") if fmu == "ssmr_plant" else ("CoSimulation",):
        exc, log = _run_with_log(fmus[fmu], start, fmi_type=kind)
        assert exc is not None and "fmi2ExitInitializationMode" in str(exc)
        assert "status 3" in str(exc)  # fmi2Error, not a crash
        assert text in log, log


def test_wrong_step_and_bad_inputs(fmus: dict[str, Path]) -> None:
    exc, log = _run_with_log(fmus["ssmr_controller"], {}, output_interval=2e-3)
    assert exc is not None and "differs from the control period T_c = 0.001" in log
    exc, log = _run_with_log(fmus["ssmr_plant"], {"tau_left": float("nan")})
    assert exc is not None and "an input is not finite" in log
    exc, log = _run_with_log(fmus["ssmr_plant"], {"delta_X_ICR": 1.0})
    assert exc is not None and "leaves (-a, b)" in log
    # a bad measurement is the firmware's business: safe torque, status, a warning
    exc, log = _run_with_log(fmus["ssmr_controller"], {"v": float("inf")})
    assert exc is None and "ssmr_step rejected the period (measurement)" in log


def test_missing_fmpy_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda n, *a: None if n == "fmpy" else real(n, *a)
    )
    with pytest.raises(writer.FmuError, match=r"FMPy is not installed.*\[fmu\]"):
        writer.fmi_headers()


def test_plant_me_equals_native(fmus: dict[str, Path], native_run: dict) -> None:
    # model exchange, inputs set at each RK4 stage as native.py samples them: same bits
    r = cosim.plant_fmu_loop(fmus["ssmr_plant"], _firmware_step(), T=T, kind="me")
    assert np.array_equal(r["x"], native_run["x"])
    assert np.array_equal(r["tau"], native_run["tau"])


def test_controller_fmu_equals_native(fmus: dict[str, Path], native_run: dict) -> None:
    step, c = cosim.controller_fmu_step(fmus["ssmr_controller"])
    try:
        r = native.closed_loop(step, "paper", T=T)
    finally:
        c.close()
    assert np.array_equal(r["x"], native_run["x"])
    assert np.array_equal(r["tau"], native_run["tau"])
    assert abs(r["e_pos"][-1] - 8.801e-3) < 1e-6


def test_plant_cs_and_connected(fmus: dict[str, Path], native_run: dict) -> None:
    # co-simulation holds the schedule inputs over each step, native.py samples them at
    # t + h/2 and t + h: the runs differ only after the steps in which a schedule jumps
    smp = cosim.samples(config.load("paper"), round(T / 1e-3), 1e-3)
    start, mid, end = smp.D0, smp.Dm, smp.D1
    jumps = np.flatnonzero(np.any((start != mid) | (start != end), axis=0))
    plant = cosim.plant_fmu_loop(fmus["ssmr_plant"], _firmware_step(), T=T, kind="cs")
    both = cosim.connected(fmus["ssmr_plant"], fmus["ssmr_controller"], T=T)
    assert np.array_equal(both["x"], plant["x"])  # controller FMU = firmware step
    first = int(np.argmax(np.any(plant["x"] != native_run["x"], axis=1)))
    assert first == jumps[0] + 1
    assert np.array_equal(plant["x"][:first], native_run["x"][:first])
    d = _pos_diff(plant, native_run)
    assert d[-1] < 1e-6
    assert d.max() < 5e-5


def test_cli(tmp_path: Path) -> None:
    cmd = [sys.executable, "-m", "ssmr_codegen.fmu", "--config", "paper", "--out", str(tmp_path)]
    res = subprocess.run(cmd, capture_output=True, text=True, check=True)
    assert "ssmr_plant.fmu" in res.stdout and (tmp_path / "ssmr_controller.fmu").exists()
    bad = subprocess.run([*cmd[:4], "no_such_scenario"], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.startswith("error:")
    env = {**os.environ, "CC": "false"}
    broken = subprocess.run(cmd, capture_output=True, text=True, env=env)
    assert broken.returncode == 4 and "building ssmr_plant.so failed" in broken.stderr


def test_plant_parameters_wired(fmus: dict[str, Path]) -> None:
    # non-default parameters at instantiation reach the generated functions (no rebuild)
    start = {"a": 0.5, "b": 0.4, "c": 0.3, "r": 0.15, "m": 90.0, "I": 15.0, "g": 9.8,
             "gear_ratio": 12.0, "gear_efficiency": 0.85,
             "mu_x": 0.2, "mu_y": 0.5, "X_ICR": -0.25, "friction": 1, "epsilon": 0.02}  # fmt: skip
    p = cosim.open_fmu(fmus["ssmr_plant"], "me", "plant", start)
    lib = build.load()
    rng = np.random.default_rng(3)
    robot = np.array([start[k] for k in layout.ROBOT])
    try:
        for _ in range(20):
            x = rng.normal(size=5)
            tau, d = rng.normal(scale=50, size=2), rng.normal(scale=0.05, size=6)
            p.set(("tau_left", "tau_right", *cosim.SCHEDULE_INPUTS), np.concatenate([tau, d]))
            p.fmu.setContinuousStates(x.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), 5)
            dx = np.empty(5)
            p.fmu.getDerivatives(dx.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), 5)
            world = np.array([0.2 + d[0], 0.5 + d[1], -0.25 + d[2], d[3]])
            # the FMU is the true plant: its m and I are the plant's mass and inertia
            plant = [1.0, 0.02, start["m"], start["I"], start["gear_efficiency"]]
            eta_dot = lib.plant_dynamics(x[3:5], tau, d[4:6], world, robot, plant)[0]
            q_dot = lib.kinematics(x[0:3], x[3:5], world[2])[0]
            assert np.array_equal(dx, np.concatenate([q_dot, eta_dot]))
    finally:
        p.close()


def test_plant_fmu_mass_and_inertia_are_the_true_plants() -> None:
    """The plant FMU's m and I start at [plant] mass and inertia (default [robot] m, I)."""
    start = {v.name: v for v in writer.plant_variables(config.load("paper"))}
    assert (start["m"].start, start["I"].start) == (116.0, 20.0)
    s = config.load("paper", ["plant.mass=130.5", "plant.inertia=24.25"])
    start = {v.name: v for v in writer.plant_variables(s)}
    assert (start["m"].start, start["I"].start) == (130.5, 24.25)
    assert "plant.mass" in start["m"].description and "plant.inertia" in start["I"].description
    assert s.robot.m == 116.0  # the controller FMU keeps the robot's


def test_controller_parameters_wired(fmus: dict[str, Path]) -> None:
    # non-default gains, options and limits: the FMU's step equals the firmware step's
    start = {"k_x": 2.0, "k_y": 15.0, "beta_2": 3.0, "gamma_1": 1.4, "k_12": 5.5,
             "alpha_1": 10.0, "compensation": 2, "adaptation": 1, "kinematics": 1,
             "tau_max": 60.0, "tau_rate_max": 5e4, "x_icr0": -0.1, "e_z1_0": 0.01}  # fmt: skip
    step, c = cosim.controller_fmu_step(fmus["ssmr_controller"], start)
    fc = native.FirmwareController()
    assert fc.init(**start) == native.OK
    rng = np.random.default_rng(4)
    try:
        for _ in range(200):
            y = np.array([2.0, 1.0, 0.8, 0.3, 0.1]) + rng.normal(scale=0.05, size=5)
            r = np.array([2.1, 1.0, 0.9, 0.5, 0.2, 0.0, 0.0]) + rng.normal(scale=0.05, size=7)
            s1, tau1 = step(y, r)
            s2, tau2 = fc.step(y, r)
            assert s1 == s2 and np.array_equal(tau1, tau2)
        assert np.array_equal(c.get(layout.CONTROLLER_STATES), fc.xc)
    finally:
        c.close()


_DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include "fmi2Functions.h"
static void logger(fmi2ComponentEnvironment e, fmi2String n, fmi2Status s, fmi2String c,
                   fmi2String m, ...) {
  (void)e; (void)n; (void)c;
  printf("[%d] %s\n", (int)s, m);
}
int main(void) {
  fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
  fmi2Component c;
  fmi2ValueReference vr = 100000;
  fmi2Real v = -1.0;
  int k;
  if (fmi2Instantiate("x", fmi2CoSimulation, "{wrong}", "", &cb, 0, 0) != NULL) return 1;
  c = fmi2Instantiate("x", fmi2CoSimulation, GUID, "", &cb, 0, 1);
  if (c == NULL) return 2;
  if (fmi2GetReal(c, &vr, 1, &v) != fmi2Error) return 3;
  if (fmi2DoStep(c, 0.0, 1e-3, fmi2True) != fmi2Error) return 4; /* not initialised */
  if (fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) != fmi2OK) return 5;
  if (fmi2EnterInitializationMode(c) != fmi2OK) return 6;
  if (fmi2ExitInitializationMode(c) != fmi2OK) return 7;
  for (k = 0; k < 1000; ++k)
    if (fmi2DoStep(c, k * 1e-3, 1e-3, fmi2True) > fmi2Warning) return 8;
  if (fmi2Terminate(c) != fmi2OK) return 9;
  fmi2FreeInstance(c);
  c = fmi2Instantiate("y", fmi2CoSimulation, GUID, "", &cb, 0, 0);
  vr = 0; /* a, the first real parameter of both FMUs */
  v = -1.0;
  if (c == NULL || fmi2SetReal(c, &vr, 1, &v) != fmi2OK) return 10;
  fmi2EnterInitializationMode(c);
  if (fmi2ExitInitializationMode(c) != fmi2Error) return 11;
  if (fmi2DoStep(c, 0.0, 1e-3, fmi2True) != fmi2Error) return 12; /* error state */
  fmi2FreeInstance(c);
  return 0;
}
"""


@pytest.mark.parametrize("model", ["ssmr_plant", "ssmr_controller"])
def test_sanitizers(tmp_path: Path, model: str) -> None:
    # the wrapper under ASan + UBSan: life cycle, wrong GUID, bad reference, wrong state,
    # a refused parameter and calls after it
    f = next(x for x in writer.render("paper") if x.model == model)
    for name, text in f.files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    (tmp_path / "driver.c").write_text(_DRIVER)
    exe = tmp_path / "driver"
    cc = build.compiler_command()
    cmd = [*cc, "-std=c99", "-g", "-O1", "-fsanitize=address,undefined",
           "-fno-sanitize-recover=all", f'-DGUID="{writer.guid(f.input_hash)}"',
           f"-I{writer.fmi_headers()}", f"-I{tmp_path / 'sources'}", "-o", str(exe),
           str(tmp_path / "driver.c"), *[str(tmp_path / "sources" / s) for s in f.sources],
           "-lm"]  # fmt: skip
    if subprocess.run(cmd, capture_output=True).returncode != 0:
        pytest.skip("the compiler cannot build with -fsanitize=address,undefined")
    res = subprocess.run([str(exe)], capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "parameter a = -1 is out of its range" in res.stdout
    assert "GUID {wrong} does not match" in res.stdout


@pytest.mark.parametrize("law", [n for n in laws.with_firmware() if n != DEFAULT])
def test_controller_fmu_of_every_law_equals_its_firmware(tmp_path: Path, law: str) -> None:
    """The controller FMU of a baseline law (``--controller``) steps exactly its firmware:
    its gains are parameters, the NTSMC's are not, and the torques match bit for bit."""
    fmu = next(p for p in writer.write(tmp_path, "paper", controller=law) if "controller" in p.stem)
    md = fmpy.read_model_description(str(fmu))
    names = {v.name for v in md.modelVariables}
    own = laws.law(law)
    assert {n for a in own.arrays if a.name == "law_gains" for n in a.names} <= names
    assert not names & own.foreign
    assert law in md.description
    fc = native.FirmwareController(controller=law)
    assert fc.init() == native.OK
    ref = native.closed_loop(fc.step, "paper", T=2.0)
    step, c = cosim.controller_fmu_step(fmu)
    try:
        r = native.closed_loop(step, "paper", T=2.0)
    finally:
        c.close()
    assert np.array_equal(r["x"], ref["x"]) and np.array_equal(r["tau"], ref["tau"])
