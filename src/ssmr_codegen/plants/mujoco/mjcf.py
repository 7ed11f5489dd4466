"""The MJCF of the robot, built as an element tree from ``[robot]``, ``[plant]`` and
``[mujoco]`` (docs/mujoco.md gives the reasons for each choice).

Frames: the chassis body's origin is the robot's CoM, its x axis forward (the paper's body
frame); the front axle is at x = +b, the rear at x = -a (a = 0.55 m, b = 0.37 m for the
paper: the CoM 0.37 m behind the front axle), the left wheels at y = +c. Every wheel is a
capsule of radius r lying along its axle: MuJoCo's capsule-plane contact puts the first
tangent of the contact frame along the capsule's axis, so the pair friction
[mu_lateral, mu_traction] acts laterally and longitudinally to the wheel.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Any

from ssmr_codegen.plants.mujoco import WHEELS
from ssmr_codegen.runtime.schema import ConfigError, Scenario

#: impedance of the axle's dry friction (rolling resistance): near-hard, so that a robot
#: held by rolling resistance creeps by less than a millimetre per second
AXLE_SOLIMP = (0.99, 0.99, 0.001, 0.5, 2.0)
#: thickness of the chassis plate, m, for its roll and pitch inertia (yaw is robot.I)
CHASSIS_HEIGHT = 0.2


@dataclass(frozen=True)
class Geometry:
    """Where everything sits (m, kg, kg m^2), in the chassis frame (origin: the CoM)."""

    com_height: float  # CoM above the floor
    wheel_xy: tuple[tuple[float, float], ...]  # (x, y) of WHEELS' centres
    wheel_z: float  # wheel centres' z (r - com_height)
    chassis_mass: float
    chassis_com: tuple[float, float, float]
    chassis_inertia: tuple[float, float, float]  # about the chassis' own CoM, body axes
    wheel_mass: float
    wheel_inertia: tuple[float, float, float]  # (perpendicular, spin, perpendicular)
    static_load: tuple[float, ...]  # N per wheel, the static split b/(a+b), a/(a+b)
    mu_lateral: float  # at t = 0 (the uncertainty schedules move it)
    rolling: float


def lateral_mu(s: Scenario) -> float:
    """[plant] mu_lateral, or [nominal] mu_y0 (the base the delta_mu_y schedule adds to)."""
    return s.nominal.mu_y0 if s.plant.mu_lateral is None else s.plant.mu_lateral


def rolling_mu(s: Scenario) -> float:
    """[plant] rolling, or [nominal] mu_x0 (the base the delta_mu_x schedule adds to)."""
    return s.nominal.mu_x0 if s.plant.rolling is None else s.plant.rolling


def geometry(s: Scenario, file: str = "") -> Geometry:
    """The mass distribution that gives the true plant's mass, CoM and yaw inertia."""
    r, p, mj = s.robot, s.plant, s.mujoco
    where = file or s.source or "scenario"
    m = float(p.mass if p.mass is not None else r.m)
    inertia = float(p.inertia if p.inertia is not None else r.I)
    h = p.com_height if p.com_height > 0 else r.r  # no height given: the axle height
    xy = ((r.b, r.c), (r.b, -r.c), (-r.a, r.c), (-r.a, -r.c))
    mw = mj.wheel_mass
    mc = m - 4 * mw
    if mc <= 0:
        raise ConfigError(
            where, "mujoco.wheel_mass", mw, f"four wheels outweigh the robot ({m:g} kg)"
        )
    zw = r.r - h
    # the chassis' CoM balances the wheels' about the robot's CoM (the frame origin)
    com = (-mw * sum(x for x, _ in xy) / mc, 0.0, -4 * mw * zw / mc)
    spin = p.wheel_inertia
    assert spin is not None, "resolve_plant sets the wheel inertia of a contact plant"
    perp = spin / 2  # a disc: the spin axis carries twice a diameter's inertia
    # yaw inertia about the robot's CoM: the chassis' own, shifted, and the wheels'
    izc = inertia - mc * com[0] ** 2 - sum(perp + mw * (x * x + y * y) for x, y in xy)
    if izc <= 1e-6:
        wheels = inertia - izc
        raise ConfigError(
            where,
            "plant.inertia",
            inertia,
            f"must exceed the wheels' own share of the yaw inertia, {wheels:.4g} kg m^2 "
            "(from mujoco.wheel_mass and plant.wheel_inertia)",
        )
    length, width = r.a + r.b, 2 * r.c
    flat = mc * CHASSIS_HEIGHT**2 / 12
    ixx = izc * width**2 / (length**2 + width**2) + flat
    iyy = izc * length**2 / (length**2 + width**2) + flat
    front, rear = r.a / (r.a + r.b), r.b / (r.a + r.b)
    load = tuple(m * r.g * f / 2 for f in (front, front, rear, rear))
    return Geometry(
        com_height=h,
        wheel_xy=xy,
        wheel_z=zw,
        chassis_mass=mc,
        chassis_com=com,
        chassis_inertia=(ixx, iyy, izc),
        wheel_mass=mw,
        wheel_inertia=(perp, spin, perp),
        static_load=load,
        mu_lateral=lateral_mu(s),
        rolling=rolling_mu(s),
    )


