"""The one argument layout of the generated functions (standard library only).

Every argument block is declared here once, with names, units, ranges and the scenario key
each value comes from; the control law adds its own blocks (:mod:`ssmr_codegen.controllers`).
The code generator packs symbols by these names, the runtime packs numbers by them
(:func:`pack_params`, :func:`pack_state`), results look columns up by them, and the generated
headers export one index constant per entry (``SSMR_GAIN_K_X``, ``SSMR_STATE_E_Z1``, ...).

Order is the C ABI: the shared entries first, then the law's (its gains after k_theta, its
options after nominal_model, its states after eta); new entries are appended.
Units: m, kg, s, rad, N, N m.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from ssmr_codegen.blocks import Block, Entry, Option
from ssmr_codegen.controllers import BASELINES, DECLARATIONS, DEFAULT
from ssmr_codegen.options import CommandFilter, Friction, Kinematics, NominalModel

# the options of the shared stages are ssmr_codegen.options' (imported above, used below)
#: the law the generated C implements
CONTROLLER = DECLARATIONS[DEFAULT]

# --- parameter blocks -------------------------------------------------------------------------
ROBOT_BLOCK = Block(
    "robot",
    (
        Entry(
            "a",
            "m",
            1e-3,
            10.0,
            "robot.a",
            doc="distance from the centre of mass back to the rear axle (wheels 1, 4)",
        ),
        Entry(
            "b",
            "m",
            1e-3,
            10.0,
            "robot.b",
            doc="distance from the centre of mass forward to the front axle (wheels 2, 3)",
        ),
        Entry(
            "c",
            "m",
            1e-3,
            10.0,
            "robot.c",
            doc="half track width: wheel contacts at y = +c (left) and -c (right)",
        ),
        Entry("r", "m", 1e-3, 5.0, "robot.r", doc="wheel radius"),
        Entry("m", "kg", 1e-2, 1e5, "robot.m", doc="mass of the robot"),
        Entry(
            "I",
            "kg m^2",
            1e-4,
            1e6,
            "robot.I",
            doc="yaw moment of inertia about the centre of mass",
        ),
        Entry("g", "m/s^2", 0.1, 100.0, "robot.g", doc="gravitational acceleration"),
        # the drive train (appended to the robot block, which the controller and the plant
        # both read): the controller's torque out and the plant's torque in are the motor's;
        # the plant's efficiency is plant.gear_efficiency (default this one)
        Entry("gear_ratio", "", 1e-3, 1e4, "robot.gear_ratio", default=1.0,
              doc="gear ratio N, motor turns per wheel turn: wheel torque = N eta_g motor torque"),
        Entry("gear_efficiency", "", 1e-3, 1.0, "robot.gear_efficiency", default=1.0,
              doc="drive-train efficiency eta_g, 0 < eta_g <= 1"),
    ),
)  # fmt: skip
NOMINAL_BLOCK = Block(
    "nominal",
    (
        Entry(
            "mu_x0",
            "",
            0.0,
            5.0,
            "nominal.mu_x0",
            doc="nominal longitudinal friction coefficient (controller model)",
        ),
        Entry(
            "mu_y0",
            "",
            0.0,
            5.0,
            "nominal.mu_y0",
            doc="nominal lateral friction coefficient (controller model)",
        ),
        # checked against (-a, b) by the config, which needs the robot
        Entry(
            "x_icr0",
            "m",
            source="nominal.x_icr0",
            doc="nominal ICR offset along body x (controller model), in (-a, b)",
        ),
    ),
)
KINEMATIC_GAINS = (
    Entry("k_x", "1/s", 1e-6, 1e6, "gains.k_x", default=1.5, doc="backstepping gain on e_x, (17)"),
    Entry("k_y", "1/m^2", 1e-6, 1e6, "gains.k_y", default=20.5,
          doc="backstepping gain on e_y, (17)"),
    Entry("k_theta", "1/s", 1e-6, 1e6, "gains.k_theta", default=2.5,
          doc="backstepping gain on e_theta, (17)"),
)  # fmt: skip
GAINS_BLOCK = Block("gains", (*KINEMATIC_GAINS, *CONTROLLER.gains))
_EPSILON = Entry(
    "epsilon",
    "m/s",
    1e-9,
    10.0,
    "controller.epsilon",
    doc="tanh width of the controller's friction (friction = tanh)",
)
OPTIONS_BLOCK = Block(
    "options",
    (
        Entry(
            "nominal_model",
            source="controller.nominal_model",
            option=NominalModel,
            doc="controller model",
        ),
        *CONTROLLER.options,
        Entry(
            "friction",
            source="controller.friction",
            option=Friction,
            doc="friction model of the controller",
        ),
        _EPSILON,
        Entry("kinematics", source="controller.kinematics", option=Kinematics, doc="tracked point"),
        # the robust kinematic loop (appended: the entries before keep their indices)
        Entry(
            "point_x",
            "m",
            -10.0,
            10.0,
            "controller.point_x",
            default=0.0,
            doc="body x of the tracked point (kinematics = point)",
        ),
        Entry(
            "icr_margin",
            "m",
            0.0,
            10.0,
            "controller.icr_margin",
            default=0.05,
            doc="lead of the tracked point ahead of the X_ICR estimate",
        ),
        Entry(
            "icr_observer_gain",
            "1/s",
            1e-6,
            1e6,
            "controller.icr_observer_gain",
            default=4.0,
            doc="position observer gain L of the X_ICR estimator",
        ),
        Entry(
            "icr_adaptation_gain",
            "",
            0.0,
            1e9,
            "controller.icr_adaptation_gain",
            default=5.0,
            doc="adaptation gain gamma_icr of the X_ICR estimator",
        ),
        Entry("command_filter", source="controller.command_filter", option=CommandFilter),
        Entry("command_bandwidth", "1/s", 1e-3, 1e6, "controller.command_bandwidth",
              default=20.0, doc="bandwidth of the command filter"),
        Entry("v_c_max", "m/s", 1e-6, 1e9, "controller.v_c_max", default=1e6,
              doc="command limit |v_c| (command_filter = on)"),
        Entry("omega_c_max", "rad/s", 1e-6, 1e9, "controller.omega_c_max", default=1e6,
              doc="command limit |omega_c| (command_filter = on)"),
        Entry("v_c_rate_max", "m/s^2", 1e-6, 1e9, "controller.v_c_rate_max", default=1e6,
              doc="command rate limit |v_c_dot| (command_filter = on)"),
        Entry("omega_c_rate_max", "rad/s^2", 1e-6, 1e9, "controller.omega_c_rate_max",
              default=1e6, doc="command rate limit |omega_c_dot| (command_filter = on)"),
    ),
)  # fmt: skip
#: the true plant where it may differ from the robot block the controller's nominal model
#: uses: its friction model, mass, yaw inertia and drive-train efficiency (the trailing
#: entries of p). The loader fills plant.mass, plant.inertia and plant.gear_efficiency with
#: robot.m, robot.I and robot.gear_efficiency when a file leaves them out.
PLANT_BLOCK = Block(
    "plant",
    (
        Entry("plant_friction", source="plant.friction", option=Friction),
        Entry("plant_epsilon", "m/s", 1e-9, 10.0, "plant.epsilon", doc="tanh width"),
        Entry("plant_m", "kg", 1e-2, 1e5, "plant.mass", doc="true mass"),
        Entry("plant_I", "kg m^2", 1e-4, 1e6, "plant.inertia", doc="true yaw inertia"),
        Entry("plant_gear_efficiency", "", 1e-3, 1.0, "plant.gear_efficiency",
              doc="true drive-train efficiency (the controller converts with robot's)"),
    ),
)  # fmt: skip
#: p, the parameter vector of closed_loop, rk4_step, sim_chunk, sim_loop
PARAMS_BLOCK = Block(
    "param",
    (*ROBOT_BLOCK, *NOMINAL_BLOCK, *GAINS_BLOCK, *OPTIONS_BLOCK, *PLANT_BLOCK),
)

# --- state, exogenous signals, recorded signals ------------------------------------------------
SHARED_STATES = (
    Entry("X", "m", -1e3, 1e3, "initial.q[0]"),
    Entry("Y", "m", -1e3, 1e3, "initial.q[1]"),
    Entry("theta", "rad", -1e3, 1e3, "initial.q[2]"),
    Entry("X_ref", "m", -1e3, 1e3, "reference.q_ref0[0]"),
    Entry("Y_ref", "m", -1e3, 1e3, "reference.q_ref0[1]"),
    Entry("theta_ref", "rad", -1e3, 1e3, "reference.q_ref0[2]"),
    Entry(
        "v",
        "m/s",
        -50.0,
        50.0,
        "initial.eta[0]",
        doc="initial body velocities eta = [v, omega] (they also start the command filter)",
    ),
    Entry("omega", "rad/s", -50.0, 50.0, "initial.eta[1]"),
)
#: x, the closed-loop state
STATE_BLOCK = Block("state", (*SHARED_STATES, *CONTROLLER.states))
#: how many of the controller's states x_c (CONTROLLER_STATES) lead: the law's integrators
#: e_z, b0_hat, b1_hat, which the firmware's anti-windup may freeze; the X_ICR estimator's and
#: the command filter's states follow and are always integrated
N_XC_WINDUP = 6
#: w(t): true plant parameters, disturbance, reference velocities (ranges: config checks)
EXOGENOUS_BLOCK = Block(
    "exogenous",
    (
        Entry("mu_x", "", 0.0, 5.0, "uncertainty.delta_mu_x"),
        Entry("mu_y", "", 0.0, 5.0, "uncertainty.delta_mu_y"),
        Entry("x_icr", "m", source="uncertainty.delta_x_icr"),
        Entry("x_icr_dot", "m/s", source="uncertainty.delta_x_icr"),
        # the first row of S^T tau_d is a force, the second a moment
        Entry("tau_d1", "N", -1e5, 1e5, "uncertainty.delta_tau_d"),
        Entry("tau_d2", "N m", source="uncertainty.delta_tau_d"),
        Entry("v_ref", "m/s", -50.0, 50.0, "reference.v_ref"),
        Entry("omega_ref", "rad/s", -50.0, 50.0, "reference.omega_ref"),
        Entry("v_ref_dot", "m/s^2", source="reference.v_ref"),
        Entry("omega_ref_dot", "rad/s^2", source="reference.omega_ref"),
    ),
)
#: signals every closed loop computes, whatever the law
SHARED_SIGNALS = (
    Entry("tau_left", "N m", doc="applied torque, left side"),
    Entry("tau_right", "N m"),
    Entry("rho_1", "N", doc="lumped uncertainty (22)"),
    Entry("rho_2", "N m"),
    Entry("v_c", "m/s", doc="backstepping command (17)"),
    Entry("omega_c", "rad/s"),
    Entry("e_x", "m", doc="tracking error (14)"),
    Entry("e_y", "m"),
    Entry("e_theta", "rad"),
    Entry("v_dot", "m/s^2", doc="plant acceleration"),
    Entry("omega_dot", "rad/s^2"),
)
_BY_NAME = {e.name: e for e in (*SHARED_SIGNALS, *CONTROLLER.signals)}
assert sorted(CONTROLLER.record) == sorted(_BY_NAME), "record must list every signal once"
#: y, the signals recorded at the start of each step
SIGNALS_BLOCK = Block("signal", tuple(_BY_NAME[n] for n in CONTROLLER.record))


# --- sampled mode: the settings of ssmr_sampled_init and the extra recorded rows --------------
class AntiWindup(Option):
    """Conditional integration of the firmware step while the torque is limited."""

    OFF = 0
    ON = 1


#: s, the settings vector of ssmr_sampled_init (generated/ssmr_sampled.c; order is the C
#: ABI). Entries without a source are computed by the runtime (:func:`sampled_computed`).
SAMPLED_SETTINGS_BLOCK = Block(
    "sampled_settings",
    (
        Entry("period_steps", "steps", doc="plant steps per control period (whole number)"),
        Entry("dt", "s", source="simulation.dt", doc="plant step"),
        Entry("tau_max", "N m", source="actuator.tau_max", doc="per-side torque limit"),
        Entry("tau_rate_max", "N m/s", source="actuator.tau_rate_max", doc="0 = off"),
        Entry("anti_windup", source="actuator.anti_windup", option=AntiWindup),
        Entry("motor_lag", "s", source="actuator.motor_lag", doc="0 = off"),
        Entry("counts_per_rev", "counts", source="sensor.counts_per_rev",
              doc="0 = exact velocities"),
        Entry("pos_noise", "m", source="sensor.pos_noise"),
        Entry("theta_noise", "rad", source="sensor.theta_noise"),
        Entry("v_noise", "m/s", source="sensor.v_noise"),
        Entry("omega_noise", "rad/s", source="sensor.omega_noise"),
        Entry("delay", "periods", source="sensor.delay"),
        Entry("fast", doc="1: diagnostics from closed_loop_fast"),
    ),
)  # fmt: skip
#: z, the extra rows sampled mode records per plant step, beside x (STATE) and y (SIGNALS)
SAMPLED_EXTRA_BLOCK = Block(
    "sampled_extra",
    (
        Entry("tau_cmd_left", "N m", doc="the law's unsaturated command (held)"),
        Entry("tau_cmd_right", "N m"),
        Entry("tau_held_left", "N m", doc="the firmware's output (saturated, rate limited), held"),
        Entry("tau_held_right", "N m"),
        Entry("X_meas", "m", doc="the measurement the controller used (noise, encoder, delay)"),
        Entry("Y_meas", "m"),
        Entry("theta_meas", "rad"),
        Entry("v_meas", "m/s"),
        Entry("omega_meas", "rad/s"),
        Entry("status", doc="ssmr_step status of the last instant (0 = ok)"),
        Entry("saturated", doc="bit 0 left, bit 1 right, at the last instant"),
    ),
)
#: standard normals drawn per control instant: the noise of X, Y, theta, v, omega
NOISE_PER_INSTANT = 5


def sampled_settings(scenario: Any, period_steps: int, fast: bool) -> list[float]:
    """s (:data:`SAMPLED_SETTINGS_BLOCK`) from a scenario, with the two computed entries and
    the step's torque limit: tau_max, or the traction limit if lower (Actuator.limit)."""
    computed = {"period_steps": float(period_steps), "fast": float(fast)}
    limited = {"tau_max": float(scenario.actuator.limit(scenario.robot))}
    return [computed[e.name] if not e.source else limited.get(e.name, _value(scenario, e))
            for e in SAMPLED_SETTINGS_BLOCK]  # fmt: skip


