"""What a control researcher would write instead: Numba and JAX closed loops (``make bench``).

The formulas are ported from the hand formulas of tests/hand.py (the installed package never
imports tests/), written once as scalar code for the paper's default options (derived
nominal model, printed compensation and adaptation, exact sgn friction in the controller
and the plant) and compiled by each tool with every parameter frozen as a constant, the way
one would write it by hand. gamma and sigma stay general exponents (``**``).

Needs the ``bench`` extra (``pip install -e '.[bench]'``); each runner raises ImportError
when its tool is missing, and bench.py then skips the row with a message.
"""

from __future__ import annotations

import importlib
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ssmr_codegen import layout

NX = len(layout.STATE)


def _make_rhs(
    sin: Callable[[Any], Any],
    cos: Callable[[Any], Any],
    sgn: Callable[[Any], Any],
    p: np.ndarray,
    jit: Callable[[Any], Any] = lambda f: f,
    fmin: Callable[[Any, Any], Any] = min,
    fmax: Callable[[Any, Any], Any] = max,
) -> Callable[[Any, Any], tuple[Any, ...]]:
    """x_dot(x[NX], w[10]) as a tuple of NX scalars (layout.STATE), parameters p
    (layout.PARAMS) frozen.

    ``jit`` compiles the inner helper (numba.njit: a Numba function may only call compiled
    functions); JAX traces plain Python (``fmin``, ``fmax``: jnp.minimum, jnp.maximum).
    The X_ICR estimator and the command filter run as in every scenario; the filter is off
    (the paper's commands (17)), so only its states' rates are computed.
    """
    names = layout.PARAMS
    P = {k: float(v) for k, v in zip(names, p, strict=True)}
    a, b, c, r, m, I, g = (P[k] for k in layout.ROBOT[:7])  # the gear is 1 in every bench
    mu_x0, mu_y0, x0 = P["mu_x0"], P["mu_y0"], P["x_icr0"]
    kx, ky, kth = P["k_x"], P["k_y"], P["k_theta"]
    be1, be2, ga1, ga2 = P["beta_1"], P["beta_2"], P["gamma_1"], P["gamma_2"]
    k11, k12, k21, k22 = P["k_11"], P["k_12"], P["k_21"], P["k_22"]
    si1, si2, al0, al1 = P["sigma_1"], P["sigma_2"], P["alpha_0"], P["alpha_1"]
    n_front = m * g * a / (a + b) / 2  # normal load per wheel, N (the nominal model's)
    n_rear = m * g * b / (a + b) / 2
    I0 = m * x0 * x0 + I  # nominal M0 = diag(m, I0)
    mp, Ip = P["plant_m"], P["plant_I"]  # the true plant's mass and inertia
    np_front, np_rear = mp * g * a / (a + b) / 2, mp * g * b / (a + b) / 2
    L, gam_icr = P["icr_observer_gain"], P["icr_adaptation_gain"]
    lam, vmax, wmax = P["command_bandwidth"], P["v_c_max"], P["omega_c_max"]
    vrate, wrate = P["v_c_rate_max"], P["omega_c_rate_max"]

    def friction(
        v: Any, w: Any, xi: Any, mux: Any, muy: Any, n_front: Any, n_rear: Any
    ) -> tuple[Any, Any]:
        """R~ = (F_x, -x_icr F_y + M_r) with sgn friction at the four wheels, axle loads
        n_front, n_rear per wheel."""
        vy = -xi * w
        # wheels 1 (-a, c), 2 (b, c), 3 (b, -c), 4 (-a, -c)
        r1x, r1y = mux * n_rear * sgn(v - w * c), muy * n_rear * sgn(vy - w * a)
        r2x, r2y = mux * n_front * sgn(v - w * c), muy * n_front * sgn(vy + w * b)
        r3x, r3y = mux * n_front * sgn(v + w * c), muy * n_front * sgn(vy + w * b)
        r4x, r4y = mux * n_rear * sgn(v + w * c), muy * n_rear * sgn(vy - w * a)
        fx = r1x + r2x + r3x + r4x
        fy = r1y + r2y + r3y + r4y
        mz = (-a * r1y - c * r1x) + (b * r2y - c * r2x) + (b * r3y + c * r3x) + (-a * r4y + c * r4x)
        return fx, -xi * fy + mz

    friction = jit(friction)

    # mp, Ip default to the scenario's: the single run omits them (Numba then folds them as
    # constants, like every other parameter); the batch passes each sample's
    def rhs(x: Any, w_: Any, mp: Any = mp, Ip: Any = Ip) -> tuple[Any, ...]:
        X, Y, th, Xr, Yr, thr, v, w = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7]
        ez1, ez2, b01, b02, b11, b12 = x[8], x[9], x[10], x[11], x[12], x[13]
        Xh, Yh, xh, vcf, wcf = x[14], x[15], x[16], x[17], x[18]
        mux, muy, xi, xid, td1, td2 = w_[0], w_[1], w_[2], w_[3], w_[4], w_[5]
        vr, wr, vrd, wrd = w_[6], w_[7], w_[8], w_[9]
        ct, st = cos(th), sin(th)
        ctr, str_ = cos(thr), sin(thr)
        dX, dY = Xr - X, Yr - Y
        ex, ey = ct * dX + st * dY, -st * dX + ct * dY
        ce, se = ctr * ct + str_ * st, str_ * ct - ctr * st  # cos, sin of e_theta
        exd = ey * w - v + vr * ce
        eyd = -ex * w + x0 * w + vr * se
        ethd = wr - w
        zc1 = kx * ex + vr * ce
        zc2 = wr + ky * vr * ey + kth * vr * se
        zcdd1 = kx * exd - vr * se * ethd + vrd * ce
        zcdd2 = wrd + ky * (vrd * ey + vr * eyd) + kth * (vrd * se + vr * ce * ethd)
        wz1, wz2 = zc1 - v, zc2 - w
        a1, a2 = abs(wz1), abs(wz2)
        s1 = be1 * ez1 + a1**ga1 * sgn(wz1)
        s2 = be2 * ez2 + a2**ga2 * sgn(wz2)
        R01, R02 = friction(v, w, x0, mu_x0, mu_y0, n_front, n_rear)
        # u_eq = beta/gamma |wz|^(2-gamma) sgn(wz) + z_c_ddot + M0^-1 (C0 eta + R0)
        ueq1 = be1 / ga1 * a1 ** (2 - ga1) * sgn(wz1) + zcdd1 + (m * x0 * w * w + R01) / m
        ueq2 = be2 / ga2 * a2 ** (2 - ga2) * sgn(wz2) + zcdd2 + (-m * x0 * w * v + R02) / I0
        av, aw = abs(v), abs(w)
        ur1 = k11 * s1 + k21 * abs(s1) ** si1 * sgn(s1) + b01 + av * b11
        ur2 = k12 * s2 + k22 * abs(s2) ** si2 * sgn(s2) + b02 + aw * b12
        F, Mz = m * (ueq1 + ur1), I0 * (ueq2 + ur2)
        tauL, tauR = r / (2 * c) * (c * F - Mz), r / (2 * c) * (c * F + Mz)  # B~^-1 M0 u
        g1 = ga1 * a1 ** (ga1 - 1) * abs(s1)
        g2 = ga2 * a2 ** (ga2 - 1) * abs(s2)
        # the plant: M~ eta_dot = B~ tau - C~ eta - R~ - tau_d, M~ = diag(m, m x_icr^2 + I)
        # with the true plant's m, I
        R1, R2 = friction(v, w, xi, mux, muy, np_front, np_rear)
        f1 = (tauL + tauR) / r - mp * xi * w * w - R1 - td1
        f2 = c * (tauR - tauL) / r - mp * xi * (-w * v + xid * w) - R2 - td2
        vd, wd = f1 / mp, f2 / (mp * xi * xi + Ip)
        # the X_ICR observer: p_hat_dot = S(theta, x_icr_hat) eta + L (p - p_hat)
        eX, eY = X - Xh, Y - Yh
        Xh_d, Yh_d = ct * v + xh * w * st + L * eX, st * v - xh * w * ct + L * eY
        xh_d = gam_icr * w * (st * eX - ct * eY)
        # the command filter's states follow the clamped (17) at bounded rates
        t1, t2 = fmin(fmax(zc1, -vmax), vmax), fmin(fmax(zc2, -wmax), wmax)
        vcf_d = fmin(fmax(lam * (t1 - vcf), -vrate), vrate)
        wcf_d = fmin(fmax(lam * (t2 - wcf), -wrate), wrate)
        return (
            ct * v + xi * st * w, st * v - xi * ct * w, w,
            vr * ctr, vr * str_, wr,
            vd, wd, wz1, wz2, g1 / al0, g2 / al1, g1 * av / al1, g2 * aw / al1,
            Xh_d, Yh_d, xh_d, vcf_d, wcf_d,
        )  # fmt: skip

    return rhs


