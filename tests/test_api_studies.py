"""compare() and montecarlo() of the library API: typed Python objects, the same numbers as
the commands' files, typed errors, and the package top's names."""

from __future__ import annotations

import importlib
import json
from pathlib import Path

import pytest

import ssmr_codegen as ssmr
from ssmr_codegen.report.outputs import strict

compare_cmd = importlib.import_module("ssmr_codegen.compare")
montecarlo_cmd = importlib.import_module("ssmr_codegen.montecarlo")

SHORT = {"simulation.T": 2.0}


def test_compare_returns_a_row_per_law_equal_to_the_command(tmp_path: Path) -> None:
    cmp = ssmr.compare("paper", controllers=["smc", "ntsmc"], set=SHORT)
    assert isinstance(cmp, ssmr.Comparison)
    assert cmp.controllers == ("smc", "ntsmc") and [r.controller for r in cmp.rows] == [
        "smc",
        "ntsmc",
    ]
    row = cmp.row("ntsmc")
    assert isinstance(row, ssmr.ComparisonRow) and row.diverged is False and row.fault == ""
    assert row["peak_torque"] > 0 and row.summary is not None and row.folder is None
    assert row["reaching_time"] is not None and cmp.row("smc")["reaching_time"] is not None
    out = tmp_path / "cmp"
    args = ["--config", "paper", "--set", "simulation.T=2", "--controllers", "smc,ntsmc"]
    assert compare_cmd.main([*args, "--no-plots", "--out", str(out)]) == 0
    written = json.loads((out / "comparison.json").read_text())["rows"]
    assert written == [r.as_dict() for r in cmp.rows]
    # the row's numbers are the law's summary.json metrics
    m = json.loads((out / "ntsmc" / "summary.json").read_text())["metrics"]
    assert row["final_position_error"] == m["final_position_error_m"]
    with pytest.raises(KeyError, match="was not compared"):
        cmp.row("kanayama_pi")


def test_compare_writes_each_laws_folder_on_request(tmp_path: Path) -> None:
    cmp = ssmr.compare("paper", ["kanayama_pi"], SHORT, folder=tmp_path / "f")
    row = cmp.rows[0]
    assert row.folder == tmp_path / "f" / "kanayama_pi"
    assert (row.folder / "summary.json").exists() and (row.folder / "timeseries.h5").exists()
    assert row["reaching_time"] is None  # a law without a sliding surface
    (tmp_path / "g").mkdir()
    (tmp_path / "g" / "mine.txt").write_text("a user's file")
    with pytest.raises(ssmr.ArgumentError, match="not an empty folder"):
        ssmr.compare("paper", ["smc"], SHORT, folder=tmp_path / "g")
    assert (tmp_path / "g" / "mine.txt").read_text() == "a user's file"


def test_a_diverging_law_is_a_row_and_bad_input_a_typed_error() -> None:
    cmp = ssmr.compare(
        "paper", ["kanayama_pi", "smc"], {"reference.v_ref": 3.16, "simulation.T": 1.0}
    )
    assert cmp.row("kanayama_pi").diverged is False
    smc = cmp.row("smc")
    assert smc.diverged is True and "|omega| > 100" in smc.fault and smc.summary is None
    with pytest.raises(ssmr.ArgumentError, match="controllers nope: unknown"):
        ssmr.compare("paper", ["nope"])
    with pytest.raises(ssmr.ConfigError, match=r"simulation\.T"):
        ssmr.compare("paper", ["smc"], {"simulation.T": -1.0})


STUDY = """base = "paper_mc"
name = "s"
[simulation]
T = 2.0
"""


def test_montecarlo_returns_the_study_the_command_writes(tmp_path: Path) -> None:
    cfg = tmp_path / "s.toml"
    cfg.write_text(STUDY)
    study = ssmr.montecarlo(str(cfg), n=6, seed=3, controllers=["ntsmc", "smc"], workers=0,
                            worst=2)  # fmt: skip
    assert isinstance(study, ssmr.StudyResult)
    assert len(study.rows) == 12 and study.controllers == ["ntsmc", "smc"]
    assert [(r["index"], r["controller"]) for r in study.rows[:2]] == [(0, "ntsmc"), (0, "smc")]
    assert set(study.by_controller) == {"ntsmc", "smc"}
    assert study.summary is study.by_controller["ntsmc"]
    w = study.worst_run
    assert isinstance(w, ssmr.WorstRun) and w.controller == "ntsmc" and len(study.worst["smc"]) == 2
    mine = [r for r in study.rows if r["controller"] == "ntsmc"]
    assert w.value == max(r["final_position_error_m"] for r in mine)
    out = tmp_path / "mc"
    args = ["--config", str(cfg), "--n", "6", "--seed", "3", "--controllers", "ntsmc,smc"]
    assert montecarlo_cmd.main([*args, "--workers", "0", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["worst_run"]["index"] == w.index
    for c in ("ntsmc", "smc"):
        want = dict(summary["by_controller"][c])
        for key in ("worst_run", "kept_runs", "kept_runs_diverged"):  # the command's files
            del want[key]
        assert json.loads(json.dumps(strict(study.by_controller[c]))) == want, c
    # the worst run's Spec re-runs it: the same final error through simulate()
    again = ssmr.simulate(w.spec, lyapunov=False)
    assert again.metrics["final_position_error_m"] == w.value


def test_montecarlo_bad_input_is_typed(tmp_path: Path) -> None:
    with pytest.raises(ssmr.ArgumentError, match="n 0: must be at least 1"):
        ssmr.montecarlo(n=0, workers=0)
    with pytest.raises(ssmr.ArgumentError, match="controllers nope: unknown"):
        ssmr.montecarlo(n=1, controllers=["nope"], workers=0)
    with pytest.raises(ssmr.ArgumentError, match="keep_by"):
        ssmr.montecarlo(n=1, keep_by="nope", workers=0)
    with pytest.raises(ssmr.ConfigError, match="montecarlo"):
        ssmr.montecarlo("paper", n=1, workers=0)  # no [montecarlo] section


def test_the_package_top_keeps_the_api_functions() -> None:
    """The commands' modules share the names: importing them leaves the functions in place."""
    importlib.import_module("ssmr_codegen.compare")
    importlib.import_module("ssmr_codegen.montecarlo")
    from ssmr_codegen import api

    assert ssmr.compare is api.compare and ssmr.montecarlo is api.montecarlo
    assert {"compare", "montecarlo", "Comparison", "StudyResult"} <= set(ssmr.__all__)
