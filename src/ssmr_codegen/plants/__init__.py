"""Plants as plug-ins: what runs the robot's physics under the controller.

``[plant] model`` picks one of :data:`DECLARATIONS`. The ``constrained`` plant is the
paper's (X_ICR imposed by the constraint (2)), generated to C with the controller and run
by :mod:`ssmr_codegen.runtime.engine`; another plant names the module whose ``run`` has the
interface of :func:`ssmr_codegen.runtime.engine.run` and the signals it records besides the
shared ones. Standard library only: the schema and the report read this without the engine.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PlantDeclaration:
    """name: the ``[plant] model`` word; runner: dotted module with ``run(scenario, lib,
    on_block, on_progress, signals, variant) -> RunInfo`` (None: the engine's own loop);
    signals: (name, unit, doc) of the rows it records besides layout.STATE/SIGNALS and the
    sampled extras; sampled: whether the controller runs as the firmware step."""

    name: str
    runner: str | None
    signals: tuple[tuple[str, str, str], ...] = ()
    sampled: bool = False
    doc: str = ""

    @property
    def signal_names(self) -> tuple[str, ...]:
        return tuple(s[0] for s in self.signals)


def _mujoco() -> PlantDeclaration:
    from ssmr_codegen.plants import mujoco

    return PlantDeclaration(
        name="mujoco",
        runner="ssmr_codegen.plants.mujoco.run",
        signals=mujoco.SIGNALS,
        sampled=True,
        doc=mujoco.__doc__ or "",
    )


DECLARATIONS: dict[str, PlantDeclaration] = {
    "constrained": PlantDeclaration(
        "constrained", None, doc="the paper's plant: X_ICR imposed by the constraint (2)"
    ),
    "mujoco": _mujoco(),
}
DEFAULT = "constrained"
