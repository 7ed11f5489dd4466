"""ROS 2 logs without ROS: a reference from an MCAP file or a rosbag2 folder, a run as MCAP.

Reading and writing use ``rosbags`` (pure Python, no ROS install), an optional extra:
``pip install 'ssmr-codegen[ros]'``. Supported topics: ``nav_msgs/msg/Path`` (its last
message: a planner's latest plan; poses timed by their header stamps), and
``geometry_msgs/msg/PoseStamped`` or ``nav_msgs/msg/Odometry`` (one pose per message, timed
by the header stamp, or by the log time where the stamp is zero). The heading is the yaw of
the orientation quaternion (wrapped; unwrapped before the fit). Times are taken relative to
the first pose.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from ssmr_codegen.runtime.schema import ConfigError

SUPPORTED = ("nav_msgs/msg/Path", "geometry_msgs/msg/PoseStamped", "nav_msgs/msg/Odometry")
INSTALL = "pip install 'ssmr-codegen[ros]' (the rosbags package)"


def _rosbags() -> Any:
    try:
        import rosbags.highlevel
        import rosbags.typesys
    except ImportError:
        return None
    return rosbags


def yaw(qx: float, qy: float, qz: float, qw: float) -> float:
    """Heading (rad, in (-pi, pi]) of an orientation quaternion."""
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def _stamp(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _pose_row(t_ns: int, pose: Any) -> tuple[int, float, float, float]:
    p, o = pose.position, pose.orientation
    return t_ns, float(p.x), float(p.y), yaw(o.x, o.y, o.z, o.w)


def read_poses(path: Path, topic: str, shown: str) -> dict[str, np.ndarray]:
    """Timed poses t (s), X, Y (m), theta (rad) of ``topic`` in the bag or MCAP ``path``."""
    rb = _rosbags()
    if rb is None:
        raise ConfigError(
            shown, "reference.file", str(path), f"reading a ROS 2 log needs {INSTALL}"
        )
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.typesys import Stores, get_typestore

    if not topic:
        raise ConfigError(
            shown, "reference.topic", "(missing)", "a ROS 2 log needs the topic of the reference"
        )
    if not path.exists():
        raise ConfigError(shown, "reference.file", str(path), "no such file or folder")
    rows: list[tuple[int, float, float, float]] = []
    try:
        with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
            conns = [c for c in reader.connections if c.topic == topic]
            if not conns:
                have = ", ".join(sorted(f"{c.topic} ({c.msgtype})" for c in reader.connections))
                raise ConfigError(
                    str(path),
                    "reference.topic",
                    topic,
                    f"not in the log; it holds {have or 'no topics'}",
                )
            kind = conns[0].msgtype
            if kind not in SUPPORTED:
                raise ConfigError(
                    str(path),
                    "reference.topic",
                    topic,
                    f"has type {kind}, which is not supported; supported: " + ", ".join(SUPPORTED),
                )
            last_path: Any = None
            for conn, t_log, raw in reader.messages(connections=conns):
                msg: Any = reader.deserialize(raw, conn.msgtype)
                if kind == "nav_msgs/msg/Path":
                    last_path = msg
                    continue
                t_ns = _stamp(msg.header) or int(t_log)
                pose = msg.pose.pose if kind == "nav_msgs/msg/Odometry" else msg.pose
                rows.append(_pose_row(t_ns, pose))
            if last_path is not None:
                rows = [_pose_row(_stamp(ps.header), ps.pose) for ps in last_path.poses]
                if len(rows) > 1 and all(r[0] == rows[0][0] for r in rows):
                    raise ConfigError(
                        str(path),
                        "reference.topic",
                        topic,
                        "the poses of the Path carry no time stamps; give them "
                        'stamps, or list the points as kind = "waypoints"',
                    )
    except ConfigError:
        raise
    except (AnyReaderError, OSError, ValueError, KeyError, AssertionError, EOFError) as exc:
        raise ConfigError(
            shown,
            "reference.file",
            str(path),
            f"cannot be read as a ROS 2 bag or MCAP file ({type(exc).__name__}: {str(exc)[:100]})",
        ) from None
    except Exception as exc:  # the readers raise their own error types on corrupt input
        raise ConfigError(
            shown,
            "reference.file",
            str(path),
            f"cannot be read as a ROS 2 bag or MCAP file ({type(exc).__name__})",
        ) from None
    if not rows:
        raise ConfigError(str(path), "reference.topic", topic, "holds no poses")
    t = np.array([r[0] for r in rows], dtype=np.int64)
    for i in range(1, len(t)):
        if not t[i] > t[i - 1]:
            raise ConfigError(
                str(path),
                f"{topic} pose {i + 1}",
                f"t = {t[i] * 1e-9:.9f} s",
                f"times must increase strictly (the pose before has t = {t[i - 1] * 1e-9:.9f} s)",
            )
    data = np.array([r[1:] for r in rows])
    bad = ~(np.abs(data[:, :2]) <= 1e3)
    if bad.any():
        i = int(np.argwhere(bad)[0][0])
        raise ConfigError(
            str(path),
            f"{topic} pose {i + 1}",
            list(data[i]),
            "position must be finite and within 1000 m of the origin",
        )
    if not np.isfinite(data).all():
        i = int(np.argwhere(~np.isfinite(data))[0][0])
        raise ConfigError(
            str(path), f"{topic} pose {i + 1}", list(data[i]), "orientation is not finite"
        )
    return {"t": (t - t[0]) * 1e-9, "X": data[:, 0], "Y": data[:, 1], "theta": data[:, 2]}


def _quat(theta: float) -> tuple[float, float, float, float]:
    return 0.0, 0.0, math.sin(theta / 2), math.cos(theta / 2)


def write_run(
    out: Path,
    t: np.ndarray,
    robot: np.ndarray,
    reference: np.ndarray,
    tau: np.ndarray,
    frame: str = "odom",
) -> None:
    """Write a run as a rosbag2 folder with MCAP storage, which Foxglove and ros2 bag open.

    t (n,) s; robot (n, 5) = X, Y, theta, v, omega; reference (n, 3) = X_ref, Y_ref,
    theta_ref; tau (n, 2) = left, right torque (N m). Topics: /ssmr/odom and
    /ssmr/reference (nav_msgs/msg/Odometry), /ssmr/effort (sensor_msgs/msg/JointState,
    effort of the left and right sides).
    """
    if _rosbags() is None:
        raise RuntimeError(f"writing MCAP needs {INSTALL}")
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    M = ts.types
    Time, Header = M["builtin_interfaces/msg/Time"], M["std_msgs/msg/Header"]
    Point, Quat = M["geometry_msgs/msg/Point"], M["geometry_msgs/msg/Quaternion"]
    Pose, PoseCov = M["geometry_msgs/msg/Pose"], M["geometry_msgs/msg/PoseWithCovariance"]
    Twist, TwistCov = M["geometry_msgs/msg/Twist"], M["geometry_msgs/msg/TwistWithCovariance"]
    Vector3, Odometry = M["geometry_msgs/msg/Vector3"], M["nav_msgs/msg/Odometry"]
    JointState = M["sensor_msgs/msg/JointState"]
    zero36 = np.zeros(36)

    def odom(t_ns: int, x: float, y: float, th: float, v: float, w: float, child: str) -> Any:
        header = Header(stamp=Time(sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id=frame)
        qx, qy, qz, qw = _quat(th)
        pose = PoseCov(
            pose=Pose(position=Point(x=x, y=y, z=0.0), orientation=Quat(x=qx, y=qy, z=qz, w=qw)),
            covariance=zero36,
        )
        twist = TwistCov(
            twist=Twist(linear=Vector3(x=v, y=0.0, z=0.0), angular=Vector3(x=0.0, y=0.0, z=w)),
            covariance=zero36,
        )
        return Odometry(header=header, child_frame_id=child, pose=pose, twist=twist)

    with Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c_odom = w.add_connection("/ssmr/odom", Odometry.__msgtype__, typestore=ts)
        c_ref = w.add_connection("/ssmr/reference", Odometry.__msgtype__, typestore=ts)
        c_eff = w.add_connection("/ssmr/effort", JointState.__msgtype__, typestore=ts)
        for k in range(len(t)):
            t_ns = round(float(t[k]) * 1e9)
            X, Y, th, v, om = (float(a) for a in robot[k])
            w.write(
                c_odom,
                t_ns,
                ts.serialize_cdr(odom(t_ns, X, Y, th, v, om, "base_link"), Odometry.__msgtype__),
            )
            Xr, Yr, thr = (float(a) for a in reference[k])
            w.write(
                c_ref,
                t_ns,
                ts.serialize_cdr(
                    odom(t_ns, Xr, Yr, thr, 0.0, 0.0, "reference"), Odometry.__msgtype__
                ),
            )
            header = Header(stamp=Time(sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id=frame)
            js = JointState(
                header=header,
                name=["left", "right"],
                position=np.zeros(2),
                velocity=np.zeros(2),
                effort=np.asarray(tau[k], dtype=float),
            )
            w.write(c_eff, t_ns, ts.serialize_cdr(js, JointState.__msgtype__))
