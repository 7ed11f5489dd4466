"""The `ssmr` command, where files live (paths.py), the bench targets and the user-facing
text: README length, no development language in the docs or the commands' help."""

from __future__ import annotations

import contextlib
import io
import re
import subprocess
import sys
from pathlib import Path

import pytest

from ssmr_codegen import __main__ as ssmr
from ssmr_codegen import bench_targets, build, paths

ROOT = Path(__file__).resolve().parents[1]


def _run(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = ssmr.main(argv)
    return code, out.getvalue(), err.getvalue()


def test_ssmr_lists_every_command_and_refuses_unknown_ones() -> None:
    code, out, _ = _run(["--help"])
    assert code == 0
    for name in ("simulate", "compare", "montecarlo", "side-by-side", "firmware", "fmu", "bench"):
        assert f"\n  {name} " in out
    code, _, err = _run(["simulat"])
    assert code == 2 and err.startswith("error: unknown command 'simulat'") and err.count("\n") == 1
    assert _run([])[0] == 2


@pytest.mark.parametrize("name", list(ssmr.COMMANDS))
def test_every_subcommand_has_help_under_its_ssmr_name(name: str) -> None:
    code, out, _ = _run([name, "--help"])
    assert code == 0 and out.startswith(f"usage: ssmr {name}")


def test_ssmr_gives_the_exit_codes_of_python_m(tmp_path: Path) -> None:
    argv = ["--config", "no_such_scenario"]
    direct = subprocess.run(
        [sys.executable, "-m", "ssmr_codegen.simulate", *argv], capture_output=True, text=True
    )
    via = subprocess.run(
        [sys.executable, "-m", "ssmr_codegen", "simulate", *argv], capture_output=True, text=True
    )
    assert direct.returncode == via.returncode == 2 and direct.stderr == via.stderr
    ok = subprocess.run(
        [sys.executable, "-m", "ssmr_codegen", "simulate", "--no-plots",
         "--set", "simulation.T=0.2", "--out", str(tmp_path / "r")],
        capture_output=True, text=True,
    )  # fmt: skip
    assert ok.returncode == 0 and (tmp_path / "r" / "summary.json").is_file(), ok.stderr


def test_a_checkout_uses_generated_and_build(monkeypatch: pytest.MonkeyPatch) -> None:
    assert paths.checkout_root() == ROOT and paths.is_checkout()
    assert paths.generated_dir() == ROOT / "generated" == build.GENERATED_DIR
    assert paths.build_dir() == ROOT / "build" == build.BUILD_DIR
    assert paths.dist_dir("firmware") == ROOT / "dist" / "firmware"
    assert len(paths.generated_input_hash()) == 64
    monkeypatch.setenv(paths.CACHE_ENV, "/tmp/some-cache")
    assert paths.cache_root() == Path("/tmp/some-cache")
    monkeypatch.delenv(paths.CACHE_ENV)
    assert "ssmr-codegen" in str(paths.cache_root())


def test_no_module_finds_the_repository_from_its_own_file() -> None:
    # paths.py is the one place that knows the layout of a checkout and of a wheel
    offenders = [
        p.relative_to(ROOT).as_posix()
        for p in (ROOT / "src" / "ssmr_codegen").rglob("*.py")
        if p.name != "paths.py" and re.search(r"__file__\)\.resolve\(\)\.parents\[", p.read_text())
    ]
    assert offenders == []


def test_bench_rows_are_met_or_missed() -> None:
    r = {"controller_c_ns": 50.0, "sim_loop_ms": 60.0, "speedup_vs_numpy": 500.0}
    by_key = {t.key: t.status for t in bench_targets.targets(r)}
    assert by_key["controller_c_ns"] == "met" and by_key["sim_loop_ms"] == "missed"
    assert by_key["speedup_vs_numpy"] == "met"  # a lower bound
    assert by_key["montecarlo_s"] == "not measured"
    lines = bench_targets.table_lines(r)
    assert lines[-1].startswith("2 of ") and "missed: 50 s paper scenario" in lines[-1]
    assert "| 50 s paper scenario, runtime loop | 60 ms | <= 50 ms | missed |" in (
        bench_targets.markdown(r)
    )


def test_readme_is_short() -> None:
    assert len((ROOT / "README.md").read_text().splitlines()) <= 150


#: words of the development process that user-facing text must not use
DEVELOPMENT = re.compile(r"\b(issue \d+|issues? asks?|this branch|last release|wave \d)\b", re.I)


def test_no_development_language_in_docs_or_help() -> None:
    texts = {p.relative_to(ROOT).as_posix(): p.read_text() for p in (ROOT / "docs").rglob("*.md")}
    texts["README.md"] = (ROOT / "README.md").read_text()
    for name in ssmr.COMMANDS:
        texts[f"ssmr {name} --help"] = _run([name, "--help"])[1]
    found = {k: DEVELOPMENT.findall(v) for k, v in texts.items() if DEVELOPMENT.search(v)}
    assert found == {}
