"""The MuJoCo plant ([plant] model = "mujoco"): the MJCF against [robot], the contact
model's directions, the C loop's wiring, the emergent X_ICR, faults and bad input."""

from __future__ import annotations

import json
import math
import re
import xml.etree.ElementTree as ET
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np
import pytest

from ssmr_codegen import build
from ssmr_codegen.plants.mujoco import WHEELS, mjcf, probe
from ssmr_codegen.plants.mujoco import run as mjrun
from ssmr_codegen.report import outputs
from ssmr_codegen.runtime import config, engine
from ssmr_codegen.simulate import main

MUJOCO = 'plant.model="mujoco"'


@pytest.fixture(scope="module")
def lib() -> build.Library:
    return build.load()


def _at_rest(s: config.Scenario) -> config.Scenario:
    return replace(s, initial=replace(s.initial, q=(0.0, 0.0, 0.0), eta=(0.0, 0.0)))


def _settled(s: config.Scenario, seconds: float = 0.3) -> tuple[object, object]:
    m, d = mjrun.model(_at_rest(s))
    for _ in range(round(seconds / m.opt.timestep)):
        mujoco.mj_step(m, d)
    return m, d


def _normals(m: object, d: object) -> np.ndarray:
    out = np.zeros(len(WHEELS))
    f = np.zeros(6)
    ids = [m.geom(w).id for w in WHEELS]  # type: ignore[attr-defined]
    for i in range(d.ncon):  # type: ignore[attr-defined]
        con = d.contact[i]  # type: ignore[attr-defined]
        mujoco.mj_contactForce(m, d, i, f)
        out[ids.index(con.geom[1] if con.geom[1] in ids else con.geom[0])] += f[0]
    return out


def test_mjcf_matches_robot() -> None:
    """Mass, CoM, yaw inertia about the CoM, wheel places and radius are those of [robot]
    (and [plant] mass/inertia); the static load split is b/(a+b) front, a/(a+b) rear."""
    s = config.load("paper_mujoco", ["plant.mass=120", "plant.inertia=22"])
    r = s.robot
    m, d = mjrun.model(_at_rest(s))
    chassis = m.body("chassis").id
    assert m.body_subtreemass[chassis] == pytest.approx(120.0, rel=1e-12)
    # the chassis frame's origin is the robot's CoM, at the axle height without com_height
    np.testing.assert_allclose(d.subtree_com[chassis], [0.0, 0.0, r.r], atol=1e-12)
    com = d.subtree_com[chassis]
    yaw = 0.0
    for b in range(1, m.nbody):
        R = d.ximat[b].reshape(3, 3)
        own = (R @ np.diag(m.body_inertia[b]) @ R.T)[2, 2]
        yaw += own + m.body_mass[b] * float(np.sum((d.xipos[b, :2] - com[:2]) ** 2))
    assert yaw == pytest.approx(22.0, rel=1e-9)
    expect = {"fl": (r.b, r.c), "fr": (r.b, -r.c), "rl": (-r.a, r.c), "rr": (-r.a, -r.c)}
    for w, (x, y) in expect.items():
        np.testing.assert_allclose(d.xpos[m.body(w).id], [x, y, r.r], atol=1e-12)
        assert m.geom(w).size[0] == r.r and m.geom(w).type[0] == mujoco.mjtGeom.mjGEOM_CAPSULE
    m, d = _settled(s)
    n = _normals(m, d)
    weight = 120.0 * r.g
    front, rear = r.a / (r.a + r.b), r.b / (r.a + r.b)
    np.testing.assert_allclose(n, weight * np.array([front, front, rear, rear]) / 2, rtol=0.01)


def test_mjcf_is_a_deterministic_document() -> None:
    s = config.load("paper_mujoco")
    text = mjcf.build(s)
    assert text == mjcf.build(config.load("paper_mujoco"))
    root = ET.fromstring(text)
    pairs = root.findall("./contact/pair")
    assert [p.get("geom1") for p in pairs] == list(WHEELS)
    assert all(p.get("friction", "").split()[:2] == ["0.35", "1.0"] for p in pairs)
    assert root.find("option").get("cone") == "elliptic"  # type: ignore[union-attr]


