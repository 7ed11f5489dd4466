"""Generated C: translator coverage, headers, and every compiled function checked at random
points against the NumPy hand formulas, CasADi's interpreted Function and SymPy."""

from __future__ import annotations

import itertools
import re
from functools import cache
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
import sympy as sp
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import hand
from ssmr_codegen import build, layout
from ssmr_codegen.codegen import emit, functions
from ssmr_codegen.codegen.translate import Translator, UnsupportedConstructError
from ssmr_codegen.controllers import BASELINES

ROOT = Path(__file__).resolve().parents[1]
RTOL = 1e-10
N_POINTS = 1000


#: the SymPy side of every Function built from SymPy, filled by casadi_functions()
SPECS: functions.Specs = {}


@cache
def casadi_functions() -> dict[str, ca.Function]:
    return {f.name(): f for s in functions.all_sets(SPECS) for f in s.functions}


@cache
def lib() -> build.Library:
    return build.load()


@cache
def sympy_function(name: str):
    casadi_functions()
    inputs, outputs = SPECS[name]
    syms = [s for _, group in inputs for s in group]
    return sp.lambdify(syms, [expr for _, expr in outputs], modules="numpy")


def _close(got: np.ndarray, want: np.ndarray, what: str) -> None:
    got, want = np.ravel(got), np.ravel(want)
    scale = max(1.0, float(np.max(np.abs(want))))
    np.testing.assert_allclose(got, want, rtol=RTOL, atol=RTOL * scale, err_msg=what)


# --- translator -------------------------------------------------------------------------------
def test_translator_covers_the_constructs_of_the_derivation() -> None:
    x, y, p = sp.symbols("x y p", real=True)
    exprs = [
        sp.sign(x) * sp.Abs(y) ** p,
        sp.sin(x) * sp.cos(y) + sp.tan(x / 3),
        sp.tanh(x / 0.1) + sp.exp(-(x**2)) + sp.log(1 + y**2),
        sp.sqrt(1 + x**2) + x**-1 + x**-2 + x**3 + sp.Rational(1, 3) * y,
        sp.Piecewise((x, y < 0.5), (2 * x, y < 1.5), (-x, True)),
        sp.Heaviside(x) + sp.Heaviside(y, 0.25),
        sp.Min(x, y, 1) + sp.Max(-1, sp.Min(1, x / p)),
        sp.atan2(y, x) + sp.pi,
    ]
    X, Y, P = ca.SX.sym("x"), ca.SX.sym("y"), ca.SX.sym("p")
    tr = Translator({x: X, y: Y, p: P})
    f = ca.Function("f", [X, Y, P], [ca.vertcat(*[tr(e) for e in exprs])])
    g = sp.lambdify((x, y, p), exprs, modules="numpy")
    rng = np.random.default_rng(3)
    for _ in range(200):
        xv, yv, pv = (
            rng.uniform(0.2, 2.0) * rng.choice([-1, 1]),
            rng.uniform(-2, 2),
            rng.uniform(0.5, 2),
        )
        _close(np.array(f(xv, yv, pv)), np.array(g(xv, yv, pv), dtype=float), "translator")


def _pow_calls(f: ca.Function) -> int:
    return sum(
        f.instruction_id(k) in (ca.OP_POW, ca.OP_CONSTPOW) for k in range(f.n_instructions())
    )


def test_half_integer_powers_are_sqrt_times_an_integer_power() -> None:
    x = sp.Symbol("x", real=True)
    b = sp.Abs(x)
    exprs = [b ** sp.Rational(1, 2), b ** sp.Rational(3, 2), b ** sp.Rational(5, 2),
             b ** sp.Rational(-3, 2), sp.sign(x) * b ** sp.Rational(3, 2)]  # fmt: skip
    X = ca.SX.sym("x")
    tr = Translator({x: X})
    f = ca.Function("f", [X], [ca.vertcat(*[tr(e) for e in exprs])])
    assert _pow_calls(f) == 0
    ops = [f.instruction_id(k) for k in range(f.n_instructions())]
    assert ops.count(ca.OP_SQRT) == 1  # one sqrt, shared
    g = sp.lambdify(x, exprs, modules="numpy")
    for xv in (-2.5, -0.3, 0.7, 1.0, 4.0, 1e-8):
        _close(np.array(f(xv)), np.array(g(xv), dtype=float), f"half powers at {xv}")
    got = np.array(f(0.0)).ravel()
    assert np.all(got[[0, 1, 2, 4]] == 0.0) and np.isinf(got[3])


