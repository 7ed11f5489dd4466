"""The paper's Figures 3-8 and V(t), as PNG."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; no display is needed or assumed

import matplotlib.pyplot as plt
import numpy as np

from ssmr_codegen.runtime.analysis import wrap
from ssmr_codegen.runtime.config import Scenario
from ssmr_codegen.runtime.engine import Result

WINDOW_COLORS = {
    "mu_x": "tab:orange",
    "mu_y": "tab:green",
    "x_icr": "tab:purple",
    "tau_d": "tab:red",
}


def uncertainty_windows(s: Scenario, r: Result) -> list[tuple[str, float, float]]:
    """Contiguous intervals where each uncertainty is active (nonzero)."""
    active = {
        "mu_x": r.w[:, 0] - s.nominal.mu_x0,
        "mu_y": r.w[:, 1] - s.nominal.mu_y0,
        "x_icr": r.w[:, 2] - s.nominal.x_icr0,
        "tau_d": r.w[:, 4],
    }
    out = []
    for name, d in active.items():
        on = np.abs(d) > 1e-12
        edges = np.flatnonzero(np.diff(np.concatenate([[0], on.astype(int), [0]])))
        for a, b in zip(edges[0::2], edges[1::2], strict=True):
            out.append((name, float(r.t[a]), float(r.t[b - 1])))
    return out


MAX_POINTS = 3000


def decimate(t: np.ndarray, y: np.ndarray, n: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """At most ~2n points keeping each bucket's min and max, so spikes and chattering show."""
    if t.size <= 2 * n:
        return t, y
    k = t.size // n
    m = k * n
    tb, yb = t[:m].reshape(n, k), y[:m].reshape(n, k)
    lo, hi = yb.argmin(axis=1), yb.argmax(axis=1)
    first, second = np.minimum(lo, hi), np.maximum(lo, hi)
    rows = np.arange(n)
    tt = np.column_stack([tb[rows, first], tb[rows, second]]).ravel()
    yy = np.column_stack([yb[rows, first], yb[rows, second]]).ravel()
    return np.concatenate([tt, t[m:]]), np.concatenate([yy, y[m:]])


def _shade(ax: plt.Axes, windows: list[tuple[str, float, float]]) -> None:
    seen = set()
    for name, a, b in windows:
        label = None if name in seen else f"δ{name} active"
        seen.add(name)
        ax.axvspan(a, b, color=WINDOW_COLORS[name], alpha=0.12, label=label, lw=0)


def _finish(fig: plt.Figure, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_figures(s: Scenario, r: Result, V: np.ndarray, out: Path) -> list[Path]:
    """Write the figures into ``out``; returns the files written."""
    t = r.t
    win = uncertainty_windows(s, r)
    files: list[Path] = []

    def series(
        name: str, ylabel: str, lines: list[tuple[np.ndarray, str, str]], fname: str
    ) -> None:
        fig, ax = plt.subplots(figsize=(7, 3.6))
        _shade(ax, win)
        for y, label, style in lines:
            ax.plot(*decimate(t, y), style, label=label, lw=1.2)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(ylabel)
        ax.set_title(name)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
        files.append(out / fname)
        _finish(fig, out / fname)

    series(
        "Fig. 3: velocity",
        "v [m/s]",
        [(r.state("v"), "v", "-"), (r.signal("v_c"), "v_c", "--"), (r.w[:, 6], "v_ref", ":")],
        "fig3_velocity.png",
    )
    series(
        "Fig. 4: angular velocity",
        "ω [rad/s]",
        [
            (r.state("omega"), "ω", "-"),
            (r.signal("omega_c"), "ω_c", "--"),
            (r.w[:, 7], "ω_ref", ":"),
        ],
        "fig4_angular_velocity.png",
    )

    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    for ax, (q, qr, lab) in zip(
        axes,
        (("X", "X_ref", "X [m]"), ("Y", "Y_ref", "Y [m]"), ("theta", "theta_ref", "θ [rad]")),
        strict=True,
    ):
        _shade(ax, win)
        a, b = r.state(q), r.state(qr)
        if q == "theta":
            a, b = wrap(a), wrap(b)
        ax.plot(*decimate(t, a), "-", lw=1.2, label=q)
        ax.plot(*decimate(t, b), "--", lw=1.2, label=qr)
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    axes[0].set_title("Fig. 5: pose (headings wrapped to (-π, π])")
    axes[-1].set_xlabel("t [s]")
    files.append(out / "fig5_pose.png")
    _finish(fig, out / "fig5_pose.png")

    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    every = max(1, t.size // (4 * MAX_POINTS))  # a path has no spikes to preserve
    ax.plot(r.state("X_ref")[::every], r.state("Y_ref")[::every], "--", lw=1.2, label="reference")
    ax.plot(r.state("X")[::every], r.state("Y")[::every], "-", lw=1.2, label="robot")
    ax.plot([r.state("X")[0]], [r.state("Y")[0]], "o", label="start")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("X [m]")
    ax.set_ylabel("Y [m]")
    ax.set_title("Fig. 6: path")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    files.append(out / "fig6_path.png")
    _finish(fig, out / "fig6_path.png")

    series(
        "Fig. 7: torque input",
        "τ [N m]",
        [(r.signal("tau_left"), "τ_left", "-"), (r.signal("tau_right"), "τ_right", "-")],
        "fig7_torque.png",
    )
    series(
        "Fig. 8: sliding surface",
        "S",
        [(r.signal("S_1"), "S_1", "-"), (r.signal("S_2"), "S_2", "-")],
        "fig8_sliding_surface.png",
    )

    fig, ax = plt.subplots(figsize=(7, 3.6))
    _shade(ax, win)
    ax.semilogy(*decimate(t, np.maximum(V, 1e-12)), lw=1.2, label="V(t)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("V")
    ax.set_title("Lyapunov function (32)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    files.append(out / "lyapunov.png")
    _finish(fig, out / "lyapunov.png")
    return files
