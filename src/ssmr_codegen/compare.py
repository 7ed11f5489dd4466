"""python -m ssmr_codegen.compare: one scenario through several controllers, side by side.

Each controller runs as `simulate` would run it (its full results folder is kept under the
comparison folder); comparison.md and comparison.csv hold one row per controller, and
overlay figures show the position error (log scale), the torques and the paths. A
controller that diverges gets a row that says so; the comparison still finishes.

Exit status: 0 done, 1 a full disk or a killed figure worker (nothing written), 2 bad
input (nothing written), 4 no compiled library, 130/143 interrupted (nothing written).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path
from typing import Any

from ssmr_codegen import build, cli, comparison, fsutil, runner, session
from ssmr_codegen.cli import EXIT_BUILD, EXIT_CONFIG
from ssmr_codegen.comparison import COLUMNS, WITHOUT_SURFACE, controller_presets, row_from
from ssmr_codegen.report import render
from ssmr_codegen.runtime import config, engine

__all__ = ["COLUMNS", "WITHOUT_SURFACE", "controller_presets", "main", "row_from"]

TOOL, KIND, FORMAT_VERSION = "ssmr-codegen", "compare", 1
MARKER = "comparison.json"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = cli.Parser(
        prog=cli.prog("python -m ssmr_codegen.compare"),
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--config", default="paper", help="scenario name or TOML path (default paper)")
    p.add_argument("--controllers", default="all", help="all, or a comma-separated list")
    p.add_argument(
        "--out",
        default=None,
        help="comparison folder; default results/compare-NAME, "
        "then -A+B with --controllers A,B, then the --set hash",
    )
    cli.add_overrides(p, "override a scenario value for every controller (repeatable)")
    p.add_argument("--no-plots", action="store_true", help="skip all figures")
    return p.parse_args(argv)


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}" if math.isfinite(v) else str(v)
    return str(v)


def write_tables(folder: Path, rows: list[dict[str, Any]], scenario: config.Scenario) -> None:
    with (folder / "comparison.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([c + (f" [{u}]" if u else "") for c, u, _ in COLUMNS])
        for r in rows:
            w.writerow(["" if r.get(c) is None else r.get(c) for c, _, _ in COLUMNS])
    sim = scenario.simulation
    lines = [
        f"# Controller comparison: {scenario.name}",
        "",
        f"{scenario.description}. T = {sim.T:g} s, dt = {sim.dt:g} s; errors after the "
        f"transient ({sim.transient:g} s) are of the point each law tracks; IAE, ISE, ITAE over "
        "the whole run; chattering is TV(tau)/T averaged over the two sides; reaching time is "
        f"when both |S_i| stay below {sim.reaching_tolerance:g}.",
        "",
        "| "
        + " | ".join(c.replace("_", " ") + (f" [{u}]" if u else "") for c, u, _ in COLUMNS)
        + " |",
        "|" + "---|" * len(COLUMNS),
    ]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r.get(c)) for c, _, _ in COLUMNS) + " |")
    fsutil.atomic_write_text(folder / "comparison.md", "\n".join(lines) + "\n")


def write_overlays(folder: Path, names: list[str], scenario: config.Scenario) -> None:
    """Position error (log), torques and paths of every controller that finished."""
    import h5py
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from ssmr_codegen.report.series import Decimator
    from ssmr_codegen.report.styles import law_styles

    # every controller its own colour, dash and marker, narrower lines drawn later: a law
    # whose curve equals another's stays visible beneath it
    styles = law_styles(names)
    fig_e, ax_e = plt.subplots(figsize=(7, 3.6))
    fig_t, ax_t = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True)
    fig_p, ax_p = plt.subplots(figsize=(5.5, 5.5))
    ref_drawn = False
    for name in names:
        path = folder / name / "timeseries.h5"
        if not path.exists():
            continue
        with h5py.File(path, "r") as f:
            n = f["t"].shape[0]
            cols = ("e", "tau_left", "tau_right")
            d = Decimator(n, cols)
            every = max(1, n // 8000)
            px: list[np.ndarray] = []
            py: list[np.ndarray] = []
            rx: list[np.ndarray] = []
            ry: list[np.ndarray] = []
            for k in range(0, n, 65536):
                sl = slice(k, k + 65536)
                t = f["t"][sl]
                e = np.maximum(np.hypot(f["e_x"][sl], f["e_y"][sl]), 1e-12)
                d.update(t, np.column_stack([e, f["tau_left"][sl], f["tau_right"][sl]]))
                pick = (np.arange(k, k + t.size) % every) == 0
                for lst, col in ((px, "X"), (py, "Y"), (rx, "X_ref"), (ry, "Y_ref")):
                    lst.append(f[col][sl][pick])
        lines = d.result()
        st = styles[name]
        ax_e.semilogy(*lines["e"], label=name, **st)
        ax_t[0].plot(*lines["tau_left"], label=name, **st)
        ax_t[1].plot(*lines["tau_right"], label=name, **st)
        if not ref_drawn:
            ax_p.plot(np.concatenate(rx), np.concatenate(ry), "k--", lw=1.0, label="reference")
            ref_drawn = True
        ax_p.plot(np.concatenate(px), np.concatenate(py), label=f"{name} (centre of mass)", **st)
    ax_e.set(
        xlabel="t [s]",
        ylabel="position error of the tracked point [m]",
        title=f"{scenario.name}: position error",
    )
    ax_t[0].set(ylabel="τ_left [N m]", title=f"{scenario.name}: torques")
    ax_t[1].set(xlabel="t [s]", ylabel="τ_right [N m]")
    ax_p.set(xlabel="X [m]", ylabel="Y [m]", title=f"{scenario.name}: paths")
    ax_p.set_aspect("equal", adjustable="datalim")
    for ax in (ax_e, *ax_t, ax_p):
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7, loc="upper right")
    for fig, fname in ((fig_e, "position_error.png"), (fig_t, "torque.png"), (fig_p, "path.png")):
        fig.tight_layout()
        fig.savefig(folder / fname, dpi=110)
        plt.close(fig)


#: the files of a comparison folder, exactly, each with its first bytes
COMPARISON_FILES = {
    MARKER: b"",
    "comparison.md": b"",
    "comparison.csv": b"",
    "position_error.png": fsutil.PNG_MAGIC,
    "torque.png": fsutil.PNG_MAGIC,
    "path.png": fsutil.PNG_MAGIC,
}


def is_comparison_folder(folder: Path) -> tuple[bool, str]:
    """Whether ``folder`` may be replaced: empty, or a comparison holding only its tables,
    figures (exact names, regular files) and one results folder per controller it names."""
    from ssmr_codegen.report.outputs import is_results_folder

    marker: dict[str, Any] = {}

    def ours(m: object) -> bool:
        if isinstance(m, dict) and m.get("tool") == TOOL and m.get("kind") == KIND:
            marker.update(m)
            return True
        return False

    def belongs(p: Path) -> bool:
        if p.name in COMPARISON_FILES:
            return fsutil.is_regular_file(p, COMPARISON_FILES[p.name])
        names = marker.get("controllers")
        if not isinstance(names, list) or p.name not in names:
            return False
        return p.is_dir() and not p.is_symlink() and is_results_folder(p)[0]

    return fsutil.replaceable_folder(folder, MARKER, ours, belongs, f"a {TOOL} comparison")


def default_name(scenario: str, names: list[str], default: list[str], overrides: list[str]) -> str:
    """compare-NAME: with the controllers when they are not the default set (so a run of a
    few laws never replaces the five-law results), and the overrides' tag, as simulate."""
    name = f"compare-{scenario}"
    if names != default:
        name += "-" + "+".join(names)
    if overrides:
        name += "-" + cli.overrides_tag(overrides)
    return name


