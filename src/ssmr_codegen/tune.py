"""python -m ssmr_codegen.tune (``ssmr tune``): a law's gains tuned through the compiled loop.

Every candidate is a set of gains, run as inputs of the compiled closed loop (nothing is
regenerated) on each --config scenario: on a scenario with a [montecarlo] section, on its
first --draws samples (drawn from --seed exactly as a Monte Carlo study draws them), else on
the scenario itself. Its metrics are averaged over those runs (--robust mean) or taken at
their worst (--robust worst).

Single objective (default): CMA-ES (the ``cma`` package, ask/tell) minimises the tracking
error (--objective rms: position error RMS after the transient; final: at the end) under
the --constraint METRIC<=LIMIT bounds (saturation_duty: share of time the command exceeds
the torque limit; tv: total variation of tau per second, the chattering measure; any row
metric of a study) and no divergence. An infeasible candidate ranks behind every feasible
one, and infeasible ones by how far they miss (Deb's rules, as a penalty). --pareto:
NSGA-II (``pymoo``, ask/tell) gives the front of tracking error against TV(tau), the
constraints handled by pymoo's constraint domination.

The search runs in the unit cube: each gain between its bounds (default: a decade either
side of the scenario's value, within the declared range; --bounds NAME=LO:HI), on a log
scale when both bounds are positive. The start is the scenario's gains, evaluated first.

Runs go to a Dask cluster, as for Monte Carlo: by default a LocalCluster with one
single-threaded worker per core; --scheduler ADDRESS uses an existing one; --workers 0
runs in this process. A run depends only on (gains, scenario, draw), and the optimisers
are seeded by --seed, so results do not depend on the number of workers. Each finished
candidate is appended to evaluations.jsonl at once: after Ctrl-C, --resume DIR replays the
optimiser from its seed over the logged candidates and goes on where it stopped.

Outputs (default folder results/tune-CONTROLLER-SCENARIO-bBUDGET-sSEED): tuned.toml (the
first scenario with the best feasible gains, which ``simulate`` runs as is), history.csv
and convergence.png, with --pareto front.csv and front.png, summary.json.

Exit status: 0 done, 1 a full disk, 2 bad input (nothing written), 3 no candidate met the
constraints (the outputs are written, tuned.toml is not), 4 no compiled library, 130/143
interrupted (finished candidates kept; resume with --resume).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import dataclasses
import hashlib
import io
import json
import math
import re
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ssmr_codegen import build, cli, fsutil, layout, session, studies
from ssmr_codegen.cli import EXIT_BUILD, EXIT_FAULT
from ssmr_codegen.controllers import DECLARATIONS
from ssmr_codegen.report import study as out_files
from ssmr_codegen.runtime import analysis, batch, config, engine, sampling
from ssmr_codegen.runtime.presets import NAMES as CONTROLLER_NAMES
from ssmr_codegen.runtime.presets import law_of, overrides
from ssmr_codegen.runtime.schema import NO_TAU_LIMIT

Vector = Sequence[float] | np.ndarray
TOOL, KIND, FORMAT_VERSION = "ssmr-codegen", "tune", 1
MARKER, LOG, HISTORY, FRONT, TUNED, SUMMARY = (
    "tune.json",
    "evaluations.jsonl",
    "history.csv",
    "front.csv",
    "tuned.toml",
    "summary.json",
)
#: the metrics the tuner adds to a study row: TV(tau) per second (mean of the two sides)
#: and the share of the run the torque command is beyond the actuator's limit
TV, SATURATION = "tv_Nm_per_s", "saturation_duty"
METRICS = (*batch.METRICS, TV, SATURATION)
#: short names users may give for --objective and --constraint
ALIASES = {
    "rms": "position_error_rms_after_transient_m",
    "final": "final_position_error_m",
    "max": "position_error_max_after_transient_m",
    "tv": TV,
    "peak_torque": "max_abs_torque_Nm",
    "energy": "control_energy_N2m2s",
    "saturation": SATURATION,
}
OBJECTIVES = ("rms", "final", "max")
ROBUST = ("mean", "worst")
#: a penalised value above every feasible objective (metres): the offset of Deb's rules
INFEASIBLE = 1e6
#: through the NumPy path: runs per Dask task at most (tasks shrink towards the end of a
#: generation)
BATCH_SIZE = 8
#: through the C batch: runs per task at most
C_BATCH_SIZE = 32
DEFAULT_BUDGET, DEFAULT_DRAWS, PARETO_POPSIZE = 200, 32, 24


# --- the problem ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Gain:
    """One tuned gain: where the scenario holds it, its bounds and start value.

    The search variable u in [0, 1] maps to lo..hi, geometrically when ``log``.
    """

    name: str
    field: str  # the [gains] field
    index: int | None  # its channel, None for a scalar field
    lo: float
    hi: float
    start: float
    log: bool

    def decode(self, u: float) -> float:
        u = min(max(float(u), 0.0), 1.0)
        if u == self.encode(self.start):
            # the start exactly: through exp(log()) it moves by an ulp or two, and a sampled
            # loop with quantised encoders amplifies that into a different run
            return self.start
        if self.log:
            v = math.exp(math.log(self.lo) + u * (math.log(self.hi) - math.log(self.lo)))
        else:
            v = self.lo + u * (self.hi - self.lo)
        return min(max(v, self.lo), self.hi)

    def encode(self, v: float) -> float:
        if self.hi == self.lo:
            return 0.5
        if self.log:
            return (math.log(v) - math.log(self.lo)) / (math.log(self.hi) - math.log(self.lo))
        return (v - self.lo) / (self.hi - self.lo)


@dataclass(frozen=True)
class Constraint:
    """metric (aggregated over the runs) <= limit."""

    metric: str
    limit: float

    def violation(self, value: float) -> float:
        """> 0 when violated: relative to the limit (absolute for a limit of 0)."""
        if not math.isfinite(value):
            return math.inf
        return (value - self.limit) / (abs(self.limit) if self.limit != 0.0 else 1.0)


@dataclass(frozen=True)
class Case:
    """One scenario a candidate runs on: its base (the controller selected) and draws."""

    name: str
    base: config.Scenario
    spec: sampling.StudySpec | None  # None: the scenario itself, one run
    draws: int
    montecarlo: dict[str, Any] | None = None  # its [montecarlo] table, for tuned.toml


@dataclass(frozen=True)
class Problem:
    """Everything a worker needs to run candidates (picklable)."""

    key: str  # identifies the problem in a worker's cache
    controller: str
    cases: tuple[Case, ...]
    gains: tuple[Gain, ...]
    objective: str
    constraints: tuple[Constraint, ...]
    robust: str
    seed: int
    tau_max: float | None = None  # continuous mode: the limit of the saturation duty

    @property
    def runs(self) -> list[tuple[int, int]]:
        """(case, draw) of every run of one candidate, in the order they are aggregated."""
        return [(c, d) for c, case in enumerate(self.cases) for d in range(case.draws)]

    def values(self, u: Vector) -> tuple[float, ...]:
        return tuple(g.decode(x) for g, x in zip(self.gains, u, strict=True))

    def with_gains(self, s: config.Scenario, values: Vector) -> config.Scenario:
        """``s`` with the tuned gains set to ``values`` (everything else kept)."""
        fields: dict[str, Any] = {}
        for g, v in zip(self.gains, values, strict=True):
            if g.index is None:
                fields[g.field] = float(v)
            else:
                old = list(fields.get(g.field, getattr(s.gains, g.field)))
                old[g.index] = float(v)
                fields[g.field] = tuple(old)
        return dataclasses.replace(s, gains=dataclasses.replace(s.gains, **fields))

    def scenario_of(
        self, values: Vector, case_index: int, draw: int
    ) -> tuple[config.Scenario, config.Scenario, dict[str, float]]:
        """One run of a candidate: (the case's base with its gains, the scenario run, the
        sample's values, empty for a case without draws)."""
        case = self.cases[case_index]
        base = self.with_gains(case.base, values)
        if case.spec is None:
            return base, base, {}
        sample = sampling.draw(case.spec, self.seed, draw)
        return base, sampling.apply(base, sample, (self.seed, draw)).scenario, sample

    def in_c(self, case_index: int) -> bool:
        """Whether the runs of a case go through the C batch (:func:`batch.batchable`),
        which also counts the saturation duty of --tau-max."""
        return batch.batchable(self.cases[case_index].base)


# --- running candidates (in the workers) ---------------------------------------------------
class Saturation:
    """Continuous mode: the share of samples whose torque command exceeds ``limit`` on
    either side (what motors of that limit could not give; the loop itself does not
    saturate). The sampled loop counts its own saturated periods instead."""

    def __init__(self, limit: float | None) -> None:
        self.limit = NO_TAU_LIMIT if limit is None else limit
        self.i_tau = [layout.SIGNALS.index("tau_left"), layout.SIGNALS.index("tau_right")]
        self.over = 0
        self.count = 0

    def update(self, b: engine.Block) -> None:
        if self.limit < NO_TAU_LIMIT:
            tau = b.y[:, self.i_tau]
            self.over += int(np.count_nonzero((np.abs(tau) > self.limit).any(axis=1)))
        self.count += b.t.size

    def duty(self) -> float:
        return self.over / self.count if self.count else 0.0


@dataclass(frozen=True)
class JobsResult:
    """Rows of a task: (candidate, case, draw, metrics), with the seconds its runs took."""

    rows: list[tuple[int, int, int, dict[str, Any]]]
    run_seconds: float
    run_cpu_seconds: float


#: per worker: the problem's key, its library and its signals (one per distinct exogenous input)
_WORKER_CACHE: dict[str, tuple[build.Library, list[batch.BaseSignals]]] = {}


def run_case(
    problem: Problem,
    values: Vector,
    case_index: int,
    draw: int,
    lib: build.Library,
    cache: list[batch.BaseSignals],
) -> dict[str, Any]:
    """One run of a candidate: its metrics (batch.METRICS, TV, SATURATION) and whether it
    diverged."""
    base, s, sample = problem.scenario_of(values, case_index, draw)
    # the base's signals, adjusted to the sample in place (as a study does): the applied
    # scenario's own schedules differ per draw, so keying on them would sample every run's
    # signals afresh and keep them all
    signals = _signals(cache, base)
    metrics = analysis.Metrics(s, full=False)
    sat = Saturation(problem.tau_max)

    def on_block(b: engine.Block) -> None:
        metrics.update(b)
        sat.update(b)

    try:
        info = engine.run(s, lib, on_block, signals=signals.for_sample(sample))
    except engine.SimulationFaultError as exc:
        return {**dict.fromkeys(METRICS, math.nan), "diverged": True, "fault": exc.signal}
    row: dict[str, Any] = batch._flatten(metrics.result())
    row[TV] = 0.5 * (row["chattering_index_left_Nm_per_s"] + row["chattering_index_right_Nm_per_s"])
    row[SATURATION] = (
        float(info.sampled["saturation_duty"]) if info.sampled is not None else sat.duty()
    )
    return {**row, "diverged": False, "fault": ""}


def _signals(cache: list[batch.BaseSignals], s: config.Scenario) -> batch.BaseSignals:
    for signals in cache:
        if signals.inputs == batch.BaseSignals.inputs_of(s):
            return signals
    cache.append(batch.BaseSignals(s))
    return cache[-1]


def run_jobs(
    problem: Problem,
    jobs: list[tuple[int, tuple[float, ...], int, int]],
    lib_bytes: bytes | None = None,
    lib_digest: str = "",
) -> JobsResult:
    """Run ``jobs``, (candidate, gain values, case, draw) tuples (in a worker, or in-process
    without lib_bytes). The library is the study's: loaded once per worker and problem."""
    cached = _WORKER_CACHE.get(problem.key)
    if cached is None:
        lib = batch.library_from_bytes(lib_bytes, lib_digest) if lib_bytes else build.load()
        cached = (lib, [])
        _WORKER_CACHE.clear()
        _WORKER_CACHE[problem.key] = cached
    lib, cache = cached
    t0, cpu0 = time.perf_counter(), time.process_time()
    rows = run_in_c(problem, jobs, lib, cache)
    return JobsResult(rows, time.perf_counter() - t0, time.process_time() - cpu0)


def run_in_c(
    problem: Problem,
    jobs: list[tuple[int, tuple[float, ...], int, int]],
    lib: build.Library,
    cache: list[batch.BaseSignals],
    lanes: bool = True,
) -> list[tuple[int, int, int, dict[str, Any]]]:
    """The rows of ``jobs`` (the same bits as :func:`run_case`'s), many runs per C call.

    The runs of one case and generated variant go through one call of the C batch
    (:class:`batch.BatchKernel`, in SIMD lanes where the variant has them), each with its
    own gains (a row of the batch's parameters), start and sample edits, its metrics
    reduced in C. A run that diverges is run again through :func:`run_case`, which names
    the fault; cases the C batch does not cover (:meth:`Problem.in_c`) go there directly.
    """
    out: list[tuple[int, int, int, dict[str, Any]] | None] = [None] * len(jobs)
    groups: dict[tuple[int, str], list[tuple[int, config.Scenario, dict[str, float], Any]]] = {}
    for pos, (k, v, c, d) in enumerate(jobs):
        if not problem.in_c(c):
            out[pos] = (k, c, d, run_case(problem, v, c, d, lib, cache))
            continue
        _, s, sample = problem.scenario_of(v, c, d)
        law = s.controller.type
        if law in layout.LAW_GAINS_BLOCKS:  # as engine.run chooses the generated set
            p, variant = s.law_params(), law
        else:
            p = s.params()
            variant = build.select_variant(p)
        groups.setdefault((c, variant), []).append((pos, s, sample, p))
    for (c, variant), members in groups.items():
        base = problem.cases[c].base  # the signals and the run's length: not the gains'
        signals = _signals(cache, base)
        x0 = np.array([s.initial_state() for _, s, _, _ in members])
        P = np.array([p for _, _, _, p in members])
        E = np.array([signals.edits(sample) for _, _, sample, _ in members])
        B = signals.base_rows()
        kernel = batch._kernel(lib, variant, lanes)
        # a call costs a whole lane group per started group: a remainder that fills at
        # most half a group runs in the scalar batch instead (the same bits either way)
        n = len(members)
        cut = n if n % kernel.lanes > kernel.lanes // 2 else n - n % kernel.lanes
        parts = [(kernel, 0, cut), (batch._kernel(lib, variant, False), cut, n)]
        limit = NO_TAU_LIMIT if problem.tau_max is None else problem.tau_max
        R = np.vstack([k(base, x0[a:b], P[a:b], E[a:b], B, limit)[0] for k, a, b in parts if b > a])
        for (pos, s, _, _), r in zip(members, R, strict=True):
            k, v, _, d = jobs[pos]
            if r[batch._OUT["status"]] != 0.0:  # diverged: the NumPy path names the fault
                out[pos] = (k, c, d, run_case(problem, v, c, d, lib, cache))
                continue
            row: dict[str, Any] = batch._flatten(batch.metrics_of(r, s))
            row[TV] = 0.5 * (
                row["chattering_index_left_Nm_per_s"] + row["chattering_index_right_Nm_per_s"]
            )
            # counted in C as Saturation counts it (0 exactly without a limit)
            row[SATURATION] = batch.saturation_duty(r, s) if problem.tau_max is not None else 0.0
            out[pos] = (k, c, d, {**row, "diverged": False, "fault": ""})
    assert all(r is not None for r in out)
    return [r for r in out if r is not None]


# --- one candidate's evaluation ------------------------------------------------------------
@dataclass(frozen=True)
class Evaluation:
    """A candidate's aggregated result."""

    u: tuple[float, ...]  # the search variables
    values: tuple[float, ...]  # the gains
    metrics: dict[str, float]  # aggregated over the runs that did not diverge
    diverged: int  # runs that diverged
    runs: int
    objective: float
    violations: tuple[float, ...]

    @property
    def feasible(self) -> bool:
        return self.diverged == 0 and all(v <= 0.0 for v in self.violations)

    @property
    def violation(self) -> float:
        """How far it misses: the constraints' positive parts plus the diverged share."""
        pos = sum(max(0.0, v) for v in self.violations if math.isfinite(v))
        return pos + 10.0 * self.diverged / self.runs

    @property
    def penalised(self) -> float:
        """What CMA-ES ranks: the objective if feasible, else after every feasible value."""
        if self.feasible:
            return self.objective
        return INFEASIBLE * (1.0 + self.violation)


def aggregate(problem: Problem, u: Vector, rows: list[dict[str, Any]]) -> Evaluation:
    """Reduce a candidate's rows (in :attr:`Problem.runs` order) to its evaluation."""
    ok = [r for r in rows if not r["diverged"]]
    reduce = max if problem.robust == "worst" else (lambda xs: math.fsum(xs) / len(xs))
    metrics: dict[str, float] = {}
    for m in METRICS:
        xs = [float(r[m]) for r in ok if not math.isnan(float(r[m]))]
        metrics[m] = float(reduce(xs)) if xs else math.nan
    diverged = len(rows) - len(ok)
    violations = tuple(c.violation(metrics[c.metric]) for c in problem.constraints)
    objective = metrics[problem.objective] if not diverged else math.nan
    return Evaluation(
        tuple(map(float, u)), problem.values(u), metrics, diverged, len(rows), objective, violations
    )


def record(e: Evaluation, generation: int, k: int) -> dict[str, Any]:
    """One line of evaluations.jsonl (floats as hex, so a replay gets the same bits)."""
    return {
        "generation": generation,
        "k": k,
        "u": [x.hex() for x in e.u],
        "metrics": {m: v.hex() for m, v in e.metrics.items()},
        "diverged": e.diverged,
        "runs": e.runs,
    }


def from_record(problem: Problem, r: dict[str, Any]) -> Evaluation:
    u = tuple(float.fromhex(x) for x in r["u"])
    metrics = {m: float.fromhex(v) for m, v in r["metrics"].items()}
    violations = tuple(c.violation(metrics[c.metric]) for c in problem.constraints)
    objective = metrics[problem.objective] if not r["diverged"] else math.nan
    return Evaluation(
        u, problem.values(u), metrics, int(r["diverged"]), int(r["runs"]), objective, violations
    )


# --- the optimisers ------------------------------------------------------------------------
class Optimiser:
    """ask() -> candidates (rows of the unit cube); tell(candidates, evaluations)."""

    name = ""

    def ask(self) -> list[np.ndarray]:
        raise NotImplementedError

    def tell(self, xs: list[np.ndarray], evals: list[Evaluation]) -> None:
        raise NotImplementedError


class Cma(Optimiser):
    """CMA-ES on the unit cube (cma's bound handling), ranking :attr:`Evaluation.penalised`."""

    name = "CMA-ES (cma)"

    def __init__(self, x0: np.ndarray, seed: int, popsize: int | None) -> None:
        import cma

        opts: dict[str, Any] = {
            "bounds": [0.0, 1.0],
            "seed": seed + 1,  # cma reads seed 0 as "draw one from the clock"
            "verbose": -9,
            "verb_log": 0,
            "verb_disp": 0,
            "tolfun": 0.0,
            "tolx": 1e-12,
        }
        if popsize:
            opts["popsize"] = popsize
        self.es = cma.CMAEvolutionStrategy(list(x0), 0.25, opts)

    @property
    def popsize(self) -> int:
        return int(self.es.popsize)

    def ask(self) -> list[np.ndarray]:
        return [np.asarray(x, dtype=float) for x in self.es.ask()]

    def tell(self, xs: list[np.ndarray], evals: list[Evaluation]) -> None:
        self.es.tell(xs, [e.penalised for e in evals])


class Nsga2(Optimiser):
    """NSGA-II (pymoo) on error and TV(tau), constraints by pymoo's constraint domination."""

    name = "NSGA-II (pymoo)"

    def __init__(self, x0: np.ndarray, seed: int, popsize: int, n_constraints: int) -> None:
        from pymoo.algorithms.moo.nsga2 import NSGA2
        from pymoo.core.problem import Problem as PymooProblem

        n = x0.size
        rng = np.random.default_rng([seed, 27])
        first = np.vstack([x0, rng.random((popsize - 1, n))]) if popsize > 1 else x0[None]
        self.problem = PymooProblem(
            n_var=n, n_obj=2, n_ieq_constr=n_constraints + 1, xl=np.zeros(n), xu=np.ones(n)
        )
        self.algorithm = NSGA2(pop_size=popsize, sampling=first, eliminate_duplicates=True)
        self.algorithm.setup(self.problem, seed=seed, verbose=False)
        self.pop: Any = None
        self.popsize = popsize

    def ask(self) -> list[np.ndarray]:
        self.pop = self.algorithm.ask()
        return [np.asarray(x, dtype=float) for x in self.pop.get("X")]

    def tell(self, xs: list[np.ndarray], evals: list[Evaluation]) -> None:
        from pymoo.core.evaluator import Evaluator
        from pymoo.problems.static import StaticProblem

        F = np.array([pareto_objectives(e) for e in evals])
        G = np.array(
            [
                [*(min(v, 1e9) for v in e.violations), e.diverged / e.runs - 0.5 / e.runs]
                for e in evals
            ]
        )
        Evaluator().eval(StaticProblem(self.problem, F=F, G=G), self.pop)
        self.algorithm.tell(infills=self.pop)


def pareto_objectives(e: Evaluation) -> tuple[float, float]:
    """(error, TV(tau)), finite (pymoo ranks a diverged candidate by its constraint)."""
    f = (e.objective, e.metrics[TV])
    return tuple(x if math.isfinite(x) else INFEASIBLE for x in f)  # type: ignore[return-value]


def front(evals: list[Evaluation]) -> list[int]:
    """Indices of the feasible, non-dominated evaluations (error, TV), by error."""
    from pymoo.util.nds.non_dominated_sorting import NonDominatedSorting

    ok = [i for i, e in enumerate(evals) if e.feasible]
    if not ok:
        return []
    F = np.array([pareto_objectives(evals[i]) for i in ok])
    first = NonDominatedSorting().do(F, only_non_dominated_front=True)
    return sorted((ok[j] for j in first), key=lambda i: pareto_objectives(evals[i]))


# --- input -------------------------------------------------------------------------------
def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = cli.Parser(
        prog=cli.prog("python -m ssmr_codegen.tune"),
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--config",
        default="paper_mc",
        help="scenario name(s) or TOML path(s), comma-separated (default paper_mc)",
    )
    p.add_argument(
        "--controller",
        default="ntsmc",
        help=f"the controller tuned ({', '.join(CONTROLLER_NAMES)}; default ntsmc)",
    )
    p.add_argument(
        "--gains",
        default=None,
        help="comma-separated gains to tune (default: the law's own gains that its "
        "options use); k_x, k_y, k_theta tune the kinematic loop too",
    )
    p.add_argument(
        "--bounds",
        action="append",
        default=[],
        metavar="NAME=LO:HI",
        help="search bounds of a gain (repeatable; default a decade either side of "
        "its value, within its declared range)",
    )
    p.add_argument(
        "--objective",
        default="rms",
        choices=OBJECTIVES,
        help="rms: position error RMS after the transient; final: at the end; "
        "max: its maximum after the transient (default rms)",
    )
    p.add_argument(
        "--constraint",
        action="append",
        default=[],
        metavar="METRIC<=LIMIT",
        help="an upper bound on a metric over the runs, e.g. tv<=500, "
        "saturation_duty<=0.05 (repeatable); no divergence always",
    )
    p.add_argument(
        "--robust",
        default="mean",
        choices=ROBUST,
        help="mean or worst over the draws and scenarios (default mean)",
    )
    p.add_argument(
        "--draws",
        type=int,
        default=None,
        help=f"Monte Carlo draws per scenario with a [montecarlo] section "
        f"(default {DEFAULT_DRAWS})",
    )
    p.add_argument(
        "--budget",
        type=int,
        default=None,
        help=f"candidates evaluated, the start included (default {DEFAULT_BUDGET})",
    )
    p.add_argument(
        "--pareto",
        action="store_true",
        help="the Pareto front of error against TV(tau) (NSGA-II) instead",
    )
    p.add_argument(
        "--popsize",
        type=int,
        default=None,
        help=f"candidates per generation (default: CMA-ES's, {PARETO_POPSIZE} with --pareto)",
    )
    p.add_argument("--seed", type=int, default=None, help="seed of the draws and optimiser (1)")
    p.add_argument(
        "--tau-max",
        type=float,
        default=None,
        metavar="NM",
        help="continuous mode: the per-side torque limit (N m) of the saturation duty "
        "(sampled mode counts the loop's own saturation at [actuator] tau_max)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="local worker processes (default: one per core; 0: in this process)",
    )
    p.add_argument(
        "--scheduler",
        default=None,
        help="address of an existing Dask scheduler, e.g. tcp://host:8786",
    )
    p.add_argument(
        "--out",
        default=None,
        help="output folder; an existing one is replaced only "
        "if it is empty or holds an earlier tuning",
    )
    p.add_argument(
        "--resume",
        default=None,
        metavar="DIR",
        help="complete an interrupted tuning in DIR (its settings are reused)",
    )
    cli.add_overrides(p, "override a scenario value of every scenario (repeatable)")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    return p.parse_args(argv)


#: the settings that define a tuning (tune.json; --resume reuses them)
SETTINGS = (
    "config",
    "controller",
    "gains",
    "bounds",
    "objective",
    "constraint",
    "robust",
    "draws",
    "budget",
    "pareto",
    "popsize",
    "seed",
    "tau_max",
    "overrides",
)


def settings_of(args: argparse.Namespace) -> dict[str, Any]:
    if args.resume is not None:
        folder = Path(args.resume)
        stored = read_marker(folder, args.resume)
        given = [f"--{k}" for k in SETTINGS if k not in ("overrides",) and _given(args, k)]
        if given:
            raise cli.RefusedError(
                f"--resume {args.resume}: {', '.join(given)} cannot change a tuning "
                "under way (its settings are in tune.json)"
            )
        return dict(stored["settings"])
    return {
        "config": args.config,
        "controller": args.controller,
        "gains": args.gains,
        "bounds": list(args.bounds),
        "objective": args.objective,
        "constraint": list(args.constraint),
        "robust": args.robust,
        "draws": DEFAULT_DRAWS if args.draws is None else args.draws,
        "budget": DEFAULT_BUDGET if args.budget is None else args.budget,
        "pareto": bool(args.pareto),
        "popsize": args.popsize,
        "tau_max": args.tau_max,
        "seed": 1 if args.seed is None else args.seed,
        "overrides": list(args.overrides),
    }


def _given(args: argparse.Namespace, key: str) -> bool:
    defaults = {
        "config": "paper_mc",
        "controller": "ntsmc",
        "objective": "rms",
        "robust": "mean",
        "bounds": [],
        "constraint": [],
        "pareto": False,
    }
    v = getattr(args, key)
    return v != defaults.get(key) if key in defaults else v is not None


def metric_of(name: str, flag: str, raw: str) -> str:
    m = ALIASES.get(name, name)
    if m not in METRICS:
        raise cli.RefusedError(
            f"{flag} {raw}: unknown metric {name!r}; one of {', '.join(ALIASES)} or a row "
            f"metric ({', '.join(batch.METRICS)})"
        )
    return m


def parse_constraint(raw: str) -> Constraint:
    m = re.fullmatch(r"\s*([A-Za-z_][\w]*)\s*<=\s*(\S+)\s*", raw)
    if m is None:
        raise cli.RefusedError(f"--constraint {raw!r}: write METRIC<=LIMIT, e.g. tv<=500")
    metric = metric_of(m.group(1), "--constraint", raw)
    try:
        limit = float(m.group(2))
    except ValueError:
        limit = math.nan
    if not math.isfinite(limit):
        raise cli.RefusedError(f"--constraint {raw}: the limit {m.group(2)!r} is not a number")
    return Constraint(metric, limit)


def gain_entries(controller: str, s: config.Scenario) -> dict[str, Any]:
    """name -> Entry of every gain the controller may tune: the kinematic gains, the law's."""
    law = DECLARATIONS[law_of(controller)]
    return {e.name: e for e in (*layout.KINEMATIC_GAINS, *law.gains)}


def default_gains(controller: str, s: config.Scenario) -> list[str]:
    """The law's own gains that act under the scenario's options."""
    law = DECLARATIONS[law_of(controller)]
    out = []
    for e in law.gains:
        need = law.gain_options.get(e.name)
        if need is None or getattr(s.controller, need[0]) == need[1]:
            out.append(e.name)
    return out


def gains_with_kinematics(controller: str, scenario: str) -> list[str]:
    """The kinematic gains and the law's default ones (``--gains`` of a whole-loop tuning)."""
    s = config.load(scenario, overrides(controller))
    return [*(e.name for e in layout.KINEMATIC_GAINS), *default_gains(controller, s)]


def _start_value(s: config.Scenario, entry: Any) -> float:
    _, field, index = entry.section_field
    v = getattr(s.gains, field)
    return float(v if index is None else v[index])


def make_gains(settings: dict[str, Any], s: config.Scenario) -> tuple[Gain, ...]:
    controller = settings["controller"]
    entries = gain_entries(controller, s)
    names = (
        [n.strip() for n in settings["gains"].split(",") if n.strip()]
        if settings["gains"]
        else default_gains(controller, s)
    )
    law = law_of(controller)
    for n in names:
        if n not in entries:
            raise cli.RefusedError(
                f"--gains {settings['gains']}: {n!r} is not a gain of {law}; one of "
                f"{', '.join(entries)}"
            )
    if not names or len(set(names)) != len(names):
        raise cli.RefusedError(f"--gains {settings['gains']}: name each gain once")
    bounds: dict[str, tuple[float, float, str]] = {}
    for raw in settings["bounds"]:
        m = re.fullmatch(r"\s*(\w+)\s*=\s*([^:]+):(.+)", raw)
        if m is None:
            raise cli.RefusedError(f"--bounds {raw!r}: write NAME=LO:HI, e.g. beta_1=0.5:10")
        name = m.group(1)
        if name not in names:
            raise cli.RefusedError(
                f"--bounds {raw}: {name!r} is not a tuned gain (tuned: {', '.join(names)})"
            )
        try:
            lo, hi = float(m.group(2)), float(m.group(3))
        except ValueError:
            raise cli.RefusedError(f"--bounds {raw}: LO and HI must be numbers") from None
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise cli.RefusedError(f"--bounds {raw}: LO and HI must be finite")
        if lo >= hi:
            raise cli.RefusedError(
                f"--bounds {raw}: the lower bound {lo:g} is not below the upper bound {hi:g}"
            )
        bounds[name] = (lo, hi, raw)
    out = []
    for n in names:
        e = entries[n]
        start = _start_value(s, e)
        elo = -math.inf if e.lo is None else float(e.lo)
        ehi = math.inf if e.hi is None else float(e.hi)
        # an open range: stay a hair inside it
        pad = 1e-6 * (ehi - elo) if e.open_range and math.isfinite(ehi - elo) else 0.0
        elo, ehi = elo + pad, ehi - pad
        if n in bounds:
            lo, hi, raw = bounds[n]
            if lo < elo or hi > ehi:
                opened = "(" if e.open_range else "["
                closed = ")" if e.open_range else "]"
                raise cli.RefusedError(
                    f"--bounds {raw}: {n} must stay in {opened}{e.lo:g}, {e.hi:g}{closed}"
                )
            if not lo <= start <= hi:
                raise cli.RefusedError(
                    f"--bounds {raw}: infeasible start: {n} = {start:g} (the scenario's "
                    f"{e.source}) is outside [{lo:g}, {hi:g}]; widen the bounds or move the "
                    f"start with --set {e.source}=..."
                )
        else:
            if start > 0:
                lo, hi = max(start / 10, elo), min(start * 10, ehi)
            else:  # a gain at 0 (e.g. a leakage): up to the declared default's decade
                lo, hi = max(0.0, elo), min(10 * float(e.default or 1.0), ehi)
            if not lo <= start <= hi:
                raise cli.RefusedError(
                    f"--gains {n}: infeasible start: {n} = {start:g} (the scenario's "
                    f"{e.source}) is outside its range [{e.lo:g}, {e.hi:g}]"
                )
        out.append(Gain(n, e.section_field[1], e.section_field[2], lo, hi, start, lo > 0))
    return tuple(out)


def load_problem(settings: dict[str, Any], library: str) -> Problem:
    """The problem of the settings (ConfigError / RefusedError on bad input)."""
    controller = settings["controller"]
    if controller not in CONTROLLER_NAMES:
        raise cli.RefusedError(f"--controller {controller}: one of {', '.join(CONTROLLER_NAMES)}")
    if settings["budget"] < 1:
        raise cli.RefusedError(f"--budget {settings['budget']}: must be at least 1")
    if settings["draws"] < 1:
        raise cli.RefusedError(f"--draws {settings['draws']}: must be at least 1")
    tau_max = settings.get("tau_max")
    if tau_max is not None and not (math.isfinite(tau_max) and tau_max > 0):
        raise cli.RefusedError(f"--tau-max {tau_max:g}: must be a positive number of N m")
    if settings["popsize"] is not None and settings["popsize"] < 2:
        raise cli.RefusedError(f"--popsize {settings['popsize']}: must be at least 2")
    constraints = tuple(parse_constraint(c) for c in settings["constraint"])
    objective = ALIASES[settings["objective"]]
    names = [n.strip() for n in settings["config"].split(",") if n.strip()]
    if not names:
        raise cli.RefusedError(f"--config {settings['config']!r}: name a scenario")
    cases = []
    chosen = overrides(controller)
    for name in names:
        s, extras = config.load_with_extras(name, settings["overrides"])
        try:
            base = config.load(name, [*chosen, *settings["overrides"]]) if chosen else s
        except config.ConfigError as exc:
            raise cli.RefusedError(
                f"--controller {controller}: not applicable to {s.name}: {exc.allowed}"
            ) from None
        spec = None
        if extras.get("montecarlo") is not None:
            spec = sampling.parse_spec(s.source, extras["montecarlo"])
            # the checks of a study (ssmr montecarlo): a box whose corners fail the
            # scenario's checks (the slip plant's RK4 step limit, say) is refused, as its
            # tuned.toml's study on other draws would be
            sampling.check_support(s.source, spec, s)
            sampling.check_corners(s.source, spec, s)
            studies.check_combined(s, spec)
            studies.check_composable(s, spec)
        tau_max = settings.get("tau_max")
        if tau_max is not None and base.simulation.control == "sampled":
            raise cli.RefusedError(
                f"--tau-max {tau_max:g}: {base.name} runs in sampled mode, whose loop "
                "saturates at [actuator] tau_max; set that with --set actuator.tau_max=..."
            )
        draws = settings["draws"] if spec else 1
        cases.append(Case(base.name, base, spec, draws, extras.get("montecarlo")))
    gains = make_gains(settings, cases[0].base)
    shown = [config.as_dict(c.base) for c in cases]
    key = hashlib.sha256(
        json.dumps([settings, shown, library], sort_keys=True, default=str).encode()
    ).hexdigest()
    return Problem(
        key,
        controller,
        tuple(cases),
        gains,
        objective,
        constraints,
        settings["robust"],
        settings["seed"],
        settings.get("tau_max"),
    )


# --- the output folder -------------------------------------------------------------------
def read_marker(folder: Path, raw: str) -> dict[str, Any]:
    try:
        marker = json.loads(fsutil.read_small_file(folder / MARKER, 2**20, MARKER))
    except (OSError, ValueError):
        raise cli.RefusedError(
            f"--resume {raw}: not a tuning folder (no readable {MARKER})"
        ) from None
    if not isinstance(marker, dict) or marker.get("kind") != KIND or "settings" not in marker:
        raise cli.RefusedError(f"--resume {raw}: {MARKER} is not a tuning's")
    return marker


def is_tune_folder(folder: Path) -> tuple[bool, str]:
    """An existing --out folder may be replaced if empty or an earlier tuning's."""
    try:
        names = {p.name for p in folder.iterdir()}
    except OSError as exc:
        return False, f"cannot be read ({session.describe_os_error(exc)})"
    if not names:
        return True, ""
    try:
        marker = json.loads((folder / MARKER).read_text())
    except (OSError, ValueError):
        return False, "is not empty and holds no tuning"
    if not isinstance(marker, dict) or marker.get("kind") != KIND:
        return False, "is not empty and holds no tuning"
    known = {MARKER, LOG, HISTORY, FRONT, TUNED, SUMMARY, "convergence.png", "front.png"}
    extra = sorted(names - known)
    if extra:
        return False, f"holds files a tuning does not write ({', '.join(extra[:3])})"
    return True, ""


def write_marker(
    folder: Path, settings: dict[str, Any], status: str, done: int, library: str
) -> None:
    marker = {
        "tool": TOOL,
        "kind": KIND,
        "format_version": FORMAT_VERSION,
        "status": status,
        "evaluations": done,
        "settings": settings,
        "library_sha256": library,
    }
    fsutil.atomic_write_text(folder / MARKER, json.dumps(marker, indent=2) + "\n")


def read_log(path: Path) -> dict[tuple[int, int], dict[str, Any]]:
    out: dict[tuple[int, int], dict[str, Any]] = {}
    if not path.exists():
        return out
    text = fsutil.read_small_file(path, 2**31, LOG).decode("utf-8", errors="replace")
    for line in text.splitlines():
        try:
            r = json.loads(line)
            out[(int(r["generation"]), int(r["k"]))] = r
        except (ValueError, KeyError, TypeError):
            continue  # a line cut short by a kill: that candidate is run again
    return out


# --- evaluating candidates ------------------------------------------------------------------
class Evaluator:
    """Runs candidates on the cluster (or here) and reports each finished one."""

    def __init__(self, problem: Problem, client: Any, lib: build.Library) -> None:
        self.problem = problem
        self.client = client
        self.run_seconds = 0.0
        self.runs = 0
        self.slots = 1
        if client is not None:
            data = Path(lib.path).read_bytes()
            self.digest = hashlib.sha256(data).hexdigest()
            self.lib = client.scatter(data, broadcast=True)
            self.remote_problem = client.scatter(problem, broadcast=True)
            self.slots = max(1, len(client.scheduler_info()["workers"]))

    def tasks(self, cands: list[tuple[int, tuple[float, ...]]]) -> list[list[Any]]:
        jobs = [(k, v, c, d) for k, v in cands for c, d in self.problem.runs]
        if not any(self.problem.in_c(c) for c in range(len(self.problem.cases))):
            return studies.batches(jobs, BATCH_SIZE, self.slots)  # type: ignore[arg-type]
        # the C batch: an equal share of the generation per worker (its runs take the same
        # time), as many runs per call as that gives (they fill the lanes)
        size = min(C_BATCH_SIZE, -(-len(jobs) // self.slots))
        return [jobs[i : i + size] for i in range(0, len(jobs), size)]

    def evaluate(
        self,
        cands: list[tuple[int, np.ndarray]],
        on_done: Callable[[int, Evaluation], None],
    ) -> None:
        """Run candidates (k, u); ``on_done(k, evaluation)`` as each one finishes."""
        p = self.problem
        values = {k: p.values(u) for k, u in cands}
        us = dict(cands)
        rows: dict[int, dict[tuple[int, int], dict[str, Any]]] = {k: {} for k, _ in cands}
        need = len(p.runs)

        def take(res: JobsResult) -> None:
            cli.raise_if_terminated()
            self.run_seconds += res.run_seconds
            self.runs += len(res.rows)
            for k, c, d, row in res.rows:
                rows[k][(c, d)] = row
                if len(rows[k]) == need:
                    on_done(k, aggregate(p, us[k], [rows[k][r] for r in p.runs]))

        tasks = self.tasks([(k, values[k]) for k, _ in cands])
        if self.client is None:
            for t in tasks:
                take(run_jobs(p, t))
            return
        from dask.distributed import as_completed

        futures = [
            self.client.submit(run_jobs, self.remote_problem, t, self.lib, self.digest, pure=False)
            for t in tasks
        ]
        try:
            for fut in as_completed(futures):
                take(fut.result())
        except BaseException:
            self.client.cancel(futures)
            raise


def _progress(total: int) -> Callable[[int, float, float], None]:
    tty = sys.stderr.isatty()
    t0, last = time.perf_counter(), [0.0]

    def report(done: int, best: float, runs_per_s: float) -> None:
        now = time.perf_counter()
        if not tty or (now - last[0] < 0.2 and done < total):
            return
        last[0] = now
        bar = "#" * int(30 * done / total)
        shown = f"{best:.4g}" if math.isfinite(best) else "none feasible yet"
        print(
            f"\r[{bar:<30}] {done}/{total} candidates, {runs_per_s:.1f} runs/s, "
            f"best {shown} ({now - t0:.0f} s) ",
            end="\n" if done >= total else "",
            file=sys.stderr,
            flush=True,
        )

    return report


@dataclass
class Run:
    """The state of a tuning run: every evaluation so far, in order, and timings."""

    evals: list[Evaluation]
    generations: list[int]
    optimiser_s: float = 0.0
    evaluating_s: float = 0.0
    wall_s: float = 0.0  # the optimisation loop, the optimiser's import excluded
    new: int = 0


def optimise(
    problem: Problem,
    settings: dict[str, Any],
    evaluator: Evaluator,
    logged: dict[tuple[int, int], dict[str, Any]],
    append: Callable[[dict[str, Any]], None],
) -> tuple[Run, Optimiser]:
    """Generations of the optimiser until the budget is spent; logged candidates are
    replayed (their u must be the one asked again: the optimiser is seeded)."""
    budget = settings["budget"]
    x0 = np.array([g.encode(g.start) for g in problem.gains])
    # the optimiser's package is imported once (seconds, not part of any generation)
    __import__("pymoo.algorithms.moo.nsga2" if settings["pareto"] else "cma")
    t = time.perf_counter()
    opt: Optimiser
    if settings["pareto"]:
        opt = Nsga2(
            x0, settings["seed"], settings["popsize"] or PARETO_POPSIZE, len(problem.constraints)
        )
    else:
        opt = Cma(x0, settings["seed"], settings["popsize"])
    state = Run([], [], optimiser_s=time.perf_counter() - t)
    t_loop = t
    report = _progress(budget)
    best = [math.inf]
    t_eval0 = time.perf_counter()

    def generation(g: int, xs: list[np.ndarray]) -> list[Evaluation]:
        got: dict[int, Evaluation] = {}
        todo = []
        for k, x in enumerate(xs):
            r = logged.get((g, k))
            if r is not None and [float.fromhex(v) for v in r["u"]] == [float(v) for v in x]:
                got[k] = from_record(problem, r)
            else:
                todo.append((k, x))

        def done(k: int, e: Evaluation) -> None:
            got[k] = e
            append(record(e, g, k))
            state.new += 1
            if e.feasible:
                best[0] = min(best[0], e.objective)
            rate = evaluator.runs / max(time.perf_counter() - t_eval0, 1e-9)
            report(len(state.evals) + len(got), best[0], rate)

        t1 = time.perf_counter()
        if todo:
            evaluator.evaluate(todo, done)
        state.evaluating_s += time.perf_counter() - t1
        out = [got[k] for k in range(len(xs))]
        for e in out:
            if e.feasible:
                best[0] = min(best[0], e.objective)
        state.evals.extend(out)
        state.generations.extend([g] * len(out))
        return out

    g = 0
    if not settings["pareto"]:  # CMA-ES: the start first, on its own
        generation(0, [x0])
        g = 1
    while len(state.evals) < budget:
        t = time.perf_counter()
        xs = opt.ask()
        state.optimiser_s += time.perf_counter() - t
        left = budget - len(state.evals)
        evals = generation(g, xs[:left])
        if len(evals) == len(xs):  # a whole generation: the optimiser learns from it
            t = time.perf_counter()
            opt.tell(xs, evals)
            state.optimiser_s += time.perf_counter() - t
        g += 1
    state.wall_s = time.perf_counter() - t_loop
    return state, opt


# --- results -----------------------------------------------------------------------------
def best_index(evals: list[Evaluation]) -> int | None:
    """The first feasible evaluation with the least objective."""
    ok = [i for i, e in enumerate(evals) if e.feasible and math.isfinite(e.objective)]
    return min(ok, key=lambda i: (evals[i].objective, i)) if ok else None


def _num(x: float) -> str:
    return repr(float(x)) if math.isfinite(x) else ("nan" if math.isnan(x) else str(x))


def write_history(path: Path, problem: Problem, run: Run) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(
        [
            "evaluation",
            "generation",
            "feasible",
            "objective",
            "best_feasible",
            "violation",
            "diverged_runs",
            "runs",
            *(g.name for g in problem.gains),
            *METRICS,
        ]
    )
    best = math.inf
    for i, (e, g) in enumerate(zip(run.evals, run.generations, strict=True)):
        if e.feasible:
            best = min(best, e.objective)
        w.writerow(
            [
                i,
                g,
                int(e.feasible),
                _num(e.objective),
                _num(best),
                _num(e.violation),
                e.diverged,
                e.runs,
                *map(_num, e.values),
                *(_num(e.metrics[m]) for m in METRICS),
            ]
        )
    fsutil.atomic_write_text(path, buf.getvalue())


def write_front(path: Path, problem: Problem, evals: list[Evaluation], idx: list[int]) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["evaluation", "objective", TV, *(g.name for g in problem.gains), *METRICS])
    for i in idx:
        e = evals[i]
        w.writerow(
            [
                i,
                _num(e.objective),
                _num(e.metrics[TV]),
                *map(_num, e.values),
                *(_num(e.metrics[m]) for m in METRICS),
            ]
        )
    fsutil.atomic_write_text(path, buf.getvalue())


def plot(folder: Path, problem: Problem, run: Run, idx: list[int] | None, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    evals = run.evals
    n = np.arange(len(evals))
    obj = np.array([e.objective if e.feasible else np.nan for e in evals])
    bad = np.array([not e.feasible for e in evals])
    best = np.fmin.accumulate(np.where(np.isnan(obj), np.inf, obj))
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.semilogy(n, obj, ".", ms=3, color="0.6", label="feasible candidates")
    if bad.any():
        floor = np.nanmin(obj) if np.isfinite(obj).any() else 1.0
        ax.semilogy(
            n[bad],
            np.full(int(bad.sum()), floor),
            "x",
            ms=3,
            color="tab:red",
            label="infeasible (drawn at the floor)",
        )
    ax.semilogy(
        n,
        np.where(np.isfinite(best), best, np.nan),
        "-",
        color="tab:blue",
        label="best feasible so far",
    )
    ax.set_xlabel("evaluation")
    ax.set_ylabel(f"{problem.objective} ({problem.robust})")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(folder / "convergence.png", dpi=120)
    plt.close(fig)
    if idx is None:
        return
    fig, ax = plt.subplots(figsize=(6, 4.5))
    ok = [e for e in evals if e.feasible]
    ax.loglog(
        [e.metrics[TV] for e in ok],
        [e.objective for e in ok],
        ".",
        ms=3,
        color="0.7",
        label="feasible candidates",
    )
    ax.loglog(
        [evals[i].metrics[TV] for i in idx],
        [evals[i].objective for i in idx],
        "o-",
        ms=4,
        color="tab:blue",
        label="Pareto front",
    )
    ax.set_xlabel("TV(tau) per second, N m/s")
    ax.set_ylabel(f"{problem.objective} ({problem.robust})")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(folder / "front.png", dpi=120)
    plt.close(fig)


def tuned_scenario(problem: Problem, e: Evaluation) -> config.Scenario:
    """The first scenario with the tuned gains."""
    return problem.with_gains(problem.cases[0].base, e.values)


def write_tuned(path: Path, problem: Problem, e: Evaluation, settings: dict[str, Any]) -> str:
    """tuned.toml: standalone, checked to load back as the tuned scenario."""
    import tomli_w

    s = tuned_scenario(problem, e)
    name = out_files.derived_name(s.name, f"_tuned_{problem.controller}")
    doc: dict[str, Any] = {
        "name": name,
        "description": (
            f"{s.name} with {problem.controller}'s gains tuned by ssmr tune ({problem.objective}, "
            f"{problem.robust} over {len(problem.runs)} runs, seed {settings['seed']})"
        ),
    }
    for section in out_files.SECTIONS:
        if section == "mujoco" and s.plant.model != "mujoco":
            continue
        sec = getattr(s, section)
        values = {f.name: getattr(sec, f.name) for f in dataclasses.fields(sec)}
        doc[section] = {k: v for k, v in values.items() if v is not None}
    if problem.cases[0].montecarlo is not None:
        # the study section too: `ssmr montecarlo --config tuned.toml` checks the gains on
        # other draws (another --seed) than those they were tuned on
        doc["montecarlo"] = problem.cases[0].montecarlo
    head = "# Written by ssmr-codegen tune: the scenario with the tuned gains, standalone.\n"
    fsutil.atomic_write_text(path, head + tomli_w.dumps(doc))
    out_files.check_reruns(path, s, name)
    return name


def _check_extra() -> None:
    """The optimisers come with the tune extra; without it, one line that says so."""
    import importlib.util

    missing = [m for m in ("cma", "pymoo") if importlib.util.find_spec(m) is None]
    if missing:
        raise session.CommandError(
            f"tune needs the tune extra ({', '.join(missing)} missing): install it with "
            "pip install 'ssmr-codegen[tune]' (make tune does so in a checkout)"
        )


def _run(args: argparse.Namespace, state: dict[str, Any]) -> int:
    t_start = time.perf_counter()
    settings = settings_of(args)
    _check_extra()
    if args.workers is not None and args.workers < 0:
        raise cli.RefusedError(f"--workers {args.workers}: must be >= 0")
    try:
        lib = build.load()
        library = hashlib.sha256(Path(lib.path).read_bytes()).hexdigest()
    except (build.BuildError, OSError) as exc:
        raise session.CommandError(str(exc).splitlines()[0], EXIT_BUILD) from None
    problem = load_problem(settings, library)
    if args.resume is not None:
        folder = Path(args.resume)
        if read_marker(folder, args.resume).get("library_sha256") != library:
            raise cli.RefusedError(
                f"--resume {args.resume}: the tuning ran on another compiled library; its "
                "candidates would mix two builds: start a new tuning instead"
            )
        ses = session.OutputSession(
            None, folder.resolve(), lambda p: (True, ""), flag="--resume", staging=False
        )
    else:
        scen = "+".join(c.name for c in problem.cases)
        name = f"tune-{settings['controller']}-{scen}-b{settings['budget']}-s{settings['seed']}"
        if settings["pareto"]:
            name += "-pareto"
        out = Path(args.out) if args.out is not None else Path("results") / name
        ses = session.OutputSession(args.out, out, is_tune_folder, staging=False)
    client = studies.connect(args.scheduler) if args.scheduler else None
    state["session"] = ses
    ses.open()
    folder = ses.out
    if args.resume is None:
        ses.clear()
    else:
        ses.keep()
    state.update(folder=folder, settings=settings, library=library)
    logged = read_log(folder / LOG)
    state["done"] = len(logged)
    write_marker(folder, settings, "running", len(logged), library)
    info: dict[str, Any] = {}
    with contextlib.ExitStack() as stack:
        if client is not None or args.workers != 0:
            if client is None:
                with session.sigint_ignored():
                    studies.start_fork_server()
            cluster = studies.cluster(args.workers, args.scheduler, info, client)
            client = stack.enter_context(cluster)
        else:
            info["engine"] = "in this process"
        evaluator = Evaluator(problem, client, lib)
        log = stack.enter_context((folder / LOG).open("ab", buffering=0))

        def append(r: dict[str, Any]) -> None:
            studies.append_rows(log, [r])
            state["done"] += 1

        run, opt = optimise(problem, settings, evaluator, logged, append)
        wall = run.wall_s
    slots = evaluator.slots
    eval_wall = run.evaluating_s
    info.update(
        optimiser=opt.name,
        candidates=len(run.evals),
        candidates_run_now=run.new,
        runs_per_candidate=len(problem.runs),
        runs_run_now=evaluator.runs,
        tuning_s=wall,
        runs_per_s=evaluator.runs / eval_wall if evaluator.runs else None,
        run_seconds_in_workers=evaluator.run_seconds,
        optimiser_s=run.optimiser_s,
        # the tuner's own time (the optimiser, logging, bookkeeping) against the evaluations
        tuner_overhead_share=(wall - eval_wall) / eval_wall if eval_wall > 0 else None,
        # the workers' time not spent in runs while candidates were evaluated: scheduling,
        # transfer, and workers idle at the end of each generation
        engine_overhead_share=(
            1 - evaluator.run_seconds / (eval_wall * slots) if evaluator.runs else None
        ),
    )
    write_history(folder / HISTORY, problem, run)
    idx = front(run.evals) if settings["pareto"] else None
    if idx is not None:
        write_front(folder / FRONT, problem, run.evals, idx)
    i_best = (idx[0] if idx else None) if idx is not None else best_index(run.evals)
    title = (
        f"{problem.controller} on {', '.join(c.name for c in problem.cases)}: "
        f"{opt.name}, {len(run.evals)} candidates x {len(problem.runs)} runs"
    )
    if not args.no_plots:
        plot(folder, problem, run, idx, title)
    # the start: the first candidate of both optimisers (NSGA-II: of its first population)
    start = run.evals[0] if run.evals else None
    summary: dict[str, Any] = {
        "tool": TOOL,
        "kind": KIND,
        "controller": problem.controller,
        "scenarios": [c.name for c in problem.cases],
        "draws": [c.draws for c in problem.cases],
        "objective": problem.objective,
        "robust": problem.robust,
        "constraints": [dataclasses.asdict(c) for c in problem.constraints],
        "gains": [dataclasses.asdict(g) for g in problem.gains],
        "settings": settings,
        "engine": info,
        "provenance": out_files.provenance(),
    }

    def described(e: Evaluation) -> dict[str, Any]:
        return {
            "gains": dict(zip((g.name for g in problem.gains), e.values, strict=True)),
            "objective": e.objective,
            "feasible": e.feasible,
            "diverged_runs": e.diverged,
            "metrics": e.metrics,
        }

    if start is not None:
        summary["start"] = described(start)
    if idx is not None:
        summary["front"] = [described(run.evals[i]) for i in idx]
    code = 0
    if i_best is None:
        summary["best"] = None
        code = EXIT_FAULT
    else:
        best = run.evals[i_best]
        summary["best"] = {"evaluation": i_best, **described(best)}
        summary["best"]["toml"] = TUNED
        write_tuned(folder / TUNED, problem, best, settings)
    fsutil.atomic_write_text(
        folder / SUMMARY, json.dumps(_strict(summary), indent=2, allow_nan=False) + "\n"
    )
    write_marker(folder, settings, "complete", len(run.evals), library)
    state["complete"] = True
    total = time.perf_counter() - t_start
    if i_best is None:
        cli.error(
            f"{folder}: none of the {len(run.evals)} candidates met the constraints; "
            "history.csv says by how much they missed"
        )
        return code
    b = run.evals[i_best]
    shown = ", ".join(f"{g.name} = {v:.4g}" for g, v in zip(problem.gains, b.values, strict=True))
    before = f" (start {start.objective:.4g})" if start is not None and start.feasible else ""
    if idx is not None:
        before = f" at the least-error end of a front of {len(idx)} (front.csv)"
    print(
        f"tune {problem.controller}: {problem.objective} ({problem.robust}) {b.objective:.4g}"
        f"{before} with {shown}; {len(run.evals)} candidates, {evaluator.runs} runs now at "
        f"{info['runs_per_s'] or 0:.1f} runs/s in {total:.1f} s; {folder}"
    )
    return 0


def _strict(x: Any) -> Any:
    """JSON without NaN or infinity (null instead)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _strict(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_strict(v) for v in x]
    return x


def main(argv: list[str] | None = None) -> int:
    """One-line errors; exit statuses as in the module's docstring."""

    def interrupted(state: dict[str, Any]) -> str:
        folder = state.get("folder")
        if folder is None or state.get("complete"):
            return "nothing was written"
        return (
            f"{state.get('done', 0)} candidates are saved in {folder}; resume with "
            f"--resume {folder}"
        )

    def on_error(state: dict[str, Any], exc: BaseException) -> None:
        folder = state.get("folder")
        if folder is not None and not state.get("complete"):
            write_marker(
                folder, state["settings"], "interrupted", state.get("done", 0), state["library"]
            )

    return session.command(argv, parse_args, _run, interrupted=interrupted, on_error=on_error)


if __name__ == "__main__":
    sys.exit(main())


# --- make bench --------------------------------------------------------------------------
#: the bench row: candidates of the 50 s paper_mc scenario (its draw 0), one run each
BENCH_EVALUATIONS = 2000


def bench(evaluations: int = BENCH_EVALUATIONS, workers: int | None = None) -> dict[str, Any]:
    """``make bench``'s tuning row: ``ssmr tune`` of the SMC's gains with ``evaluations``
    candidates of the 50 s paper_mc scenario (one run each) on a LocalCluster, the
    cluster's start included, and as its peer in the same invocation a Monte Carlo study
    of as many runs of the same law (the machine is shared: compare the ratio). The
    tuner's own share is the optimiser, the log and the bookkeeping against the time its
    candidates took to evaluate."""
    import tempfile

    # the peer is the montecarlo command itself (its files included), run as the user would
    from ssmr_codegen.montecarlo import main as montecarlo_main

    more = [] if workers is None else ["--workers", str(workers)]
    with tempfile.TemporaryDirectory(prefix="ssmr-bench-tune-") as tmp:
        out, peer = Path(tmp) / "t", Path(tmp) / "mc"
        argv = ["--config", "paper_mc", "--draws", "1", "--controller", "smc", "--budget",
                str(evaluations), "--no-plots", "--out", str(out), *more]  # fmt: skip
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()):
            code = main(argv)
        wall = time.perf_counter() - t0
        if code != 0:
            raise RuntimeError(f"the tuning bench failed (exit {code})")
        engine_info = json.loads((out / SUMMARY).read_text())["engine"]
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()):
            code = montecarlo_main(["--config", "paper_mc", "--controllers", "smc", "--n",
                                    str(evaluations), "--out", str(peer), *more])  # fmt: skip
        mc_wall = time.perf_counter() - t0
        if code != 0:
            raise RuntimeError(f"the tuning bench's Monte Carlo peer failed (exit {code})")
    return {
        "tune_2000_evaluations_s": wall * BENCH_EVALUATIONS / evaluations,
        "tune_evaluations_per_s": evaluations / wall,
        "tune_runs_per_s_in_evaluation": engine_info["runs_per_s"],
        "tune_overhead_share": engine_info["tuner_overhead_share"],
        "tune_engine_overhead_share": engine_info["engine_overhead_share"],
        "tune_optimiser_s": engine_info["optimiser_s"],
        "tune_peer_montecarlo_runs_per_s": evaluations / mc_wall,
        "tune_vs_montecarlo_throughput": mc_wall / wall,
    }
