"""Metrics of a run and the Lyapunov check, computed block by block (NumPy only).

Every quantity is reduced on the fly from the blocks the engine streams out, so memory
does not grow with the run length. The check needs two passes: the first fits the bounds
(22) over the whole run, the second evaluates V and V_dot of (32) with them. For a run
kept in memory (:class:`engine.Result`) :func:`metrics` and :func:`lyapunov_check` feed
its blocks through the same accumulators.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ssmr_codegen import build, layout
from ssmr_codegen.runtime.config import Scenario
from ssmr_codegen.runtime.engine import Block, Result, lyapunov_block, period_steps
from ssmr_codegen.spec import Spec, tracked_point_label

#: ratios |rho_i|/|eta_i| kept to choose the b1 candidates; past this a stride subsample
MAX_RATIO_SAMPLES = 250_000
#: positive V_dot samples kept to find the largest separated peaks
MAX_PEAK_CANDIDATES = 5_000
#: V counts as rising from one sample to the next when it grows by more than this share of
#: its value: far above the rounding of its sum (a few ulp), far below any real rise seen
V_RISE_RTOL = 64 * float(np.finfo(float).eps)


def m0_diag(s: Scenario) -> np.ndarray:
    """The diagonal of the nominal M0 of (21), [m, I + m x_icr0^2] (kg, kg m^2): M~ is
    diagonal, for the derived and the printed nominal model alike."""
    r = s.robot
    return np.array([r.m, r.I + r.m * s.nominal.x_icr0**2])


def wrap(angle: np.ndarray) -> np.ndarray:
    """Wrap to (-pi, pi]."""
    return np.pi - np.mod(np.pi - angle, 2 * np.pi)


def reaching_time(t: np.ndarray, s: np.ndarray, tol: float) -> float | None:
    """First time after which |s| stays below ``tol`` until the end; None if never."""
    above = np.nonzero(np.abs(s) >= tol)[0]
    if above.size == 0:
        return float(t[0])
    last = int(above[-1])
    return None if last + 1 >= t.size else float(t[last + 1])


class _Reaching:
    """Streaming reaching_time for several channels: the last sample with |s| >= tol."""

    def __init__(self, n_channels: int, tol: float) -> None:
        self.tol = tol
        self.last = np.full(n_channels, -1, dtype=np.int64)
        self.n = 0

    def update(self, k0: int, s: np.ndarray) -> None:
        above = np.abs(s) >= self.tol
        hit = above.any(axis=0)
        last = s.shape[0] - 1 - np.argmax(above[::-1], axis=0)
        self.last = np.where(hit, k0 + last, self.last)
        self.n = k0 + s.shape[0]

    def times(self, dt: float) -> list[float | None]:
        return [
            0.0 if k < 0 else (None if k + 1 >= self.n else float((k + 1) * dt)) for k in self.last
        ]


class Metrics:
    """Tracking, torque and surface metrics of a run, fed block by block.

    ``full=False`` keeps only what a Monte Carlo row needs (batch.METRICS): no IAE, ISE,
    ITAE, heading or torque RMS and no centre-of-mass errors, which :meth:`result` then
    leaves out. Every metric it keeps has the same bits as with ``full=True``.
    """

    def __init__(self, s: Scenario, full: bool = True) -> None:
        self.s = s
        self.full = full
        sim = s.simulation
        # a transient longer than the run: use all of it
        self.t_after = sim.transient if sim.transient <= s.n_steps * sim.dt else -math.inf
        self.dt = sim.dt
        self.sum_sq = 0.0
        self.count = 0
        self.pos_max = 0.0
        self.tau_max = 0.0
        self.tau_max_after = 0.0
        self.S_max_after = np.zeros(2)
        self.tv = np.zeros(2)
        self.energy = 0.0
        self.prev_tau: np.ndarray | None = None
        self.final: dict[str, float] = {}
        # the centre of mass separately: with kinematics = icr_point the law tracks P
        self.com_sum_sq = 0.0
        self.com_max = 0.0
        self.com_final = math.nan
        # integral criteria of the tracked point's position error over the whole run (left
        # Riemann sums, like the energy), and RMS heading error and torque after the transient
        self.iae = self.ise = self.itae = 0.0
        self.heading_sq = 0.0
        self.tau_sq = 0.0
        self.reach = _Reaching(2, sim.reaching_tolerance)
        self.n_total = s.n_steps + 1
        sig = layout.SIGNALS
        self.i_ex, self.i_ey, self.i_theta = (sig.index(k) for k in ("e_x", "e_y", "e_theta"))
        self.i_tau = [sig.index("tau_left"), sig.index("tau_right")]
        self.i_S = [sig.index("S_1"), sig.index("S_2")]

    def update(self, b: Block) -> None:
        if not self.full:
            self._update_reduced(b)
            return
        # samples are in time order: "after the transient" is a tail slice, not a mask
        i0 = int(np.searchsorted(b.t, self.t_after))
        after = slice(i0, None)
        has_after = i0 < b.t.size
        pos_err = np.hypot(b.signal("e_x"), b.signal("e_y"))
        pos_sq = pos_err**2
        tau = b.y[:, self.i_tau]
        tau_sq = tau**2
        S = b.y[:, self.i_S]
        e_theta = b.signal("e_theta")
        com = np.hypot(b.state("X_ref") - b.state("X"), b.state("Y_ref") - b.state("Y"))
        if has_after:
            self.sum_sq += float(np.sum(pos_sq[after]))
            self.count += b.t.size - i0
            self.pos_max = max(self.pos_max, float(pos_err[after].max()))
            self.tau_max_after = max(self.tau_max_after, float(np.abs(tau[after]).max()))
            self.S_max_after = np.maximum(self.S_max_after, np.abs(S[after]).max(axis=0))
            self.heading_sq += float(np.sum(wrap(e_theta[after]) ** 2))
            self.tau_sq += float(np.sum(tau_sq[after]))
            self.com_sum_sq += float(np.sum(com[after] ** 2))
            self.com_max = max(self.com_max, float(com[after].max()))
        self.tau_max = max(self.tau_max, float(np.abs(tau).max()))
        joined = tau if self.prev_tau is None else np.vstack([self.prev_tau, tau])
        self.tv += np.abs(np.diff(joined, axis=0)).sum(axis=0)
        # the integrals are left Riemann sums: the sample at t_N has no interval
        last = b.k0 + b.t.size == self.n_total
        k = b.t.size - 1 if last else b.t.size
        self.energy += float(np.sum(tau_sq[:k])) * self.dt
        self.iae += float(np.sum(pos_err[:k])) * self.dt
        self.ise += float(np.sum(pos_sq[:k])) * self.dt
        self.itae += float(np.sum(b.t[:k] * pos_err[:k])) * self.dt
        self.prev_tau = tau[-1:].copy()
        self.com_final = float(com[-1])
        self.reach.update(b.k0, S)
        self.final = {
            "pos": float(pos_err[-1]),
            "heading": float(wrap(e_theta[-1:])[0]),
        }

    def _update_reduced(self, b: Block) -> None:
        """:meth:`update` for ``full=False``: the same operations on arrays of the same
        layout (so the same bits), minus the metrics it drops, with no |x| temporaries
        (|x|.max() as max(x.max(), -x.min())) and the position error only where it is used."""
        m = b.t.size
        i0 = int(np.searchsorted(b.t, self.t_after))
        y = b.y
        tau = y[:, self.i_tau]  # (m, 2) copies, column-major: as in update
        S = y[:, self.i_S]
        if i0 < m:
            pos_err = np.hypot(y[i0:, self.i_ex], y[i0:, self.i_ey])
            self.sum_sq += float(np.sum(np.square(pos_err)))
            self.count += m - i0
            self.pos_max = max(self.pos_max, float(pos_err.max()))
            after = tau[i0:]
            self.tau_max_after = max(self.tau_max_after, float(after.max()), -float(after.min()))
            S_after = S[i0:]
            self.S_max_after = np.maximum(
                self.S_max_after, np.maximum(S_after.max(axis=0), -S_after.min(axis=0))
            )
            final_pos = float(pos_err[-1])
        else:
            final_pos = float(np.hypot(y[-1:, self.i_ex], y[-1:, self.i_ey])[0])
        self.tau_max = max(self.tau_max, float(tau.max()), -float(tau.min()))
        joined = tau if self.prev_tau is None else np.vstack([self.prev_tau, tau])
        steps = np.diff(joined, axis=0)
        self.tv += np.abs(steps, out=steps).sum(axis=0)
        last = b.k0 + m == self.n_total
        k = m - 1 if last else m
        self.energy += float(np.sum(np.square(tau)[:k])) * self.dt
        self.prev_tau = tau[-1:].copy()
        self.reach.update(b.k0, S)
        self.final = {"pos": final_pos, "heading": float(wrap(y[-1:, self.i_theta])[0])}

    def result(self) -> dict[str, Any]:
        sim = self.s.simulation
        kinematics = Spec.of(self.s).options.kinematics
        out = {
            # e_x, e_y are the error of the point the law tracks
            "tracked_point": tracked_point_label(kinematics, self.s),
            "position_error_rms_after_transient_m": math.sqrt(self.sum_sq / self.count),
            "position_error_max_after_transient_m": self.pos_max,
            "final_position_error_m": self.final["pos"],
            "final_heading_error_rad": self.final["heading"],
            "max_abs_torque_Nm": self.tau_max,
            "max_abs_torque_after_transient_Nm": self.tau_max_after,
            "chattering_index_Nm_per_s": [float(x) for x in self.tv / sim.T],
            "control_energy_N2m2s": self.energy,
            "reaching_time_s": self.reach.times(self.dt),
            "max_abs_S_after_transient": [float(x) for x in self.S_max_after],
        }
        if self.full:
            out |= {
                "iae_m_s": self.iae,
                "ise_m2_s": self.ise,
                "itae_m_s2": self.itae,
                "heading_error_rms_after_transient_rad": math.sqrt(self.heading_sq / self.count),
                "torque_rms_after_transient_Nm": math.sqrt(self.tau_sq / (2 * self.count)),
                "com_position_error_rms_after_transient_m": math.sqrt(self.com_sum_sq / self.count),
                "com_position_error_max_after_transient_m": self.com_max,
                "com_final_position_error_m": self.com_final,
            }
        return out | {
            "transient_s": sim.transient,
            "reaching_tolerance": sim.reaching_tolerance,
        }


class BoundsFit:
    """Streaming fit of the bounds (22): smallest (b0_i, b1_i) >= 0 on a grid with
    |u_i| <= b0_i + |eta_i| b1_i at every sample, u = M0^-1 rho when ``m0`` (the diagonal of
    M0, :func:`m0_diag`) is given (what the check uses: b_hat enters (30) beside z_c_ddot, so
    it estimates a bound on M0^-1 rho, in m/s^2 and rad/s^2), else u = rho.

    (22) as printed is one-sided; the two-sided form is what a Lyapunov argument needs and
    implies the printed one. The grid (41 quantiles of |rho_i|/|eta_i|, and 0) minimises the
    mean bound b0_i + mean|eta_i| b1_i. Only the Pareto front of the points (|eta_i|,
    |rho_i|) (no other point with smaller |eta| and larger |rho|) can attain
    max(|rho| - |eta| b1) for b1 >= 0, so that front is all that is kept: the result is the
    same as over the whole series, bit for bit.
    """

    def __init__(self, n_samples: int, m0: np.ndarray | None = None) -> None:
        """``n_samples``: samples the whole run will hand in (N + 1), for the ratio stride."""
        self.scale = None if m0 is None else 1.0 / np.asarray(m0, dtype=float)
        self.stride = max(1, math.ceil(n_samples / MAX_RATIO_SAMPLES))
        self.front = [np.zeros((0, 2)) for _ in range(2)]
        self.ratios: list[list[np.ndarray]] = [[], []]
        self.sum_eta = np.zeros(2)
        self.n = 0
        self.max_rho = np.zeros(2)  # of what is fitted: M0^-1 rho when m0 is given
        sig = layout.SIGNALS
        self.i_rho = [sig.index("rho_1"), sig.index("rho_2")]
        self.i_eta = [layout.STATE.index("v"), layout.STATE.index("omega")]

    @staticmethod
    def _pareto(points: np.ndarray) -> np.ndarray:
        order = np.lexsort((-points[:, 1], points[:, 0]))  # |eta| up, then |rho| down
        p = points[order]
        best = np.maximum.accumulate(p[:, 1])
        keep = np.ones(len(p), dtype=bool)
        keep[1:] = p[1:, 1] > best[:-1]
        return p[keep]

    def update(self, b: Block) -> None:
        r_abs = np.abs(b.y[:, self.i_rho])
        if self.scale is not None:
            r_abs = r_abs * self.scale
        self.add(b.k0, r_abs, np.abs(b.x[:, self.i_eta]))

    def add(self, k0: int, r_abs: np.ndarray, e_abs: np.ndarray) -> None:
        """Samples k0, k0 + 1, ... of |rho| and |eta|, each (m, 2)."""
        self.max_rho = np.maximum(self.max_rho, r_abs.max(axis=0))
        self.sum_eta += e_abs.sum(axis=0)
        m = r_abs.shape[0]
        self.n += m
        sel = (np.arange(k0, k0 + m) % self.stride) == 0
        for i in range(2):
            self.front[i] = self._pareto(
                np.vstack([self.front[i], np.column_stack([e_abs[:, i], r_abs[:, i]])])
            )
            e, r = e_abs[sel, i], r_abs[sel, i]
            self.ratios[i].append(r[e > 1e-9] / e[e > 1e-9])

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        b0, b1 = np.zeros(2), np.zeros(2)
        for i in range(2):
            e, r_abs = self.front[i][:, 0], self.front[i][:, 1]
            ratios = np.concatenate(self.ratios[i])
            cands = (
                np.unique(np.concatenate([[0.0], np.quantile(ratios, np.linspace(0, 1, 41))]))
                if ratios.size
                else np.zeros(1)
            )
            mean_eta = float(self.sum_eta[i] / self.n)
            best = None
            for c1 in cands:
                c0 = float(np.max(r_abs - e * c1, initial=0.0))
                cost = c0 + mean_eta * c1
                if best is None or cost < best[0]:
                    best = (cost, max(c0, 0.0), float(c1))
            assert best is not None
            b0[i], b1[i] = best[1], best[2]
        return b0, b1


def fit_bounds(rho: np.ndarray, eta_abs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:class:`BoundsFit` over whole arrays rho (N, 2) and |eta| (N, 2)."""
    fit = BoundsFit(rho.shape[0])
    fit.add(0, np.abs(rho), np.abs(eta_abs))
    return fit.bounds()


