"""Every command takes the plant: side_by_side on the slip and MuJoCo plants, and the table
of every law on the three plants (python -m ssmr_codegen.physics)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ssmr_codegen import build, side_by_side

REST = ["initial.q=[0, 0, 0]", "initial.eta=[0, 0]"]


def test_side_by_side_runs_every_design_on_the_plant_it_is_given() -> None:
    lib = build.load()
    slip = side_by_side.run_all(
        lib, "slip", ["simulation.T=1.5", "simulation.transient=0.5", *REST]
    )
    paper = side_by_side.run_all(
        lib, "constrained", ["simulation.T=1.5", "simulation.transient=0.5", *REST]
    )
    assert (
        set(slip)
        == set(paper)
        == {(sc, d) for sc in side_by_side.SCENARIOS for d in side_by_side.DESIGNS}
    )
    for key, run in slip.items():
        assert run.scenario.plant.model == "slip" and not run.fault, key
        assert run.result is not None and run.result.plant is not None  # the slip rows
        assert paper[key].scenario.plant.model == "constrained"
        assert paper[key].result is not None and paper[key].result.plant is None
        # the same design from the same start tracks differently on the other plant
        a, b = (r.result.x for r in (run, paper[key]) if r.result is not None)
        assert np.abs(a - b).max() > 1e-3, key


def test_side_by_side_on_mujoco_says_when_the_robot_tips_over(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "sbs.md"
    args = ["--plant", "mujoco", "--set", "simulation.T=0.5", "--out", str(out)]
    assert side_by_side.main(args) == 0
    text = out.read_text()
    assert "Every run on the `mujoco` plant" in text
    row = next(line for line in text.splitlines() if line.startswith(f"| {side_by_side.STOPPED}"))
    # from the paper's start (2.2 m off) every design tips the robot over within 0.2 s
    cells = row.split(" | ")[1:]
    assert len(cells) == len(side_by_side.SCENARIOS) * len(side_by_side.DESIGNS)
    assert all("the robot tips over" in c for c in cells)
    assert "tips over" in capsys.readouterr().out


def test_side_by_side_refuses_an_unknown_plant_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert side_by_side.main(["--plant", "gazebo", "--out", str(tmp_path / "x.md")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--plant gazebo: unknown" in err, err
    assert not (tmp_path / "x.md").exists()
