"""Sampled-data mode (issue 13): the firmware step in the compiled loop, limits, sensors."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from ssmr_codegen import build, layout
from ssmr_codegen.controllers import DEFAULT
from ssmr_codegen.firmware import laws, native, sampled, writer
from ssmr_codegen.runtime import config, engine
from ssmr_codegen.simulate import main

ROOT = Path(__file__).resolve().parents[1]
SAMPLED = 'simulation.control="sampled"'
POSE = ("X", "Y", "theta", "v", "omega", "X_ref", "Y_ref", "theta_ref")
#: every law with a firmware step: sampled mode runs each through its own
LAWS = laws.with_firmware()


def _law(law: str) -> list[str]:
    """The override selecting ``law`` (none for the default, so its runs stay as they were)."""
    return [] if law == DEFAULT else [f'controller.type="{law}"']


@pytest.fixture(scope="module")
def lib() -> build.Library:
    return build.load()


def _run(lib: build.Library, *overrides: str) -> engine.Result:
    return engine.simulate(config.load("paper", [SAMPLED, *overrides]), lib)


def _pose(r: engine.Result) -> np.ndarray:
    return np.column_stack([r.state(k) for k in POSE])


@pytest.mark.parametrize("law", LAWS)
def test_generated_loop_embeds_the_firmware_step_verbatim(law: str) -> None:
    """Each law's generated/ssmr_sampled*.c holds its firmware's header and general source
    as written by the firmware writer (only the source's own #include of the header is
    dropped)."""
    text = (ROOT / "generated" / f"{sampled.file_name(law)}.c").read_text()
    fw = writer.render("paper", controller=None if law == DEFAULT else law)
    assert fw.files["ssmr_controller.h"] in text
    body = fw.files["ssmr_controller.c"].replace('#include "ssmr_controller.h"\n', "", 1)
    assert body in text
    assert "ssmr_status ssmr_step(" in body


@pytest.mark.parametrize("rate,substeps", [(1000.0, 1), (200.0, 5)])
@pytest.mark.parametrize("law", LAWS)
def test_sampled_equals_the_documented_discrete_scheme(
    lib: build.Library, law: str, rate: float, substeps: int
) -> None:
    """No limits, no noise: the C loop equals, bit for bit, the hand-written scheme of
    firmware/native.py (PythonStep: the firmware rule in Python over the compiled law;
    closed_loop: RK4 of the plant with the torque held), for every law."""
    r = _run(lib, *_law(law), "simulation.T=2.0", f"simulation.control_rate={rate}")
    assert r.sampled is not None and r.sampled["control"] == "sampled"
    T_c = 1.0 / rate
    p = config.load("paper", _law(law)).law_params()
    step = native.PythonStep(p, T_c=T_c, tau_max=config.NO_TAU_LIMIT, variant="generic", law=law)
    ref = native.closed_loop(step.step, "paper", T=2.0, T_c=T_c, substeps=substeps)
    mine = _pose(r)[::substeps]
    np.testing.assert_array_equal(mine, ref["x"])
    held = np.column_stack([r.signal("tau_held_left"), r.signal("tau_held_right")])
    np.testing.assert_array_equal(held[:-1:substeps], ref["tau"])


def test_sampled_approaches_the_continuous_run_first_order(lib: build.Library) -> None:
    """Forward Euler + ZOH is first order in T_c: the distance to the continuous run halves
    with the period (fitted order between 0.8 and 1.3; the notes report the numbers)."""
    fine = ["simulation.T=1.0", "simulation.dt=0.0001"]
    cont = engine.simulate(config.load("paper", fine), lib)
    rates = (500.0, 1000.0, 2000.0, 5000.0)
    errs = []
    for rate in rates:
        r = _run(lib, *fine, f"simulation.control_rate={rate}")
        errs.append(float(np.abs(_pose(r)[:, :2] - _pose(cont)[:, :2]).max()))
    order = -np.polyfit(np.log(rates), np.log(errs), 1)[0]
    assert 0.8 < order < 1.3, (errs, order)
    assert errs[-1] < errs[0] / 5


@pytest.mark.parametrize("lag", [0.0, 0.01])
@pytest.mark.parametrize("law", LAWS)
def test_applied_torque_within_limit_and_held_between_instants(
    lib: build.Library, law: str, lag: float
) -> None:
    r = _run(lib, *_law(law), "simulation.T=3.0", "simulation.control_rate=200",
             "actuator.tau_max=150", f"actuator.motor_lag={lag}")  # fmt: skip
    for side in ("left", "right"):
        tau = r.signal(f"tau_{side}")
        assert np.abs(tau).max() <= 150.0
        held = r.signal(f"tau_held_{side}")
        assert np.abs(held).max() == 150.0  # the start saturates
        changes = np.flatnonzero(np.diff(held)) + 1
        assert changes.size and np.all(changes % 5 == 0)  # only at control instants
        if lag == 0:
            np.testing.assert_array_equal(tau, held)
        else:
            assert np.abs(np.diff(tau)).max() < 150 * 0.1 * 2  # smoothed by the 10 ms lag
    assert r.sampled is not None and 0 < r.sampled["saturation_duty"] < 1


def test_noise_same_seed_same_bits_other_seed_other_run(lib: build.Library) -> None:
    noisy = ["simulation.T=1.0", "sensor.pos_noise=0.001", "sensor.theta_noise=0.002",
             "sensor.counts_per_rev=2048", "sensor.delay=1"]  # fmt: skip
    a = _run(lib, *noisy, "sensor.seed=7")
    b = _run(lib, *noisy, "sensor.seed=7")
    c = _run(lib, *noisy, "sensor.seed=8")
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.y, b.y)
    assert not np.array_equal(a.x, c.x)
    # the measurement differs from the truth by about the noise
    err = a.signal("X_meas")[2:] - a.state("X")[1:-1]  # one period of delay at 1 kHz
    assert 0.0005 < float(np.std(err)) < 0.002


def test_encoder_velocity_is_quantised(lib: build.Library) -> None:
    r = _run(lib, "simulation.T=1.0", "simulation.control_rate=200", "sensor.counts_per_rev=64")
    step = 2 * np.pi * 0.2 / 64 / 0.005 / 2  # half of one count per period on each side
    v = r.signal("v_meas")[5::5]
    assert np.allclose(np.round(v / step) * step, v, atol=1e-9)


@pytest.mark.parametrize(
    "override,key",
    [
        ("simulation.control_rate=300", "simulation.control_rate"),
        ("actuator.tau_max=0", "actuator.tau_max"),
        ("actuator.tau_max=-5", "actuator.tau_max"),
        ("sensor.pos_noise=-0.1", "sensor.pos_noise"),
        ("sensor.counts_per_rev=-1", "sensor.counts_per_rev"),
        ("sensor.delay=1000", "sensor.delay"),
    ],
)
def test_bad_sampled_input_is_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], override: str, key: str
) -> None:
    out = tmp_path / "o"
    args = ["--no-plots", "--out", str(out), "--set", SAMPLED, "--set", "simulation.T=0.5"]
    assert main([*args, "--set", override]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and key in err, err
    assert not out.exists()


def test_limits_without_sampled_mode_are_refused() -> None:
    with pytest.raises(config.ConfigError, match=r"needs simulation\.control"):
        config.load("paper", ["actuator.tau_max=150"])


def test_always_saturated_run_finishes_and_says_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "sat"
    args = ["--no-plots", "--out", str(out), "--set", SAMPLED, "--set", "simulation.T=2.0",
            "--set", "actuator.tau_max=1.0", "--set", "sensor.seed=3"]  # fmt: skip
    assert main(args) == 0
    assert "every control period" in capsys.readouterr().err
    summ = json.loads((out / "summary.json").read_text())
    sm = summ["run"]["sampled"]
    assert sm["saturated_all_the_time"] is True and sm["saturation_duty"] == 1.0
    assert sm["seed"] == 3 and summ["scenario"]["sensor"]["seed"] == 3


def test_shipped_sampled_scenarios_load() -> None:
    for name in ("paper_sampled", "paper_realistic"):
        s = config.load(name)
        assert s.simulation.control == "sampled"
    r = config.load("paper_realistic")
    assert r.actuator.tau_max == 150 and r.sensor.delay == 1 and r.simulation.control_rate == 200


def test_continuous_blocks_give_the_ideal_extra_signals(lib: build.Library) -> None:
    r = engine.simulate(config.load("paper", ["simulation.T=0.1"]), lib)
    np.testing.assert_array_equal(r.signal("tau_cmd_left"), r.signal("tau_left"))
    np.testing.assert_array_equal(r.signal("X_meas"), r.state("X"))
    assert set(sampled.EXTRA) >= {"tau_cmd_left", "tau_cmd_right", "X_meas", "v_meas"}


def test_sampled_series_holds_command_and_measurement(tmp_path: Path) -> None:
    from ssmr_codegen.report import outputs

    out = tmp_path / "s"
    args = ["--out", str(out), "--set", SAMPLED, "--set", "simulation.T=0.5",
            "--set", "simulation.control_rate=200", "--set", "actuator.tau_max=150"]  # fmt: skip
    assert main(args) == 0
    series = outputs.load_timeseries(out)
    assert set(outputs.SAMPLED_COLUMNS) <= set(series)
    assert np.abs(series["tau_left"]).max() <= 150 < np.abs(series["tau_cmd_left"]).max()
    for fig in ("fig9_torque_commanded.png", "fig10_measurement.png"):
        assert (out / fig).is_file()


@pytest.mark.parametrize("law", LAWS)
def test_generated_loop_builds_with_the_firmware_strict_flags(tmp_path: Path, law: str) -> None:
    src = ROOT / "generated" / f"{sampled.file_name(law)}.c"
    for cc in ("gcc", "clang"):
        if shutil.which(cc) is None:
            continue
        cmd = [cc, *native.STRICT, "-O2", "-c", str(src), "-o", str(tmp_path / f"{cc}.o")]
        subprocess.run(cmd, check=True, capture_output=True, text=True)


def test_rate_limit_and_anti_windup_option(lib: build.Library) -> None:
    base = ["simulation.T=3.0", "simulation.control_rate=200", "actuator.tau_max=150"]
    r = _run(lib, *base, "actuator.tau_rate_max=2000")
    held = r.signal("tau_held_left")
    assert np.abs(np.diff(held)).max() <= 2000 * 0.005 * (1 + 1e-12)
    on = _run(lib, *base)
    off = _run(lib, *base, 'actuator.anti_windup="off"')
    # integrating through the saturated start stores more in the estimates
    b_on = np.abs(on.state("b0_hat1")).max()
    b_off = np.abs(off.state("b0_hat1")).max()
    assert b_off > b_on


_DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
long ssmr_sampled_ctx_bytes(void);
int ssmr_sampled_init(void *c, const double *p, const double *s, const double *xc0);
int ssmr_sampled_loop(void *c, double *x, const double *W, const double *noise,
                      const double *p, long n, double *X, double *Y, double *Z);
static const double P[] = {@P@}, S[] = {@S@}, X0[] = {@X0@}, W0[] = {@W0@}, NOISE[] = {@NOISE@};
int main(void) {
  const long n = @N@;
  void *c = malloc((size_t)ssmr_sampled_ctx_bytes());
  const size_t d = sizeof(double) * (size_t)n;
  double *W = malloc(30 * d), *X = malloc(@NX@ * d), *Y = malloc(19 * d), *Z = malloc(@NZ@ * d);
  double x[@NX@];
  long k;
  int i;
  memcpy(x, X0, sizeof x);
  for (k = 0; k < n; ++k) memcpy(W + 30 * k, W0, sizeof(double) * 30);
  if (ssmr_sampled_init(c, P, S, X0 + 8)) return 1;
  if (ssmr_sampled_loop(c, x, W, NOISE, P, n, X, Y, Z)) return 1;
  for (i = 0; i < @NX@; ++i) printf("%.17g\n", x[i]);
  free(c); free(W); free(X); free(Y); free(Z);
  return 0;
}
"""