def test_contact_frame_first_tangent_is_the_axle() -> None:
    """Anisotropic friction is only meaningful in a known frame: MuJoCo's capsule-plane
    contact puts its first tangent along the capsule (the axle), where the pair's first
    friction coefficient (mu_lateral) acts; the heading turns the frame with the robot."""
    s = config.load("paper_mujoco", ["initial.q=[0,0,0.6]"])
    m, d = mjrun.model(s)
    for _ in range(50):
        mujoco.mj_step(m, d)
    axle = np.array([-math.sin(0.6), math.cos(0.6), 0.0])
    assert d.ncon == 2 * len(WHEELS)
    for i in range(d.ncon):
        frame = d.contact[i].frame
        assert abs(abs(float(np.dot(frame[3:6], axle))) - 1.0) < 1e-9
        assert d.contact[i].friction[:2].tolist() == [0.35, 1.0]


@pytest.mark.parametrize(
    "push,direction,moves",
    [
        (0.30, "lateral", False),  # below mu_y0 = 0.35: the wheels hold sideways
        (0.40, "lateral", True),
        (0.10, "forward", False),  # below mu_x0 = 0.15: rolling resistance holds
        (0.20, "forward", True),
    ],
)
def test_friction_directions(push: float, direction: str, moves: bool) -> None:
    """A steady push of push * m g on the chassis: sideways the robot slides past
    mu_lateral = 0.35; forward it rolls past the rolling resistance mu_x0 = 0.15."""
    s = config.load("paper_mujoco")
    p = probe._Plant(s)
    force = push * s.robot.m * s.robot.g
    axis = 1 if direction == "lateral" else 0
    for _ in range(500):
        p.d.xfrc_applied[p.body, axis] = force
        p.step((0.0, 0.0))
    v, v_y, _ = p.body_velocity()
    speed = abs(v_y if direction == "lateral" else v)
    assert (speed > 0.2) if moves else (speed < 0.01), speed


def test_c_loop_is_mujoco_stepped_with_the_recorded_torque(lib: build.Library) -> None:
    """Wiring: replaying the torques the C loop recorded through MuJoCo's Python bindings
    (rolling resistance from the measured loads, as documented) gives the same states."""
    s = config.load("paper_mujoco_rest", ["simulation.T=0.3"])
    r = engine.simulate(s, lib)
    m, d = mjrun.model(s)
    rolling = mjcf.rolling_mu(s) * s.robot.r
    dofs = [m.joint(w).dofadr[0] for w in WHEELS]
    n = np.array(mjcf.geometry(s).static_load)  # no contact force yet at t = 0
    tau = np.column_stack([r.signal("tau_left"), r.signal("tau_right")])
    X = np.zeros((r.t.size, 2))
    for k in range(r.t.size):
        X[k] = d.qpos[:2]
        if k == r.t.size - 1:
            break
        d.ctrl[:] = tau[k]
        for i, dof in enumerate(dofs):
            m.dof_frictionloss[dof] = rolling * n[i]
        mujoco.mj_step(m, d)
        n = _normals(m, d)
    np.testing.assert_allclose(X[:, 0], r.state("X"), rtol=0, atol=1e-12)
    np.testing.assert_allclose(X[:, 1], r.state("Y"), rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.plant[:, r.plant_names.index("N_fl")][-1], n[0], rtol=1e-12)


def test_steady_circling_puts_the_no_slip_point_ahead_of_the_com() -> None:
    """In a steady turn the point without lateral velocity sits near the heavily loaded
    front axle (x = +b = 0.37 m), not at the paper's X_ICR0 = -0.18 m behind the CoM."""
    s = config.load("paper_mujoco")
    c = probe.steady_circling(s, v=0.5, omega=0.2, duration=12.0, window=3.0)
    assert c.v == pytest.approx(0.5, abs=1e-3) and c.omega == pytest.approx(0.2, abs=1e-3)
    assert 0.2 < c.x_icr < s.robot.b, c
    # turning left: the inner (left) side brakes, the outer side drives
    assert c.tau[0] < 0 < c.tau[1]
    assert sum(c.normal) == pytest.approx(s.robot.m * s.robot.g, rel=0.02)


