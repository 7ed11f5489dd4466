"""SIMD lanes across the samples of a study: CasADi's C of an RK4 step, K samples at once.

CasADi writes an SX function as straight-line C over scalar temporaries (``a012=(a010*a011);``).
:func:`translate` rewrites that body statement by statement into GCC vector extensions
(``vector_size``), one sample per lane, so the compiler emits packed SSE2/AVX/NEON
arithmetic. Every lane computes what the scalar code computes, bit for bit:

- + - * / and negation are IEEE operations, lane-wise the same; no contraction into FMA
  (the library is built with -std=c99, which turns -ffp-contract off);
- comparisons and && || ! give 1.0 / 0.0, selections (``c ? x : 0``, sign) pick whole lanes;
- fabs clears the sign bit; fmin / fmax select like the C library's (x <= y or y NaN: x);
- sqrt, sin, cos and every other libm call run per lane through the scalar libm, so lanes
  never use a vector libm (libmvec differs from the scalar libm in the last bits).

A lanes file holds the kernel twice: 2 lanes (SSE2, NEON: the portable build) and, on
x86-64 with GCC, 4 lanes compiled for AVX2 (a target pragma around that section only),
chosen at run time by what the CPU has. Both widths give the same bits.

A statement of any other shape (a call of another CasADi function, a work array) makes
:func:`translate` return None: that set then has no lanes and its studies run the scalar
batch. tests/test_batch.py checks lane rows against the NumPy reduction bit for bit.
"""

from __future__ import annotations

import re
from collections.abc import Callable

#: lanes per vector of each section of a lanes file: 2 (SSE2 and NEON registers hold 2
#: doubles) everywhere, 4 in a section compiled for AVX2 where the CPU has it
WIDTHS = (2, 4)

#: libm functions a lane form calls per lane (the scalar libm: the scalar bits)
UNARY = ("sqrt", "sin", "cos", "tan", "exp", "log", "tanh", "atan", "asin", "acos", "floor", "ceil")
BINARY = ("pow", "atan2", "fmod")
_A = r"a\d+"
_NUM = r"-?\d+\.?\d*(?:e[-+]?\d+)?"
Rule = tuple[re.Pattern[str], Callable[[re.Match[str]], str]]
_RULES: list[Rule] = [
    (re.compile(rf"^  ({_A})=arg\[(\d+)\]\? arg\[\2\]\[(\d+)\] : 0;$"),
     lambda m: f"  {m[1]}=arg[{m[2]}][{m[3]}];"),
    (re.compile(rf"^  ({_A})=({_NUM});$"), lambda m: f"  {m[1]}=ssmr_vb({m[2]});"),
    (re.compile(rf"^  ({_A})=\(({_A})([-+*/])({_A})\);$"),
     lambda m: f"  {m[1]}=({m[2]}{m[3]}{m[4]});"),
    (re.compile(rf"^  ({_A})=\(({_NUM})([-+*/])({_A})\);$"),
     lambda m: f"  {m[1]}=(ssmr_vb({m[2]}){m[3]}{m[4]});"),
    (re.compile(rf"^  ({_A})=\(({_A})([-+*/])({_NUM})\);$"),
     lambda m: f"  {m[1]}=({m[2]}{m[3]}ssmr_vb({m[4]}));"),
    (re.compile(rf"^  ({_A})=\(({_A})(<|<=|==|!=)({_A})\);$"),
     lambda m: f"  {m[1]}=ssmr_vt({m[2]}{m[3]}{m[4]});"),
    (re.compile(rf"^  ({_A})=\(({_A})&&({_A})\);$"),
     lambda m: f"  {m[1]}=ssmr_vt(({m[2]}!=SSMR_VZ)&({m[3]}!=SSMR_VZ));"),
    (re.compile(rf"^  ({_A})=\(({_A})\|\|({_A})\);$"),
     lambda m: f"  {m[1]}=ssmr_vt(({m[2]}!=SSMR_VZ)|({m[3]}!=SSMR_VZ));"),
    (re.compile(rf"^  ({_A})=\(!({_A})\);$"), lambda m: f"  {m[1]}=ssmr_vt({m[2]}==SSMR_VZ);"),
    (re.compile(rf"^  ({_A})=\(-({_A})\);$"), lambda m: f"  {m[1]}=(-{m[2]});"),
    (re.compile(rf"^  ({_A})=\(({_A})\?({_A}):0\);$"),
     lambda m: f"  {m[1]}=ssmr_vsel({m[2]}!=SSMR_VZ,{m[3]},SSMR_VZ);"),
    (re.compile(rf"^  ({_A})=casadi_sign\(({_A})\);$"),
     lambda m: f"  {m[1]}=ssmr_vsign({m[2]});"),
    (re.compile(rf"^  ({_A})=casadi_fabs\(({_A})\);$"), lambda m: f"  {m[1]}=ssmr_vabs({m[2]});"),
    (re.compile(rf"^  ({_A})=casadi_sq\(({_A})\);$"), lambda m: f"  {m[1]}=({m[2]}*{m[2]});"),
    (re.compile(rf"^  ({_A})=casadi_fmin\(({_A}),({_A})\);$"),
     lambda m: f"  {m[1]}=ssmr_vmin({m[2]},{m[3]});"),
    (re.compile(rf"^  ({_A})=casadi_fmax\(({_A}),({_A})\);$"),
     lambda m: f"  {m[1]}=ssmr_vmax({m[2]},{m[3]});"),
    (re.compile(rf"^  ({_A})=({'|'.join(UNARY)})\(({_A})\);$"),
     lambda m: f"  {m[1]}=ssmr_v{m[2]}({m[3]});"),
    (re.compile(rf"^  ({_A})=({'|'.join(BINARY)})\(({_A}),({_A})\);$"),
     lambda m: f"  {m[1]}=ssmr_v{m[2]}({m[3]},{m[4]});"),
    (re.compile(rf"^  if \(res\[(\d+)\]!=0\) res\[\1\]\[(\d+)\]=({_A});$"),
     lambda m: f"  res[{m[1]}][{m[2]}]={m[3]};"),
    (re.compile(r"^  casadi_real ((?:a\d+, )*a\d+);$"), lambda m: f"  ssmr_v {m[1]};"),
    (re.compile(r"^  \(void\)arg; \(void\)res; \(void\)iw; \(void\)w; \(void\)mem;$"),
     lambda m: ""),
    (re.compile(r"^  return 0;$"), lambda m: "  return 0;"),
]  # fmt: skip

