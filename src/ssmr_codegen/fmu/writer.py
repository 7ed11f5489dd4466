"""Write ssmr_plant.fmu and ssmr_controller.fmu (FMI 2.0) from the generated C.

Inputs: generated/ssmr_model.c/.h (the plant), the firmware's rendered ssmr_controller.c/.h
(the controller step, ``ssmr_codegen.firmware.writer.render``), the templates next to this
file and one scenario (start values). The FMI 2.0 headers come from the installed FMPy
package (``pip install -e '.[fmu]'``); they are not copied into the repository. Every written
text file carries the sha256 of all inputs and the tool versions; no timestamps, the GUID
is derived from the hash and the zip entries have a fixed date, so regenerating with the
same compiler gives byte-identical FMUs.
"""

from __future__ import annotations

import importlib.util
import json
import shutil
import subprocess
import tempfile
import uuid
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

from ssmr_codegen import build, layout, provenance, registry, templates
from ssmr_codegen.controllers import DECLARATIONS, DEFAULT
from ssmr_codegen.firmware import fields as fl
from ssmr_codegen.firmware import writer as fw
from ssmr_codegen.paths import dist_dir
from ssmr_codegen.provenance import Stamp
from ssmr_codegen.runtime import config

PACKAGE = Path(__file__).resolve().parent
TEMPLATES = PACKAGE / "templates"
GENERATED_DIR = build.GENERATED_DIR
DIST_DIR = dist_dir("fmu")
PLATFORM = "linux64"
#: flags of the FMU binary: -ffp-contract=off so that no FMA changes a result against the
#: toolkit's library; hidden visibility so that only the fmi2* functions are exported and
#: the generated plant_dynamics & co. cannot clash with another library in the process
CFLAGS = (
    "-std=c99", "-O2", "-fPIC", "-shared", "-fvisibility=hidden", "-ffp-contract=off",
    "-Wall", "-Wextra", "-Werror", "-DCASADI_SYMBOL_EXPORT=", "-DSSMR_REAL=double",
)  # fmt: skip
ZIP_DATE = (1980, 1, 1, 0, 0, 0)


class FmuError(RuntimeError):
    """FMPy, which provides the FMI headers, is missing."""


def fmi_headers() -> Path:
    """The directory of fmi2Functions.h shipped by FMPy."""
    spec = importlib.util.find_spec("fmpy")
    if spec is None or spec.origin is None:
        raise FmuError(
            "FMPy is not installed: it provides the FMI 2.0 headers. "
            "Install it with `pip install 'ssmr-codegen[fmu]'` (or `pip install fmpy`)."
        )
    inc = Path(spec.origin).parent / "c-code"
    if not (inc / "fmi2Functions.h").exists():
        raise FmuError(f"FMPy at {inc.parent} does not ship c-code/fmi2Functions.h")
    return inc


# --- variables ------------------------------------------------------------------------------
#: unit string (fields.py / RANGES style) -> (FMI unit name, SI base exponents)
UNITS: dict[str, tuple[str, dict[str, int]]] = {
    "m": ("m", {"m": 1}),
    "kg": ("kg", {"kg": 1}),
    "kg m^2": ("kg.m2", {"kg": 1, "m": 2}),
    "m/s^2": ("m/s2", {"m": 1, "s": -2}),
    "s": ("s", {"s": 1}),
    "m/s": ("m/s", {"m": 1, "s": -1}),
    "rad": ("rad", {"rad": 1}),
    "rad/s": ("rad/s", {"rad": 1, "s": -1}),
    "rad/s^2": ("rad/s2", {"rad": 1, "s": -2}),
    "N": ("N", {"kg": 1, "m": 1, "s": -2}),
    "N m": ("N.m", {"kg": 1, "m": 2, "s": -2}),
    "N m/s": ("N.m/s", {"kg": 1, "m": 2, "s": -3}),
    "1/s": ("1/s", {"s": -1}),
    "1/m^2": ("1/m2", {"m": -2}),
    # the baselines' gains (controllers/*/__init__.py)
    "1/s^2": ("1/s2", {"s": -2}),
    "N s/m": ("N.s/m", {"kg": 1, "s": -1}),
    "N m s/rad": ("N.m.s/rad", {"kg": 1, "m": 2, "s": -1, "rad": -1}),
    "N/m": ("N/m", {"kg": 1, "s": -2}),
    "N m/rad": ("N.m/rad", {"kg": 1, "m": 2, "s": -2, "rad": -1}),
}
# settable bits of the C tables (fmi2_api.inc): before init, in init mode, after init
SET_INST, SET_INIT, SET_RUN = 1, 2, 4


