"""Compile generated/*.c into build/libssmr.so and load its functions with ctypes.

Stage 5 of the pipeline. Neither SymPy nor CasADi is imported here: the loaded functions
read their argument shapes from the library itself. The library is rebuilt only when the
sources or the flags changed (the build stamp holds their hash).

Two variants of the closed loop are compiled into the one library: ``generic`` (every
option and exponent a run-time input) and ``fast`` (generated/ssmr_fast.c, specialised to
``layout.FAST_FIXED``: default options, gamma = 1.5, sigma = 0.5; all other parameters are
inputs). :func:`select_variant` picks one from the packed parameter vector, and
:meth:`Library.chunk_function` / :meth:`Library.step_function` give the functions of
either with one call signature, (x0, W, h, p) -> (X, Y).

The build is portable by default. ``SSMR_MARCH=x86-64-v3`` (or ``make generate
MARCH=x86-64-v3``) adds ``-march=...``; the flags never include -ffast-math (exact math).
"""

from __future__ import annotations

import ctypes
import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ssmr_codegen import layout, paths
from ssmr_codegen.controllers import BASELINES, DEFAULT
from ssmr_codegen.fsutil import atomic_write_text, hash_files

#: the checkout, or the current folder for an installed wheel (paths.default_root(); kept
#: for callers that name it: new code asks paths.py)
REPO_ROOT = paths.default_root()
#: generated/ of a checkout, or the generated C shipped in the wheel (see paths.py)
GENERATED_DIR = paths.generated_dir()
#: build/ of a checkout, or the per-user cache folder for this version of the generated code
BUILD_DIR = paths.build_dir()
LIB_NAME = "libssmr.so"
# -fno-semantic-interposition: the exported rk4_step* may then be inlined into the C step
# loops of the same file (arguments known non-null): 10-15% faster loops, identical results
BASE_CFLAGS = (
    "-std=c99", "-O3", "-fPIC", "-fno-semantic-interposition", "-Wall", "-Wextra", "-Werror",
)  # fmt: skip
#: environment variable naming an opt-in -march target (e.g. x86-64-v3, native)
MARCH_ENV = "SSMR_MARCH"


#: the C harness of the benchmarks and the valgrind test (a checkout's harness/, or the
#: copy shipped in the wheel)
HARNESS_SOURCE = (
    paths.default_root() / "harness" / "ssmr_harness.c"
    if paths.is_checkout()
    else paths.package_data("_generated", "harness", "ssmr_harness.c")
)
HARNESS_NAME = "ssmr_harness"
# -O3 as for the library, so its instruction counts are those of the shipped code
HARNESS_CFLAGS = ("-std=c99", "-O3", "-g", "-Wall", "-Wextra", "-Werror", "-pedantic")


class BuildError(RuntimeError):
    """The generated code is missing or does not compile."""


def march_flags() -> tuple[str, ...]:
    """("-march=X",) when $SSMR_MARCH is set (opt-in), else () for a portable build."""
    target = os.environ.get(MARCH_ENV, "").strip()
    if not target:
        return ()
    if not all(ch.isalnum() or ch in "-_." for ch in target):
        raise BuildError(f"{MARCH_ENV}={target!r}: not a -march target name")
    return (f"-march={target}",)


def cflags() -> tuple[str, ...]:
    """Flags of the shared library: portable C99 -O3, plus the opt-in -march."""
    return BASE_CFLAGS + march_flags()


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


#: hand-written C compiled into the same library (report/csv_rows.c: the CSV rows)
NATIVE_SOURCES = (paths.package_data("report", "csv_rows.c"),)


def sources(generated: Path = GENERATED_DIR) -> list[Path]:
    found = sorted(generated.glob("*.c"))
    if not found:
        how = "run `make generate`" if paths.is_checkout() else "reinstall ssmr-codegen"
        raise BuildError(f"no generated C in {generated}: {how}")
    return found + list(NATIVE_SOURCES)


