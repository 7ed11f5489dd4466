"""Closed loops and open-loop experiments on the slip plant (``[plant] model = "slip"``).

No SymPy, no CasADi: the generated C of generated/ssmr_slip.c (codegen/slip.py). The state
is layout.STATE followed by plants.slip.STATES (v_y and the four wheel spins); blocks hand
the shared part as ``x`` like any run, and the slip plant's states and outputs
(:data:`COLUMNS`) as ``plant``.

:func:`steady_circling` and :func:`torque_step` run the plant alone (no controller): the
comparisons with another engine (MuJoCo) and the X_ICR verdict of derivations/ use them.
"""

from __future__ import annotations

import ctypes
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from ssmr_codegen import build, layout
from ssmr_codegen.plants import slip as decl
from ssmr_codegen.runtime import engine
from ssmr_codegen.runtime.config import SAMPLE_BLOCK_STEPS, Scenario

#: the slip plant's extra columns of a block's ``plant`` array: its states, then its outputs
COLUMNS = decl.STATES.names + decl.OUTPUTS.names
NX0, NXS, NZ = len(layout.STATE), len(decl.STATES), len(decl.OUTPUTS)
NX = NX0 + NXS
#: wheel contact points (x_i, y_i) as fractions: (-a, c), (b, c), (b, -c), (-a, -c)
_LEFT = np.array([1.0, 1.0, -1.0, -1.0])


def slip_params(s: Scenario) -> np.ndarray:
    """ps (plants.slip.PARAMS order) of a loaded scenario with ``[plant] model = "slip"``."""
    p = s.plant
    if p.wheel_inertia is None:
        raise ValueError("plant.wheel_inertia is unset: load the scenario with config.load")
    values = {
        "mu_traction": p.mu_traction,
        "mu_lateral": 0.0 if p.mu_lateral is None else p.mu_lateral,
        "rolling": 0.0 if p.rolling is None else p.rolling,
        "com_height": p.com_height,
        "wheel_inertia": p.wheel_inertia,
        "slip_velocity": p.slip_velocity,
        "drive": float(decl.Drive.from_label(p.drive).value),
        "lateral_from_world": float(p.mu_lateral is None),
        "rolling_from_world": float(p.rolling is None),
    }
    return np.array([float(values[n]) for n in decl.PARAMS.names])


def rolling_spins(v: float, omega: float, c: float, r: float) -> np.ndarray:
    """Wheel spins (rad/s) that roll without longitudinal slip at body velocity (v, omega)."""
    return (v - omega * c * _LEFT) / r


def initial_state(s: Scenario) -> np.ndarray:
    """x(0) of the slip closed loop: layout.STATE's, no lateral velocity, wheels rolling."""
    x0 = s.initial_state()
    v, omega = s.initial.eta
    return np.concatenate([x0, [0.0], rolling_spins(v, omega, s.robot.c, s.robot.r)])


def _tyre(s: Scenario) -> str:
    return str(decl.Tyre.from_label(s.plant.tyre).label)


def _fault(X: np.ndarray, Y: np.ndarray, Z: np.ndarray, t0: float, h: float) -> None:
    """Raise engine.SimulationFaultError for the first bad column (X: states after each
    step, Y, Z: signals and plant outputs at its start)."""
    engine._check(X[:NX0], Y, t0, h)
    for block, names, offset in ((X[NX0:], decl.STATES.names, 1), (Z, decl.OUTPUTS.names, 0)):
        bad = ~np.isfinite(block)
        if bad.any():
            k = int(np.argmax(bad.any(axis=0)))
            i = int(np.argmax(bad[:, k]))
            at_start = (k + offset) <= 1 and t0 == 0.0
            raise engine.SimulationFaultError(
                t0 + (k + offset) * h, names[i], float(block[i, k]), "not finite", at_start
            )
    rows = [decl.STATES.index(f"spin_{i}") for i in range(1, 5)]
    k = int(np.argmax((np.abs(X[NX0:][rows]) > 1e4).any(axis=0)))
    i = int(np.argmax(np.abs(X[NX0:][rows, k])))
    raise engine.SimulationFaultError(
        t0 + (k + 1) * h, f"spin_{i + 1}", float(X[NX0 + rows[i], k]), "|spin| > 10000", False
    )


