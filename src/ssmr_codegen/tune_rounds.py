"""``python -m ssmr_codegen.tune_rounds ROUND``: one round of the fair comparison of the laws.

A round (docs/tuning.md, "A fair comparison") tunes every controller of ``compare`` with
``ssmr tune`` under one setting: the same study scenario and draws, optimiser (CMA-ES,
seed 1), budget of candidates, objective and constraints, and the whole loop's gains (the
law's own and the kinematic ones). Then it checks each tuned law against its start:

* ``compare`` on the round's nominal scenario (no sampling), the shipped gains against the
  tuned ones;
* a Monte Carlo study of ``--check-n`` draws of another seed (``--check-seed``, not the
  draws the gains were tuned on), the shipped gains against the tuned ones.

Everything goes to results/tune-rounds/ROUND/: one tuning folder per controller, the checks
in check/, and table.md, table.json and round.png (``--figure PATH`` copies the figure).
A finished tuning is kept, an interrupted one resumed; ``--step check`` only redoes the
checks and the table. Exit status: that of the first step that failed, else 0.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ssmr_codegen import fsutil, paths
from ssmr_codegen.runtime.presets import NAMES as CONTROLLERS

#: the folder of the study scenarios of the rounds (in a checkout)
SCENARIOS = paths.default_root() / "examples" / "tuning"  # a checkout tool (make targets)
OUT = Path("results") / "tune-rounds"
RMS = "position_error_rms_after_transient_m"


@dataclass(frozen=True)
class Round:
    """One round: where the laws are tuned, how much, under which limits."""

    study: str  # a TOML of examples/tuning (with a [montecarlo] section)
    nominal: str  # the scenario compare runs (the study's base)
    draws: int  # draws per candidate
    budget: int  # candidates per law
    constraints: tuple[str, ...]
    check_n: int  # out-of-sample draws
    note: str


ROUNDS = {
    "realistic": Round(
        "paper_realistic_mc.toml",
        "paper_realistic",
        8,
        160,
        ("tv<=3000", "saturation_duty<=0.10"),
        50,
        "paper_realistic (sampled at 200 Hz, 150 N m, lag, encoders, noise, delay) "
        "with paper_mc's uncertainty",
    ),
    "slip": Round(
        "robust_slip_mc.toml",
        "robust",
        6,
        80,
        ("tv<=150", "peak_torque<=250"),
        30,
        "the robust kinematic loop on the slip plant, friction and payload uncertain",
    ),
    "mujoco": Round(
        "robust_mujoco_realistic_mc.toml",
        "robust_mujoco_realistic",
        4,
        32,
        ("tv<=10000", "saturation_duty<=0.12"),
        8,
        "the robust kinematic loop on the MuJoCo contact plant with paper_realistic's "
        "sensors and motors, friction and payload uncertain",
    ),
}


def _study_path(r: Round) -> str:
    """The round's study scenario, relative to the working folder when inside it (the
    path is part of a tuning's settings)."""
    path = SCENARIOS / r.study
    try:
        return str(path.relative_to(Path.cwd()))
    except ValueError:
        return str(path)


def _py(module: str, *args: str) -> int:
    cmd = [sys.executable, "-m", f"ssmr_codegen.{module}", *args]
    print("+", " ".join(cmd), flush=True)
    return subprocess.call(cmd)


def _status(folder: Path) -> str:
    try:
        return str(json.loads((folder / "tune.json").read_text()).get("status", ""))
    except (OSError, ValueError):
        return ""


def tune_all(name: str, r: Round, out: Path, laws: list[str], workers: str | None) -> int:
    from ssmr_codegen import tune

    study = _study_path(r)
    for law in laws:
        folder = out / law
        status = _status(folder)
        if status == "complete":
            print(f"{name}: {law} already tuned in {folder}", flush=True)
            continue
        more = [] if workers is None else ["--workers", workers]
        if status in ("interrupted", "running"):
            code = _py("tune", "--resume", str(folder), *more)
        else:
            gains = ",".join(tune.gains_with_kinematics(law, study))
            cons = [a for c in r.constraints for a in ("--constraint", c)]
            code = _py("tune", "--config", study, "--controller", law, "--gains", gains,
                       "--draws", str(r.draws), "--budget", str(r.budget), "--seed", "1",
                       *cons, "--out", str(folder), *more)  # fmt: skip
        if code not in (0, 3):  # 3: no feasible candidate, a result of the round
            return code
    return 0


