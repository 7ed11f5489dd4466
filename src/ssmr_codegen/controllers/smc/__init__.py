"""Conventional sliding mode: linear surface, boundary-layer reaching law, no adaptation.

S = e_z_dot + lambda e_z (e_z the integral of eta_c - eta, (19)), and
tau = B0^-1 [M0 (eta_c_dot + lambda e_z_dot + K sat(S / phi)) + C0 eta + R0], so that along
the nominal model S_dot = -K sat(S / phi): S reaches the layer |S| <= phi in finite time if
K exceeds the bound of M0^-1 rho, and inside it decays with rate K / phi. Declaration only
(standard library); the law is :mod:`.law`. Defaults: tuned by :mod:`ssmr_codegen.tuning`
(same peak torque as the NTSMC on ``paper``).
"""

from __future__ import annotations

from ssmr_codegen.blocks import Entry, entries
from ssmr_codegen.controllers import baseline

NAME = "smc"

GAINS = (
    *entries("smc_lambda_1 smc_lambda_2", "1/s", source="gains.smc_lambda", lo=1e-6, hi=1e5,
             default=23.79, doc="surface slope"),
    Entry("smc_k_1", "m/s^2", 1e-6, 1e7, "gains.smc_k[0]", default=1.505, doc="reaching gain"),
    Entry("smc_k_2", "rad/s^2", 1e-6, 1e7, "gains.smc_k[1]", default=3.882),
    Entry("smc_phi_1", "m/s", 1e-9, 1e3, "gains.smc_phi[0]", default=0.06324,
          doc="boundary-layer width"),
    Entry("smc_phi_2", "rad/s", 1e-9, 1e3, "gains.smc_phi[1]", default=0.1632),
)  # fmt: skip
OPTIONS: tuple = ()
STATES, SIGNALS, RECORD = baseline.STATES, baseline.SIGNALS, baseline.RECORD


def tuning(
    w: float, m0: tuple[float, float], k: tuple[float, float], robot: object = None
) -> dict[str, tuple[float, float]]:
    """Surface slope w, reaching gain k (above the uncertainty bound), layer k / w."""
    return {"smc_lambda": (w, w), "smc_k": k, "smc_phi": (k[0] / w, k[1] / w)}
