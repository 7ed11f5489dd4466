"""One output session for every command: the lock, the staging folder, the check made again
right before the swap-in, the swap-in, clean-up on any exit, and one-line errors.

A command that writes a folder does::

    with OutputSession(raw, out, replaceable, flag="--out") as ses:
        ...write into ses.staging...
        ses.commit()

and its ``main`` is :func:`command` (parse, run, close, exit status), whose body runs
through :func:`run_command`, which turns Ctrl-C, SIGTERM, a bad input, a
full disk or a failed figure worker into one line on stderr and an exit status. The layer
below is :mod:`ssmr_codegen.fsutil` (atomic writes, locks, staging, swap).
"""

from __future__ import annotations

import argparse
import errno
import os
import shutil
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from types import TracebackType
from typing import Any

from ssmr_codegen import cli, fsutil
from ssmr_codegen.cli import EXIT_CONFIG, EXIT_IO, EXIT_SIGINT, EXIT_SIGTERM

Replaceable = Callable[[Path], tuple[bool, str]]
#: the longest name of one path component on the file systems the tool writes to
NAME_MAX = 255
#: errors of the machine, not of the input: the disk is full, the file too big, I/O failed
IO_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EIO})


class CommandError(Exception):
    """An error a command reports in one line, with its exit status."""

    def __init__(self, message: str, code: int = EXIT_CONFIG) -> None:
        super().__init__(message)
        self.code = code


def check_path_text(flag: str, raw: str) -> None:
    """Refuse a path argument that no file system takes: a NUL byte, a component over
    :data:`NAME_MAX` bytes."""
    if "\0" in raw:
        raise CommandError(f"{flag} {raw!r}: a path cannot hold a NUL byte")
    for part in Path(raw).parts:
        n = len(os.fsencode(part))
        if n > NAME_MAX:
            raise CommandError(
                f"{flag} {raw[:40]!r}...: the name {part[:20]!r}... is {n} bytes; file "
                f"systems allow at most {NAME_MAX} bytes per folder or file name"
            )


def renamed_flag(exc: Exception, flag: str) -> Exception:
    """A ConfigError about ``--config`` told under the command's own flag name."""
    from ssmr_codegen.runtime.config import ConfigError

    if isinstance(exc, ConfigError) and exc.file == "--config":
        return ConfigError(flag, exc.key, exc.value, exc.allowed)
    return exc


def describe_os_error(exc: OSError) -> str:
    """``strerror``, and the file it concerns if known."""
    what = exc.strerror or str(exc) or type(exc).__name__
    name = exc.filename
    return f"{what}: {name}" if name else what


def io_code(exc: OSError) -> int:
    """The exit status of an OSError: 1 for the machine's (full disk), 2 for the input's."""
    if exc.errno in IO_ERRNOS:
        return EXIT_IO
    # h5py reports a failed write as an OSError without errno, quoting the C library's
    text = str(exc)
    if "errno = 28" in text or "No space left" in text or "Disk quota" in text:
        return EXIT_IO
    return EXIT_CONFIG


