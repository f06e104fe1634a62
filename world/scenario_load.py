"""The scenario loader: TOML text (or a built-in's name, or a file) -> a validated Scenario, the
built-in scenarios, overrides, and a scenario written back as TOML.

The loader is generic over dataclass fields and their type hints, so configuration classes
owned by other modules (``agents.core.Gains``, ``agents.faults.FaultsConfig``, ...) can grow
fields without changes here. Every error names the file, the field path and what was
expected: ``"<file>: <field.path>: expected ..., got ..."``; an unknown key is refused with the
closest known key suggested. The dataclasses are world/scenario_model.py, the rules
world/scenario_checks.py. Pure like them (the robot processes import it).
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib.resources
import math
import re
import tomllib
import types
import typing
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Literal

from formation.agents.core import Pose, wrap_angle
from formation.world.scenario_checks import _validate
from formation.world.scenario_model import (
    _DERIVED,
    _RANGES,
    RobotSpec,
    Scenario,
    ScenarioError,
    _Bad,
    _join,
    _PolarPose,
    _show,
)

# ---------------------------------------------------------------------------------------------
# Generic coercion of TOML values (or already-built objects) by type hint.

_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    hints = _HINTS.get(cls)
    if hints is None:
        hints = typing.get_type_hints(cls)
        _HINTS[cls] = hints
    return hints


def _describe(hint: Any) -> str:
    """A human description of what a type hint accepts."""
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if hint is float:
        return "a number"
    if hint is int:
        return "an integer"
    if hint is bool:
        return "a boolean (true or false)"
    if hint is str:
        return "a string"
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_describe(a) for a in args if a is not type(None))
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"an array of {_plural(args[0])}"
        return f"an array of {len(args)} ({', '.join(_describe(a) for a in args)})"
    if origin is dict:
        return f"a table of {_plural(args[1])} by name"
    if dataclasses.is_dataclass(hint):
        return f"a table ({hint.__name__})"
    return str(hint)


def _plural(hint: Any) -> str:
    if dataclasses.is_dataclass(hint):
        return f"tables ({hint.__name__})"
    if typing.get_origin(hint) is tuple:
        return "arrays " + _describe(hint).removeprefix("an array ")
    simple = {float: "numbers", int: "integers", bool: "booleans", str: "strings"}
    return simple.get(hint, _describe(hint))


_Custom = Callable[[Any, str], Any]


def _coerce(hint: Any, value: Any, path: str) -> Any:
    """Check ``value`` against ``hint`` and build it; raises _Bad naming ``path``."""
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        return _coerce_dataclass(hint, value, path)
    if origin is Literal:
        for a in args:
            if type(value) is type(a) and value == a:
                return value
        raise _Bad(path, _describe(hint), _show(value))
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        options = [a for a in args if a is not type(None)]
        if len(options) == 1:
            return _coerce(options[0], value, path)
        for option in options:
            try:
                return _coerce(option, value, path)
            except _Bad:
                continue
        raise _Bad(path, _describe(hint), _show(value))
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise _Bad(path, _describe(hint), _show(value))
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, f"{path}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise _Bad(path, _describe(hint), f"{_show(value)} of length {len(value)}")
        return tuple(
            _coerce(a, v, f"{path}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    if origin is dict:
        if not isinstance(value, Mapping):
            raise _Bad(path, _describe(hint), _show(value))
        out = {}
        for k, v in value.items():
            out[_coerce(args[0], k, path)] = _coerce(args[1], v, _join(path, str(k)))
        return out
    if hint is bool:
        if isinstance(value, bool):
            return value
    elif hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif hint is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            if not math.isfinite(value):
                raise _Bad(path, "a finite number", _show(value))
            return float(value)
    elif hint is str:
        if isinstance(value, str):
            return value
    elif hint is Any:
        return value
    else:
        raise TypeError(f"scenario loader: unsupported type hint {hint!r} at {path}")
    raise _Bad(path, _describe(hint), _show(value))


def _coerce_dataclass(cls: type, value: Any, path: str) -> Any:
    if isinstance(value, cls):
        value = {f.name: getattr(value, f.name) for f in dataclasses.fields(cls) if f.init}
    if not isinstance(value, Mapping):
        raise _Bad(path, _describe(cls), _show(value))
    hints = _hints(cls)
    known = [f.name for f in dataclasses.fields(cls) if f.init and (cls, f.name) not in _DERIVED]
    for key in value:
        if key not in known and (cls, key) not in _DERIVED:
            close = difflib.get_close_matches(str(key), known, n=1, cutoff=0.5)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise _Bad(
                _join(path, str(key)),
                f"a known key of {cls.__name__} ({', '.join(known)}){hint}",
                f"unknown key {key!r}",
            )
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if not f.init or (cls, f.name) in _DERIVED:
            continue
        sub = _join(path, f.name)
        if f.name in value:
            custom = _CUSTOM.get((cls, f.name))
            raw = value[f.name]
            kwargs[f.name] = custom(raw, sub) if custom else _coerce(hints[f.name], raw, sub)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise _Bad(sub, f"{_describe(hints[f.name])} (a required field)", "nothing")
    for name, v in kwargs.items():  # ranges first: precise paths before the class's own checks
        rng = _RANGES.get((cls, name))
        if rng is not None and isinstance(v, int | float) and not rng.ok(v):
            raise _Bad(_join(path, name), rng.describe(), _show(v))
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:  # the class validates itself (e.g. agents.faults)
        raise _Bad(path or "<top>", f"valid {cls.__name__} settings", str(exc)) from None


_PI_ANGLE = re.compile(r"^\s*([-+])?\s*(\d+\.?\d*(?:[eE][-+]?\d+)?|\.\d+)?\s*\*?\s*pi\s*$")


def _angle(value: Any, path: str) -> float:
    """An angle [rad]: a number, or a string "<c>pi" / "<c>*pi" / "pi" meaning c * pi."""
    if isinstance(value, str):
        m = _PI_ANGLE.match(value)
        if m:
            sign = -1.0 if m.group(1) == "-" else 1.0
            return sign * float(m.group(2) or 1.0) * math.pi
        raise _Bad(path, 'an angle: a number [rad] or a string like "0.5pi"', _show(value))
    return _coerce(float, value, path)


_POSE_KEYS = ("x", "y", "yaw")
_POLAR_KEYS = ("rho", "theta", "lam")


def _start(value: Any, path: str) -> Pose:
    """A start pose: {x, y, yaw} in the world frame, or {rho, theta, lam} (formation frame).

    Formation coordinates are turned into the world frame once [formation].origin is known:
    until then the pose carries (rho, theta, lam) in (x, y, yaw) and is marked in _POLAR_STARTS.
    """
    if isinstance(value, Pose):
        return value
    if not isinstance(value, Mapping):
        raise _Bad(path, "a table {x, y, yaw} or {rho, theta, lam}", _show(value))
    keys = set(value)
    if keys & set(_POLAR_KEYS):
        wanted = _POLAR_KEYS
    else:
        wanted = _POSE_KEYS
    for key in value:
        if key not in wanted:
            close = difflib.get_close_matches(str(key), _POSE_KEYS + _POLAR_KEYS, n=1, cutoff=0.5)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise _Bad(
                _join(path, str(key)),
                f"the keys {{x, y, yaw}} or {{rho, theta, lam}}{hint}",
                f"unknown key {key!r}",
            )
    for key in wanted:
        if key not in value:
            raise _Bad(_join(path, key), "a number (a required field)", "nothing")
    if wanted is _POLAR_KEYS:
        rho = _coerce(float, value["rho"], _join(path, "rho"))
        if rho < 0.0:
            raise _Bad(_join(path, "rho"), "a number >= 0", _show(value["rho"]))
        return _PolarPose(
            rho,
            _angle(value["theta"], _join(path, "theta")),
            _angle(value["lam"], _join(path, "lam")),
        )
    return Pose(
        _coerce(float, value["x"], _join(path, "x")),
        _coerce(float, value["y"], _join(path, "y")),
        wrap_angle(_angle(value["yaw"], _join(path, "yaw"))),
    )


_CUSTOM: dict[tuple[type, str], _Custom] = {(RobotSpec, "start"): _start}


# ---------------------------------------------------------------------------------------------
# Public API.


def parse_scenario(text: str, source: str = "<string>") -> Scenario:
    """Parse and validate scenario TOML ``text``; errors name ``source``."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(source, "<toml>", "valid TOML", str(exc)) from None
    try:
        s = _coerce_dataclass(Scenario, raw, "")
        s = _validate(s)
    except _Bad as bad:
        raise ScenarioError(source, bad.path, bad.expected, bad.got) from None
    return dataclasses.replace(s, source=source, text=text)