def final_position_error(X: np.ndarray) -> float:
    """|(X_ref - X, Y_ref - Y)| at the last column of X (NX, n+1), m."""
    return float(math.hypot(X[3, -1] - X[0, -1], X[4, -1] - X[1, -1]))


Runner = Callable[[], np.ndarray]


def numba_runner(x0: np.ndarray, W: np.ndarray, h: float, p: np.ndarray) -> tuple[float, Runner]:
    """A Numba @njit scalar RK4 loop recording the state every step.

    Returns (compile seconds, run) where run() simulates the 50 s and returns X (NX, n+1).
    """
    numba = importlib.import_module("numba")  # optional (bench extra); untyped

    @numba.njit(cache=False)
    def sgn(x: float) -> float:
        return 1.0 if x > 0 else (-1.0 if x < 0 else 0.0)

    rhs = numba.njit(_make_rhs(math.sin, math.cos, sgn, p, numba.njit))

    @numba.njit(cache=False)
    def run(x0: np.ndarray, Wt: np.ndarray, h: float, X: np.ndarray) -> None:
        # X (n+1, NX) and Wt (3n, 10) row-major: each step reads and writes contiguous rows
        n = X.shape[0] - 1
        x = x0.copy()
        t = np.empty(NX)
        X[0] = x
        for k in range(n):
            k1 = rhs(x, Wt[3 * k])
            for i in range(NX):
                t[i] = x[i] + h / 2 * k1[i]
            k2 = rhs(t, Wt[3 * k + 1])
            for i in range(NX):
                t[i] = x[i] + h / 2 * k2[i]
            k3 = rhs(t, Wt[3 * k + 1])
            for i in range(NX):
                t[i] = x[i] + h * k3[i]
            k4 = rhs(t, Wt[3 * k + 2])
            for i in range(NX):
                x[i] = x[i] + h / 6 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i])
            X[k + 1] = x

    n = W.shape[1] // 3
    Wt = np.ascontiguousarray(W.T)
    x0 = np.array(x0, dtype=float)
    t0 = time.perf_counter()
    run(x0, Wt[:3], h, np.empty((2, NX)))  # compiles
    compile_s = time.perf_counter() - t0

    def go() -> np.ndarray:
        X = np.empty((n + 1, NX))
        run(x0, Wt, h, X)
        return X.T

    return compile_s, go