@dataclass
class Var:
    """One ScalarVariable. ``vr`` counts per type; ``derivative`` names the state."""

    name: str
    type: str  # "Real" | "Integer"
    causality: str  # parameter | input | output | local
    variability: str  # fixed | tunable | continuous | discrete
    description: str
    start: float | None = None
    unit: str = ""
    initial: str | None = None  # exact | calculated | None (not given)
    derivative: str | None = None
    lo: float | None = None
    hi: float | None = None
    vr: int = -1
    extra: dict[str, str] = field(default_factory=dict)

    @property
    def settable(self) -> int:
        if self.causality == "input":
            return SET_INST | SET_INIT | SET_RUN
        if self.causality == "parameter" or self.initial == "exact":
            return SET_INST | SET_INIT | (SET_RUN if self.variability == "tunable" else 0)
        return 0


def _number(x: float, kind: str) -> str:
    return str(round(x)) if kind == "Integer" else repr(float(x))


def _range_text(f: fl.Field) -> str:
    lo = "(" if f.lo_open else "["
    hi = ")" if f.hi_open else "]"
    return f"{lo}{f.lo:g}, {f.hi:g}{hi}"


def _param(name: str, kind: str, start: float, unit: str, doc: str) -> Var:
    return Var(name, kind, "parameter", "fixed", doc, start, unit, "exact")


#: plant FMU variables that hold the true plant's value, not the robot's (layout.PLANT_BLOCK)
TRUE_PLANT = {"m": "plant_m", "I": "plant_I", "gear_efficiency": "plant_gear_efficiency"}


#: the plant FMU's friction = 2: the scenario's sign in co-simulation, tanh in model exchange
FRICTION_AUTO = 2


def plant_variables(s: config.Scenario) -> list[Var]:
    """The plant FMU's variables, start values from the scenario (SI units)."""
    p = [float(x) for x in s.params()]
    out: list[Var] = []
    for i, name in enumerate(layout.ROBOT):
        lo, hi, unit = config.RANGES[("robot", name)][:3]
        doc, start = registry.entry_doc(layout.ROBOT_BLOCK.entry(name)), p[i]
        if name in TRUE_PLANT:  # the plant FMU is the true plant: its mass and inertia
            entry = layout.PLANT_BLOCK.entry(TRUE_PLANT[name])
            lo, hi, unit = config.RANGES[entry.section_field[:2]][:3]
            start = p[layout.PARAMS.index(entry.name)]
            doc = f"{doc}, the true plant's ({entry.source}, default robot.{name})"
        out.append(_param(name, "Real", start, unit, f"{doc}, [{lo:g}, {hi:g}]"))
    n = s.nominal
    mu_x, mu_y = config.RANGES[("nominal", "mu_x0")][:2], config.RANGES[("nominal", "mu_y0")][:2]
    eps = config.RANGES[("plant", "epsilon")][:2]
    fric = p[layout.PARAMS.index("plant_friction")], p[layout.PARAMS.index("plant_epsilon")]
    out += [
        _param("mu_x", "Real", n.mu_x0, "", "longitudinal friction coefficient of the "
               f"true plant (without delta_mu_x), [{mu_x[0]:g}, {mu_x[1]:g}]"),
        _param("mu_y", "Real", n.mu_y0, "", "lateral friction coefficient of the true "
               f"plant (without delta_mu_y), [{mu_y[0]:g}, {mu_y[1]:g}]"),
        _param("X_ICR", "Real", n.x_icr0, "m", "ICR offset along body x of the true plant "
               "(without delta_X_ICR), in (-a, b)"),
        _param("friction", "Integer", FRICTION_AUTO if fric[0] == 0 else fric[0], "",
               "plant friction model: 0 sign (exact sgn), 1 tanh(v/epsilon), 2 sign in "
               "co-simulation (its fixed-step RK4 passes the switches) and tanh(v/epsilon) in "
               "model exchange, where a variable-step solver stalls at the switches of sgn "
               "(the default of a sign-friction scenario; set 0 for the exact sgn in model "
               "exchange with a fixed-step solver)"),
        _param("epsilon", "Real", fric[1], "m/s", "tanh width of the plant friction "
               f"(friction = 1), [{eps[0]:g}, {eps[1]:g}]"),
        _param("dt", "Real", s.simulation.dt, "s", "co-simulation: largest internal RK4 step; "
               "a communication step H takes ceil(H/dt) RK4 steps of equal length, "
               "[1e-06, 1]"),
    ]  # fmt: skip

    def inp(name: str, unit: str, doc: str) -> Var:
        return Var(name, "Real", "input", "continuous", doc, 0.0, unit)

    out += [
        inp("tau_left", "N m", "motor torque of the left side (wheels 1, 2: N eta_g times it)"),
        inp("tau_right", "N m", "motor torque of the right side (wheels 3, 4: N eta_g times it)"),
        inp("tau_d1", "N", "disturbance, forward channel of the reduced model (S^T tau_d)_1"),
        inp("tau_d2", "N m", "disturbance, yaw channel of the reduced model (S^T tau_d)_2"),
        inp("delta_mu_x", "", "uncertainty schedule: added to mu_x"),
        inp("delta_mu_y", "", "uncertainty schedule: added to mu_y"),
        inp("delta_X_ICR", "m", "uncertainty schedule: added to X_ICR"),
        inp("X_ICR_dot", "m/s", "time derivative of X_ICR + delta_X_ICR"),
    ]
    q0 = s.initial_state()
    states = [
        ("X", "m", "position X of the centre of mass, world frame", q0[0]),
        ("Y", "m", "position Y of the centre of mass, world frame", q0[1]),
        ("theta", "rad", "heading, counter-clockwise from the world X axis", q0[2]),
        ("v", "m/s", "forward velocity (body x)", q0[6]),
        ("omega", "rad/s", "yaw rate, counter-clockwise positive", q0[7]),
    ]
    for name, unit, doc, x0 in states:
        out.append(
            Var(name, "Real", "output", "continuous", f"{doc} (state)", float(x0), unit,
                "exact")
        )  # fmt: skip
    rate = {"m": "m/s", "rad": "rad/s", "m/s": "m/s^2", "rad/s": "rad/s^2"}
    for name, unit, _, _ in states:
        out.append(
            Var(f"der({name})", "Real", "local", "continuous", f"time derivative of {name}",
                None, rate[unit], "calculated", derivative=name)
        )  # fmt: skip
    return out


