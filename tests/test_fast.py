"""The fast variant (generated/ssmr_fast.c) against the generic code, variant selection, and
the plain C step loops against CasADi's mapaccum chunk."""

from __future__ import annotations

import os
import shutil
import subprocess
from functools import cache

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ssmr_codegen import build, layout
from ssmr_codegen.runtime import config

#: one-step agreement: the variants differ only in rounding (sqrt vs pow, folded selectors)
STEP_RTOL = 1e-12


@cache
def lib() -> build.Library:
    return build.load()


@cache
def paper() -> config.Scenario:
    return config.load("paper")


def _close(got: np.ndarray, want: np.ndarray, rtol: float, what: str) -> None:
    got, want = np.ravel(got), np.ravel(want)
    scale = max(1.0, float(np.max(np.abs(want))))
    np.testing.assert_allclose(got, want, rtol=rtol, atol=rtol * scale, err_msg=what)


# --- selection --------------------------------------------------------------------------------
def test_paper_scenario_selects_the_fast_variant() -> None:
    assert build.select_variant(paper().params()) == "fast"


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("nominal_model", 1.0),
        ("compensation", 1.0),
        ("compensation", 2.0),
        ("adaptation", 1.0),
        ("adaptation", 2.0),
        ("friction", 1.0),
        ("plant_friction", 1.0),
        ("gamma_1", 1.6),
        ("gamma_2", 1.5000000000000002),
        ("sigma_1", 0.3),
        ("sigma_2", 0.7),
        ("kinematics", 1.0),
        ("kinematics", 2.0),
        ("kinematics", 3.0),
        ("command_filter", 1.0),
    ],
)
def test_other_options_or_exponents_fall_back_to_generic(key: str, value: float) -> None:
    p = paper().params().copy()
    p[layout.PARAMS.index(key)] = value
    assert build.select_variant(p) == "generic"


@pytest.mark.parametrize("key", ["k_x", "beta_1", "k_21", "alpha_0", "epsilon", "m", "mu_x0"])
def test_other_parameters_keep_the_fast_variant(key: str) -> None:
    p = paper().params().copy()
    p[layout.PARAMS.index(key)] *= 1.7
    assert build.select_variant(p) == "fast"


def test_select_variant_rejects_a_wrong_shape() -> None:
    with pytest.raises(ValueError, match="shape"):
        build.select_variant(np.zeros(3))
    with pytest.raises(ValueError, match="unknown variant"):
        lib().chunk_function("turbo")


# --- one evaluation ---------------------------------------------------------------------------
unit = st.floats(-1.0, 1.0, allow_nan=False, allow_subnormal=False)
# states away from the sgn switching surfaces of plant and controller, where any two
# correct evaluations may take different branches
generic = st.floats(0.05, 1.0).flatmap(lambda m: st.sampled_from((m, -m)))
gain = st.floats(0.5, 2.0)


def _vec(n: int, elem: st.SearchStrategy[float] = unit) -> st.SearchStrategy[np.ndarray]:
    return st.lists(elem, min_size=n, max_size=n).map(np.array)


def _fast_params(scale: np.ndarray) -> np.ndarray:
    """Paper parameters with every gain not fixed by the fast variant scaled by ``scale``."""
    p = paper().params().copy()
    free = [layout.PARAMS.index(k) for k in layout.GAINS if k not in layout.FAST_FIXED]
    p[free] *= scale[: len(free)]
    assert build.select_variant(p) == "fast"
    return p


@settings(max_examples=300, deadline=None)
@given(_vec(19, generic), _vec(10), _vec(16, gain))
def test_fast_step_equals_generic_step(x, w, scale) -> None:
    x[10:14] = np.abs(x[10:14])
    x[16] *= 0.3  # x_icr_hat within (-a, b)
    w[0:2] = np.abs(w[0:2])
    w[2] = -0.18 + 0.1 * w[2]
    p = _fast_params(scale)
    W = np.column_stack([w, w, w])
    for name in ("step_function", "closed_loop_function"):
        args = [x, W, np.array([1e-3]), p] if name == "step_function" else [x, w, p]
        want = [o.copy() for o in getattr(lib(), name)("generic")(*args)]
        got = [o.copy() for o in getattr(lib(), name)("fast")(*args)]
        for i, (g, v) in enumerate(zip(got, want, strict=True)):
            _close(g, v, STEP_RTOL, f"{name} output {i}")