# --- the name tuples (what most code needs) --------------------------------------------------
ROBOT = ROBOT_BLOCK.names
NOMINAL = NOMINAL_BLOCK.names
GAINS = GAINS_BLOCK.names
OPTIONS = OPTIONS_BLOCK.names
PARAMS = PARAMS_BLOCK.names
STATE = STATE_BLOCK.names
EXOGENOUS = EXOGENOUS_BLOCK.names
SIGNALS = SIGNALS_BLOCK.names
#: x_c, the law's own states, and where they sit in x
CONTROLLER_STATES = tuple(e.name for e in CONTROLLER.states)
XC = STATE_BLOCK.slice(*CONTROLLER_STATES)


def within(outer: slice, inner: slice) -> slice:
    """``inner`` (a slice of a block) counted from the start of ``outer``: the view of an
    array that holds only ``outer``'s entries (a pose q of shape (N, 3), say)."""
    if not (outer.start <= inner.start and inner.stop <= outer.stop):
        raise ValueError(f"{inner} is not inside {outer}")
    return slice(inner.start - outer.start, inner.stop - outer.start)


# --- named views: the parts of x, w and p that code takes apart (never numeric slices) --------
#: q = [X, Y, theta], the pose of the centre of mass, in x
Q = STATE_BLOCK.slice("X", "Y", "theta")
#: q_ref = [X_ref, Y_ref, theta_ref], the reference pose, in x
Q_REF = STATE_BLOCK.slice("X_ref", "Y_ref", "theta_ref")
#: eta = [v, omega], the body velocities, in x
ETA = STATE_BLOCK.slice("v", "omega")
#: [q, q_ref, eta], the states every law shares (the plant and the reference), in x
SHARED = STATE_BLOCK.slice(*(e.name for e in SHARED_STATES))
#: [X, Y] of a pose array (N, 3) = [X, Y, theta] (q or q_ref alone)
XY = within(Q, STATE_BLOCK.slice("X", "Y"))
#: the true plant in w: [mu_x, mu_y, x_icr, x_icr_dot] (the plant functions' ``world``)
W_WORLD = EXOGENOUS_BLOCK.slice("mu_x", "mu_y", "x_icr", "x_icr_dot")
#: the disturbance in w: S^T tau_d = [tau_d1 (N), tau_d2 (N m)]
W_TAU_D = EXOGENOUS_BLOCK.slice("tau_d1", "tau_d2")
#: the reference velocities in w: [v_ref, omega_ref] (the reference generator's input)
W_REF = EXOGENOUS_BLOCK.slice("v_ref", "omega_ref")
#: the reference velocities and their rates in w: [v_ref, omega_ref, v_ref_dot, omega_ref_dot]
W_REF_RATES = EXOGENOUS_BLOCK.slice("v_ref", "omega_ref", "v_ref_dot", "omega_ref_dot")
#: [c, r] (half track, wheel radius) in the robot block
ROBOT_CR = ROBOT_BLOCK.slice("c", "r")
#: b0_hat and b1_hat of an array of the four estimates (N, 4) = [b0_hat1, b0_hat2, b1_hat1,
#: b1_hat2], the adaptive law's (the NTSMC's states; in that order in its declaration)
B_HAT = Block("b_hat", tuple(Entry(n) for n in ("b0_hat1", "b0_hat2", "b1_hat1", "b1_hat2")))
B0_HAT = B_HAT.slice("b0_hat1", "b0_hat2")
B1_HAT = B_HAT.slice("b1_hat1", "b1_hat2")
SAMPLED_SETTINGS = SAMPLED_SETTINGS_BLOCK.names
SAMPLED_EXTRA = SAMPLED_EXTRA_BLOCK.names

