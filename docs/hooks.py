"""mkdocs hooks: the pages whose content comes from the toolkit itself, never typed by hand.

- design/model.md, design/control.md: the derivation reports of derivations/ (written by
  ``make generate``), as they are;
- design/verdicts.md: one table over derivations/verdicts.json;
- reference/commands.md: the ``--help`` of every ``ssmr`` command;
- in any page, ``{{ bench.targets }}`` becomes the targets table of docs/bench.json (met or
  missed), ``{{ bench.table }}`` the whole terminal table, and ``{{ bench:KEY }}`` /
  ``{{ bench:KEY:FORMAT }}`` one value of it (e.g. ``{{ bench:sim_loop_ms:.1f }}``).
"""

from __future__ import annotations

import contextlib
import io
import json
import re
from pathlib import Path
from typing import Any

from mkdocs.config.defaults import MkDocsConfig
from mkdocs.structure.files import File, Files
from mkdocs.structure.pages import Page

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "docs" / "bench.json"


def _derivation(name: str) -> str:
    text = (ROOT / "derivations" / name).read_text(encoding="utf-8")
    return text


def _verdicts() -> str:
    data: dict[str, dict[str, Any]] = json.loads(
        (ROOT / "derivations" / "verdicts.json").read_text(encoding="utf-8")
    )
    lines = [
        "# Verdicts",
        "",
        "Every printed equation the toolkit checks, with the verdict and how it was reached "
        "(from `derivations/verdicts.json`, written by `make generate`). The reasoning for "
        "each is in the [model](model.md) and [control](control.md) reports.",
        "",
        "| eq. | what | verdict | method | note |",
        "|---|---|---|---|---|",
    ]
    for eq, v in data.items():
        note = str(v.get("note", "")).replace("|", "\\|").replace("\n", " ")
        verdict = v.get("verdict", "")
        shown = f"**{verdict}**" if verdict != "matches" else verdict
        lines.append(
            f"| ({eq}) | {v.get('title', '')} | {shown} | {v.get('method', '')} | {note} |"
        )
    return "\n".join(lines) + "\n"


def _commands() -> str:
    from ssmr_codegen import __main__ as ssmr

    parts = [
        "# Commands",
        "",
        "Every tool is a subcommand of `ssmr` (installed with the package) and also runs as "
        "`python -m ssmr_codegen.<module>` with the same options and exit status. This page "
        "is each command's own `--help`.",
        "",
        "```text",
        ssmr.usage(),
        "```",
    ]
    for name in ssmr.COMMANDS:
        out = io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):
            ssmr.main([name, "--help"])
        parts += ["", f"## ssmr {name}", "", "```text", out.getvalue().rstrip(), "```"]
    return "\n".join(parts) + "\n"


GENERATED = {
    "design/model.md": lambda: _derivation("model.md"),
    "design/control.md": lambda: _derivation("control.md"),
    "design/verdicts.md": _verdicts,
    "reference/commands.md": _commands,
}


def on_files(files: Files, config: MkDocsConfig) -> Files:
    for uri, render in GENERATED.items():
        files.append(File.generated(config, uri, content=render()))
    return files


def _bench() -> dict[str, Any]:
    data: dict[str, Any] = json.loads(BENCH.read_text(encoding="utf-8"))
    return data


def _bench_value(m: re.Match[str]) -> str:
    key, fmt = m.group(1), m.group(2) or ""
    results = _bench()
    if key not in results:
        raise KeyError(f"{{{{ bench:{key} }}}}: no such key in {BENCH.name}")
    v = results[key]
    return format(v, fmt) if fmt else str(v)


def on_page_markdown(markdown: str, page: Page, config: MkDocsConfig, files: Files) -> str:
    if "{{ bench" not in markdown:
        return markdown
    from ssmr_codegen import bench, bench_targets

    results = _bench()
    markdown = markdown.replace("{{ bench.targets }}", bench_targets.markdown(results))
    markdown = markdown.replace("{{ bench.firmware }}", firmware_table(results))
    markdown = markdown.replace("{{ bench.table }}", "```text\n" + bench.table(results) + "\n```")
    return re.sub(r"\{\{ bench:([A-Za-z0-9_]+)(?::([^}\s]+))? \}\}", _bench_value, markdown)


def firmware_table(results: dict[str, Any]) -> str:
    """Instructions per firmware step from the ``firmware_*`` keys of bench.json, and the
    Cortex-M4F footprint when it was measured."""
    cols = [("frozen", "double"), ("frozen", "float"), ("general", "double"), ("general", "float")]
    rows = [("-O2, unsaturated", ""), ("-O2, saturated (anti-windup path)", "_saturated")]
    out = [
        "| instructions per `ssmr_step` | " + " | ".join(f"{v} {r}" for v, r in cols) + " |",
        "|---|" + "---|" * len(cols),
    ]
    for label, suffix in rows:
        cells = []
        for v, r in cols:
            x = results.get(f"firmware_instructions_{v}_{r}{suffix}")
            cells.append("-" if x is None else f"{x:.0f}")
        out.append(f"| {label} | " + " | ".join(cells) + " |")
    for v in ("frozen", "general"):
        arm = results.get(f"firmware_arm_{v}")
        if isinstance(arm, dict):
            parts = ", ".join(f"{k} {val}" for k, val in arm.items())
            out.append(f"\nCortex-M4F, {v}: {parts}")
    if not any(isinstance(results.get(f"firmware_arm_{v}"), dict) for v in ("frozen", "general")):
        out.append("\nCortex-M4F footprint: not measured in this snapshot (no arm-none-eabi-gcc).")
    return "\n".join(out)
