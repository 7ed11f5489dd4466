"""Control laws as plug-ins.

Each law is a subpackage ``controllers/<name>/``:

* ``__init__.py`` holds its :class:`Declaration` (standard library only, so the runtime and
  the config schema read it without SymPy): its gains with units, ranges and defaults, its
  options as :class:`ssmr_codegen.blocks.Option` enums, its states, its diagnostic signals;
* ``law.py`` holds the symbolic law: ``build(loop)`` returns a :class:`Law` (see
  :mod:`ssmr_codegen.controllers.base`) with the torque, the state rates and the signals,
  written on the shared kinematic loop of :mod:`ssmr_codegen.control`.

The layout, the code generator, the config schema and the runtime packing pick the law up
from :data:`DECLARATIONS`; a scenario selects it with ``[controller] type = "<name>"``.
"""

from __future__ import annotations

from dataclasses import dataclass

from ssmr_codegen.blocks import Block, Entry
from ssmr_codegen.controllers import computed_torque, kanayama_pi, ntsmc, smc


@dataclass(frozen=True)
class Declaration:
    """What a control law adds to the layout.

    name : the ``[controller] type`` word.
    gains : its gains, appended after the shared kinematic gains (k_x, k_y, k_theta).
    options : its option entries (enum-valued), placed right after ``nominal_model``.
    states : its states, appended after the shared q, q_ref, eta.
    signals : its diagnostic signals (names, units).
    record : order of the recorded signals y: names of shared signals
        (:data:`ssmr_codegen.layout.SHARED_SIGNALS`) and of its own signals; every one of
        both must appear once.
    law : dotted name of the module with ``build(loop) -> Law``.
    """

    name: str
    gains: tuple[Entry, ...]
    options: tuple[Entry, ...]
    states: tuple[Entry, ...]
    signals: tuple[Entry, ...]
    record: tuple[str, ...]
    law: str
    doc: str = ""

    def block(self, what: str) -> Block:
        return Block(f"{self.name}.{what}", getattr(self, what))


def _declare(module: object, law: str) -> Declaration:
    return Declaration(
        name=module.NAME,  # type: ignore[attr-defined]
        gains=module.GAINS,  # type: ignore[attr-defined]
        options=module.OPTIONS,  # type: ignore[attr-defined]
        states=module.STATES,  # type: ignore[attr-defined]
        signals=module.SIGNALS,  # type: ignore[attr-defined]
        record=module.RECORD,  # type: ignore[attr-defined]
        law=f"ssmr_codegen.controllers.{law}.law",
        doc=module.__doc__ or "",
    )


DECLARATIONS: dict[str, Declaration] = {
    d.name: d
    for d in (
        _declare(ntsmc, "ntsmc"),
        _declare(kanayama_pi, "kanayama_pi"),
        _declare(computed_torque, "computed_torque"),
        _declare(smc, "smc"),
    )
}
#: the law the generated C implements in ssmr_control/ssmr_sim/ssmr_fast (the paper's)
DEFAULT = ntsmc.NAME
#: the baselines: each has its own generated set generated/ssmr_<name>.c, in the default's
#: state and signal layout, with its gains appended to p (see controllers/baseline.py)
BASELINES = (kanayama_pi.NAME, computed_torque.NAME, smc.NAME)