def _builtin_dir() -> Any:
    return importlib.resources.files("formation.world").joinpath("scenarios")


def builtin_scenarios() -> dict[str, str]:
    """Built-in scenario name -> its one-line description, sorted by name."""
    out: dict[str, str] = {}
    for entry in sorted(_builtin_dir().iterdir(), key=lambda e: e.name):
        if entry.name.endswith(".toml"):
            raw = tomllib.loads(entry.read_text(encoding="utf-8"))
            out[entry.name.removesuffix(".toml")] = str(raw.get("description", ""))
    return out


def builtin_toml(name: str) -> str:
    """The TOML text of built-in scenario ``name``, comments included: a starting point for a
    scenario file of one's own (``load_scenario`` of that file gives the built-in's scenario).
    """
    names = builtin_scenarios()
    if name not in names:
        close = difflib.get_close_matches(name, list(names), n=1, cutoff=0.5)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ScenarioError(
            name, "<name>", f"a built-in scenario (one of {', '.join(names)}){hint}", repr(name)
        )
    return _builtin_dir().joinpath(f"{name}.toml").read_text(encoding="utf-8")


def load_scenario(name_or_path: str) -> Scenario:
    """Load a built-in scenario by name, or a scenario file by path (``*.toml``)."""
    path = Path(name_or_path)
    if name_or_path.endswith(".toml") or path.is_file():
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise ScenarioError(
                name_or_path, "<file>", "a readable scenario file", str(exc)
            ) from None
        except UnicodeDecodeError as exc:  # a binary file: TOML is UTF-8 text
            raise ScenarioError(
                name_or_path,
                "<file>",
                "a UTF-8 text (TOML) file",
                f"{exc.reason} at byte {exc.start}",
            ) from None
        return parse_scenario(text, str(path))
    names = builtin_scenarios()
    if name_or_path not in names:
        close = difflib.get_close_matches(name_or_path, list(names), n=1, cutoff=0.5)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ScenarioError(
            name_or_path,
            "<name>",
            f"a built-in scenario (one of {', '.join(names)}){hint} or a .toml path",
            repr(name_or_path),
        )
    text = _builtin_dir().joinpath(f"{name_or_path}.toml").read_text(encoding="utf-8")
    return parse_scenario(text, f"builtin:{name_or_path}")


