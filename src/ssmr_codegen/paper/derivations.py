"""Render derivations/model.md, derivations/control.md and derivations/verdicts.json."""

from __future__ import annotations

import sympy as sp

from ssmr_codegen import model as mdl
from ssmr_codegen.paper import control_checks, icr_checks, model_checks
from ssmr_codegen.paper.render import latex, markdown_report, verdict_entries, verdicts_json

MODEL_INTRO = """\
The model of Sections 2-3, derived with SymPy from the wheel positions, the ICR constraint
(2), the kinetic energy, virtual work of the side torques and per-wheel Coulomb friction with
the static axle loads, then compared with the printed equations by machine
(`ssmr_codegen.model`, `ssmr_codegen.paper`). Where they differ the toolkit uses the derived
form; the printed form stays available (`nominal_model = "as_printed"`).

Conventions: body frame at the centre of mass, x forward, y left; wheels 1, 2 left (y = +c),
3, 4 right (y = -c); wheels 2, 3 on the front axle (x = +b), 1, 4 on the rear axle (x = -a);
eta = [v, omega]; tau = [tau_left, tau_right]. Exact sgn friction in the comparisons."""

CONTROL_INTRO = """\
The control design of Section 4, derived with SymPy (`ssmr_codegen.control`) and compared
with the printed equations by machine. Comparisons of (28)-(30) are made on the virtual
input `M0^-1 B tau`, since both sides share the factor `(M0^-1 B)^-1`; they use the derived
nominal model. Gains and parameters are symbols throughout."""


def render_all(digest: str, versions: dict[str, str]) -> dict[str, str]:
    """Relative path -> file text for every derivation output."""
    model = model_checks.model_comparisons()
    control = control_checks.control_comparisons()
    power = model_checks.printed_power_minimum()
    kin = mdl.kinematics()
    model_sections = [
        (
            "Checks",
            "S^T A^T simplifies to "
            f"${latex(sp.simplify(kin.S.T * kin.A.T))}$ (checked symbolically), so the "
            "Lagrange multiplier of (8) drops out of (9). M~ is diagonal with "
            f"det M~ = ${latex(sp.factor(mdl.reduced_model().M_t.det()))}$ > 0: symmetric "
            "positive definite for every X_ICR, in particular on (-a, b).",
        ),
        (
            "Dissipation",
            "The derived friction only dissipates: eta^T R~ = sum_i N_i (mu_x |v_ix| + mu_y "
            "|v_iy|) >= 0 (tests/test_model.py checks random states for both friction "
            "options). The printed R~ does not: on a grid of states of the paper's robot its "
            f"power eta^T R~ reaches {power['power_W']:.1f} W at v = {power['v']:g} m/s, "
            f"omega = {power['omega']:g} rad/s, theta = {power['theta']:.4f} rad.",
        ),
    ]
    control_sections = [
        ("Proof steps (31)-(37)", control_checks.proof_section()),
        ("Controller options and the stability argument", control_checks.OPTIONS),
    ]
    claims = control_checks.icr_point_claims() + control_checks.robust_claims()
    icr = icr_checks.x_icr_claims()
    entries = (
        verdict_entries(model)
        | verdict_entries(control)
        | verdict_entries(claims)
        | verdict_entries(icr)
    )
    return {
        "derivations/model.md": markdown_report(
            "SSMR model: derivation vs. paper",
            MODEL_INTRO,
            model,
            digest,
            versions,
            model_sections,
            claims=icr,
            claims_heading="Beyond the paper: where the model's friction puts X_ICR",
            claims_intro=icr_checks.__doc__ or "",
        ),
        "derivations/control.md": markdown_report(
            "Backstepping + adaptive NTSMC: derivation vs. paper",
            CONTROL_INTRO,
            control,
            digest,
            versions,
            control_sections,
            claims=claims,
            claims_heading="Beyond the paper: the ICR-point kinematic loop",
            claims_intro=control_checks.ICR_POINT_INTRO,
            closing_sections=[
                ("The corrected design", control_checks.CORRECTED_DESIGN),
                ("The robust kinematic loop", control_checks.ROBUST_DESIGN),
            ],
        ),
        "derivations/verdicts.json": verdicts_json(entries),
    }
