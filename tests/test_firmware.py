"""Firmware package (dist/firmware/): generation, strict builds, the discrete step, bad input.

The firmware sources are rendered into build/firmware/ (native.source_dir), so these tests
do not depend on a `make firmware` having run.
"""

from __future__ import annotations

import ctypes
import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ssmr_codegen import build, layout, registry
from ssmr_codegen.controllers import DEFAULT
from ssmr_codegen.firmware import laws, writer
from ssmr_codegen.firmware import native as nt
from ssmr_codegen.firmware import transform as tr

FILES = {
    "ssmr_controller.h", "ssmr_controller.c", "ssmr_controller_frozen.c", "example_plant.c",
    "example_plant.h", "example_noise.c", "main.c", "Makefile", "CMakeLists.txt", "README.md",
}  # fmt: skip


#: every law with a firmware step (its declaration says so): the tests below that take
#: ``law`` run for each, on the paper scenario with the law's declared default gains
LAWS = laws.with_firmware()


def _controller(law: str) -> str | None:
    """The --controller of a law on the paper scenario (None: the scenario's own law)."""
    return None if law == DEFAULT else law


@pytest.fixture(scope="module")
def src() -> Path:
    return nt.source_dir("paper")


@pytest.fixture(scope="module", params=LAWS)
def law_src(request: pytest.FixtureRequest) -> Path:
    """The firmware folder of each law on the paper scenario."""
    return nt.source_dir("paper", controller=_controller(request.param))


def test_every_law_has_a_firmware_step() -> None:
    """Every declared law renders a firmware folder with the same API, from its own
    generated controller, and its sampled-data loop is generated."""
    from ssmr_codegen.controllers import DECLARATIONS

    assert set(LAWS) == set(DECLARATIONS)
    api = None
    for law in LAWS:
        fw = writer.render("paper", controller=_controller(law))
        assert fw.law == law
        h = fw.files["ssmr_controller.h"]
        protos = re.findall(r"^\S[^\n]*\bssmr_\w+\([^;]*\);", h, re.M)
        api = api or protos
        assert protos == api, law  # the same init/step API, word for word
        own = laws.law(law)
        for name in own.foreign:  # another law's gains: no field, never read
            assert f" {name};" not in h
        for a in own.arrays:
            for n in a.names:
                assert f"#define SSMR_{a.prefix}_{n.upper()} " in h
        assert (build.GENERATED_DIR / f"{own.sampled}.c").exists()


# --- generation ----------------------------------------------------------------------------
def test_render_is_deterministic_and_headed(tmp_path: Path) -> None:
    fw = writer.render("paper")
    assert set(fw.files) == FILES
    # a fresh interpreter with another hash seed writes the same bytes
    code = (
        "import sys; from pathlib import Path; from ssmr_codegen.firmware import writer;"
        "writer.write(Path(sys.argv[1]), 'paper')"
    )
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    subprocess.run([sys.executable, "-c", code, str(tmp_path)], check=True, env=env)
    for name, text in fw.files.items():
        assert (tmp_path / name).read_text() == text, name
        head = text[:600]
        assert "do not edit" in head and fw.input_hash in head and "casadi 3.7.2" in head
        assert not re.search(r"20\d\d-\d\d-\d\d|\d\d:\d\d:\d\d", text), f"{name}: timestamp"
    assert fw.frozen_source == "controller_fast"  # the paper scenario is the fast point


def test_unknown_statement_is_refused() -> None:
    fn = tr.Function("f", "(x[1])->(y[1])", ("  a00=arg[0]? arg[0][0] : 0;", "  a01=erf(a00);"))
    with pytest.raises(tr.TransformError, match="erf"):
        tr.transform(fn, "g")
    fn = tr.Function("f", "(x[1])->(y[1])", ("  a00=arg[0]? arg[0][0] : 0;", "  a01=(a00%2);"))
    with pytest.raises(tr.TransformError):
        tr.transform(fn, "g")


