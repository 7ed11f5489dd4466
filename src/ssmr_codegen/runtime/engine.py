"""The closed-loop simulation: a thin loop over the compiled multi-step function.

Stage 6 of the pipeline. No SymPy, no CasADi: the schedules are sampled with NumPy at the
RK4 stage times, block by block, and C is called once per chunk of ``layout.CHUNK_STEPS``
steps into reused buffers. Each chunk is handed to the caller as a :class:`Block` and then
overwritten, so nothing proportional to the run length stays in memory: consumers (metrics,
file writers, figure decimators) keep what they need. :func:`simulate` is the in-memory
convenience for short runs and tests.
"""

from __future__ import annotations

import contextlib
import ctypes
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ssmr_codegen import build, layout
from ssmr_codegen.controllers import DECLARATIONS
from ssmr_codegen.plants import DECLARATIONS as PLANTS
from ssmr_codegen.plants import PlantDeclaration
from ssmr_codegen.runtime.config import (
    SAMPLE_BLOCK_STEPS,
    Scenario,
    exogenous,
    exogenous_blocks,
)
from ssmr_codegen.spec import Spec

#: |signal| above which a run is stopped as diverged (units of the signal)
SANE_BOUNDS = layout.DIVERGENCE_BOUNDS


class SimulationFaultError(RuntimeError):
    """The run became non-finite or left sane bounds.

    ``at_start`` is True when the loop was not finite within the first step: the inputs,
    not the dynamics, are then to blame.
    """

    def __init__(self, t: float, signal: str, value: float, reason: str, at_start: bool) -> None:
        self.t, self.signal, self.value, self.at_start = t, signal, value, at_start
        super().__init__(f"simulation stopped at t = {t:.4f} s: {signal} = {value:g} ({reason})")


@dataclass
class Block:
    """Samples k0 .. k0 + m - 1 of a run, at t_k = k dt.

    t : (m,); x : (m, nx) states (layout.STATE); y : (m, ny) signals (layout.SIGNALS);
    w : (m, 10) exogenous inputs (layout.EXOGENOUS). The arrays are views of buffers that
    the next block overwrites: copy what you keep.
    """

    k0: int
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    w: np.ndarray
    #: sampled mode: (m, len(EXTRA)) rows of :data:`EXTRA`; None in continuous mode,
    #: where the command is the applied torque and the measurement the true state
    z: np.ndarray | None = None
    #: a plug-in plant's own rows (m, len(plant_names)), e.g. MuJoCo's tilt and loads
    plant: np.ndarray | None = None
    plant_names: tuple[str, ...] = ()

    def state(self, name: str) -> np.ndarray:
        return self.x[:, layout.STATE.index(name)]

    def signal(self, name: str) -> np.ndarray:
        if self.plant is not None and name in self.plant_names:
            return self.plant[:, self.plant_names.index(name)]
        if name in EXTRA:
            if self.z is not None:
                return self.z[:, EXTRA.index(name)]
            if name in _IDEAL:
                src = _IDEAL[name]
                return self.state(src) if src in layout.STATE else self.signal(src)
            return np.zeros(self.t.size)
        return self.y[:, layout.SIGNALS.index(name)]

    def exogenous(self, name: str) -> np.ndarray:
        return self.w[:, layout.EXOGENOUS.index(name)]


#: the extra signals of sampled mode (layout.SAMPLED_EXTRA)
EXTRA = layout.SAMPLED_EXTRA
#: what each extra signal equals in continuous mode (status and saturated are 0)
_IDEAL = {
    "tau_cmd_left": "tau_left", "tau_cmd_right": "tau_right",
    "tau_held_left": "tau_left", "tau_held_right": "tau_right",
    "X_meas": "X", "Y_meas": "Y", "theta_meas": "theta", "v_meas": "v", "omega_meas": "omega",
}  # fmt: skip


