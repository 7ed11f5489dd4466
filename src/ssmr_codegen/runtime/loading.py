"""Loading scenarios: TOML with ``base =`` inheritance, type conversion, ``--set`` overrides.

Every mistake raises :class:`ConfigError` with the file, the key, the value and what is
allowed; the schema and its checks are :mod:`ssmr_codegen.runtime.schema`.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import MISSING, fields
from importlib import resources
from pathlib import Path
from typing import Any, get_args, get_origin

from ssmr_codegen.runtime import expr
from ssmr_codegen.runtime.schema import (
    CHOICES,
    NAME_PATTERN,
    NAME_RULE,
    SCHEDULES,
    SECTIONS,
    ConfigError,
    Points,
    Scenario,
    Vec2,
    Vec3,
    Vec5,
    check_ranges,
    resolve_plant,
)
from ssmr_codegen.runtime.signals import validate_schedules
from ssmr_codegen.runtime.trajectory import resolve

#: most waypoints a [reference] may list
MAX_WAYPOINTS = 10_000


def toml_literal(value: object) -> str:
    """``value`` as the TOML literal an override (``--set key=...``) takes: numbers stay
    numbers, words and expressions of t become strings, sequences arrays. Raises TypeError
    for anything else."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(float(value)) if isinstance(value, float) else str(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_literal(v) for v in value) + "]"
    raise TypeError(f"no TOML literal for {type(value).__name__}")


def shipped_scenarios() -> list[str]:
    root = resources.files("ssmr_codegen") / "scenarios"
    return sorted(p.name.removesuffix(".toml") for p in root.iterdir() if p.name.endswith(".toml"))


def _scenario_path(name: str) -> Path:
    return Path(str(resources.files("ssmr_codegen") / "scenarios" / f"{name}.toml"))


def _parse_toml(text: str) -> dict[str, Any]:
    """tomllib.loads, with pathological nesting reported as a TOML error (not a crash)."""
    try:
        return tomllib.loads(text)
    except (RecursionError, MemoryError):
        raise tomllib.TOMLDecodeError("values nested too deeply") from None


#: the largest scenario file read (a shipped one is a few kB)
MAX_FILE_BYTES = 4 * 2**20