class _Rises:
    """The largest increases of V over maximal rising runs, streamed."""

    def __init__(self, count: int = 5) -> None:
        self.count = count
        self.best: list[tuple[float, float, float]] = []  # (increase, from, to)
        self.prev: tuple[float, float] | None = None  # (t, V) of the last sample
        self.start: tuple[float, float] | None = None  # where the current run started

    def update(self, t: np.ndarray, V: np.ndarray) -> None:
        if self.prev is not None:
            t = np.concatenate([[self.prev[0]], t])
            V = np.concatenate([[self.prev[1]], V])
        rising = np.diff(V) > 0
        state = np.concatenate([[self.start is not None], rising]).astype(np.int8)
        edge = np.diff(state)  # +1: a run starts at sample k; -1: it ends at sample k
        starts, ends = np.flatnonzero(edge == 1), np.flatnonzero(edge == -1)
        if self.start is not None and ends.size:
            self._close(float(t[ends[0]]), float(V[ends[0]]))
            ends = ends[1:]
        closed = min(starts.size, ends.size)
        if closed:
            inc = V[ends[:closed]] - V[starts[:closed]]
            top = np.argsort(-inc)[: self.count]
            for j in top:
                self.start = (float(t[starts[j]]), float(V[starts[j]]))
                self._close(float(t[ends[j]]), float(V[ends[j]]))
        if starts.size > closed:
            self.start = (float(t[starts[-1]]), float(V[starts[-1]]))
        self.prev = (float(t[-1]), float(V[-1]))

    def _close(self, t: float, V: float) -> None:
        assert self.start is not None
        heapq.heappush(self.best, (V - self.start[1], self.start[0], t))
        if len(self.best) > self.count:
            heapq.heappop(self.best)
        self.start = None

    def result(self) -> list[dict[str, float]]:
        if self.start is not None and self.prev is not None:
            self._close(*self.prev)
        return [
            {"from_s": a, "to_s": b, "increase": inc}
            for inc, a, b in sorted(self.best, key=lambda e: -e[0])
        ]


