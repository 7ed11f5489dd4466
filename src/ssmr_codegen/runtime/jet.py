"""Higher time derivatives of a schedule expression: truncated Taylor arithmetic on its tree.

:mod:`ssmr_codegen.runtime.expr` carries one derivative along (forward mode); a path
X_ref(t), Y_ref(t) needs three (omega_ref_dot is built from the third derivatives of X and Y).
This module evaluates the same parsed tree with univariate Taylor polynomials of degree
:data:`ORDER`: coefficient k of a jet is f^(k)(t) / k!, an array over the sample times.
The recurrences are the standard ones of automatic differentiation (Griewank and Walther,
*Evaluating Derivatives*, ch. 13); they are exact up to rounding, no finite differences.
Steps and comparisons have zero derivatives, as in :mod:`expr`.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Callable

import numpy as np

from ssmr_codegen.runtime.expr import CONSTANTS, ExpressionError, Schedule

#: highest derivative carried
ORDER = 3

Jet = np.ndarray  # (ORDER + 1, n) Taylor coefficients


def _const(x: float | np.ndarray, n: int) -> Jet:
    out = np.zeros((ORDER + 1, n))
    out[0] = x
    return out


def _mul(a: Jet, b: Jet) -> Jet:
    out = np.zeros_like(a)
    for k in range(ORDER + 1):
        for j in range(k + 1):
            out[k] += a[j] * b[k - j]
    return out


def _div(a: Jet, b: Jet) -> Jet:
    c = np.zeros_like(a)
    for k in range(ORDER + 1):
        acc = a[k].copy()
        for j in range(1, k + 1):
            acc -= b[j] * c[k - j]
        c[k] = acc / b[0]
    return c


def _deriv(a: Jet) -> Jet:
    """The jet of da/dt (its top coefficient is unknown, set to 0 and never used)."""
    out = np.zeros_like(a)
    for k in range(ORDER):
        out[k] = (k + 1) * a[k + 1]
    return out


def _integrate(value0: np.ndarray, rate: Callable[[Jet], Jet], a: Jet) -> Jet:
    """y with y_0 = value0 and dy/dt = rate(a) * da/dt, coefficient by coefficient."""
    y = _const(value0, a.shape[1])
    da = _deriv(a)
    for k in range(1, ORDER + 1):
        q = _mul(rate(a), da)  # only coefficients < k of a and y are needed, all known
        y[k] = q[k - 1] / k
    return y


def _exp(a: Jet) -> Jet:
    e = _const(np.exp(a[0]), a.shape[1])
    for k in range(1, ORDER + 1):
        e[k] = sum(j * a[j] * e[k - j] for j in range(1, k + 1)) / k
    return e


def _log(a: Jet) -> Jet:
    return _integrate(np.log(a[0]), lambda x: _div(_const(1.0, x.shape[1]), x), a)


def _sincos(a: Jet) -> tuple[Jet, Jet]:
    s, c = _const(np.sin(a[0]), a.shape[1]), _const(np.cos(a[0]), a.shape[1])
    for k in range(1, ORDER + 1):
        s[k] = sum(j * a[j] * c[k - j] for j in range(1, k + 1)) / k
        c[k] = -sum(j * a[j] * s[k - j] for j in range(1, k + 1)) / k
    return s, c


def _pow_const(a: Jet, r: float) -> Jet:
    """a ** r for a constant exponent r."""
    n = a.shape[1]
    if float(r).is_integer() and abs(r) <= 16:
        out = _const(1.0, n)
        for _ in range(int(abs(r))):
            out = _mul(out, a)
        return out if r >= 0 else _div(_const(1.0, n), out)
    p = _const(a[0] ** r, n)
    for k in range(1, ORDER + 1):
        p[k] = sum(((r + 1) * j - k) * a[j] * p[k - j] for j in range(1, k + 1)) / (k * a[0])
    return p


def _pick(cond: np.ndarray, a: Jet, b: Jet) -> Jet:
    return np.where(cond[None, :], a, b)


def _piecewise(f: Callable[[np.ndarray], np.ndarray]) -> Callable[[Jet], Jet]:
    return lambda a: _const(f(a[0]).astype(float), a.shape[1])


def _tan(a: Jet) -> Jet:
    s, c = _sincos(a)
    return _div(s, c)


def _tanh(a: Jet) -> Jet:  # 1 - 2 / (exp(2a) + 1), finite for large |a|
    n = a.shape[1]
    return _const(1.0, n) - 2 * _div(_const(1.0, n), _exp(2 * a) + _const(1.0, n))


FUNCTIONS: dict[str, Callable[..., Jet]] = {
    "sin": lambda a: _sincos(a)[0],
    "cos": lambda a: _sincos(a)[1],
    "tan": _tan,
    "tanh": _tanh,
    "exp": _exp,
    "log": _log,
    "atan": lambda a: _integrate(
        np.arctan(a[0]),
        lambda x: _div(_const(1.0, x.shape[1]), _const(1.0, x.shape[1]) + _mul(x, x)),
        a,
    ),
    "sqrt": lambda a: _pow_const(a, 0.5),
    "abs": lambda a: np.sign(a[0])[None, :] * a,
    "sign": _piecewise(np.sign),
    "step": _piecewise(lambda x: x >= 0),
    "floor": _piecewise(np.floor),
    "min": lambda a, b: _pick(a[0] <= b[0], a, b),
    "max": lambda a, b: _pick(a[0] >= b[0], a, b),
}


class _Evaluator:
    def __init__(self, t: np.ndarray) -> None:
        self.t, self.n = t, t.shape[0]

    def visit(self, node: ast.AST) -> Jet:
        method = getattr(self, "visit_" + type(node).__name__, None)
        if method is None:  # expr.parse has rejected anything else already
            raise ExpressionError(f"'{type(node).__name__}' is not allowed")
        out: Jet = method(node)
        return out

    def visit_Expression(self, node: ast.Expression) -> Jet:
        return self.visit(node.body)

    def visit_Constant(self, node: ast.Constant) -> Jet:
        return _const(float(node.value), self.n)  # type: ignore[arg-type]

    def visit_Name(self, node: ast.Name) -> Jet:
        if node.id == "t":
            out = _const(self.t, self.n)
            out[1] = 1.0
            return out
        return _const(CONSTANTS[node.id], self.n)

    def visit_UnaryOp(self, node: ast.UnaryOp) -> Jet:
        a = self.visit(node.operand)
        if isinstance(node.op, ast.USub):
            return -a
        if isinstance(node.op, ast.Not):
            return _const((a[0] == 0).astype(float), self.n)
        return a

    def visit_BinOp(self, node: ast.BinOp) -> Jet:
        a, b = self.visit(node.left), self.visit(node.right)
        op = node.op
        if isinstance(op, ast.Add):
            return a + b
        if isinstance(op, ast.Sub):
            return a - b
        if isinstance(op, ast.Mult):
            return _mul(a, b)
        if isinstance(op, ast.Div):
            return _div(a, b)
        if isinstance(op, ast.Pow):
            if not b[1:].any() and np.all(b[0] == b[0][0]):
                return _pow_const(a, float(b[0][0]))
            return _exp(_mul(b, _log(a)))
        raise ExpressionError(f"operator {type(op).__name__} is not allowed")

    def visit_Compare(self, node: ast.Compare) -> Jet:
        ops = {
            ast.Lt: np.less,
            ast.LtE: np.less_equal,
            ast.Gt: np.greater,
            ast.GtE: np.greater_equal,
            ast.Eq: np.equal,
            ast.NotEq: np.not_equal,
        }
        left = self.visit(node.left)[0]
        result = np.ones(self.n, dtype=bool)
        for op, comp in zip(node.ops, node.comparators, strict=True):
            right = self.visit(comp)[0]
            result &= ops[type(op)](left, right)
            left = right
        return _const(result.astype(float), self.n)

    def visit_BoolOp(self, node: ast.BoolOp) -> Jet:
        vals = [self.visit(v)[0] != 0 for v in node.values]
        out = vals[0]
        for v in vals[1:]:
            out = (out & v) if isinstance(node.op, ast.And) else (out | v)
        return _const(out.astype(float), self.n)

    def visit_IfExp(self, node: ast.IfExp) -> Jet:
        cond = self.visit(node.test)[0] != 0
        return _pick(cond, self.visit(node.body), self.visit(node.orelse))

    def visit_Call(self, node: ast.Call) -> Jet:
        assert isinstance(node.func, ast.Name)
        return FUNCTIONS[node.func.id](*[self.visit(a) for a in node.args])


def derivatives(s: Schedule, t: np.ndarray) -> np.ndarray:
    """f, f', f'', f''' of the schedule at the times ``t``: shape (ORDER + 1, len(t))."""
    t = np.atleast_1d(np.asarray(t, dtype=float))
    with np.errstate(all="ignore"):
        jet = _Evaluator(t).visit(s.tree)
    return jet * np.array([math.factorial(k) for k in range(ORDER + 1)])[:, None]
