"""Stage-free helpers: atomic writes, content hashing, output folders that are safe to
replace (staging, swap, locks) - standard library only."""

from __future__ import annotations

import errno
import os
import re
import shutil
import stat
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


class ReplaceRefusedError(OSError):
    """The folder at the output path changed during the run into one that may not be
    replaced; it was left as it is."""


def swap_in(
    staging: Path, out: Path, check: Callable[[Path], tuple[bool, str]] | None = None
) -> None:
    """Replace ``out`` by ``staging`` (two renames); the old folder is then removed.

    ``check(folder)`` is asked again about the folder that is replaced, after it has been
    moved aside (so it is the folder that is actually removed, not one seen earlier): if
    it refuses, the folder is moved back and :class:`ReplaceRefusedError` is raised.
    """
    (staging / STAGING_MARK).unlink(missing_ok=True)
    old = None
    if os.path.lexists(out):
        if out.is_symlink() or not out.is_dir():
            raise ReplaceRefusedError(errno.EEXIST, "it is now a file or a link, not a folder")
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-{os.getpid()}-", dir=out.parent))
        (old / STAGING_MARK).write_text(f"{os.getpid()}\n")  # reclaimable if we die now
        # rename over an empty folder is atomic on POSIX
        os.replace(out, old / "replaced")
        if check is not None:
            try:
                ok, why = check(old / "replaced")
            except OSError as exc:
                ok, why = False, f"cannot be read ({exc.strerror or exc})"
            if not ok:
                try:
                    os.rename(old / "replaced", out)
                    shutil.rmtree(old, ignore_errors=True)
                except OSError:
                    (old / STAGING_MARK).unlink(missing_ok=True)  # keep it: it is the user's
                    why += f" (it was moved to {old / 'replaced'})"
                raise ReplaceRefusedError(errno.EEXIST, why)
    try:
        os.replace(staging, out)
    except OSError as exc:
        if exc.errno in (errno.ENOTEMPTY, errno.EEXIST, errno.ENOTDIR, errno.EISDIR):
            raise ReplaceRefusedError(exc.errno, "something was created there meanwhile") from None
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def is_regular_file(p: Path, magic: bytes = b"") -> bool:
    """``p`` is a regular file (not a link, folder, FIFO or device) starting with ``magic``."""
    try:
        st = p.lstat()
    except OSError:
        return False
    if not stat.S_ISREG(st.st_mode):
        return False
    if not magic:
        return True
    try:
        with p.open("rb") as fh:
            return fh.read(len(magic)) == magic
    except OSError:
        return False


PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
ZIP_MAGIC = b"PK\x03\x04"


class LockRefusedError(OSError):
    """The lock file's path holds something this tool did not create (a symbolic link, a
    hard link, a file of another user or with other contents): it is left alone."""


#: what a lock file of this tool holds: the holder's PID and a newline (or nothing yet)
_LOCK_TEXT = re.compile(rb"^(\d{1,10}\n)?$")
_LOCK_RE = re.compile(r"^\.(?P<name>.+)\.lock$")


def _own_lock_file(fd: int) -> bool:
    """Whether the open file ``fd`` is a lock file as this tool writes them."""
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode) or st.st_nlink != 1 or st.st_uid != os.getuid():
        return False
    if st.st_size > 16:
        return False
    return bool(_LOCK_TEXT.match(os.pread(fd, 16, 0)))


def _open_lock(path: Path) -> int:
    """Open (creating if missing) the lock file at ``path`` without following a symbolic
    link; refuse one that this tool did not create."""
    flags = os.O_RDWR | os.O_NOFOLLOW | os.O_CLOEXEC | os.O_NONBLOCK
    try:
        return os.open(path, flags | os.O_CREAT | os.O_EXCL, umask_mode(0o666))
    except FileExistsError:
        pass
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:  # removed meanwhile: the caller tries again
        return -1
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise LockRefusedError(
                errno.ELOOP, f"{path} is a symbolic link, not a lock of this tool; remove it"
            ) from None
        raise
    if not _own_lock_file(fd):
        os.close(fd)
        raise LockRefusedError(
            errno.EEXIST, f"{path} exists and is not a lock file of this tool; remove it"
        )
    return fd


