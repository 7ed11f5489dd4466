"""Several control laws on one scenario, one row each: the comparison as Python objects.

Each law runs as ``ssmr simulate`` would run it (:func:`ssmr_codegen.runner.write_results`:
the same metrics, the same results folder when one is asked for). A law that diverges gets
a row that says so; a law the scenario cannot run (its options refuse it) gets a row saying
why when every law was asked for, and is a bad input when it was named. The compare command
writes these rows as comparison.md, .csv and .json; :func:`ssmr_codegen.api.compare`
returns them.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ssmr_codegen import build, cli
from ssmr_codegen.controllers import DEFAULT
from ssmr_codegen.report import render
from ssmr_codegen.runner import write_results
from ssmr_codegen.runtime import config, engine
from ssmr_codegen.runtime.config import one_line
from ssmr_codegen.runtime.presets import NAMES as CONTROLLER_NAMES
from ssmr_codegen.runtime.presets import has_surface, law_of, overrides
from ssmr_codegen.spec import Spec

#: every law compares on the series of both files (the overlays read timeseries.h5)
SERIES = 'output.series="both"'


def controller_presets() -> dict[str, list[str]]:
    """Controller name -> the --set overrides that select it on any scenario: every law with
    its declared, tuned default gains, and each law's presets (``ntsmc_corrected``: the
    [controller] options of the shipped corrected.toml, so the two stay in step)."""
    # the table's order: the baselines first, then the default law and its presets
    order = sorted(CONTROLLER_NAMES, key=lambda n: law_of(n) == DEFAULT)
    return {name: overrides(name) for name in order}


#: controllers whose recorded S is the velocity error e_z_dot, not a sliding surface
WITHOUT_SURFACE = frozenset(n for n in CONTROLLER_NAMES if not has_surface(n))

#: (column, unit, how it is read from a summary.json's metrics)
COLUMNS = (
    ("controller", "", None),
    ("diverged", "", None),
    ("tracked_point", "", "tracked_point"),
    ("rms_position_error", "m", "position_error_rms_after_transient_m"),
    ("max_position_error", "m", "position_error_max_after_transient_m"),
    ("final_position_error", "m", "final_position_error_m"),
    ("iae", "m s", "iae_m_s"),
    ("ise", "m^2 s", "ise_m2_s"),
    ("itae", "m s^2", "itae_m_s2"),
    ("final_heading_error", "rad", "final_heading_error_rad"),
    ("rms_heading_error", "rad", "heading_error_rms_after_transient_rad"),
    ("peak_torque", "N m", "max_abs_torque_Nm"),
    ("rms_torque", "N m", "torque_rms_after_transient_Nm"),
    ("control_energy", "N^2 m^2 s", "control_energy_N2m2s"),
    ("chattering_tv_per_t", "N m/s", None),
    ("reaching_time", "s", None),
    ("fault", "", None),
)


def row_from(name: str, summary: dict[str, Any] | None, fault: str) -> dict[str, Any]:
    """One row of the comparison from a controller's summary.json (None if it diverged)."""
    row: dict[str, Any] = {"controller": name, "diverged": summary is None, "fault": fault}
    if summary is None:
        return row
    m = summary["metrics"]
    for col, _, key in COLUMNS:
        if key is not None:
            row[col] = m[key]
    row["chattering_tv_per_t"] = sum(m["chattering_index_Nm_per_s"]) / 2
    reach = m["reaching_time_s"]
    # a law without a sliding surface records its velocity error as S: no reaching time
    surface = name not in WITHOUT_SURFACE
    row["reaching_time"] = None if not surface or any(x is None for x in reach) else max(reach)
    return row


@dataclass(frozen=True)
class Row(Mapping[str, Any]):
    """One law's row: the columns of :data:`COLUMNS` by name (``row["peak_torque"]``, N m).

    controller : the law (or preset) name.
    diverged : True if the run diverged, None if the scenario cannot run this law.
    fault : why it diverged or cannot run ("" otherwise).
    summary : its summary.json (metrics, Lyapunov check, run), None if it did not finish.
    folder : its results folder, when the comparison wrote one.
    """

    controller: str
    diverged: bool | None
    fault: str
    columns: Mapping[str, Any]
    summary: dict[str, Any] | None = None
    folder: Path | None = None

    def __getitem__(self, column: str) -> Any:
        return self.columns[column]

    def __iter__(self) -> Iterator[str]:
        return iter(self.columns)

    def __len__(self) -> int:
        return len(self.columns)

    def as_dict(self) -> dict[str, Any]:
        """The row as comparison.json records it."""
        return dict(self.columns)


