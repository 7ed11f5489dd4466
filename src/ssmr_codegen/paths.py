"""Where the toolkit's files live, in a checkout and in an installed wheel.

Two layouts are supported, and every module asks here instead of walking up from its own
``__file__``:

checkout
    ``src/ssmr_codegen`` inside a source tree that has ``pyproject.toml`` and
    ``generated/`` (an editable install counts). Generated C is read from ``generated/``, the
    compiled library lives in ``build/``, exports default to ``dist/<kind>``.
installed
    a wheel in site-packages. Generated C ships inside the package
    (``ssmr_codegen/_generated``), the library is compiled on first use into a per-user
    cache (platformdirs; ``$SSMR_CACHE_DIR`` overrides it), in a folder keyed by the input
    hash of the generated code, and exports default to ``dist/<kind>`` in the current folder.
"""

from __future__ import annotations

import os
import re
from functools import cache
from pathlib import Path

#: the installed package's folder (its package data lives under it)
PACKAGE_DIR = Path(__file__).resolve().parent
#: the distribution name: the per-user cache folder is named after it
APP_NAME = "ssmr-codegen"
#: environment variable naming the per-user cache folder (overrides platformdirs)
CACHE_ENV = "SSMR_CACHE_DIR"
#: where the wheel keeps the generated C (package data)
PACKAGED_GENERATED = PACKAGE_DIR / "_generated"


@cache
def checkout_root() -> Path | None:
    """The source tree this package runs from, or None for an installed wheel."""
    root = PACKAGE_DIR.parents[1]
    is_checkout = (
        root / "src" / "ssmr_codegen" == PACKAGE_DIR
        and (root / "pyproject.toml").is_file()
        and (root / "generated").is_dir()
    )
    return root if is_checkout else None


def is_checkout() -> bool:
    """True when running from a source tree (``make`` targets, editable install)."""
    return checkout_root() is not None


def generated_dir() -> Path:
    """The folder of the generated C sources and headers (``ssmr_*.c``, ``ssmr_*.h``)."""
    root = checkout_root()
    return root / "generated" if root is not None else PACKAGED_GENERATED


def package_data(*parts: str) -> Path:
    """A file or folder shipped inside the package, e.g. ``package_data("scenarios")``."""
    return PACKAGE_DIR.joinpath(*parts)


def cache_root() -> Path:
    """The per-user cache folder (``$SSMR_CACHE_DIR``, else platformdirs' user cache)."""
    env = os.environ.get(CACHE_ENV, "").strip()
    if env:
        return Path(env).expanduser().resolve()
    import platformdirs

    return Path(platformdirs.user_cache_dir(APP_NAME, appauthor=False))


def generated_input_hash(generated: Path | None = None) -> str:
    """The ``inputs sha256`` stamped into the generated closed loop (``ssmr_sim.c``), or
    "unknown" when the file is missing or carries no stamp."""
    path = (generated or generated_dir()) / "ssmr_sim.c"
    try:
        with path.open(encoding="utf-8") as f:
            head = f.read(400)
    except OSError:
        return "unknown"
    m = re.search(r"inputs sha256: ([0-9a-f]{64})", head)
    return m.group(1) if m else "unknown"


def build_dir() -> Path:
    """Where the compiled library (and the firmware's native builds) go: ``build/`` in a
    checkout, else ``<cache>/build-<first 16 hex of the input hash>`` (one folder per version
    of the generated code, so upgrading the package never loads a stale library)."""
    root = checkout_root()
    if root is not None:
        return root / "build"
    return cache_root() / f"build-{generated_input_hash()[:16]}"


def dist_dir(kind: str) -> Path:
    """The default output folder of an export (``firmware``, ``fmu``): ``dist/<kind>`` of the
    checkout, else ``dist/<kind>`` in the current folder."""
    root = checkout_root()
    return (root if root is not None else Path.cwd()) / "dist" / kind


def default_root() -> Path:
    """The folder that relative defaults of the checkout tools (generate, bench) refer to:
    the checkout, else the current folder."""
    root = checkout_root()
    return root if root is not None else Path.cwd()
