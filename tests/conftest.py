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
