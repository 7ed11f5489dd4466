"""Draw the figures in worker processes that start (and import matplotlib) while the run goes.

matplotlib costs about 0.4 s to import and 0.6-0.8 s to draw the seven figures, more than
the simulation itself. Two forked processes import it while the parent simulates, and then
draw half of the figures each; where fork is unavailable the figures are drawn in-process.
"""

from __future__ import annotations

import multiprocessing
import signal
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path

from ssmr_codegen.report.series import FigureData

#: the figures of each worker, balanced by drawing time
SPLIT = (
    frozenset({"fig5_pose.png", "fig6_path.png", "fig3_velocity.png", "fig9_torque_commanded.png"}),
    frozenset(
        {
            "fig4_angular_velocity.png",
            "fig7_torque.png",
            "fig8_sliding_surface.png",
            "lyapunov.png",
            "fig10_measurement.png",
        }
    ),
)


def _prepare() -> None:
    # the parent handles Ctrl-C and SIGTERM and then stops the workers
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    import ssmr_codegen.report.figures  # noqa: F401  (the import is the point)


def _nothing() -> None:
    return None


def _draw(d: FigureData, out: str, only: frozenset[str]) -> list[str]:
    from ssmr_codegen.report.figures import write_figures

    return [str(p) for p in write_figures(d, Path(out), only)]


class Renderer:
    """Start with ``Renderer()`` early; ``draw(d, folder)`` later; ``close()`` always."""

    def __init__(self) -> None:
        self.pool: ProcessPoolExecutor | None = None
        self.ready: list[Future[None]] = []
        if "fork" in multiprocessing.get_all_start_methods():
            ctx = multiprocessing.get_context("fork")
            self.pool = ProcessPoolExecutor(len(SPLIT), mp_context=ctx, initializer=_prepare)
            # a trivial task per worker makes both start (and import) now
            self.ready = [self.pool.submit(_nothing) for _ in SPLIT]

    def draw(self, d: FigureData, out: Path) -> list[Path]:
        if self.pool is None:
            from ssmr_codegen.report.figures import write_figures

            return write_figures(d, out)
        jobs = [self.pool.submit(_draw, d, str(out), part) for part in SPLIT]
        return sorted(Path(p) for job in jobs for p in job.result())

    def close(self) -> None:
        if self.pool is None:
            return
        procs = list((getattr(self.pool, "_processes", None) or {}).values())
        self.pool.shutdown(wait=False, cancel_futures=True)
        for proc in procs:
            proc.terminate()  # idle after a finished drawing; an interrupted run must not wait
        for proc in procs:
            proc.join()
        self.pool = None
