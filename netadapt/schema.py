"""Typed loading of plain dicts into frozen dataclasses, with errors that name the key path.

The config tree is a set of frozen dataclasses; this module turns the dict that `yaml.safe_load` gives into
them, once, at the edge. Supported field types: bool, int, float, str, Literal[...], tuples of those
(fixed length or `tuple[X, ...]`), `X | None`, and nested dataclasses. Range limits come from field metadata:
`field(default=..., metadata={"min": 0, "max": 1, "min_exclusive": True})`.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any, Literal, Union

from netadapt.errors import ConfigError

__all__ = ["from_dict", "to_dict", "describe_type"]


def _is_optional(tp: Any) -> tuple[bool, Any]:
    origin = typing.get_origin(tp)
    if origin in (Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(tp)) == 2:
            return True, args[0]
    return False, tp


def describe_type(tp: Any) -> str:
    """A short human name for a field type, used in error messages."""
    optional, inner = _is_optional(tp)
    if optional:
        return f"{describe_type(inner)} or null"
    origin = typing.get_origin(inner)
    if origin in (Union, types.UnionType):
        return " or ".join(describe_type(a) for a in typing.get_args(inner) if a is not type(None))
    if origin is Literal:
        return "one of " + ", ".join(str(a) for a in typing.get_args(inner))
    if origin is tuple:
        args = typing.get_args(inner)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {describe_type(args[0])}"
        return f"a list of {len(args)} values ({', '.join(describe_type(a) for a in args)})"
    if dataclasses.is_dataclass(inner):
        return "a mapping"
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string"}.get(
        inner, getattr(inner, "__name__", str(inner))
    )


def _convert(value: Any, tp: Any, path: str) -> Any:
    optional, inner = _is_optional(tp)
    if value is None:
        if optional:
            return None
        raise ConfigError(f"{path}: must be {describe_type(tp)}, got null")
    origin = typing.get_origin(inner)
    if origin in (Union, types.UnionType):
        for option in typing.get_args(inner):
            if option is type(None):
                continue
            try:
                return _convert(value, option, path)
            except ConfigError:
                continue
        raise ConfigError(f"{path}: must be {describe_type(tp)}, got {value!r}")
    if dataclasses.is_dataclass(inner):
        if not isinstance(value, dict):
            raise ConfigError(f"{path}: must be a mapping of keys, got {value!r}")
        return from_dict(inner, value, path)
    if origin is Literal:
        allowed = typing.get_args(inner)
        if value not in allowed or isinstance(value, bool) != any(isinstance(a, bool) for a in allowed):
            raise ConfigError(
                f"{path}: unknown value {value!r} (allowed: {', '.join(str(a) for a in allowed)})"
            )
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{path}: must be {describe_type(inner)}, got {value!r}")
        args = typing.get_args(inner)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{path}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{path}: must be {describe_type(inner)}, got {len(value)} values")
        return tuple(_convert(v, a, f"{path}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if inner is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: must be true or false, got {value!r}")
        return value
    if inner is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}: must be an integer, got {value!r}")
        return value
    if inner is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{path}: must be a number, got {value!r}")
        return float(value)
    if inner is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: must be a string, got {value!r}")
        return value
    if inner is Any:
        return value
    raise TypeError(f"unsupported config field type {inner!r} at {path}")


def _check_range(value: Any, meta: typing.Mapping[str, Any], path: str) -> None:
    if value is None or isinstance(value, (tuple, bool)) or not isinstance(value, (int, float)):
        return
    lo, hi = meta.get("min"), meta.get("max")
    if lo is not None:
        if meta.get("min_exclusive") and not value > lo:
            raise ConfigError(f"{path}: must be greater than {lo}, got {value}")
        if not meta.get("min_exclusive") and not value >= lo:
            raise ConfigError(f"{path}: must be at least {lo}, got {value}")
    if hi is not None and not value <= hi:
        raise ConfigError(f"{path}: must be at most {hi}, got {value}")


def from_dict(cls: type, data: dict, path: str = "") -> Any:
    """Build dataclass `cls` from `data`; unknown keys, wrong types and out-of-range values raise ConfigError."""
    if not isinstance(data, dict):
        raise ConfigError(f"{path or 'config'}: must be a mapping of keys, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    prefix = f"{path}." if path else ""
    unknown = [k for k in data if k not in fields]
    if unknown:
        key = unknown[0]
        raise ConfigError(
            f"{prefix}{key}: unknown key (allowed under {path or 'the top level'}: {', '.join(fields)})"
        )
    kwargs = {}
    for name, f in fields.items():
        key_path = f"{prefix}{name}"
        if name in data:
            raw = data[name]
            if isinstance(raw, dict) and dataclasses.is_dataclass(hints[name]) \
                    and f.default_factory is not dataclasses.MISSING:
                # A partly given section starts from the field's own defaults, not the section type's.
                raw = {**to_dict(f.default_factory()), **raw}
            value = _convert(raw, hints[name], key_path)
            _check_range(value, f.metadata, key_path)
            if isinstance(value, tuple):
                for i, v in enumerate(value):
                    _check_range(v, f.metadata, f"{key_path}[{i}]")
            kwargs[name] = value
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"{key_path}: required key is missing ({describe_type(hints[name])})")
    try:
        return cls(**kwargs)
    except ConfigError as err:
        if path and not str(err).startswith(prefix):
            raise ConfigError(f"{prefix}{err}") from None
        raise


def to_dict(obj: Any) -> Any:
    """The plain-dict (YAML-ready) form of a dataclass tree: tuples become lists."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        out = {}
        for f in dataclasses.fields(obj):
            if f.metadata.get("flatten"):
                out.update(to_dict(getattr(obj, f.name)) or {})
            else:
                out[f.name] = to_dict(getattr(obj, f.name))
        return out
    if isinstance(obj, (tuple, list)):
        return [to_dict(v) for v in obj]
    return obj
