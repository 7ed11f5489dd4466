"""Run a scenario on the MuJoCo plant: :func:`ssmr_codegen.runtime.engine.run`'s interface.

One C call per block (plants/mujoco/loop.c, compiled with the law's sampled loop): every
recording step dt the measured chassis state, at each control instant the law's firmware
step (its gains, its states, the sensor model, the delay and the torque limits of sampled
mode, for every law alike), the held torque on the wheel tendons, and dt / [mujoco]
timestep calls of mj_step. Blocks
carry the shared rows (x, y, z as in sampled mode) and the plant's own rows
(:data:`ssmr_codegen.plants.mujoco.SIGNALS`). A robot that tips over, leaves the ground or
makes MuJoCo's solver non-finite stops the run with :class:`engine.SimulationFaultError`.
"""

from __future__ import annotations

import ctypes
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ssmr_codegen import build, layout
from ssmr_codegen.plants.mujoco import SIGNALS, WHEELS, mjcf, native
from ssmr_codegen.runtime import engine
from ssmr_codegen.runtime.config import SAMPLE_BLOCK_STEPS, Scenario

NAMES = tuple(s[0] for s in SIGNALS)
#: height of a wheel's lowest point above which it is off the floor, m (loop.c MJL_LIFT)
LIFT = 0.01
_TILT, _AIRBORNE, _NONFINITE = 1, 2, 3


def model(s: Scenario) -> tuple[Any, Any]:
    """(MjModel, MjData) of the scenario's robot at its initial state (mj_forward done)."""
    from ssmr_codegen.plants.mujoco import engine as _engine

    mujoco: Any = _engine()

    m: Any = mjcf.compile_model(s)
    d = mujoco.MjData(m)
    v, omega = s.initial.eta
    th = s.initial.q[2]
    r = s.robot
    root = m.joint("root")
    qv = root.dofadr[0]
    d.qvel[qv : qv + 3] = (v * math.cos(th), v * math.sin(th), 0.0)
    d.qvel[qv + 5] = omega  # body frame; the chassis starts level
    for w in WHEELS:  # rolling without slip at the initial velocity
        side = r.c if w.endswith("l") else -r.c
        d.qvel[m.joint(w).dofadr[0]] = (v - side * omega) / r.r
    mujoco.mj_forward(m, d)
    return m, d


def _config(s: Scenario, m: Any) -> np.ndarray:
    g = mjcf.geometry(s)
    root = m.joint("root")
    ints = [root.qposadr[0], root.dofadr[0], m.body("chassis").id]
    ints += [m.joint(w).qposadr[0] for w in WHEELS]
    ints += [m.joint(w).dofadr[0] for w in WHEELS]
    ints += [m.body(w).id for w in WHEELS]
    ints += [m.geom(w).id for w in WHEELS]
    ints += [m.pair(w).id for w in WHEELS]
    sub = round(s.simulation.dt / s.mujoco.timestep)
    head = [
        sub,
        s.simulation.dt,
        s.robot.r,
        g.mu_lateral,
        g.rolling,
        s.nominal.mu_x0,
        s.nominal.mu_y0,
        math.radians(s.mujoco.max_tilt),
        s.mujoco.airborne,
        s.mujoco.wheel_width / 2,
        *g.static_load,
    ]
    return np.array(head + [float(i) for i in ints], dtype=float)


