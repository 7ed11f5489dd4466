"""Rendering of the derivation reports: Markdown with LaTeX that GitHub renders, and the
machine-readable verdicts. The documents themselves are assembled in :mod:`.derivations`."""

from __future__ import annotations

import json
import re
from collections.abc import Iterable, Sequence
from typing import Any

import sympy as sp

from ssmr_codegen.paper.compare import Comparison
from ssmr_codegen.provenance import Stamp

#: LaTeX spelling of the toolkit's symbol names, in the paper's notation.
LATEX_NAMES: dict[str, str] = {
    "x_icr": r"X_{ICR}",
    "x_icr_dot": r"\dot{X}_{ICR}",
    "x_icr0": r"X_{ICR0}",
    "mu_x": r"\mu_x",
    "mu_y": r"\mu_y",
    "mu_x0": r"\mu_{x0}",
    "mu_y0": r"\mu_{y0}",
    "epsilon": r"\varepsilon",
    "tau_left": r"\tau_L",
    "tau_right": r"\tau_R",
    "v_ref": r"v_{ref}",
    "omega_ref": r"\omega_{ref}",
    "v_ref_dot": r"\dot{v}_{ref}",
    "omega_ref_dot": r"\dot{\omega}_{ref}",
    "theta_ref": r"\theta_{ref}",
    "X_ref": r"X_{ref}",
    "Y_ref": r"Y_{ref}",
    "k_x": r"k_x",
    "k_y": r"k_y",
    "k_theta": r"k_\theta",
    "e_x": r"e_x",
    "e_y": r"e_y",
    "e_theta": r"e_\theta",
}


_PATTERNS = [
    (re.compile(r"^b([01])_hat([12])_dot$"), r"\dot{{\hat{{b}}}}_{{{0}{1}}}"),
    (re.compile(r"^b([01])_hat([12])$"), r"\hat{{b}}_{{{0}{1}}}"),
    (re.compile(r"^b_([01])([12])$"), r"b_{{{0}{1}}}"),
    (re.compile(r"^e_z([12])_dot$"), r"\dot{{e}}_{{z{0}}}"),
    (re.compile(r"^e_z([12])$"), r"e_{{z{0}}}"),
    (re.compile(r"^e_(x|y)_dot$"), r"\dot{{e}}_{0}"),
    (re.compile(r"^e_theta_dot$"), r"\dot{{e}}_\theta"),
    (re.compile(r"^S_([12])_dot$"), r"\dot{{S}}_{0}"),
    (re.compile(r"^v_c_dot$"), r"\dot{{v}}_c"),
    (re.compile(r"^omega_c_dot$"), r"\dot{{\omega}}_c"),
    (re.compile(r"^(v|omega)_dot$"), r"\dot{{\{0}}}"),
]


def _latex_name(name: str) -> str | None:
    if name in LATEX_NAMES:
        return LATEX_NAMES[name]
    for pattern, template in _PATTERNS:
        m = pattern.match(name)
        if m:
            return template.format(*m.groups()).replace("\\v", "v")
    return None


def latex(expr: sp.Basic | None) -> str:
    """LaTeX for ``expr`` with the paper's symbol names."""
    if expr is None:
        return r"\text{--}"
    names = {s: n for s in expr.free_symbols if (n := _latex_name(s.name)) is not None}
    return sp.latex(expr, symbol_names=names, mat_delim="[", mat_str="matrix")


def header_comment(input_hash: str, versions: dict[str, str]) -> str:
    return Stamp("ssmr_codegen", input_hash, versions, "make generate").banner("md")


def _block(expr: sp.Basic | None) -> str:
    return "$$\n" + latex(expr) + "\n$$"


def markdown_report(
    title: str,
    intro: str,
    comparisons: Sequence[Comparison],
    input_hash: str,
    versions: dict[str, str],
    sections: Iterable[tuple[str, str]] = (),
    claims: Sequence[Comparison] = (),
    claims_heading: str = "Beyond the paper",
    claims_intro: str = "",
    closing_sections: Iterable[tuple[str, str]] = (),
) -> str:
    """The report text: a summary table, then each equation, then free-form sections.

    ``claims`` are checks of closed-form statements that are not printed equations (the
    right side is "claimed", not "printed"); they get their own table and section, followed
    by ``closing_sections``.
    """
    lines = [header_comment(input_hash, versions), "", f"# {title}", "", intro, ""]
    lines += ["| eq. | what | verdict | method |", "|---|---|---|---|"]
    for c in comparisons:
        lines.append(f"| ({c.key}) | {c.title} | **{c.verdict}** | {c.method} |")
    lines.append("")
    for c in comparisons:
        lines += [f"## ({c.key}) {c.title}", "", f"**Verdict: {c.verdict}** ({c.method}).", ""]
        lines += [c.note, ""]
        for label, text in c.extra.items():
            lines += [f"*{label}:* {text}", ""]
        lines += ["Derived:", "", _block(c.derived), "", "Printed:", "", _block(c.printed), ""]
        if c.verdict == "differs" and c.difference is not None:
            lines += ["Derived minus printed, simplified:", "", _block(c.difference), ""]
    for heading, body in sections:
        lines += [f"## {heading}", "", body.strip(), ""]
    if claims:
        lines += [f"## {claims_heading}", "", claims_intro.strip(), ""]
        lines += ["| key | what | verdict | method |", "|---|---|---|---|"]
        for c in claims:
            lines.append(f"| `{c.key}` | {c.title} | **{c.verdict}** | {c.method} |")
        lines.append("")
        for c in claims:
            lines += [f"### `{c.key}` {c.title}", "", f"**Verdict: {c.verdict}** ({c.method}).", ""]
            lines += [c.note, ""]
            lines += ["Derived:", "", _block(c.derived), "", "Claimed:", "", _block(c.printed), ""]
            if c.verdict == "differs" and c.difference is not None:
                lines += ["Derived minus claimed, simplified:", "", _block(c.difference), ""]
    for heading, body in closing_sections:
        lines += [f"## {heading}", "", body.strip(), ""]
    return "\n".join(lines).rstrip() + "\n"


def verdict_entries(comparisons: Sequence[Comparison]) -> dict[str, dict[str, Any]]:
    """Machine-readable verdicts keyed by equation number."""
    out: dict[str, dict[str, Any]] = {}
    for c in comparisons:
        entry: dict[str, Any] = {
            "title": c.title,
            "verdict": c.verdict,
            "note": c.note,
            "method": c.method,
            "difference": None if c.difference is None else sp.sstr(c.difference),
        }
        entry.update({k: v for k, v in c.extra.items()})
        out[c.key] = entry
    return out


def verdicts_json(entries: dict[str, dict[str, Any]]) -> str:
    return json.dumps(entries, indent=2, sort_keys=False, ensure_ascii=False) + "\n"