#: every block, by the prefix of its C index constants (SSMR_<PREFIX>_<NAME>)
C_BLOCKS: dict[str, Block] = {
    "ROBOT": ROBOT_BLOCK,
    "NOMINAL": NOMINAL_BLOCK,
    "GAIN": GAINS_BLOCK,
    "OPTION": OPTIONS_BLOCK,
    "PARAM": PARAMS_BLOCK,
    "STATE": STATE_BLOCK,
    "EXOGENOUS": EXOGENOUS_BLOCK,
    "SIGNAL": SIGNALS_BLOCK,
}

#: a baseline's own gains (controllers/baseline.py): appended to p, so its closed loop takes
#: p_law = (PARAMS, law gains); the default law's gains in p are ignored by it
LAW_GAINS_BLOCKS: dict[str, Block] = {
    n: Block(f"{n}.law_gains", DECLARATIONS[n].gains) for n in BASELINES
}


def law_params(name: str) -> tuple[str, ...]:
    """Names of the packed parameters of law ``name``: PARAMS, then its own gains if it is
    a baseline."""
    return PARAMS + (LAW_GAINS_BLOCKS[name].names if name in LAW_GAINS_BLOCKS else ())


#: |value| above which a run counts as diverged (units of the state or signal). The
#: generated checked loops (``sim_loop_checked`` ...) test these, and every other state and
#: signal for finiteness, after each step; runtime/engine.py words the fault.
DIVERGENCE_BOUNDS: dict[str, float] = {
    "X": 1e4, "Y": 1e4, "X_ref": 1e4, "Y_ref": 1e4,
    "v": 100.0, "omega": 100.0,
    "tau_left": 1e7, "tau_right": 1e7,
}  # fmt: skip

