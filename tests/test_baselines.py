"""The baselines: compiled C against the NumPy hand formulas, the tuning criterion, the
selection by [controller] type and its errors."""

from __future__ import annotations

import dataclasses
from functools import cache

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import hand
from ssmr_codegen import build, layout, tuning
from ssmr_codegen.controllers import BASELINES, DECLARATIONS
from ssmr_codegen.runtime import config, engine
from ssmr_codegen.simulate import main as simulate

RTOL = 1e-10
N_POINTS = 300
ROBOT, NOMINAL, GAINS = hand.PAPER_ROBOT, hand.PAPER_NOMINAL, hand.PAPER_GAINS

unit = st.floats(-1.0, 1.0, allow_nan=False, allow_subnormal=False)
frac = st.floats(0.05, 0.95)
#: (nominal_model, friction, kinematics); the NTSMC's own options are irrelevant here
options_st = st.tuples(st.sampled_from((0.0, 1.0)), st.sampled_from((0.0, 1.0)),
                       st.sampled_from((0.0, 1.0)))  # fmt: skip
#: each law's gains scaled per channel (asymmetric) around its defaults
scale_st = st.lists(st.floats(0.2, 5.0), min_size=6, max_size=6).map(np.array)


@cache
def lib() -> build.Library:
    return build.load()


def _vec(n: int) -> st.SearchStrategy[np.ndarray]:
    return st.lists(unit, min_size=n, max_size=n).map(np.array)


def _options(o: tuple[float, float, float]) -> np.ndarray:
    """layout.OPTIONS: nominal_model, compensation, adaptation, friction, epsilon, kinematics,
    then the robust loop's entries (point_x ... omega_c_rate_max; the filter off)."""
    robust = [0.12, 0.05, 4.0, 5.0, 0.0, 20.0, 0.8, 0.6, 1.5, 2.0]
    return np.array([o[0], 0.0, 0.0, o[1], 0.05, o[2], *robust])


def _close(got: np.ndarray, want: np.ndarray, what: str) -> None:
    got, want = np.ravel(got), np.ravel(want)
    scale = max(1.0, float(np.max(np.abs(want))))
    np.testing.assert_allclose(got, want, rtol=RTOL, atol=RTOL * scale, err_msg=what)


def test_declarations_match_the_hand_defaults() -> None:
    for law in BASELINES:
        got = [e.default for e in DECLARATIONS[law].gains]
        assert got == list(hand.BASELINE_GAINS[law]), law
        assert layout.law_params(law)[len(layout.PARAMS) :] == layout.LAW_GAINS_BLOCKS[law].names


@pytest.mark.parametrize("law", BASELINES)
@settings(max_examples=N_POINTS, deadline=None)
@given(q=_vec(3), eta=_vec(2), q_ref=_vec(3), ref=_vec(4), xc=_vec(11), opts=options_st,
       x0_frac=frac, scale=scale_st)  # fmt: skip
def test_controller_matches_hand(law, q, eta, q_ref, ref, xc, opts, x0_frac, scale) -> None:
    q[2] *= np.pi
    options = _options(opts)
    nominal = np.array([0.15, 0.35, -ROBOT[0] + x0_frac * (ROBOT[0] + ROBOT[1])])
    lg = hand.BASELINE_GAINS[law] * scale[: len(hand.BASELINE_GAINS[law])]
    xc[8] *= 0.3  # x_icr_hat within (-a, b)
    h = hand.baseline_controller(law, q, eta, q_ref, ref, xc[0:2], ROBOT, nominal, GAINS,
                                 options, lg, xc[6:9], xc[9:11])  # fmt: skip
    got = lib().function(f"controller_{law}")(q, eta, q_ref, ref, xc, ROBOT, nominal, GAINS,
                                              options, lg)  # fmt: skip
    want = [h["tau"], np.concatenate([h["e_z_dot"], np.zeros(4), h["est_dot"], h["cmd_dot"]]),
            h["S"], h["z_c_dot"],
            h["e"], h["z_c_ddot"]]  # fmt: skip
    for i, (g, w) in enumerate(zip(got, want, strict=True)):
        _close(g, w, f"controller_{law} output {i}")


