"""No numeric slices of layout-sized arrays outside the layout: code takes x, w, p and the
plants' arrays apart through the named views of :mod:`ssmr_codegen.layout` (``layout.Q``,
``layout.ETA``, ``layout.W_REF``, ``layout.XC``, ...) and of the plant declarations
(``plants.slip.LOADS``, ...), so a new entry in a block moves every consumer with it.

A Python AST cannot tell an array's type, so the scan flags every slice written with
integer literals (``x[3:6]``, ``w[:, 6:8]``, ``z[:4]``, ``mean[9:]``) in ``src/`` and
leaves out only what is never a layout slice:

- tails and the idioms of differences: negative bounds (``v[-1:]``, ``v[:-1]``) and ``[1:]``;
- the first sample of a block kept 2-D: ``[:1]`` and ``[0:1]`` (a time axis);
- text: a slice of a string-returning call (``hexdigest()[:8]``, ``str(e)[:20]``, ...).

Everything else is in :data:`ALLOWED` with its reason: a slice of text or of a list that is
not a layout vector, or a file another session edits (the lead replaces those after the
merge). The declaration modules (``layout.py``, ``blocks.py``) are the layout.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "ssmr_codegen"

#: the modules that define the layout (and its named views)
LAYOUT = ("layout.py", "blocks.py")
#: calls whose result is text: their slices are never layout slices
TEXT_CALLS = frozenset(
    {"hexdigest", "strip", "splitlines", "join", "dump", "sstr", "read_text", "getvalue",
     "encode", "name_in", "name_out", "all_coeffs", "str", "repr"}
)  # fmt: skip

OWNED_ELSEWHERE = "owned elsewhere this session (the lead replaces them after the merge)"
#: (file relative to the package, the slice as ast.unparse writes it, or "*" for the whole
#: file) -> why it is not a named view
ALLOWED: dict[tuple[str, str], str] = {
    # files other sessions edit now
    ("runtime/batch.py", "*"): OWNED_ELSEWHERE,
    ("firmware/native.py", "*"): OWNED_ELSEWHERE,
    ("bench.py", "*"): OWNED_ELSEWHERE,
    ("bench_baselines.py", "*"): OWNED_ELSEWHERE,
    ("bench_models.py", "*"): OWNED_ELSEWHERE,
    ("codegen/functions.py", "*"): OWNED_ELSEWHERE,
    ("tuning.py", "*"): OWNED_ELSEWHERE,
    ("tune.py", "*"): OWNED_ELSEWHERE,
    # SymPy: the rows X, Y of q_dot = S eta (the model and the control stage sit below the
    # layout, and paper/ reads only from them)
    ("control.py", "(S * eta)[:2, :]"): "rows X, Y of the symbolic q_dot (below the layout)",
    ("paper/control_checks.py", "ctl.tracked_point_rates(d)[:2, :]"): "symbolic q_dot rows",
    ("paper/control_checks.py", "(mdl.kinematics().S * mdl.eta)[:2, :]"): "symbolic q_dot rows",
    ("paper/control_checks.py", "rates[:2, :]"): "symbolic q_dot rows",
    # a range record is (lo, hi, unit) and a section_field (section, field, index)
    ("fmu/writer.py", "config.RANGES['robot', name][:3]"): "a (lo, hi, unit) range record",
    ("fmu/writer.py", "config.RANGES['robot', name][:2]"): "a (lo, hi, unit) range record",
    ("fmu/writer.py", "config.RANGES[entry.section_field[:2]][:3]"): "a range record",
    ("fmu/writer.py", "entry.section_field[:2]"): "(section, field) of a (section, field, i)",
    ("fmu/writer.py", "config.RANGES['nominal', 'mu_x0'][:2]"): "a range record",
    ("fmu/writer.py", "config.RANGES['nominal', 'mu_y0'][:2]"): "a range record",
    ("fmu/writer.py", "config.RANGES['plant', 'epsilon'][:2]"): "a range record",
    ("fmu/writer.py", "config.RANGES['simulation', 'dt'][:2]"): "a range record",
    (
        "fmu/writer.py",
        "config.RANGES[layout.PLANT_BLOCK.entry(entry).section_field[:2]][:2]",
    ): "a range record",
    ("fmu/writer.py", "layout.PLANT_BLOCK.entry(entry).section_field[:2]"): "(section, field)",
    # text and bytes
    ("fmu/writer.py", "digest[:32]"): "a hex digest",
    ("paths.py", "generated_input_hash()[:16]"): "a hex digest",
    ("montecarlo.py", "ran_on[:12]"): "a hex digest",
    ("montecarlo.py", "library[:12]"): "a hex digest",
    ("session.py", "raw[:40]"): "the head of a path in a message",
    ("session.py", "part[:20]"): "the head of a path in a message",
    ("runtime/schema.py", "shown[:117]"): "the head of a value in a message",
    ("physics.py", "data[:256]"): "the first bytes of a file",
    ("side_by_side.py", "data[:256]"): "the first bytes of a file",
    # lists that are not layout vectors
    ("simulate.py", "lyap['worst_V_dot'][:3]"): "the three worst samples",
    ("report/study.py", "ranked[:3]"): "the three strongest correlations",
    ("runtime/trajectory.py", "jet.derivatives(sth, t)[:3]"): "a value and its 2 derivatives",
    ("runtime/rosbag.py", "data[:, :2]"): "X, Y of a bag's (t, X, Y, theta) pose rows",
}


def _literal(node: ast.expr | None) -> int | None:
    if isinstance(node, ast.Constant) and type(node.value) is int:
        return node.value
    if (
        isinstance(node, ast.UnaryOp)
        and isinstance(node.op, ast.USub)
        and isinstance(node.operand, ast.Constant)
        and type(node.operand.value) is int
    ):
        return -node.operand.value
    return None


def numeric_slice(e: ast.expr) -> bool:
    """A slice of integer literals that may cut a layout vector (see the module doc)."""
    if not isinstance(e, ast.Slice) or e.step is not None:
        return False
    lo, hi = _literal(e.lower), _literal(e.upper)
    if (e.lower is not None and lo is None) or (e.upper is not None and hi is None):
        return False  # a bound that is a name or an expression
    if lo is None and hi is None:
        return False  # [:]
    if (lo is not None and lo < 0) or (hi is not None and hi < 0):
        return False  # a tail, v[:-1]
    if hi is None and lo == 1:
        return False  # v[1:]
    return not ((lo in (None, 0)) and hi == 1)  # the first sample, [:1] / [0:1]


def _text(value: ast.expr) -> bool:
    while isinstance(value, ast.Subscript):
        value = value.value
    if not isinstance(value, ast.Call):
        return False
    f = value.func
    name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
    return name in TEXT_CALLS


def numeric_slices(source: str) -> list[tuple[int, str]]:
    """(line, the subscript) of every numeric slice of ``source``."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.Subscript) or _text(node.value):
            continue
        elts = node.slice.elts if isinstance(node.slice, ast.Tuple) else [node.slice]
        if any(numeric_slice(e) for e in elts):
            out.append((node.lineno, ast.unparse(node)))
    return out


