"""Verdicts for the printed model equations (1), (3), (5), (9), (10)-(12)."""

from __future__ import annotations

import numpy as np
import sympy as sp

from ssmr_codegen import model
from ssmr_codegen import printed_model as pm
from ssmr_codegen.paper.compare import Comparison, compare


def model_comparisons() -> list[Comparison]:
    """Compare every printed model equation with the derivation, in paper order."""
    kin = model.kinematics()
    dyn = model.dynamics("sign")
    red = model.reduced_model("sign")
    return [
        compare(
            "1",
            "Wheel contact-point velocities",
            kin.wheel_velocities,
            pm.eq1,
            "The printed wheel velocities do not follow from the rigid-body twist and (2).",
        ),
        compare(
            "3",
            "Pfaffian constraint A(q)",
            kin.A,
            pm.eq3,
            "The printed constraint row is not the ICR constraint (2) written in q_dot.",
        ),
        compare(
            "5",
            "Null-space basis S(q)",
            kin.S,
            pm.eq5,
            "The printed S does not map eta = [v, omega] to q_dot.",
        ),
        compare("9.M", "Reduced inertia M~ = S^T M S", red.M_t, pm.eq9_M, "M~ differs."),
        compare(
            "9.C",
            "Reduced Coriolis-like term C~ = S^T M S_dot",
            red.C_t,
            pm.eq9_C,
            "C~ differs.",
        ),
        compare(
            "9.R",
            "Reduced resistance R~ = S^T R",
            red.R_t,
            pm.eq9_R,
            "Projecting the inertial-frame resistance onto S gives the body-frame forces, "
            "R~ = [F_x,body, -X_ICR F_y,body + M_r]; the printed R~ puts the inertial-frame "
            "F_rx, F_ry of (10)-(11) where body-frame forces belong and flips the sign of the "
            "X_ICR term, so it depends on the heading theta (a friction force resisting the "
            "robot's own motion cannot) and, with the error of (12), it can feed power into "
            "the robot instead of dissipating it.",
        ),
        compare("9.B", "Reduced input matrix B~ = S^T B", red.B_t, pm.eq9_B, "B~ differs."),
        compare(
            "10",
            "Resistive force F_rx, inertial frame",
            dyn.R[0],
            pm.eq10,
            "F_rx differs from the derived inertial-frame resistance.",
        ),
        compare(
            "11",
            "Resistive force F_ry, inertial frame",
            dyn.R[1],
            pm.eq11,
            "F_ry differs from the derived inertial-frame resistance.",
        ),
        compare(
            "12",
            "Resistive moment M_r",
            dyn.R[2],
            pm.eq12,
            "The longitudinal friction of the right wheels (y = -c) acts with the opposite "
            "lever arm to the left wheels, so its moment enters with a minus sign: "
            "M_r contains -c mu_x m g [sgn(v_2x) - sgn(v_4x)]/2, where (12) prints "
            "[sgn(v_2x) + sgn(v_4x)]. As printed, driving straight (omega = 0) produces a "
            "yaw moment of -c mu_x m g, so the printed robot turns on a straight line.",
        ),
    ]


PAPER_ROBOT = {
    model.a: 0.55, model.b: 0.37, model.c: 0.315, model.m: 116.0, model.g: 9.81,
    model.mu_x: 0.15, model.mu_y: 0.35, model.x_icr: -0.18,
}  # fmt: skip


def printed_power_minimum() -> dict[str, float]:
    """The most negative eta^T R~ of the printed R~ over a grid of states, paper robot.

    A negative value means the printed friction model feeds power into the robot.
    """
    power = sp.lambdify(
        (model.v, model.omega, model.theta),
        (model.eta.T * pm.eq9_R)[0, 0].subs(PAPER_ROBOT),
        modules="numpy",
    )
    grid = np.linspace(-1.0, 1.0, 9)
    V, W, TH = np.meshgrid(grid, grid, np.linspace(-np.pi, np.pi, 17), indexing="ij")
    P = np.asarray(power(V, W, TH), dtype=float)
    k = np.unravel_index(int(np.argmin(P)), P.shape)
    return {
        "v": float(V[k]), "omega": float(W[k]), "theta": float(TH[k]), "power_W": float(P[k]),
    }  # fmt: skip