@dataclass(frozen=True, eq=False)
class Comparison:
    """The laws of a comparison on one scenario, a row each, in the table's order.

    scenario : the scenario with the caller's overrides (each law's adds its own preset).
    controllers : the laws compared. overrides : the caller's ``--set`` strings.
    rows : one :class:`Row` per law. seconds : wall time of the runs.
    """

    scenario: config.Scenario
    controllers: tuple[str, ...]
    overrides: tuple[str, ...]
    rows: tuple[Row, ...]
    seconds: float = 0.0
    notes: tuple[str, ...] = field(default=())

    @property
    def spec(self) -> Spec:
        return Spec.of(self.scenario)

    def row(self, controller: str) -> Row:
        """The row of ``controller`` (KeyError if it was not compared)."""
        for r in self.rows:
            if r.controller == controller:
                return r
        raise KeyError(f"{controller!r} was not compared: one of {', '.join(self.controllers)}")


@dataclass(frozen=True, eq=False)
class Plan:
    """A comparison checked before anything runs: the scenario, the laws, the presets, and
    the laws the scenario cannot run (with why, when every law was asked for); ``source`` is
    the scenario name or file as given."""

    source: str
    scenario: config.Scenario
    controllers: tuple[str, ...]
    overrides: tuple[str, ...]
    presets: dict[str, list[str]]
    skipped: dict[str, str]


def plan(
    config_name: str,
    controllers: Sequence[str] | None = None,
    overrides: Sequence[str] = (),
    flag: str = "--controllers",
) -> Plan:
    """Check a comparison: ``controllers`` None is every law (one the scenario cannot run
    gets a row saying why); named laws must all run (ConfigError / RefusedError)."""
    presets = controller_presets()
    every = controllers is None
    names = list(presets) if controllers is None else list(controllers)
    for n in names:
        if n not in presets:
            raise cli.RefusedError(f"{flag} {n}: unknown; available: {', '.join(presets)}, all")
    scenario = config.load(config_name, list(overrides))
    # every controller's scenario must be valid before anything runs; with all of them, a
    # controller the scenario cannot run gets a row saying why instead
    skipped: dict[str, str] = {}
    for n in names:
        try:
            config.load(config_name, [*presets[n], *overrides])
        except config.ConfigError as exc:
            if not every:
                raise
            # the error without its file: "key = value: what is allowed"
            skipped[n] = f"not applicable: {str(exc)[len(exc.file) + 2 :]}"
    return Plan(config_name, scenario, tuple(names), tuple(overrides), presets, skipped)


def run(
    p: Plan,
    lib: build.Library,
    *,
    folder: Path | None = None,
    renderer: render.Renderer | None = None,
    on_row: Callable[[Row], None] | None = None,
) -> Comparison:
    """Run every law of ``p``; with ``folder``, each writes its results folder there
    (``folder / law``, as simulate writes it; figures with ``renderer``).

    Raises
    ------
    ssmr_codegen.runtime.engine.SimulationFaultError
        A law's loop is not finite at its first step (``at_start``): the inputs are outside
        what the model can evaluate, a bad input rather than a divergence.
    """
    rows: list[Row] = []
    t0 = time.perf_counter()
    for n in p.controllers:
        cli.raise_if_terminated()
        if n in p.skipped:
            row = Row(n, None, p.skipped[n], row_from(n, None, p.skipped[n]) | {"diverged": None})
        else:
            row = _run_one(p, n, lib, folder, renderer)
        rows.append(row)
        if on_row is not None:
            on_row(row)
    return Comparison(p.scenario, p.controllers, p.overrides, tuple(rows), time.perf_counter() - t0)


def _run_one(
    p: Plan, name: str, lib: build.Library, folder: Path | None, renderer: render.Renderer | None
) -> Row:
    # in a folder, both series files (the overlays read timeseries.h5); for the numbers
    # alone, the scenario's own [output] into a temporary folder
    sets = [*p.presets[name], *p.overrides, *([SERIES] if folder is not None else [])]
    with tempfile.TemporaryDirectory(prefix="ssmr-compare-") as tmp:
        s = config.load(p.source, sets)
        out = (folder if folder is not None else Path(tmp)) / name
        try:
            done = write_results(s, out, lib, overrides=sets, renderer=renderer)
        except engine.SimulationFaultError as exc:
            if exc.at_start:
                raise
            _remove(out)
            fault = one_line(f"{exc}; no results were written")
            return Row(name, True, fault, row_from(name, None, fault))
        return Row(
            name,
            False,
            "",
            row_from(name, done.summary, ""),
            done.summary,
            out if folder is not None else None,
        )


def _remove(path: Path) -> None:
    import shutil

    shutil.rmtree(path, ignore_errors=True)
