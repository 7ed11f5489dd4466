"""Every law on the paper's and the corrected scenario, on the three plants.

Usage: ``ssmr physics [--T 50] [--plants constrained,slip,mujoco] [--starts paper,rest]
[--out FILE.md] [--figures DIR] [--json FILE]`` (or ``python -m ssmr_codegen.physics``)

Runs every law and preset (kanayama_pi, computed_torque, smc, ntsmc, ntsmc_corrected) on the
``paper`` and ``corrected`` scenarios, from the paper's start (2.2 m off the reference) and
from rest on the reference, on the paper's constrained plant, the slip plant and MuJoCo, and
prints one Markdown table per plant: how the run ended, the position error of the tracked
point after the transient (RMS) and at the end, the peak torque, the maximum tilt and
whether the robot tipped over. The controllers keep the paper's nominal model; only the
simulated plant changes. Writes nothing unless ``--out`` / ``--figures`` / ``--json`` are
given.

Exit status: 0 done (a run that diverges or tips over is a row, not a failure), 1 a full
disk, 2 bad input (nothing written), 4 no compiled library, 130/143 interrupted.
"""

from __future__ import annotations

import io
import json
import math
import os
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ssmr_codegen import build, cli
from ssmr_codegen.controllers import DEFAULT
from ssmr_codegen.plants import DECLARATIONS as PLANT_DECLARATIONS
from ssmr_codegen.runtime import config, engine
from ssmr_codegen.runtime.presets import NAMES, law_of, overrides
from ssmr_codegen.spec import Spec

PLANTS = tuple(PLANT_DECLARATIONS)
SCENARIOS = ("paper", "corrected")
#: the starts: the scenario's own (the paper's, 2.2 m off the reference) and at rest on it
STARTS: dict[str, list[str]] = {
    "paper": [],
    "rest": ["initial.q=[0, 0, 0]", "initial.eta=[0, 0]"],
}
START_LABEL = {"paper": "paper's start", "rest": "at rest on the reference"}
#: the controllers in the table's order: the baselines, then the default law and its presets
CONTROLLERS = tuple(sorted(NAMES, key=lambda n: law_of(n) == DEFAULT))
#: points per curve kept for the figure
CURVE_POINTS = 2000
#: a run that finishes farther than this from the reference has lost it, m
LOST_M = 0.5


def controllers_on(scenario: str) -> tuple[str, ...]:
    """The controllers run on ``scenario``: every one but a preset that takes its options
    from ``scenario`` itself (on ``corrected``, ``ntsmc`` is already the corrected design)."""
    from ssmr_codegen.controllers import presets

    return tuple(n for n in CONTROLLERS if presets()[n][1] != scenario)


@dataclass
class Outcome:
    """One run: what ended it and its figures (SI units; None where it has none).

    stopped_at_s : when a run that did not finish stopped; reason: the fault's words;
    tipped : True/False on a plant that can tip (MuJoCo: past its tilt limit or off the
    ground; slip: a wheel leaving the ground), None on a planar plant that cannot;
    rms_after_transient_m, final_error_m : the tracked point's position error (finished
    runs only); peak_torque_Nm : max |tau| up to the end or the stop; max_tilt_deg : the
    chassis tilt (MuJoCo only); t, error : the error curve, decimated (not in the JSON).
    """

    plant: str
    scenario: str
    start: str
    controller: str
    stopped_at_s: float | None = None
    reason: str = ""
    tipped: bool | None = None
    rms_after_transient_m: float | None = None
    final_error_m: float | None = None
    peak_torque_Nm: float = math.nan
    max_tilt_deg: float | None = None
    t: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    error: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)

    def record(self) -> dict[str, Any]:
        """The JSON record (no curves)."""
        out = asdict(self)
        del out["t"], out["error"]
        return out


def scenario_of(plant: str, scenario: str, start: str, controller: str, T: float,
                extra: Sequence[str] = ()) -> config.Scenario:  # fmt: skip
    """The loaded scenario of one run."""
    on = [] if plant == PLANTS[0] else [f'plant.model="{plant}"']
    sets = [*on, *overrides(controller), *STARTS[start], f"simulation.T={T!r}", *extra]
    return config.load(scenario, sets)