@pytest.mark.parametrize("law", BASELINES)
@settings(max_examples=N_POINTS, deadline=None)
@given(x=_vec(19), w=_vec(10), opts=options_st, fric=st.sampled_from((0.0, 1.0)), s=frac,
       scale=scale_st)  # fmt: skip
def test_closed_loop_and_rk4_step_match_hand(law, x, w, opts, fric, s, scale) -> None:
    x[16] *= 0.3  # x_icr_hat within (-a, b)
    w[0:2] = np.abs(w[0:2])
    w[2] = -ROBOT[0] + s * (ROBOT[0] + ROBOT[1])
    lg = hand.BASELINE_GAINS[law] * scale[: len(hand.BASELINE_GAINS[law])]
    # the true plant 10 % heavier than the controller's model (hand.py: plant m, I)
    plant = [fric, 0.05, 1.1 * ROBOT[4], 1.1 * ROBOT[5], 1.0]
    p = np.concatenate([ROBOT, NOMINAL, GAINS, _options(opts), plant, lg])
    x_dot, y = hand.baseline_closed_loop(law, x, w, p)
    got = lib().function(f"closed_loop_{law}")(x, w, p)
    _close(got[0], x_dot, f"closed_loop_{law} x_dot")
    _close(got[1], y, f"closed_loop_{law} y")
    # the step with smooth friction (a friction switch inside a step amplifies rounding)
    p[layout.PARAMS.index("plant_friction")] = 1.0
    p[layout.PARAMS.index("friction")] = 1.0
    W = np.column_stack([w, w, w])
    x_next, y0 = hand.baseline_rk4_step(law, x, W, 1e-3, p)
    got = lib().function(f"rk4_step_{law}")(x, W, np.array([1e-3]), p)
    _close(got[0], x_next, f"rk4_step_{law} x_next")
    _close(got[1], y0, f"rk4_step_{law} y")


def test_run_is_the_c_loop_of_the_law() -> None:
    """engine.run picks the law's own set, and its chunks equal repeated rk4_step_<law>."""
    s = config.load("paper", ["simulation.T=0.05", 'controller.type="smc"'])
    r = engine.simulate(s, lib())
    p, x = s.law_params(), s.initial_state()
    w = config.exogenous(s, np.array([0.0]))[:, 0]
    step = lib().function("rk4_step_smc")
    for k in range(r.t.size - 1):
        x, y = (a.ravel() for a in step(x, np.column_stack([w, w, w]), np.array([1e-3]), p))
        np.testing.assert_array_equal(x, r.x[k + 1])
        np.testing.assert_array_equal(y, r.y[k])
    with pytest.raises(ValueError, match="does not implement"):
        engine.simulate(s, lib(), variant="generic")


def test_defaults_meet_the_tuning_criterion() -> None:
    """Every baseline's default gains give the NTSMC's peak torque on paper (0.5 %)."""
    s = config.load("paper")
    target = tuning.peak_torque(tuning.with_law(s, "ntsmc"), lib())
    for law in BASELINES:
        peak = tuning.peak_torque(tuning.with_law(s, law), lib())
        assert abs(peak / target - 1) < 5e-3, (law, peak, target)


def test_default_law_is_untouched_by_a_baselines_gains() -> None:
    s = config.load("paper", ["simulation.T=1"])
    other = dataclasses.replace(s, gains=dataclasses.replace(s.gains, smc_k=(9.0, 9.0)))
    assert np.array_equal(s.law_params(), s.params())
    a, b = engine.simulate(s, lib()), engine.simulate(other, lib())
    assert np.array_equal(a.x, b.x) and np.array_equal(a.y, b.y)