def _lift_off(Z: np.ndarray, t0: float, h: float) -> None:
    """A wheel whose normal load is negative has left the ground: the planar plant no longer
    describes the robot (it would pull on the ground). Raise at the first such sample."""
    loads = Z[decl.LOADS]
    if loads.min() >= 0.0:
        return
    k = int(np.argmax((loads < 0).any(axis=0)))
    i = int(np.argmin(loads[:, k]))
    raise engine.SimulationFaultError(
        t0 + k * h, f"N_{i + 1}", float(loads[i, k]),
        f"wheel {i + 1} leaves the ground: the load transfer exceeds its static load", False,
    )  # fmt: skip


def run(
    scenario: Scenario,
    lib: build.Library,
    on_block: Callable[[engine.Block], None],
    on_progress: Callable[[int, int], None] | None = None,
    signals: tuple[Iterable[np.ndarray], np.ndarray] | None = None,
    variant: str | None = None,
) -> engine.RunInfo:
    """engine.run for the slip plant: the same blocks, each with ``plant`` (m, len(COLUMNS)).

    One C call per block (``slip_loop_<tyre>``, ``_fast`` with the fast variant's
    controller: ``variant``, by default build.select_variant's choice; ``_<law>`` for a
    baseline law, whose variant is its name, as on the paper's plant), which stops at the
    first step that is not finite or exceeds the divergence bounds; a wheel that leaves the
    ground stops the run too. Raises engine.SimulationFaultError.
    """
    h = scenario.simulation.dt
    n = scenario.n_steps
    law = scenario.controller.type
    if law in layout.LAW_GAINS_BLOCKS:  # a baseline: its own closed loop and a longer p
        if variant not in (None, law):
            raise ValueError(f"variant {variant!r} does not implement the law {law!r}")
        p, variant = scenario.law_params(), law
        tyre = f"{_tyre(scenario)}_{law}"
    else:
        p = scenario.params()
        # the fast variant's controller where the scenario's options are those it fixes
        variant = variant or build.select_variant(p)
        if variant not in build.VARIANTS:
            known = ", ".join(build.VARIANTS)
            raise ValueError(f"variant {variant!r}: the slip plant has {known}")
        tyre = _tyre(scenario) + ("_fast" if variant == "fast" else "")
    loop = lib.c_function(f"{decl.LOOP}_{tyre}")
    ptr = ctypes.c_void_p
    loop.restype = ctypes.c_int
    loop.argtypes = [ptr] * 5 + [ctypes.c_longlong] + [ptr] * 3
    closed = lib.function(f"slip_closed_loop_{tyre}")
    ps = slip_params(scenario)
    hh = np.array([h])
    w_blocks, w_end = engine._exogenous(scenario, signals)
    bs = min(SAMPLE_BLOCK_STEPS, n)
    ny = len(layout.SIGNALS)
    X = np.zeros((NX, bs + 1), order="F")
    Y = np.zeros((ny, bs), order="F")
    Z = np.zeros((NZ, bs), order="F")
    X[:, 0] = initial_state(scenario)
    sampling = looping = 0.0
    k = 0
    t_start = time.perf_counter()
    for W in w_blocks:
        W = np.asfortranarray(W)
        t_loop = time.perf_counter()
        sampling += t_loop - t_start
        steps = W.shape[1] // 3
        rc = loop(X[:, 0].ctypes.data, W.ctypes.data, hh.ctypes.data, p.ctypes.data,
                  ps.ctypes.data, steps, X[:, 1:].ctypes.data, Y.ctypes.data,
                  Z.ctypes.data)  # fmt: skip
        if rc < 0:
            raise RuntimeError(f"{decl.LOOP}_{tyre} returned an error")
        done = steps if rc == 0 else rc
        _lift_off(Z[:, :done], k * h, h)
        if rc:
            _fault(X[:, 1 : 1 + rc], Y[:, :rc], Z[:, :rc], k * h, h)
        looping += time.perf_counter() - t_loop
        extra = np.vstack([X[NX0:, 0:steps], Z[:, 0:steps]]).T
        on_block(engine.Block(k, np.arange(k, k + steps) * h, X[:NX0, 0:steps].T,
                              Y[:, 0:steps].T, W[:, 0 : 3 * steps : 3].T, plant=extra,
                              plant_names=decl.DECLARATION.signal_names))  # fmt: skip
        X[:, 0] = X[:, steps]
        k += steps
        t_start = time.perf_counter()
        if on_progress is not None:
            on_progress(k, n)
    if k != n:
        raise ValueError(f"the exogenous blocks cover {k} of {n} steps")
    _, y_end, z_end = closed(X[:, 0], w_end.ravel(), p, ps)
    y1, z1 = y_end.reshape(-1, 1), z_end.reshape(-1, 1)
    engine._check(X[:NX0, 0:1], y1, n * h, h)
    _lift_off(z1, n * h, h)
    final = X[:, 0].copy()
    extra = np.concatenate([final[NX0:], z_end]).reshape(1, -1)
    on_block(engine.Block(n, np.array([n * h]), final[:NX0].reshape(1, -1), y1.T.copy(),
                          w_end.reshape(1, -1), plant=extra,
                          plant_names=decl.DECLARATION.signal_names))  # fmt: skip
    timings = {"sample_schedules_s": sampling, "loop_s": looping}
    return engine.RunInfo(n, final[:NX0], looping, timings, f"slip_{tyre}")


