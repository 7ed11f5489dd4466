"""Result files: the time series (CSV, HDF5), summary.json and the folder marker.

The series is streamed: rows are buffered in blocks of :data:`BUFFER_ROWS` and appended to
the files as the run produces them. Everything goes into a staging folder beside the
output folder, which then replaces the old one (``fsutil.swap_in``): an interrupted run
leaves either the previous results or none.

A results folder is recognised by its ``summary.json``, which names the tool
(:data:`TOOL`) and the format version (:data:`FORMAT_VERSION`); only such a folder, holding
nothing but result files, may be replaced.
"""

from __future__ import annotations

import ctypes
import json
import math
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from ssmr_codegen import build, layout
from ssmr_codegen.fsutil import (
    HDF5_MAGIC,
    PNG_MAGIC,
    ZIP_MAGIC,
    atomic_write_text,
    is_regular_file,
    replaceable_folder,
)
from ssmr_codegen.options import CommandFilter, Kinematics
from ssmr_codegen.plants import DECLARATIONS as PLANTS
from ssmr_codegen.runtime.analysis import wrap
from ssmr_codegen.runtime.config import Scenario, as_dict
from ssmr_codegen.runtime.engine import Block
from ssmr_codegen.spec import Spec

TOOL = "ssmr-codegen"
KIND = "simulate"
#: 2: HDF5 series instead of NPZ, the marker keys, strict JSON
FORMAT_VERSION = 2
SERIES_CSV = "timeseries.csv"
SERIES_HDF5 = "timeseries.h5"
SUMMARY = "summary.json"
#: the data files a results folder may hold, exactly, each with its first bytes (the figures
#: are :data:`FIGURE_FILES`); timeseries.npz is format 1's
DATA_FILES = {
    SUMMARY: b"",
    SERIES_CSV: b"",
    SERIES_HDF5: HDF5_MAGIC,
    "timeseries.npz": ZIP_MAGIC,
}
BUFFER_ROWS = 16_384
#: rows formatted at once for the CSV (at most 25 bytes a value: about 2.9 MB of text)
CSV_FORMAT_ROWS = 4_096
#: the format of every CSV value (what report/csv_rows.c writes, byte for byte)
CSV_VALUE_FORMAT = "%.10g"

COLUMNS = (
    "t",
    "X",
    "Y",
    "theta",
    "X_ref",
    "Y_ref",
    "theta_ref",
    "v",
    "omega",
    "v_c",
    "omega_c",
    "e_x",
    "e_y",
    "e_theta",
    "e_z1",
    "e_z2",
    "S_1",
    "S_2",
    "tau_left",
    "tau_right",
    "b0_hat1",
    "b0_hat2",
    "b1_hat1",
    "b1_hat2",
    "rho_1",
    "rho_2",
    "V",
    "V_dot",
)
#: sampled mode adds the law's command and what the controller measured (in continuous
#: mode they would only repeat tau and the true state, so they are not written)
SAMPLED_COLUMNS = (
    "tau_cmd_left",
    "tau_cmd_right",
    "X_meas",
    "Y_meas",
    "theta_meas",
    "v_meas",
    "omega_meas",
)
#: the X_ICR estimator's states (kinematics = "icr_estimate") and the command filter's
#: (command_filter = "on"): written only when the option is on (otherwise constant)
ESTIMATOR_COLUMNS = ("X_hat", "Y_hat", "x_icr_hat")
FILTER_COLUMNS = ("v_cf", "omega_cf")
UNITS = {
    "X_hat": "m",
    "Y_hat": "m",
    "x_icr_hat": "m",
    "v_cf": "m/s",
    "omega_cf": "rad/s",
    "t": "s",
    "X": "m",
    "Y": "m",
    "theta": "rad",
    "X_ref": "m",
    "Y_ref": "m",
    "theta_ref": "rad",
    "v": "m/s",
    "omega": "rad/s",
    "v_c": "m/s",
    "omega_c": "rad/s",
    "e_x": "m",
    "e_y": "m",
    "e_theta": "rad",
    "e_z1": "m",
    "e_z2": "rad",
    "S_1": "m/s",
    "S_2": "rad/s",
    "tau_left": "N m",
    "tau_right": "N m",
    "b0_hat1": "",
    "b0_hat2": "",
    "b1_hat1": "",
    "b1_hat2": "",
    "rho_1": "",
    "rho_2": "",
    "V": "",
    "V_dot": "1/s",
    "tau_cmd_left": "N m",
    "tau_cmd_right": "N m",
    "X_meas": "m",
    "Y_meas": "m",
    "theta_meas": "rad",
    "v_meas": "m/s",
    "omega_meas": "rad/s",
}
# a plug-in plant's own rows (plants/), e.g. MuJoCo's tilt, normal forces, slip
UNITS.update({n: u for d in PLANTS.values() for n, u, _ in d.signals})
WRAPPED = ("theta", "theta_ref", "e_theta", "theta_meas")
#: bytes per row, for the size estimate: CSV at %.10g, HDF5 before compression
CSV_BYTES_PER_ROW = 17 * len(COLUMNS)
HDF5_BYTES_PER_ROW = 8 * len(COLUMNS)