def with_overrides(scenario: Scenario, **changes: Any) -> Scenario:
    """``dataclasses.replace`` with re-validation (for command-line flags).

    Values are checked like file values (ints are accepted for floats, lists for tuples, tables
    for dataclasses). ``text`` becomes the TOML of the overridden scenario (see :func:`to_toml`).
    """
    try:
        for key, value in changes.items():
            if (
                key not in {f.name for f in dataclasses.fields(Scenario)}
                or (Scenario, key) in _DERIVED
            ):
                _coerce_dataclass(Scenario, {key: value}, "")  # raises the unknown-key error
        raw = {
            f.name: changes.get(f.name, getattr(scenario, f.name))
            for f in dataclasses.fields(Scenario)
            if (Scenario, f.name) not in _DERIVED
        }
        s = _validate(_coerce_dataclass(Scenario, raw, ""))
    except _Bad as bad:
        raise ScenarioError(scenario.source, bad.path, bad.expected, bad.got) from None
    s = dataclasses.replace(s, source=scenario.source)
    header = f"# {scenario.source} with overrides: {', '.join(sorted(changes))}\n"
    return dataclasses.replace(s, text=header + to_toml(s))


# ---------------------------------------------------------------------------------------------
# TOML output (a loaded scenario written back; loading it gives the same scenario).

_BARE_KEY = re.compile(r"^[A-Za-z0-9_\-]+$")


def _toml_key(key: str) -> str:
    return key if _BARE_KEY.match(key) else _toml_str(key)


def _toml_str(s: str) -> str:
    out = ['"']
    for ch in s:
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return _toml_str(v)
    if isinstance(v, Pose):
        return f"{{ x = {v.x!r}, y = {v.y!r}, yaw = {v.yaw!r} }}"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        items = [f"{_toml_key(str(k))} = {_toml_value(x)}" for k, x in v.items()]
        return "{ " + ", ".join(items) + " }" if items else "{}"
    if dataclasses.is_dataclass(v):
        items = [
            f"{_toml_key(f.name)} = {_toml_value(getattr(v, f.name))}"
            for f in dataclasses.fields(v)
            if getattr(v, f.name) is not None
        ]
        return "{ " + ", ".join(items) + " }" if items else "{}"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def to_toml(s: Scenario) -> str:
    """The scenario as TOML text (tables inline); ``parse_scenario(to_toml(s))`` equals ``s``."""
    lines = []
    for f in dataclasses.fields(Scenario):
        v = getattr(s, f.name)
        if (Scenario, f.name) in _DERIVED or v is None or dataclasses.is_dataclass(v):
            continue
        if isinstance(v, tuple) and v and dataclasses.is_dataclass(v[0]):
            continue
        lines.append(f"{f.name} = {_toml_value(v)}")
    for f in dataclasses.fields(Scenario):
        v = getattr(s, f.name)
        if isinstance(v, tuple) and v and dataclasses.is_dataclass(v[0]):
            for item in v:
                lines.append(f"\n[[{f.name}]]")
                lines.extend(
                    f"{g.name} = {_toml_value(getattr(item, g.name))}" for g in _present(item)
                )
        elif dataclasses.is_dataclass(v):
            lines.append(f"\n[{f.name}]")
            lines.extend(f"{g.name} = {_toml_value(getattr(v, g.name))}" for g in _present(v))
    return "\n".join(lines) + "\n"


def _present(obj: Any) -> list[dataclasses.Field[Any]]:
    return [g for g in dataclasses.fields(obj) if getattr(obj, g.name) is not None]
