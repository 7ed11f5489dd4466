"""The rounds of the fair comparison (python -m ssmr_codegen.tune_rounds): their study
scenarios perturb the nominal scenario that compare runs, and their tables read the
studies' rows as the studies' own summaries do."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from ssmr_codegen import tune_rounds
from ssmr_codegen.runtime import config

SKIP = ("name", "description", "source")


@pytest.mark.parametrize("name", sorted(tune_rounds.ROUNDS))
def test_a_rounds_study_is_its_nominal_scenario_with_draws(name: str) -> None:
    r = tune_rounds.ROUNDS[name]
    study, extras = config.load_with_extras(str(tune_rounds.SCENARIOS / r.study))
    assert extras.get("montecarlo", {}).get("parameters")
    nominal = config.load(r.nominal)
    a, b = config.as_dict(study), config.as_dict(nominal)
    for k in SKIP:
        a.pop(k, None), b.pop(k, None)
    assert a == b
    assert r.budget >= 1 and r.draws >= 1 and r.check_n >= 1


def test_the_table_reads_a_studys_rows_as_its_summary(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    rms = rng.random(21)
    path = tmp_path / "runs.csv"
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["index", "controller", tune_rounds.RMS, "chattering_index_left_Nm_per_s",
                    "chattering_index_right_Nm_per_s", "diverged"])  # fmt: skip
        for i, x in enumerate(rms):
            w.writerow([i, "smc", repr(float(x)), "2.0", "4.0", "False"])
        w.writerow([21, "smc", "nan", "nan", "nan", "True"])
        w.writerow([0, "ntsmc", "9.0", "1.0", "1.0", "False"])
    got = tune_rounds._study(path, "smc")
    assert got is not None
    assert got["n"] == 22 and got["diverged"] == 1
    assert got["rms_mean"] == pytest.approx(float(np.mean(rms)), rel=1e-15)
    assert got["rms_p95"] == pytest.approx(float(np.percentile(rms, 95)), rel=1e-15)
    assert got["rms_max"] == float(rms.max())
    assert got["tv_mean"] == 3.0
    assert tune_rounds._study(path, "kanayama_pi") is None


def test_a_round_refuses_an_unknown_controller(capsys: pytest.CaptureFixture[str]) -> None:
    assert tune_rounds.main(["slip", "--controllers", "smc,pid", "--step", "table"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "'pid'" in err
    json.dumps(tune_rounds.ROUNDS["slip"].__dict__)
