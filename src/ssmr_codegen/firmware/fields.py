"""The fields of the firmware's ssmr_config: a view of the parameter registry.

Names come from the layout (:mod:`ssmr_codegen.layout`), units, ranges and docs from the
registry (:mod:`ssmr_codegen.registry`), defaults from the scenario: the packed parameters,
the step's own settings (T_c, tau_max, ... from the scenario's ``[simulation]`` and
``[actuator]``) and the initial controller states. Read at ``make firmware`` time, so a new
gain or option in a declaration becomes a named field (or, if no range is known for it, a
generation error rather than an unchecked field).
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass
from itertools import accumulate
from typing import Any

from ssmr_codegen import layout, registry
from ssmr_codegen.blocks import Block


@dataclass(frozen=True)
class Field:
    """One ssmr_config field. ``array``/``index`` locate it in the packed parameters."""

    name: str
    kind: str  # "real", "int" or "long"
    lo: float
    hi: float
    unit: str
    doc: str
    default: float
    array: str = ""  # robot | nominal | gains | options | "" (firmware) | "xc" (initial)
    index: int = 0
    lo_open: bool = False
    hi_open: bool = False

    @property
    def code(self) -> str:
        return "SSMR_E_PARAM_" + self.name.upper()


#: the packed arrays of ssmr_params, in the order of the law's parameter arguments
ARRAYS = (
    ("robot", layout.ROBOT_BLOCK),
    ("nominal", layout.NOMINAL_BLOCK),
    ("gains", layout.GAINS_BLOCK),
    ("options", layout.OPTIONS_BLOCK),
)
#: option name -> its choices (int fields), from the option enums
OPTION_CHOICES = {
    e.name: e.option.labels() for _, block in ARRAYS for e in block if e.option is not None
}


def _range(e: Any) -> tuple[float, float, str, bool]:
    """(lo, hi, unit, open) of a packed entry, from its record."""
    if e.option is not None:
        return 0, len(e.option.labels()) - 1, "", False
    if e.name == "x_icr0":  # (-a, b); the cross check with a and b is in ssmr_init
        a, b = registry.param("robot.a").hi, registry.param("robot.b").hi
        return -float(a), float(b), e.unit, True  # type: ignore[arg-type]
    section, field, _ = e.section_field
    rec = registry.param(f"{section}.{field}")
    if rec.lo is None or rec.hi is None:
        raise ValueError(f"{e.name}: {rec.key} has no range for the firmware's check")
    return rec.lo, rec.hi, e.unit, rec.open_range


def _doc(e: Any) -> str:
    doc = registry.entry_doc(e)
    if e.option is not None:
        return f"{doc}: SSMR_{e.name.upper()}_*"
    return doc


def model_fields(
    p: list[float],
    arrays: Sequence[tuple[str, Block, int]] | None = None,
    foreign: Collection[str] = (),
) -> list[Field]:
    """Fields packed into the raw arrays, defaults from the packed vector p.

    arrays : (array name, block, offset in p) of the law's parameter arguments; by default
        the shared robot/nominal/gains/options, consecutive from 0.
    foreign : entry names that get no field (another law's own gains and options).
    """
    if arrays is None:
        offsets = accumulate((len(b) for _, b in ARRAYS), initial=0)
        arrays = [(a, b, o) for (a, b), o in zip(ARRAYS, offsets, strict=False)]
    out = []
    for array, block, offset in arrays:
        for i, e in enumerate(block):
            if e.name in foreign:
                continue
            lo, hi, unit, is_open = _range(e)
            kind = "int" if e.option is not None else "real"
            out.append(
                Field(e.name, kind, lo, hi, unit, _doc(e), p[offset + i], array, i, is_open,
                      is_open)
            )  # fmt: skip
    return out


def firmware_fields(scenario: Any) -> list[Field]:
    """The step's own settings (not packed), their defaults from ``scenario``."""
    return [
        Field(f.name, f.kind, f.lo, f.hi, f.unit, f.doc, float(f.value(scenario)),
              lo_open=f.lo_open)
        for f in registry.firmware_settings()
    ]  # fmt: skip


def initial_fields(xc0: list[float]) -> list[Field]:
    """Initial controller states (the law's states, layout.STATE order), name + _0."""
    out = []
    for k, e in enumerate(layout.CONTROLLER.states):
        section, field, _ = e.section_field
        rec = registry.param(f"{section}.{field}")
        lo, hi = float(rec.lo), float(rec.hi)  # type: ignore[arg-type]
        out.append(Field(e.name + "_0", "real", lo, hi, e.unit, f"initial {e.name}", xc0[k],
                         "xc", k))  # fmt: skip
    return out