@pytest.mark.parametrize(
    ("setting", "message"),
    [
        (
            "gains.smc_phi=[0, 1]",
            "gains.smc_phi = [0.0, 1.0]: each entry must lie in [1e-09, 1000] (m/s, rad/s)",
        ),
        ("gains.pi_kp=3", "gains.pi_kp = 3"),
        ('controller.type="pid"', "controller.type"),
    ],
)
def test_bad_gains_give_one_line(setting, message, tmp_path, capsys) -> None:
    out = tmp_path / "x"
    assert simulate(["--set", setting, "--no-plots", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err
    assert not out.exists()


# --- wiring: scenario file -> [gains] keys -> p_law -> compiled C, against the hand side ------
#: each law's [gains] keys with asymmetric values, and the same numbers packed by meaning
WIRING_GAINS = {
    "kanayama_pi": {"pi_kp": [2100.0, 430.0], "pi_ki": [15000.0, 2900.0]},
    "computed_torque": {"ct_kp": [19.0, 27.0], "ct_ki": [130.0, 170.0]},
    "smc": {"smc_lambda": [21.0, 26.0], "smc_k": [1.7, 3.1], "smc_phi": [0.07, 0.15]},
    "wheel_pi": {"wheel_kp": [31.0, 42.0], "wheel_ki": [210.0, 290.0]},
}


@pytest.mark.parametrize("law", BASELINES)
@pytest.mark.parametrize("combo", [0, 1, 2])
def test_wiring_from_the_scenario_file(law, combo, tmp_path) -> None:
    import test_wiring as tw

    v, words = tw._draw(7), tw.COMBOS[combo]
    keys = "\n".join(f"{k} = {val!r}" for k, val in WIRING_GAINS[law].items())
    text = tw._toml(v, words).replace('type = "ntsmc"', f'type = "{law}"')
    text = text.replace("[controller]", f"{keys}\n[controller]")
    path = tmp_path / "w.toml"
    path.write_text(text)
    s = config.load(str(path))
    lg = np.array([x for val in WIRING_GAINS[law].values() for x in val])
    want_p = np.concatenate([tw._hand_params(v, words), lg])
    np.testing.assert_array_equal(s.law_params(), want_p)
    n0 = len(layout.PARAMS)
    state = tw.BASE_STATE.copy()
    w = tw._hand_w(v)
    if law == "smc":  # e_z with both |S_i| inside the boundary layer, where phi matters
        robot, nominal, gains, options, _ = hand.split_params(want_p[:n0])
        q, q_ref = [state[n] for n in tw.HAND_X[0:3]], [state[n] for n in tw.HAND_X[3:6]]
        eta = [state["v"], state["omega"]]
        c = hand.baseline_controller(law, q, eta, q_ref, tuple(w[6:10]), (0.0, 0.0), robot,
                                     nominal, gains, options, lg)  # fmt: skip
        for i in range(2):
            state[f"e_z{i + 1}"] = (0.3 * lg[4 + i] - c["S"][i]) / lg[i]
    x = np.array([state[n] for n in tw.HAND_X])
    x_dot, y = hand.baseline_closed_loop(law, x, w, want_p)
    got = lib().function(f"closed_loop_{law}")(x, w, s.law_params())
    _close(got[0], x_dot, f"{law} x_dot")
    _close(got[1], y, f"{law} y")
    # a swapped pair of the law's own gains changes the numbers
    for i in range(len(lg)):
        for j in range(i + 1, len(lg)):
            p = want_p.copy()
            p[n0 + i], p[n0 + j] = p[n0 + j], p[n0 + i]
            swapped = lib().function(f"closed_loop_{law}")(x, w, p)
            assert not np.allclose(np.concatenate([swapped[0], swapped[1]]).ravel(),
                                   np.concatenate([x_dot, y])), (law, i, j)  # fmt: skip