def test_torque_step_response_is_finite_and_turns() -> None:
    """A skid-steer turns only once the side-torque difference overcomes the lateral
    friction's yaw moment: (-40, 80) N m does; the turn's X_ICR is ahead of the CoM."""
    s = config.load("paper_mujoco")
    st = probe.torque_step(s, (-40.0, 80.0), duration=1.0)
    assert np.isfinite(st.v).all() and st.omega[-1] > 0.05
    assert np.isfinite(st.x_icr[-100:]).all() and float(np.median(st.x_icr[-100:])) > 0
    still = probe.torque_step(s, (20.0, 60.0), duration=1.0)
    assert abs(still.omega[-1]) < 0.01  # 40 N m of difference: it does not turn


def test_paper_start_tips_over_exit_3_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """From the paper's start the law's torques exceed what tips the robot over its front
    axle (m g b): the run stops in about 0.1 s with exit 3 and one line saying when."""
    out = tmp_path / "o"
    assert main(["--config", "paper_mujoco", "--no-plots", "--out", str(out)]) == 3
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "tips over" in err, err
    t = float(re.search(r"t = ([0-9.]+) s", err).group(1))  # type: ignore[union-attr]
    assert 0.02 < t < 0.2
    assert not out.exists()


def test_from_rest_com_oscillates_and_icr_point_diverges(lib: build.Library) -> None:
    """Started on the reference: the com loop keeps a large yaw oscillation (the tracked
    CoM lies behind the no-slip point); the icr_point design, which tracks a point further
    back (X_ICR0 = -0.18 m), diverges until the robot tips."""
    s = config.load("paper_mujoco_rest", ["simulation.T=12"])
    r = engine.simulate(s, lib)
    e = np.hypot(r.state("X") - r.state("X_ref"), r.state("Y") - r.state("Y_ref"))
    rms = float(np.sqrt(np.mean(e[r.t >= 5.0] ** 2)))
    assert rms > 0.1, rms
    icr = r.plant[r.t >= 5.0, r.plant_names.index("x_icr_emergent")]
    assert float(np.nanmedian(icr)) > 0.15
    with pytest.raises(engine.SimulationFaultError, match="tips over"):
        engine.simulate(replace(s, controller=replace(s.controller, kinematics="icr_point")), lib)


def test_leaving_the_ground_is_a_fault(lib: build.Library) -> None:
    """A robot started 5 cm above the floor falls for about 0.1 s: with airborne = 0.02 s
    that counts as having left the ground, 0.02 s after the start."""
    s = config.load("paper_mujoco_rest", ["simulation.T=0.5", "plant.com_height=0.25"])
    real = mjrun.model

    def lifted(sc: config.Scenario) -> tuple[object, object]:
        m, d = real(sc)
        d.qpos[2] += 0.05
        mujoco.mj_forward(m, d)
        return m, d

    mjrun.model = lifted  # type: ignore[assignment]
    try:
        with pytest.raises(engine.SimulationFaultError, match="left the ground") as exc:
            engine.simulate(s, lib)
    finally:
        mjrun.model = real  # type: ignore[assignment]
    assert exc.value.t == pytest.approx(0.02, abs=1.5e-3)


