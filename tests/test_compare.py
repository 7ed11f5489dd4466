"""The comparison command: rows equal what simulate gives; divergence is a row; bad input."""

from __future__ import annotations

import csv
import importlib
import json
from pathlib import Path

import pytest

from ssmr_codegen.simulate import main as simulate

compare = importlib.import_module("ssmr_codegen.compare")  # the package's compare is the API's

SHORT = ["--set", "simulation.T=8"]
#: --controllers all, in order
ALL = ["kanayama_pi", "computed_torque", "smc", "wheel_pi", "ntsmc", "ntsmc_corrected"]


def test_rows_equal_simulate_for_the_same_scenario_and_controller(tmp_path: Path) -> None:
    out = tmp_path / "cmp"
    assert compare.main(["--config", "paper", *SHORT, "--no-plots", "--out", str(out)]) == 0
    rows = {r["controller"]: r for r in json.loads((out / "comparison.json").read_text())["rows"]}
    assert list(rows) == ALL
    for name, sets in compare.controller_presets().items():
        alone = tmp_path / name
        args = [x for s in [*sets, *SHORT[1::2]] for x in ("--set", s)]
        assert simulate(["--no-plots", "--out", str(alone), *args]) == 0
        m = json.loads((alone / "summary.json").read_text())["metrics"]
        want = compare.row_from(name, {"metrics": m}, "")
        assert rows[name] == want, name
    with (out / "comparison.csv").open() as fh:
        table = list(csv.DictReader(fh))
    assert [r["controller"] for r in table] == ALL
    final = {r["controller"]: float(r["final_position_error [m]"]) for r in table}
    # at 8 s the corrected design is at about 1 mm and still converging (micrometres by
    # 50 s); the paper's law holds its structural 8.8 mm offset, and so does every baseline
    # on the same (centre-of-mass) kinematic loop: the offset is the kinematic loop's
    assert final["ntsmc_corrected"] < 2e-3
    assert all(final[n] > 8e-3 for n in ALL if n != "ntsmc_corrected")
    # a law without a sliding surface has no reaching time
    assert rows["computed_torque"]["reaching_time"] is None
    assert rows["kanayama_pi"]["reaching_time"] is None
    assert (out / "ntsmc" / "summary.json").exists() and (out / "comparison.md").exists()
    assert (out / "smc" / "summary.json").exists()


def test_a_baselines_row_equals_simulate_with_its_type(tmp_path: Path) -> None:
    """The comparison's numbers for a baseline are simulate's with [controller] type set."""
    out = tmp_path / "cmp"
    args = ["--config", "paper", *SHORT, "--no-plots", "--out", str(out)]
    assert compare.main([*args, "--controllers", "smc"]) == 0
    row = json.loads((out / "comparison.json").read_text())["rows"][0]
    alone = tmp_path / "alone"
    sets = ["--set", 'controller.type="smc"', *SHORT]
    assert simulate(["--no-plots", "--out", str(alone), *sets]) == 0
    summary = json.loads((alone / "summary.json").read_text())
    assert summary["scenario"]["controller"]["type"] == "smc"
    assert summary["lyapunov"] is None  # smc declares no Lyapunov function
    assert row == compare.row_from("smc", {"metrics": summary["metrics"]}, "")


def test_every_law_runs_sampled_on_the_realistic_robot(tmp_path: Path) -> None:
    """paper_realistic (sampled control, saturation, noise, delay): five full rows, each
    law through its own firmware step, and a baseline's row is simulate's with its type."""
    out = tmp_path / "cmp"
    short = ["--set", "simulation.T=3"]
    args = ["--config", "paper_realistic", *short, "--no-plots", "--out", str(out)]
    assert compare.main(args) == 0
    rows = {r["controller"]: r for r in json.loads((out / "comparison.json").read_text())["rows"]}
    assert list(rows) == ALL
    for name, row in rows.items():
        assert not row["fault"] and row["diverged"] is False, (name, row["fault"])
        assert row["rms_position_error"] is not None, name
        summary = json.loads((out / name / "summary.json").read_text())
        assert summary["run"]["sampled"]["control"] == "sampled"
        assert summary["run"]["sampled"]["control_periods"] > 0
    alone = tmp_path / "alone"
    sets = ["--config", "paper_realistic", "--set", 'controller.type="smc"', *short]
    assert simulate(["--no-plots", "--out", str(alone), *sets]) == 0
    summary = json.loads((alone / "summary.json").read_text())
    assert rows["smc"] == compare.row_from("smc", {"metrics": summary["metrics"]}, "")


def test_a_diverging_controller_gets_a_row(tmp_path: Path) -> None:
    out = tmp_path / "cmp"
    args = ["--set", "reference.v_ref=3.16", "--set", "simulation.T=1", "--no-plots"]
    assert compare.main([*args, "--out", str(out)]) == 0
    rows = {r["controller"]: r for r in json.loads((out / "comparison.json").read_text())["rows"]}
    assert list(rows) == ALL
    # every model-based law diverges here; the model-free PI loops (on eta, on the wheel
    # speeds) do not (a row either way)
    assert not rows.pop("kanayama_pi")["diverged"]
    assert not rows.pop("wheel_pi")["diverged"]
    assert all(r["diverged"] and "|omega| > 100" in r["fault"] for r in rows.values())


def test_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert compare.main(["--controllers", "pid", "--out", str(tmp_path / "x")]) == 2
    assert "available: " + ", ".join(ALL) in capsys.readouterr().err
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    assert compare.main([*SHORT, "--no-plots", "--out", str(mine)]) == 2
    assert "not replaced" in capsys.readouterr().err
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt"]
    assert not (tmp_path / "x").exists()


def test_sigterm_leaves_nothing(tmp_path: Path) -> None:
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "cmp"
    proc = subprocess.Popen(
        [sys.executable, "-m", "ssmr_codegen.compare", "--no-plots", "--out", str(out),
         "--set", "simulation.T=200"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        t0 = time.monotonic()
        while not any(".cmp.tmp-" in p.name for p in tmp_path.iterdir()):
            assert time.monotonic() - t0 < 60
            time.sleep(0.05)
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 143, err
    assert "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == []
