"""Monte Carlo study outputs: runs.csv, quantiles, rank correlations, figures, worst run TOML."""

from __future__ import annotations

import csv
import io
import math
import re
from collections.abc import Callable
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from ssmr_codegen.controllers import DEFAULT
from ssmr_codegen.fsutil import atomic_write_bytes, replaceable_folder
from ssmr_codegen.runtime.batch import METRICS, OUTCOME
from ssmr_codegen.runtime.config import NAME_PATTERN, SECTIONS, Scenario

#: the longest scenario name (config.NAME_RULE)
NAME_MAX = 100

TOOL = "ssmr-codegen"
KIND = "montecarlo"
FORMAT_VERSION = 1
STUDY = "study.json"
RUNS_LOG = "runs.jsonl"
RUNS_CSV = "runs.csv"
SUMMARY = "summary.json"
WORST_TOML = "worst_run.toml"
KEPT = "kept"
QUANTILES = (5, 50, 95, 99)
#: the metrics the figures show
MAIN_METRICS = (
    "final_position_error_m",
    "position_error_rms_after_transient_m",
    "max_abs_torque_after_transient_Nm",
    "chattering_index_left_Nm_per_s",
)
#: the data files of a study folder, exactly (worst_run*.toml, the figures and kept/ are
#: named after the study's controllers and runs: see :func:`study_entry_checker`)
STUDY_FILES = (STUDY, RUNS_LOG, RUNS_CSV, SUMMARY)


def worst_toml(tag: str = "") -> str:
    """worst_run.toml, or worst_run_CONTROLLER.toml in a study of several controllers."""
    return WORST_TOML.replace(".toml", f"{tag}.toml")


def columns(param_names: tuple[str, ...]) -> list[str]:
    return ["index", "controller", *param_names, *METRICS, *OUTCOME]


def write_runs_csv(path: Path, rows: list[dict[str, Any]], param_names: tuple[str, ...]) -> None:
    """One line per run; by sample index, the controllers of a sample in the given order."""
    cols = columns(param_names)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for row in sorted(rows, key=lambda r: r["index"]):
            w.writerow([_cell(row[c]) for c in cols])


def _cell(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    return str(v)


def ranks(x: np.ndarray) -> np.ndarray:
    """Ranks with ties averaged (for Spearman's rank correlation)."""
    order = np.argsort(x, kind="stable")
    r = np.empty(x.size)
    r[order] = np.arange(x.size, dtype=float)
    _, inverse, counts = np.unique(x, return_inverse=True, return_counts=True)
    sums = np.bincount(inverse, weights=r)
    return (sums / counts)[inverse]


def spearman(x: np.ndarray, y: np.ndarray) -> float | None:
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3:
        return None
    rx, ry = ranks(x[ok]), ranks(y[ok])
    if rx.std() == 0 or ry.std() == 0:
        return None
    return float(np.corrcoef(rx, ry)[0, 1])


def summarise(
    rows: list[dict[str, Any]], param_names: tuple[str, ...], criterion_m: float
) -> dict[str, Any]:
    """Quantiles of every metric over the runs that did not diverge, the share meeting the
    tracking criterion, and the rank correlation of each metric with each parameter."""
    n = len(rows)
    ok = [r for r in rows if not r["diverged"]]
    quant: dict[str, Any] = {}
    for m in METRICS:
        v = np.array([r[m] for r in ok], dtype=float)
        v = v[np.isfinite(v)]
        quant[m] = (
            {f"p{q}": float(np.percentile(v, q)) for q in QUANTILES}
            | {"mean": float(v.mean()), "min": float(v.min()), "max": float(v.max())}
            if v.size
            else None
        )
    corr: dict[str, dict[str, float | None]] = {}
    for m in MAIN_METRICS:
        y = np.array([r[m] for r in rows], dtype=float)
        corr[m] = {p: spearman(np.array([r[p] for r in rows], dtype=float), y) for p in param_names}
    return {
        "runs": n,
        "diverged": n - len(ok),
        "criterion": f"final position error < {criterion_m:g} m and no divergence",
        "share_meeting_criterion": sum(bool(r["meets_criterion"]) for r in rows) / n,
        "quantiles_percent": list(QUANTILES),
        "metrics": quant,
        "rank_correlation": corr,
    }


def worst(rows: list[dict[str, Any]], metric: str, k: int = 1) -> list[dict[str, Any]]:
    """The k worst runs by ``metric`` (larger is worse); diverged runs are worst of all."""

    def badness(r: dict[str, Any]) -> tuple[int, float]:
        v = r[metric]
        return (1, math.inf) if r["diverged"] else (0, -math.inf if math.isnan(v) else v)

    return sorted(rows, key=badness, reverse=True)[:k]


def derived_name(base: str, suffix: str) -> str:
    """``base + suffix`` (e.g. NAME_mc12_smc) within the scenario name rule: ``base`` is cut
    so the whole stays within 100 characters (the suffix, which tells runs apart, is kept)."""
    name = base[: max(1, NAME_MAX - len(suffix))] + suffix
    assert NAME_PATTERN.fullmatch(name), name
    return name


def portable(s: Scenario) -> Scenario:
    """``s`` as a standalone file names it: a ``table`` reference's file as the absolute
    path of the file it was read from, since the file (a kept run in kept/, worst_run.toml)
    sits in another folder than the scenario that named the file relative to itself, and
    may be re-run from any working directory. A shipped file (found by name among the
    shipped scenarios) keeps its name, which finds it from anywhere."""
    from dataclasses import replace

    from ssmr_codegen.runtime.trajectory import shipped_file

    traj, r = s.trajectory, s.reference
    if traj is None or not traj.file or not r.file:
        return s
    if str(shipped_file(r.file).resolve()) == traj.file:
        return s
    return replace(s, reference=replace(r, file=traj.file))


def scenario_toml(s: Scenario, name: str, description: str) -> str:
    """A standalone scenario file that ``simulate`` runs exactly as ``s``, written with a
    TOML writer: any string a scenario may hold (comments in a schedule, emoji, quotes,
    control characters) is quoted correctly. A reference file is named as :func:`portable`
    says."""
    s = portable(s)
    doc: dict[str, Any] = {"name": name, "description": description}
    for section in SECTIONS:
        if section == "mujoco" and s.plant.model != "mujoco":
            continue  # only allowed with that plant (as_dict leaves it out likewise)
        sec = getattr(s, section)
        # an optional key left unset (e.g. [plant] mu_lateral) is absent: TOML has no None
        values = {f.name: getattr(sec, f.name) for f in fields(sec)}
        doc[section] = {k: v for k, v in values.items() if v is not None}
    head = "# Written by ssmr-codegen montecarlo: one sample of a study, standalone.\n"
    return head + tomli_w.dumps(doc)


class RerunError(RuntimeError):
    """A written scenario does not load back as the run it records (a bug, not bad input)."""


def check_reruns(path: Path, s: Scenario, name: str) -> None:
    """Load ``path`` back and check it is ``s`` (named ``name``); RerunError otherwise."""
    from ssmr_codegen.runtime.config import ConfigError, as_dict, load

    try:
        back = load(str(path))
    except ConfigError as exc:
        raise RerunError(f"{path.name} does not load back: {exc}") from None
    want = {**as_dict(portable(s)), "name": name, "source": str(path)}
    got = as_dict(back)
    for key in ("description",):
        want.pop(key), got.pop(key)
    if got != want:
        diff = [k for k in want if want[k] != got.get(k)]
        raise RerunError(f"{path.name} loads back as another run (differs in {', '.join(diff)})")


#: the study's figures, each drawn by :func:`figure_png`
FIGURES = ("ecdf", "histogram", "scatter_final_error")


def write_figures(
    rows: list[dict[str, Any]],
    by_controller: dict[str, dict[str, Any]],
    param_names: tuple[str, ...],
    out: Path,
    draw: Callable[[list[tuple[Any, ...]]], list[bytes | None]] | None = None,
) -> list[Path]:
    """Write the :data:`FIGURES` into ``out``. ``draw`` maps a list of :func:`figure_png`
    argument tuples to their PNGs (e.g. on idle workers, in parallel); by default they are
    drawn here, one after the other."""
    jobs = [(kind, rows, by_controller, param_names) for kind in FIGURES]
    pngs = draw(jobs) if draw is not None else [figure_png(*job) for job in jobs]
    files = []
    for kind, png in zip(FIGURES, pngs, strict=True):
        if png is not None:
            atomic_write_bytes(out / f"{kind}.png", png)
            files.append(out / f"{kind}.png")
    return files


def prepare_figures() -> None:
    """Import matplotlib for :func:`figure_png` (on a worker with nothing else to do)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot


def figure_png(
    kind: str,
    rows: list[dict[str, Any]],
    by_controller: dict[str, dict[str, Any]],
    param_names: tuple[str, ...],
) -> bytes | None:
    """One figure as PNG bytes: ECDFs or histograms of the main metrics, one curve per
    controller; or the scatter of the final error against the parameters of largest |rank
    correlation| (for the first controller; None if no correlation is defined), one colour
    per controller. ``by_controller``: controller -> its summary."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ssmr_codegen.report.styles import law_styles, scatter_style, step_style

    controllers = list(by_controller)
    ok = {c: [r for r in rows if r["controller"] == c and not r["diverged"]] for c in controllers}
    several = len(controllers) > 1
    # one colour, dash and marker per controller, and narrower lines drawn later: no law is
    # hidden under another that gives the same curve
    style = law_styles(controllers)
    label = {c: f"{c} ({by_controller[c]['diverged']} diverged)" for c in controllers}
    if kind in ("ecdf", "histogram"):
        # several controllers: the same bins for all, so the histograms compare
        bins = {}
        for m in MAIN_METRICS:
            v = np.array([r[m] for c in controllers for r in ok[c]], dtype=float)
            v = v[np.isfinite(v)]
            bins[m] = np.histogram_bin_edges(v, bins=min(50, max(5, v.size // (20 * len(ok)))))
        # fixed margins: tight_layout measures every label and costs a third of the figure
        fig, axes = plt.subplots(2, 2, figsize=(9, 6.5))
        fig.subplots_adjust(left=0.08, right=0.98, bottom=0.08, top=0.93, wspace=0.22, hspace=0.3)
        for ax, m in zip(axes.ravel(), MAIN_METRICS, strict=True):
            for c in controllers:
                v = np.sort(np.array([r[m] for r in ok[c]], dtype=float))
                v = v[np.isfinite(v)]
                if kind == "ecdf":
                    ax.step(
                        v,
                        np.arange(1, v.size + 1) / max(v.size, 1),
                        where="post",
                        label=label[c],
                        **(style[c] if several else {}),
                    )
                else:
                    ax.hist(
                        v,
                        bins=bins[m] if several else min(50, max(5, v.size // 20)),
                        histtype="step" if several else "bar",
                        label=label[c],
                        **(step_style(style[c]) if several else {}),
                    )
            ax.set_ylabel("share of runs" if kind == "ecdf" else "runs")
            ax.set_xlabel(m)
            ax.grid(alpha=0.3)
            if several:
                ax.legend(fontsize=7)
        title = "ECDF" if kind == "ecdf" else "Histograms"
        if several:
            fig.suptitle(f"{title} over {len(rows) // len(controllers)} samples per controller")
        else:
            c = controllers[0]
            fig.suptitle(
                f"{title} over {len(ok[c])} runs ({by_controller[c]['diverged']} diverged)"
            )
    else:
        corr = by_controller[controllers[0]]["rank_correlation"]["final_position_error_m"]
        ranked = sorted(
            (p for p in param_names if corr[p] is not None), key=lambda p: -abs(corr[p])
        )
        top = ranked[:3]
        if not top:
            return None
        fig, axes = plt.subplots(1, len(top), figsize=(4.2 * len(top), 3.8), squeeze=False)
        fig.subplots_adjust(left=0.06, right=0.98, bottom=0.13, top=0.92, wspace=0.3)
        for ax, p in zip(axes[0], top, strict=True):
            for c in controllers:
                y = np.array([r["final_position_error_m"] for r in ok[c]], dtype=float)
                if several:
                    ax.scatter([r[p] for r in ok[c]], y, s=10, label=c, **scatter_style(style[c]))
                else:
                    ax.scatter([r[p] for r in ok[c]], y, s=6, alpha=0.6, label=c)
            ax.set_xlabel(p)
            ax.set_ylabel("final position error [m]")
            ax.set_title(
                f"Spearman ρ = {corr[p]:.2f}" + (f" ({controllers[0]})" if several else "")
            )
            ax.grid(alpha=0.3)
            if several:
                ax.legend(fontsize=7)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return buf.getvalue()


def is_study_folder(folder: Path) -> tuple[bool, str]:
    """Whether ``folder`` may be replaced by a new study: empty, or a study of this tool
    holding only the files it writes: exact names, each of its type (see
    :func:`study_entry_checker`)."""
    marker: dict[str, Any] = {}

    def ours(m: object) -> bool:
        if isinstance(m, dict) and m.get("tool") == TOOL and m.get("kind") == KIND:
            marker.update(m)
            return True
        return False

    def belongs(p: Path) -> bool:
        return study_entry_checker(marker)(p)

    return replaceable_folder(folder, STUDY, ours, belongs, f"a {TOOL} study")


def study_entry_checker(marker: dict[str, Any]) -> Callable[[Path], bool]:
    """Whether an entry of a study folder is one the study wrote, given its study.json: the
    data files, the figures (PNG), worst_run.toml (worst_run_CONTROLLER.toml for each of
    several controllers) and kept/, which may hold only run_I[_CONTROLLER].toml files and
    the results folders simulate wrote next to them."""
    from ssmr_codegen.fsutil import PNG_MAGIC, is_own_leftover, is_regular_file
    from ssmr_codegen.report.outputs import is_results_folder

    raw = marker.get("settings")
    settings: dict[str, Any] = raw if isinstance(raw, dict) else {}
    controllers = settings.get("controllers") or [DEFAULT]
    if not isinstance(controllers, list) or not all(isinstance(c, str) for c in controllers):
        controllers = [DEFAULT]
    tags = [""] if len(controllers) == 1 else [f"_{c}" for c in controllers]
    # studies written before --controllers named one controller's files without a tag
    tags = list(dict.fromkeys(["", *tags]))
    tag_re = "|".join(re.escape(t) for t in tags)
    kept_re = re.compile(rf"^run_(0|[1-9][0-9]{{0,8}})(?:{tag_re})(?P<toml>\.toml)?$")
    pngs = {f"{kind}.png" for kind in FIGURES}
    worst = {worst_toml(t) for t in tags}

    def kept_entry(p: Path) -> bool:
        m = kept_re.match(p.name)
        if m is None:  # what a kept run killed meanwhile left (its lock, its staging)
            return is_own_leftover(p)
        if m["toml"]:
            return is_regular_file(p)
        return p.is_dir() and not p.is_symlink() and is_results_folder(p)[0]

    def belongs(p: Path) -> bool:
        if p.name in STUDY_FILES or p.name in worst:
            return is_regular_file(p)
        if p.name in pngs:
            return is_regular_file(p, PNG_MAGIC)
        if p.name == KEPT:
            if p.is_symlink() or not p.is_dir():
                return False
            try:
                return all(kept_entry(e) for e in p.iterdir())
            except OSError:
                return False
        return False

    return belongs


def strict_row(row: dict[str, Any]) -> dict[str, Any]:
    """A run's row for JSON: NaN as None."""
    return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in row.items()}


def unstrict_row(row: dict[str, Any]) -> dict[str, Any]:
    return {k: (math.nan if v is None else v) for k, v in row.items()}


def provenance() -> dict[str, Any]:
    from ssmr_codegen import build
    from ssmr_codegen.report.outputs import generated_input_hash, tool_versions

    return {
        "tool_versions": tool_versions(),
        "generated_inputs_sha256": generated_input_hash(),
        "library_sources_sha256": build.source_hash(),
    }
