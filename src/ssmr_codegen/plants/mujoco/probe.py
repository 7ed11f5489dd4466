"""The bare MuJoCo plant under simple drives, for cross-validation with other plants.

:func:`steady_circling` holds the body's (v, omega) with a PI loop on the side torques and
reports the steady X_ICR, side torques and wheel loads; :func:`torque_step` applies
constant side torques from rest and records the response. Both step the model through
MuJoCo's Python bindings (slow, but these are short runs), with the same plant inputs as
the closed loop of loop.c: the rolling resistance follows the measured normal forces and
the friction coefficients are those of the scenario at t = 0 (no uncertainty schedules, no
disturbance).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ssmr_codegen.plants.mujoco import WHEELS, mjcf
from ssmr_codegen.runtime.schema import Scenario


@dataclass(frozen=True)
class Circling:
    """Averages over the last ``window`` seconds of a steady turn (SI units).

    x_icr: -v_y/omega (m, body x of the point without lateral velocity, CoM = 0);
    tau: side torques (left, right), N m; normal: per wheel (WHEELS), N."""

    v: float
    omega: float
    v_y: float
    x_icr: float
    tau: tuple[float, float]
    normal: tuple[float, ...]
    window: float


@dataclass(frozen=True)
class StepResponse:
    """The response to constant side torques from rest: t (n,), v, omega, v_y (n,) in the
    body frame at the CoM, and X_ICR = -v_y/omega (NaN where |omega| < 1e-3 rad/s)."""

    t: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    v_y: np.ndarray
    x_icr: np.ndarray


class _Plant:
    """The scenario's robot at rest at the origin, heading along X."""

    def __init__(self, s: Scenario) -> None:
        from ssmr_codegen.plants.mujoco import engine as _engine

        mujoco: Any = _engine()

        at_rest = replace(s.initial, q=(0.0, 0.0, 0.0), eta=(0.0, 0.0))
        self.s = replace(s, initial=at_rest)
        self.mj = mujoco
        self.m = mujoco.MjModel.from_xml_string(mjcf.build(self.s))
        self.d = mujoco.MjData(self.m)
        mujoco.mj_forward(self.m, self.d)
        g = mjcf.geometry(self.s)
        self.rolling = g.rolling
        self.r = s.robot.r
        self.dofs = [self.m.joint(w).dofadr[0] for w in WHEELS]
        self.geoms = [self.m.geom(w).id for w in WHEELS]
        root = self.m.joint("root")
        self.qv = int(root.dofadr[0])
        self.body = self.m.body("chassis").id
        self.sub = 1
        # the wheels start just touching (no force yet): the static split until they load
        self.normal = self.normals()
        if self.normal.sum() <= 0:
            self.normal = np.array(g.static_load)

    def normals(self) -> np.ndarray:
        out = np.zeros(len(WHEELS))
        f = np.zeros(6)
        for i in range(self.d.ncon):
            con = self.d.contact[i]
            for k, gid in enumerate(self.geoms):
                if gid in (con.geom[0], con.geom[1]):
                    self.mj.mj_contactForce(self.m, self.d, i, f)
                    out[k] += f[0]
        return out

    def step(self, tau: tuple[float, float]) -> None:
        self.d.ctrl[:] = tau
        for k, dof in enumerate(self.dofs):
            self.m.dof_frictionloss[dof] = self.rolling * self.normal[k] * self.r
        self.mj.mj_step(self.m, self.d)
        self.normal = self.normals()

    def body_velocity(self) -> tuple[float, float, float]:
        """(v, v_y, omega) of the CoM in the body frame (heading projected on the floor)."""
        R = self.d.xmat[self.body].reshape(3, 3)
        hn = math.hypot(R[0, 0], R[1, 0])
        hx, hy = R[0, 0] / hn, R[1, 0] / hn
        lin = self.d.qvel[self.qv : self.qv + 3]
        omega = float((R @ self.d.qvel[self.qv + 3 : self.qv + 6])[2])
        return hx * lin[0] + hy * lin[1], -hy * lin[0] + hx * lin[1], omega

    @property
    def dt(self) -> float:
        return float(self.m.opt.timestep)


def steady_circling(
    s: Scenario,
    v: float = 0.5,
    omega: float = 0.2,
    duration: float = 20.0,
    window: float = 5.0,
    gains: tuple[float, float] = (4.0, 4.0),
) -> Circling:
    """Drive the robot into a steady turn at (v, omega) and average its last ``window`` s.

    The drive is a PI loop on the body's forward velocity and yaw rate, with bandwidth
    ``gains`` (1/s) and the robot's mass and inertia as plant gains, mapped to side torques
    through the paper's input matrix B = (1/r) [[1, 1], [-c, c]]."""
    p = _Plant(s)
    r, c = s.robot.r, s.robot.c
    m = float(s.plant.mass if s.plant.mass is not None else s.robot.m)
    inertia = float(s.plant.inertia if s.plant.inertia is not None else s.robot.I)
    kv, kw = gains
    iv = iw = 0.0
    n = round(duration / p.dt)
    keep = round(window / p.dt)
    acc: dict[str, Any] = {"v": 0.0, "vy": 0.0, "w": 0.0, "tl": 0.0, "tr": 0.0, "N": 0.0}
    for k in range(n):
        vb, vy, wb = p.body_velocity()
        ev, ew = v - vb, omega - wb
        iv += ev * p.dt
        iw += ew * p.dt
        force = m * (2 * kv * ev + kv * kv * iv)  # critically damped PI per channel
        moment = inertia * (2 * kw * ew + kw * kw * iw)
        tau = (r * (force / 2 - moment / (2 * c)), r * (force / 2 + moment / (2 * c)))
        p.step(tau)
        if k >= n - keep:
            acc["v"] += vb
            acc["vy"] += vy
            acc["w"] += wb
            acc["tl"] += tau[0]
            acc["tr"] += tau[1]
            acc["N"] = acc["N"] + p.normal
    vm, vym, wm = acc["v"] / keep, acc["vy"] / keep, acc["w"] / keep
    return Circling(
        v=vm,
        omega=wm,
        v_y=vym,
        x_icr=-vym / wm,
        tau=(acc["tl"] / keep, acc["tr"] / keep),
        normal=tuple(float(x) for x in acc["N"] / keep),
        window=window,
    )


def torque_step(s: Scenario, tau: tuple[float, float], duration: float = 2.0) -> StepResponse:
    """Constant side torques ``tau`` (left, right; N m) from rest for ``duration`` s."""
    p = _Plant(s)
    n = round(duration / p.dt)
    out = np.zeros((n + 1, 3))
    out[0] = p.body_velocity()
    for k in range(n):
        p.step(tau)
        out[k + 1] = p.body_velocity()
    v, vy, w = out[:, 0], out[:, 1], out[:, 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        icr = np.where(np.abs(w) > 1e-3, -vy / w, np.nan)
    return StepResponse(np.arange(n + 1) * p.dt, v, w, vy, icr)
