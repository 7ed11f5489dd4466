"""Every command takes the plant: side_by_side on the slip and MuJoCo plants, and the table
of every law on the three plants (python -m ssmr_codegen.physics)."""

from __future__ import annotations

import json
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


def test_physics_runs_every_law_on_every_plant(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from ssmr_codegen import physics

    out, js, figs = tmp_path / "p.md", tmp_path / "p.json", tmp_path / "figs"
    args = ["--T", "0.3", "--starts", "paper", "--out", str(out), "--json", str(js),
            "--figures", str(figs)]  # fmt: skip
    assert physics.main(args) == 0
    runs = json.loads(js.read_text())["runs"]
    want = [(p, sc, c) for p in physics.PLANTS for sc in physics.SCENARIOS
            for c in physics.controllers_on(sc)]  # fmt: skip
    assert [(r["plant"], r["scenario"], r["controller"]) for r in runs] == want
    # on corrected, ntsmc is the corrected design: its preset is not run twice
    assert "ntsmc_corrected" in physics.controllers_on("paper")
    assert "ntsmc_corrected" not in physics.controllers_on("corrected")
    for r in runs:
        if r["plant"] == "mujoco":
            # from the paper's start every law tips the robot over within about 0.1 s
            assert r["tipped"] is True and r["stopped_at_s"] < 0.2, r
            assert r["max_tilt_deg"] > 5 and r["peak_torque_Nm"] > 1000, r
        else:
            assert r["stopped_at_s"] is None and r["tipped"] is None, r
            assert r["max_tilt_deg"] is None and r["final_error_m"] > 1.0, r
    text = out.read_text()
    for plant in physics.PLANTS:
        assert f"## On the `{plant}` plant" in text
    assert text.count("| tipped over at") == len(want) // 3
    assert (figs / physics.FIGURE).read_bytes()[:4] == b"\x89PNG"
    assert capsys.readouterr().out == text


def test_physics_numbers_are_simulates(tmp_path: Path) -> None:
    """The table's RMS and final error and peak torque are simulate's metrics of the run."""
    from ssmr_codegen import physics
    from ssmr_codegen.simulate import main as simulate

    o = physics.run_one("slip", "paper", "rest", "smc", 6.0, build.load())
    s = physics.scenario_of("slip", "paper", "rest", "smc", 6.0)
    sets = ['plant.model="slip"', 'controller.type="smc"', *REST, "simulation.T=6.0"]
    args = [x for v in sets for x in ("--set", v)]
    assert simulate(["--no-plots", "--out", str(tmp_path / "r"), *args]) == 0
    m = json.loads((tmp_path / "r" / "summary.json").read_text())["metrics"]
    assert s.plant.model == "slip"
    assert o.rms_after_transient_m == pytest.approx(m["position_error_rms_after_transient_m"])
    assert o.final_error_m == pytest.approx(m["final_position_error_m"])
    assert o.peak_torque_Nm == pytest.approx(m["max_abs_torque_Nm"])


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--plants", "gazebo"], "--plants gazebo: unknown gazebo; available: constrained"),
        (["--starts", ""], "--starts : empty"),
        (["--T", "-1"], "--T -1: must lie in (0, 3600] s"),
        (["--set", "gains.k_x=-1"], "gains.k_x"),
    ],
)
def test_physics_bad_input_is_one_line(
    args: list[str], words: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from ssmr_codegen import physics

    assert physics.main([*args, "--out", str(tmp_path / "x.md")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err, err
    assert not (tmp_path / "x.md").exists()


def test_the_docs_page_is_the_commands_and_covers_every_law_and_plant() -> None:
    """docs/physics.md was written by the command (not typed) for today's laws and plants:
    a law or plant added without `make physics` fails here."""
    from ssmr_codegen import physics

    page = (Path(__file__).resolve().parents[1] / "docs" / "physics.md").read_text()
    assert page.encode().startswith(physics.DOCUMENT_HEAD)
    for plant in physics.PLANTS:
        table = page.split(f"## On the `{plant}` plant")[1].split("\n## ")[0]
        rows = [line.split(" | ")[:3] for line in table.splitlines() if line.startswith("| ")]
        got = {(r[0].lstrip("| "), r[1], r[2]) for r in rows[1:]}
        want = {(sc, physics.START_LABEL[st], c) for sc in physics.SCENARIOS
                for st in physics.STARTS for c in physics.controllers_on(sc)}  # fmt: skip
        assert got == want, plant
