"""SymPy -> CasADi SX translator.

A direct tree walk over SymPy expressions; no string round trip. Structurally equal
subexpressions map to one SX node (memoised), so the sharing in the derivation survives
into the generated code. A construct the translator does not know raises
:class:`UnsupportedConstructError` naming it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from functools import reduce
from typing import Any

import casadi as ca
import sympy as sp


class UnsupportedConstructError(TypeError):
    """A SymPy construct with no CasADi translation."""


SX = Any  # casadi.SX; casadi ships no type information
_Handler = Callable[["Translator", sp.Basic], SX]


def _add(t: Translator, e: sp.Basic) -> SX:
    return reduce(lambda acc, x: acc + x, (t(a) for a in e.args))


def _mul(t: Translator, e: sp.Basic) -> SX:
    return reduce(lambda acc, x: acc * x, (t(a) for a in e.args))


def _pow(t: Translator, e: sp.Basic) -> SX:
    base, exp = e.args
    b = t(base)
    lower = t.lower_power.get(e)
    if lower is not None:  # b^p = b * b^(p-1), sharing the one pow() call
        return b * t(lower)
    if exp.is_Integer:
        n = int(exp)
        if n == -1:
            return 1 / b
        if n == 2:
            return b * b
        if n == -2:
            return 1 / (b * b)
        return ca.constpow(b, n)
    if exp == sp.Rational(1, 2):
        return ca.sqrt(b)
    if exp == sp.Rational(-1, 2):
        return 1 / ca.sqrt(b)
    if exp.is_Rational and exp.q == 2:
        # b^(n + 1/2) = b^n sqrt(b): libm pow costs several times a sqrt, and the one sqrt
        # node is shared with every other half-integer power of the same base
        if exp < 0:
            return 1 / t(sp.Pow(base, -exp, evaluate=False))
        return t(sp.Pow(base, exp - sp.Rational(1, 2))) * t(sp.sqrt(base))
    upper = t.complement_power.get(e)
    if upper is not None:  # b^q = b / b^p with p + q = 1, p, q > 0, and 0^q = 0
        return ca.if_else(b == 0, 0, b / t(upper))
    return ca.power(b, t(exp))


def _guards(t: Translator, pieces: Sequence[tuple[sp.Expr, sp.Basic]]) -> list[SX]:
    """Per branch: its condition holds and no earlier one does (the default: none holds)."""
    guards: list[SX] = []
    none_before = None
    for _, cond in pieces:
        if cond is sp.true:
            guards.append(none_before)
            break
        c = t(cond)
        guards.append(c if none_before is None else ca.logic_and(none_before, c))
        not_c = ca.logic_not(c)
        none_before = not_c if none_before is None else ca.logic_and(none_before, not_c)
    return guards


def _piecewise(t: Translator, e: sp.Basic) -> SX:
    """A sum of one ``c_k ? e_k : 0`` per branch, on exclusive conditions (c_k and no
    earlier condition), left to right.

    The value is the chosen e_k plus exact zeros, as with if_else folded from the default
    backwards, but with one select per branch: the nested form has two per extra branch,
    and its nesting costs the C compiler far more than the selects themselves (the option
    choices of the closed loop, ~300 instructions per RK4 step). The exclusive conditions
    depend only on the Piecewise's conditions, so every choice by one selector shares them.
    A choice decided by :attr:`Translator.chosen` is its branch alone.
    """
    pieces = list(e.args)
    if pieces[-1][1] is not sp.true:
        raise UnsupportedConstructError(
            f"Piecewise without a default (True) branch cannot be translated: {e}"
        )
    k = t.chosen_branch(pieces)
    if k is not None:
        value = t(pieces[k][0])
        # CasADi folds a product x * inv(y) into x / y (also through a select), which rounds
        # differently from the x * inv(y) of the run-time choice: an inverse stays one
        if not value.is_op(ca.OP_INV):
            return value
    if len(pieces) == 2:  # the same two selects either way
        (expr, cond), (default, _) = pieces
        return ca.if_else(t(cond), t(expr), t(default))
    guards = _guards(t, pieces)
    terms = [ca.if_else(g, t(expr), 0) for g, (expr, _) in zip(guards, pieces, strict=True)]
    return reduce(lambda acc, x: acc + x, terms)


def _heaviside(t: Translator, e: sp.Basic) -> SX:
    x = t(e.args[0])
    h0 = t(e.args[1]) if len(e.args) > 1 else ca.SX(0.5)
    return ca.if_else(x > 0, 1, ca.if_else(x < 0, 0, h0))


def _sign(t: Translator, e: sp.Basic) -> SX:
    return ca.sign(t(e.args[0]))


def _func(fn: Callable[..., SX]) -> _Handler:
    return lambda t, e: fn(*(t(a) for a in e.args))


def _nary(fn: Callable[[SX, SX], SX]) -> _Handler:
    return lambda t, e: reduce(fn, (t(a) for a in e.args))


HANDLERS: dict[type, _Handler] = {
    sp.Add: _add,
    sp.Mul: _mul,
    sp.Pow: _pow,
    sp.sin: _func(ca.sin),
    sp.cos: _func(ca.cos),
    sp.tan: _func(ca.tan),
    sp.asin: _func(ca.asin),
    sp.acos: _func(ca.acos),
    sp.atan: _func(ca.atan),
    sp.atan2: _func(ca.atan2),
    sp.sinh: _func(ca.sinh),
    sp.cosh: _func(ca.cosh),
    sp.tanh: _func(ca.tanh),
    sp.exp: _func(ca.exp),
    sp.log: _func(ca.log),
    sp.Abs: _func(ca.fabs),
    sp.sign: _sign,
    sp.floor: _func(ca.floor),
    sp.ceiling: _func(ca.ceil),
    sp.Min: _nary(ca.fmin),
    sp.Max: _nary(ca.fmax),
    sp.Piecewise: _piecewise,
    sp.Heaviside: _heaviside,
    sp.StrictLessThan: _func(lambda a, b: a < b),
    sp.LessThan: _func(lambda a, b: a <= b),
    sp.StrictGreaterThan: _func(lambda a, b: a > b),
    sp.GreaterThan: _func(lambda a, b: a >= b),
    sp.Equality: _func(ca.eq),
    sp.Unequality: _func(ca.ne),
    sp.And: _nary(ca.logic_and),
    sp.Or: _nary(ca.logic_or),
    sp.Not: _func(ca.logic_not),
}


class Translator:
    """Translate SymPy expressions whose free symbols are keys of ``symbols``."""

    def __init__(
        self, symbols: Mapping[sp.Symbol, SX], chosen: Mapping[sp.Symbol, sp.Expr] | None = None
    ) -> None:
        """``chosen`` gives values of some inputs (option selectors) for which every
        Piecewise whose conditions depend on them alone is decided here: only the chosen
        branch is translated, by the same operations as at run time."""
        self._memo: dict[sp.Basic, SX] = dict(symbols)
        self.lower_power: dict[sp.Basic, sp.Basic] = {}
        self.complement_power: dict[sp.Basic, sp.Basic] = {}
        self.chosen: dict[sp.Symbol, sp.Expr] = dict(chosen or {})

    def chosen_branch(self, pieces: Sequence[tuple[sp.Expr, sp.Basic]]) -> int | None:
        """The index of the branch a Piecewise takes under :attr:`chosen`, or None if a
        condition depends on anything else."""
        if not self.chosen:
            return None
        for k, (_, cond) in enumerate(pieces):
            if cond is sp.true:
                return k
            if not cond.free_symbols <= self.chosen.keys():
                return None
            holds = cond.xreplace(self.chosen)
            if holds is sp.true:
                return k
            if holds is not sp.false:
                return None
        return None

    def share_powers(
        self, exprs: Iterable[sp.Basic], unit_exponents: Iterable[sp.Expr] = ()
    ) -> None:
        """Share pow() calls between powers of one base (symbolic exponents).

        b^p = b * b^(p-1) where both occur; b^(1-p) = b / b^p (0 at b = 0) where both occur
        and p is one of ``unit_exponents``, exponents the caller guarantees lie in (0, 1).
        """
        powers: set[sp.Basic] = set()
        for e in exprs:
            powers |= {p for p in e.atoms(sp.Pow) if not p.exp.is_Number}
        for p in powers:
            lower = sp.Pow(p.base, sp.expand(p.exp - 1))
            if lower in powers:
                self.lower_power[p] = lower
        # b^(2 - gamma) next to b^(gamma - 1): one pow() call, then a division. Only for
        # exponents the caller declares to lie in (0, 1), so both are positive and 0^q = 0.
        unit = {sp.expand(x) for x in unit_exponents}
        for p in sorted(powers, key=sp.default_sort_key):
            if p.exp not in unit or p in self.lower_power:
                continue
            other = sp.Pow(p.base, sp.expand(1 - p.exp))
            if other in powers and other not in self.lower_power:
                self.complement_power[other] = p

    def __call__(self, e: sp.Basic) -> SX:
        hit = self._memo.get(e)
        if hit is not None:
            return hit
        out = self._translate(e)
        self._memo[e] = out
        return out

    def _translate(self, e: sp.Basic) -> SX:
        if isinstance(e, sp.Symbol):
            raise UnsupportedConstructError(f"free symbol {e} is not an input of this function")
        if e is sp.true:
            return ca.SX(1)
        if e is sp.false:
            return ca.SX(0)
        if e.is_Number or e.is_NumberSymbol:
            if e.is_real is False or not e.is_finite:
                raise UnsupportedConstructError(f"non-real or infinite constant {e}")
            return ca.SX(float(e))
        handler = HANDLERS.get(type(e))
        if handler is None:
            for base, h in HANDLERS.items():
                if isinstance(e, base):
                    handler = h
                    break
        if handler is None:
            raise UnsupportedConstructError(
                f"cannot translate SymPy construct {type(e).__name__} (in {sp.sstr(e)[:120]})"
            )
        return handler(self, e)

    def matrix(self, m: sp.MatrixBase) -> SX:
        """Translate a matrix (or column) to a dense SX of the same shape."""
        rows, cols = m.shape
        return ca.densify(
            ca.vertcat(*[ca.horzcat(*[self(m[i, j]) for j in range(cols)]) for i in range(rows)])
        )
