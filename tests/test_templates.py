"""The one template renderer is strict both ways, and every shipped template fills."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from ssmr_codegen import templates

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "ssmr_codegen"


def test_missing_and_unused_values_are_errors() -> None:
    with pytest.raises(templates.TemplateError, match=r"no value for \['B'\]"):
        templates.fill("@A@ @B@", {"A": "1"})
    with pytest.raises(templates.TemplateError, match=r"not used: \['C'\]"):
        templates.fill("@A@", {"A": "1", "C": "2"})


def test_one_pass_and_make_variables_untouched() -> None:
    assert templates.fill("$@ $^ @A@ a@b.c", {"A": "@A@"}) == "$@ $^ @A@ a@b.c"


@pytest.mark.parametrize(
    "path", sorted((PACKAGE / "firmware" / "templates").iterdir())
    + sorted((PACKAGE / "fmu" / "templates").iterdir()), ids=lambda p: p.name,
)  # fmt: skip
def test_every_placeholder_is_a_key(path: Path) -> None:
    """No text that looks like a placeholder but is not one (``@banner@``, ``@ KEY@``): it
    would stay in the output unfilled."""
    stripped = templates.PLACEHOLDER.sub("", path.read_text(encoding="utf-8"))
    assert not re.search(r"@\s*[A-Za-z_][A-Za-z0-9_]*\s*@", stripped), path.name
