"""Compile plants/mujoco/loop.c against the mujoco wheel's libmujoco and build/libssmr.so.

One library per law (build/libssmr_mujoco.so for the default law, libssmr_mujoco_<law>.so
for another), each with that law's sampled loop generated/<firmware stem>.c included, so
that every law runs on MuJoCo through its own firmware step. A library is rebuilt only
when its inputs change: loop.c, the law's sampled loop, the MuJoCo version and headers,
the compiler and its flags. MuJoCo's Python bindings and these libraries share one loaded
libmujoco, so a model compiled by the bindings is stepped by the C loop directly.
"""

from __future__ import annotations

import ctypes
import os
import subprocess
import tempfile
from pathlib import Path
from typing import Any

from ssmr_codegen import build
from ssmr_codegen.controllers import DECLARATIONS, DEFAULT
from ssmr_codegen.fsutil import atomic_write_text, hash_files

LOOP_SOURCE = Path(__file__).resolve().parent / "loop.c"
LIB_NAME = "libssmr_mujoco.so"
#: the firmware step's real types the loop compiles with ([mujoco] firmware_real)
REALS = ("double", "float")


def mujoco_dirs() -> tuple[Path, Path]:
    """(include folder, folder of libmujoco.so.*) of the installed mujoco wheel."""
    try:
        from ssmr_codegen.plants.mujoco import engine as _engine

        mujoco: Any = _engine()
    except ImportError as exc:  # pragma: no cover - a dependency of the package
        msg = f"the mujoco package is not installed ({exc}): run `make setup`"
        raise build.BuildError(msg) from None
    root = Path(mujoco.__file__).resolve().parent
    include = root / "include"
    if not (include / "mujoco" / "mujoco.h").exists() or not _libmujoco(root):
        raise build.BuildError(f"the mujoco wheel in {root} ships no headers or libmujoco")
    return include, root


def _libmujoco(root: Path) -> Path | None:
    found = sorted(root.glob("libmujoco.so*"))
    return found[0] if found else None


def _flags() -> tuple[str, ...]:
    return (*build.cflags(), "-fvisibility=hidden")


def law_flags(law: str = DEFAULT) -> tuple[str, ...]:
    """The defines that select ``law``'s sampled loop in loop.c: none for the default law
    (loop.c includes generated/ssmr_sampled.c and records with closed_loop or
    closed_loop_fast); else MJL_SAMPLED, its generated/<firmware stem>.c, and
    MJL_CLOSED_LOOP, closed_loop_<law>."""
    if law not in DECLARATIONS or not DECLARATIONS[law].firmware:
        with_step = ", ".join(n for n, d in DECLARATIONS.items() if d.firmware)
        raise ValueError(f"law = {law!r} has no firmware step (laws with one: {with_step})")
    if law == DEFAULT:
        return ()
    return (
        f'-DMJL_SAMPLED="{DECLARATIONS[law].firmware}.c"',
        f"-DMJL_CLOSED_LOOP=closed_loop_{law}",
    )


def library(
    generated: Path = build.GENERATED_DIR,
    out: Path = build.BUILD_DIR,
    real: str = "double",
    law: str = DEFAULT,
) -> Path:
    """build/libssmr_mujoco.so with ``law``'s firmware step (libssmr_mujoco_<law>.so for a
    law other than the default; ``_float`` appended with the step in single precision),
    compiled if missing or stale (needs build/libssmr.so)."""
    if real not in REALS:
        raise ValueError(f"real must be one of {REALS}, not {real!r}")
    flags = _flags() if real == "double" else (*_flags(), f"-DSSMR_REAL={real}")
    flags = (*flags, *law_flags(law))
    from ssmr_codegen.plants.mujoco import engine as _engine

    mujoco: Any = _engine()

    base = build.build_library(generated, out)
    include, root = mujoco_dirs()
    libmj = _libmujoco(root)
    assert libmj is not None
    sampled = generated / f"{DECLARATIONS[law].firmware}.c"
    digest = hash_files(
        [
            LOOP_SOURCE,
            sampled,
            include / "mujoco" / "mujoco.h",
            include / "mujoco" / "mjdata.h",
            include / "mujoco" / "mjmodel.h",
        ],
        None,
        [build.compiler(), *flags, mujoco.__version__, build.source_hash(generated)],
    )
    tag = ("" if law == DEFAULT else f"_{law}") + ("" if real == "double" else f"_{real}")
    name = LIB_NAME.replace(".so", f"{tag}.so")
    lib = out / name
    stamp = out / (name + ".sha256")
    if lib.exists() and stamp.exists() and stamp.read_text().strip() == digest:
        return lib
    with tempfile.TemporaryDirectory(dir=out) as tmp:
        tmp_lib = Path(tmp) / name
        cmd = [
            *build.compiler_command(),
            *flags,
            "-shared",
            f"-I{generated}",
            f"-I{include}",
            str(LOOP_SOURCE),
            "-o",
            str(tmp_lib),
            str(base),
            str(libmj),
            f"-Wl,-rpath,{base.parent}",
            f"-Wl,-rpath,{root}",
            "-lm",
        ]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise build.BuildError(
                f"compiling {LOOP_SOURCE.name} failed:\n{proc.stdout}{proc.stderr}"
            )
        os.replace(tmp_lib, lib)
    atomic_write_text(stamp, digest + "\n")
    return lib


class Loop:
    """The loaded C loop: ctx size, init, loop, counters (ctypes, typed)."""

    def __init__(self, path: Path) -> None:
        self._lib = ctypes.CDLL(str(path))
        ptr = ctypes.c_void_p
        self.ctx_bytes = self._lib.mjl_ctx_bytes
        self.ctx_bytes.restype, self.ctx_bytes.argtypes = ctypes.c_long, []
        self.init = self._lib.mjl_init
        self.init.restype, self.init.argtypes = ctypes.c_int, [ptr] * 8
        self.loop = self._lib.mjl_loop
        self.loop.restype = ctypes.c_int
        self.loop.argtypes = [ptr] * 5 + [ctypes.c_long] + [ptr] * 4
        self.observe = self._lib.mjl_observe
        self.observe.restype, self.observe.argtypes = None, [ptr] * 3
        self.fault = self._lib.mjl_fault
        self.fault.restype, self.fault.argtypes = None, [ptr] * 3
        self.counters = self._lib.mjl_counters
        self.counters.restype, self.counters.argtypes = None, [ptr, ptr]


_LOADED: dict[Path, Loop] = {}


def load(
    generated: Path = build.GENERATED_DIR,
    out: Path = build.BUILD_DIR,
    real: str = "double",
    law: str = DEFAULT,
) -> Loop:
    """The loaded C loop of ``law``'s firmware step (see :func:`library`)."""
    path = library(generated, out, real, law)
    if path not in _LOADED:
        _LOADED[path] = Loop(path)
    return _LOADED[path]