def _num(*v: float) -> str:
    return " ".join(repr(float(x)) for x in v)


def _sub(parent: ET.Element, tag: str, **attrs: str) -> ET.Element:
    return ET.SubElement(parent, tag, attrs)


def build(s: Scenario) -> str:
    """The MJCF text (deterministic: the same scenario gives the same bytes)."""
    r, mj, p = s.robot, s.mujoco, s.plant
    g = geometry(s)
    root = ET.Element("mujoco", model=f"ssmr_{s.name}")
    _sub(root, "compiler", angle="radian", inertiafromgeom="false", autolimits="true")
    _sub(
        root,
        "option",
        timestep=_num(mj.timestep),
        gravity=_num(0, 0, -r.g),
        integrator=mj.integrator,
        cone=mj.cone,
        impratio=_num(mj.impratio),
        solver=mj.solver,
        iterations=str(mj.iterations),
        tolerance=_num(mj.tolerance),
    )
    world = _sub(root, "worldbody")
    # contype/conaffinity 0 everywhere: the only contacts are the explicit pairs below
    _sub(
        world, "geom", name="floor", type="plane", size=_num(0, 0, 1), contype="0", conaffinity="0"
    )
    x0, y0, th0 = s.initial.q
    chassis = _sub(
        world,
        "body",
        name="chassis",
        pos=_num(x0, y0, g.com_height),
        quat=_num(math.cos(th0 / 2), 0, 0, math.sin(th0 / 2)),
    )
    _sub(chassis, "freejoint", name="root")
    _sub(
        chassis,
        "inertial",
        pos=_num(*g.chassis_com),
        mass=_num(g.chassis_mass),
        diaginertia=_num(*g.chassis_inertia),
    )
    _sub(
        chassis,
        "geom",
        name="body",
        type="box",
        contype="0",
        conaffinity="0",
        group="1",
        size=_num((r.a + r.b) / 2, r.c * 0.8, CHASSIS_HEIGHT / 4),
        pos=_num((r.b - r.a) / 2, 0, 0),
    )
    half = mj.wheel_width / 2
    for name, (x, y), load in zip(WHEELS, g.wheel_xy, g.static_load, strict=True):
        wheel = _sub(chassis, "body", name=name, pos=_num(x, y, g.wheel_z))
        # rolling resistance mu_x N r as dry friction at the axle (the loop updates it
        # with the wheel's measured normal force
        # with every step), as stiff as the timestep allows: MuJoCo's dry friction is a soft
        # constraint that creeps, the stiffest reference (2 timesteps) creeps ~50x less
        _sub(
            wheel,
            "joint",
            name=name,
            type="hinge",
            axis=_num(0, 1, 0),
            frictionloss=_num(g.rolling * load * r.r),
            solreffriction=_num(2 * mj.timestep, 1),
            solimpfriction=_num(*AXLE_SOLIMP),
        )
        _sub(
            wheel,
            "inertial",
            pos=_num(0, 0, 0),
            mass=_num(g.wheel_mass),
            diaginertia=_num(*g.wheel_inertia),
        )
        _sub(
            wheel,
            "geom",
            name=name,
            type="capsule",
            size=_num(r.r),
            fromto=_num(0, -half, 0, 0, half, 0),
            contype="0",
            conaffinity="0",
        )
    contact = _sub(root, "contact")
    for name in WHEELS:
        # friction: [along the capsule = lateral, across it = traction, spin, roll, roll]
        _sub(
            contact,
            "pair",
            name=name,
            geom1=name,
            geom2="floor",
            condim="3",
            friction=_num(g.mu_lateral, p.mu_traction, 0, 0, 0),
            solref=_num(*mj.solref),
            solimp=_num(*mj.solimp),
        )
    if p.drive == "side":  # front and rear wheels of a side turn together (a chain)
        eq = _sub(root, "equality")
        for front, rear in (("fl", "rl"), ("fr", "rr")):
            _sub(
                eq,
                "joint",
                name=f"{front}_{rear}",
                joint1=front,
                joint2=rear,
                polycoef=_num(0, 1, 0, 0, 0),
            )
    tendon = _sub(root, "tendon")
    for side, (front, rear) in (("left", ("fl", "rl")), ("right", ("fr", "rr"))):
        # a side's torque tau splits evenly: tau/2 on each of its wheels
        fixed = _sub(tendon, "fixed", name=side)
        _sub(fixed, "joint", joint=front, coef=_num(0.5))
        _sub(fixed, "joint", joint=rear, coef=_num(0.5))
    act = _sub(root, "actuator")
    # ctrl is the motor torque; the drive train gears it (the true plant's efficiency)
    eff = r.gear_efficiency if p.gear_efficiency is None else p.gear_efficiency
    for side in ("left", "right"):
        _sub(act, "motor", name=side, tendon=side, gear=_num(r.gear_ratio * eff))
    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n"


def compile_model(s: Scenario) -> object:
    """The MjModel of :func:`build` (MuJoCo's compiler raises ValueError on a bad model)."""
    from ssmr_codegen.plants.mujoco import engine as _engine

    mujoco: Any = _engine()

    return mujoco.MjModel.from_xml_string(build(s))