def test_literals() -> None:
    assert tr.literal("9.9999999999999990e+299") == "SSMR_HUGE(9.9999999999999990e+299)"
    assert tr.literal("1e-06") == "SSMR_R(1.e-06)"
    assert tr.literal("1.") == "SSMR_R(1.)"


# --- the transformed law equals the generated code bit for bit ----------------------------
#: (generated file, function) of every function the firmware rewrites: each law's
#: controller (laws.py), the default's specialisation, the example's plant
_TRANSFORMED = (
    *((f"{laws.law(n).generated}.c", laws.law(n).function) for n in LAWS),
    ("ssmr_fast.c", "controller_fast"),
    ("ssmr_model.c", "plant_dynamics"),
)


def _shim(tmp: Path) -> ctypes.CDLL:
    """The transformed (unbound) laws and plant in double, with the template's macros."""
    tpl = (writer.TEMPLATES / "ssmr_controller.c.in").read_text()
    macros = tpl[tpl.index("#define SSMR_CAT_") : tpl.index("/* The control law")]
    macros = macros.replace("@HELPERS@", writer.SQ_HELPER)
    parts = ["#include <math.h>", "typedef double ssmr_real;", "#define SSMR_REAL double", macros]
    gen = build.GENERATED_DIR
    for file, name in _TRANSFORMED:
        fn = tr.extract((gen / file).read_text(), name)
        parts.append(tr.transform(fn, "law_" + name))
        ins, outs = tr._names(fn.signature)
        args = [f"in[{i}]" for i in range(len(ins))] + [f"out[{i}]" for i in range(len(outs))]
        parts.append(
            f"void t_{name}(const double *const in[], double *const out[]) "
            f"{{ law_{name}({', '.join(args)}); }}"
        )
    (tmp / "shim.c").write_text("\n".join(parts) + "\n")
    lib = tmp / "shim.so"
    cmd = [*build.compiler_command(), *build.cflags(), *nt.STRICT[1:], "-fPIC", "-shared"]
    subprocess.run([*cmd, "-o", str(lib), str(tmp / "shim.c"), "-lm"], check=True)
    return ctypes.CDLL(str(lib))


def _random_inputs(rng: np.random.Generator, f: build.CompiledFunction) -> list[np.ndarray]:
    """Generic points: valid gains and options, random states (some at exact zeros)."""
    vals = []
    for name, (r, c) in zip(f.input_names, f.input_shapes, strict=True):
        v = rng.normal(size=r * c)
        if name == "robot":
            v = np.array([0.55, 0.37, 0.315, 0.2, 116.0, 20.0, 9.81]) * rng.uniform(0.5, 2, 7)
            # the drive train: a gear ratio and an efficiency (the law's torque over N eta_g)
            v = np.concatenate([v, [rng.uniform(1.0, 30.0), rng.uniform(0.5, 1.0)]])
        elif name == "nominal":
            v = np.array([rng.uniform(0, 1), rng.uniform(0, 1), rng.uniform(-0.3, 0.3)])
        elif name == "gains":
            v = rng.uniform(0.1, 30, 18)
            v[[5, 6]] = rng.uniform(1.05, 1.95, 2)
            v[[11, 12]] = rng.uniform(0.05, 0.95, 2)
        elif name == "law_gains":  # a baseline's own gains: positive
            v = rng.uniform(0.1, 30, r * c)
        elif name == "options":
            # nominal_model, compensation, adaptation, friction, epsilon, kinematics (all four),
            # point_x, icr_margin, the X_ICR estimator's gains, command_filter, its bandwidth
            # and limits (low enough to be active at these states)
            v = np.array([rng.integers(2), rng.integers(3), rng.integers(3), rng.integers(2),
                          rng.uniform(0.001, 0.1), rng.integers(4), rng.uniform(-0.2, 0.2),
                          rng.uniform(0.0, 0.1), rng.uniform(1, 8), rng.uniform(0, 10),
                          rng.integers(2), rng.uniform(5, 30), rng.uniform(0.5, 2),
                          rng.uniform(0.5, 2), rng.uniform(1, 3), rng.uniform(1, 3)],
                         dtype=float)  # fmt: skip
            assert v.size == len(layout.OPTIONS)
        elif name == "friction":
            v = np.array([rng.integers(2), rng.uniform(0.001, 0.1)], dtype=float)
        elif name == "world":
            v = np.array([rng.uniform(0, 1), rng.uniform(0, 1), rng.uniform(-0.3, 0.3), 0.1])
        if rng.random() < 0.1 and name in ("eta", "xc", "q"):
            v[rng.integers(len(v))] = 0.0
        vals.append(v)
    return vals