def test_complementary_powers_share_one_pow_and_are_exact_at_zero() -> None:
    """b^(2 - g) = b / b^(g - 1) when g - 1 is declared in (0, 1); 0 at b = 0."""
    x, g = sp.Symbol("x", real=True), sp.Symbol("g", positive=True)
    b = sp.Abs(x)
    exprs = [b ** (g - 1), sp.sign(x) * b ** (2 - g), b**g]
    X, G = ca.SX.sym("x"), ca.SX.sym("g")
    tr = Translator({x: X, g: G})
    tr.share_powers(exprs, [g - 1])
    f = ca.Function("f", [X, G], [ca.vertcat(*[tr(e) for e in exprs])])
    assert _pow_calls(f) == 1
    lam = sp.lambdify((x, g), exprs, modules="numpy")
    for xv in (-2.0, -1e-300, 1e-12, 0.3, 5.0):
        for gv in (1.01, 1.5, 1.99):
            _close(np.array(f(xv, gv)), np.array(lam(xv, gv), dtype=float), f"{xv}, {gv}")
    assert np.all(np.array(f(0.0, 1.5)).ravel() == 0.0)
    undeclared = Translator({x: X, g: G})
    undeclared.share_powers(exprs)  # without the range, b^(2-g) keeps its own pow()
    h = ca.Function("h", [X, G], [ca.vertcat(*[undeclared(e) for e in exprs])])
    assert _pow_calls(h) == 2


def test_piecewise_has_one_select_per_branch_and_picks_exactly() -> None:
    """A three-way option choice: three if_else_zero (the nested fold had four), the first
    true condition wins, and the value is the chosen branch's, bit for bit."""
    x, y, s = sp.symbols("x y s", real=True)
    choice = sp.Piecewise((sp.sin(x) * y, s < 0.5), (x / y, s < 1.5), (sp.tanh(x - y), True))
    overlapping = sp.Piecewise((x, s < 0.5), (y, s < 1.5), (-x, True))
    X, Y, S = ca.SX.sym("x"), ca.SX.sym("y"), ca.SX.sym("s")
    tr = Translator({x: X, y: Y, s: S})
    f = ca.Function("f", [X, Y, S], [tr(choice), tr(overlapping)])
    ops = [f.instruction_id(k) for k in range(f.n_instructions())]
    assert ops.count(ca.OP_IF_ELSE_ZERO) == 6  # three per choice
    branches = [lambda a, b: np.sin(a) * b, lambda a, b: a / b, lambda a, b: np.tanh(a - b)]
    for sv, k in ((-3.0, 0), (0.0, 0), (0.4, 0), (0.5, 1), (1.0, 1), (1.5, 2), (2.0, 2)):
        for xv, yv in ((0.3, -1.7), (-2.0, 0.25), (1e-300, 3.0)):
            got, first = (float(v) for v in f(xv, yv, sv))
            assert got == branches[k](xv, yv), (sv, xv, yv)
            assert first == (xv, yv, -xv)[k]