class PlantStats:
    """Streamed statistics of the plant rows: tilt, loads, slip, emergent X_ICR."""

    def __init__(self, s: Scenario) -> None:
        self.transient = s.simulation.transient
        self.max_tilt = 0.0
        self.t_max_tilt = 0.0
        self.max_roll = self.max_pitch = 0.0
        self.t_tilt_10 = math.inf  # first time past 10 degrees (below the stop, if set higher)
        self.icr: list[np.ndarray] = []
        self.n_min = np.full(len(WHEELS), np.inf)
        self.n_sum = np.zeros(len(WHEELS))
        self.slip_sq = np.zeros(2 * len(WHEELS))
        self.count = 0

    def update(self, t: np.ndarray, rows: np.ndarray) -> None:
        col = {n: rows[:, i] for i, n in enumerate(NAMES)}
        tilt = col["tilt"]
        if tilt.size:
            k = int(np.argmax(tilt))
            if tilt[k] > self.max_tilt:
                self.max_tilt, self.t_max_tilt = float(tilt[k]), float(t[k])
            past = np.nonzero(tilt > math.radians(10))[0]
            if past.size and not math.isfinite(self.t_tilt_10):
                self.t_tilt_10 = float(t[past[0]])
            self.max_roll = max(self.max_roll, float(np.abs(col["roll"]).max()))
            self.max_pitch = max(self.max_pitch, float(np.abs(col["pitch"]).max()))
        after = t >= self.transient
        if not after.any():
            return
        sel = rows[after]
        normals = np.column_stack([col[f"N_{w}"][after] for w in WHEELS])
        self.n_min = np.minimum(self.n_min, normals.min(axis=0))
        self.n_sum += normals.sum(axis=0)
        slips = np.column_stack([col[f"slip_{a}_{w}"][after] for a in ("x", "y") for w in WHEELS])
        self.slip_sq += (slips**2).sum(axis=0)
        self.count += sel.shape[0]
        icr = col["x_icr_emergent"][after]
        omega_ok = np.isfinite(icr)
        self.icr.append(icr[omega_ok])

    def result(self) -> dict[str, Any]:
        icr = np.concatenate(self.icr) if self.icr else np.zeros(0)
        n = max(self.count, 1)
        out: dict[str, Any] = {
            "max_tilt_deg": math.degrees(self.max_tilt),
            "t_max_tilt_s": self.t_max_tilt,
            "t_tilt_above_10deg_s": None if not math.isfinite(self.t_tilt_10) else self.t_tilt_10,
            "max_abs_roll_deg": math.degrees(self.max_roll),
            "max_abs_pitch_deg": math.degrees(self.max_pitch),
        }
        if self.count:
            out |= {
                "x_icr_emergent_median_m": float(np.median(icr)) if icr.size else None,
                "x_icr_emergent_samples": int(icr.size),
                "normal_force_mean_N": dict(zip(WHEELS, (self.n_sum / n).tolist(), strict=True)),
                "normal_force_min_N": dict(zip(WHEELS, self.n_min.tolist(), strict=True)),
                "slip_rms_m_per_s": {
                    f"{a}_{w}": float(math.sqrt(v / n))
                    for (a, w), v in zip(
                        [(a, w) for a in ("x", "y") for w in WHEELS], self.slip_sq, strict=True
                    )
                },
            }
        return out


def _fault(
    s: Scenario, code: int, t: float, value: float, first: bool
) -> engine.SimulationFaultError:
    mj = s.mujoco
    if code == _TILT:
        return engine.SimulationFaultError(
            t,
            "tilt [deg]",
            math.degrees(value),
            f"the robot tips over: past mujoco.max_tilt = {mj.max_tilt:g} deg",
            False,
        )
    if code == _AIRBORNE:
        return engine.SimulationFaultError(
            t,
            "time off the ground [s]",
            value,
            f"the robot left the ground: every wheel more than {LIFT * 1e3:g} mm above the "
            f"floor for longer than mujoco.airborne = {mj.airborne:g} s",
            False,
        )
    return engine.SimulationFaultError(
        t,
        "MuJoCo acceleration",
        value,
        "the solver's output is not finite; try a smaller mujoco.timestep or softer mujoco.solref",
        first,
    )