class OutputSession:
    """An output folder being written: checked, locked, staged, swapped in at the end.

    ``replaceable(folder)`` says whether an existing folder may be replaced (and why not);
    it is asked when the session opens and again about the very folder that is replaced at
    :meth:`commit`, so a folder the user made at that path during the run is kept. With
    ``staging=False`` the command writes into the folder itself (Monte Carlo): :meth:`clear`
    then replaces an earlier folder by an empty one, with the same checks.
    """

    def __init__(
        self,
        raw: str | None,
        out: Path,
        replaceable: Replaceable,
        *,
        flag: str = "--out",
        staging: bool = True,
    ) -> None:
        self.raw = raw
        self.shown = raw if raw is not None else str(out)
        self.requested = out
        self.replaceable = replaceable
        self.flag = flag
        self.use_staging = staging
        self.out: Path = out
        self.staging: Path | None = None
        self.lock: fsutil.FolderLock | None = None
        self.created: list[Path] = []
        self.written = False

    # --- opening ---------------------------------------------------------------------------
    def open(self) -> OutputSession:
        flag, shown = self.flag, self.shown
        check_path_text(flag, shown)
        try:
            self.out = cli.check_out(self.raw, self.requested, self.replaceable, flag)
        except cli.RefusedError as exc:
            raise CommandError(str(exc)) from None
        except OSError as exc:
            raise CommandError(
                f"{flag} {shown}: cannot be used ({describe_os_error(exc)})"
            ) from None
        out = self.out
        # create the parent now, so that an unusable folder fails before the run
        try:
            self.created = [p for p in reversed(out.parents) if not os.path.lexists(p)]
            out.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            self.created = [p for p in self.created if p.is_dir()]
            blocker = next((p for p in out.parents if os.path.lexists(p) and not p.is_dir()), None)
            if blocker is not None:
                raise CommandError(
                    f"{flag} {shown}: cannot create its parent folder: {blocker} is a file, "
                    "not a folder; name another folder"
                ) from None
            raise CommandError(
                f"{flag} {shown}: cannot create its parent folder ({describe_os_error(exc)})"
            ) from None
        lock = fsutil.FolderLock(out)
        try:
            lock.acquire()
        except fsutil.FolderInUseError as exc:
            raise CommandError(
                f"{flag} {shown}: in use by another run (pid {exc}); wait for it or choose "
                "another folder"
            ) from None
        except fsutil.LockRefusedError as exc:
            raise CommandError(f"{flag} {shown}: {exc.strerror}") from None
        except OSError as exc:
            raise CommandError(
                f"{flag} {shown}: cannot write there ({describe_os_error(exc)})"
            ) from None
        self.lock = lock
        fsutil.remove_stale_staging(out.parent)
        fsutil.remove_stale_locks(out.parent)
        if self.use_staging:
            try:
                self.staging = fsutil.make_staging(out)
            except OSError as exc:
                raise CommandError(
                    f"{flag} {shown}: cannot write there ({describe_os_error(exc)})", io_code(exc)
                ) from None
        return self

    # --- the end ---------------------------------------------------------------------------
    def _swap(self, staging: Path) -> None:
        cli.raise_if_terminated()  # the last point at which nothing has been replaced yet
        try:
            fsutil.swap_in(staging, self.out, self.replaceable)
        except fsutil.ReplaceRefusedError as exc:
            raise CommandError(
                f"{self.flag} {self.shown}: the folder changed during the run and "
                f"{exc.strerror}; it is not replaced and nothing was written: name a new or "
                "empty folder, or remove it yourself"
            ) from None
        except OSError as exc:
            raise CommandError(
                f"{self.flag} {self.shown}: cannot write the results ({describe_os_error(exc)})",
                io_code(exc),
            ) from None

    def commit(self) -> Path:
        """Swap the staging folder in (the folder at the path is checked again first)."""
        assert self.staging is not None, "commit() of a session without staging"
        self._swap(self.staging)
        self.staging = None
        self.written = True
        return self.out

    def clear(self) -> Path:
        """Without staging: make the folder new and empty now (an earlier one is replaced,
        checked again right before); the command then writes into it."""
        staging = fsutil.make_staging(self.out)
        try:
            self._swap(staging)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        self.written = True
        return self.out

    def keep(self) -> None:
        """The folder is the command's own from now on (a resumed study): nothing is removed."""
        self.written = True

    def close(self) -> None:
        """Remove the staging folder, release the lock and remove the parent folders this
        session created, if nothing was written."""
        if self.staging is not None:
            shutil.rmtree(self.staging, ignore_errors=True)
            self.staging = None
        if self.lock is not None:
            self.lock.release()
            self.lock = None
        if not self.written:
            for p in reversed(self.created):  # folders this run made, if still empty
                try:
                    p.rmdir()
                except OSError:
                    break

    def __enter__(self) -> OutputSession:
        try:
            return self.open()
        except BaseException:
            self.close()
            raise

    def __exit__(
        self, t: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def check_target_file(flag: str, raw: str, ours: Callable[[bytes], bool], what: str) -> Path:
    """Refuse an output file (``--out FILE``) that may not be replaced: a folder, a link,
    a FIFO or device, or a regular file whose contents ``ours`` does not recognise as this
    tool's. Returns the path."""
    check_path_text(flag, raw)
    if raw.strip() in ("", ".", "..") or raw.endswith("/"):
        raise CommandError(f"{flag} {raw!r}: name a file")
    path = Path(raw).expanduser()
    try:
        exists = os.path.lexists(path)
        if exists and (path.is_symlink() or not fsutil.is_regular_file(path)):
            raise CommandError(
                f"{flag} {raw}: exists and is not a regular file; it is not replaced"
            )
        if exists:
            head = fsutil.read_small_file(path, 64 * 2**20, what)
            if not ours(head):
                raise CommandError(
                    f"{flag} {raw}: exists and is not {what}; it is not replaced: name a new "
                    "file, or remove it yourself"
                )
        parent = path.parent
        while not os.path.lexists(parent) and parent != parent.parent:
            parent = parent.parent
        if not parent.is_dir():
            raise CommandError(f"{flag} {raw}: {parent} is not a folder")
    except (OSError, ValueError) as exc:
        detail = describe_os_error(exc) if isinstance(exc, OSError) else str(exc)
        raise CommandError(f"{flag} {raw}: cannot be used ({detail})") from None
    return path


def write_file_atomically(
    flag: str, raw: str, data: bytes, ours: Callable[[bytes], bool], what: str
) -> Path:
    """Write one output file (``--out FILE``) through a temporary file and a rename, after
    :func:`check_target_file` (an existing file must be this tool's)."""
    path = check_target_file(flag, raw, ours, what)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fsutil.atomic_write_bytes(path, data)
    except OSError as exc:
        raise CommandError(
            f"{flag} {raw}: cannot write it ({describe_os_error(exc)})", io_code(exc)
        ) from None
    return path


# --- running a command ---------------------------------------------------------------------
@contextmanager
def sigint_ignored() -> Iterator[None]:
    """SIGINT ignored while worker processes (or the fork server they come from) start: an
    ignored signal stays ignored in a child, across exec too, and Python (and asyncio, which
    Dask's workers run) then installs no handler of its own. A Ctrl-C at the terminal
    reaches the whole process group; this way it stops only this process, which then stops
    the workers, and no worker prints a KeyboardInterrupt traceback. Keep the block short:
    a Ctrl-C that arrives inside it is lost."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


#: what a command's state may hold that :func:`command` closes, in this order: the figure
#: drawers first (they write into the staging folder), then a Dask client, then the session
#: (which removes the staging folder and releases the lock)
CLOSED_IN_ORDER = ("renderer", "client", "session")


def command(
    argv: list[str] | None,
    parse: Callable[[list[str] | None], argparse.Namespace],
    run: Callable[[argparse.Namespace, dict[str, Any]], int],
    *,
    interrupted: Callable[[dict[str, Any]], str] | None = None,
    on_error: Callable[[dict[str, Any], BaseException], None] | None = None,
) -> int:
    """A command's ``main``: parse ``argv``, run the body, clean up, one exit status.

    ``run(args, state)`` does the work; it puts what must be closed into ``state`` under the
    names of :data:`CLOSED_IN_ORDER` (``state["session"] = OutputSession(...)``), and
    whatever ``interrupted(state)`` (what was kept, for the line after a Ctrl-C) and
    ``on_error(state, exc)`` (a study records its status) need. Every way out is
    :func:`run_command`'s; :class:`ssmr_codegen.cli.RefusedError` is a bad input (2).
    ``--help`` and a bad flag return argparse's status (0, 2).
    """
    try:
        args = parse(argv)
    except SystemExit as exc:  # --help, or a bad flag already reported in one line
        return int(exc.code or 0)
    state: dict[str, Any] = {}

    def body() -> int:
        try:
            return run(args, state)
        except cli.RefusedError as exc:
            raise CommandError(str(exc)) from None
        finally:
            close_state(state)

    return run_command(
        body,
        None if interrupted is None else (lambda: interrupted(state)),
        None if on_error is None else (lambda exc: on_error(state, exc)),
    )


def close_state(state: dict[str, Any]) -> None:
    """Close what ``state`` holds (:data:`CLOSED_IN_ORDER`), each once, even if one fails."""
    try:
        for name in CLOSED_IN_ORDER[:-1]:
            thing = state.pop(name, None)
            if thing is not None:
                if name == "client":  # a cluster that is gone already must not hide the error
                    with suppress(Exception):
                        thing.close()
                else:
                    thing.close()
    finally:
        ses = state.pop("session", None)
        if ses is not None:
            ses.close()


def run_command(
    body: Callable[[], int],
    interrupted: Callable[[], str] | None = None,
    on_error: Callable[[BaseException], None] | None = None,
) -> int:
    """Run a command's body with one-line errors and an exit status for each way it ends.

    - :class:`CommandError`, ``ConfigError``: the message, its code (2 by default);
    - ``KeyboardInterrupt`` / SIGTERM: "interrupted (SIGINT); TAIL", 130 / 143, where
      ``interrupted()`` says what was kept (default: nothing was written);
    - ``OSError``: the error and file, 1 for a full disk or I/O error, 2 otherwise;
    - a figure worker that died: one line, 1;
    - a closed stdout (``cmd | head``): quiet, 0.

    ``on_error`` runs first for each of them (a study records its status there).
    """
    from ssmr_codegen.runtime.config import ConfigError

    def tail() -> str:
        if interrupted is None:
            return "no results were written"
        try:
            return interrupted()
        except Exception:  # the message must still be one line
            return "the output may be incomplete"

    def note(exc: BaseException) -> None:
        if on_error is not None:
            with suppress(Exception):  # reporting must not hide the first error
                on_error(exc)

    try:
        with cli.sigterm_as_exception():
            try:
                return body()
            except (KeyboardInterrupt, cli.Terminated) as exc:
                note(exc)
                name = "SIGTERM" if isinstance(exc, cli.Terminated) else "SIGINT"
                print(f"\nerror: interrupted ({name}); {tail()}", file=sys.stderr)
                return EXIT_SIGTERM if isinstance(exc, cli.Terminated) else EXIT_SIGINT
    except (KeyboardInterrupt, cli.Terminated) as exc:  # a second signal during clean-up
        name = "SIGTERM" if isinstance(exc, cli.Terminated) else "SIGINT"
        print(f"\nerror: interrupted ({name}); {tail()}", file=sys.stderr)
        return EXIT_SIGTERM if isinstance(exc, cli.Terminated) else EXIT_SIGINT
    except CommandError as exc:
        note(exc)
        cli.error(str(exc))
        return exc.code
    except ConfigError as exc:
        note(exc)
        cli.error(str(exc))
        return EXIT_CONFIG
    except BrokenPipeError:
        # the reader went away (cmd | head): stay quiet
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    except OSError as exc:
        note(exc)
        cli.error(f"{describe_os_error(exc)}; {tail()}")
        return io_code(exc)
    except Exception as exc:
        from ssmr_codegen.report.render import FigureWorkerError

        if isinstance(exc, FigureWorkerError) or type(exc).__name__ == "KilledWorker":
            note(exc)
            cli.error(f"{exc}; {tail()}")
            return EXIT_IO
        raise
