"""python -m ssmr_codegen.fmu --config paper --out DIR"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ssmr_codegen import build, cli, session
from ssmr_codegen.firmware import transform
from ssmr_codegen.fmu import writer
from ssmr_codegen.runtime import config


def main(argv: list[str] | None = None) -> int:
    """Write both FMUs; one-line errors: exit 2 for the input or a missing FMPy, 4 when the
    binary does not build, 130/143 when interrupted (nothing written)."""
    ap = cli.Parser(prog=cli.prog("python -m ssmr_codegen.fmu"), description=writer.__doc__)
    ap.add_argument("--config", default="paper", help="shipped scenario name or TOML file")
    ap.add_argument(
        "--controller",
        default=None,
        help="the law (or preset) of the controller FMU's step (default: the scenario's "
        "[controller] type)",
    )
    ap.add_argument(
        "--out",
        default=None,
        help=f"output folder (default {writer.DIST_DIR}); an existing one is replaced only "
        "if it is empty or holds earlier FMUs of this tool",
    )

    def body(a: argparse.Namespace, state: dict[str, Any]) -> int:
        out = Path(a.out) if a.out is not None else writer.DIST_DIR
        try:
            paths = writer.write(out, a.config, a.out, a.controller)
        except (transform.TransformError, writer.FmuError) as exc:
            raise session.CommandError(str(exc)) from None
        except config.ConfigError as exc:
            if exc.key == "controller.type" and a.controller is not None:
                raise session.CommandError(f"--controller {a.controller}: {exc.allowed}") from None
            raise
        except ValueError as exc:  # a law without a firmware step
            raise session.CommandError(f"--controller {a.controller}: {exc}") from None
        except build.BuildError as exc:
            raise session.CommandError(str(exc).splitlines()[0], cli.EXIT_BUILD) from None
        for p in paths:
            print(f"wrote {p}")
        return 0

    return session.command(argv, ap.parse_args, body)


if __name__ == "__main__":
    sys.exit(main())
