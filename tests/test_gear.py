"""The drive train: gear ratio N and efficiency eta_g between each side's motor and wheels.

Wheel torque = N eta_g motor torque. The laws are written in wheel torque (the paper's
model); the generated controllers output the motor torque, the plants take it and gear it,
the firmware step limits it at tau_max on the motor side. Checked against tests/hand.py's
independent formulas and against an ungeared run with the limit moved to the wheels.
"""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

import hand
from ssmr_codegen import build, layout, registry
from ssmr_codegen.firmware import fields as fl
from ssmr_codegen.runtime import config, engine, sampling

N, ETA = 2.0, 0.9
GEARED = [f"robot.gear_ratio={N}", f"robot.gear_efficiency={ETA}"]
SAMPLED = 'simulation.control="sampled"'


@cache
def lib() -> build.Library:
    return build.load()


def _robot(n: float = N, eta: float = ETA) -> np.ndarray:
    r = hand.PAPER_ROBOT.copy()
    r[7], r[8] = n, eta
    return r


def test_plant_gears_the_motor_torque() -> None:
    """plant_dynamics(tau_m) is the hand plant's eta_dot at the wheel torque N eta_g tau_m,
    with the true plant's efficiency (plant.gear_efficiency), not the robot's."""
    eta, tau_m, tau_d = np.array([0.4, 0.3]), np.array([7.0, -3.0]), np.array([1.0, 0.5])
    world = np.array([0.15, 0.35, -0.18, 0.01])
    for plant_eff in (ETA, 0.75):
        robot = _robot()
        plant = np.array([1.0, 0.01, robot[4], robot[5], plant_eff])
        got = np.ravel(lib().plant_dynamics(eta, tau_m, tau_d, world, robot, plant)[0])
        wheel = N * plant_eff * tau_m
        want = hand.eta_dot(eta, wheel, tau_d, world[2], world[3], world[0], world[1],
                            hand.true_robot(robot, plant), 1.0, 0.01)  # fmt: skip
        np.testing.assert_allclose(got, want, rtol=1e-12)


@pytest.mark.parametrize("law", ["ntsmc", "wheel_pi", "computed_torque"])
def test_controller_outputs_the_motor_torque(law: str) -> None:
    """The generated controller's torque with (N, eta_g) is its ungeared torque over N eta_g
    (the hand formula's wheel torque), the other outputs unchanged."""
    s = config.load("paper", [f'controller.type="{law}"'])
    fname = "controller" if law == "ntsmc" else f"controller_{law}"
    p = s.law_params()
    P = layout.PARAMS_BLOCK
    q, eta, q_ref = np.array([0.1, -0.05, 0.2]), np.array([0.3, 0.1]), np.array([0.0, 0.0, 0.1])
    ref = np.array([0.4, 0.2, 0.0, 0.0])
    xc = np.zeros(len(layout.CONTROLLER_STATES))
    xc[0:2] = [0.01, -0.02]
    xc[8] = s.nominal.x_icr0

    def run(robot: np.ndarray) -> list[np.ndarray]:
        parts = [robot] + [
            p[P.slice(*b.names)]
            for b in (layout.NOMINAL_BLOCK, layout.GAINS_BLOCK, layout.OPTIONS_BLOCK)
        ]
        if law != "ntsmc":
            parts.append(p[len(layout.PARAMS) :])
        return [np.ravel(a).copy() for a in lib().function(fname)(q, eta, q_ref, ref, xc, *parts)]

    plain, geared = run(_robot(1.0, 1.0)), run(_robot())
    np.testing.assert_allclose(geared[0] * N * ETA, plain[0], rtol=1e-13)
    for a, b in zip(plain[1:], geared[1:], strict=True):
        np.testing.assert_array_equal(a, b)
    if law != "ntsmc":  # the hand formula's motor torque
        h = hand.baseline_controller(law, q, eta, q_ref, ref, xc[0:2], _robot(),
                                     p[P.slice(*layout.NOMINAL)], p[P.slice(*layout.GAINS)],
                                     p[P.slice(*layout.OPTIONS)], p[len(layout.PARAMS):],
                                     xc[6:9], xc[9:11])  # fmt: skip
        np.testing.assert_allclose(geared[0], h["tau"], rtol=1e-10)


