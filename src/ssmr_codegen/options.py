"""The options of the shared stages, as enums (standard library only).

An option's member value is the selector number the generated code takes in its packed
parameters; the lower-case member name is the word a scenario file uses
(:class:`ssmr_codegen.blocks.Option`). The kinematic loop (:mod:`ssmr_codegen.control`), the
layout and the loaded scenario all use these same members, so no stage compares strings.
A law's own options live in its declaration (``controllers/<law>/__init__.py``).
"""

from __future__ import annotations

from ssmr_codegen.blocks import Option


class NominalModel(Option):
    """The controller's nominal model (21)."""

    DERIVED = 0
    AS_PRINTED = 1  # the printed R~ (10)-(12) and error dynamics (16)


class Friction(Option):
    """Direction function of Coulomb friction (the plant's and the controller's model)."""

    SIGN = 0
    TANH = 1  # tanh(x / epsilon)


class Kinematics(Option):
    """The point the kinematic loop tracks."""

    COM = 0  # centre of mass, as printed
    ICR_POINT = 1  # the body point P at x = X_ICR0
    POINT = 2  # the body point at x = point_x
    ICR_ESTIMATE = 3  # the point icr_margin ahead of the online X_ICR estimate


class CommandFilter(Option):
    """Shaping of the kinematic commands (17) before the torque loop."""

    OFF = 0  # eta_c = (17), as printed
    ON = 1  # eta_c a state: (17) clamped in magnitude, followed at a bounded rate
