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


@pytest.mark.parametrize("variant", ["fast", "generic", "smc"])
def test_kernel_saturation_count_equals_the_numpy_count(variant: str) -> None:
    """The C batch's ``saturated`` (samples with |tau_left| or |tau_right| above the limit,
    t_0 .. t_N) is the count over the recorded series of the same runs, in every lane
    (scalar, 2 and 4 lanes) and for every limit; no limit counts nothing."""
    from ssmr_codegen.runtime.presets import overrides

    extra = overrides(variant) if variant == "smc" else []
    nominal = ["controller.nominal_model='as_printed'"] if variant == "generic" else []
    study = study_of("paper_mc", ["simulation.T=3", *extra, *nominal], seed=4)
    s = study.base("ntsmc")
    lib = build.load()
    sig = batch.BaseSignals(s)
    values = [sampling.draw(study.spec, study.seed, i) for i in range(5)]
    applied = [sampling.apply(s, v, (study.seed, i)).scenario for i, v in enumerate(values)]
    P = np.array([a.law_params() if variant == "smc" else a.params() for a in applied])
    if variant != "smc":
        assert {build.select_variant(p) for p in P} == {variant}
    args = (
        s,
        np.array([a.initial_state() for a in applied]),
        P,
        np.array([sig.edits(v) for v in values]),
        sig.base_rows(),
    )
    i_tau = [layout.SIGNALS.index("tau_left"), layout.SIGNALS.index("tau_right")]
    peaks, taus = [], []
    for a, v in zip(applied, values, strict=True):
        blocks: list[np.ndarray] = []
        keep = blocks.append
        engine.run(a, lib, lambda b, keep=keep: keep(b.y[:, i_tau].copy()),
                   signals=sig.for_sample(v))  # fmt: skip
        tau = np.abs(np.vstack(blocks))
        assert tau.shape[0] == s.n_steps + 1
        taus.append(tau)
        peaks.append(float(tau.max()))
    kernels = [batch.BatchKernel(lib, variant, lanes=False)]
    kernels += [batch.BatchKernel(lib, variant, width=w) for w in (2, 4)
                if batch._kernel(lib, variant).lanes >= w]  # fmt: skip
    assert len(kernels) >= (1 if variant == "generic" else 2)
    col = layout.BATCH_OUT.index("saturated")
    counts = {}
    for limit in (0.25 * min(peaks), 0.5 * max(peaks), max(peaks), 0.0):
        want = [int(np.count_nonzero((t > limit).any(axis=1))) for t in taus]
        counts[limit] = sum(want)
        for kernel in kernels:
            R, _ = kernel(*args, tau_limit=limit)
            assert [int(r) for r in R[:, col]] == want, (kernel.name, limit)
            for r, a, w in zip(R, applied, want, strict=True):
                assert batch.saturation_duty(r, a) == w / (s.n_steps + 1)
    assert 0 < counts[0.5 * max(peaks)] < len(taus) * (s.n_steps + 1)  # a partial duty
    assert counts[max(peaks)] == 0
    R, _ = kernels[0](*args)
    assert not R[:, col].any()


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


def test_run_kernel_gives_the_scalar_rows_for_any_count() -> None:
    """run_kernel runs whole lane groups in lanes and a short remainder in the scalar batch:
    any number of samples gives the scalar batch's rows, bit for bit."""
    study = study_of("paper_mc", ["simulation.T=1"], seed=13)
    s = study.base("ntsmc")
    lib = build.load()
    sig = batch.BaseSignals(s)
    values = [sampling.draw(study.spec, study.seed, i) for i in range(9)]
    applied = [sampling.apply(s, v, (study.seed, i)).scenario for i, v in enumerate(values)]
    x0 = np.array([a.initial_state() for a in applied])
    P = np.array([a.params() for a in applied])
    E = np.array([sig.edits(v) for v in values])
    B = sig.base_rows()
    scalar = batch.BatchKernel(lib, "fast", lanes=False)(s, x0, P, E, B)[0]
    for n in range(1, 10):
        got = batch.run_kernel(lib, "fast", True, s, x0[:n], P[:n], E[:n], B)
        assert got.tobytes() == scalar[:n].tobytes(), n


def test_study_tasks_are_whole_lane_groups() -> None:
    """The guided tasks of a study (studies.batches) shrink towards the end in whole
    lane groups of the C batch, so no lane of a task's last group runs empty; every run is
    in one task, in order; a batch size below a lane group is kept as asked."""
    from ssmr_codegen import studies

    g = batch.LANE_GROUP
    for n, size, workers in ((1000, 25, 2), (997, 25, 2), (300, 40, 1), (7, 25, 2), (50, 8, 3)):
        runs = list(range(n))
        tasks = studies.batches(runs, size, workers)
        assert [r for t in tasks for r in t] == runs
        assert all(len(t) % g == 0 and 0 < len(t) <= size for t in tasks[:-1]), (n, size)
        assert len(tasks[-1]) <= max(size, g)
        # guided: the tail is shorter than the head
        assert len(tasks) == 1 or len(tasks[-1]) <= len(tasks[0])
    assert {len(t) for t in studies.batches(list(range(10)), 1, 2)} == {1}
    assert {len(t) for t in studies.batches(list(range(10)), 3, 2)} <= {1, 2, 3}


def test_sin_and_cos_of_one_value_are_paired_only_while_it_is_unchanged() -> None:
    from ssmr_codegen.codegen import lanes

    lines = [
        "  a001=ssmr_vcos(a000);",
        "  a002=(a001*a001);",
        "  a000=ssmr_vsin(a000);",  # reads a000 before writing it: the same value
        "  a003=ssmr_vsin(a002);",
        "  a002=(a003+a003);",  # a002 changes: the next cos is of another value
        "  a004=ssmr_vcos(a002);",
    ]
    out = lanes.paired_sincos(lines)
    assert out[0] == "  ssmr_v t000;"
    assert out[1] == "  ssmr_vsincos(a000,&t000,&a001);" and out[3] == "  a000=t000;"
    assert out[4:] == lines[3:]
