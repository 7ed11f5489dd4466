"""session.command: every command's main (parse, run, close what the run opened, one line
and one exit status for each way it ends)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import pytest

from ssmr_codegen import cli, session
from ssmr_codegen.cli import EXIT_CONFIG, EXIT_IO, EXIT_SIGINT


def parser(argv: list[str] | None) -> argparse.Namespace:
    p = cli.Parser(prog="t")
    p.add_argument("--n", type=int, default=1)
    return p.parse_args(argv)


class Closable:
    def __init__(self, name: str, log: list[str], fail: bool = False) -> None:
        self.name, self.log, self.fail = name, log, fail

    def close(self) -> None:
        self.log.append(self.name)
        if self.fail:
            raise RuntimeError(f"{self.name} failed to close")


def test_help_and_bad_flags_are_argparse_statuses(capsys: pytest.CaptureFixture[str]) -> None:
    def never(args: argparse.Namespace, state: dict[str, Any]) -> int:
        raise AssertionError("the body must not run")

    assert session.command(["--help"], parser, never) == 0
    assert session.command(["--n", "x"], parser, never) == EXIT_CONFIG
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1


def test_the_state_is_closed_in_order_on_every_way_out() -> None:
    for outcome in ("ok", "refused", "interrupt", "oserror"):
        log: list[str] = []

        def run(
            args: argparse.Namespace,
            state: dict[str, Any],
            outcome: str = outcome,
            log: list[str] = log,
        ) -> int:
            state["session"] = Closable("session", log)
            state["client"] = Closable("client", log, fail=True)  # must not hide the rest
            state["renderer"] = Closable("renderer", log)
            if outcome == "refused":
                raise cli.RefusedError("--n 1: refused")
            if outcome == "interrupt":
                raise KeyboardInterrupt
            if outcome == "oserror":
                raise OSError(28, "No space left on device", "x")
            return 0

        code = session.command([], parser, run, interrupted=lambda state: "kept nothing")
        want = {"ok": 0, "refused": EXIT_CONFIG, "interrupt": EXIT_SIGINT, "oserror": EXIT_IO}
        assert code == want[outcome], outcome
        # the drawers first (they write into the staging folder), the lock last
        assert log == ["renderer", "client", "session"], outcome


def test_errors_are_one_line_and_on_error_sees_the_state(
    capsys: pytest.CaptureFixture[str],
) -> None:
    seen: list[tuple[Any, str]] = []

    def run(args: argparse.Namespace, state: dict[str, Any]) -> int:
        state["folder"] = Path("/tmp/x")
        raise session.CommandError("--out x: cannot be used\n(second line)", 4)

    code = session.command(
        [], parser, run, on_error=lambda state, exc: seen.append((state["folder"], str(exc)))
    )
    assert code == 4
    assert seen and seen[0][0] == Path("/tmp/x")
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot be used" in err

    def interrupted(args: argparse.Namespace, state: dict[str, Any]) -> int:
        state["done"] = 3
        raise KeyboardInterrupt

    assert (
        session.command([], parser, interrupted, interrupted=lambda s: f"{s['done']} kept")
        == EXIT_SIGINT
    )
    assert "interrupted (SIGINT); 3 kept" in capsys.readouterr().err


def test_the_commands_are_shells_over_session_command() -> None:
    """Each command's main is one call of session.command (no copy of the clean-up)."""
    import inspect

    # tuning, firmware.writer and bench are edited by other sessions now (the lead moves them
    # after the merge); generate is the developers' tool with plain argparse
    for name in ("simulate", "compare", "montecarlo", "tune", "side_by_side", "physics",
                 "fmu.__main__"):  # fmt: skip
        module = importlib_module(name)
        src = inspect.getsource(module.main)
        assert "session.command(" in src and "run_command" not in src, name
        assert "finally" not in src and "SystemExit" not in src, name


def importlib_module(name: str) -> Any:
    import importlib

    return importlib.import_module(f"ssmr_codegen.{name}")