def _run(args: argparse.Namespace, state: dict[str, Any]) -> int:
    if not args.no_plots:
        # first: the drawers import matplotlib while the comparison is set up (forked before
        # the folder is locked); one renderer draws every law's figures
        state["renderer"] = render.Renderer()
    every = args.controllers == "all"
    plan = comparison.plan(
        args.config, None if every else args.controllers.split(","), args.overrides
    )
    scenario, names = plan.scenario, list(plan.controllers)
    name = default_name(scenario.name, names, list(plan.presets), args.overrides)
    out = Path(args.out) if args.out is not None else Path("results") / name
    ses = state["session"] = session.OutputSession(args.out, out, is_comparison_folder)
    ses.open()
    folder, staging = ses.out, ses.staging
    assert staging is not None
    try:
        lib = build.load()
    except (build.BuildError, OSError) as exc:
        raise session.CommandError(str(exc).splitlines()[0], EXIT_BUILD) from None

    def said(row: comparison.Row) -> None:
        done = "diverged" if row.diverged else "done"
        print(f"  {row.controller}: {row.fault if row.diverged is None else done}", file=sys.stderr)

    try:
        result = comparison.run(
            plan, lib, folder=staging, renderer=state.get("renderer"), on_row=said
        )
    except engine.SimulationFaultError as exc:  # not finite at the first step: a bad input
        raise session.CommandError(
            runner.at_start_message(scenario, exc, True), EXIT_CONFIG
        ) from None
    rows = [r.as_dict() for r in result.rows]
    write_tables(staging, rows, scenario)
    if not args.no_plots:
        write_overlays(staging, names, scenario)
    marker = {
        "tool": TOOL,
        "kind": KIND,
        "format_version": FORMAT_VERSION,
        "scenario": scenario.name,
        "controllers": names,
        "overrides": args.overrides,
        "rows": rows,
        "seconds": result.seconds,
    }
    fsutil.atomic_write_text(staging / MARKER, json.dumps(marker, indent=2, default=str) + "\n")
    ses.commit()
    print(f"comparison of {', '.join(names)} on {scenario.name}: {out}/comparison.md")
    print((folder / "comparison.md").read_text())
    return 0


def main(argv: list[str] | None = None) -> int:
    return session.command(argv, parse_args, _run)


if __name__ == "__main__":
    sys.exit(main())