def numba_batch_runner(
    x0: np.ndarray,
    plant_mi: np.ndarray,
    edits: np.ndarray,
    rows: np.ndarray,
    h: float,
    t_after: float,
    p: np.ndarray,
) -> tuple[float, Callable[[], np.ndarray]]:
    """The study as one would batch it by hand: a Numba ``@njit(parallel=True)`` prange over
    samples, each an RK4 loop like :func:`numba_runner`'s keeping only its final state and
    its largest position error after the transient.

    x0 (ns, NX) start states; plant_mi (ns, 2) each sample's true mass and inertia; edits
    (ns, len(layout.BATCH_EDITS)) and rows (layout.BATCH_ROWS, 3n + 1): the sample's
    exogenous signals as the C batch builds them (base rows plus each sample's offsets,
    disturbance window and reference). Returns (compile seconds, run) where run() gives
    (ns, NX + 1): final state, max |e| after the transient.
    """
    numba = importlib.import_module("numba")  # optional (bench extra); untyped

    @numba.njit(cache=False)
    def sgn(x: float) -> float:
        return 1.0 if x > 0 else (-1.0 if x < 0 else 0.0)

    rhs = numba.njit(_make_rhs(math.sin, math.cos, sgn, p, numba.njit))
    R = {k: i for i, k in enumerate(layout.BATCH_ROWS)}
    C = {k: i for i, k in enumerate(layout.BATCH_EDITS)}
    r_mu = (R["mu_x"], R["mu_y"], R["x_icr"])
    r_delta = (R["delta_mu_x"], R["delta_mu_y"], R["delta_x_icr"])
    c_mode = (C["mu_x_mode"], C["mu_y_mode"], C["x_icr_mode"])
    c_nom = (C["mu_x_nominal"], C["mu_y_nominal"], C["x_icr_nominal"])
    c_off = (C["mu_x_offset"], C["mu_y_offset"], C["x_icr_offset"])
    r_t, r_rate, r_dot = R["t"], R["x_icr_rate"], R["x_icr_dot"]
    r_d1, r_d2 = R["tau_d1"], R["tau_d2"]
    c_dm, c_a, c_t0, c_t1 = (C[k] for k in ("disturbance_mode", "disturbance_amplitude",
                                             "disturbance_t0", "disturbance_t1"))  # fmt: skip
    nw = len(layout.EXOGENOUS)

    @numba.njit(cache=False)
    def column(Bt: np.ndarray, e: np.ndarray, c: int, w: np.ndarray) -> None:
        for q in range(nw):
            w[q] = Bt[c, q]
        for i in range(3):
            if e[c_mode[i]] == 1.0:
                w[r_mu[i]] = e[c_nom[i]] + (e[c_off[i]] + Bt[c, r_delta[i]])
        if e[c_mode[2]] == 1.0:
            w[r_dot] = Bt[c, r_rate]
        if e[c_dm] == 1.0:
            t = Bt[c, r_t]
            on = 1.0 if e[c_t0] <= t <= e[c_t1] else 0.0
            w[r_d1] = w[r_d2] = e[c_a] * on

    @numba.njit(parallel=True, cache=False)
    def run(X0: np.ndarray, MI: np.ndarray, E: np.ndarray, Bt: np.ndarray, n: int,
            out: np.ndarray) -> None:  # fmt: skip
        for s in numba.prange(X0.shape[0]):
            x = X0[s].copy()
            t = np.empty(NX)
            w = np.empty((3, nw))
            mp, Ip = MI[s, 0], MI[s, 1]
            worst = 0.0
            for k in range(n):
                for j in range(3):
                    column(Bt, E[s], 3 * k + j, w[j])
                k1 = rhs(x, w[0], mp, Ip)
                for i in range(NX):
                    t[i] = x[i] + h / 2 * k1[i]
                k2 = rhs(t, w[1], mp, Ip)
                for i in range(NX):
                    t[i] = x[i] + h / 2 * k2[i]
                k3 = rhs(t, w[1], mp, Ip)
                for i in range(NX):
                    t[i] = x[i] + h * k3[i]
                k4 = rhs(t, w[2], mp, Ip)
                for i in range(NX):
                    x[i] = x[i] + h / 6 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i])
                if (k + 1) * h >= t_after:
                    # the error of the tracked point in the robot frame has the same length
                    e_ = math.hypot(x[3] - x[0], x[4] - x[1])
                    worst = max(worst, e_)
            out[s, :NX] = x
            out[s, NX] = worst

    n = (rows.shape[1] - 1) // 3
    Bt = np.ascontiguousarray(rows.T)  # (3n + 1, rows): each column one contiguous row
    X0 = np.ascontiguousarray(x0, dtype=float)
    MI = np.ascontiguousarray(plant_mi, dtype=float)
    E = np.ascontiguousarray(edits, dtype=float)
    t0 = time.perf_counter()
    run(X0[:1], MI[:1], E[:1], Bt, 2, np.empty((1, NX + 1)))  # compiles
    compile_s = time.perf_counter() - t0

    def go() -> np.ndarray:
        out = np.empty((X0.shape[0], NX + 1))
        run(X0, MI, E, Bt, n, out)
        return out

    return compile_s, go


