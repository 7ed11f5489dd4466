"""The import graph follows the pipeline: no arrow runs back up, and no package cycle.

Units are the top-level modules and subpackages of ``ssmr_codegen``. Each floor may import
only from the floors below it (the order of :data:`FLOORS`); imports inside one unit are
free. A unit not listed here fails the test, so a new module is placed deliberately.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "ssmr_codegen"

#: the floors, bottom first: a unit may import the units of its own floor's predecessors
FLOORS: tuple[tuple[str, ...], ...] = (
    ("blocks", "provenance", "templates", "paths", "bench_targets"),
    ("fsutil",),
    ("options",),
    ("model",),
    ("printed_model",),
    ("control",),
    ("controllers",),
    ("layout",),
    ("registry",),
    ("spec",),
    ("paper", "codegen"),
    ("build",),
    ("runtime",),
    ("report",),
    ("cli",),
    ("session",),
    ("firmware",),
    ("fmu",),
    ("bench_baselines", "bench_models", "bench_system", "generate", "side_by_side", "tuning"),
    ("simulate",),
    ("compare",),
    ("montecarlo",),
    ("api",),
    ("bench", "__main__"),
    ("__init__",),
)
FLOOR = {unit: i for i, units in enumerate(FLOORS) for unit in units}


def _unit(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        name = ".".join(rel.parts)
        out[name.removesuffix(".__init__")] = path
    return out


def _imports(path: Path) -> set[str]:
    """Every absolute import of ``path``, module-level or not (a lazy import is an arrow too)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out |= {f"{node.module}.{a.name}" for a in node.names}
    return out


def _edges() -> set[tuple[str, str, str]]:
    edges = set()
    for name, path in _modules().items():
        for imp in _imports(path):
            # "from ssmr_codegen import layout" names the unit in the imported name
            if imp.startswith("ssmr_codegen.") and _unit(imp) != _unit(name):
                edges.add((_unit(name), _unit(imp), name))
    return edges


def test_every_unit_has_a_floor() -> None:
    units = {_unit(m) for m in _modules()}
    assert units <= set(FLOOR), f"place these units in FLOORS: {sorted(units - set(FLOOR))}"


def test_no_arrow_runs_back_up() -> None:
    up = sorted(
        f"{module} imports {dst} (floor {FLOOR[dst]} above {FLOOR[src]})"
        for src, dst, module in _edges()
        if dst in FLOOR
        and src in FLOOR
        and FLOOR[dst] >= FLOOR[src]
        and src != dst
        and not (FLOOR[dst] == FLOOR[src] and False)
    )
    assert not up, "\n".join(up)


def test_runtime_never_imports_the_exporters_or_the_generators() -> None:
    """The runtime runs compiled code: no firmware/, no SymPy, no CasADi."""
    bad = []
    for name, path in _modules().items():
        if _unit(name) not in ("runtime", "report", "spec", "registry", "layout", "blocks"):
            continue
        for imp in _imports(path):
            root = imp.split(".")[0]
            if root in ("sympy", "casadi") or imp.startswith("ssmr_codegen.firmware"):
                bad.append(f"{name} imports {imp}")
    assert not bad, "\n".join(bad)


def test_the_package_never_imports_the_tests() -> None:
    bad = []
    for name, path in _modules().items():
        text = path.read_text(encoding="utf-8")
        if any(i.split(".")[0] in ("tests", "hand", "conftest") for i in _imports(path)) or (
            '"tests"' in text and "sys.path" in text
        ):
            bad.append(name)
    assert not bad, f"these modules reach into tests/: {bad}"


@pytest.mark.parametrize("unit", ["blocks", "options", "registry", "layout", "controllers"])
def test_declarations_are_standard_library_only(unit: str) -> None:
    """The declarations the runtime reads import nothing from outside the standard library
    (law modules, ``controllers/*/law.py``, are the symbolic side and may use SymPy)."""
    third_party = ("numpy", "sympy", "casadi", "scipy", "h5py", "dask", "matplotlib")
    bad = []
    for name, path in _modules().items():
        symbolic = name.endswith((".law", "_law", ".base"))
        if _unit(name) != unit or symbolic:
            continue
        bad += [f"{name} imports {i}" for i in _imports(path) if i.split(".")[0] in third_party]
    assert not bad, "\n".join(bad)
