"""Argument layout of the generated functions (standard library only).

Shared by the code generator, which packs symbols in this order, and by the runtime, which
packs numbers in the same order. Units: m, kg, s, rad, N, N m.
"""

from __future__ import annotations

ROBOT = ("a", "b", "c", "r", "m", "I", "g")
NOMINAL = ("mu_x0", "mu_y0", "x_icr0")
GAINS = (
    "k_x", "k_y", "k_theta", "beta_1", "beta_2", "gamma_1", "gamma_2", "k_11", "k_12",
    "k_21", "k_22", "sigma_1", "sigma_2", "alpha_0", "alpha_1", "phi", "kappa", "delta",
)  # fmt: skip
#: selector values are small integers stored as doubles; epsilon is the controller's tanh width.
#: New options are appended, so the index of every existing one stays.
OPTIONS = ("nominal_model", "compensation", "adaptation", "friction", "epsilon", "kinematics")
PLANT_FRICTION = ("friction", "epsilon")
PARAMS = ROBOT + NOMINAL + GAINS + OPTIONS + tuple(f"plant_{n}" for n in PLANT_FRICTION)

#: closed-loop state x
STATE = (
    "X", "Y", "theta", "X_ref", "Y_ref", "theta_ref", "v", "omega",
    "e_z1", "e_z2", "b0_hat1", "b0_hat2", "b1_hat1", "b1_hat2",
)  # fmt: skip
#: exogenous signals w(t): true plant parameters, disturbance, reference velocities
EXOGENOUS = (
    "mu_x", "mu_y", "x_icr", "x_icr_dot", "tau_d1", "tau_d2",
    "v_ref", "omega_ref", "v_ref_dot", "omega_ref_dot",
)  # fmt: skip
#: signals recorded at the start of each step
SIGNALS = (
    "tau_left", "tau_right", "S_1", "S_2", "rho_1", "rho_2", "v_c", "omega_c",
    "e_x", "e_y", "e_theta", "S_1_dot", "S_2_dot", "v_dot", "omega_dot",
    "b0_hat1_dot", "b0_hat2_dot", "b1_hat1_dot", "b1_hat2_dot",
)  # fmt: skip

#: RK4 samples of w per step: at t, t + h/2 and t + h
RK4_SAMPLES = 3
#: steps per call of the generated multi-step function
CHUNK_STEPS = 1000

#: the parameters the fast variant (generated/ssmr_fast.c) is specialised to; every other
#: parameter stays a run-time input. Selector values are indices into the tuples below.
FAST_FIXED = {
    "nominal_model": 0.0, "compensation": 0.0, "adaptation": 0.0, "friction": 0.0,
    "gamma_1": 1.5, "gamma_2": 1.5, "sigma_1": 0.5, "sigma_2": 0.5, "plant_friction": 0.0,
}  # fmt: skip

NOMINAL_MODELS = ("derived", "as_printed")
COMPENSATIONS = ("as_printed", "sign", "saturation")
ADAPTATIONS = ("as_printed", "leakage", "dead_zone")
FRICTIONS = ("sign", "tanh")
#: the point the kinematic loop tracks: the centre of mass (as printed) or the ICR point P
KINEMATICS = ("com", "icr_point")


def index(names: tuple[str, ...], name: str) -> int:
    return names.index(name)
