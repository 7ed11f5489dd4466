"""Sampling of the scenario's schedules into the exogenous signals w(t) (layout.EXOGENOUS).

Nothing is cached: sampled signals are passed explicitly, and long runs sample them block
by block (:func:`exogenous_blocks`).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from ssmr_codegen import layout
from ssmr_codegen.runtime import expr, trajectory
from ssmr_codegen.runtime.schema import SAMPLE_BLOCK_STEPS, SIGNAL_RANGES, ConfigError, Scenario


def sample_times(s: Scenario, k0: int = 0, k1: int | None = None) -> np.ndarray:
    """The RK4 sample times t_k, t_k + h/2, t_k + h for steps k0 <= k < k1, shape (3 (k1-k0),)."""
    h = s.simulation.dt
    t = np.arange(k0, s.n_steps if k1 is None else k1) * h
    return np.stack([t, t + h / 2, t + h], axis=1).ravel()


#: the scenario key each row of w comes from (blamed when a row is out of range)
SOURCE_OF_ROW = tuple(e.source for e in layout.EXOGENOUS_BLOCK)


def exogenous(s: Scenario, t: np.ndarray, file: str = "") -> np.ndarray:
    """w(t) (layout.EXOGENOUS) at the times ``t``, shape (10, len(t)), Fortran order.

    Raises ConfigError if a schedule leaves its admissible range at any of these times.
    """
    u, n = s.uncertainty, s.nominal
    parts = {
        k: expr.parse(getattr(u, k))(t)
        for k in ("delta_mu_x", "delta_mu_y", "delta_x_icr", "delta_tau_d")
    }
    if s.trajectory is None:
        v_ref = expr.parse(s.reference.v_ref)(t)
        w_ref = expr.parse(s.reference.omega_ref)(t)
    else:  # a path, table or waypoints reference, already resolved to these signals
        sig = s.trajectory.evaluate(t)
        v_ref = expr.Dual(sig[3], sig[5])
        w_ref = expr.Dual(sig[4], sig[6])
    x_icr = n.x_icr0 + parts["delta_x_icr"].val
    by_name = {
        "mu_x": n.mu_x0 + parts["delta_mu_x"].val,
        "mu_y": n.mu_y0 + parts["delta_mu_y"].val,
        "x_icr": x_icr,
        "x_icr_dot": parts["delta_x_icr"].der,
        "tau_d1": parts["delta_tau_d"].val,
        "tau_d2": parts["delta_tau_d"].val,
        "v_ref": v_ref.val,
        "omega_ref": w_ref.val,
        "v_ref_dot": v_ref.der,
        "omega_ref_dot": w_ref.der,
    }
    rows = [np.broadcast_to(by_name[k], t.shape) for k in layout.EXOGENOUS]
    W = np.asfortranarray(np.vstack(rows))
    check_exogenous(s, W, t, file)
    trajectory.check_limits(s.reference, by_name, t, file or s.source)
    return W


def check_exogenous(s: Scenario, W: np.ndarray, t: np.ndarray, file: str = "") -> None:
    """Raise ConfigError if w (10, len(t)) at the times ``t`` leaves its admissible range."""
    u = s.uncertainty
    x_icr = W[layout.EXOGENOUS.index("x_icr")]
    bad = ~np.isfinite(W)
    if bad.any():
        i, k = np.argwhere(bad)[0]
        key = _blamed(s, SOURCE_OF_ROW[int(i)])
        what = "its time derivative" if layout.EXOGENOUS[int(i)].endswith("_dot") else "it"
        raise ConfigError(file, key, _source_of(s, key), f"{what} is not finite at t = {t[k]:g} s")
    r = s.robot
    out = (x_icr <= -r.a) | (x_icr >= r.b)
    if out.any():
        k = int(np.argmax(out))
        raise ConfigError(
            file,
            "uncertainty.delta_x_icr",
            u.delta_x_icr,
            f"makes X_ICR = {x_icr[k]:g} m at t = {t[k]:g} s; X_ICR must stay in "
            f"(-a, b) = ({-r.a:g}, {r.b:g})",
        )
    for name, (lo, hi) in SIGNAL_RANGES.items():
        row = layout.EXOGENOUS.index(name)
        outside = (W[row] < lo) | (W[row] > hi)
        if outside.any():
            k = int(np.argmax(outside))
            key = _blamed(s, SOURCE_OF_ROW[row])
            raise ConfigError(
                file,
                key,
                _source_of(s, key),
                f"makes {name} = {W[row, k]:g} at t = {t[k]:g} s; {name} must stay in "
                f"[{lo:g}, {hi:g}]",
            )


def rk4_exogenous(s: Scenario, k0: int = 0, k1: int | None = None) -> np.ndarray:
    """w at the RK4 sample times of steps k0 <= k < k1 (default: the whole run), (10, 3 (k1-k0)).

    Column 3 j + i is stage i (t, t + h/2, t + h) of step k0 + j. Nothing is cached: sampled
    signals are passed explicitly, and long runs sample them block by block.
    """
    return exogenous(s, sample_times(s, k0, k1), s.source)


def exogenous_blocks(s: Scenario, block: int = SAMPLE_BLOCK_STEPS) -> Iterator[np.ndarray]:
    """rk4_exogenous of consecutive blocks of ``block`` steps covering the run."""
    for k0 in range(0, s.n_steps, block):
        yield rk4_exogenous(s, k0, min(k0 + block, s.n_steps))


def validate_schedules(s: Scenario) -> None:
    """Check every value the schedules reach at the RK4 sample times and at t = T."""
    for _ in exogenous_blocks(s):
        pass
    exogenous(s, np.array([s.n_steps * s.simulation.dt]), s.source)


def _blamed(s: Scenario, key: str) -> str:
    """The scenario key behind a row: a resolved reference blames its own key."""
    if s.trajectory is not None and key.startswith("reference."):
        return str(s.trajectory.key)
    return key


def _source_of(s: Scenario, key: str) -> str:
    section, name = key.split(".")
    return str(getattr(getattr(s, section), name))
