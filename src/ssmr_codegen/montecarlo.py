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
import json
import math
import os
import shutil
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ssmr_codegen import build, cli, fsutil, runner, session, studies
from ssmr_codegen.cli import EXIT_BUILD, EXIT_FAULT
from ssmr_codegen.controllers import DEFAULT
from ssmr_codegen.report import study as out_files
from ssmr_codegen.report.outputs import is_results_folder, strict
from ssmr_codegen.runtime import batch, config, engine

#: the controllers a study can run (those of compare; ntsmc alone by default)
CONTROLLERS = studies.CONTROLLERS
BATCH_SIZE = studies.BATCH_SIZE
Run = studies.Run
#: (flag, argparse dest) of the settings stored in study.json, which --resume reuses

#: the controllers a study can run (those of compare; ntsmc alone by default)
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
    return studies.settings(
        args.config or "paper_mc",
        args.overrides,
        1000 if args.n is None else args.n,
        1 if args.seed is None else args.seed,
        (args.controllers or DEFAULT).split(","),
    )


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


RUNS_LOG_LIMIT = 2**31


def _read_log(path: Path) -> dict[Run, dict[str, Any]]:
    done: dict[Run, dict[str, Any]] = {}
    if not path.exists():
        return done
    try:
        text = fsutil.read_small_file(path, RUNS_LOG_LIMIT, "runs.jsonl")
    except ValueError as exc:
        raise cli.RefusedError(f"{path}: {exc}") from None
    return studies.read_rows(text.decode("utf-8", errors="replace"))


