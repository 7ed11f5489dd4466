"""Batches of runs for Monte Carlo studies: one run reduced to one row of metrics.

Runs here keep no time series: each streams through :class:`analysis.Metrics` only, so a
worker's memory does not depend on how many runs it does. The exogenous signals of the base
scenario are sampled once per worker and study; a sample only shifts rows of them (true
plant offsets), replaces the disturbance window or sets a constant reference, which is
exact and much cheaper than re-evaluating the schedules.
"""

from __future__ import annotations

import hashlib
import math
import os
import shutil
import stat
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from ssmr_codegen import build, layout
from ssmr_codegen.runtime import analysis, config, engine, expr, sampling
from ssmr_codegen.runtime.config import Scenario

#: the metrics of a run, flattened to scalars (columns of runs.csv)
METRICS = (
    "position_error_rms_after_transient_m",
    "position_error_max_after_transient_m",
    "final_position_error_m",
    "final_heading_error_rad",
    "max_abs_torque_Nm",
    "max_abs_torque_after_transient_Nm",
    "chattering_index_left_Nm_per_s",
    "chattering_index_right_Nm_per_s",
    "control_energy_N2m2s",
    "reaching_time_1_s",
    "reaching_time_2_s",
    "max_abs_S_1_after_transient",
    "max_abs_S_2_after_transient",
)
OUTCOME = ("diverged", "fault_t_s", "fault_signal", "meets_criterion")
#: the metrics of the sliding surface S (empty for a law without one)
SURFACE_METRICS = (
    "reaching_time_1_s",
    "reaching_time_2_s",
    "max_abs_S_1_after_transient",
    "max_abs_S_2_after_transient",
)


@dataclass(frozen=True)
class Study:
    """Everything a worker needs to run samples of one study (picklable).

    ``bases`` holds each controller's base scenario, in the study's order; they differ in
    their ``[controller]`` section only, so a sample is the same plant, disturbance and
    start pose under every controller. Laws in ``without_surface`` record a velocity error
    as S, so their rows leave the reaching times and max |S| empty.
    """

    key: str  # identifies the study in a worker's cache
    bases: tuple[tuple[str, Scenario], ...]
    spec: sampling.StudySpec
    seed: int
    without_surface: frozenset[str] = frozenset()

    @property
    def controllers(self) -> tuple[str, ...]:
        return tuple(c for c, _ in self.bases)

    def base(self, controller: str) -> Scenario:
        return dict(self.bases)[controller]


def _flatten(m: dict[str, Any]) -> dict[str, float]:
    def num(x: Any) -> float:
        return math.nan if x is None else float(x)

    tv, reach, smax = (
        m["chattering_index_Nm_per_s"],
        m["reaching_time_s"],
        m["max_abs_S_after_transient"],
    )
    return {
        "position_error_rms_after_transient_m": m["position_error_rms_after_transient_m"],
        "position_error_max_after_transient_m": m["position_error_max_after_transient_m"],
        "final_position_error_m": m["final_position_error_m"],
        "final_heading_error_rad": m["final_heading_error_rad"],
        "max_abs_torque_Nm": m["max_abs_torque_Nm"],
        "max_abs_torque_after_transient_Nm": m["max_abs_torque_after_transient_Nm"],
        "chattering_index_left_Nm_per_s": tv[0],
        "chattering_index_right_Nm_per_s": tv[1],
        "control_energy_N2m2s": m["control_energy_N2m2s"],
        "reaching_time_1_s": num(reach[0]),
        "reaching_time_2_s": num(reach[1]),
        "max_abs_S_1_after_transient": smax[0],
        "max_abs_S_2_after_transient": smax[1],
    }