def test_transformed_double_equals_generated_bit_for_bit(tmp_path: Path) -> None:
    shim = _shim(tmp_path)
    lib = build.load()
    rng = np.random.default_rng(16)
    for _, name in _TRANSFORMED:
        f = lib.function(name)
        t = getattr(shim, "t_" + name)
        for _ in range(400):
            inputs = _random_inputs(rng, f)
            ref = [o.copy() for o in f(*inputs)]
            outs = [np.zeros_like(o) for o in ref]
            arg = (ctypes.c_void_p * len(inputs))(*[a.ctypes.data for a in inputs])
            res = (ctypes.c_void_p * len(outs))(*[o.ctypes.data for o in outs])
            t(arg, res)
            for a, b in zip(ref, outs, strict=True):
                assert np.array_equal(a.view(np.uint64), b.view(np.uint64)), name


# --- strict builds ---------------------------------------------------------------------------
@pytest.mark.parametrize("cc", ["gcc", "clang"])
def test_strict_builds(law_src: Path, cc: str, tmp_path: Path) -> None:
    if not shutil.which(cc):
        pytest.skip(f"{cc} not installed (.ci/run installs it)")
    for real in ("double", "float"):
        for file in ("ssmr_controller.c", "ssmr_controller_frozen.c", "main.c", "example_plant.c",
                     "example_noise.c"):  # fmt: skip
            cmd = [cc, *nt.STRICT, "-O2", f"-DSSMR_REAL={real}", "-c", str(law_src / file)]
            r = subprocess.run([*cmd, "-o", str(tmp_path / "x.o")], capture_output=True, text=True)
            assert r.returncode == 0 and not r.stderr, f"{cc} {real} {file}:\n{r.stderr}"


def test_float_build_has_no_double_arithmetic(law_src: Path) -> None:
    """No double libm call or double literal is left for the float build to promote."""
    for file in ("ssmr_controller.c", "ssmr_controller_frozen.c"):
        text = (law_src / file).read_text()
        law = text[text.index("static void ssmr_law(") :]
        law = law[: law.index("\n}\n")]
        assert not re.search(r"\b(sqrt|pow|sin|cos|tanh|fabs|exp|log)\(", law)
        bare = re.sub(r"SSMR_(R|HUGE)\([^)]*\)", "", law)
        assert not re.search(r"(?<![\w\[])\d+\.\d*", bare)


