"""One run written as a results folder: the work of ``ssmr simulate``, as a library function.

:func:`write_results` runs a scenario with the compiled closed loop, checks the Lyapunov
function of its law, and writes summary.json, the series and (with a renderer) the figures
into a folder. The simulate command writes into its staging folder with it; a comparison
writes one folder per law, and a Monte Carlo study one per kept run, the same way, so every
results folder is made by the same code. Nothing here prints or exits: faults are raised
(:class:`ssmr_codegen.runtime.engine.SimulationFaultError`), notes go to ``note``.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ssmr_codegen import build, cli, layout
from ssmr_codegen.controllers import DECLARATIONS
from ssmr_codegen.plants import DECLARATIONS as PLANTS
from ssmr_codegen.report import render
from ssmr_codegen.runtime import analysis, config, engine
from ssmr_codegen.spec import Spec

#: above this many bytes of output a run says how much it will write
LARGE_OUTPUT_BYTES = 300 * 2**20
#: a run whose blocks take at most this many bytes is kept in memory by the first pass, so
#: that the second one neither samples the schedules nor runs the loop again; longer runs
#: run twice, streamed (memory does not grow with T)
KEEP_BYTES = 64 * 2**20

#: a progress report for one pass: (label) -> (steps done, steps in all) -> None, or None
Progress = Callable[[str], Callable[[int, int], None] | None]


class _KeptBlocks:
    """Copies of a run's blocks as the first pass gets them, if the whole run fits in
    :data:`KEEP_BYTES` (``blocks`` is None otherwise)."""

    def __init__(self, s: config.Scenario) -> None:
        width = 1 + len(layout.STATE) + len(layout.SIGNALS) + len(layout.EXOGENOUS)
        plant = PLANTS[s.plant.model]
        if Spec.of(s).options.sampled or plant.sampled:
            width += len(engine.EXTRA)
        width += len(plant.signals)
        fits = 8 * width * (s.n_steps + 1) <= KEEP_BYTES
        self.blocks: list[engine.Block] | None = [] if fits else None

    def keep(self, b: engine.Block) -> None:
        if self.blocks is not None:
            z = None if b.z is None else b.z.copy()
            plant = None if b.plant is None else b.plant.copy()
            # the same shapes and element order as the engine's views: every reduction
            # over a kept block adds in the same order as over the block itself (b.t is
            # made anew for each block)
            self.blocks.append(
                engine.Block(b.k0, b.t, b.x.copy(), b.y.copy(), b.w.copy(), z, plant, b.plant_names)
            )


@dataclass(frozen=True)
class Written:
    """What :func:`write_results` wrote, as Python objects.

    folder : the results folder.
    summary : summary.json as written (``metrics``, ``lyapunov``, ``timings``, ``run``, ...).
    metrics : the tracking and effort metrics (SI units in the key names).
    lyapunov : the Lyapunov section, None for a law that declares no Lyapunov function.
    timings : loop and command seconds, steps per second.
    run : horizon, steps, rows, series files, overrides; ``sampled`` and ``plant`` if any.
    """

    folder: Path
    summary: dict[str, Any]
    metrics: dict[str, Any]
    lyapunov: dict[str, Any] | None
    timings: dict[str, float]
    run: dict[str, Any]

    @property
    def sampled(self) -> dict[str, Any] | None:
        """The sampled loop's figures (saturation duty, rejected periods, seed), if sampled."""
        return self.run.get("sampled")

    @property
    def plant(self) -> dict[str, Any] | None:
        """A plug-in plant's own figures (MuJoCo: tilt, loads), if any."""
        return self.run.get("plant")


def output_note(scenario: config.Scenario) -> str | None:
    """A note for a run that writes more than :data:`LARGE_OUTPUT_BYTES`, else None."""
    from ssmr_codegen.report import outputs

    sizes = outputs.estimate_bytes(scenario)
    if sum(sizes.values()) <= LARGE_OUTPUT_BYTES:
        return None
    files = ", ".join(f"{k} {_mib(v)}" for k, v in sizes.items())
    return (
        f"this run writes about {_mib(sum(sizes.values()))} ({files}, at most) and needs "
        "about 200 MB of memory; [output] every = K or series = ... writes less"
    )


def _mib(n: float) -> str:
    return f"{n / 2**30:.1f} GB" if n >= 2**30 else f"{n / 2**20:.0f} MB"


def at_start_message(
    scenario: config.Scenario, exc: engine.SimulationFaultError, with_set: bool
) -> str:
    """The one line of a loop that is not finite at its first step: a bad input."""
    where = scenario.source + (" with --set" if with_set else "")
    return (
        f"{where}: the closed loop is not finite at the first step ({exc.signal} = "
        f"{exc.value:g} at t = {exc.t:.4g} s): the inputs are outside what the model can "
        "evaluate; no results were written"
    )


