"""Fuzzing every command with hostile input: no traceback, exit 0/2/3, one-line errors,
nothing outside --out touched, no hang on a FIFO or a device.

Scenario values and names, --set, --out (folders, files, FIFOs, links to devices, names
over 255 bytes, folders with a planted marker) and file inputs (--config/--scenario and
--resume: FIFOs, devices, huge, non-UTF-8, NUL bytes, folders). CI runs a derandomized
share; ``make fuzz`` runs ``SSMR_FUZZ_EXAMPLES`` (2000) in-process simulate cases, a tenth
of that through a real subprocess and a tenth for each other command, with random seeds,
and prints the case count and the outcomes by exit code.
"""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import tomllib
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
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
        if p.is_symlink():
            entry = ("l", os.readlink(p).encode())
        elif p.is_dir():
            entry = ("d", b"")
        elif stat.S_ISREG(p.lstat().st_mode):
            st = p.lstat()  # huge files by size and head only
            entry = ("f", p.read_bytes() if st.st_size < 2**20 else str(st.st_size).encode())
        else:
            entry = ("o", b"")  # a FIFO: never read
        out[str(p.relative_to(root))] = entry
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


#: outcomes of every fuzz case: (command, exit status) -> count, printed by `make fuzz`
FUZZ_OUTCOMES: Counter[tuple[str, int]] = Counter()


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

    def guarded_swap(staging: Path, out: Path, *a: object) -> None:
        # a bug in the safeguards must fail the test, not delete files outside the sandbox
        assert box.root in out.resolve().parents, out
        real_swap(staging, out, *a)  # type: ignore[arg-type]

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
        FUZZ_OUTCOMES["simulate", code] += 1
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
        FUZZ_OUTCOMES["simulate (process)", proc.returncode] += 1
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