def test_continuous_run_sees_no_gear_but_records_motor_torque() -> None:
    """Without a limit an exactly known gear is invisible: the motion is the ungeared one
    (to rounding), the recorded torque is the motor's, the wheel torque over N eta_g.

    With smooth friction on both sides: an exact sgn switches on a rounding difference of
    the last bit and turns it into a 1e-5 one (the NTSMC's sign terms likewise), so the
    comparison to 1e-9 runs a baseline with tanh friction."""
    smooth = ["simulation.T=2", 'controller.type="computed_torque"',
              'controller.friction="tanh"', 'plant.friction="tanh"']  # fmt: skip
    a = engine.simulate(config.load("paper", smooth), lib())
    b = engine.simulate(config.load("paper", [*smooth, *GEARED]), lib())
    np.testing.assert_allclose(b.x, a.x, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(b.signal("tau_left") * N * ETA, a.signal("tau_left"),
                               rtol=1e-9, atol=1e-9)  # fmt: skip
    assert not np.allclose(b.signal("tau_left"), a.signal("tau_left"))


def test_sampled_limit_is_on_the_motor_side() -> None:
    """A motor limit tau_max with the gear is the wheel limit N eta_g tau_max without it:
    the same motion, the firmware output (motor torque) within tau_max and saturating."""
    tau_max = 40.0
    base = ["simulation.T=3", SAMPLED]
    geared = engine.simulate(
        config.load("paper", [*base, *GEARED, f"actuator.tau_max={tau_max}"]), lib()
    )
    wheel = engine.simulate(config.load("paper", [*base, f"actuator.tau_max={N * ETA * tau_max}"]),
                            lib())  # fmt: skip
    held = np.column_stack([geared.signal("tau_held_left"), geared.signal("tau_held_right")])
    assert np.abs(held).max() <= tau_max
    assert (np.abs(held) == tau_max).any(), "the limit never acts: the test would not see it"
    assert (np.abs(held).max(axis=1) * N * ETA > tau_max).any()  # above the ungeared limit
    np.testing.assert_allclose(geared.x, wheel.x, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(
        held * N * ETA,
        np.column_stack([wheel.signal("tau_held_left"), wheel.signal("tau_held_right")]),
        rtol=1e-9,
        atol=1e-9,
    )


def test_efficiency_mismatch_changes_the_motion() -> None:
    """A true efficiency below the one the controller converts with: the wheels get less
    torque than the law asked for (the plant's N eta_g over the controller's)."""
    over = ["simulation.T=1", *GEARED]
    a = engine.simulate(config.load("paper", over), lib())
    b = engine.simulate(config.load("paper", [*over, "plant.gear_efficiency=0.6"]), lib())
    assert config.load("paper", over).plant.gear_efficiency == ETA  # default: the robot's
    assert not np.allclose(a.x, b.x)
    k = 10
    x, w = b.x[k], config.exogenous(config.load("paper", over), b.t[k : k + 1])[:, 0]
    p = config.load("paper", [*over, "plant.gear_efficiency=0.6"]).law_params()
    eta_dot = np.ravel(lib().function("closed_loop")(x, w, p)[0])[6:8]
    robot, _, _, _, plant = hand.split_params(p)
    tau_m = b.signal("tau_left")[k], b.signal("tau_right")[k]
    want = hand.eta_dot(x[6:8], N * 0.6 * np.array(tau_m), w[4:6], w[2], w[3], w[0], w[1],
                        hand.true_robot(robot, plant), *plant[:2])  # fmt: skip
    np.testing.assert_allclose(eta_dot, want, rtol=1e-9)


def test_traction_limit_moves_to_the_motor_side() -> None:
    s = config.load("paper", [SAMPLED, *GEARED, "actuator.mu_traction=0.5"])
    r = s.robot
    assert s.actuator.limit(r) == pytest.approx(0.5 * r.m * r.g * r.r / 2 / (N * ETA))


@pytest.mark.parametrize(
    ("setting", "message"),
    [
        ("robot.gear_efficiency=1.2", "robot.gear_efficiency = 1.2: must lie in [0.001, 1]"),
        ("robot.gear_ratio=0", "robot.gear_ratio = 0.0: must lie in [0.001, 10000]"),
        ("plant.gear_efficiency=0", "plant.gear_efficiency = 0.0: must lie in [0.001, 1]"),
    ],
)
def test_bad_gear_is_one_line(setting: str, message: str) -> None:
    with pytest.raises(config.ConfigError) as exc:
        config.load("paper", [setting])
    assert message in str(exc.value) and "\n" not in str(exc.value)


def test_the_registry_views_follow() -> None:
    """One record per key gives the unit, range, doc, the firmware field and the FMU
    variable; Monte Carlo may sample the true efficiency."""
    for key in ("robot.gear_ratio", "robot.gear_efficiency", "plant.gear_efficiency"):
        rec = registry.param(key)
        assert rec.doc and rec.hi is not None and rec.lo is not None, key
    assert registry.param("robot.gear_efficiency").hi == 1.0
    s = config.load("paper", GEARED)
    f = {x.name: x for x in fl.model_fields(list(s.params()))}
    assert f["gear_ratio"].default == N and f["gear_efficiency"].default == ETA
    assert f["gear_efficiency"].hi == 1.0
    from ssmr_codegen.fmu import writer

    v = {
        x.name: x
        for x in writer.plant_variables(
            config.load("paper", [*GEARED, "plant.gear_efficiency=0.8"])
        )
    }
    assert float(v["gear_ratio"].start) == N and float(v["gear_efficiency"].start) == 0.8
    spec = sampling.parse_spec(
        "t.toml",
        {"parameters": {"plant.gear_efficiency": {"dist": "uniform", "low": 0.7, "high": 0.95}}},
    )
    applied = sampling.apply(s, sampling.draw(spec, 1, 0))
    assert 0.7 <= applied.scenario.plant.gear_efficiency <= 0.95
    assert applied.scenario.robot.gear_efficiency == ETA  # the controller keeps its own
    with pytest.raises(config.ConfigError):
        sampling.check_support(
            "t.toml",
            sampling.parse_spec(
                "t.toml",
                {
                    "parameters": {
                        "plant.gear_efficiency": {"dist": "uniform", "low": 0.7, "high": 1.2}
                    }
                },
            ),
            s,
        )