class _Peaks:
    """The largest positive V_dot samples, at least ``separation`` s apart (greedy)."""

    def __init__(self, count: int = 5, separation: float = 0.5) -> None:
        self.count, self.separation = count, separation
        self.t = np.zeros(0)
        self.v = np.zeros(0)
        self.truncated_below = -math.inf

    def update(self, t: np.ndarray, v: np.ndarray) -> None:
        pos = v > 0
        if not pos.any():
            return
        self.t = np.concatenate([self.t, t[pos]])
        self.v = np.concatenate([self.v, v[pos]])
        if self.v.size > 2 * MAX_PEAK_CANDIDATES:
            keep = np.argpartition(-self.v, MAX_PEAK_CANDIDATES)[:MAX_PEAK_CANDIDATES]
            dropped = np.setdiff1d(np.arange(self.v.size), keep)
            self.truncated_below = max(self.truncated_below, float(self.v[dropped].max()))
            self.t, self.v = self.t[keep], self.v[keep]

    def result(self) -> list[dict[str, float]]:
        picked: list[int] = []
        for k in np.argsort(-self.v):
            if len(picked) == self.count or self.v[k] <= self.truncated_below:
                break
            if all(abs(self.t[k] - self.t[j]) >= self.separation for j in picked):
                picked.append(int(k))
        return [{"t_s": float(self.t[k]), "V_dot": float(self.v[k])} for k in picked]


