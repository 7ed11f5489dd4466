"""The paper's design as printed against the corrected one, side by side.

Usage: ``ssmr side-by-side [--plant MODEL] [--set KEY=VALUE ...] [--out FILE.md]
[--figures DIR]`` (or ``python -m ssmr_codegen.side_by_side``)

Runs the ``paper`` and ``paper_sin`` scenarios with the printed design, with the ICR-point
loop alone, and with the corrected design (the controller options of
``scenarios/corrected.toml``), and prints one Markdown table: tracking error after the
transient and after reaching, final error, torque, chattering, reaching time and the fitted
uncertainty bounds. ``--plant`` runs every design on another simulated plant ([plant]
model: constrained, the paper's and the default; slip; mujoco); a design that diverges or
tips the robot over gets a column that says when and why. Writes nothing unless ``--out`` /
``--figures`` are given.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from ssmr_codegen import build, cli, layout
from ssmr_codegen.plants import DECLARATIONS as PLANTS
from ssmr_codegen.plants import DEFAULT as DEFAULT_PLANT
from ssmr_codegen.runtime import analysis, config, engine, tracking
from ssmr_codegen.spec import Spec

# named column ranges of the state x (layout.STATE)
_X = layout.STATE_BLOCK
_Q, _Q_REF, _ETA = (
    _X.slice("X", "Y", "theta"),
    _X.slice("X_ref", "Y_ref", "theta_ref"),
    _X.slice("v", "omega"),
)
_B_HAT = _X.slice("b0_hat1", "b0_hat2", "b1_hat1", "b1_hat2")
_B0_HAT, _B1_HAT = _X.slice("b0_hat1", "b0_hat2"), _X.slice("b1_hat1", "b1_hat2")

SCENARIOS = ("paper", "paper_sin")
#: an a priori bound on |M0^-1 rho| for the paper's uncertainty, m/s^2 and rad/s^2
PRIOR_BOUND = (1.5, 3.5)


def corrected_overrides(base: str = "paper", corrected: str = "corrected") -> list[str]:
    """``--set`` strings that turn ``base`` into ``corrected`` (every key that differs,
    uncertainty excluded), so the corrected controller can run on any scenario."""
    a, b = config.load(base), config.load(corrected)
    out = []
    for section in config.SECTIONS:
        if section == "uncertainty":
            continue
        sa, sb = getattr(a, section), getattr(b, section)
        for f in fields(sb):
            va, vb = getattr(sa, f.name), getattr(sb, f.name)
            if va != vb:
                shown = (
                    f'"{vb}"'
                    if isinstance(vb, str)
                    else repr(list(vb) if isinstance(vb, tuple) else vb)
                )
                out.append(f"{section}.{f.name}={shown}")
    return out


#: design label -> overrides applied to each scenario
DESIGNS: dict[str, Callable[[], list[str]]] = {
    "printed": lambda: [],
    "printed + icr_point": lambda: ['controller.kinematics="icr_point"'],
    "corrected": corrected_overrides,
    # the continuous variant: sat(S/phi) for sgn(S)
    "corrected, saturation": lambda: [
        *corrected_overrides(),
        'controller.compensation="saturation"',
    ],
    # the estimates started at a bound on |M0^-1 rho| (above the fitted [1.25, 3.24]): the
    # sign compensation then dominates the uncertainty from t = 0
    "corrected, b0_hat(0) = bound": lambda: [
        *corrected_overrides(),
        f"initial.b0_hat={list(PRIOR_BOUND)}",
    ],
}


@dataclass(frozen=True)
class Run:
    """One simulated design on one scenario, with everything the table needs (``fault``:
    how a run that stopped ended, its other fields then empty)."""

    scenario: config.Scenario
    result: engine.Result | None
    lyapunov: dict[str, Any]
    row: dict[str, Any]
    parts: tracking.LyapunovParts | None
    V_dot: np.ndarray
    fault: str = ""


#: the row of a run that stopped: how it ended
STOPPED = "run stopped"


def stopped(s: config.Scenario, exc: engine.SimulationFaultError) -> Run:
    """The Run of a design that diverged or tipped the robot over."""
    why = str(exc).removeprefix("simulation stopped ")  # at t = ... s: what (why)
    return Run(s, None, {}, {STOPPED: why}, None, np.zeros(0), why)


def _signals(r: engine.Result, *names: str) -> np.ndarray:
    return np.column_stack([r.signal(n) for n in names])


def _tracked_offset(s: config.Scenario) -> float:
    return Spec.of(s).point_x


def evaluate(s: config.Scenario, lib: build.Library | None = None) -> Run:
    """Simulate ``s`` and compute the side-by-side metrics."""
    r = engine.simulate(s, lib)
    m = analysis.metrics(s, r)
    check = analysis.lyapunov_check(s, r, lib)
    lyap = check.summary
    t, x, sim = r.t, r.x, s.simulation
    after = t >= sim.transient
    err = tracking.position_errors(x[:, _Q], x[:, _Q_REF], _tracked_offset(s))
    # the check's own bounds (22) on M0^-1 rho and its V_dot: the one verdict of simulate
    u_rho = tracking.virtual_uncertainty(_signals(r, "rho_1", "rho_2"), analysis.m0_diag(s))
    b0, b1 = np.array(lyap["bounds"]["b0"]), np.array(lyap["bounds"]["b1"])
    alpha = (s.gains.alpha0, s.gains.alpha1)
    V_dot = check.V_dot
    S = _signals(r, "S_1", "S_2")
    S_dot = _signals(r, "S_1_dot", "S_2_dot")
    t_reach = lyap["reaching_time_observed_s"]
    reached = t >= (t_reach if t_reach is not None else np.inf)
    e = _signals(r, "e_x", "e_y", "e_theta")  # the tracked point's error
    parts = tracking.lyapunov_parts(S, x[:, _B_HAT], b0, b1, alpha, e, s.gains.k_y)
    w_z = _signals(r, "v_c", "omega_c") - x[:, _ETA]  # e_z_dot
    g = s.gains
    reach = [
        tracking.reaching_check(
            t, S[:, i], w_z[:, i], g.gamma[i], g.sigma[i], g.k2[i], sim.reaching_tolerance
        )
        for i in range(2)
    ]
    tau = _signals(r, "tau_left", "tau_right")
    row = {
        "tracked point": "P (X_ICR0)" if _tracked_offset(s) else "centre of mass",
        "final position error, tracked point (m)": float(err.tracked[-1]),
        "RMS position error after 5 s, tracked point (m)": tracking.rms(err.tracked[after]),
        "max position error after 5 s, tracked point (m)": float(err.tracked[after].max()),
        "final distance reference - centre of mass (m)": float(err.com[-1]),
        "final heading error (rad)": m["final_heading_error_rad"],
        "reaching time |S_i| < tol (s)": t_reach,
        "share S^T S_dot <= 0 after reaching": tracking.share(
            np.sum(S * S_dot, axis=1) <= 0, reached
        ),
        "samples with V_dot > 0": lyap["verdict"]["samples_V_dot_positive"],
        "steps at which V rises": lyap["verdict"]["steps_V_rises"],
        "b_hat <= b": lyap["b_hat_below_b_throughout"],
        "b_hat <= b for b0 = max|M0^-1 rho|, b1 = max b1_hat": tracking.estimates_below(
            x[:, _B_HAT], np.abs(u_rho).max(axis=0), x[:, _B1_HAT].max(axis=0)
        ),
        "fitted b0, b1 on M0^-1 rho": f"{_fmt_vec(b0)}, {_fmt_vec(b1)}",
        "final b0_hat, b1_hat": f"{_fmt_vec(x[-1, _B0_HAT])}, {_fmt_vec(x[-1, _B1_HAT])}",
        "TV(tau)/T (N m/s)": _fmt_vec(tracking.total_variation_rate(tau, sim.T)),
        "peak |tau| (N m)": float(np.abs(tau).max()),
        "peak |tau| after 5 s (N m)": float(np.abs(tau[after]).max()),
        "int g_i dt to reaching <= bound (time bound, s)": "; ".join(
            f"{c.g_integral:.3g} <= {c.g_integral_bound:.3g}: {_fmt(c.holds)} "
            f"({c.time_bound_s:.3g})"
            for c in reach
        ),
    }
    return Run(s, r, lyap, row, parts, V_dot)


def _fmt_vec(v: Sequence[float] | np.ndarray) -> str:
    return "[" + ", ".join(f"{float(x):.3g}" for x in v) + "]"


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if v is None:
        return "never"
    if isinstance(v, float):
        shown = f"{v:.3g}"
        # a share just below 1 must not print as 1
        return f"{v:.6g}" if shown == "1" and v < 1 else shown
    return str(v)


def _cell(text: str) -> str:
    """A Markdown table cell: a literal | (as in |S_i|) would end the cell."""
    return text.replace("|", "\\|")


def markdown_table(runs: dict[tuple[str, str], Run]) -> str:
    """One row per metric, one column per (scenario, design); a run that stopped has the
    row :data:`STOPPED` and blank cells elsewhere."""
    keys = list(runs)
    header = "| metric | " + " | ".join(f"{sc}: {d}" for sc, d in keys) + " |"
    lines = [header, "|---" * (len(keys) + 1) + "|"]
    metrics: list[str] = []
    if any(r.fault for r in runs.values()):
        metrics.append(STOPPED)
    for r in runs.values():
        metrics += [m for m in r.row if m not in metrics]
    for metric in metrics:
        cells = " | ".join(
            _cell(_fmt(runs[k].row[metric])) if metric in runs[k].row else "" for k in keys
        )
        lines.append(f"| {_cell(metric)} | {cells} |")
    return "\n".join(lines) + "\n"


HEADER = """\
<!-- written by `python -m ssmr_codegen.side_by_side --out docs/side_by_side.md
--figures docs/figures`; rerun it after changing the controller. -->

