"""A study of a scenario whose reference is the user's own CSV, named relative to the
scenario: its worst_run.toml and kept runs re-run from any working directory."""

from __future__ import annotations

import csv
import json
import shutil
from importlib import resources
from pathlib import Path

import pytest

from ssmr_codegen.montecarlo import main
from ssmr_codegen.runtime import config
from ssmr_codegen.simulate import main as simulate_main

STUDY = """base = "recorded_drive"
name = "my_study"
[reference]
file = "data/my_drive.csv"
[simulation]
T = 3.0
[montecarlo.parameters]
"plant.mass" = { dist = "uniform", low = 110.0, high = 120.0 }
"""


def test_kept_runs_with_a_relative_csv_rerun_from_another_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    user = tmp_path / "user"
    (user / "data").mkdir(parents=True)
    shipped = resources.files("ssmr_codegen") / "scenarios" / "recorded_drive.csv"
    shutil.copyfile(str(shipped), user / "data" / "my_drive.csv")
    (user / "study.toml").write_text(STUDY)
    out = tmp_path / "out"
    monkeypatch.chdir(user)  # the user runs the study next to their files
    args = ["--config", "study.toml", "--n", "3", "--workers", "0", "--keep", "1"]
    assert main([*args, "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    kept = out / "kept" / f"run_{summary['kept_runs'][0]}.toml"
    want = {
        int(r["index"]): float(r["final_position_error_m"])
        for r in csv.DictReader((out / "runs.csv").open())
    }
    # the file is named by its absolute path: the TOMLs sit in other folders than study.toml
    csv_path = str((user / "data" / "my_drive.csv").resolve())
    for toml in (kept, out / "worst_run.toml"):
        assert config.load(str(toml)).reference.file == csv_path
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    runs = [
        (kept, summary["kept_runs"][0]),
        (out / "worst_run.toml", summary["worst_run"]["index"]),
    ]
    for toml, index in runs:
        res = elsewhere / toml.stem
        assert simulate_main(["--config", str(toml), "--no-plots", "--out", str(res)]) == 0
        got = json.loads((res / "summary.json").read_text())["metrics"]
        assert got["final_position_error_m"] == want[index]


def test_a_shipped_reference_file_keeps_its_name(tmp_path: Path) -> None:
    """recorded_drive.csv is found by name among the shipped scenarios from anywhere: a
    kept run names it as the scenario does, not by a path into the installed package."""
    from ssmr_codegen.report import study

    s = config.load("recorded_drive")
    assert s.trajectory is not None and Path(s.trajectory.file).is_absolute()
    assert study.portable(s).reference.file == "recorded_drive.csv"
    toml = tmp_path / "run.toml"
    toml.write_text(study.scenario_toml(s, "run", "one run"))
    study.check_reruns(toml, s, "run")
    assert 'file = "recorded_drive.csv"' in toml.read_text()