def test_chosen_option_translates_only_its_branch() -> None:
    """With the selector's value given, a choice by it is its branch alone (no select);
    a choice that also depends on another symbol, or whose branch is an inverse (CasADi
    would fold the product around it into a division), is still decided at run time."""
    x, y, s = sp.symbols("x y s", real=True)
    X, Y, S = ca.SX.sym("x"), ca.SX.sym("y"), ca.SX.sym("s")
    by_s = sp.Piecewise((sp.sin(x), s < 0.5), (sp.cos(x) * y, s < 1.5), (x - y, True))
    mixed = sp.Piecewise((x, (s < 0.5) & (y > 0)), (y, True))
    inverse = x * sp.Piecewise((sp.Float(1e300), s < 0.5), (1 / y, True))

    def selects(tr: Translator, e: sp.Expr) -> int:
        f = ca.Function("f", [X, Y, S], [tr(e)])
        return [f.instruction_id(k) for k in range(f.n_instructions())].count(ca.OP_IF_ELSE_ZERO)

    for v, want in ((0, sp.sin(x)), (1, sp.cos(x) * y), (2, x - y)):
        tr = Translator({x: X, y: Y, s: S}, chosen={s: sp.Integer(v)})
        assert selects(tr, by_s) == 0
        assert ca.is_equal(tr(by_s), Translator({x: X, y: Y})(want), 10)
        assert selects(tr, mixed) == 2
    assert selects(Translator({x: X, y: Y, s: S}), by_s) == 3
    runtime = Translator({x: X, y: Y, s: S})(inverse)
    at_1 = Translator({x: X, y: Y, s: S}, chosen={s: sp.Integer(1)})(inverse)
    assert ca.is_equal(at_1, runtime, 10)  # x * inv(y), not x / y
    at_0 = Translator({x: X, y: Y, s: S}, chosen={s: sp.Integer(0)})(inverse)
    assert ca.is_equal(at_0, X * 1e300, 10)


def test_translator_names_an_unknown_construct() -> None:
    x = sp.Symbol("x")
    tr = Translator({x: ca.SX.sym("x")})
    with pytest.raises(UnsupportedConstructError, match="besselj"):
        tr(sp.besselj(0, x))
    with pytest.raises(UnsupportedConstructError, match="free symbol z"):
        tr(sp.Symbol("z") + x)


# --- generated files ---------------------------------------------------------------------------
GENERATED = sorted((ROOT / "generated").glob("*.[ch]"))


@pytest.mark.parametrize("path", GENERATED, ids=lambda p: p.name)
def test_generated_file_header(path: Path) -> None:
    text = path.read_text()
    head = text[:4000]
    assert head.startswith(f"/* {emit.HEADER_MARK}")
    assert re.search(r"inputs sha256: [0-9a-f]{64}", head)
    assert "sympy 1.14.0" in head and "casadi 3.7.2" in head
    assert "SX instructions" in head or "MX nodes" in head
    assert not re.search(r"\b(19|20)\d\d-\d\d-\d\d\b|\d\d:\d\d:\d\d", text), "timestamp"
    # the sampled loop embeds the firmware step, which needs NULL (<stddef.h>)
    allowed = {"math.h", "stddef.h"} if path.name.startswith("ssmr_sampled") else {"math.h"}
    assert set(re.findall(r"#include\s*<([^>]+)>", text)) <= allowed
    assert not re.search(r'#include\s*"', text)


def test_loaded_library_was_built_from_these_sources() -> None:
    """The hash compiled into the loaded library is the hash of today's sources (asked from
    the binary, not from the stamp the loader writes), for every generated file."""
    from ssmr_codegen import generate

    want = {
        "generator": "ssmr_codegen",
        "inputs_sha256": generate.input_hash(),
        "tools": generate.tool_versions(),
    }
    for file in generate.GENERATED_FILES:
        assert lib().provenance(file) == want, file


# --- compiled functions at random points ------------------------------------------------------
unit = st.floats(-1.0, 1.0, allow_nan=False, allow_subnormal=False)
angle = st.floats(-np.pi, np.pi)
pos = st.floats(0.0, 2.0)
frac = st.floats(0.05, 0.95)
#: (nominal_model, compensation, adaptation, friction, kinematics); epsilon goes in between
options_st = st.tuples(st.sampled_from((0.0, 1.0)), st.sampled_from((0.0, 1.0, 2.0)),
                       st.sampled_from((0.0, 1.0, 2.0)), st.sampled_from((0.0, 1.0)),
                       st.sampled_from((0.0, 1.0, 2.0, 3.0)),
                       st.sampled_from((0.0, 1.0)))  # fmt: skip
#: point_x, icr_margin, icr_observer_gain, icr_adaptation_gain (kinematics point, icr_estimate)
ROBUST = (0.12, 0.05, 4.0, 5.0)
#: the command filter's bandwidth and limits, low enough to be active at the drawn states
FILTER = (20.0, 0.8, 0.6, 1.5, 2.0)