@settings(max_examples=300, deadline=None)
@given(_vec(3, generic), _vec(2, generic), _vec(3), _vec(4), _vec(11, generic), _vec(16, gain))
def test_fast_controller_equals_generic_controller(q, eta, q_ref, ref, xc, scale) -> None:
    p = _fast_params(scale)
    xc[2:6] = np.abs(xc[2:6])
    xc[8] *= 0.3
    blocks, k = [], 0
    for names in (layout.ROBOT, layout.NOMINAL, layout.GAINS, layout.OPTIONS):
        blocks.append(p[k : k + len(names)])
        k += len(names)
    args = [q, eta, q_ref, ref, xc, *blocks]
    want = [o.copy() for o in lib().controller_function("generic")(*args)]
    got = [o.copy() for o in lib().controller_function("fast")(*args)]
    for i, (g, v) in enumerate(zip(got, want, strict=True)):
        _close(g, v, STEP_RTOL, f"controller output {i}")


def test_fast_variant_has_the_robust_loop_folded_away() -> None:
    """The fast variant is specialised to the printed tracked point and no command filter
    (layout.FAST_FIXED): its kinematics and command_filter inputs are ignored, so the X_ICR
    estimator's lead point and the filtered commands cannot reach its torque. The generic
    controller does read them (the same inputs give another torque)."""
    p = paper().params()
    q, eta = np.array([0.3, -0.2, 0.4]), np.array([0.5, 0.1])
    q_ref, ref = np.array([0.1, 0.2, 0.6]), np.array([0.6, 0.2, 0.05, -0.01])
    xc = np.array([0.01, -0.02, 0.5, 0.6, 0.2, 0.3, 0.25, -0.15, -0.1, 0.9, -0.4])
    blocks, k = [], 0
    for names in (layout.ROBOT, layout.NOMINAL, layout.GAINS, layout.OPTIONS):
        blocks.append(p[k : k + len(names)].copy())
        k += len(names)
    robust = [b.copy() for b in blocks]
    robust[3][layout.OPTIONS.index("kinematics")] = 3.0
    robust[3][layout.OPTIONS.index("command_filter")] = 1.0
    for variant, same in (("fast", True), ("generic", False)):
        f = lib().controller_function(variant)
        printed = f(q, eta, q_ref, ref, xc, *blocks)[0].copy()
        other = f(q, eta, q_ref, ref, xc, *robust)[0].copy()
        assert np.array_equal(printed, other) is same, variant


# --- the paper run ----------------------------------------------------------------------------
@cache
def paper_runs() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    s = paper()
    W, p, x0 = config.rk4_exogenous(s), s.params(), s.initial_state()
    return {v: lib().chunk_function(v)(x0, W, s.simulation.dt, p) for v in build.VARIANTS}


def test_fast_paper_run_tracks_the_generic_run() -> None:
    """Positions of the two variants over the 50 s paper run.

    Until the X_ICR step at 25 s the runs differ by rounding only (about 1e-12 m), so the
    first 20 s are held to 1e-9 m. Later the uncertainty steps and the sgn switching of
    friction and law amplify the rounding differences (5.5e-10 m measured over 50 s with
    gcc 12), so the whole run is held to a bound that still catches any formula error.
    """
    runs = paper_runs()
    (Xg, _), (Xf, _) = runs["generic"], runs["fast"]
    d = np.abs(Xg[0:2] - Xf[0:2]).max(axis=0)
    assert d[:20000].max() < 1e-9
    assert d.max() < 1e-7


# --- the C step loops -------------------------------------------------------------------------
def test_generic_loop_equals_the_mapaccum_chunk() -> None:
    s = paper()
    n, h = layout.CHUNK_STEPS, s.simulation.dt
    W = config.rk4_exogenous(s)[:, : layout.RK4_SAMPLES * n]
    p, x0 = s.params(), s.initial_state()
    X, Y = (o.reshape(-1, n, order="F") for o in lib().sim_chunk(x0, W, h, p))
    XL, YL = lib().chunk_function("generic")(x0, W, h, p)
    np.testing.assert_array_equal(XL, X)
    np.testing.assert_array_equal(YL, Y)


