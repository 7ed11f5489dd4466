"""The C batch of a study (runtime/batch.py run_samples, generated <loop>_batch): many samples
per C call, metrics reduced in C. The oracle is the NumPy reduction of runtime/analysis.py
(run_one): every row must have its bits, whatever the batch, its order or its grouping."""

from __future__ import annotations

import math
import tomllib
from typing import Any

import numpy as np
import pytest

from ssmr_codegen import build, layout
from ssmr_codegen.runtime import analysis, batch, config, engine, sampling


def same_rows(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> None:
    assert len(a) == len(b)
    for ra, rb in zip(a, b, strict=True):
        assert ra.keys() == rb.keys()
        for k in ra:
            va, vb = ra[k], rb[k]
            nan = isinstance(va, float) and math.isnan(va)
            assert (nan and math.isnan(vb)) or repr(va) == repr(vb), (ra["index"], k, va, vb)


def study_of(base: str, overrides: list[str], params: str = "", seed: int = 5) -> batch.Study:
    s, extras = config.load_with_extras(base, overrides)
    section = extras["montecarlo"]
    if params:
        section = {"parameters": tomllib.loads(params)}
    spec = sampling.parse_spec(s.source, section)
    bases = tuple((c, s) for c in ("ntsmc",))
    return batch.Study(f"test_batch-{base}-{overrides}-{params}", bases, spec, seed)


def test_c_batch_rows_equal_the_numpy_rows_bit_for_bit() -> None:
    # 23.456 s: two full blocks and a partial one; the transient (12 s) past the first
    # block; disturbance windows inside one block, across two and past the end
    study = study_of(
        "paper_mc",
        ["simulation.T=23.456", "simulation.transient=12"],
        '"plant.mu_x" = { dist = "uniform", low = 0.10, high = 0.25 }\n'
        '"plant.x_icr" = { dist = "normal", mean = -0.18, std = 0.03, low = -0.3, high = -0.08 }\n'
        '"nominal.mu_y0" = { dist = "uniform", low = 0.3, high = 0.4 }\n'
        '"disturbance.amplitude" = { dist = "uniform", low = -40.0, high = 40.0 }\n'
        '"disturbance.start" = { dist = "uniform", low = 5.0, high = 30.0 }\n'
        '"disturbance.duration" = { dist = "uniform", low = 1.0, high = 8.0 }\n'
        '"initial.theta" = { dist = "uniform", low = 0.4854, high = 1.0854 }\n'
        '"plant.mass" = { dist = "normal", mean = 116.0, std = 11.6, low = 92.8, high = 139.2 }\n',
    )
    runs = [(i, "ntsmc") for i in range(6)]
    want = batch.run_batch(study, runs, in_c=False).rows
    got = batch.run_batch(study, runs).rows
    same_rows(want, got)
    # the samples differ (the edits reach the runs)
    assert len({r["final_position_error_m"] for r in got}) == len(got)


def test_every_controller_and_a_constant_reference_through_the_c_batch() -> None:
    s, extras = config.load_with_extras("paper_mc", ["simulation.T=6"])
    spec = sampling.parse_spec(
        s.source,
        {
            "parameters": {
                **extras["montecarlo"]["parameters"],
                "reference.v_ref": {"dist": "uniform", "low": 0.3, "high": 0.7},
                "nominal.x_icr0": {"dist": "uniform", "low": -0.2, "high": -0.15},
            }
        },
    )
    from ssmr_codegen.runtime.presets import overrides

    laws = ("ntsmc", "smc", "kanayama_pi", "computed_torque", "wheel_pi")
    bases = tuple((c, config.load("paper_mc", ["simulation.T=6", *overrides(c)])) for c in laws)
    study = batch.Study("test_batch-laws", bases, spec, 2, frozenset({"kanayama_pi", "wheel_pi"}))
    runs = [(i, c) for i in range(3) for c in laws]
    same_rows(batch.run_batch(study, runs, in_c=False).rows, batch.run_batch(study, runs).rows)


def test_rows_do_not_depend_on_batch_size_order_or_grouping() -> None:
    study = study_of("paper_mc", ["simulation.T=4"], seed=9)
    runs = [(i, "ntsmc") for i in range(7)]
    lib = build.load()
    together = batch.run_samples(study, runs, lib)
    one_by_one = [batch.run_samples(study, [r], lib)[0] for r in runs]
    backwards = batch.run_samples(study, runs[::-1], lib)[::-1]
    same_rows(together, one_by_one)
    same_rows(together, backwards)


def test_a_diverging_sample_gets_the_numpy_paths_fault_row() -> None:
    # 5 m/s diverges within 2 s (tests/test_montecarlo.py); its neighbours in the same C
    # call finish as usual
    study = study_of(
        "paper_mc",
        ["simulation.T=2"],
        '"reference.v_ref" = { dist = "choice", values = [0.5, 5.0] }\n',
    )
    runs = [(i, "ntsmc") for i in range(8)]
    want = batch.run_batch(study, runs, in_c=False).rows
    got = batch.run_batch(study, runs).rows
    same_rows(want, got)
    assert {r["diverged"] for r in got} == {True, False}


def test_kernel_metrics_equal_the_full_metrics_of_simulate() -> None:
    # no edits: the kernel runs the scenario's own signals, x0 and p; its reduction must give
    # the bits of analysis.metrics on the kept run (the NumPy reduction, the oracle)
    s = config.load("paper_sin", ["simulation.T=23.456", "simulation.transient=12"])
    lib = build.load()
    p = s.params()
    kernel = batch.BatchKernel(lib, build.select_variant(p))
    signals = batch.BaseSignals(s)
    E = np.zeros((1, len(layout.BATCH_EDITS)))
    R, XF = kernel(s, s.initial_state()[None, :], p[None, :], E, signals.base_rows())
    got = batch.metrics_of(R[0], s)
    result = engine.simulate(s, lib)
    want = analysis.metrics(s, result)
    assert R[0][layout.BATCH_OUT.index("status")] == 0.0
    assert {k: repr(v) for k, v in got.items()} == {k: repr(want[k]) for k in got}
    assert XF[0].tobytes() == result.x[-1].tobytes()


def test_kernel_refuses_mismatched_inputs() -> None:
    s = config.load("paper", ["simulation.T=1"])
    lib = build.load()
    kernel = batch.BatchKernel(lib, "fast")
    p = s.params()
    E = np.zeros((1, len(layout.BATCH_EDITS)))
    with pytest.raises(ValueError, match="mismatched"):
        kernel(s, s.initial_state()[None, :], p[None, :-1], E, batch.BaseSignals(s).base_rows())
    with pytest.raises(ValueError, match="row-major"):
        kernel(s, s.initial_state()[None, :], p[None, :], E, np.zeros((3, 3)))


def test_lanes_give_the_scalar_batchs_bits_in_any_lane() -> None:
    # the fast variant (paper_mc's) and every baseline step have a lane form; an odd number
    # of samples leaves spare lanes in the last group, a reversed order moves every sample
    # to another lane
    lib = build.load()
    kernel = batch._kernel(lib, "fast")
    assert kernel.lanes >= 2 and kernel.name == "sim_loop_fast_lanes_batch"
    for law in ("smc", "kanayama_pi", "computed_torque", "wheel_pi"):
        assert batch._kernel(lib, law).lanes >= 2, law
    assert batch._kernel(lib, "generic").lanes == 1  # a conditional call: no lane form
    study = study_of("paper_mc", ["simulation.T=3"], seed=11)
    runs = [(i, "ntsmc") for i in range(5)]
    scalar = batch.run_samples(study, runs, lib, lanes=False)
    same_rows(scalar, batch.run_samples(study, runs, lib))
    same_rows(scalar, batch.run_samples(study, runs[::-1], lib)[::-1])
    same_rows(scalar[2:3], batch.run_samples(study, runs[2:3], lib))
    # 2 lanes (the portable section) and 4 (AVX2, where the CPU has it): the same bits
    if kernel.lanes == 4:
        s = study.base("ntsmc")
        sig = batch.BaseSignals(s)
        values = [sampling.draw(study.spec, study.seed, i) for i, _ in runs]
        applied = [
            sampling.apply(s, v, (study.seed, i)).scenario
            for (i, _), v in zip(runs, values, strict=True)
        ]
        args = (
            s,
            np.array([a.initial_state() for a in applied]),
            np.array([a.params() for a in applied]),
            np.array([sig.edits(v) for v in values]),
            sig.base_rows(),
        )
        two = batch.BatchKernel(lib, "fast", width=2)(*args)
        four = batch.BatchKernel(lib, "fast", width=4)(*args)
        assert two[0].tobytes() == four[0].tobytes() and two[1].tobytes() == four[1].tobytes()


def test_translate_refuses_what_it_cannot_vectorise() -> None:
    from ssmr_codegen.codegen import lanes

    wrapper = (
        "CASADI_SYMBOL_EXPORT int f(const casadi_real** arg, casadi_real** res, casadi_int* iw,"
        " casadi_real* w, int mem){\n  return casadi_f0(arg, res, iw, w, mem);\n}\n"
    )
    head = (
        "static int casadi_f0(const casadi_real** arg, casadi_real** res, casadi_int* iw,"
        " casadi_real* w, int mem) {\n  casadi_real a0, a1;\n"
    )
    ok = head + "  a0=arg[0]? arg[0][0] : 0;\n  a1=sin(a0);\n  a1=(2.*a1);\n"
    ok += "  if (res[0]!=0) res[0][0]=a1;\n  return 0;\n}\n"
    text = lanes.translate(ok + wrapper, "f", "f_lanes")
    assert text is not None and "ssmr_vsin(a0)" in text and "(ssmr_vb(2.)*a1)" in text
    # a work array (a call of another function) has no lane form
    bad = ok.replace("  a1=sin(a0);\n", "  a1=casadi_f1(arg1, res1, iw, w, 0);\n")
    assert lanes.translate(bad + wrapper, "f", "f_lanes") is None
    assert lanes.translate(ok, "f", "f_lanes") is None  # no exported wrapper
