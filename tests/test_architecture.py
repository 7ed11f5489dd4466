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
    ("plants",),
    ("model",),
    ("plant_models",),
    ("printed_model",),
    ("control",),
    ("controllers",),
    ("layout",),
    ("registry",),
    ("spec",),
    ("paper", "codegen"),
    ("build",),
    ("runtime",),
    ("plant_engines",),
    ("report",),
    ("cli",),
    ("session",),
    ("firmware",),
    ("fmu",),
    (
        "bench_baselines",
        "bench_models",
        "bench_system",
        "on_plant",
        "physics",
        "mcap_export",
        "generate",
        "side_by_side",
        "tuning",
    ),
    ("simulate",),
    ("compare",),
    ("montecarlo",),
    ("tune",),
    ("api",),
    ("bench", "__main__"),
    ("__init__",),
)
FLOOR = {unit: i for i, units in enumerate(FLOORS) for unit in units}


def _unit(module: str) -> str:
    parts = module.split(".")
    if parts[1:2] == ["plants"] and len(parts) > 3:
        # a plant's declaration (its package) is read by the schema; its symbolic model
        # sits beside the paper's model, its engine above the runtime it plugs into
        return "plant_models" if parts[3] == "model" else "plant_engines"
    return parts[1] if len(parts) > 1 else "__init__"


#: arrows that run up on purpose, each with its reason
ALLOWED_UP = {
    # the loader asks MuJoCo's compiler whether it accepts the scenario's model, so a model
    # MuJoCo refuses is one line at load time, not a failure inside a run
    ("ssmr_codegen.runtime.schema", "plant_engines"),
}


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


def _module_of(name: str, modules: dict[str, Path]) -> str:
    """The module an imported name belongs to ("pkg.mod.Class" -> "pkg.mod")."""
    while name not in modules and "." in name:
        name = name.rsplit(".", 1)[0]
    return name


def _edges() -> set[tuple[str, str, str]]:
    edges = set()
    modules = _modules()
    for name, path in modules.items():
        for imported in _imports(path):
            imp = _module_of(imported, modules) if imported.startswith("ssmr_codegen") else imported
            # "from ssmr_codegen import layout" names the unit in the imported name
            if imp.startswith("ssmr_codegen.") and _unit(imp) != _unit(name):
                edges.add((_unit(name), _unit(imp), name))
    return edges


def test_every_unit_has_a_floor() -> None:
    units = {_unit(m) for m in _modules()}
    assert units <= set(FLOOR), f"place these units in FLOORS: {sorted(units - set(FLOOR))}"


def test_no_arrow_runs_back_up() -> None:
    up = sorted(
        f"{module} imports {dst} (floor {FLOOR[dst]}, not below its own {FLOOR[src]})"
        for src, dst, module in _edges()
        if dst in FLOOR
        and src in FLOOR
        and FLOOR[dst] >= FLOOR[src]
        and (module, dst) not in ALLOWED_UP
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
