"""The paper's printed control equations (13)-(48), transcribed verbatim.

Symbols are those of :mod:`ssmr_codegen.control`; per-axis quantities are written out
componentwise exactly as the paper defines its vector notation.
"""

from __future__ import annotations

import sympy as sp

from ssmr_codegen import control as ctl
from ssmr_codegen import model as mdl
from ssmr_codegen.control import (
    e_theta,
    e_x,
    e_y,
    e_z_dot_sym,
    k_theta,
    k_x,
    k_y,
    omega_ref,
    v_ref,
    z_c_ddot_sym,
)
from ssmr_codegen.controllers.ntsmc import law as nt
from ssmr_codegen.controllers.ntsmc.law import (
    alpha0,
    alpha1,
    b0,
    b0_hat,
    b1,
    b1_hat,
    beta,
    gamma,
    k1,
    k2,
    sigma,
)
from ssmr_codegen.model import omega, theta, v

sgn = sp.sign

# (13): note the printed matrix uses the robot heading theta, not theta_ref.
eq13 = sp.Matrix([[sp.cos(theta), 0], [sp.sin(theta), 0], [0, 1]]) * sp.Matrix([v_ref, omega_ref])

# (16): kept with the control stage, which the ``as_printed`` nominal model uses
eq16 = ctl.PRINTED_ERROR_RATE

# (17)
eq17 = sp.Matrix(
    [
        k_x * e_x + v_ref * sp.cos(e_theta),
        omega_ref + k_y * v_ref * e_y + k_theta * v_ref * sp.sin(e_theta),
    ]
)

# (18), in terms of the error rates
e_x_dot, e_y_dot, e_theta_dot = ctl.e_dot_sym
eq18 = sp.Matrix(
    [
        k_x * e_x_dot - v_ref * e_theta_dot * sp.sin(e_theta),
        k_y * v_ref * e_y_dot + k_theta * v_ref * e_theta_dot * sp.cos(e_theta),
    ]
)

w = e_z_dot_sym  # e_z_dot
e_z = nt.e_z

# (24)
eq24 = sp.Matrix([beta[i] * e_z[i] + sp.Abs(w[i]) ** gamma[i] * sgn(w[i]) for i in range(2)])


def eq25(w_dot: sp.Matrix) -> sp.Matrix:
    """(25) with e_z_ddot = ``w_dot``."""
    return sp.Matrix(
        [beta[i] * w[i] + gamma[i] * sp.Abs(w[i]) ** (gamma[i] - 1) * w_dot[i] for i in range(2)]
    )


def eq28_virtual(M0: sp.Matrix, C0: sp.Matrix, R0: sp.Matrix) -> sp.Matrix:
    """The bracket of (28): M0^-1 B tau_eq, 2x1."""
    return (
        sp.Matrix(
            [beta[i] / gamma[i] * sp.Abs(w[i]) ** (2 - gamma[i]) * sgn(w[i]) for i in range(2)]
        )
        + z_c_ddot_sym
        + M0.inv() * C0 * mdl.eta
        + M0.inv() * R0
    )


S = eq24
z_rho = sp.diag(sp.Abs(v), sp.Abs(omega))

# The bracket of (29): M0^-1 B tau_r, 2x1
eq29_virtual = (
    sp.Matrix([k1[i] * S[i] + k2[i] * sp.Abs(S[i]) ** sigma[i] * sgn(S[i]) for i in range(2)])
    + b0_hat
    + z_rho * b1_hat
)


def eq30_virtual(M0: sp.Matrix, C0: sp.Matrix, R0: sp.Matrix) -> sp.Matrix:
    """The bracket of (30): M0^-1 B tau, 2x1."""
    return eq28_virtual(M0, C0, R0) + eq29_virtual


# (31), with bbar = b_hat - b
bbar0, bbar1 = b0_hat - b0, b1_hat - b1
eq31 = sp.Matrix(
    [
        gamma[i]
        * sp.Abs(w[i]) ** (gamma[i] - 1)
        * (
            -k1[i] * S[i]
            - k2[i] * sp.Abs(S[i]) ** sigma[i] * sgn(S[i])
            + (bbar0 + z_rho * bbar1)[i]
        )
        for i in range(2)
    ]
)

# (33), in the symbols of control.lyapunov_rate: b_hat (not its rate) multiplies bbar.
eq33 = (
    (nt.S_sym.T * nt.S_dot_sym)[0]
    + alpha0 * (b0_hat.T * (b0_hat - b0))[0]
    + alpha1 * (b1_hat.T * (b1_hat - b1))[0]
)

# (38)-(41); the paper sets gamma_0i = gamma_1i = gamma_i and alpha_0i = alpha_0, alpha_1i = alpha_1
eq38 = gamma[0] / alpha0 * sp.Abs(S[0]) * sp.Abs(w[0]) ** (gamma[0] - 1)
eq39 = gamma[1] / alpha0 * sp.Abs(S[1]) * sp.Abs(w[1]) ** (gamma[1] - 1)
eq40 = gamma[0] / alpha1 * sp.Abs(S[0]) * sp.Abs(w[0]) ** (gamma[0] - 1) * sp.Abs(v)
eq41 = gamma[1] / alpha1 * sp.Abs(S[1]) * sp.Abs(w[1]) ** (gamma[1] - 1) * sp.Abs(omega)

# (48)
eta_min, V0 = sp.symbols("eta_min V_0", positive=True)
eq48 = sp.sqrt(2) / (2 * eta_min) * sp.sqrt(V0)


#: the printed nominal model lives with the control stage (the generated C uses it)
printed_nominal_model = ctl.printed_nominal_model
