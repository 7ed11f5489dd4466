"""The paper's printed model equations (1), (3), (5), (9), (10)-(12), transcribed verbatim.

Nothing here is corrected: these are the formulas exactly as printed, including the ones
the derivation shows to be wrong. They use the same SymPy symbols as :mod:`ssmr_codegen.model`
so a printed and a derived expression can be subtracted.
"""

from __future__ import annotations

import sympy as sp

from ssmr_codegen.model import I, a, b, c, g, m, mu_x, mu_y, omega, r, theta, v, x_icr, x_icr_dot

sgn = sp.sign

# (1) wheel velocities, rows (v_ix, v_iy) for wheels 1..4
v1x = v2x = v - c * omega
v3x = v4x = v + c * omega
v2y = v3y = (-x_icr + b) * omega
v1y = v4y = (-x_icr - a) * omega
eq1 = sp.Matrix([[v1x, v1y], [v2x, v2y], [v3x, v3y], [v4x, v4y]])

# (3) Pfaffian constraint
eq3 = sp.Matrix([[-sp.sin(theta), sp.cos(theta), x_icr]])

# (5)
eq5 = sp.Matrix(
    [
        [sp.cos(theta), x_icr * sp.sin(theta)],
        [sp.sin(theta), -x_icr * sp.cos(theta)],
        [0, 1],
    ]
)

# (10)-(12), resistive forces "in the inertial frame" and resistive moment
F_rx = m * g * mu_x * sp.cos(theta) * (sgn(v2x) + sgn(v4x)) / 2 - m * g * mu_y * sp.sin(theta) * (
    a * sgn(v3y) + b * sgn(v4y)
) / (a + b)
F_ry = m * g * mu_x * sp.sin(theta) * (sgn(v2x) + sgn(v4x)) / 2 + m * g * mu_y * sp.cos(theta) * (
    a * sgn(v3y) + b * sgn(v4y)
) / (a + b)
M_r = (
    m * g * (2 * a * b * mu_y * sgn(v3y) - 2 * a * b * mu_y * sgn(v4y)) / (2 * (a + b))
    - m * g * (a * c * mu_x * sgn(v2x) + a * c * mu_x * sgn(v4x)) / (2 * (a + b))
    - m * g * (b * c * mu_x * sgn(v2x) + b * c * mu_x * sgn(v4x)) / (2 * (a + b))
)
eq10, eq11, eq12 = F_rx, F_ry, M_r

# (9) reduced-model terms
eq9_M = sp.Matrix([[m, 0], [0, m * x_icr**2 + I]])
eq9_C = m * x_icr * sp.Matrix([[0, omega], [-omega, x_icr_dot]])
eq9_R = sp.Matrix([F_rx, x_icr * F_ry + M_r])
eq9_B = 1 / r * sp.Matrix([[1, 1], [-c, c]])


def printed_R_tilde() -> sp.Matrix:
    """The printed R~ of (9) with (10)-(12), 2x1, N and N m (uses exact sgn, as printed)."""
    return eq9_R