#: the vector type, its mask type and the exact lane-wise helpers the translation uses
#: (SSMR_LANES and the ssmr_ names are made concrete per width by :func:`for_width`)
PRELUDE = (
    "typedef double ssmr_v __attribute__((vector_size(8 * SSMR_LANES)));\n"
    "typedef long long int ssmr_m __attribute__((vector_size(8 * SSMR_LANES)));\n"
    "static const ssmr_v SSMR_VZ = {0};\n"
    "/* every lane x */\n"
    "static inline ssmr_v ssmr_vb(double x) {\n"
    "  ssmr_v r = SSMR_VZ;\n  int l;\n"
    "  for (l = 0; l < SSMR_LANES; ++l) r[l] = x;\n  return r;\n}\n"
    "/* a comparison's lanes (-1 / 0) as 1.0 / 0.0, like the scalar (a < b) */\n"
    "static inline ssmr_v ssmr_vt(ssmr_m m) { return (ssmr_v)(m & (ssmr_m)ssmr_vb(1.0)); }\n"
    "static inline ssmr_v ssmr_vsel(ssmr_m m, ssmr_v a, ssmr_v b) {\n"
    "  return (ssmr_v)((m & (ssmr_m)a) | (~m & (ssmr_m)b));\n}\n"
    "/* fabs: the sign bit cleared */\n"
    "static inline ssmr_v ssmr_vabs(ssmr_v x) {\n"
    "  return (ssmr_v)((ssmr_m)x & ~(ssmr_m)(-SSMR_VZ));\n}\n"
    "/* casadi_sign: x < 0 ? -1 : x > 0 ? 1 : x */\n"
    "static inline ssmr_v ssmr_vsign(ssmr_v x) {\n"
    "  return ssmr_vsel(x < SSMR_VZ, ssmr_vb(-1.0), ssmr_vsel(x > SSMR_VZ, ssmr_vb(1.0), x));\n}\n"
    "/* fmin, fmax as the C library's: x where x <= y (>= y) or y is NaN, else y */\n"
    "static inline ssmr_v ssmr_vmin(ssmr_v x, ssmr_v y) {\n"
    "  return ssmr_vsel((x <= y) | (y != y), x, y);\n}\n"
    "static inline ssmr_v ssmr_vmax(ssmr_v x, ssmr_v y) {\n"
    "  return ssmr_vsel((x >= y) | (y != y), x, y);\n}\n"
    "/* libm per lane: the scalar functions, so the scalar bits */\n"
    + "".join(
        f"static inline ssmr_v ssmr_v{f}(ssmr_v x) {{\n"
        f"  ssmr_v r = SSMR_VZ;\n  int l;\n  for (l = 0; l < SSMR_LANES; ++l) r[l] = {f}(x[l]);\n"
        "  return r;\n}\n"
        for f in UNARY
    )
    + "/* sin and cos of one argument in one loop, which GCC merges into one sincos call per\n"
    " * lane (the scalar step gets the same merge): the scalar bits, one libm call fewer */\n"
    "static inline void ssmr_vsincos(ssmr_v x, ssmr_v* s, ssmr_v* c) {\n"
    "  ssmr_v rs = SSMR_VZ, rc = SSMR_VZ;\n  int l;\n"
    "  for (l = 0; l < SSMR_LANES; ++l) {\n    rs[l] = sin(x[l]);\n    rc[l] = cos(x[l]);\n  }\n"
    "  *s = rs;\n  *c = rc;\n}\n"
    + "".join(
        f"static inline ssmr_v ssmr_v{f}(ssmr_v x, ssmr_v y) {{\n"
        "  ssmr_v r = SSMR_VZ;\n  int l;\n"
        f"  for (l = 0; l < SSMR_LANES; ++l) r[l] = {f}(x[l], y[l]);\n"
        "  return r;\n}\n"
        for f in BINARY
    )
)