def gamma_terms(s: Scenario, b: Block | Result) -> np.ndarray:
    """Gamma_1..Gamma_6 of (43)-(44) at the samples of a block or run, shape (n, 6)."""
    g = s.gains
    eta = np.column_stack([b.state("v"), b.state("omega")])
    w = np.column_stack([b.signal("v_c"), b.signal("omega_c")]) - eta
    S = np.column_stack([b.signal("S_1"), b.signal("S_2")])
    gam, k1 = np.array(g.gamma), np.array(g.k1)
    base = gam * np.abs(w) ** (gam - 1) * np.abs(S)
    return np.column_stack(
        [
            k1[0] * base[:, 0],
            k1[1] * base[:, 1],
            2 / g.alpha0 * base[:, 0],
            2 / g.alpha0 * base[:, 1],
            2 / g.alpha1 * base[:, 0] * np.abs(eta[:, 0]),
            2 / g.alpha1 * base[:, 1] * np.abs(eta[:, 1]),
        ]
    )


class LyapunovPass:
    """The second pass of the check: V, V_dot of (32) with the fitted bounds, streamed.

    ``t_reach`` is the observed reaching time from the first pass (None if never); the
    reaching-phase minimum of eta = min Gamma_i is taken over t <= t_reach.
    """

    def __init__(
        self,
        s: Scenario,
        b0: np.ndarray,
        b1: np.ndarray,
        t_reach: float | None,
        max_rho: np.ndarray,
        lib: build.Library,
    ) -> None:
        self.s, self.lib = s, lib
        self.b0, self.b1, self.max_rho = b0, b1, max_rho
        self.bounds = np.concatenate([b0, b1]).astype(float)
        self.alpha = np.array([s.gains.alpha0, s.gains.alpha1], dtype=float)
        self.t_reach = t_reach
        self.t_phase = t_reach if t_reach is not None else math.inf
        self.n = 0
        self.n_vdot_nonpos = 0
        self.n_ssdot_nonpos = 0
        # the recorded V itself: rises from one sample to the next, and (sampled mode) from
        # one control instant to the next
        self.sampled = s.simulation.control == "sampled"
        self.period = period_steps(s) if self.sampled else 1
        self.V_prev = math.nan
        self.n_rises = 0
        self.V_prev_instant = math.nan
        self.n_instants = 0
        self.n_instant_rises = 0
        self.b_hat_ok = True
        self.V0 = self.V_final = math.nan
        self.eta_min = math.inf
        self.eta_t0 = math.nan
        self.peaks = _Peaks()
        self.rises = _Rises()
        st, sig = layout.STATE, layout.SIGNALS
        self.i_b0 = [st.index("b0_hat1"), st.index("b0_hat2")]
        self.i_b1 = [st.index("b1_hat1"), st.index("b1_hat2")]
        self.i_S = [sig.index("S_1"), sig.index("S_2")]
        self.i_S_dot = [sig.index("S_1_dot"), sig.index("S_2_dot")]

    def update(self, b: Block) -> tuple[np.ndarray, np.ndarray]:
        """Reduce one block; returns its V and V_dot (each (m,))."""
        V, V_dot = lyapunov_block(b, self.bounds, self.alpha, self.lib)
        S, S_dot = b.y[:, self.i_S], b.y[:, self.i_S_dot]
        if b.k0 == 0:
            self.V0 = float(V[0])
        self.V_final = float(V[-1])
        self.n += b.t.size
        self.n_vdot_nonpos += int(np.sum(V_dot <= 0))
        self.n_rises += int(np.sum(rises(np.concatenate([[self.V_prev], V]))))
        self.V_prev = float(V[-1])
        at = V[(np.arange(b.k0, b.k0 + V.size) % self.period) == 0]
        if at.size:
            self.n_instant_rises += int(np.sum(rises(np.concatenate([[self.V_prev_instant], at]))))
            self.V_prev_instant = float(at[-1])
            self.n_instants += at.size
        # the surface part alone: V_dot minus the estimation-error terms
        self.n_ssdot_nonpos += int(np.sum(np.sum(S * S_dot, axis=1) <= 0))
        self.b_hat_ok = bool(
            self.b_hat_ok
            and np.all(b.x[:, self.i_b0] <= self.b0 + 1e-12)
            and np.all(b.x[:, self.i_b1] <= self.b1 + 1e-12)
        )
        eta_t = gamma_terms(self.s, b).min(axis=1)
        if b.k0 == 0:
            self.eta_t0 = float(eta_t[0])
        phase = b.t <= self.t_phase
        if phase.any():
            self.eta_min = min(self.eta_min, float(eta_t[phase].min()))
        self.peaks.update(b.t, V_dot)
        self.rises.update(b.t, V)
        return V, V_dot

    def verdict(self) -> dict[str, Any]:
        """The one Lyapunov verdict of a run (summary.json, the printed summary, lyapunov.png
        and side_by_side all show this): whether it holds, what it says, on which bound."""
        n, pos = self.n, self.n - self.n_vdot_nonpos
        b = f"b0 = {_vec(self.b0)}, b1 = {_vec(self.b1)}"
        assumption = (
            f"V of (32) with b the smallest two-sided bound (22) on M0^-1 rho fitted on this "
            f"run's rho ({b}; b0 in m/s^2 and rad/s^2, b1 in 1/s, as b_hat)"
        )
        if not self.sampled:
            # both: V_dot at the samples, and V itself from one sample to the next
            holds = pos == 0 and self.n_rises == 0
            rising = f"the recorded V rises at {self.n_rises} of {n - 1} steps"
            if holds:
                statement = f"V_dot <= 0 at all {n} samples and V never rises"
            elif pos == 0:
                statement = f"V_dot <= 0 at all {n} samples, but {rising}"
            else:
                statement = f"V_dot > 0 at {pos} of {n} samples; {rising}"
            meaning = (
                "V_dot of (32) is dV/dt along the run at the samples (S_dot and b_hat_dot as "
                "integrated); where V rises although V_dot <= 0 at both ends of a step, the "
                "motion switches within the step (sgn of S or of the friction): V_dot at the "
                "samples does not bound the change over the step, the chattering does"
            )
        else:
            holds = self.n_rises == 0
            statement = (
                f"the recorded V rises at {self.n_rises} of {n - 1} steps "
                f"({self.n_instant_rises} of {max(self.n_instants - 1, 0)} control periods)"
                if not holds
                else f"the recorded V does not rise at any of the {n - 1} steps"
            )
            meaning = (
                "sampled mode: the verdict is on V itself. V_dot of (32) is the continuous-"
                "time expression at the true state with the controller state the firmware "
                "holds (S_dot as the continuous law would make it, b_hat_dot the adaptation "
                "rate), not the derivative of the recorded V, which the held and saturated "
                "torque, the noisy, delayed measurement and the adaptation's steps at the "
                f"control instants move; it is <= 0 at {self.n_vdot_nonpos} of {n} samples"
            )
        return {
            "holds": holds,
            "statement": statement,
            "assumption": assumption,
            "b0": _vec(self.b0),
            "b1": _vec(self.b1),
            "meaning": meaning,
            "samples": n,
            "samples_V_dot_positive": pos,
            "steps_V_rises": self.n_rises,
            "control_periods_V_rises": self.n_instant_rises if self.sampled else None,
        }

    def result(self) -> dict[str, Any]:
        eta_min, V0 = self.eta_min, self.V0
        if eta_min > 0:
            printed: float | None = math.sqrt(2) / (2 * eta_min) * math.sqrt(V0)
            corrected: float | None = math.sqrt(2) / eta_min * math.sqrt(V0)
            why = None
        else:
            # JSON has no infinity: say why there is no finite bound instead
            printed = corrected = None
            why = (
                "infinite: eta = min Gamma_i reaches 0 during the reaching phase "
                "(it vanishes whenever v, omega, S_i or e_z_dot_i does)"
            )
        return {
            "verdict": self.verdict(),
            "bounds": {
                "b0": self.b0.tolist(),
                "b1": self.b1.tolist(),
                "rule": "|(M0^-1 rho)_i| <= b0_i + |eta_i| b1_i at every sample (two-sided "
                "(22) on M0^-1 rho, the quantity b_hat estimates), smallest mean bound",
                "m0_diag": m0_diag(self.s).tolist(),
                "max_abs_M0inv_rho": self.max_rho.tolist(),
            },
            "share_V_dot_nonpositive": self.n_vdot_nonpos / self.n,
            "share_S_S_dot_nonpositive": self.n_ssdot_nonpos / self.n,
            "b_hat_below_b_throughout": self.b_hat_ok,
            "V_0": V0,
            "V_final": self.V_final,
            "worst_V_dot": self.peaks.result(),
            "largest_V_increases": self.rises.result(),
            "reaching_time_observed_s": self.t_reach,
            "reaching_time_bound_48_printed_s": printed,
            "reaching_time_bound_48_corrected_s": corrected,
            "reaching_time_bound_48_note": why,
            "eta_min_over_reaching_phase": eta_min,
            "eta_at_t0": self.eta_t0,
        }