def _law_text(law: str) -> str:
    """The controller FMU's one-line description of its law."""
    if law == DEFAULT:
        return "Backstepping + adaptive NTSMC"
    return f"Backstepping + {law} ({DECLARATIONS[law].doc.strip().splitlines()[0].rstrip('.')})"


def controller_variables(s: config.Scenario) -> list[Var]:
    """The controller FMU's variables: every ssmr_config field a parameter."""
    out: list[Var] = []
    for f in fw.all_fields(s):
        kind = "Real" if f.kind == "real" else "Integer"
        unit = f.unit
        doc = f"{f.doc}, {_range_text(f)}"
        if unit == "periods":
            unit, doc = "", doc + " periods"
        v = _param(f.name, kind, f.default, unit, doc)
        v.extra["range"] = _range_text(f)
        out.append(v)

    def inp(name: str, unit: str, doc: str) -> Var:
        return Var(name, "Real", "input", "discrete", doc, 0.0, unit)

    out += [
        inp("X", "m", "measured X of the centre of mass"),
        inp("Y", "m", "measured Y of the centre of mass"),
        inp("theta", "rad", "measured heading"),
        inp("v", "m/s", "measured forward velocity"),
        inp("omega", "rad/s", "measured yaw rate"),
        inp("X_ref", "m", "reference X"),
        inp("Y_ref", "m", "reference Y"),
        inp("theta_ref", "rad", "reference heading"),
        inp("v_ref", "m/s", "reference forward velocity"),
        inp("omega_ref", "rad/s", "reference yaw rate"),
        inp("v_ref_dot", "m/s^2", "time derivative of v_ref"),
        inp("omega_ref_dot", "rad/s^2", "time derivative of omega_ref"),
    ]

    def outp(name: str, kind: str, unit: str, doc: str, causality: str = "output") -> Var:
        return Var(name, kind, causality, "discrete", doc, None, unit, "calculated")

    out += [
        outp("tau_left", "Real", "N m", "torque to apply to the left side until the next step"),
        outp("tau_right", "Real", "N m", "torque to apply to the right side until the next "
             "step"),
        outp("status", "Integer", "", "ssmr_step status of the last period: 0 ok, 2 "
             "measurement, 3 reference, 4 non-finite (see ssmr_controller.h)"),
    ]  # fmt: skip
    for e in layout.CONTROLLER.states:
        out.append(outp(e.name, "Real", e.unit, f"controller state {e.name}", "local"))
    out += [
        outp("tau_cmd_left", "Real", "N m", "unsaturated command of the law, left", "local"),
        outp("tau_cmd_right", "Real", "N m", "unsaturated command of the law, right", "local"),
        outp("S_1", "Real", "", "sliding variable, forward channel", "local"),
        outp("S_2", "Real", "", "sliding variable, yaw channel", "local"),
        outp("held", "Integer", "", "consecutive rejected periods", "local"),
        outp("saturated", "Integer", "", "bit 0 left, bit 1 right saturated", "local"),
    ]
    return out


