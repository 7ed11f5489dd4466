"""wheel_pi: the kinematic law (17) feeding a per-side wheel-speed PI loop, torque out.

The generated controller against tests/hand.py (tests/test_baselines.py runs the same checks
for every baseline; here the law's own facts): with equal gains on both sides it is the
body-velocity PI (kanayama_pi) with tied forward and yaw gains, it tracks the paper's
reference, runs sampled through its firmware step, and its declaration plugs into the
commands (compare, Monte Carlo, tune) without a list outside controllers/.
"""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

import hand
from ssmr_codegen import build, layout, tune
from ssmr_codegen.controllers import BASELINES, DECLARATIONS
from ssmr_codegen.firmware import laws
from ssmr_codegen.runtime import config, engine

LAW = "wheel_pi"


@cache
def lib() -> build.Library:
    return build.load()


def _args(s: config.Scenario, law_gains: np.ndarray) -> list[np.ndarray]:
    p = s.params()
    P = layout.PARAMS_BLOCK
    blocks = (layout.ROBOT_BLOCK, layout.NOMINAL_BLOCK, layout.GAINS_BLOCK, layout.OPTIONS_BLOCK)
    return [*(p[P.slice(*b.names)] for b in blocks), law_gains]


def test_declaration() -> None:
    d = DECLARATIONS[LAW]
    assert LAW in BASELINES and not d.surface and d.lyapunov == "" and d.tuning is not None
    assert [e.name for e in d.gains] == ["wheel_kp_1", "wheel_kp_2", "wheel_ki_1", "wheel_ki_2"]
    assert d.firmware == "ssmr_sampled_wheel_pi" and LAW in laws.with_firmware()


def test_equal_sides_are_the_tied_body_velocity_pi() -> None:
    """tau = Kp T e_dot + Ki T e with T = [[1, -c], [1, c]] / r equals B~^-1 [K_F, K_M] with
    K_F = 2 Kp / r^2, K_M = 2 Kp c^2 / r^2 (B~ = T^T): the compiled wheel_pi and the compiled
    kanayama_pi agree."""
    s = config.load("paper")
    c, r = s.robot.c, s.robot.r
    kp, ki = 37.0, 260.0
    body = np.array([2 * kp / r**2, 2 * kp * c**2 / r**2, 2 * ki / r**2, 2 * ki * c**2 / r**2])
    rng = np.random.default_rng(5)
    for _ in range(20):
        q, eta, q_ref = rng.normal(size=3), rng.normal(size=2), rng.normal(size=3)
        ref = rng.normal(size=4)
        xc = rng.normal(size=len(layout.CONTROLLER_STATES)) * 0.1
        xc[8] = s.nominal.x_icr0
        wheel = _args(s, np.array([kp, kp, ki, ki]))
        a = lib().function("controller_wheel_pi")(q, eta, q_ref, ref, xc, *wheel)
        b = lib().function("controller_kanayama_pi")(q, eta, q_ref, ref, xc, *_args(s, body))
        np.testing.assert_allclose(
            np.ravel(a[0]), np.ravel(b[0]), rtol=1e-11, atol=1e-9
        )  # two functions


def test_sides_are_independent_loops() -> None:
    """The left torque depends on the left gains only: (w_c - w)_left and its integral."""
    s = config.load("paper")
    q, eta, q_ref, ref = (np.array([0.1, 0.2, 0.3]), np.array([0.4, 0.2]),
                          np.array([0.0, 0.0, 0.1]), np.array([0.5, 0.1, 0.0, 0.0]))  # fmt: skip
    xc = np.zeros(len(layout.CONTROLLER_STATES))
    xc[0:2], xc[8] = (0.02, -0.01), s.nominal.x_icr0
    f = lib().function("controller_wheel_pi")
    # (copies: a compiled function returns its own output buffers)
    base = np.ravel(f(q, eta, q_ref, ref, xc, *_args(s, np.array([30.0, 40.0, 200.0, 300.0])))[0])
    base = base.copy()
    right = np.ravel(f(q, eta, q_ref, ref, xc, *_args(s, np.array([30.0, 55.0, 200.0, 350.0])))[0])
    assert base[0] == right[0] and base[1] != right[1]
    lg = np.array([30.0, 40.0, 200.0, 300.0])
    h = hand.baseline_controller(LAW, q, eta, q_ref, ref, xc[0:2], s.params()[:9],
                                 *(_args(s, lg)[1:4]), lg, xc[6:9], xc[9:11])  # fmt: skip
    np.testing.assert_allclose(base, h["tau"], rtol=1e-11)


def test_tracks_the_paper_reference() -> None:
    """From the paper's 2.2 m initial error to within a centimetre by the end of the run."""
    r = engine.simulate(config.load("paper", [f'controller.type="{LAW}"']), lib())
    e = np.hypot(r.signal("e_x"), r.signal("e_y"))
    assert e[0] > 1.0 and e[-1] < 0.01, (e[0], e[-1])
    assert np.isfinite(r.x).all()


def test_runs_sampled_through_its_firmware_step() -> None:
    """Sampled at 1 kHz (its firmware step) close to the continuous run; with a torque limit
    the firmware output stays within it."""
    over = [f'controller.type="{LAW}"', "simulation.T=4"]
    cont = engine.simulate(config.load("paper", over), lib())
    samp = engine.simulate(config.load("paper", [*over, 'simulation.control="sampled"']), lib())
    assert np.abs(samp.x[-1, :3] - cont.x[-1, :3]).max() < 5e-3
    lim = engine.simulate(config.load("paper", [*over, 'simulation.control="sampled"',
                                                "actuator.tau_max=300"]), lib())  # fmt: skip
    held = np.abs(np.column_stack([lim.signal("tau_held_left"), lim.signal("tau_held_right")]))
    assert held.max() <= 300.0 and (held == 300.0).any()


def test_tune_and_tuning_rule_take_it_from_the_declaration() -> None:
    s = config.load("paper")
    assert tune.default_gains(LAW, s) == ["wheel_kp_1", "wheel_kp_2", "wheel_ki_1", "wheel_ki_2"]
    m0 = (s.robot.m, s.robot.I + s.robot.m * s.nominal.x_icr0**2)
    g = DECLARATIONS[LAW].tuning(10.0, m0, (1.0, 1.0), s.robot)  # type: ignore[misc]
    j = s.robot.r**2 * (m0[0] + m0[1] / s.robot.c**2) / 4
    assert g == {"wheel_kp": (20 * j, 20 * j), "wheel_ki": (100 * j, 100 * j)}


@pytest.mark.parametrize("name", ["paper_mc"])
def test_monte_carlo_runs_it(name: str, tmp_path) -> None:
    from ssmr_codegen.montecarlo import main

    out = tmp_path / "mc"
    args = ["--config", name, "--n", "2", "--workers", "0", "--set", "simulation.T=2",
            "--controllers", f"ntsmc,{LAW}", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    rows = (out / "runs.csv").read_text().splitlines()
    assert sum(LAW in r for r in rows[1:]) == 2
