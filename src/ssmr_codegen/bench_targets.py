"""The targets of ``make bench`` and whether a run met them (standard library only).

Used by the bench table on the terminal and by the documentation, which renders its
performance tables from a committed ``bench.json`` (docs/hooks.py): no figure there is typed
by hand.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

#: bench.json key -> target value (see :data:`HIGHER_IS_BETTER` for the direction)
TARGETS = {
    "controller_c_ns": 100.0,
    "controller_python_us": 5.0,
    "sim_loop_ms": 50.0,
    "simulate_command_s": 1.0,
    "speedup_vs_numpy": 300.0,
    "generate_noop_s": 1.0,
    "generate_clean_s": 20.0,
    "rk4_step_instructions": 8000.0,
    "rk4_step_instructions_fast": 4000.0,
    "controller_instructions_fast": 900.0,
    "fast_vs_generic_position_m": 1e-9,
    "long_run_peak_rss_mb": 400.0,
    "montecarlo_s": 12.0,
    "montecarlo_parallel_speedup": 1.8,
    "montecarlo_overhead_share": 0.1,
    "mc_vs_numba_batch": 1.5,
    "runtime_loop_vs_harness": 1.1,
    "baseline_final_error_agreement_m": 1e-6,
    "firmware_instructions_frozen_double": 900.0,
    "firmware_instructions_general_double": 1800.0,
    "slip_step_vs_constrained": 2.0,
    "tune_2000_evaluations_s": 60.0,
    "tune_overhead_share": 0.1,
}
#: targets that are lower bounds (speed-ups); every other target is an upper bound
HIGHER_IS_BETTER = frozenset(
    {"speedup_vs_numpy", "montecarlo_parallel_speedup", "mc_vs_numba_batch"}
)


@dataclass(frozen=True)
class Target:
    """One target and how a run did against it."""

    key: str
    what: str
    unit: str
    target: float
    value: float | None  # None: not measured in this run

    @property
    def bound(self) -> str:
        return (">= " if self.key in HIGHER_IS_BETTER else "<= ") + _num(self.target)

    @property
    def status(self) -> str:
        """ "met", "missed" or "not measured"."""
        if self.value is None or (isinstance(self.value, float) and math.isnan(self.value)):
            return "not measured"
        ok = (
            self.value >= self.target if self.key in HIGHER_IS_BETTER else self.value <= self.target
        )
        return "met" if ok else "missed"


#: what each target measures and its unit, in the order of the tables
DESCRIPTIONS: dict[str, tuple[str, str]] = {
    "controller_c_ns": ("controller call, compiled C (C harness)", "ns"),
    "controller_python_us": ("controller call, compiled C from Python", "us"),
    "controller_instructions_fast": ("controller call, fast variant, instructions", ""),
    "rk4_step_instructions": ("closed-loop RK4 step, generic, instructions", ""),
    "rk4_step_instructions_fast": ("closed-loop RK4 step, fast, instructions", ""),
    "sim_loop_ms": ("50 s paper scenario, runtime loop", "ms"),
    "runtime_loop_vs_harness": ("runtime loop / C harness loop", "x"),
    "speedup_vs_numpy": ("speed-up over a NumPy RK4 loop", "x"),
    "fast_vs_generic_position_m": ("fast vs generic variant, position over 50 s", "m"),
    "baseline_final_error_agreement_m": ("Numba/JAX vs compiled final error", "m"),
    "simulate_command_s": ("`ssmr simulate`, paper scenario with figures", "s"),
    "generate_noop_s": ("`make generate`, nothing changed", "s"),
    "generate_clean_s": ("`make generate`, from clean", "s"),
    "long_run_peak_rss_mb": ("3600 s run, peak memory", "MB"),
    "montecarlo_s": ("Monte Carlo, 1000 runs of 50 s", "s"),
    "montecarlo_parallel_speedup": ("Monte Carlo, 2 workers vs 1", "x"),
    "montecarlo_overhead_share": ("Monte Carlo, engine overhead share", ""),
    "tune_2000_evaluations_s": ("`ssmr tune`, 2000 candidates of 50 s, 2 workers", "s"),
    "tune_overhead_share": ("`ssmr tune`, optimiser's share of evaluation time", ""),
    "mc_vs_numba_batch": ("Monte Carlo study vs Numba prange batch, runs/s", "x"),
    "firmware_instructions_frozen_double": ("firmware step, frozen, double, -O2, instructions", ""),
    "firmware_instructions_general_double": (
        "firmware step, general, double, -O2, instructions",
        "",
    ),
}


def _num(v: float) -> str:
    return f"{v:.3g}" if abs(v) < 1e-3 or abs(v) >= 1e5 else f"{v:.4g}"


def _value(results: dict[str, Any], key: str) -> float | None:
    if key == "baseline_final_error_agreement_m":
        errs = [
            abs(results[f"{k}_final_position_error_m"] - results["compiled_final_position_error_m"])
            for k in ("numba", "jax")
            if f"{k}_final_position_error_m" in results
        ]
        return max(errs) if errs else None
    v = results.get(key)
    return float(v) if isinstance(v, int | float) else None


def targets(results: dict[str, Any]) -> list[Target]:
    """Every target with this run's value, in :data:`DESCRIPTIONS` order."""
    goal = {**TARGETS, **results.get("targets", {})}
    return [
        Target(key, what, unit, float(goal.get(key, TARGETS[key])), _value(results, key))
        for key, (what, unit) in DESCRIPTIONS.items()
        if key in TARGETS
    ]


def table_lines(results: dict[str, Any]) -> list[str]:
    """The targets block of the terminal table: one line per target, met or missed."""
    rows = targets(results)
    lines = [f"{'target':<52} {'measured':>12} {'target':>10}  status", "-" * 84]
    for t in rows:
        val = "-" if t.value is None else _num(t.value)
        lines.append(f"{t.what:<52} {val + (' ' + t.unit if t.unit else ''):>12} "
                     f"{t.bound:>10}  {t.status}")  # fmt: skip
    met = sum(t.status == "met" for t in rows)
    missed = [t.what for t in rows if t.status == "missed"]
    lines.append(
        f"{met} of {len(rows)} targets met" + (f"; missed: {'; '.join(missed)}" if missed else "")
    )
    return lines


def markdown(results: dict[str, Any]) -> str:
    """The targets as a Markdown table (for the documentation)."""
    out = ["| what | measured | target | |", "|---|---|---|---|"]
    for t in targets(results):
        val = "not measured" if t.value is None else f"{_num(t.value)} {t.unit}".strip()
        out.append(f"| {t.what} | {val} | {t.bound} {t.unit} | {t.status} |")
    return "\n".join(out)
