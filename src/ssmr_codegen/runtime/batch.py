"""Batches of runs for Monte Carlo studies: one run reduced to one row of metrics.

Runs here keep no time series: each streams through :class:`analysis.Metrics` only, so a
worker's memory does not depend on how many runs it does. The exogenous signals of the base
scenario are sampled once per worker and study; a sample only shifts rows of them (true
plant offsets), replaces the disturbance window or sets a constant reference, which is
exact and much cheaper than re-evaluating the schedules.
"""

from __future__ import annotations

import ctypes
import hashlib
import math
import os
import shutil
import stat
import tempfile
import time
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from ssmr_codegen import build, layout
from ssmr_codegen.plants import DECLARATIONS as PLANTS
from ssmr_codegen.runtime import analysis, config, engine, expr, sampling
from ssmr_codegen.runtime.config import SAMPLE_BLOCK_STEPS, Scenario
from ssmr_codegen.spec import Spec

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
        self._base_rows: np.ndarray | None = None

    def base_rows(self) -> np.ndarray:
        """The rows B of ``<loop>_batch`` (layout.BATCH_ROWS x (3n + 1), row-major): the base
        w at every RK4 sample and at t_N, the sample times, the schedules' own values."""
        if self._base_rows is None:
            cols = [*(w.shape[1] for w in self.blocks), 1]
            full = [
                *(np.concatenate([*self.blocks, self.end], axis=1)),
                np.concatenate(self.times),
                *(self._joined(self.deltas[name], cols) for name, _, _ in self.PLANT),
                self._joined(self.x_icr_rate, cols),
            ]
            self._base_rows = np.ascontiguousarray(np.vstack(full), dtype=float)
            assert self._base_rows.shape[0] == len(layout.BATCH_ROWS)
        return self._base_rows

    @staticmethod
    def _joined(parts: list[Any], sizes: list[int]) -> np.ndarray:
        """Per-block values (arrays, or a scalar of a constant schedule) as one row."""
        return np.concatenate(
            [
                np.broadcast_to(np.asarray(v, dtype=float), (m,))
                for v, m in zip(parts, sizes, strict=True)
            ]
        )

    def edits(self, values: dict[str, float]) -> np.ndarray:
        """A sample's edits of the base rows (layout.BATCH_EDITS): what :meth:`_write` does
        to them, as numbers for the C batch (same operands, same operations)."""
        s, e = self.s, np.zeros(len(layout.BATCH_EDITS))
        col = {n: i for i, n in enumerate(layout.BATCH_EDITS)}
        for name, nominal_key, _ in self.PLANT:
            nominal = values.get(f"nominal.{nominal_key}", getattr(s.nominal, nominal_key))
            if f"plant.{name}" in values:
                offset = values[f"plant.{name}"] - nominal
                e[col[f"{name}_mode"]] = 1.0
                e[col[f"{name}_offset"]] = offset
                if name == "x_icr":
                    e[col["x_icr_dot_zero"]] = -0.0 if repr(offset).startswith("-") else 0.0
            elif f"nominal.{nominal_key}" in values:
                e[col[f"{name}_mode"]] = 2.0
            e[col[f"{name}_nominal"]] = nominal
        if "disturbance.amplitude" in values:
            t0 = values["disturbance.start"]
            e[col["disturbance_mode"]] = 1.0
            e[col["disturbance_amplitude"]] = values["disturbance.amplitude"]
            e[col["disturbance_t0"]] = t0
            e[col["disturbance_t1"]] = t0 + values["disturbance.duration"]
        for name in ("v_ref", "omega_ref"):
            if f"reference.{name}" in values:
                e[col[f"{name}_mode"]] = 1.0
                e[col[name]] = float(values[f"reference.{name}"])
        return e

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
    _finish_row(row, metrics.result(), study, controller)
    return row


#: the exported C batch of each variant (codegen/emit.py batch_loop)
_BATCH_SUFFIX = "_batch"
#: a column of the C batch's output R (layout.BATCH_OUT), by name
_OUT = {name: i for i, name in enumerate(layout.BATCH_OUT)}