def _number_vrs(vs: list[Var]) -> None:
    counts = {"Real": 0, "Integer": 0}
    for v in vs:
        v.vr = counts[v.type]
        counts[v.type] += 1


# --- modelDescription.xml -------------------------------------------------------------------
def _unit_definitions(parent: ET.Element, vs: list[Var]) -> None:
    used = sorted({v.unit for v in vs if v.unit}, key=lambda u: UNITS[u][0])
    defs = ET.SubElement(parent, "UnitDefinitions")
    for u in used:
        name, base = UNITS[u]
        unit = ET.SubElement(defs, "Unit", name=name)
        ET.SubElement(unit, "BaseUnit", {k: str(e) for k, e in sorted(base.items())})


def _scalar_variable(parent: ET.Element, v: Var, index: dict[str, int]) -> None:
    parent.append(ET.Comment(f" index {index[v.name]} "))
    attrs = {
        "name": v.name,
        "valueReference": str(v.vr),
        "description": v.description,
        "causality": v.causality,
        "variability": v.variability,
    }
    if v.initial:
        attrs["initial"] = v.initial
    sv = ET.SubElement(parent, "ScalarVariable", attrs)
    inner: dict[str, str] = {}
    if v.unit and v.type == "Real":
        inner["unit"] = UNITS[v.unit][0]
    if v.derivative:
        inner["derivative"] = str(index[v.derivative])
    if v.start is not None:
        inner["start"] = _number(v.start, v.type)
    ET.SubElement(sv, v.type, inner)


_FALSE = "false"


def model_description(
    model: str, vs: list[Var], digest: str, description: str, me: bool, step: float, T: float,
    sources: list[str],
) -> str:  # fmt: skip
    """modelDescription.xml text (FMI 2.0), deterministic, written through a DOM."""
    index = {v.name: i + 1 for i, v in enumerate(vs)}
    st = stamp(digest)
    tool = f"ssmr_codegen {st.tools.get('ssmr_codegen', '')} ({st.tools_text})"
    root = ET.Element(
        "fmiModelDescription",
        {
            "fmiVersion": "2.0",
            "modelName": model,
            "guid": guid(digest),
            "description": description,
            "generationTool": tool,
            "variableNamingConvention": "flat",
            "numberOfEventIndicators": "0",
        },
    )

    def sources_of(kind: ET.Element) -> None:
        files = ET.SubElement(kind, "SourceFiles")
        for n in sources:
            ET.SubElement(files, "File", name=n)

    common = {
        "canGetAndSetFMUstate": _FALSE,
        "canSerializeFMUstate": _FALSE,
        "providesDirectionalDerivative": _FALSE,
        "canNotUseMemoryManagementFunctions": _FALSE,
    }
    if me:
        sources_of(ET.SubElement(root, "ModelExchange", {"modelIdentifier": model, **common}))
    cs = {
        "modelIdentifier": model,
        "canHandleVariableCommunicationStepSize": "true" if me else _FALSE,
        "canInterpolateInputs": _FALSE,
        "maxOutputDerivativeOrder": "0",
        "canRunAsynchronuously": _FALSE,
        "canBeInstantiatedOnlyOncePerProcess": _FALSE,
        **common,
    }
    sources_of(ET.SubElement(root, "CoSimulation", cs))
    _unit_definitions(root, vs)
    ET.SubElement(root, "DefaultExperiment", startTime="0.0", stopTime=repr(T), stepSize=repr(step))
    variables = ET.SubElement(root, "ModelVariables")
    for x in vs:
        _scalar_variable(variables, x, index)

    outputs = [x for x in vs if x.causality == "output"]
    ders = [x for x in vs if x.derivative]
    initial = [x for x in vs if x.initial == "calculated" and x.causality == "output"] + ders
    initial.sort(key=lambda x: index[x.name])
    structure = ET.SubElement(root, "ModelStructure")
    for tag, lst in (("Outputs", outputs), ("Derivatives", ders), ("InitialUnknowns", initial)):
        if not lst:
            continue
        group = ET.SubElement(structure, tag)
        for x in lst:
            # no direct feedthrough: the outputs are the plant's states, or the torque
            # computed in the last doStep from the inputs of its start; derivatives depend
            # on everything
            attrs = {"index": str(index[x.name])}
            if x.causality == "output":
                attrs["dependencies"] = ""
            ET.SubElement(group, "Unknown", attrs)
    ET.indent(root, "  ")
    body = ET.tostring(root, encoding="unicode", short_empty_elements=True)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + st.banner("xml") + "\n" + body + "\n"


