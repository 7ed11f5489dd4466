"""Run the FMUs with FMPy against the toolkit: the checks of the FMU tests, and an example.

Three closed loops of a scenario, each comparable with the toolkit's sampled-data run
``ssmr_codegen.firmware.native.closed_loop`` (control every T_c on the exact state, torque
held, plant RK4 with the schedules sampled at t, t + h/2 and t + h):

- :func:`plant_fmu_loop`: the plant FMU under the firmware step (native.py), either as
  co-simulation (fmi2DoStep: the FMU's own RK4, inputs held over the step) or as model
  exchange (a Python RK4 over fmi2GetDerivatives with the schedule inputs set at each
  stage, exactly as native.py samples them);
- :func:`controller_fmu_step`: the controller FMU as the ``step`` of native.closed_loop;
- :func:`connected`: both FMUs in co-simulation, controller then plant in each period.

FMPy is imported lazily, so this module imports without it.
"""

from __future__ import annotations

import contextlib
import ctypes
import importlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ssmr_codegen import build, layout
from ssmr_codegen.runtime import config, expr
from ssmr_codegen.spec import Spec

StepFn = Callable[[np.ndarray, np.ndarray], tuple[int, np.ndarray]]

#: the plant FMU's schedule inputs, in the order of :func:`schedules` rows
SCHEDULE_INPUTS = ("delta_mu_x", "delta_mu_y", "delta_X_ICR", "X_ICR_dot", "tau_d1", "tau_d2")
PLANT_OUT = ("X", "Y", "theta", "v", "omega")
CONTROLLER_IN = (
    *PLANT_OUT,
    "X_ref", "Y_ref", "theta_ref", "v_ref", "omega_ref", "v_ref_dot", "omega_ref_dot",
)  # fmt: skip


def _fmpy() -> tuple[Any, Any]:
    try:
        fmpy = importlib.import_module("fmpy")
        fmi2 = importlib.import_module("fmpy.fmi2")
    except ImportError:
        raise RuntimeError("FMPy is not installed: pip install -e '.[fmu]'") from None
    return fmpy, fmi2


@dataclass
class Instance:
    """An instantiated and initialised FMU (FMPy object) with its value references."""

    fmu: Any
    vr: dict[str, int]
    types: dict[str, str]

    def set(self, names: tuple[str, ...], values: np.ndarray) -> None:
        self.fmu.setReal([self.vr[n] for n in names], [float(v) for v in values])

    def get(self, names: tuple[str, ...]) -> np.ndarray:
        return np.array(self.fmu.getReal([self.vr[n] for n in names]))

    def close(self) -> None:
        """fmi2Terminate (skipped by the FMU's rules after an error), fmi2FreeInstance."""
        # an FMU in the error state refuses terminate; free it anyway
        with contextlib.suppress(Exception):
            self.fmu.terminate()
        self.fmu.freeInstance()


def open_fmu(
    path: Path, kind: str = "cs", name: str = "instance", start: dict[str, float] | None = None
) -> Instance:
    """Extract, instantiate (``kind`` cs or me), set ``start`` values, initialise at t = 0."""
    fmpy, fmi2 = _fmpy()
    md = fmpy.read_model_description(str(path))
    unzipped = fmpy.extract(str(path))
    cls, ident = (
        (fmi2.FMU2Slave, md.coSimulation.modelIdentifier)
        if kind == "cs"
        else (fmi2.FMU2Model, md.modelExchange.modelIdentifier)
    )
    fmu = cls(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=ident, instanceName=name)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    types = {v.name: v.type for v in md.modelVariables}
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    for k, value in (start or {}).items():
        if types[k] == "Integer":
            fmu.setInteger([vr[k]], [round(value)])
        else:
            fmu.setReal([vr[k]], [float(value)])
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    if kind == "me":
        fmu.enterContinuousTimeMode()
    return Instance(fmu, vr, types)