class BatchKernel:
    """``<loop>_batch`` of one variant: many samples per C call, each reduced in C to the
    numbers of a row (layout.BATCH_OUT), with the operations and summation order of
    :class:`analysis.Metrics` (so the same bits; tests compare the two)."""

    def __init__(
        self, lib: build.Library, variant: str, lanes: bool = True, width: int | None = None
    ) -> None:
        """``lanes``: use ``<loop>_lanes_batch`` (SIMD lanes across samples, as many as the
        CPU's vectors hold) where the variant has one (generated/<file>_lanes.c), else the
        scalar ``<loop>_batch``; ``width`` (2 or 4) forces ``<loop>_lanes<width>_batch``."""
        loop = lib.chunk_function(variant)
        self.n_params = loop.n_params
        self.nx = lib.step_function(variant).input_shapes[0][0]
        self.lanes = 1
        self.name = loop.name + _BATCH_SUFFIX
        if lanes:
            try:
                count = lib.c_function(loop.name + "_lanes")
            except AttributeError:
                pass  # no lane form of this variant's step
            else:
                count.restype, count.argtypes = ctypes.c_int, []
                self.lanes = int(count()) if width is None else width
                self.name = loop.name + "_lanes" + ("" if width is None else str(width))
                self.name += _BATCH_SUFFIX
        self._fn = lib.c_function(self.name)
        i64, ptr = ctypes.c_longlong, ctypes.c_void_p
        self._fn.restype = ctypes.c_int
        self._fn.argtypes = [i64, i64, i64, ptr, ptr, ptr, ptr, ptr, i64, ptr, ptr, ptr]

    def __call__(
        self,
        scenario: Scenario,
        x0: np.ndarray,
        P: np.ndarray,
        E: np.ndarray,
        B: np.ndarray,
        tau_limit: float = math.inf,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Run samples x0 (ns, nx), P (ns, n_params), E (ns, len(BATCH_EDITS)) on the base
        rows B of ``scenario``'s signals: (R (ns, len(BATCH_OUT)), final states (ns, nx)).
        ``tau_limit`` (N m): R's ``saturated`` counts the samples with |tau_left| or
        |tau_right| above it (none for the default, no limit); :func:`saturation_duty`.
        Re-entrant: each call has its own work array, and ctypes releases the GIL."""
        sim = scenario.simulation
        n = scenario.n_steps
        ns, nx = x0.shape
        shapes = (nx, P.shape, E.shape)
        if shapes != (self.nx, (ns, self.n_params), (ns, len(layout.BATCH_EDITS))):
            raise ValueError(f"{self.name}: inputs of mismatched shapes")
        if B.shape != (len(layout.BATCH_ROWS), 3 * n + 1) or not B.flags.c_contiguous:
            raise ValueError(f"{self.name}: B must be row-major ({len(layout.BATCH_ROWS)}, 3n + 1)")
        t_after = sim.transient if sim.transient <= n * sim.dt else -math.inf
        cfg = np.array([sim.dt, t_after, sim.reaching_tolerance, tau_limit])
        x0, P, E = (np.ascontiguousarray(a, dtype=float) for a in (x0, P, E))
        R = np.zeros((ns, len(layout.BATCH_OUT)))
        XF = np.zeros((ns, nx))
        work = np.empty(5 * SAMPLE_BLOCK_STEPS * self.lanes)
        rc = self._fn(ns, n, SAMPLE_BLOCK_STEPS, cfg.ctypes.data, x0.ctypes.data,
                      P.ctypes.data, E.ctypes.data, B.ctypes.data, B.shape[1],
                      work.ctypes.data, R.ctypes.data, XF.ctypes.data)  # fmt: skip
        if rc != 0:
            raise RuntimeError(f"{self.name} returned an error")
        return R, XF


def batchable(s: Scenario) -> bool:
    """Whether runs of ``s`` can go through the C batch: the continuous loop of the
    paper's plant (sampled mode and plug-in plants with runners of their own go through
    :func:`run_one`)."""
    return not Spec.of(s).options.sampled and PLANTS[s.plant.model].runner is None


def metrics_of(out: np.ndarray, s: Scenario) -> dict[str, Any]:
    """:meth:`analysis.Metrics.result` (``full=False``) from a row of the C batch."""
    sim = s.simulation
    o = {name: float(out[i]) for name, i in _OUT.items()}
    n_total = s.n_steps + 1
    reach = []
    for k in (int(o["S_1_last_above"]), int(o["S_2_last_above"])):
        reach.append(0.0 if k < 0 else (None if k + 1 >= n_total else float((k + 1) * sim.dt)))
    tv = np.array([o["tv_left"], o["tv_right"]])
    return {
        "position_error_rms_after_transient_m": math.sqrt(
            o["sum_sq_after"] / int(o["count_after"])
        ),
        "position_error_max_after_transient_m": o["pos_max_after"],
        "final_position_error_m": o["final_pos"],
        "final_heading_error_rad": float(analysis.wrap(np.array([o["final_e_theta"]]))[0]),
        "max_abs_torque_Nm": o["tau_max"],
        "max_abs_torque_after_transient_Nm": o["tau_max_after"],
        "chattering_index_Nm_per_s": [float(x) for x in tv / sim.T],
        "control_energy_N2m2s": o["energy"],
        "reaching_time_s": reach,
        "max_abs_S_after_transient": [o["S_1_max_after"], o["S_2_max_after"]],
    }


def saturation_duty(out: np.ndarray, s: Scenario) -> float:
    """The share of a run's samples (t_0 .. t_N) whose torque exceeded the C batch's
    ``tau_limit`` on either side, from a row of the C batch: the same integer counts, and so
    the same bits, as counting over the recorded samples in NumPy."""
    return int(out[_OUT["saturated"]]) / (s.n_steps + 1)


def _finish_row(
    row: dict[str, Any], metrics: dict[str, Any], study: Study, controller: str
) -> None:
    """Complete a finished run's row (shared by the NumPy and the C path)."""
    row.update(_flatten(metrics))
    if controller in study.without_surface:
        row.update(dict.fromkeys(SURFACE_METRICS, math.nan))
    row.update(diverged=False, fault_t_s=math.nan, fault_signal="")
    row["meets_criterion"] = bool(
        row["final_position_error_m"] < study.spec.final_error_criterion_m
    )