def guid(digest: str) -> str:
    """A GUID derived from the input hash (regenerating gives the same one)."""
    return "{" + str(uuid.UUID(digest[:32])) + "}"


# --- C sources ------------------------------------------------------------------------------
def _c_tables(vs: list[Var]) -> tuple[str, str]:
    """#define VR_<name> lines and the start/settable tables of fmi2_api.inc."""
    defines = []
    for v in vs:
        cname = v.name.replace("(", "_").replace(")", "")
        defines.append(f"#define VR_{cname} {v.vr}")
    tables = []
    for kind, ctype, label in (("Real", "fmi2Real", "REAL"), ("Integer", "fmi2Integer", "INT")):
        sel = [v for v in vs if v.type == kind]
        starts = ", ".join(_number(v.start or 0.0, kind) for v in sel)
        sets = ", ".join(str(v.settable) for v in sel)
        tables.append(f"static const {ctype} {label}_START[N_{label}] = {{{starts}}};")
        tables.append(f"static const unsigned char {label}_SET[N_{label}] = {{{sets}}};")
    return "\n".join(defines), "\n".join(tables)


def _count(vs: list[Var], kind: str) -> str:
    return str(sum(v.type == kind for v in vs))


def stamp(inputs: str) -> Stamp:
    """The provenance of every file of both FMUs."""
    return Stamp("ssmr_codegen.fmu", inputs, fw._versions(), "make fmu")


def _c_banner(what: str, inputs: str) -> str:
    return stamp(inputs).banner("c", what)


def _plant_checks(vs: list[Var]) -> str:
    """Range checks of the plant's real parameters, from config.RANGES (NaN fails)."""
    rng = {name: config.RANGES[("robot", name)][:2] for name in layout.ROBOT}
    for name, entry in TRUE_PLANT.items():
        rng[name] = config.RANGES[layout.PLANT_BLOCK.entry(entry).section_field[:2]][:2]
    rng["mu_x"] = config.RANGES[("nominal", "mu_x0")][:2]
    rng["mu_y"] = config.RANGES[("nominal", "mu_y0")][:2]
    rng["epsilon"] = config.RANGES[("plant", "epsilon")][:2]
    rng["dt"] = config.RANGES[("simulation", "dt")][:2]
    lines = []
    for v in vs:
        if v.name in rng:
            lo, hi = rng[v.name]
            lines.append(
                f"  if (!(r[VR_{v.name}] >= {lo!r} && r[VR_{v.name}] <= {hi!r}))\n"
                f'    return bad_param(c, "{v.name}", r[VR_{v.name}], "[{lo:g}, {hi:g}]");'
            )
    return "\n".join(lines)


def _fill(template: str, values: dict[str, str]) -> str:
    return templates.fill(template, values)


@dataclass(frozen=True)
class Fmu:
    """One rendered FMU: its files (archive path -> text) and input hash."""

    model: str
    files: dict[str, str]
    input_hash: str
    sources: tuple[str, ...]  # the C files to compile, archive paths under sources/


def input_hash(s: config.Scenario, generated: Path = GENERATED_DIR) -> str:
    """sha256 over the firmware's inputs, the plant's generated C, this package."""
    paths = [generated / "ssmr_model.c", generated / "ssmr_model.h"]
    paths += sorted(PACKAGE.glob("*.py")) + sorted(TEMPLATES.iterdir())
    scenario_json = json.dumps(config.as_dict(s), sort_keys=True, default=str)
    return provenance.digest(paths, None, [fw.input_hash(s, generated), scenario_json])


