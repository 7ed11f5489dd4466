"""Write the firmware folder (dist/firmware/): the controller as a standalone C library.

Inputs: the law's generated controller (generated/ssmr_control.c ``controller`` and
generated/ssmr_fast.c ``controller_fast`` for the NTSMC, generated/ssmr_<law>.c
``controller_<law>`` for a baseline: see laws.py), generated/ssmr_model.c (the example's
plant), layout.py (names), runtime/config.py (ranges),
the templates next to this file and one scenario (defaults and the frozen values). Every file
carries the sha256 of all of them and the tool versions; no timestamps, so regenerating
gives byte-identical files.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from ssmr_codegen import cli, layout, provenance, templates
from ssmr_codegen.controllers import DECLARATIONS, DEFAULT
from ssmr_codegen.firmware import fields as fl
from ssmr_codegen.firmware import laws as lw
from ssmr_codegen.firmware import schedule_c as sc
from ssmr_codegen.firmware import transform as tr
from ssmr_codegen.fsutil import atomic_write_text
from ssmr_codegen.paths import dist_dir, generated_dir
from ssmr_codegen.provenance import Stamp, Style
from ssmr_codegen.runtime import config

GENERATED_DIR = generated_dir()
DIST_DIR = dist_dir("firmware")
TEMPLATES = Path(__file__).resolve().parent / "templates"
PACKAGE = Path(__file__).resolve().parent

#: the law reads its measurement and reference in place (no copies): q, eta, q_ref, ref
_IO_BIND = (
    ("y->X", "y->Y", "y->theta"),
    ("y->v", "y->omega"),
    ("r->X", "r->Y", "r->theta"),
    ("r->v", "r->omega", "r->v_dot", "r->omega_dot"),
)
LAW_BOUND = (
    "const ssmr_measurement *restrict y",
    "const ssmr_reference *restrict r",
    "const ssmr_real *restrict xc",
    "const ssmr_params *restrict p",
)
#: what a read of an entry the law's firmware does not set becomes (and is refused)
_FOREIGN = "SSMR_NOT_SET_"


def law_bind(law: lw.LawFirmware) -> tuple[tuple[str, ...], ...]:
    """The C expression of every entry of the law's inputs: y, r, xc, then the raw arrays
    (an entry of another law, which the firmware does not set, as a refused marker)."""
    return (
        *_IO_BIND,
        tuple(f"xc[{k}]" for k in range(len(layout.CONTROLLER_STATES))),
        *[
            tuple(
                f"{_FOREIGN}{n}" if n in law.foreign else f"p->{a.name}[{j}]"
                for j, n in enumerate(a.names)
            )
            for a in law.arrays
        ],
    )


@dataclass(frozen=True)
class Firmware:
    """The rendered files (name -> text) and what they were made from."""

    files: dict[str, str]
    input_hash: str
    frozen_source: str  # "controller_fast", "controller" or "controller_<law>"
    law: str = DEFAULT  # the law of the step


def _versions(generated: Path = GENERATED_DIR) -> dict[str, str]:
    """The generator toolchain the generated C was written with (its banner's tools line),
    and this package's version."""
    head = (generated / "ssmr_control.c").read_text(encoding="utf-8")[:400]
    m = re.search(r"tools: (.*)\n", head)
    tools = dict(t.rsplit(" ", 1) for t in m.group(1).split(", ")) if m else {}
    return {**tools, "ssmr_codegen": metadata.version("ssmr-codegen")}


#: package modules whose content decides the firmware's fields, ranges and docs
_SOURCES = ("layout.py", "registry.py", "blocks.py", "options.py", "runtime/schema.py",
            "runtime/config.py", "controllers/__init__.py")  # fmt: skip


def input_hash(
    scenario: config.Scenario, generated: Path = GENERATED_DIR, law: str = DEFAULT
) -> str:
    """sha256 over every input of the firmware folder of ``law``."""
    paths = [generated / n for n in ("ssmr_control.c", "ssmr_fast.c", "ssmr_model.c")]
    if law != DEFAULT:
        paths.append(generated / f"{lw.law(law).generated}.c")
    paths += [PACKAGE.parent / n for n in _SOURCES]
    paths += sorted(PACKAGE.parent.glob("controllers/*/__init__.py"))
    paths += sorted(PACKAGE.glob("*.py")) + sorted(TEMPLATES.iterdir())
    extra = [json.dumps(config.as_dict(scenario), sort_keys=True, default=str)]
    if mujoco_version(scenario):  # the MuJoCo example: its loop, model and initial state
        from ssmr_codegen.plants.mujoco import native

        paths += [native.LOOP_SOURCE, *sorted(native.LOOP_SOURCE.parent.glob("*.py"))]
        paths += [generated / n for n in _mujoco_sources(scenario)]
        extra.append(f"mujoco {mujoco_version(scenario)}")
    return provenance.digest(paths, None, extra)


def mujoco_version(s: config.Scenario) -> str:
    """The MuJoCo version of a scenario on the MuJoCo plant, whose folder gets the MuJoCo
    example ("" for another plant). Loading such a scenario compiled its model, so the
    mujoco package (a dependency) is there."""
    if s.plant.model != "mujoco":
        return ""
    from ssmr_codegen.plants.mujoco import engine

    mujoco: Any = engine()
    return str(mujoco.__version__)


def _command(scenario: str, law: str) -> str:
    """The command that writes the folder (the default law needs no CONTROLLER)."""
    return f"make firmware SCENARIO={scenario}" + ("" if law == DEFAULT else f" CONTROLLER={law}")


def stamp(inputs: str, scenario: str, generated: Path = GENERATED_DIR, law: str = DEFAULT) -> Stamp:
    """The provenance of every file of the firmware folder."""
    return Stamp("ssmr_codegen.firmware", inputs, _versions(generated), _command(scenario, law))


def banner(what: str, inputs: str, scenario: str, comment: Style = "c", law: str = DEFAULT) -> str:
    """The header of every generated file (C, '#' or Markdown comments)."""
    extra = [f"scenario: {scenario}."] + ([] if law == DEFAULT else [f"controller: {law}."])
    return stamp(inputs, scenario, law=law).banner(comment, what, extra)


def _c_real(value: float) -> str:
    return tr.frozen_literal(value)


def _c_value(f: fl.Field, value: float) -> str:
    if f.kind == "real":
        return _c_real(value)
    return str(round(value))


def _check(f: fl.Field, expr: str) -> str:
    lo, hi = _c_value(f, f.lo), _c_value(f, f.hi)
    lo_op, hi_op = (">" if f.lo_open else ">="), ("<" if f.hi_open else "<=")
    return f"  if (!({expr} {lo_op} {lo} && {expr} {hi_op} {hi})) return {f.code};"


def law_of(scenario: config.Scenario) -> lw.LawFirmware:
    """The firmware description of the scenario's law (``[controller] type``)."""
    return lw.law(scenario.controller.type)


def all_fields(scenario: config.Scenario) -> list[fl.Field]:
    """The ssmr_config fields of the scenario's law, defaults from the scenario."""
    law = law_of(scenario)
    p = [float(x) for x in scenario.law_params()]
    xc0 = [float(x) for x in scenario.initial_state()[layout.XC]]
    arrays = [(a.name, a.block, a.offset) for a in law.arrays]
    return [
        *fl.model_fields(p, arrays, law.foreign),
        *fl.firmware_fields(scenario),
        *fl.initial_fields(xc0),
    ]


def _header(law: lw.LawFirmware, fields: list[fl.Field]) -> dict[str, str]:
    sizes = [f"#define SSMR_N_{a.name.upper()} {len(a.names)}" for a in law.arrays]
    sizes.append(f"#define SSMR_N_XC {len(layout.CONTROLLER_STATES)}")
    sizes.append(f"#define SSMR_N_XC_WINDUP {layout.N_XC_WINDUP}")
    idx = []
    for a in law.arrays:
        idx += [f"#define SSMR_{a.prefix}_{n.upper()} {i}" for i, n in enumerate(a.names)]
    idx += [f"#define SSMR_XC_{n.upper()} {i}" for i, n in enumerate(layout.CONTROLLER_STATES)]
    choices = []
    for opt, values in fl.OPTION_CHOICES.items():
        choices += [f"#define SSMR_{opt.upper()}_{v.upper()} {i}" for i, v in enumerate(values)]
    codes = [f"  {f.code} = {100 + i}," for i, f in enumerate(fields)]
    ctype = {"real": "ssmr_real", "int": "int", "long": "long"}
    cfg = [
        f"  {ctype[f.kind]} {f.name};".ljust(30)
        + f" /* {f.doc}{', ' + f.unit if f.unit else ''} */"
        for f in fields
    ]
    arrays = [f"  ssmr_real {a.name}[SSMR_N_{a.name.upper()}];" for a in law.arrays]
    return {
        "SIZES": "\n".join(sizes),
        "INDICES": "\n".join(idx),
        "CHOICES": "\n".join(choices),
        "PARAM_CODES": "\n".join(codes),
        "CONFIG_FIELDS": "\n".join(cfg),
        "PARAM_ARRAYS": "\n".join(arrays),
    }


#: casadi_sq as a static helper (rewritten calls: transform.FUNCTIONS)
SQ_HELPER = "\nstatic ssmr_real ssmr_sq(ssmr_real x) { return x * x; }\n"


def helpers(code: str) -> str:
    """The template's @HELPERS@: the helpers the law calls, and only those (a static
    function no law calls would fail -Wunused-function)."""
    return SQ_HELPER if "ssmr_sq(" in code else ""


def _source(law: lw.LawFirmware, fields: list[fl.Field], code: str, frozen: bool) -> dict[str, str]:
    packed = {a.name for a in law.arrays}
    defaults = [f"  cfg->{f.name} = {_c_value(f, f.default)};" for f in fields]
    checks = []
    for f in fields:
        if frozen and f.array in packed:
            # the law has these values compiled in: accept exactly them and nothing else
            checks.append(f"  if (cfg->{f.name} != {_c_value(f, f.default)}) return {f.code};")
        else:
            checks.append(_check(f, f"cfg->{f.name}"))
    checks.append(
        "  if (!(cfg->x_icr0 > -cfg->a && cfg->x_icr0 < cfg->b)) return SSMR_E_PARAM_X_ICR0;"
    )
    pack = []
    for f in fields:
        if f.array in packed:
            cast = "(ssmr_real)" if f.kind != "real" else ""
            pack.append(f"  p->{f.array}[{f.index}] = {cast}cfg->{f.name};")
    for a in law.arrays:  # entries of another law's: never read (render checks), set to 0
        pack += [
            f"  p->{a.name}[{i}] = SSMR_R(0.); /* {n}: not read by {law.name} */"
            for i, n in enumerate(a.names)
            if n in law.foreign
        ]
    initial = [f"  st->xc[{f.index}] = cfg->{f.name};" for f in fields if f.array == "xc"]
    names = [f'    case {f.code}: return "{f.name}";' for f in fields]
    return {
        "HELPERS": helpers(code),
        "LAW": code,
        "DEFAULTS": "\n".join(defaults),
        "CHECKS": "\n".join(checks),
        "PACK": "\n".join(pack),
        "INITIAL": "\n".join(initial),
        "NAMES": "\n".join(names),
        "FROZEN": "1" if frozen else "0",
    }


def _fill(template: str, values: dict[str, str]) -> str:
    return templates.fill(template, values)


def _fast_applies(p: list[float]) -> bool:
    return all(p[layout.PARAMS.index(k)] == v for k, v in layout.FAST_FIXED.items())


def _plant_source(model_c: str, head: str) -> str:
    """example_plant.c: the plant of generated/ssmr_model.c (as ex_* functions) inside the
    world of the sampled loop (templates/world.c.in, the very text generated/ssmr_sampled.c
    holds)."""
    from ssmr_codegen.firmware import sampled

    funcs = [
        ("plant_dynamics", "ex_plant_dynamics"),
        ("kinematics", "ex_kinematics"),
        ("reference", "ex_reference"),
    ]
    body = [tr.transform(tr.extract(model_c, n), new) for n, new in funcs]
    return _fill(
        (TEMPLATES / "example_plant.c.in").read_text(encoding="utf-8"),
        {
            "BANNER": head,
            "PLANT": "\n".join(body),
            "ROBOT_R": str(layout.ROBOT.index("r")),
            "ROBOT_C": str(layout.ROBOT.index("c")),
            "WORLD": sampled.world().rstrip("\n"),
        },
    )


def _noise_source(s: config.Scenario, head: str) -> str:
    """example_noise.c: the standard normals the sampled run of ``s`` hands its sensor model
    (:func:`ssmr_codegen.runtime.engine.sampled_noise`, the same seed and draws), one row per
    control instant; none when every noise standard deviation is 0. A column whose deviation
    is 0 holds only the sign of its draw (0 * draw is then exactly +-0, as in the run)."""
    sen = s.sensor
    sd = [sen.pos_noise, sen.theta_noise, sen.v_noise, sen.omega_noise]
    used = [sd[0] > 0, sd[0] > 0, sd[1] > 0, sd[2] > 0, sd[3] > 0]
    table = np.zeros((0, layout.NOISE_PER_INSTANT))
    if any(used):  # imported only then: `make generate` renders the paper's folder
        from ssmr_codegen.runtime import engine

        table = engine.sampled_noise(s)

    def cell(x: float, exact: bool) -> str:
        return repr(float(x)) if exact else ("-0." if x < 0 else "0.")

    rows = [", ".join(cell(x, u) for x, u in zip(r, used, strict=True)) for r in table]
    body = ",\n".join(f"  {{{r}}}" for r in rows) if rows else "  {0., 0., 0., 0., 0.}"
    what = (
        f"{len(rows)} control instants, [sensor] seed = {sen.seed}"
        if rows
        else "none: the scenario's sensors have no noise"
    )
    return (
        f"{head}\n/* The sensor noise of the example: {what}. */\n"
        '#include "example_plant.h"\n\n'
        f"const long ex_noise_rows = {len(rows)};\n"
        f"const double ex_noise[][5] = {{\n{body}\n}};\n"
    )


def scenario_for(scenario_name: str, controller: str | None = None) -> config.Scenario:
    """The scenario, with ``controller`` (a law or preset name of
    :func:`ssmr_codegen.runtime.presets.presets`) selected if given."""
    if controller is None:
        return config.load(scenario_name)
    from ssmr_codegen.runtime import presets

    known = presets.presets()
    if controller not in known:
        raise config.ConfigError(
            scenario_name, "controller.type", controller,
            f"is not a law or preset; available: {', '.join(known)}",
        )  # fmt: skip
    law = known[controller][0]
    return config.load(scenario_name, [f'controller.type="{law}"', *presets.overrides(controller)])


def _law_code(
    law: lw.LawFirmware, fn: tr.Function, frozen: dict[tuple[int, int], float] | None = None
) -> str:
    """The law as ``ssmr_law``, refusing a read of an entry its firmware does not set."""
    code = tr.transform(fn, "ssmr_law", frozen=frozen, bind=law_bind(law), bound=LAW_BOUND)
    if _FOREIGN in code:
        n = code[code.index(_FOREIGN) + len(_FOREIGN) :].split(")")[0].split(";")[0]
        raise tr.TransformError(
            f"{fn.name} reads {n}, an entry of another law that the {law.name} firmware "
            "does not set"
        )
    return code


def render(
    scenario_name: str = "paper", generated: Path = GENERATED_DIR, controller: str | None = None
) -> Firmware:
    """Render every file of the firmware folder (nothing is written): the scenario's law,
    or ``controller`` (a law or preset name) on the scenario."""
    s = scenario_for(scenario_name, controller)
    law = law_of(s)
    digest = input_hash(s, generated, law.name)
    fields = all_fields(s)
    p = [float(x) for x in s.law_params()]
    control_c = (generated / f"{law.generated}.c").read_text(encoding="utf-8")
    model_c = (generated / "ssmr_model.c").read_text(encoding="utf-8")

    general_law = _law_code(law, tr.extract(control_c, law.function))
    fast = law.fast and _fast_applies(p)
    if fast:
        fast_c = (generated / "ssmr_fast.c").read_text(encoding="utf-8")
        frozen_fn = tr.extract(fast_c, "controller_fast")
    else:
        frozen_fn = tr.extract(control_c, law.function)
    values = [
        [0.0 if n in law.foreign else p[a.offset + j] for j, n in enumerate(a.names)]
        for a in law.arrays
    ]
    frozen_law = _law_code(law, frozen_fn, tr.frozen_map(values))

    def head(what: str, comment: Style = "c") -> str:
        return banner(what, digest, scenario_name, comment, law.name)

    h_tpl = (TEMPLATES / "ssmr_controller.h.in").read_text(encoding="utf-8")
    c_tpl = (TEMPLATES / "ssmr_controller.c.in").read_text(encoding="utf-8")
    files = {
        "ssmr_controller.h": _fill(
            h_tpl, {"BANNER": head("The firmware controller API."), **_header(law, fields)}
        ),
        "ssmr_controller.c": _fill(
            c_tpl,
            {
                "BANNER": head("General build: every gain and option is a run-time parameter."),
                **_source(law, fields, general_law, frozen=False),
            },
        ),
        "ssmr_controller_frozen.c": _fill(
            c_tpl,
            {
                "BANNER": head(
                    f"Frozen build: gains and options of scenario {scenario_name} compiled in"
                    f" (law from {frozen_fn.name})."
                ),
                **_source(law, fields, frozen_law, frozen=True),
            },
        ),
        "example_plant.c": _plant_source(model_c, head("Example plant (double): the world.")),
    }
    sim, act, u = s.simulation, s.actuator, s.uncertainty
    schedules = [
        sc.schedule_function(f"sched_{k}", getattr(u, k))
        for k in ("delta_mu_x", "delta_mu_y", "delta_x_icr", "delta_tau_d")
    ]
    if s.trajectory is None:
        schedules += [
            sc.schedule_function("sched_v_ref", s.reference.v_ref),
            sc.schedule_function("sched_omega_ref", s.reference.omega_ref),
        ]
        reference = "  sched_v_ref(t, &w[6], &w[8]);\n  sched_omega_ref(t, &w[7], &w[9]);"
    else:
        schedules.append(sc.reference_table(s.trajectory.evaluate, sim.T))
        reference = "  ex_reference_table(t, w + 6);"
    period = max(1, round(1.0 / (sim.control_rate * sim.dt)))
    # the sampled loop's own settings (layout.SAMPLED_SETTINGS): the step's torque limit is
    # the lower of tau_max and the traction limit, as simulate's
    settings = dict(zip(layout.SAMPLED_SETTINGS, layout.sampled_settings(s, period, False),
                        strict=True))  # fmt: skip
    sen = s.sensor
    example = {
        "BANNER": head("Example: the closed loop of the scenario against the plant."),
        "Q0": ", ".join(repr(float(x)) for x in s.initial_state()[layout.SHARED]),
        "SENSOR_SD": ", ".join(
            repr(float(x)) for x in (sen.pos_noise, sen.theta_noise, sen.v_noise, sen.omega_noise)
        ),
        "COUNTS_PER_REV": repr(float(sen.counts_per_rev)),
        "DELAY": str(int(sen.delay)),
        "MOTOR_LAG": repr(float(act.motor_lag)),
        "SCHEDULES": "\n".join(schedules),
        "MU_X0": repr(float(s.nominal.mu_x0)),
        "MU_Y0": repr(float(s.nominal.mu_y0)),
        "X_ICR0": repr(float(s.nominal.x_icr0)),
        "REFERENCE": reference,
        "ROBOT": ", ".join(repr(x) for x in p[0 : len(layout.ROBOT)]),
        "PLANT": ", ".join(
            repr(x) for x in p[layout.PARAMS_BLOCK.slice(*layout.PLANT_BLOCK.names)]
        ),
        "DT": repr(float(sim.dt)),
        "PERIOD_STEPS": str(period),
        "TAU_MAX": repr(float(settings["tau_max"])),
        "TAU_RATE_MAX": repr(float(settings["tau_rate_max"])),
        "ANTI_WINDUP": "1" if act.anti_windup == "on" else "0",
        "T_END": repr(float(s.simulation.T)),
        "SCENARIO": scenario_name,
        "EXAMPLE_NOTE": _example_note(s),
    }
    files["main.c"] = templates.render(TEMPLATES / "main.c.in", example)
    files["example_plant.h"] = templates.render(
        TEMPLATES / "example_plant.h.in",
        {"BANNER": example["BANNER"], "MAX_DELAY": str(config.MAX_DELAY_PERIODS)},
    )
    files["example_noise.c"] = _noise_source(s, head("Example: the scenario's sensor noise."))
    mujoco = bool(mujoco_version(s))
    if mujoco:
        files |= _mujoco_files(s, example, head, generated)
    files["Makefile"] = _fill(
        (TEMPLATES / "Makefile.in").read_text(encoding="utf-8"),
        {
            "BANNER": head("Plain Makefile of the firmware folder.", "hash"),
            "MUJOCO": _mujoco_make(s, generated) if mujoco else "",
        },
    )
    files["CMakeLists.txt"] = _fill(
        (TEMPLATES / "CMakeLists.txt.in").read_text(encoding="utf-8"),
        {"BANNER": head("CMake build of the firmware folder.", "hash")},
    )
    files["README.md"] = _fill(
        (TEMPLATES / "README.md.in").read_text(encoding="utf-8"),
        {
            "BANNER": head("Firmware user's guide.", "md"),
            "SCENARIO": scenario_name,
            "FIELDS": _fields_table(fields),
            "FROZEN_SOURCE": frozen_fn.name,
            "LAW": law.name,
            "LAW_TITLE": _law_title(law.name),
            "COMMAND": _command(scenario_name, law.name),
            "LAW_STATES": _law_states(law.name),
            "EXAMPLE_STATUS": _example_status(s),
            "MUJOCO_SECTION": _mujoco_readme(s),
        },
    )
    return Firmware(files, digest, frozen_fn.name, law.name)


#: the files of the MuJoCo example, beside those of every folder (a MuJoCo scenario's only)
MUJOCO_FILES = ("mujoco_model.xml", "mujoco_loop.c", "mujoco_main.c")
#: the generated sources mujoco_loop.c is compiled with, copied verbatim (any law's)
MUJOCO_SOURCES = (
    "ssmr_model.c", "ssmr_sim.c", "ssmr_fast.c", "ssmr_sampled.c",
    *(f"{lw.law(n).generated}.c" for n, d in DECLARATIONS.items() if d.firmware and n != DEFAULT),
    *(f"{d.firmware}.c" for n, d in DECLARATIONS.items() if d.firmware and n != DEFAULT),
)  # fmt: skip


def _mujoco_sources(s: config.Scenario) -> list[str]:
    """The generated files the MuJoCo example of ``s``'s law links: the plant's reference
    kinematics, the law's closed loop (both variants for the default law, whose sampled loop
    picks one) and its sampled loop, which mujoco_loop.c includes."""
    law = s.controller.type
    if law == DEFAULT:
        return ["ssmr_model.c", "ssmr_sim.c", "ssmr_fast.c", "ssmr_sampled.c"]
    return ["ssmr_model.c", f"{lw.law(law).generated}.c", f"{DECLARATIONS[law].firmware}.c"]


def _reals(values: object) -> str:
    return ", ".join(repr(float(v)) for v in np.asarray(values, dtype=float).ravel())


def _mujoco_files(
    s: config.Scenario,
    example: dict[str, str],
    head: Callable[[str, Style], str],
    generated: Path,
) -> dict[str, str]:
    """mujoco_model.xml, mujoco_loop.c (plants/mujoco/loop.c), mujoco_main.c (what
    plants/mujoco/run.py does, in C) and the generated sources they are compiled with."""
    from ssmr_codegen.plants.mujoco import mjcf, native
    from ssmr_codegen.plants.mujoco import run as mj_run
    from ssmr_codegen.runtime import engine

    st = mj_run.start(s)  # what plants/mujoco/run.py passes to mjl_init
    variant, d, x = st.variant, st.data, st.x0
    values = {
        "BANNER": head("Example: the closed loop of the scenario on the MuJoCo plant.", "c"),
        "SCENARIO": example["SCENARIO"],
        "MJ_VERSION": mujoco_version(s),
        "SAMPLED": f"{DECLARATIONS[s.controller.type].firmware}.c",
        "CLOSED_LOOP": "closed_loop" + {"generic": "", "fast": "_fast"}.get(variant, f"_{variant}"),
        "SCHEDULES": example["SCHEDULES"],
        "REFERENCE": example["REFERENCE"],
        "MU_X0": example["MU_X0"],
        "MU_Y0": example["MU_Y0"],
        "X_ICR0": example["X_ICR0"],
        "NX": str(len(layout.STATE)),
        "NY": str(len(layout.SIGNALS)),
        "NZ": str(len(engine.EXTRA)),
        "NP": str(len(mj_run.NAMES)),
        "BLOCK": str(min(config.SAMPLE_BLOCK_STEPS, s.n_steps)),
        "CFG": _reals(st.cfg),
        "P": _reals(st.p),
        "SETTINGS": _reals(st.settings),
        "XC0": _reals(st.xc0),
        "REF0": _reals(st.ref0),
        "X0": _reals(x),
        "QPOS": _reals(d.qpos),
        "QVEL": _reals(d.qvel),
        "DT": repr(float(s.simulation.dt)),
        "N_STEPS": str(s.n_steps),
        "PERIOD_STEPS": str(engine.period_steps(s)),
        "I_EX": str(layout.SIGNALS.index("e_x")),
        "I_EY": str(layout.SIGNALS.index("e_y")),
    }
    files = {
        "mujoco_model.xml": head("The scenario's MuJoCo model (MJCF).", "xml")
        + "\n"
        + mjcf.build(s),
        "mujoco_loop.c": head("The MuJoCo closed loop simulate runs (plants/mujoco/loop.c).", "c")
        + "\n"
        + native.LOOP_SOURCE.read_text(encoding="utf-8"),
        "mujoco_main.c": templates.render(TEMPLATES / "mujoco_main.c.in", values),
    }
    for name in _mujoco_sources(s):
        files[name] = (generated / name).read_text(encoding="utf-8")
    return files


def _mujoco_make(s: config.Scenario, generated: Path) -> str:
    """The Makefile's example-mujoco target: mujoco_loop.c compiled as simulate compiles it
    (plants/mujoco/native.py: the same flags and law defines), against MUJOCO_DIR."""
    from ssmr_codegen import build
    from ssmr_codegen.plants.mujoco import native

    law = s.controller.type
    flags = " ".join(f"'{f}'" if '"' in f else f for f in native.law_flags(law))
    included = f"{DECLARATIONS[law].firmware}.c"  # by mujoco_loop.c
    return templates.render(
        TEMPLATES / "Makefile.mujoco.in",
        {
            "MJ_CFLAGS": " ".join(f for f in build.BASE_CFLAGS if f != "-fPIC"),
            "MJ_LAW": flags,
            "MJ_SOURCES": " ".join(n for n in _mujoco_sources(s) if n != included),
            "MJ_INCLUDED": included,
        },
    )


def _mujoco_readme(s: config.Scenario) -> str:
    """The README's section on the MuJoCo example (a MuJoCo scenario's folder only)."""
    if not mujoco_version(s):
        return ""
    sources = ", ".join(f"`{n}`" for n in _mujoco_sources(s))
    return f"""
## The MuJoCo example

`ssmr_example_mujoco` runs this scenario on the MuJoCo contact plant as `simulate` does:
`mujoco_model.xml` is the scenario's MJCF model, `mujoco_loop.c` the closed loop `simulate`
runs (the law's sampled loop with its firmware step, the sensor model and the delay at the
control rate, the held torque on the wheel tendons, MuJoCo steps in between), and
`mujoco_main.c` loads the model, sets the initial state, hands the loop the scenario's
signals (its schedules, generated as C) and the noise draws of `example_noise.c`, and prints
the final tracked-point error, which equals the one `simulate` prints for this scenario (to
its last printed decimal, with the same MuJoCo version). A robot that tips over or leaves
the ground stops the run with exit status 3, as in `simulate`. It needs MuJoCo's C library
and headers, e.g. those the `mujoco` Python wheel ships:

```sh
MUJOCO_DIR=$(python -c 'import mujoco, os; print(os.path.dirname(mujoco.__file__))')
make example-mujoco MUJOCO_DIR="$MUJOCO_DIR"
./ssmr_example_mujoco
```

`MUJOCO_DIR` is a folder holding `include/mujoco/mujoco.h` and `libmujoco.so*`. The loop is
compiled with the law's generated sources ({sources}, copied verbatim) and the flags
`simulate` compiles it with.
"""


def _example_note(s: config.Scenario) -> str:
    """main.c's header lines on a scenario the example does not reproduce ("" otherwise)."""
    import textwrap

    differs = example_differs(s)
    if mujoco_version(s):
        text = f"This scenario is on the MuJoCo plant: {MUJOCO_EXAMPLE}."
        return "".join(f"\n * {line}" for line in textwrap.wrap(text, 88))
    if not differs:
        return ""
    why = "; ".join(differs)
    text = f"Not so for this scenario: the example runs the paper's constrained plant, and {why}."
    return "".join(f"\n * {line}" for line in textwrap.wrap(text, 88))


def _example_status(s: config.Scenario) -> str:
    """The README's sentence on whether the example reproduces this scenario."""
    differs = example_differs(s)
    if mujoco_version(s):
        return (
            "This scenario runs on the MuJoCo plant: the folder's MuJoCo example "
            "`ssmr_example_mujoco` reproduces it (see *The MuJoCo example* below)."
        )
    if not differs:
        return "This scenario runs on the paper's plant: the example reproduces it."
    return f"This scenario is not reproduced: {'; '.join(differs)}."


def _law_title(name: str) -> str:
    """The README's first line: what the law is (its declaration's first docstring line)."""
    if name == DEFAULT:
        return (
            "Backstepping kinematic loop + adaptive nonsingular terminal sliding mode (NTSMC)"
            " torque law"
        )
    first = DECLARATIONS[name].doc.strip().splitlines()[0].rstrip(".")
    return f"Backstepping kinematic loop + `{name}` torque law ({first})"


def _law_states(name: str) -> str:
    """What the README adds about a baseline's states (the NTSMC's are described above)."""
    if name == DEFAULT:
        return ""
    return (
        f"\n\nOf the torque loop's states `{name}` integrates e_z (19) only: b0_hat and"
        " b1_hat have rate 0 and keep their initial values (every law shares the state"
        " layout, so the step, the FMU and the recorded files are the same for each), and it"
        " has no compensation option, so the anti-windup rule above acts on e_z alone. The"
        " kinematic loop's states (X_ICR estimator, command filter) are those of every law."
    )


def _fields_table(fields: list[fl.Field]) -> str:
    rows = ["| field | type | range | unit | default | meaning |", "|---|---|---|---|---|---|"]
    for f in fields:
        lo = "(" if f.lo_open else "["
        hi = ")" if f.hi_open else "]"
        rng = f"{lo}{f.lo:g}, {f.hi:g}{hi}"
        kind = {"real": "ssmr_real", "int": "int", "long": "long"}[f.kind]
        rows.append(f"| `{f.name}` | {kind} | {rng} | {f.unit} | {f.default:g} | {f.doc} |")
    return "\n".join(rows)


#: the files every firmware folder holds (render() writes these, and MUJOCO_FILES with
#: the sources of _mujoco_sources for a MuJoCo scenario)
FILES = (
    "ssmr_controller.h", "ssmr_controller.c", "ssmr_controller_frozen.c", "example_plant.c",
    "example_plant.h", "example_noise.c", "main.c", "Makefile", "CMakeLists.txt", "README.md",
)  # fmt: skip
#: what the folder's own Makefile builds in it (``make``, ``make lib``): regular files only
BUILD_PRODUCTS = (
    "ssmr_controller.o", "libssmr_controller.a", "ssmr_example", "build.config",
    "ssmr_example_mujoco",
)  # fmt: skip
#: the folder's marker: it says the folder is a firmware folder of this tool
MARKER = "ssmr_firmware.json"
TOOL, KIND = "ssmr-codegen", "firmware"


def is_firmware_folder(folder: Path) -> tuple[bool, str]:
    """Whether ``folder`` may be replaced: empty, or a firmware folder of this tool holding
    only its files (and what its Makefile builds), each a regular file. A folder written
    before the marker existed is recognised by the header of its ssmr_controller.h."""
    from ssmr_codegen import fsutil

    def belongs(p: Path) -> bool:
        names = (MARKER, *FILES, *MUJOCO_FILES, *MUJOCO_SOURCES, *BUILD_PRODUCTS)
        return p.name in names and fsutil.is_regular_file(p)

    what = f"a {TOOL} firmware folder"
    if not (folder / MARKER).exists() and any(folder.iterdir()):
        head = folder / "ssmr_controller.h"
        try:
            ours = fsutil.is_regular_file(head) and fsutil.read_small_file(head, 2**20).startswith(
                b"/* generated by ssmr_codegen.firmware - do not edit."
            )
        except (OSError, ValueError):
            ours = False
        if not ours:
            return False, f"it has no {MARKER} of {what}"
        foreign = sorted(e.name for e in folder.iterdir() if not belongs(e))
        if foreign:
            return False, f"it also holds {foreign[0]!r}, which is not part of {what}"
        return True, what
    return fsutil.replaceable_folder(
        folder,
        MARKER,
        lambda m: isinstance(m, dict) and m.get("tool") == TOOL and m.get("kind") == KIND,
        belongs,
        what,
    )


def write(
    out: Path = DIST_DIR,
    scenario_name: str = "paper",
    raw: str | None = None,
    controller: str | None = None,
) -> Firmware:
    """Render the folder, then write it into a staging folder that replaces ``out`` (which
    must be empty, missing or an earlier firmware folder: see :func:`is_firmware_folder`).
    ``raw`` is the --out text as typed (``.`` and the like are refused); ``controller`` a
    law or preset name run on the scenario (default: the scenario's own law)."""
    from ssmr_codegen import session

    fw = render(scenario_name, controller=controller)
    with session.OutputSession(raw, out, is_firmware_folder) as ses:
        assert ses.staging is not None
        for name, text in fw.files.items():
            atomic_write_text(ses.staging / name, text)
        marker = {
            "tool": TOOL,
            "kind": KIND,
            "scenario": scenario_name,
            "controller": fw.law,
            "inputs_sha256": fw.input_hash,
            "files": sorted(fw.files),
        }
        atomic_write_text(ses.staging / MARKER, json.dumps(marker, indent=2) + "\n")
        ses.commit()
    return fw


#: why the example cannot print simulate's final error on a plant other than the paper's
#: (its world is the constrained plant of generated/ssmr_model.c)
NOT_REPRODUCED = {
    "slip": (
        "simulate runs the slip plant in continuous mode only (the law evaluated at every "
        "RK4 stage), so there is no sampled run of the firmware step to reproduce"
    ),
}
#: how the folder of a MuJoCo scenario runs it: its own example, linked against MuJoCo
MUJOCO_EXAMPLE = (
    "mujoco_main.c (`make example-mujoco MUJOCO_DIR=<the mujoco wheel's folder>`) runs it on "
    "the MuJoCo contact plant through MuJoCo's C library and prints the final error simulate "
    "prints; main.c runs the paper's constrained plant"
)


def example_differs(s: config.Scenario) -> list[str]:
    """Why the example main.c does not reproduce scenario ``s`` (empty: it prints the final
    error ``simulate`` gives in sampled mode at the scenario's control rate, within 1e-6 m,
    with the scenario's sensors, delay, motor lag and torque limit and the noise draws of
    its seed). The example's world is the paper's constrained plant."""
    model = s.plant.model
    if model in ("constrained", "mujoco"):  # MuJoCo: mujoco_main.c (MUJOCO_EXAMPLE)
        return []
    why = NOT_REPRODUCED.get(model, "the example has the paper's constrained plant only")
    return [f'[plant] model = "{model}": {why}']


def _controller_names() -> list[str]:
    from ssmr_codegen.runtime import presets

    return [n for n, (law, _) in presets.presets().items() if DECLARATIONS[law].firmware]


def main(argv: list[str] | None = None) -> int:
    from ssmr_codegen import session

    ap = cli.Parser(prog=cli.prog("python -m ssmr_codegen.firmware"), description=__doc__)
    ap.add_argument("--scenario", default="paper", help="shipped scenario name or TOML file")
    ap.add_argument(
        "--controller",
        default=None,
        help="the law (or preset) of the step: one of "
        + ", ".join(_controller_names())
        + " (default: the scenario's [controller] type)",
    )
    ap.add_argument(
        "--out",
        default=None,
        help=f"output folder (default {DIST_DIR}); an existing one is replaced only if it is "
        "empty or holds an earlier firmware folder",
    )
    try:
        a = ap.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)

    def body() -> int:
        out = Path(a.out) if a.out is not None else DIST_DIR
        try:
            fw = write(out, a.scenario, a.out, a.controller)
        except config.ConfigError as exc:
            if exc.key == "controller.type" and a.controller is not None:
                raise session.CommandError(f"--controller {a.controller}: {exc.allowed}") from None
            raise session.renamed_flag(exc, "--scenario") from None
        except ValueError as exc:  # a law without a firmware step
            raise session.CommandError(f"--controller {a.controller}: {exc}") from None
        except tr.TransformError as exc:
            raise session.CommandError(str(exc)) from None
        print(
            f"wrote {len(fw.files)} files to {out}: {fw.law} firmware step"
            f" (frozen law from {fw.frozen_source})"
        )
        loaded = config.load(a.scenario)
        differs = example_differs(loaded)
        if mujoco_version(loaded):
            print(f"note: {MUJOCO_EXAMPLE}")
        if differs:
            print(
                "note: the example main.c runs the paper's constrained plant, so its printed "
                f"error is not simulate's: {'; '.join(differs)}"
            )
        return 0

    return session.run_command(body)