def _keep(
    folder: Path,
    lib: build.Library,
    worst: tuple[studies.WorstRun, ...],
    base_name: str,
    tag: str,
) -> tuple[list[int], list[int]]:
    """Full results of one controller's runs ``worst`` in kept/, each written from its TOML
    loaded back, as simulate would; (kept, diverged)."""
    kept: list[int] = []
    kept_diverged: list[int] = []
    for w in worst:
        i = w.index
        toml = folder / out_files.KEPT / f"run_{i}{tag}.toml"
        toml.parent.mkdir(exist_ok=True)
        _write_run_toml(toml, w.scenario, base_name, f"_mc{i}{tag}", f"run {i} of the study")
        target = toml.with_suffix("")
        staging = fsutil.make_staging(target)
        try:
            try:
                scenario = config.load(str(toml))
                runner.write_results(scenario, staging, lib)
                fsutil.swap_in(staging, target, is_results_folder)
                diverged = False
            except engine.SimulationFaultError:
                # a divergence, also a loop not finite at its first step (simulate calls that
                # bad input; the study, a run that diverged at t = 0)
                diverged = True
            except (config.ConfigError, fsutil.ReplaceRefusedError) as exc:
                why = str(exc).strip().splitlines()[-1:] or ["?"]
                raise out_files.RerunError(f"kept run {i}{tag} did not re-run: {why[0]}") from None
        finally:
            shutil.rmtree(staging, ignore_errors=True)
        if diverged != w.diverged:
            raise out_files.RerunError(
                f"kept run {i}{tag} {'diverged' if diverged else 'finished'} when re-run, "
                f"but {'diverged' if w.diverged else 'finished'} in the study"
            )
        # a diverged run keeps its TOML only (nothing is written for it)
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
    res: studies.StudyResult,
    lib: build.Library,
    keep: int,
    draw: Callable[[list[tuple[Any, ...]]], list[bytes | None]] | None = None,
) -> dict[str, Any]:
    """The study's files from its result: runs.csv, worst_run*.toml, kept/, the figures and
    summary.json (written last: it says the study is complete)."""
    plan = res.plan
    names = plan.spec.names
    seed = plan.seed
    controllers = plan.controllers
    rows = list(res.rows)
    out_files.write_runs_csv(folder / out_files.RUNS_CSV, rows, names)
    by_controller: dict[str, dict[str, Any]] = {}
    for c, base in plan.bases.items():
        summ = dict(res.by_controller[c])
        worst = res.worst[c]
        w = worst[0]
        # one controller: the file names of a study without --controllers
        tag = "" if len(controllers) == 1 else f"_{c}"
        toml = out_files.worst_toml(tag)
        _write_run_toml(
            folder / toml,
            w.scenario,
            base.name,
            f"_mc{w.index}{tag}",
            f"run {w.index} of the study (seed {seed}), worst by {w.by}"
            + (f" under {c}" if tag else ""),
        )
        summ["worst_run"] = {
            "index": w.index,
            "by": w.by,
            "value": w.value,
            "diverged": w.diverged,
            "toml": toml,
        }
        kept, kept_diverged = _keep(folder, lib, worst, base.name, tag) if keep else ([], [])
        summ["kept_runs"] = kept
        summ["kept_runs_diverged"] = kept_diverged
        by_controller[c] = summ
    # the first controller's results at the top, as in a study of one controller
    summary = {
        "controllers": controllers,
        **by_controller[controllers[0]],
        "by_controller": by_controller,
        "engine": res.info,
        "settings": plan.settings,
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
    settings = _settings(args)
    if args.workers != 0 and args.scheduler is None:
        with session.sigint_ignored():  # workers forked from it ignore Ctrl-C
            studies.start_fork_server()
    plan = studies.plan(settings)
    scenario = plan.scenario
    if args.keep < 0:
        raise cli.RefusedError(f"--keep {args.keep}: must be >= 0")
    studies.check_keep_by(args.keep_by)
    if args.workers is not None and args.workers < 0:
        raise cli.RefusedError(f"--workers {args.workers}: must be >= 0")
    if args.batch_size is not None and args.batch_size < 1:
        raise cli.RefusedError(f"--batch-size {args.batch_size}: must be >= 1")
    if args.resume is not None:
        folder = Path(args.resume).resolve()
        stored = _read_study(folder, args.resume)
        if stored.get("scenario_sha256") != plan.digest:
            raise cli.RefusedError(
                f"--resume {args.resume}: the scenario changed since the "
                "study started; start a new study instead"
            )
        # the study's own folder, written in place: locked, nothing replaced
        ses = session.OutputSession(None, folder, _any_folder, flag="--resume", staging=False)
    else:
        name = f"{scenario.name}-mc-n{plan.n}-s{plan.seed}"
        if plan.controllers != [DEFAULT]:
            # another set of laws is another study: never the default one's folder
            name += "-" + "+".join(plan.controllers)
        if settings["overrides"]:
            name += f"-{cli.overrides_tag(settings['overrides'])}"
        out = Path(args.out) if args.out is not None else Path("results") / name
        settings["out"] = str(out)
        ses = session.OutputSession(args.out, out, out_files.is_study_folder, staging=False)
    client = studies.connect(args.scheduler) if args.scheduler else None
    state["session"] = ses
    if client is not None:
        state["client"] = client
    ses.open()
    folder = ses.out
    try:
        lib = build.load()
        library = studies.library_digest(lib)
    except (build.BuildError, OSError) as exc:
        raise session.CommandError(str(exc).splitlines()[0], EXIT_BUILD) from None
    if args.resume is not None:
        ran_on = json.loads((folder / out_files.STUDY).read_text()).get("library_sha256")
        if ran_on != library:
            then = f"library {ran_on[:12]}" if ran_on else "a library it did not record"
            raise cli.RefusedError(
                f"--resume {args.resume}: the study ran on {then}, this is library "
                f"{library[:12]} (other compiler flags or regenerated code); its runs would "
                "mix two builds: start a new study instead"
            )
    log_path = folder / out_files.RUNS_LOG
    if args.resume is None:
        # an earlier study there is replaced by an empty folder, checked again right before
        ses.clear()
    else:
        ses.keep()
    controllers = plan.controllers
    done = {k: r for k, r in _read_log(log_path).items() if k[0] < plan.n and k[1] in controllers}
    _write_marker(folder, settings, plan.digest, "running", len(done), library)
    state.update(folder=folder, settings=settings, digest=plan.digest, done=done, library=library)
    # every controller runs sample i right after the others: its signals are reused
    todo_runs = [r for r in plan.runs() if r not in done]
    total = len(plan.runs())
    report = _progress(total, time.perf_counter(), len(done))
    with (
        studies.Runner(
            plan,
            lib,
            workers=args.workers,
            scheduler=args.scheduler,
            client=client,
            batch_size=args.batch_size,
        ) as engine_,
        log_path.open("ab", buffering=0) as log,
    ):

        def on_rows(result: batch.BatchResult) -> None:
            studies.append_rows(log, result.rows)
            for r in result.rows:
                done[(r["index"], r["controller"])] = r
            report(len(done))

        info = engine_.run(todo_runs, on_rows)
        ran = len(todo_runs)
        rows = [done[r] for r in plan.runs()]
        res = studies.result(plan, rows, args.keep_by, args.keep, info)
        try:
            summ = _finish(folder, res, lib, args.keep, engine_.draw)
        except out_files.RerunError as exc:
            # not a divergence: the study cannot vouch for the files it wrote
            _write_marker(folder, settings, plan.digest, "failed", len(rows), library)
            cli.error(f"{folder}: {exc}; summary.json was not written")
            return EXIT_FAULT
    _write_marker(folder, settings, plan.digest, "complete", len(rows), library)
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
        f"study {scenario.name}: {plan.n} runs{each} in {folder} ({wall:.1f} s, "
        f"{ran} run now at {info['runs_per_s'] or 0:.1f} runs/s); {outcome}"
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    def saved(state: dict[str, Any]) -> str:
        folder, done = state.get("folder"), state.get("done", {})
        if folder is None or state.get("complete"):
            return "nothing was written"
        total = state["settings"]["n"] * len(state["settings"]["controllers"])
        return f"{len(done)} of {total} runs are saved in {folder}; resume with --resume {folder}"

    def on_error(state: dict[str, Any], exc: BaseException) -> None:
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

    return session.command(argv, parse_args, _run, interrupted=saved, on_error=on_error)


if __name__ == "__main__":
    sys.exit(main())
