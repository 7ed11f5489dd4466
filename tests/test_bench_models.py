"""The bench's Python closed loop is the toolkit's own model, lambdified: it equals the
compiled closed loop (to rounding) at a state off the reference, in every option set the
paper scenarios use."""

from __future__ import annotations

import numpy as np
import pytest

from ssmr_codegen import bench_models, build, layout
from ssmr_codegen.runtime import config


@pytest.mark.parametrize("scenario", ["paper", "corrected"])
def test_lambdified_model_equals_compiled_closed_loop(scenario: str) -> None:
    s = config.load(scenario)
    p = np.ascontiguousarray(s.params())
    rhs = bench_models.closed_loop(p)
    f = build.load().closed_loop_function("generic")
    rng = np.random.default_rng(3)
    for t in (0.0, 12.0, 37.0):
        x = np.ascontiguousarray(s.initial_state() + 0.05 * rng.standard_normal(len(layout.STATE)))
        w = np.ascontiguousarray(config.exogenous(s, np.array([t]))[:, 0])
        x_dot, y = np.empty(len(layout.STATE)), np.empty(len(layout.SIGNALS))
        f.call_pointers(
            [x.ctypes.data, w.ctypes.data, p.ctypes.data], [x_dot.ctypes.data, y.ctypes.data]
        )
        got = rhs(x, w, p)
        assert np.allclose(got, x_dot, rtol=1e-11, atol=1e-11 * np.max(np.abs(x_dot)))


def test_the_bench_feeds_the_controller_inputs_of_its_shape() -> None:
    """make bench times the compiled controller on these inputs: one per argument, each of
    the generated function's size (a new controller state must not break the bench)."""
    from ssmr_codegen import bench, build
    from ssmr_codegen.runtime import config

    f = build.load().controller
    args = bench.controller_inputs(config.load("paper"))
    assert [a.shape for a in args] == [b.shape for b in f.inputs]
    assert all(np.isfinite(np.asarray(out, dtype=float)).all() for out in f(*args))


def test_the_c_harness_times_the_controller_on_the_benchs_inputs() -> None:
    """The harness's controller timing loop evaluates both variants at the bench's inputs
    (its x_c sized by the generated header): both give the Python call's torque."""
    import json
    import subprocess

    from ssmr_codegen import bench

    r = json.loads(subprocess.run([str(build.build_harness()), "bench", "1000"],
                                  capture_output=True, text=True, check=True).stdout)  # fmt: skip
    tau = build.load().controller(*bench.controller_inputs(config.load("paper")))[0][0]
    assert r["check"] == pytest.approx(tau, rel=1e-5)
    assert r["check_fast"] == pytest.approx(tau, rel=1e-5)
