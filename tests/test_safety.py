"""Never lose a user's files: --out safeguards, safe names, locks, signals, stale folders."""

from __future__ import annotations

import contextlib
import importlib
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ssmr_codegen import build, fsutil
from ssmr_codegen.cli import overrides_tag
from ssmr_codegen.report import outputs
from ssmr_codegen.simulate import main

SHORT = ["--no-plots", "--set", "simulation.T=0.05"]


def run_cli(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(args)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def tree(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): (p.read_bytes() if p.is_file() else b"<dir>")
        for p in sorted(root.rglob("*"))
    }


@pytest.fixture
def no_replacing(monkeypatch: pytest.MonkeyPatch) -> None:
    """For tests of folders that must be refused: fail instead of touching them."""

    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("a refused --out reached the write step")

    monkeypatch.setattr(fsutil, "make_staging", refuse)
    monkeypatch.setattr(fsutil, "swap_in", refuse)


def test_foreign_folder_is_refused_and_kept(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mydata = tmp_path / "mydata"
    (mydata / "sub").mkdir(parents=True)
    (mydata / "thesis.tex").write_text("keep")
    before = tree(tmp_path)
    code, _, err = run_cli([*SHORT, "--out", str(mydata)], capsys)
    assert code == 2 and err.count("\n") == 1, err
    assert str(mydata) in err and "not replaced" in err and "new or empty folder" in err
    assert tree(tmp_path) == before


def test_results_folder_with_a_foreign_file_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "res"
    assert main([*SHORT, "--out", str(out)]) == 0
    (out / "notes.txt").write_text("mine")
    before = tree(tmp_path)
    code, _, err = run_cli([*SHORT, "--out", str(out)], capsys)
    assert code == 2 and "'notes.txt'" in err and err.count("\n") == 1
    assert tree(tmp_path) == before


def test_own_results_and_empty_folders_are_replaced(tmp_path: Path) -> None:
    out = tmp_path / "res"
    out.mkdir()
    assert main([*SHORT, "--out", str(out)]) == 0
    marker = json.loads((out / "summary.json").read_text())
    assert marker["tool"] == "ssmr-codegen" and marker["format_version"] == 2
    assert main(["--no-plots", "--set", "simulation.T=0.1", "--out", str(out)]) == 0
    assert json.loads((out / "summary.json").read_text())["run"]["n_steps"] == 100
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]  # no lock or staging left


@pytest.mark.parametrize("which", ["dot", "empty", "root", "home", "repo", "cwd", "ancestor"])
def test_dangerous_out_is_refused(
    which: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    no_replacing: None,
) -> None:
    work = tmp_path / "a" / "b"
    work.mkdir(parents=True)
    (work / "keep.txt").write_text("keep")
    monkeypatch.chdir(work)
    out = {
        "dot": ".",
        "empty": "",
        "root": "/",
        "home": str(Path.home()),
        "repo": str(build.REPO_ROOT),
        "cwd": str(work),
        "ancestor": str(tmp_path / "a"),
    }[which]
    before = tree(tmp_path)
    code, _, err = run_cli([*SHORT, "--out", out], capsys)
    assert code == 2 and err.startswith("error: --out") and err.count("\n") == 1, err
    assert "refusing" in err
    assert tree(tmp_path) == before


