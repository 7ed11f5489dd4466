"""Wiring: scenario file -> config -> packing -> compiled C, against the hand formulas.

Every gain differs per channel (alpha0 != alpha1, beta_1 != beta_2, ...), every option word
is used, and the hand side is packed here by meaning, typed independently of
ssmr_codegen.layout: a swapped pair anywhere between the scenario file and the C changes
the numbers. test_every_swap_is_caught checks that claim by swapping each pair of packed
entries (and each option word for another) and requiring a mismatch.
"""

from __future__ import annotations

import itertools
import os
import tempfile
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import hand
from ssmr_codegen import build, layout
from ssmr_codegen.runtime import config

#: option words per field, typed here (not read from the enums)
WORDS = {
    "nominal_model": ("derived", "as_printed"),
    "compensation": ("as_printed", "sign", "saturation"),
    "adaptation": ("as_printed", "leakage", "dead_zone"),
    "friction": ("sign", "tanh"),
    "kinematics": ("com", "icr_point", "point", "icr_estimate"),
    "command_filter": ("off", "on"),
    "plant_friction": ("sign", "tanh"),
}
#: four combinations that use every word at least once
COMBOS = [{k: v[i % len(v)] for k, v in WORDS.items()} for i in range(4)]
#: hand.py's orders (its docstring), typed again here
HAND_X = ("X", "Y", "theta", "X_ref", "Y_ref", "theta_ref", "v", "omega",
          "e_z1", "e_z2", "b0_hat1", "b0_hat2", "b1_hat1", "b1_hat2",
          "X_hat", "Y_hat", "x_icr_hat", "v_cf", "omega_cf")  # fmt: skip
HAND_Y = ("tau_left", "tau_right", "S_1", "S_2", "rho_1", "rho_2", "v_c", "omega_c",
          "e_x", "e_y", "e_theta", "S_1_dot", "S_2_dot", "v_dot", "omega_dot",
          "b0_hat1_dot", "b0_hat2_dot", "b1_hat1_dot", "b1_hat2_dot")  # fmt: skip
HAND_W = ("mu_x", "mu_y", "x_icr", "x_icr_dot", "tau_d1", "tau_d2",
          "v_ref", "omega_ref", "v_ref_dot", "omega_ref_dot")  # fmt: skip
T0 = 0.7  # s, the time at which w is sampled


def _draw(seed: int) -> dict[str, float | list[float]]:
    """Asymmetric random gains and robot, every value distinct."""
    rng = np.random.default_rng(seed)

    def u(lo: float, hi: float, n: int = 1) -> float | list[float]:
        x = rng.uniform(lo, hi, n)
        return float(x[0]) if n == 1 else [float(v) for v in x]

    return {
        "a": u(0.4, 0.6), "b": u(0.3, 0.45), "c": u(0.28, 0.34), "r": u(0.17, 0.23),
        "m": u(100, 130), "I": u(15, 25), "g": u(9.7, 9.9),
        # the drive train: a gear ratio and an efficiency away from 1 and from each other
        "gear_ratio": u(8.0, 20.0), "gear_efficiency": u(0.7, 0.85),
        "plant_gear_efficiency": u(0.86, 0.95),
        "mu_x0": u(0.1, 0.2), "mu_y0": u(0.3, 0.4), "x_icr0": u(-0.25, -0.1),
        "k_x": u(1.0, 2.0), "k_y": u(15, 25), "k_theta": u(2.0, 3.0),
        "alpha0": u(15, 20), "alpha1": u(25, 30), "beta": u(2.0, 3.0, 2),
        "gamma": u(1.3, 1.7, 2), "k1": u(3.5, 5.5, 2), "k2": u(15, 25, 2),
        "sigma": u(0.3, 0.7, 2), "phi": u(0.03, 0.07), "kappa": u(0.005, 0.02),
        "delta": u(0.001, 0.004), "epsilon": u(0.005, 0.05), "plant_epsilon": u(0.06, 0.1),
        # the true plant heavier than the controller's model: its own ranges, so every draw
        # tells plant_m from m and plant_I from I
        "plant_m": u(135, 160), "plant_I": u(26, 32),
        # the robust kinematic loop; limits low enough to be active at BASE_STATE
        "point_x": u(0.05, 0.15), "icr_margin": u(0.02, 0.04), "icr_observer_gain": u(3, 5),
        "icr_adaptation_gain": u(6, 9), "command_bandwidth": u(1.0, 1.5),
        "v_c_max": u(0.3, 0.4), "omega_c_max": u(0.5, 0.6), "v_c_rate_max": u(0.7, 0.9),
        "omega_c_rate_max": u(1.1, 1.3),
    }  # fmt: skip