def schedules(s: config.Scenario, t: np.ndarray) -> np.ndarray:
    """Rows of SCHEDULE_INPUTS at the times t, shape (6, len(t)): the [uncertainty]
    deviations as the plant FMU takes them (config.exogenous adds them to the nominal
    values, the FMU adds them to its parameters mu_x, mu_y, X_ICR: the same sums)."""
    u = s.uncertainty
    d = {k: expr.parse(getattr(u, k))(t) for k in
         ("delta_mu_x", "delta_mu_y", "delta_x_icr", "delta_tau_d")}  # fmt: skip
    z = np.zeros_like(t, dtype=float)
    rows = [d["delta_mu_x"].val, d["delta_mu_y"].val, d["delta_x_icr"].val,
            d["delta_x_icr"].der, d["delta_tau_d"].val, d["delta_tau_d"].val]  # fmt: skip
    return np.vstack([np.asarray(r, dtype=float) + z for r in rows])


@dataclass
class Samples:
    """The exogenous inputs at the RK4 sample times of each step (start, middle, end)."""

    W0: np.ndarray  # (10, n): config.exogenous rows
    Wm: np.ndarray
    W1: np.ndarray
    D0: np.ndarray  # (6, n): schedules() rows
    Dm: np.ndarray
    D1: np.ndarray
    ref: np.ndarray  # (n + 1, 3): reference pose at each control instant


def samples(s: config.Scenario, n: int, h: float) -> Samples:
    """Inputs of n steps of h, and the reference pose by the same RK4 as native.py (the
    reference part of its state vector: the same operations, so the same bits)."""
    base = np.arange(n) * h
    t = np.concatenate([base, base + h / 2, base + h])
    W = config.exogenous(s, t)
    D = schedules(s, t)
    refn = build.load().reference
    x = s.initial_state()[layout.Q_REF].copy()
    ref = np.empty((n + 1, 3))
    ref[0] = x
    W0, Wm, W1 = W[:, :n], W[:, n : 2 * n], W[:, 2 * n :]
    for j in range(n):
        k1 = refn(x, W0[layout.W_REF, j])[0].copy()
        k2 = refn(x + h / 2 * k1, Wm[layout.W_REF, j])[0].copy()
        k3 = refn(x + h / 2 * k2, Wm[layout.W_REF, j])[0].copy()
        k4 = refn(x + h * k3, W1[layout.W_REF, j])[0].copy()
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        ref[j + 1] = x
    return Samples(W0, Wm, W1, D[:, :n], D[:, n : 2 * n], D[:, 2 * n :], ref)


def _result(s: config.Scenario, xs: np.ndarray, ref: np.ndarray, taus: np.ndarray,
            status: np.ndarray, T_c: float) -> dict[str, np.ndarray]:  # fmt: skip
    """The keys of native.closed_loop: t, x (n+1, 8), tau, status, e_pos."""
    x = np.hstack([xs, ref])
    off = Spec.of(s).point_x
    e_pos = np.hypot(
        x[:, 0] + off * np.cos(x[:, 2]) - x[:, 5], x[:, 1] + off * np.sin(x[:, 2]) - x[:, 6]
    )
    t = np.arange(len(x)) * T_c
    return {"t": t, "x": x, "tau": taus, "status": status, "e_pos": e_pos}


