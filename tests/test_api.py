"""The library API (ssmr_codegen.api, re-exported at the package top)."""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable
from functools import cache

import numpy as np
import pytest
from numpydoc.docscrape import ClassDoc, FunctionDoc

import ssmr_codegen as ssmr
from ssmr_codegen import api, layout
from ssmr_codegen.runtime import analysis, config, engine


@cache
def paper() -> api.Result:
    return ssmr.simulate(ssmr.load("paper"))


def test_paper_through_the_api_is_the_command_s_run() -> None:
    res = paper()
    # the paper scenario's final tracked-point error, 8.801 mm, as `ssmr simulate` prints it
    assert res.metrics["final_position_error_m"] == pytest.approx(8.801e-3, abs=0.5e-6)
    direct = engine.simulate(config.load("paper"))
    np.testing.assert_array_equal(res.series["X"], direct.state("X"))
    assert res.metrics == analysis.metrics(config.load("paper"), direct)
    # the one verdict of the toolkit (summary.json lyapunov.verdict): on the paper's run
    # V_dot > 0 at 10 samples near t = 0.16 s with b fitted on M0^-1 rho, so it does not hold
    assert res.lyapunov is not None and not res.lyapunov.holds
    assert res.lyapunov.holds is res.lyapunov.summary["verdict"]["holds"]
    assert 0.999 < res.lyapunov.share_nonincreasing < 1.0
    n = res.spec.n_steps + 1
    assert res.series["t"].shape == res.series["V"].shape == (n,)
    assert set(layout.STATE) | set(layout.SIGNALS) | set(layout.EXOGENOUS) <= set(res.series)
    assert res.series.units["X"] == "m" and res.series.units["t"] == "s"
    assert res.provenance["generated_inputs_sha256"] == ssmr_codegen_input_hash()
    with pytest.raises(KeyError, match="no series 'nope'"):
        res.series["nope"]


def ssmr_codegen_input_hash() -> str:
    from ssmr_codegen import paths

    return paths.generated_input_hash()


def test_overrides_as_a_mapping_equal_the_cli_strings() -> None:
    a = ssmr.load("paper", set={"gains.k_x": 2.0, "plant.friction": "tanh", "gains.k1": [3, 4]})
    b = config.load("paper", ["gains.k_x=2.0", 'plant.friction="tanh"', "gains.k1=[3, 4]"])
    assert (
        a.scenario == b
        and a.scenario.gains.k_x == 2.0
        and a
        is ssmr.load("paper", set={"gains.k_x": 2.0, "plant.friction": "tanh", "gains.k1": [3, 4]})
    )


def test_errors_are_typed_and_one_line() -> None:
    with pytest.raises(ssmr.ConfigError, match=r"^--set: gains.k_x = \"abc\": ") as e:
        ssmr.load("paper", set={"gains.k_x": "abc"})
    assert isinstance(e.value, config.ConfigError) and isinstance(e.value, ssmr.SsmrError)
    with pytest.raises(ssmr.ConfigError, match="not a shipped scenario"):
        ssmr.load("no_such_scenario")
    spec = ssmr.load("paper", set={"reference.v_ref": 3.16, "simulation.T": 1.0})
    with pytest.raises(ssmr.SimulationFaultError) as f:
        ssmr.simulate(spec)
    assert f.value.signal == "omega" and f.value.t == pytest.approx(0.023)
    assert "\n" not in str(f.value)


def test_without_lyapunov_and_plot() -> None:
    res = ssmr.simulate(ssmr.load("paper", set={"simulation.T": 1.0}), lyapunov=False)
    assert res.lyapunov is None and "V" not in res.series
    fig = res.plot(("path", "tau_left"))
    assert len(fig.axes) == 2 and fig.axes[1].get_ylabel() == "tau_left [N m]"


def test_command_module_and_api_function_share_the_name() -> None:
    # importing the command module must not replace the API function at the package top
    module = importlib.import_module("ssmr_codegen.simulate")
    assert ssmr.simulate is api.simulate and callable(module.main)
    assert set(ssmr.__all__) == set(api.__all__)


# --- every public parameter is documented (numpydoc), as python-control checks ----------
def _public() -> list[tuple[str, Callable[..., object]]]:
    out: list[tuple[str, Callable[..., object]]] = []
    for name in api.__all__:
        obj = getattr(api, name)
        if inspect.isfunction(obj):
            out.append((name, obj))
        elif inspect.isclass(obj) and obj.__module__ == api.__name__:  # not Spec (the runtime's)
            out += [
                (f"{name}.{m}", f)
                for m, f in vars(obj).items()
                if inspect.isfunction(f) and (not m.startswith("_") or m == "__init__")
            ]
    return out


def undocumented(fn: Callable[..., object]) -> list[str]:
    """Parameters of ``fn`` missing from its numpydoc Parameters section (or its class's)."""
    sig = inspect.signature(fn)
    names = [p for p in sig.parameters if p not in ("self", "cls")]
    if not names:
        return []
    doc = FunctionDoc(fn)
    documented = {n.strip() for p in doc["Parameters"] for n in p.name.split(",")}
    if fn.__name__ == "__init__":  # numpydoc puts a class's parameters in the class docstring
        owner = getattr(api, fn.__qualname__.split(".")[0])
        cdoc = ClassDoc(owner, config={"show_class_members": False})
        documented |= {n.strip() for p in cdoc["Attributes"] + cdoc["Parameters"]
                       for n in p.name.split(",")}  # fmt: skip
    return [n for n in names if n not in documented]


@pytest.mark.parametrize("name, fn", _public(), ids=[n for n, _ in _public()])
def test_public_parameters_are_documented(name: str, fn: Callable[..., object]) -> None:
    assert fn.__doc__ or fn.__name__ == "__init__", f"{name} has no docstring"
    assert undocumented(fn) == [], f"{name}: undocumented parameters"


def test_the_docstring_check_catches_a_missing_parameter() -> None:
    def f(a: int, b: int) -> int:
        """Add.

        Parameters
        ----------
        a : int
            First.
        """
        return a + b

    assert undocumented(f) == ["b"]
