"""The wheel works outside the checkout: built with `python -m build`, installed into a new
venv, run from a temporary folder with an empty per-user cache.

The new venv gets the wheel itself (no dependencies); the dependencies are those of this
test's interpreter, seen through a .pth file, so that the test needs no network and stays
short. Only the installed wheel's ``ssmr_codegen`` is importable there: the editable
install's hook is a .pth of the borrowed folder, which Python does not process. Set
SSMR_WHEEL_FULL=1 to install the wheel with its dependencies from the package index instead.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tarfile
import zipfile
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _env(tmp: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["SSMR_CACHE_DIR"] = str(tmp / "cache")
    return env


@cache
def _dist(out: str) -> tuple[Path, Path]:
    """(wheel, sdist) built from this checkout into ``out``."""
    subprocess.run(
        [sys.executable, "-m", "build", "--outdir", out, str(ROOT)],
        check=True,
        capture_output=True,
        text=True,
    )
    (wheel,) = Path(out).glob("*.whl")
    (sdist,) = Path(out).glob("*.tar.gz")
    return wheel, sdist


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    """(the venv's bin folder, a working folder outside the checkout, the wheel)."""
    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler")
    tmp = tmp_path_factory.mktemp("wheel")
    wheel, _ = _dist(str(tmp / "dist"))
    venv = tmp / "venv"
    full = os.environ.get("SSMR_WHEEL_FULL") == "1"
    subprocess.run(
        [sys.executable, "-m", "venv", *([] if full else ["--without-pip"]), str(venv)],
        check=True,
    )
    py = venv / "bin" / "python"
    pip = [str(py), "-m", "pip"] if full else [sys.executable, "-m", "pip", "--python", str(py)]
    subprocess.run(
        [*pip, "install", "--quiet", *([] if full else ["--no-deps"]), str(wheel)],
        check=True,
        capture_output=True,
        text=True,
    )
    if not full:
        purelib = subprocess.run(
            [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
            check=True,
            capture_output=True,
            text=True,
        ).stdout.strip()
        (Path(purelib) / "_test_dependencies.pth").write_text(
            sysconfig.get_paths()["purelib"] + "\n"
        )
    work = tmp / "work"
    work.mkdir()
    return venv / "bin", work, wheel


def test_wheel_ships_the_generated_c_and_the_console_script(
    installed: tuple[Path, Path, Path],
) -> None:
    _, _, wheel = installed
    names = set(zipfile.ZipFile(wheel).namelist())
    shipped = {Path(n).name for n in names if n.startswith("ssmr_codegen/_generated/")}
    assert {p.name for p in (ROOT / "generated").glob("*.[ch]")} <= shipped
    assert "ssmr_codegen/report/csv_rows.c" in names
    assert "ssmr_codegen/scenarios/paper.toml" in names
    (ep,) = [n for n in names if n.endswith("entry_points.txt")]
    assert "ssmr = ssmr_codegen.__main__:main" in zipfile.ZipFile(wheel).read(ep).decode()


def test_installed_package_reproduces_the_paper_from_any_folder(
    installed: tuple[Path, Path, Path],
) -> None:
    bin_dir, work, _ = installed
    env = _env(work)
    where = subprocess.run(
        [str(bin_dir / "python"), "-c",
         "import ssmr_codegen, ssmr_codegen.paths as p; "
         "print(ssmr_codegen.__file__); print(p.is_checkout())"],
        cwd=work, env=env, capture_output=True, text=True, check=True,
    ).stdout.split()  # fmt: skip
    assert not Path(where[0]).is_relative_to(ROOT) and where[1] == "False"

    run = subprocess.run(
        [str(bin_dir / "ssmr"), "simulate", "--no-plots"],
        cwd=work, env=env, capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    # the first use compiles into the per-user cache, and says so in one line
    lines = run.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("compiling the generated C into "), lines
    assert str(work / "cache" / "build-") in lines[0]
    summary = json.loads((work / "results" / "paper" / "summary.json").read_text())
    final = summary["metrics"]["final_position_error_m"]
    assert final == pytest.approx(8.801e-3, abs=0.5e-6)  # the paper scenario's 8.801 mm

    # the second use loads the cached library silently; `python -m` gives the same exit codes
    again = subprocess.run(
        [str(bin_dir / "python"), "-m", "ssmr_codegen.simulate", "--no-plots", "--out", "r2"],
        cwd=work, env=env, capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert again.returncode == 0 and again.stderr == "", again.stderr
    for cmd in ([str(bin_dir / "ssmr"), "simulate"], [str(bin_dir / "python"), "-m",
                                                      "ssmr_codegen.simulate"]):  # fmt: skip
        bad = subprocess.run(
            [*cmd, "--config", "no_such"], cwd=work, env=env, capture_output=True, text=True
        )
        assert bad.returncode == 2 and bad.stderr.count("\n") == 1, bad.stderr


def test_installed_package_exports_firmware_and_fmus(installed: tuple[Path, Path, Path]) -> None:
    bin_dir, work, _ = installed
    env = _env(work)
    fw = subprocess.run(
        [str(bin_dir / "ssmr"), "firmware"], cwd=work, env=env, capture_output=True, text=True
    )
    assert fw.returncode == 0, fw.stderr
    assert (work / "dist" / "firmware" / "ssmr_controller.c").is_file()
    assert (work / "dist" / "firmware" / "Makefile").is_file()
    pytest.importorskip("fmpy")  # the fmu extra ships the FMI headers
    fmu = subprocess.run(
        [str(bin_dir / "ssmr"), "fmu"], cwd=work, env=env, capture_output=True, text=True
    )
    assert fmu.returncode == 0, fmu.stderr
    for name in ("ssmr_plant.fmu", "ssmr_controller.fmu"):
        with zipfile.ZipFile(work / "dist" / "fmu" / name) as z:
            assert "modelDescription.xml" in z.namelist()
            assert any(n.startswith("binaries/") and n.endswith(".so") for n in z.namelist())


def test_sdist_carries_what_a_wheel_needs(installed: tuple[Path, Path, Path]) -> None:
    _, _, wheel = installed
    (sdist,) = wheel.parent.glob("*.tar.gz")

    with tarfile.open(sdist) as t:
        names = {Path(n).relative_to(Path(n).parts[0]).as_posix() for n in t.getnames()}
    assert {f"generated/{p.name}" for p in (ROOT / "generated").glob("*.[ch]")} <= names
    assert {"setup.py", "MANIFEST.in", "harness/ssmr_harness.c"} <= names
