"""Reference kinds path, table, waypoints and ROS 2 logs: the signals they give, the pose the
loop integrates from them, the limits, and one-line errors for bad reference files."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from ssmr_codegen import layout
from ssmr_codegen.montecarlo import main as mc_main
from ssmr_codegen.runtime import config, expr, jet, rosbag
from ssmr_codegen.simulate import main as simulate_main

ROW = {n: layout.EXOGENOUS.index(n) for n in ("v_ref", "omega_ref", "v_ref_dot", "omega_ref_dot")}


def write(tmp_path: Path, text: str, name: str = "s.toml") -> str:
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def integrate_reference(s: config.Scenario) -> tuple[np.ndarray, np.ndarray]:
    """RK4 of the unicycle reference from q_ref0 with the exogenous signals at the RK4 stage
    times, as the generated loop integrates it: times (N+1,), poses (N+1, 3)."""
    W = config.rk4_exogenous(s)
    h, n = s.simulation.dt, s.n_steps
    v, w = W[ROW["v_ref"]].reshape(n, 3), W[ROW["omega_ref"]].reshape(n, 3)
    q = np.empty((n + 1, 3))
    q[0] = s.reference.q_ref0

    def f(q: np.ndarray, v: float, w: float) -> np.ndarray:
        return np.array([v * math.cos(q[2]), v * math.sin(q[2]), w])

    for k in range(n):
        k1 = f(q[k], v[k, 0], w[k, 0])
        k2 = f(q[k] + h / 2 * k1, v[k, 1], w[k, 1])
        k3 = f(q[k] + h / 2 * k2, v[k, 1], w[k, 1])
        k4 = f(q[k] + h * k3, v[k, 2], w[k, 2])
        q[k + 1] = q[k] + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return np.arange(n + 1) * h, q


def wrap(a: np.ndarray) -> np.ndarray:
    return np.angle(np.exp(1j * a))


# --- derivatives ------------------------------------------------------------------------------


def test_jet_derivatives_are_exact() -> None:
    t = np.linspace(0.1, 3.0, 7)
    d = jet.derivatives(expr.parse("t**3 * sin(2*t) + exp(-t) / (1 + t**2)"), t)
    # closed forms of f = t^3 sin 2t and g = e^-t / (1 + t^2), by hand
    s, c = np.sin(2 * t), np.cos(2 * t)
    f = [
        t**3 * s,
        3 * t**2 * s + 2 * t**3 * c,
        6 * t * s + 12 * t**2 * c - 4 * t**3 * s,
        6 * s + 36 * t * c - 36 * t**2 * s - 8 * t**3 * c,
    ]
    u, p = np.exp(-t), 1 + t**2
    g0 = u / p
    g1 = -u / p - 2 * t * u / p**2
    # g'' and g''' by central differences of the exact g' (checks the recurrences only)
    eps = 1e-5

    def g1f(x: np.ndarray) -> np.ndarray:
        return -np.exp(-x) / (1 + x**2) - 2 * x * np.exp(-x) / (1 + x**2) ** 2

    g2 = (g1f(t + eps) - g1f(t - eps)) / (2 * eps)
    g3 = (g1f(t + eps) - 2 * g1f(t) + g1f(t - eps)) / eps**2
    want = [f[0] + g0, f[1] + g1, f[2] + g2, f[3] + g3]
    for k, tol in enumerate((1e-13, 1e-12, 1e-8, 1e-4)):
        np.testing.assert_allclose(d[k], want[k], rtol=0, atol=tol * 10)
    # the first derivative agrees with the forward mode of expr
    np.testing.assert_allclose(d[1], expr.parse("t**3 * sin(2*t) + exp(-t) / (1 + t**2)")(t).der)


# --- path -------------------------------------------------------------------------------------


def test_figure_eight_signals_match_closed_form() -> None:
    s = config.load("figure_eight")
    t = np.linspace(0, 40, 801)
    W = config.exogenous(s, t)
    a = 2 * math.pi / 40
    x1, y1 = 2 * a * np.cos(a * t), 2 * a * np.cos(2 * a * t)
    x2, y2 = -2 * a**2 * np.sin(a * t), -4 * a**2 * np.sin(2 * a * t)
    speed = np.hypot(x1, y1)
    np.testing.assert_allclose(W[ROW["v_ref"]], speed, rtol=1e-13)
    np.testing.assert_allclose(W[ROW["omega_ref"]], (x1 * y2 - y1 * x2) / speed**2, atol=1e-13)
    np.testing.assert_allclose(W[ROW["v_ref_dot"]], (x1 * x2 + y1 * y2) / speed, atol=1e-13)
    assert s.reference.q_ref0 == pytest.approx((0.0, 0.0, math.pi / 4), abs=1e-15)
    # omega_ref_dot against a central difference of omega_ref
    eps = 1e-4
    wp, wm = (config.exogenous(s, t + d)[ROW["omega_ref"]] for d in (eps, -eps))
    np.testing.assert_allclose(W[ROW["omega_ref_dot"]], (wp - wm) / (2 * eps), atol=1e-7)


@pytest.mark.parametrize("name", ["figure_eight", "lane_change", "recorded_drive"])
def test_integrated_reference_follows_the_path(name: str) -> None:
    s = config.load(name, ["simulation.dt=0.01"])
    t, q = integrate_reference(s)
    want = s.trajectory.evaluate(t)
    assert np.abs(q[:, 0] - want[0]).max() < 1e-8
    assert np.abs(q[:, 1] - want[1]).max() < 1e-8
    assert np.abs(wrap(q[:, 2] - want[2])).max() < 1e-8


def test_explicit_heading_allows_a_stop(tmp_path: Path) -> None:
    # drives 1 m along x and stops at t = 1 (speed 0 there): refused without a heading
    path = 'X_ref = "t*t*(3 - 2*t) if t < 1 else 1.0"\nY_ref = "0"\n'
    text = f'base = "paper"\n[reference]\nkind = "path"\n{path}[simulation]\nT = 2.0\n'
    with pytest.raises(config.ConfigError, match=r"speed falls to 0 m/s at t = 0 s"):
        config.load(write(tmp_path, text))
    s = config.load(write(tmp_path, text.replace("Y_ref", 'theta_ref = "0"\nY_ref')))
    _t, q = integrate_reference(s)
    assert q[-1, 0] == pytest.approx(1.0, abs=1e-9) and abs(q[-1, 1]) < 1e-12


def test_doubling_back_without_heading_is_refused_with_the_time(tmp_path: Path) -> None:
    text = 'base = "paper"\n[reference]\nkind = "path"\nX_ref = "sin(t)"\nY_ref = "0.0"\n'
    with pytest.raises(config.ConfigError) as err:
        config.load(write(tmp_path, text), ["simulation.T=3", "simulation.dt=0.0005"])
    msg = str(err.value)
    assert "reference.X_ref" in msg and "doubles back" in msg
    t_at = float(msg.split("at t = ")[1].split(" s")[0])
    assert abs(t_at - math.pi / 2) < 1e-3
    bad = text + 'theta_ref = "0.3"\n'  # a heading that is not tangent
    with pytest.raises(config.ConfigError, match="not tangent"):
        config.load(write(tmp_path, bad), ["simulation.T=3"])


# --- waypoints --------------------------------------------------------------------------------


def test_waypoints_pass_the_points_within_the_limits() -> None:
    s = config.load("lane_change")
    t = np.linspace(0, s.simulation.T, 30001)
    W = config.exogenous(s, t)
    r = s.reference
    assert np.abs(W[ROW["v_ref"]]).max() <= r.v_max * (1 + 1e-12)
    assert np.abs(W[ROW["v_ref_dot"]]).max() <= r.a_max * (1 + 1e-9)
    assert np.abs(W[ROW["omega_ref"]]).max() <= r.omega_max
    sig = s.trajectory.evaluate(t)
    for p in r.waypoints:
        assert np.hypot(sig[0] - p[0], sig[1] - p[1]).min() < 2e-3  # sampled every 1 ms
    arrival = s.trajectory.info["arrival_s"]
    after = t > arrival
    assert after.any() and np.all(W[ROW["v_ref"]][after] == 0)
    assert sig[0, -1] == pytest.approx(12.0, abs=1e-9) and sig[1, -1] == pytest.approx(1.5)
    # starts at rest, and every signal is continuous (no jump above the slope times the step)
    assert W[ROW["v_ref"]][0] == 0
    for row in ROW.values():
        assert np.abs(np.diff(W[row])).max() < 1e-3


def test_infeasible_reference_names_the_time_and_quantity(tmp_path: Path) -> None:
    with pytest.raises(config.ConfigError) as err:
        config.load("figure_eight", ["reference.v_max=0.4"])
    assert "reference.v_max" in str(err.value) and "speed |v_ref| = 0.4" in str(err.value)
    assert "at t = " in str(err.value)
    with pytest.raises(config.ConfigError, match=r"yaw rate \|omega_ref\| = 0.2 rad/s at t = 0 s"):
        config.load("paper", ["reference.omega_max=0.1"])
    with pytest.raises(config.ConfigError, match="alpha_max"):
        config.load("figure_eight", ["reference.alpha_max=0.1"])


# --- table ------------------------------------------------------------------------------------


def test_recorded_drive_recovers_the_known_curve() -> None:
    s = config.load("recorded_drive")
    t = np.linspace(0, 40, 4001)
    sig = s.trajectory.evaluate(t)
    dist = np.hypot(sig[0] - 0.4 * t, sig[1] - 1.5 * np.sin(2 * np.pi * t / 30))
    inner = (t > 2) & (t < 38)  # away from the ends, where a smoothing spline is loosest
    assert dist[inner].max() < 0.01 and dist.max() < 0.03
    true_v = np.hypot(0.4, 1.5 * 2 * np.pi / 30 * np.cos(2 * np.pi * t / 30))
    assert np.abs(sig[3] - true_v)[inner].max() < 0.02
    info = config.as_dict(s)["reference"]["resolved"]
    # 1 cm of noise on each axis: the residual of a good fit is close to sqrt(2) cm
    assert 0.012 < info["fit_residual_rms_m"] < 0.016
    assert info["rows"] == 401 and info["file"] == "recorded_drive.csv"


def test_unicycle_is_unchanged() -> None:
    s = config.load("paper_sin")
    assert s.trajectory is None
    assert set(config.as_dict(s)["reference"]) == {"v_ref", "omega_ref", "q_ref0"}
    t = config.sample_times(s, 0, 50)
    W = config.exogenous(s, t)
    assert np.array_equal(W[ROW["v_ref"]], np.full(t.shape, 0.5))
    assert np.array_equal(W[ROW["omega_ref"]], np.full(t.shape, 0.2))


def csv_scenario(tmp_path: Path, body: str, T: float = 1.0) -> str:
    (tmp_path / "poses.csv").write_text(body)
    return write(
        tmp_path,
        f'base = "paper"\n[reference]\nkind = "table"\nfile = "poses.csv"\n[simulation]\nT = {T}\n',
    )


def rows(n: int, f: float = 0.25) -> str:
    return "".join(f"{k * f:g},{k * f * 0.5:g},{0.1 * k * f:g}\n" for k in range(n))


@pytest.mark.parametrize(
    ("body", "where", "what"),
    [
        ("t,X,Y\n" + rows(3) + "0.4,0.2,0.04\n" + rows(12)[40:], "row 5, t", "increase strictly"),
        ("t,X,Y\n0,0,0\n0,0.1,0\n" + rows(10), "row 3, t", "increase strictly"),
        ("t,X,Y\n" + rows(4) + "1.0,nan,0.1\n" + rows(3), "row 6, X", "finite"),
        ("t,X,Y\n" + rows(4) + "1.0,abc,0.1\n", "row 6, X", "must be a number"),
        ("t,X,Y\n" + rows(4), "(rows)", "too few poses"),
        ("t,X\n" + rows(10), "(header)", "no column 'Y'"),
        ("", "(header)", "empty"),
        ("t,X,Y\n" + "".join(f"{k * 0.25:g},0,0\n" for k in range(10)), "(rows)", "stops"),
    ],
)
def test_bad_table_gets_one_line_naming_file_and_row(
    tmp_path: Path, body: str, where: str, what: str, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = csv_scenario(tmp_path, body)
    with pytest.raises(config.ConfigError) as err:
        config.load(cfg)
    msg = str(err.value)
    assert msg.startswith(str(tmp_path / "poses.csv")) and where in msg and what in msg, msg
    # the command: exit 2, one line, nothing written
    out = tmp_path / "out"
    assert simulate_main(["--config", cfg, "--out", str(out), "--no-plots"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and where in lines[0]
    assert not out.exists()


def test_table_shorter_than_the_run_is_refused(tmp_path: Path) -> None:
    with pytest.raises(config.ConfigError, match=r"simulation.T = 5.0: the table .* covers 2.5 s"):
        config.load(csv_scenario(tmp_path, "t,X,Y\n" + rows(11), T=5.0))


# --- ROS 2 logs -------------------------------------------------------------------------------


def write_pose_bag(path: Path, storage: str, topic: str = "/plan_poses") -> np.ndarray:
    """A rosbag2 of geometry_msgs/PoseStamped on a circle of radius 2 (0.5 m/s), 20 Hz."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    M = ts.types
    t = np.arange(0, 12.0001, 0.05)
    th = 0.25 * t
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as w:
        c = w.add_connection(topic, "geometry_msgs/msg/PoseStamped", typestore=ts)
        other = w.add_connection("/chatter", "std_msgs/msg/String", typestore=ts)
        w.write(
            other, 1, ts.serialize_cdr(M["std_msgs/msg/String"](data="hi"), "std_msgs/msg/String")
        )
        for k, tk in enumerate(t):
            ns = 1_700_000_000_000_000_000 + round(tk * 1e9)
            stamp = M["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
            yaw = th[k] + math.pi / 2  # tangent, wrapped by the quaternion below
            msg = M["geometry_msgs/msg/PoseStamped"](
                header=M["std_msgs/msg/Header"](stamp=stamp, frame_id="map"),
                pose=M["geometry_msgs/msg/Pose"](
                    position=M["geometry_msgs/msg/Point"](
                        x=2 * math.cos(th[k]), y=2 * math.sin(th[k]), z=0.0
                    ),
                    orientation=M["geometry_msgs/msg/Quaternion"](
                        x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
                    ),
                ),
            )
            w.write(c, ns, ts.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped"))
    return t


def bag_scenario(tmp_path: Path, bag: Path, topic: str) -> str:
    return write(
        tmp_path,
        f'base = "paper"\n[reference]\nkind = "table"\nfile = "{bag}"\n'
        f'topic = "{topic}"\n[simulation]\nT = 10.0\n',
    )


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_reference_from_a_ros2_bag(tmp_path: Path, storage: str) -> None:
    bag = tmp_path / "bag"
    write_pose_bag(bag, storage)
    target = bag if storage == "sqlite3" else next(bag.glob("*.mcap"))  # folder, or bare .mcap
    s = config.load(bag_scenario(tmp_path, target, "/plan_poses"), ["simulation.dt=0.01"])
    assert s.reference.q_ref0 == pytest.approx((2.0, 0.0, math.pi / 2), abs=1e-9)
    W = config.exogenous(s, np.linspace(0, 10, 101))
    np.testing.assert_allclose(W[ROW["v_ref"]], 0.5, atol=1e-6)
    np.testing.assert_allclose(W[ROW["omega_ref"]], 0.25, atol=1e-6)
    t, q = integrate_reference(s)
    assert np.hypot(q[:, 0] - 2 * np.cos(0.25 * t), q[:, 1] - 2 * np.sin(0.25 * t)).max() < 1e-5


def test_bag_errors_are_one_line(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    write_pose_bag(bag, "mcap")
    with pytest.raises(
        config.ConfigError,
        match=r'reference.topic = "/odom": not in the log; '
        r"it holds /chatter \(std_msgs/msg/String\), /plan_poses",
    ):
        config.load(bag_scenario(tmp_path, bag, "/odom"))
    with pytest.raises(config.ConfigError, match="std_msgs/msg/String, which is not supported"):
        config.load(bag_scenario(tmp_path, bag, "/chatter"))
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 40)
    with pytest.raises(config.ConfigError, match="cannot be read as a ROS 2 bag or MCAP"):
        config.load(bag_scenario(tmp_path, junk, "/plan_poses"))


def test_run_written_as_mcap_reads_back(tmp_path: Path) -> None:
    from ssmr_codegen import mcap_export

    res = tmp_path / "res"
    cfg = ["--config", "lane_change", "--set", "simulation.T=2", "--no-plots"]
    assert simulate_main([*cfg, "--out", str(res)]) == 0
    out = tmp_path / "run"
    assert mcap_export.main([str(res), "--out", str(out), "--every", "10"]) == 0
    series = np.genfromtxt(res / "timeseries.csv", delimiter=",", names=True)[::10]
    for topic, cols in (
        ("/ssmr/odom", ("X", "Y", "theta")),
        ("/ssmr/reference", ("X_ref", "Y_ref", "theta_ref")),
    ):
        got = rosbag.read_poses(out, topic, "test")
        np.testing.assert_allclose(got["t"], series["t"] - series["t"][0], atol=1e-9)
        np.testing.assert_allclose(got["X"], series[cols[0]], atol=1e-12)
        np.testing.assert_allclose(got["Y"], series[cols[1]], atol=1e-12)
        np.testing.assert_allclose(wrap(got["theta"] - series[cols[2]]), 0, atol=1e-12)
    from rosbags.highlevel import AnyReader

    with AnyReader([out]) as r:
        conn = [c for c in r.connections if c.topic == "/ssmr/effort"]
        efforts = [r.deserialize(raw, c.msgtype).effort for c, _, raw in r.messages(conn)]
    np.testing.assert_allclose(np.array(efforts), np.c_[series["tau_left"], series["tau_right"]])
    assert mcap_export.main([str(res), "--out", str(out)]) == 2  # never overwrites


# --- torque feasibility -----------------------------------------------------------------------


def test_nominal_torque_is_what_the_loop_applies_once_converged(tmp_path: Path) -> None:
    from ssmr_codegen import build
    from ssmr_codegen.runtime import feasibility

    # before the first uncertainty step (t = 10 s) the plant is the nominal model: once the
    # errors have decayed the law applies the nominal torque of the reference
    res = tmp_path / "p"
    assert simulate_main(["--set", "simulation.T=9", "--out", str(res), "--no-plots"]) == 0
    d = np.genfromtxt(res / "timeseries.csv", delimiter=",", names=True)
    k = int(np.searchsorted(d["t"], 8.0))
    applied = [d["tau_left"][k - 200 : k + 200].mean(), d["tau_right"][k - 200 : k + 200].mean()]
    need = feasibility.nominal_torque(config.load("paper"), build.load(), np.array([8.0]))[0]
    np.testing.assert_allclose(need, applied, rtol=2e-3)


def test_torque_beyond_tau_max_is_said_before_the_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "o"
    args = [
        "--config",
        "paper_sampled",
        "--set",
        "actuator.tau_max=60",
        "--set",
        "simulation.T=0.5",
        "--out",
        str(out),
        "--no-plots",
    ]
    assert simulate_main(args) == 0  # the saturated run still runs, and says so
    err = capsys.readouterr().err.strip().splitlines()
    notes = [line for line in err if "infeasible" in line]
    assert len(notes) == 1 and "actuator.tau_max = 60.0: infeasible" in notes[0]
    assert "N m on the right side at t = " in notes[0]
    summary = json.loads((out / "summary.json").read_text())
    assert "saturat" in json.dumps(summary["run"]["sampled"])


def test_reference_keys_left_empty_are_unset(tmp_path: Path) -> None:
    """A study's standalone file writes every key; empty path keys mean none."""
    text = 'base = "paper"\n[reference]\nX_ref = ""\nY_ref = ""\ntheta_ref = ""\nfile = ""\n'
    s = config.load(write(tmp_path, text + "waypoints = []\n"))
    assert s.trajectory is None and s.reference.v_ref == "0.5"


def test_a_unicycle_schedule_is_sampled_only_on_a_unicycle_reference(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    study = tmp_path / "lane.toml"
    study.write_text(
        'base = "lane_change"\nname = "lane_mc"\n[montecarlo.parameters]\n'
        '"reference.v_ref" = { dist = "uniform", low = 0.3, high = 0.6 }\n'
    )
    code = mc_main(["--config", str(study), "--n", "2", "--workers", "0",
                            "--out", str(tmp_path / "m")])  # fmt: skip
    err = capsys.readouterr().err
    assert (
        code == 2 and 'needs [reference] kind = "unicycle"' in err and not (tmp_path / "m").exists()
    )