class _Collector:
    """Streams a run's blocks: the tracked point's error, peak torque, tilt."""

    def __init__(self, s: config.Scenario) -> None:
        self.transient = s.simulation.transient
        self.every = max(1, (s.n_steps + 1) // CURVE_POINTS)
        self.n = s.n_steps
        self.t: list[np.ndarray] = []
        self.e: list[np.ndarray] = []
        self.sq = 0.0
        self.count = 0
        self.peak = 0.0
        self.tilt: float | None = None
        self.last = math.nan

    def __call__(self, b: engine.Block) -> None:
        err = np.hypot(b.signal("e_x"), b.signal("e_y"))
        tau = np.abs(np.stack([b.signal("tau_left"), b.signal("tau_right")]))
        self.peak = max(self.peak, float(tau.max()))
        after = b.t >= self.transient
        self.sq += float(np.sum(err[after] ** 2))
        self.count += int(after.sum())
        k = np.arange(b.k0, b.k0 + b.t.size)
        pick = (k % self.every == 0) | (k == self.n)  # and always the last sample
        self.t.append(b.t[pick].copy())
        self.e.append(err[pick].copy())
        self.last = float(err[-1])
        if b.plant is not None and "tilt" in b.plant_names:
            tilt = float(np.degrees(np.abs(b.signal("tilt")).max()))
            self.tilt = tilt if self.tilt is None else max(self.tilt, tilt)


def _can_tip(plant: str) -> bool:
    """A plant that records the chassis tilt (MuJoCo); the planar ones cannot tip over (the
    slip plant can only stop when a wheel's load turns negative: it leaves the ground)."""
    return "tilt" in PLANT_DECLARATIONS[plant].signal_names


def run_one(plant: str, scenario: str, start: str, controller: str, T: float,
            lib: build.Library, extra: Sequence[str] = ()) -> Outcome:  # fmt: skip
    """Run one (plant, scenario, start, controller); a run that stops is run again up to
    just before the stop, so that its curve, peak torque and tilt cover it."""
    s = scenario_of(plant, scenario, start, controller, T, extra)
    out = Outcome(plant, scenario, start, controller)
    c = _Collector(s)
    try:
        engine.run(s, lib, c)
        out.rms_after_transient_m = math.sqrt(c.sq / c.count) if c.count else None
        out.final_error_m = c.last
        out.tipped = False if _can_tip(plant) else None
    except engine.SimulationFaultError as exc:
        out.stopped_at_s = exc.t
        out.reason = str(exc).removeprefix("simulation stopped ")
        words = out.reason.lower()
        off = "left the ground" in words or "leaves the ground" in words
        if _can_tip(plant):
            out.tipped = "tips over" in words or off
        elif off:
            out.tipped = True
        # the same deterministic run again, ending a few steps before the stop
        dt = s.simulation.dt
        period = Spec.of(s).period_steps if PLANT_DECLARATIONS[plant].sampled else 1
        steps = max(period, (math.floor(exc.t / dt) - 2) // period * period)
        short = scenario_of(plant, scenario, start, controller, steps * dt, extra)
        c = _Collector(short)
        engine.run(short, lib, c)
    out.peak_torque_Nm = c.peak
    out.max_tilt_deg = c.tilt
    out.t, out.error = np.concatenate(c.t), np.concatenate(c.e)
    return out


def run_all(
    lib: build.Library,
    plants: Sequence[str] = PLANTS,
    starts: Sequence[str] = tuple(STARTS),
    T: float = 50.0,
    extra: Sequence[str] = (),
    progress: bool = False,
) -> list[Outcome]:
    """Every (plant, scenario, start, controller), in table order."""
    jobs = [(p, sc, st, c) for p in plants for sc in SCENARIOS for st in starts
            for c in controllers_on(sc)]  # fmt: skip
    rows = []
    for i, job in enumerate(jobs):
        cli.raise_if_terminated()
        if progress:
            print(f"\rphysics: {i + 1}/{len(jobs)} {' '.join(job)}\033[K", end="",
                  file=sys.stderr, flush=True)  # fmt: skip
        rows.append(run_one(*job, T, lib, extra))
    if progress:
        print(file=sys.stderr)
    return rows


# --- the document ----------------------------------------------------------------------------
def _num(v: float | None, fmt: str) -> str:
    return "—" if v is None or not math.isfinite(v) else format(v, fmt)


def _lost(o: Outcome) -> bool:
    return o.stopped_at_s is None and (o.final_error_m or 0.0) > LOST_M


def _ended(o: Outcome) -> str:
    if o.stopped_at_s is None:
        return f"finished, {LOST_M:g} m+ off the reference" if _lost(o) else "finished"
    what = "tipped over" if o.tipped else "diverged"
    return f"{what} at {o.stopped_at_s:.3g} s"


def _tipped(o: Outcome) -> str:
    if o.tipped is None:
        return "n/a (planar)"
    return "yes" if o.tipped else "no"


def plant_table(rows: Sequence[Outcome], plant: str) -> str:
    """The Markdown table of one plant."""
    head = ("| scenario | start | controller | run | RMS error after transient [m] | final "
            "error [m] | peak \\|τ\\| [N m] | max tilt [deg] | tipped over |")  # fmt: skip
    lines = [head, "|---|---|---|---|---|---|---|---|---|"]
    for o in rows:
        if o.plant != plant:
            continue
        tilt = _num(o.max_tilt_deg, ".3g") if o.max_tilt_deg is not None else "n/a"
        lines.append(
            f"| {o.scenario} | {START_LABEL[o.start]} | {o.controller} | {_ended(o)} | "
            f"{_num(o.rms_after_transient_m, '.3g')} | {_num(o.final_error_m, '.3g')} | "
            f"{_num(o.peak_torque_Nm, '.4g')} | {tilt} | {_tipped(o)} |"
        )
    return "\n".join(lines) + "\n"


HEADER = """\
<!-- written by `python -m ssmr_codegen.physics --out docs/physics.md --figures docs/figures`
(`make physics`); rerun it after changing a law or a plant. -->

# Every law on three plants

The paper checks its law on its own plant, which imposes X_ICR as a kinematic constraint
and passes any wheel torque to the ground. Here every law of the toolkit runs on the
paper's and the corrected scenario on three plants: the paper's (`constrained`), the slip
plant (`slip`: a planar rigid body whose wheel forces come from slip, with a traction limit;
[the slip plant](slip-plant.md)) and MuJoCo (`mujoco`: a rigid chassis on four wheels with
Coulomb contact, which can tip over; [MuJoCo](mujoco.md)). Each from the paper's start,
2.2 m off the reference, and at rest on the reference. The controllers keep the paper's
nominal model; only the simulated plant changes. On `corrected` the `ntsmc` row is the
corrected design (ICR-point loop, `sign` compensation), and every baseline runs on its
ICR-point kinematic loop; `ntsmc_corrected` on `paper` is the same design. On MuJoCo every
law runs through its own firmware step at 1 kHz, with the torque held between instants;
these scenarios give it exact measurements and no torque limit. With sensor and actuator
models every law gets the same ones
([every law's run on MuJoCo](mujoco.md#every-laws-run-on-this-plant)).

Columns: how the run ended (a run stops when it diverges or the robot tips over), the
tracked point's position error after the transient, RMS and at the end (finished runs
only), the peak torque per side up to the end or the stop (a side transmits about
μ N r = 114 N m at μ = 1), the maximum chassis tilt (MuJoCo) and whether it tipped over
(past `[mujoco] max_tilt` or off the ground; the planar plants cannot). The same run on
one plant with `simulate`: `--set plant.model='"slip"'` and the controller's `--set`
(`ssmr compare` lists them); `ssmr side-by-side --plant slip` gives the printed-against-
corrected table on another plant.
"""


def _when(runs: Sequence[Outcome], one: str, several: str) -> str:
    ts = sorted(o.stopped_at_s for o in runs if o.stopped_at_s is not None)
    if len(ts) == 1:
        return f"1 {one} at {ts[0]:.3g} s"
    return f"{len(ts)} {several}, between {ts[0]:.3g} s and {ts[-1]:.3g} s"


def _summary(rows: Sequence[Outcome], T: float) -> str:
    """A few sentences with the table's numbers (computed, so they stay true)."""
    out = ["", "## What the table shows", ""]
    for plant in dict.fromkeys(o.plant for o in rows):
        for start in dict.fromkeys(o.start for o in rows):
            sel = [o for o in rows if o.plant == plant and o.start == start]
            done = [o for o in sel if o.stopped_at_s is None]
            lost = [o for o in done if _lost(o)]
            tipped = [o for o in sel if o.tipped]
            diverged = [o for o in sel if o.stopped_at_s is not None and not o.tipped]
            text = f"* **{plant}, {START_LABEL[start]}:** {len(done)} of {len(sel)} runs finish"
            rms = [o.rms_after_transient_m for o in done
                   if o.rms_after_transient_m is not None and not _lost(o)]  # fmt: skip
            if rms:
                span = f"{min(rms):.3g}" if len(rms) == 1 else f"{min(rms):.3g} to {max(rms):.3g}"
                text += f" (tracking: RMS error after the transient {span} m)"
            if lost:
                worst = max(o.final_error_m or 0.0 for o in lost)
                text += (f", {len(lost)} of them lost: more than {LOST_M:g} m off the reference "
                         f"at the end (up to {worst:.3g} m)")  # fmt: skip
            if tipped:
                text += "; " + _when(tipped, "tips over", "tip over")
            if diverged:
                text += "; " + _when(diverged, "diverges", "diverge")
            peak = max(o.peak_torque_Nm for o in sel)
            out.append(text + f"; peak torque up to {peak:.4g} N m.")
    out.append("")
    out.append(f"Runs of {T:g} s, `dt` as each scenario sets it.")
    return "\n".join(out) + "\n"


FIGURE = "physics_every_law.png"


def document(rows: Sequence[Outcome], T: float, figure: str | None = FIGURE) -> str:
    parts = [HEADER]
    if figure:
        parts.append(
            f"\n![The tracked point's position error of every law on each plant, paper "
            f"scenario; a cross marks a run that stopped](figures/{figure})\n"
        )
    for plant in dict.fromkeys(o.plant for o in rows):
        parts.append(f"\n## On the `{plant}` plant\n\n{plant_table(rows, plant)}")
    parts.append(_summary(rows, T))
    return "".join(parts)


def figure_png(rows: Sequence[Outcome]) -> bytes:
    """One panel per (start, plant): the tracked point's position error of every controller
    on the ``paper`` scenario (log scale), a cross where a run stopped."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ssmr_codegen.report.styles import law_styles

    sel = [o for o in rows if o.scenario == SCENARIOS[0]]
    plants = list(dict.fromkeys(o.plant for o in sel))
    starts = list(dict.fromkeys(o.start for o in sel))
    names = list(dict.fromkeys(o.controller for o in sel))
    styles = law_styles(names)
    fig, axes = plt.subplots(len(starts), len(plants), figsize=(4.2 * len(plants),
                             3.4 * len(starts)), squeeze=False, sharey=True)  # fmt: skip
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.1, top=0.84, wspace=0.08, hspace=0.35)
    for i, start in enumerate(starts):
        for j, plant in enumerate(plants):
            ax = axes[i][j]
            for name in names:
                o = next(r for r in sel if (r.plant, r.start, r.controller) == (plant, start, name))
                if o.t.size:
                    ax.semilogy(o.t, np.maximum(o.error, 1e-6), label=name, **styles[name])
                if o.stopped_at_s is not None and o.error.size:
                    ax.plot(o.t[-1], max(float(o.error[-1]), 1e-6), "x", ms=9, mew=2,
                            color=styles[name]["color"], zorder=20)  # fmt: skip
            ax.set_title(f"{plant}, {START_LABEL[start]}", fontsize=9)
            ax.grid(alpha=0.3, which="both")
            ax.set_xlabel("t [s]")
            if j == 0:
                ax.set_ylabel("position error [m]")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper center", ncol=len(names), fontsize=8,
               bbox_to_anchor=(0.5, 0.935), frameon=False)  # fmt: skip
    fig.suptitle("Every law, paper scenario: the tracked point's position error on three "
                 "plants (× = the run stopped: diverged or tipped over)", fontsize=10)  # fmt: skip
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return buf.getvalue()


DOCUMENT_HEAD = HEADER.splitlines()[0].split("--out")[0].encode()


def _ours_document(data: bytes) -> bool:
    return data.startswith(DOCUMENT_HEAD)


def _ours_json(data: bytes) -> bool:
    try:
        doc = json.loads(data)
    except ValueError:
        return False
    return (
        isinstance(doc, dict)
        and doc.get("tool") == "ssmr-codegen"
        and doc.get("kind") == ("physics")
    )


def _ours_figure(data: bytes) -> bool:
    from ssmr_codegen import fsutil

    head = data[:256]
    return head.startswith(fsutil.PNG_MAGIC) and b"Software\x00Matplotlib" in head


def _choices(flag: str, raw: str, allowed: Sequence[str]) -> list[str]:
    from ssmr_codegen import session

    got = [x.strip() for x in raw.split(",") if x.strip()]
    bad = [x for x in got if x not in allowed]
    if bad or not got:
        raise session.CommandError(
            f"{flag} {raw}: {'unknown ' + bad[0] if bad else 'empty'}; available: "
            + ", ".join(allowed)
        )
    return got


def main(argv: list[str] | None = None) -> int:
    from ssmr_codegen import session

    parser = cli.Parser(prog=cli.prog("python -m ssmr_codegen.physics"), description=__doc__)
    parser.add_argument("--T", type=float, default=50.0, help="seconds per run (default 50)")
    parser.add_argument("--plants", default=",".join(PLANTS), help="comma-separated plants")
    parser.add_argument("--starts", default=",".join(STARTS), help="paper, rest or both")
    parser.add_argument("--out", help="write the Markdown page to this file")
    parser.add_argument("--figures", help=f"write {FIGURE} into this folder")
    parser.add_argument("--json", help="write every run's figures to this JSON file")
    cli.add_overrides(parser, "override a scenario value for every run (repeatable)")
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)

    def body() -> int:
        plants = _choices("--plants", args.plants, PLANTS)
        starts = _choices("--starts", args.starts, tuple(STARTS))
        if not (math.isfinite(args.T) and 0 < args.T <= 3600):
            raise session.CommandError(f"--T {args.T:g}: must lie in (0, 3600] s")
        fig_path = None
        if args.out is not None:
            session.check_target_file("--out", args.out, _ours_document, "a physics page")
        if args.json is not None:
            session.check_target_file("--json", args.json, _ours_json, "a physics JSON")
        if args.figures is not None:
            session.check_path_text("--figures", args.figures)
            folder = Path(args.figures)
            if os.path.lexists(folder) and (folder.is_symlink() or not folder.is_dir()):
                raise session.CommandError(f"--figures {args.figures}: exists and is not a folder")
            fig_path = str(folder / FIGURE)
            session.check_target_file("--figures", fig_path, _ours_figure, "a physics figure")
        # every run's scenario is checked before the first one runs
        for p in plants:
            for sc in SCENARIOS:
                for st in starts:
                    for c in controllers_on(sc):
                        scenario_of(p, sc, st, c, args.T, args.overrides)
        try:
            lib = build.load()
        except (build.BuildError, OSError) as exc:
            raise session.CommandError(str(exc).splitlines()[0], cli.EXIT_BUILD) from None
        rows = run_all(lib, plants, starts, args.T, args.overrides, sys.stderr.isatty())
        text = document(rows, args.T, FIGURE if fig_path else None)
        sys.stdout.write(text)
        if args.out is not None:
            session.write_file_atomically(
                "--out", args.out, text.encode("utf-8"), _ours_document, "a physics page"
            )
        if fig_path is not None:
            session.write_file_atomically(
                "--figures", fig_path, figure_png(rows), _ours_figure, "a physics figure"
            )
        if args.json is not None:
            doc = {"tool": "ssmr-codegen", "kind": "physics", "T_s": args.T,
                   "overrides": args.overrides, "runs": [o.record() for o in rows]}  # fmt: skip
            from ssmr_codegen.report.outputs import strict

            text_json = json.dumps(strict(doc), indent=2, allow_nan=False, default=_plain)
            data = (text_json + "\n").encode()
            session.write_file_atomically("--json", args.json, data, _ours_json, "a physics JSON")
        return 0

    return session.run_command(body)


def _plain(v: object) -> object:
    if isinstance(v, np.generic):
        return v.item()
    raise TypeError(type(v).__name__)


if __name__ == "__main__":
    sys.exit(main())