class FolderLock:
    """An exclusive, non-blocking lock on an output folder, held by ``.NAME.lock`` beside it.

    The lock file is opened without following symbolic links, and an existing one is used
    only if it looks like one of ours (a regular file of this user, one link, a PID); so no
    file of the user's is truncated. It is removed on release; a holder re-checks after
    locking that the file it locked is still the one at the path, so a release racing with
    a new locker is safe. A lock left by a killed run is free (flock dies with its holder)
    and is taken over, then removed on release.
    """

    def __init__(self, out: Path) -> None:
        self.path = out.parent / f".{out.name}.lock"
        self.fd: int | None = None

    def acquire(self) -> None:
        import fcntl

        while True:
            fd = _open_lock(self.path)
            if fd < 0:
                continue
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.pread(fd, 16, 0).decode(errors="replace").strip() or "?"
                os.close(fd)
                raise FolderInUseError(holder) from None
            try:
                st = os.lstat(self.path)
                same = os.fstat(fd).st_ino == st.st_ino and os.fstat(fd).st_dev == st.st_dev
            except FileNotFoundError:
                same = False
            if same:
                os.ftruncate(fd, 0)  # ours (checked above): a PID of a dead run at most
                os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
                self.fd = fd
                return
            os.close(fd)  # the previous holder removed it meanwhile: lock the new one

    def release(self) -> None:
        if self.fd is None:
            return
        try:
            st = os.lstat(self.path)
            if os.fstat(self.fd).st_ino == st.st_ino and os.fstat(self.fd).st_dev == st.st_dev:
                self.path.unlink(missing_ok=True)
        except FileNotFoundError:
            pass
        finally:
            os.close(self.fd)
            self.fd = None

    def __enter__(self) -> FolderLock:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def remove_stale_locks(parent: Path) -> list[Path]:
    """Remove lock files in ``parent`` that killed runs (SIGKILL, OOM) left behind: ours
    (see :func:`_own_lock_file`), and free (no live process holds their flock)."""
    import fcntl

    removed: list[Path] = []
    try:
        entries = list(parent.iterdir())
    except OSError:
        return removed
    for p in entries:
        if not _LOCK_RE.match(p.name):
            continue
        try:
            fd = os.open(p, os.O_RDWR | os.O_NOFOLLOW | os.O_CLOEXEC | os.O_NONBLOCK)
        except OSError:
            continue
        try:
            if not _own_lock_file(fd):
                continue
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                continue  # a live run holds it
            st = os.lstat(p)
            if os.fstat(fd).st_ino == st.st_ino:
                p.unlink()
                removed.append(p)
        except OSError:
            continue
        finally:
            os.close(fd)
    return removed


def is_own_leftover(p: Path) -> bool:
    """``p`` is what a killed run of this tool leaves beside its output folder: its lock
    file, or a staging or replaced folder carrying :data:`STAGING_MARK`."""
    if _LOCK_RE.match(p.name):
        try:
            fd = os.open(p, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC | os.O_NONBLOCK)
        except OSError:
            return False
        try:
            return _own_lock_file(fd)
        finally:
            os.close(fd)
    return bool(
        _STAGING_RE.match(p.name)
        and p.is_dir()
        and not p.is_symlink()
        and is_regular_file(p / STAGING_MARK)
    )


def read_small_file(path: Path, limit: int, what: str = "file") -> bytes:
    """The bytes of the regular file ``path``, refusing (ValueError, one line) a FIFO, a
    device, a folder or a file over ``limit`` bytes, without blocking on any of them."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = (
                "a folder"
                if stat.S_ISDIR(st.st_mode)
                else "a FIFO"
                if stat.S_ISFIFO(st.st_mode)
                else "a device"
                if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode)
                else "not a regular file"
            )
            raise ValueError(f"is {kind}, not a regular {what}")
        if st.st_size > limit:
            raise ValueError(f"is {st.st_size} bytes; a {what} has at most {limit}")
        chunks, left = [], limit + 1
        while left > 0:
            chunk = os.read(fd, min(left, 1 << 20))
            if not chunk:
                break
            chunks.append(chunk)
            left -= len(chunk)
        data = b"".join(chunks)
        if len(data) > limit:
            raise ValueError(f"is over {limit} bytes; a {what} has at most {limit}")
        return data
    finally:
        os.close(fd)


#: the largest marker file read (a summary.json of a long run is a few hundred kB)
MARKER_LIMIT = 64 * 2**20


def replaceable_folder(
    folder: Path,
    marker: str,
    is_ours: Callable[[object], bool],
    belongs: Callable[[Path], bool],
    what: str,
) -> tuple[bool, str]:
    """Whether a tool may replace ``folder``: empty, or holding the tool's ``marker`` file
    (a JSON object that ``is_ours`` accepts, a regular file) and only entries that
    ``belongs`` accepts (it checks the exact name and the type of each entry).
    The reason says what was found otherwise; ``what`` names the tool's output."""
    import json

    entries = sorted(folder.iterdir())
    if not entries:
        return True, "empty"
    if not is_regular_file(folder / marker):
        return False, f"it has no {marker} of {what}"
    try:
        data = json.loads(read_small_file(folder / marker, MARKER_LIMIT, "marker").decode())
    except (OSError, ValueError):
        return False, f"it has no {marker} of {what}"
    if not is_ours(data):
        return False, f"its {marker} is not from {what}"
    foreign = [e.name for e in entries if not belongs(e)]
    if foreign:
        return False, f"it also holds {foreign[0]!r}, which is not part of {what}"
    return True, what