@dataclass(frozen=True)
class Start:
    """What ``mjl_init`` takes for a scenario: :func:`run` passes it, and the firmware's
    MuJoCo example writes it out, so both start the same loop."""

    variant: str  #: the closed-loop function set (a baseline's name, "fast" or "generic")
    p: np.ndarray  #: the packed parameters of that set
    model: Any  #: MjModel at the initial state
    data: Any  #: MjData, mj_forward done
    cfg: np.ndarray  #: the loop's configuration (model addresses, geometry, limits)
    settings: np.ndarray  #: layout.SAMPLED_SETTINGS
    x0: np.ndarray  #: (len(layout.STATE),) the initial closed-loop state
    xc0: np.ndarray  #: the controller's initial states, x0[layout.XC]
    ref0: np.ndarray  #: [X_ref, Y_ref, theta_ref, theta] at t = 0


def start(scenario: Scenario, variant: str | None = None) -> Start:
    """The :class:`Start` of ``scenario``; ``variant`` forces a function set (a baseline
    has only its own)."""
    law = scenario.controller.type
    if law in layout.LAW_GAINS_BLOCKS:  # a baseline: its own set and a longer p, as sampled
        if variant not in (None, law):
            raise ValueError(
                f"variant = {variant!r} does not implement the law {law!r} (allowed: {law!r})"
            )
        p, variant = scenario.law_params(), law
    else:
        p = scenario.params()
        variant = variant or build.select_variant(p)
    m, d = model(scenario)
    x = np.ascontiguousarray(scenario.initial_state(), dtype=float)
    return Start(
        variant=variant,
        p=p,
        model=m,
        data=d,
        cfg=_config(scenario, m),
        settings=engine.sampled_settings(scenario, variant),
        x0=x,
        xc0=x[layout.XC].copy(),
        ref0=np.array([*x[layout.Q_REF], scenario.initial.q[2]]),
    )


