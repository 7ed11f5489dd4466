"""The one strict renderer of the text templates (C, Make, CMake, Markdown).

Templates are real files next to the code that fills them (``firmware/templates``,
``fmu/templates``) with ``@KEY@`` placeholders (upper case, digits, underscores): a
placeholder without a value, or a value no placeholder uses, is an error, never a silent gap
in generated code. Templates compute nothing (no loops, no arithmetic): the writers pass
finished text, so an index or a unit is decided once, in the Python that owns it.

Why not Jinja2: ``{{ }}`` collides with C's braces (initialisers like ``{ {x} }``) and
``@...@`` with Make's ``$@``; a placeholder grammar that C, Make and Markdown never contain,
checked both ways, is all these templates need.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path

#: a placeholder: @ + an upper-case identifier + @ (Make's $@ and e-mail addresses are not)
PLACEHOLDER = re.compile(r"@([A-Z][A-Z0-9_]*)@")


class TemplateError(ValueError):
    """A template and its values do not match."""


def placeholders(template: str) -> set[str]:
    """The keys a template asks for."""
    return set(PLACEHOLDER.findall(template))


def fill(template: str, values: Mapping[str, str], name: str = "template") -> str:
    """``template`` with every ``@KEY@`` replaced by ``values[KEY]``, in one pass (a value
    that itself contains ``@KEY@`` is not expanded again).

    Raises TemplateError naming the keys when one is missing or one is not used.
    """
    wanted = placeholders(template)
    missing, unused = sorted(wanted - set(values)), sorted(set(values) - wanted)
    if missing or unused:
        raise TemplateError(f"{name}: no value for {missing}; values not used: {unused}")
    return PLACEHOLDER.sub(lambda m: values[m.group(1)], template)


def render(path: Path, values: Mapping[str, str]) -> str:
    """The template file ``path`` filled with ``values`` (:func:`fill`)."""
    return fill(path.read_text(encoding="utf-8"), values, path.name)