def run_samples(
    study: Study,
    runs: list[tuple[int, str]],
    lib: build.Library,
    cache: list[BaseSignals] | None = None,
    timings: dict[str, float] | None = None,
    lanes: bool = True,
) -> list[dict[str, Any]]:
    """The rows of ``runs`` (the same as :func:`run_one`'s), many samples per C call.

    Runs of one controller and variant go through one call of the C batch
    (:class:`BatchKernel`, in SIMD lanes where the variant has them, unless ``lanes`` is
    False: the rows are the same bits either way): the per-run Python work left is drawing
    the sample and packing its parameters (``timings["c_s"]`` adds the seconds spent in C).
    A run that diverges is run again through :func:`run_one`, which words the fault; runs
    the C batch does not cover (:func:`batchable`) go there directly.
    """
    cache = [] if cache is None else cache
    rows: list[dict[str, Any] | None] = [None] * len(runs)
    groups: dict[tuple[str, str], list[tuple[int, dict[str, Any], Scenario, np.ndarray]]] = {}
    in_c = {c: batchable(study.base(c)) for c in {c for _, c in runs}}
    for pos, (index, controller) in enumerate(runs):
        base = study.base(controller)
        if not in_c[controller]:
            rows[pos] = run_one(study, index, controller, lib, _signals(cache, base))
            continue
        values = sampling.draw(study.spec, study.seed, index)
        applied = sampling.apply(base, values, (study.seed, index)).scenario
        law = applied.controller.type
        if law in layout.LAW_GAINS_BLOCKS:
            p, variant = applied.law_params(), law
        else:
            p = applied.params()
            variant = build.select_variant(p)
        row: dict[str, Any] = {"index": index, "controller": controller, **values}
        groups.setdefault((controller, variant), []).append((pos, row, applied, p))
    for (controller, variant), members in groups.items():
        base = study.base(controller)
        signals = _signals(cache, base)
        names = study.spec.names
        x0 = np.array([a.initial_state() for _, _, a, _ in members])
        P = np.array([p for _, _, _, p in members])
        E = np.array([signals.edits({k: r[k] for k in names}) for _, r, _, _ in members])
        B = signals.base_rows()
        t0 = time.perf_counter()
        R = run_kernel(lib, variant, lanes, base, x0, P, E, B)
        if timings is not None:
            timings["c_s"] = timings.get("c_s", 0.0) + time.perf_counter() - t0
        for (pos, row, applied, _), out in zip(members, R, strict=True):
            if out[_OUT["status"]] != 0.0:  # diverged: the NumPy path words the fault
                rows[pos] = run_one(study, row["index"], controller, lib, signals)
                continue
            _finish_row(row, metrics_of(out, applied), study, controller)
            rows[pos] = row
    assert all(r is not None for r in rows)
    return [r for r in rows if r is not None]


