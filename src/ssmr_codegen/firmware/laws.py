"""Which generated function each law's firmware step is rendered from, and with what.

Every law of :data:`ssmr_codegen.controllers.DECLARATIONS` with a ``firmware`` stem gets the
same firmware API (``ssmr_config_default``, ``ssmr_init``, ``ssmr_step``, ...): the step
rule (validation, saturation, rate limit, conditional integration) is shared, the law in
it is the law's generated controller. The default law's is ``controller`` of
generated/ssmr_control.c (its frozen build ``controller_fast`` of ssmr_fast.c where the
scenario allows); a baseline's is ``controller_<law>`` of generated/ssmr_<law>.c, which
takes the default's arguments plus its own gains ``law_gains`` (p_law = (p, its gains)).

A law's configuration fields are the entries of its parameter arguments that are not
another law's own gains or options (the baselines ignore the NTSMC's gains in p): those
raw-array entries are packed as 0 and the rendering fails if the law reads one.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

from ssmr_codegen import layout
from ssmr_codegen.blocks import Block
from ssmr_codegen.controllers import DECLARATIONS, DEFAULT
from ssmr_codegen.firmware import fields as fl


@dataclass(frozen=True)
class Array:
    """One raw parameter array of ssmr_params: a parameter argument of the law.

    name : the argument's name (``robot``, ..., ``law_gains``), also the ssmr_params member.
    block : its entries, in order.
    offset : where it starts in the law's packed parameters (layout.law_params).
    prefix : of its index constants, SSMR_<prefix>_<ENTRY>.
    """

    name: str
    block: Block
    offset: int
    prefix: str

    @property
    def names(self) -> tuple[str, ...]:
        return self.block.names


@dataclass(frozen=True)
class LawFirmware:
    """What the firmware of one law is rendered from.

    name : the law (``[controller] type``).
    generated : stem of the generated C file holding its controller (generated/<stem>.c).
    function : the controller function in it; its arguments are q, eta, q_ref, ref, xc,
        then :attr:`arrays` in order.
    fast : the frozen build may use ``controller_fast`` (ssmr_fast.c), the default law's
        specialisation, when the scenario's options are those it is specialised to.
    arrays : the raw parameter arrays.
    foreign : names of raw-array entries that are other laws' own (no field, packed 0).
    sampled : stem of its sampled-data loop, generated/<stem>.c; also the prefix of the C
        symbols the loop exports (``<stem>_init``, ``<stem>_loop``, ...).
    closed_loop : the generated closed loop the sampled loop records the signals with.
    """

    name: str
    generated: str
    function: str
    fast: bool
    arrays: tuple[Array, ...]
    foreign: frozenset[str]
    sampled: str
    closed_loop: str

    @property
    def params(self) -> tuple[str, ...]:
        """The law's packed parameters (layout.law_params)."""
        return layout.law_params(self.name)

    @property
    def fielded(self) -> tuple[tuple[Array, int, str], ...]:
        """(array, index, entry name) of every raw entry that is a configuration field."""
        return tuple(
            (a, i, n) for a in self.arrays for i, n in enumerate(a.names) if n not in self.foreign
        )


#: index-constant prefix per shared array (SSMR_ROBOT_R, SSMR_GAIN_K_X, ...)
_PREFIX = {"robot": "ROBOT", "nominal": "NOMINAL", "gains": "GAIN", "options": "OPTION"}


def with_firmware() -> tuple[str, ...]:
    """The laws that declare a firmware step, in declaration order."""
    return tuple(n for n, d in DECLARATIONS.items() if d.firmware)


@cache
def law(name: str = DEFAULT) -> LawFirmware:
    """The firmware description of law ``name``; ValueError for a law without one."""
    if name not in DECLARATIONS or not DECLARATIONS[name].firmware:
        raise ValueError(
            f"{name!r} has no firmware step (laws with one: {', '.join(with_firmware())})"
        )
    names = layout.law_params(name)
    arrays = [Array(a, block, names.index(block.names[0]), _PREFIX[a]) for a, block in fl.ARRAYS]
    own = layout.LAW_GAINS_BLOCKS.get(name)
    if own is not None:
        arrays.append(Array("law_gains", own, names.index(own.names[0]), "LAW_GAIN"))
    foreign = frozenset(
        e.name
        for other, d in DECLARATIONS.items()
        if other != name
        for e in (*d.gains, *d.options)
        if any(e.name in a.names for a in arrays)
    )
    decl = DECLARATIONS[name]
    default = name == DEFAULT
    return LawFirmware(
        name=name,
        generated="ssmr_control" if default else decl.generated,
        function="controller" if default else f"controller_{name}",
        fast=default,
        arrays=tuple(arrays),
        foreign=foreign,
        sampled=decl.firmware,
        closed_loop="closed_loop" if default else f"closed_loop_{name}",
    )