@dataclass
class RunInfo:
    """What a streamed run reports besides its blocks (times in s)."""

    n_steps: int
    final_state: np.ndarray
    loop_seconds: float
    timings: dict[str, float] = field(default_factory=dict)
    variant: str = "generic"  # the generated code that ran
    #: sampled mode: control rate, counts of limited and rejected periods, seed
    sampled: dict[str, Any] | None = None
    #: a plug-in plant's own summary (plants/), e.g. MuJoCo's tilt, loads, emergent X_ICR
    plant: dict[str, Any] | None = None


@dataclass
class Result:
    """Time series of one run, sampled at t_k = k dt, k = 0..N.

    x : (N+1, nx) states (layout.STATE); y : (N+1, 19) signals (layout.SIGNALS);
    w : (N+1, 10) exogenous inputs at t_k (layout.EXOGENOUS).
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    w: np.ndarray
    loop_seconds: float
    timings: dict[str, float] = field(default_factory=dict)
    z: np.ndarray | None = None  # sampled mode: (N+1, len(EXTRA)) rows of EXTRA
    sampled: dict[str, Any] | None = None  # sampled mode: RunInfo.sampled
    plant: np.ndarray | None = None  # a plug-in plant's rows (N+1, len(plant_names))
    plant_names: tuple[str, ...] = ()

    def state(self, name: str) -> np.ndarray:
        return self.x[:, layout.STATE.index(name)]

    def signal(self, name: str) -> np.ndarray:
        return Block(
            0, self.t, self.x, self.y, self.w, self.z, self.plant, self.plant_names
        ).signal(name)

    def exogenous(self, name: str) -> np.ndarray:
        return self.w[:, layout.EXOGENOUS.index(name)]

    def blocks(self, size: int = SAMPLE_BLOCK_STEPS) -> list[Block]:
        """The run as consecutive blocks, as :func:`run` hands them out (the last sample alone,
        like the final block of a run), so streamed sums add in the same order."""
        n = self.t.size - 1
        return [
            Block(k, self.t[k:e], self.x[k:e], self.y[k:e], self.w[k:e])
            for k in range(0, n, size)
            for e in [min(k + size, n)]
        ] + [Block(n, self.t[n:], self.x[n:], self.y[n:], self.w[n:])]


_BOUNDED: dict[tuple[str, ...], tuple[np.ndarray, np.ndarray]] = {
    names: (
        np.array([names.index(k) for k in SANE_BOUNDS if k in names], dtype=int),
        np.array([SANE_BOUNDS[k] for k in SANE_BOUNDS if k in names]),
    )
    for names in (layout.STATE, layout.SIGNALS)
}


def _check(block_x: np.ndarray, block_y: np.ndarray, t0: float, h: float) -> None:
    """Raise SimulationFaultError at the earliest non-finite or out-of-bounds sample.

    block_x[:, k] is the state at t0 + (k + 1) h; block_y[:, k] the signals at t0 + k h.
    The earliest time wins, so a bound violation is reported before the NaN it leads to.
    """
    first: tuple[float, int, str, float, str] | None = None
    # states first at equal times: a state out of bounds is the cause of its signals
    for order, (block, names, offset) in enumerate(
        ((block_x, layout.STATE, 1), (block_y, layout.SIGNALS, 0))
    ):
        rows, bounds = _BOUNDED[names]
        peak = np.abs(block[rows]).max(axis=1)
        # NaN fails every comparison, so one sum-and-compare catches it along with inf
        if np.all(peak <= bounds) and np.isfinite(block.sum()):
            continue
        bad = ~np.isfinite(block)
        with np.errstate(invalid="ignore"):
            bad[rows] |= np.abs(block[rows]) > bounds[:, None]
        k = int(np.argmax(bad.any(axis=0)))
        column = block[:, k]
        # at that instant, name a finite value out of bounds before a non-finite one
        over = [
            i
            for i, b in zip(rows, bounds, strict=True)
            if np.isfinite(column[i]) and abs(column[i]) > b
        ]
        if over:
            i = int(over[0])
            reason = f"|{names[i]}| > {SANE_BOUNDS[names[i]]:g}"
        else:
            i = int(np.argmax(~np.isfinite(column)))
            reason = "not finite"
        when = t0 + (k + offset) * h
        if first is None or (when, order) < (first[0], first[1]):
            first = (when, order, names[i], float(column[i]), reason)
    if first is not None:
        when, _, name, value, reason = first
        # non-finite within the first step: no dynamics had time to diverge, the inputs did it
        at_start = when <= h * (1 + 1e-9) and reason == "not finite"
        raise SimulationFaultError(when, name, value, reason, at_start)


def _exogenous(
    scenario: Scenario, signals: tuple[Iterable[np.ndarray], np.ndarray] | None
) -> tuple[Iterator[np.ndarray], np.ndarray]:
    """The exogenous blocks of a run (given, or sampled from the schedules) and w at t_N."""
    if signals is None:
        blocks: Iterable[np.ndarray] = exogenous_blocks(scenario)
        w_end = exogenous(scenario, np.array([scenario.n_steps * scenario.simulation.dt]))
    else:
        blocks, w_end = signals

    def contiguous() -> Iterator[np.ndarray]:
        for W in blocks:
            # the checked C loop reads a column-major block directly and gathers each step's
            # columns from a row-major one
            if not (W.flags.f_contiguous or W.flags.c_contiguous) or W.dtype != np.float64:
                raise ValueError("exogenous blocks must be contiguous float64 arrays")
            yield W

    return contiguous(), np.ascontiguousarray(w_end, dtype=float)


_BUFFERS = threading.local()


@contextlib.contextmanager
def _buffers(steps: int) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """X (nx, steps + 1) and Y (19, steps), column-major, for the blocks of one run.

    Kept per thread and reused by the next run of the same block length: a batch of runs
    then neither allocates nor takes page faults on fresh memory inside the timed C loop
    (about 650 faults, 0.5 ms, per 50 s run otherwise). The blocks a run hands out are views
    of them, valid until the next block, as documented. A run started from inside another
    run's callback gets buffers of its own.
    """
    if getattr(_BUFFERS, "busy", False):  # a run inside another run's callback
        yield _new_buffers(steps)
        return
    cached = getattr(_BUFFERS, "xy", None)
    if cached is None or cached[0].shape[1] != steps + 1:
        cached = _BUFFERS.xy = _new_buffers(steps)
    _BUFFERS.busy = True
    try:
        yield cached
    finally:
        _BUFFERS.busy = False


def _new_buffers(steps: int) -> tuple[np.ndarray, np.ndarray]:
    X = np.empty((len(layout.STATE), steps + 1), order="F")
    Y = np.empty((len(layout.SIGNALS), steps), order="F")
    X.fill(0.0)  # touch every page now, outside the loop
    Y.fill(0.0)
    return X, Y


def run(
    scenario: Scenario,
    lib: build.Library,
    on_block: Callable[[Block], None],
    on_progress: Callable[[int, int], None] | None = None,
    signals: tuple[Iterable[np.ndarray], np.ndarray] | None = None,
    variant: str | None = None,
) -> RunInfo:
    """Run the scenario, handing blocks of samples to ``on_block`` in time order.

    Samples k = 0..N arrive exactly once, in blocks of up to ``SAMPLE_BLOCK_STEPS``; the
    last block holds t_N alone (its signals are evaluated at the final state).
    ``on_progress(steps_done, n_steps)`` is called after each block. ``signals`` gives the
    sampled exogenous inputs explicitly, as (blocks of rk4_exogenous covering the run, w at
    t_N (10, 1)); by default they are sampled from the scenario's schedules. ``variant``
    forces the "generic" or "fast" generated code; by default the fast variant runs whenever
    the scenario's options and exponents are those it is specialised to
    (:func:`build.select_variant`). A baseline law (``[controller] type``) always runs its
    own set (variant = the law's name). Raises SimulationFaultError if the run diverges.
    ``[simulation] control = "sampled"`` runs :func:`run_sampled` instead.
    """
    # a plug-in plant with a runner of its own (plants/): imported here, it builds on this
    # module; a plant without one (the paper's) runs in the loops below
    plant = _plant(scenario)
    if plant.runner is not None:
        import importlib

        module = importlib.import_module(plant.runner)
        info: RunInfo = module.run(scenario, lib, on_block, on_progress, signals, variant)
        return info
    if Spec.of(scenario).options.sampled:
        return run_sampled(scenario, lib, on_block, on_progress, signals, variant)
    h = scenario.simulation.dt
    n = scenario.n_steps
    nx = len(layout.STATE)
    law = scenario.controller.type
    if law in layout.LAW_GAINS_BLOCKS:  # a baseline: its own generated set and a longer p
        if variant not in (None, law):
            raise ValueError(f"variant {variant!r} does not implement the law {law!r}")
        p, variant = scenario.law_params(), law
    else:
        p = scenario.params()
        variant = variant or build.select_variant(p)
    loop, closed_loop = lib.chunk_function(variant), lib.closed_loop_function(variant)
    hh = np.array([h])
    w_blocks, w_end = _exogenous(scenario, signals)
    # reused buffers, one block long: column 0 of X is the state at the start of the block
    with _buffers(min(SAMPLE_BLOCK_STEPS, n)) as (X, Y):
        X[:, 0] = scenario.initial_state()
        sampling = looping = 0.0
        k = 0
        t_start = time.perf_counter()
        for W in w_blocks:
            t_loop = time.perf_counter()
            sampling += t_loop - t_start
            steps = W.shape[1] // 3
            # one C call per block: the generated loop runs all its steps and tests each one
            # against the divergence bounds as it goes, stopping at the first that fails
            bad = loop.call_checked(
                [X[:, 0].ctypes.data, W.ctypes.data, hh.ctypes.data, p.ctypes.data],
                [X[:, 1 : 1 + steps].ctypes.data, Y[:, 0:steps].ctypes.data],
                steps,
                0 if W.flags.f_contiguous else W.shape[1],
            )
            if bad:
                # word the fault from the columns written: the earliest violation is among them
                _check(X[:, 1 : 1 + bad], Y[:, 0:bad], k * h, h)
                raise AssertionError(
                    f"{loop.name}_checked flagged step {k + bad - 1}, _check did not"
                )
            looping += time.perf_counter() - t_loop
            on_block(Block(k, np.arange(k, k + steps) * h, X[:, 0:steps].T, Y[:, 0:steps].T,
                           W[:, 0 : 3 * steps : 3].T))  # fmt: skip
            X[:, 0] = X[:, steps]
            k += steps
            t_start = time.perf_counter()
            if on_progress is not None:
                on_progress(k, n)
        if k != n:
            raise ValueError(f"the exogenous blocks cover {k} of {n} steps")
        # signals at the final time, from the final state
        x_dot_end = np.empty(nx)  # kept referenced while C writes into it
        closed_loop.call_pointers(
            [X[:, 0].ctypes.data, w_end.ctypes.data, p.ctypes.data],
            [x_dot_end.ctypes.data, Y[:, 0].ctypes.data],
        )
        # the state was checked with its block; the signals are those at t_N = n h
        _check(X[:, 0:1], Y[:, 0:1], n * h, h)
        final = X[:, 0].copy()
        on_block(Block(n, np.array([n * h]), X[:, 0:1].T, Y[:, 0:1].T, w_end.reshape(1, -1)))
        timings = {"sample_schedules_s": sampling, "loop_s": looping}
        return RunInfo(n, final, looping, timings, variant)


def period_steps(scenario: Scenario) -> int:
    """Plant steps dt per control period (sampled mode; the config checked it is whole)."""
    return Spec.of(scenario).period_steps


def sampled_settings(scenario: Scenario, variant: str) -> np.ndarray:
    """The settings vector of ssmr_sampled_init (layout.SAMPLED_SETTINGS)."""
    return np.array(layout.sampled_settings(scenario, period_steps(scenario), variant == "fast"))


def _bind_sampled(lib: build.Library, stem: str) -> tuple[Any, Any, Any, Any]:
    """The exported functions of a law's sampled loop (generated/<stem>.c, names <stem>_*)."""
    ptr = ctypes.c_void_p
    init = lib.c_function(f"{stem}_init")
    init.restype, init.argtypes = ctypes.c_int, [ptr] * 4
    loop = lib.c_function(f"{stem}_loop")
    loop.restype = ctypes.c_int
    loop.argtypes = [ptr] * 5 + [ctypes.c_long] + [ptr] * 3
    size = lib.c_function(f"{stem}_ctx_bytes")
    size.restype, size.argtypes = ctypes.c_long, []
    counters = lib.c_function(f"{stem}_counters")
    counters.restype, counters.argtypes = None, [ptr, ptr]
    return init, loop, size, counters


def _instants(k: int, steps: int, m: int) -> int:
    """How many control instants k' = 0, m, 2m, ... fall in [k, k + steps)."""
    return -(-(k + steps) // m) - (-(-k // m))


def block_noise(rng: np.random.Generator, k: int, steps: int, m: int) -> np.ndarray:
    """The standard normals of the control instants in [k, k + steps): (count,
    NOISE_PER_INSTANT), drawn from ``rng`` in time order (one row at least, drawn and unused
    when the block holds no instant)."""
    count = _instants(k, steps, m)
    return np.ascontiguousarray(rng.standard_normal((max(count, 1), layout.NOISE_PER_INSTANT)))


def sampled_noise(scenario: Scenario, block: int = SAMPLE_BLOCK_STEPS) -> np.ndarray:
    """(instants, NOISE_PER_INSTANT): the standard normals :func:`run_sampled` hands its
    sensor model at each control instant of the run, in order, when the exogenous blocks
    are the schedules' own (``block`` steps each, as ``simulate`` samples them): the same
    seed and the same draws, so the firmware example can tabulate them."""
    n, m = scenario.n_steps, period_steps(scenario)
    rng = np.random.default_rng(scenario.sensor.seed)
    rows = []
    for k in range(0, n, block):
        steps = min(block, n - k)
        rows.append(block_noise(rng, k, steps, m)[: _instants(k, steps, m)])
    return np.concatenate(rows) if rows else np.zeros((0, layout.NOISE_PER_INSTANT))


def run_sampled(
    scenario: Scenario,
    lib: build.Library,
    on_block: Callable[[Block], None],
    on_progress: Callable[[int, int], None] | None = None,
    signals: tuple[Iterable[np.ndarray], np.ndarray] | None = None,
    variant: str | None = None,
) -> RunInfo:
    """The sampled-data run: :func:`run`'s interface, blocks with ``z`` (:data:`EXTRA`).

    One C call per block (the law's generated/ssmr_sampled*.c, its declaration's
    ``firmware`` stem): every control period the sensor model, the delay and the law's
    firmware ``ssmr_step``; the torque held (and lagged) over RK4 steps of dt. The noise is
    drawn here with NumPy from ``[sensor] seed`` (5 standard normals per control instant,
    in time order, so the sequence does not depend on the blocks). A baseline records its
    signals with its own closed loop (variant = the law's name) and takes its longer p.
    """
    h = scenario.simulation.dt
    n = scenario.n_steps
    m = period_steps(scenario)
    nx, ny, nz = len(layout.STATE), len(layout.SIGNALS), len(EXTRA)
    law = scenario.controller.type
    stem = DECLARATIONS[law].firmware
    if not stem:
        raise ValueError(f"the law {law!r} has no firmware step for sampled mode")
    if law in layout.LAW_GAINS_BLOCKS:
        if variant not in (None, law):
            raise ValueError(f"variant {variant!r} does not implement the law {law!r}")
        p, variant = scenario.law_params(), law
    else:
        p = scenario.params()
        variant = variant or build.select_variant(p)
    init, loop, size, counters = _bind_sampled(lib, stem)
    closed_loop = lib.closed_loop_function(variant)
    ctx = ctypes.create_string_buffer(int(size()))
    settings = sampled_settings(scenario, variant)
    x = np.ascontiguousarray(scenario.initial_state(), dtype=float)
    xc0 = x[layout.XC].copy()
    if init(ctx, p.ctypes.data, settings.ctypes.data, xc0.ctypes.data) != 0:
        raise ValueError("ssmr_sampled_init refused the settings")
    rng = np.random.default_rng(scenario.sensor.seed)
    w_blocks, w_end = _exogenous(scenario, signals)
    bs = min(SAMPLE_BLOCK_STEPS, n)
    X = np.zeros((nx, bs + 1), order="F")
    Y = np.zeros((ny, bs), order="F")
    Z = np.zeros((nz, bs), order="F")
    sampling = looping = 0.0
    k = 0
    t_start = time.perf_counter()
    for W in w_blocks:
        # the sampled loop reads W column-major only (unlike the checked loop, which takes a
        # stride): a row-major block, as a Monte Carlo study's are, is copied, not misread
        W = np.asfortranarray(W)
        steps = W.shape[1] // 3
        noise = block_noise(rng, k, steps, m)
        t_loop = time.perf_counter()
        sampling += t_loop - t_start
        X[:, steps] = 0.0
        loop(ctx, x.ctypes.data, W.ctypes.data, noise.ctypes.data, p.ctypes.data, steps,
             X.ctypes.data, Y.ctypes.data, Z.ctypes.data)  # fmt: skip
        X[:, steps] = x  # the state after the block, as run() keeps it
        _check(X[:, 1 : 1 + steps], Y[:, 0:steps], k * h, h)
        looping += time.perf_counter() - t_loop
        on_block(Block(k, np.arange(k, k + steps) * h, X[:, 0:steps].T, Y[:, 0:steps].T,
                       W[:, 0 : 3 * steps : 3].T, Z[:, 0:steps].T))  # fmt: skip
        k += steps
        t_start = time.perf_counter()
        if on_progress is not None:
            on_progress(k, n)
    if k != n:
        raise ValueError(f"the exogenous blocks cover {k} of {n} steps")
    # the final sample: signals at the final state, the last torque still applied
    last_z = Z[:, (n - 1) % bs].copy() if n else np.zeros(nz)
    tau_app = Y[[layout.SIGNALS.index("tau_left"), layout.SIGNALS.index("tau_right")],
                (n - 1) % bs].copy()  # fmt: skip
    x_dot_end = np.empty(nx)
    X[:, 0] = x
    closed_loop.call_pointers(
        [X[:, 0].ctypes.data, w_end.ctypes.data, p.ctypes.data],
        [x_dot_end.ctypes.data, Y[:, 0].ctypes.data],
    )
    wv = w_end.ravel()
    plant = p[layout.PARAMS_BLOCK.slice(*layout.PLANT_BLOCK.names)]
    acc = lib.plant_dynamics(x[6:8], tau_app, wv[4:6], wv[0:4], p[: len(layout.ROBOT)], plant)
    Y[layout.SIGNALS.index("tau_left"), 0] = tau_app[0]
    Y[layout.SIGNALS.index("tau_right"), 0] = tau_app[1]
    Y[layout.SIGNALS.index("v_dot"), 0] = acc[0][0]
    Y[layout.SIGNALS.index("omega_dot"), 0] = acc[0][1]
    Z[:, 0] = last_z
    _check(X[:, 0:1], Y[:, 0:1], n * h, h)
    final = X[:, 0].copy()
    on_block(Block(n, np.array([n * h]), X[:, 0:1].T, Y[:, 0:1].T, w_end.reshape(1, -1),
                   Z[:, 0:1].T))  # fmt: skip
    c = np.zeros(5, dtype=np.int_)
    counters(ctx, c.ctypes.data)
    periods = int(c[0])
    duty = float(c[3]) / periods if periods else 0.0
    info = {
        "control": "sampled",
        "control_rate_hz": scenario.simulation.control_rate,
        "period_steps": m,
        "control_periods": periods,
        "saturation_duty": duty,
        "saturation_duty_left": float(c[1]) / periods if periods else 0.0,
        "saturation_duty_right": float(c[2]) / periods if periods else 0.0,
        "saturated_all_the_time": periods > 0 and int(c[3]) == periods,
        "rejected_periods": int(c[4]),
        "seed": scenario.sensor.seed,
        "anti_windup": scenario.actuator.anti_windup,
    }
    timings = {"sample_schedules_s": sampling, "loop_s": looping}
    return RunInfo(n, final, looping, timings, variant, info)


def simulate(
    scenario: Scenario, lib: build.Library | None = None, variant: str | None = None
) -> Result:
    """Run the scenario and keep the whole time series in memory (short runs, tests).

    Raises SimulationFaultError if the run diverges.
    """
    lib = lib or build.load()
    n = scenario.n_steps
    x = np.empty((n + 1, len(layout.STATE)))
    y = np.empty((n + 1, len(layout.SIGNALS)))
    w = np.empty((n + 1, len(layout.EXOGENOUS)))

    sampled = Spec.of(scenario).options.sampled or _plant(scenario).sampled
    z = np.empty((n + 1, len(EXTRA))) if sampled else None
    kept: dict[str, Any] = {}

    def keep(b: Block) -> None:
        end = b.k0 + b.t.size
        x[b.k0 : end], y[b.k0 : end], w[b.k0 : end] = b.x, b.y, b.w
        if z is not None and b.z is not None:
            z[b.k0 : end] = b.z
        if b.plant is not None:
            if "rows" not in kept:
                kept["rows"] = np.full((n + 1, len(b.plant_names)), np.nan)
                kept["names"] = b.plant_names
            kept["rows"][b.k0 : end] = b.plant

    info = run(scenario, lib, keep, variant=variant)
    t = np.arange(n + 1) * scenario.simulation.dt
    return Result(t, x, y, w, info.loop_seconds, dict(info.timings), z, info.sampled,
                  kept.get("rows"), kept.get("names", ()))  # fmt: skip


def _plant(scenario: Scenario) -> PlantDeclaration:
    """The declaration of the scenario's ``[plant] model``."""
    return PLANTS[scenario.plant.model]


def lyapunov_block(
    b: Block,
    bounds: np.ndarray,
    alpha: np.ndarray,
    lib: build.Library,
) -> tuple[np.ndarray, np.ndarray]:
    """V and V_dot of (32) at the samples of one block; bounds = [b0, b1] (4,), alpha (2,)."""
    f = lib.lyapunov_map
    m = layout.CHUNK_STEPS
    n = b.t.size
    sig = layout.SIGNALS
    S = b.y[:, [sig.index("S_1"), sig.index("S_2")]]
    S_dot = b.y[:, [sig.index("S_1_dot"), sig.index("S_2_dot")]]
    xc = b.x[:, layout.XC]  # every x_c entry (V reads the b_hat)
    rates = [sig.index(k) for k in ("b0_hat1_dot", "b0_hat2_dot", "b1_hat1_dot", "b1_hat2_dot")]
    xc_dot = np.column_stack([np.zeros((n, 2)), b.y[:, rates]])
    V, V_dot = np.empty(n), np.empty(n)
    out = np.empty((2, m))
    parts = (S, S_dot, xc, xc_dot)
    # one chunk of m samples at a time (the map's width); the tail of the last one is zeros
    ins = [np.zeros((a.shape[1], m), order="F") for a in parts]
    for j in range(0, n, m):
        q = min(m, n - j)
        for buf, a in zip(ins, parts, strict=True):
            buf[:, :q] = a[j : j + q].T
            buf[:, q:] = 0.0
        f.call_pointers(
            [a.ctypes.data for a in ins] + [bounds.ctypes.data, alpha.ctypes.data],
            [out[0].ctypes.data, out[1].ctypes.data],
        )
        V[j : j + q], V_dot[j : j + q] = out[0, :q], out[1, :q]
    return V, V_dot


def lyapunov(
    result: Result,
    b0: np.ndarray,
    b1: np.ndarray,
    alpha: tuple[float, float],
    lib: build.Library | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """V(t) and V_dot(t) of (32) along a kept run, with true bounds b0, b1 (each 2,)."""
    lib = lib or build.load()
    bounds = np.concatenate([b0, b1]).astype(float)
    al = np.asarray(alpha, dtype=float)
    parts = [lyapunov_block(b, bounds, al, lib) for b in result.blocks()]
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
