"""Rewrite one CasADi-generated C function into strict, real-type-generic C99.

CasADi prints double literals and double libm calls whatever ``casadi_real`` is, tests
doubles as booleans (``a=(b?a:0)``, ``!b``) and stores comparison results (ints) in reals.
Clang's ``-Wconversion`` rejects the latter, and a float build would silently promote to
double (``-Wdouble-promotion``) and overflow literals such as ``9.9999999999999990e+299``.

The rewrite works statement by statement on CasADi's fixed output shape (one assignment per
line) and refuses any statement it does not recognise, so a CasADi change cannot slip
through half-transformed. In double every rewrite is an identity of IEEE semantics (the
tests compare the result bit for bit with the original code):

``arg[i]? arg[i][j] : 0``   -> ``in_<name>[j]``         (the shell never passes NULL)
``(a?b:0)``                 -> ``((a!=Z)?b:Z)``
``(!a)``, ``(a<b)``, ...    -> ``((...)?O:Z)``          (0/1 as reals, no int->real)
``5.0e-01``                 -> ``SSMR_R(5.0e-01)``      (``f`` suffix in float mode)
``|literal| > FLT_MAX``     -> ``SSMR_HUGE(literal)``   (1e30f in float mode)
``sqrt``, ``casadi_fabs``   -> ``SSMR_SQRT``, ``SSMR_FABS`` ... (sqrtf, fabsf in float)

With ``frozen`` the parameter arguments (robot, nominal, gains, options) become literals,
which the C compiler folds (IEEE-exact without -ffast-math).
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

FLT_MAX = 3.4028234663852886e38

#: CasADi helper or libm name -> macro of the firmware header (which maps it per real type)
FUNCTIONS = {
    "casadi_fabs": "SSMR_FABS",
    "casadi_sign": "ssmr_sign",
    "casadi_sq": "ssmr_sq",
    "casadi_fmin": "SSMR_FMIN",
    "casadi_fmax": "SSMR_FMAX",
    "sqrt": "SSMR_SQRT",
    "pow": "SSMR_POW",
    "sin": "SSMR_SIN",
    "cos": "SSMR_COS",
    "tan": "SSMR_TAN",
    "tanh": "SSMR_TANH",
    "exp": "SSMR_EXP",
    "log": "SSMR_LOG",
    "atan2": "SSMR_ATAN2",
    "floor": "SSMR_FLOOR",
    "ceil": "SSMR_CEIL",
}
ZERO = "SSMR_R(0.)"
ONE = "SSMR_R(1.)"

_ID = r"a\d+"
_DECL = re.compile(r"^  casadi_real ((?:a\d+, )*a\d+);$")
_VOIDS = re.compile(r"^  \(void\)arg; \(void\)res; \(void\)iw; \(void\)w; \(void\)mem;$")
_ARG = re.compile(r"arg\[(\d+)\]\? arg\[\1\]\[(\d+)\] : 0")
_ASSIGN = re.compile(rf"^  ({_ID})=(.*);$")
_RES = re.compile(rf"^  if \(res\[(\d+)\]!=0\) res\[\1\]\[(\d+)\]=({_ID});$")
_TERNARY = re.compile(rf"^\(({_ID})\?({_ID}):0\)$")
_NOT = re.compile(rf"^\(!({_ID})\)$")
_CMP = re.compile(rf"^\(({_ID})(<=|>=|<|>|==|!=)({_ID})\)$")
_LOGIC = re.compile(rf"^\(({_ID})(&&|\|\|)({_ID})\)$")
_LITERAL = re.compile(r"(?<![\w.])(\d+\.\d*(?:e[+-]?\d+)?|\d+e[+-]?\d+)")
_CALL = re.compile(r"\b([A-Za-z_]\w*)\(")
#: what a rewritten right-hand side may contain: registers, arguments, macros, operators
_ALLOWED = re.compile(
    r"^(?:a\d+|arg\[\d+\]\[\d+\]|SSMR_[A-Z0-9]+|ssmr_\w+|SSMR_R\([0-9.e+-]+\)"
    r"|SSMR_HUGE\([0-9.e+-]+\)|[-+*/(),?:!=<>&| ])+$"
)


class TransformError(ValueError):
    """A statement of the CasADi output that the rewrite does not know."""


@dataclass(frozen=True)
class Function:
    """One generated function: its name, signature comment and statement lines."""

    name: str
    signature: str
    lines: tuple[str, ...]


def extract(source: str, name: str) -> Function:
    """The body of the CasADi function ``name`` (located by its signature comment)."""
    m = re.search(rf"^/\* {re.escape(name)}:(\(.*\)->\(.*\)) \*/\n", source, re.M)
    if m is None:
        raise TransformError(f"{name}: no such function in the generated C")
    rest = source[m.end() :]
    head = re.match(r"static int (casadi_f\d+)\(.*\) \{\n", rest)
    if head is None:
        raise TransformError(f"{name}: unexpected function header")
    body = rest[head.end() : rest.index("\n}\n")]
    return Function(name, m.group(1), tuple(body.split("\n")))


def literal(text: str) -> str:
    """A CasADi literal as a real-type-generic macro call."""
    value = float(text)
    if value != 0.0 and abs(value) > FLT_MAX:
        return f"SSMR_HUGE({text})"
    if "." not in text:  # 1e-06 -> 1.e-06 so that the f suffix pastes onto a float literal
        text = text.replace("e", ".e", 1)
    return f"SSMR_R({text})"


def frozen_literal(value: float) -> str:
    """A parameter value as a literal: shortest round-trip decimal, exact in double."""
    return literal(repr(float(value)).replace("inf", "INVALID"))


def _rhs(rhs: str, frozen: Mapping[tuple[int, int], float]) -> str:
    def arg(m: re.Match[str]) -> str:
        key = (int(m.group(1)), int(m.group(2)))
        if key in frozen:
            return "\0" + frozen_literal(frozen[key]) + "\0"
        return f"arg[{key[0]}][{key[1]}]"

    rhs = _ARG.sub(arg, rhs)
    if m := _TERNARY.match(rhs):
        return f"(({m.group(1)}!={ZERO})?{m.group(2)}:{ZERO})"
    if m := _NOT.match(rhs):
        return f"(({m.group(1)}=={ZERO})?{ONE}:{ZERO})"
    if m := _CMP.match(rhs):
        return f"(({m.group(1)}{m.group(2)}{m.group(3)})?{ONE}:{ZERO})"
    if m := _LOGIC.match(rhs):
        a, op, b = m.groups()
        return f"((({a}!={ZERO}){op}({b}!={ZERO}))?{ONE}:{ZERO})"

    def call(m: re.Match[str]) -> str:
        if m.group(1) not in FUNCTIONS:
            raise TransformError(f"unknown function {m.group(1)}")
        return FUNCTIONS[m.group(1)] + "("

    # literals already produced for frozen arguments are protected by \0 marks
    parts = rhs.split("\0")
    for i in range(0, len(parts), 2):
        parts[i] = _LITERAL.sub(lambda m: literal(m.group(1)), _CALL.sub(call, parts[i]))
    return "".join(parts)


def _names(signature: str) -> tuple[list[str], list[str]]:
    """Input and output names of a signature ``(q[3],eta[2])->(tau[2])``."""
    ins, outs = signature.split(")->(")
    return [re.sub(r"\[.*", "", x) for x in ins.strip("()").split(",")], [
        re.sub(r"\[.*", "", x) for x in outs.strip("()").split(",")
    ]


def prototype(fn: Function, new_name: str, bound: Sequence[str] = (), skip: int = 0) -> str:
    """The C prototype: ``bound`` parameter declarations replace the first ``skip``
    inputs, then one restrict pointer per remaining input and per output."""
    ins, outs = _names(fn.signature)
    params = [*bound, *(f"const ssmr_real *restrict in_{n}" for n in ins[skip:])]
    params += [f"ssmr_real *restrict out_{n}" for n in outs]
    return f"static void {new_name}(\n    " + ",\n    ".join(params) + ")"


def transform(
    fn: Function,
    new_name: str,
    frozen: Mapping[tuple[int, int], float] | None = None,
    bind: Sequence[Sequence[str]] = (),
    bound: Sequence[str] = (),
) -> str:
    """``static void new_name(const ssmr_real *restrict in_q, ..., ssmr_real *restrict
    out_tau, ...)``, arguments named as in the CasADi signature.

    ``frozen`` maps (argument, entry) to a value compiled in as a literal. ``bind`` gives,
    for the first len(bind) inputs, the C expression of every entry (e.g. ``y->X``), read
    in place instead of copied; ``bound`` declares what those expressions use.
    """
    frozen = frozen or {}
    ins, outs = _names(fn.signature)
    out = [f"/* {fn.name}:{fn.signature} */", prototype(fn, new_name, bound, len(bind)) + " {"]
    used_args = set()
    for line in fn.lines:
        if _VOIDS.match(line) or line == "  return 0;":
            continue
        if m := _DECL.match(line):
            out.append(f"  ssmr_real {m.group(1)};")
            continue
        if m := _RES.match(line):
            out.append(f"  out_{outs[int(m.group(1))]}[{m.group(2)}]={m.group(3)};")
            continue
        m = _ASSIGN.match(line)
        if m is None:
            raise TransformError(f"{fn.name}: unknown statement {line!r}")
        rhs = _rhs(m.group(2), frozen)
        if not _ALLOWED.match(rhs) or re.search(r"(?<![\w.(])\d+(?![\w.(\[\]])", _strip(rhs)):
            raise TransformError(f"{fn.name}: cannot rewrite {line!r} (got {rhs!r})")
        used_args |= {int(i) for i in re.findall(r"arg\[(\d+)\]", rhs)}
        rhs = re.sub(r"arg\[(\d+)\]\[(\d+)\]", lambda a: _read(a, ins, bind), rhs)
        out.append(f"  {m.group(1)}={rhs};")
    unused = [f"in_{ins[i]}" for i in range(len(bind), len(ins)) if i not in used_args]
    text = "\n".join(out)
    for decl in bound:
        name = decl.split()[-1]
        if not re.search(rf"\b{name}->|\b{name}\[", text):
            unused.append(name)
    if unused:  # keep -Wunused quiet when folding removed every read of an argument
        out.insert(2, "  " + " ".join(f"(void){n};" for n in unused))
    out.append("}")
    return "\n".join(out) + "\n"


def _read(m: re.Match[str], ins: Sequence[str], bind: Sequence[Sequence[str]]) -> str:
    i, j = int(m.group(1)), int(m.group(2))
    return bind[i][j] if i < len(bind) else f"in_{ins[i]}[{j}]"


def _strip(rhs: str) -> str:
    """rhs without macro arguments and register names (what is left must hold no int)."""
    rhs = re.sub(r"SSMR_(?:R|HUGE)\([0-9.e+-]+\)", "L", rhs)
    rhs = re.sub(r"arg\[\d+\]\[\d+\]", "A", rhs)
    return re.sub(r"\b(?:a\d+|SSMR_\w+|ssmr_\w+)\b", "V", rhs)


def frozen_map(
    values: Sequence[Sequence[float]], first_arg: int = 5
) -> dict[tuple[int, int], float]:
    """(argument, entry) -> value for consecutive parameter arguments from ``first_arg``."""
    return {(first_arg + i, j): float(v) for i, vec in enumerate(values) for j, v in enumerate(vec)}
