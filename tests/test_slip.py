"""The slip plant ([plant] model = "slip"): derived from primitives, checked against the
independent hand formulas of tests/hand.py, its generated C against SymPy, the X_ICR verdict
against its steady circling, and its scenario keys' one-line errors."""

from __future__ import annotations

import json
import re
from functools import cache
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

import hand
from ssmr_codegen import build, layout
from ssmr_codegen import model as mdl
from ssmr_codegen.controllers import BASELINES
from ssmr_codegen.plants import slip as decl
from ssmr_codegen.plants.slip import model as sm
from ssmr_codegen.runtime import config, engine, slip
from ssmr_codegen.runtime.presets import NAMES as PRESETS
from ssmr_codegen.runtime.presets import overrides as preset_overrides
from ssmr_codegen.simulate import main

REPO = Path(__file__).resolve().parents[1]
SLIP = ['plant.model="slip"']


@cache
def lib() -> build.Library:
    return build.load()


def _setup(*overrides: str) -> slip.PlantSetup:
    return slip.PlantSetup.of(config.load("paper", [*SLIP, *overrides]))


def _hand_params(setup: slip.PlantSetup) -> dict[str, object]:
    ps = dict(zip(decl.PARAMS.names, setup.ps, strict=True))
    mu_l = setup.world[1] if ps["lateral_from_world"] else ps["mu_lateral"]
    rolling = setup.world[0] if ps["rolling_from_world"] else ps["rolling"]
    return dict(mu_t=ps["mu_traction"], mu_l=mu_l, rolling=rolling, h=ps["com_height"],
                J=ps["wheel_inertia"], v_s=ps["slip_velocity"],
                drive=decl.Drive(int(ps["drive"])).label)  # fmt: skip


CASES = [
    ("ellipse", ()),
    ("ellipse", ("plant.com_height=0.35", 'plant.drive="wheel"', "plant.mu_lateral=0.5")),
    ("pacejka", ('plant.tyre="pacejka"', "plant.rolling=0.05", "plant.mu_traction=0.8")),
    ("pacejka", ('plant.tyre="pacejka"', "plant.com_height=0.2", 'plant.drive="wheel"')),
]