#: per-sample edits of the exogenous rows a study samples (columns of E in ``<loop>_batch``
#: of codegen/emit.py, filled by runtime/batch.py): mode 0 keeps the base row; the plant
#: rows mu_x, mu_y, x_icr: mode 1 nominal + (offset + delta(t)), mode 2 nominal + delta(t);
#: x_icr_dot with x_icr's mode 1: zero + rate(t); the disturbance: A * (t0 <= t <= t1) on
#: both rows; a constant reference: its value, and 0 for its derivative
BATCH_EDITS = (
    "mu_x_mode", "mu_x_nominal", "mu_x_offset",
    "mu_y_mode", "mu_y_nominal", "mu_y_offset",
    "x_icr_mode", "x_icr_nominal", "x_icr_offset", "x_icr_dot_zero",
    "disturbance_mode", "disturbance_amplitude", "disturbance_t0", "disturbance_t1",
    "v_ref_mode", "v_ref", "omega_ref_mode", "omega_ref",
)  # fmt: skip
#: rows of B in ``<loop>_batch``: w (layout.EXOGENOUS), then the sample times and the
#: schedules' own values the edits add to (delta of mu_x, mu_y, x_icr; rate of x_icr)
BATCH_ROWS = (*EXOGENOUS, "t", "delta_mu_x", "delta_mu_y", "delta_x_icr", "x_icr_rate")
#: what ``<loop>_batch`` reduces per sample (rows of its output R)
BATCH_OUT = (
    "status",  # 0 finished, 1 stopped at a step that diverged (the runtime re-runs it)
    "steps",  # steps run
    "sum_sq_after",  # sum of |e|^2 over the samples after the transient
    "count_after",
    "pos_max_after",
    "tau_max",
    "tau_max_after",
    "S_1_max_after",
    "S_2_max_after",
    "tv_left",  # total variation of tau (sum of |tau_k+1 - tau_k|)
    "tv_right",
    "energy",  # left Riemann sum of tau_l^2 + tau_r^2 (times dt)
    "S_1_last_above",  # last sample index with |S_i| >= tol, -1 if none
    "S_2_last_above",
    "final_pos",  # |e| at t_N
    "final_e_theta",  # e_theta at t_N (not wrapped)
    "saturated",  # samples with |tau_left| or |tau_right| > the torque limit (cfg[3])
)

