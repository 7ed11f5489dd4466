"""Schedule expressions of time: a small, safe evaluator with exact time derivatives.

Scenario files write schedules such as ``"0.15*abs(sin(pi*t/4)) * (t >= 10)"``. They are
parsed with :mod:`ast` (never ``eval``), may use only the variable ``t``, numbers, ``pi``,
``e``, + - * / ** and unary minus, comparisons (chained allowed, giving 0 or 1), ``and`` /
``or`` / ``not``, ``a if cond else b``, and the functions in :data:`FUNCTIONS`.
Evaluation is vectorised over a NumPy array of times and carries the time derivative along
(forward-mode differentiation), which the plant needs for ``x_icr_dot``. Steps such as
``(t >= 10)`` have derivative zero: the impulse at the jump is not represented.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

Array = np.ndarray


class ExpressionError(ValueError):
    """The expression does not parse or uses something that is not allowed."""


@dataclass(frozen=True)
class Dual:
    """A value and its time derivative, each an array over the sample times."""

    val: Array
    der: Array


def _const(x: float, n: int) -> Dual:
    return Dual(np.full(n, float(x)), np.zeros(n))


def _abs(a: Dual) -> Dual:
    return Dual(np.abs(a.val), np.sign(a.val) * a.der)


def _unary(f: Callable[[Array], Array], df: Callable[[Array], Array]) -> Callable[[Dual], Dual]:
    return lambda a: Dual(f(a.val), df(a.val) * a.der)


def _step_fn(f: Callable[[Array], Array]) -> Callable[[Dual], Dual]:
    return lambda a: Dual(f(a.val).astype(float), np.zeros_like(a.val))


def _min(a: Dual, b: Dual) -> Dual:
    pick = a.val <= b.val
    return Dual(np.where(pick, a.val, b.val), np.where(pick, a.der, b.der))


def _max(a: Dual, b: Dual) -> Dual:
    pick = a.val >= b.val
    return Dual(np.where(pick, a.val, b.val), np.where(pick, a.der, b.der))


def _sqrt(a: Dual) -> Dual:
    s = np.sqrt(a.val)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.where(s > 0, a.der / (2 * s), 0.0)
    return Dual(s, d)


FUNCTIONS: dict[str, Callable[..., Dual]] = {
    "sin": _unary(np.sin, np.cos),
    "cos": _unary(np.cos, lambda x: -np.sin(x)),
    "tan": _unary(np.tan, lambda x: 1 / np.cos(x) ** 2),
    "tanh": _unary(np.tanh, lambda x: 1 - np.tanh(x) ** 2),
    "exp": _unary(np.exp, np.exp),
    "log": _unary(np.log, lambda x: 1 / x),
    "atan": _unary(np.arctan, lambda x: 1 / (1 + x**2)),
    "sqrt": _sqrt,
    "abs": _abs,
    "sign": _step_fn(np.sign),
    "step": _step_fn(lambda x: x >= 0),  # Heaviside, 1 at 0
    "floor": _step_fn(np.floor),
    "min": _min,
    "max": _max,
}
CONSTANTS = {"pi": math.pi, "e": math.e}
ALLOWED = "t, numbers, pi, e, + - * / **, comparisons, and/or/not, if-else, " + ", ".join(
    sorted(FUNCTIONS)
)


def _bool(x: Array) -> Dual:
    return Dual(x.astype(float), np.zeros(x.shape))


class _Evaluator:
    def __init__(self, t: Array) -> None:
        self.t = t
        self.n = t.shape[0]

    def visit(self, node: ast.AST) -> Dual:
        method = getattr(self, "visit_" + type(node).__name__, None)
        if method is None:
            raise ExpressionError(f"'{type(node).__name__}' is not allowed (allowed: {ALLOWED})")
        out: Dual = method(node)
        return out

    def visit_Expression(self, node: ast.Expression) -> Dual:
        return self.visit(node.body)

    def visit_Constant(self, node: ast.Constant) -> Dual:
        if isinstance(node.value, bool) or not isinstance(node.value, int | float):
            raise ExpressionError(f"constant {str(node.value)[:20]!r} is not a number")
        try:
            value = float(node.value)
        except OverflowError:
            value = math.inf
        if not math.isfinite(value):
            raise ExpressionError("a number in it is too large (at most about 1.8e308)")
        return _const(value, self.n)

    def visit_Name(self, node: ast.Name) -> Dual:
        if node.id == "t":
            return Dual(self.t.astype(float), np.ones(self.n))
        if node.id in CONSTANTS:
            return _const(CONSTANTS[node.id], self.n)
        raise ExpressionError(f"unknown name '{node.id}': only t, pi and e may be used")

    def visit_UnaryOp(self, node: ast.UnaryOp) -> Dual:
        a = self.visit(node.operand)
        if isinstance(node.op, ast.USub):
            return Dual(-a.val, -a.der)
        if isinstance(node.op, ast.UAdd):
            return a
        if isinstance(node.op, ast.Not):
            return _bool(a.val == 0)
        raise ExpressionError(f"operator {type(node.op).__name__} is not allowed")

    def visit_BinOp(self, node: ast.BinOp) -> Dual:
        a, b = self.visit(node.left), self.visit(node.right)
        op = node.op
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            if isinstance(op, ast.Add):
                return Dual(a.val + b.val, a.der + b.der)
            if isinstance(op, ast.Sub):
                return Dual(a.val - b.val, a.der - b.der)
            if isinstance(op, ast.Mult):
                return Dual(a.val * b.val, a.der * b.val + a.val * b.der)
            if isinstance(op, ast.Div):
                return Dual(a.val / b.val, (a.der * b.val - a.val * b.der) / b.val**2)
            if isinstance(op, ast.Pow):
                val = a.val**b.val
                # d(a^b) = b a^(b-1) a' + ln|a| a^b b'; each term only where its rate is
                # nonzero, and 0 at a = 0 like sqrt: t**0.5 and sqrt(t) are the same schedule
                d1 = np.where(
                    (a.der == 0) | (a.val == 0), 0.0, b.val * a.val ** (b.val - 1) * a.der
                )
                d2 = np.where(b.der == 0, 0.0, np.log(np.abs(a.val)) * val * b.der)
                return Dual(val, d1 + d2)
        raise ExpressionError(f"operator {type(op).__name__} is not allowed")

    def visit_Compare(self, node: ast.Compare) -> Dual:
        ops = {
            ast.Lt: np.less,
            ast.LtE: np.less_equal,
            ast.Gt: np.greater,
            ast.GtE: np.greater_equal,
            ast.Eq: np.equal,
            ast.NotEq: np.not_equal,
        }
        left = self.visit(node.left).val
        result = np.ones(self.n, dtype=bool)
        for op, comp in zip(node.ops, node.comparators, strict=True):
            fn = ops.get(type(op))
            if fn is None:
                raise ExpressionError(f"comparison {type(op).__name__} is not allowed")
            right = self.visit(comp).val
            result &= fn(left, right)
            left = right
        return _bool(result)

    def visit_BoolOp(self, node: ast.BoolOp) -> Dual:
        vals = [self.visit(v).val != 0 for v in node.values]
        out = vals[0]
        for v in vals[1:]:
            out = (out & v) if isinstance(node.op, ast.And) else (out | v)
        return _bool(out)

    def visit_IfExp(self, node: ast.IfExp) -> Dual:
        cond = self.visit(node.test).val != 0
        a, b = self.visit(node.body), self.visit(node.orelse)
        return Dual(np.where(cond, a.val, b.val), np.where(cond, a.der, b.der))

    def visit_Call(self, node: ast.Call) -> Dual:
        if not isinstance(node.func, ast.Name) or node.func.id not in FUNCTIONS:
            name = node.func.id if isinstance(node.func, ast.Name) else ast.unparse(node.func)
            raise ExpressionError(
                f"unknown function '{name}' (allowed: {', '.join(sorted(FUNCTIONS))})"
            )
        if node.keywords:
            raise ExpressionError("keyword arguments are not allowed")
        args = [self.visit(a) for a in node.args]
        try:
            with np.errstate(all="ignore"):
                return FUNCTIONS[node.func.id](*args)
        except TypeError as exc:
            raise ExpressionError(f"wrong number of arguments to {node.func.id}()") from exc


@dataclass(frozen=True)
class Schedule:
    """A parsed expression of t."""

    source: str
    tree: ast.Expression

    def __call__(self, t: Array) -> Dual:
        """Value and time derivative at the times ``t`` (1-D array)."""
        return _Evaluator(np.atleast_1d(np.asarray(t, dtype=float))).visit(self.tree)


MAX_LENGTH = 2000
#: deepest nesting of operations; deeper trees would exhaust Python's recursion limit
MAX_DEPTH = 60


def _depth(tree: ast.AST) -> int:
    deepest, stack = 0, [(tree, 1)]
    while stack:  # iterative: a recursive walk would itself overflow on hostile input
        node, d = stack.pop()
        deepest = max(deepest, d)
        stack.extend((child, d + 1) for child in ast.iter_child_nodes(node))
    return deepest


def parse(source: str | float | int) -> Schedule:
    """Parse and check a schedule; numbers are constant schedules."""
    if isinstance(source, bool):
        raise ExpressionError("a boolean is not a schedule")
    if isinstance(source, int | float):
        try:
            text = repr(float(source))
        except OverflowError:
            raise ExpressionError("the number is too large (at most about 1.8e308)") from None
    else:
        text = str(source)
    if len(text) > MAX_LENGTH:
        raise ExpressionError(f"expression longer than {MAX_LENGTH} characters")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise ExpressionError(f"does not parse: {exc.msg}") from None
    except (RecursionError, MemoryError):
        raise ExpressionError(f"nested more than {MAX_DEPTH} levels deep") from None
    if _depth(tree) > MAX_DEPTH:
        raise ExpressionError(f"nested more than {MAX_DEPTH} levels deep")
    sched = Schedule(text, tree)
    sched(np.array([0.0, 1.0]))  # reject disallowed constructs now, not mid-run
    return sched


def canonical(source: str) -> str:
    """A valid schedule printed back from its syntax tree: the same expression (the same
    tree, so the same floating-point operations) without comments, line breaks or extra
    spaces, safe to embed in a larger expression."""
    return ast.unparse(parse(source).tree)