def check_all(r: Round, out: Path, laws: list[str], seed: int, n: int) -> int:
    study = _study_path(r)
    check = out / "check"
    check.mkdir(parents=True, exist_ok=True)
    ctl = ",".join(laws)
    steps = [
        ("compare", "--config", r.nominal, "--controllers", ctl, "--no-plots",
         "--out", str(check / "compare-start")),
        ("montecarlo", "--config", study, "--controllers", ctl, "--n", str(n), "--seed",
         str(seed), "--out", str(check / "mc-start")),
    ]  # fmt: skip
    for law in laws:
        tuned = out / law / "tuned.toml"
        if not tuned.exists():
            continue
        steps += [
            ("compare", "--config", str(tuned), "--controllers", law, "--no-plots",
             "--out", str(check / f"compare-{law}")),
            ("montecarlo", "--config", str(tuned), "--controllers", law, "--n", str(n),
             "--seed", str(seed), "--out", str(check / f"mc-{law}")),
        ]  # fmt: skip
    for module, *args in steps:
        code = _py(module, *args)
        if code not in (0, 3):  # 3: a run diverged, which the table reports
            return code
    return 0


def _rows(path: Path) -> list[dict[str, Any]]:
    try:
        return list(json.loads(path.read_text())["rows"])
    except (OSError, ValueError, KeyError):
        return []


def _study(path: Path, law: str) -> dict[str, float] | None:
    """Mean, p95 and worst of the RMS error, TV mean, diverged runs of ``law`` in a study's rows."""
    import csv

    try:
        with path.open() as fh:
            rows = [x for x in csv.DictReader(fh) if x["controller"] == law]
    except OSError:
        return None
    if not rows:
        return None
    ok = [x for x in rows if x["diverged"] in ("False", "false", "0")]
    rms = sorted(float(x[RMS]) for x in ok)
    tv = [0.5 * (float(x["chattering_index_left_Nm_per_s"])
                 + float(x["chattering_index_right_Nm_per_s"])) for x in ok]  # fmt: skip

    def q(p: float) -> float:
        if not rms:
            return math.nan
        # linear interpolation between order statistics (numpy's default)
        i = p * (len(rms) - 1)
        lo = math.floor(i)
        hi = min(lo + 1, len(rms) - 1)
        return rms[lo] + (rms[hi] - rms[lo]) * (i - lo)

    return {
        "n": len(rows),
        "diverged": len(rows) - len(ok),
        "rms_mean": math.fsum(rms) / len(rms) if rms else math.nan,
        "rms_p50": q(0.5),
        "rms_p95": q(0.95),
        "rms_max": rms[-1] if rms else math.nan,
        "tv_mean": math.fsum(tv) / len(tv) if tv else math.nan,
    }


def table(name: str, r: Round, out: Path, laws: list[str]) -> dict[str, Any]:
    check = out / "check"
    start_cmp = {x["controller"]: x for x in _rows(check / "compare-start" / "comparison.json")}
    result: dict[str, Any] = {"round": name, "setting": r.__dict__, "laws": {}}
    for law in laws:
        try:
            summary = json.loads((out / law / "summary.json").read_text())
        except (OSError, ValueError):
            continue
        start, best = summary.get("start"), summary.get("best")
        tuned_cmp = {
            x["controller"]: x for x in _rows(check / f"compare-{law}" / "comparison.json")
        }
        result["laws"][law] = {
            "dims": len(summary["gains"]),
            "start": start,
            "best": best,
            "wall_s": summary["engine"].get("tuning_s"),
            "runs_per_s": summary["engine"].get("runs_per_s"),
            "compare_start": start_cmp.get(law),
            "compare_tuned": tuned_cmp.get(law),
            "study_start": _study(check / "mc-start" / "runs.csv", law),
            "study_tuned": _study(check / f"mc-{law}" / "runs.csv", law),
        }
    fsutil.atomic_write_text(
        out / "table.json", json.dumps(result, indent=2, default=str, allow_nan=True) + "\n"
    )
    fsutil.atomic_write_text(out / "table.md", markdown(result))
    return result


def _mm(x: Any) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{1000 * float(x):.3g}"


def _g(x: Any, fmt: str = ".4g") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return format(float(x), fmt)


def _spread(st: dict[str, Any]) -> str:
    """mean (p95; worst) of a study's RMS errors, in mm."""
    return f"{_mm(st.get('rms_mean'))} ({_mm(st.get('rms_p95'))}; {_mm(st.get('rms_max'))})"


def _nominal(row: dict[str, Any] | None) -> str:
    """A compare row's RMS error in mm, or what happened instead."""
    if not row:
        return "-"
    return "diverges" if row.get("diverged") else _mm(row.get("rms_position_error"))


