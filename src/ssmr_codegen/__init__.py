"""ssmr-codegen: derived, machine-checked, compiled control of a skid-steer mobile robot.

The library API (see :mod:`ssmr_codegen.api`)::

    import ssmr_codegen as ssmr
    spec = ssmr.load("paper", set={"gains.k_x": 2.0})
    res = ssmr.simulate(spec)
    res.metrics, res.series["X"], res.plot()
    ssmr.compare("paper", controllers=["ntsmc", "smc"]).rows
    ssmr.montecarlo("paper_mc", n=100, workers=0).summary

The names are imported on first use, so that ``python -m ssmr_codegen.<command>`` and the
``ssmr`` command start without loading NumPy before they need it.
"""

from __future__ import annotations

import sys
import types
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ssmr_codegen.api import (
        ArgumentError,
        BuildError,
        Comparison,
        ComparisonRow,
        ConfigError,
        Lyapunov,
        Result,
        Series,
        SimulationFaultError,
        Spec,
        SsmrError,
        StudyResult,
        WorstRun,
        compare,
        load,
        montecarlo,
        scenarios,
        simulate,
    )

__all__ = [
    "ArgumentError",
    "BuildError",
    "Comparison",
    "ComparisonRow",
    "ConfigError",
    "Lyapunov",
    "Result",
    "Series",
    "SimulationFaultError",
    "Spec",
    "SsmrError",
    "StudyResult",
    "WorstRun",
    "compare",
    "load",
    "montecarlo",
    "scenarios",
    "simulate",
]


#: API names that are also command modules (``python -m ssmr_codegen.simulate``): at the
#: package top they are the API functions, and importing the command module does not
#: replace them (import it as ``from ssmr_codegen.simulate import main``)
_SHADOWED_MODULES = frozenset({"simulate", "compare", "montecarlo"})


class _Package(types.ModuleType):
    def __setattr__(self, name: str, value: Any) -> None:
        if name in _SHADOWED_MODULES and isinstance(value, types.ModuleType):
            return  # the module stays in sys.modules; the package keeps the API function
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package


def __getattr__(name: str) -> Any:
    if name in __all__:
        from ssmr_codegen import api

        return getattr(api, name)
    raise AttributeError(f"module 'ssmr_codegen' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])