def bench_numba_batch(n: int, seed: int = 1) -> dict[str, Any]:
    """The samples of the study above (paper_mc, --seed 1) through the Numba prange batch of
    :func:`numba_batch_runner`, compile time excluded; {} when Numba is not installed."""
    import sys

    from ssmr_codegen.runtime import batch, config, sampling

    s, extras = config.load_with_extras("paper_mc", [])
    spec = sampling.parse_spec(s.source, extras["montecarlo"])
    signals = batch.BaseSignals(s)
    values = [sampling.draw(spec, seed, i) for i in range(n)]
    applied = [sampling.apply(s, v, (seed, i)).scenario for i, v in enumerate(values)]
    x0 = np.array([a.initial_state() for a in applied])
    i_m, i_I = layout.PARAMS.index("plant_m"), layout.PARAMS.index("plant_I")
    plant = np.array([[a.params()[i_m], a.params()[i_I]] for a in applied])
    edits = np.array([signals.edits(v) for v in values])
    sim = s.simulation
    try:
        compile_s, run = numba_batch_runner(
            x0, plant, edits, signals.base_rows(), sim.dt, sim.transient, s.params()
        )
    except ImportError as exc:
        print(f"bench: skipping the Numba batch ({exc})", file=sys.stderr)
        return {}
    t0 = time.perf_counter()
    out = run()
    wall = time.perf_counter() - t0
    return {
        "numba_batch_runs": n,
        "numba_batch_s": wall,
        "numba_batch_compile_s": compile_s,
        "numba_batch_runs_per_s": n / wall,
        "numba_batch_median_max_error_m": float(np.median(out[:, -1])),
    }