def columns(s: Scenario) -> tuple[str, ...]:
    """The columns of a run's series: :data:`COLUMNS`, plus :data:`SAMPLED_COLUMNS` in
    sampled mode (and on a plant that runs the firmware step), plus the plant's own rows."""
    plant = PLANTS[s.plant.model]
    options = Spec.of(s).options
    sampled = options.sampled or plant.sampled
    own = (ESTIMATOR_COLUMNS if options.kinematics is Kinematics.ICR_ESTIMATE else ()) + (
        FILTER_COLUMNS
        if CommandFilter.from_label(s.controller.command_filter) is CommandFilter.ON
        else ()
    )
    return COLUMNS + own + (SAMPLED_COLUMNS if sampled else ()) + plant.signal_names


def table(
    b: Block, V: np.ndarray, V_dot: np.ndarray, names: tuple[str, ...] = COLUMNS
) -> np.ndarray:
    """The rows of a block as an (m, len(names)) array; headings wrapped to (-pi, pi]."""
    cols = []
    for c in names:
        if c == "t":
            col = b.t
        elif c in ("V", "V_dot"):
            col = V if c == "V" else V_dot
        elif c in layout.STATE:
            col = b.state(c)
        else:
            col = b.signal(c)
        cols.append(wrap(col) if c in WRAPPED else col)
    return np.column_stack(cols)


def recorded_rows(s: Scenario) -> int:
    """Rows the series holds: every ``output.every``-th step, and always the last one."""
    n, k = s.n_steps, s.output.every
    return n // k + 1 + (1 if n % k else 0)


def estimate_bytes(s: Scenario) -> dict[str, int]:
    """Upper estimates of the files the series writes, in bytes."""
    rows = recorded_rows(s)
    scale = len(columns(s)) / len(COLUMNS)
    out = {}
    if s.output.series in ("csv", "both"):
        out[SERIES_CSV] = round(rows * CSV_BYTES_PER_ROW * scale)
    if s.output.series in ("hdf5", "both"):
        out[SERIES_HDF5] = round(rows * HDF5_BYTES_PER_ROW * scale)
    return out


class CsvRows:
    """Rows of float64 as CSV lines, each value as Python's ``"%.10g" % x`` writes it,
    formatted in C (report/csv_rows.c, compiled into the library): Python's formatting
    took about 0.4 s of the paper scenario's 1.4 M values."""

    def __init__(self, lib: build.Library, max_rows: int, cols: int) -> None:
        self._fn = lib.c_function("ssmr_csv_rows")
        self._fn.restype = ctypes.c_long
        self._fn.argtypes = [ctypes.c_void_p, ctypes.c_long, ctypes.c_long, ctypes.c_void_p]
        per_value = lib.c_function("ssmr_csv_value_bytes")
        per_value.restype, per_value.argtypes = ctypes.c_long, []
        self.cols = cols
        self._out = np.empty(max(1, max_rows * cols * int(per_value())), dtype=np.uint8)
        self.max_rows = max_rows

    def __call__(self, rows: np.ndarray) -> memoryview:
        """The text of ``rows`` (m, cols), m <= max_rows; valid until the next call."""
        rows = np.ascontiguousarray(rows, dtype=np.float64)
        if rows.ndim != 2 or rows.shape[1] != self.cols or rows.shape[0] > self.max_rows:
            raise ValueError(f"rows must be (<= {self.max_rows}, {self.cols}), got {rows.shape}")
        n = self._fn(rows.ctypes.data, rows.shape[0], self.cols, self._out.ctypes.data)
        return self._out.data[:n]