def step_body(code: str, step: str) -> list[str] | None:
    """The lines of the static CasADi function behind the exported ``step`` (its body
    between the braces), or None if ``step`` is not a plain wrapper of one."""
    wrapper = re.search(
        rf"CASADI_SYMBOL_EXPORT int {re.escape(step)}\(const casadi_real\*\* arg[^{{]*\{{\s*"
        r"return (casadi_f\d+)\(arg, res, iw, w, mem\);",
        code,
    )
    if wrapper is None:
        return None
    head = f"static int {wrapper.group(1)}(const casadi_real** arg, casadi_real** res,"
    start = code.find(head)
    if start < 0:
        return None
    end = code.index("\n}\n", start)
    return code[start:end].splitlines()[1:]


def translate(code: str, step: str, name: str) -> str | None:
    """``static int name(const ssmr_v** arg, ssmr_v** res)``: the body of ``step`` in
    ``code`` with one sample per lane, or None if a statement has no lane form."""
    lines = step_body(code, step)
    if lines is None:
        return None
    out = []
    for line in lines:
        for pattern, rewrite in _RULES:
            m = pattern.match(line)
            if m:
                text = rewrite(m)
                if text:
                    out.append(text)
                break
        else:
            return None
    out = paired_sincos(out)
    return f"static int {name}(const ssmr_v** arg, ssmr_v** res) {{\n" + "\n".join(out) + "\n}\n"


_TRIG = re.compile(rf"^  ({_A})=ssmr_v(sin|cos)\(({_A})\);$")
_ASSIGNED = re.compile(rf"^  ({_A})=")


def paired_sincos(lines: list[str]) -> list[str]:
    """Each sin of an argument with the next cos of the same value (or cos, then sin) as one
    ``ssmr_vsincos`` at the first of the two: the other result waits in a temporary until
    the second statement, which then copies it. Only where the argument is not assigned in
    between, so both see the value they saw before; each lane's results are unchanged."""
    out = list(lines)
    temps: list[str] = []
    done: set[int] = set()
    for i, line in enumerate(out):
        m = _TRIG.match(line)
        if m is None or i in done:
            continue
        dst, fn, arg = m[1], m[2], m[3]
        other = "cos" if fn == "sin" else "sin"
        for j in range(i + 1, len(out)):
            n = _TRIG.match(out[j])
            if n is not None and n[2] == other and n[3] == arg and j not in done:
                tmp = f"t{len(temps):03d}"
                temps.append(tmp)
                s, c = (dst, tmp) if fn == "sin" else (tmp, dst)
                out[i] = f"  ssmr_vsincos({arg},&{s},&{c});"
                out[j] = f"  {n[1]}={tmp};"
                done |= {i, j}
                break
            a = _ASSIGNED.match(out[j])
            if a is not None and a[1] == arg:
                break
    if temps:
        out.insert(0, f"  ssmr_v {', '.join(temps)};")
    return out


def for_width(section: str, width: int, loop: str) -> str:
    """A lanes section (:data:`PRELUDE`, a translated step, its kernel) for ``width`` lanes:
    SSMR_LANES, the vector types and helpers, and the ``<loop>_lanes`` names get the width,
    so sections of several widths live in one file."""
    text = section.replace("SSMR_LANES", str(width)).replace("SSMR_VZ", f"SSMR_VZ{width}")
    text = re.sub(r"\bssmr_", f"ssmr{width}_", text)
    return text.replace(f"{loop}_lanes", f"{loop}_lanes{width}")