def _toml(v: dict, combo: dict[str, str]) -> str:
    def f(x: float | list[float]) -> str:
        return repr(x) if not isinstance(x, list) else "[" + ", ".join(map(repr, x)) + "]"

    return f"""base = "paper"
name = "wiring"
[robot]
a = {f(v["a"])}
b = {f(v["b"])}
c = {f(v["c"])}
r = {f(v["r"])}
m = {f(v["m"])}
I = {f(v["I"])}
g = {f(v["g"])}
gear_ratio = {f(v["gear_ratio"])}
gear_efficiency = {f(v["gear_efficiency"])}
[nominal]
mu_x0 = {f(v["mu_x0"])}
mu_y0 = {f(v["mu_y0"])}
x_icr0 = {f(v["x_icr0"])}
[gains]
k_x = {f(v["k_x"])}
k_y = {f(v["k_y"])}
k_theta = {f(v["k_theta"])}
alpha0 = {f(v["alpha0"])}
alpha1 = {f(v["alpha1"])}
beta = {f(v["beta"])}
gamma = {f(v["gamma"])}
k1 = {f(v["k1"])}
k2 = {f(v["k2"])}
sigma = {f(v["sigma"])}
phi = {f(v["phi"])}
kappa = {f(v["kappa"])}
delta = {f(v["delta"])}
[controller]
type = "ntsmc"
nominal_model = "{combo["nominal_model"]}"
compensation = "{combo["compensation"]}"
adaptation = "{combo["adaptation"]}"
friction = "{combo["friction"]}"
epsilon = {f(v["epsilon"])}
kinematics = "{combo["kinematics"]}"
point_x = {f(v["point_x"])}
icr_margin = {f(v["icr_margin"])}
icr_observer_gain = {f(v["icr_observer_gain"])}
icr_adaptation_gain = {f(v["icr_adaptation_gain"])}
command_filter = "{combo["command_filter"]}"
command_bandwidth = {f(v["command_bandwidth"])}
v_c_max = {f(v["v_c_max"])}
omega_c_max = {f(v["omega_c_max"])}
v_c_rate_max = {f(v["v_c_rate_max"])}
omega_c_rate_max = {f(v["omega_c_rate_max"])}
[plant]
friction = "{combo["plant_friction"]}"
epsilon = {f(v["plant_epsilon"])}
mass = {f(v["plant_m"])}
inertia = {f(v["plant_I"])}
gear_efficiency = {f(v["plant_gear_efficiency"])}
[reference]
v_ref = "0.4 + 0.05*t"
omega_ref = "0.15 + 0.02*t"
q_ref0 = [0.11, -0.07, 0.05]
[initial]
q = [1.9, 1.1, 0.8]
eta = [0.13, 0.07]
e_z = [0.021, -0.013]
b0_hat = [0.31, 0.17]
b1_hat = [0.23, 0.41]
p_hat = [1.87, 1.13]
x_icr_hat = -0.05
[uncertainty]
delta_mu_x = 0.031
delta_mu_y = 0.047
delta_x_icr = "0.013*sin(t)"
delta_tau_d = 3.3
[simulation]
T = 1.0
"""


def _hand_params(v: dict, combo: dict[str, str]) -> np.ndarray:
    """hand.py's packed p from the drawn values, by meaning (hand.py docstring order)."""
    num = {k: float(WORDS[k].index(combo[k])) for k in WORDS}
    return np.array([
        v["a"], v["b"], v["c"], v["r"], v["m"], v["I"], v["g"], v["gear_ratio"],
        v["gear_efficiency"], v["mu_x0"], v["mu_y0"], v["x_icr0"],
        v["k_x"], v["k_y"], v["k_theta"], *v["beta"], *v["gamma"], *v["k1"], *v["k2"],
        *v["sigma"], v["alpha0"], v["alpha1"], v["phi"], v["kappa"], v["delta"],
        num["nominal_model"], num["compensation"], num["adaptation"], num["friction"],
        v["epsilon"], num["kinematics"], v["point_x"], v["icr_margin"], v["icr_observer_gain"],
        v["icr_adaptation_gain"], num["command_filter"], v["command_bandwidth"], v["v_c_max"],
        v["omega_c_max"], v["v_c_rate_max"], v["omega_c_rate_max"],
        num["plant_friction"], v["plant_epsilon"], v["plant_m"], v["plant_I"],
        v["plant_gear_efficiency"],
    ])  # fmt: skip


