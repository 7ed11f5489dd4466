"""Fuzzing the CLI with hostile input: no traceback, exit 0/2/3, nothing outside --out touched.

CI runs a derandomized share; ``make fuzz`` runs ``SSMR_FUZZ_EXAMPLES`` (2000) in-process
cases and a tenth of that through a real subprocess, with random seeds.
"""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

from hypothesis import given, settings
from hypothesis import strategies as st

from ssmr_codegen import fsutil
from ssmr_codegen.simulate import main

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "src" / "ssmr_codegen" / "scenarios" / "paper.toml"
PAPER_DATA = tomllib.loads(PAPER.read_text())
LEAVES = [
    (sec, key) for sec, table in PAPER_DATA.items() if isinstance(table, dict) for key in table
] + [("output", "every"), ("output", "series")]
EXAMPLES = int(os.environ.get("SSMR_FUZZ_EXAMPLES", "40"))


class Raw(str):
    """A TOML value written as it is (for nesting and huge integers)."""


hostile_values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e-320, 5e-324, 1e300, -1e300, 1e308, 0.0, -0.0]),
    st.integers(-(10**6), 10**6),
    st.sampled_from([Raw("1" + "0" * 400), Raw("-" + "9" * 30)]),
    st.booleans(),
    st.text(max_size=12),
    st.text(alphabet="-+*/()t", min_size=1, max_size=40),
    st.lists(st.floats(-5, 5), max_size=4),
    st.lists(st.sampled_from([1e300, 1e-320, 0.0, 1.5]), min_size=2, max_size=3),
    st.integers(1, 3000).map(lambda k: Raw("[" * k + "]" * k)),
    st.integers(1, 800).map(lambda k: "-" * k + "t"),
    st.integers(1, 5000).map(lambda k: "t+" * k + "1"),
    st.sampled_from(
        [
            "0.1*sin(t)",
            "(t > 1)",
            "1e400",
            "t**-1",
            "abs(",
            "pi",
            "sign",
            "t**0.5",
            "1" + "0" * 400,
            "__import__('os')",
            "t if t else 1",
        ]
    ),
)
names = st.one_of(
    st.sampled_from(
        [
            "..",
            ".",
            "/tmp/x",
            "a/b",
            ".hidden",
            "",
            "ok-name",
            "x" * 200,
            "a\x00b",
            "../../etc",
            "con",
            "name.with.dots",
            "~",
            "$HOME",
        ]
    ),
    st.text(max_size=20),
)
outs = st.one_of(
    st.none(),
    st.sampled_from(
        [
            ".",
            "",
            "..",
            "res",
            "res/",
            "./res",
            "a/../res",
            "deep/er/res",
            "file.txt",
            "mine",
            "mine/sub",
            "res/../mine",
            "../sibling",
            "~",
        ]
    ),
)


