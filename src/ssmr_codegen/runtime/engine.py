"""The closed-loop simulation: a thin loop over the compiled multi-step function.

Stage 6 of the pipeline. No SymPy, no CasADi: the schedules are sampled with NumPy at the
RK4 stage times, and C is called once per chunk of ``layout.CHUNK_STEPS`` steps, writing
straight into the preallocated result arrays.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ssmr_codegen import build, layout
from ssmr_codegen.runtime.config import Scenario, exogenous, rk4_exogenous

#: |signal| above which a run is stopped as diverged (units of the signal)
SANE_BOUNDS = {
    "X": 1e4,
    "Y": 1e4,
    "X_ref": 1e4,
    "Y_ref": 1e4,
    "v": 100.0,
    "omega": 100.0,
    "tau_left": 1e7,
    "tau_right": 1e7,
}


class SimulationFaultError(RuntimeError):
    """The run became non-finite or left sane bounds."""

    def __init__(self, t: float, signal: str, value: float, reason: str) -> None:
        self.t, self.signal, self.value = t, signal, value
        super().__init__(f"simulation stopped at t = {t:.4f} s: {signal} = {value:g} ({reason})")


@dataclass
class Result:
    """Time series of one run, sampled at t_k = k dt, k = 0..N.

    x : (N+1, 14) states (layout.STATE); y : (N+1, 19) signals (layout.SIGNALS);
    w : (N+1, 10) exogenous inputs at t_k (layout.EXOGENOUS).
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    w: np.ndarray
    loop_seconds: float
    timings: dict[str, float] = field(default_factory=dict)

    def state(self, name: str) -> np.ndarray:
        return self.x[:, layout.STATE.index(name)]

    def signal(self, name: str) -> np.ndarray:
        return self.y[:, layout.SIGNALS.index(name)]


_BOUNDED = {
    names: (
        np.array([names.index(k) for k in SANE_BOUNDS if k in names], dtype=int),
        np.array([SANE_BOUNDS[k] for k in SANE_BOUNDS if k in names]),
    )
    for names in (layout.STATE, layout.SIGNALS)
}


def _check(block_x: np.ndarray, block_y: np.ndarray, t0: float, h: float) -> None:
    """Raise SimulationFaultError at the first non-finite or out-of-bounds sample of a chunk.

    block_x[:, k] is the state at t0 + (k + 1) h; block_y[:, k] the signals at t0 + k h.
    """
    for block, names, offset in ((block_y, layout.SIGNALS, 0), (block_x, layout.STATE, 1)):
        rows, bounds = _BOUNDED[names]
        peak = np.abs(block[rows]).max(axis=1)
        # NaN fails every comparison, so one sum-and-compare catches it along with inf
        if np.all(peak <= bounds) and np.isfinite(block.sum()):
            continue
        finite = np.isfinite(block)
        if not finite.all():
            k, i = np.argwhere(~finite.T)[0]
            raise SimulationFaultError(
                t0 + (k + offset) * h, names[i], float(block[i, k]), "not finite"
            )
        for i, bound in zip(rows, bounds, strict=True):
            over = np.abs(block[i]) > bound
            if over.any():
                k = int(np.argmax(over))
                raise SimulationFaultError(
                    t0 + (k + offset) * h, names[i], float(block[i, k]), f"|{names[i]}| > {bound:g}"
                )


