"""What the figures need from a run, reduced while it streams (NumPy only, no matplotlib).

Figures show at most a few thousand points per line. :class:`Decimator` keeps each
bucket's minimum and maximum, so spikes and chattering still show, and the path keeps every
k-th sample; nothing here grows with the run length.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ssmr_codegen.controllers import DECLARATIONS as LAWS
from ssmr_codegen.plants import DECLARATIONS as PLANTS
from ssmr_codegen.runtime.analysis import rises, wrap
from ssmr_codegen.runtime.config import Scenario
from ssmr_codegen.runtime.engine import Block
from ssmr_codegen.spec import Spec

#: buckets per line; a line has at most about twice as many points
MAX_POINTS = 3000


class Decimator:
    """At most ~2n points per series, keeping each bucket's min and max (so spikes and
    chattering show), for several series sampled at the same times, streamed.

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
    # sampled mode (equal to the lines above in continuous mode): command, measurement
    ("tau_cmd_left", "signal", "tau_cmd_left"),
    ("tau_cmd_right", "signal", "tau_cmd_right"),
    ("v_meas", "signal", "v_meas"),
    ("omega_meas", "signal", "omega_meas"),
)
#: the states of the path figure, then the tracked point P they are joined by
PATH_STATES = ("X", "Y", "X_ref", "Y_ref")
PATH = (*PATH_STATES, "P_X", "P_Y")
#: the parts of the Lyapunov functions drawn on a log scale
PARTS = ("surface", "estimation", "kinematic")
WINDOW_NAMES = ("mu_x", "mu_y", "x_icr", "tau_d")


@dataclass
class FigureData:
    """Decimated lines, the path, uncertainty windows and V for the figures of one run."""

    lines: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    V: tuple[np.ndarray, np.ndarray] = (np.zeros(0), np.zeros(0))
    path: dict[str, np.ndarray] = field(default_factory=dict)
    windows: list[tuple[str, float, float]] = field(default_factory=list)
    #: 1/2 S^T S, the estimation part of (32), V_k of the tracked point (decimated)
    parts: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    #: V_dot of (32) (decimated: each bucket's min and max, so a positive sample shows)
    V_dot: tuple[np.ndarray, np.ndarray] = (np.zeros(0), np.zeros(0))
    #: times at which V_dot > 0, one per bucket of the decimation that has any, and how many
    #: samples there were
    V_dot_positive_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    V_dot_positive_count: int = 0
    #: times at which the recorded V rises (one per bucket that has any), and how many steps
    V_rise_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    V_rise_count: int = 0
    #: the run's Lyapunov verdict (analysis.LyapunovPass.verdict), drawn as the title
    verdict: dict[str, Any] = field(default_factory=dict)
    tracked_point: str = "com"
    #: sampled mode: also draw commanded vs applied torque and measurement vs truth
    sampled: bool = False
    #: a plug-in plant's own rows (decimated), e.g. MuJoCo's tilt, loads, X_ICR
    plant: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    x_icr0: float = 0.0  # the controller's nominal X_ICR, m (drawn with the emergent one)
    #: the law's declaration (controllers.Declaration): its recorded S is a sliding surface
    #: (Fig. 8 is drawn only then), it has a Lyapunov function the toolkit checks
    #: (lyapunov.png is drawn only then); the law's name for the titles
    surface: bool = True
    lyapunov: bool = True
    law: str = ""


