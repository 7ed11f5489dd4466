"""Reference kinds beyond the unicycle schedules: a path, a table of timed poses, waypoints.

The generated code takes the reference as the exogenous signals v_ref, omega_ref, v_ref_dot,
omega_ref_dot and the start pose q_ref0 (layout.EXOGENOUS, layout.STATE); every kind here is
turned into those, so nothing is regenerated. The reference pose the loop integrates from
q_ref0 with these signals then follows the given path (up to the RK4 error).

- ``path``: X_ref(t), Y_ref(t) as expressions; exact derivatives up to the third
  (:mod:`ssmr_codegen.runtime.jet`). theta_ref = atan2(Y', X') unless an explicit heading
  expression is given; without one, a time where the speed falls below :data:`MIN_SPEED`
  (a stop, or a cusp where the path doubles back) is refused.
- ``table``: a CSV file of timed poses (t, X, Y, optional theta), fitted with a quintic
  smoothing spline (scipy.interpolate, C4): derivatives up to v_ref_dot and omega_ref_dot come
  from the spline, the fit residual is reported.
- ``waypoints``: points joined by a quintic interpolating spline (C4 in its chord-length
  parameter), driven at the highest constant speed that respects v_max and omega_max along the
  whole curve, with C2 speed ramps (quintic smootherstep) at the start and the end whose peak
  acceleration is a_max; the robot stops at the last point.

Formulas (X', X'', X''' time derivatives, s = |(X', Y')|):
  v = s, omega = (X' Y'' - Y' X'') / s^2, v_dot = (X' X'' + Y' Y'') / s,
  omega_dot = (X' Y''' - Y' X''') / s^2 - 2 (X' Y'' - Y' X'') (X' X'' + Y' Y'') / s^4.
With an explicit heading theta: v = X' cos theta + Y' sin theta, omega = theta',
v_dot = X'' cos theta + Y'' sin theta + theta' (-X' sin theta + Y' cos theta), omega_dot = theta''.
"""

from __future__ import annotations

import csv
import itertools
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ssmr_codegen.runtime import expr, jet
from ssmr_codegen.runtime.schema import ConfigError

#: m/s; below it the direction of travel, hence theta_ref, is undefined
MIN_SPEED = 1e-3
#: degree of the table's smoothing spline (quintic: omega_ref_dot continuous)
SPLINE_DEGREE = 5
#: m/s; an explicit heading must be tangent to the path (a unicycle cannot move sideways)
LATERAL_TOLERANCE = 1e-6
#: rows of the signals a trajectory evaluates
ROWS = ("X", "Y", "theta", "v", "omega", "v_dot", "omega_dot")

Signals = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Trajectory:
    """A resolved reference: q_ref0 and the signals at any times.

    ``evaluate(t)`` gives :data:`ROWS` at the times t (1-D), shape (7, len(t)). ``key`` is
    the scenario key blamed when a signal leaves its range; ``info`` goes to summary.json.
    """

    kind: str
    q0: tuple[float, float, float]
    key: str
    evaluate: Signals = field(compare=False, repr=False)
    info: dict[str, Any] = field(default_factory=dict, compare=False)
    #: ``table``: the file (or rosbag2 folder) it was read from, absolute; "" otherwise
    file: str = field(default="", compare=False)