# --- the plant alone ------------------------------------------------------------------------
@dataclass(frozen=True)
class PlantSetup:
    """Everything the slip plant reads besides its state and the torques.

    robot (9,) layout.ROBOT_BLOCK; plant (5,) layout.PLANT_BLOCK (plant_m, plant_I and the
    true efficiency are read; the torques are the motors'); ps (9,) plants.slip.PARAMS;
    world (4,) [mu_x, mu_y, x_icr, x_icr_dot] (mu_x, mu_y are read where ps takes them from
    the world); tyre "ellipse" | "pacejka".
    """

    robot: np.ndarray
    plant: np.ndarray
    ps: np.ndarray
    world: np.ndarray
    tyre: str = "ellipse"

    @classmethod
    def of(cls, s: Scenario) -> PlantSetup:
        """The setup of a loaded scenario (world at the nominal friction, t = 0 schedules
        not applied: mu_x0, mu_y0)."""
        p = s.params()
        robot = p[layout.PARAMS_BLOCK.slice(*layout.ROBOT)]
        plant = p[layout.PARAMS_BLOCK.slice(*layout.PLANT_BLOCK.names)]
        world = np.array([s.nominal.mu_x0, s.nominal.mu_y0, s.nominal.x_icr0, 0.0])
        return cls(robot, plant, slip_params(s), world, _tyre(s))

    def stable_step(self) -> float:
        """The largest RK4 step (s) for the stiffest mode, a wheel spinning against its
        contact (time constant J v_s / (r^2 mu_t N), N the larger static wheel load), with
        a margin: 2 of RK4's 2.78 time constants."""
        robot = dict(zip(layout.ROBOT, self.robot, strict=True))
        a, b, r, g = robot["a"], robot["b"], robot["r"], robot["g"]
        ps = dict(zip(decl.PARAMS.names, self.ps, strict=True))
        n_max = self.plant[layout.PLANT_BLOCK.index("plant_m")] * g * max(a, b) / (2 * (a + b))
        rate = r**2 * ps["mu_traction"] * n_max / (ps["wheel_inertia"] * ps["slip_velocity"])
        return float(2.0 / rate)


