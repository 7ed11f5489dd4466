"""The paper's Figures 3-8 and V(t), as PNG, drawn from decimated data (report.series)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; no display is needed or assumed

import matplotlib.pyplot as plt
import numpy as np

from ssmr_codegen.report.series import FigureCollector, FigureData
from ssmr_codegen.runtime.config import Scenario
from ssmr_codegen.runtime.engine import Result

WINDOW_COLORS = {
    "mu_x": "tab:orange",
    "mu_y": "tab:green",
    "x_icr": "tab:purple",
    "tau_d": "tab:red",
}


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


def figure_data(s: Scenario, r: Result, V: np.ndarray | None = None) -> FigureData:
    """:class:`FigureData` of a run kept in memory (V (N+1,) optional)."""
    c = FigureCollector(s)
    for b in r.blocks():
        c.update(b, None if V is None else V[b.k0 : b.k0 + b.t.size])
    return c.result()


def write_figures(d: FigureData, out: Path) -> list[Path]:
    """Write the figures into ``out``; returns the files written."""
    win = d.windows
    files: list[Path] = []

    def series(name: str, ylabel: str, lines: list[tuple[str, str, str]], fname: str) -> None:
        fig, ax = plt.subplots(figsize=(7, 3.6))
        _shade(ax, win)
        for key, label, style in lines:
            ax.plot(*d.lines[key], style, label=label, lw=1.2)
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
        [("v", "v", "-"), ("v_c", "v_c", "--"), ("v_ref", "v_ref", ":")],
        "fig3_velocity.png",
    )
    series(
        "Fig. 4: angular velocity",
        "ω [rad/s]",
        [("omega", "ω", "-"), ("omega_c", "ω_c", "--"), ("omega_ref", "ω_ref", ":")],
        "fig4_angular_velocity.png",
    )

    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    for ax, (q, qr, lab) in zip(
        axes,
        (("X", "X_ref", "X [m]"), ("Y", "Y_ref", "Y [m]"), ("theta", "theta_ref", "θ [rad]")),
        strict=True,
    ):
        _shade(ax, win)
        ax.plot(*d.lines[q], "-", lw=1.2, label=q)
        ax.plot(*d.lines[qr], "--", lw=1.2, label=qr)
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    axes[0].set_title("Fig. 5: pose (headings wrapped to (-π, π])")
    axes[-1].set_xlabel("t [s]")
    files.append(out / "fig5_pose.png")
    _finish(fig, out / "fig5_pose.png")

    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    p = d.path
    ax.plot(p["X_ref"], p["Y_ref"], "--", lw=1.2, label="reference")
    ax.plot(p["X"], p["Y"], "-", lw=1.2, label="robot")
    ax.plot(p["X"][:1], p["Y"][:1], "o", label="start")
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
        [("tau_left", "τ_left", "-"), ("tau_right", "τ_right", "-")],
        "fig7_torque.png",
    )
    series(
        "Fig. 8: sliding surface",
        "S",
        [("S_1", "S_1", "-"), ("S_2", "S_2", "-")],
        "fig8_sliding_surface.png",
    )

    fig, ax = plt.subplots(figsize=(7, 3.6))
    _shade(ax, win)
    ax.semilogy(*d.V, lw=1.2, label="V(t)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("V")
    ax.set_title("Lyapunov function (32)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    files.append(out / "lyapunov.png")
    _finish(fig, out / "lyapunov.png")
    return files