@pytest.mark.parametrize("variant", build.VARIANTS)
def test_loop_equals_repeated_steps(variant: str) -> None:
    s = paper()
    n, h = 200, s.simulation.dt
    W = np.asfortranarray(config.rk4_exogenous(s)[:, : layout.RK4_SAMPLES * n])
    p, x = s.params(), s.initial_state()
    X, Y = lib().chunk_function(variant)(x, W, h, p)
    step = lib().step_function(variant)
    for k in range(n):
        x_next, y = (o.copy() for o in step(x, W[:, 3 * k : 3 * k + 3], h, p))
        np.testing.assert_array_equal(X[:, k], x_next)
        np.testing.assert_array_equal(Y[:, k], y)
        x = x_next


def test_loop_call_pointers_runs_one_chunk() -> None:
    """The engine's call shape: data addresses of x0, W, h, p and of X, Y."""
    s = paper()
    n = layout.CHUNK_STEPS
    W = np.asfortranarray(config.rk4_exogenous(s)[:, : layout.RK4_SAMPLES * n])
    p, x0, hh = s.params(), s.initial_state(), np.array([s.simulation.dt])
    X = np.empty((len(layout.STATE), n), order="F")
    Y = np.empty((len(layout.SIGNALS), n), order="F")
    loop = lib().chunk_function("fast")
    loop.call_pointers(
        [x0.ctypes.data, W.ctypes.data, hh.ctypes.data, p.ctypes.data],
        [X.ctypes.data, Y.ctypes.data],
    )
    want_X, want_Y = loop(x0, W, hh, p)
    np.testing.assert_array_equal(X, want_X)
    np.testing.assert_array_equal(Y, want_Y)
    with pytest.raises(ValueError, match="3n"):
        loop(x0, W[:, :5], hh, p)


# --- build flags ------------------------------------------------------------------------------
def test_portable_build_by_default_and_march_only_by_opt_in(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.delenv(build.MARCH_ENV, raising=False)
    assert not any(f.startswith("-march") for f in build.cflags())
    monkeypatch.setenv(build.MARCH_ENV, "x86-64-v3")
    assert build.cflags()[-1] == "-march=x86-64-v3"
    assert "-ffast-math" not in build.cflags() and "-std=c99" in build.cflags()
    monkeypatch.setenv(build.MARCH_ENV, "native; rm -rf /")
    with pytest.raises(build.BuildError, match="not a -march target"):
        build.cflags()


# --- the C harness on the fast variant --------------------------------------------------------
def _harness_rows(*cmd: str) -> np.ndarray:
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.strip() == "", proc.stderr
    return np.array([[float(v) for v in line.split(",")] for line in proc.stdout.splitlines()[1:]])


def test_harness_fast_run_matches_the_python_fast_loop() -> None:
    """generated/ssmr_fast.c alone (the C harness, strict flags) gives the library's run."""
    exe = build.build_harness()
    rows = _harness_rows(str(exe), "run", "50", "fast")
    s = paper()
    X, Y = paper_runs()["fast"]
    X = np.column_stack([s.initial_state(), X])
    k = np.rint(rows[:, 0] / s.simulation.dt).astype(int)
    python = np.column_stack([k * s.simulation.dt, X[[0, 1, 2, 6, 7]][:, k].T, Y[0:2, k].T])
    assert rows.shape == python.shape == (5000, 8)
    np.testing.assert_allclose(rows, python, rtol=0, atol=1e-9)


def test_harness_fast_run_is_clean_under_valgrind() -> None:
    valgrind = shutil.which("valgrind")
    if valgrind is None:
        if os.environ.get("CI"):
            pytest.fail("valgrind is required in CI (.ci/run installs it)")
        pytest.skip("valgrind not installed")
    exe = build.build_harness()
    memcheck = [valgrind, "--tool=memcheck", "--error-exitcode=9", "--leak-check=full",
                "--errors-for-leak-kinds=all", "-q"]  # fmt: skip
    rows = _harness_rows(*memcheck, str(exe), "run", "2", "fast")
    assert rows.shape == (200, 8) and np.all(np.isfinite(rows))
