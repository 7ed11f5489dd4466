"""The generated checked loops stop exactly where the runtime's fault test says a run failed.

``<loop>_checked`` tests every step in C (finiteness of the whole state and signal vectors,
and the divergence bounds), so runtime/engine.py no longer scans each block in NumPy. These
tests run the plain loop and the checked loop side by side and compare the checked loop's
verdict with a whole-array test typed here from the documented rule.
"""

from __future__ import annotations

import numpy as np
import pytest

from ssmr_codegen import build, layout
from ssmr_codegen.runtime import config, engine

#: the rule as documented in layout.DIVERGENCE_BOUNDS, typed again
BOUNDS = {"X": 1e4, "Y": 1e4, "X_ref": 1e4, "Y_ref": 1e4, "v": 100.0, "omega": 100.0,
          "tau_left": 1e7, "tau_right": 1e7}  # fmt: skip


def first_bad_step(X: np.ndarray, Y: np.ndarray) -> int | None:
    """The first step k whose X[:, k] or Y[:, k] breaks the rule, or None."""
    bad = ~np.isfinite(X).all(axis=0) | ~np.isfinite(Y).all(axis=0)
    for names, A in ((layout.STATE, X), (layout.SIGNALS, Y)):
        for name, bound in BOUNDS.items():
            if name in names:
                with np.errstate(invalid="ignore"):
                    bad |= ~(np.abs(A[names.index(name)]) <= bound)
    hits = np.flatnonzero(bad)
    return int(hits[0]) if hits.size else None


def loops(variant: str, s: config.Scenario, W: np.ndarray) -> tuple[np.ndarray, ...]:
    """(X, Y) of the plain loop, (X, Y) of the checked loop and its return code."""
    lib = build.load()
    loop = lib.chunk_function(variant)
    p = s.law_params() if variant in build.LAW_VARIANTS else s.params()
    n = W.shape[1] // 3
    x0, hh = s.initial_state(), np.array([s.simulation.dt])
    out = []
    W_rows = np.ascontiguousarray(W)  # the row-major form (ldw), as a Monte Carlo batch passes
    for checked in (False, True, "rows"):
        X = np.full((len(layout.STATE), n), -7.0, order="F")
        Y = np.full((len(layout.SIGNALS), n), -7.0, order="F")
        Wc = W_rows if checked == "rows" else W
        args = ([x0.ctypes.data, Wc.ctypes.data, hh.ctypes.data, p.ctypes.data],
                [X.ctypes.data, Y.ctypes.data], n)  # fmt: skip
        if checked == "rows":
            rc = loop.call_checked(*args, ldw=W_rows.shape[1])
        else:
            rc = loop.call_checked(*args) if checked else (loop.call_steps(*args) or 0)
        out += [X, Y, rc]
    # gathering the columns of a row-major W changes nothing
    np.testing.assert_array_equal(out[6], out[3])
    np.testing.assert_array_equal(out[7], out[4])
    assert out[8] == out[5]
    return tuple(out[:6])


def scenario(variant: str) -> config.Scenario:
    extra = [f'controller.type="{variant}"'] if variant in build.LAW_VARIANTS else []
    if variant == "generic":  # an option off the fast variant's set
        extra.append('controller.compensation="saturation"')
    return config.load("paper", ["simulation.T=2", *extra])


VARIANTS = ["generic", "fast", *build.LAW_VARIANTS]