def _options(opts: tuple[float, ...], eps: float = 0.05) -> np.ndarray:
    """The packed options vector (layout.OPTIONS) from a draw of ``options_st``
    (nominal_model, compensation, adaptation, friction, kinematics[, command_filter])."""
    cf = opts[5] if len(opts) > 5 else 0.0
    return np.array([*opts[:4], eps, opts[4], *ROBUST, cf, *FILTER])


def _xc(xc: np.ndarray) -> np.ndarray:
    """x_c (11) from a draw of 11 in [-1, 1]: b_hat >= 0, x_icr_hat within (-a, b)."""
    xc = xc.copy()
    xc[2:6] = np.abs(xc[2:6])
    xc[8] = 0.3 * xc[8]
    return xc


def _vec(n: int, elem: st.SearchStrategy[float] = unit) -> st.SearchStrategy[np.ndarray]:
    return st.lists(elem, min_size=n, max_size=n).map(np.array)


ROBOT, NOMINAL, GAINS = hand.PAPER_ROBOT, hand.PAPER_NOMINAL, hand.PAPER_GAINS
#: the true plant's mass (kg) and yaw inertia (kg m^2): not the robot's 116 kg, 20 kg m^2, so
#: a plant that read the controller's m, I (or a controller that read the plant's) is seen
PLANT_M, PLANT_I = 131.0, 23.5


def _three_ways(name: str, args: list[np.ndarray], want: list[np.ndarray | None]) -> None:
    """Compiled C == hand formula, == CasADi interpreted, == SymPy (where it is built from it).

    ``want`` holds one expected value per output; None marks an output not compared here.
    """
    got = [o.copy() for o in lib().function(name)(*args)]
    assert len(want) == len(got), f"{name}: {len(got)} outputs, {len(want)} expected values"
    for out, (g, w) in enumerate(zip(got, want, strict=True)):
        if w is not None:
            _close(g, w, f"{name} output {out}: C vs hand formula")
    interp = casadi_functions()[name](*args)
    interp = interp if isinstance(interp, tuple | list) else [interp]
    for g, i in zip(got, interp, strict=True):
        _close(g, np.array(i).ravel(order="F"), f"{name}: C vs CasADi interpreted")
    flat = [float(v) for a in args for v in np.ravel(a, order="F")]
    casadi_functions()
    if name in SPECS:
        for g, s in zip(got, sympy_function(name)(*flat), strict=True):
            _close(g, np.asarray(s, dtype=float), f"{name}: C vs SymPy")
    elif name == "plant_dynamics":  # M~ and the forcing from SymPy, solved here
        M, f = (np.asarray(a, dtype=float) for a in sympy_function("plant_mass_forcing")(*flat))
        _close(got[0], np.linalg.solve(M, f.ravel()), f"{name}: C vs SymPy")


@settings(max_examples=N_POINTS)
@given(_vec(3), _vec(2), _vec(3), _vec(4), _vec(11), options_st, frac)
def test_controller(q, eta, q_ref, ref, xc, opts, x0_frac) -> None:
    q[2] *= np.pi
    options = _options(opts)
    nominal = np.array([0.15, 0.35, -ROBOT[0] + x0_frac * (ROBOT[0] + ROBOT[1])])
    xc = _xc(xc)
    h = hand.controller(
        q,
        eta,
        q_ref,
        ref,
        xc[0:2],
        xc[2:4],
        xc[4:6],
        ROBOT,
        nominal,
        GAINS,
        options,
        xc[6:9],
        xc[9:11],
    )
    # With the command filter on, e_z_dot = eta_cf - eta: SymPy's evaluation forms it as
    # z_raw + (eta_cf - z_raw) - eta, a few ulps of z_raw from the C's, and |e_z_dot|^(2-gamma)
    # turns ulps at e_z_dot ~ 0 into ~1e-8 (see test_lumped_uncertainty_and_surface_rate).
    assume(not (options[10] >= 0.5 and np.any(np.abs(h["e_z_dot"]) < 1e-6)))
    want = [h["tau"], np.concatenate([h["e_z_dot"], h["b0_hat_dot"], h["b1_hat_dot"],
                                      h["est_dot"], h["cmd_dot"]]), h["S"],
            h["z_c_dot"], h["e"], h["z_c_ddot"]]  # fmt: skip
    _three_ways("controller", [q, eta, q_ref, ref, xc, ROBOT, nominal, GAINS, options], want)
    _three_ways("surface", [q, eta, q_ref, ref, xc, GAINS, nominal, options], [h["S"]])


