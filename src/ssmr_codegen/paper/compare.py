"""Machine comparison of a printed equation with its derivation.

The difference ``derived - printed`` is simplified symbolically; when that is inconclusive
it is evaluated at many random points (fixed seed, so the report is reproducible).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import sympy as sp

from ssmr_codegen.model import pythagoras

Verdict = Literal["matches", "differs", "not comparable"]

N_RANDOM_POINTS = 400
RELATIVE_TOLERANCE = 1e-9


@dataclass(frozen=True)
class Comparison:
    """Verdict for one printed equation.

    ``difference`` is the simplified ``derived - printed`` (``None`` if not comparable).
    ``method`` says how the verdict was reached: "symbolic" or "numeric (N points)".
    """

    key: str
    title: str
    derived: sp.Basic | None
    printed: sp.Basic | None
    verdict: Verdict
    difference: sp.Basic | None
    method: str
    note: str
    extra: Mapping[str, str] = field(default_factory=dict)


def _as_matrix(e: sp.Basic) -> sp.Matrix:
    return e if isinstance(e, sp.MatrixBase) else sp.Matrix([[e]])


def _freeze_nonsmooth(e: sp.Expr) -> tuple[sp.Expr, dict[sp.Symbol, sp.Expr]]:
    """Replace sign/Abs/tanh atoms by symbols so simplify cannot expand them into Piecewise
    case splits. Atoms are canonicalised by expanding their arguments and using parity; a
    symbol x that appears as both sgn(x) and |x| is written sgn(x) |x|, which is exact for
    x != 0 (the generic points that decide a verdict)."""
    frozen: dict[sp.Expr, sp.Symbol] = {}
    back: dict[sp.Symbol, sp.Expr] = {}

    def atom(f: sp.Expr) -> sp.Expr:
        arg = sp.expand(f.args[0])
        if arg.could_extract_minus_sign():
            # sign and tanh are odd, Abs is even: one symbol per +/- pair of arguments
            return (1 if f.func is sp.Abs else -1) * atom(f.func(-arg, evaluate=False))
        canon = f.func(arg, evaluate=False)
        if canon not in frozen:
            positive = True if f.func is sp.Abs else None
            sym = sp.Dummy(f"k{len(frozen)}", real=True, positive=positive)
            frozen[canon] = sym
            back[sym] = canon
        return frozen[canon]

    atoms = sorted(e.atoms(sp.sign, sp.Abs, sp.tanh), key=sp.default_sort_key)
    out = e.xreplace({f: atom(f) for f in atoms})
    polar = {}
    for canon, sym in frozen.items():
        x = canon.args[0]
        if canon.func is sp.sign and x.is_Symbol and sp.Abs(x, evaluate=False) in frozen:
            polar[x] = sym * frozen[sp.Abs(x, evaluate=False)]
    if polar:
        out = out.xreplace(polar)
        signs = [frozen[c] for c in frozen if c.func is sp.sign and c.args[0] in polar]
        out = sp.expand(out).replace(
            lambda z: z.is_Pow and z.base in signs and z.exp.is_Integer,
            lambda z: z.base ** (z.exp % 2),
        )
    return out, back


def simplify_nonsmooth(e: sp.Expr) -> sp.Expr:
    """Simplify an expression with sgn/Abs/tanh in it without case splits."""
    e = sp.expand(e)
    if e == 0:
        return sp.S.Zero
    frozen, back = _freeze_nonsmooth(e)
    frozen = sp.powsimp(sp.expand(frozen), force=True)
    if frozen != 0:
        frozen = sp.factor_terms(sp.cancel(sp.together(frozen)))
    if frozen != 0 and frozen.has(sp.sin):
        frozen = sp.factor_terms(sp.cancel(sp.together(pythagoras(frozen))))
    return frozen.xreplace(back)


def _sample(
    symbols: list[sp.Symbol], rng: np.random.Generator, n: int
) -> dict[sp.Symbol, np.ndarray]:
    values: dict[sp.Symbol, np.ndarray] = {}
    for s in symbols:
        if s.is_positive:
            values[s] = rng.uniform(0.1, 2.0, n)
        else:
            values[s] = rng.uniform(-2.0, 2.0, n)
    return values


def numeric_max_difference(
    derived: sp.Matrix, printed: sp.Matrix, n: int = N_RANDOM_POINTS, seed: int = 0
) -> tuple[float, float]:
    """Max |derived - printed| and max |derived| over ``n`` random points."""
    syms = sorted(derived.free_symbols | printed.free_symbols, key=lambda s: s.name)
    vals = _sample(syms, np.random.default_rng(seed), n)
    args = [vals[s] for s in syms]
    diff, scale = 0.0, 0.0
    for d_ij, p_ij in zip(derived, printed, strict=True):
        f = sp.lambdify(syms, [d_ij - p_ij, d_ij], modules="numpy")
        e, ref = (np.broadcast_to(np.asarray(x, dtype=float), (n,)) for x in f(*args))
        diff = max(diff, float(np.max(np.abs(e))))
        scale = max(scale, float(np.max(np.abs(ref))))
    return diff, scale


def compare(
    key: str,
    title: str,
    derived: sp.Basic | None,
    printed: sp.Basic | None,
    note_if_differs: str,
    note_if_matches: str = "The printed equation agrees with the derivation.",
    prepare: Callable[[sp.Matrix], sp.Matrix] | None = None,
) -> Comparison:
    """Compare one equation; ``prepare`` maps both sides (e.g. substitutes an assumption)."""
    if derived is None or printed is None:
        return Comparison(
            key, title, derived, printed, "not comparable", None, "-", note_if_differs
        )
    D, P = _as_matrix(derived), _as_matrix(printed)
    if prepare is not None:
        D, P = prepare(D), prepare(P)
    if D.shape != P.shape:
        return Comparison(
            key, title, derived, printed, "not comparable", None, "shape", note_if_differs
        )
    diff = (D - P).applyfunc(simplify_nonsmooth)
    if all(e == 0 for e in diff):
        return Comparison(
            key, title, derived, printed, "matches", diff, "symbolic", note_if_matches
        )
    err, scale = numeric_max_difference(D, P)
    if err <= RELATIVE_TOLERANCE * max(scale, 1.0):
        method = f"numeric: zero at {N_RANDOM_POINTS} random points"
        return Comparison(key, title, derived, printed, "matches", diff, method, note_if_matches)
    method = f"symbolic difference nonzero, confirmed at {N_RANDOM_POINTS} random points"
    return Comparison(key, title, derived, printed, "differs", diff, method, note_if_differs)
