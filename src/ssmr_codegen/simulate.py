"""``python -m ssmr_codegen.simulate``: run a scenario, check Lyapunov, write results.

Exit status: 0 success, 2 bad input (nothing written), 3 the run diverged (nothing
written), 4 the compiled library is missing and cannot be built.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any, NoReturn

from ssmr_codegen import build
from ssmr_codegen.runtime import analysis, config, engine

EXIT_CONFIG, EXIT_FAULT, EXIT_BUILD = 2, 3, 4


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, no usage dump, exit 2
        print(f"error: {message} (see --help)", file=sys.stderr)
        raise SystemExit(EXIT_CONFIG)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = _Parser(
        prog="python -m ssmr_codegen.simulate",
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
    p.add_argument("--out", type=Path, default=None, help="output folder; default results/<name>")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario value, e.g. --set gains.k_x=2 (repeatable)",
    )
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    return p.parse_args(argv)


def _fmt(v: Any) -> str:
    if v is None:
        return "never"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def print_summary(
    name: str, m: dict[str, Any], lyap: dict[str, Any], timings: dict[str, float], out: Path
) -> None:
    rows = [
        ("position error RMS after transient [m]", m["position_error_rms_after_transient_m"]),
        ("position error max after transient [m]", m["position_error_max_after_transient_m"]),
        ("final position error [m]", m["final_position_error_m"]),
        ("final heading error [rad]", m["final_heading_error_rad"]),
        ("max |tau| [N m]", m["max_abs_torque_Nm"]),
        ("max |tau| after transient [N m]", m["max_abs_torque_after_transient_Nm"]),
        ("chattering index TV(tau)/T [N m/s]", m["chattering_index_Nm_per_s"]),
        ("control energy int tau^T tau dt [N^2 m^2 s]", m["control_energy_N2m2s"]),
        ("reaching time |S_i| < tol [s]", m["reaching_time_s"]),
        ("bounds (22): b0", lyap["bounds"]["b0"]),
        ("bounds (22): b1", lyap["bounds"]["b1"]),
        ("share of time with V_dot <= 0", lyap["share_V_dot_nonpositive"]),
        ("share of time with S^T S_dot <= 0", lyap["share_S_S_dot_nonpositive"]),
        ("b_hat <= b throughout (assumed in (36))", lyap["b_hat_below_b_throughout"]),
        (
            "worst V_dot [1/s] at t [s]",
            [f"{e['V_dot']:.3g}@{e['t_s']:.3f}" for e in lyap["worst_V_dot"][:3]],
        ),
        ("observed reaching time [s]", lyap["reaching_time_observed_s"]),
        (
            "bound (48) as printed / corrected [s]",
            [lyap["reaching_time_bound_48_printed_s"], lyap["reaching_time_bound_48_corrected_s"]],
        ),
        ("simulation loop [ms]", 1e3 * timings["loop_s"]),
        ("closed-loop RK4 steps per second", timings["steps_per_s"]),
        ("whole command [s]", timings["total_s"]),
    ]
    width = max(len(k) for k, _ in rows)
    print(f"scenario {name}: results in {out}")
    for k, v in rows:
        print(f"  {k:<{width}}  {_fmt(v)}")


def main(argv: list[str] | None = None) -> int:
    t_start = time.perf_counter()
    try:
        args = parse_args(argv)
    except SystemExit as exc:  # --help, or a bad flag already reported in one line
        return int(exc.code or 0)
    try:
        scenario = config.load(args.config, args.overrides)
    except config.ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    out: Path = args.out or Path("results") / scenario.name
    if out.exists() and not out.is_dir():
        print(f"error: --out {out}: exists and is not a folder", file=sys.stderr)
        return EXIT_CONFIG
    try:
        lib = build.load()
    except build.BuildError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BUILD
    try:
        result = engine.simulate(scenario, lib)
    except engine.SimulationFaultError as exc:
        print(f"error: {exc}; no results were written", file=sys.stderr)
        return EXIT_FAULT
    metrics = analysis.metrics(scenario, result)
    lyap = analysis.lyapunov_check(scenario, result, lib)
    timings = dict(result.timings)
    timings["steps_per_s"] = scenario.n_steps / result.loop_seconds
    from ssmr_codegen.report import outputs  # imported late: matplotlib is slow to import

    figures = None
    if not args.no_plots:
        from ssmr_codegen.report.figures import write_figures

        def figures(folder: Path) -> list[Path]:
            return write_figures(scenario, result, lyap["_series"]["V"], folder)

    timings["total_s"] = float("nan")  # filled below; the file is written with the final value
    summ = outputs.summary(scenario, metrics, lyap, timings)
    try:
        outputs.write_results(out, scenario, result, lyap, summ, figures)
    except OSError as exc:
        print(f"error: --out {out}: cannot write results ({exc.strerror or exc})", file=sys.stderr)
        return EXIT_CONFIG
    timings["total_s"] = time.perf_counter() - t_start
    summ["timings_s"] = timings
    outputs.rewrite_summary(out, summ)
    print_summary(scenario.name, metrics, lyap, timings, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
