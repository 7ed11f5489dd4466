"""Every controller on the MuJoCo plant runs through its own firmware step, with the sensor
and actuator models of sampled mode: pose noise, encoder quantisation, delay, torque limit.

The wiring checks: the step on MuJoCo gives the same first command as sampled mode on the
constrained plant from the same state and measurement, and the commands of a run replay
through the law's own discrete rule (firmware.native.PythonStep over its compiled
controller) on the measurements the run recorded, and through no other law's.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ssmr_codegen import build, layout
from ssmr_codegen.firmware.native import PythonStep
from ssmr_codegen.plants.mujoco import native
from ssmr_codegen.runtime import config, engine
from ssmr_codegen.runtime.presets import NAMES, overrides

SCENARIO = "robust_mujoco_realistic"
MEAS = ("X_meas", "Y_meas", "theta_meas", "v_meas", "omega_meas")


@pytest.fixture(scope="module")
def lib() -> build.Library:
    return build.load()


def _scenario(name: str, *extra: str) -> config.Scenario:
    return config.load(SCENARIO, [*overrides(name), *extra])


def _z(r: engine.Result, *names: str) -> np.ndarray:
    assert r.z is not None
    return np.column_stack([r.z[:, engine.EXTRA.index(n)] for n in names])


def test_the_controllers_are_every_law_and_preset() -> None:
    assert set(NAMES) == {
        "kanayama_pi", "computed_torque", "smc", "wheel_pi", "ntsmc", "ntsmc_corrected",
    }  # fmt: skip


@pytest.mark.parametrize("name", NAMES)
def test_every_controller_runs_on_mujoco_with_the_sensor_models(
    name: str, lib: build.Library
) -> None:
    """robust_mujoco_realistic: 200 Hz, 1 mm / 0.002 rad pose noise, 2048-count encoders,
    one period of delay, 150 N m per side. The controller acts on the measurement of one
    period ago plus noise, its velocities are encoder counts, its torque is limited and held."""
    s = _scenario(name, "simulation.T=0.5")
    sen = s.sensor
    assert sen.pos_noise > 0 and sen.theta_noise > 0 and sen.counts_per_rev > 0
    assert sen.delay == 1
    r = engine.simulate(s, lib)
    m = engine.period_steps(s)
    T_c = m * s.simulation.dt
    assert r.sampled is not None and r.sampled["control_periods"] == round(0.5 / T_c)
    k = np.arange(0, s.n_steps, m)  # the control instants
    used = _z(r, *MEAS)[k]
    # delay: instant i uses the measurement taken at instant i - 1 (instant 0 its own)
    true = np.column_stack([r.state(n) for n in ("X", "Y", "theta")])[k]
    pose_err = used[2:, :3] - true[1:-1]
    for col, sd in ((0, sen.pos_noise), (1, sen.pos_noise), (2, sen.theta_noise)):
        e = pose_err[:, col]
        assert 0.6 * sd < e.std() < 1.5 * sd, (col, e.std(), sd)
        assert abs(e.mean()) < 4 * sd / math.sqrt(e.size)
    # encoders: v and omega are whole counts of the wheels over a period
    rw, cw = s.robot.r, s.robot.c
    quantum = rw * math.pi / (sen.counts_per_rev * T_c)
    for col, q in ((3, quantum), (4, quantum / cw)):
        counts = used[2:, col] / q
        np.testing.assert_allclose(counts, np.round(counts), rtol=0, atol=1e-6)
    assert np.abs(used[2:, 3] - r.state("v")[k][1:-1]).max() > 0.2 * quantum
    # the torque: limited to the step's limit and held over each period
    limit = s.actuator.limit(s.robot)
    tau = np.column_stack([r.signal("tau_left"), r.signal("tau_right")])[:-1]
    assert np.abs(tau).max() <= limit
    held = tau.reshape(-1, m, 2)
    assert (held == held[:, :1]).all()
    np.testing.assert_array_equal(held[:, 0], _z(r, "tau_held_left", "tau_held_right")[k])


@pytest.mark.parametrize("name", NAMES)
def test_every_controller_gets_the_torque_rate_limit_on_mujoco(
    name: str, lib: build.Library
) -> None:
    """[actuator] tau_rate_max acts in the step of every law: the held torque moves by at
    most tau_rate_max T_c per period, and the limit binds (the command moves more)."""
    rate = 2000.0  # N m/s: 10 N m per 5 ms period
    s = _scenario(name, "simulation.T=0.3", f"actuator.tau_rate_max={rate}")
    r = engine.simulate(s, lib)
    m = engine.period_steps(s)
    T_c = m * s.simulation.dt
    held = _z(r, "tau_held_left", "tau_held_right")[0:-1:m]
    cmd = _z(r, "tau_cmd_left", "tau_cmd_right")[0:-1:m]
    steps = np.abs(np.diff(np.vstack([np.zeros(2), held]), axis=0))
    assert steps.max() <= rate * T_c * (1 + 1e-12)
    assert np.abs(cmd - held).max() > 1.0


@pytest.mark.parametrize("name", NAMES)
def test_the_first_command_on_mujoco_is_the_sampled_modes(name: str, lib: build.Library) -> None:
    """From the same state and measurement (the same seed, so the same noise) the law's
    step on MuJoCo commands what it commands in sampled mode on the constrained plant."""
    extra = ("simulation.T=0.02",)
    a = engine.simulate(_scenario(name, *extra), lib)
    b = engine.simulate(_scenario(name, *extra, 'plant.model="constrained"'), lib)
    assert a.z is not None and b.z is not None
    np.testing.assert_array_equal(a.x[0], b.x[0])
    np.testing.assert_array_equal(a.z[0], b.z[0])
    # a command that is not zero, so the equality says something; the PI loops' first is
    # zero (to rounding): the command filter starts at the measured eta, neither law has a
    # model term, and their integrators start at 0
    if name not in ("kanayama_pi", "wheel_pi"):
        assert np.abs(a.z[0, :2]).max() > 1.0


def _params(s: config.Scenario) -> np.ndarray:
    return s.law_params() if s.controller.type in layout.LAW_GAINS_BLOCKS else s.params()


def _replay(s: config.Scenario, r: engine.Result, law_s: config.Scenario) -> np.ndarray:
    """The torques law_s's discrete rule gives at the instants of run r (scenario s) on the
    measurements and the reference r recorded; (instants, 2)."""
    p = _params(law_s)
    law = law_s.controller.type
    fast = law not in layout.LAW_GAINS_BLOCKS
    step = PythonStep(
        p=p,
        T_c=1.0 / s.simulation.control_rate,
        tau_max=s.actuator.limit(s.robot),
        tau_rate_max=s.actuator.tau_rate_max,
        anti_windup=s.actuator.anti_windup == "on",
        variant=build.select_variant(p) if fast else "generic",
        xc0=s.initial_state()[layout.XC],
        law=law,
    )
    used = _z(r, *MEAS)
    out = []
    for j in range(0, r.t.size - 1, engine.period_steps(s)):
        ref = np.concatenate([r.x[j, 3:6], r.w[j, 6:10]])
        out.append(step.step(used[j], ref)[1])
    return np.array(out)


def test_the_commands_on_mujoco_are_each_laws_own_step(lib: build.Library) -> None:
    """Swap test: the held torques of each controller's 0.2 s MuJoCo run are its own step's
    on the recorded measurements (to rounding: the same operations in C and NumPy), its
    states advancing with it, and differ from every other controller's step on them."""
    scen = {n: _scenario(n, "simulation.T=0.2") for n in NAMES}
    for name, s in scen.items():
        r = engine.simulate(s, lib)
        m = engine.period_steps(s)
        held = _z(r, "tau_held_left", "tau_held_right")[0:-1:m]
        for other, so in scen.items():
            diff = float(np.abs(_replay(s, r, so) - held).max())
            if other == name:
                assert diff <= 1e-9 * max(1.0, float(np.abs(held).max())), (name, diff)
            else:
                assert diff > 1.0, (name, other, diff)


def test_a_law_without_a_firmware_step_is_refused_in_one_line() -> None:
    with pytest.raises(ValueError) as exc:
        native.law_flags("pid")
    msg = str(exc.value)
    assert "\n" not in msg and "law = 'pid'" in msg and "ntsmc" in msg and "smc" in msg