class SeriesWriter:
    """Streams the recorded rows of a run into timeseries.csv and/or timeseries.h5."""

    def __init__(self, folder: Path, s: Scenario, lib: build.Library | None = None) -> None:
        self.every, self.n = s.output.every, s.n_steps
        self.rows = recorded_rows(s)
        self.written = 0
        self.columns = columns(s)
        self.buffer = np.empty((min(BUFFER_ROWS, self.rows), len(self.columns)))
        self.filled = 0
        self.csv: Any = None
        self.h5: Any = None
        self.datasets: list[Any] = []
        kind = s.output.series
        if kind in ("csv", "both"):
            rows = min(CSV_FORMAT_ROWS, self.rows)
            self.csv_rows = CsvRows(lib or build.load(), rows, len(self.columns))
            self.csv = (folder / SERIES_CSV).open("wb")
            self.csv.write((",".join(self.columns) + "\n").encode("ascii"))
        if kind in ("hdf5", "both"):
            import h5py  # imported here: only runs that write HDF5 pay for it

            # no chunk cache: every write is a whole chunk (BUFFER_ROWS rows), and HDF5's
            # cache otherwise keeps every chunk of a long run in memory (measured: 180 MB for
            # 600 k rows)
            self.h5 = h5py.File(folder / SERIES_HDF5, "w", track_order=True, rdcc_nbytes=0)
            self.h5.attrs.update(
                {
                    "tool": TOOL,
                    "format_version": FORMAT_VERSION,
                    "scenario": s.name,
                    "dt_s": s.simulation.dt,
                    "every": self.every,
                    "columns": ",".join(self.columns),
                }
            )
            chunk = (min(self.rows, BUFFER_ROWS),)
            for c in self.columns:
                ds = self.h5.create_dataset(
                    c,
                    shape=(self.rows,),
                    dtype="f8",
                    chunks=chunk,
                    compression="gzip",
                    compression_opts=1,
                    shuffle=True,
                )
                ds.attrs["units"] = UNITS[c]
                self.datasets.append(ds)

    def write(self, b: Block, V: np.ndarray, V_dot: np.ndarray) -> None:
        if self.csv is None and self.h5 is None:
            return
        k = np.arange(b.k0, b.k0 + b.t.size)
        sel = (k % self.every == 0) | (k == self.n)
        if not sel.any():
            return
        rows = table(b, V, V_dot, self.columns)[sel]
        while rows.shape[0]:
            take = min(rows.shape[0], self.buffer.shape[0] - self.filled)
            self.buffer[self.filled : self.filled + take] = rows[:take]
            self.filled += take
            rows = rows[take:]
            if self.filled == self.buffer.shape[0]:
                self.flush()

    def flush(self) -> None:
        rows = self.buffer[: self.filled]
        if not self.filled:
            return
        if self.csv is not None:
            for i in range(0, self.filled, CSV_FORMAT_ROWS):
                self.csv.write(self.csv_rows(rows[i : i + CSV_FORMAT_ROWS]))
        if self.h5 is not None:
            for i, ds in enumerate(self.datasets):
                ds[self.written : self.written + self.filled] = rows[:, i]
        self.written += self.filled
        self.filled = 0

    def finish(self) -> None:
        """Flush, check that every recorded row was written, and close the files."""
        try:
            self.flush()
            if self.written != self.rows and (self.csv or self.h5):
                raise AssertionError(f"wrote {self.written} of {self.rows} rows")
        finally:
            self.close()

    def close(self) -> None:
        """Close the files as they are (an interrupted run's staging folder is removed)."""
        if self.csv is not None:
            self.csv.close()
        if self.h5 is not None:
            self.h5.close()

    def files(self) -> list[str]:
        return [n for n, on in ((SERIES_CSV, self.csv), (SERIES_HDF5, self.h5)) if on]


