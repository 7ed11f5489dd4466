"""python -m ssmr_codegen.montecarlo: a Monte Carlo robustness study of a scenario.

Each run draws its parameters from the scenario's [montecarlo] section with a seed made of
(--seed, run index) alone, and keeps only its metrics, so results do not depend on the
number of workers or the order of completion. Runs go to a Dask cluster: by default a
LocalCluster with one single-threaded worker process per core, started and closed by this
command; --scheduler ADDRESS uses an existing cluster; --workers 0 runs in this process.

--controllers a,b (those of compare; default ntsmc) runs every sample under each
controller: the same sampled plant, disturbance and start pose. In sampled mode every law
runs its own firmware step.

The study folder (default results/NAME-mc-nN-sSEED) receives each finished batch at once
(runs.jsonl), so Ctrl-C keeps the finished runs and --resume DIR completes the study. At
the end: runs.csv (one row per sample and controller), summary.json (quantiles, share
meeting the criterion, rank correlations per controller under by_controller, the first
controller's also at the top; provenance), figures (one curve per controller), and
worst_run.toml (worst_run_CONTROLLER.toml with several), which simulate re-runs exactly.

The study folder's name has the controllers when they are not ntsmc alone, and the hash
of the --set overrides. study.json records the compiled library's sha256: a resume with
another library is refused. In sampled mode, run i's sensor noise is seeded by (--seed,
i) and the scenario's [sensor] seed; the seed is written into its TOML, which re-runs it
with the same noise. Every TOML is checked to load back as its run.

Exit status: 0 done, 1 a full disk (finished runs kept, whole lines only; resume with
--resume), 2 bad input (nothing written), 3 a kept run or a run's TOML did not
re-run as in the study (study.json says "failed"), 4 no compiled library, 130/143
interrupted, also while the kept runs re-run (finished runs kept; resume with --resume).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import json
import logging
import math
import os
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from ssmr_codegen import build, cli, fsutil, session
from ssmr_codegen.cli import EXIT_BUILD, EXIT_CONFIG, EXIT_FAULT, EXIT_SIGINT, EXIT_SIGTERM
from ssmr_codegen.controllers import DEFAULT
from ssmr_codegen.report import study as out_files
from ssmr_codegen.report.outputs import strict
from ssmr_codegen.runtime import batch, config, sampling
from ssmr_codegen.runtime.presets import NAMES as CONTROLLER_NAMES
from ssmr_codegen.runtime.presets import has_surface, overrides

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
#: (flag, argparse dest) of the settings stored in study.json, which --resume reuses
RESUME_IGNORES = (
    ("--config", "config"),
    ("--n", "n"),
    ("--seed", "seed"),
    ("--controllers", "controllers"),
    ("--out", "out"),
    ("--set", "overrides"),
)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = cli.Parser(
        prog=cli.prog("python -m ssmr_codegen.montecarlo"),
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--config",
        default=None,
        help="scenario with a [montecarlo] section "
        "(shipped: paper_mc) or a TOML path; default paper_mc",
    )
    p.add_argument("--n", type=int, default=None, help="number of runs (default 1000)")
    p.add_argument("--seed", type=int, default=None, help="study seed (default 1)")
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="local worker processes (default: one per core; 0: in this process)",
    )
    p.add_argument(
        "--scheduler",
        default=None,
        help="address of an existing Dask scheduler, "
        "e.g. tcp://host:8786 (its workers need this package installed)",
    )
    p.add_argument(
        "--controllers",
        default=None,
        help="comma-separated controllers to run, each on every sample "
        f"({', '.join(CONTROLLERS)}; default ntsmc)",
    )
    p.add_argument(
        "--out",
        default=None,
        help="study folder; an existing one is replaced only "
        "if it is empty or holds an earlier study",
    )
    p.add_argument(
        "--keep",
        type=int,
        default=0,
        metavar="K",
        help="also write the full results of the K worst runs (kept/)",
    )
    p.add_argument(
        "--keep-by",
        default="final_position_error_m",
        metavar="METRIC",
        help="metric that ranks runs for --keep and worst_run.toml",
    )
    p.add_argument(
        "--resume",
        default=None,
        metavar="DIR",
        help="complete an interrupted study in DIR (its settings are reused)",
    )
    cli.add_overrides(p, "override a scenario value, as for simulate (repeatable)")
    p.add_argument(
        "--batch-size",
        type=int,
        default=None,
        help=f"runs per task at most; tasks shrink towards the end (default {BATCH_SIZE})",
    )
    return p.parse_args(argv)


def _settings(args: argparse.Namespace) -> dict[str, Any]:
    """The settings that define a study (stored in study.json; --resume reuses them)."""
    if args.resume is not None:
        folder = Path(args.resume)
        stored = _read_study(folder, args.resume)
        # every flag that defines a study: a resume takes the stored ones, so a given one
        # would be ignored
        for flag, dest in RESUME_IGNORES:
            if getattr(args, dest) not in (None, []):
                raise cli.RefusedError(
                    f"--resume takes the study's own settings; drop {flag} "
                    "(start a new study to change it)"
                )
        if not isinstance(stored.get("settings"), dict):
            raise cli.RefusedError(f"--resume {folder}: its {out_files.STUDY} has no settings")
        return dict(stored["settings"])
    n = 1000 if args.n is None else args.n
    if n < 1:
        raise cli.RefusedError(f"--n {n}: must be at least 1")
    seed = 1 if args.seed is None else args.seed
    if seed < 0:
        raise cli.RefusedError(f"--seed {seed}: must be >= 0")
    controllers = (args.controllers or DEFAULT).split(",")
    for c in controllers:
        if c not in CONTROLLERS:
            raise cli.RefusedError(
                f"--controllers {c}: unknown; available: {', '.join(CONTROLLERS)}"
            )
        if controllers.count(c) > 1:
            raise cli.RefusedError(f"--controllers {args.controllers}: {c} is named twice")
    return {
        "config": args.config or "paper_mc",
        "overrides": list(args.overrides),
        "n": n,
        "seed": seed,
        "controllers": controllers,
    }


def _read_study(folder: Path, raw: str) -> dict[str, Any]:
    """The study.json of ``folder`` (a regular file of a study of this tool), or a
    one-line refusal naming --resume."""
    session.check_path_text("--resume", raw)
    try:
        stored = json.loads(
            fsutil.read_small_file(folder / out_files.STUDY, fsutil.MARKER_LIMIT, "study.json")
        )
    except (OSError, ValueError):
        raise cli.RefusedError(f"--resume {raw}: no {out_files.STUDY} of a study there") from None
    if (
        not isinstance(stored, dict)
        or stored.get("tool") != out_files.TOOL
        or stored.get("kind") != out_files.KIND
    ):
        raise cli.RefusedError(f"--resume {raw}: not a study of {out_files.TOOL}")
    return stored


def _presets(controllers: list[str]) -> dict[str, list[str]]:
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
    presets = _presets(controllers)
    scenario, extras = config.load_with_extras(settings["config"], settings["overrides"])
    spec = sampling.parse_spec(scenario.source, extras.get("montecarlo"))
    sampling.check_support(scenario.source, spec, scenario)
    sampling.check_corners(scenario.source, spec, scenario)
    _check_combined(scenario, spec)
    _check_composable(scenario, spec)
    bases = {}
    for c in controllers:
        try:
            bases[c] = (
                config.load(settings["config"], [*presets[c], *settings["overrides"]])
                if presets[c]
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


def _check_composable(s: config.Scenario, spec: sampling.StudySpec) -> None:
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


def _check_combined(s: config.Scenario, spec: sampling.StudySpec) -> None:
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


def _progress(total: int, t0: float, done0: int) -> Callable[[int], None]:
    tty = sys.stderr.isatty()
    last = [0.0]

    def report(done: int) -> None:
        now = time.perf_counter()
        if not tty or (now - last[0] < 0.2 and done < total):
            return
        last[0] = now
        rate = (done - done0) / max(now - t0, 1e-9)
        left = (total - done) / rate if rate > 0 else math.inf
        bar = "#" * int(30 * done / total)
        print(
            f"\r[{bar:<30}] {done}/{total} runs, {rate:.1f} runs/s, {left:.0f} s left ",
            end="\n" if done >= total else "",
            file=sys.stderr,
            flush=True,
        )

    return report


def _batches(runs: list[Run], size: int, workers: int) -> list[list[Run]]:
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


def _append_rows(log: Any, rows: list[dict[str, Any]]) -> None:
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
RUNS_LOG_LIMIT = 2**31


def _read_log(path: Path) -> dict[Run, dict[str, Any]]:
    done: dict[Run, dict[str, Any]] = {}
    if not path.exists():
        return done
    try:
        text = fsutil.read_small_file(path, RUNS_LOG_LIMIT, "runs.jsonl")
    except ValueError as exc:
        raise cli.RefusedError(f"{path}: {exc}") from None
    for line in text.decode("utf-8", errors="replace").splitlines():
        try:
            row = json.loads(line)
        except ValueError:  # a line cut short by a kill: that run is redone
            continue
        if not isinstance(row, dict) or not isinstance(row.get("index"), int):
            continue
        # rows of studies older than --controllers have no controller: they ran ntsmc
        row = {"index": row["index"], "controller": row.get("controller", DEFAULT), **row}
        done[(int(row["index"]), row["controller"])] = out_files.unstrict_row(row)
    return done


@contextlib.contextmanager
def _cluster(args: argparse.Namespace, info: dict[str, Any], client: Any = None) -> Iterator[Any]:
    """A Dask client: ``client`` (an existing cluster's), or one of a LocalCluster started
    here; closed on leaving."""
    from dask.distributed import Client, LocalCluster

    t0 = time.perf_counter()
    quiet = logging.getLogger("distributed")
    level = quiet.level
    cluster = None
    try:
        if client is None:
            workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
            import dask

            forked = _fork_server_started()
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
            info["engine"] = f"dask scheduler {args.scheduler}"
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


def _run_dask(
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


def _draw_on(client: Any, warm: list[Any]) -> Callable[[list[tuple[Any, ...]]], list[bytes | None]]:
    """Draw figures on the (by now idle) workers of ``client``, in parallel."""

    def draw(jobs: list[tuple[Any, ...]]) -> list[bytes | None]:
        futures = [client.submit(out_files.figure_png, *job, pure=False) for job in jobs]
        pngs = list(client.gather(futures))
        client.cancel(warm)
        return pngs

    return draw


def _start_fork_server() -> None:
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
    finally:
        os.environ.clear()
        os.environ.update(saved)


def _fork_server_started() -> bool:
    """Whether :func:`_start_fork_server` started the server (then Dask forks from it)."""
    from multiprocessing import forkserver

    # the private flag keeps Dask from importing every optional package it knows (pandas,
    # ...) into this process to build a preload list the running server would ignore
    import distributed.utils

    running = forkserver._forkserver._forkserver_pid is not None  # type: ignore[attr-defined]
    if running and hasattr(distributed.utils, "_forkserver_preload_set"):
        distributed.utils._forkserver_preload_set = True
    return running


#: the address schemes --scheduler takes (Dask's comm backends that need no extra package)
SCHEDULER_SCHEMES = ("tcp", "tls", "ws", "wss")


def _connect(address: str) -> Any:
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


def _keep(
    folder: Path,
    base: config.Scenario,
    spec: sampling.StudySpec,
    seed: int,
    worst: list[dict[str, Any]],
    tag: str,
) -> tuple[list[int], list[int]]:
    """Full results of the runs ``worst`` of one controller in kept/; (kept, diverged)."""
    from ssmr_codegen.simulate import main as simulate_main

    kept: list[int] = []
    kept_diverged: list[int] = []
    for r in worst:
        i = r["index"]
        a = sampling.apply(base, sampling.draw(spec, seed, i), (seed, i))
        toml = folder / out_files.KEPT / f"run_{i}{tag}.toml"
        toml.parent.mkdir(exist_ok=True)
        _write_run_toml(toml, a.scenario, base.name, f"_mc{i}{tag}", f"run {i} of the study")
        argv = ["--config", str(toml), "--no-plots", "--out", str(toml.with_suffix(""))]
        err = io.StringIO()
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
            code = simulate_main(argv)
        # simulate handles the signal itself (and says nothing here): it is the study's
        if code == EXIT_SIGINT:
            raise KeyboardInterrupt
        if code == EXIT_SIGTERM:
            raise cli.Terminated
        # a divergence: exit 3, or a closed loop that is not finite at its first step
        # (simulate calls that bad input; the study, a run that diverged at t = 0)
        diverged = code == EXIT_FAULT or (
            code == EXIT_CONFIG and "not finite at the first step" in err.getvalue()
        )
        if code != 0 and not diverged:
            why = err.getvalue().strip().splitlines()[-1:] or [f"exit {code}"]
            raise out_files.RerunError(f"kept run {i}{tag} did not re-run: {why[0]}")
        if diverged != bool(r["diverged"]):
            raise out_files.RerunError(
                f"kept run {i}{tag} {'diverged' if diverged else 'finished'} when re-run, "
                f"but {'diverged' if r['diverged'] else 'finished'} in the study"
            )
        # a diverged run keeps its TOML only (simulate writes nothing for it)
        (kept_diverged if diverged else kept).append(i)
    return kept, kept_diverged


def _write_run_toml(
    path: Path, s: config.Scenario, base_name: str, suffix: str, description: str
) -> None:
    """One run's scenario as a standalone TOML file, checked to load back as that run."""
    name = out_files.derived_name(base_name, suffix)
    fsutil.atomic_write_text(path, out_files.scenario_toml(s, name, description))
    out_files.check_reruns(path, s, name)


def _finish(
    folder: Path,
    settings: dict[str, Any],
    spec: sampling.StudySpec,
    bases: dict[str, config.Scenario],
    rows: list[dict[str, Any]],
    info: dict[str, Any],
    args: argparse.Namespace,
    draw: Callable[[list[tuple[Any, ...]]], list[bytes | None]] | None = None,
) -> dict[str, Any]:
    names = spec.names
    seed = settings["seed"]
    controllers = list(bases)
    out_files.write_runs_csv(folder / out_files.RUNS_CSV, rows, names)
    by_controller: dict[str, dict[str, Any]] = {}
    for c, base in bases.items():
        mine = [r for r in rows if r["controller"] == c]
        summ = out_files.summarise(mine, names, spec.final_error_criterion_m)
        worst = out_files.worst(mine, args.keep_by, max(1, args.keep))
        w = worst[0]
        # one controller: the file names of a study without --controllers
        tag = "" if len(controllers) == 1 else f"_{c}"
        applied = sampling.apply(base, sampling.draw(spec, seed, w["index"]), (seed, w["index"]))
        toml = out_files.worst_toml(tag)
        _write_run_toml(
            folder / toml,
            applied.scenario,
            base.name,
            f"_mc{w['index']}{tag}",
            f"run {w['index']} of the study (seed {seed}), worst by {args.keep_by}"
            + (f" under {c}" if tag else ""),
        )
        summ["worst_run"] = {
            "index": w["index"],
            "by": args.keep_by,
            "value": w[args.keep_by],
            "diverged": w["diverged"],
            "toml": toml,
        }
        kept, kept_diverged = _keep(folder, base, spec, seed, worst, tag) if args.keep else ([], [])
        summ["kept_runs"] = kept
        summ["kept_runs_diverged"] = kept_diverged
        by_controller[c] = summ
    # the first controller's results at the top, as in a study of one controller
    summary = {
        "controllers": controllers,
        **by_controller[controllers[0]],
        "by_controller": by_controller,
        "engine": info,
        "settings": settings,
        "provenance": out_files.provenance(),
    }
    out_files.write_figures(rows, by_controller, names, folder, draw)
    fsutil.atomic_write_text(
        folder / out_files.SUMMARY,
        json.dumps(strict(summary), indent=2, allow_nan=False) + "\n",
    )
    return summary


def _write_marker(
    folder: Path,
    settings: dict[str, Any],
    digest: str,
    status: str,
    done: int,
    library: str | None = None,
) -> None:
    marker = {
        "tool": out_files.TOOL,
        "kind": out_files.KIND,
        "format_version": out_files.FORMAT_VERSION,
        "status": status,
        "runs_done": done,
        "settings": settings,
        "scenario_sha256": digest,
        # the compiled library the runs ran on: a resume must use the same one
        "library_sha256": library,
    }
    text = json.dumps(marker, indent=2)
    # "running" leaves room (JSON allows trailing blanks) for a later status to be written
    # over it in place, which needs no new disk space when the disk is full
    text += " " * MARKER_RESERVE if status == "running" else ""
    path = folder / out_files.STUDY
    try:
        fsutil.atomic_write_text(path, text + "\n")
    except OSError:
        data = (text.rstrip() + "\n").encode()
        fd = os.open(path, os.O_WRONLY | os.O_NOFOLLOW)
        try:
            size = os.fstat(fd).st_size
            if len(data) > size:
                raise
            os.pwrite(fd, data[:-1].ljust(size - 1) + b"\n", 0)
        finally:
            os.close(fd)


#: blanks after a "running" study.json (bytes)
MARKER_RESERVE = 256


def _any_folder(folder: Path) -> tuple[bool, str]:
    return True, "a study"


def _run(args: argparse.Namespace, state: dict[str, Any]) -> int:
    t_start = time.perf_counter()
    try:
        settings = _settings(args)
        if args.workers != 0 and args.scheduler is None:
            with session.sigint_ignored():  # workers forked from it ignore Ctrl-C
                _start_fork_server()
        bases, spec, digest = _load(settings)
        scenario = bases[settings["controllers"][0]]
        if args.keep < 0:
            raise cli.RefusedError(f"--keep {args.keep}: must be >= 0")
        if args.keep_by not in batch.METRICS:
            raise cli.RefusedError(f"--keep-by {args.keep_by}: one of {', '.join(batch.METRICS)}")
        if args.workers is not None and args.workers < 0:
            raise cli.RefusedError(f"--workers {args.workers}: must be >= 0")
        if args.batch_size is not None and args.batch_size < 1:
            raise cli.RefusedError(f"--batch-size {args.batch_size}: must be >= 1")
        if args.resume is not None:
            folder = Path(args.resume).resolve()
            stored = _read_study(folder, args.resume)
            if stored.get("scenario_sha256") != digest:
                raise cli.RefusedError(
                    f"--resume {args.resume}: the scenario changed since the "
                    "study started; start a new study instead"
                )
        else:
            raw = args.out
            name = f"{scenario.name}-mc-n{settings['n']}-s{settings['seed']}"
            if settings["controllers"] != [DEFAULT]:
                # another set of laws is another study: never the default one's folder
                name += "-" + "+".join(settings["controllers"])
            if settings["overrides"]:
                name += f"-{cli.overrides_tag(settings['overrides'])}"
            out = Path(raw) if raw is not None else Path("results") / name
            settings["out"] = str(out)
        client = _connect(args.scheduler) if args.scheduler else None
    except (config.ConfigError, cli.RefusedError) as exc:
        cli.error(str(exc))
        return EXIT_CONFIG
    if args.resume is not None:
        # the study's own folder, written in place: locked, nothing replaced
        ses = session.OutputSession(None, folder, _any_folder, flag="--resume", staging=False)
    else:
        ses = session.OutputSession(args.out, out, out_files.is_study_folder, staging=False)
    state["session"] = ses
    if client is not None:
        state["client"] = client
    ses.open()
    folder = ses.out
    try:
        lib = build.load()
        library = hashlib.sha256(Path(lib.path).read_bytes()).hexdigest()
    except (build.BuildError, OSError) as exc:
        cli.error(str(exc).splitlines()[0])
        return EXIT_BUILD
    if args.resume is not None:
        ran_on = json.loads((folder / out_files.STUDY).read_text()).get("library_sha256")
        if ran_on != library:
            then = f"library {ran_on[:12]}" if ran_on else "a library it did not record"
            cli.error(
                f"--resume {args.resume}: the study ran on {then}, this is library "
                f"{library[:12]} (other compiler flags or regenerated code); its runs would "
                "mix two builds: start a new study instead"
            )
            return EXIT_CONFIG
    log_path = folder / out_files.RUNS_LOG
    if args.resume is None:
        # an earlier study there is replaced by an empty folder, checked again right before
        ses.clear()
    else:
        ses.keep()
    done = _read_log(log_path)
    controllers = settings["controllers"]
    done = {k: r for k, r in done.items() if k[0] < settings["n"] and k[1] in controllers}
    _write_marker(folder, settings, digest, "running", len(done), library)
    state.update(folder=folder, settings=settings, digest=digest, done=done, library=library)
    # every controller runs sample i right after the others: its signals are reused
    todo_runs = [(i, c) for i in range(settings["n"]) for c in controllers if (i, c) not in done]
    total = settings["n"] * len(controllers)
    workers = 1 if args.workers == 0 else (args.workers or os.cpu_count() or 1)
    size = args.batch_size or BATCH_SIZE
    todo = _batches(todo_runs, size, workers)
    study = batch.Study(
        digest, tuple(bases.items()), spec, settings["seed"], frozenset(WITHOUT_SURFACE)
    )
    t0 = time.perf_counter()
    report = _progress(total, t0, len(done))
    info: dict[str, Any] = {"batch_size": size}
    with contextlib.ExitStack() as stack:
        pool = None
        if todo and (args.workers != 0 or args.scheduler):
            pool = stack.enter_context(_cluster(args, info, client))
        elif client is not None:
            stack.callback(client.close)
        with log_path.open("ab", buffering=0) as log:
            run_seconds = [0.0, 0.0, 0.0]  # wall, CPU, in the C batch
            warm: list[Any] = []

            def on_rows(result: batch.BatchResult) -> None:
                cli.raise_if_terminated()
                _append_rows(log, result.rows)
                for r in result.rows:
                    done[(r["index"], r["controller"])] = r
                run_seconds[0] += result.run_seconds
                run_seconds[1] += result.run_cpu_seconds
                run_seconds[2] += result.c_seconds
                report(len(done))

            if not todo:
                info["engine"] = "nothing left to run"
            elif pool is None:
                info["engine"] = "in this process"
                for idx in todo:
                    on_rows(batch.run_batch(study, idx))
            else:
                warm = _run_dask(pool, study, todo, lib, on_rows)
        study_s = time.perf_counter() - t0
        ran = len(todo_runs)
        slots = info.get("workers", 1)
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
            engine_overhead_share=1 - run_seconds[0] / (study_s * slots) if ran else None,
        )
        rows = [done[(i, c)] for i in range(settings["n"]) for c in controllers]
        draw = _draw_on(pool, warm) if pool is not None else None
        try:
            summ = _finish(folder, settings, spec, bases, rows, info, args, draw)
        except out_files.RerunError as exc:
            # not a divergence: the study cannot vouch for the files it wrote
            _write_marker(folder, settings, digest, "failed", len(rows), library)
            cli.error(f"{folder}: {exc}; summary.json was not written")
            return EXIT_FAULT
    _write_marker(folder, settings, digest, "complete", len(rows), library)
    state["complete"] = True
    wall = time.perf_counter() - t_start
    per = summ["by_controller"]
    if len(controllers) == 1:
        outcome = (
            f"{100 * summ['share_meeting_criterion']:.1f}% meet '{summ['criterion']}', "
            f"{summ['diverged']} diverged"
        )
    else:
        outcome = f"share meeting '{summ['criterion']}' (diverged): " + ", ".join(
            f"{c} {100 * r['share_meeting_criterion']:.1f}% ({r['diverged']})"
            for c, r in per.items()
        )
    each = "" if len(controllers) == 1 else f" x {len(controllers)} controllers"
    print(
        f"study {scenario.name}: {settings['n']} runs{each} in {folder} ({wall:.1f} s, "
        f"{ran} run now at {info['runs_per_s'] or 0:.1f} runs/s); {outcome}"
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    try:
        args = parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    state: dict[str, Any] = {}

    def body() -> int:
        try:
            return _run(args, state)
        finally:
            if state.get("client") is not None:
                with contextlib.suppress(Exception):
                    state["client"].close()
            if state.get("session") is not None:
                state["session"].close()

    def saved() -> str:
        folder, done = state.get("folder"), state.get("done", {})
        if folder is None or state.get("complete"):
            return "nothing was written"
        total = state["settings"]["n"] * len(state["settings"]["controllers"])
        return f"{len(done)} of {total} runs are saved in {folder}; resume with --resume {folder}"

    def on_error(exc: BaseException) -> None:
        # the study stops here: its study.json must not stay at "running"
        folder = state.get("folder")
        if folder is not None and not state.get("complete"):
            done = state.get("done", {})
            _write_marker(
                folder,
                state["settings"],
                state["digest"],
                "interrupted",
                len(done),
                state.get("library"),
            )

    def interrupted() -> str:
        return saved()

    return session.run_command(body, interrupted, on_error)


if __name__ == "__main__":
    sys.exit(main())