def test_non_finite_solver_state_is_a_fault_at_the_first_step(
    lib: build.Library, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """... and MuJoCo's warning goes nowhere near the user's folder (its default handler
    appends to MUJOCO_LOG.TXT in the current folder)."""
    monkeypatch.chdir(tmp_path)
    s = config.load("paper_mujoco_rest", ["simulation.T=0.1"])
    real = mjrun.model

    def broken(sc: config.Scenario) -> tuple[object, object]:
        m, d = real(sc)
        d.qvel[0] = np.nan  # MuJoCo resets such a state with a warning: that must stop
        return m, d

    mjrun.model = broken  # type: ignore[assignment]
    try:
        with pytest.raises(engine.SimulationFaultError, match="not finite") as exc:
            engine.simulate(s, lib)
    finally:
        mjrun.model = real  # type: ignore[assignment]
    assert exc.value.at_start and exc.value.t == pytest.approx(0.001)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "override,key",
    [
        ("mujoco.timestep=0.0007", "mujoco.timestep"),  # does not divide dt = 1 ms
        ("mujoco.timestep=0.02", "mujoco.timestep"),
        ("mujoco.solref=[0.001,1]", "mujoco.solref"),  # below 2 timesteps
        ("mujoco.solimp=[0.9,0.5,0.001,0.5,2]", "mujoco.solimp"),  # d0 > dwidth
        ("plant.mu_lateral=0", "plant.mu_lateral"),
        ("plant.mu_traction=-1", "plant.mu_traction"),
        ("plant.rolling=2", "plant.rolling"),
        ("mujoco.wheel_mass=40", "mujoco.wheel_mass"),
        ("mujoco.max_tilt=0", "mujoco.max_tilt"),
        ("actuator.motor_lag=0.01", "actuator.motor_lag"),
        ("simulation.control_rate=300", "simulation.control_rate"),
        ('mujoco.cone="round"', "mujoco.cone"),
        ("plant.wheel_inertia=50", "plant.inertia"),  # the wheels leave the chassis nothing
    ],
)
def test_bad_mujoco_input_is_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], override: str, key: str
) -> None:
    out = tmp_path / "o"
    args = ["--config", "paper_mujoco_rest", "--no-plots", "--out", str(out)]
    assert main([*args, "--set", "simulation.T=0.5", "--set", override]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and key in err, err
    assert not out.exists()


def test_mujoco_section_needs_the_mujoco_plant() -> None:
    with pytest.raises(config.ConfigError, match=r"needs plant\.model"):
        config.load("paper", ["mujoco.timestep=0.0005"])


def test_run_writes_the_plant_rows_and_summary(tmp_path: Path) -> None:
    out = tmp_path / "r"
    assert (
        main(
            [
                "--config",
                "paper_mujoco_rest",
                "--out",
                str(out),
                "--set",
                "simulation.T=1.0",
                "--set",
                "simulation.transient=0.5",
            ]
        )
        == 0
    )
    summ = json.loads((out / "summary.json").read_text())
    pl = summ["run"]["plant"]
    assert pl["model"] == "mujoco" and pl["max_tilt_deg"] < 1.0
    assert set(pl["normal_force_mean_N"]) == set(WHEELS)
    assert summ["scenario"]["mujoco"]["timestep"] == 0.001
    series = outputs.load_timeseries(out)
    names = outputs.columns(config.load("paper_mujoco_rest"))
    assert set(names) == set(series) and "tilt" in names and "slip_x_fl" in names
    assert set(outputs.SAMPLED_COLUMNS) <= set(series)
    assert (series["N_fl"][-100:] > 0).all()
    assert (out / "fig11_contact.png").is_file()


def test_the_paper_plant_outputs_are_unchanged() -> None:
    s = config.load("paper")
    assert s.plant.model == "constrained"
    assert outputs.columns(s) == outputs.COLUMNS
    assert "mujoco" not in config.as_dict(s)


def test_a_baseline_runs_sampled_on_the_mujoco_plant(lib: build.Library) -> None:
    """A baseline runs its own firmware step at the control rate, the torque held and
    saturated to tau_max between instants (tests/test_mujoco_laws.py: every law, with the
    sensor models)."""
    s = config.load(
        "paper_mujoco_rest",
        ['controller.type="kanayama_pi"', "simulation.T=0.5", 'simulation.control="sampled"',
         "simulation.control_rate=200", "actuator.tau_max=40"],
    )  # fmt: skip
    r = engine.simulate(s, lib)
    tau = r.signal("tau_left")
    assert np.abs(tau).max() <= 40.0 < np.abs(r.signal("tau_cmd_left")).max()
    held = tau[:-1].reshape(-1, 5)  # 200 Hz: five 1 ms steps per period
    assert (held == held[:, :1]).all()
    assert r.sampled is not None and r.sampled["control_periods"] == 100


def test_a_study_sample_of_the_mujoco_plant_reloads_exactly(tmp_path: Path) -> None:
    from ssmr_codegen.report import study

    s = config.load("paper_mujoco_rest", ["mujoco.timestep=0.0005", "plant.mu_lateral=0.4"])
    path = tmp_path / "one.toml"
    path.write_text(study.scenario_toml(s, "one", "a sample"), encoding="utf-8")
    again = config.load(str(path))
    strip = {"name", "description", "source"}
    a = {k: v for k, v in config.as_dict(s).items() if k not in strip}
    b = {k: v for k, v in config.as_dict(again).items() if k not in strip}
    assert a == b
    paper = study.scenario_toml(config.load("paper"), "p", "")
    assert "[mujoco]" not in paper and "mu_lateral" not in paper
