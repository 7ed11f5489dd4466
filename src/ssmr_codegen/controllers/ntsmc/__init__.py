"""The paper's adaptive nonsingular terminal sliding-mode torque loop, (24)-(41).

Declaration only (standard library); the symbolic law is :mod:`.law`. Defaults are the
paper's Section 5 values. gamma and sigma have open ranges: (24) is nonsingular only for
1 < gamma < 2, and the reaching law is finite-time only for 0 < sigma < 1.
"""

from __future__ import annotations

from ssmr_codegen.blocks import Entry, Option, entries

NAME = "ntsmc"
#: the candidate Lyapunov function the toolkit checks, and what else the law offers
LYAPUNOV = "(32)"
#: its sampled-data loop (firmware step inside): generated/ssmr_sampled.c, ssmr_sampled_init ...
FIRMWARE = "ssmr_sampled"
GENERATED = "ssmr_sim"
#: the corrected design: the paper's law with the options of scenarios/corrected.toml
PRESETS = {"ntsmc_corrected": "corrected"}
#: gains that act only under one option value (the others leave them unread)
GAIN_OPTIONS = {
    "phi": ("compensation", "saturation"),
    "kappa": ("adaptation", "leakage"),
    "delta": ("adaptation", "dead_zone"),
}


class Compensation(Option):
    """The bound compensation of (29)."""

    AS_PRINTED = 0  # b0_hat + |eta| b1_hat, sign-less as printed
    SIGN = 1  # times sgn(S): the form the stability proof needs
    SATURATION = 2  # times sat(S / phi): a boundary layer


class Adaptation(Option):
    """The adaptive laws (38)-(41)."""

    AS_PRINTED = 0
    LEAKAGE = 1  # sigma-modification -kappa b_hat
    DEAD_ZONE = 2  # frozen while |S| < delta


GAINS: tuple[Entry, ...] = (
    *entries("beta_1 beta_2", source="gains.beta", lo=1e-6, hi=1e6, default=2.4,
             doc="surface slope of (24)"),
    *entries("gamma_1 gamma_2", source="gains.gamma", lo=1.0, hi=2.0, open_range=True,
             default=1.5, doc="surface exponent of (24)"),
    *entries("k_11 k_12", source="gains.k1", lo=1e-6, hi=1e6, default=4.5,
             doc="linear reaching gain of (29)"),
    *entries("k_21 k_22", source="gains.k2", lo=1e-6, hi=1e6, default=20.0,
             doc="power reaching gain of (29)"),
    *entries("sigma_1 sigma_2", source="gains.sigma", lo=0.0, hi=1.0, open_range=True,
             default=0.5, doc="reaching-law exponent of (29)"),
    Entry("alpha_0", source="gains.alpha0", lo=1e-6, hi=1e9, default=22.0,
          doc="adaptation weight of b0 in (32)"),
    Entry("alpha_1", source="gains.alpha1", lo=1e-6, hi=1e9, default=22.0,
          doc="adaptation weight of b1 in (32)"),
    Entry("phi", source="gains.phi", lo=1e-9, hi=1e3, default=0.05,
          doc="boundary layer of the saturation compensation"),
    Entry("kappa", source="gains.kappa", lo=0.0, hi=1e6, default=0.01,
          doc="leakage gain of the sigma-modification"),
    Entry("delta", source="gains.delta", lo=0.0, hi=1e6, default=0.01,
          doc="dead zone of the adaptation"),
)  # fmt: skip

OPTIONS: tuple[Entry, ...] = (
    Entry("compensation", source="controller.compensation", option=Compensation,
          default="as_printed", doc="bound compensation of (29)"),
    Entry("adaptation", source="controller.adaptation", option=Adaptation,
          default="as_printed", doc="adaptive laws (38)-(41)"),
)  # fmt: skip

#: states x_c: the integral velocity error e_z (19) and the bound estimates
STATES: tuple[Entry, ...] = (
    Entry("e_z1", "m", -1e3, 1e3, "initial.e_z[0]", doc="integral of e_z_dot, (19)"),
    Entry("e_z2", "rad", -1e3, 1e3, "initial.e_z[1]"),
    Entry("b0_hat1", "", -1e6, 1e6, "initial.b0_hat[0]", doc="estimate of b0, (38)-(39)"),
    Entry("b0_hat2", "", -1e6, 1e6, "initial.b0_hat[1]"),
    Entry("b1_hat1", "", -1e6, 1e6, "initial.b1_hat[0]", doc="estimate of b1, (40)-(41)"),
    Entry("b1_hat2", "", -1e6, 1e6, "initial.b1_hat[1]"),
    # the shared kinematic loop's X_ICR estimator (control.icr_estimator_rates), appended
    Entry("X_hat", "m", -1e3, 1e3, "initial.p_hat[0]", doc="estimator's observed position"),
    Entry("Y_hat", "m", -1e3, 1e3, "initial.p_hat[1]"),
    Entry("x_icr_hat", "m", -10.0, 10.0, "initial.x_icr_hat", doc="X_ICR estimate"),
    # the command filter's states (control.command_shaping), started at the measured eta
    Entry("v_cf", "m/s", -50.0, 50.0, "initial.eta[0]", doc="filtered command v_c"),
    Entry("omega_cf", "rad/s", -50.0, 50.0, "initial.eta[1]", doc="filtered command omega_c"),
)

#: diagnostic signals of the law
SIGNALS: tuple[Entry, ...] = (
    Entry("S_1", "m/s", doc="sliding surface (24)"),
    Entry("S_2", "rad/s"),
    Entry("S_1_dot", "m/s^2", doc="S_dot along the true motion, (25)"),
    Entry("S_2_dot", "rad/s^2"),
    Entry("b0_hat1_dot", "1/s", doc="adaptation rates"),
    Entry("b0_hat2_dot", "1/s"),
    Entry("b1_hat1_dot", "1/s"),
    Entry("b1_hat2_dot", "1/s"),
)

#: order of y (kept as before the plug-in split, so recorded files keep their columns)
RECORD = (
    "tau_left", "tau_right", "S_1", "S_2", "rho_1", "rho_2", "v_c", "omega_c",
    "e_x", "e_y", "e_theta", "S_1_dot", "S_2_dot", "v_dot", "omega_dot",
    "b0_hat1_dot", "b0_hat2_dot", "b1_hat1_dot", "b1_hat2_dot",
)  # fmt: skip
