"""Per-law outputs: a law gets the figures and summary sections its declaration supports, and
plots of several controllers keep every one of them visible."""

from __future__ import annotations

import importlib
import io
import json
from pathlib import Path

import h5py
import numpy as np
import pytest
from matplotlib import image

from ssmr_codegen.controllers import DECLARATIONS
from ssmr_codegen.report import study
from ssmr_codegen.report.styles import law_styles
from ssmr_codegen.runtime import config
from ssmr_codegen.simulate import main as simulate

compare = importlib.import_module("ssmr_codegen.compare")  # the package's compare is the API's

SHORT = ["--set", "simulation.T=2"]


@pytest.mark.parametrize("law", ["ntsmc", "smc", "kanayama_pi", "computed_torque"])
def test_a_law_gets_only_the_figures_and_sections_its_declaration_has(
    law: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    decl = DECLARATIONS[law]
    out = tmp_path / law
    assert simulate(["--out", str(out), *SHORT, "--set", f'controller.type="{law}"']) == 0
    printed = capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    # the sliding-surface figure and the reaching time: only a law with a surface
    assert (out / "fig8_sliding_surface.png").exists() is decl.surface
    assert ("reaching time |S_i| < tol" in printed) is decl.surface
    reach = summary["metrics"]["reaching_time_s"]
    if not decl.surface:  # its recorded S is the velocity error: no reaching time
        assert reach == [None, None]
    # the Lyapunov figure, section and series: only a law with a Lyapunov function
    has = bool(decl.lyapunov)
    assert (out / "lyapunov.png").exists() is has
    assert ("Lyapunov (32)" in printed) is has
    assert (summary["lyapunov"] is not None) is has
    with h5py.File(out / "timeseries.h5") as f:
        assert bool(np.isfinite(f["V"][:]).all()) is has
        assert bool(np.isnan(f["V_dot"][:]).all()) is not has
    if not has:
        assert f"{law} declares no Lyapunov function" in printed
    # the figures every law gets
    for name in ("fig3_velocity.png", "fig5_pose.png", "fig6_path.png", "fig7_torque.png"):
        assert (out / name).exists()


#: matplotlib's first two cycle colours (C0, C1), RGB in [0, 1]
C0, C1 = np.array([31, 119, 180]) / 255, np.array([255, 127, 14]) / 255


def _pixels(png: bytes, rgb: np.ndarray) -> int:
    """Pixels of ``png`` within 0.08 of the colour ``rgb`` in every channel."""
    img = image.imread(io.BytesIO(png), format="png")[..., :3]
    return int((np.abs(img - rgb) < 0.08).all(axis=-1).sum())


def test_identical_curves_of_two_controllers_both_show_in_the_study_figures() -> None:
    """Two controllers with the same metrics in every run: the one drawn first (C0) used to
    be covered exactly by the second (C1) and to show only in the legends."""
    rng = np.random.default_rng(0)
    rows = []
    for i in range(200):
        values = {m: float(rng.lognormal()) for m in study.MAIN_METRICS}
        for c in ("ntsmc", "kanayama_pi"):
            rows.append({"index": i, "controller": c, "diverged": False, **values})
    by = {c: {"diverged": 0} for c in ("ntsmc", "kanayama_pi")}
    for kind in ("ecdf", "histogram"):
        png = study.figure_png(kind, rows, by, ())
        assert png is not None
        first, second = _pixels(png, C0), _pixels(png, C1)
        assert second > 500, kind
        assert first > 0.3 * second, (kind, first, second)


def test_identical_curves_of_two_controllers_both_show_in_the_comparison(tmp_path: Path) -> None:
    n = 4000
    t = np.linspace(0.0, 10.0, n)
    cols = {
        "t": t, "e_x": 0.5 * np.exp(-t), "e_y": 0.1 * np.exp(-t), "tau_left": 50 * np.sin(t),
        "tau_right": 50 * np.cos(t), "X": np.cos(t), "Y": np.sin(t), "X_ref": np.cos(t),
        "Y_ref": np.sin(t),
    }  # fmt: skip
    names = ["ntsmc", "kanayama_pi"]
    for name in names:
        (tmp_path / name).mkdir()
        with h5py.File(tmp_path / name / "timeseries.h5", "w") as f:
            for k, v in cols.items():
                f[k] = v
    compare.write_overlays(tmp_path, names, config.load("paper"))
    for fig in ("position_error.png", "torque.png"):
        png = (tmp_path / fig).read_bytes()
        first, second = _pixels(png, C0), _pixels(png, C1)
        assert second > 150, fig
        assert first > 0.3 * second, (fig, first, second)


def test_every_controller_has_its_own_dash_and_marker_and_later_ones_are_narrower() -> None:
    names = ["kanayama_pi", "computed_torque", "smc", "wheel_pi", "ntsmc", "ntsmc_corrected"]
    st = law_styles(names)
    assert len({(s["linestyle"], s["marker"]) for s in st.values()}) == len(names)
    assert len({s["color"] for s in st.values()}) == len(names)
    widths = [st[n]["lw"] for n in names]
    orders = [st[n]["zorder"] for n in names]
    assert widths == sorted(widths, reverse=True) and len(set(widths)) == len(names)
    assert orders == sorted(orders) and len(set(orders)) == len(names)


def test_a_run_on_the_slip_plant_draws_its_contact_figure(tmp_path: Path) -> None:
    """The slip plant records loads and X_ICR but no tilt (planar): its figures are drawn
    from what it records (the contact figure used to assume MuJoCo's tilt rows)."""
    out = tmp_path / "slip"
    sets = ["--set", 'plant.model="slip"', "--set", "simulation.T=1"]
    assert simulate(["--out", str(out), *sets]) == 0
    assert (out / "fig11_contact.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "fig7_torque.png").exists() and (out / "lyapunov.png").exists()
