"""``make bench``: timings side by side, medians of repeated runs, written to bench.json.

Controller evaluation: compiled C timed by the C harness, compiled C called from Python
(with copies, and on preallocated buffers), CasADi's interpreted Function and
sympy.lambdify. The 50 s paper scenario: the compiled runtime, the generated C loops of both
variants called the way the engine calls them, the C harness, Numba and JAX loops (the
``bench`` extra; rows skipped without it), an RK4 loop in Python over the same SymPy model
lambdified (:mod:`ssmr_codegen.bench_models`), and scipy's solve_ivp over it.
``make generate`` from clean and with nothing changed. Instruction counts (callgrind) for
both variants. Tests never assert any of this.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ssmr_codegen import bench_models, bench_targets, build, cli, layout, paths
from ssmr_codegen.runtime import config, engine

REPO = paths.default_root()
#: the targets of the table (bench_targets.py: also rendered by the documentation)
TARGETS = bench_targets.TARGETS


def median_time(fn: Callable[[], object], repeat: int, number: int = 1) -> float:
    """Median over ``repeat`` runs of the mean time of ``number`` calls, seconds."""
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        samples.append((time.perf_counter() - t0) / number)
    return statistics.median(samples)


def controller_inputs(s: config.Scenario) -> list[np.ndarray]:
    """The controller's inputs at a state off the reference: the law's states x_c nonzero,
    the rest of x_c (the X_ICR estimator, the command filter) at the scenario's start, and
    the parameter blocks cut by name from the packed vector."""
    p = s.params()
    xc = s.initial_state()[layout.XC].copy()
    xc[:6] = [0.01, -0.02, 0.1, 0.1, 0.05, 0.05]  # e_z, b0_hat, b1_hat
    blocks = (layout.ROBOT_BLOCK, layout.NOMINAL_BLOCK, layout.GAINS_BLOCK, layout.OPTIONS_BLOCK)
    return [
        np.array([2.0, 1.0, 0.78]),
        np.array([0.4, 0.1]),
        np.array([0.1, 0.2, 0.3]),
        np.array([0.5, 0.2, 0.0, 0.0]),
        xc,
        *(p[layout.PARAMS_BLOCK.slice(*b.names)] for b in blocks),
    ]


def bench_controller(s: config.Scenario, lib: build.Library, repeat: int) -> dict[str, float]:
    args = controller_inputs(s)
    out: dict[str, float] = {}
    harness = build.build_harness()
    runs = [
        json.loads(
            subprocess.run(
                [str(harness), "bench", "2000000"], capture_output=True, text=True, check=True
            ).stdout
        )
        for _ in range(repeat)
    ]
    out["controller_c_ns"] = statistics.median(r["controller_ns"] for r in runs)
    out["controller_c_fast_ns"] = statistics.median(r["controller_fast_ns"] for r in runs)
    out["harness_sim_50s_ms"] = statistics.median(r["sim_50s_ms"] for r in runs)
    out["harness_sim_50s_fast_ms"] = statistics.median(r["sim_50s_fast_ms"] for r in runs)
    out |= instruction_counts(harness)
    f = lib.controller
    out["controller_python_us"] = 1e6 * median_time(lambda: f(*args), repeat, 20000)
    for buf, a in zip(f.inputs, args, strict=True):
        buf[:] = a
    out["controller_python_prealloc_us"] = 1e6 * median_time(f.call, repeat, 20000)

    from ssmr_codegen.codegen import functions  # heavy: SymPy derivation + CasADi

    specs: functions.Specs = {}
    funcs = {fn.name(): fn for st in functions.all_sets(specs) for fn in st.functions}
    interp = funcs["controller"]
    out["controller_casadi_us"] = 1e6 * median_time(lambda: interp(*args), repeat, 2000)
    import sympy as sp

    inputs, outputs = specs["controller"]
    syms = [x for _, group in inputs for x in group]
    lam = sp.lambdify(syms, [e for _, e in outputs], modules="numpy")
    flat = [float(v) for a in args for v in a]
    out["controller_lambdify_us"] = 1e6 * median_time(lambda: lam(*flat), repeat, 200)
    return out


def instruction_counts(harness: Path) -> dict[str, float]:
    """Instructions per controller call and per closed-loop RK4 step (valgrind callgrind).

    Unlike wall-clock times these are repeatable on a busy or virtualised machine.
    """
    valgrind = shutil.which("valgrind")
    if valgrind is None:
        return {}

    def count(*args: str) -> int:
        proc = subprocess.run(
            [valgrind, "--tool=callgrind", "--callgrind-out-file=/dev/null", str(harness), *args],
            capture_output=True,
            text=True,
            check=True,
        )
        return int(re.search(r"Collected : (\d+)", proc.stderr).group(1))  # type: ignore[union-attr]

    calls, seconds = 20000, 5.0
    out = {}
    for suffix, variant in (("", "generic"), ("_fast", "fast")):
        out["controller_instructions" + suffix] = (
            count("controller", str(calls), variant) - count("controller", "0", variant)
        ) / calls
        out["rk4_step_instructions" + suffix] = (
            count("sim", str(seconds), variant) - count("sim", "0", variant)
        ) / (seconds / 1e-3)
    return out


def runtime_demo(
    s: config.Scenario,
    lib: build.Library,
    variant: str | None = None,
    W: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, float]:
    """The closed loop called the way the engine would call it with the variant API.

    ``variant`` None picks it with :func:`build.select_variant`. Returns X (nx, n+1),
    Y (19, n) and the loop seconds (schedule sampling excluded, as in the engine). No fault
    checks: this times the C kernel loop seen from Python. ``W`` reuses schedule samples.
    """
    p = s.params()
    loop = lib.chunk_function(variant or build.select_variant(p))
    n, m = s.n_steps, layout.CHUNK_STEPS
    W = config.rk4_exogenous(s) if W is None else W
    hh = np.array([s.simulation.dt])
    X = np.empty((len(layout.STATE), n + 1), order="F")
    Y = np.empty((len(layout.SIGNALS), n), order="F")
    X[:, 0] = s.initial_state()
    t0 = time.perf_counter()
    for k in range(0, n, m):
        steps = min(m, n - k)
        loop.call_steps(
            [X[:, k].ctypes.data, W[:, 3 * k :].ctypes.data, hh.ctypes.data, p.ctypes.data],
            [X[:, k + 1 :].ctypes.data, Y[:, k:].ctypes.data],
            steps,
        )
    return X, Y, time.perf_counter() - t0


def streaming_demo(
    s: config.Scenario, lib: build.Library, variant: str, W: np.ndarray
) -> tuple[np.ndarray, float]:
    """The same loop into one reused chunk buffer, as a runtime that streams each chunk out
    (to a file, or reduced to metrics) would call it. Returns the final state (nx,) and the
    loop seconds; nothing is kept."""
    p = s.params()
    loop = lib.chunk_function(variant)
    n, m = s.n_steps, layout.CHUNK_STEPS
    hh = np.array([s.simulation.dt])
    x = s.initial_state().copy()
    X = np.empty((len(layout.STATE), m), order="F")
    Y = np.empty((len(layout.SIGNALS), m), order="F")
    X.fill(0.0)  # first touch outside the timed loop
    Y.fill(0.0)
    t0 = time.perf_counter()
    for k in range(0, n, m):
        steps = min(m, n - k)
        loop.call_steps(
            [x.ctypes.data, W[:, 3 * k :].ctypes.data, hh.ctypes.data, p.ctypes.data],
            [X.ctypes.data, Y.ctypes.data],
            steps,
        )
        x[:] = X[:, steps - 1]
    return x, time.perf_counter() - t0


def runtime_vs_harness(s: config.Scenario, lib: build.Library, repeat: int) -> dict[str, Any]:
    """The engine's loop (engine.run: the checked C loop per block, the fault test included;
    blocks handed to a no-op consumer) against the C harness loop of the same variant,
    interleaved round by round so that load from other processes hits both alike.

    The harness computes the schedules in C inside its timed loop; the engine's loop time
    excludes its NumPy schedule sampling (reported by simulate as sample_schedules_s).
    """
    harness = build.build_harness()
    variant = build.select_variant(s.params())
    engine_s: list[float] = []
    harness_ms: list[float] = []
    for _ in range(max(repeat, 5)):
        proc = subprocess.run(
            [str(harness), "simtime", "3", variant], capture_output=True, text=True, check=True
        )
        harness_ms.append(json.loads(proc.stdout)["sim_50s_ms"])
        engine_s += [engine.run(s, lib, lambda b: None).loop_seconds for _ in range(3)]
    loop_ms, harness_med = 1e3 * statistics.median(engine_s), statistics.median(harness_ms)
    return {
        "runtime_loop_interleaved_ms": loop_ms,
        "harness_loop_interleaved_ms": harness_med,
        "runtime_loop_vs_harness": loop_ms / harness_med,
        "runtime_loop_variant": variant,
    }


def bench_simulation(
    s: config.Scenario, lib: build.Library, repeat: int, horizon: float
) -> dict[str, Any]:
    out: dict[str, Any] = {}
    runs = [engine.simulate(s, lib) for _ in range(repeat)]
    out["sim_loop_ms"] = 1e3 * statistics.median(r.loop_seconds for r in runs)
    out |= runtime_vs_harness(s, lib, repeat)
    out["sim_steps_per_s"] = s.n_steps / (out["sim_loop_ms"] / 1e3)
    out["sim_variant_selected"] = build.select_variant(s.params())
    out |= bench_loops(s, lib, repeat)
    t0 = time.perf_counter()
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "ssmr_codegen.simulate",
            "--out",
            tempfile.mkdtemp(prefix="ssmr-bench-"),
        ],
        capture_output=True,
        text=True,
    )
    out["simulate_command_s"] = time.perf_counter() - t0 if proc.returncode == 0 else float("nan")

    # the slow alternatives run over the first `horizon` seconds and are scaled to 50 s
    short = config.load("paper", [f"simulation.T={horizon}"])
    W = config.rk4_exogenous(short)
    p, h = short.params(), short.simulation.dt
    model = bench_models.closed_loop(p)

    def numpy_loop() -> None:
        x = short.initial_state()
        for k in range(short.n_steps):
            x = bench_models.rk4_step(model, x, W[:, 3 * k : 3 * k + 3], h, p)

    scale = s.simulation.T / horizon
    out["numpy_loop_ms"] = 1e3 * scale * median_time(numpy_loop, max(1, repeat // 2))
    out["speedup_vs_numpy"] = out["numpy_loop_ms"] / out["sim_loop_ms"]

    from scipy.integrate import solve_ivp

    def rhs(t: float, x: np.ndarray) -> np.ndarray:
        return model(x, config.exogenous(short, np.array([t]))[:, 0], p)

    t0 = time.perf_counter()
    sol = solve_ivp(rhs, (0.0, horizon), short.initial_state(), method="RK45", rtol=1e-6, atol=1e-9)
    elapsed = time.perf_counter() - t0
    out["solve_ivp_ms"] = 1e3 * scale * elapsed
    out["solve_ivp_nfev_over_horizon"] = int(sol.nfev)
    out["solve_ivp_success"] = bool(sol.success)
    out["speedup_vs_solve_ivp"] = out["solve_ivp_ms"] / out["sim_loop_ms"]
    out["slow_alternatives_horizon_s"] = horizon
    return out


def bench_loops(s: config.Scenario, lib: build.Library, repeat: int) -> dict[str, Any]:
    """The C loops of both variants from Python, and the Numba and JAX rows (skipped with a
    message when the bench extra is missing), interleaved run by run so that load from
    other processes hits every row alike."""
    from ssmr_codegen import bench_baselines as bl

    out: dict[str, Any] = {}
    W, p, x0, h = config.rk4_exogenous(s), s.params(), s.initial_state(), s.simulation.dt

    def c_loop(variant: str) -> Callable[[], tuple[np.ndarray, float]]:
        # the loop alone, as the engine times it
        return lambda: (lambda r: (r[0], r[2]))(runtime_demo(s, lib, variant, W))

    def stream(variant: str) -> Callable[[], tuple[np.ndarray, float]]:
        return lambda: streaming_demo(s, lib, variant, W)

    def timed(run: Callable[[], np.ndarray]) -> Callable[[], tuple[np.ndarray, float]]:
        def go() -> tuple[np.ndarray, float]:
            t0 = time.perf_counter()
            X = run()
            return X, time.perf_counter() - t0

        return go

    def engine_loop(variant: str) -> Callable[[], tuple[np.ndarray, float]]:
        # the runtime as it runs a scenario: engine.run, the checked C loop into its reused
        # block buffers (its own schedule sampling is not in loop_seconds)
        def go() -> tuple[np.ndarray, float]:
            info = engine.run(s, lib, lambda b: None, variant=variant)
            return info.final_state, info.loop_seconds

        return go

    runners = {v: c_loop(v) for v in build.VARIANTS}
    for name, make in (("numba", bl.numba_runner), ("jax", bl.jax_runner)):
        try:
            compile_s, run = make(x0, W, h, p)
        except ImportError as exc:
            print(f"bench: skipping the {name} row ({exc}); install the bench extra")
            continue
        out[f"{name}_compile_s"] = compile_s
        runners[name] = timed(run)
    for v in build.VARIANTS:
        runners[v + "_stream"] = stream(v)
        runners[v + "_engine"] = engine_loop(v)
    times: dict[str, list[float]] = {k: [] for k in runners}
    results: dict[str, np.ndarray] = {}
    for _ in range(max(repeat, 5)):
        for k, go in runners.items():
            results[k], seconds = go()
            times[k].append(seconds)
    for v in build.VARIANTS:
        out[f"sim_loop_{v}_stream_ms"] = 1e3 * statistics.median(times[v + "_stream"])
        final = results[v + "_stream"]
        assert np.array_equal(final, results[v][:, -1]), "streaming loop differs"
        assert np.array_equal(results[v + "_engine"], results[v][:, -1]), "engine differs"
        # sim_loop_ms is the engine's loop as shipped; these are the same forced onto each
        # variant. The fresh-array rows write the whole run into new arrays (page faults).
        out[f"sim_loop_{v}_ms"] = 1e3 * statistics.median(times[v + "_engine"])
        out[f"sim_loop_{v}_fresh_ms"] = 1e3 * statistics.median(times[v])
    Xg, Xf = results["generic"], results["fast"]
    out["fast_vs_generic_position_m"] = float(np.abs(Xg[0:2] - Xf[0:2]).max())
    want = bl.final_position_error(Xf)
    out["compiled_final_position_error_m"] = want
    for name in ("numba", "jax"):
        if name in runners:
            got = bl.final_position_error(results[name])
            out[f"{name}_ms"] = 1e3 * statistics.median(times[name])
            out[f"{name}_final_position_error_m"] = got
            agree = abs(got - want) <= TARGETS["baseline_final_error_agreement_m"]
            out[f"{name}_agrees"] = bool(agree)
    return out


def bench_slip(lib: build.Library, repeat: int) -> dict[str, float]:
    """Per-step cost of the slip plant's closed loop against the constrained plant's, the
    same 10 s of the paper scenario from a start on the reference (from the paper's start
    the paper's law diverges on the slip plant), engine.run's loop time, interleaved."""
    base = ["initial.q=[0, 0, 0]", "simulation.T=10"]
    slip = [*base, 'plant.model="slip"']
    runs = {
        "constrained_generic": (config.load("paper", base), "generic"),
        "constrained_fast": (config.load("paper", base), "fast"),
    }
    for tyre in ("ellipse", "pacejka"):
        s = config.load("paper", [*slip, f'plant.tyre="{tyre}"'])
        runs |= {f"slip_{tyre}_generic": (s, "generic"), f"slip_{tyre}_fast": (s, "fast")}
    times: dict[str, list[float]] = {k: [] for k in runs}
    for _ in range(max(repeat, 5)):
        for k, (scenario, variant) in runs.items():
            info = engine.run(scenario, lib, lambda b: None, variant=variant)
            times[k].append(info.loop_seconds / scenario.n_steps)
    out = {f"{k}_step_ns": 1e9 * statistics.median(v) for k, v in times.items()}
    for tyre in ("ellipse", "pacejka"):
        for v in ("generic", "fast"):
            out[f"slip_{tyre}_vs_{v}"] = (
                out[f"slip_{tyre}_{v}_step_ns"] / out[f"constrained_{v}_step_ns"]
            )
    return out


def bench_generate(repeat: int) -> dict[str, float]:
    py = sys.executable
    noop = median_time(
        lambda: subprocess.run(
            [py, "-m", "ssmr_codegen.generate"], check=True, capture_output=True
        ),
        repeat,
    )

    def clean() -> None:
        with tempfile.TemporaryDirectory() as tmp:
            subprocess.run(
                [py, "-m", "ssmr_codegen.generate", "--out", tmp], check=True, capture_output=True
            )

    return {"generate_noop_s": noop, "generate_clean_s": median_time(clean, max(1, repeat // 2))}


#: the table row that shows each target (its label up to a parenthesis)
_ROW_TARGET = {
    "controller, compiled C (C harness)": "controller_c_ns",
    "controller, C from Python (copies)": "controller_python_us",
    "50 s scenario, compiled runtime loop": "sim_loop_ms",
    "50 s scenario, NumPy RK4 loop*": "speedup_vs_numpy",
    "python -m ssmr_codegen.simulate": "simulate_command_s",
    "make generate, nothing changed": "generate_noop_s",
    "make generate, from clean": "generate_clean_s",
}


def table(results: dict[str, Any]) -> str:
    r = results
    rows = [
        ("controller, compiled C (C harness)", f"{r['controller_c_ns']:.0f} ns", "<= 100 ns", 1.0),
        (
            "controller, fast variant (C harness)",
            f"{r['controller_c_fast_ns']:.0f} ns",
            "<= 100 ns",
            r["controller_c_fast_ns"] / r["controller_c_ns"],
        ),
        (
            "controller, C from Python (copies)",
            f"{r['controller_python_us']:.2f} us",
            "<= 5 us",
            r["controller_python_us"] * 1e3 / r["controller_c_ns"],
        ),
        (
            "controller, C from Python (prealloc)",
            f"{r['controller_python_prealloc_us']:.2f} us",
            "<= 5 us",
            r["controller_python_prealloc_us"] * 1e3 / r["controller_c_ns"],
        ),
        (
            "controller, CasADi interpreted",
            f"{r['controller_casadi_us']:.1f} us",
            "",
            r["controller_casadi_us"] * 1e3 / r["controller_c_ns"],
        ),
        (
            "controller, sympy.lambdify",
            f"{r['controller_lambdify_us']:.1f} us",
            "",
            r["controller_lambdify_us"] * 1e3 / r["controller_c_ns"],
        ),
        ("50 s scenario, compiled runtime loop", f"{r['sim_loop_ms']:.1f} ms", "<= 50 ms", 1.0),
        (
            "50 s, runtime loop forced to fast",
            f"{r['sim_loop_fast_ms']:.1f} ms",
            "",
            r["sim_loop_fast_ms"] / r["sim_loop_ms"],
        ),
        (
            "50 s, runtime loop forced to generic",
            f"{r['sim_loop_generic_ms']:.1f} ms",
            "",
            r["sim_loop_generic_ms"] / r["sim_loop_ms"],
        ),
        (
            "50 s, fast C loop, fresh arrays",
            f"{r['sim_loop_fast_fresh_ms']:.1f} ms",
            "",
            r["sim_loop_fast_fresh_ms"] / r["sim_loop_ms"],
        ),
        (
            "50 s, generic C loop, fresh arrays",
            f"{r['sim_loop_generic_fresh_ms']:.1f} ms",
            "",
            r["sim_loop_generic_fresh_ms"] / r["sim_loop_ms"],
        ),
        (
            "50 s, fast C loop, reused buffer",
            f"{r['sim_loop_fast_stream_ms']:.1f} ms",
            "",
            r["sim_loop_fast_stream_ms"] / r["sim_loop_ms"],
        ),
        (
            "50 s, generic C loop, reused buffer",
            f"{r['sim_loop_generic_stream_ms']:.1f} ms",
            "",
            r["sim_loop_generic_stream_ms"] / r["sim_loop_ms"],
        ),
        (
            "50 s scenario, C harness loop",
            f"{r['harness_sim_50s_ms']:.1f} ms",
            "",
            r["harness_sim_50s_ms"] / r["sim_loop_ms"],
        ),
        (
            "50 s scenario, C harness loop, fast",
            f"{r['harness_sim_50s_fast_ms']:.1f} ms",
            "",
            r["harness_sim_50s_fast_ms"] / r["sim_loop_ms"],
        ),
        *[
            (
                f"50 s scenario, {name} ({r[key + '_compile_s']:.1f} s compile)",
                f"{r[key + '_ms']:.1f} ms",
                "",
                r[key + "_ms"] / r["sim_loop_ms"],
            )
            for name, key in (("Numba @njit", "numba"), ("JAX jit+scan", "jax"))
            if key + "_ms" in r
        ],
        (
            "50 s scenario, lambdified RK4 loop in Python*",
            f"{r['numpy_loop_ms'] / 1e3:.1f} s",
            ">= 300x slower",
            r["speedup_vs_numpy"],
        ),
        (
            "50 s scenario, solve_ivp RK45*",
            f"{r['solve_ivp_ms'] / 1e3:.1f} s",
            "",
            r["speedup_vs_solve_ivp"],
        ),
        (
            "python -m ssmr_codegen.simulate",
            f"{r['simulate_command_s']:.2f} s",
            "<= 1 s",
            float("nan"),
        ),
        *[
            (
                f"slip plant ({tyre}), {ref} controller, per RK4 step",
                f"{r[f'slip_{tyre}_{ref}_step_ns']:.0f} ns",
                "<= 2x constrained",
                r[f"slip_{tyre}_vs_{ref}"],
            )
            for tyre in ("ellipse", "pacejka")
            for ref in ("generic", "fast")
            if f"slip_{tyre}_{ref}_step_ns" in r
        ],
        ("make generate, nothing changed", f"{r['generate_noop_s']:.2f} s", "<= 1 s", float("nan")),
        ("make generate, from clean", f"{r['generate_clean_s']:.1f} s", "<= 20 s", float("nan")),
    ]
    status = {t.key: t.status for t in bench_targets.targets(r)}
    lines = [f"{'what':<40} {'median':>12} {'target':>15} {'x compiled':>11}  status", "-" * 88]
    for what, val, target, ratio in rows:
        rs = "" if ratio != ratio else f"{ratio:.1f}"
        key = _ROW_TARGET.get(what.split(" (")[0])
        mark = status.get(key, "") if target and key else ""
        lines.append(f"{what:<40} {val:>12} {target:>15} {rs:>11}  {mark}".rstrip())
    lines.append(
        f"* measured over the first {r['slow_alternatives_horizon_s']:g} s and scaled to 50 s"
    )
    if "controller_instructions" in r:
        lines.append(
            f"instructions (callgrind, repeatable): {r['controller_instructions']:.0f} per"
            f" controller call, {r['rk4_step_instructions']:.0f} per closed-loop RK4 step"
            " (generic; targets -, 8000)"
        )
        lines.append(
            f"  fast variant: {r['controller_instructions_fast']:.0f} per controller call,"
            f" {r['rk4_step_instructions_fast']:.0f} per RK4 step (targets 900, 4000)"
        )
    lines.append(
        f"the engine runs the {r['sim_variant_selected']} variant for this scenario; fast vs"
        f" generic position over 50 s: {r['fast_vs_generic_position_m']:.2g} m (target 1e-9)"
    )
    if "runtime_loop_vs_harness" in r:
        lines.append(
            f"Python runtime loop / C harness loop, {r['runtime_loop_variant']} variant,"
            f" interleaved: {r['runtime_loop_interleaved_ms']:.1f} /"
            f" {r['harness_loop_interleaved_ms']:.1f} ms ="
            f" {r['runtime_loop_vs_harness']:.2f} (target <= 1.1)"
        )
    from ssmr_codegen.bench_system import table_lines

    lines += table_lines(r)
    if "numba_ms" in r:
        fast, gen, nb = r["sim_loop_fast_ms"], r["sim_loop_generic_ms"], r["numba_ms"]
        lines.append(
            f"vs Numba: fast runtime loop {nb / fast:.2f}x faster (target >= 1.3x), generic"
            f" {gen / nb:.2f}x Numba's time (target <= 1.5x); runtime loop as shipped"
            f" {r['sim_loop_ms'] / nb:.2f}x Numba's time"
        )
        fs, gs = r["sim_loop_fast_stream_ms"], r["sim_loop_generic_stream_ms"]
        lines.append(
            f"  (runtime loops: engine.run, checked C loop, reused buffers) plain C loop into a"
            f" reused chunk buffer: fast {nb / fs:.2f}x faster, generic {gs / nb:.2f}x Numba's"
            f" time; into fresh arrays: fast {nb / r['sim_loop_fast_fresh_ms']:.2f}x faster,"
            f" generic {r['sim_loop_generic_fresh_ms'] / nb:.2f}x"
        )
    if "paper_realistic_vs_paper" in r:
        lines.append(
            f"paper_realistic (sampled, 200 Hz) {r['paper_realistic_command_no_plots_s']:.2f} s"
            f" vs paper {r['paper_command_no_plots_s']:.2f} s (simulate --no-plots):"
            f" {r['paper_realistic_vs_paper']:.2f}x (target <= 1.5x)"
        )
    for key in ("numba", "jax"):
        if key + "_ms" in r:
            lines.append(
                f"{key} final position error {r[key + '_final_position_error_m']:.9g} m vs"
                f" compiled {r['compiled_final_position_error_m']:.9g} m:"
                f" {'agrees' if r[key + '_agrees'] else 'DISAGREES'} (1e-6 m)"
            )
    lines += ["", *bench_targets.table_lines(r)]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog=cli.prog("python -m ssmr_codegen.bench"), description=__doc__)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument(
        "--horizon", type=float, default=2.0, help="seconds simulated by the slow baselines"
    )
    ap.add_argument("--out", type=Path, default=REPO / "bench.json")
    ap.add_argument(
        "--quick", action="store_true", help="skip the whole-command, memory and Monte Carlo rows"
    )
    args = ap.parse_args(argv)
    if not paths.is_checkout():
        # the rows time `make generate` in the source tree and the firmware builds of its
        # dist/ folder, which an installed wheel does not have
        print(
            "error: the benchmarks run from a clone of the source repository (`make bench`), "
            "whose code generation and firmware builds they time",
            file=sys.stderr,
        )
        return 2
    lib = build.load()
    s = config.load("paper")
    results: dict[str, Any] = {}
    results |= bench_controller(s, lib, args.repeat)
    results |= bench_simulation(s, lib, args.repeat, args.horizon)
    results |= bench_slip(lib, args.repeat)
    results |= bench_generate(max(3, args.repeat // 2))
    if not args.quick:
        from ssmr_codegen import bench_system

        results |= bench_system.bench_command(3)
        results |= bench_system.bench_sampled(3)
        from ssmr_codegen.report import outputs

        long_run = config.load("paper", ["simulation.T=3600"])
        size = sum(outputs.estimate_bytes(long_run).values())
        print(
            f"note: the memory row simulates 3600 s and writes up to {size / 2**30:.1f} GB of "
            f"temporary files under {tempfile.gettempdir()} (removed afterwards)",
            file=sys.stderr,
            flush=True,
        )
        results |= bench_system.bench_mujoco(3)
        results |= bench_system.bench_memory()
        from ssmr_codegen import bench_baselines

        results |= bench_system.bench_montecarlo(peer=bench_baselines.bench_numba_batch)
        results |= bench_system.bench_firmware()
        if importlib.util.find_spec("cma") is not None:  # the tune extra
            from ssmr_codegen import tune

            results |= tune.bench()
    results["targets"] = TARGETS
    # the measurements first: a table that cannot be drawn must not lose them
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(table(results))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