def _toml_value(v: object) -> str:
    if isinstance(v, Raw):
        return str(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if v != v:
            return "nan"
        if v in (float("inf"), float("-inf")):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(v)


def _scenario_text(changes: list, extras: list, name: str | None) -> str:
    lines = ['base = "paper"']
    if name is not None:
        lines.append(f"name = {_toml_value(name)}")
    tables: dict[str, list[str]] = {}
    for (sec, key), value in changes:
        tables.setdefault(sec, []).append(f"{key} = {_toml_value(value)}")
    for sec, key, value in extras:
        tables.setdefault(sec, []).append(f"{key} = {_toml_value(value)}")
    for sec, rows in tables.items():
        lines.append(f"[{sec}]")
        seen: set[str] = set()
        for row in rows:  # a repeated key is itself invalid TOML: keep the first
            k = row.split(" = ")[0]
            if k not in seen:
                seen.add(k)
                lines.append(row)
    return "\n".join(lines) + "\n"


def snapshot(root: Path, skip: Path | None) -> dict[str, tuple[str, bytes]]:
    out = {}
    for p in sorted(root.rglob("*")):
        if skip is not None and (p == skip or skip in p.parents):
            continue
        out[str(p.relative_to(root))] = ("d", b"") if p.is_dir() else ("f", p.read_bytes())
    return out


class Sandbox:
    """A folder tree with the user's files in it; the CLI runs with its cwd inside."""

    def __init__(self) -> None:
        self.root = Path(tempfile.mkdtemp(prefix="ssmr-fuzz-"))
        self.work = self.root / "work"
        (self.work / "mine" / "sub").mkdir(parents=True)
        (self.work / "mine" / "thesis.tex").write_text("keep")
        (self.work / "file.txt").write_text("keep")
        (self.root / "sibling").mkdir()
        (self.root / "sibling" / "data.csv").write_text("1,2\n")

    def close(self) -> None:
        shutil.rmtree(self.root, ignore_errors=True)


def _check_outcome(code: int, err: str, box: Sandbox, out: Path | None, before: dict) -> None:
    assert "Traceback" not in err, err
    assert code in (0, 2, 3), (code, err)
    if code != 0:
        assert err.startswith("error: ") and err.count("\n") == 1, err
    after = snapshot(box.root, out if code == 0 else None)
    if code == 0:
        assert out is not None
        # a successful run replaces its output folder and may create the folders on the
        # way to it; everything else must be as it was
        before = {
            k: v
            for k, v in before.items()
            if not _inside(box.root / k, out) and (box.root / k) not in out.parents
        }
        after = {k: v for k, v in after.items() if (box.root / k) not in out.parents}
    assert after == before, sorted(set(after) ^ set(before))


def _inside(p: Path, folder: Path) -> bool:
    return p == folder or folder in p.parents


def _in_process(args: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        code = main(args)
    return code, err.getvalue()


@settings(max_examples=EXAMPLES, deadline=None)
@given(
    st.lists(st.tuples(st.sampled_from(LEAVES), hostile_values), max_size=3),
    st.lists(
        st.tuples(
            st.sampled_from([*PAPER_DATA, "output", "extra"]),
            st.text("abcxyz_", min_size=1, max_size=6),
            hostile_values,
        ),
        max_size=1,
    ),
    st.one_of(st.none(), names),
    outs,
    st.lists(st.tuples(st.sampled_from(LEAVES), hostile_values), max_size=1),
)
def test_hostile_input_never_shows_a_traceback_nor_touches_other_files(
    changes: list, extras: list, name: str | None, out_arg: str | None, sets: list
) -> None:
    box = Sandbox()
    cwd = Path.cwd()
    real_swap = fsutil.swap_in

    def guarded_swap(staging: Path, out: Path) -> None:
        # a bug in the safeguards must fail the test, not delete files outside the sandbox
        assert box.root in out.resolve().parents, out
        real_swap(staging, out)

    fsutil.swap_in = guarded_swap  # type: ignore[assignment]
    try:
        cfg = box.root / "fuzz.toml"
        try:
            cfg.write_text(_scenario_text(changes, extras, name), encoding="utf-8")
        except UnicodeEncodeError:
            return
        os.chdir(box.work)
        args = ["--config", str(cfg), "--no-plots", "--set", "simulation.T=0.02"]
        for (sec, key), value in sets:
            args += ["--set", f"{sec}.{key}={_toml_value(value)}"]
        out = None
        if out_arg is not None:
            args += ["--out", out_arg]
            out = (box.work / out_arg).resolve() if out_arg not in ("", "~") else None
        before = snapshot(box.root, None)
        code, err = _in_process(args)
        written = out
        if code == 0 and out is None:
            written = next((box.work / "results").iterdir())
        _check_outcome(code, err, box, written, before)
    finally:
        os.chdir(cwd)
        fsutil.swap_in = real_swap  # type: ignore[assignment]
        box.close()


@settings(max_examples=max(5, EXAMPLES // 10), deadline=None)
@given(st.lists(st.tuples(st.sampled_from(LEAVES), hostile_values), max_size=2), outs)
def test_hostile_input_through_a_real_process(changes: list, out_arg: str | None) -> None:
    box = Sandbox()
    try:
        cfg = box.root / "fuzz.toml"
        try:
            cfg.write_text(_scenario_text(changes, [], None), encoding="utf-8")
        except UnicodeEncodeError:
            return
        args = ["--config", str(cfg), "--no-plots", "--set", "simulation.T=0.02"]
        if out_arg is not None:
            args += ["--out", out_arg]
        before = snapshot(box.root, None)
        proc = subprocess.run(
            [sys.executable, "-m", "ssmr_codegen.simulate", *args],
            cwd=box.work,
            capture_output=True,
            text=True,
            timeout=120,
        )
        out = None
        if proc.returncode == 0:
            out = (
                (box.work / out_arg).resolve()
                if out_arg
                else next((box.work / "results").iterdir())
            )
        _check_outcome(proc.returncode, proc.stderr, box, out, before)
    finally:
        box.close()