#: RK4 samples of w per step: at t, t + h/2 and t + h
RK4_SAMPLES = 3
#: steps per call of the generated multi-step function
CHUNK_STEPS = 1000

#: the parameters the fast variant (generated/ssmr_fast.c) is specialised to; every other
#: parameter stays a run-time input. Selector values are the enums' numbers.
_NTSMC_OPTION = {o.name: o.option for o in CONTROLLER.options}
FAST_FIXED: dict[str, float] = {
    "nominal_model": float(NominalModel.DERIVED.value),
    "compensation": float(_NTSMC_OPTION["compensation"].AS_PRINTED.value),  # type: ignore[union-attr]
    "adaptation": float(_NTSMC_OPTION["adaptation"].AS_PRINTED.value),  # type: ignore[union-attr]
    "friction": float(Friction.SIGN.value),
    "gamma_1": 1.5, "gamma_2": 1.5, "sigma_1": 0.5, "sigma_2": 0.5,
    "plant_friction": float(Friction.SIGN.value),
    # the tracked point and the command shaping at the printed design (centre of mass, no
    # filter): the X_ICR estimator's and the filter's 0/1 weights fold away
    "kinematics": float(Kinematics.COM.value),
    "command_filter": float(CommandFilter.OFF.value),
}  # fmt: skip

