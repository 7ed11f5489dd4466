"""What the figures need from a run, reduced while it streams (NumPy only, no matplotlib).

Figures show at most a few thousand points per line. :class:`Decimator` keeps each
bucket's minimum and maximum, so spikes and chattering still show, and the path keeps every
k-th sample; nothing here grows with the run length.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ssmr_codegen.runtime.analysis import wrap
from ssmr_codegen.runtime.config import Scenario
from ssmr_codegen.runtime.engine import Block

#: buckets per line; a line has at most about twice as many points
MAX_POINTS = 3000


def decimate(t: np.ndarray, y: np.ndarray, n: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """At most ~2n points keeping each bucket's min and max, so spikes and chattering show."""
    d = Decimator(t.size, ("y",), n)
    d.update(t, y[:, None])
    return d.result()["y"]


class Decimator:
    """Streaming :func:`decimate` of several series sampled at the same times.

    ``n_total`` samples arrive in order; buckets hold ``n_total // n`` samples, the samples
    past the last full bucket are kept as they are.
    """

    def __init__(self, n_total: int, names: tuple[str, ...], n: int = MAX_POINTS) -> None:
        self.names = names
        self.k = 1 if n_total <= 2 * n else n_total // n
        self.full = n_total if self.k == 1 else self.k * n  # samples that go into buckets
        self.seen = 0
        self.buf_t = np.zeros(0)
        self.buf_y = np.zeros((0, len(names)))
        self.parts_t: list[list[np.ndarray]] = [[] for _ in names]
        self.parts_y: list[list[np.ndarray]] = [[] for _ in names]

    def update(self, t: np.ndarray, y: np.ndarray) -> None:
        """t (m,), y (m, len(names))."""
        in_buckets = max(0, min(t.size, self.full - self.seen))
        self.seen += t.size
        if self.k == 1:
            self._emit_raw(t, y)
            return
        self.buf_t = np.concatenate([self.buf_t, t[:in_buckets]])
        self.buf_y = np.vstack([self.buf_y, y[:in_buckets]])
        nb = self.buf_t.size // self.k
        if nb:
            m = nb * self.k
            tb = self.buf_t[:m].reshape(nb, self.k)
            rows = np.arange(nb)
            for i in range(len(self.names)):
                yb = self.buf_y[:m, i].reshape(nb, self.k)
                lo, hi = yb.argmin(axis=1), yb.argmax(axis=1)
                first, second = np.minimum(lo, hi), np.maximum(lo, hi)
                self.parts_t[i].append(np.column_stack([tb[rows, first], tb[rows, second]]).ravel())
                self.parts_y[i].append(np.column_stack([yb[rows, first], yb[rows, second]]).ravel())
            self.buf_t, self.buf_y = self.buf_t[m:], self.buf_y[m:]
        if in_buckets < t.size:
            self._emit_raw(t[in_buckets:], y[in_buckets:])

    def _emit_raw(self, t: np.ndarray, y: np.ndarray) -> None:
        for i in range(len(self.names)):
            self.parts_t[i].append(t.copy())
            self.parts_y[i].append(y[:, i].copy())

    def result(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        return {
            name: (np.concatenate(self.parts_t[i]), np.concatenate(self.parts_y[i]))
            for i, name in enumerate(self.names)
        }


class _Windows:
    """Contiguous intervals where each uncertainty is active (nonzero), streamed."""

    def __init__(self, names: tuple[str, ...]) -> None:
        self.names = names
        self.open: dict[str, float | None] = dict.fromkeys(names)
        self.last_t = 0.0
        self.intervals: list[tuple[str, float, float]] = []

    def update(self, t: np.ndarray, active: np.ndarray) -> None:
        """t (m,), active (m, len(names)) booleans."""
        for i, name in enumerate(self.names):
            on = active[:, i]
            prev = self.open[name] is not None
            edge = np.diff(np.concatenate([[prev], on]).astype(np.int8))
            for k in np.flatnonzero(edge):
                if edge[k] == 1:
                    self.open[name] = float(t[k])
                else:
                    start = self.open[name]
                    assert start is not None
                    end = float(t[k - 1]) if k > 0 else self.last_t
                    self.intervals.append((name, start, end))
                    self.open[name] = None
        self.last_t = float(t[-1])

    def result(self) -> list[tuple[str, float, float]]:
        out = list(self.intervals)
        for name, start in self.open.items():
            if start is not None:
                out.append((name, start, self.last_t))
        order = {n: i for i, n in enumerate(self.names)}
        return sorted(out, key=lambda w: (order[w[0]], w[1]))


#: the time series each figure draws: (figure line name, source kind, source name)
LINES = (
    ("v", "state", "v"),
    ("v_c", "signal", "v_c"),
    ("v_ref", "exogenous", "v_ref"),
    ("omega", "state", "omega"),
    ("omega_c", "signal", "omega_c"),
    ("omega_ref", "exogenous", "omega_ref"),
    ("X", "state", "X"),
    ("X_ref", "state", "X_ref"),
    ("Y", "state", "Y"),
    ("Y_ref", "state", "Y_ref"),
    ("theta", "wrapped", "theta"),
    ("theta_ref", "wrapped", "theta_ref"),
    ("tau_left", "signal", "tau_left"),
    ("tau_right", "signal", "tau_right"),
    ("S_1", "signal", "S_1"),
    ("S_2", "signal", "S_2"),
)
PATH = ("X", "Y", "X_ref", "Y_ref")
WINDOW_NAMES = ("mu_x", "mu_y", "x_icr", "tau_d")


@dataclass
class FigureData:
    """Decimated lines, the path, uncertainty windows and V for the figures of one run."""

    lines: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    V: tuple[np.ndarray, np.ndarray] = (np.zeros(0), np.zeros(0))
    path: dict[str, np.ndarray] = field(default_factory=dict)
    windows: list[tuple[str, float, float]] = field(default_factory=list)


class FigureCollector:
    """Feeds blocks (and V) of a run into a :class:`FigureData`."""

    def __init__(self, s: Scenario) -> None:
        self.s = s
        n = s.n_steps + 1
        self.lines = Decimator(n, tuple(name for name, _, _ in LINES))
        self.V = Decimator(n, ("V",))
        self.path_every = max(1, n // (4 * MAX_POINTS))  # a path has no spikes to preserve
        self.path: dict[str, list[np.ndarray]] = {k: [] for k in PATH}
        self.windows = _Windows(WINDOW_NAMES)

    def update(self, b: Block, V: np.ndarray | None = None) -> None:
        cols = []
        for _, kind, src in LINES:
            if kind == "state":
                cols.append(b.state(src))
            elif kind == "signal":
                cols.append(b.signal(src))
            elif kind == "exogenous":
                cols.append(b.exogenous(src))
            else:
                cols.append(wrap(b.state(src)))
        self.lines.update(b.t, np.column_stack(cols))
        if V is not None:
            # a log axis: V is >= 0, clip so that exact zeros still plot
            self.V.update(b.t, np.maximum(V, 1e-12)[:, None])
        sel = (np.arange(b.k0, b.k0 + b.t.size) % self.path_every) == 0
        for k in PATH:
            self.path[k].append(b.state(k)[sel].copy())
        n = self.s.nominal
        active = np.column_stack(
            [
                np.abs(b.exogenous("mu_x") - n.mu_x0) > 1e-12,
                np.abs(b.exogenous("mu_y") - n.mu_y0) > 1e-12,
                np.abs(b.exogenous("x_icr") - n.x_icr0) > 1e-12,
                np.abs(b.exogenous("tau_d1")) > 1e-12,
            ]
        )
        self.windows.update(b.t, active)

    def result(self) -> FigureData:
        return FigureData(
            lines=self.lines.result(),
            V=self.V.result()["V"] if self.V.seen else (np.zeros(0), np.zeros(0)),
            path={k: np.concatenate(v) for k, v in self.path.items()},
            windows=self.windows.result(),
        )
