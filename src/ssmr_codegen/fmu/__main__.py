"""python -m ssmr_codegen.fmu --config paper --out DIR"""

from __future__ import annotations

import sys
from pathlib import Path

from ssmr_codegen import build, cli
from ssmr_codegen.firmware import transform
from ssmr_codegen.fmu import writer
from ssmr_codegen.runtime import config


def main(argv: list[str] | None = None) -> int:
    """Write both FMUs; one-line errors: exit 2 for the input or a missing FMPy, 4 when the
    binary does not build."""
    ap = cli.Parser(prog=cli.prog("python -m ssmr_codegen.fmu"), description=writer.__doc__)
    ap.add_argument("--config", default="paper", help="shipped scenario name or TOML file")
    ap.add_argument("--out", type=Path, default=writer.DIST_DIR, help="output folder")
    a = ap.parse_args(argv)
    try:
        paths = writer.write(a.out, a.config)
    except (config.ConfigError, transform.TransformError, writer.FmuError) as exc:
        cli.error(str(exc))
        return cli.EXIT_CONFIG
    except build.BuildError as exc:
        cli.error(str(exc))
        return cli.EXIT_BUILD
    for p in paths:
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
