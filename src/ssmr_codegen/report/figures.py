"""The paper's Figures 3-8 and V(t), as PNG, drawn from decimated data (report.series)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ssmr_codegen.report.series import FigureCollector, FigureData
from ssmr_codegen.runtime.config import Scenario
from ssmr_codegen.runtime.engine import Result

WINDOW_COLORS = {
    "mu_x": "tab:orange",
    "mu_y": "tab:green",
    "x_icr": "tab:purple",
    "tau_d": "tab:red",
}


def _shade(ax: Axes, windows: list[tuple[str, float, float]]) -> None:
    seen = set()
    for name, a, b in windows:
        label = None if name in seen else f"δ{name} active"
        seen.add(name)
        ax.axvspan(a, b, color=WINDOW_COLORS[name], alpha=0.12, label=label, lw=0)


#: fixed margins (fractions of the figure) instead of tight_layout, which costs about as
#: much as drawing the figure; the labels used here fit in them
MARGINS = {"left": 0.11, "right": 0.97, "bottom": 0.13, "top": 0.91}


def _figure(width: float, height: float) -> Figure:
    """A figure drawn straight onto an Agg canvas: pyplot's figure manager and its global
    state are not needed for files (and cost import and drawing time)."""
    fig = Figure(figsize=(width, height))
    FigureCanvasAgg(fig)
    return fig


def _finish(fig: Figure, path: Path, **margins: float) -> None:
    fig.subplots_adjust(**(MARGINS | margins))
    fig.savefig(path, dpi=110)


def figure_data(
    s: Scenario,
    r: Result,
    V: np.ndarray | None = None,
    V_dot: np.ndarray | None = None,
    verdict: dict[str, Any] | None = None,
) -> FigureData:
    """:class:`FigureData` of a run kept in memory (V, V_dot (N+1,) and the Lyapunov
    verdict optional)."""
    c = FigureCollector(s)
    for b in r.blocks():
        sl = slice(b.k0, b.k0 + b.t.size)
        c.update(b, None if V is None else V[sl], None if V_dot is None else V_dot[sl])
    d = c.result()
    if verdict is not None:
        d.verdict = verdict
    return d


#: the figures, in the order write_figures draws them
FIGURES = (
    "fig3_velocity.png",
    "fig4_angular_velocity.png",
    "fig5_pose.png",
    "fig6_path.png",
    "fig7_torque.png",
    "fig8_sliding_surface.png",
    "lyapunov.png",
    "fig9_torque_commanded.png",  # sampled mode only
    "fig10_measurement.png",  # sampled mode only
)


def write_figures(d: FigureData, out: Path, only: frozenset[str] | None = None) -> list[Path]:
    """Write the figures (all, or those named in ``only``) into ``out``; returns the files."""
    win = d.windows
    files: list[Path] = []

    def wanted(fname: str) -> bool:
        return only is None or fname in only

    def series(name: str, ylabel: str, lines: list[tuple[str, str, str]], fname: str) -> None:
        if not wanted(fname):
            return
        fig = _figure(7, 3.6)
        ax = fig.subplots()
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

    if wanted("fig5_pose.png"):
        _pose(d, out, files)
    if wanted("fig6_path.png"):
        _path(d, out, files)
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
    if wanted("lyapunov.png"):
        _lyapunov(d, out, files)
    if d.sampled:  # where command and measurement differ from what the robot got and did
        series(
            "Commanded (law) vs applied torque",
            "τ [N m]",
            [("tau_cmd_left", "τ_cmd left", ":"), ("tau_cmd_right", "τ_cmd right", ":"),
             ("tau_left", "τ left (applied)", "-"), ("tau_right", "τ right (applied)", "-")],
            "fig9_torque_commanded.png",
        )  # fmt: skip
        series(
            "Measurement vs truth",
            "v [m/s], ω [rad/s]",
            [("v_meas", "v measured", "."), ("v", "v", "-"),
             ("omega_meas", "ω measured", "."), ("omega", "ω", "-")],
            "fig10_measurement.png",
        )  # fmt: skip
    if d.plant and wanted(CONTACT_FIGURE):
        _contact(d, out, files)
    return files


#: a plant with contact (MuJoCo): tilt, normal forces and the emergent X_ICR
CONTACT_FIGURE = "fig11_contact.png"


def _contact(d: FigureData, out: Path, files: list[Path]) -> None:
    fig = _figure(7, 7.2)
    axes = fig.subplots(3, 1, sharex=True)
    # a planar plant (slip) has no tilt: its panel says so instead of failing
    tilts = [k for k in ("roll", "pitch", "tilt") if k in d.plant]
    for angle in tilts:
        t, y = d.plant[angle]
        axes[0].plot(t, np.degrees(y), label=angle, lw=1.0)
    if not tilts:
        axes[0].text(
            0.5, 0.5, "planar plant: no tilt", ha="center", va="center", transform=axes[0].transAxes
        )
    axes[0].set_ylabel("angle [deg]")
    axes[0].set_title("Chassis tilt, wheel loads and the emergent X_ICR")
    for key in sorted(k for k in d.plant if k.startswith("N_")):
        axes[1].plot(*d.plant[key], label=key, lw=0.8)
    axes[1].set_ylabel("normal force [N]")
    t, y = d.plant["x_icr_emergent"]
    axes[2].plot(t, y, ".", ms=1.5, label="X_ICR = -v_y/ω")
    axes[2].axhline(d.x_icr0, color="k", ls=":", lw=1.0, label="X_ICR0 (controller)")
    axes[2].set_ylim(-1.0, 1.0)
    axes[2].set_ylabel("X_ICR [m]")
    axes[2].set_xlabel("t [s]")
    for ax in axes:
        _shade(ax, d.windows)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    files.append(out / CONTACT_FIGURE)
    _finish(fig, out / CONTACT_FIGURE)


def _pose(d: FigureData, out: Path, files: list[Path]) -> None:
    win = d.windows
    fig = _figure(7, 7)
    axes = fig.subplots(3, 1, sharex=True)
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
    _finish(fig, out / "fig5_pose.png", bottom=0.07, top=0.95, hspace=0.12)


def _path(d: FigureData, out: Path, files: list[Path]) -> None:
    fig = _figure(5.5, 5.5)
    ax = fig.subplots()
    p = d.path
    ax.plot(p["X_ref"], p["Y_ref"], "--", lw=1.2, label="reference")
    if d.tracked_point == "icr_point":
        ax.plot(p["X"], p["Y"], "-", lw=1.0, label="centre of mass")
        ax.plot(p["P_X"], p["P_Y"], "-", lw=1.2, label="tracked point P (x = X_ICR0)")
    else:
        ax.plot(p["X"], p["Y"], "-", lw=1.2, label="robot (centre of mass)")
    ax.plot(p["X"][:1], p["Y"][:1], "o", label="start")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("X [m]")
    ax.set_ylabel("Y [m]")
    ax.set_title("Fig. 6: path")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    files.append(out / "fig6_path.png")
    _finish(fig, out / "fig6_path.png", left=0.14, bottom=0.1, top=0.93)


def _lyapunov(d: FigureData, out: Path, files: list[Path]) -> None:
    """V of (32) (its parts faint) and V_dot itself, the samples that break the verdict
    marked in red: V_dot > 0, and where the recorded V rises. The title is the run's one
    verdict (analysis.LyapunovPass.verdict) and the bound it assumes."""
    win = d.windows
    fig = _figure(7, 5.2)
    ax, ax_d = fig.subplots(2, 1, sharex=True)
    _shade(ax, win)
    labels = {
        "surface": "½ SᵀS",
        "estimation": "½ α₀|b̂₀ − b₀|² + ½ α₁|b̂₁ − b₁|²",
        "kinematic": "V_k = ½(e_x² + e_y²) + (1 − cos e_θ)/k_y",
    }
    for key, label in labels.items():
        if key in d.parts:
            ax.semilogy(*d.parts[key], lw=0.8, alpha=0.45, label=label)
    if d.V[0].size:
        ax.semilogy(*d.V, lw=1.3, color="k", label="V(t) of (32)")
    if d.V_rise_count:
        ax.plot(
            d.V_rise_t,
            np.full(d.V_rise_t.size, 0.04),
            "|",
            color="tab:red",
            ms=6,
            transform=ax.get_xaxis_transform(),
            label=f"V rises ({d.V_rise_count} steps)",
        )
    ax.set_ylabel("V")
    ax.grid(alpha=0.3, which="both")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=5.5, loc="center right", ncol=2, framealpha=0.8)
    for name, a, b_ in win:
        ax_d.axvspan(a, b_, color=WINDOW_COLORS[name], alpha=0.12, lw=0)
    if d.V_dot[0].size:
        ax_d.plot(*d.V_dot, lw=0.9, color="tab:blue", label="V̇ of (32)")
    if d.V_dot_positive_count:
        tv, vv = d.V_dot
        ax_d.plot(
            tv[vv > 0],
            vv[vv > 0],
            "o",
            color="tab:red",
            ms=3,
            label=f"V̇ > 0 ({d.V_dot_positive_count} samples)",
        )
    ax_d.axhline(0.0, color="k", lw=0.6)
    # symmetric log: the decrease spans decades, and the few positive samples stay visible
    ax_d.set_yscale("symlog", linthresh=1e-3)
    ax_d.set_xlabel("t [s]")
    ax_d.set_ylabel("V̇ [1/s]" if not d.sampled else "V̇ (continuous-time expr.)")
    ax_d.grid(alpha=0.3, which="both")
    if ax_d.get_legend_handles_labels()[0]:
        ax_d.legend(fontsize=6, loc="upper right")
    v = d.verdict
    title = "Lyapunov function (32)"
    if v:
        title += ": " + v["statement"]
        sub = f"b of (22) fitted on this run's M0⁻¹ρ: b0 = {v['b0']}, b1 = {v['b1']}"
        if d.sampled:
            sub += "; sampled mode: the verdict is on V, V̇ is not dV/dt"
        ax.set_title(sub, fontsize=7)
    fig.suptitle(title, fontsize=9)
    files.append(out / "lyapunov.png")
    _finish(fig, out / "lyapunov.png", top=0.9, bottom=0.09, hspace=0.25)