def test_makefile_and_cmake_examples(src: Path, tmp_path: Path) -> None:
    work = tmp_path / "fw"
    shutil.copytree(src, work)
    out = {}
    for real, variant in (("double", "general"), ("float", "frozen")):
        subprocess.run(["make", "-s", "clean"], cwd=work, check=True)
        subprocess.run(["make", "-s", f"REAL={real}", f"VARIANT={variant}"], cwd=work, check=True)
        r = subprocess.run(["./ssmr_example", "10"], cwd=work, capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        assert f"{variant} build, {real}" in r.stdout
        out[real] = float(re.search(r"final tracked-point error = (\S+) m", r.stdout).group(1))
    assert out["double"] < 0.02 and abs(out["float"] - out["double"]) < 1e-3
    if shutil.which("cmake"):
        b = tmp_path / "cm"
        subprocess.run(
            ["cmake", "-S", str(work), "-B", str(b), "-DSSMR_REAL=float", "-DSSMR_FROZEN=ON"],
            check=True,
            capture_output=True,
        )
        subprocess.run(["cmake", "--build", str(b)], check=True, capture_output=True)
        r = subprocess.run([str(b / "ssmr_example"), "1"], capture_output=True, text=True)
        assert r.returncode == 0 and "frozen build, float" in r.stdout


def _example(src: Path, tmp: Path, real: str, extra: list[str]) -> Path:
    exe = tmp / f"ex_{real}"
    files = [str(src / f) for f in ("main.c", "example_plant.c", "example_noise.c",
                                    "ssmr_controller.c")]  # fmt: skip
    cmd = ["gcc", *nt.STRICT, "-O1", "-g", f"-DSSMR_REAL={real}", *extra, "-o", str(exe)]
    r = subprocess.run([*cmd, *files, "-lm"], capture_output=True, text=True)
    if r.returncode != 0 and "asan" in r.stderr:
        pytest.skip(f"sanitizer runtime missing: {r.stderr.strip()[:200]}")
    assert r.returncode == 0, r.stderr
    return exe


@pytest.mark.parametrize("real", ["double", "float"])
def test_asan_ubsan_clean(src: Path, tmp_path: Path, real: str) -> None:
    if not shutil.which("gcc"):
        pytest.skip("gcc not found")
    exe = _example(src, tmp_path, real, ["-fsanitize=address,undefined", "-fno-sanitize-recover"])
    r = subprocess.run([str(exe), "2"], capture_output=True, text=True)
    assert r.returncode == 0 and "runtime error" not in r.stderr, r.stderr


def test_valgrind_clean(src: Path, tmp_path: Path) -> None:
    if not shutil.which("valgrind") or not shutil.which("gcc"):
        pytest.skip("valgrind or gcc not found")
    exe = _example(src, tmp_path, "float", [])
    cmd = ["valgrind", "--error-exitcode=9", "--leak-check=full", "-q", str(exe), "0.5"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


# --- the discrete step --------------------------------------------------------------------
@pytest.mark.parametrize(
    ("variant", "settings"),
    [
        ("general", {}),
        ("frozen", {}),
        ("general", {"tau_max": 150.0, "tau_rate_max": 2e4}),
        ("general", {"tau_max": 150.0, "anti_windup": 0}),
    ],
)
@pytest.mark.parametrize("law", LAWS)
def test_firmware_equals_python_rule(law: str, variant: str, settings: dict[str, float]) -> None:
    """The C step in double equals the same discrete rule in Python over the toolkit's
    compiled controller (the law's own), bit for bit, over the paper scenario's first 2 s."""
    fw = nt.FirmwareController(variant, "double", controller=_controller(law))
    assert fw.init(**settings) == nt.OK
    p = writer.scenario_for("paper", _controller(law)).law_params()
    py = nt.PythonStep(
        p,
        tau_max=settings.get("tau_max", registry.NO_TAU_LIMIT),
        tau_rate_max=settings.get("tau_rate_max", 0.0),
        anti_windup=bool(settings.get("anti_windup", 1)),
        variant="fast" if variant == "frozen" else "generic",
        law=law,
    )
    a = nt.closed_loop(fw.step, T=2.0)
    b = nt.closed_loop(py.step, T=2.0)
    assert (a["status"] == nt.OK).all()
    assert np.array_equal(a["x"], b["x"]) and np.array_equal(a["tau"], b["tau"])
    assert np.array_equal(fw.xc, py.xc)
    if "tau_max" in settings:
        assert np.abs(a["tau"]).max() <= settings["tau_max"]
        assert (np.abs(a["tau"]) == settings["tau_max"]).any()  # the limit was reached


@pytest.mark.parametrize("law", LAWS)
def test_float_controller_within_1mm_of_double(law: str) -> None:
    """Controller in float, plant in double: no NaN, tracked-point error within 1 mm of the
    all-double run after 5 s (first 20 s of the paper scenario, across the mu_x step)."""
    runs = {}
    for real in ("double", "float"):
        fw = nt.FirmwareController("general", real, controller=_controller(law))
        assert fw.init() == nt.OK
        runs[real] = nt.closed_loop(fw.step, T=20.0)
    d, f = runs["double"], runs["float"]
    assert np.isfinite(f["x"]).all() and (f["status"] == nt.OK).all()
    after = d["t"] >= 5.0
    assert np.abs(f["e_pos"] - d["e_pos"])[after].max() < 1e-3


@pytest.mark.parametrize("law", LAWS)
def test_anti_windup_direction_matches_the_law(law: str) -> None:
    """The sign table of the step (one for every law): d tau_i / d x_c,k = TAU_SIGN[i][j] *
    dir_k * (positive), with dir = 1 for e_z and for b_hat with the as-printed compensation,
    sign(S_j) else (a baseline's torque does not depend on b_hat). Central differences of
    the law's compiled controller at random points."""
    own = laws.law(law)
    f = build.load().controller_function("generic" if own.fast else law)
    rng = np.random.default_rng(3)
    p = writer.scenario_for("paper", _controller(law)).law_params()
    # the arguments after the shared robot, nominal, gains, options (a baseline's law_gains)
    extra = [p[a.offset : a.offset + len(a.names)] for a in own.arrays[4:]]
    nr, nn, ng = len(layout.ROBOT), len(layout.NOMINAL), len(layout.GAINS)
    tau_sign = ((1, -1), (1, 1))
    checked = set()
    for _ in range(60):
        options = p[nr + nn + ng : nr + nn + ng + len(layout.OPTIONS)].copy()
        options[1] = rng.integers(3)  # compensation
        options[5] = rng.integers(2)  # kinematics
        q, eta = rng.normal(size=3), rng.uniform(0.2, 1, 2)
        # the law's integrators, then the X_ICR estimator near the robot and X_ICR0 and the
        # command filter at eta (the states anti-windup never freezes)
        est = [*(q[:2] + rng.normal(size=2) * 0.01), p[nr + 2]]
        xc = np.concatenate([rng.normal(size=2) * 0.1, rng.uniform(0, 3, 4), est, eta])
        args = [q, eta, rng.normal(size=3), np.array([0.5, 0.2, 0.0, 0.0]), xc, p[:nr],
                p[nr : nr + nn], p[nr + nn : nr + nn + ng], options, *extra]  # fmt: skip
        out = f(*args)
        S = out[2].copy()
        for k in range(layout.N_XC_WINDUP):
            j = k % 2
            hstep = 1e-6
            plus, minus = [a.copy() for a in args], [a.copy() for a in args]
            plus[4][k] += hstep
            minus[4][k] -= hstep
            d = (f(*plus)[0].copy() - f(*minus)[0].copy()) / (2 * hstep)
            direction = 1.0 if (k < 2 or options[1] == 0) else float(np.sign(S[j]))
            for i in range(2):
                if abs(d[i]) > 1e-6:
                    assert np.sign(d[i]) == tau_sign[i][j] * direction, (k, i, options, d)
                    checked.add((k, i))
    # not vacuous: the torque moved with e_z at some points (smc's only inside its boundary
    # layer |S| < phi, which these random points mostly miss on the forward channel)
    assert any(k < 2 for k, _ in checked), checked


def test_anti_windup_limits_the_integral_state() -> None:
    """Saturated at 150 N m: with conditional integration e_z and b_hat stay smaller than
    with plain integration, and the torque never exceeds the limit."""
    peak = {}
    for aw in (1, 0):
        fw = nt.FirmwareController("general", "double")
        assert fw.init(tau_max=150.0, anti_windup=aw) == nt.OK
        xcs = []

        def step(
            y: np.ndarray, r: np.ndarray, fw: nt.FirmwareController = fw, xcs: list = xcs
        ) -> tuple[int, np.ndarray]:
            out = fw.step(y, r)
            xcs.append(fw.xc)
            return out

        run = nt.closed_loop(step, T=3.0)
        assert np.abs(run["tau"]).max() <= 150.0 and np.isfinite(run["x"]).all()
        peak[aw] = np.abs(np.array(xcs)).max(axis=0)
    assert (peak[1] <= peak[0]).all() and (peak[1] < peak[0]).any()


# --- bad input ------------------------------------------------------------------------------
Y0 = np.array([2.0, 1.0, 0.78, 0.3, 0.1])
R0 = np.array([2.01, 1.0, 0.8, 0.5, 0.2, 0.0, 0.0])


@pytest.mark.parametrize("variant", ["general", "frozen"])
@pytest.mark.parametrize("real", ["double", "float"])
@pytest.mark.parametrize("law", LAWS)
def test_bad_measurement_and_reference(law: str, variant: str, real: str) -> None:
    fw = nt.FirmwareController(variant, real, controller=_controller(law))
    assert fw.init(hold_periods=3) == nt.OK
    status, tau_good = fw.step(Y0, R0)
    assert status == nt.OK and np.isfinite(tau_good).all()
    xc = fw.xc
    bad_cases = [
        (np.array([np.nan, *Y0[1:]]), R0, nt.E_MEASUREMENT),
        (np.array([*Y0[:3], np.inf, Y0[4]]), R0, nt.E_MEASUREMENT),
        (np.array([*Y0[:4], 60.0]), R0, nt.E_MEASUREMENT),  # |omega| > meas_omega_max
        (Y0, np.array([*R0[:3], 100.0, *R0[4:]]), nt.E_REFERENCE),  # |v_ref| > 50 m/s
        (Y0, np.array([*R0[:6], np.nan]), nt.E_REFERENCE),
    ]
    for k, (y, r, code) in enumerate(bad_cases):
        status, tau = fw.step(y, r)
        assert status == code, fw.status_name(status)
        # held for hold_periods = 3 consecutive rejections, then zero
        expect = tau_good if k < 3 else np.zeros(2)
        assert np.array_equal(tau, expect), (k, tau)
        assert np.array_equal(fw.xc, xc)  # the state is unchanged
    assert fw.status_name(nt.E_MEASUREMENT) == "measurement"
    # the next good period continues from the last good state
    status, tau = fw.step(Y0, R0)
    assert status == nt.OK and np.isfinite(tau).all() and fw.state.held == 0


@pytest.mark.parametrize("law", LAWS)
def test_hold_zero_periods_gives_zero_torque(law: str) -> None:
    fw = nt.FirmwareController("general", "double", controller=_controller(law))
    assert fw.init(hold_periods=0) == nt.OK
    fw.step(Y0, R0)
    status, tau = fw.step(np.full(5, np.nan), R0)
    assert status == nt.E_MEASUREMENT and np.array_equal(tau, np.zeros(2))


@pytest.mark.parametrize("variant", ["general", "frozen"])
@pytest.mark.parametrize("law", LAWS)
def test_bad_params_name_the_field(law: str, variant: str) -> None:
    fw = nt.FirmwareController(variant, "double", controller=_controller(law))
    fields = writer.all_fields(writer.scenario_for("paper", _controller(law)))
    for idx, field in enumerate(fields):
        fw.lib.ssmr_config_default(ctypes.byref(fw.config))
        bad = math.nan if field.kind == "real" else int(field.hi) + 1
        code = fw.init(**{field.name: bad})
        assert code == nt.E_PARAM + idx, field.name
        assert fw.lib.ssmr_param_name(code).decode() == field.name
    fw.lib.ssmr_config_default(ctypes.byref(fw.config))
    assert fw.init(x_icr0=0.5) == nt.E_PARAM + [f.name for f in fields].index("x_icr0")
    fw.lib.ssmr_config_default(ctypes.byref(fw.config))
    code = fw.init(k_x=1.6)  # in range: the general build takes it, the frozen one refuses
    assert (code == nt.OK) == (variant == "general")
    assert fw.lib.ssmr_param_name(nt.OK) is None


# --- measurements ---------------------------------------------------------------------------
@pytest.mark.parametrize("law", LAWS)
def test_instruction_budget(law: str) -> None:
    """Every law's step fits the NTSMC's budget (the baselines measured 804-1075 frozen,
    933-1456 general at -O2, double: docs/real_robot.md)."""
    if not shutil.which("valgrind"):
        pytest.skip("valgrind not found")
    c = _controller(law)
    # The robust kinematic loop (point, icr_estimate, the command filter) selects its terms
    # with exact 0/1 weights, so that the com and icr_point results stay bit-identical; a C
    # compiler may not fold x * 0.0 under IEEE rules, so the frozen step still computes the
    # estimator, lead point and filter when they are off: 811 -> 1147 instructions frozen,
    # 1709 -> 2089 general (-O3). The budgets of the step without them were 900 and 1800
    # (bench_targets keeps those targets, reported as missed); folding the weights with
    # selects that vanish once the options are literals is what would win them back.
    assert nt.instructions_per_step("frozen", "double", controller=c) <= 1200
    assert nt.instructions_per_step("general", "double", opt="-O3", controller=c) <= 2150


def test_cortex_m4f_cross_build() -> None:
    fp = nt.arm_footprint("frozen")
    if fp is None:
        pytest.skip("arm-none-eabi-gcc not installed")
    assert fp["data"] == 0 and fp["bss"] == 0  # no mutable static state
    assert 0 < fp["stack_max"] < 1024
    # truly single precision: only float libm calls, no soft-float double helpers
    assert not [u for u in fp["undefined"] if u.startswith("__aeabi_d") or u in ("sin", "pow")]


def test_frozen_build_of_a_general_scenario(tmp_path: Path) -> None:
    """A scenario outside the fast point (corrected: icr_point tracking) freezes the general
    controller instead; it still builds strictly and tracks."""
    fw = writer.write(tmp_path, "corrected")
    assert fw.frozen_source == "controller"
    cc = shutil.which("clang") or "gcc"
    for real in ("double", "float"):
        exe = tmp_path / f"ex_{real}"
        files = [str(tmp_path / f) for f in ("main.c", "example_plant.c", "example_noise.c")]
        files.append(str(tmp_path / "ssmr_controller_frozen.c"))
        cmd = [cc, *nt.STRICT, "-O2", f"-DSSMR_REAL={real}", "-o", str(exe), *files, "-lm"]
        subprocess.run(cmd, check=True)
        r = subprocess.run([str(exe), "10"], capture_output=True, text=True, check=True)
        err = float(re.search(r"final tracked-point error = (\S+) m", r.stdout).group(1))
        assert err < 0.005


@pytest.mark.parametrize("controller", ["foo", "", "ntsmc;rm"])
def test_unknown_controller_is_one_line_exit_2(
    controller: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "fw"
    assert writer.main(["--controller", controller, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"--controller {controller}: is not a law or preset" in err
    assert "smc" in err and not out.exists()


def test_controller_option_writes_that_laws_step(tmp_path: Path) -> None:
    """``--controller smc`` writes the smc step (marker and README say so) with the same
    files as the default's, and builds with the example."""
    out = tmp_path / "fw"
    assert writer.main(["--controller", "smc", "--out", str(out)]) == 0
    assert {p.name for p in out.iterdir()} == FILES | {writer.MARKER}
    marker = json.loads((out / writer.MARKER).read_text())
    assert marker["controller"] == "smc"
    assert "CONTROLLER=smc" in (out / "README.md").read_text()
    h = (out / "ssmr_controller.h").read_text()
    assert " smc_lambda_1;" in h and " beta_1;" not in h