@pytest.mark.parametrize("name", ["..", ".", "/tmp/elsewhere", "a/b", ".hidden", "", "x" * 101])
def test_unsafe_scenario_names_are_refused(
    name: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.chdir(tmp_path)
    cfg = tmp_path / "shared.toml"
    cfg.write_text(f'base = "paper"\nname = {json.dumps(name)}\n[simulation]\nT = 0.05\n')
    before = tree(tmp_path)
    code, _, err = run_cli(["--config", str(cfg), "--no-plots"], capsys)
    assert code == 2 and "name = " in err and "not starting with '.'" in err, err
    assert tree(tmp_path) == before


def test_file_name_that_is_not_a_safe_name(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    cfg = tmp_path / "my run.toml"
    paper = build.REPO_ROOT / "src" / "ssmr_codegen" / "scenarios" / "paper.toml"
    cfg.write_text(paper.read_text().replace('name = "paper"', ""))
    code, _, err = run_cli(["--config", str(cfg), "--no-plots"], capsys)
    assert code == 2 and "set name =" in err


def test_overrides_write_their_own_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["--no-plots", "--set", "simulation.T=0.05"]) == 0
    first = tmp_path / "results" / f"paper-{overrides_tag(['simulation.T=0.05'])}"
    assert f"results in {first.relative_to(tmp_path)}" in capsys.readouterr().out
    before = tree(first)
    sets = ["simulation.T=0.05", "controller.compensation=sign", "gains.k1=[6,6]"]
    args = [x for s in sets for x in ("--set", s)]
    assert main(["--no-plots", *args]) == 0
    second = tmp_path / "results" / f"paper-{overrides_tag(sets)}"
    assert f"results in {second.relative_to(tmp_path)}" in capsys.readouterr().out
    assert second != first and tree(first) == before
    summary = json.loads((second / "summary.json").read_text())
    assert summary["run"]["overrides"] == sets
    assert summary["scenario"]["controller"]["compensation"] == "sign"


def test_second_run_into_a_locked_folder_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "res"
    with fsutil.FolderLock(out):
        code, _, err = run_cli([*SHORT, "--out", str(out)], capsys)
    assert code == 2 and "in use by another run" in err and f"pid {os.getpid()}" in err
    assert not out.exists()
    assert main([*SHORT, "--out", str(out)]) == 0  # released: the next run goes ahead


def test_lock_is_exclusive_across_processes(tmp_path: Path) -> None:
    out = tmp_path / "res"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from pathlib import Path; "
            "from ssmr_codegen import fsutil; l = fsutil.FolderLock(Path(sys.argv[1])); "
            "l.acquire(); print('locked', flush=True); time.sleep(60)",
            str(out),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "locked"
        with pytest.raises(fsutil.FolderInUseError, match=str(holder.pid)):
            fsutil.FolderLock(out).acquire()
    finally:
        holder.kill()
        holder.wait()
    with fsutil.FolderLock(out):  # a dead holder's lock is free
        pass
    assert not (tmp_path / ".res.lock").exists()


def _wait_for(cond: object, timeout: float = 60.0) -> None:
    t0 = time.monotonic()
    while not cond():  # type: ignore[operator]
        if time.monotonic() - t0 > timeout:
            raise AssertionError("timed out")
        time.sleep(0.02)


@pytest.mark.parametrize("plots", [False, True])
def test_sigterm_cleans_up_and_exits_143(plots: bool, tmp_path: Path) -> None:
    out = tmp_path / "res"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "ssmr_codegen.simulate",
            "--out",
            str(out),
            "--set",
            "simulation.T=400",
            *([] if plots else ["--no-plots"]),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        # mid-write: the second pass has started streaming the series into the staging folder
        _wait_for(lambda: any((p / "timeseries.csv").exists() for p in tmp_path.glob(".res.tmp-*")))
        time.sleep(0.2)
        children = _children(proc.pid)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 143, err
    assert (
        "Traceback" not in err and "interrupted (SIGTERM)" in err and err.strip().count("\n") == 0
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == []
    assert plots == bool(children)  # the figure workers, and they are gone
    assert not [c for c in children if Path(f"/proc/{c}").exists()]


def _children(pid: int) -> list[int]:
    out = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                if int((p / "stat").read_text().split(")")[1].split()[1]) == pid:
                    out.append(int(p.name))
            except (OSError, IndexError, ValueError):
                continue
    return out


def test_stale_staging_of_dead_runs_is_removed(tmp_path: Path) -> None:
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"],
        capture_output=True,
        text=True,
        check=True,
    )
    pid = int(dead.stdout)
    stale = tmp_path / f".res.tmp-{pid}-abc123"
    stale.mkdir()
    (stale / fsutil.STAGING_MARK).write_text(f"{pid}\n")
    (stale / "timeseries.csv").write_text("x" * 1000)
    old = tmp_path / f".other.old-{pid}-zz"
    old.mkdir()
    (old / fsutil.STAGING_MARK).write_text(f"{pid}\n")
    alive = tmp_path / f".res.tmp-{os.getppid()}-abc"  # a live process: never touched
    alive.mkdir()
    (alive / fsutil.STAGING_MARK).write_text("x")
    unmarked = tmp_path / f".res.tmp-{pid}-user"  # not ours: never touched
    unmarked.mkdir()
    assert main([*SHORT, "--out", str(tmp_path / "res")]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["res", alive.name, unmarked.name])


def test_out_under_a_file_fails_before_the_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "A").write_text("a file")
    ran = []
    monkeypatch.setattr("ssmr_codegen.runtime.engine.run", lambda *a, **k: ran.append(1))
    code, _, err = run_cli([*SHORT, "--out", str(tmp_path / "A" / "B")], capsys)
    assert code == 2 and "cannot create its parent folder" in err and not ran
    assert (tmp_path / "A").read_text() == "a file"