# The printed design vs the corrected one, side by side

Columns: scenario and design. `printed` is `paper.toml` / `paper_sin.toml` as shipped (the
paper's design); `printed + icr_point` changes only `kinematics`; `corrected` is the
controller of `scenarios/corrected.toml` (ICR point, `sign` compensation, laws (38)-(41));
`corrected, saturation` swaps in sat(S/phi); the last design also starts b0_hat at a bound
on |M0^-1 rho|. "After 5 s" is after `simulation.transient`; "after reaching" is after every
|S_i| stays below `reaching_tolerance`. The Lyapunov rows are summary.json's verdict: V and
V_dot of (32) with b the smallest mean two-sided bound (22) on M0^-1 rho (what b_hat
estimates) fitted along each run. The argument behind each row is in
derivations/control.md, "The corrected design".
"""


def notes(runs: dict[tuple[str, str], Run]) -> str:
    """What the table shows, with its numbers."""
    p, i = runs[("paper", "printed")].row, runs[("paper", "printed + icr_point")].row
    c, b = runs[("paper", "corrected")].row, runs[("paper", "corrected, b0_hat(0) = bound")].row
    sat = runs[("paper", "corrected, saturation")].row
    pk = "peak |tau| (N m)"
    vp, vc = (r["samples with V_dot > 0"] for r in (p, c))
    e = "final position error, tracked point (m)"
    h = "final heading error (rad)"
    d = "final distance reference - centre of mass (m)"
    ss = "share S^T S_dot <= 0 after reaching"
    tv = "TV(tau)/T (N m/s)"
    return f"""
## Notes

* The ICR-point loop alone removes the structural offset: on `paper` the tracked point's
  final error falls from {p[e]:.3g} m to {i[e]:.3g} m and the heading error from {p[h]:.3g} rad
  to {i[h]:.3g} rad; the centre of mass then runs {i[d]:.3g} m from the reference, the body
  offset |X_ICR0|. The RMS and maximum after 5 s are those of the approach from the initial
  pose (the maximum is at t = 5 s) and of the X_ICR window (25-30 s), the one mismatch the
  loop cannot remove (`kinematic_lyapunov.icr_point_mismatch`); the error is in the
  micrometre range again from about 35 s. On `paper_sin` the mu_x uncertainty keeps varying
  to the end, so the final error is larger than on `paper`.
* V_dot <= 0 fails at {vp} samples of the printed design on `paper` and at {vc} of the
  corrected one: it discriminates little, because where b_hat < b the estimation term
  alpha (b_hat - b)^T
  b_hat_dot <= 0 dominates (b_hat_dot >= 0), and where b_hat >= b the compensation does.
  S^T S_dot <= 0 is the informative part: {p[ss]:.3g} (printed), {c[ss]:.3g} (corrected),
  {b[ss]:.3g} with b0_hat started at a bound on |M0^-1 rho| (the `sign` compensation then
  dominates the uncertainty from t = 0; final error {b[e]:.3g} m).
* b_hat <= b of (36) fails against the smallest fitted bounds for every design: those set a
  component of b0 or b1 to 0, while (38)-(41) make every estimate positive from t = 0. It holds
  for the constant bound b0 = max|M0^-1 rho| (with b1 = max b1_hat) unless the estimates are
  started at or above the bound, which is what makes S^T S_dot <= 0 hold. The corrected
  argument needs neither (control.md).
* The `sign` compensation costs chattering: TV(tau)/T {c[tv]} N m/s against {p[tv]} for the
  printed design; `saturation` (phi = 0.05) gives {sat[tv]} N m/s with a final error of
  {sat[e]:.3g} m, its argument holding outside the layer only. Peak torques are set by the
  start from rest ({p[pk]:.4g} N m printed, {c[pk]:.4g} N m corrected).
* The finite-time bound (48) stays infinite (eta = min Gamma_i = 0 at t = 0). The last row is
  the finite statement that replaces it, per channel: the g-weighted reaching time
  int g_i dt against (|S_i(0)|^(1-sigma) - tol^(1-sigma)) / ((1 - sigma) k2), and in brackets
  the time bound it gives with the observed mean of g_i standing in for the assumed lower
  bound (compare the observed reaching time above).
"""


def plant_of(runs: dict[tuple[str, str], Run]) -> str:
    """The [plant] model the runs ran on."""
    return next(iter(runs.values())).scenario.plant.model


def document(runs: dict[tuple[str, str], Run]) -> str:
    """The Markdown document: the header, the table and, on the paper's plant, the notes
    (their sentences are about its runs); on another plant a line naming it."""
    plant = plant_of(runs)
    if plant == DEFAULT_PLANT and not any(r.fault for r in runs.values()):
        return HEADER + "\n" + markdown_table(runs) + notes(runs)
    head = (
        f'\nEvery run on the `{plant}` plant (`[plant] model = "{plant}"`; '
        "docs/physics.md); the controllers keep the paper's nominal model.\n"
    )
    return HEADER + head + "\n" + markdown_table(runs)


def run_all(
    lib: build.Library | None = None, plant: str = DEFAULT_PLANT, extra: Sequence[str] = ()
) -> dict[tuple[str, str], Run]:
    """Every design on every scenario, on ``plant``, with the ``extra`` overrides after the
    design's (a design that stops gets a :func:`stopped` Run)."""
    on = [] if plant == DEFAULT_PLANT else [f'plant.model="{plant}"']
    runs = {}
    for sc in SCENARIOS:
        for design, overrides in DESIGNS.items():
            s = config.load(sc, [*overrides(), *on, *extra])
            try:
                runs[(sc, design)] = evaluate(s, lib)
            except engine.SimulationFaultError as exc:
                runs[(sc, design)] = stopped(s, exc)
    return runs


def lyapunov_parts_figure(run: Run, title: str) -> Any:
    """The parts of V and V_k on a log scale, V_dot > 0 marked; a matplotlib Figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    assert run.result is not None and run.parts is not None, "a run that stopped"
    t, p = run.result.t, run.parts
    fig, ax = plt.subplots(figsize=(8, 4.5))
    floor = 1e-16  # log scale: exact zeros drawn at the floor
    for y, label in (
        (p.surface, r"$\frac{1}{2} S^T S$"),
        (p.estimation, r"estimation $\frac{\alpha}{2}|\hat b - b|^2$"),
        (p.kinematic, r"$V_k$ (tracked point)"),
    ):
        ax.semilogy(t, np.maximum(y, floor), label=label, lw=1)
    bad = run.V_dot > 0
    if bad.any():
        ax.fill_between(t, floor, 1e8, where=bad, color="tab:red", alpha=0.15, lw=0,
                        label=r"$\dot V > 0$")  # fmt: skip
    ax.set_xlabel("t (s)")
    ax.set_title(f"{title} ({'V_dot > 0 shaded' if bad.any() else 'V_dot <= 0 throughout'})")
    ax.set_ylim(floor, None)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return fig


def path_figure(run: Run, title: str) -> Any:
    """Reference, tracked point and centre of mass in the plane; a matplotlib Figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    assert run.result is not None, "a run that stopped"
    x = run.result.x
    offset = _tracked_offset(run.scenario)
    fig, ax = plt.subplots(figsize=(6, 6))
    ax.plot(x[:, _X.index("X_ref")], x[:, _X.index("Y_ref")], "k--", lw=1, label="reference")
    ax.plot(x[:, _X.index("X")], x[:, _X.index("Y")], lw=1, label="centre of mass")
    if offset:
        p = tracking.body_point(x[:, _Q], offset)
        ax.plot(p[:, 0], p[:, 1], lw=1, label="ICR point P (tracked)")
    ax.set_aspect("equal")
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return fig


#: the figures --figures writes, by (scenario, design)
FIGURES = {
    (sc, design): (
        f"path_{sc}_{design.replace(' ', '').replace('+', '_')}.png",
        f"lyapunov_parts_{sc}_{design.replace(' ', '').replace('+', '_')}.png",
    )
    for sc, design in (("paper", "printed"), ("paper", "corrected"))
}
#: the first line of every document written with --out
DOCUMENT_HEAD = HEADER.splitlines()[0].split("--out")[0].encode()


def _ours_document(data: bytes) -> bool:
    return data.startswith(DOCUMENT_HEAD)


def _ours_figure(data: bytes) -> bool:
    """A PNG drawn by matplotlib (as every figure of this command is)."""
    from ssmr_codegen import fsutil

    head = data[:256]
    return head.startswith(fsutil.PNG_MAGIC) and (
        b"Software\x00Matplotlib" in head or b"Software\x00ssmr-codegen" in head
    )


def _check_targets(args: Any) -> None:
    """Refuse, before the runs, targets that would not be written (see _write)."""
    from ssmr_codegen import session

    if args.out is not None:
        session.check_target_file("--out", args.out, _ours_document, "a side_by_side document")
    if args.figures is not None:
        session.check_path_text("--figures", args.figures)
        folder = Path(args.figures)
        if os.path.lexists(folder) and (folder.is_symlink() or not folder.is_dir()):
            raise session.CommandError(f"--figures {args.figures}: exists and is not a folder")
        for names in FIGURES.values():
            for name in names:
                session.check_target_file(
                    "--figures", str(folder / name), _ours_figure, "a figure of side_by_side"
                )


def main(argv: list[str] | None = None) -> int:
    from ssmr_codegen import session

    parser = cli.Parser(prog=cli.prog("python -m ssmr_codegen.side_by_side"), description=__doc__)
    parser.add_argument(
        "--out",
        help="write the Markdown table to this file (an existing file is replaced only if "
        "this command wrote it)",
    )
    parser.add_argument("--figures", help="write the Lyapunov-parts PNGs into this folder")
    parser.add_argument(
        "--plant",
        default=DEFAULT_PLANT,
        help=f"the simulated plant of every run: {', '.join(PLANTS)} (default {DEFAULT_PLANT})",
    )
    cli.add_overrides(parser, "override a scenario value for every run (repeatable)")

    def body(args: argparse.Namespace, state: dict[str, Any]) -> int:
        import io

        _check_targets(args)
        if args.plant not in PLANTS:
            raise session.CommandError(
                f"--plant {args.plant}: unknown; available: {', '.join(PLANTS)}"
            )
        # every run's scenario is checked before the first one runs
        on = [] if args.plant == DEFAULT_PLANT else [f'plant.model="{args.plant}"']
        for sc in SCENARIOS:
            for overrides in DESIGNS.values():
                config.load(sc, [*overrides(), *on, *args.overrides])
        try:
            lib = build.load()
        except (build.BuildError, OSError) as exc:
            raise session.CommandError(str(exc).splitlines()[0], cli.EXIT_BUILD) from None
        runs = run_all(lib, args.plant, args.overrides)
        text = document(runs)
        sys.stdout.write(text)
        if args.out:
            session.write_file_atomically(
                "--out", args.out, text.encode("utf-8"), _ours_document, "a side_by_side document"
            )
        if args.figures:
            folder = Path(args.figures)
            for (sc, design), (path_png, parts_png) in FIGURES.items():
                run = runs[(sc, design)]
                if run.result is None:  # it stopped: no figure (the table says when)
                    continue
                for name, fig in (
                    (path_png, path_figure(run, f"{sc}: {design}")),
                    (parts_png, lyapunov_parts_figure(run, f"{sc}: {design}")),
                ):
                    buf = io.BytesIO()
                    fig.savefig(buf, format="png", dpi=110)
                    session.write_file_atomically(
                        "--figures", str(folder / name), buf.getvalue(), _ours_figure,
                        "a figure of side_by_side",
                    )  # fmt: skip
        return 0

    return session.command(argv, parser.parse_args, body)


if __name__ == "__main__":
    sys.exit(main())
