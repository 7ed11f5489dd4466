"""Simulated plants as plug-ins: each one declares its parameters, extra states, extra
outputs and generated set (standard library only, so the runtime can read it).

The controllers always use the paper's nominal model; only the simulated plant changes with
``[plant] model``. ``constrained`` is the paper's plant (X_ICR imposed as a kinematic
constraint, every wheel torque passed to the ground: generated/ssmr_sim.c); ``slip`` is the
planar rigid body on four wheels with tyre forces from slip (:mod:`.slip`).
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
    """

    name: str
    doc: str
    params: Block | None = None
    states: Block | None = None
    outputs: Block | None = None
    generated: str = "ssmr_sim"


CONSTRAINED = PlantDeclaration(
    "constrained",
    "the paper's plant: X_ICR imposed as a constraint, torques passed to the ground",
)


def declarations() -> dict[str, PlantDeclaration]:
    """Every plant by its ``[plant] model`` word (the default first)."""
    from ssmr_codegen.plants.slip import DECLARATION as SLIP

    return {CONSTRAINED.name: CONSTRAINED, SLIP.name: SLIP}


#: the default plant (the paper's)
DEFAULT_PLANT = CONSTRAINED.name