mass = st.floats(20.0, 300.0)
inertia = st.floats(2.0, 60.0)


@settings(max_examples=N_POINTS)
@given(_vec(2), _vec(2), _vec(2), frac, unit, pos, pos, st.sampled_from((0.0, 1.0)), angle,
       mass, inertia)  # fmt: skip
def test_plant(eta, tau, tau_d, s, x_icr_dot, mu_x, mu_y, fric, theta, m_p, I_p) -> None:
    tau = 200 * tau
    x_icr = -ROBOT[0] + s * (ROBOT[0] + ROBOT[1])
    world = np.array([mu_x, mu_y, x_icr, x_icr_dot])
    plant = np.array([fric, 0.05, m_p, I_p, 1.0])  # the gear: 1, 1 (tests/test_gear.py)
    # the plant moves with its own m, I; robot gives it geometry and gravity only
    true = hand.true_robot(ROBOT, plant)
    want = hand.eta_dot(eta, tau, tau_d, x_icr, x_icr_dot, mu_x, mu_y, true, fric, 0.05)
    _three_ways("plant_dynamics", [eta, tau, tau_d, world, ROBOT, plant], [want])
    M = hand.M_tilde(x_icr, true)
    f = M @ want
    _three_ways("plant_mass_forcing", [eta, tau, tau_d, world, ROBOT, plant], [M, f])
    q = np.array([0.3, -0.2, theta])
    _three_ways("kinematics", [q, eta, np.array([x_icr])], [hand.S_matrix(theta, x_icr) @ eta])
    v_ref, w_ref = eta
    _three_ways(
        "reference",
        [q, np.array([v_ref, w_ref])],
        [np.array([v_ref * np.cos(theta), v_ref * np.sin(theta), w_ref])],
    )


@settings(max_examples=N_POINTS)
@given(_vec(3), _vec(2), _vec(2), _vec(2), options_st, _vec(3), _vec(4), frac, _vec(11))
def test_lumped_uncertainty_and_surface_rate(q, eta, tau, eta_dot, opts, q_ref, ref, s, xc) -> None:
    options = _options(opts)
    tau = 200 * tau
    M0, C0, R0 = hand.nominal_terms(q, eta, ROBOT, NOMINAL, options)
    rho = hand.B_tilde(ROBOT) @ tau - M0 @ eta_dot - C0 @ eta - R0
    _three_ways("lumped_uncertainty", [q, eta, tau, eta_dot, ROBOT, NOMINAL, options], [rho])
    x_icr = -ROBOT[0] + s * (ROBOT[0] + ROBOT[1])
    # the tracked point and its rate along the true kinematics (true x_icr)
    xc = _xc(xc)
    _, _, zc, zcdd = hand.selected_loop(q, eta, q_ref, ref, GAINS, NOMINAL, options, xc[6:9], x_icr)
    zc, zcdd, _ = hand.command_filter(zc, zcdd, options, xc[9:11])
    w_z = zc - eta
    assume(not (options[10] >= 0.5 and np.any(np.abs(w_z) < 1e-6)))  # as in test_controller
    # d/dw |w|^(gamma-1) is unbounded at w = 0: where w_z is a few ulps from 0, two correct
    # evaluations that round w_z differently (0 vs 1e-16) differ by ~|1e-16|^0.5 = 1e-8 in
    # S_dot. Such points say nothing about the code; w_z exactly 0 is still covered.
    assume(not np.any((np.abs(w_z) > 0) & (np.abs(w_z) < 1e-9)))
    beta, gam = GAINS[3:5], GAINS[5:7]
    S_dot = beta * w_z + gam * np.abs(w_z) ** (gam - 1) * (zcdd - eta_dot)
    args = [q, eta, q_ref, ref, eta_dot, np.array([x_icr]), GAINS, NOMINAL, options, xc]
    _three_ways("surface_rate", args, [S_dot])


