"""The Monte Carlo study engine: a study planned and checked, its runs on a Dask cluster (or
in this process), their rows, and the summaries per controller.

:func:`plan` checks a study before anything runs (its scenario, its [montecarlo] section,
the controllers); :class:`Runner` runs its samples in batches and hands each batch's rows to
the caller as they finish (the montecarlo command appends them to runs.jsonl, so a study can
resume); :func:`result` summarises the rows (quantiles, the share meeting the criterion,
rank correlations, the worst runs). :func:`ssmr_codegen.api.montecarlo` is the three in a
row; the montecarlo command adds the study folder, and tune uses the cluster helpers.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

from ssmr_codegen import build, cli, session
from ssmr_codegen.controllers import DEFAULT
from ssmr_codegen.report import study as out_files
from ssmr_codegen.runtime import batch, config, sampling
from ssmr_codegen.runtime.presets import NAMES as CONTROLLER_NAMES
from ssmr_codegen.runtime.presets import has_surface, overrides
from ssmr_codegen.spec import Spec

#: the controllers a study can run (those of compare; ntsmc alone by default)
CONTROLLERS = CONTROLLER_NAMES
#: controllers whose recorded S is the velocity error e_z_dot, not a sliding surface
WITHOUT_SURFACE = frozenset(n for n in CONTROLLERS if not has_surface(n))
SCHEDULER_TIMEOUT_S = 5
Run = tuple[int, str]  # (sample index, controller): one run of a study
#: the environment local workers start in. Dask's own (one thread per BLAS), except that
#: Dask sets MALLOC_TRIM_THRESHOLD_=65536, which also pins glibc's mmap threshold at
#: 128 kB: every block-sized NumPy temporary is then mmap'ed, page-faulted and unmapped
#: again, 4-5 ms of system time a run. With these a run's temporaries stay on the heap;
#: what a worker keeps is bounded anyway (one study's signals, one block of buffers)
WORKER_ENVIRON = {
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MALLOC_TRIM_THRESHOLD_": str(64 << 20),
    "MALLOC_MMAP_THRESHOLD_": str(16 << 20),
}
#: what the fork server imports before it forks local workers (matplotlib for the figures,
#: which the workers draw at the end)
FORK_SERVER_PRELOAD = ["distributed", "ssmr_codegen.runtime.batch", "matplotlib.pyplot"]
#: runs per task at most (tasks shrink towards the end of a study)
BATCH_SIZE = 25


def presets(controllers: list[str]) -> dict[str, list[str]]:
    """Each controller's --set overrides, as compare selects it (loading corrected.toml for
    ntsmc_corrected only when asked for)."""
    if controllers == [DEFAULT]:
        return {DEFAULT: []}
    return {name: overrides(name) for name in controllers}


def _load(
    settings: dict[str, Any],
) -> tuple[dict[str, config.Scenario], sampling.StudySpec, str]:
    """Each controller's base scenario (in the study's order), the spec and the digest."""
    controllers = settings["controllers"]
    chosen = presets(controllers)
    scenario, extras = config.load_with_extras(settings["config"], settings["overrides"])
    spec = sampling.parse_spec(scenario.source, extras.get("montecarlo"))
    sampling.check_support(scenario.source, spec, scenario)
    sampling.check_corners(scenario.source, spec, scenario)
    check_combined(scenario, spec)
    check_composable(scenario, spec)
    bases = {}
    for c in controllers:
        try:
            bases[c] = (
                config.load(settings["config"], [*chosen[c], *settings["overrides"]])
                if chosen[c]
                else scenario
            )
        except config.ConfigError as exc:
            # as in compare: a controller this scenario cannot run
            raise cli.RefusedError(
                f"--controllers {c}: not applicable to {scenario.name}: "
                f"{str(exc)[len(exc.file) + 2 :]}"
            ) from None
    shown = [config.as_dict(s) for s in bases.values()]
    # a one-controller study hashes as before, so older study folders still resume
    what = shown[0] if len(shown) == 1 else shown
    digest = hashlib.sha256(
        json.dumps([what, extras.get("montecarlo")], sort_keys=True, default=str).encode()
    ).hexdigest()
    return bases, spec, digest


def check_composable(s: config.Scenario, spec: sampling.StudySpec) -> None:
    """Refuse a study whose runs' schedules (the sampled offset in front of the scenario's
    schedule) would be too long to load back: worst_run.toml must always re-run."""
    from ssmr_codegen.runtime import expr

    for d in spec.distributions:
        section, name = d.name.split(".")
        field = {"mu_x": "delta_mu_x", "mu_y": "delta_mu_y", "x_icr": "delta_x_icr"}.get(name)
        if section != "plant" or field is None:
            continue
        text = sampling.composed(-1.0, getattr(s.uncertainty, field))
        if len(text) - 4 + sampling.OFFSET_CHARS > expr.MAX_LENGTH:
            raise config.ConfigError(
                s.source,
                f"uncertainty.{field}",
                getattr(s.uncertainty, field),
                f"too long to sample {d.name} on top of it: a run's schedule would exceed "
                f"{expr.MAX_LENGTH} characters; shorten it",
            )


def check_combined(s: config.Scenario, spec: sampling.StudySpec) -> None:
    """Refuse distributions that, with the scenario's schedules on top, leave a physical
    range at some time (X_ICR in (-a, b), friction >= 0, ...)."""
    signals = batch.BaseSignals(s)
    dists = {d.name: d for d in spec.distributions}
    ranges = {
        "mu_x": (0.0, 5.0, "mu_x0"),
        "mu_y": (0.0, 5.0, "mu_y0"),
        "x_icr": (-s.robot.a, s.robot.b, "x_icr0"),
    }
    for name, (lo, hi, nominal_key) in ranges.items():
        d = dists.get(f"plant.{name}") or dists.get(f"nominal.{nominal_key}")
        if d is None:
            continue
        base = getattr(s.nominal, nominal_key)
        row_lo, row_hi = signals.extremes(name)
        s_lo, s_hi = d.support()
        worst_lo, worst_hi = row_lo - base + s_lo, row_hi - base + s_hi
        strict = name == "x_icr"
        bad = (worst_lo <= lo or worst_hi >= hi) if strict else (worst_lo < lo or worst_hi > hi)
        if bad:
            raise config.ConfigError(
                s.source,
                f"montecarlo.parameters.{d.name}",
                {**d.args},
                f"with the scenario's schedule on top, {name} can reach "
                f"[{worst_lo:g}, {worst_hi:g}]; it must stay in {'(' if strict else '['}"
                f"{lo:g}, {hi:g}{')' if strict else ']'} (narrow or truncate the distribution)",
            )


def batches(runs: list[Run], size: int, workers: int) -> list[list[Run]]:
    """Tasks of at most ``size`` runs, shrinking towards the end (guided scheduling): the
    last tasks are short, so no worker idles long while another finishes a big one. From
    ``size`` >= batch.LANE_GROUP on, a task is whole lane groups of the C batch (the last
    one excepted), so that shrinking leaves no SIMD lane empty."""
    out, k, g = [], 0, batch.LANE_GROUP
    while k < len(runs):
        left = len(runs) - k
        n = max(1, min(size, -(-left // (4 * workers))))
        if size >= g:
            n = min(left, max(g, n - n % g))
        out.append(runs[k : k + n])
        k += n
    return out


def append_rows(log: Any, rows: list[dict[str, Any]]) -> None:
    """Append whole lines, or nothing: a write that fails (a full disk) is cut back to the
    last complete line, so that runs.jsonl never ends in a partial row."""
    data = "".join(json.dumps(out_files.strict_row(r)) + "\n" for r in rows).encode("utf-8")
    fd = log.fileno()
    start = os.lseek(fd, 0, os.SEEK_END)
    written = 0
    try:
        while written < len(data):
            written += os.write(fd, data[written:])
    except BaseException as exc:
        if written < len(data):  # a partial batch (full disk, signal): cut back to whole lines
            with contextlib.suppress(OSError):
                os.ftruncate(fd, start)
        if isinstance(exc, OSError) and exc.filename is None:
            raise OSError(exc.errno, exc.strerror, str(log.name)) from None
        raise
    os.fsync(fd)


#: the largest runs.jsonl read on --resume (a row is about 1 kB)
@contextlib.contextmanager
def cluster(
    workers: int | None, scheduler: str | None, info: dict[str, Any], client: Any = None
) -> Iterator[Any]:
    """A Dask client: ``client`` (an existing cluster's), or one of a LocalCluster started
    here; closed on leaving."""
    from dask.distributed import Client, LocalCluster

    t0 = time.perf_counter()
    quiet = logging.getLogger("distributed")
    level = quiet.level
    cluster = None
    try:
        if client is None:
            workers = workers if workers is not None else (os.cpu_count() or 1)
            import dask

            forked = fork_server_started()
            settings: dict[str, Any] = {
                # the environment the spawned workers start in (forked ones have it already)
                f"distributed.nanny.pre-spawn-environ.{k}": v
                for k, v in WORKER_ENVIRON.items()
            }
            if forked:
                settings["distributed.worker.multiprocessing-method"] = "forkserver"
            # spawned workers inherit an ignored SIGINT (forked ones have it from the server)
            spawned = contextlib.nullcontext() if forked else session.sigint_ignored()
            with dask.config.set(settings), spawned:
                cluster = LocalCluster(
                    n_workers=workers,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                    # no dashboard, and its HTTP server (health, metrics) on a free port:
                    # the default 8787 may be another cluster's, which Dask warns about
                    scheduler_kwargs={"dashboard_address": ":0"},
                    silence_logs=logging.CRITICAL,
                )
            info["worker_start"] = "forked from a fork server" if forked else "spawned"
            client = Client(cluster)
            info["engine"] = f"dask LocalCluster, {workers} single-threaded worker processes"
        else:
            info["engine"] = f"dask scheduler {scheduler}"
        info["workers"] = len(client.scheduler_info()["workers"])
        info["cluster_start_s"] = time.perf_counter() - t0
        yield client
    except BaseException:
        # interrupted: the cluster goes down with work in flight, and Dask logs every
        # message it can no longer deliver as CRITICAL, which tells the user nothing
        quiet.setLevel(logging.CRITICAL + 1)
        raise
    finally:
        try:
            if client is not None:
                client.close()
            if cluster is not None:
                cluster.close()
        finally:
            quiet.setLevel(level)


def run_dask(
    client: Any,
    study: batch.Study,
    todo: list[list[Run]],
    lib: build.Library,
    on_rows: Callable[[batch.BatchResult], None],
) -> list[Any]:
    """Run the batches on the cluster of ``client``, handing each result to ``on_rows``.

    Returns the futures of the figure warm-up (keep them until the figures are drawn).
    """
    from dask.distributed import as_completed

    # the library travels as bytes: a ctypes handle cannot be pickled, and remote workers
    # need no compiler (they must run the same platform)
    data = Path(lib.path).read_bytes()
    digest = hashlib.sha256(data).hexdigest()
    shipped = client.scatter(data, broadcast=True)
    futures = [
        client.submit(batch.run_batch, study, idx, shipped, digest, pure=False) for idx in todo
    ]
    warm: list[Any] = []
    workers = list(client.scheduler_info()["workers"])
    try:
        for k, fut in enumerate(as_completed(futures), 1):
            on_rows(fut.result())
            if not warm and len(futures) - k <= len(workers):
                # no run is left waiting: each worker imports matplotlib for the figures
                # once its last run is done, while the others finish theirs. Not sooner: a
                # worker runs a task it holds whenever the next run has not reached it yet
                warm = [
                    client.submit(out_files.prepare_figures, workers=[w], pure=False)
                    for w in workers
                ]
    except BaseException:
        client.cancel(futures + warm)
        raise
    return warm


def draw_on(client: Any, warm: list[Any]) -> Callable[[list[tuple[Any, ...]]], list[bytes | None]]:
    """Draw figures on the (by now idle) workers of ``client``, in parallel."""

    def draw(jobs: list[tuple[Any, ...]]) -> list[bytes | None]:
        futures = [client.submit(out_files.figure_png, *job, pure=False) for job in jobs]
        pngs = list(client.gather(futures))
        client.cancel(warm)
        return pngs

    return draw


def start_fork_server() -> None:
    """Start multiprocessing's fork server now, importing Dask and the run code, so that
    the local workers are forked ready-made when the cluster starts: the imports (about
    half a second a worker when spawned) overlap with this process loading the study, and
    happen once instead of once per worker. Where there is no fork server, workers are
    spawned as Dask does by default."""
    import multiprocessing
    from multiprocessing import forkserver

    if "forkserver" not in multiprocessing.get_all_start_methods():
        return
    saved = dict(os.environ)
    try:
        # the server's environment is what every worker forked from it starts with
        os.environ.update(WORKER_ENVIRON)
        forkserver.set_forkserver_preload(FORK_SERVER_PRELOAD)
        forkserver.ensure_running()
        _FORK_SERVER["started"] = True
    finally:
        os.environ.clear()
        os.environ.update(saved)


#: whether this process started multiprocessing's fork server (the standard library has no
#: public way to ask; only this module starts it)
_FORK_SERVER = {"started": False}


def fork_server_started() -> bool:
    """Whether :func:`start_fork_server` started the server (then Dask forks from it)."""
    # Dask's private flag keeps it from importing every optional package it knows
    # (pandas, ...) into this process to build a preload list the running server would ignore
    import distributed.utils

    running = _FORK_SERVER["started"]
    if running and hasattr(distributed.utils, "_forkserver_preload_set"):
        distributed.utils._forkserver_preload_set = True
    return running


#: the address schemes --scheduler takes (Dask's comm backends that need no extra package)
SCHEDULER_SCHEMES = ("tcp", "tls", "ws", "wss")


def connect(address: str) -> Any:
    """A client of an existing scheduler; a one-line error if it cannot be reached or the
    address cannot be used."""
    from dask.distributed import Client

    scheme = address.split("://", 1)[0].lower() if "://" in address else "tcp"
    if scheme == "ucx":
        raise cli.RefusedError(
            f"--scheduler {address}: UCX is not supported here (it needs the ucxx packages "
            "and an InfiniBand or NVLink setup); use a tcp:// or tls:// address"
        )
    if scheme not in SCHEDULER_SCHEMES:
        raise cli.RefusedError(
            f"--scheduler {address}: unknown address scheme {scheme!r}; use "
            + " or ".join(f"{s}://HOST:PORT" for s in SCHEDULER_SCHEMES)
        )
    try:
        return Client(address, timeout=SCHEDULER_TIMEOUT_S)
    except TypeError as exc:
        if scheme in ("tls", "wss"):
            raise cli.RefusedError(
                f"--scheduler {address}: a {scheme}:// scheduler needs Dask's TLS settings "
                "(distributed.comm.tls.ca-file, .client.cert and .client.key in the Dask "
                "configuration or DASK_DISTRIBUTED__COMM__TLS__* variables)"
            ) from None
        raise cli.RefusedError(f"--scheduler {address}: cannot be used ({exc})") from None
    except (OSError, TimeoutError, ValueError) as exc:
        raise cli.RefusedError(
            f"--scheduler {address}: cannot reach it within {SCHEDULER_TIMEOUT_S} s "
            f"({type(exc).__name__})"
        ) from None
    except Exception as exc:  # any other failure of Dask's client, in one line
        raise cli.RefusedError(
            f"--scheduler {address}: cannot connect ({type(exc).__name__}: {exc})"
        ) from None


# --- a study as Python objects ------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Plan:
    """A study checked before anything runs.

    settings : what defines it (config, overrides, n, seed, controllers; study.json's).
    bases : each controller's base scenario, in the study's order.
    spec : the [montecarlo] section (distributions, criterion).
    digest : sha256 of the scenarios and the section (a resume must match it).
    """

    settings: dict[str, Any]
    bases: dict[str, config.Scenario]
    spec: sampling.StudySpec
    digest: str

    @property
    def controllers(self) -> list[str]:
        return list(self.bases)

    @property
    def scenario(self) -> config.Scenario:
        """The first controller's base scenario (the study's name and source)."""
        return self.bases[self.controllers[0]]

    @property
    def n(self) -> int:
        return int(self.settings["n"])

    @property
    def seed(self) -> int:
        return int(self.settings["seed"])

    def runs(self) -> list[Run]:
        """Every run, in study order: each sample under every controller, one after another
        (a worker reuses the sample's signals)."""
        return [(i, c) for i in range(self.n) for c in self.controllers]

    def batch_study(self) -> batch.Study:
        return batch.Study(
            self.digest, tuple(self.bases.items()), self.spec, self.seed, WITHOUT_SURFACE
        )

    def applied(self, controller: str, index: int) -> config.Scenario:
        """Run ``index``'s scenario under ``controller``: the base with the sample applied
        (in sampled mode with its sensor seed)."""
        base = self.bases[controller]
        draw = sampling.draw(self.spec, self.seed, index)
        return sampling.apply(base, draw, (self.seed, index)).scenario


def settings(
    config_name: str = "paper_mc",
    overrides: Sequence[str] = (),
    n: int = 1000,
    seed: int = 1,
    controllers: Sequence[str] = (DEFAULT,),
    flags: Mapping[str, str] | None = None,
) -> dict[str, Any]:
    """The settings of a study, checked (one-line :class:`ssmr_codegen.cli.RefusedError`
    naming the flag, from ``flags``: e.g. ``{"n": "--n"}``)."""
    flag = {"n": "--n", "seed": "--seed", "controllers": "--controllers", **(flags or {})}
    if n < 1:
        raise cli.RefusedError(f"{flag['n']} {n}: must be at least 1")
    if seed < 0:
        raise cli.RefusedError(f"{flag['seed']} {seed}: must be >= 0")
    names = list(controllers)
    for c in names:
        if c not in CONTROLLERS:
            raise cli.RefusedError(
                f"{flag['controllers']} {c}: unknown; available: {', '.join(CONTROLLERS)}"
            )
        if names.count(c) > 1:
            raise cli.RefusedError(f"{flag['controllers']} {','.join(names)}: {c} is named twice")
    return {
        "config": config_name,
        "overrides": list(overrides),
        "n": n,
        "seed": seed,
        "controllers": names,
    }


def plan(settings: dict[str, Any]) -> Plan:
    """Load and check a study (ConfigError or RefusedError in one line; nothing runs)."""
    bases, spec, digest = _load(settings)
    return Plan(settings, bases, spec, digest)


@dataclass(frozen=True)
class WorstRun:
    """The worst run of a controller by a metric; ``scenario`` re-runs it exactly.

    index : the sample. by, value : the metric that ranks the runs and its value.
    diverged : whether it diverged. scenario : its scenario (the base with the draw applied).
    """

    controller: str
    index: int
    by: str
    value: float
    diverged: bool
    scenario: config.Scenario

    @property
    def spec(self) -> Spec:
        """Its Spec (``ssmr_codegen.simulate(worst.spec)`` runs it again, all series kept)."""
        return Spec.of(self.scenario)


@dataclass(frozen=True)
class StudyResult:
    """A finished study.

    plan : what ran. rows : one dict per run (index, controller, parameters, metrics,
    diverged, ...), study order. by_controller : each controller's summary (quantiles,
    ``share_meeting_criterion``, ``diverged``, rank correlations). worst : each controller's
    worst runs, worst first. info : how it ran (engine, workers, runs per second, ...).
    """

    plan: Plan
    rows: tuple[dict[str, Any], ...]
    by_controller: dict[str, dict[str, Any]]
    worst: dict[str, tuple[WorstRun, ...]]
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def spec(self) -> Spec:
        """The Spec of the study's base scenario (its first controller's)."""
        return Spec.of(self.plan.scenario)

    @property
    def controllers(self) -> list[str]:
        return self.plan.controllers

    @property
    def summary(self) -> dict[str, Any]:
        """The first controller's summary (summary.json's top level)."""
        return self.by_controller[self.plan.controllers[0]]

    @property
    def worst_run(self) -> WorstRun:
        """The first controller's worst run."""
        return self.worst[self.plan.controllers[0]][0]


def result(
    plan: Plan,
    rows: Sequence[dict[str, Any]],
    keep_by: str,
    k: int = 1,
    info: dict[str, Any] | None = None,
) -> StudyResult:
    """Summarise the rows of every run of ``plan``; the ``k`` worst runs per controller."""
    names = plan.spec.names
    by_controller: dict[str, dict[str, Any]] = {}
    worst: dict[str, tuple[WorstRun, ...]] = {}
    for c in plan.controllers:
        mine = [r for r in rows if r["controller"] == c]
        by_controller[c] = out_files.summarise(mine, names, plan.spec.final_error_criterion_m)
        ranked = out_files.worst(mine, keep_by, max(1, k))
        worst[c] = tuple(
            WorstRun(
                c, w["index"], keep_by, w[keep_by], bool(w["diverged"]), plan.applied(c, w["index"])
            )
            for w in ranked
        )
    return StudyResult(plan, tuple(rows), by_controller, worst, dict(info or {}))


def check_keep_by(metric: str, flag: str = "--keep-by") -> None:
    if metric not in batch.METRICS:
        raise cli.RefusedError(f"{flag} {metric}: one of {', '.join(batch.METRICS)}")


class Runner:
    """Runs batches of a study: on a Dask cluster (``client``, or a LocalCluster of
    ``workers`` processes started here; ``workers=0`` runs in this process). A context
    manager: the cluster it starts closes on leaving; :attr:`draw` draws figures on the
    cluster's idle workers while it is open (None in this process)."""

    def __init__(
        self,
        plan: Plan,
        lib: build.Library,
        *,
        workers: int | None = None,
        scheduler: str | None = None,
        client: Any = None,
        batch_size: int | None = None,
    ) -> None:
        self.plan, self.lib = plan, lib
        self.workers, self.scheduler, self.client = workers, scheduler, client
        self.size = batch_size or BATCH_SIZE
        self.info: dict[str, Any] = {"batch_size": self.size}
        self.pool: Any = None
        self.draw: Callable[[list[tuple[Any, ...]]], list[bytes | None]] | None = None
        self._warm: list[Any] = []
        self._stack = contextlib.ExitStack()

    def __enter__(self) -> Runner:
        return self

    def __exit__(
        self, t: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        # the exception goes into the cluster's context (an interrupted cluster silences
        # Dask's logging of the messages it can no longer deliver)
        self._stack.__exit__(t, e, tb)

    def run(
        self,
        todo_runs: list[Run],
        on_rows: Callable[[batch.BatchResult], None],
    ) -> dict[str, Any]:
        """Run ``todo_runs``, handing each batch's result to ``on_rows`` as it finishes;
        returns :attr:`info` with the engine's figures."""
        slots = 1 if self.workers == 0 else (self.workers or os.cpu_count() or 1)
        todo = batches(todo_runs, self.size, slots)
        study = self.plan.batch_study()
        info = self.info
        if todo and (self.workers != 0 or self.scheduler):
            args = (self.workers, self.scheduler, info, self.client)
            self.pool = self._stack.enter_context(cluster(*args))
        elif self.client is not None:
            self._stack.callback(self.client.close)
        run_seconds = [0.0, 0.0, 0.0]  # wall, CPU, in the C batch

        def got(res: batch.BatchResult) -> None:
            cli.raise_if_terminated()
            on_rows(res)
            run_seconds[0] += res.run_seconds
            run_seconds[1] += res.run_cpu_seconds
            run_seconds[2] += res.c_seconds

        t0 = time.perf_counter()
        if not todo:
            info["engine"] = "nothing left to run"
        elif self.pool is None:
            info["engine"] = "in this process"
            for idx in todo:
                got(batch.run_batch(study, idx))
        else:
            self._warm = run_dask(self.pool, study, todo, self.lib, got)
        study_s = time.perf_counter() - t0
        ran = len(todo_runs)
        n_slots = info.get("workers", 1)
        info.update(
            study_s=study_s,
            runs_run=ran,
            runs_per_s=ran / study_s if ran else None,
            run_seconds_in_workers=run_seconds[0],
            run_cpu_seconds_in_workers=run_seconds[1],
            # of the run seconds, those in the C batch (many samples per call, metrics in
            # C): the rest is drawing the samples, packing them, building the rows
            c_seconds_in_workers=run_seconds[2],
            # this process's own CPU (start-up, scheduler, results); workers forked from
            # the fork server are not its children, so the OS does not count them here
            parent_cpu_s=time.process_time(),
            # the share of the workers' time not spent in runs: scheduling, transfer,
            # filling each worker's cache, and workers idle at the end
            engine_overhead_share=1 - run_seconds[0] / (study_s * n_slots) if ran else None,
        )
        if self.pool is not None:
            self.draw = draw_on(self.pool, self._warm)
        return info


def library_digest(lib: build.Library) -> str:
    """sha256 of the compiled library a study runs on (recorded; a resume must match)."""
    return hashlib.sha256(Path(lib.path).read_bytes()).hexdigest()


def read_rows(text: str) -> dict[Run, dict[str, Any]]:
    """The rows of a runs.jsonl (a line cut short by a kill is skipped: that run is redone)."""
    done: dict[Run, dict[str, Any]] = {}
    for line in text.splitlines():
        try:
            row = json.loads(line)
        except ValueError:
            continue
        if not isinstance(row, dict) or not isinstance(row.get("index"), int):
            continue
        # rows of studies older than --controllers have no controller: they ran ntsmc
        row = {"index": row["index"], "controller": row.get("controller", DEFAULT), **row}
        done[(int(row["index"]), row["controller"])] = out_files.unstrict_row(row)
    return done
