"""The true plant's mass and yaw inertia ([plant] mass, inertia), separate from the robot's
m and I that the controller's nominal model uses (issue 15)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import hand
from ssmr_codegen import layout
from ssmr_codegen.runtime import config, engine
from ssmr_codegen.simulate import main

#: a plant 20 % heavier, with 30 % more yaw inertia, than the controller's 116 kg, 20 kg m^2
HEAVY = ["plant.mass=139.2", "plant.inertia=26.0"]


def _packed(s: config.Scenario) -> dict[str, float]:
    return dict(zip(layout.PARAMS, s.params(), strict=True))


def test_plant_mass_and_inertia_default_to_the_robots(tmp_path: Path) -> None:
    s = config.load("paper")
    assert (s.plant.mass, s.plant.inertia) == (s.robot.m, s.robot.I) == (116.0, 20.0)
    p = _packed(s)
    assert (p["plant_m"], p["plant_I"]) == (116.0, 20.0)
    # absent, they follow a changed robot; given, they stay what the file says
    s = config.load("paper", ["robot.m=120", "robot.I=21"])
    assert (s.plant.mass, s.plant.inertia) == (120.0, 21.0)
    s = config.load("paper", ["robot.m=120", *HEAVY])
    assert (s.robot.m, s.robot.I, s.plant.mass, s.plant.inertia) == (120.0, 20.0, 139.2, 26.0)
    # inherited through base like every other key
    parent = tmp_path / "heavy.toml"
    parent.write_text('base = "paper"\nname = "heavy"\n[plant]\nmass = 139.2\n')
    child = tmp_path / "child.toml"
    child.write_text('base = "heavy.toml"\nname = "child"\n[robot]\nm = 100.0\n')
    s = config.load(str(child))
    assert (s.robot.m, s.plant.mass, s.plant.inertia) == (100.0, 139.2, 20.0)


def test_packing_refuses_an_unset_plant_mass() -> None:
    s = config.load("paper")
    unset = replace(s, plant=replace(s.plant, inertia=None))
    with pytest.raises(ValueError, match=r"plant_I: plant\.inertia is unset"):
        unset.params()


def test_heavier_plant_run_is_the_hand_rk4_map_step_by_step() -> None:
    """The engine's run with the heavier plant: every step is the NumPy RK4 map of the hand
    formulas (plant with plant m, I, controller with robot m, I), to 1e-9; and it is not the
    run of the robot the controller assumes."""
    smooth = ['plant.friction="tanh"', 'controller.friction="tanh"', "simulation.T=0.5"]
    s = config.load("paper", [*smooth, *HEAVY])
    r = engine.simulate(s)
    W = config.rk4_exogenous(s)
    p, h = s.params(), s.simulation.dt
    for k in range(s.n_steps):
        x_next, y = hand.rk4_step(r.x[k], W[:, 3 * k : 3 * k + 3], h, p)
        np.testing.assert_allclose(r.y[k], y, rtol=1e-9, atol=1e-9 * (1 + np.abs(y).max()))
        np.testing.assert_allclose(r.x[k + 1], x_next, rtol=1e-9, atol=1e-9)
    nominal = engine.simulate(config.load("paper", smooth))
    v = layout.STATE.index("v")
    # measured: up to 0.47 m/s apart in the start transient (peak torque about 2 kN m)
    assert np.abs(r.x[:, v] - nominal.x[:, v]).max() > 0.1
    # at t = 0 the controller sees the same state and commands the same torque
    tau = [layout.SIGNALS.index("tau_left"), layout.SIGNALS.index("tau_right")]
    assert np.array_equal(r.y[0, tau], nominal.y[0, tau])


def test_sampled_loop_plant_uses_plant_mass() -> None:
    """Sampled mode runs its own plant RK4 in C (generated/ssmr_sampled.c) and the final
    sample's acceleration in the engine: both with the plant's m, I."""
    s = config.load("paper_sampled", [*HEAVY, "simulation.T=0.02"])
    r = engine.simulate(s)
    robot, _, _, _, plant = hand.split_params(s.params())
    true = hand.true_robot(robot, plant)
    sig = [layout.SIGNALS.index(n) for n in ("tau_left", "tau_right", "v_dot", "omega_dot")]
    for k in (0, 7, r.t.size - 1):  # the last sample is the engine's
        x, w, (tl, tr, vd, wd) = r.x[k], r.w[k], r.y[k, sig]
        mu_x, mu_y, x_icr, x_icr_dot, td1, td2 = w[:6]
        want = hand.eta_dot(x[6:8], np.array([tl, tr]), np.array([td1, td2]), x_icr,
                            x_icr_dot, mu_x, mu_y, true, *plant[:2])  # fmt: skip
        np.testing.assert_allclose([vd, wd], want, rtol=1e-12, atol=1e-12, err_msg=f"k = {k}")
        wrong = hand.eta_dot(x[6:8], np.array([tl, tr]), np.array([td1, td2]), x_icr,
                             x_icr_dot, mu_x, mu_y, robot, *plant[:2])  # fmt: skip
        assert not np.allclose([vd, wd], wrong, rtol=1e-6, atol=1e-9)


def test_summary_records_the_plant_values(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for sets, want in (([], (116.0, 20.0)), (HEAVY, (139.2, 26.0))):
        out = tmp_path / f"run{len(sets)}"
        args = ["--out", str(out), "--no-plots", "--set", "simulation.T=0.1"]
        assert main([*args, *[a for x in sets for a in ("--set", x)]]) == 0
        summary = json.loads((out / "summary.json").read_text())
        plant, robot = summary["scenario"]["plant"], summary["scenario"]["robot"]
        assert (plant["mass"], plant["inertia"]) == want
        assert (robot["m"], robot["I"]) == (116.0, 20.0)
    capsys.readouterr()