def markdown(result: dict[str, Any]) -> str:
    s = result["setting"]
    sat = any("saturation" in c for c in s["constraints"])
    second_name = "saturation duty" if sat else "peak torque (N m)"
    lines = [
        f"Round {result['round']}: {s['note']}; {s['budget']} candidates x {s['draws']} draws "
        f"per law, constraints {', '.join(s['constraints'])}, no divergence.",
        "",
        "| controller | dims | tuning draws: RMS start (mm) | RMS tuned (mm) | TV(tau) start / "
        f"tuned (N m/s) | {second_name} start / tuned | nominal run: RMS start (mm) | "
        f"RMS tuned (mm) | {s['check_n']} new draws: RMS start, mean (p95; worst) | "
        "RMS tuned, mean (p95; worst) | diverged start/tuned |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for law, x in result["laws"].items():
        st, be = x["start"] or {}, x["best"] or {}
        sm, bm = st.get("metrics") or {}, be.get("metrics") or {}
        metric, fmt = ("saturation_duty", ".3f") if sat else ("max_abs_torque_Nm", ".4g")
        tv = f"{_g(sm.get('tv_Nm_per_s'))} / {_g(bm.get('tv_Nm_per_s'))}"
        second = f"{_g(sm.get(metric), fmt)} / {_g(bm.get(metric), fmt)}"
        ss, stt = x["study_start"] or {}, x["study_tuned"] or {}
        if st.get("feasible"):
            start_rms = _mm(st.get("objective"))
        elif st.get("diverged_runs"):
            start_rms = "diverges"
        else:
            start_rms = f"{_mm(st.get('objective'))} (infeasible)"
        tuned = _mm(be.get("objective")) if be else "no feasible candidate"
        cells = [
            f"`{law}`",
            str(x["dims"]),
            start_rms,
            tuned,
            tv,
            second,
            _nominal(x["compare_start"]),
            _nominal(x["compare_tuned"]),
            _spread(ss),
            _spread(stt),
            f"{ss.get('diverged', '-')}/{stt.get('diverged', '-')}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    return "\n".join(lines)


def figure(result: dict[str, Any], out: Path, copy: Path | None) -> None:
    import csv

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    laws = list(result["laws"])
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.6))
    styles = ["-", "--", "-.", ":", (0, (5, 1, 1, 1, 1, 1))]
    for i, law in enumerate(laws):
        try:
            with (out / law / "history.csv").open() as fh:
                best = [float(x["best_feasible"]) for x in csv.DictReader(fh)]
        except OSError:
            continue
        best = [1000 * v if math.isfinite(v) else math.nan for v in best]
        a.semilogy(range(len(best)), best, linestyle=styles[i % 5], label=law)
    a.set_xlabel("candidate")
    a.set_ylabel("best feasible mean RMS error (mm)")
    a.set_title("tuning draws", fontsize=9)
    a.legend(fontsize=7)
    width = 0.38
    for j, (key, label) in enumerate((("study_start", "shipped gains"),
                                       ("study_tuned", "tuned gains"))):  # fmt: skip
        med, errs, worst, xs = [], [], [], []
        for i, law in enumerate(laws):
            st = result["laws"][law][key] or {}
            m = st.get("rms_p50", math.nan)
            if m is None or not math.isfinite(m):
                continue
            xs.append(i + (j - 0.5) * width)
            med.append(1000 * m)
            errs.append(1000 * (st["rms_p95"] - m))
            worst.append(1000 * st["rms_max"])
        color = ("0.6", "tab:blue")[j]
        b.bar(xs, med, width, yerr=[[0] * len(errs), errs], capsize=3, label=label,
              color=color)  # fmt: skip
        b.plot(xs, worst, "x", color=color, ms=6)
    b.set_xticks(range(len(laws)), laws, rotation=20, fontsize=7)
    b.set_yscale("log")
    b.set_ylabel("RMS error (mm): median, bar to p95, x worst")
    b.set_title(f"{result['setting']['check_n']} new draws (out of sample)", fontsize=9)
    b.legend(fontsize=7)
    fig.suptitle(f"round {result['round']}: {result['setting']['note']}", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "round.png", dpi=80)
    plt.close(fig)
    if copy is not None:
        copy.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(out / "round.png", copy)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m ssmr_codegen.tune_rounds", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("round", choices=sorted(ROUNDS))
    p.add_argument("--step", choices=("all", "tune", "check", "table"), default="all")
    p.add_argument("--controllers", default=",".join(CONTROLLERS))
    p.add_argument("--workers", default=None, help="passed to ssmr tune")
    p.add_argument("--check-seed", type=int, default=2)
    p.add_argument("--check-n", type=int, default=None)
    p.add_argument("--figure", default=None, help="also copy the figure here")
    args = p.parse_args(argv)
    r = ROUNDS[args.round]
    laws = [x.strip() for x in args.controllers.split(",") if x.strip()]
    bad = [x for x in laws if x not in CONTROLLERS]
    if bad:
        print(f"error: --controllers {args.controllers}: {bad[0]!r} is not one of "
              f"{', '.join(CONTROLLERS)}", file=sys.stderr)  # fmt: skip
        return 2
    out = OUT / args.round
    out.mkdir(parents=True, exist_ok=True)
    if args.step in ("all", "tune"):
        code = tune_all(args.round, r, out, laws, args.workers)
        if code:
            return code
    if args.step in ("all", "check"):
        code = check_all(r, out, laws, args.check_seed, args.check_n or r.check_n)
        if code:
            return code
    result = table(args.round, r, out, laws)
    figure(result, out, Path(args.figure) if args.figure else None)
    print((out / "table.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
