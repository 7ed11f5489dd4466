"""Shared helpers: evaluate SymPy expressions numerically at a point."""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
import sympy as sp
from hypothesis import HealthCheck, settings

sys.path.insert(0, str(Path(__file__).parent))

settings.register_profile(
    "ci", deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True
)
# `make fuzz` explores with fresh random seeds; CI stays derandomized and repeatable
settings.register_profile("fuzz", deadline=None, suppress_health_check=list(HealthCheck))
settings.load_profile("fuzz" if os.environ.get("SSMR_FUZZ_EXAMPLES") else "ci")


def pytest_sessionstart(session: object) -> None:
    """Compile the library once before any test: its one-line "compiling" notice then never
    lands in the stderr of a command that a test checks line by line."""
    from ssmr_codegen import build

    with contextlib.suppress(build.BuildError):  # the tests that need the library report it
        build.build_library()


def numeric(expr: sp.Basic) -> Callable[[Mapping[sp.Symbol, float]], np.ndarray]:
    """Compile ``expr`` once; the result maps {symbol: value} to a float array."""
    syms = sorted(expr.free_symbols, key=lambda s: s.name)
    f = sp.lambdify(syms, expr, modules="numpy")

    def call(values: Mapping[sp.Symbol, float]) -> np.ndarray:
        missing = [s for s in syms if s not in values]
        if missing:
            raise KeyError(f"no value for {missing}")
        return np.asarray(f(*[values[s] for s in syms]), dtype=float)

    return call


def pytest_terminal_summary(terminalreporter: object) -> None:
    """`make fuzz` (and any run of tests/test_fuzz.py): the cases run and their outcomes."""
    outcomes = next(
        (
            m.FUZZ_OUTCOMES
            for name, m in list(sys.modules.items())
            if name.endswith("test_fuzz") and getattr(m, "FUZZ_OUTCOMES", None)
        ),
        None,
    )
    if not outcomes:
        return
    write = terminalreporter.write_line  # type: ignore[attr-defined]
    total = sum(outcomes.values())
    write(f"fuzz: {total} cases")
    for command in sorted({c for c, _ in outcomes}):
        codes = {code: n for (c, code), n in outcomes.items() if c == command}
        shown = ", ".join(f"exit {code}: {n}" for code, n in sorted(codes.items()))
        write(f"  {command:<20} {sum(codes.values()):>5} cases ({shown})")
