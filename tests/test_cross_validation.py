"""The two contact plants agree: the slip plant (derived, generated C) and MuJoCo (an
independent engine) in steady circling and after a torque step.

The slip plant's friction is regularised over ``slip_velocity``; the emergent X_ICR moves
towards the Coulomb limit b as that width shrinks (the x_icr0.force_balance verdict), while
MuJoCo's contact is close to hard Coulomb. At 0.01 m/s the two agree within the targets; at
the default 0.05 m/s the slip plant's X_ICR is 0.16 m, which is that width, not a bug.
"""

from __future__ import annotations

from functools import cache

import numpy as np

from ssmr_codegen.plants.mujoco import probe
from ssmr_codegen.runtime import config, slip

#: the regularisation width at which the slip plant stands for near-Coulomb contact, m/s,
#: and a step its wheel-spin mode is stable with
SLIP = ['plant.model="slip"', "plant.slip_velocity=0.01", "simulation.dt=0.0001",
        "simulation.T=1"]  # fmt: skip


@cache
def _setup() -> slip.PlantSetup:
    return slip.PlantSetup.of(config.load("paper", SLIP))


def test_steady_circling_agrees() -> None:
    """X_ICR within 0.03 m and each side torque within 10 % at the paper's v, omega."""
    mj = probe.steady_circling(config.load("paper_mujoco"), 0.5, 0.2)
    sl = slip.steady_circling(_setup(), 0.5, 0.2)
    assert sl.converged
    assert abs(sl.x_icr - mj.x_icr) <= 0.03, (sl.x_icr, mj.x_icr)
    assert 0.2 < mj.x_icr < 0.37  # ahead of the CoM, behind the front axle (b = 0.37)
    for a, b in zip(sl.tau, mj.tau, strict=True):
        assert abs(a - b) <= 0.1 * abs(b), (sl.tau, mj.tau)


def test_torque_step_agrees() -> None:
    """The yaw rate after a torque step from rest within 10 % over the first second; the
    forward speed within 25 %: MuJoCo's rolling resistance acts on the load it measures
    each step and its soft contacts take up part of the first push, where the slip plant
    uses the static split, so the speeds part by up to a fifth while the turn agrees."""
    tau = (-40.0, 80.0)
    mj = probe.torque_step(config.load("paper_mujoco"), tau, 1.2)
    sl = slip.torque_step(_setup(), *tau, 1.2)
    for t in (0.5, 1.0):
        i, j = np.searchsorted(mj.t, t - 1e-9), np.searchsorted(sl.t, t - 1e-9)
        w_mj, w_sl = mj.omega[i], sl.column("omega")[j]
        v_mj, v_sl = mj.v[i], sl.column("v_x")[j]
        assert abs(w_sl - w_mj) <= 0.1 * abs(w_mj), (t, w_sl, w_mj)
        assert abs(v_sl - v_mj) <= 0.25 * abs(v_mj), (t, v_sl, v_mj)