def _read_toml(path: Path, shown: str) -> dict[str, Any]:
    from ssmr_codegen.fsutil import read_small_file

    if "\0" in str(path):
        raise ConfigError(shown, "(file)", str(path), "a path cannot hold a NUL byte")
    try:
        # a FIFO, a device or a huge file is refused without reading it
        text = read_small_file(path, MAX_FILE_BYTES, "scenario file").decode("utf-8")
    except ValueError as exc:  # not a regular file, too big, or not UTF-8
        raise ConfigError(shown, "(file)", str(path), f"cannot be read: {exc}") from None
    except FileNotFoundError:
        raise ConfigError(
            shown,
            "(file)",
            str(path),
            "no such file; shipped scenarios are " + ", ".join(shipped_scenarios()),
        ) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(shown, "(file)", str(path), f"cannot be read: {exc}") from None
    try:
        return _parse_toml(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(shown, "(syntax)", str(exc), "the file must be valid TOML") from None


def _merge(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in top.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


MAX_BASE_DEPTH = 8


def _load_raw(path: Path, shown: str, chain: tuple[str, ...] = ()) -> dict[str, Any]:
    data = _read_toml(path, shown)
    base = data.pop("base", None)
    if base is None:
        return data
    if not isinstance(base, str) or not base:
        raise ConfigError(shown, "base", base, "a shipped scenario name or a path to a TOML file")
    if "\0" in base:
        raise ConfigError(shown, "base", base, "a path or name cannot hold a NUL byte")
    is_path = base.endswith(".toml")
    candidate = (path.parent / base) if is_path else _scenario_path(base)
    if not is_path and base not in shipped_scenarios():
        raise ConfigError(
            shown,
            "base",
            base,
            f"not a shipped scenario ({', '.join(shipped_scenarios())}) nor a .toml path",
        )
    here = str(path.resolve())
    there = str(candidate.resolve())
    seen = (*chain, here)
    if there in seen:
        names = " -> ".join(Path(p).name for p in (*seen, there))
        raise ConfigError(shown, "base", base, f"inheritance cycle ({names}); remove one base")
    if len(seen) > MAX_BASE_DEPTH:
        raise ConfigError(shown, "base", base, f"at most {MAX_BASE_DEPTH} levels of base")
    return _merge(_load_raw(candidate, str(candidate) if is_path else base, seen), data)


def number(file: str, key: str, v: object) -> float:
    """``v`` as a finite float, or a ConfigError naming the file and key."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ConfigError(file, key, v, "must be a number")
    try:
        x = float(v)
    except OverflowError:
        x = math.inf
    if not math.isfinite(x):
        raise ConfigError(file, key, v, "must be a finite number")
    return x


def _integer(file: str, key: str, v: object) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ConfigError(file, key, v, "must be a whole number")
    return int(v)


def _convert(file: str, section: str, name: str, tp: object, v: object) -> object:
    key = f"{section}.{name}"
    if (section, name) in SCHEDULES:
        if v == "" and section == "reference":  # unset (a study's standalone file writes it)
            return ""
        if isinstance(v, bool) or not isinstance(v, str | int | float):
            raise ConfigError(file, key, v, "must be a number or an expression of t in quotes")
        if isinstance(v, int | float):
            v = number(file, key, v)
        try:
            expr.parse(v)
        except expr.ExpressionError as exc:
            raise ConfigError(file, key, v, f"not a valid schedule: {exc}") from None
        return str(v) if isinstance(v, str) else repr(float(v))
    if tp is float:
        return number(file, key, v)
    if tp is int:
        return _integer(file, key, v)
    if tp is str:
        choices = CHOICES.get((section, name))
        if not isinstance(v, str):
            raise ConfigError(
                file,
                key,
                v,
                "must be a string" + (f", one of {', '.join(choices)}" if choices else ""),
            )
        if choices and v not in choices:
            raise ConfigError(file, key, v, f"must be one of {', '.join(choices)}")
        return v
    if tp is Points:
        if not isinstance(v, list) or not all(isinstance(p, list) and len(p) == 2 for p in v):
            raise ConfigError(file, key, v, "must be a list of [x, y] points (m)")
        if len(v) > MAX_WAYPOINTS:
            raise ConfigError(file, key, f"{len(v)} points", f"at most {MAX_WAYPOINTS} points")
        return tuple(
            (number(file, f"{key}[{i}][0]", p[0]), number(file, f"{key}[{i}][1]", p[1]))
            for i, p in enumerate(v)
        )
    if get_origin(tp) is tuple:
        n = len(get_args(tp))
        if not isinstance(v, list) or len(v) != n:
            raise ConfigError(file, key, v, f"must be a list of {n} numbers")
        return tuple(number(file, f"{key}[{i}]", x) for i, x in enumerate(v))
    raise AssertionError(tp)  # pragma: no cover


def _section(file: str, name: str, cls: type, table: object) -> object:
    if not isinstance(table, dict):
        raise ConfigError(file, name, table, "must be a table ([" + name + "])")
    names = [f.name for f in fields(cls)]
    for k in table:
        if k not in names:
            raise ConfigError(
                file, f"{name}.{k}", table[k], f"unknown key; [{name}] takes {', '.join(names)}"
            )
    kwargs = {}
    # an optional number (float | None) is a float when given; absent, the default stands
    resolved = {"float": float, "float | None": float, "int": int, "str": str, "Vec2": Vec2,
                "Vec2 | None": Vec2, "Vec3": Vec3, "Vec5": Vec5, "Vec3 | None": Vec3,
                "Points": Points}  # fmt: skip
    for f in fields(cls):
        if f.name not in table:
            if f.default is not MISSING:
                continue
            raise ConfigError(file, f"{name}.{f.name}", "(missing)", "required key is missing")
        tp = resolved.get(str(f.type), f.type)
        kwargs[f.name] = _convert(file, name, f.name, tp, table[f.name])
    return cls(**kwargs)


def _apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    for item in overrides:
        if "=" not in item:
            raise ConfigError("--set", item, item, "must look like section.key=value")
        key, raw = item.split("=", 1)
        path = key.strip().split(".")
        if len(path) != 2 or path[0] not in SECTIONS:
            raise ConfigError(
                "--set",
                key,
                raw,
                f"key must be section.key with section one of {', '.join(SECTIONS)}",
            )
        try:
            value = _parse_toml(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError as exc:
            if "nested too deeply" in str(exc):
                raise ConfigError("--set", key, raw, "values nested too deeply") from None
            value = raw  # a bare word such as sign or an expression of t
        section = data.setdefault(path[0], {})
        if not isinstance(section, dict):
            raise ConfigError("--set", path[0], section, "must be a table")
        section[path[1]] = value
    return data


#: sections that other commands read from a scenario file (simulate ignores them)
EXTRA_SECTIONS = ("montecarlo",)


def load(config: str | None = None, overrides: list[str] | None = None) -> Scenario:
    """Load a scenario: a shipped name (default ``paper``) or a path to a TOML file.

    ``overrides`` are ``section.key=value`` strings (TOML values); a mistake in one of them
    is reported against ``--set``.
    """
    return load_with_extras(config, overrides)[0]


def load_with_extras(
    config: str | None = None, overrides: list[str] | None = None
) -> tuple[Scenario, dict[str, Any]]:
    """:func:`load`, and the raw tables of :data:`EXTRA_SECTIONS` found in the file."""
    overridden = frozenset(item.split("=", 1)[0].strip() for item in overrides or [])
    try:
        extras: dict[str, Any] = {}
        return _load(config, overrides, overridden, extras), extras
    except ConfigError as exc:
        if exc.key.split("[")[0] in overridden and exc.file != "--set":
            raise ConfigError("--set", exc.key, exc.value, exc.allowed) from None
        raise


def _load(
    config: str | None,
    overrides: list[str] | None,
    overridden: frozenset[str],
    extras: dict[str, Any],
) -> Scenario:
    if config is None or (not config.endswith(".toml") and "/" not in config):
        name = config or "paper"
        if name not in shipped_scenarios():
            raise ConfigError(
                "--config",
                "(scenario)",
                name,
                f"not a shipped scenario ({', '.join(shipped_scenarios())}) nor a .toml path",
            )
        path, shown = _scenario_path(name), f"scenarios/{name}.toml"
    else:
        path, shown = Path(config), config
    data = _load_raw(path, shown)
    data = _apply_overrides(data, list(overrides or []))
    meta = {k: data.pop(k) for k in ("name", "description") if k in data}
    extras.update({k: data.pop(k) for k in EXTRA_SECTIONS if k in data})
    for k in data:
        if k not in SECTIONS:
            raise ConfigError(
                shown,
                k,
                data[k],
                "unknown section; allowed: name, description, base, "
                + ", ".join([*SECTIONS, *EXTRA_SECTIONS]),
            )
    for k in ("name", "description"):
        if k in meta and not isinstance(meta[k], str):
            raise ConfigError(shown, k, meta[k], "must be a string")
    name = str(meta.get("name", path.stem))
    if not NAME_PATTERN.fullmatch(name):
        why = NAME_RULE if "name" in meta else f"{NAME_RULE}; the file name gives it: set name ="
        raise ConfigError(shown, "name", name, why)
    parts = {key: _section(shown, key, cls, data.get(key, {})) for key, cls in SECTIONS.items()}
    scenario = Scenario(
        name=name,
        description=str(meta.get("description", "")),
        source=shown,
        **parts,  # type: ignore[arg-type]
    )
    scenario = resolve_plant(scenario)
    check_ranges(scenario, shown, overridden)
    scenario = resolve(scenario, shown, path.parent)
    check_ranges(scenario, shown, overridden)  # q_ref0, now set from the path
    validate_schedules(scenario)
    return scenario
