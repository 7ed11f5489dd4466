"""C for the example's exogenous signals: schedule expressions and tabulated references.

The example main.c follows its scenario: every schedule (an expression of t, parsed by
runtime/expr.py) becomes a C function giving its value and time derivative with the same
forward-mode rules as expr.py, and a reference that is not a unicycle schedule (path, table,
waypoints) is tabulated on a uniform grid and interpolated: v_ref and omega_ref by cubic
Hermite with their rates (error of order grid^4), the rates linearly.
"""

from __future__ import annotations

import ast

import numpy as np

from ssmr_codegen.runtime import expr

#: s; grid of a tabulated reference
TABLE_STEP = 0.005


def _num(x: float) -> str:
    return repr(float(x))


class _Emitter:
    def __init__(self) -> None:
        self.lines: list[str] = []
        self.n = 0

    def tmp(self, val: str, der: str) -> tuple[str, str]:
        v, d = f"v{self.n}", f"d{self.n}"
        self.n += 1
        self.lines.append(f"  const double {v} = {val};")
        self.lines.append(f"  const double {d} = {der};")
        return v, d

    def emit(self, node: ast.AST) -> tuple[str, str]:
        if isinstance(node, ast.Expression):
            return self.emit(node.body)
        if isinstance(node, ast.Constant):
            return self.tmp(_num(float(node.value)), "0.0")  # type: ignore[arg-type]
        if isinstance(node, ast.Name):
            if node.id == "t":
                return "t", "1.0"
            return self.tmp(_num(expr.CONSTANTS[node.id]), "0.0")
        if isinstance(node, ast.UnaryOp):
            a, da = self.emit(node.operand)
            if isinstance(node.op, ast.USub):
                return self.tmp(f"-{a}", f"-{da}")
            if isinstance(node.op, ast.Not):
                return self.tmp(f"({a} == 0.0 ? 1.0 : 0.0)", "0.0")
            return a, da
        if isinstance(node, ast.BinOp):
            a, da = self.emit(node.left)
            b, db = self.emit(node.right)
            op = node.op
            if isinstance(op, ast.Add):
                return self.tmp(f"{a} + {b}", f"{da} + {db}")
            if isinstance(op, ast.Sub):
                return self.tmp(f"{a} - {b}", f"{da} - {db}")
            if isinstance(op, ast.Mult):
                return self.tmp(f"{a} * {b}", f"{da} * {b} + {a} * {db}")
            if isinstance(op, ast.Div):
                return self.tmp(f"{a} / {b}", f"({da} * {b} - {a} * {db}) / ({b} * {b})")
            if isinstance(op, ast.Pow):
                v, _ = self.tmp(f"pow({a}, {b})", "0.0")
                d1 = f"(({da} == 0.0 || {a} == 0.0) ? 0.0 : {b} * pow({a}, {b} - 1.0) * {da})"
                d2 = f"({db} == 0.0 ? 0.0 : log(fabs({a})) * {v} * {db})"
                return self.tmp(v, f"{d1} + {d2}")
        if isinstance(node, ast.Compare):
            ops = {
                ast.Lt: "<",
                ast.LtE: "<=",
                ast.Gt: ">",
                ast.GtE: ">=",
                ast.Eq: "==",
                ast.NotEq: "!=",
            }
            left, _ = self.emit(node.left)
            terms = []
            for o, comp in zip(node.ops, node.comparators, strict=True):
                right, _ = self.emit(comp)
                terms.append(f"({left} {ops[type(o)]} {right})")
                left = right
            return self.tmp(f"(({' && '.join(terms)}) ? 1.0 : 0.0)", "0.0")
        if isinstance(node, ast.BoolOp):
            vals = [f"({self.emit(v)[0]} != 0.0)" for v in node.values]
            join = " && " if isinstance(node.op, ast.And) else " || "
            return self.tmp(f"(({join.join(vals)}) ? 1.0 : 0.0)", "0.0")
        if isinstance(node, ast.IfExp):
            c, _ = self.emit(node.test)
            a, da = self.emit(node.body)
            b, db = self.emit(node.orelse)
            return self.tmp(f"({c} != 0.0 ? {a} : {b})", f"({c} != 0.0 ? {da} : {db})")
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
            args = [self.emit(a) for a in node.args]
            return self.call(node.func.id, args)
        raise ValueError(f"cannot translate {ast.dump(node)[:60]}")

    def call(self, name: str, args: list[tuple[str, str]]) -> tuple[str, str]:
        a, da = args[0]
        unary = {
            "sin": ("sin({a})", "cos({a}) * {da}"),
            "cos": ("cos({a})", "-sin({a}) * {da}"),
            "tan": ("tan({a})", "1.0 / (cos({a}) * cos({a})) * {da}"),
            "tanh": ("tanh({a})", "(1.0 - tanh({a}) * tanh({a})) * {da}"),
            "exp": ("exp({a})", "exp({a}) * {da}"),
            "log": ("log({a})", "1.0 / {a} * {da}"),
            "atan": ("atan({a})", "1.0 / (1.0 + {a} * {a}) * {da}"),
            "abs": ("fabs({a})", "ex_sign({a}) * {da}"),
            "sign": ("ex_sign({a})", "0.0"),
            "step": ("({a} >= 0.0 ? 1.0 : 0.0)", "0.0"),
            "floor": ("floor({a})", "0.0"),
        }
        if name in unary:
            val, der = unary[name]
            return self.tmp(val.format(a=a), der.format(a=a, da=da))
        if name == "sqrt":
            s, _ = self.tmp(f"sqrt({a})", "0.0")
            return self.tmp(s, f"({s} > 0.0 ? {da} / (2.0 * {s}) : 0.0)")
        b, db = args[1]
        pick = f"{a} <= {b}" if name == "min" else f"{a} >= {b}"
        return self.tmp(f"({pick} ? {a} : {b})", f"({pick} ? {da} : {db})")


