"""Streamed reductions equal the same quantities computed over whole arrays.

The reference formulas here are typed independently, over the full series of a kept run,
the way the first version of the toolkit computed them.
"""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from ssmr_codegen import build, layout
from ssmr_codegen.report import series
from ssmr_codegen.runtime import analysis, config, engine


@cache
def run(name: str = "paper_sin", T: float = 20.0) -> tuple[config.Scenario, engine.Result]:
    s = config.load(name, [f"simulation.T={T}"])
    return s, engine.simulate(s)


def test_blocks_cover_every_sample_once_in_order() -> None:
    # two blocks of sampled schedules, and a remainder that runs step by step
    s = config.load("paper", ["simulation.T=12.345"])
    seen: list[int] = []
    kept = engine.simulate(s)

    def on_block(b: engine.Block) -> None:
        seen.extend(range(b.k0, b.k0 + b.t.size))
        np.testing.assert_array_equal(b.x, kept.x[b.k0 : b.k0 + b.t.size])
        np.testing.assert_array_equal(b.y, kept.y[b.k0 : b.k0 + b.t.size])

    info = engine.run(s, build.load(), on_block)
    assert seen == list(range(s.n_steps + 1))
    np.testing.assert_array_equal(info.final_state, kept.x[-1])


def test_metrics_equal_whole_array_formulas() -> None:
    s, r = run()
    m = analysis.metrics(s, r)
    t, dt = r.t, s.simulation.dt
    after = t >= s.simulation.transient
    pos = np.hypot(r.signal("e_x"), r.signal("e_y"))
    tau = np.column_stack([r.signal("tau_left"), r.signal("tau_right")])
    assert m["position_error_rms_after_transient_m"] == pytest.approx(
        np.sqrt(np.mean(pos[after] ** 2)), rel=1e-13
    )
    assert m["position_error_max_after_transient_m"] == pos[after].max()
    assert m["final_position_error_m"] == pos[-1]
    assert m["max_abs_torque_Nm"] == np.abs(tau).max()
    assert m["max_abs_torque_after_transient_Nm"] == np.abs(tau[after]).max()
    tv = np.abs(np.diff(tau, axis=0)).sum(axis=0) / s.simulation.T
    np.testing.assert_allclose(m["chattering_index_Nm_per_s"], tv, rtol=1e-13)
    assert m["control_energy_N2m2s"] == pytest.approx(np.sum(tau[:-1] ** 2) * dt, rel=1e-13)
    assert m["iae_m_s"] == pytest.approx(np.sum(pos[:-1]) * dt, rel=1e-12)
    assert m["ise_m2_s"] == pytest.approx(np.sum(pos[:-1] ** 2) * dt, rel=1e-12)
    assert m["itae_m_s2"] == pytest.approx(np.sum(t[:-1] * pos[:-1]) * dt, rel=1e-12)
    assert m["torque_rms_after_transient_Nm"] == pytest.approx(
        np.sqrt(np.mean(tau[after] ** 2)), rel=1e-12
    )
    com = np.hypot(r.state("X_ref") - r.state("X"), r.state("Y_ref") - r.state("Y"))
    assert m["com_final_position_error_m"] == com[-1]
    for i, k in enumerate(("S_1", "S_2")):
        assert m["reaching_time_s"][i] == analysis.reaching_time(t, r.signal(k), 0.05)
        assert m["max_abs_S_after_transient"][i] == np.abs(r.signal(k)[after]).max()


