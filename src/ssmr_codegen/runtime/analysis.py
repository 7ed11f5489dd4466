"""Metrics of a run and the Lyapunov check (NumPy only)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ssmr_codegen import build, layout
from ssmr_codegen.runtime.config import Scenario
from ssmr_codegen.runtime.engine import Result, lyapunov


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


def metrics(s: Scenario, r: Result) -> dict[str, Any]:
    t = r.t
    after = t >= s.simulation.transient
    if not after.any():  # transient longer than the run: use all of it
        after = np.ones_like(after)
    pos_err = np.hypot(r.signal("e_x"), r.signal("e_y"))
    tau = r.y[:, 0:2]
    dt = s.simulation.dt
    tv = np.abs(np.diff(tau, axis=0)).sum(axis=0)
    reach = [reaching_time(t, r.signal(k), s.simulation.reaching_tolerance) for k in ("S_1", "S_2")]
    return {
        "position_error_rms_after_transient_m": float(np.sqrt(np.mean(pos_err[after] ** 2))),
        "position_error_max_after_transient_m": float(pos_err[after].max()),
        "final_position_error_m": float(pos_err[-1]),
        "final_heading_error_rad": float(wrap(r.signal("e_theta"))[-1]),
        "max_abs_torque_Nm": float(np.abs(tau).max()),
        "max_abs_torque_after_transient_Nm": float(np.abs(tau[after]).max()),
        "chattering_index_Nm_per_s": [float(x) for x in tv / s.simulation.T],
        "control_energy_N2m2s": float(np.sum(tau[:-1] ** 2) * dt),
        "reaching_time_s": reach,
        "max_abs_S_after_transient": [
            float(np.abs(r.signal(k)[after]).max()) for k in ("S_1", "S_2")
        ],
        "transient_s": s.simulation.transient,
        "reaching_tolerance": s.simulation.reaching_tolerance,
    }


def fit_bounds(rho: np.ndarray, eta_abs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Smallest (b0_i, b1_i) >= 0 on a grid with |rho_i| <= b0_i + |eta_i| b1_i over the run.

    (22) as printed is one-sided; the two-sided form is what a Lyapunov argument needs and
    implies the printed one. The grid minimises the mean bound b0_i + mean|eta_i| b1_i.
    """
    b0, b1 = np.zeros(2), np.zeros(2)
    for i in range(2):
        r_abs, e = np.abs(rho[:, i]), eta_abs[:, i]
        ratios = r_abs[e > 1e-9] / e[e > 1e-9]
        cands = (
            np.unique(np.concatenate([[0.0], np.quantile(ratios, np.linspace(0, 1, 41))]))
            if ratios.size
            else np.zeros(1)
        )
        best = None
        for c1 in cands:
            c0 = float(np.max(r_abs - e * c1, initial=0.0))
            cost = c0 + float(np.mean(e)) * c1
            if best is None or cost < best[0]:
                best = (cost, max(c0, 0.0), float(c1))
        assert best is not None
        b0[i], b1[i] = best[1], best[2]
    return b0, b1


def _events(
    t: np.ndarray, v: np.ndarray, count: int = 5, separation: float = 0.5
) -> list[dict[str, float]]:
    order = np.argsort(-v)
    picked: list[int] = []
    for k in order:
        if v[k] <= 0 or len(picked) == count:
            break
        if all(abs(t[k] - t[j]) >= separation for j in picked):
            picked.append(int(k))
    return [{"t_s": float(t[k]), "V_dot": float(v[k])} for k in picked]


def _largest_rises(t: np.ndarray, V: np.ndarray, count: int = 5) -> list[dict[str, float]]:
    rising = np.diff(V) > 0
    out, k, n = [], 0, rising.size
    while k < n:
        if rising[k]:
            j = k
            while j < n and rising[j]:
                j += 1
            out.append({"from_s": float(t[k]), "to_s": float(t[j]), "increase": float(V[j] - V[k])})
            k = j
        else:
            k += 1
    return sorted(out, key=lambda e: -e["increase"])[:count]


def gamma_terms(s: Scenario, r: Result) -> np.ndarray:
    """Gamma_1..Gamma_6 of (43)-(44) along the run, shape (N+1, 6)."""
    g = s.gains
    eta = r.x[:, 6:8]
    w = r.y[:, [layout.SIGNALS.index("v_c"), layout.SIGNALS.index("omega_c")]] - eta
    S = r.y[:, 2:4]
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


def lyapunov_check(s: Scenario, r: Result, lib: build.Library | None = None) -> dict[str, Any]:
    """rho, the bounds (22), V and V_dot along the run, and the reaching-time bound (48)."""
    rho = r.y[:, 4:6]
    eta_abs = np.abs(r.x[:, 6:8])
    b0, b1 = fit_bounds(rho, eta_abs)
    V, V_dot = lyapunov(r, b0, b1, (s.gains.alpha0, s.gains.alpha1), lib)
    S, S_dot = (
        r.y[:, 2:4],
        r.y[:, [layout.SIGNALS.index("S_1_dot"), layout.SIGNALS.index("S_2_dot")]],
    )
    t = r.t
    reach = [reaching_time(t, r.signal(k), s.simulation.reaching_tolerance) for k in ("S_1", "S_2")]
    t_reach = None if any(x is None for x in reach) else max(x for x in reach if x is not None)
    eta_t = gamma_terms(s, r).min(axis=1)
    phase = t <= (t_reach if t_reach is not None else t[-1])
    eta_min = float(eta_t[phase].min())
    V0 = float(V[0])
    bound_printed = float(np.sqrt(2) / (2 * eta_min) * np.sqrt(V0)) if eta_min > 0 else float("inf")
    bound_corrected = float(np.sqrt(2) / eta_min * np.sqrt(V0)) if eta_min > 0 else float("inf")
    return {
        "bounds": {
            "b0": b0.tolist(),
            "b1": b1.tolist(),
            "rule": "|rho_i| <= b0_i + |eta_i| b1_i at every sample (two-sided (22))",
            "max_abs_rho": np.abs(rho).max(axis=0).tolist(),
        },
        "share_V_dot_nonpositive": float(np.mean(V_dot <= 0)),
        # the surface part alone: V_dot minus the estimation-error terms
        "share_S_S_dot_nonpositive": float(np.mean(np.sum(S * S_dot, axis=1) <= 0)),
        "b_hat_below_b_throughout": bool(
            np.all(r.x[:, 10:12] <= b0 + 1e-12) and np.all(r.x[:, 12:14] <= b1 + 1e-12)
        ),
        "V_0": V0,
        "V_final": float(V[-1]),
        "worst_V_dot": _events(t, V_dot),
        "largest_V_increases": _largest_rises(t, V),
        "reaching_time_observed_s": t_reach,
        "reaching_time_bound_48_printed_s": bound_printed,
        "reaching_time_bound_48_corrected_s": bound_corrected,
        "eta_min_over_reaching_phase": eta_min,
        "eta_at_t0": float(eta_t[0]),
        "_series": {"V": V, "V_dot": V_dot},
    }
