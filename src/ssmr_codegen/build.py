"""Compile generated/*.c into build/libssmr.so and load its functions with ctypes.

Stage 5 of the pipeline. Neither SymPy nor CasADi is imported here: the loaded functions
read their argument shapes from the library itself. The library is rebuilt only when the
sources or the flags changed (the build stamp holds their hash).
"""

from __future__ import annotations

import ctypes
import os
import shlex
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from ssmr_codegen.fsutil import atomic_write_text, hash_files

REPO_ROOT = Path(__file__).resolve().parents[2]
GENERATED_DIR = REPO_ROOT / "generated"
BUILD_DIR = REPO_ROOT / "build"
LIB_NAME = "libssmr.so"
CFLAGS = ("-std=c99", "-O3", "-fPIC", "-Wall", "-Wextra", "-Werror")


HARNESS_SOURCE = REPO_ROOT / "harness" / "ssmr_harness.c"
HARNESS_NAME = "ssmr_harness"
HARNESS_CFLAGS = ("-std=c99", "-O2", "-g", "-Wall", "-Wextra", "-Werror", "-pedantic")


class BuildError(RuntimeError):
    """The generated code is missing or does not compile."""


def compiler() -> str:
    """The C compiler command as a string (``$CC`` may carry flags, e.g. ``gcc -O0``)."""
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if not cc:
        raise BuildError("no C compiler found: install gcc (or set CC) to build the generated code")
    return cc


def compiler_command() -> list[str]:
    """:func:`compiler` split into words, its program checked to exist."""
    cc = compiler()
    try:
        words = shlex.split(cc)
    except ValueError as exc:
        raise BuildError(f"CC = {cc!r} is not a valid command ({exc})") from None
    if not words or shutil.which(words[0]) is None:
        raise BuildError(
            f"CC = {cc!r}: no such compiler; set CC to an installed C compiler (e.g. gcc) "
            "or unset it"
        )
    return words


def sources(generated: Path = GENERATED_DIR) -> list[Path]:
    found = sorted(generated.glob("*.c"))
    if not found:
        raise BuildError(f"no generated C in {generated}: run `make generate`")
    return found


def source_hash(generated: Path = GENERATED_DIR) -> str:
    return hash_files(sources(generated), generated, [compiler(), *CFLAGS])


def is_current(generated: Path = GENERATED_DIR, build: Path = BUILD_DIR) -> bool:
    stamp = build / (LIB_NAME + ".sha256")
    lib = build / LIB_NAME
    return lib.exists() and stamp.exists() and stamp.read_text().strip() == source_hash(generated)


def build_library(
    generated: Path = GENERATED_DIR, build: Path = BUILD_DIR, force: bool = False
) -> Path:
    """Compile (in parallel, one object per source) and link; a no-op if up to date."""
    lib = build / LIB_NAME
    if not force and is_current(generated, build):
        return lib
    build.mkdir(parents=True, exist_ok=True)
    cc = compiler_command()
    with tempfile.TemporaryDirectory(dir=build) as tmp:
        objs, procs = [], []
        for src in sources(generated):
            obj = Path(tmp) / (src.stem + ".o")
            objs.append(obj)
            procs.append(
                subprocess.Popen(
                    [*cc, *CFLAGS, "-c", str(src), "-o", str(obj)],
                    stdout=subprocess.PIPE,
                    stderr=subprocess.STDOUT,
                    text=True,
                )
            )
        errors = []
        for src, proc in zip(sources(generated), procs, strict=True):
            out, _ = proc.communicate()
            if proc.returncode != 0:
                errors.append(f"{src.name}:\n{out}")
        if errors:
            raise BuildError("compiling the generated code failed:\n" + "\n".join(errors))
        tmp_lib = Path(tmp) / LIB_NAME
        link = subprocess.run(
            [*cc, "-shared", *(str(o) for o in objs), "-o", str(tmp_lib), "-lm"],
            capture_output=True,
            text=True,
        )
        if link.returncode != 0:
            raise BuildError(f"linking {LIB_NAME} failed:\n{link.stdout}{link.stderr}")
        os.replace(tmp_lib, lib)
    atomic_write_text(build / (LIB_NAME + ".sha256"), source_hash(generated) + "\n")
    return lib


_int = ctypes.c_longlong
_dptr = ctypes.POINTER(ctypes.c_double)