def _fit_reference(rho: np.ndarray, eta_abs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    b0, b1 = np.zeros(2), np.zeros(2)
    for i in range(2):
        r_abs, e = np.abs(rho[:, i]), eta_abs[:, i]
        ratios = r_abs[e > 1e-9] / e[e > 1e-9]
        cands = np.unique(np.concatenate([[0.0], np.quantile(ratios, np.linspace(0, 1, 41))]))
        costs = [
            (float(np.max(r_abs - e * c, initial=0.0)) + float(np.mean(e)) * c, c) for c in cands
        ]
        _, c1 = min(costs)
        b0[i], b1[i] = float(np.max(r_abs - e * c1, initial=0.0)), c1
    return b0, b1


def test_bounds_fit_equals_the_whole_series_fit() -> None:
    s, r = run()
    rho = np.column_stack([r.signal("rho_1"), r.signal("rho_2")])
    eta = np.abs(np.column_stack([r.state("v"), r.state("omega")]))
    fit = analysis.BoundsFit(s.n_steps + 1)
    for b in r.blocks(777):  # block size unrelated to anything
        fit.update(b)
    got, want = fit.bounds(), _fit_reference(rho, eta)
    np.testing.assert_allclose(got[0], want[0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got[1], want[1], rtol=1e-12, atol=1e-12)
    # the kept Pareto front is a small part of the series
    assert max(f.shape[0] for f in fit.front) < r.t.size / 20


def _decimate_reference(t: np.ndarray, y: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    if t.size <= 2 * n:
        return t, y
    k = t.size // n
    m = k * n
    tb, yb = t[:m].reshape(n, k), y[:m].reshape(n, k)
    lo, hi = yb.argmin(axis=1), yb.argmax(axis=1)
    a, b = np.minimum(lo, hi), np.maximum(lo, hi)
    rows = np.arange(n)
    tt = np.column_stack([tb[rows, a], tb[rows, b]]).ravel()
    yy = np.column_stack([yb[rows, a], yb[rows, b]]).ravel()
    return np.concatenate([tt, t[m:]]), np.concatenate([yy, y[m:]])


@pytest.mark.parametrize("size,n,block", [(20001, 3000, 1000), (5003, 100, 7), (50, 100, 3)])
def test_decimator_equals_whole_array_decimation(size: int, n: int, block: int) -> None:
    rng = np.random.default_rng(size)
    t = np.arange(size) * 0.01
    y = rng.normal(size=(size, 2)).cumsum(axis=0)
    d = series.Decimator(size, ("a", "b"), n)
    for k in range(0, size, block):
        d.update(t[k : k + block], y[k : k + block])
    out = d.result()
    for i, name in enumerate(("a", "b")):
        want = _decimate_reference(t, y[:, i], n)
        np.testing.assert_array_equal(out[name][0], want[0])
        np.testing.assert_array_equal(out[name][1], want[1])


def test_figure_windows_equal_whole_array_edges() -> None:
    s, r = run("paper", 50.0)
    got = series.FigureCollector(s)
    for b in r.blocks(333):
        got.update(b)
    windows = got.result().windows
    # the shipped schedule: four steps, each on over one closed interval
    assert [w[0] for w in windows] == ["mu_x", "mu_y", "x_icr", "tau_d"]
    assert windows[0][1:] == pytest.approx((10.0, 50.0))
    assert windows[1][1:] == pytest.approx((15.0, 20.0))
    assert windows[2][1:] == pytest.approx((25.0, 30.0))
    assert windows[3][1:] == pytest.approx((35.0, 45.0))


def test_peaks_equal_greedy_over_the_whole_series() -> None:
    rng = np.random.default_rng(5)
    t = np.arange(20000) * 0.001
    v = rng.normal(size=t.size)
    p = analysis._Peaks()
    for k in range(0, t.size, 999):
        p.update(t[k : k + 999], v[k : k + 999])
    order, picked = np.argsort(-v), []
    for k in order:
        if v[k] <= 0 or len(picked) == 5:
            break
        if all(abs(t[k] - t[j]) >= 0.5 for j in picked):
            picked.append(k)
    assert [e["t_s"] for e in p.result()] == [float(t[k]) for k in picked]


def test_lyapunov_streamed_in_blocks_equals_one_pass() -> None:
    s, r = run()
    check = analysis.lyapunov_check(s, r)
    b0 = np.array(check.summary["bounds"]["b0"])
    b1 = np.array(check.summary["bounds"]["b1"])
    V, V_dot = engine.lyapunov(r, b0, b1, (s.gains.alpha0, s.gains.alpha1))
    np.testing.assert_array_equal(check.V, V)
    np.testing.assert_array_equal(check.V_dot, V_dot)
    share = float(np.mean(V_dot <= 0))
    assert check.summary["share_V_dot_nonpositive"] == share
    S = np.column_stack([r.signal("S_1"), r.signal("S_2")])
    S_dot = np.column_stack([r.signal("S_1_dot"), r.signal("S_2_dot")])
    assert check.summary["share_S_S_dot_nonpositive"] == float(
        np.mean(np.sum(S * S_dot, axis=1) <= 0)
    )
    assert len(layout.SIGNALS) == r.y.shape[1]