def write_results(
    scenario: config.Scenario,
    folder: Path,
    lib: build.Library,
    *,
    overrides: Sequence[str] = (),
    renderer: render.Renderer | None = None,
    progress: Progress | None = None,
    t_start: float | None = None,
) -> Written:
    """Run ``scenario`` and write its results into ``folder`` (made if missing).

    Parameters
    ----------
    scenario : the loaded scenario.
    folder : where summary.json, the series and the figures go (a staging folder: a fault
        leaves it incomplete, the caller discards it).
    lib : the compiled library.
    overrides : the ``--set`` strings the scenario was loaded with (recorded in summary.json).
    renderer : draws the figures while the run goes on (None: no figures).
    progress : a report per pass (see :data:`Progress`).
    t_start : when the command started (``perf_counter``), for ``timings.total_s``.

    Raises
    ------
    ssmr_codegen.runtime.engine.SimulationFaultError
        The run diverged (``at_start``: it is not finite at its first step).
    OSError
        The folder cannot be written.
    """
    from ssmr_codegen.report import outputs
    from ssmr_codegen.report.series import FigureCollector

    t_start = time.perf_counter() if t_start is None else t_start
    folder.mkdir(parents=True, exist_ok=True)
    law = DECLARATIONS[scenario.controller.type]

    def bar(label: str) -> Callable[[int, int], None] | None:
        return None if progress is None else progress(label)

    # pass 1: metrics and the bounds (22), which the Lyapunov function needs over the run,
    # and the data of Figures 3-8, which are drawn while the second pass runs
    metrics = analysis.Metrics(scenario)
    fit = analysis.BoundsFit(scenario.n_steps + 1, analysis.m0_diag(scenario))
    trajectory = None if renderer is None else FigureCollector(scenario)
    kept = _KeptBlocks(scenario)

    def first(b: engine.Block) -> None:
        cli.raise_if_terminated()
        metrics.update(b)
        fit.update(b)
        if trajectory is not None:
            trajectory.update(b)
        kept.keep(b)

    info1 = engine.run(scenario, lib, first, bar("pass 1/2"))
    m = metrics.result()
    b0, b1 = fit.bounds()
    windows: list[tuple[str, float, float]] = []
    if renderer is not None and trajectory is not None:
        d = trajectory.result()
        windows = d.windows
        for drawer, names in enumerate(render.SPLIT):
            renderer.submit(d, folder, names, drawer)
    t_reach = analysis.observed_reaching_time(m["reaching_time_s"])
    # the check of (32) only for a law that declares a Lyapunov function (the NTSMC's V says
    # nothing about another law): the others record V, V_dot as NaN
    second = None
    if law.lyapunov:
        second = analysis.LyapunovPass(scenario, b0, b1, t_reach, fit.max_rho, lib)
    lyap_fig = None
    if renderer is not None and second is not None:
        lyap_fig = FigureCollector(scenario, (b0, b1), trajectory=False)
    writer = outputs.SeriesWriter(folder, scenario, lib)

    def draw_lyapunov() -> None:
        if renderer is not None and lyap_fig is not None and second is not None:
            d = dataclasses.replace(lyap_fig.result(), windows=windows, verdict=second.verdict())
            renderer.submit(d, folder, render.LYAPUNOV, render.LYAPUNOV_DRAWER)

    def again(b: engine.Block) -> tuple[np.ndarray, np.ndarray]:
        cli.raise_if_terminated()
        if second is None:
            nan = np.full(b.t.size, np.nan)
            return nan, nan
        V, V_dot = second.update(b)
        if lyap_fig is not None:
            lyap_fig.update(b, V, V_dot)
        return V, V_dot

    second_loop_s = 0.0
    try:
        if kept.blocks is not None:
            # the run is in memory: V first, so that lyapunov.png is drawn while the series
            # is written; neither the schedules nor the loop run again
            values = [again(b) for b in kept.blocks]
            draw_lyapunov()
            for b, (V, V_dot) in zip(kept.blocks, values, strict=True):
                cli.raise_if_terminated()
                writer.write(b, V, V_dot)
        else:
            # pass 2: the same deterministic run again, now with V, the series and the data
            # of lyapunov.png
            info2 = engine.run(scenario, lib, lambda b: writer.write(b, *again(b)), bar("pass 2/2"))
            if not (info1.final_state == info2.final_state).all():  # pragma: no cover
                raise AssertionError("the two passes of a deterministic run differ")
            second_loop_s = info2.loop_seconds
            draw_lyapunov()
    except BaseException:
        writer.close()  # a fault or an interrupt: the rows are short, by design
        raise
    writer.finish()
    lyap = None if second is None else second.result()
    if not law.surface:  # its recorded S is the velocity error: no reaching time
        m["reaching_time_s"] = [None] * len(m["reaching_time_s"])
    timings = dict(info1.timings)
    timings["steps_per_s"] = scenario.n_steps / info1.loop_seconds
    timings["second_pass_loop_s"] = second_loop_s
    run_info: dict[str, Any] = {
        "horizon_s": scenario.n_steps * scenario.simulation.dt,
        "n_steps": scenario.n_steps,
        "recorded_rows": outputs.recorded_rows(scenario),
        "every": scenario.output.every,
        "series_files": writer.files(),
        "overrides": list(overrides),
    }
    if info1.sampled is not None:
        run_info["sampled"] = info1.sampled
    if info1.plant is not None:
        run_info["plant"] = info1.plant
    if renderer is not None:
        renderer.wait()
    timings["total_s"] = time.perf_counter() - t_start
    summ = outputs.summary(scenario, m, lyap, timings, run_info)
    outputs.write_summary(folder, summ)
    return Written(folder, summ, m, lyap, timings, run_info)