#: the widest lane group of the C batch (4 samples a vector step with AVX2): tasks of a
#: multiple of it leave no lane empty
LANE_GROUP = 4


def run_kernel(
    lib: build.Library,
    variant: str,
    lanes: bool,
    scenario: Scenario,
    x0: np.ndarray,
    P: np.ndarray,
    E: np.ndarray,
    B: np.ndarray,
    tau_limit: float = math.inf,
) -> np.ndarray:
    """R of :class:`BatchKernel` for these samples, in lanes where they pay: a remainder
    that fills at most half of the last lane group runs in the scalar batch (a spare lane
    costs as much as a used one; the bits are the same either way)."""
    kernel = _kernel(lib, variant, lanes)
    n = len(x0)
    cut = n if n % kernel.lanes > kernel.lanes // 2 else n - n % kernel.lanes
    parts = [(kernel, 0, cut), (_kernel(lib, variant, False), cut, n)]
    R = [k(scenario, x0[a:b], P[a:b], E[a:b], B, tau_limit)[0] for k, a, b in parts if b > a]
    return R[0] if len(R) == 1 else np.vstack(R)


#: each loaded library's kernels, by (variant, lanes)
_KERNELS: weakref.WeakKeyDictionary[build.Library, dict[tuple[str, bool], BatchKernel]] = (
    weakref.WeakKeyDictionary()
)


def _kernel(lib: build.Library, variant: str, lanes: bool = True) -> BatchKernel:
    mine = _KERNELS.setdefault(lib, {})
    if (variant, lanes) not in mine:
        mine[variant, lanes] = BatchKernel(lib, variant, lanes)
    return mine[variant, lanes]


@dataclass(frozen=True)
class BatchResult:
    """The rows of a batch, and the wall and CPU seconds its runs took in the worker (for
    the overhead; the CPU seconds also where other work shares the cores)."""

    rows: list[dict[str, Any]]
    run_seconds: float
    run_cpu_seconds: float = 0.0
    #: of run_seconds, the seconds in the C batch (the rest: drawing, packing, NumPy)
    c_seconds: float = 0.0


def run_batch(
    study: Study,
    runs: list[tuple[int, str]],
    lib_bytes: bytes | None = None,
    lib_digest: str = "",
    in_c: bool = True,
) -> BatchResult:
    """Run ``runs``, (sample index, controller) pairs of a study (in a worker, or in-process
    without lib_bytes). ``in_c``: many samples per C call, metrics reduced in C
    (:func:`run_samples`); False runs each through :func:`run_one` (the NumPy reduction).
    Both give the same rows."""
    cached = _WORKER_CACHE.get(study.key)
    if cached is None:
        lib = library_from_bytes(lib_bytes, lib_digest) if lib_bytes else build.load()
        cached = (lib, [])
        _WORKER_CACHE.clear()  # one study at a time per worker: bounded memory
        _WORKER_CACHE[study.key] = cached
    lib, signals = cached
    t0, cpu0 = time.perf_counter(), time.process_time()
    timings: dict[str, float] = {}
    if in_c:
        rows = run_samples(study, runs, lib, signals, timings)
    else:
        rows = [run_one(study, i, c, lib, _signals(signals, study.base(c))) for i, c in runs]
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    return BatchResult(rows, wall, cpu, timings.get("c_s", 0.0))
