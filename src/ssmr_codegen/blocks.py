"""Building blocks of the argument layout: named entries, blocks and option enums.

Standard library only: the runtime imports this without SymPy or CasADi. The layout
itself (which blocks exist, in which order) is :mod:`ssmr_codegen.layout`; the control
laws declare their own blocks with these types (:mod:`ssmr_codegen.controllers`).
"""

from __future__ import annotations

import enum
import re
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cached_property


class Option(enum.Enum):
    """An option of the generated code: the member value is the selector number passed in
    the packed vector (a small integer stored as a double), the lower-case member name is
    the user-facing word in scenario files. New members are appended, so numbers stay."""

    @property
    def label(self) -> str:
        return self.name.lower()

    @classmethod
    def labels(cls) -> tuple[str, ...]:
        """The user-facing names, in selector order."""
        return tuple(m.label for m in sorted(cls, key=lambda m: m.value))

    @classmethod
    def from_label(cls, label: str) -> Option:
        for m in cls:
            if m.label == label:
                return m
        raise ValueError(f"{label!r} is not one of {', '.join(cls.labels())}")


@dataclass(frozen=True)
class Entry:
    """One scalar of a packed argument vector.

    name : the packed name (also the C index constant, upper-cased).
    unit : SI unit, "" if dimensionless.
    lo, hi : admissible range (closed unless ``open_range``), None if not checked here.
    source : where a scenario holds it, "section.field" or "section.field[i]"; "" if the
        runtime computes it.
    option : the enum of an option entry (its value is the member's selector number).
    default : a documented default (the paper's value), None if there is none.
    doc : one line on what it is.
    """

    name: str
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    source: str = ""
    option: type[Option] | None = None
    default: float | str | None = None
    doc: str = ""
    open_range: bool = False

    @cached_property  # packing a run's parameters reads it for every entry
    def section_field(self) -> tuple[str, str, int | None]:
        """(section, field, index or None) of :attr:`source`."""
        m = re.fullmatch(r"(\w+)\.(\w+)(?:\[(\d+)\])?", self.source)
        if m is None:
            raise ValueError(f"{self.name}: no scenario source")
        return m.group(1), m.group(2), None if m.group(3) is None else int(m.group(3))

    @property
    def c_name(self) -> str:
        """The name as a C identifier fragment, e.g. K_X, THETA_REF."""
        return re.sub(r"\W", "_", self.name).upper()


@dataclass(frozen=True)
class Block:
    """An ordered, named argument block (one vector argument of the generated code)."""

    name: str
    entries: tuple[Entry, ...]
    doc: str = ""

    def __post_init__(self) -> None:
        names = self.names
        if len(set(names)) != len(names):
            raise ValueError(f"block {self.name}: duplicate names in {names}")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(e.name for e in self.entries)

    def __len__(self) -> int:
        return len(self.entries)

    def __iter__(self) -> Iterator[Entry]:
        return iter(self.entries)

    def index(self, name: str) -> int:
        """Position of ``name``; KeyError (not ValueError) naming the block if absent."""
        for i, e in enumerate(self.entries):
            if e.name == name:
                return i
        raise KeyError(f"{name!r} is not in block {self.name} ({', '.join(self.names)})")

    def entry(self, name: str) -> Entry:
        return self.entries[self.index(name)]

    def slice(self, *names: str) -> slice:
        """The contiguous slice holding ``names`` in this order (ValueError otherwise)."""
        idx = [self.index(n) for n in names]
        if idx != list(range(idx[0], idx[0] + len(idx))):
            raise ValueError(f"{names} are not contiguous in block {self.name}")
        return slice(idx[0], idx[-1] + 1)


def entries(names: str, unit: str = "", source: str = "", **kw: object) -> tuple[Entry, ...]:
    """Entries for space-separated ``names`` sharing a unit and range.

    A ``source`` of "section.field" with several names maps them to field[0], field[1], ...
    """
    parts = names.split()
    out = []
    for i, n in enumerate(parts):
        src = f"{source}[{i}]" if source and len(parts) > 1 else source
        out.append(Entry(n, unit, source=src, **kw))  # type: ignore[arg-type]
    return tuple(out)