def test_loop_alone_in_c_is_clean_under_valgrind_and_equals_the_engine(
    tmp_path: Path, lib: build.Library
) -> None:
    """The generated loop driven from a C main (no Python): memcheck-clean, and its final
    state equals the engine's run of paper_realistic (2 s, constant schedules) bit for bit."""
    valgrind = shutil.which("valgrind")
    if valgrind is None:
        pytest.skip("valgrind not installed")
    s = config.load("paper_realistic", ["simulation.T=2.0"])
    n, m = s.n_steps, engine.period_steps(s)
    info = engine.run(s, lib, lambda b: None)
    W = config.rk4_exogenous(s, 0, 1)
    assert np.array_equal(config.rk4_exogenous(s)[:, -3:], W)  # constant over these 2 s
    noise = np.random.default_rng(s.sensor.seed).standard_normal((-(-n // m), 5))

    def c_list(a: np.ndarray) -> str:
        return ", ".join(repr(float(v)) for v in np.ravel(a, order="F"))

    text = _DRIVER
    for k, v in {"P": c_list(s.params()), "S": c_list(engine.sampled_settings(s, info.variant)),
                 "X0": c_list(s.initial_state()), "W0": c_list(W), "NOISE": c_list(noise.ravel()),
                 "N": str(n), "NZ": str(len(sampled.EXTRA)),
                 "NX": str(len(layout.STATE))}.items():  # fmt: skip
        text = text.replace(f"@{k}@", v)
    (tmp_path / "driver.c").write_text(text)
    exe = tmp_path / "driver"
    srcs = [str(p) for p in sorted((ROOT / "generated").glob("*.c"))]
    build_cmd = ["cc", "-std=c99", "-O1", "-g", "-o", str(exe), str(tmp_path / "driver.c"),
                 *srcs, "-lm"]  # fmt: skip
    subprocess.run(build_cmd, check=True, capture_output=True, text=True)
    memcheck = [valgrind, "--tool=memcheck", "--error-exitcode=9", "--leak-check=full", "-q"]
    out = subprocess.run([*memcheck, str(exe)], check=True, capture_output=True, text=True)
    final = np.array([float(v) for v in out.stdout.split()])
    np.testing.assert_array_equal(final, info.final_state)
