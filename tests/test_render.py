"""The figure drawers: figures as submitted, errors reported, no process left behind."""

from __future__ import annotations

import dataclasses
import os
import time
from functools import cache
from pathlib import Path

import pytest

from ssmr_codegen import cli
from ssmr_codegen.report import figures, render
from ssmr_codegen.report.series import FigureData
from ssmr_codegen.runtime import analysis, config, engine

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@cache
def data() -> tuple[FigureData, FigureData]:
    """Figures 3-8 of a short run, and lyapunov.png's data, as simulate collects them."""
    s = config.load("paper", ["simulation.T=3"])
    r = engine.simulate(s)
    fit = analysis.BoundsFit(s.n_steps + 1)
    for b in r.blocks():
        fit.update(b)
    b0, b1 = fit.bounds()
    V, _ = engine.lyapunov(r, b0, b1, (s.gains.alpha0, s.gains.alpha1))
    trajectory = figures.figure_data(s, r)
    full = figures.figure_data(s, r, V)
    return trajectory, dataclasses.replace(full, lines={}, path={})


def _running(pid: int | None) -> bool:
    """Whether ``pid`` is a live process (a zombie waiting for init has exited)."""
    if pid is None:
        return False
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state not in ("Z", "X")


def _gone(pid: int | None, timeout: float = 5.0) -> bool:
    t0 = time.monotonic()
    while _running(pid):
        if time.monotonic() - t0 > timeout:
            return False
        time.sleep(0.01)
    return True


def test_drawers_write_what_was_submitted_and_stop(tmp_path: Path) -> None:
    trajectory, lyap = data()
    r = render.Renderer()
    try:
        for drawer, names in enumerate(render.SPLIT):
            r.submit(trajectory, tmp_path, names, drawer)
        r.submit(lyap, tmp_path, render.LYAPUNOV, render.LYAPUNOV_DRAWER)
        files = r.wait()
    finally:
        r.close()
    want = sorted(tmp_path / f for f in figures.FIGURES[:7])
    assert files == want
    assert sorted(tmp_path.iterdir()) == want
    for f in files:
        assert f.read_bytes().startswith(PNG_MAGIC), f
    # both drawers ran (the second one is forked by the first) and neither is left
    assert r.second_pid is not None and r.second_pid != os.getpid()
    assert _gone(r.second_pid)


def test_a_renderer_closed_at_once_stops_its_worker() -> None:
    # a worker stopped before it set its own signal handlers must stop all the same: it
    # once got the parent's handler (simulate's), lost the signal when it replaced it, and
    # lived on with its second drawer
    with cli.sigterm_as_exception():
        for _ in range(20):
            r = render.Renderer()
            pid = r.worker_pid
            t0 = time.monotonic()
            r.close()
            assert time.monotonic() - t0 < render.EXIT_TIMEOUT_S
            assert not _running(pid) and _gone(r.second_pid)


def test_a_failed_drawing_is_reported(tmp_path: Path) -> None:
    trajectory, _ = data()
    broken = dataclasses.replace(trajectory, lines={})  # write_figures raises KeyError
    r = render.Renderer()
    try:
        r.submit(broken, tmp_path, frozenset({"fig3_velocity.png"}), 0)
        with pytest.raises(RuntimeError, match="KeyError"):
            r.wait()
    finally:
        r.close()
    assert _gone(r.second_pid)


def test_without_fork_the_figures_are_drawn_in_process(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    trajectory, lyap = data()
    monkeypatch.delattr(render.os, "fork")
    r = render.Renderer()
    assert r.worker_pid is None
    r.submit(trajectory, tmp_path, render.SPLIT[0], 0)
    r.submit(lyap, tmp_path, render.LYAPUNOV, 1)
    assert not list(tmp_path.iterdir())  # drawn when waited for
    files = r.wait()
    r.close()
    # fig9 is drawn in sampled mode only, fig11 on a plant with wheel contact (MuJoCo) only
    want = (render.SPLIT[0] | render.LYAPUNOV) - {"fig9_torque_commanded.png", "fig11_contact.png"}
    assert [f.name for f in files] == sorted(want)