# --- every command, hostile files ----------------------------------------------------------
OTHER_EXAMPLES = max(8, EXAMPLES // 10)
#: hostile file inputs, made in the sandbox by _make_inputs (name -> what it is)
FILE_INPUTS = (
    "good.toml",  # a valid scenario (base paper_mc: every command can run it)
    "fifo.toml",  # a FIFO: reading it would block forever
    "zero.toml",  # a link to /dev/zero: endless
    "null.toml",  # a link to /dev/null: a device
    "huge.toml",  # 64 MB (sparse)
    "latin1.toml",  # not UTF-8
    "nul.toml",  # NUL bytes in the text
    "nulbase.toml",  # base = "...\u0000..."
    "folder.toml",  # a folder
    "missing.toml",  # no such file
    "paper",  # a shipped name
    "nope",  # not a shipped name
)
#: hostile --out values beyond those of simulate's fuzzing
HOSTILE_OUTS = (
    "fifo_out",  # a FIFO where the folder would go
    "zero_link",  # a link to /dev/zero
    "mine_link",  # a link to the user's folder
    "planted",  # a folder whose marker files are FIFOs
    "planted_zero",  # a folder whose marker files link to /dev/zero
    "mine/thesis.tex/x",  # under a file
    "n" * 300,  # a name over 255 bytes
)
MARKERS = ("summary.json", "comparison.json", "study.json", "ssmr_firmware.json", "ssmr_fmu.json")


def _make_inputs(box: Sandbox) -> None:
    w = box.work
    (w / "good.toml").write_text('base = "paper_mc"\nname = "fz"\n')
    os.mkfifo(w / "fifo.toml")
    (w / "zero.toml").symlink_to("/dev/zero")
    (w / "null.toml").symlink_to("/dev/null")
    with (w / "huge.toml").open("wb") as fh:
        fh.truncate(64 * 2**20)
    (w / "latin1.toml").write_bytes(b'name = "caf\xe9"\n')
    (w / "nul.toml").write_bytes(b'base = "paper"\nname = "a\x00b"\n')
    (w / "nulbase.toml").write_text('base = "pa\\u0000per.toml"\n')
    (w / "folder.toml").mkdir()
    os.mkfifo(w / "fifo_out")
    (w / "zero_link").symlink_to("/dev/zero")
    (w / "mine_link").symlink_to(w / "mine")
    for folder, how in (("planted", "fifo"), ("planted_zero", "zero")):
        (w / folder).mkdir()
        for m in MARKERS:
            if how == "fifo":
                os.mkfifo(w / folder / m)
            else:
                (w / folder / m).symlink_to("/dev/zero")
    # a study to resume whose files are hostile: study.json a FIFO, runs.jsonl a device
    (w / "bad_study").mkdir()
    os.mkfifo(w / "bad_study" / "study.json")
    (w / "dev_study").mkdir()
    (w / "dev_study" / "study.json").symlink_to("/dev/zero")
    (w / "junk_study").mkdir()
    (w / "junk_study" / "study.json").write_bytes(b'{"tool": "ssmr-codegen", "kind": "mo\xff\x00')


@contextlib.contextmanager
def _deadline(seconds: int) -> Iterator[None]:
    """Fail a case that hangs (a FIFO read) instead of hanging the test run."""

    def hung(signum: int, frame: object) -> None:
        raise AssertionError(f"the command hung for {seconds} s")

    previous = signal.signal(signal.SIGALRM, hung)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def _command_main(command: str) -> Callable[[list[str]], int]:
    import importlib

    if command == "fmu":
        from ssmr_codegen.fmu.__main__ import main as fmu_main

        return fmu_main
    if command == "firmware":
        from ssmr_codegen.firmware.writer import main as fw_main

        return fw_main
    return importlib.import_module(f"ssmr_codegen.{command}").main  # type: ignore[no-any-return]


def _cheap(command: str) -> contextlib.ExitStack:
    """Stand-ins for the slow parts the fuzzing does not test (the C compiler of the FMU,
    the full-length runs of side_by_side and tuning): the command shells stay real."""
    stack = contextlib.ExitStack()
    mp = stack.enter_context(pytest.MonkeyPatch.context())
    if command == "fmu":
        from ssmr_codegen.fmu import writer as fmu_writer

        mp.setattr(fmu_writer, "compile_binary", lambda f, src, lib: lib.write_bytes(b"\x7fELF"))
    elif command == "side_by_side":
        from ssmr_codegen import side_by_side

        mp.setattr(side_by_side, "run_all", lambda lib, *a: {})
        mp.setattr(side_by_side, "document", lambda runs: side_by_side.HEADER + "| t |\n")
        mp.setattr(side_by_side, "FIGURES", {})
    elif command == "tuning":
        from ssmr_codegen import tuning

        mp.setattr(tuning, "_run", lambda args, s, lib: 0)
    return stack


SHORT_RUN = ["--set", "simulation.T=0.02"]


def _argv(command: str, cfg: str, out: str | None, flag: str, number: int) -> list[str]:
    """The command line of one case."""
    o = [] if out is None else ["--out", out]
    if command == "simulate":
        return ["--config", cfg, "--no-plots", *SHORT_RUN, *o]
    if command == "compare":
        ctrl = ("ntsmc", "smc", "ntsmc,kanayama_pi", "bogus", "")[number % 5]
        return ["--config", cfg, "--controllers", ctrl, "--no-plots", *SHORT_RUN, *o]
    if command == "montecarlo":
        if flag == "resume":
            study = ("bad_study", "dev_study", "junk_study", "mine", "fifo_out", cfg)[number % 6]
            return ["--resume", study, "--workers", "0"]
        n = (1, 2, 0, -1)[number % 4]
        return ["--config", cfg, "--n", str(n), "--workers", "0", *SHORT_RUN, *o]
    if command == "firmware":
        return ["--scenario", cfg, "--out", out or "fw"]
    if command == "fmu":
        return ["--config", cfg, "--out", out or "fm"]
    if command == "side_by_side":
        target = out or "s.md"
        return ["--out", target] if flag != "figures" else ["--figures", target]
    if command == "tuning":
        return ["--config", cfg, *(["--check"] if number % 2 else [])]
    if command == "tune":
        if flag == "resume":
            folder = ("bad_study", "junk_study", "mine", cfg)[number % 4]
            return ["--resume", folder, "--workers", "0"]
        budget = (1, 2, 0)[number % 3]
        return ["--config", cfg, "--controller", "smc", "--budget", str(budget), "--workers",
                "0", "--no-plots", *SHORT_RUN, *o]  # fmt: skip
    raise AssertionError(command)


COMMANDS = (
    "compare", "montecarlo", "firmware", "fmu", "side_by_side", "tuning", "tune", "simulate"
)  # fmt: skip


@pytest.mark.parametrize("command", COMMANDS)
@settings(max_examples=OTHER_EXAMPLES, deadline=None)
@given(
    st.sampled_from(FILE_INPUTS),
    st.one_of(outs, st.sampled_from(HOSTILE_OUTS)),
    st.sampled_from(["", "resume", "figures"]),
    st.integers(0, 59),
)
def test_every_command_with_hostile_files(
    command: str, cfg: str, out_arg: str | None, flag: str, number: int
) -> None:
    box = Sandbox()
    cwd = Path.cwd()
    real_swap = fsutil.swap_in

    def guarded_swap(staging: Path, out: Path, *a: object) -> None:
        assert box.root in out.resolve().parents, out
        real_swap(staging, out, *a)  # type: ignore[arg-type]

    fsutil.swap_in = guarded_swap  # type: ignore[assignment]
    try:
        _make_inputs(box)
        os.chdir(box.work)
        args = _argv(command, cfg, out_arg, flag, number)
        before = snapshot(box.root, None)
        err = io.StringIO()
        with (
            _cheap(command),
            _deadline(120),
            contextlib.redirect_stdout(io.StringIO()),
            contextlib.redirect_stderr(err),
        ):
            code = _command_main(command)(args)
        FUZZ_OUTCOMES[command, code] += 1
        message = err.getvalue()
        assert "Traceback" not in message, message
        assert code in (0, 2, 3), (args, code, message)
        if code != 0:
            assert message.startswith("error: ") and message.count("\n") == 1, (args, message)
            assert snapshot(box.root, None) == before, args
            return
        # a success wrote its own output only: the folder (or file) and the folders on the
        # way to it, nothing else
        written = _written(command, args, box)
        after = snapshot(box.root, written)
        before = {k: v for k, v in before.items() if not _inside(box.root / k, written)}
        after = {k: v for k, v in after.items() if (box.root / k) not in written.parents}
        before = {k: v for k, v in before.items() if (box.root / k) not in written.parents}
        assert after == before, (args, sorted(set(after) ^ set(before)))
    finally:
        os.chdir(cwd)
        fsutil.swap_in = real_swap  # type: ignore[assignment]
        box.close()


def _written(command: str, args: list[str], box: Sandbox) -> Path:
    """Where a successful case wrote."""
    if "--resume" in args:
        return (box.work / args[args.index("--resume") + 1]).resolve()
    for flag in ("--out", "--figures"):
        if flag in args:
            return (box.work / args[args.index(flag) + 1]).resolve()
    if command == "tuning":
        return box.work / "nothing"
    return next((box.work / "results").iterdir()).resolve()
