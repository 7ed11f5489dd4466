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

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from ssmr_codegen.blocks import Block, Entry
from ssmr_codegen.controllers import computed_torque, kanayama_pi, ntsmc, smc, wheel_pi

#: a law's tuning rule: (bandwidth omega 1/s, diag M0 (kg, kg m^2), reaching-gain bound per
#: channel, the scenario's [robot] (geometry a, b, c, r in m: a wheel-level law needs r, c))
#: -> its gains, by [gains] field, two channels each
TuningRule = Callable[[float, tuple[float, float], tuple[float, float], Any],
                      dict[str, tuple[float, float]]]  # fmt: skip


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
    surface : whether its recorded ``S`` is a sliding surface (else the velocity error
        e_z_dot, and no reaching time or sliding-surface figure is reported).
    lyapunov : the equation of its Lyapunov function ("" if it has none the toolkit checks).
    firmware : stem of its sampled-data loop generated/<firmware>.c, which embeds its
        firmware step (see :mod:`ssmr_codegen.firmware.laws`); the loop's C symbols are
        ``<firmware>_init``, ``<firmware>_loop``, ... "" for a law without a firmware step
        (sampled mode and the firmware and FMU exports then refuse it).
    generated : its generated C set (``generated/<name>.c``).
    tuning : its bandwidth tuning rule, None for a law tuned by hand (the paper's gains).
    presets : named variants: preset name -> the shipped scenario whose ``[controller]``
        options it takes (the law and its gains stay the scenario's own).
    gain_options : gains that act only under one option value: gain name -> (option,
        value); a tuner leaves such a gain alone unless the scenario selects that value.
    """

    name: str
    gains: tuple[Entry, ...]
    options: tuple[Entry, ...]
    states: tuple[Entry, ...]
    signals: tuple[Entry, ...]
    record: tuple[str, ...]
    law: str
    doc: str = ""
    surface: bool = True
    lyapunov: str = ""
    firmware: str = ""
    generated: str = ""
    tuning: TuningRule | None = None
    presets: Mapping[str, str] = field(default_factory=lambda: MappingProxyType({}))
    gain_options: Mapping[str, tuple[str, str]] = field(
        default_factory=lambda: MappingProxyType({})
    )

    def block(self, what: str) -> Block:
        return Block(f"{self.name}.{what}", getattr(self, what))


def _declare(module: object, law: str) -> Declaration:
    m: object = module
    return Declaration(
        name=m.NAME,  # type: ignore[attr-defined]
        gains=m.GAINS,  # type: ignore[attr-defined]
        options=m.OPTIONS,  # type: ignore[attr-defined]
        states=m.STATES,  # type: ignore[attr-defined]
        signals=m.SIGNALS,  # type: ignore[attr-defined]
        record=m.RECORD,  # type: ignore[attr-defined]
        law=f"ssmr_codegen.controllers.{law}.law",
        doc=m.__doc__ or "",
        surface=getattr(m, "SURFACE", True),
        lyapunov=getattr(m, "LYAPUNOV", ""),
        firmware=getattr(m, "FIRMWARE", f"ssmr_sampled_{law}"),
        generated=getattr(m, "GENERATED", f"ssmr_{law}"),
        tuning=getattr(m, "tuning", None),
        presets=MappingProxyType(dict(getattr(m, "PRESETS", {}))),
        gain_options=MappingProxyType(dict(getattr(m, "GAIN_OPTIONS", {}))),
    )


DECLARATIONS: dict[str, Declaration] = {
    d.name: d
    for d in (
        _declare(ntsmc, "ntsmc"),
        _declare(kanayama_pi, "kanayama_pi"),
        _declare(computed_torque, "computed_torque"),
        _declare(smc, "smc"),
        _declare(wheel_pi, "wheel_pi"),
    )
}
#: the law the generated C implements in ssmr_control/ssmr_sim/ssmr_fast (the paper's)
DEFAULT = ntsmc.NAME
#: the baselines: each has its own generated set generated/ssmr_<name>.c, in the default's
#: state and signal layout, with its gains appended to p (see controllers/baseline.py)
BASELINES = (kanayama_pi.NAME, computed_torque.NAME, smc.NAME, wheel_pi.NAME)


def presets() -> dict[str, tuple[str, str]]:
    """Every name a command may run as a controller: each law, then each law's presets, as
    name -> (law, shipped scenario whose [controller] options it takes, "" for none)."""
    out = {name: (name, "") for name in DECLARATIONS}
    for d in DECLARATIONS.values():
        out |= {p: (d.name, scenario) for p, scenario in d.presets.items()}
    return out
