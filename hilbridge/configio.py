"""Strict loading of frozen dataclasses from YAML.

Why not a schema library: the rules here are few and specific (unit suffixes in key names, the file
and the dotted key in every message) and pyyaml + dataclasses already carry the types.

Rules:
- every dataclass field without a default is required; a missing key is an error;
- an unknown key is an error; if it differs from a known key only in its unit suffix
  (``period_ms`` for ``period_s``) the message says "wrong unit";
- values are checked against the field's type (float, int, bool, str, tuple[float, ...],
  nested dataclasses, tuples of dataclasses, Literal choices, Optional);
- a dataclass may define ``_validate(self) -> None`` raising ``ValueError`` for value rules
  (negative stiffness, ...); the loader adds the file and key to its message.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

import yaml

from hilbridge.errors import ConfigError

UNIT_SUFFIXES = (
    "s", "ms", "us", "hz", "khz", "rad", "deg", "m", "mm", "kg", "g", "nm", "n", "kg_m2", "rad_per_s",
    "deg_per_s", "nm_per_rad", "nm_per_deg", "nm_s_per_rad", "kg_m", "m_per_s2", "nm_per_s", "bit_per_s",
    "kbit_per_s", "percent", "counts_per_rev", "rad_per_s2", "a", "ma", "nm_per_a",
)


def _stem(key: str) -> str:
    for suffix in sorted(UNIT_SUFFIXES, key=len, reverse=True):
        if key.endswith("_" + suffix):
            return key[: -len(suffix) - 1]
    return key


def read_yaml(path: str | Path) -> dict[str, Any]:
    """Read a YAML mapping; errors name the file."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as err:
        raise ConfigError(f"cannot read config: {err.strerror}", path=str(p)) from err
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ConfigError(f"not valid YAML: {err}", path=str(p)) from err
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError("top level must be a mapping", path=str(p))
    return data


def build(cls: type, data: Any, *, path: str, key: str = "") -> Any:
    """Build dataclass ``cls`` from plain YAML data, strictly (see module docstring)."""
    return _convert(cls, data, path, key)


def _convert(tp: Any, value: Any, path: str, key: str) -> Any:
    origin = get_origin(tp)
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return _build_dataclass(tp, value, path, key)
    if origin in (typing.Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(arg, value, path, key)
            except ConfigError as err:
                errors.append(str(err))
        raise ConfigError(errors[0].split(": ", 2)[-1] if errors else "bad value", path=path, key=key)
    if origin is Literal:
        choices = get_args(tp)
        if value not in choices:
            raise ConfigError(f"must be one of {list(choices)}, got {value!r}", path=path, key=key)
        return value
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"must be a list, got {type(value).__name__}", path=path, key=key)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, path, f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"must be a list of {len(args)} values, got {len(value)}", path=path, key=key)
        return tuple(_convert(a, v, path, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if tp is float:
        if isinstance(value, str):
            # PyYAML (YAML 1.1) reads "1.0e4" as a string; accept plain numeric spellings only.
            try:
                value = float(value.strip())
            except ValueError:
                raise ConfigError(f"must be a number, got {value!r}", path=path, key=key) from None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"must be a number, got {value!r}", path=path, key=key)
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"must be an integer, got {value!r}", path=path, key=key)
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"must be true or false, got {value!r}", path=path, key=key)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"must be a string, got {value!r}", path=path, key=key)
        return value
    raise TypeError(f"configio: unsupported field type {tp!r} at {key}")  # a bug in the schema


def _build_dataclass(cls: type, value: Any, path: str, key: str) -> Any:
    if value is None:
        value = {}
    if not isinstance(value, dict):
        raise ConfigError(f"must be a mapping, got {type(value).__name__}", path=path, key=key or "<top>")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for k in value:
        if k not in fields:
            sub = f"{key}.{k}" if key else str(k)
            same_stem = [f for f in fields if _stem(f) == _stem(str(k)) and f != k]
            if same_stem:
                raise ConfigError(
                    f"wrong unit: this key is '{same_stem[0]}' (the unit is part of the name)", path=path, key=sub
                )
            raise ConfigError(f"unknown key; known keys here: {sorted(fields)}", path=path, key=sub)
    kwargs = {}
    for name, f in fields.items():
        sub = f"{key}.{name}" if key else name
        if name in value:
            kwargs[name] = _convert(hints[name], value[name], path, sub)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError("missing required key", path=path, key=sub)
    obj = cls(**kwargs)
    validate = getattr(obj, "_validate", None)
    if validate is not None:
        try:
            validate()
        except ConfigError:
            raise
        except ValueError as err:
            # the message starts with the offending field name: "stiffness_nm_per_rad must be > 0"
            msg = str(err)
            field = msg.split(" ", 1)[0]
            sub = f"{key}.{field}" if field in fields else (key or "<top>")
            raise ConfigError(msg, path=path, key=sub) from err
    return obj