#: user-facing option names, in selector order (from the enums)
NOMINAL_MODELS = NominalModel.labels()
FRICTIONS = Friction.labels()
KINEMATICS = Kinematics.labels()
COMMAND_FILTERS = CommandFilter.labels()
COMPENSATIONS = OPTIONS_BLOCK.entry("compensation").option.labels()  # type: ignore[union-attr]
ADAPTATIONS = OPTIONS_BLOCK.entry("adaptation").option.labels()  # type: ignore[union-attr]


def index(names: tuple[str, ...], name: str) -> int:
    return names.index(name)


def _value(scenario: Any, e: Entry) -> float:
    section, field, i = e.section_field
    v = getattr(getattr(scenario, section), field)
    if v is None:  # an optional field nobody resolved: never pack a made-up number
        raise ValueError(f"{e.name}: {e.source} is unset")
    if i is not None:
        v = v[i]
    if e.option is not None:
        return float(e.option.from_label(v).value)
    return float(v)


def pack(block: Block, scenario: Any) -> list[float]:
    """The values of ``block`` taken from ``scenario`` by each entry's source, in order."""
    return [_value(scenario, e) for e in block]


def pack_params(scenario: Any) -> list[float]:
    """p (:data:`PARAMS`) from a scenario, each entry looked up by its source."""
    return pack(PARAMS_BLOCK, scenario)