def source_hash(generated: Path = GENERATED_DIR) -> str:
    # by base name: generated/ is flat, so its files hash as they did by relative name
    return hash_files(sources(generated), None, [compiler(), *cflags()])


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
    # the one line a user sees during the 5-10 s of a first use (or after an upgrade)
    print(f"compiling the generated C into {lib} (once per version) ...", end="", file=sys.stderr,
          flush=True)  # fmt: skip
    t0 = time.perf_counter()
    try:
        _compile_and_link(cc, generated, lib)
    except BaseException:
        print(" failed", file=sys.stderr, flush=True)
        raise
    print(f" done in {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
    atomic_write_text(build / (LIB_NAME + ".sha256"), source_hash(generated) + "\n")
    return lib


def _compile_and_link(cc: list[str], generated: Path, lib: Path) -> None:
    """One object per source, compiled in parallel, linked into ``lib`` (replaced at once)."""
    with tempfile.TemporaryDirectory(dir=lib.parent) as tmp:
        objs, procs = [], []
        for src in sources(generated):
            obj = Path(tmp) / (src.stem + ".o")
            objs.append(obj)
            procs.append(
                subprocess.Popen(
                    [*cc, *cflags(), "-c", str(src), "-o", str(obj)],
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


class StepLoop:
    """A generated plain C loop of RK4 steps (``sim_loop``, ``sim_loop_fast``).

    The same call shape as ``sim_chunk``: (x0[14], W[10 x 3n], h[1], p[35]) -> (X[14 x n],
    Y[19 x n]), all float64, column-major; X[:, k] is the state after step k, Y[:, k] the
    signals at its start. ``call_pointers`` runs ``steps`` steps (``layout.CHUNK_STEPS``
    unless changed), ``call_steps`` any number; nothing is copied. Re-entrant: the C loop
    keeps its work arrays on the stack and ctypes releases the GIL during the call, so
    independent runs may go in parallel threads.
    """

    def __init__(
        self,
        lib: ctypes.CDLL,
        name: str,
        steps: int = layout.CHUNK_STEPS,
        n_params: int = len(layout.PARAMS),  # a baseline's loop takes its longer p
    ) -> None:
        self.n_params = n_params
        self.name = name
        self.steps = steps
        self._fn = getattr(lib, name)
        self._checked = getattr(lib, name + "_checked")
        self._fn.restype = self._checked.restype = ctypes.c_int
        self._fn.argtypes = [ctypes.c_void_p] * 4 + [_int] + [ctypes.c_void_p] * 2
        ptr = ctypes.c_void_p
        self._checked.argtypes = [ptr, ptr, _int, ptr, ptr, _int, ptr, ptr]
        self._sane = getattr(lib, name + "_sane")
        self._sane.restype = ctypes.c_int
        self._sane.argtypes = [ctypes.c_void_p] * 2

    def call_steps(self, inputs: Sequence[int], outputs: Sequence[int], n: int) -> None:
        """n steps; inputs = addresses of x0, W, h, p; outputs = addresses of X, Y."""
        x0, W, h, p = inputs
        X, Y = outputs
        if self._fn(x0, W, h, p, n, X, Y) != 0:
            raise RuntimeError(f"{self.name} returned an error")

    def call_checked(
        self, inputs: Sequence[int], outputs: Sequence[int], n: int, ldw: int = 0
    ) -> int:
        """:meth:`call_steps` through ``<loop>_checked``: returns 0 when all n steps stayed
        finite and within layout.DIVERGENCE_BOUNDS, else k + 1 for the first step k that did
        not (columns 0..k of X and Y are written, the rest are not). ``ldw`` = 0: W is
        column-major (10, 3n); ldw > 0: W is row-major, its rows ldw doubles apart."""
        x0, W, h, p = inputs
        X, Y = outputs
        rc = int(self._checked(x0, W, ldw, h, p, n, X, Y))
        if rc < 0:
            raise RuntimeError(f"{self.name}_checked returned an error")
        return rc

    def sane(self, x: np.ndarray, y: np.ndarray) -> bool:
        """The per-step test of ``call_checked`` on one state x (14,) and signals y (19,)."""
        xs = np.ascontiguousarray(x, dtype=float).reshape(len(layout.STATE))
        ys = np.ascontiguousarray(y, dtype=float).reshape(len(layout.SIGNALS))
        return bool(self._sane(xs.ctypes.data, ys.ctypes.data))

    def call_pointers(self, inputs: Sequence[int], outputs: Sequence[int]) -> None:
        """:attr:`steps` steps, like ``CompiledFunction.call_pointers`` of ``sim_chunk``."""
        self.call_steps(inputs, outputs, self.steps)

    def __call__(
        self, x0: np.ndarray, W: np.ndarray, h: float | np.ndarray, p: np.ndarray
    ) -> list[np.ndarray]:
        """Convenience form: n = W.shape[1] // 3 steps into fresh arrays [X, Y]."""
        nx, nw, ny = len(layout.STATE), len(layout.EXOGENOUS), len(layout.SIGNALS)
        x0 = np.ascontiguousarray(x0, dtype=float).reshape(nx)
        W = np.asfortranarray(W, dtype=float)
        if W.ndim != 2 or W.shape[0] != nw or W.shape[1] % layout.RK4_SAMPLES:
            raise ValueError(f"W must be ({nw}, 3n), got {W.shape}")
        n = W.shape[1] // layout.RK4_SAMPLES
        hh = np.array([float(np.ravel(h)[0])])
        p = np.ascontiguousarray(p, dtype=float).reshape(self.n_params)
        X = np.empty((nx, n), order="F")
        Y = np.empty((ny, n), order="F")
        self.call_steps(
            [x0.ctypes.data, W.ctypes.data, hh.ctypes.data, p.ctypes.data],
            [X.ctypes.data, Y.ctypes.data],
            n,
        )
        return [X, Y]


#: the closed-loop variants of the default law compiled into the library
VARIANTS = ("generic", "fast")
#: ... and the closed loop of each baseline law, by its name (generated/ssmr_<law>.c; its p
#: is layout.law_params(law), longer): the ``variant`` argument of the accessors below
LAW_VARIANTS = BASELINES
_SUFFIX = {"generic": "", "fast": "_fast"} | {n: f"_{n}" for n in BASELINES}
_LOOP = {"generic": "sim_loop", "fast": "sim_loop_fast"} | {n: f"sim_loop_{n}" for n in BASELINES}
_FAST_INDEX = np.array([layout.PARAMS.index(k) for k in layout.FAST_FIXED])
_FAST_VALUE = np.array(list(layout.FAST_FIXED.values()))


def select_variant(p: np.ndarray) -> str:
    """ "fast" if the packed parameters (layout.PARAMS order, 35,) are those the fast variant
    is specialised to (layout.FAST_FIXED, compared exactly), else "generic".

    The other parameters (robot, nominal model, all other gains, both epsilons, the plant's
    friction option) are inputs of both variants, so they never matter here.
    """
    p = np.asarray(p, dtype=float)
    if p.shape != (len(layout.PARAMS),):
        raise ValueError(f"p must have shape ({len(layout.PARAMS)},), got {p.shape}")
    return "fast" if bool(np.all(p[_FAST_INDEX] == _FAST_VALUE)) else "generic"


def _check_variant(variant: str) -> None:
    if variant not in VARIANTS + LAW_VARIANTS:
        known = ", ".join(VARIANTS + LAW_VARIANTS)
        raise ValueError(f"unknown variant {variant!r}: one of {known}")


class Library:
    """The compiled generated code. ``lib.controller(...)`` etc.

    Both closed-loop variants: :meth:`chunk_function`, :meth:`step_function`,
    :meth:`closed_loop_function` and :meth:`controller_function` take ``"generic"`` or
    ``"fast"`` (see :func:`select_variant`) and return functions with the same signature
    for either.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._lib = ctypes.CDLL(str(path))
        self._cache: dict[str, CompiledFunction] = {}
        self._loops: dict[str, StepLoop] = {}

    def function(self, name: str) -> CompiledFunction:
        if name not in self._cache:
            self._cache[name] = CompiledFunction(self._lib, name)
        return self._cache[name]

    def chunk_function(self, variant: str = "generic") -> StepLoop:
        """The C loop of RK4 steps: (x0, W, h, p) -> (X, Y), like ``sim_chunk``."""
        _check_variant(variant)
        if variant not in self._loops:
            n_params = len(layout.law_params(variant if variant in BASELINES else DEFAULT))
            self._loops[variant] = StepLoop(self._lib, _LOOP[variant], n_params=n_params)
        return self._loops[variant]

    def step_function(self, variant: str = "generic") -> CompiledFunction:
        """One RK4 step: (x[14], W[10x3], h, p[35]) -> (x_next[14], y[19])."""
        _check_variant(variant)
        return self.function("rk4_step" + _SUFFIX[variant])

    def closed_loop_function(self, variant: str = "generic") -> CompiledFunction:
        """(x[14], w[10], p[35]) -> (x_dot[14], y[19])."""
        _check_variant(variant)
        return self.function("closed_loop" + _SUFFIX[variant])

    def controller_function(self, variant: str = "generic") -> CompiledFunction:
        """The controller, same nine inputs and six outputs for both variants."""
        _check_variant(variant)
        return self.function("controller" + _SUFFIX[variant])

    def c_function(self, name: str) -> Any:
        """A raw exported C function (ctypes), e.g. ``ssmr_sampled_loop``; set its types."""
        return getattr(self._lib, name)

    def provenance(self, file: str = "ssmr_sim") -> dict[str, Any]:
        """{"inputs_sha256": ..., "tools": {"casadi": ..., "sympy": ...}} of one generated file,
        as compiled into this library (its exported ``<file>_provenance()``)."""
        fn = getattr(self._lib, f"{file}_provenance")
        fn.restype = ctypes.c_char_p
        fn.argtypes = []
        out: dict[str, Any] = json.loads(fn().decode("utf-8"))
        return out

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
            how = "run `make generate`" if paths.is_checkout() else "run any ssmr command once"
            raise BuildError(f"{build / LIB_NAME} is missing or stale: {how}")
        build_library(generated, build)
    return Library(build / LIB_NAME)


def build_harness(generated: Path = GENERATED_DIR, build: Path = BUILD_DIR) -> Path:
    """Compile harness/ssmr_harness.c with the generated closed loop (strict flags)."""
    exe = build / HARNESS_NAME
    srcs = [
        HARNESS_SOURCE,
        *(generated / f"{n}.c" for n in ("ssmr_sim", "ssmr_control", "ssmr_fast")),
    ]
    flags = (*HARNESS_CFLAGS, *march_flags())
    digest = hash_files(srcs, None, [compiler(), *flags])
    stamp = build / (HARNESS_NAME + ".sha256")
    if exe.exists() and stamp.exists() and stamp.read_text().strip() == digest:
        return exe
    build.mkdir(parents=True, exist_ok=True)
    tmp = build / (HARNESS_NAME + ".tmp")
    proc = subprocess.run(
        [*compiler_command(), *flags, f"-I{generated}", *map(str, srcs), "-o", str(tmp), "-lm"],
        capture_output=True,
        text=True,
    )
    if proc.returncode != 0:
        raise BuildError(f"compiling the C harness failed:\n{proc.stdout}{proc.stderr}")
    os.replace(tmp, exe)
    atomic_write_text(stamp, digest + "\n")
    return exe