@pytest.mark.parametrize(("tyre", "overrides"), CASES)
def test_generated_plant_matches_the_hand_formulas(tyre: str, overrides: tuple[str, ...]) -> None:
    setup = _setup(*overrides)
    assert setup.tyre == tyre
    f = lib().function(f"slip_plant_{tyre}")
    sp_ = _hand_params(setup)
    rng = np.random.default_rng(7)
    for _ in range(40):
        xs = rng.normal(0.0, [1.0, 0.3, 0.8, 5.0, 5.0, 5.0, 5.0])
        tau, tau_d = rng.normal(0.0, 40.0, 2), rng.normal(0.0, 5.0, 2)
        xs_dot, z = f(xs, tau, tau_d, setup.world, setup.robot, setup.plant, setup.ps)
        h_dot, h_z = hand.slip_plant(xs, tau, tau_d, setup.robot, setup.plant[2],
                                     setup.plant[3], sp_, tyre)  # fmt: skip
        np.testing.assert_allclose(xs_dot, h_dot, rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(z, h_z, rtol=1e-10, atol=1e-9)


@pytest.mark.parametrize("tyre", sm.TYRES)
def test_generated_plant_matches_sympy(tyre: sm.TyreKind) -> None:
    setup = _setup() if tyre == "ellipse" else _setup('plant.tyre="pacejka"')
    values = {sm.a: setup.robot[0], sm.b: setup.robot[1], sm.c: setup.robot[2],
              sm.r: setup.robot[3], sm.g: setup.robot[6], sm.m: setup.plant[2],
              sm.I: setup.plant[3], sm.mu_t: 1.0, sm.mu_l: 0.35, sm.rolling: 0.15,
              sm.h: 0.0, sm.J: setup.ps[decl.PARAMS.index("wheel_inertia")],
              sm.v_s: decl.SLIP_VELOCITY, sm.drive: 0.0}  # fmt: skip
    plant = sm.slip_plant(tyre)
    exprs = sm.inline(sp.Matrix([*plant.xs_dot, *plant.outputs]), tyre).xreplace(values)
    args = [*sm.STATE, sm.tau_left, sm.tau_right, *sm.tau_d]
    f_sym = sp.lambdify(args, list(exprs), "numpy")
    f_c = lib().function(f"slip_plant_{tyre}")
    rng = np.random.default_rng(3)
    for _ in range(10):
        xs, tau, tau_d = rng.normal(0, 1.0, 7), rng.normal(0, 30, 2), rng.normal(0, 3, 2)
        xs_dot, z = f_c(xs, tau, tau_d, setup.world, setup.robot, setup.plant, setup.ps)
        ref = np.array(f_sym(*xs, *tau, *tau_d), dtype=float)
        np.testing.assert_allclose(np.concatenate([xs_dot, z]), ref, rtol=1e-11, atol=1e-10)


def test_closed_loop_matches_the_hand_closed_loop() -> None:
    """The wiring: the generic controller on the measured (q, [v_x, omega]), the slip plant,
    S_dot along the true motion with the lateral velocity v_y (swap test: every sub-vector
    is exercised by random states)."""
    s = config.load("corrected", [*SLIP, "plant.com_height=0.3", "plant.rolling=0.1"])
    p, ps = s.params(), slip.slip_params(s)
    f = lib().function("slip_closed_loop_ellipse")
    sp_ = dict(mu_t=1.0, rolling=0.1, h=0.3, J=s.plant.wheel_inertia, v_s=0.05, drive="side")
    rng = np.random.default_rng(11)
    for _ in range(20):
        x = slip.initial_state(s) + rng.normal(0.0, 0.3, slip.NX)
        w = np.array([0.15, 0.35, -0.18, 0.0, *rng.normal(0, 3, 2), 0.5, 0.2, 0.01, -0.02])
        x_dot, y, z = (a.copy() for a in f(x, w, p, ps))
        hx, hy, hz = hand.slip_closed_loop(x, w, p, sp_)
        np.testing.assert_allclose(x_dot, hx, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(y, hy, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(z, hz, rtol=1e-10, atol=1e-10)


def test_static_loads_are_the_models() -> None:
    """With h = 0 the derived loads are ssmr_codegen.model's static split (m -> m_plant)."""
    loads = sm.normal_loads().xreplace({sm.h: 0})
    static = [n.xreplace({mdl.m: mdl.m_plant}) for n in mdl.wheel_loads()]
    assert all(sp.simplify(x - y) == 0 for x, y in zip(loads, static, strict=True))


@pytest.mark.parametrize("tyre", sm.TYRES)
def test_friction_only_dissipates_and_respects_the_ellipse(tyre: sm.TyreKind) -> None:
    rng = np.random.default_rng(5)
    sx, sy = rng.normal(0, 0.5, 2000), rng.normal(0, 0.5, 2000)
    fx, fy = hand.slip_friction(sx, sy, 1.0, 0.35, 0.05, tyre)
    assert np.all(fx * sx + fy * sy <= 0)
    assert np.all((fx / 1.0) ** 2 + (fy / 0.35) ** 2 <= 1 + 1e-12)
    f = sp.lambdify([*sm.STATE], list(sm.force_per_load(tyre)[0, :].xreplace(
        {sm.a: 0.5, sm.c: 0.3, sm.r: 0.2, sm.mu_t: 1.0, sm.mu_l: 0.35, sm.v_s: 0.05})),
        "numpy")  # fmt: skip
    # wheel 1 at (-a, c) with omega = 0: slip (v_x - r spin_1, v_y)
    got = f(0.3, 0.1, 0.0, 1.0, 0, 0, 0)
    want = hand.slip_friction(0.3 - 0.2, 0.1, 1.0, 0.35, 0.05, tyre)
    np.testing.assert_allclose(got, want, rtol=1e-12)


# --- the verdict --------------------------------------------------------------------------------
def _verdict() -> dict[str, str]:
    entry: dict[str, str] = json.loads((REPO / "derivations" / "verdicts.json").read_text())[
        "x_icr0.force_balance"
    ]
    return entry


def test_verdict_on_x_icr0_is_recorded() -> None:
    v = _verdict()
    assert v["verdict"] == "differs"
    assert float(v["x_icr_sign_m"]) == pytest.approx(0.37)  # b: the front axle sticks
    assert float(v["printed_x_icr0_m"]) == -0.18
    assert 0.3 < float(v["x_icr_tanh_m"].split()[0]) < 0.37
    assert "x_icr0.force_balance" in (REPO / "derivations" / "model.md").read_text()


def test_steady_circling_matches_the_verdict() -> None:
    """The compiled plant, driven to steady circling at the paper's (0.5 m/s, 0.2 rad/s) by a
    speed loop, has the X_ICR the verdict solved from the derived equations."""
    c = slip.steady_circling(_setup(), 0.5, 0.2, lib=lib())
    assert c.converged
    assert c.v == pytest.approx(0.5, abs=1e-9) and c.omega == pytest.approx(0.2, abs=1e-9)
    want = float(_verdict()["x_icr_slip_ellipse_m"].split()[0])
    assert c.x_icr == pytest.approx(want, abs=1e-4)
    # ahead of the centre of mass, behind the front axle, far from the printed -0.18
    assert 0.0 < c.x_icr < 0.37
    # the front wheels slide sideways much less than the rear ones
    assert np.abs(c.slip_y[[1, 2]]).max() < 0.5 * np.abs(c.slip_y[[0, 3]]).min()


def test_x_icr_tends_to_the_sign_verdict_as_the_regularisation_shrinks() -> None:
    v = _verdict()
    by_width = dict(
        (float(k.split()[0]), float(x)) for k, x in
        (part.split(": ") for part in v["x_icr_slip_ellipse_by_slip_velocity_m"].split(", "))
    )  # fmt: skip
    widths = sorted(by_width)
    values = [by_width[w] for w in widths]
    assert values == sorted(values, reverse=True)  # narrower -> further forward
    assert 0.37 - values[0] < 0.05


def test_torque_step_symmetric_goes_straight_and_asymmetric_turns() -> None:
    st = _setup()
    straight = slip.torque_step(st, 30.0, 30.0, T=2.0, lib=lib())
    assert np.abs(straight.column("omega")).max() < 1e-12
    assert np.abs(straight.column("v_y")).max() < 1e-12
    assert straight.column("v_x")[-1] > 0.5
    turn = slip.torque_step(st, 10.0, 60.0, T=3.0, lib=lib())
    assert turn.column("omega")[-1] > 0.05
    assert turn.column("x_icr_emergent")[-1] > 0.0


# --- the closed loop and the command ---------------------------------------------------------
def test_paper_law_on_the_slip_plant_from_the_reference() -> None:
    """From a start on the reference, at rest: the com loop does not settle (the issue's
    sustained yaw oscillation), and X_ICR emerges ahead of the CoM."""
    s = config.load("paper", [*SLIP, "initial.q=[0, 0, 0]", "simulation.T=20"])
    r = engine.simulate(s, lib())
    assert r.plant is not None and r.plant.shape == (
        r.t.size,
        len(decl.DECLARATION.signal_names),
    )
    late = r.t >= 10
    err = np.hypot(r.signal("e_x"), r.signal("e_y"))
    assert np.sqrt(np.mean(err[late] ** 2)) > 0.05
    assert np.median(r.signal("x_icr_emergent")[late]) > 0.1
    loads = np.stack([r.signal(f"N_{i}") for i in range(1, 5)], axis=1)
    np.testing.assert_allclose(loads.sum(axis=1), 116.0 * 9.81, rtol=1e-12)


def test_simulate_command_writes_the_slip_series(tmp_path: Path) -> None:
    out = tmp_path / "run"
    rc = main(["--config", "paper", "--set", 'plant.model="slip"', "--set", "initial.q=[0,0,0]",
               "--set", "simulation.T=1", "--no-plots", "--out", str(out)])  # fmt: skip
    assert rc == 0
    header = (out / "timeseries.csv").open().readline().strip().split(",")
    for name in ("N_1", "slip_x1", "slip_y4", "x_icr_emergent", "v_y", "spin_3"):
        assert name in header
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scenario"]["plant"]["model"] == "slip"


@pytest.mark.parametrize(
    ("override", "words"),
    [
        ("plant.com_height=-1", "plant.com_height = -1.0: must lie in [0, 10] (m)"),
        ('plant.tyre="magic"', "must be one of ellipse, pacejka"),
        ('plant.model="rigid"', "must be one of constrained, slip"),
        ("plant.slip_velocity=0.001", "simulation.dt = 0.001: must be <="),
        ("plant.wheel_inertia=0", "must lie in [1e-06, 100]"),
    ],
)
def test_bad_slip_input_is_one_line(
    override: str, words: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    extra = [] if "model" in override else ["--set", 'plant.model="slip"']
    rc = main(["--config", "paper", *extra, "--set", override, "--no-plots",
               "--out", str(tmp_path / "x")])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and words in err, err
    assert not (tmp_path / "x").exists()


def test_slip_keys_need_the_slip_plant() -> None:
    with pytest.raises(
        config.ConfigError, match=re.escape('plant.mu_traction = 2.0: needs plant.model = "slip"')
    ):
        config.load("paper", ["plant.mu_traction=2"])
    with pytest.raises(config.ConfigError, match="continuous mode only"):
        config.load("paper_sampled", SLIP)


def test_the_constrained_plant_is_untouched() -> None:
    """The default plant packs the same p and runs no slip code."""
    s = config.load("paper")
    assert s.plant.model == "constrained" and s.plant.wheel_inertia is None
    assert len(s.params()) == len(layout.PARAMS)
    r = engine.simulate(config.load("paper", ["simulation.T=0.5"]), lib())
    assert r.plant is None


def test_fast_variant_closed_loop_matches_the_hand_closed_loop() -> None:
    """The paper scenario's options are the fast variant's: its slip closed loop (the fast
    controller) agrees with the hand formulas, and a run with it with the generic one."""
    s = config.load("paper", SLIP)
    p, ps = s.params(), slip.slip_params(s)
    assert build.select_variant(p) == "fast"
    f = lib().function("slip_closed_loop_ellipse_fast")
    sp_ = dict(mu_t=1.0, h=0.0, J=s.plant.wheel_inertia, v_s=0.05, drive="side")
    rng = np.random.default_rng(12)
    for _ in range(10):
        x = slip.initial_state(s) + rng.normal(0.0, 0.3, slip.NX)
        w = np.array([0.15, 0.35, -0.18, 0.0, 1.0, -2.0, 0.5, 0.2, 0.0, 0.0])
        x_dot, y, z = (a.copy() for a in f(x, w, p, ps))
        hx, hy, hz = hand.slip_closed_loop(x, w, p, sp_)
        np.testing.assert_allclose(x_dot, hx, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(y, hy, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(z, hz, rtol=1e-10, atol=1e-10)
    short = config.load("paper", [*SLIP, "initial.q=[0, 0, 0]", "simulation.T=2"])
    fast = engine.simulate(short, lib())
    generic = engine.simulate(short, lib(), variant="generic")
    assert np.abs(fast.x - generic.x).max() < 1e-9


def test_on_plant_shows_the_paper_law_and_the_corrected_design(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    from ssmr_codegen import on_plant

    out = tmp_path / "runs.json"
    assert on_plant.main(["--T", "6", "--json", str(out)]) == 0
    rows = {(r["scenario"], r["start"]): r for r in json.loads(out.read_text())}
    assert len(rows) == 4
    paper = rows[("paper", "paper")]
    # the law asks for far more than a side transmits at t = 0 (about -2000 / +400 N m)
    assert abs(paper["tau_at_start_Nm"][0]) > 10 * paper["side_traction_limit_Nm"]
    assert paper["side_traction_limit_Nm"] == pytest.approx(116 * 9.81 / 2 * 0.2)
    assert paper["stopped_at_s"] is not None  # diverges
    assert "paper" in capsys.readouterr().out


@pytest.mark.parametrize("law", BASELINES)
@pytest.mark.parametrize("tyre", sm.TYRES)
def test_every_baselines_slip_closed_loop_matches_the_hand_closed_loop(law: str, tyre: str) -> None:
    """Each baseline's closed loop on the slip plant (generated from its declaration through
    the shared wiring): its controller on the measured (q, [v_x, omega]), the slip plant,
    S_dot along the true motion with v_y; random states exercise every sub-vector."""
    s = config.load("corrected", [*SLIP, f'controller.type="{law}"', f'plant.tyre="{tyre}"',
                                  "plant.com_height=0.3", "plant.rolling=0.1"])  # fmt: skip
    p, ps = s.law_params(), slip.slip_params(s)
    assert len(p) > len(layout.PARAMS)  # the law's own gains follow the default's p
    f = lib().function(f"slip_closed_loop_{tyre}_{law}")
    sp_ = dict(mu_t=1.0, rolling=0.1, h=0.3, J=s.plant.wheel_inertia, v_s=0.05, drive="side")
    rng = np.random.default_rng(13)
    for _ in range(10):
        x = slip.initial_state(s) + rng.normal(0.0, 0.3, slip.NX)
        w = np.array([0.15, 0.35, -0.18, 0.0, *rng.normal(0, 3, 2), 0.5, 0.2, 0.01, -0.02])
        x_dot, y, z = (a.copy() for a in f(x, w, p, ps))
        hx, hy, hz = hand.baseline_slip_closed_loop(law, x, w, p, sp_, tyre)
        np.testing.assert_allclose(x_dot, hx, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(y, hy, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(z, hz, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("name", PRESETS)
def test_every_law_runs_on_the_slip_plant(name: str) -> None:
    """Every law and preset runs in continuous mode on the slip plant, through its own
    closed loop (a baseline's: slip_loop_<tyre>_<law>), and records the plant's rows."""
    s = config.load("paper", [*SLIP, *preset_overrides(name), "initial.q=[0, 0, 0]",
                              "initial.eta=[0, 0]", "simulation.T=3"])  # fmt: skip
    kept: list[engine.Block] = []
    info = engine.run(s, lib(), kept.append)
    law = s.controller.type
    assert info.variant.startswith("slip_ellipse") and info.variant.endswith(
        f"_{law}" if law in BASELINES else ("", "_fast")
    )
    assert all(b.plant is not None and b.plant.shape[1] == len(slip.COLUMNS) for b in kept)
    assert np.isfinite(info.final_state).all() and info.n_steps == s.n_steps
