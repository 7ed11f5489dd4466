"""python -m ssmr_codegen.mcap_export: a finished run as MCAP, for Foxglove and the ROS 2 tools.

Reads the time series of a results folder (timeseries.csv, written by `simulate` with
[output] series = "csv" or "both") and writes a rosbag2 folder with MCAP storage:
/ssmr/odom and /ssmr/reference (nav_msgs/msg/Odometry: the robot and the reference pose),
/ssmr/effort (sensor_msgs/msg/JointState: the left and right torque as effort, N m).
Needs the rosbags package: pip install 'ssmr-codegen[ros]'.

Exit status: 0 written, 2 bad input (nothing written).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from ssmr_codegen import cli

COLUMNS = (
    "t",
    "X",
    "Y",
    "theta",
    "v",
    "omega",
    "X_ref",
    "Y_ref",
    "theta_ref",
    "tau_left",
    "tau_right",
)


def main(argv: list[str] | None = None) -> int:
    ap = cli.Parser(
        prog="python -m ssmr_codegen.mcap_export",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("results", help="a results folder of simulate")
    ap.add_argument("--out", help="the rosbag2 folder to create (default RESULTS/run_mcap)")
    ap.add_argument("--every", type=int, default=1, help="write every k-th sample (default 1)")
    args = ap.parse_args(argv)
    if args.every < 1:
        cli.error(f"--every {args.every}: must be a whole number >= 1")
        return cli.EXIT_CONFIG
    from ssmr_codegen.runtime import rosbag

    if rosbag._rosbags() is None:
        cli.error(f"writing MCAP needs {rosbag.INSTALL}")
        return cli.EXIT_CONFIG
    src = Path(args.results) / "timeseries.csv"
    out = Path(args.out) if args.out else Path(args.results) / "run_mcap"
    if out.exists():
        cli.error(f"--out {out}: exists already; choose another folder or remove it")
        return cli.EXIT_CONFIG
    try:
        with open(src, encoding="utf-8") as f:
            header = f.readline().strip().split(",")
        missing = [c for c in COLUMNS if c not in header]
        if missing:
            cli.error(f"{src}: columns {', '.join(missing)} missing; is it a results folder?")
            return cli.EXIT_CONFIG
        data = np.loadtxt(src, delimiter=",", skiprows=1, ndmin=2)
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        cli.error(f'{src}: cannot be read ({exc}); run simulate with [output] series = "csv"')
        return cli.EXIT_CONFIG
    col = {c: data[:: args.every, header.index(c)] for c in COLUMNS}
    tmp = Path(tempfile.mkdtemp(prefix=".mcap-", dir=out.parent if out.parent.exists() else None))
    try:
        staged = tmp / out.name
        rosbag.write_run(
            staged,
            col["t"],
            np.c_[col["X"], col["Y"], col["theta"], col["v"], col["omega"]],
            np.c_[col["X_ref"], col["Y_ref"], col["theta_ref"]],
            np.c_[col["tau_left"], col["tau_right"]],
        )
        out.parent.mkdir(parents=True, exist_ok=True)
        staged.rename(out)  # appears whole
    except OSError as exc:
        cli.error(f"--out {out}: cannot write there ({exc.strerror or exc})")
        return cli.EXIT_CONFIG
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"wrote {out} ({len(col['t'])} poses per topic)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