def simulate(scenario: Scenario, lib: build.Library | None = None) -> Result:
    """Run the scenario. Raises SimulationFaultError if the run diverges."""
    lib = lib or build.load()
    chunk, step, closed_loop = lib.sim_chunk, lib.rk4_step, lib.closed_loop
    h = scenario.simulation.dt
    n = scenario.n_steps
    nx, ny = len(layout.STATE), len(layout.SIGNALS)
    t0 = time.perf_counter()
    W = rk4_exogenous(scenario)  # (nw, 3n), Fortran order
    t_sampled = time.perf_counter()
    p = scenario.params()
    hh = np.array([h])
    X = np.empty((nx, n + 1), order="F")  # state at t_0..t_n
    Y = np.empty((ny, n + 1), order="F")  # signals at t_0..t_n
    X[:, 0] = scenario.initial_state()
    m = layout.CHUNK_STEPS
    k = 0
    t_loop = time.perf_counter()
    while k + m <= n:
        x_in = X[:, k]  # a column of an F-ordered array is contiguous
        outs = [X[:, k + 1 : k + 1 + m].ctypes.data, Y[:, k : k + m].ctypes.data]
        ins = [
            x_in.ctypes.data,
            W[:, 3 * k : 3 * (k + m)].ctypes.data,
            hh.ctypes.data,
            p.ctypes.data,
        ]
        chunk.call_pointers(ins, outs)
        _check(X[:, k + 1 : k + 1 + m], Y[:, k : k + m], k * h, h)
        k += m
    while k < n:  # the remainder, one step at a time
        ins = [
            X[:, k].ctypes.data,
            W[:, 3 * k : 3 * k + 3].ctypes.data,
            hh.ctypes.data,
            p.ctypes.data,
        ]
        step.call_pointers(ins, [X[:, k + 1].ctypes.data, Y[:, k].ctypes.data])
        _check(X[:, k + 1 : k + 2], Y[:, k : k + 1], k * h, h)
        k += 1
    loop = time.perf_counter() - t_loop
    # signals at the final time, from the final state
    w_end = exogenous(scenario, np.array([n * h]))
    x_dot_end = np.empty(nx)  # kept referenced while C writes into it
    closed_loop.call_pointers(
        [X[:, n].ctypes.data, w_end.ctypes.data, p.ctypes.data],
        [x_dot_end.ctypes.data, Y[:, n].ctypes.data],
    )
    _check(X[:, n : n + 1], Y[:, n : n + 1], n * h, h)
    t = np.arange(n + 1) * h
    w_t = np.concatenate([W[:, 0::3], w_end], axis=1)
    timings = {"sample_schedules_s": t_sampled - t0, "loop_s": loop}
    return Result(t, X.T, Y.T, w_t.T, loop, timings)


def lyapunov(
    result: Result,
    b0: np.ndarray,
    b1: np.ndarray,
    alpha: tuple[float, float],
    lib: build.Library | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """V(t) and V_dot(t) of (32) along the run, with true bounds b0, b1 (each 2,)."""
    lib = lib or build.load()
    f = lib.lyapunov_map
    m = layout.CHUNK_STEPS
    n = result.t.shape[0]
    pad = (-n) % m
    S = _padded(result.y[:, [layout.SIGNALS.index("S_1"), layout.SIGNALS.index("S_2")]], pad)
    S_dot = _padded(
        result.y[:, [layout.SIGNALS.index("S_1_dot"), layout.SIGNALS.index("S_2_dot")]], pad
    )
    xc = _padded(result.x[:, 8:14], pad)
    rates = [
        layout.SIGNALS.index(k)
        for k in ("b0_hat1_dot", "b0_hat2_dot", "b1_hat1_dot", "b1_hat2_dot")
    ]
    xc_dot = _padded(np.column_stack([np.zeros((n, 2)), result.y[:, rates]]), pad)
    bounds = np.concatenate([b0, b1]).astype(float)
    al = np.asarray(alpha, dtype=float)
    V = np.empty(n + pad)
    V_dot = np.empty(n + pad)
    for j in range(0, n + pad, m):
        ins = [np.asfortranarray(a[j : j + m].T) for a in (S, S_dot, xc, xc_dot)]
        f.call_pointers(
            [a.ctypes.data for a in ins] + [bounds.ctypes.data, al.ctypes.data],
            [V[j : j + m].ctypes.data, V_dot[j : j + m].ctypes.data],
        )
    return V[:n], V_dot[:n]


def _padded(a: np.ndarray, pad: int) -> np.ndarray:
    return np.concatenate([a, np.zeros((pad, a.shape[1]))]) if pad else a