def load_timeseries(path: Path | str) -> dict[str, np.ndarray]:
    """The time series of a results folder (or of its timeseries.h5 / .csv) by column name.

    >>> series = load_timeseries("results/paper")   # doctest: +SKIP
    >>> series["X"], series["tau_left"]              # doctest: +SKIP
    """
    p = Path(path)
    if p.is_dir():
        p = p / SERIES_HDF5 if (p / SERIES_HDF5).exists() else p / SERIES_CSV
    if p.suffix == ".h5":
        import h5py

        with h5py.File(p, "r") as f:
            return {name: f[name][:] for name in f}
    data = np.loadtxt(p, delimiter=",", skiprows=1, ndmin=2)
    names = p.open().readline().strip().split(",")
    return {name: data[:, i] for i, name in enumerate(names)}


def tool_versions() -> dict[str, str]:
    names = ("numpy", "matplotlib", "h5py", "sympy", "casadi", "ssmr-codegen")
    out = {}
    for n in names:
        try:
            out[n] = metadata.version(n)
        except metadata.PackageNotFoundError:  # pragma: no cover
            out[n] = "not installed"
    return out


def generated_input_hash(generated: Path = build.GENERATED_DIR) -> str:
    """The input hash the loaded library was generated from (build.Library.provenance)."""
    try:
        return str(build.load(generated, rebuild=False).provenance()["inputs_sha256"])
    except (build.BuildError, OSError, AttributeError, KeyError, ValueError):
        return "unknown"


def strict(value: Any) -> Any:
    """``value`` with every non-finite float replaced by None (JSON has no inf or NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: strict(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [strict(v) for v in value]
    return value


def summary(
    s: Scenario,
    metrics: dict[str, Any],
    lyap: dict[str, Any],
    timings: dict[str, float],
    run: dict[str, Any],
) -> dict[str, Any]:
    return {
        "tool": TOOL,
        "kind": KIND,
        "format_version": FORMAT_VERSION,
        "run": run,
        "scenario": as_dict(s),
        "metrics": metrics,
        "lyapunov": lyap,
        "timings_s": timings,
        "tool_versions": tool_versions(),
        "generated_inputs_sha256": generated_input_hash(),
        "library_sources_sha256": build.source_hash(),
    }


def write_summary(folder: Path, summ: dict[str, Any]) -> None:
    """summary.json, strict JSON (atomically replaced when written again)."""
    atomic_write_text(folder / SUMMARY, json.dumps(strict(summ), indent=2, allow_nan=False) + "\n")


def is_results_folder(folder: Path) -> tuple[bool, str]:
    """Whether ``folder`` may be replaced: empty, or a results folder of this tool holding
    only result files. The reason says what was found otherwise."""

    def ours(m: object) -> bool:
        return isinstance(m, dict) and (
            m.get("tool") == TOOL
            # format 1 had no marker keys; it is recognised by its provenance block
            or (isinstance(m.get("tool_versions"), dict) and TOOL in m["tool_versions"])
        )

    return replaceable_folder(folder, SUMMARY, ours, is_result_file, f"{TOOL} results")


def figure_files() -> frozenset[str]:
    """The names of every figure simulate draws (report/figures.FIGURES)."""
    from ssmr_codegen.report.render import LYAPUNOV, SPLIT

    return frozenset().union(*SPLIT, LYAPUNOV)


def is_result_file(p: Path) -> bool:
    """``p`` is a file simulate writes: one of its exact names, a regular file (not a
    folder, link, FIFO or device) that starts as such a file does (PNG, HDF5, zip)."""
    if p.name in DATA_FILES:
        return is_regular_file(p, DATA_FILES[p.name])
    return p.name in figure_files() and is_regular_file(p, PNG_MAGIC)