@pytest.mark.parametrize("variant", VARIANTS)
def test_a_clean_run_passes_and_matches_the_plain_loop(variant: str) -> None:
    s = scenario(variant)
    W = np.asfortranarray(config.rk4_exogenous(s))
    X, Y, _, Xc, Yc, rc = loops(variant, s, W)
    assert first_bad_step(X, Y) is None and rc == 0
    np.testing.assert_array_equal(Xc, X)
    np.testing.assert_array_equal(Yc, Y)


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize(
    ("row", "value", "step"),
    [
        ("tau_d1", np.nan, 700),  # a NaN input: non-finite from that step on
        ("tau_d2", np.inf, 31),
        ("x_icr", np.nan, 0),  # at the very first step
        ("v_ref", 1e9, 1999),  # the last step: the reference leaves its bounds
        ("mu_x", -1e9, 450),  # absurd friction: the velocities or torques leave their bounds
    ],
)
def test_the_checked_loop_stops_at_the_first_bad_step(
    variant: str, row: str, value: float, step: int
) -> None:
    s = scenario(variant)
    W = np.asfortranarray(config.rk4_exogenous(s))
    W[layout.EXOGENOUS.index(row), 3 * step :] = value
    X, Y, _, Xc, Yc, rc = loops(variant, s, W)
    want = first_bad_step(X, Y)
    assert want is not None, "the injected input must break the run"
    assert rc == want + 1
    # the columns up to the bad step are those of the plain loop; nothing after is written
    np.testing.assert_array_equal(Xc[:, : want + 1], X[:, : want + 1])
    np.testing.assert_array_equal(Yc[:, : want + 1], Y[:, : want + 1])
    assert (Xc[:, want + 1 :] == -7.0).all() and (Yc[:, want + 1 :] == -7.0).all()


def test_the_engine_words_the_fault_the_checked_loop_found() -> None:
    # the message comes from the Python test over the columns the C loop wrote: same time,
    # signal and value as a whole-array scan of the unchecked run
    s = config.load("paper", ["reference.v_ref=3.16"])
    with pytest.raises(engine.SimulationFaultError) as err:
        engine.run(s, build.load(), lambda b: None)
    assert err.value.signal == "omega" and err.value.t == pytest.approx(0.023)
    short = config.load("paper", ["reference.v_ref=3.16", "simulation.T=1"])
    W = np.asfortranarray(config.rk4_exogenous(short))
    X, Y = build.load().chunk_function("fast")(s.initial_state(), W, s.simulation.dt, s.params())
    k = first_bad_step(X, Y)
    assert k is not None and err.value.t == pytest.approx((k + 1) * s.simulation.dt)
    assert err.value.value == X[layout.STATE.index("omega"), k]


def test_a_run_inside_another_runs_callback_has_its_own_buffers() -> None:
    # the engine reuses its block buffers from run to run; a nested run must not clobber them
    lib = build.load()
    outer = config.load("paper", ["simulation.T=0.5"])
    alone = engine.simulate(outer, lib)
    got: list[np.ndarray] = []

    def on_block(b: engine.Block) -> None:
        engine.run(config.load("paper_sin", ["simulation.T=0.2"]), lib, lambda _: None)
        got.append(b.x.copy())

    engine.run(outer, lib, on_block)
    np.testing.assert_array_equal(np.vstack(got), alone.x)


@pytest.mark.parametrize("variant", VARIANTS)
def test_the_per_step_test_entry_by_entry(variant: str) -> None:
    # every entry alone: NaN, +-inf, and each bounded entry just inside and just outside
    sane = build.load().chunk_function(variant).sane
    rng = np.random.default_rng(5)
    x0, y0 = rng.uniform(-50, 50, len(layout.STATE)), rng.uniform(-50, 50, len(layout.SIGNALS))
    assert sane(x0, y0)
    for names, base, which in ((layout.STATE, x0, 0), (layout.SIGNALS, y0, 1)):
        for i, name in enumerate(names):
            values = [np.nan, np.inf, -np.inf, 1e300]
            if name in BOUNDS:
                b = BOUNDS[name]
                values += [b, -b, np.nextafter(b, np.inf), -np.nextafter(b, np.inf)]
            for v in values:
                vec = base.copy()
                vec[i] = v
                x, y = (vec, y0) if which == 0 else (x0, vec)
                want = bool(np.isfinite(v) and abs(v) <= BOUNDS.get(name, np.inf))
                assert sane(x, y) is want, f"{variant}: {name} = {v!r}"
