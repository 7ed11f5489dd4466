"""The ``ssmr`` command: one entry point for every tool of the package.

``ssmr <command> [options]`` runs the same code, with the same options and exit status, as
``python -m ssmr_codegen.<module> [options]``; ``ssmr <command> --help`` lists the options.
"""

from __future__ import annotations

import importlib
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class Command:
    """One subcommand: the module whose ``main(argv) -> int`` it runs, and a summary."""

    module: str
    summary: str


#: the subcommands, in the order ``ssmr --help`` lists them (add new tools here)
COMMANDS: dict[str, Command] = {
    "simulate": Command(
        "ssmr_codegen.simulate", "run a scenario, check the Lyapunov decrease, write results"
    ),
    "compare": Command("ssmr_codegen.compare", "every control law on one scenario, one table"),
    "montecarlo": Command(
        "ssmr_codegen.montecarlo", "a robustness study over sampled parameters (Dask)"
    ),
    "side-by-side": Command(
        "ssmr_codegen.side_by_side", "the paper's printed law against the corrected design"
    ),
    "physics": Command(
        "ssmr_codegen.physics", "every law on the paper's, the slip and the MuJoCo plant"
    ),
    "firmware": Command(
        "ssmr_codegen.firmware.writer", "the controller as a standalone C library for a robot"
    ),
    "fmu": Command("ssmr_codegen.fmu.__main__", "FMI 2.0 FMUs of the plant and the controller"),
    "bench": Command("ssmr_codegen.bench", "timings and instruction counts (from a checkout)"),
    "tune": Command(
        "ssmr_codegen.tune", "a law's gains tuned on scenarios and Monte Carlo draws (Dask)"
    ),
    "tuning": Command("ssmr_codegen.tuning", "the baselines' default gains (peak-torque match)"),
    "generate": Command(
        "ssmr_codegen.generate", "derive and regenerate the C (in a checkout, for developers)"
    ),
}


def usage() -> str:
    """The text of ``ssmr --help``."""
    width = max(len(n) for n in COMMANDS)
    rows = "\n".join(f"  {name:<{width}}  {c.summary}" for name, c in COMMANDS.items())
    return (
        "usage: ssmr <command> [options]\n\n"
        "Derived, machine-checked, compiled control of a skid-steer mobile robot.\n\n"
        f"commands:\n{rows}\n\n"
        "`ssmr <command> --help` lists the options of one command; "
        "`ssmr --version` prints the version."
    )


def entry(name: str) -> Callable[[list[str] | None], int]:
    """The ``main`` of a subcommand, imported only when it runs (fast start-up)."""
    # the commands do no linear algebra that BLAS threads would speed up (see simulate.py);
    # a setting of the caller's wins. Set before numpy's first import.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    module = importlib.import_module(COMMANDS[name].module)
    main: Callable[[list[str] | None], int] = module.main
    return main


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``ssmr <command> ...``; returns the command's exit status (2 for a bad command)."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args:
        print(usage(), file=sys.stderr)
        return 2
    if args[0] in ("-h", "--help", "help"):
        print(usage())
        return 0
    if args[0] == "--version":
        from importlib import metadata

        print(f"ssmr-codegen {metadata.version('ssmr-codegen')}")
        return 0
    name = args[0].replace("_", "-")
    if name not in COMMANDS:
        known = ", ".join(COMMANDS)
        print(f"error: unknown command {args[0]!r}: one of {known}", file=sys.stderr)
        return 2
    from ssmr_codegen import cli

    cli.PROG = f"ssmr {name}"
    try:
        return int(entry(name)(args[1:]) or 0)
    except SystemExit as exc:  # a command's argparse --help or usage error
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else 2)


if __name__ == "__main__":
    raise SystemExit(main())