class BaseSignals:
    """The exogenous signals of the base scenario, sampled once, adjusted per sample.

    A sample's rows are computed with the same floating-point operations as the schedules
    of the sample's own scenario (``sampling.apply``): mu_x0 + (offset + delta(t)), and
    A * (t0 <= t <= t1) for the disturbance, so a study run and ``simulate`` on the written
    scenario give the same bits.

    The blocks handed out are rewritten in place from one sample to the next, and only
    where the sample changes them: the rows of the parameters a study samples (a study
    samples the same parameters in every run, so every other row keeps the base value),
    and the disturbance rows only in the blocks that the old or the new window reaches.
    """

    ROWS: ClassVar[dict[str, int]] = {name: i for i, name in enumerate(layout.EXOGENOUS)}
    PLANT = (
        ("mu_x", "mu_x0", "delta_mu_x"),
        ("mu_y", "mu_y0", "delta_mu_y"),
        ("x_icr", "x_icr0", "delta_x_icr"),
    )
    #: the rows of PLANT with x_icr_dot, then the two disturbance rows: neighbours in w
    PLANT_ROWS = slice(ROWS["mu_x"], ROWS["x_icr_dot"] + 1)
    TAU_ROWS = slice(ROWS["tau_d1"], ROWS["tau_d2"] + 1)
    CHANGING = slice(PLANT_ROWS.start, TAU_ROWS.stop)

    def __init__(self, s: Scenario) -> None:
        assert [self.ROWS[p[0]] for p in self.PLANT] == list(range(3)) == [0, 1, 2]
        assert self.ROWS["x_icr_dot"] == 3
        assert self.TAU_ROWS.stop - self.TAU_ROWS.start == 2
        assert self.PLANT_ROWS.stop == self.TAU_ROWS.start
        self.s = s
        self.inputs = self.inputs_of(s)
        self.last: tuple[tuple[str, str], ...] | None = None  # the sample ``out`` holds
        self.blocks = list(config.exogenous_blocks(s))
        t_end = np.array([s.n_steps * s.simulation.dt])
        self.end = config.exogenous(s, t_end)
        self.times = []
        k0 = 0
        for w in self.blocks:
            k1 = k0 + w.shape[1] // 3
            self.times.append(config.sample_times(s, k0, k1))
            k0 = k1
        self.times.append(t_end)
        # the schedules' own values, before the nominal value is added
        duals = {
            name: [expr.parse(getattr(s.uncertainty, field))(t) for t in self.times]
            for name, _, field in self.PLANT
        }
        self.deltas = {name: [d.val for d in ds] for name, ds in duals.items()}
        self.x_icr_rate = [d.der for d in duals["x_icr"]]
        # the blocks the C loop reads (w at t_N last), rewritten per sample. Row-major: the
        # checked loop gathers each step's columns itself (ldw), so a sample's rows are
        # written in place, contiguously; in a column-major block every rewrite, whatever
        # share of the rows it changes, touches every cache line of 2.4 MB blocks
        self.out = [np.array(w, order="C") for w in [*self.blocks, self.end]]
        # views of the CHANGING rows of each block
        self.rows = [w[self.CHANGING] for w in self.out]
        # what the disturbance rows of each block of ``out`` hold: None for the base
        # schedule, else the key of :meth:`_window_key`
        self.held: list[tuple[Any, ...] | None] = [None] * len(self.out)
        self.held_ref: list[dict[str, str]] = [{} for _ in self.out]

    @staticmethod
    def inputs_of(s: Scenario) -> tuple[Any, ...]:
        """What the exogenous signals of ``s`` depend on (not the controller, for one)."""
        return (s.source, s.robot, s.nominal, s.reference, s.uncertainty, s.simulation)

    def extremes(self, row: str) -> tuple[float, float]:
        i = self.ROWS[row]
        blocks = [*self.blocks, self.end]
        return min(float(w[i].min()) for w in blocks), max(float(w[i].max()) for w in blocks)

    @staticmethod
    def _window_key(t: np.ndarray, a: float, t0: float, t1: float) -> tuple[Any, ...]:
        """Equal keys, equal rows A * (t0 <= t <= t1): a window that misses the block's times
        gives a row of A * 0.0 (its sign is that of A)."""
        if t1 < t[0] or t0 > t[-1]:
            return ("zero", math.copysign(1.0, a * 0.0))
        return ("window", float(a).hex(), float(t0).hex(), float(t1).hex())

    def for_sample(self, values: dict[str, float]) -> tuple[list[np.ndarray], np.ndarray]:
        """The signals of one sample: (blocks, w at t_N). The arrays are reused: they are
        valid until the next call."""
        key = tuple((k, float(v).hex()) for k, v in values.items())
        if key != self.last:  # the same sample under the next controller: nothing to do
            self.last = None  # a call stopped halfway leaves a mix of two samples
            for j in range(len(self.out)):
                self._write(j, values)
            self.last = key
        return self.out[:-1], self.out[-1]

    def _write(self, j: int, values: dict[str, float]) -> None:
        """Rewrite the rows of block j (or w at t_N) that differ between samples, in place
        (``rows`` are views of ``out``)."""
        s, r = self.s, self.ROWS
        w, rows, t = self.out[j], self.rows[j], self.times[j]
        plant, tau = rows[self.PLANT_ROWS], rows[self.TAU_ROWS]
        for i, (name, nominal_key, _) in enumerate(self.PLANT):
            nominal = values.get(f"nominal.{nominal_key}", getattr(s.nominal, nominal_key))
            d = self.deltas[name][j]
            if f"plant.{name}" in values:
                offset = values[f"plant.{name}"] - nominal
                np.add(nominal, np.add(offset, d, out=plant[i]), out=plant[i])
                if name == "x_icr":
                    # the derivative of "OFFSET + (schedule)": the written constant's zero,
                    # signed like its text ("-0.01" is -(0.01)), plus the schedule's rate
                    zero = -0.0 if repr(offset).startswith("-") else 0.0
                    np.add(zero, self.x_icr_rate[j], out=plant[3])
            elif f"nominal.{nominal_key}" in values:
                np.add(nominal, d, out=plant[i])
        if "disturbance.amplitude" in values:
            a, t0 = values["disturbance.amplitude"], values["disturbance.start"]
            t1 = t0 + values["disturbance.duration"]
            key = self._window_key(t, a, t0, t1)
            if key != self.held[j]:
                tau[:] = a * ((t0 <= t) & (t <= t1))
                self.held[j] = key
        for name in ("v_ref", "omega_ref"):
            if f"reference.{name}" in values:
                v = float(values[f"reference.{name}"])
                if self.held_ref[j].get(name) != v.hex():
                    w[r[name]] = v
                    w[r[f"{name}_dot"]] = 0.0
                    self.held_ref[j][name] = v.hex()


