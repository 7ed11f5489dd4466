"""The Numba and JAX baselines of ``make bench`` (the ``bench`` extra; skipped without it):
their formulas, ported from tests/hand.py, agree with the compiled closed loop."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import hand
from ssmr_codegen import bench_baselines as bl
from ssmr_codegen import build, layout
from ssmr_codegen.runtime import config


def _short_paper() -> config.Scenario:
    return config.load("paper", ["simulation.T=0.5"])


@pytest.mark.parametrize("sets", [[], ["plant.mass=139.2", "plant.inertia=26.0"]])
def test_ported_rhs_equals_the_hand_formulas(sets: list[str]) -> None:
    """Plain Python evaluation of the ported right-hand side at generic states (also with
    a true plant heavier than the controller's model)."""
    p = config.load("paper", sets).params()
    rhs = bl._make_rhs(np.sin, np.cos, np.sign, p)
    rng = np.random.default_rng(11)
    for _ in range(200):
        x = rng.uniform(-1, 1, len(layout.STATE))
        x[10:14] = np.abs(x[10:14])  # b_hat >= 0
        x[16] = 0.3 * x[16]  # x_icr_hat within (-a, b)
        w = np.array([0.3, 0.35, -0.18 + 0.05 * rng.uniform(-1, 1), rng.uniform(-1, 1),
                      *rng.uniform(-10, 10, 2), *rng.uniform(-1, 1, 4)])  # fmt: skip
        want, _ = hand.closed_loop(x, w, p)
        np.testing.assert_allclose(np.array(rhs(x, w)), want, rtol=1e-10, atol=1e-9)


@pytest.mark.parametrize("tool", ["numba", "jax"])
def test_baseline_run_agrees_with_the_compiled_run(tool: str) -> None:
    pytest.importorskip(tool)
    if tool == "numba":
        check_baseline_run(tool)
        return
    # JAX starts threads; the figure workers of later tests fork this process, which can
    # deadlock a process that has imported JAX, so JAX runs in a process of its own
    here = Path(__file__).parent
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(here), str(here.parent / "src")]))
    code = "import test_bench_baselines as t; t.check_baseline_run('jax')"
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]


def check_baseline_run(tool: str) -> None:
    """The baseline's run of the short paper scenario against the compiled one."""
    s = _short_paper()
    W, p, x0, h = config.rk4_exogenous(s), s.params(), s.initial_state(), s.simulation.dt
    make = bl.numba_runner if tool == "numba" else bl.jax_runner
    _, run = make(x0, W, h, p)
    X = run()
    X_c, _ = build.load().chunk_function("fast")(x0, W, h, p)
    assert X.shape == (len(layout.STATE), s.n_steps + 1)
    want = bl.final_position_error(np.column_stack([x0, X_c]))
    assert abs(bl.final_position_error(X) - want) <= 1e-6
    # over the first 0.3 s, where the comparison is well-posed, the whole path agrees
    np.testing.assert_allclose(X[0:3, 1:301], X_c[0:3, 0:300], rtol=0, atol=1e-9)


def test_missing_tool_raises_import_error(monkeypatch: pytest.MonkeyPatch) -> None:
    """bench.py turns this ImportError into a skipped row with a message."""
    monkeypatch.setitem(sys.modules, "numba", None)
    s = _short_paper()
    with pytest.raises(ImportError):
        bl.numba_runner(s.initial_state(), config.rk4_exogenous(s), s.simulation.dt, s.params())


def test_bench_skips_missing_baselines_with_a_message(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from ssmr_codegen import bench

    monkeypatch.setitem(sys.modules, "numba", None)
    monkeypatch.setitem(sys.modules, "jax", None)
    out = bench.bench_loops(_short_paper(), build.load(), 1)
    msg = capsys.readouterr().out
    assert "skipping the numba row" in msg and "skipping the jax row" in msg
    assert "numba_ms" not in out and "jax_ms" not in out
    assert out["sim_loop_fast_ms"] > 0 and out["fast_vs_generic_position_m"] < 1e-9