def render(
    scenario: str = "paper", generated: Path = GENERATED_DIR, controller: str | None = None
) -> list[Fmu]:
    """Render both FMUs' text files (nothing is written or compiled). The controller FMU
    runs the firmware step of the scenario's law, or of ``controller`` (a law or preset)."""
    s = fw.scenario_for(scenario, controller)
    digest = input_hash(s, generated)
    api = (TEMPLATES / "fmi2_api.inc.in").read_text(encoding="utf-8")
    out = []

    vs = plant_variables(s)
    _number_vrs(vs)
    defines, tables = _c_tables(vs)
    plant_c = _fill(
        (TEMPLATES / "plant.c.in").read_text(encoding="utf-8"),
        {
            "BANNER": _c_banner("FMI 2.0 wrapper of the plant (ssmr_plant.fmu).", digest),
            "GUID": guid(digest),
            "N_REAL": _count(vs, "Real"),
            "N_INT": _count(vs, "Integer"),
            "DEFINES": defines,
            "TABLES": tables,
            "CHECKS": _plant_checks(vs),
        },
    )
    srcs = ("ssmr_plant_fmu.c", "ssmr_model.c")
    files = {
        "modelDescription.xml": model_description(
            "ssmr_plant",
            vs,
            digest,
            "Skid-steer mobile robot plant (Teji, Zou, Zeleke 2024, derived and corrected "
            "model of ssmr_codegen): torques in, pose and velocities out. Model exchange "
            "regularises the friction by default (friction = 2: tanh(v/epsilon) there, the "
            "exact sgn in co-simulation), so variable-step solvers integrate it",
            True,
            s.simulation.dt,
            float(s.simulation.T),
            list(srcs),
        ),
        "sources/ssmr_plant_fmu.c": plant_c,
        "sources/fmi2_api.inc": _fill(api, {"BANNER": _c_banner("FMI 2.0 API.", digest)}),
        "sources/ssmr_model.c": (generated / "ssmr_model.c").read_text(encoding="utf-8"),
        "sources/ssmr_model.h": (generated / "ssmr_model.h").read_text(encoding="utf-8"),
    }
    out.append(Fmu("ssmr_plant", files, digest, srcs))

    firmware = fw.render(scenario, generated, controller)
    vs = controller_variables(s)
    _number_vrs(vs)
    defines, tables = _c_tables(vs)
    assign = []
    info = []
    for v in vs:
        if v.causality != "parameter":
            continue
        arr = "r" if v.type == "Real" else "i"
        cast = {"Real": "(ssmr_real)", "Integer": ""}[v.type]
        if v.name == "hold_periods":
            cast = "(long)"
        assign.append(f"  cfg.{v.name} = {cast}c->{arr}[VR_{v.name}];")
        is_int = int(v.type == "Integer")
        info.append(f'  {{"{v.name}", {is_int}, VR_{v.name}, "{v.extra["range"]}"}},')
    ctrl_c = _fill(
        (TEMPLATES / "controller.c.in").read_text(encoding="utf-8"),
        {
            "BANNER": _c_banner(
                "FMI 2.0 wrapper of the firmware step (ssmr_controller.fmu).", digest
            ),
            "GUID": guid(digest),
            "N_REAL": _count(vs, "Real"),
            "N_INT": _count(vs, "Integer"),
            "DEFINES": defines,
            "TABLES": tables,
            "CFG_ASSIGN": "\n".join(assign),
            "PARAM_INFO": "\n".join(info),
        },
    )
    srcs = ("ssmr_controller_fmu.c", "ssmr_controller.c")
    T_c = next(v.start for v in vs if v.name == "T_c")
    assert T_c is not None
    files = {
        "modelDescription.xml": model_description(
            "ssmr_controller",
            vs,
            digest,
            _law_text(firmware.law) + " of a skid-steer robot: the firmware step "
            "ssmr_step, one call per communication step (= the control period T_c)",
            False,
            T_c,
            float(s.simulation.T),
            list(srcs),
        ),
        "sources/ssmr_controller_fmu.c": ctrl_c,
        "sources/fmi2_api.inc": _fill(api, {"BANNER": _c_banner("FMI 2.0 API.", digest)}),
        "sources/ssmr_controller.c": firmware.files["ssmr_controller.c"],
        "sources/ssmr_controller.h": firmware.files["ssmr_controller.h"],
    }
    out.append(Fmu("ssmr_controller", files, digest, srcs))
    return out


