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
    ("runner",),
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
    ("comparison", "studies"),
    ("api",),
    # the commands: thin shells over the API, none imports another
    ("simulate", "compare", "montecarlo", "tune"),
    ("bench", "tune_rounds", "__main__"),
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
    # make bench's tuning row times a montecarlo study as its peer, run as a user would
    ("ssmr_codegen.tune", "montecarlo"),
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


#: command modules that import another command, each with its reason
COMMAND_IMPORTS_ALLOWED = {
    # make bench's tuning row (tune.bench) and the bench that calls it: a command timed
    # against another as its peer, run as a user runs them
    ("ssmr_codegen.tune", "ssmr_codegen.montecarlo"): "tune.bench times a study as its peer",
    ("ssmr_codegen.bench", "ssmr_codegen.tune"): "make bench runs tune.bench",
}


def test_no_command_module_imports_another() -> None:
    """Commands share code through the library (api, comparison, studies, runner, session),
    never through each other's modules, argv, stderr or files."""
    from ssmr_codegen.__main__ import COMMANDS

    modules = _modules()
    commands = {c.module.removesuffix(".__main__") if c.module.endswith("fmu.__main__")
                else c.module for c in COMMANDS.values()}  # fmt: skip
    bad = []
    for name in sorted(commands):
        for imported in _imports(modules[name]):
            dst = _module_of(imported, modules)
            if dst in commands and dst != name and (name, dst) not in COMMAND_IMPORTS_ALLOWED:
                bad.append(f"{name} imports the command {dst}")
    assert not bad, "\n".join(bad)


def test_the_commands_go_through_the_library() -> None:
    """compare and montecarlo get Python objects from the library: neither runs simulate's
    main, parses its stderr or re-reads its summary.json."""
    for name in ("compare", "montecarlo"):
        text = (PACKAGE / f"{name}.py").read_text(encoding="utf-8")
        imports = _imports(PACKAGE / f"{name}.py")
        assert not any(i.startswith("ssmr_codegen.simulate") for i in imports), name
        assert "redirect_stderr" not in text and "simulate_main" not in text, name


def test_no_private_attribute_of_the_standard_library() -> None:
    """``module._private`` of a standard-library module is not an interface (``os._exit``
    is documented, and the one exception)."""
    import sys

    documented = {"_exit"}

    bad = []
    for name, path in _modules().items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        stdlib: set[str] = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                stdlib |= {a.asname or a.name.split(".")[0] for a in node.names
                           if a.name.split(".")[0] in sys.stdlib_module_names}  # fmt: skip
            elif (
                isinstance(node, ast.ImportFrom)
                and node.module
                and node.level == 0
                and node.module.split(".")[0] in sys.stdlib_module_names
            ):
                stdlib |= {a.asname or a.name for a in node.names}
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.Attribute)
                and node.attr.startswith("_")
                and not node.attr.startswith("__")
                and node.attr not in documented
                and isinstance(node.value, ast.Name | ast.Attribute)
            ):
                root = node.value
                while isinstance(root, ast.Attribute):
                    root = root.value
                if isinstance(root, ast.Name) and root.id in stdlib:
                    bad.append(f"{name}:{node.lineno}: {ast.unparse(node)}")
    assert not bad, "\n".join(bad)
