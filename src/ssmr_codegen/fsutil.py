"""Stage-free helpers: atomic writes, content hashing, output folders that are safe to
replace (staging, swap, locks) - standard library only."""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

from ssmr_codegen.provenance import digest


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename.

    A reader (or an interrupted run) sees either the old file or the new one, never a
    partial file.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def write_if_changed(path: Path, text: str) -> bool:
    """Atomically write ``text`` unless the file already holds it; True if written."""
    data = text.encode("utf-8")
    if path.exists() and path.read_bytes() == data:
        return False
    atomic_write_bytes(path, data)
    return True


#: the one input hash (:func:`ssmr_codegen.provenance.digest`), for the build and generate
hash_files = digest


# --- output folders that a tool may replace -----------------------------------------------
#: a file inside every staging folder: it names the run that owns the folder
STAGING_MARK = ".ssmr-staging"
_STAGING_RE = re.compile(r"^\.(?P<name>.+)\.(?:tmp|old)-(?P<pid>\d+)-[A-Za-z0-9_]+$")


class FolderInUseError(RuntimeError):
    """Another live run holds the lock on this output folder."""


def umask_mode(mode: int = 0o777) -> int:
    """``mode`` as the process umask lets new files and folders have it."""
    current = os.umask(0)
    os.umask(current)
    return mode & ~current


def pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, owned by someone else
        return True
    return True


def remove_stale_staging(parent: Path) -> list[Path]:
    """Remove staging and replaced folders of runs that died (SIGKILL, OOM) in ``parent``.

    Only folders named like ours, carrying :data:`STAGING_MARK`, whose process is gone.
    """
    removed: list[Path] = []
    try:
        entries = list(parent.iterdir())
    except OSError:
        return removed
    for p in entries:
        m = _STAGING_RE.match(p.name)
        if not m or not p.is_dir() or p.is_symlink() or not (p / STAGING_MARK).is_file():
            continue
        if int(m["pid"]) == os.getpid() or pid_alive(int(m["pid"])):
            continue
        shutil.rmtree(p, ignore_errors=True)
        removed.append(p)
    return removed


def make_staging(out: Path) -> Path:
    """A new empty folder beside ``out`` to write into, mode as the umask allows."""
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-{os.getpid()}-", dir=out.parent))
    os.chmod(tmp, umask_mode(0o777))
    (tmp / STAGING_MARK).write_text(f"{os.getpid()}\n")
    return tmp


def swap_in(staging: Path, out: Path) -> None:
    """Replace ``out`` by ``staging`` (two renames); the old folder is then removed."""
    (staging / STAGING_MARK).unlink(missing_ok=True)
    old = None
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-{os.getpid()}-", dir=out.parent))
        (old / STAGING_MARK).write_text(f"{os.getpid()}\n")  # reclaimable if we die now
        # rename over an empty folder is atomic on POSIX
        os.replace(out, old / "replaced")
    os.replace(staging, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


class FolderLock:
    """An exclusive, non-blocking lock on an output folder, held by ``.NAME.lock`` beside it.

    The lock file is removed on release; a holder re-checks after locking that the file it
    locked is still the one at the path, so a release racing with a new locker is safe.
    """

    def __init__(self, out: Path) -> None:
        self.path = out.parent / f".{out.name}.lock"
        self.fd: int | None = None

    def acquire(self) -> None:
        import fcntl

        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, umask_mode(0o666))
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.read(fd, 32).decode(errors="replace").strip() or "?"
                os.close(fd)
                raise FolderInUseError(holder) from None
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                os.ftruncate(fd, 0)
                os.write(fd, f"{os.getpid()}\n".encode())
                self.fd = fd
                return
            os.close(fd)  # the previous holder removed it meanwhile: lock the new one

    def release(self) -> None:
        if self.fd is None:
            return
        try:
            self.path.unlink(missing_ok=True)
        finally:
            os.close(self.fd)
            self.fd = None

    def __enter__(self) -> FolderLock:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def replaceable_folder(
    folder: Path,
    marker: str,
    is_ours: Callable[[object], bool],
    belongs: Callable[[Path], bool],
    what: str,
) -> tuple[bool, str]:
    """Whether a tool may replace ``folder``: empty, or holding the tool's ``marker`` file
    (a JSON object that ``is_ours`` accepts) and only entries that ``belongs`` accepts.
    The reason says what was found otherwise; ``what`` names the tool's output."""
    import json

    entries = sorted(folder.iterdir())
    if not entries:
        return True, "empty"
    try:
        data = json.loads((folder / marker).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False, f"it has no {marker} of {what}"
    if not is_ours(data):
        return False, f"its {marker} is not from {what}"
    foreign = [e.name for e in entries if not belongs(e)]
    if foreign:
        return False, f"it also holds {foreign[0]!r}, which is not part of {what}"
    return True, what