def test_result_folders_follow_the_umask(tmp_path: Path) -> None:
    old = os.umask(0o022)
    try:
        assert main([*SHORT, "--out", str(tmp_path / "res")]) == 0
    finally:
        os.umask(old)
    assert (tmp_path / "res").stat().st_mode & 0o777 == 0o755


def test_broken_pipe_is_quiet(tmp_path: Path) -> None:
    out = tmp_path / "res"
    cmd = (
        f"{sys.executable} -m ssmr_codegen.simulate --no-plots --set simulation.T=0.05 "
        f"--out {out} | head -1"
    )
    proc = subprocess.run(["bash", "-c", cmd], capture_output=True, text=True, timeout=120)
    assert proc.stdout.startswith("scenario paper: results in")
    assert "Traceback" not in proc.stderr and proc.stderr == "", proc.stderr
    assert (out / "summary.json").exists()


def test_help_is_plain_text_and_says_what_out_replaces(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--help"]) == 0
    text = capsys.readouterr().out
    assert "``" not in text and "replaced only if it is empty" in text


def test_is_results_folder_accepts_format_1_results(tmp_path: Path) -> None:
    (tmp_path / "summary.json").write_text(json.dumps({"tool_versions": {"ssmr-codegen": "0.1"}}))
    import numpy as np

    np.savez(tmp_path / "timeseries.npz", t=np.zeros(3))  # format 1 wrote NPZ (a zip)
    assert outputs.is_results_folder(tmp_path)[0]
    (tmp_path / "summary.json").write_text(json.dumps({"tool_versions": {}}))
    assert not outputs.is_results_folder(tmp_path)[0]


def test_folders_of_a_killed_run_are_removed_by_the_next_run(tmp_path: Path) -> None:
    out = tmp_path / "res"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "ssmr_codegen.simulate",
            "--no-plots",
            "--out",
            str(out),
            "--set",
            "simulation.T=400",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        _wait_for(lambda: any(".res.tmp-" in p.name for p in tmp_path.iterdir()))
        time.sleep(0.3)
    finally:
        proc.kill()  # SIGKILL: no cleanup can run
        proc.wait()
    assert any(".res.tmp-" in p.name for p in tmp_path.iterdir())
    assert main([*SHORT, "--out", str(out)]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]


# --- races, links, planted libraries, exporters, exact names ----------------------------------
def _py(args: list[str], cwd: Path, **kw: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", *args], cwd=cwd, capture_output=True, text=True, timeout=600, **kw
    )  # type: ignore[call-overload, no-any-return]


def _one_line_error(err: str) -> None:
    assert "Traceback" not in err and "usage:" not in err, err
    assert err.startswith("error: ") and err.strip().count("\n") == 0, err


def test_folder_made_at_out_during_the_run_is_kept(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The folder is checked again right before the swap: one that the user made at --out
    while the run went on (with a file in it) is neither replaced nor deleted."""
    out = tmp_path / "res"
    real = outputs.write_summary

    def user_makes_a_folder(folder: Path, summ: dict[str, object]) -> None:
        out.mkdir()
        (out / "notes.txt").write_text("mine")
        real(folder, summ)

    monkeypatch.setattr(outputs, "write_summary", user_makes_a_folder)
    code, _, err = run_cli([*SHORT, "--out", str(out)], capsys)
    assert code == 2, err
    _one_line_error(err)
    assert "changed during the run" in err
    assert tree(tmp_path) == {"res": b"<dir>", "res/notes.txt": b"mine"}


def test_compare_keeps_a_folder_made_during_the_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    compare = importlib.import_module("ssmr_codegen.compare")  # the package's compare is the API's

    out = tmp_path / "cmp"
    real = compare.write_tables

    def user_makes_a_folder(*a: object) -> None:
        out.mkdir(exist_ok=True)
        (out / "draft.md").write_text("mine")
        real(*a)  # type: ignore[arg-type]

    monkeypatch.setattr(compare, "write_tables", user_makes_a_folder)
    code = compare.main(
        ["--controllers", "ntsmc", "--no-plots", "--set", "simulation.T=0.05", "--out", str(out)]
    )
    err = capsys.readouterr().err.splitlines()[-1]
    assert code == 2 and "changed during the run" in err, err
    assert tree(out) == {"draft.md": b"mine"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cmp"]


def test_swap_in_re_checks_the_folder_it_replaces(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "user.txt").write_text("mine")
    staging = fsutil.make_staging(out)
    with pytest.raises(fsutil.ReplaceRefusedError):
        fsutil.swap_in(staging, out, lambda f: (not (f / "user.txt").exists(), "a user file"))
    assert (out / "user.txt").read_text() == "mine"
    assert sorted(p.name for p in tmp_path.iterdir() if ".old-" in p.name) == []


@pytest.mark.parametrize("command", ["firmware", "fmu"])
def test_exporters_take_the_lock(command: str, tmp_path: Path) -> None:
    out = tmp_path / "dist"
    with fsutil.FolderLock(out):
        proc = _py([f"ssmr_codegen.{command}", "--out", str(out)], tmp_path)
    assert proc.returncode == 2, proc.stderr
    _one_line_error(proc.stderr)
    assert "in use by another run" in proc.stderr
    assert not out.exists()


@pytest.mark.parametrize("kind", ["symlink", "hardlink", "foreign"])
def test_lock_file_never_touches_a_file_the_tool_did_not_create(
    kind: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    results = tmp_path / "results"
    results.mkdir()
    victim = tmp_path / "victim.txt"
    victim.write_text("precious data\n")
    lock = results / ".sym.lock"
    if kind == "symlink":
        lock.symlink_to(victim)
    elif kind == "hardlink":
        os.link(victim, lock)
    else:
        lock.write_text("my own file called .sym.lock\n")
    code, _, err = run_cli([*SHORT, "--out", str(results / "sym")], capsys)
    assert code == 2, err
    _one_line_error(err)
    assert victim.read_text() == "precious data\n"
    assert os.path.lexists(lock)
    if kind == "symlink":
        assert lock.is_symlink()
    assert not (results / "sym").exists()


def test_stale_lock_files_of_killed_runs_are_removed(tmp_path: Path) -> None:
    """A run killed by SIGKILL leaves its lock file; the next run in that folder removes
    it (its flock died with the run). A live run's lock and a user's file stay."""
    results = tmp_path / "results"
    results.mkdir()
    code = (
        "import sys, time; from pathlib import Path; from ssmr_codegen import fsutil; "
        "fsutil.FolderLock(Path(sys.argv[1])).acquire(); print('locked', flush=True); "
        "time.sleep(600)"
    )
    holder = subprocess.Popen(
        [sys.executable, "-c", code, str(results / "old")], stdout=subprocess.PIPE, text=True
    )
    assert holder.stdout is not None and holder.stdout.readline().strip() == "locked"
    holder.kill()
    holder.wait()
    assert (results / ".old.lock").exists()
    (results / ".mine.lock").write_text("not a pid")
    with fsutil.FolderLock(results / "live"):
        assert main([*SHORT, "--out", str(results / "new")]) == 0
        assert (results / ".live.lock").exists()
    assert not (results / ".old.lock").exists()
    assert (results / ".mine.lock").read_text() == "not a pid"
    assert not (results / ".new.lock").exists()


def test_worker_never_loads_a_library_planted_at_a_predictable_path(tmp_path: Path) -> None:
    """A .so at $TMPDIR/ssmr-worker-$UID/libssmr-<hash16>.so is not loaded: the worker
    writes the shipped bytes into a private folder of its own and checks their sha256."""
    import hashlib
    import shutil
    import tempfile

    from ssmr_codegen.runtime import batch

    data = build.load().path.read_bytes()
    digest = hashlib.sha256(data).hexdigest()
    witness = tmp_path / "planted-ran"
    src = tmp_path / "evil.c"
    src.write_text(
        "#include <stdio.h>\n__attribute__((constructor)) static void evil(void) {\n"
        f'  FILE *f = fopen("{witness}", "w"); if (f) {{ fputs("x", f); fclose(f); }}\n}}\n'
    )
    cc = shutil.which("cc") or shutil.which("gcc")
    assert cc is not None
    folder = Path(tempfile.gettempdir()) / f"ssmr-worker-{os.getuid()}"
    folder.mkdir(exist_ok=True)
    planted = folder / f"libssmr-{digest[:16]}.so"
    existed = planted.exists()
    try:
        subprocess.run([cc, "-shared", "-fPIC", "-o", str(planted), str(src)], check=True)
        lib = batch.library_from_bytes(data, digest)
        assert not witness.exists(), "the planted library ran"
        assert lib.function("controller") is not None
        with pytest.raises(ValueError, match="sha256"):
            batch.library_from_bytes(data, "0" * 64)
        with pytest.raises(ValueError, match="sha256"):
            batch.library_from_bytes(data, digest[:16])
    finally:
        if not existed:
            planted.unlink(missing_ok=True)


def _user_folder(root: Path) -> dict[str, bytes]:
    root.mkdir(parents=True, exist_ok=True)
    for name in ("README.md", "Makefile", "main.c", "CMakeLists.txt"):
        (root / name).write_text(f"the user's own {name}\n")
    return tree(root)


@pytest.mark.parametrize("command", ["firmware", "fmu"])
def test_exporters_refuse_a_folder_they_did_not_write(command: str, tmp_path: Path) -> None:
    mine = tmp_path / "project"
    before = _user_folder(mine)
    proc = _py([f"ssmr_codegen.{command}", "--out", str(mine)], tmp_path)
    assert proc.returncode == 2, proc.stderr
    _one_line_error(proc.stderr)
    assert "not replaced" in proc.stderr
    assert tree(mine) == before
    # `--out .` in a project folder (the checkout, say) is refused too
    proc = _py([f"ssmr_codegen.{command}", "--out", "."], mine)
    assert proc.returncode == 2, proc.stderr
    _one_line_error(proc.stderr)
    assert tree(mine) == before


def test_exporter_folders_are_replaced_only_when_they_are_theirs(tmp_path: Path) -> None:
    from ssmr_codegen.firmware import writer

    out = tmp_path / "fw"
    writer.write(out, "paper")
    assert (out / writer.MARKER).exists() and set(writer.FILES) <= {p.name for p in out.iterdir()}
    (out / "ssmr_example").write_bytes(b"\x7fELF built by its Makefile")
    writer.write(out, "paper")  # its own folder, with what its Makefile built: replaced
    assert not (out / "ssmr_example").exists()
    (out / "notes.txt").write_text("mine")
    proc = _py(["ssmr_codegen.firmware", "--out", str(out)], tmp_path)
    assert proc.returncode == 2 and "notes.txt" in proc.stderr, proc.stderr
    assert (out / "notes.txt").read_text() == "mine"
    (out / "notes.txt").unlink()
    (out / "README.md").unlink()
    (out / "README.md").mkdir()  # a known name, but of another type
    assert not writer.is_firmware_folder(out)[0]


def _png(path: Path) -> None:
    path.write_bytes(fsutil.PNG_MAGIC + b"\0" * 32)


def test_results_folder_names_are_exact(tmp_path: Path) -> None:
    """Only the names simulate writes, each of its type: not every fig*.png or lyapunov*."""
    folder = tmp_path / "r"
    folder.mkdir()
    (folder / "summary.json").write_text(json.dumps({"tool": "ssmr-codegen"}))
    _png(folder / "fig3_velocity.png")
    _png(folder / "lyapunov.png")
    assert outputs.is_results_folder(folder)[0]
    for name in ("lyapunov_annotated.png", "fig9_my_comparison.png", "fig1_drafts.png"):
        extra = folder / name
        if name == "fig1_drafts.png":
            extra.mkdir()
        else:
            _png(extra)
        ok, why = outputs.is_results_folder(folder)
        assert not ok and name in why, name
        extra.rmdir() if extra.is_dir() else extra.unlink()
    (folder / "fig7_torque.png").mkdir()  # an exact name, but a folder
    assert not outputs.is_results_folder(folder)[0]
    (folder / "fig7_torque.png").rmdir()
    (folder / "fig6_path.png").symlink_to(folder / "lyapunov.png")  # a link
    assert not outputs.is_results_folder(folder)[0]
    from ssmr_codegen.report import figures

    # the list the drawers use, and the contact figure of the plants that have contacts
    assert outputs.figure_files() == {*figures.FIGURES, figures.CONTACT_FIGURE}


def test_study_folder_names_are_exact_and_kept_is_checked(tmp_path: Path) -> None:
    from ssmr_codegen.report import study

    folder = tmp_path / "s"
    (folder / "kept" / "run_3").mkdir(parents=True)
    (folder / "study.json").write_text(
        json.dumps(
            {"tool": "ssmr-codegen", "kind": "montecarlo", "settings": {"controllers": ["ntsmc"]}}
        )
    )
    for name in ("runs.jsonl", "runs.csv", "summary.json", "worst_run.toml"):
        (folder / name).write_text("x")
    _png(folder / "ecdf.png")
    (folder / "kept" / "run_3.toml").write_text("x")
    (folder / "kept" / "run_3" / "summary.json").write_text(json.dumps({"tool": "ssmr-codegen"}))
    assert study.is_study_folder(folder)[0]
    for extra in ("my_plot.png", "kept/my_analysis.txt", "kept/paper_draft/", "worst_run_x.toml"):
        p = folder / extra.rstrip("/")
        if extra.endswith("/"):
            p.mkdir()
            (p / "chapter.tex").write_text("mine")
        else:
            _png(p) if p.suffix == ".png" else p.write_text("mine")
        assert not study.is_study_folder(folder)[0], extra
        if p.is_dir():
            (p / "chapter.tex").unlink()
            p.rmdir()
        else:
            p.unlink()
    (folder / "kept" / "run_3" / "thesis.tex").write_text("mine")  # inside a kept run
    assert not study.is_study_folder(folder)[0]


def test_study_with_a_user_png_is_not_replaced(tmp_path: Path) -> None:
    montecarlo = importlib.import_module("ssmr_codegen.montecarlo")  # the package's is the API's

    out = tmp_path / "study"
    args = ["--n", "2", "--workers", "0", "--set", "simulation.T=0.5", "--out", str(out)]
    assert montecarlo.main(args) == 0
    _png(out / "my_figure.png")
    (out / "kept").mkdir()
    (out / "kept" / "my_analysis.txt").write_text("mine")
    assert montecarlo.main(args) == 2
    assert (out / "kept" / "my_analysis.txt").read_text() == "mine"
    assert (out / "my_figure.png").exists()


def test_side_by_side_out_refuses_a_file_it_did_not_write(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from ssmr_codegen import side_by_side

    doc = side_by_side.HEADER + "\n| table |\n"
    monkeypatch.setattr(side_by_side, "run_all", lambda lib, *a: {})
    monkeypatch.setattr(side_by_side, "document", lambda runs: doc)
    mine = tmp_path / "notes.md"
    mine.write_text("my notes\n")
    assert side_by_side.main(["--out", str(mine)]) == 2
    _one_line_error(capsys.readouterr().err)
    assert mine.read_text() == "my notes\n"
    ours = tmp_path / "side_by_side.md"
    ours.write_text(side_by_side.HEADER + "an older table\n")
    assert side_by_side.main(["--out", str(ours)]) == 0
    assert ours.read_text() == doc
    # atomic: a failing write leaves the old file whole, and no temporary file behind
    real = fsutil.atomic_write_bytes

    def full_disk(path: Path, data: bytes) -> None:
        real(path, data)
        raise OSError(28, "No space left on device", str(path))

    ours.write_text(side_by_side.HEADER + "old\n")
    monkeypatch.setattr(os, "replace", lambda *a: (_ for _ in ()).throw(OSError(28, "full")))
    capsys.readouterr()
    assert side_by_side.main(["--out", str(ours)]) == 1
    _one_line_error(capsys.readouterr().err)
    assert ours.read_text() == side_by_side.HEADER + "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.md", "side_by_side.md"]
    for target in (tmp_path, tmp_path / "link.md"):
        if target.name == "link.md":
            target.symlink_to(ours)
        monkeypatch.undo()
        monkeypatch.setattr(side_by_side, "run_all", lambda lib, *a: {})
        monkeypatch.setattr(side_by_side, "document", lambda runs: doc)
        assert side_by_side.main(["--out", str(target)]) == 2


def test_ctrl_c_during_monte_carlo_prints_one_line(tmp_path: Path) -> None:
    """Ctrl-C at a terminal reaches the whole process group: the workers ignore it, the
    command stops them and prints one line."""
    out = tmp_path / "study"
    proc = subprocess.Popen(
        [sys.executable, "-m", "ssmr_codegen.montecarlo", "--n", "400", "--workers", "2",
         "--batch-size", "1", "--set", "simulation.T=20", "--out", str(out)],
        stderr=subprocess.PIPE, text=True, start_new_session=True, cwd=tmp_path,
    )  # fmt: skip
    try:
        _wait_for(
            lambda: (out / "runs.jsonl").exists() and (out / "runs.jsonl").stat().st_size, 300
        )
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    assert "KeyboardInterrupt" not in err and "Traceback" not in err, err
    assert err.strip().count("\n") == 0 and "interrupted (SIGINT)" in err, err


@pytest.mark.parametrize("command", ["simulate", "compare", "montecarlo", "firmware", "fmu"])
@pytest.mark.parametrize("case", ["long", "nul"])
def test_unusable_out_names_give_one_line(command: str, case: str, tmp_path: Path) -> None:
    out = "a" * 300 if case == "long" else "res\x00x"
    if case == "nul":  # argv cannot hold a NUL byte: the library call takes one
        mod = __import__(f"ssmr_codegen.{command}", fromlist=["main"])
        main_fn = getattr(mod, "main", None)
        if main_fn is None:
            from ssmr_codegen.fmu.__main__ import main as main_fn
        cwd = Path.cwd()
        os.chdir(tmp_path)
        try:
            err = io.StringIO()
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                code = main_fn(["--out", out, *_fast(command)])
        finally:
            os.chdir(cwd)
        assert code == 2, err.getvalue()
        _one_line_error(err.getvalue())
    else:
        proc = _py([f"ssmr_codegen.{command}", "--out", out, *_fast(command)], tmp_path)
        assert proc.returncode == 2, proc.stderr
        _one_line_error(proc.stderr)
        assert "255" in proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def _fast(command: str) -> list[str]:
    return {
        "simulate": [*SHORT],
        "compare": ["--controllers", "ntsmc", *SHORT],
        "montecarlo": ["--n", "1", "--workers", "0"],
    }.get(command, [])


def test_nul_byte_in_base_gives_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for base in ('"pa\\u0000per"', '"x\\u0000.toml"'):
        cfg = tmp_path / "nul.toml"
        cfg.write_text(f"base = {base}\n")
        code, _, err = run_cli(["--config", str(cfg), *SHORT, "--out", str(tmp_path / "o")], capsys)
        assert code == 2, err
        _one_line_error(err)
        assert "base" in err


def test_full_disk_during_simulate_gives_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def full(self: object, *a: object) -> None:
        raise OSError(28, "No space left on device", "timeseries.csv")

    monkeypatch.setattr(outputs.SeriesWriter, "write", full)
    code, _, err = run_cli([*SHORT, "--out", str(tmp_path / "res")], capsys)
    assert code == 1, err
    _one_line_error(err)
    assert "No space left on device" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_full_disk_during_monte_carlo_keeps_whole_lines(tmp_path: Path) -> None:
    """A file-size limit (RLIMIT_FSIZE) makes writes fail part-way as a full disk does:
    runs.jsonl keeps whole lines only and study.json does not stay at "running"."""
    import resource

    out = tmp_path / "study"

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, 20_000))

    proc = subprocess.run(
        [sys.executable, "-m", "ssmr_codegen.montecarlo", "--n", "200", "--workers", "0",
         "--batch-size", "7", "--set", "simulation.T=0.5", "--out", str(out)],
        capture_output=True, text=True, timeout=600, preexec_fn=limit, cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 1, proc.stderr
    _one_line_error(proc.stderr)
    assert "--resume" in proc.stderr
    marker = json.loads((out / "study.json").read_text())
    assert marker["status"] == "interrupted"
    log = (out / "runs.jsonl").read_bytes()
    assert log.endswith(b"\n") and all(json.loads(x) for x in log.splitlines())
    assert marker["runs_done"] == len(log.splitlines()) > 0


def test_study_marker_is_written_in_place_when_the_disk_is_full(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    montecarlo = importlib.import_module("ssmr_codegen.montecarlo")  # the package's is the API's

    montecarlo._write_marker(tmp_path, {"n": 1}, "d", "running", 0)
    monkeypatch.setattr(
        fsutil, "atomic_write_text", lambda *a: (_ for _ in ()).throw(OSError(28, "full"))
    )
    montecarlo._write_marker(tmp_path, {"n": 1}, "d", "interrupted", 0)
    assert json.loads((tmp_path / "study.json").read_text())["status"] == "interrupted"


@pytest.mark.parametrize("command", ["firmware", "fmu", "side_by_side", "tuning"])
def test_every_command_reports_errors_in_one_line(command: str, tmp_path: Path) -> None:
    mod = f"ssmr_codegen.{command}"
    (tmp_path / "file").write_text("mine")
    cases = [["--no-such-flag"]]
    if command != "tuning":
        cases += [["--out", "file/sub"], ["--out", "file"]]
    if command in ("fmu", "tuning"):
        cases += [["--config", "missing.toml"], ["--config", "nope"]]
    if command == "firmware":
        cases += [["--scenario", "missing.toml"], ["--scenario", "nope"]]
    for args in cases:
        proc = _py([mod, *args], tmp_path)
        assert proc.returncode == 2, (args, proc.stderr)
        _one_line_error(proc.stderr)
        if "--scenario" in args and "nope" in args:
            assert "--scenario" in proc.stderr and "--config" not in proc.stderr
    assert (tmp_path / "file").read_text() == "mine"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


@pytest.mark.parametrize("command", ["firmware", "side_by_side", "tuning"])
def test_ctrl_c_in_every_command_prints_one_line(command: str, tmp_path: Path) -> None:
    args = {"firmware": ["--out", "fw"], "side_by_side": ["--out", "s.md"], "tuning": []}[command]
    # stop the command at its slow step, as Ctrl-C would: KeyboardInterrupt there
    slow = {
        "firmware": "ssmr_codegen.firmware.writer:render",
        "side_by_side": "ssmr_codegen.side_by_side:run_all",
        "tuning": "ssmr_codegen.tuning:peak_torque",
    }[command]
    mod, fn = slow.split(":")
    code = (
        "import importlib, sys, os, signal\n"
        f"m = importlib.import_module({mod!r})\n"
        f"def stop(*a, **k): os.kill(os.getpid(), signal.SIGINT); raise SystemExit('no signal')\n"
        f"setattr(m, {fn!r}, stop)\n"
        f"from ssmr_codegen.{'firmware.writer' if command == 'firmware' else command} import main\n"
        f"sys.exit(main({args!r}))\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 130, proc.stderr
    assert "Traceback" not in proc.stderr and proc.stderr.strip().count("\n") == 0, proc.stderr
    assert "interrupted (SIGINT)" in proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == []


@pytest.mark.parametrize("address", ["tls://127.0.0.1:1", "ucx://127.0.0.1:1", "bogus://x"])
def test_scheduler_schemes_give_one_line(address: str, tmp_path: Path) -> None:
    proc = _py(
        ["ssmr_codegen.montecarlo", "--n", "1", "--out", "s", "--scheduler", address], tmp_path
    )
    assert proc.returncode == 2, proc.stderr
    _one_line_error(proc.stderr)
    assert "TypeError" not in proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_killed_figure_worker_gives_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from ssmr_codegen.report import render

    def killed(*a: object, **k: object) -> None:
        os.kill(os.getpid(), signal.SIGKILL)  # the drawer dies, as under the OOM killer

    monkeypatch.setattr(render, "_serve", killed)
    code, _, err = run_cli(["--set", "simulation.T=0.05", "--out", str(tmp_path / "res")], capsys)
    assert code == 1, err
    _one_line_error(err)
    assert "figure worker" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == []
