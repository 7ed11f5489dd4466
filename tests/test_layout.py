"""The named layout: one declaration drives packing, config schema, C constants, plug-ins."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import sympy as sp

from ssmr_codegen import control as ctl
from ssmr_codegen import layout
from ssmr_codegen.blocks import Block, Entry
from ssmr_codegen.controllers import DECLARATIONS
from ssmr_codegen.controllers.ntsmc import Compensation
from ssmr_codegen.runtime import config

ROOT = Path(__file__).resolve().parents[1]


def _defines(name: str) -> dict[str, int]:
    text = (ROOT / "generated" / name).read_text()
    return {m[1]: int(m[2]) for m in re.finditer(r"#define (SSMR_\w+) (\d+)", text)}


def test_header_index_constants_match_the_hand_documented_packing() -> None:
    """Positions typed from tests/hand.py's docstring, not from the layout."""
    d = _defines("ssmr_sim.h")
    assert d["SSMR_N_PARAM"] == 51 and d["SSMR_N_STATE"] == 19 and d["SSMR_N_SIGNAL"] == 19
    assert d["SSMR_GAIN_K_X"] == 0 and d["SSMR_GAIN_ALPHA_1"] == 14 and d["SSMR_GAIN_DELTA"] == 17
    assert d["SSMR_PARAM_K_X"] == 12 and d["SSMR_PARAM_NOMINAL_MODEL"] == 30
    assert d["SSMR_PARAM_KINEMATICS"] == 35 and d["SSMR_PARAM_PLANT_EPSILON"] == 47
    assert d["SSMR_PARAM_PLANT_M"] == 48 and d["SSMR_PARAM_PLANT_I"] == 49
    assert d["SSMR_PARAM_POINT_X"] == 36 and d["SSMR_PARAM_COMMAND_FILTER"] == 40
    assert d["SSMR_ROBOT_GEAR_RATIO"] == 7 and d["SSMR_ROBOT_GEAR_EFFICIENCY"] == 8
    assert d["SSMR_PARAM_PLANT_GEAR_EFFICIENCY"] == 50
    assert d["SSMR_STATE_X_HAT"] == 14 and d["SSMR_STATE_OMEGA_CF"] == 18
    assert d["SSMR_OPTION_EPSILON"] == 4 and d["SSMR_STATE_E_Z1"] == 8
    assert d["SSMR_STATE_B1_HAT2"] == 13 and d["SSMR_SIGNAL_S_1"] == 2
    assert d["SSMR_SIGNAL_B1_HAT2_DOT"] == 18 and d["SSMR_EXOGENOUS_OMEGA_REF"] == 7
    assert d["SSMR_COMPENSATION_SIGN"] == 1 and d["SSMR_ADAPTATION_DEAD_ZONE"] == 2
    for header in ("ssmr_model.h", "ssmr_control.h", "ssmr_fast.h"):
        assert _defines(header) == d, header  # one set of constants, in every header


def test_every_entry_has_a_constant_at_its_position() -> None:
    d = _defines("ssmr_control.h")
    for tag, block in layout.C_BLOCKS.items():
        assert d[f"SSMR_N_{tag}"] == len(block)
        for i, e in enumerate(block):
            assert d[f"SSMR_{tag}_{e.c_name}"] == i


def test_params_are_packed_by_source_name() -> None:
    s = config.load("paper", ["gains.alpha1=23.5", "gains.beta=[2.1, 2.7]",
                              'controller.compensation="saturation"'])  # fmt: skip
    p = dict(zip(layout.PARAMS, s.params(), strict=True))
    assert (p["alpha_0"], p["alpha_1"], p["beta_1"], p["beta_2"]) == (22.0, 23.5, 2.1, 2.7)
    assert p["compensation"] == 2.0


def test_config_choices_and_ranges_come_from_the_layout() -> None:
    assert config.CHOICES[("controller", "compensation")] == ("as_printed", "sign", "saturation")
    assert config.CHOICES[("controller", "type")] == tuple(DECLARATIONS)
    assert tuple(DECLARATIONS) == ("ntsmc", "kanayama_pi", "computed_torque", "smc", "wheel_pi")
    assert config.RANGES[("gains", "smc_phi")] == (1e-9, 1e3, "m/s, rad/s", False)
    assert config.RANGES[("gains", "gamma")][:2] == (1.0, 2.0)
    assert config.RANGES[("gains", "gamma")][3]  # open: 1 < gamma < 2
    assert config.RANGES[("robot", "m")] == (1e-2, 1e5, "kg", False)


def test_controller_type_defaults_to_ntsmc_and_is_validated() -> None:
    assert config.load("paper").controller.type == "ntsmc"
    assert config.load("paper", ['controller.type="ntsmc"']).controller.type == "ntsmc"
    with pytest.raises(config.ConfigError, match="must be one of ntsmc"):
        config.load("paper", ['controller.type="pid"'])


def test_selectors_follow_the_enum_not_the_order_given() -> None:
    x = sp.Symbol("x")
    a, b, c = sp.symbols("a b c")
    given = {Compensation.SATURATION: c, Compensation.AS_PRINTED: a, Compensation.SIGN: b}
    sel = ctl.select_option(x, given)
    assert [sel.subs(x, m.value) for m in Compensation] == [a, b, c]
    with pytest.raises(ValueError, match="one choice for each"):
        ctl.select_option(x, {Compensation.SIGN: b, Compensation.AS_PRINTED: a})


def test_blocks_reject_duplicates_and_name_missing_entries() -> None:
    with pytest.raises(ValueError, match="duplicate"):
        Block("b", (Entry("a"), Entry("a")))
    with pytest.raises(KeyError, match="not in block state"):
        layout.STATE_BLOCK.index("nope")
    with pytest.raises(ValueError, match="not contiguous"):
        layout.STATE_BLOCK.slice("X", "theta")


def test_the_law_declares_what_the_layout_holds() -> None:
    d = DECLARATIONS["ntsmc"]
    assert layout.GAINS[3:] == tuple(e.name for e in d.gains)
    assert layout.STATE[8:] == tuple(e.name for e in d.states)
    assert set(layout.SIGNALS) == {e.name for e in (*layout.SHARED_SIGNALS, *d.signals)}


def test_generated_c_does_not_depend_on_paper() -> None:
    """Building every generated Function imports nothing from paper/, and the C hash does not
    cover paper/ (the reports have their own hash, which does)."""
    import subprocess
    import sys

    from ssmr_codegen import generate

    code = (
        "import sys; from ssmr_codegen.codegen import functions; functions.all_sets(); "
        "print(sorted(m for m in sys.modules if m.startswith('ssmr_codegen.paper')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
    assert not any(g.startswith("paper") for g in generate.INPUT_GLOBS)
    assert "paper/*.py" in generate.DERIVATION_GLOBS
    assert generate.input_hash() != generate.derivation_hash()


def test_runtime_imports_neither_sympy_nor_casadi() -> None:
    import subprocess
    import sys

    code = (
        "import sys; import ssmr_codegen.simulate, ssmr_codegen.runtime.config; "
        "print('sympy' in sys.modules, 'casadi' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False False"