@settings(max_examples=N_POINTS)
@given(_vec(2), _vec(2), _vec(11), _vec(6), _vec(4, pos), _vec(2, st.floats(0.1, 30.0)))
def test_lyapunov(S, S_dot, xc, xc_dot, bounds, alpha) -> None:
    V, V_dot = hand.lyapunov(S, S_dot, xc, xc_dot, bounds, alpha)
    _three_ways(
        "lyapunov", [S, S_dot, xc, xc_dot, bounds, alpha], [np.array([V]), np.array([V_dot])]
    )


def _params(options: np.ndarray, plant_friction: float) -> np.ndarray:
    plant = [plant_friction, 0.05, PLANT_M, PLANT_I, 1.0]
    return np.concatenate([ROBOT, NOMINAL, GAINS, options, plant])


#: generic values, bounded away from zero: an RK4 step near e_z_dot = 0 (where the law has
#: the non-Lipschitz |e_z_dot|^(2-gamma)) or near a friction switch amplifies rounding.
generic = st.floats(0.05, 1.0) | st.floats(-1.0, -0.05)


@settings(max_examples=N_POINTS)
@given(_vec(19), _vec(10), options_st, st.sampled_from((0.0, 1.0)), frac, _vec(19, generic))
def test_closed_loop_and_rk4_step(x, w, opts, fric, s, x_generic) -> None:
    x[8:] = _xc(x[8:])
    w[0:2] = np.abs(w[0:2])
    w[2] = -ROBOT[0] + s * (ROBOT[0] + ROBOT[1])
    p = _params(_options(opts), fric)
    # the filter's state equal to eta makes e_z_dot a few ulps from 0 (see test_controller)
    assume(not (len(opts) > 5 and opts[5] >= 0.5 and np.any(np.abs(x[17:19] - x[6:8]) < 1e-6)))
    x_dot, y = hand.closed_loop(x, w, p)
    _three_ways("closed_loop", [x, w, p], [x_dot, y])
    # For the step: generic states and smooth friction (see ``generic``), the command
    # filter's state away from eta
    x = x_generic
    x[8:] = _xc(x[8:])
    x[17:19] = x[6:8] + 0.25
    p = _params(_options((*opts[:3], 1.0, *opts[4:])), 1.0)
    W = np.column_stack([w, w, w])
    x_next, y0 = hand.rk4_step(x, W, 1e-3, p)
    _three_ways("rk4_step", [x, W, np.array([1e-3]), p], [x_next, y0])


#: a state and w away from every switch (velocities, errors and estimates all nonzero)
_X = np.array([2.1, 0.9, 0.7, 0.2, 0.1, 0.3, 0.45, 0.12, 0.03, -0.02, 0.4, 0.25, 0.15, 0.35,
               2.05, 0.95, -0.1, 0.4, 0.1])  # fmt: skip
_W = np.array([0.18, 0.39, -0.15, 0.01, 3.0, 3.0, 0.45, 0.17, 0.05, 0.02])


def _with(p: np.ndarray, **values: float) -> np.ndarray:
    q = p.copy()
    for name, v in values.items():
        q[layout.PARAMS.index(name)] = v
    return q