def run(
    scenario: Scenario,
    lib: build.Library,
    on_block: Callable[[engine.Block], None],
    on_progress: Callable[[int, int], None] | None = None,
    signals: tuple[Iterable[np.ndarray], np.ndarray] | None = None,
    variant: str | None = None,
) -> engine.RunInfo:
    """The MuJoCo run; blocks as :func:`engine.run_sampled` hands them out, with the
    plant rows (``Block.plant``, names :data:`NAMES`)."""
    from ssmr_codegen.plants.mujoco import engine as _engine

    mujoco: Any = _engine()

    h = scenario.simulation.dt
    n = scenario.n_steps
    period = engine.period_steps(scenario)
    nx, ny, nz, npl = len(layout.STATE), len(layout.SIGNALS), len(engine.EXTRA), len(NAMES)
    c_loop = native.load(real=scenario.mujoco.firmware_real, law=scenario.controller.type)
    t_build = time.perf_counter()
    st = start(scenario, variant)
    variant, p, m, d, x = st.variant, st.p, st.model, st.data, st.x0.copy()
    closed_loop = lib.closed_loop_function(variant)
    ctx = ctypes.create_string_buffer(int(c_loop.ctx_bytes()))
    ptr = ctypes.c_void_p
    pointers = (st.cfg, p, st.settings, st.xc0, st.ref0)
    status = c_loop.init(ctx, ptr(m._address), ptr(d._address), *(a.ctypes.data for a in pointers))
    if status != 0:
        raise ValueError("mjl_init refused the settings")
    build_s = time.perf_counter() - t_build
    rng = np.random.default_rng(scenario.sensor.seed)
    w_blocks, w_end = engine._exogenous(scenario, signals)
    bs = min(SAMPLE_BLOCK_STEPS, n)
    X = np.zeros((nx, bs + 1), order="F")
    Y = np.zeros((ny, bs), order="F")
    Z = np.zeros((nz, bs), order="F")
    P = np.zeros((npl, bs), order="F")
    stats = PlantStats(scenario)
    sampling = looping = 0.0
    k = 0
    t_start = time.perf_counter()
    for W_given in w_blocks:
        # mjl_loop reads a block column-major (W + 30 j); a study's signals
        # (batch.BaseSignals) are row-major: those are copied
        W = np.asfortranarray(W_given)
        steps = W.shape[1] // 3
        count = -(-(k + steps) // period) - (-(-k // period))
        noise = np.ascontiguousarray(rng.standard_normal((max(count, 1), 5)))
        t_loop = time.perf_counter()
        sampling += t_loop - t_start
        code = c_loop.loop(
            ctx,
            x.ctypes.data,
            W.ctypes.data,
            noise.ctypes.data,
            p.ctypes.data,
            steps,
            X.ctypes.data,
            Y.ctypes.data,
            Z.ctypes.data,
            P.ctypes.data,
        )
        if code:
            step, value = ctypes.c_long(), ctypes.c_double()
            c_loop.fault(ctx, ctypes.byref(step), ctypes.byref(value))
            j = int(step.value)
            if j:  # the steps before the fault are sound: a divergence among them comes first
                engine._check(X[:, 1 : 1 + j], Y[:, 0:j], k * h, h)
            raise _fault(scenario, code, (k + j + 1) * h, float(value.value), k + j == 0)
        X[:, steps] = x
        engine._check(X[:, 1 : 1 + steps], Y[:, 0:steps], k * h, h)
        looping += time.perf_counter() - t_loop
        t = np.arange(k, k + steps) * h
        stats.update(t, P[:, 0:steps].T)
        on_block(
            engine.Block(
                k,
                t,
                X[:, 0:steps].T,
                Y[:, 0:steps].T,
                W[:, 0 : 3 * steps : 3].T,
                Z[:, 0:steps].T,
                P[:, 0:steps].T,
                NAMES,
            )
        )
        k += steps
        t_start = time.perf_counter()
        if on_progress is not None:
            on_progress(k, n)
    if k != n:
        raise ValueError(f"the exogenous blocks cover {k} of {n} steps")
    # the final sample: the measured state, its signals, the last torque still applied
    last = (n - 1) % bs
    last_z = Z[:, last].copy() if n else np.zeros(nz)
    keep = [layout.SIGNALS.index(s) for s in ("tau_left", "tau_right", "v_dot", "omega_dot")]
    last_y = Y[keep, last].copy()
    c_loop.observe(ctx, x.ctypes.data, P[:, 0].ctypes.data)
    X[:, 0] = x
    x_dot_end = np.empty(nx)
    closed_loop.call_pointers(
        [X[:, 0].ctypes.data, w_end.ctypes.data, p.ctypes.data],
        [x_dot_end.ctypes.data, Y[:, 0].ctypes.data],
    )
    Y[keep, 0] = last_y
    Z[:, 0] = last_z
    engine._check(X[:, 0:1], Y[:, 0:1], n * h, h)
    stats.update(np.array([n * h]), P[:, 0:1].T)
    final = X[:, 0].copy()
    on_block(
        engine.Block(
            n,
            np.array([n * h]),
            X[:, 0:1].T,
            Y[:, 0:1].T,
            w_end.reshape(1, -1),
            Z[:, 0:1].T,
            P[:, 0:1].T,
            NAMES,
        )
    )
    c = np.zeros(5, dtype=np.int_)
    c_loop.counters(ctx, c.ctypes.data)
    periods = int(c[0])
    info = {
        "control": "sampled",
        "control_rate_hz": scenario.simulation.control_rate,
        "period_steps": period,
        "control_periods": periods,
        "saturation_duty": float(c[3]) / periods if periods else 0.0,
        "saturation_duty_left": float(c[1]) / periods if periods else 0.0,
        "saturation_duty_right": float(c[2]) / periods if periods else 0.0,
        "saturated_all_the_time": periods > 0 and int(c[3]) == periods,
        "rejected_periods": int(c[4]),
        "seed": scenario.sensor.seed,
        "anti_windup": scenario.actuator.anti_windup,
    }
    plant = {
        "model": "mujoco",
        "mujoco_version": mujoco.__version__,
        "timestep_s": scenario.mujoco.timestep,
        "mujoco_steps": n * round(h / scenario.mujoco.timestep),
        **stats.result(),
    }
    timings = {"sample_schedules_s": sampling, "loop_s": looping, "model_build_s": build_s}
    out = engine.RunInfo(n, final, looping, timings, variant, info)
    out.plant = plant
    return out