def schedule_function(name: str, source: str) -> str:
    """``static void name(double t, double *val, double *der)`` for a schedule of t."""
    em = _Emitter()
    v, d = em.emit(expr.parse(source).tree)
    unused = " ".join(f"(void)v{i}; (void)d{i};" for i in range(em.n))  # -Wunused: kept simple
    body = "\n".join(
        [*em.lines, f"  *val = {v};", f"  *der = {d};"] + ([f"  {unused}"] if unused else [])
    )
    return f"static void {name}(double t, double *val, double *der) {{\n  (void)t;\n{body}\n}}\n"


def reference_table(evaluate: object, T: float) -> str:
    """C array and lookup of v_ref, omega_ref, v_ref_dot, omega_ref_dot on a grid."""
    n = int(np.ceil(T / TABLE_STEP)) + 2
    t = np.arange(n) * TABLE_STEP
    sig = evaluate(t)  # type: ignore[operator]
    rows = np.vstack([sig[3], sig[4], sig[5], sig[6]]).T
    body = ",\n".join("  {" + ", ".join(repr(float(x)) for x in r) + "}" for r in rows)
    return f"""#define EX_REF_N {n}
#define EX_REF_STEP {_num(TABLE_STEP)}
/* v_ref, omega_ref, v_ref_dot, omega_ref_dot every EX_REF_STEP s from t = 0 */
static const double EX_REF[EX_REF_N][4] = {{
{body}
}};

/* ref = v_ref, omega_ref (cubic Hermite with their rates), v_ref_dot, omega_ref_dot
 * (linear) at time t; held at the last row beyond the table. */
static void ex_reference_table(double t, double ref[4]) {{
  double s = t / EX_REF_STEP, u, h00, h10, h01, h11;
  long i = (long)s;
  int j;
  if (i < 0) i = 0;
  if (i > EX_REF_N - 2) i = EX_REF_N - 2;
  u = s - (double)i;
  h00 = (1.0 + 2.0 * u) * (1.0 - u) * (1.0 - u);
  h10 = u * (1.0 - u) * (1.0 - u);
  h01 = u * u * (3.0 - 2.0 * u);
  h11 = u * u * (u - 1.0);
  for (j = 0; j < 2; ++j) {{
    ref[j] = h00 * EX_REF[i][j] + h10 * EX_REF_STEP * EX_REF[i][j + 2] +
             h01 * EX_REF[i + 1][j] + h11 * EX_REF_STEP * EX_REF[i + 1][j + 2];
    ref[j + 2] = (1.0 - u) * EX_REF[i][j + 2] + u * EX_REF[i + 1][j + 2];
  }}
}}
"""
