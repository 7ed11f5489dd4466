"""Never lose a user's files: --out safeguards, safe names, locks, signals, stale folders."""

from __future__ import annotations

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
