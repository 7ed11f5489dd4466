"""Whole-command benchmarks for ``make bench``: the simulate command, memory of a long run,
and Monte Carlo throughput and scaling. Each runs the real CLI in a fresh process."""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

#: a wrapper that runs a command and reports the peak RSS of its process tree (kB)
_PEAK = (
    "import resource, subprocess, sys;"
    "r = subprocess.run(sys.argv[1:]);"
    "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss);"
    "sys.exit(r.returncode)"
)


def _run(args: list[str], cwd: Path) -> tuple[float, int]:
    """Wall seconds and peak RSS (kB) of ``python -m ARGS``."""
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-c", _PEAK, sys.executable, "-m", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        check=False,
    )
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(args)} failed: {proc.stderr.strip()[-500:]}")
    return wall, int(proc.stdout.strip().splitlines()[-1])


def bench_command(repeat: int) -> dict[str, Any]:
    """``python -m ssmr_codegen.simulate`` on the paper scenario, with plots, wall time."""
    with tempfile.TemporaryDirectory() as tmp:
        walls = [_run(["ssmr_codegen.simulate", "--out", "r"], Path(tmp))[0] for _ in range(repeat)]
    return {"simulate_command_s": statistics.median(walls)}


def bench_sampled(repeat: int) -> dict[str, Any]:
    """Sampled mode: ``simulate --no-plots`` of paper and paper_realistic, interleaved in the
    same bench run (target: paper_realistic within 1.5x of paper), wall-time medians."""
    walls: dict[str, list[float]] = {"paper": [], "paper_realistic": []}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeat):
            for name, w in walls.items():
                args = ["ssmr_codegen.simulate", "--config", name, "--no-plots", "--out", name]
                w.append(_run(args, Path(tmp))[0])
    paper, real = (statistics.median(w) for w in walls.values())
    return {
        "paper_command_no_plots_s": paper,
        "paper_realistic_command_no_plots_s": real,
        "paper_realistic_vs_paper": real / paper,
    }


def bench_mujoco(repeat: int) -> dict[str, Any]:
    """A 50 s run on the MuJoCo plant at 1 kHz control (``engine.run`` of
    paper_mujoco_rest: one C call per block of the firmware step and mj_step), interleaved
    with the same firmware step on the paper's plant (paper_sampled); wall and CPU medians
    (target: at most 2 s for the MuJoCo run)."""
    from ssmr_codegen import build
    from ssmr_codegen.runtime import config, engine

    lib = build.load()
    names = {"mujoco": "paper_mujoco_rest", "sampled": "paper_sampled"}
    runs = {k: config.load(n) for k, n in names.items()}
    for n in names.values():  # warm: the MuJoCo loop's library is compiled on first use
        engine.run(config.load(n, ["simulation.T=0.01"]), lib, lambda b: None)
    wall: dict[str, list[float]] = {k: [] for k in runs}
    cpu: dict[str, list[float]] = {k: [] for k in runs}
    for _ in range(repeat):
        for name, s in runs.items():
            c0, w0 = time.process_time(), time.perf_counter()
            engine.run(s, lib, lambda b: None)
            wall[name].append(time.perf_counter() - w0)
            cpu[name].append(time.process_time() - c0)
    mj, sp = statistics.median(wall["mujoco"]), statistics.median(wall["sampled"])
    return {
        "mujoco_run_50s_wall_s": mj,
        "mujoco_run_50s_cpu_s": statistics.median(cpu["mujoco"]),
        "sampled_run_50s_wall_s": sp,
        "mujoco_vs_sampled": mj / sp,
    }


def bench_memory() -> dict[str, Any]:
    """A 3600 s run with the default output (CSV + HDF5 + figures): peak memory and bytes."""
    with tempfile.TemporaryDirectory() as tmp:
        wall, peak = _run(
            ["ssmr_codegen.simulate", "--set", "simulation.T=3600", "--out", "r"], Path(tmp)
        )
        written = sum(p.stat().st_size for p in (Path(tmp) / "r").iterdir())
    return {
        "long_run_T_s": 3600.0,
        "long_run_peak_rss_mb": peak / 1024,
        "long_run_written_mb": written / 2**20,
        "long_run_wall_s": wall,
    }


def _study(tmp: Path, n: int, workers: int | None, tag: str) -> dict[str, Any]:
    """One study by the CLI: its wall seconds and the engine part of its summary."""
    args = [
        "ssmr_codegen.montecarlo",
        "--config",
        "paper_mc",
        "--n",
        str(n),
        "--seed",
        "1",
        "--out",
        tag,
    ]
    if workers is not None:
        args += ["--workers", str(workers)]
    wall, _ = _run(args, tmp)
    summary = json.loads((tmp / tag / "summary.json").read_text())
    engine = summary["engine"]
    # the run phase: from the cluster being up to the last result (start-up excluded)
    return {
        "wall_s": wall,
        "run_phase_s": engine["study_s"] - engine.get("cluster_start_s", 0.0),
        **engine,
    }


