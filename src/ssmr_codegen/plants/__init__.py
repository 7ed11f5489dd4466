"""Simulated plants as plug-ins: what runs the robot's physics under the controller.

``[plant] model`` picks one of :data:`DECLARATIONS`. The controllers always use the paper's
nominal model; only the simulated plant changes. ``constrained`` is the paper's plant (X_ICR
imposed by the constraint (2), every wheel torque passed to the ground), generated to C with
the controller (generated/ssmr_sim.c) and run by :mod:`ssmr_codegen.runtime.engine`;
``slip`` is the planar rigid body on four wheels with tyre forces from slip (:mod:`.slip`,
generated/ssmr_slip.c); ``mujoco`` is MuJoCo as an independent engine (:mod:`.mujoco`), whose
``run`` has the interface of :func:`ssmr_codegen.runtime.engine.run`. Standard library only:
the schema and the report read this without the engine.
"""

from __future__ import annotations

from dataclasses import dataclass

from ssmr_codegen.blocks import Block


@dataclass(frozen=True)
class PlantDeclaration:
    """One plant.

    name : the word of ``[plant] model``.
    doc : one line on what it is.
    params : its own parameter block (appended to the shared p as a second vector), or None.
    states : the states it appends to the shared state (layout.STATE), or None.
    outputs : the signals it records besides layout.SIGNALS, or None.
    generated : the generated C file (without extension) holding its closed loop.
    runner : dotted module with ``run(scenario, lib, on_block, on_progress, signals,
        variant) -> RunInfo``; None when the engine's own loops run it.
    signals : (name, unit, doc) of the rows a runner records besides layout.STATE/SIGNALS
        and the sampled extras.
    sampled : whether the controller runs as the firmware step on it.
    """

    name: str
    doc: str = ""
    params: Block | None = None
    states: Block | None = None
    outputs: Block | None = None
    generated: str = "ssmr_sim"
    runner: str | None = None
    signals: tuple[tuple[str, str, str], ...] = ()
    sampled: bool = False

    @property
    def signal_names(self) -> tuple[str, ...]:
        return tuple(s[0] for s in self.signals)


CONSTRAINED = PlantDeclaration(
    "constrained",
    "the paper's plant: X_ICR imposed by the constraint (2), torques passed to the ground",
)


def _mujoco() -> PlantDeclaration:
    from ssmr_codegen.plants import mujoco

    return PlantDeclaration(
        name="mujoco",
        runner="ssmr_codegen.plants.mujoco.run",
        signals=mujoco.SIGNALS,
        sampled=True,
        doc=mujoco.__doc__ or "",
    )


def _declarations() -> dict[str, PlantDeclaration]:
    from ssmr_codegen.plants.slip import DECLARATION as SLIP

    return {CONSTRAINED.name: CONSTRAINED, SLIP.name: SLIP, "mujoco": _mujoco()}


#: every plant by its ``[plant] model`` word (the default first)
DECLARATIONS: dict[str, PlantDeclaration] = _declarations()
#: the default plant (the paper's)
DEFAULT = DEFAULT_PLANT = CONSTRAINED.name
