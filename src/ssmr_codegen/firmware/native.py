"""The firmware step from Python: compiled into a shared library and called with ctypes.

So that a simulation can run the identical code the robot runs. Also: the same discrete rule
in Python over the toolkit's compiled ``controller`` (the reference the C step is tested
against), a sampled-data closed loop of a scenario with the toolkit's compiled plant, and
callgrind/size/stack measurements of the step.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import re
import shutil
import subprocess
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ssmr_codegen import build, layout, registry
from ssmr_codegen.controllers import DEFAULT
from ssmr_codegen.firmware import laws as lw
from ssmr_codegen.firmware import writer
from ssmr_codegen.runtime import config
from ssmr_codegen.spec import Spec

BUILD_DIR = build.BUILD_DIR / "firmware"
STRICT = (
    "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wconversion", "-Wshadow",
    "-Wdouble-promotion", "-Wcast-qual", "-Wstrict-prototypes",
)  # fmt: skip
SOURCES = {"general": "ssmr_controller.c", "frozen": "ssmr_controller_frozen.c"}
REALS = {"double": ctypes.c_double, "float": ctypes.c_float}
#: status codes of ssmr_step (ssmr_controller.h)
OK, E_NULL, E_MEASUREMENT, E_REFERENCE, E_NONFINITE, E_PARAM = 0, 1, 2, 3, 4, 100

StepFn = Callable[[np.ndarray, np.ndarray], tuple[int, np.ndarray]]


def _tag(scenario: str, controller: str | None) -> str:
    return scenario if controller is None else f"{scenario}-{controller}"


def source_dir(
    scenario: str = "paper", out: Path | None = None, controller: str | None = None
) -> Path:
    """Write the firmware folder of ``scenario`` (with ``controller``, a law or preset
    name, if given) under build/firmware/ (or ``out``)."""
    out = out or BUILD_DIR / f"src-{_tag(scenario, controller)}"
    writer.write(out, scenario, controller=controller)
    return out


def compile_library(
    variant: str = "general",
    real: str = "double",
    scenario: str = "paper",
    cc: str = "cc",
    controller: str | None = None,
) -> Path:
    """build/firmware/libssmr_fw_<variant>_<real>.so from the rendered sources (cached)."""
    src = source_dir(scenario, controller=controller)
    flags = [*STRICT, "-O2", "-fPIC", "-shared", f"-DSSMR_REAL={real}"]
    text = (src / SOURCES[variant]).read_text() + (src / "ssmr_controller.h").read_text()
    digest = hashlib.sha256((text + " ".join([cc, *flags])).encode()).hexdigest()[:16]
    lib = BUILD_DIR / f"libssmr_fw_{_tag(scenario, controller)}_{variant}_{real}_{digest}.so"
    if not lib.exists():
        tmp = lib.with_suffix(f".{os.getpid()}.tmp")
        cmd = [cc, *flags, "-o", str(tmp), str(src / SOURCES[variant]), "-lm"]
        subprocess.run(cmd, check=True, capture_output=True, text=True)
        tmp.replace(lib)
    return lib


def _structs(
    real: str, scenario: str, controller: str | None = None
) -> dict[str, type[ctypes.Structure]]:
    """ctypes mirrors of the header's structs (same field lists as the writer's)."""
    R = REALS[real]
    ct: dict[str, Any] = {"real": R, "int": ctypes.c_int, "long": ctypes.c_long}
    s = writer.scenario_for(scenario, controller)
    fields = writer.all_fields(s)

    class Config(ctypes.Structure):
        _fields_ = [(f.name, ct[f.kind]) for f in fields]

    class Params(ctypes.Structure):
        _fields_ = [
            *[(a.name, R * len(a.names)) for a in writer.law_of(s).arrays],
            *[(n, R) for n in ("T_c", "tau_max", "tau_rate_step")],
            *[(f"meas_{n}_max", R) for n in ("pos", "theta", "v", "omega")],
            *[(f"ref_{n}_max", R) for n in ("v", "omega", "acc", "alpha")],
            ("hold_periods", ctypes.c_long),
            ("anti_windup", ctypes.c_int),
        ]

    class State(ctypes.Structure):
        _fields_ = [
            ("xc", R * len(layout.CONTROLLER_STATES)),
            ("tau", R * 2),
            ("tau_cmd", R * 2),
            ("S", R * 2),
            ("held", ctypes.c_long),
            ("saturated", ctypes.c_int),
        ]

    class Measurement(ctypes.Structure):
        _fields_ = [(n, R) for n in ("X", "Y", "theta", "v", "omega")]

    class Reference(ctypes.Structure):
        _fields_ = [(n, R) for n in ("X", "Y", "theta", "v", "omega", "v_dot", "omega_dot")]

    return {"config": Config, "params": Params, "state": State, "meas": Measurement,
            "ref": Reference}  # fmt: skip


class FirmwareController:
    """One instance of the compiled firmware step (its own params and state).

    ``config`` holds the ssmr_config struct (defaults of the scenario); change fields, then
    call :meth:`init`. :meth:`step` takes y = [X, Y, theta, v, omega] and
    r = [X_ref, Y_ref, theta_ref, v_ref, omega_ref, v_ref_dot, omega_ref_dot].
    ``controller`` (a law or preset name) selects the law on the scenario (default: its own).
    """

    def __init__(
        self,
        variant: str = "general",
        real: str = "double",
        scenario: str = "paper",
        controller: str | None = None,
    ):
        self.variant, self.real = variant, real
        lib = compile_library(variant, real, scenario, controller=controller)
        self.lib = ctypes.CDLL(str(lib))
        s = _structs(real, scenario, controller)
        self.config = s["config"]()
        self.params = s["params"]()
        self.state = s["state"]()
        self._y, self._r = s["meas"](), s["ref"]()
        self._tau = (REALS[real] * 2)()
        self.lib.ssmr_config_default(ctypes.byref(self.config))
        self.lib.ssmr_param_name.restype = ctypes.c_char_p
        self.lib.ssmr_status_name.restype = ctypes.c_char_p
        self._step = self.lib.ssmr_step
        self._step.restype = ctypes.c_int
        self._args = (
            ctypes.byref(self.params),
            ctypes.byref(self.state),
            ctypes.byref(self._y),
            ctypes.byref(self._r),
            self._tau,
        )

    def init(self, **fields: float) -> int:
        """Set config fields by name, then ssmr_init; returns the status code."""
        for k, v in fields.items():
            if not hasattr(self.config, k):
                raise AttributeError(f"ssmr_config has no field {k}")
            setattr(self.config, k, v)
        return int(
            self.lib.ssmr_init(
                ctypes.byref(self.config), ctypes.byref(self.params), ctypes.byref(self.state)
            )
        )

    def status_name(self, code: int) -> str:
        return self.lib.ssmr_status_name(code).decode()

    def step(self, y: np.ndarray, r: np.ndarray) -> tuple[int, np.ndarray]:
        """One period: (status, tau [left, right] N m as float64)."""
        m, q = self._y, self._r
        m.X, m.Y, m.theta, m.v, m.omega = (float(v) for v in y)
        q.X, q.Y, q.theta, q.v, q.omega, q.v_dot, q.omega_dot = (float(v) for v in r)
        status = int(self._step(*self._args))
        return status, np.array([self._tau[0], self._tau[1]])

    @property
    def xc(self) -> np.ndarray:
        return np.array(self.state.xc[:])


@dataclass
class PythonStep:
    """The discrete rule of ssmr_step in Python over the toolkit's compiled controller.

    Same operations in the same order as the C step (double), valid inputs only. ``p`` is
    the law's packed parameter vector (layout.law_params); ``xc0`` the controller's initial
    states x_c(0) (layout.CONTROLLER_STATES), None for the paper scenario's, which
    ssmr_init sets (the X_ICR estimator starts at the robot's position and X_ICR0, not at
    zeros). ``law`` is the law (a baseline runs its own controller_<law>, variant ignored).
    """

    p: np.ndarray
    T_c: float = 1.0 / registry.param("simulation.control_rate").default
    tau_max: float = registry.NO_TAU_LIMIT
    tau_rate_max: float = 0.0
    anti_windup: bool = True
    variant: str = "generic"
    xc0: np.ndarray | None = None
    law: str = DEFAULT

    def __post_init__(self) -> None:
        fw = lw.law(self.law)
        self.f = build.load().controller_function(self.variant if fw.fast else self.law)
        p = self.p
        arrays = [p[a.offset : a.offset + len(a.names)] for a in fw.arrays]
        self.options = arrays[[a.name for a in fw.arrays].index("options")]
        self.parts = tuple(arrays)
        xc0 = config.load("paper").initial_state()[layout.XC] if self.xc0 is None else self.xc0
        self.xc = np.array(xc0, dtype=float)
        assert self.xc.shape == (len(layout.CONTROLLER_STATES),), "xc0: one per x_c entry"
        self.tau = np.zeros(2)

    def step(self, y: np.ndarray, r: np.ndarray) -> tuple[int, np.ndarray]:
        y = np.array(y, dtype=float)
        out = self.f(y[:3], y[3:5], r[:3], r[3:7], self.xc, *self.parts)
        tau_cmd, xc_dot, S = out[0].copy(), out[1].copy(), out[2].copy()
        tau = np.empty(2)
        rate_step = self.tau_rate_max * self.T_c
        for i in range(2):
            t = min(max(tau_cmd[i], -self.tau_max), self.tau_max)
            if rate_step > 0:
                t = min(max(t, self.tau[i] - rate_step), self.tau[i] + rate_step)
            tau[i] = t
        excess = tau_cmd - tau
        sign = ((1, -1), (1, 1))
        new = np.empty(len(self.xc))
        for k in range(len(self.xc)):
            j = k % 2
            inc = self.T_c * xc_dot[k]
            if self.anti_windup and k < layout.N_XC_WINDUP:
                d = 1.0
                if k >= 2 and self.options[1] > 0.5:
                    d = float(np.sign(S[j]))
                for i in range(2):
                    push = sign[i][j] * d * inc
                    if (excess[i] > 0 and push > 0) or (excess[i] < 0 and push < 0):
                        inc = 0.0
            new[k] = self.xc[k] + inc
        self.xc, self.tau = new, tau
        return OK, tau.copy()


def closed_loop(
    step: StepFn, scenario: str = "paper", T: float = 5.0, T_c: float = 1e-3, substeps: int = 1
) -> dict[str, np.ndarray]:
    """Sampled-data closed loop: ``step`` every T_c on the exact state, torque held, plant
    RK4 (toolkit's compiled plant_dynamics, kinematics, reference) with ``substeps`` steps
    per period. Returns t (n+1,), x (n+1, 8) = [X, Y, theta, v, omega, X_ref, Y_ref,
    theta_ref], tau (n, 2), status (n,), e_pos (n+1,): the distance of the tracked point
    (centre of mass, or the ICR point at x_icr0 with kinematics = icr_point) from the
    reference position, m.
    """
    s = config.load(scenario)
    lib = build.load()
    plant, kin, refn = lib.plant_dynamics, lib.kinematics, lib.reference
    p = s.params()
    robot = p[: len(layout.ROBOT)]
    plant_p = p[layout.PARAMS_BLOCK.slice(*layout.PLANT_BLOCK.names)]  # true friction, m, I
    n = round(T / T_c)
    h = T_c / substeps
    steps = n * substeps
    base = np.arange(steps) * h
    W = config.exogenous(s, np.concatenate([base, base + h / 2, base + h]))
    W0, Wm, W1 = W[:, :steps], W[:, steps : 2 * steps], W[:, 2 * steps :]
    x0 = s.initial_state()
    x = np.array([*x0[0:3], *x0[6:8], *x0[3:6]])

    def rhs(x: np.ndarray, tau: np.ndarray, w: np.ndarray) -> np.ndarray:
        eta_dot = plant(x[3:5], tau, w[4:6], w[0:4], robot, plant_p)[0].copy()
        q_dot = kin(x[0:3], x[3:5], w[2])[0].copy()
        r_dot = refn(x[5:8], w[6:8])[0].copy()
        return np.concatenate([q_dot, eta_dot, r_dot])

    xs = np.empty((n + 1, 8))
    taus = np.empty((n, 2))
    status = np.empty(n, dtype=int)
    xs[0] = x
    for k in range(n):
        w = W0[:, k * substeps]
        status[k], tau = step(x[0:5], np.concatenate([x[5:8], w[6:10]]))
        taus[k] = tau
        for j in range(k * substeps, (k + 1) * substeps):
            k1 = rhs(x, tau, W0[:, j])
            k2 = rhs(x + h / 2 * k1, tau, Wm[:, j])
            k3 = rhs(x + h / 2 * k2, tau, Wm[:, j])
            k4 = rhs(x + h * k3, tau, W1[:, j])
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        xs[k + 1] = x
    t = np.arange(n + 1) * T_c
    off = Spec.of(s).point_x
    e_pos = np.hypot(
        xs[:, 0] + off * np.cos(xs[:, 2]) - xs[:, 5], xs[:, 1] + off * np.sin(xs[:, 2]) - xs[:, 6]
    )
    return {"t": t, "x": xs, "tau": taus, "status": status, "e_pos": e_pos}


# --- measurements --------------------------------------------------------------------------
_DRIVER = r"""
#include "ssmr_controller.h"
#define R(x) ((ssmr_real)(x))
int main(void) {
  ssmr_config cfg; ssmr_params p; ssmr_state st; ssmr_real tau[2];
  ssmr_measurement y; ssmr_reference r;
  int k, bad = 0;
  ssmr_config_default(&cfg);
  cfg.tau_max = R(TAU_MAX);
  if (ssmr_init(&cfg, &p, &st) != SSMR_OK) return 1;
  for (k = 0; k < N_CALLS; ++k) {
    /* near the paper's circle, away from the zero guards: a typical steady period */
    y.X = R(2) + R(k % 7) / R(1000); y.Y = R(1); y.theta = R(0.8);
    y.v = R(0.48); y.omega = R(0.19) + R(k % 5) / R(10000);
    r.X = R(2.01); r.Y = R(1.005); r.theta = R(0.81);
    r.v = R(0.5); r.omega = R(0.2); r.v_dot = R(0); r.omega_dot = R(0);
    bad += ssmr_step(&p, &st, &y, &r, tau) != SSMR_OK;
  }
  return bad;
}
"""


def _tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        raise FileNotFoundError(f"{name} not found")
    return path


def instructions_per_step(
    variant: str = "general",
    real: str = "double",
    scenario: str = "paper",
    calls: int = 200,
    opt: str = "-O2",
    tau_max: float = registry.NO_TAU_LIMIT,
    controller: str | None = None,
) -> float:
    """Callgrind instruction count of one ssmr_step (mean over ``calls``, libm included),
    host build with ``opt``, steady periods near the paper's circle; unsaturated unless
    ``tau_max`` is small (then the anti-windup path runs every period). ``controller``: a
    law or preset name on the scenario (default: the scenario's own law)."""
    src = source_dir(scenario, controller=controller)
    valgrind = _tool("valgrind")
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        driver = _DRIVER.replace("N_CALLS", str(calls)).replace("TAU_MAX", repr(tau_max))
        (t / "driver.c").write_text(driver)
        exe = t / "driver"
        cmd = [
            "cc", "-std=c99", opt, f"-DSSMR_REAL={real}", f"-I{src}", "-o", str(exe),
            str(t / "driver.c"), str(src / SOURCES[variant]), "-lm",
        ]  # fmt: skip
        subprocess.run(cmd, check=True, capture_output=True, text=True)
        out = t / "callgrind.out"
        run = [
            valgrind, "--tool=callgrind", f"--callgrind-out-file={out}",
            "--toggle-collect=ssmr_step", str(exe),
        ]  # fmt: skip
        subprocess.run(run, check=True, capture_output=True, text=True)
        m = re.search(r"^(?:summary|totals): (\d+)", out.read_text(), re.M)
        if m is None:
            raise RuntimeError("callgrind output has no totals")
        return int(m.group(1)) / calls


def arm_footprint(variant: str = "frozen", scenario: str = "paper") -> dict[str, Any] | None:
    """Cortex-M4F float build, or None without arm-none-eabi-gcc: text/data/bss bytes and
    the worst stack frame (bytes, -fstack-usage; libm calls such as powf add their own) of
    the controller object, its undefined symbols (libm only, no soft double __aeabi_d*),
    and the size of a linked image (newlib nosys, a 10-step driver, libm included)."""
    if shutil.which("arm-none-eabi-gcc") is None:
        return None
    src = source_dir(scenario)
    with tempfile.TemporaryDirectory() as tmp:
        obj = Path(tmp) / "ssmr_controller.o"
        cmd = [
            "arm-none-eabi-gcc", "-mcpu=cortex-m4", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard",
            "-mthumb", "-O2", "-fstack-usage", *STRICT, "-DSSMR_REAL=float", "-c",
            str(src / SOURCES[variant]), "-o", str(obj),
        ]  # fmt: skip
        subprocess.run(cmd, check=True, capture_output=True, text=True, cwd=tmp)
        size = (
            subprocess.run(
                ["arm-none-eabi-size", str(obj)], check=True, capture_output=True, text=True
            )
            .stdout.split("\n")[1]
            .split()
        )
        undefined = subprocess.run(
            ["arm-none-eabi-nm", "-u", str(obj)], check=True, capture_output=True, text=True
        ).stdout.split()
        (Path(tmp) / "driver.c").write_text(
            _DRIVER.replace("N_CALLS", "10").replace("TAU_MAX", "150.0")
        )
        image = Path(tmp) / "image.elf"
        link = [*cmd[:6], "-DSSMR_REAL=float", f"-I{src}", "--specs=nosys.specs",
                "-Wl,--gc-sections", "-o", str(image), str(Path(tmp) / "driver.c"),
                str(src / SOURCES[variant]), "-lm"]  # fmt: skip
        subprocess.run(link, check=True, capture_output=True, text=True)
        img = (
            subprocess.run(
                ["arm-none-eabi-size", str(image)], check=True, capture_output=True, text=True
            )
            .stdout.split("\n")[1]
            .split()
        )
        su = obj.with_suffix(".su").read_text()
        frames = {
            ln.split("\t")[0].split(":")[-1]: int(ln.split("\t")[1]) for ln in su.splitlines()
        }
    return {
        "text": int(size[0]),
        "data": int(size[1]),
        "bss": int(size[2]),
        "stack_step": frames.get("ssmr_step", -1),
        "stack_max": max(frames.values()),
        "image_text": int(img[0]),
        "image_data": int(img[1]),
        "image_bss": int(img[2]),
        "undefined": [u for u in undefined if u != "U"],
    }


def measurements(scenario: str = "paper") -> dict[str, object]:
    """Everything the firmware README reports, for ``make bench`` to print: callgrind
    instructions per step (-O2; unsaturated and saturated), and the Cortex-M4F footprint,
    of the scenario's law; then the instructions of every other law's step (keys end in
    the law's name). Rows needing a missing tool are None."""
    out: dict[str, object] = {}
    have_valgrind = shutil.which("valgrind") is not None
    for variant in SOURCES:
        for real in REALS:
            for label, tau_max in (("", registry.NO_TAU_LIMIT), ("_saturated", 1.0)):
                key = f"instructions_{variant}_{real}{label}"
                out[key] = (
                    instructions_per_step(variant, real, scenario, tau_max=tau_max)
                    if have_valgrind
                    else None
                )
        out[f"arm_{variant}"] = arm_footprint(variant, scenario)
    # every other law's step on the same scenario (unsaturated): the same API, its own law
    for law in lw.with_firmware():
        if law == DEFAULT:
            continue
        for variant in SOURCES:
            for real in REALS:
                out[f"instructions_{variant}_{real}_{law}"] = (
                    instructions_per_step(variant, real, scenario, controller=law)
                    if have_valgrind
                    else None
                )
    return out