def bench_montecarlo(
    n: int = 1000,
    n_scaling: int = 300,
    peer: Callable[[int], dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """1000 runs of the 50 s paper scenario on the default LocalCluster (start-up included),
    and the same smaller study on 1 and on 2 workers, back to back.

    The speedup compares the run phases (cluster up to the last result: the engine's
    scaling); ``..._with_start`` compares whole studies, cluster start included, which a
    fixed start-up of about a second pulls towards 1 on a few hundred runs. The CPU
    milliseconds per run (in the workers) give the time on a quiet machine when other work
    shares the cores: about runs x CPU per run / workers + the start-up and finish.
    ``peer(n)`` runs right after the big study (the Numba prange batch of the same samples,
    ``numba_batch_runs_per_s``); ``mc_runs_per_s / numba_batch_runs_per_s`` is the ratio.
    """
    with tempfile.TemporaryDirectory() as tmp:
        big = _study(Path(tmp), n, None, "big")
        # right after the study, its peer on the same n samples (bench.py: the Numba batch)
        numba = peer(n) if peer is not None else {}
        one = _study(Path(tmp), n_scaling, 1, "one")
        two = _study(Path(tmp), n_scaling, 2, "two")
    mc_runs_per_s = n / big["wall_s"]
    vs: dict[str, Any] = {}
    if numba:
        vs = {"mc_vs_numba_batch": mc_runs_per_s / numba["numba_batch_runs_per_s"]}
    return (
        numba
        | vs
        | {
            "mc_runs_per_s": mc_runs_per_s,
            # the C batch's own seconds: the rest of the workers' time is Python, Dask, idling
            "montecarlo_c_share": big["c_seconds_in_workers"] / (big["study_s"] * big["workers"])
            if big.get("c_seconds_in_workers") is not None
            else None,
            "montecarlo_runs": n,
            "montecarlo_s": big["wall_s"],
            # CPU per run in the workers, and of the command's own process (start-up, scheduler)
            "montecarlo_run_cpu_ms": 1000 * big["run_cpu_seconds_in_workers"] / n,
            "montecarlo_parent_cpu_s": big["parent_cpu_s"],
            "montecarlo_runs_per_s": n / big["wall_s"],
            "montecarlo_cluster_start_s": big.get("cluster_start_s"),
            "montecarlo_overhead_share": big.get("engine_overhead_share"),
            "montecarlo_workers": big.get("workers"),
            "montecarlo_scaling_runs": n_scaling,
            "montecarlo_1_worker_study_s": one["study_s"],
            "montecarlo_2_workers_study_s": two["study_s"],
            "montecarlo_parallel_speedup": one["run_phase_s"] / two["run_phase_s"],
            "montecarlo_parallel_speedup_with_start": one["study_s"] / two["study_s"],
        }
    )


def table_lines(r: dict[str, Any]) -> list[str]:
    out = firmware_lines(r)
    if "simulate_command_s" in r:
        out.append(
            f"simulate command, paper scenario with plots: {r['simulate_command_s']:.2f} s"
            " (target <= 1 s)"
        )
    if "mujoco_run_50s_wall_s" in r:
        out.append(
            f"MuJoCo plant, 50 s at 1 kHz control (engine.run): {r['mujoco_run_50s_wall_s']:.2f} s"
            f" wall, {r['mujoco_run_50s_cpu_s']:.2f} s CPU (target <= 2 s);"
            f" {r['mujoco_vs_sampled']:.1f}x the firmware step on the paper's plant"
            f" ({r['sampled_run_50s_wall_s']:.2f} s)"
        )
    if "long_run_peak_rss_mb" in r:
        out.append(
            f"T = 3600 s with the default output: peak RSS {r['long_run_peak_rss_mb']:.0f} MB "
            f"(target <= 400 MB), {r['long_run_written_mb']:.0f} MB written in "
            f"{r['long_run_wall_s']:.1f} s"
        )
    if "montecarlo_s" in r:
        out.append(
            f"Monte Carlo {r['montecarlo_runs']} runs x 50 s on {r['montecarlo_workers']} workers:"
            f" {r['montecarlo_s']:.1f} s ({r['montecarlo_run_cpu_ms']:.1f} CPU ms a run) including"
            f" {r['montecarlo_cluster_start_s']:.1f} s of cluster start (target <= 12 s),"
            f" {r['montecarlo_runs_per_s']:.0f} runs/s; engine overhead"
            f" {100 * r['montecarlo_overhead_share']:.1f}% of the workers' time (target < 10%);"
            f" 2 workers {r['montecarlo_parallel_speedup']:.2f}x faster than 1 in the run phase"
            f" ({r['montecarlo_parallel_speedup_with_start']:.2f}x with the start) on"
            f" {r['montecarlo_scaling_runs']} runs (target >= 1.8x)"
        )
    if "numba_batch_runs_per_s" in r:
        out.append(
            f"Monte Carlo study {r['mc_runs_per_s']:.1f} runs/s (whole command, cluster start"
            f" included) vs a Numba prange batch of the same {r['numba_batch_runs']} samples"
            f" {r['numba_batch_runs_per_s']:.1f} runs/s (compile excluded), back to back:"
            f" {r['mc_vs_numba_batch']:.2f}x (target >= 1.5x)"
        )
    return out


def bench_firmware() -> dict[str, Any]:
    """The firmware step: callgrind instructions per step (general and frozen, double and
    float, -O2) and the Cortex-M4F footprint when arm-none-eabi-gcc is installed."""
    from ssmr_codegen.firmware import native

    return {f"firmware_{k}": v for k, v in native.measurements().items()}


def firmware_lines(r: dict[str, Any]) -> list[str]:
    keys = sorted(k for k in r if k.startswith("firmware_instructions_"))
    if not keys:
        return []
    parts = [
        f"{k.removeprefix('firmware_instructions_')} {r[k]:.0f}" for k in keys if r[k] is not None
    ]
    return [
        "firmware step, instructions per call (-O2; targets frozen double <= 900, general "
        "double <= 1800): " + ", ".join(parts)
    ]