class FigureCollector:
    """Feeds blocks (and V, V_dot) of a run into a :class:`FigureData`.

    ``bounds`` = (b0, b1), each (2,), are the fitted bounds (22) of the second pass; the
    Lyapunov parts are drawn only when they are given. ``trajectory=False`` collects only
    what lyapunov.png needs (V, its parts, V_dot > 0): Figures 3-8 are then collected in the
    first pass by another collector and drawn while the second pass runs.
    """

    def __init__(
        self,
        s: Scenario,
        bounds: tuple[np.ndarray, np.ndarray] | None = None,
        trajectory: bool = True,
    ) -> None:
        self.s = s
        self.trajectory = trajectory
        n = s.n_steps + 1
        self.lines = Decimator(n, tuple(name for name, _, _ in LINES))
        self.V = Decimator(n, ("V",))
        self.V_dot = Decimator(n, ("V_dot",))
        # 0/1 flags through a decimator: a flagged sample shows wherever it is in the run
        self.flags = Decimator(n, ("rise", "positive"))
        self.V_last = np.full(1, np.nan)
        self.rise_count = 0
        self.bounds = bounds
        self.parts = Decimator(n, PARTS)
        self.positive_t: list[np.ndarray] = []
        self.positive_count = 0
        self.offset = Spec.of(s).point_x
        self.path_every = max(1, n // (4 * MAX_POINTS))  # a path has no spikes to preserve
        self.path: dict[str, list[np.ndarray]] = {k: [] for k in PATH}
        self.windows = _Windows(WINDOW_NAMES)
        self.plant_decl = PLANTS[s.plant.model]
        self.law = LAWS[s.controller.type]
        names = self.plant_decl.signal_names
        self.plant = Decimator(n, names) if names and trajectory else None

    def update(
        self, b: Block, V: np.ndarray | None = None, V_dot: np.ndarray | None = None
    ) -> None:
        if self.trajectory:
            self._trajectory(b)
        if V is not None:
            # a log axis: V is >= 0, clip so that exact zeros still plot
            self.V.update(b.t, np.maximum(V, 1e-12)[:, None])
            up = rises(np.concatenate([self.V_last, V]))
            self.V_last = V[-1:].copy()
            self.rise_count += int(up.sum())
        if V_dot is not None:
            self.V_dot.update(b.t, V_dot[:, None])
            pos = V_dot > 0
            self.positive_count += int(pos.sum())
            if V is not None:
                self.flags.update(b.t, np.column_stack([up, pos]).astype(float))
        if self.bounds is not None:
            self.parts.update(b.t, self._parts(b))

    def _trajectory(self, b: Block) -> None:
        """Figures 3-8: the lines, the path and the uncertainty windows."""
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
        if self.plant is not None and b.plant is not None:
            self.plant.update(b.t, b.plant)
        sel = (np.arange(b.k0, b.k0 + b.t.size) % self.path_every) == 0
        theta = b.state("theta")[sel]
        for k in PATH_STATES:
            self.path[k].append(b.state(k)[sel].copy())
        # the tracked point P (the centre of mass itself unless kinematics = icr_point)
        self.path["P_X"].append(b.state("X")[sel] + self.offset * np.cos(theta))
        self.path["P_Y"].append(b.state("Y")[sel] + self.offset * np.sin(theta))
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

    def _parts(self, b: Block) -> np.ndarray:
        assert self.bounds is not None
        b0, b1 = self.bounds
        g = self.s.gains
        S = np.column_stack([b.signal("S_1"), b.signal("S_2")])
        bb0 = np.column_stack([b.state("b0_hat1"), b.state("b0_hat2")]) - b0
        bb1 = np.column_stack([b.state("b1_hat1"), b.state("b1_hat2")]) - b1
        e_x, e_y, e_theta = b.signal("e_x"), b.signal("e_y"), b.signal("e_theta")
        parts = np.column_stack(
            [
                0.5 * np.sum(S**2, axis=1),
                0.5 * g.alpha0 * np.sum(bb0**2, axis=1) + 0.5 * g.alpha1 * np.sum(bb1**2, axis=1),
                0.5 * (e_x**2 + e_y**2) + (1 - np.cos(e_theta)) / g.k_y,
            ]
        )
        return np.maximum(parts, 1e-300)  # a log axis: exact zeros still plot

    def result(self) -> FigureData:
        flagged = {"rise": np.zeros(0), "positive": np.zeros(0)}
        if self.flags.seen:
            flagged = {k: np.unique(t[y > 0.5]) for k, (t, y) in self.flags.result().items()}
        return FigureData(
            lines=self.lines.result() if self.trajectory else {},
            V=self.V.result()["V"] if self.V.seen else (np.zeros(0), np.zeros(0)),
            path={k: np.concatenate(v) for k, v in self.path.items()} if self.trajectory else {},
            windows=self.windows.result(),
            parts=self.parts.result() if self.bounds is not None else {},
            V_dot=self.V_dot.result()["V_dot"] if self.V_dot.seen else (np.zeros(0), np.zeros(0)),
            V_dot_positive_t=flagged["positive"],
            V_dot_positive_count=self.positive_count,
            V_rise_t=flagged["rise"],
            V_rise_count=self.rise_count,
            tracked_point=self.s.controller.kinematics,
            sampled=Spec.of(self.s).options.sampled or self.plant_decl.sampled,
            plant=self.plant.result() if self.plant is not None and self.plant.seen else {},
            x_icr0=self.s.nominal.x_icr0,
            surface=self.law.surface,
            lyapunov=bool(self.law.lyapunov),
            law=self.law.name,
        )
