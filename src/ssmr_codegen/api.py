"""The library API: load a scenario, simulate it, compare laws, run a Monte Carlo study.

>>> import ssmr_codegen as ssmr
>>> spec = ssmr.load("paper", set={"gains.k_x": 2.0})
>>> res = ssmr.simulate(spec)
>>> res.metrics["final_position_error_m"], res.series["X"], res.plot()
>>> cmp = ssmr.compare("paper", controllers=["ntsmc", "smc"])
>>> cmp.row("smc")["peak_torque"]
>>> study = ssmr.montecarlo("paper_mc", n=200, workers=0)
>>> study.summary["share_meeting_criterion"], study.worst_run.index

Everything here runs the compiled generated code (compiled once, on first use) through the
same runtime as ``ssmr simulate``: the metrics and the Lyapunov check are the numbers that
command writes to ``summary.json``. Errors are the typed exceptions of this module, each with
a one-line message naming the input at fault.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ssmr_codegen import build, cli, comparison, layout, studies
from ssmr_codegen.comparison import Comparison
from ssmr_codegen.comparison import Row as ComparisonRow
from ssmr_codegen.controllers import DEFAULT
from ssmr_codegen.runtime import analysis, config, engine
from ssmr_codegen.runtime.loading import toml_literal
from ssmr_codegen.spec import Spec
from ssmr_codegen.studies import StudyResult, WorstRun

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "ArgumentError",
    "BuildError",
    "Comparison",
    "ComparisonRow",
    "ConfigError",
    "Lyapunov",
    "Result",
    "Series",
    "SimulationFaultError",
    "Spec",
    "SsmrError",
    "StudyResult",
    "WorstRun",
    "compare",
    "load",
    "montecarlo",
    "scenarios",
    "simulate",
]


#: the value types ``load(set=...)`` accepts (lists for vector keys such as ``gains.k``)
OverrideValue = float | int | bool | str | Sequence[float]


class SsmrError(Exception):
    """Base class of every error this API raises."""


class ConfigError(SsmrError, config.ConfigError):
    """A scenario, or an override of it, is not valid (the message names file, key, value
    and what is allowed). Also a :class:`ssmr_codegen.runtime.config.ConfigError`."""


class ArgumentError(SsmrError, ValueError):
    """An argument of an API call is not valid (an unknown law, ``n < 1``, ...); the
    message names it and what is allowed."""


class BuildError(SsmrError):
    """The compiled library is missing and cannot be built (no C compiler, say)."""


class SimulationFaultError(SsmrError):
    """The closed loop left its sane range or stopped being finite.

    Parameters
    ----------
    message : str
        One line: when, which signal, its value and the bound it crossed.
    t, signal, value, at_start
        Stored as the attributes below.

    Attributes
    ----------
    t : float
        Time of the first faulty step, s.
    signal : str
        The state or signal that went out of range.
    value : float
        Its value there (in its unit, see :attr:`Series.units`).
    at_start : bool
        True if the loop is not finite at the very first step (the inputs are outside
        what the model can evaluate).
    """

    def __init__(self, message: str, t: float, signal: str, value: float, at_start: bool):
        super().__init__(message)
        self.t, self.signal, self.value, self.at_start = t, signal, value, at_start


def scenarios() -> list[str]:
    """The names of the shipped scenarios, e.g. ``["corrected", "paper", ...]``.

    Returns
    -------
    list of str
        Names that :func:`load` accepts.
    """
    return config.shipped_scenarios()


def _toml_value(key: str, value: OverrideValue) -> str:
    try:
        # a word (sign, tanh) or an expression of t becomes a TOML string
        return toml_literal(list(value) if isinstance(value, Sequence) and not isinstance(
            value, str) else value)  # fmt: skip
    except TypeError:
        raise ConfigError(
            "set", key, value, "a number, a bool, a string or a list of numbers"
        ) from None


def load(
    scenario: str = "paper",
    set: Mapping[str, OverrideValue] | Sequence[str] | None = None,
) -> Spec:
    """Load and validate a scenario.

    Parameters
    ----------
    scenario : str, default "paper"
        A shipped scenario name (see :func:`scenarios`) or the path of a TOML file.
    set : mapping or sequence of str, optional
        Overrides, as ``{"section.key": value}`` (e.g. ``{"gains.k_x": 2.0,
        "simulation.T": 10.0}``) or as the ``"section.key=value"`` strings of
        ``--set``. Values are in the units of the scenario file (SI: m, s, rad, N m).

    Returns
    -------
    Spec
        The validated scenario made consistent once (its law, options as enum members,
        tracked point, control period, packed vectors; the file's data in ``.scenario``),
        ready for :func:`simulate`.

    Raises
    ------
    ConfigError
        The file, a key or a value is invalid; the message names which and what is
        allowed. Nothing is simulated.
    """
    overrides = _overrides(set)
    with _typed_errors():
        return Spec.of(config.load(scenario, overrides))


def _overrides(set: Mapping[str, OverrideValue] | Sequence[str] | None) -> list[str]:
    """``load(set=...)`` as ``--set`` strings."""
    if set is None:
        return []
    if isinstance(set, Mapping):
        return [f"{k}={_toml_value(k, v)}" for k, v in set.items()]
    if isinstance(set, str):
        return [set]
    return list(set)


@contextmanager
def _typed_errors() -> Iterator[None]:
    """The layers' one-line errors as this module's typed exceptions."""
    try:
        yield
    except SsmrError:
        raise
    except config.ConfigError as exc:
        raise ConfigError(exc.file, exc.key, exc.value, exc.allowed) from None
    except cli.RefusedError as exc:
        raise ArgumentError(str(exc)) from None
    except engine.SimulationFaultError as exc:
        raise SimulationFaultError(str(exc), exc.t, exc.signal, exc.value, exc.at_start) from None


@dataclass(frozen=True)
class Lyapunov:
    """The Lyapunov check of the paper's function V (32) along a run.

    Attributes
    ----------
    V : numpy.ndarray, shape (N+1,)
        V(t_k) of (32), dimensionless (m^2/s^2 scale of the surfaces S).
    V_dot : numpy.ndarray, shape (N+1,)
        dV/dt along the run, 1/s times the unit of V.
    share_nonincreasing : float
        Share of samples with V_dot <= 0, in [0, 1]; 1.0 means V never rose.
    b0, b1 : numpy.ndarray, shape (2,)
        The uncertainty bounds (22) fitted to the run.
    reaching_time_observed_s : float or None
        When both surfaces were reached for good, s (None: never).
    summary : dict
        Every figure of the check, as written to ``summary.json`` (``lyapunov``).
    """

    V: np.ndarray
    V_dot: np.ndarray
    share_nonincreasing: float
    b0: np.ndarray
    b1: np.ndarray
    reaching_time_observed_s: float | None
    summary: dict[str, Any]

    @property
    def holds(self) -> bool:
        """The toolkit's one Lyapunov verdict (``summary.json`` ``lyapunov.verdict``, whose
        ``statement`` and ``assumption`` say on what it rests): in continuous mode, V_dot <= 0
        at every sample and the recorded V never rises; in sampled mode, V never rises."""
        return bool(self.summary["verdict"]["holds"])


class Series(Mapping[str, np.ndarray]):
    """The time series of a run by name, each an array of shape (N+1,) at t_k = k dt.

    Keys: ``"t"`` (s); the states (``X``, ``Y``, ``theta``, ``v``, ``omega``, the
    reference ``X_ref`` ..., the adaptive estimates ``b0_hat1`` ...); the signals
    (``tau_left``, ``tau_right``, ``S_1``, ``e_x`` ...); the exogenous inputs (``mu_x``,
    ``x_icr``, ``tau_d1`` ...); ``V`` and ``V_dot`` when the Lyapunov check ran; in
    sampled mode also the measured and commanded values (``X_meas``, ``tau_cmd_left`` ...).
    :attr:`units` gives each key's unit.

    Parameters
    ----------
    run : ssmr_codegen.runtime.engine.Result
        The run kept in memory (its arrays are shared, not copied).
    lyapunov : Lyapunov or None
        The check whose V and V_dot join the series, if it ran.
    """

    def __init__(self, run: engine.Result, lyapunov: Lyapunov | None) -> None:
        self._run = run
        self._extra: dict[str, np.ndarray] = {"t": run.t}
        if lyapunov is not None:
            self._extra |= {"V": lyapunov.V, "V_dot": lyapunov.V_dot}
        names: list[str] = ["t", *layout.STATE, *layout.SIGNALS, *layout.EXOGENOUS]
        if run.z is not None:
            names += list(engine.EXTRA)
        if lyapunov is not None:
            names += ["V", "V_dot"]
        self._names = tuple(names)

    def __getitem__(self, name: str) -> np.ndarray:
        if name in self._extra:
            return self._extra[name]
        if name in layout.STATE:
            return self._run.state(name)
        if name in layout.EXOGENOUS:
            return self._run.exogenous(name)
        if name in self._names:
            return self._run.signal(name)
        raise KeyError(f"no series {name!r}: one of {', '.join(self._names)}")

    def __iter__(self) -> Iterator[str]:
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)

    @property
    def units(self) -> dict[str, str]:
        """The unit of every key (SI; "" for dimensionless)."""
        out = {"t": "s", "V": "", "V_dot": "1/s"}
        for block in (layout.STATE_BLOCK, layout.SIGNALS_BLOCK, layout.EXOGENOUS_BLOCK):
            out |= {e.name: e.unit for e in block.entries}
        return {k: out.get(k, "") for k in self._names}


@dataclass(frozen=True)
class Result:
    """One simulated run: metrics, the Lyapunov check, the series and where they came from.

    Attributes
    ----------
    spec : Spec
        The scenario that ran.
    metrics : dict
        Tracking and effort metrics, SI units in the key names (e.g.
        ``final_position_error_m``, ``max_abs_torque_Nm``, ``reaching_time_s``), the same
        as ``summary.json`` ``metrics``.
    lyapunov : Lyapunov or None
        The Lyapunov check (None when ``simulate(..., lyapunov=False)``).
    series : Series
        Every time series by name, each of shape (N+1,).
    provenance : dict
        Package version, the input hash and tool versions of the generated code, the
        scenario source and the variant of the compiled loop that ran.
    """

    spec: Spec
    metrics: dict[str, Any]
    lyapunov: Lyapunov | None
    series: Series
    provenance: dict[str, Any] = field(default_factory=dict)

    def plot(
        self, names: Sequence[str] = ("path", "e_x", "e_y", "tau_left", "tau_right")
    ) -> Figure:
        """Draw the run with matplotlib: the path in the plane, then each named series.

        Parameters
        ----------
        names : sequence of str, default ("path", "e_x", "e_y", "tau_left", "tau_right")
            ``"path"`` draws Y against X with the reference; any other name is a key of
            :attr:`series`, drawn against t.

        Returns
        -------
        matplotlib.figure.Figure
            The figure (one panel per name); show it, or save it with ``savefig``.
        """
        from matplotlib.figure import Figure

        fig = Figure(figsize=(6.4, 2.4 * len(names)), layout="constrained")
        axes = fig.subplots(len(names), 1, squeeze=False)[:, 0]
        s, units = self.series, self.series.units
        for ax, name in zip(axes, names, strict=True):
            if name == "path":
                ax.plot(s["X_ref"], s["Y_ref"], "--", label="reference")
                ax.plot(s["X"], s["Y"], label="robot")
                ax.set(xlabel="X [m]", ylabel="Y [m]", aspect="equal")
                ax.legend()
                continue
            ax.plot(s["t"], s[name])
            unit = units.get(name, "")
            ax.set(xlabel="t [s]", ylabel=f"{name} [{unit}]" if unit else name)
        fig.suptitle(f"{self.spec.name}: {self.spec.law.name}")
        return fig


def _library() -> build.Library:
    try:
        return build.load()
    except (build.BuildError, OSError) as exc:
        raise BuildError(str(exc).splitlines()[0]) from None


def simulate(spec: Spec | config.Scenario, *, lyapunov: bool = True) -> Result:
    """Run a scenario with the compiled closed loop and check it.

    Parameters
    ----------
    spec : Spec
        A scenario from :func:`load` (a loaded ``config.Scenario`` is accepted too).
    lyapunov : bool, default True
        Also evaluate V (32) and V_dot along the run and the reaching-time bound (48);
        False skips that second pass (about half the time).

    Returns
    -------
    Result
        Metrics, the Lyapunov check, the series (each (N+1,), N = T / dt) and provenance.
        The whole run is kept in memory: 8 * 45 * (N+1) bytes, about 18 MB for the 50 s
        paper run; for hour-long runs use ``ssmr simulate``, which streams to disk.

    Raises
    ------
    BuildError
        The compiled library is missing and cannot be built.
    SimulationFaultError
        The run diverged (the fault's ``t``, ``signal`` and ``value`` say where).
    """
    if not isinstance(spec, Spec):
        spec = Spec.of(spec)
    s = spec.scenario
    lib = _library()
    try:
        run = engine.simulate(s, lib)
    except engine.SimulationFaultError as exc:
        raise SimulationFaultError(str(exc), exc.t, exc.signal, exc.value, exc.at_start) from None
    metrics = analysis.metrics(s, run)
    check = None
    if lyapunov:
        c = analysis.lyapunov_check(s, run, lib)
        b = c.summary["bounds"]
        check = Lyapunov(
            V=c.V,
            V_dot=c.V_dot,
            share_nonincreasing=float(c.summary["share_V_dot_nonpositive"]),
            b0=np.asarray(b["b0"], dtype=float),
            b1=np.asarray(b["b1"], dtype=float),
            reaching_time_observed_s=c.summary["reaching_time_observed_s"],
            summary=c.summary,
        )
    generated = lib.provenance()
    provenance = {
        "ssmr_codegen": metadata.version("ssmr-codegen"),
        "generated_inputs_sha256": generated["inputs_sha256"],
        "tools": generated["tools"],
        "scenario": spec.name,
        "source": s.source,
        "controller": spec.law.name,
        "control": spec.options.control.label,
    }
    return Result(spec, metrics, check, Series(run, check), provenance)


def compare(
    scenario: str = "paper",
    controllers: Sequence[str] | None = None,
    set: Mapping[str, OverrideValue] | Sequence[str] | None = None,
    *,
    folder: str | Path | None = None,
    plots: bool = False,
) -> Comparison:
    """Run one scenario under several control laws: one row of metrics per law.

    Each law runs as ``ssmr simulate`` runs it (the same metrics as its ``summary.json``);
    ``ssmr compare`` writes these rows as its tables.

    Parameters
    ----------
    scenario : str, default "paper"
        A shipped scenario name or the path of a TOML file.
    controllers : sequence of str, optional
        The laws and presets to compare (``"ntsmc"``, ``"smc"``, ``"ntsmc_corrected"``,
        ...; see :data:`ssmr_codegen.comparison.controller_presets`). None: every one; a law
        the scenario cannot run then gets a row saying why (``diverged`` None).
    set : mapping or sequence of str, optional
        Overrides for every law, as for :func:`load`.
    folder : path, optional
        Also write each law's full results folder (``folder/<law>``, as ``ssmr simulate``
        writes it); the folder must be new or empty.
    plots : bool, default False
        With ``folder``: each law's figures too.

    Returns
    -------
    Comparison
        ``rows`` (one :class:`ComparisonRow` per law, in the table's order: position errors
        in m, torques in N m, ``reaching_time`` in s, ``diverged``, ``fault``),
        ``row(name)``, the scenario and the wall time.

    Raises
    ------
    ConfigError
        The scenario, an override, or a named law's settings on it are invalid.
    ArgumentError
        An unknown law.
    SimulationFaultError
        A law's loop is not finite at its first step (a law that diverges later gets a row).
    BuildError
        The compiled library is missing and cannot be built.
    """
    out = None if folder is None else Path(folder).expanduser()
    if out is not None and out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ArgumentError(f"folder {out}: exists and is not an empty folder; name a new one")
    with _typed_errors():
        p = comparison.plan(scenario, controllers, _overrides(set), flag="controllers")
        lib = _library()
        renderer = None
        if plots and out is not None:
            from ssmr_codegen.report.render import Renderer

            renderer = Renderer()
        try:
            return comparison.run(p, lib, folder=out, renderer=renderer)
        finally:
            if renderer is not None:
                renderer.close()


def montecarlo(
    scenario: str = "paper_mc",
    *,
    n: int = 1000,
    seed: int = 1,
    controllers: Sequence[str] = (DEFAULT,),
    set: Mapping[str, OverrideValue] | Sequence[str] | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    batch_size: int | None = None,
    keep_by: str = "final_position_error_m",
    worst: int = 1,
) -> StudyResult:
    """A Monte Carlo robustness study: ``n`` samples of the scenario's [montecarlo]
    parameters, each run under every controller, summarised.

    Run i draws its parameters with a seed made of (``seed``, i) alone: the result does not
    depend on the number of workers. ``ssmr montecarlo`` runs the same study and also
    writes it to a folder (resumable, with figures).

    Parameters
    ----------
    scenario : str, default "paper_mc"
        A scenario with a [montecarlo] section (shipped name or TOML path).
    n : int, default 1000
        Samples (runs per controller).
    seed : int, default 1
        The study seed.
    controllers : sequence of str, default ("ntsmc",)
        Laws to run on every sample (those of :func:`compare`).
    set : mapping or sequence of str, optional
        Overrides, as for :func:`load`.
    workers : int, optional
        Local Dask worker processes (None: one per core; 0: in this process).
    scheduler : str, optional
        The address of an existing Dask scheduler (its workers need this package).
    batch_size : int, optional
        Runs per task at most.
    keep_by : str, default "final_position_error_m"
        The metric that ranks the worst runs (larger is worse; diverged runs are worst).
    worst : int, default 1
        How many worst runs per controller to return.

    Returns
    -------
    StudyResult
        ``rows`` (one dict per run: index, controller, the drawn parameters, the metrics in
        SI units, ``diverged``), ``summary`` and ``by_controller`` (quantiles, the share
        meeting the criterion, rank correlations), ``worst_run`` / ``worst`` (each a
        :class:`WorstRun` whose ``spec`` re-runs it with :func:`simulate`), ``info``.

    Raises
    ------
    ConfigError
        The scenario, its [montecarlo] section or an override is invalid.
    ArgumentError
        A bad argument (``n < 1``, an unknown law, ``keep_by`` not a metric).
    BuildError
        The compiled library is missing and cannot be built.
    """
    with _typed_errors():
        flags = {"n": "n", "seed": "seed", "controllers": "controllers"}
        chosen = studies.settings(scenario, _overrides(set), n, seed, controllers, flags)
        studies.check_keep_by(keep_by, "keep_by")
        if worst < 1:
            raise ArgumentError(f"worst {worst}: must be >= 1")
        if workers is not None and workers < 0:
            raise ArgumentError(f"workers {workers}: must be >= 0")
        if batch_size is not None and batch_size < 1:
            raise ArgumentError(f"batch_size {batch_size}: must be >= 1")
        plan = studies.plan(chosen)
        lib = _library()
        client = studies.connect(scheduler) if scheduler else None
        done: dict[studies.Run, dict[str, Any]] = {}

        def got(res: Any) -> None:
            for r in res.rows:
                done[(r["index"], r["controller"])] = r

        with studies.Runner(
            plan, lib, workers=workers, scheduler=scheduler, client=client, batch_size=batch_size
        ) as engine_:
            info = engine_.run(plan.runs(), got)
        rows = [done[r] for r in plan.runs()]
        return studies.result(plan, rows, keep_by, worst, info)