class PlantStepper:
    """RK4 on the compiled plant alone: xs = [v_x, v_y, omega, spin_1..4]."""

    def __init__(self, setup: PlantSetup, lib: build.Library | None = None) -> None:
        self.setup = setup
        self.f = (lib or build.load()).function(f"slip_plant_{setup.tyre}")
        self._zero = np.zeros(2)

    def rates(self, xs: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = self.setup
        xs_dot, z = self.f(xs, tau, self._zero, s.world, s.robot, s.plant, s.ps)
        return xs_dot.copy(), z.copy()

    def step(self, xs: np.ndarray, tau: np.ndarray, h: float) -> np.ndarray:
        k1, _ = self.rates(xs, tau)
        k2, _ = self.rates(xs + h / 2 * k1, tau)
        k3, _ = self.rates(xs + h / 2 * k2, tau)
        k4, _ = self.rates(xs + h * k3, tau)
        out: np.ndarray = xs + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return out


#: where the side torques sit in a row of circle(): [xs (PLANT_STATE), tau (2), z (OUTPUTS)]
_CIRCLING_TAU = slice(len(decl.PLANT_STATE), len(decl.PLANT_STATE) + 2)


@dataclass(frozen=True)
class Circling:
    """Steady circling of the slip plant: the mean over the last ``window`` seconds.

    v (m/s), omega (rad/s), v_y (m/s), x_icr (m, -v_y/omega), tau (N m, [left, right]),
    loads (N, wheels 1..4), slip_x, slip_y (m/s, wheels 1..4), converged: the last window's
    spread of v and omega below 1e-4.
    """

    v: float
    omega: float
    v_y: float
    x_icr: float
    tau: np.ndarray
    loads: np.ndarray
    slip_x: np.ndarray
    slip_y: np.ndarray
    converged: bool


def steady_circling(
    setup: PlantSetup,
    v: float,
    omega: float,
    *,
    gains: Sequence[float] = (400.0, 4000.0, 200.0, 2000.0),
    T: float = 20.0,
    h: float | None = None,
    window: float = 2.0,
    lib: build.Library | None = None,
) -> Circling:
    """Drive the plant alone to steady circling at (v, omega) and measure it.

    A PI loop on the body velocities (gains [kp_v N s/m, ki_v N/m, kp_w N m s/rad, ki_w
    N m/rad]) sets the side torques tau_L,R = (F r / 2) -/+ (M r / (2 c)), from rest with the
    wheels rolling; after T seconds the last ``window`` gives the means. Both plants of a
    cross-validation run this at the same (v, omega) and compare x_icr and tau. ``h``
    defaults to 1 ms or :meth:`PlantSetup.stable_step`, whichever is smaller.
    """
    h = min(1e-3, setup.stable_step()) if h is None else h
    c, r = setup.robot[layout.ROBOT_CR]
    stepper = PlantStepper(setup, lib)
    xs = np.concatenate([[0.0, 0.0, 0.0], rolling_spins(0.0, 0.0, c, r)])
    iv = iw = 0.0
    n = round(T / h)
    keep = round(window / h)
    rows: list[np.ndarray] = []
    kp_v, ki_v, kp_w, ki_w = gains
    for k in range(n):
        ev, ew = v - xs[0], omega - xs[2]
        iv += ev * h
        iw += ew * h
        F = kp_v * ev + ki_v * iv
        M = kp_w * ew + ki_w * iw
        tau = np.array([F * r / 2 - M * r / (2 * c), F * r / 2 + M * r / (2 * c)])
        if k >= n - keep:
            _, z = stepper.rates(xs, tau)
            rows.append(np.concatenate([xs, tau, z]))
        xs = stepper.step(xs, tau, h)
    R = np.array(rows)
    mean = R.mean(axis=0)
    spread = float(max(np.ptp(R[:, 0]), np.ptp(R[:, 2])))
    z = mean[_CIRCLING_TAU.stop :]
    return Circling(
        v=float(mean[0]), omega=float(mean[2]), v_y=float(mean[1]),
        x_icr=float(-mean[1] / mean[2]), tau=mean[_CIRCLING_TAU], loads=z[decl.LOADS],
        slip_x=z[decl.SLIP_X], slip_y=z[decl.SLIP_Y], converged=spread < 1e-4,
    )  # fmt: skip


@dataclass(frozen=True)
class StepResponse:
    """The plant's response to constant side torques from rest: t (n,), xs (n, 7) states
    [v_x, v_y, omega, spin_1..4], z (n, 21) outputs (plants.slip.OUTPUTS)."""

    t: np.ndarray
    xs: np.ndarray
    z: np.ndarray

    def column(self, name: str) -> np.ndarray:
        names = ("v_x", "v_y", "omega", "spin_1", "spin_2", "spin_3", "spin_4")
        if name in names:
            return self.xs[:, names.index(name)]
        return self.z[:, decl.OUTPUTS.index(name)]


def torque_step(
    setup: PlantSetup,
    tau_left: float,
    tau_right: float,
    T: float = 5.0,
    h: float | None = None,
    lib: build.Library | None = None,
) -> StepResponse:
    """Constant side torques from rest (wheels at rest) for T seconds, sampled every h
    (default: 1 ms or :meth:`PlantSetup.stable_step`, whichever is smaller)."""
    h = min(1e-3, setup.stable_step()) if h is None else h
    stepper = PlantStepper(setup, lib)
    xs = np.zeros(7)
    tau = np.array([tau_left, tau_right], dtype=float)
    n = round(T / h)
    X = np.empty((n + 1, 7))
    Z = np.empty((n + 1, NZ))
    for k in range(n + 1):
        X[k] = xs
        Z[k] = stepper.rates(xs, tau)[1]
        if k < n:
            xs = stepper.step(xs, tau, h)
    return StepResponse(np.arange(n + 1) * h, X, Z)