def jax_runner(x0: np.ndarray, W: np.ndarray, h: float, p: np.ndarray) -> tuple[float, Runner]:
    """JAX jit + lax.scan, float64 on CPU, recording the state every step.

    Returns (compile seconds, run) where run() simulates the 50 s and returns X (NX, n+1).
    """
    jax = importlib.import_module("jax")  # optional (bench extra); untyped

    jax.config.update("jax_enable_x64", True)
    jnp = importlib.import_module("jax.numpy")

    rhs = _make_rhs(jnp.sin, jnp.cos, jnp.sign, p, fmin=jnp.minimum, fmax=jnp.maximum)

    def f(x: Any, w: Any) -> Any:
        return jnp.stack(rhs(x, w))

    def step(x: Any, w3: Any) -> tuple[Any, Any]:
        k1 = f(x, w3[0])
        k2 = f(x + h / 2 * k1, w3[1])
        k3 = f(x + h / 2 * k2, w3[1])
        k4 = f(x + h * k3, w3[2])
        x_next = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x_next, x_next

    def run(x0: Any, Ws: Any) -> Any:
        _, xs = jax.lax.scan(step, x0, Ws)
        return xs

    n = W.shape[1] // 3
    Ws = jnp.asarray(np.ascontiguousarray(W.T.reshape(n, 3, W.shape[0])))
    xj = jnp.asarray(x0, dtype=jnp.float64)
    t0 = time.perf_counter()
    compiled = jax.jit(run).lower(xj, Ws).compile()
    compile_s = time.perf_counter() - t0

    def go() -> np.ndarray:
        xs = compiled(xj, Ws).block_until_ready()
        return np.concatenate([np.asarray(x0)[:, None], np.asarray(xs).T], axis=1)

    return compile_s, go