def pack_law_params(scenario: Any) -> list[float]:
    """p of the scenario's law (``[controller] type``): :func:`pack_params`, then the law's
    own gains if it is a baseline (:data:`LAW_GAINS_BLOCKS`)."""
    block = LAW_GAINS_BLOCKS.get(scenario.controller.type)
    return pack_params(scenario) + (pack(block, scenario) if block else [])


def pack_state(scenario: Any) -> list[float]:
    """x(0) (:data:`STATE`) from a scenario's initial values and reference start."""
    return pack(STATE_BLOCK, scenario)


def ranges() -> Mapping[tuple[str, str], list[Entry]]:
    """Entries with a range, grouped by the scenario (section, field) they come from."""
    out: dict[tuple[str, str], list[Entry]] = {}
    for block in (PARAMS_BLOCK, STATE_BLOCK, *LAW_GAINS_BLOCKS.values()):
        for e in block:
            if e.source and e.lo is not None and e.option is None:
                section, field, _ = e.section_field
                out.setdefault((section, field), []).append(e)
    return out


def c_defines(prefix: str = "SSMR") -> str:
    """``#define SSMR_<BLOCK>_<NAME> <index>`` for every entry, with sizes and units."""
    lines = ["/* Index constants of the argument layout (src/ssmr_codegen/layout.py). */"]
    for tag, block in C_BLOCKS.items():
        lines.append(f"#define {prefix}_N_{tag} {len(block)}")
        for i, e in enumerate(block):
            unit = f"  /* {e.unit} */" if e.unit else ""
            lines.append(f"#define {prefix}_{tag}_{e.c_name} {i}{unit}")
    seen: set[type[Option]] = set()
    for e in PARAMS_BLOCK:
        if e.option is not None and e.option not in seen:
            seen.add(e.option)
            for m in e.option:
                lines.append(f"#define {prefix}_{e.option.__name__.upper()}_{m.name} {m.value}")
    return "\n".join(lines) + "\n"