def _hand_w(v: dict) -> np.ndarray:
    """w(T0) from the schedules above, by meaning (hand.closed_loop's order)."""
    d_icr, d_icr_dot = 0.013 * np.sin(T0), 0.013 * np.cos(T0)
    return np.array([v["mu_x0"] + 0.031, v["mu_y0"] + 0.047, v["x_icr0"] + d_icr, d_icr_dot,
                     3.3, 3.3, 0.4 + 0.05 * T0, 0.15 + 0.02 * T0, 0.05, 0.02])  # fmt: skip


#: a state away from the initial one (every component nonzero), by name
BASE_STATE = dict(zip(HAND_X, (2.1, 0.9, 0.7, 0.2, 0.1, 0.3, 0.45, 0.12,
                               0.03, -0.02, 0.4, 0.25, 0.15, 0.35,
                               2.04, 0.93, -0.07, 0.52, 0.71), strict=True))  # fmt: skip


def _state(v: dict, combo: dict[str, str]) -> dict[str, float]:
    """BASE_STATE with e_z1 set so that S_1 = -delta / 3 (inside the dead zone and the
    boundary layer, and negative: there every compensation and adaptation differs) while S_2
    is large."""
    x = BASE_STATE.copy()
    # the filter's rate limit binds on one channel and its magnitude limit on the other, the
    # channels trading roles between the two combinations with the filter on
    if combo["command_filter"] == "on":
        x["v_cf" if combo["kinematics"] == "icr_point" else "omega_cf"] = 2.5
    p = _hand_params(v, combo)
    robot, nominal, gains, options, _ = hand.split_params(p)
    w = _hand_w(v)
    ref = tuple(w[6:10])
    q, q_ref, eta = [x[n] for n in HAND_X[0:3]], [x[n] for n in HAND_X[3:6]], [x["v"], x["omega"]]
    est = [x[n] for n in ("X_hat", "Y_hat", "x_icr_hat")]
    cmd = [x["v_cf"], x["omega_cf"]]
    c = hand.controller(q, eta, q_ref, ref, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0), robot, nominal,
                        gains, options, est, cmd)  # fmt: skip
    x["e_z1"] = (-v["delta"] / 3 - c["S"][0]) / v["beta"][0]
    return x


@cache
def _lib() -> build.Library:
    return build.load()


def _case(tmp: Path, seed: int, i: int) -> tuple[config.Scenario, dict, dict[str, str]]:
    v, combo = _draw(seed), COMBOS[i]
    path = tmp / f"wiring_{seed}_{i}.toml"
    path.write_text(_toml(v, combo))
    return config.load(str(path)), v, combo


def _compiled(
    state: dict[str, float], p: np.ndarray, w: np.ndarray
) -> tuple[dict[str, float], dict[str, float]]:
    """x_dot and y of the compiled closed loop at ``state``, by the layout's names."""
    x = np.array([state[n] for n in layout.STATE])
    x_dot, y = (o.copy() for o in _lib().closed_loop(x, w, p))
    return dict(zip(layout.STATE, x_dot, strict=True)), dict(zip(layout.SIGNALS, y, strict=True))


def _expected(
    state: dict[str, float], v: dict, combo: dict[str, str]
) -> tuple[dict[str, float], dict[str, float]]:
    x = np.array([state[n] for n in HAND_X])
    x_dot, y = hand.closed_loop(x, _hand_w(v), _hand_params(v, combo))
    return dict(zip(HAND_X, x_dot, strict=True)), dict(zip(HAND_Y, y, strict=True))


def _mismatch(got: dict[str, float], want: dict[str, float]) -> list[str]:
    assert sorted(got) == sorted(want)
    return [
        f"{n}: got {got[n]:.15g}, want {want[n]:.15g}"
        for n in want
        if not np.isclose(got[n], want[n], rtol=1e-9, atol=1e-9)
    ]