def plant_fmu_loop(
    plant: Path, step: StepFn, scenario: str = "paper", T: float = 5.0, T_c: float = 1e-3,
    kind: str = "cs",
) -> dict[str, np.ndarray]:  # fmt: skip
    """The plant FMU (``kind`` cs or me) under ``step`` every T_c (one RK4 step per period;
    the FMU's start values are the scenario's). Returns the keys of native.closed_loop."""
    s = config.load(scenario)
    n = round(T / T_c)
    smp = samples(s, n, T_c)
    # the scenario's own friction model, also in model exchange (whose default regularises)
    friction = float(s.params()[layout.PARAMS.index("plant_friction")])
    p = open_fmu(plant, kind, "plant", {"friction": friction})
    xs = np.empty((n + 1, 5))
    taus = np.empty((n, 2))
    status = np.empty(n, dtype=int)
    x = p.get(PLANT_OUT)
    xs[0] = x
    ins = ("tau_left", "tau_right", *SCHEDULE_INPUTS)
    h = T_c
    nx = len(PLANT_OUT)
    buf = np.empty(nx)
    dx = np.empty(nx)
    pbuf = buf.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
    pdx = dx.ctypes.data_as(ctypes.POINTER(ctypes.c_double))

    def f(t: float, x: np.ndarray, tau: np.ndarray, d: np.ndarray) -> np.ndarray:
        p.fmu.setTime(t)
        p.set(ins, np.concatenate([tau, d]))
        buf[:] = x
        p.fmu.setContinuousStates(pbuf, nx)
        p.fmu.getDerivatives(pdx, nx)
        return dx.copy()

    try:
        for k in range(n):
            r = np.concatenate([smp.ref[k], smp.W0[layout.W_REF_RATES, k]])
            status[k], tau = step(x, r)
            taus[k] = tau
            t = k * h
            if kind == "cs":
                # held over the step: the schedule's value at the start of the period
                p.set(ins, np.concatenate([tau, smp.D0[:, k]]))
                p.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
                x = p.get(PLANT_OUT)
            else:
                k1 = f(t, x, tau, smp.D0[:, k])
                k2 = f(t + h / 2, x + h / 2 * k1, tau, smp.Dm[:, k])
                k3 = f(t + h / 2, x + h / 2 * k2, tau, smp.Dm[:, k])
                k4 = f(t + h, x + h * k3, tau, smp.D1[:, k])
                x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
                p.fmu.completedIntegratorStep()
            xs[k + 1] = x
    finally:
        p.close()
    return _result(s, xs, smp.ref, taus, status, T_c)


def controller_fmu_step(controller: Path, start: dict[str, float] | None = None,
                        T_c: float = 1e-3) -> tuple[StepFn, Instance]:  # fmt: skip
    """The controller FMU as a native.closed_loop ``step``: each call sets y and r, does
    one fmi2DoStep of T_c and reads the torque and the status."""
    c = open_fmu(controller, "cs", "controller", start)
    clock = [0]
    outs = ("tau_left", "tau_right")

    def step(y: np.ndarray, r: np.ndarray) -> tuple[int, np.ndarray]:
        c.set(CONTROLLER_IN, np.concatenate([y, r]))
        c.fmu.doStep(currentCommunicationPoint=clock[0] * T_c, communicationStepSize=T_c)
        clock[0] += 1
        status = c.fmu.getInteger([c.vr["status"]])[0]
        return int(status), c.get(outs)

    return step, c


def connected(
    plant: Path, controller: Path, scenario: str = "paper", T: float = 5.0, T_c: float = 1e-3
) -> dict[str, np.ndarray]:
    """Both FMUs in co-simulation with a fixed-step master: in each period set the
    controller's inputs (plant outputs, reference), step it, pass its torque to the plant
    with the schedule inputs at the period's start, step the plant (Gauss-Seidel)."""
    s = config.load(scenario)
    n = round(T / T_c)
    smp = samples(s, n, T_c)
    step, c = controller_fmu_step(controller, T_c=T_c)
    p = open_fmu(plant, "cs", "plant")
    xs = np.empty((n + 1, 5))
    taus = np.empty((n, 2))
    status = np.empty(n, dtype=int)
    ins = ("tau_left", "tau_right", *SCHEDULE_INPUTS)
    try:
        x = p.get(PLANT_OUT)
        xs[0] = x
        for k in range(n):
            status[k], tau = step(x, np.concatenate([smp.ref[k], smp.W0[layout.W_REF_RATES, k]]))
            taus[k] = tau
            p.set(ins, np.concatenate([tau, smp.D0[:, k]]))
            p.fmu.doStep(currentCommunicationPoint=k * T_c, communicationStepSize=T_c)
            x = p.get(PLANT_OUT)
            xs[k + 1] = x
    finally:
        p.close()
        c.close()
    return _result(s, xs, smp.ref, taus, status, T_c)
