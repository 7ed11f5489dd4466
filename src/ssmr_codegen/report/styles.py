"""How several controllers share one plot and all stay visible.

Two laws often give nearly the same curve (the ECDF of a metric the kinematic loop sets, a
torque saturated at the same limit). Drawn with the same line width, the one drawn last
hides the other completely. Here every controller gets its own colour, dash pattern and
marker, and the line width shrinks in drawing order (the z-order grows): a curve drawn over
an identical one leaves it visible as a wider band of another colour and dash beneath it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

#: dash patterns, in order (matplotlib linestyles)
DASHES: tuple[Any, ...] = ("-", "--", "-.", ":", (0, (5, 1, 1, 1, 1, 1)), (0, (8, 2)))
#: markers, in order (hollow ones read better where curves overlap)
MARKERS = ("o", "s", "^", "D", "v", "P", "X")
#: line width of the first controller drawn and of the last, points
WIDEST, NARROWEST = 3.2, 1.0
#: markers per line, as a fraction of the axes diagonal between two of them
MARK_STEP = 0.09


def law_styles(names: Sequence[str]) -> dict[str, dict[str, Any]]:
    """Keyword arguments of ``Axes.plot`` for each controller, in drawing order: ``color``,
    ``linestyle``, ``marker`` (hollow, staggered so that two laws' markers never coincide),
    ``markevery``, ``lw`` (decreasing from :data:`WIDEST` to :data:`NARROWEST`) and
    ``zorder`` (increasing). Draw the controllers in the order given."""
    n = len(names)
    out: dict[str, dict[str, Any]] = {}
    for i, name in enumerate(names):
        lw = WIDEST - (WIDEST - NARROWEST) * (i / (n - 1) if n > 1 else 1.0)
        out[name] = {
            "color": f"C{i % 10}",
            "linestyle": DASHES[i % len(DASHES)],
            "marker": MARKERS[i % len(MARKERS)],
            "markevery": (MARK_STEP * (i + 0.5) / max(n, 1), MARK_STEP),
            "markersize": 4.5,
            "markerfacecolor": "none",
            "lw": lw,
            "zorder": 2 + i,
        }
    return out


def step_style(style: dict[str, Any]) -> dict[str, Any]:
    """The part of a :func:`law_styles` entry that ``Axes.hist(histtype="step")`` takes."""
    return {k: style[k] for k in ("color", "linestyle", "lw", "zorder")}


def scatter_style(style: dict[str, Any]) -> dict[str, Any]:
    """The part of a :func:`law_styles` entry that ``Axes.scatter`` takes: hollow markers of
    the law's shape and colour."""
    return {
        "marker": style["marker"],
        "facecolors": "none",
        "edgecolors": style["color"],
        "linewidths": 0.8,
        "zorder": style["zorder"],
    }