@pytest.mark.parametrize("law", ["ntsmc", "fast", *BASELINES])
def test_plant_moves_with_plant_mass_and_controller_uses_robot_mass(law: str) -> None:
    """With plant m, I != robot m, I: the compiled closed loop equals the hand formulas, whose
    plant uses plant_m, plant_I and whose controller uses robot m, I; the hand closed loop
    with the two swapped (or with the plant given the robot's) differs, so a swapped or
    missing wiring in any generated set fails here. And by name: the plant's mass moves
    v_dot, never the torque; the robot's moves the torque."""
    p = _params(_options((0.0, 0.0, 0.0, 0.0, 0.0)), 0.0)  # FAST_FIXED holds: fast applies
    assert law != "fast" or build.select_variant(p) == "fast"
    lg = hand.BASELINE_GAINS.get(law, np.zeros(0))
    name = {"ntsmc": "closed_loop", "fast": "closed_loop_fast"}.get(law, f"closed_loop_{law}")

    def compiled(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x_dot, y = lib().function(name)(_X, _W, np.concatenate([q, lg]))
        return x_dot.copy(), y.copy()

    def by_hand(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if law in BASELINES:
            return hand.baseline_closed_loop(law, _X, _W, np.concatenate([q, lg]))
        return hand.closed_loop(_X, _W, q)

    m, I = ROBOT[4], ROBOT[5]
    swapped = _with(p, m=PLANT_M, I=PLANT_I, plant_m=m, plant_I=I)
    unwired = _with(p, plant_m=m, plant_I=I)  # what a plant reading robot's m, I would do
    got, want = compiled(p), by_hand(p)
    for g, w, what in zip(got, want, ("x_dot", "y"), strict=True):
        _close(g, w, f"{name} {what}: C vs hand")
    for other in (swapped, unwired):
        wrong = np.concatenate(by_hand(other))
        assert not np.allclose(wrong, np.concatenate(want), rtol=1e-6, atol=1e-6)
    sig = {n: layout.SIGNALS.index(n) for n in ("tau_left", "tau_right", "v_dot", "omega_dot")}
    heavier = compiled(_with(p, plant_m=1.3 * PLANT_M, plant_I=1.3 * PLANT_I))[1]
    robot_heavier = compiled(_with(p, m=1.3 * m, I=1.3 * I))[1]
    y = got[1]
    for n in ("tau_left", "tau_right"):
        assert heavier[sig[n]] == y[sig[n]], n  # the controller never reads the plant's m, I
        # ... and a model-based one reads the robot's (the PI law has no model)
        assert (robot_heavier[sig[n]] != y[sig[n]]) == (law not in ("kanayama_pi", "wheel_pi")), n
    for n in ("v_dot", "omega_dot"):
        assert heavier[sig[n]] != y[sig[n]], n


def _paper_w(t: float) -> np.ndarray:
    return np.array([0.15, 0.35, -0.18, 0.0, 0.0, 0.0, 0.5, 0.2, 0.0, 0.0])


def test_dispatch_index_is_the_choice_select_makes() -> None:
    """The variant index of a selector value is the branch control.select's Piecewise
    takes, also between and beyond the enum values and for NaN."""
    from ssmr_codegen import control as ctl

    sel = sp.Symbol("sel", real=True)
    S = ca.SX.sym("s")
    for n in (2, 3):
        picked = ctl.select(sel, *[sp.Integer(10 + i) for i in range(n)])
        index = ca.Function("index", [S], [functions.option_choice(S, n)])
        for v in (-1.0, 0.0, 0.49, 0.5, 0.7, 1.0, 1.49, 1.5, 2.0, 7.0, float("nan")):
            want = int(picked.subs(sel, v)) - 10 if v == v else n - 1  # NaN: the default
            assert float(index(v)) == want, (n, v)


def test_dispatched_step_is_the_generic_step_bit_for_bit() -> None:
    """rk4_step runs the variant its dispatched options select; each variant (compiled, and
    interpreted by CasADi) gives the one-function generic step's result exactly, for every
    choice of the dispatched options and some of the others."""
    plant = functions.plant_functions()
    whole = functions.simulation_functions(plant, functions.control_functions())[1]
    rng = np.random.default_rng(11)
    names = functions.DISPATCHED_OPTIONS
    others = (("compensation", 0.0), ("adaptation", 2.0), ("kinematics", 1.0))
    for combo in itertools.product(*(range(functions._choice_count(n)) for n in names)):
        for other, value in ((None, 0.0), *others):
            x = rng.uniform(-1, 1, 19)
            x[8:] = _xc(x[8:])
            W = np.abs(rng.uniform(0.05, 1, (10, 3)))
            W[2] = -0.1
            p = _params(_options((0.0, 0.0, 0.0, 0.0, 0.0)), 0.0)
            for n, v in zip(names, combo, strict=True):
                p[layout.PARAMS.index(n)] = float(v)
            if other is not None:
                p[layout.PARAMS.index(other)] = value
            args = [x, W, np.array([1e-3]), p]
            want = [np.array(v) for v in whole.call([ca.DM(a) for a in args])]
            got_vm = [np.array(v) for v in casadi_functions()["rk4_step"].call(
                [ca.DM(a) for a in args])]  # fmt: skip
            got_c = [o.copy() for o in lib().function("rk4_step")(*args)]
            for g_vm, g_c, w in zip(got_vm, got_c, want, strict=True):
                assert np.array_equal(g_vm, w), (combo, other)
                assert np.array_equal(np.ravel(g_c), np.ravel(w)), (combo, other)


def test_rk4_matches_numpy_rk4_over_1000_steps() -> None:
    """1000 compiled RK4 steps of the paper scenario against the NumPy RK4 of the hands.

    Each step starts both from the compiled state (the one-step map must agree to 1e-10);
    a free-running comparison agrees to 1e-9 over the first 300 steps, after which the law's
    |e_z_dot|^(2-gamma) term, whose gain grows without bound as e_z_dot -> 0, amplifies
    rounding by ~1.5x per step in both implementations alike.
    """
    # smooth (tanh) friction in plant and controller: sgn switching makes this ill-posed
    p = _params(_options((0.0, 0.0, 0.0, 1.0, 0.0)), 1.0)
    x_c = np.array([2.0, 1.0, np.pi / 4, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 2.0, 1.0, -0.18, 0, 0])
    x_free = x_c.copy()
    h = 1e-3
    rk4 = lib().rk4_step
    for k in range(1000):
        t = k * h
        W = np.column_stack([_paper_w(t), _paper_w(t + h / 2), _paper_w(t + h)])
        x_next = rk4(x_c, W, h, p)[0].copy()
        x_hand, _ = hand.rk4_step(x_c, W, h, p)
        _close(x_next, x_hand, f"step {k}")
        if k < 300:
            x_free, _ = hand.rk4_step(x_free, W, h, p)
            np.testing.assert_allclose(x_next, x_free, rtol=1e-9, atol=1e-9, err_msg=f"free {k}")
        x_c = x_next


def test_chunk_equals_repeated_steps() -> None:
    p = _params(_options((0.0, 0.0, 0.0, 0.0, 3.0, 1.0)), 0.0)  # estimator and filter in use
    x0 = np.array([2.0, 1.0, np.pi / 4, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 2.0, 1.0, -0.18, 0, 0])
    n, h = layout.CHUNK_STEPS, 1e-3
    W = np.tile(_paper_w(0)[:, None], (1, layout.RK4_SAMPLES * n))
    X, Y = (o.copy() for o in lib().sim_chunk(x0, W, h, p))
    X = X.reshape(len(layout.STATE), n, order="F")
    Y = Y.reshape(len(layout.SIGNALS), n, order="F")
    x = x0.copy()
    for k in range(n):
        x_next, y = (o.copy() for o in lib().rk4_step(x, W[:, 3 * k : 3 * k + 3], h, p))
        np.testing.assert_array_equal(Y[:, k], y)
        np.testing.assert_array_equal(X[:, k], x_next)
        x = x_next


def test_lyapunov_map_equals_per_sample_lyapunov() -> None:
    rng = np.random.default_rng(7)
    n = layout.CHUNK_STEPS
    S, S_dot = rng.normal(size=(2, n)), rng.normal(size=(2, n))
    nxc = len(layout.CONTROLLER_STATES)
    xc, xc_dot = rng.normal(size=(nxc, n)), rng.normal(size=(6, n))  # rates: the law's six
    bounds, alpha = rng.uniform(0, 3, 4), rng.uniform(1, 30, 2)
    V, V_dot = (o.copy() for o in lib().lyapunov_map(S, S_dot, xc, xc_dot, bounds, alpha))
    for k in range(0, n, 37):
        want = hand.lyapunov(S[:, k], S_dot[:, k], xc[:, k], xc_dot[:, k], bounds, alpha)
        _close(np.array([V[k], V_dot[k]]), np.array(want), f"sample {k}")
