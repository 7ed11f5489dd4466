"""Compile plants/mujoco/loop.c against the mujoco wheel's libmujoco and build/libssmr.so.

The library (build/libssmr_mujoco.so) is rebuilt only when its inputs change: loop.c,
generated/ssmr_sampled.c (the firmware step it includes), the MuJoCo version and headers,
the compiler and its flags. MuJoCo's Python bindings and this library share one loaded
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


def library(
    generated: Path = build.GENERATED_DIR, out: Path = build.BUILD_DIR, real: str = "double"
) -> Path:
    """build/libssmr_mujoco.so (libssmr_mujoco_float.so with the firmware step in single
    precision), compiled if missing or stale (needs build/libssmr.so)."""
    if real not in REALS:
        raise ValueError(f"real must be one of {REALS}, not {real!r}")
    flags = _flags() if real == "double" else (*_flags(), f"-DSSMR_REAL={real}")
    from ssmr_codegen.plants.mujoco import engine as _engine

    mujoco: Any = _engine()

    base = build.build_library(generated, out)
    include, root = mujoco_dirs()
    libmj = _libmujoco(root)
    assert libmj is not None
    sampled = generated / "ssmr_sampled.c"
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
    name = LIB_NAME if real == "double" else LIB_NAME.replace(".so", f"_{real}.so")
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
        self.init.restype, self.init.argtypes = ctypes.c_int, [ptr] * 9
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
    generated: Path = build.GENERATED_DIR, out: Path = build.BUILD_DIR, real: str = "double"
) -> Loop:
    path = library(generated, out, real)
    if path not in _LOADED:
        _LOADED[path] = Loop(path)
    return _LOADED[path]
