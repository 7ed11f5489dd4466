"""Golden and determinism checks: regenerating gives the checked-in files, byte for byte."""

from __future__ import annotations

import difflib
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HINT = (
    "generated files are stale: run `make generate` and commit derivations/ and generated/ "
    "(review the diff above: a change in the C that you did not intend is a regression)"
)
#: lines of unified diff shown per stale file
DIFF_LINES = 60


def _diff(fresh: Path, checked_in: Path, name: str) -> str:
    """The unified diff checked-in -> regenerated of one file, cut to DIFF_LINES lines."""
    old = checked_in.read_text(errors="replace").splitlines(keepends=True)
    new = fresh.read_text(errors="replace").splitlines(keepends=True)
    lines = list(difflib.unified_diff(old, new, f"{name} (checked in)", f"{name} (regenerated)"))
    cut = lines[:DIFF_LINES] + ([f"... {len(lines) - DIFF_LINES} more lines\n"]
                                if len(lines) > DIFF_LINES else [])  # fmt: skip
    return "".join(cut)


def _generate(out: Path, hash_seed: str) -> None:
    env = dict(os.environ, PYTHONHASHSEED=hash_seed)
    subprocess.run(
        [sys.executable, "-m", "ssmr_codegen.generate", "--out", str(out), "--force", "--no-build"],
        check=True, env=env, capture_output=True, text=True,
    )  # fmt: skip


@pytest.fixture(scope="session")
def regenerated(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    first = tmp_path_factory.mktemp("gen1")
    second = tmp_path_factory.mktemp("gen2")
    _generate(first, "1")
    _generate(second, "12345")
    return first, second


def _tree(root: Path, folder: str) -> list[str]:
    return sorted(p.relative_to(root).as_posix() for p in (root / folder).rglob("*") if p.is_file())


@pytest.mark.parametrize("folder", ["derivations", "generated"])
def test_checked_in_files_are_up_to_date(regenerated: tuple[Path, Path], folder: str) -> None:
    fresh, _ = regenerated
    names = _tree(fresh, folder)
    assert names == _tree(ROOT, folder), HINT
    stale = [n for n in names if (fresh / n).read_bytes() != (ROOT / n).read_bytes()]
    diffs = "".join(_diff(fresh / n, ROOT / n, n) for n in stale)
    assert not stale, f"{', '.join(stale)}:\n{diffs}\n{HINT}"


@pytest.mark.parametrize("folder", ["derivations", "generated"])
def test_generation_is_deterministic(regenerated: tuple[Path, Path], folder: str) -> None:
    first, second = regenerated
    names = _tree(first, folder)
    assert names == _tree(second, folder)
    for name in names:
        assert (first / name).read_bytes() == (second / name).read_bytes(), name


def test_fast_variant_is_generated_and_golden(regenerated: tuple[Path, Path]) -> None:
    """generated/ssmr_fast.{c,h} are part of the golden set, with their C step loop."""
    fresh, _ = regenerated
    for name in ("ssmr_fast.c", "ssmr_fast.h", "ssmr_sim.c", "ssmr_sim.h"):
        assert (fresh / "generated" / name).is_file(), name
    assert "int sim_loop_fast(" in (fresh / "generated" / "ssmr_fast.h").read_text()
    assert "int sim_loop(" in (fresh / "generated" / "ssmr_sim.h").read_text()
    assert "pow(" not in (fresh / "generated" / "ssmr_fast.c").read_text()
