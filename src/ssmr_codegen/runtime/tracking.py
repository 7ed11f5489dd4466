"""Tracked point vs centre of mass, the parts of the Lyapunov functions, and the checks of
the corrected design (NumPy only, no file IO).

Pure functions of the arrays of a run (shapes in the docstrings; N samples), so the output
code can call them on whatever it stores. Units: m, s, rad, N m; b and b_hat are in the
units of the virtual input M0^-1 B tau (m/s^2 and rad/s^2, per m/s or rad/s for b1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ssmr_codegen.layout import B0_HAT, B1_HAT, XY


def body_point(q: np.ndarray, offset: float) -> np.ndarray:
    """Inertial [X, Y] of the body point at x = ``offset`` on the longitudinal axis, (N, 2).

    ``q`` is (N, 3) = [X, Y, theta] of the centre of mass.
    """
    return q[:, XY] + offset * np.column_stack([np.cos(q[:, 2]), np.sin(q[:, 2])])


@dataclass(frozen=True)
class PositionErrors:
    """Position errors against the reference point, each (N,) in m unless noted.

    tracked : |p_ref - P| for the point the law tracks (P = centre of mass for ``com``).
    com : |p_ref - centre of mass|; with ``icr_point`` it tends to |offset|, not 0.
    com_body : (N, 2) T(theta) (p_ref - centre of mass), body x and y: with ``icr_point``
        it tends to [offset, 0] (the reference runs at P, a fixed distance along the axis).
    offset : body x of the tracked point, m (0 or X_ICR0).
    """

    tracked: np.ndarray
    com: np.ndarray
    com_body: np.ndarray
    offset: float


def position_errors(q: np.ndarray, q_ref: np.ndarray, offset: float) -> PositionErrors:
    """Errors of the tracked point and of the centre of mass; q, q_ref (N, 3)."""
    d = q_ref[:, XY] - q[:, XY]
    c, s = np.cos(q[:, 2]), np.sin(q[:, 2])
    body = np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])
    tracked = q_ref[:, XY] - body_point(q, offset)
    return PositionErrors(
        tracked=np.hypot(tracked[:, 0], tracked[:, 1]),
        com=np.hypot(d[:, 0], d[:, 1]),
        com_body=body,
        offset=offset,
    )


def virtual_uncertainty(rho: np.ndarray, m0_diag: np.ndarray) -> np.ndarray:
    """M0^-1 rho, (N, 2): the uncertainty in the units the adaptive laws estimate.

    ``m0_diag`` is the diagonal of M0 of (21), [m, m X_ICR0^2 + I] (M~ is diagonal).
    (22) bounds rho; the V_dot argument and b_hat need the bound on M0^-1 rho.
    """
    return rho / np.asarray(m0_diag, dtype=float)


@dataclass(frozen=True)
class LyapunovParts:
    """The parts of V (32) and the kinematic V_k along a run, each (N,).

    surface : S^T S / 2.  estimation : alpha0 |b0_hat - b0|^2/2 + alpha1 |b1_hat - b1|^2/2.
    kinematic : V_k = (e_x^2 + e_y^2)/2 + (1 - cos e_theta)/k_y of the tracked point, m^2.
    """

    surface: np.ndarray
    estimation: np.ndarray
    kinematic: np.ndarray


def lyapunov_parts(
    S: np.ndarray,
    b_hat: np.ndarray,
    b0: np.ndarray,
    b1: np.ndarray,
    alpha: tuple[float, float],
    e: np.ndarray,
    k_y: float,
) -> LyapunovParts:
    """S (N, 2); b_hat (N, 4) = [b0_hat1, b0_hat2, b1_hat1, b1_hat2]; b0, b1 (2,); e (N, 3)."""
    bb0, bb1 = b_hat[:, B0_HAT] - b0, b_hat[:, B1_HAT] - b1
    return LyapunovParts(
        surface=0.5 * np.sum(S**2, axis=1),
        estimation=0.5 * alpha[0] * np.sum(bb0**2, axis=1)
        + 0.5 * alpha[1] * np.sum(bb1**2, axis=1),
        kinematic=0.5 * (e[:, 0] ** 2 + e[:, 1] ** 2) + (1 - np.cos(e[:, 2])) / k_y,
    )


def share(condition: np.ndarray, where: np.ndarray | None = None) -> float:
    """Fraction of samples (of those selected by ``where``) at which ``condition`` holds."""
    c = condition if where is None else condition[where]
    return float(np.mean(c)) if c.size else float("nan")


def estimates_below(b_hat: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> bool:
    """b_hat <= b at every sample, the assumption of (36); b_hat (N, 4)."""
    return bool(np.all(b_hat[:, B0_HAT] <= b0 + 1e-12) and np.all(b_hat[:, B1_HAT] <= b1 + 1e-12))


@dataclass(frozen=True)
class ReachingCheck:
    """A reaching-time statement that stays finite where (48) does not, for one channel.

    Where the compensation dominates the uncertainty, S_i S_i_dot <= -g_i k2_i
    |S_i|^(1+sigma_i) with g_i = gamma_i |e_z_dot_i|^(gamma_i - 1), so |S_i|^(1-sigma_i)
    falls at rate >= (1 - sigma_i) k2_i g_i. Reaching |S_i| <= tol therefore needs
    ``g_integral`` = int_0^T g_i dt <= ``g_integral_bound`` = (|S_i(0)|^(1-sigma) -
    tol^(1-sigma)) / ((1 - sigma) k2). Turning this into a time needs a lower bound on the
    mean of g_i over the reaching phase (g_i vanishes with e_z_dot_i, which is why no
    uniform eta of (48) exists): ``time_bound`` = g_integral_bound / ``g_mean``, with the
    observed mean standing in for that assumed bound.
    """

    reaching_time_s: float | None
    g_integral: float
    g_integral_bound: float
    g_mean: float
    time_bound_s: float
    holds: bool


def reaching_check(
    t: np.ndarray,
    S: np.ndarray,
    e_z_dot: np.ndarray,
    gamma: float,
    sigma: float,
    k2: float,
    tol: float,
) -> ReachingCheck:
    """The check for one channel: t, S, e_z_dot (N,) along the run."""
    above = np.nonzero(np.abs(S) >= tol)[0]
    if above.size == 0:
        k_reach: int | None = 0
    else:
        k_reach = int(above[-1]) + 1 if int(above[-1]) + 1 < t.size else None
    g = gamma * np.abs(e_z_dot) ** (gamma - 1)
    bound = (abs(S[0]) ** (1 - sigma) - tol ** (1 - sigma)) / ((1 - sigma) * k2)
    bound = max(float(bound), 0.0)
    if k_reach is None:
        return ReachingCheck(None, _integral(g, t), bound, float("nan"), np.inf, False)
    if k_reach == 0:
        return ReachingCheck(float(t[0]), 0.0, bound, float("nan"), 0.0, True)
    integral = _integral(g[: k_reach + 1], t[: k_reach + 1])
    mean = integral / float(t[k_reach] - t[0])
    return ReachingCheck(
        reaching_time_s=float(t[k_reach]),
        g_integral=integral,
        g_integral_bound=bound,
        g_mean=mean,
        time_bound_s=bound / mean if mean > 0 else np.inf,
        holds=integral <= bound,
    )


def _integral(y: np.ndarray, t: np.ndarray) -> float:
    """Trapezoidal integral (np.trapezoid needs NumPy 2; the project allows 1.26)."""
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def total_variation_rate(tau: np.ndarray, duration: float) -> np.ndarray:
    """TV(tau)/T per wheel side, (2,), N m/s; tau (N, 2)."""
    return np.abs(np.diff(tau, axis=0)).sum(axis=0) / duration


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.asarray(x) ** 2)))