def rises(V: np.ndarray) -> np.ndarray:
    """Where V grows from one sample to the next by more than its rounding (V_RISE_RTOL),
    (len(V) - 1,) booleans; a NaN first entry (no previous sample) never counts."""
    d = np.diff(V)
    with np.errstate(invalid="ignore"):
        return d > V_RISE_RTOL * np.maximum(np.abs(V[1:]), np.abs(V[:-1]))


def _vec(v: np.ndarray) -> str:
    return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"


def observed_reaching_time(reach: list[float | None]) -> float | None:
    """When both surfaces have been reached for good; None if either never is."""
    if any(x is None for x in reach):
        return None
    return max(x for x in reach if x is not None)


def metrics(s: Scenario, r: Result) -> dict[str, Any]:
    """The metrics of a run kept in memory."""
    m = Metrics(s)
    for b in r.blocks():
        m.update(b)
    return m.result()


@dataclass(frozen=True)
class LyapunovCheck:
    """The check's summary (plain data for summary.json) and V, V_dot along the run (N+1,)."""

    summary: dict[str, Any]
    V: np.ndarray
    V_dot: np.ndarray


def lyapunov_check(s: Scenario, r: Result, lib: build.Library | None = None) -> LyapunovCheck:
    """rho, the bounds (22), V and V_dot along a kept run, and the reaching-time bound (48)."""
    lib = lib or build.load()
    fit = BoundsFit(s.n_steps + 1, m0_diag(s))
    reach = _Reaching(2, s.simulation.reaching_tolerance)
    blocks = r.blocks()
    for b in blocks:
        fit.update(b)
        reach.update(b.k0, np.column_stack([b.signal("S_1"), b.signal("S_2")]))
    b0, b1 = fit.bounds()
    t_reach = observed_reaching_time(reach.times(s.simulation.dt))
    second = LyapunovPass(s, b0, b1, t_reach, fit.max_rho, lib)
    parts = [second.update(b) for b in blocks]
    V = np.concatenate([p[0] for p in parts])
    V_dot = np.concatenate([p[1] for p in parts])
    return LyapunovCheck(second.result(), V, V_dot)