#: per worker: the study's key, its library and its signals (one per distinct exogenous input)
_WORKER_CACHE: dict[str, tuple[build.Library, list[BaseSignals]]] = {}


def library_from_bytes(data: bytes, digest: str) -> build.Library:
    """Load a shipped copy of the compiled library (a ctypes handle cannot be pickled).

    The bytes must hash to ``digest`` (the full sha256); they are written into a private
    folder made for this load (``mkdtemp``: mode 0700, a name no one can predict), opened
    from there and then removed. Nothing at a predictable path is ever loaded, so a
    library planted in the temporary folder by someone else cannot run in a worker.
    """
    got = hashlib.sha256(data).hexdigest()
    if len(digest) != 64 or got != digest:
        raise ValueError(
            f"the shipped library does not match its sha256 (expected {digest}, got {got})"
        )
    folder = Path(tempfile.mkdtemp(prefix="ssmr-worker-"))
    try:
        st = os.lstat(folder)
        if st.st_uid != os.getuid() or stat.S_IMODE(st.st_mode) & 0o077:
            raise PermissionError(f"{folder}: not a private folder of this user")
        path = folder / f"libssmr-{digest[:16]}.so"
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o700)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        # what is loaded is what was checked: read back through the private path
        if hashlib.sha256(path.read_bytes()).hexdigest() != digest:
            raise PermissionError(f"{path}: changed after it was written")
        return build.Library(path)
    finally:
        shutil.rmtree(folder, ignore_errors=True)  # the loaded mapping stays valid


def _signals(cache: list[BaseSignals], s: Scenario) -> BaseSignals:
    """The base signals of ``s``: shared by the controllers of a study, whose scenarios
    differ in what no exogenous input depends on."""
    for signals in cache:
        if signals.inputs == BaseSignals.inputs_of(s):
            return signals
    cache.append(BaseSignals(s))
    return cache[-1]


def run_one(
    study: Study, index: int, controller: str, lib: build.Library, signals: BaseSignals
) -> dict[str, Any]:
    """One sample of the study under one controller: parameters, metrics, outcome, as a row."""
    values = sampling.draw(study.spec, study.seed, index)
    applied = sampling.apply(study.base(controller), values, (study.seed, index))
    row: dict[str, Any] = {"index": index, "controller": controller, **values}
    metrics = analysis.Metrics(applied.scenario, full=False)  # only what a row keeps
    try:
        engine.run(applied.scenario, lib, metrics.update, signals=signals.for_sample(values))
    except engine.SimulationFaultError as exc:
        row.update(dict.fromkeys(METRICS, math.nan))
        row.update(diverged=True, fault_t_s=exc.t, fault_signal=exc.signal, meets_criterion=False)
        return row
    row.update(_flatten(metrics.result()))
    if controller in study.without_surface:
        row.update(dict.fromkeys(SURFACE_METRICS, math.nan))
    row.update(diverged=False, fault_t_s=math.nan, fault_signal="")
    row["meets_criterion"] = bool(
        row["final_position_error_m"] < study.spec.final_error_criterion_m
    )
    return row


@dataclass(frozen=True)
class BatchResult:
    """The rows of a batch, and the wall and CPU seconds its runs took in the worker (for
    the overhead; the CPU seconds also where other work shares the cores)."""

    rows: list[dict[str, Any]]
    run_seconds: float
    run_cpu_seconds: float = 0.0


def run_batch(
    study: Study,
    runs: list[tuple[int, str]],
    lib_bytes: bytes | None = None,
    lib_digest: str = "",
) -> BatchResult:
    """Run ``runs``, (sample index, controller) pairs of a study (in a worker, or in-process
    without lib_bytes)."""
    cached = _WORKER_CACHE.get(study.key)
    if cached is None:
        lib = library_from_bytes(lib_bytes, lib_digest) if lib_bytes else build.load()
        cached = (lib, [])
        _WORKER_CACHE.clear()  # one study at a time per worker: bounded memory
        _WORKER_CACHE[study.key] = cached
    lib, signals = cached
    t0, cpu0 = time.perf_counter(), time.process_time()
    rows = [run_one(study, i, c, lib, _signals(signals, study.base(c))) for i, c in runs]
    return BatchResult(rows, time.perf_counter() - t0, time.process_time() - cpu0)