class CompiledFunction:
    """One generated function, with preallocated argument and work buffers.

    Calling it returns the outputs as arrays owned by this object: they are overwritten by
    the next call, copy them to keep them. Not thread-safe.
    """

    def __init__(self, lib: ctypes.CDLL, name: str) -> None:
        self.name = name
        self._fn = getattr(lib, name)
        self._fn.restype = ctypes.c_int
        n_in = self._query(lib, "n_in")
        n_out = self._query(lib, "n_out")
        self.input_names = [self._name(lib, "name_in", i) for i in range(n_in)]
        self.output_names = [self._name(lib, "name_out", i) for i in range(n_out)]
        self.input_shapes = [self._shape(lib, "sparsity_in", i) for i in range(n_in)]
        self.output_shapes = [self._shape(lib, "sparsity_out", i) for i in range(n_out)]
        sz = [_int() for _ in range(4)]
        work = getattr(lib, f"{name}_work")
        work(*[ctypes.byref(s) for s in sz])
        sz_arg, sz_res, sz_iw, sz_w = (s.value for s in sz)
        self._in = [np.zeros(r * c) for r, c in self.input_shapes]
        self._out = [np.zeros(r * c) for r, c in self.output_shapes]
        self._iw = (_int * max(sz_iw, 1))()
        self._w = np.zeros(max(sz_w, 1))
        self._arg = (ctypes.c_void_p * max(sz_arg, 1))()
        self._res = (ctypes.c_void_p * max(sz_res, 1))()
        for i, a in enumerate(self._in):
            self._arg[i] = a.ctypes.data
        for i, a in enumerate(self._out):
            self._res[i] = a.ctypes.data
        self._call_args = (self._arg, self._res, self._iw, self._w.ctypes.data_as(_dptr), 0)

    def _query(self, lib: ctypes.CDLL, what: str) -> int:
        f = getattr(lib, f"{self.name}_{what}")
        f.restype = _int
        return int(f())

    def _name(self, lib: ctypes.CDLL, what: str, i: int) -> str:
        f = getattr(lib, f"{self.name}_{what}")
        f.restype = ctypes.c_char_p
        f.argtypes = [_int]
        return f(i).decode()

    def _shape(self, lib: ctypes.CDLL, what: str, i: int) -> tuple[int, int]:
        f = getattr(lib, f"{self.name}_{what}")
        f.restype = ctypes.POINTER(_int)
        f.argtypes = [_int]
        sp = f(i)
        rows, cols = int(sp[0]), int(sp[1])
        # CasADi's compact pattern: [rows, cols, 1] when dense, else [rows, cols, colind...]
        dense = int(sp[2]) == 1 or int(sp[2 + cols]) == rows * cols
        if not dense:
            raise BuildError(f"{self.name}: argument {i} is not dense")
        return rows, cols

    def __call__(self, *args: np.ndarray | float) -> list[np.ndarray]:
        if len(args) != len(self._in):
            raise TypeError(
                f"{self.name} takes {len(self._in)} arguments ({', '.join(self.input_names)})"
            )
        for buf, a in zip(self._in, args, strict=True):
            if type(a) is np.ndarray and a.ndim == 1:
                np.copyto(buf, a)
            else:
                buf[:] = np.ravel(a, order="F")
        if self._fn(*self._call_args) != 0:
            raise RuntimeError(f"{self.name} returned an error")
        return self._out

    @property
    def inputs(self) -> list[np.ndarray]:
        """The preallocated input buffers (flat, column-major); fill in place, then call()."""
        return self._in

    @property
    def outputs(self) -> list[np.ndarray]:
        return self._out

    def call(self) -> None:
        """Evaluate on the current contents of :attr:`inputs` into :attr:`outputs`."""
        if self._fn(*self._call_args) != 0:
            raise RuntimeError(f"{self.name} returned an error")

    def call_pointers(self, inputs: list[int], outputs: list[int]) -> None:
        """Call with raw data addresses of caller-owned float64 arrays (no copies)."""
        for i, p in enumerate(inputs):
            self._arg[i] = p
        for i, p in enumerate(outputs):
            self._res[i] = p
        try:
            if self._fn(*self._call_args) != 0:
                raise RuntimeError(f"{self.name} returned an error")
        finally:
            for i, a in enumerate(self._in):
                self._arg[i] = a.ctypes.data
            for i, a in enumerate(self._out):
                self._res[i] = a.ctypes.data


class Library:
    """The compiled generated code. ``lib.controller(...)`` etc."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._lib = ctypes.CDLL(str(path))
        self._cache: dict[str, CompiledFunction] = {}

    def function(self, name: str) -> CompiledFunction:
        if name not in self._cache:
            self._cache[name] = CompiledFunction(self._lib, name)
        return self._cache[name]

    def __getattr__(self, name: str) -> CompiledFunction:
        if name.startswith("_"):
            raise AttributeError(name)
        return self.function(name)


def load(generated: Path = GENERATED_DIR, build: Path = BUILD_DIR, rebuild: bool = True) -> Library:
    """Load build/libssmr.so, (re)building it first if it is missing or stale.

    With ``rebuild=False`` a missing or stale library raises :class:`BuildError` that says
    how to rebuild it.
    """
    if not is_current(generated, build):
        if not rebuild:
            raise BuildError(f"{build / LIB_NAME} is missing or stale: run `make generate`")
        build_library(generated, build)
    return Library(build / LIB_NAME)


def build_harness(generated: Path = GENERATED_DIR, build: Path = BUILD_DIR) -> Path:
    """Compile harness/ssmr_harness.c with the generated closed loop (strict flags)."""
    exe = build / HARNESS_NAME
    srcs = [HARNESS_SOURCE, generated / "ssmr_sim.c", generated / "ssmr_control.c"]
    digest = hash_files(srcs, None, [compiler(), *HARNESS_CFLAGS])
    stamp = build / (HARNESS_NAME + ".sha256")
    if exe.exists() and stamp.exists() and stamp.read_text().strip() == digest:
        return exe
    build.mkdir(parents=True, exist_ok=True)
    tmp = build / (HARNESS_NAME + ".tmp")
    proc = subprocess.run(
        [
            *compiler_command(),
            *HARNESS_CFLAGS,
            f"-I{generated}",
            *map(str, srcs),
            "-o",
            str(tmp),
            "-lm",
        ],
        capture_output=True,
        text=True,
    )
    if proc.returncode != 0:
        raise BuildError(f"compiling the C harness failed:\n{proc.stdout}{proc.stderr}")
    os.replace(tmp, exe)
    atomic_write_text(stamp, digest + "\n")
    return exe