def kinematics_from_derivatives(
    X: np.ndarray, Y: np.ndarray, heading: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(7, n) :data:`ROWS` and the speed across the heading (n,), from the derivatives
    X, Y (4, n) = value, 1st, 2nd, 3rd and, if given, heading (3, n) = theta, 1st, 2nd."""
    x1, x2, x3 = X[1], X[2], X[3]
    y1, y2, y3 = Y[1], Y[2], Y[3]
    with np.errstate(all="ignore"):
        if heading is None:
            sp2 = x1 * x1 + y1 * y1
            sp = np.sqrt(sp2)
            cross = x1 * y2 - y1 * x2
            dot = x1 * x2 + y1 * y2
            rows = [
                X[0],
                Y[0],
                np.arctan2(y1, x1),
                sp,
                cross / sp2,
                dot / sp,
                (x1 * y3 - y1 * x3) / sp2 - 2 * cross * dot / sp2**2,
            ]
            return np.vstack(rows), np.zeros_like(x1)
        th, th1, th2 = heading
        c, s = np.cos(th), np.sin(th)
        lateral = -x1 * s + y1 * c
        rows = [X[0], Y[0], th, x1 * c + y1 * s, th1, x2 * c + y2 * s + th1 * lateral, th2]
        return np.vstack(rows), lateral


def _refuse_stops(file: str, key: str, value: object, t: np.ndarray, speed: np.ndarray) -> None:
    slow = ~(np.abs(speed) >= MIN_SPEED)
    if slow.any():
        k = int(np.argmax(slow))
        raise ConfigError(
            file,
            key,
            value,
            f"the speed falls to {abs(speed[k]):.3g} m/s at t = {t[k]:.6g} s (the path stops "
            f"or doubles back), where the heading is undefined; give reference.theta_ref "
            f"or a theta column, or keep the speed above {MIN_SPEED:g} m/s",
        )


# --- path -------------------------------------------------------------------------------------


def path(file: str, X_ref: str, Y_ref: str, theta_ref: str) -> Trajectory:
    """The ``path`` kind: X_ref(t), Y_ref(t) (m) and optionally theta_ref(t) (rad)."""
    for key, src in (("reference.X_ref", X_ref), ("reference.Y_ref", Y_ref)):
        if not src:
            raise ConfigError(file, key, "(missing)", 'kind = "path" needs X_ref and Y_ref')
    sx, sy = expr.parse(X_ref), expr.parse(Y_ref)
    sth = expr.parse(theta_ref) if theta_ref else None

    def evaluate(t: np.ndarray) -> np.ndarray:
        X, Y = jet.derivatives(sx, t), jet.derivatives(sy, t)
        heading = None if sth is None else jet.derivatives(sth, t)[:3]
        rows, lateral = kinematics_from_derivatives(X, Y, heading)
        if heading is None:
            _refuse_stops(file, "reference.X_ref", X_ref, t, rows[3])
        else:
            off = ~(np.abs(lateral) <= LATERAL_TOLERANCE * (1 + np.abs(rows[3])))
            if off.any():
                k = int(np.argmax(off))
                raise ConfigError(
                    file,
                    "reference.theta_ref",
                    theta_ref,
                    f"is not tangent to the path at t = {t[k]:.6g} s (speed across the "
                    f"heading {lateral[k]:.3g} m/s); a skid-steer reference cannot move "
                    "sideways",
                )
        return rows

    r0 = evaluate(np.array([0.0]))[:, 0]
    return Trajectory(
        "path", (float(r0[0]), float(r0[1]), float(r0[2])), "reference.X_ref", evaluate
    )


# --- table ------------------------------------------------------------------------------------

COLUMNS = ("t", "X", "Y")
#: largest magnitude of each column: the layout's pose range (m, rad), and 1e9 s
POSE_BOUND = {"t": 1e9, "X": 1e3, "Y": 1e3, "theta": 1e3}


def read_csv(path: Path, shown: str) -> dict[str, np.ndarray]:
    """Columns t, X, Y and, if present, theta of a CSV file with a header row."""
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
    except FileNotFoundError:
        raise ConfigError(shown, "reference.file", str(path), "no such file") from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ConfigError(shown, "reference.file", str(path), f"cannot be read: {exc}") from None
    name = str(path)
    if not rows:
        raise ConfigError(
            name,
            "(header)",
            "",
            "the file is empty; the header row must name t, X, Y and optionally theta",
        )
    header = [h.strip() for h in rows[0]]
    lower = [h.lower() for h in header]
    index: dict[str, int] = {}
    for col in (*COLUMNS, "theta"):
        if col.lower() in lower:
            index[col] = lower.index(col.lower())
        elif col != "theta":
            raise ConfigError(
                name,
                "(header)",
                ",".join(header)[:80],
                f"no column '{col}'; the header row must name t, X, Y and optionally theta",
            )
    data: dict[str, list[float]] = {c: [] for c in index}
    for line, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        for col, i in index.items():
            cell = row[i].strip() if i < len(row) else ""
            try:
                x = float(cell)
            except ValueError:
                raise ConfigError(name, f"row {line}, {col}", cell, "must be a number") from None
            if not math.isfinite(x):
                raise ConfigError(name, f"row {line}, {col}", cell, "must be a finite number")
            if abs(x) > POSE_BOUND[col]:
                b = POSE_BOUND[col]
                raise ConfigError(name, f"row {line}, {col}", cell, f"must lie in [{-b:g}, {b:g}]")
            data[col].append(x)
            if col == "t" and len(data["t"]) > 1 and not x > data["t"][-2]:
                raise ConfigError(
                    name,
                    f"row {line}, t",
                    cell,
                    f"times must increase strictly (the row before has t = {data['t'][-2]:g} s)",
                )
    return {c: np.array(v) for c, v in data.items()}


def _spline(t: np.ndarray, y: np.ndarray, noise: float) -> Any:
    from scipy.interpolate import UnivariateSpline

    with warnings.catch_warnings():
        # FITPACK warns when it cannot meet the smoothing target exactly; the residual,
        # which is what matters, is reported
        warnings.simplefilter("ignore")
        return UnivariateSpline(t, y, k=SPLINE_DEGREE, s=len(t) * noise**2)


def table(
    file: str,
    name: str,
    data: dict[str, np.ndarray],
    T: float,
    smoothing: float,
    theta_smoothing: float,
) -> Trajectory:
    """The ``table`` kind from timed poses ``data`` (t, X, Y, optional theta) read from
    ``name``; times are taken relative to the first row, which must cover [0, T]."""
    t = data["t"]
    if len(t) < SPLINE_DEGREE + 1:
        raise ConfigError(
            name,
            "(rows)",
            len(t),
            f"too few poses for the quintic smoothing spline: at least "
            f"{SPLINE_DEGREE + 1} rows are needed",
        )
    t = t - t[0]
    if t[-1] < T * (1 - 1e-12):
        raise ConfigError(
            file,
            "simulation.T",
            T,
            f"the table {name} covers {t[-1]:g} s only; T must not exceed it",
        )
    sx, sy = _spline(t, data["X"], smoothing), _spline(t, data["Y"], smoothing)
    sth = None
    if "theta" in data:
        sth = _spline(t, np.unwrap(data["theta"]), theta_smoothing)

    def derivs(spl: Any, tt: np.ndarray, n: int) -> np.ndarray:
        return np.vstack([spl(tt, nu=k) for k in range(n)])

    def evaluate(tt: np.ndarray) -> np.ndarray:
        X, Y = derivs(sx, tt, 4), derivs(sy, tt, 4)
        heading = None if sth is None else derivs(sth, tt, 3)
        rows, _ = kinematics_from_derivatives(X, Y, heading)
        if heading is None:
            _refuse_stops(name, "(rows)", f"{len(t)} poses", tt, rows[3])
        return rows

    res = np.hypot(sx(t) - data["X"], sy(t) - data["Y"])
    info: dict[str, Any] = {
        "file": Path(name).name,
        "rows": len(t),
        "spline_degree": SPLINE_DEGREE,
        "smoothing_m": smoothing,
        "fit_residual_rms_m": float(np.sqrt(np.mean(res**2))),
        "fit_residual_max_m": float(res.max()),
    }
    if sth is not None:
        th_res = sth(t) - np.unwrap(data["theta"])
        info["fit_residual_theta_rms_rad"] = float(np.sqrt(np.mean(th_res**2)))
        tt = np.linspace(0.0, T, 2001)
        _, lateral = kinematics_from_derivatives(
            derivs(sx, tt, 4), derivs(sy, tt, 4), derivs(sth, tt, 3)
        )
        info["lateral_speed_max_m_s"] = float(np.abs(lateral).max())
    r0 = evaluate(np.array([0.0]))[:, 0]
    return Trajectory(
        "table", (float(r0[0]), float(r0[1]), float(r0[2])), "reference.file", evaluate, info
    )


# --- waypoints --------------------------------------------------------------------------------

_GAUSS_X, _GAUSS_W = np.polynomial.legendre.leggauss(6)


def _smootherstep(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Integral, value and slope of S(x) = 6x^5 - 15x^4 + 10x^3 on [0, 1]."""
    x = np.clip(x, 0.0, 1.0)
    return x**6 - 3 * x**5 + 2.5 * x**4, 6 * x**5 - 15 * x**4 + 10 * x**3, 30 * x**2 * (x - 1) ** 2


def waypoints(
    file: str,
    points: tuple[tuple[float, float], ...],
    v_max: float,
    a_max: float,
    omega_max: float,
) -> Trajectory:
    """The ``waypoints`` kind: ``points`` (m) driven within v_max, a_max, omega_max."""
    from scipy.interpolate import make_interp_spline

    key = "reference.waypoints"
    P = np.array(points, dtype=float).reshape(-1, 2)
    if len(P) < 2:
        raise ConfigError(file, key, [list(p) for p in points], "needs at least 2 points")
    for name, lim in (("v_max", v_max), ("a_max", a_max), ("omega_max", omega_max)):
        if not lim > 0:
            raise ConfigError(
                file, f"reference.{name}", lim, 'kind = "waypoints" needs a positive limit'
            )
    far = ~(np.abs(P) <= POSE_BOUND["X"]).all(axis=1)
    if far.any():
        i = int(np.argmax(far))
        raise ConfigError(
            file, f"{key}[{i}]", list(P[i]), "each coordinate must lie in [-1000, 1000] (m)"
        )
    chord = np.hypot(*np.diff(P, axis=0).T)
    if not (chord > 1e-9).all():
        i = int(np.argmax(~(chord > 1e-9)))
        raise ConfigError(
            file,
            f"{key}[{i + 1}]",
            list(P[i + 1]),
            "repeats the point before it; consecutive waypoints must differ",
        )
    u = np.concatenate([[0.0], np.cumsum(chord)])
    d0, d1 = (P[1] - P[0]) / chord[0], (P[-1] - P[-2]) / chord[-1]
    zero = np.zeros(2)
    spl = make_interp_spline(u, P, k=5, bc_type=([(1, d0), (2, zero)], [(1, d1), (2, zero)]))
    dspl = [spl.derivative(k) for k in (1, 2, 3)]
    # arc length s(u) on a fine grid (Gauss-Legendre per cell: exact to rounding)
    grid = np.unique(np.concatenate([np.linspace(a, b, 65) for a, b in itertools.pairwise(u)]))

    def speed_u(uu: np.ndarray) -> np.ndarray:
        return np.asarray(np.hypot(*dspl[0](uu).T))

    def length(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        half, mid = (b - a) / 2, (b + a) / 2
        nodes = mid[:, None] + half[:, None] * _GAUSS_X[None, :]
        return np.asarray(half * (speed_u(nodes.ravel()).reshape(nodes.shape) @ _GAUSS_W))

    S = np.concatenate([[0.0], np.cumsum(length(grid[:-1], grid[1:]))])
    L = float(S[-1])
    fine = np.linspace(0.0, u[-1], 40 * len(grid))
    g = speed_u(fine)
    if not g.min() > 1e-9:
        raise ConfigError(
            file,
            key,
            [list(p) for p in points],
            "the spline through these points has a cusp; space them more evenly",
        )
    d1f, d2f = dspl[0](fine), dspl[1](fine)
    kappa_max = float(np.max(np.abs(d1f[:, 0] * d2f[:, 1] - d1f[:, 1] * d2f[:, 0]) / g**3))
    v_c = min(
        v_max, omega_max / kappa_max if kappa_max > 0 else math.inf, math.sqrt(8 * a_max * L / 15)
    )
    T_a = 15 * v_c / (8 * a_max)  # the ramp whose peak acceleration (15/8 v_c/T_a) is a_max
    T_end = 2 * T_a + (L - v_c * T_a) / v_c

    def profile(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Arc length s (m), speed (m/s), acceleration (m/s^2) at the times t."""
        i_up, v_up, a_up = _smootherstep(t / T_a)
        i_dn, v_dn, a_dn = _smootherstep((T_end - t) / T_a)
        s = np.where(t < T_a, v_c * T_a * i_up, v_c * T_a / 2 + v_c * (t - T_a))
        s = np.where(t > T_end - T_a, L - v_c * T_a * i_dn, s)
        v = np.where(t < T_a, v_c * v_up, np.where(t > T_end - T_a, v_c * v_dn, v_c))
        a = np.where(t < T_a, v_c / T_a * a_up, np.where(t > T_end - T_a, -v_c / T_a * a_dn, 0))
        return np.clip(s, 0.0, L), v, a

    def u_of_s(s: np.ndarray) -> np.ndarray:
        i = np.clip(np.searchsorted(S, s, side="right") - 1, 0, len(grid) - 2)
        uu = np.interp(s, S, grid)  # second-order close: two Newton steps reach rounding
        for _ in range(2):  # Newton on S[i] + length(grid[i], u) = s
            uu = uu - (S[i] + length(grid[i], uu) - s) / speed_u(uu)
        return np.clip(uu, 0.0, u[-1])

    def evaluate(t: np.ndarray) -> np.ndarray:
        s, v, a = profile(np.asarray(t, dtype=float))
        uu = u_of_s(s)
        p, q1, q2, q3 = spl(uu), dspl[0](uu), dspl[1](uu), dspl[2](uu)
        gg = np.hypot(q1[:, 0], q1[:, 1])
        cross = q1[:, 0] * q2[:, 1] - q1[:, 1] * q2[:, 0]
        dot = q1[:, 0] * q2[:, 0] + q1[:, 1] * q2[:, 1]
        kappa = cross / gg**3
        dkappa_ds = ((q1[:, 0] * q3[:, 1] - q1[:, 1] * q3[:, 0]) * gg**2 - 3 * cross * dot) / gg**6
        theta = np.arctan2(q1[:, 1], q1[:, 0])
        return np.vstack([p[:, 0], p[:, 1], theta, v, kappa * v, a, dkappa_ds * v**2 + kappa * a])

    info = {
        "path_length_m": L,
        "cruise_speed_m_s": v_c,
        "ramp_s": T_a,
        "arrival_s": T_end,
        "curvature_max_1_m": kappa_max,
    }
    r0 = evaluate(np.array([0.0]))[:, 0]
    return Trajectory("waypoints", (float(r0[0]), float(r0[1]), float(r0[2])), key, evaluate, info)


# --- resolution at load time ------------------------------------------------------------------

#: keys that belong to each kind beyond the limits (a unicycle file may not set the others)
KIND_KEYS = {
    "path": ("X_ref", "Y_ref", "theta_ref"),
    "table": ("file", "topic", "smoothing", "theta_smoothing"),
    "waypoints": ("waypoints",),
}


#: file endings read as ROS 2 logs (a folder is read as a rosbag2 folder)
LOG_SUFFIXES = (".mcap", ".db3")


def shipped_file(name: str) -> Path:
    """Where a reference file of that name sits among the shipped scenarios."""
    from importlib import resources

    return Path(str(resources.files("ssmr_codegen") / "scenarios")) / name


def _locate(name: str, folder: Path) -> Path:
    """``name`` relative to the scenario's folder, else among the shipped scenarios."""
    p = Path(name)
    if p.is_absolute() or (folder / p).exists():
        return p if p.is_absolute() else folder / p
    shipped = shipped_file(name)
    return shipped if shipped.exists() else folder / p


def resolve(s: Any, shown: str, folder: Path) -> Any:
    """The scenario with its reference resolved: q_ref0 and ``trajectory`` set for the
    path kinds; a unicycle reference is returned unchanged (its keys checked)."""
    from dataclasses import replace

    from ssmr_codegen.runtime.schema import UNICYCLE_KEYS, Reference

    r = s.reference
    default = Reference()
    if r.kind == "unicycle":
        for k in UNICYCLE_KEYS:
            if getattr(r, k) in ("", None):
                raise ConfigError(shown, f"reference.{k}", "(missing)", "required key is missing")
        for keys in KIND_KEYS.values():
            for k in keys:
                if getattr(r, k) != getattr(default, k):
                    kind = next(n for n, ks in KIND_KEYS.items() if k in ks)
                    raise ConfigError(
                        shown, f"reference.{k}", getattr(r, k), f'needs reference.kind = "{kind}"'
                    )
        return s
    if r.kind == "path":
        traj = path(shown, r.X_ref, r.Y_ref, r.theta_ref)
    elif r.kind == "table":
        if not r.file:
            raise ConfigError(
                shown,
                "reference.file",
                "(missing)",
                'kind = "table" needs the CSV file of timed poses',
            )
        try:
            where = _locate(r.file, folder)
            is_log = where.is_dir() or where.suffix.lower() in LOG_SUFFIXES
        except (OSError, ValueError) as exc:
            raise ConfigError(shown, "reference.file", r.file, f"unusable path ({exc})") from None
        if is_log:
            from ssmr_codegen.runtime import rosbag

            data = rosbag.read_poses(where, r.topic, shown)
        elif r.topic:
            raise ConfigError(
                shown,
                "reference.topic",
                r.topic,
                "only a ROS 2 log (a .mcap or .db3 file or a rosbag2 folder) has topics",
            )
        else:
            data = read_csv(where, shown)
        traj = table(shown, str(where), data, s.simulation.T, r.smoothing, r.theta_smoothing)
        traj = replace(traj, file=str(where.resolve()))
    else:
        traj = waypoints(shown, r.waypoints, r.v_max, r.a_max, r.omega_max)
    return replace(s, reference=replace(r, q_ref0=traj.q0), trajectory=traj)


#: (limit key, exogenous row, what it bounds)
LIMITS = (
    ("v_max", "v_ref", "speed", "m/s"),
    ("a_max", "v_ref_dot", "acceleration", "m/s^2"),
    ("omega_max", "omega_ref", "yaw rate", "rad/s"),
    ("alpha_max", "omega_ref_dot", "yaw acceleration", "rad/s^2"),
)


def check_limits(r: Any, rows: dict[str, np.ndarray], t: np.ndarray, file: str) -> None:
    """Raise ConfigError at the first time the reference exceeds a limit of [reference]."""
    for key, row, what, unit in LIMITS:
        lim = getattr(r, key)
        if lim > 0:
            over = np.abs(rows[row]) > lim * (1 + 1e-9)
            if over.any():
                k = int(np.argmax(over))
                raise ConfigError(
                    file,
                    f"reference.{key}",
                    lim,
                    f"infeasible: the reference needs {what} |{row}| = "
                    f"{abs(rows[row][k]):.6g} {unit} at t = {t[k]:.6g} s",
                )