SEEDS = (1, 2)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("i", range(len(COMBOS)))
def test_scenario_to_compiled_c_matches_hand_formulas(tmp_path: Path, seed: int, i: int) -> None:
    s, v, combo = _case(tmp_path, seed, i)
    w = config.exogenous(s, np.array([T0]))[:, 0]
    got_w = dict(zip(layout.EXOGENOUS, w, strict=True))
    want_w = dict(zip(HAND_W, _hand_w(v), strict=True))
    assert _mismatch(got_w, want_w) == []
    initial = dict(zip(layout.STATE, s.initial_state(), strict=True))
    assert [initial[n] for n in HAND_X] == [1.9, 1.1, 0.8, 0.11, -0.07, 0.05, 0.13, 0.07,
                                           0.021, -0.013, 0.31, 0.17, 0.23, 0.41,
                                           1.87, 1.13, -0.05, 0.13, 0.07]  # fmt: skip
    state = _state(v, combo)
    got_xd, got_y = _compiled(state, s.params(), w)
    want_xd, want_y = _expected(state, v, combo)
    assert abs(got_y["S_1"]) < v["delta"] < abs(got_y["S_2"])
    bad = _mismatch(got_xd, want_xd) + _mismatch(got_y, want_y)
    assert not bad, f"{combo}:\n" + "\n".join(bad)


@settings(max_examples=int(os.environ.get("SSMR_FUZZ_EXAMPLES", "10")))
@given(seed=st.integers(0, 2**32 - 1), i=st.sampled_from(range(len(COMBOS))))
def test_random_draws_match_hand_formulas(seed: int, i: int) -> None:
    """The same check on freshly drawn values (``SSMR_FUZZ_EXAMPLES=2000`` explores more)."""
    with tempfile.TemporaryDirectory() as tmp:
        s, v, combo = _case(Path(tmp), seed, i)
    w = config.exogenous(s, np.array([T0]))[:, 0]
    state = _state(v, combo)
    got_xd, got_y = _compiled(state, s.params(), w)
    want_xd, want_y = _expected(state, v, combo)
    bad = _mismatch(got_xd, want_xd) + _mismatch(got_y, want_y)
    assert not bad, f"seed {seed}, {combo}:\n" + "\n".join(bad)


def _mutations(s: config.Scenario, combo: dict[str, str]) -> list[tuple[str, np.ndarray]]:
    """p with one pair of entries swapped, or one option word packed as another."""
    p = s.params()
    out = []
    for i, j in itertools.combinations(range(len(p)), 2):
        if p[i] != p[j]:
            q = p.copy()
            q[i], q[j] = p[j], p[i]
            out.append((f"swap {layout.PARAMS[i]} <-> {layout.PARAMS[j]}", q))
    for name, words in WORDS.items():
        k = layout.PARAMS.index(name)
        for other in words:
            if other != combo[name]:
                q = p.copy()
                q[k] = float(words.index(other))
                out.append((f"{name} = {combo[name]} packed as {other}", q))
    return out


def test_every_swap_is_caught(tmp_path: Path) -> None:
    """Each swapped pair of packed entries (and each option word packed as another) makes
    the compiled closed loop differ from the hand formulas in at least one case."""
    caught: dict[str, bool] = {}
    for seed, i in itertools.product(SEEDS[:1], range(len(COMBOS))):
        s, v, combo = _case(tmp_path, seed, i)
        w = config.exogenous(s, np.array([T0]))[:, 0]
        state = _state(v, combo)
        want_xd, want_y = _expected(state, v, combo)
        for what, q in _mutations(s, combo):
            got_xd, got_y = _compiled(state, q, w)
            hit = bool(_mismatch(got_xd, want_xd) + _mismatch(got_y, want_y))
            key = what if what.startswith("swap") else f"{what} ({i})"
            caught[key] = caught.get(key, False) or hit
    missed = sorted(k for k, hit in caught.items() if not hit)
    assert len(caught) > 700
    # the true plant's mass and inertia against the controller's, and against each other
    assert {"swap m <-> plant_m", "swap I <-> plant_I", "swap plant_m <-> plant_I"} <= set(caught)
    assert not missed, f"{len(missed)} wiring mutations pass unnoticed: {missed}"