# --- build and zip --------------------------------------------------------------------------
def compile_binary(f: Fmu, src: Path, out: Path) -> None:
    """Compile the FMU's sources in ``src`` into the shared library ``out`` (system cc)."""
    cc = build.compiler_command()
    cmd = [*cc, *CFLAGS, f"-I{fmi_headers()}", f"-I{src}", "-o", str(out)]
    cmd += [str(src / n) for n in f.sources] + ["-lm"]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        first = (res.stderr.strip().splitlines() or ["no compiler output"])[0]
        raise build.BuildError(f"building {f.model}.so failed ({' '.join(cmd)}): {first}")


#: the files an FMU folder holds, exactly
FILES = ("ssmr_plant.fmu", "ssmr_controller.fmu")
#: the folder's marker: it says the folder holds FMUs of this tool
MARKER = "ssmr_fmu.json"
TOOL, KIND = "ssmr-codegen", "fmu"


def is_fmu_folder(folder: Path) -> tuple[bool, str]:
    """Whether ``folder`` may be replaced: empty, or an FMU folder of this tool holding only
    its two FMUs (zip files) and its marker. A folder written before the marker existed
    is recognised when it holds nothing but the two FMUs."""
    from ssmr_codegen import fsutil

    def belongs(p: Path) -> bool:
        if p.name == MARKER:
            return fsutil.is_regular_file(p)
        return p.name in FILES and fsutil.is_regular_file(p, fsutil.ZIP_MAGIC)

    what = f"{TOOL} FMUs"
    entries = list(folder.iterdir())
    if entries and not (folder / MARKER).exists():
        if all(belongs(e) for e in entries):
            return True, what
        return False, f"it has no {MARKER} of {what}"
    return fsutil.replaceable_folder(
        folder,
        MARKER,
        lambda m: isinstance(m, dict) and m.get("tool") == TOOL and m.get("kind") == KIND,
        belongs,
        what,
    )


def write(
    out: Path = DIST_DIR,
    scenario: str = "paper",
    raw: str | None = None,
    controller: str | None = None,
) -> list[Path]:
    """Render, compile and zip both FMUs into a staging folder that then replaces ``out``
    (empty, missing or an earlier FMU folder: :func:`is_fmu_folder`); returns the .fmu
    paths. ``raw`` is the --out text as typed; ``controller`` the law (or preset) of the
    controller FMU, by default the scenario's."""
    from ssmr_codegen import session

    fmi_headers()  # fail early and clearly without FMPy
    fmus = render(scenario, controller=controller)
    law = fw.scenario_for(scenario, controller).controller.type
    names = []
    with session.OutputSession(raw, out, is_fmu_folder) as ses:
        staging = ses.staging
        assert staging is not None
        for f in fmus:
            with tempfile.TemporaryDirectory() as tmp:
                root = Path(tmp)
                for name, text in f.files.items():
                    p = root / name
                    p.parent.mkdir(parents=True, exist_ok=True)
                    p.write_text(text, encoding="utf-8")
                lib = root / "binaries" / PLATFORM / f"{f.model}.so"
                lib.parent.mkdir(parents=True)
                compile_binary(f, root / "sources", lib)
                target = staging / f"{f.model}.fmu"
                tmp_zip = root / "out.fmu"
                with zipfile.ZipFile(tmp_zip, "w", zipfile.ZIP_DEFLATED) as z:
                    entries = [*sorted(f.files), f"binaries/{PLATFORM}/{f.model}.so"]
                    for name in entries:
                        info = zipfile.ZipInfo(name, date_time=ZIP_DATE)
                        info.compress_type = zipfile.ZIP_DEFLATED
                        info.external_attr = (0o755 if name.endswith(".so") else 0o644) << 16
                        z.writestr(info, (root / name).read_bytes())
                shutil.move(str(tmp_zip), target)
                target.chmod(0o644)
            names.append(target.name)
        marker = {"tool": TOOL, "kind": KIND, "scenario": scenario, "controller": law,
                  "files": names}  # fmt: skip
        (staging / MARKER).write_text(json.dumps(marker, indent=2) + "\n", encoding="utf-8")
        folder = ses.commit()
    return [folder / n for n in names]