def _found() -> list[tuple[str, int, str]]:
    hits = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE).as_posix()
        if rel in LAYOUT:
            continue
        hits += [(rel, line, text) for line, text in numeric_slices(path.read_text("utf-8"))]
    return hits


def test_no_numeric_slices_of_layout_arrays_outside_the_layout() -> None:
    bad = [
        f"{rel}:{line}: {text}"
        for rel, line, text in _found()
        if (rel, "*") not in ALLOWED and (rel, text) not in ALLOWED
    ]
    assert not bad, (
        "numeric slices outside the layout: use a named view (layout.Q, layout.ETA, "
        "layout.W_REF, plants.slip.LOADS, Block.slice(...)), or add the slice to ALLOWED "
        "with the reason it is not a layout vector:\n" + "\n".join(bad)
    )


def test_every_allowed_slice_still_exists() -> None:
    """An entry of ALLOWED whose slice is gone is removed, so the list stays short."""
    found = {(rel, text) for rel, _, text in _found()} | {(rel, "*") for rel, _, _ in _found()}
    stale = sorted(k for k in ALLOWED if k not in found)
    assert not stale, f"remove these from ALLOWED: {stale}"


def test_the_scan_flags_layout_slices_and_leaves_the_idioms() -> None:
    flagged = "x[3:6]\nw[:, 6:8]\nz[:4]\nmean[9:]\nX[0:2, k]\nxs_dot[3:7]\n"
    assert [t for _, t in numeric_slices(flagged)] == flagged.splitlines()
    left = "v[1:]\nv[:-1]\nv[-3:]\nX[:, 0:1]\nX[:1]\nx[layout.Q]\nx[a:b]\nh.hexdigest()[:8]\n"
    assert numeric_slices(left) == []


def test_the_named_views_are_the_entries_they_name() -> None:
    from ssmr_codegen import layout
    from ssmr_codegen.plants import slip

    s, w = layout.STATE, layout.EXOGENOUS
    assert s[layout.Q] == ("X", "Y", "theta")
    assert s[layout.Q_REF] == ("X_ref", "Y_ref", "theta_ref")
    assert s[layout.ETA] == ("v", "omega")
    assert s[layout.SHARED] == (*s[layout.Q], *s[layout.Q_REF], *s[layout.ETA])
    assert s[layout.Q][layout.XY] == ("X", "Y")
    assert s[layout.Q_REF][layout.XY] == ("X_ref", "Y_ref")
    assert w[layout.W_WORLD] == ("mu_x", "mu_y", "x_icr", "x_icr_dot")
    assert w[layout.W_TAU_D] == ("tau_d1", "tau_d2")
    assert w[layout.W_REF] == ("v_ref", "omega_ref")
    assert w[layout.W_REF_RATES] == ("v_ref", "omega_ref", "v_ref_dot", "omega_ref_dot")
    assert layout.ROBOT[layout.ROBOT_CR] == ("c", "r")
    b_hat = layout.B_HAT.names
    assert b_hat[layout.B0_HAT] == ("b0_hat1", "b0_hat2")
    assert b_hat[layout.B1_HAT] == ("b1_hat1", "b1_hat2")
    # the four estimates in this order are the NTSMC's states
    assert s[layout.STATE_BLOCK.slice(*b_hat)] == b_hat
    assert slip.PLANT_STATE.names[slip.SPINS] == tuple(f"spin_{i}" for i in range(1, 5))
    assert slip.OUTPUTS.names[slip.LOADS] == ("N_1", "N_2", "N_3", "N_4")
    assert slip.OUTPUTS.names[slip.SLIP_Y][0] == "slip_y1"
