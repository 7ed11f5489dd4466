"""What every command shares: one-line errors, SIGTERM handled like Ctrl-C, and the rules
for an output folder that a command may replace."""

from __future__ import annotations

import argparse
import hashlib
import signal
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType
from typing import Any, NoReturn

from ssmr_codegen import paths
from ssmr_codegen.runtime.config import one_line

EXIT_IO, EXIT_CONFIG, EXIT_FAULT, EXIT_BUILD = 1, 2, 3, 4
EXIT_SIGINT, EXIT_SIGTERM = 130, 143

#: the command name of usage lines, set by the ``ssmr`` console script (e.g. "ssmr simulate")
PROG: str | None = None


def prog(module_form: str) -> str:
    """The program name for argparse: ``ssmr <command>`` when run through the console
    script, else the ``python -m ssmr_codegen.<module>`` form it was started with."""
    return PROG or module_form


def add_overrides(p: argparse.ArgumentParser, help: str) -> None:
    """The repeatable ``--set KEY=VALUE`` option, as ``args.overrides``."""
    p.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE", help=help
    )


def overrides_tag(overrides: list[str]) -> str:
    """A short hash naming a set of --set overrides (order kept: a later one wins)."""
    return hashlib.sha256("\0".join(overrides).encode()).hexdigest()[:8]


def error(message: str) -> None:
    """One line on stderr, whatever the message quotes from the input."""
    print("error: " + one_line(message), file=sys.stderr)


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage dump) and exit 2."""

    def error(self, message: str) -> NoReturn:
        error(f"{message} (see --help)")
        raise SystemExit(EXIT_CONFIG)


class RefusedError(Exception):
    """A one-line input error (exit 2)."""


class Terminated(BaseException):
    """SIGTERM, raised where the process is, so that cleanup runs as for Ctrl-C."""


_terminated = False


@contextmanager
def sigterm_as_exception() -> Iterator[None]:
    """SIGTERM raises :class:`Terminated` where the process is. Python swallows an exception
    raised inside a finaliser (h5py's weakref callbacks, for one), so the signal is also
    remembered and :func:`raise_if_terminated` raises it again at the next safe point."""
    global _terminated

    def handler(signum: int, frame: FrameType | None) -> None:
        global _terminated
        _terminated = True
        raise Terminated

    def unraisable(u: Any) -> None:
        # a Terminated swallowed in a finaliser is not an error to print: the flag keeps it
        if not isinstance(u.exc_value, Terminated):
            previous_hook(u)

    _terminated = False
    previous = signal.signal(signal.SIGTERM, handler)
    previous_hook, sys.unraisablehook = sys.unraisablehook, unraisable
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
        sys.unraisablehook = previous_hook
        _terminated = False


def raise_if_terminated() -> None:
    """Raise :class:`Terminated` if a SIGTERM arrived and its exception was swallowed."""
    if _terminated:
        raise Terminated


def check_out(
    raw: str | None,
    out: Path,
    replaceable: Callable[[Path], tuple[bool, str]],
    flag: str = "--out",
) -> Path:
    """Resolve an output folder and refuse one a command must never replace; returns it
    absolute. ``replaceable(folder)`` says whether an existing folder may be replaced, and
    why not."""
    if raw is not None and raw.strip() in ("", ".", "./"):
        raise RefusedError(
            f"{flag} {raw!r}: refusing to replace the current folder; name a new folder"
        )
    resolved = out.expanduser().resolve()
    cwd = Path.cwd().resolve()
    protected = {Path("/"), Path.home().resolve(), paths.default_root().resolve()}
    if resolved in protected or resolved == cwd or resolved in cwd.parents:
        raise RefusedError(
            f"{flag} {out}: refusing to replace {resolved} (the root, home, repository or "
            "current folder, or one holding it); name a new folder"
        )
    if (resolved / ".git").exists():
        raise RefusedError(f"{flag} {out}: {resolved} is a git repository; name a new folder")
    if resolved.exists() or resolved.is_symlink():
        if not resolved.is_dir():
            raise RefusedError(f"{flag} {out}: exists and is not a folder; name a new folder")
        ok, why = replaceable(resolved)
        if not ok:
            raise RefusedError(
                f"{flag} {out}: the folder exists and {why}; it is not replaced: "
                "name a new or empty folder, or remove it yourself"
            )
    return resolved
