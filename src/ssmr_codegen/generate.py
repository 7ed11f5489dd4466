"""``make generate``: derive, write the derivation reports, generate C, build.

Usage: ``python -m ssmr_codegen.generate [--out DIR] [--force] [--no-build]``

With nothing changed this is a no-op: every output carries the hash of the derivation
inputs, and the derivation only runs when a hash is stale or an output is missing.
"""

from __future__ import annotations

import argparse
import sys
import time
from importlib import metadata
from pathlib import Path

from ssmr_codegen import cli, paths
from ssmr_codegen.controllers import BASELINES, DECLARATIONS
from ssmr_codegen.fsutil import hash_files, write_if_changed

PACKAGE_DIR = Path(__file__).resolve().parent
REPO_ROOT = paths.default_root()

#: Source files whose content determines generated/ (the C): the model, control and law
#: stages, the layout and the code generator. paper/ is not among them.
INPUT_GLOBS = (
    "model.py", "printed_model.py", "control.py", "layout.py", "blocks.py",
    "controllers/*.py", "controllers/*/*.py", "codegen/*.py", "plants/*.py", "plants/*/*.py",
)  # fmt: skip
#: ... and derivations/ (the reports), which also read paper/ and their renderer.
DERIVATION_GLOBS = (*INPUT_GLOBS, "paper/*.py", "generate.py")


def tool_versions() -> dict[str, str]:
    return {name: metadata.version(name) for name in ("sympy", "casadi")}


def input_hash(globs: tuple[str, ...] = INPUT_GLOBS) -> str:
    """sha256 of the source files matching ``globs`` and the tool versions (the C header's
    hash by default; :data:`DERIVATION_GLOBS` for the reports)."""
    files = sorted({p for pattern in globs for p in PACKAGE_DIR.glob(pattern)})
    versions = tool_versions()
    return hash_files(files, PACKAGE_DIR, [f"{k}={v}" for k, v in sorted(versions.items())])


def derivation_hash() -> str:
    return input_hash(DERIVATION_GLOBS)


def derivation_outputs(root: Path) -> list[Path]:
    d = root / "derivations"
    return [d / "model.md", d / "control.md", d / "verdicts.json"]


def _stamped(path: Path, digest: str) -> bool:
    try:
        with path.open("r", encoding="utf-8") as fh:
            head = fh.read(4096)
    except OSError:
        return False
    return digest in head


def write_derivations(root: Path, digest: str) -> list[Path]:
    """Run the derivations and comparisons; write the reports. Returns files written."""
    from ssmr_codegen.paper import derivations

    written = []
    for rel, text in derivations.render_all(digest, tool_versions()).items():
        path = root / rel
        if write_if_changed(path, text):
            written.append(path)
    return written


#: one set per baseline law (codegen/baselines.py), named by its declaration
_BASELINE_FILES = tuple(DECLARATIONS[n].generated for n in BASELINES)
GENERATED_FILES = (
    "ssmr_model", "ssmr_control", "ssmr_sim", "ssmr_fast", *_BASELINE_FILES,
    # the slip plant's closed loops (codegen/slip.py)
    "ssmr_slip",
)  # fmt: skip


#: sets whose RK4 step has a lane form (codegen/lanes.py): generated/<set>_lanes.c
LANE_FILES = ("ssmr_fast", *_BASELINE_FILES)


def generated_outputs(root: Path) -> list[Path]:
    d = root / "generated"
    return [d / f"{n}{ext}" for n in GENERATED_FILES for ext in (".c", ".h")] + [
        d / f"{n}_lanes.c" for n in LANE_FILES
    ]


def write_generated(root: Path, digest: str) -> list[Path]:
    """Build the CasADi Functions and write generated/*.c, *.h. Returns files written."""
    from ssmr_codegen.codegen import baselines, emit, functions, slip

    written = []
    for gset in [*functions.all_sets(), *baselines.baseline_sets(), slip.generated_set()]:
        for name, text in emit.emit_set(gset, digest, tool_versions()).items():
            path = root / "generated" / name
            if write_if_changed(path, text):
                written.append(path)
    return written


def write_sampled(root: Path) -> list[Path]:
    """generated/ssmr_sampled*.c: each law's firmware step in its sampled-data loop. They
    are rendered from generated/ (cheap), so each is rewritten whenever its text changes."""
    from ssmr_codegen.firmware import laws, sampled

    written = []
    for law in laws.with_firmware():
        path = root / "generated" / f"{sampled.file_name(law)}.c"
        if write_if_changed(path, sampled.render(root / "generated", tool_versions(), law)):
            written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog=cli.prog("python -m ssmr_codegen.generate"), description=__doc__
    )
    parser.add_argument("--out", type=Path, default=REPO_ROOT, help="root to write into")
    parser.add_argument("--force", action="store_true", help="regenerate even if up to date")
    parser.add_argument("--no-build", action="store_true", help="skip compiling build/")
    args = parser.parse_args(argv)
    root: Path = args.out
    t0 = time.perf_counter()
    digest = input_hash()
    report_digest = derivation_hash()
    outputs = derivation_outputs(root)
    # verdicts.json is JSON (no header); it is regenerated together with the reports.
    stale = (
        args.force
        or not all(p.exists() for p in outputs)
        or not all(_stamped(p, report_digest) for p in outputs if p.suffix == ".md")
    )
    written = write_derivations(root, report_digest) if stale else []
    gen_stale = args.force or not all(_stamped(p, digest) for p in generated_outputs(root))
    if gen_stale:
        written += write_generated(root, digest)
    written += write_sampled(root)
    for p in written:
        print(f"wrote {p.relative_to(root)}")
    built = ""
    if not args.no_build:
        from ssmr_codegen import build

        try:
            was_current = build.is_current(root / "generated", root / "build")
            build.build_library(root / "generated", root / "build")
        except build.BuildError as exc:
            print(f"generate: {exc}", file=sys.stderr)
            return 1
        built = "" if was_current else f", built {build.LIB_NAME}"
    state = "done" if (stale or gen_stale or written) else "up to date"
    print(f"generate: {state}{built} in {time.perf_counter() - t0:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
