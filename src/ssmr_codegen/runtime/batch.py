"""Batches of runs for Monte Carlo studies: one run reduced to one row of metrics.

Runs here keep no time series: each streams through :class:`analysis.Metrics` only, so a
worker's memory does not depend on how many runs it does. The exogenous signals of the base
scenario are sampled once per worker and study; a sample only shifts rows of them (true
plant offsets), replaces the disturbance window or sets a constant reference, which is
exact and much cheaper than re-evaluating the schedules.
"""

from __future__ import annotations

import math
import os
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


@dataclass(frozen=True)
class Study:
    """Everything a worker needs to run samples of one study (picklable)."""

    key: str  # identifies the study in a worker's cache
    base: Scenario
    spec: sampling.StudySpec
    seed: int
    controller: str = "ntsmc"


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
    """

    ROWS: ClassVar[dict[str, int]] = {name: i for i, name in enumerate(layout.EXOGENOUS)}
    PLANT = (
        ("mu_x", "mu_x0", "delta_mu_x"),
        ("mu_y", "mu_y0", "delta_mu_y"),
        ("x_icr", "x_icr0", "delta_x_icr"),
    )

    def __init__(self, s: Scenario) -> None:
        self.s = s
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
        self.deltas = {
            name: [expr.parse(getattr(s.uncertainty, field))(t).val for t in self.times]
            for name, _, field in self.PLANT
        }
        # what a sample hands to the run: rows are rewritten in a row-major copy (contiguous,
        # fast) and then transposed into the column-major block the C loop reads in one pass;
        # rewriting rows of the column-major block in place is strided and 3-4x slower
        self.rows = [np.ascontiguousarray(w) for w in [*self.blocks, self.end]]
        self.scratch = [w.copy(order="F") for w in [*self.blocks, self.end]]

    def extremes(self, row: str) -> tuple[float, float]:
        i = self.ROWS[row]
        blocks = [*self.blocks, self.end]
        return min(float(w[i].min()) for w in blocks), max(float(w[i].max()) for w in blocks)

    def for_sample(self, values: dict[str, float]) -> tuple[list[np.ndarray], np.ndarray]:
        """The signals of one sample: (blocks, w at t_N)."""
        s, r = self.s, self.ROWS
        out = []
        for j, (rows, w, t) in enumerate(zip(self.rows, self.scratch, self.times, strict=True)):
            for name, nominal_key, _ in self.PLANT:
                nominal = values.get(f"nominal.{nominal_key}", getattr(s.nominal, nominal_key))
                d = self.deltas[name][j]
                if f"plant.{name}" in values:
                    offset = values[f"plant.{name}"] - nominal
                    rows[r[name]] = nominal + (offset + d)
                elif f"nominal.{nominal_key}" in values:
                    rows[r[name]] = nominal + d
            if "disturbance.amplitude" in values:
                a, t0 = values["disturbance.amplitude"], values["disturbance.start"]
                t1 = t0 + values["disturbance.duration"]
                rows[r["tau_d1"]] = rows[r["tau_d2"]] = a * ((t0 <= t) & (t <= t1))
            for name in ("v_ref", "omega_ref"):
                if f"reference.{name}" in values:
                    rows[r[name]] = values[f"reference.{name}"]
                    rows[r[f"{name}_dot"]] = 0.0
            # a row that no parameter of the study touches keeps the base value: a study
            # samples the same parameters in every run
            np.copyto(w, rows)
            out.append(w)
        return out[:-1], out[-1]


_WORKER_CACHE: dict[str, tuple[build.Library, BaseSignals]] = {}


def library_from_bytes(data: bytes, digest: str) -> build.Library:
    """Load a shipped copy of the compiled library (a ctypes handle cannot be pickled)."""
    folder = Path(tempfile.gettempdir()) / f"ssmr-worker-{os.getuid()}"
    folder.mkdir(exist_ok=True)
    path = folder / f"libssmr-{digest[:16]}.so"
    if not path.exists():
        tmp = folder / f".{path.name}.{os.getpid()}"
        tmp.write_bytes(data)
        os.replace(tmp, path)
    return build.Library(path)


def run_one(study: Study, index: int, lib: build.Library, signals: BaseSignals) -> dict[str, Any]:
    """One sample of the study: its parameters, metrics and outcome, as a row."""
    values = sampling.draw(study.spec, study.seed, index)
    applied = sampling.apply(study.base, values)
    row: dict[str, Any] = {"index": index, **values}
    metrics = analysis.Metrics(applied.scenario)
    try:
        engine.run(applied.scenario, lib, metrics.update, signals=signals.for_sample(values))
    except engine.SimulationFaultError as exc:
        row.update(dict.fromkeys(METRICS, math.nan))
        row.update(diverged=True, fault_t_s=exc.t, fault_signal=exc.signal, meets_criterion=False)
        return row
    row.update(_flatten(metrics.result()))
    row.update(diverged=False, fault_t_s=math.nan, fault_signal="")
    row["meets_criterion"] = bool(
        row["final_position_error_m"] < study.spec.final_error_criterion_m
    )
    return row


@dataclass(frozen=True)
class BatchResult:
    """The rows of a batch and the seconds its runs took in the worker (for the overhead)."""

    rows: list[dict[str, Any]]
    run_seconds: float


def run_batch(
    study: Study, indices: list[int], lib_bytes: bytes | None = None, lib_digest: str = ""
) -> BatchResult:
    """Run samples ``indices`` of a study (in a worker, or in-process without lib_bytes)."""
    cached = _WORKER_CACHE.get(study.key)
    if cached is None:
        lib = library_from_bytes(lib_bytes, lib_digest) if lib_bytes else build.load()
        cached = (lib, BaseSignals(study.base))
        _WORKER_CACHE.clear()  # one study at a time per worker: bounded memory
        _WORKER_CACHE[study.key] = cached
    lib, signals = cached
    t0 = time.perf_counter()
    rows = [run_one(study, i, lib, signals) for i in indices]
    return BatchResult(rows, time.perf_counter() - t0)
