"""python -m ssmr_codegen.simulate: run a scenario, check Lyapunov, write results.

The results go into one folder (default results/NAME, or results/NAME-HASH when --set is
used, HASH naming the overrides). An existing folder is replaced only if it is empty or
holds the results of an earlier run (its summary.json says so); anything else is refused.
Files appear all at once: the run writes into a staging folder that replaces the old one.

Exit status: 0 success, 1 the machine failed the run (a full disk, a killed figure
worker; nothing written), 2 bad input (nothing written), 3 the run diverged (nothing
written), 4 the compiled library is missing and cannot be built, 130/143 interrupted by
SIGINT/SIGTERM (nothing written).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

if __name__ == "__main__":
    # the command does no linear algebra that BLAS threads would speed up, and OpenBLAS's
    # idle threads spin for a while after numpy is imported: about 0.1 s of CPU that the
    # figure drawers need on a two-core machine. Set before numpy's first import; a
    # setting of the caller's wins.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from ssmr_codegen import build, cli, runner, session
from ssmr_codegen.cli import EXIT_BUILD, EXIT_CONFIG, EXIT_FAULT
from ssmr_codegen.controllers import DECLARATIONS, DEFAULT
from ssmr_codegen.report import render
from ssmr_codegen.runtime import config, engine, feasibility


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = cli.Parser(
        prog=cli.prog("python -m ssmr_codegen.simulate"),
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--config",
        default=None,
        help="shipped scenario name ("
        + ", ".join(config.shipped_scenarios())
        + ") or path to a TOML file; default: paper",
    )
    p.add_argument(
        "--out",
        default=None,
        help="output folder; default results/NAME (results/NAME-HASH with --set). An "
        "existing folder is replaced only if it is empty or holds earlier results",
    )
    cli.add_overrides(p, "override a scenario value, e.g. --set gains.k_x=2 (repeatable)")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    return p.parse_args(argv)


def default_out(scenario: config.Scenario, overrides: list[str]) -> Path:
    name = scenario.name + (f"-{cli.overrides_tag(overrides)}" if overrides else "")
    return Path("results") / name


def check_out(raw: str | None, out: Path) -> Path:
    """:func:`cli.check_out` for results of simulate."""
    from ssmr_codegen.report.outputs import is_results_folder

    return cli.check_out(raw, out, is_results_folder)


def _fmt(v: Any) -> str:
    if v is None:
        return "never"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def print_summary(
    name: str,
    m: dict[str, Any],
    lyap: dict[str, Any] | None,
    timings: dict[str, float],
    out: Path,
    law: str = DEFAULT,
) -> None:
    """The run's summary lines. The reaching time is shown only for a law whose declaration
    has a sliding surface, the Lyapunov section only for one with a Lyapunov function
    (``lyap`` is None then)."""
    decl = DECLARATIONS[law]
    rows: list[tuple[str, Any]] = [
        ("position error RMS after transient [m]", m["position_error_rms_after_transient_m"]),
        ("position error max after transient [m]", m["position_error_max_after_transient_m"]),
        ("final position error [m]", m["final_position_error_m"]),
        ("final heading error [rad]", m["final_heading_error_rad"]),
        ("max |tau| [N m]", m["max_abs_torque_Nm"]),
        ("max |tau| after transient [N m]", m["max_abs_torque_after_transient_Nm"]),
        ("chattering index TV(tau)/T [N m/s]", m["chattering_index_Nm_per_s"]),
        ("control energy int tau^T tau dt [N^2 m^2 s]", m["control_energy_N2m2s"]),
    ]
    if decl.surface:
        rows.append(("reaching time |S_i| < tol [s]", m["reaching_time_s"]))
    if lyap is not None:
        rows += _lyapunov_rows(lyap)
    rows += [
        ("simulation loop [ms]", 1e3 * timings["loop_s"]),
        ("closed-loop RK4 steps per second", timings["steps_per_s"]),
        ("whole command [s]", timings["total_s"]),
    ]
    width = max(len(k) for k, _ in rows)
    print(f"scenario {name}: results in {out}")
    for k, v in rows:
        print(f"  {k:<{width}}  {_fmt(v)}")
    if lyap is None:
        print(f"  note: {no_lyapunov_note(law)}")
        return
    verdict = lyap["verdict"]
    if verdict["control_periods_V_rises"] is not None or (
        verdict["steps_V_rises"] and not verdict["samples_V_dot_positive"]
    ):  # sampled mode, or V rising where V_dot says it falls: what V_dot means here
        print(f"  note: {verdict['meaning']}")
    if "note" in lyap:
        print(f"  note: {lyap['note']}")


def no_lyapunov_note(law: str) -> str:
    """Why a run of ``law`` has no Lyapunov section, no lyapunov.png and NaN V, V_dot."""
    decl = DECLARATIONS[law]
    what = "Lyapunov function" + ("" if decl.surface else " and no sliding surface")
    tail = "" if decl.surface else ", its recorded S is the velocity error e_z_dot"
    return f"{law} declares no {what}: no Lyapunov verdict, the series' V and V_dot are NaN{tail}"


def _lyapunov_rows(lyap: dict[str, Any]) -> list[tuple[str, Any]]:
    worst = lyap["worst_V_dot"][:3]
    return [
        ("Lyapunov (32)", lyap["verdict"]["statement"]),
        ("  with b fitted on this run's M0^-1 rho: b0", lyap["bounds"]["b0"]),
        ("  b1", lyap["bounds"]["b1"]),
        ("share of time with S^T S_dot <= 0", lyap["share_S_S_dot_nonpositive"]),
        ("b_hat <= b throughout (assumed in (36))", lyap["b_hat_below_b_throughout"]),
        (
            "worst V_dot [1/s] at t [s]",
            ", ".join(f"{e['V_dot']:.3g} at {e['t_s']:.3f}" for e in worst) or "none",
        ),
        ("observed reaching time [s]", lyap["reaching_time_observed_s"]),
        (
            "bound (48) as printed / corrected [s]",
            "infinite (eta = min Gamma_i reaches 0)"
            if lyap["reaching_time_bound_48_printed_s"] is None
            else _fmt(
                [
                    lyap["reaching_time_bound_48_printed_s"],
                    lyap["reaching_time_bound_48_corrected_s"],
                ]
            ),
        ),
    ]


def _progress(label: str, t0: float) -> Callable[[int, int], None] | None:
    """A one-line progress report on a terminal (runs done, rate, time left)."""
    if not sys.stderr.isatty():
        return None

    def report(done: int, total: int) -> None:
        elapsed = time.perf_counter() - t0
        if elapsed < 1.0 and done < total:
            return
        rate = done / elapsed if elapsed > 0 else float("inf")
        left = (total - done) / rate if rate > 0 else float("inf")
        end = "\n" if done >= total else ""
        print(
            f"\r{label}: {done}/{total} steps ({100 * done / total:.0f}%), "
            f"{rate / 1e6:.2f} M steps/s, {left:.0f} s left ",
            end=end,
            file=sys.stderr,
            flush=True,
        )

    return report


def _run(args: argparse.Namespace, t_start: float, state: dict[str, Any]) -> int:
    if not args.no_plots:
        # first of all: the drawers import matplotlib while this process sets the run up
        # (forked before the output folder is locked, so they hold none of its files)
        state["renderer"] = render.Renderer()
    scenario = config.load(args.config, args.overrides)
    out_arg = Path(args.out) if args.out is not None else default_out(scenario, args.overrides)
    from ssmr_codegen.report.outputs import is_results_folder

    ses = state["session"] = session.OutputSession(args.out, out_arg, is_results_folder)
    ses.open()
    staging = ses.staging
    assert staging is not None
    try:
        lib = build.load()
    except (build.BuildError, OSError) as exc:
        raise session.CommandError(str(exc).splitlines()[0], EXIT_BUILD) from None
    try:  # a reference the actuators cannot follow: said before the run, which still runs
        feasibility.check_torque(scenario, lib)  # (saturated runs are worth studying)
    except config.ConfigError as exc:
        print(f"note: {exc}", file=sys.stderr)
    note = runner.output_note(scenario)
    if note is not None:
        print(f"note: {note}", file=sys.stderr)
    try:
        done = runner.write_results(
            scenario,
            staging,
            lib,
            overrides=args.overrides,
            renderer=state.get("renderer"),
            progress=lambda label: _progress(label, time.perf_counter()),
            t_start=t_start,
        )
    except engine.SimulationFaultError as exc:
        if exc.at_start:
            raise session.CommandError(
                runner.at_start_message(scenario, exc, bool(args.overrides)), EXIT_CONFIG
            ) from None
        raise session.CommandError(f"{exc}; no results were written", EXIT_FAULT) from None
    except OSError as exc:
        raise session.CommandError(
            f"--out {out_arg}: cannot write results ({session.describe_os_error(exc)})",
            session.io_code(exc),
        ) from None
    if done.sampled is not None and done.sampled["saturated_all_the_time"]:
        print(
            f"note: {scenario.name}: the torque limit was active in every control period "
            "(saturation duty 1.0); the run finished, see summary.json run.sampled",
            file=sys.stderr,
        )
    state["written"] = ses.commit()
    law = DECLARATIONS[scenario.controller.type]
    print_summary(scenario.name, done.metrics, done.lyapunov, done.timings, out_arg, law.name)
    if done.sampled is not None:
        sm = done.sampled
        print(
            f"  sampled control at {sm['control_rate_hz']:g} Hz: saturation duty "
            f"{sm['saturation_duty']:.4f} (left {sm['saturation_duty_left']:.4f}, right "
            f"{sm['saturation_duty_right']:.4f}), rejected periods {sm['rejected_periods']}, "
            f"seed {sm['seed']}"
        )
    if done.plant is not None:
        print_plant(done.plant)
    return 0


def print_plant(pl: dict[str, Any]) -> None:
    """The plug-in plant's own summary lines (MuJoCo: tilt, loads, emergent X_ICR)."""
    icr = pl.get("x_icr_emergent_median_m")
    print(
        f"  {pl['model']} plant: max tilt {pl['max_tilt_deg']:.3g} deg at "
        f"t = {pl['t_max_tilt_s']:.4g} s; emergent X_ICR after transient (median) "
        + ("n/a (|omega| too small)" if icr is None else f"{icr:+.4f} m")
    )
    if "normal_force_mean_N" in pl:
        loads = ", ".join(f"{k} {v:.0f}" for k, v in pl["normal_force_mean_N"].items())
        print(f"  mean normal force per wheel after transient [N]: {loads}")


def main(argv: list[str] | None = None) -> int:
    t_start = time.perf_counter()

    def interrupted(state: dict[str, Any]) -> str:
        done = state.get("written")
        return f"results in {done} are complete" if done else "no results were written"

    return session.command(
        argv, parse_args, lambda args, state: _run(args, t_start, state), interrupted=interrupted
    )


if __name__ == "__main__":
    sys.exit(main())
