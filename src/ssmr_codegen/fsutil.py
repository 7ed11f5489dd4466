"""Stage-free helpers: atomic file writes and content hashing (standard library only)."""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Iterable
from pathlib import Path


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


def hash_files(paths: Iterable[Path], root: Path | None, extra: Iterable[str] = ()) -> str:
    """SHA-256 over the names (relative to ``root``, or base names) and contents of
    ``paths`` plus ``extra`` strings."""

    def name(p: Path) -> str:
        return p.name if root is None else p.relative_to(root).as_posix()

    h = hashlib.sha256()
    for p in sorted(paths, key=name):
        h.update(name(p).encode())
        h.update(b"\0")
        h.update(p.read_bytes())
        h.update(b"\0")
    for s in extra:
        h.update(s.encode())
        h.update(b"\0")
    return h.hexdigest()
