"""The controllers a command can run by name: every law, and each law's presets.

A preset is a law with the ``[controller]`` options of a shipped scenario (its declaration
names it: :attr:`ssmr_codegen.controllers.Declaration.presets`), so ``ntsmc_corrected`` stays
in step with corrected.toml. compare and montecarlo select controllers through here.
"""

from __future__ import annotations

import json
from dataclasses import fields

from ssmr_codegen.controllers import DECLARATIONS, DEFAULT, presets
from ssmr_codegen.runtime import config

#: every name: the laws (the default first), then the presets
NAMES: tuple[str, ...] = tuple(presets())
#: [controller] fields a preset leaves to the scenario: the law is the preset's, the nominal
#: friction model the scenario's own
_SCENARIO_OWN = ("type", "friction", "epsilon")


def law_of(name: str) -> str:
    """The law a controller name runs."""
    return presets()[name][0]


def has_surface(name: str) -> bool:
    """Whether the controller's recorded S is a sliding surface (else the velocity error)."""
    return DECLARATIONS[law_of(name)].surface


def overrides(name: str) -> list[str]:
    """The ``--set`` overrides that select controller ``name`` on any scenario."""
    law, scenario = presets()[name]
    out = [] if law == DEFAULT else [f'controller.type="{law}"']
    if scenario:
        c = config.load(scenario).controller
        out += [f"controller.{f.name}={_literal(getattr(c, f.name))}" for f in fields(c)
                if f.name not in _SCENARIO_OWN]  # fmt: skip
    return out


def _literal(value: object) -> str:
    """A TOML literal for ``--set`` (a number stays a number, an option word a string)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(float(value)) if isinstance(value, float) else str(value)
    return json.dumps(str(value))
