"""The Spec: one scenario made consistent once, with everything its consumers derive from it.

A loaded scenario (:class:`ssmr_codegen.runtime.schema.Scenario`) is the file's data, typed.
The :class:`Spec` built from it holds what every stage would otherwise recompute: the law's
declaration, the options as enum members (no stage compares option words), the tracked
point, the control period, the packed vectors. It is frozen and built once per scenario
(:meth:`Spec.of` caches it), so the engine, the analysis, the report and the exporters read
the same numbers.

Standard library and NumPy only: the runtime and the exporters import it without SymPy.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from types import MappingProxyType
from typing import Any

import numpy as np

from ssmr_codegen import layout
from ssmr_codegen.blocks import Option
from ssmr_codegen.controllers import DECLARATIONS, Declaration
from ssmr_codegen.options import Friction, Kinematics, NominalModel


class Control(Option):
    """Where the law runs: inside every RK4 stage, or once per period with a ZOH."""

    CONTINUOUS = 0
    SAMPLED = 1


@dataclass(frozen=True)
class Options:
    """The scenario's option words as enum members.

    law : the chosen law's own options (its declaration's), by name.
    """

    nominal_model: NominalModel
    friction: Friction
    kinematics: Kinematics
    plant_friction: Friction
    control: Control
    anti_windup: layout.AntiWindup
    law: Mapping[str, Option]

    @property
    def sampled(self) -> bool:
        return self.control is Control.SAMPLED


def _member(option: type[Option], word: str) -> Any:
    return option.from_label(word)


def tracked_point_x(kinematics: Kinematics, scenario: Any) -> float:
    """Body x (m, forward from the centre of mass) of the point the kinematic loop tracks:
    0 (``com``), X_ICR0 (``icr_point``), ``controller.point_x`` (``point``). ``icr_estimate``
    tracks a point that moves with the online estimate x_icr_hat; the metrics take its start,
    ``initial.x_icr_hat`` (nominal.x_icr0 when a file leaves it out)."""
    if kinematics is Kinematics.ICR_POINT:
        return float(scenario.nominal.x_icr0)
    if kinematics is Kinematics.POINT:
        return float(scenario.controller.point_x)
    if kinematics is Kinematics.ICR_ESTIMATE:
        start = scenario.initial.x_icr_hat
        return float(scenario.nominal.x_icr0 if start is None else start)
    return 0.0


def tracked_point_label(kinematics: Kinematics, scenario: Any) -> str:
    """What the kinematic loop tracks, in words (the summaries' ``tracked_point``)."""
    if kinematics is Kinematics.ICR_POINT:
        return "icr_point P at x = x_icr0"
    if kinematics is Kinematics.POINT:
        return f"body point at x = {float(scenario.controller.point_x):g} m"
    if kinematics is Kinematics.ICR_ESTIMATE:
        margin = float(scenario.controller.icr_margin)
        return f"point {margin:g} m ahead of the online X_ICR estimate"
    return "centre of mass"


# eq=False: a Spec is built once per scenario (Spec.of), so identity is equality, and
# its NumPy vectors have no boolean ==
@dataclass(frozen=True, eq=False)
class Spec:
    """One scenario, made consistent.

    scenario : the loaded scenario (the file's data).
    law : the declaration of ``[controller] type``.
    options : every option as an enum member.
    point_x : body x of the tracked point, m (0 for the centre of mass).
    period_steps : plant steps dt per control period (1 in continuous mode).
    T_c : control period, s (1 / control_rate; the firmware's step period).
    p : the law's packed parameters (:func:`ssmr_codegen.layout.law_params`), read-only.
    x0 : the initial closed-loop state (layout.STATE), read-only.
    """

    scenario: Any
    law: Declaration
    options: Options
    point_x: float
    period_steps: int
    T_c: float
    p: np.ndarray
    x0: np.ndarray

    @staticmethod
    def of(scenario: Any) -> Spec:
        """The Spec of a (frozen, hashable) scenario, built once."""
        return _build(scenario)

    @property
    def name(self) -> str:
        return str(self.scenario.name)

    @property
    def dt(self) -> float:
        return float(self.scenario.simulation.dt)

    @property
    def n_steps(self) -> int:
        return int(self.scenario.n_steps)

    @property
    def xc0(self) -> np.ndarray:
        """The law's initial states (layout.CONTROLLER_STATES), read-only view of x0."""
        return self.x0[layout.XC]


def _frozen(values: list[float]) -> np.ndarray:
    a = np.array(values, dtype=float)
    a.setflags(write=False)
    return a


# bounded: a study builds one scenario per sample
@lru_cache(maxsize=256)
def _build(s: Any) -> Spec:
    c, sim = s.controller, s.simulation
    law = DECLARATIONS[c.type]
    options = Options(
        nominal_model=_member(NominalModel, c.nominal_model),
        friction=_member(Friction, c.friction),
        kinematics=_member(Kinematics, c.kinematics),
        plant_friction=_member(Friction, s.plant.friction),
        control=_member(Control, sim.control),
        anti_windup=_member(layout.AntiWindup, s.actuator.anti_windup),
        law=MappingProxyType(
            {e.name: _member(e.option, getattr(c, e.name)) for e in law.options if e.option}
        ),
    )
    sampled = options.control is Control.SAMPLED
    period = max(1, round(1.0 / (sim.control_rate * sim.dt))) if sampled else 1
    return Spec(
        scenario=s,
        law=law,
        options=options,
        point_x=tracked_point_x(options.kinematics, s),
        period_steps=period,
        T_c=1.0 / sim.control_rate,
        p=_frozen(layout.pack_law_params(s)),
        x0=_frozen(layout.pack_state(s)),
    )
