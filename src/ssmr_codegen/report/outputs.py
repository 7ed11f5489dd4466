"""Result files: time series (CSV, NPZ), summary.json, figures; written atomically.

Everything goes into a temporary folder beside the output folder, which then replaces the
old one: an interrupted run leaves either the previous results or none.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from ssmr_codegen import build, layout
from ssmr_codegen.runtime.analysis import wrap
from ssmr_codegen.runtime.config import Scenario, as_dict
from ssmr_codegen.runtime.engine import Result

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


def table(r: Result, V: np.ndarray, V_dot: np.ndarray) -> np.ndarray:
    """The time series as an (N+1, len(COLUMNS)) array; headings wrapped to (-pi, pi]."""
    cols = []
    for c in COLUMNS:
        if c == "t":
            cols.append(r.t)
        elif c in ("V", "V_dot"):
            cols.append(V if c == "V" else V_dot)
        elif c in ("theta", "theta_ref"):
            cols.append(wrap(r.state(c)))
        elif c in layout.STATE:
            cols.append(r.state(c))
        else:
            cols.append(r.signal(c))
    return np.column_stack(cols)


def tool_versions() -> dict[str, str]:
    names = ("numpy", "matplotlib", "sympy", "casadi", "ssmr-codegen")
    out = {}
    for n in names:
        try:
            out[n] = metadata.version(n)
        except metadata.PackageNotFoundError:  # pragma: no cover
            out[n] = "not installed"
    return out


def generated_input_hash(generated: Path = build.GENERATED_DIR) -> str:
    head = (generated / "ssmr_sim.h").read_text()[:2000]
    for line in head.splitlines():
        if "inputs sha256:" in line:
            return line.split("inputs sha256:")[1].strip()
    return "unknown"


def summary(
    s: Scenario, metrics: dict[str, Any], lyap: dict[str, Any], timings: dict[str, float]
) -> dict[str, Any]:
    return {
        "scenario": as_dict(s),
        "metrics": metrics,
        "lyapunov": {k: v for k, v in lyap.items() if not k.startswith("_")},
        "timings_s": timings,
        "tool_versions": tool_versions(),
        "generated_inputs_sha256": generated_input_hash(),
        "library_sources_sha256": build.source_hash(),
    }


def write_results(
    out: Path,
    s: Scenario,
    r: Result,
    lyap: dict[str, Any],
    summ: dict[str, Any],
    figures: Callable[[Path], list[Path]] | None,
) -> list[Path]:
    """Write all result files into ``out`` atomically (folder swap); returns their paths."""
    out = out.resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    V, V_dot = lyap["_series"]["V"], lyap["_series"]["V_dot"]
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        data = table(r, V, V_dot)
        arrays: dict[str, Any] = {c: data[:, i] for i, c in enumerate(COLUMNS)}
        np.savez(tmp / "timeseries.npz", allow_pickle=False, **arrays)
        np.savetxt(
            tmp / "timeseries.csv",
            data,
            delimiter=",",
            header=",".join(COLUMNS),
            comments="",
            fmt="%.10g",
        )
        (tmp / "summary.json").write_text(json.dumps(summ, indent=2) + "\n")
        if figures is not None:
            figures(tmp)
        old = out.with_name(f".{out.name}.old")
        if old.exists():
            shutil.rmtree(old)
        if out.exists():
            out.rename(old)
        tmp.rename(out)
        shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return sorted(out.iterdir())


def rewrite_summary(out: Path, summ: dict[str, Any]) -> None:
    """Replace summary.json (atomically) once the total run time is known."""
    from ssmr_codegen.fsutil import atomic_write_text

    atomic_write_text(out / "summary.json", json.dumps(summ, indent=2) + "\n")
