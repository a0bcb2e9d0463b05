"""Parameters declared once: type, default, units, range and description on a dataclass field.

A configuration section is a frozen dataclass whose fields are made with :func:`param` (or are
nested sections). :func:`load` turns a YAML mapping into that dataclass, refusing unknown keys,
wrong types, wrong lengths, non-finite numbers and out-of-range values with a
:class:`~aerial_manip_ros.core.errors.ConfigError` that names the dotted key. :func:`iter_params`
walks the same declarations, so documentation tables (and ROS parameter descriptors) come from
the one place where a parameter is declared.

Supported field types: ``float``, ``int``, ``bool``, ``str``, ``tuple[float, ...]`` (a vector;
``length`` fixes its size), a nested section, ``tuple[Section, ...]`` (a list of sections),
``tuple[A | B | ..., ...]`` (a list of tagged sections: each of ``A``, ``B``, … declares a ``type``
field whose default is its tag, and an entry's ``type`` key picks its section), and ``X | None``
of any of these (YAML ``null`` or an absent key with default ``None``).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

from .errors import ConfigError

_META = "aerial_manip_ros.param"


@dataclass(frozen=True)
class ParamSpec:
    """What a parameter is: its units, bounds and meaning."""

    units: str
    description: str
    min: float | None = None  # inclusive lower bound, per element for vectors
    max: float | None = None  # inclusive upper bound
    positive: bool = False  # strictly > 0
    length: int | None = None  # fixed vector length
    choices: tuple[str, ...] | None = None
    read_only: bool = False  # may not change at run time (ROS parameter descriptor)


def constraints(spec: ParamSpec) -> list[str]:
    """The declared constraints of a parameter in words (for tables and ROS descriptors)."""
    parts = []
    if spec.positive:
        parts.append("> 0")
    if spec.min is not None:
        parts.append(f"≥ {spec.min:g}")
    if spec.max is not None:
        parts.append(f"≤ {spec.max:g}")
    if spec.length is not None:
        parts.append(f"{spec.length} elements")
    if spec.choices:
        parts.append("one of " + ", ".join(spec.choices))
    return parts


def param(default: Any = dataclasses.MISSING, *, units: str = "", description: str,
          min: float | None = None, max: float | None = None, positive: bool = False,
          length: int | None = None, choices: tuple[str, ...] | None = None,
          read_only: bool = False) -> Any:
    """Declare a parameter field of a configuration section."""
    spec = ParamSpec(units=units, description=description, min=min, max=max, positive=positive,
                     length=length, choices=choices, read_only=read_only)
    return dataclasses.field(default=default, metadata={_META: spec})


def section(cls: type, description: str = "") -> Any:
    """Declare a nested section field whose default is the section's own defaults."""
    return dataclasses.field(default_factory=cls, metadata={_META + ".section": description})


def _strip_optional(tp: Any) -> tuple[Any, bool]:
    args = typing.get_args(tp)
    if typing.get_origin(tp) in (typing.Union, types.UnionType) and type(None) in args:
        rest = [a for a in args if a is not type(None)]
        return rest[0], True
    return tp, False


def _is_section(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def tagged_sections(tp: Any) -> dict[str, type]:
    """The sections of a union of tagged sections by tag (the default of their ``type`` field);
    empty when ``tp`` is not such a union."""
    args = typing.get_args(tp)
    if typing.get_origin(tp) not in (typing.Union, types.UnionType) or \
            not all(_is_section(a) for a in args):
        return {}
    tags = {}
    for cls in args:
        tag = {f.name: f.default for f in dataclasses.fields(cls)}.get("type")
        if not isinstance(tag, str):
            raise TypeError(f"{cls.__name__} needs a field 'type' whose default is its tag")
        tags[tag] = cls
    return tags


def _load_tagged(key: str, value: Any, members: dict[str, type]) -> Any:
    if not isinstance(value, Mapping):
        raise ConfigError(key, value, f"expected a mapping with a type, one of {list(members)}")
    if "type" not in value:
        raise ConfigError(f"{key}.type", None,
                          f"required key is missing; expected one of {list(members)}")
    tag = value["type"]
    if not isinstance(tag, str) or tag not in members:
        raise ConfigError(f"{key}.type", tag, f"must be one of {list(members)}")
    return load(members[tag], value, key)


def _check_number(key: str, value: Any, spec: ParamSpec | None, integer: bool) -> float | int:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(key, value, "expected an integer" if integer else "expected a number")
    if integer and not isinstance(value, int):
        raise ConfigError(key, value, "expected an integer")
    if not math.isfinite(value):
        raise ConfigError(key, value, "must be finite")
    if spec is not None:
        if spec.positive and value <= 0:
            raise ConfigError(key, value, "must be > 0")
        if spec.min is not None and value < spec.min:
            raise ConfigError(key, value, f"must be >= {spec.min}")
        if spec.max is not None and value > spec.max:
            raise ConfigError(key, value, f"must be <= {spec.max}")
    return value if integer else float(value)


def _convert(key: str, value: Any, tp: Any, spec: ParamSpec | None) -> Any:
    inner, optional = _strip_optional(tp)
    if value is None:
        if optional:
            return None
        raise ConfigError(key, value, "must not be null")
    tp = inner
    if _is_section(tp):
        return load(tp, value, key)
    members = tagged_sections(tp)
    if members:
        return _load_tagged(key, value, members)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(key, value, "expected true or false")
        return value
    if tp is int or tp is float:
        return _check_number(key, value, spec, integer=tp is int)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(key, value, "expected a string")
        if spec is not None and spec.choices is not None and value not in spec.choices:
            raise ConfigError(key, value, f"must be one of {list(spec.choices)}")
        return value
    if typing.get_origin(tp) is tuple:
        (elem, *_rest) = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(key, value, "expected a list")
        if spec is not None and spec.length is not None and len(value) != spec.length:
            raise ConfigError(key, value, f"expected {spec.length} elements, got {len(value)}")
        return tuple(_convert(f"{key}[{i}]", v, elem, spec) for i, v in enumerate(value))
    raise TypeError(f"unsupported parameter type {tp!r} for {key}")


def load(cls: type, data: Any, path: str) -> Any:
    """Build the section ``cls`` from a YAML mapping; ``path`` is the key prefix in errors."""
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError(path, data, "expected a mapping")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields), key=str)
    if unknown:
        key = f"{path}.{unknown[0]}" if path else str(unknown[0])
        raise ConfigError(key, data[unknown[0]],
                          f"unknown key; expected one of {sorted(fields)}")
    kwargs = {}
    for name, f in fields.items():
        key = f"{path}.{name}" if path else name
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(key, None, "required key is missing")
            continue
        kwargs[name] = _convert(key, data[name], hints[name], f.metadata.get(_META))
    try:
        return cls(**kwargs)
    except ConfigError as err:
        if path and not err.key.startswith((f"{path}.", f"{path}[")):
            raise ConfigError(f"{path}.{err.key}", err.value, err.reason) from None
        raise


def require(condition: bool, key: str, value: Any, reason: str) -> None:
    """Raise ConfigError(key, value, reason) unless ``condition``; for cross-field checks."""
    if not condition:
        raise ConfigError(key, value, reason)


def require_bounds(bounds_key: str, bounds: tuple[float, ...], value_key: str,
                   values: float | tuple[float, ...]) -> None:
    """``bounds`` = (lower, upper) is an interval and ``values`` (a number or each element of a
    vector, e.g. an initial estimate) lies in it."""
    lo, hi = bounds
    require(lo < hi, bounds_key, bounds, "lower bound must be below the upper bound")
    items = values if isinstance(values, tuple) else (values,)
    for i, v in enumerate(items):
        key = f"{value_key}[{i}]" if isinstance(values, tuple) else value_key
        require(lo <= v <= hi, key, v, f"must lie within {bounds_key} [{lo}, {hi}]")


@dataclass(frozen=True)
class ParamRow:
    """One declared parameter, flattened: for tables and ROS descriptors."""

    name: str
    type_name: str
    default: Any  # dataclasses.MISSING when the parameter is required
    spec: ParamSpec

    @property
    def required(self) -> bool:
        return self.default is dataclasses.MISSING


def iter_params(cls: type, prefix: str = "") -> Iterator[ParamRow]:
    """Every declared parameter of ``cls``, with dotted names, in order; the fields of the
    entries of a list of sections follow the list as ``name[].field`` (``name[type=tag].field``
    for each section of a list of tagged sections)."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        name = f"{prefix}.{f.name}" if prefix else f.name
        tp, _ = _strip_optional(hints[f.name])
        if _is_section(tp):
            yield from iter_params(tp, name)
            continue
        spec = f.metadata.get(_META)
        if spec is None:
            continue
        default = f.default  # dataclasses.MISSING for a required parameter
        yield ParamRow(name=name, type_name=_type_name(tp), default=default, spec=spec)
        if typing.get_origin(tp) is tuple:
            elem = typing.get_args(tp)[0]
            if _is_section(elem):
                yield from iter_params(elem, f"{name}[]")
            for tag, member in tagged_sections(elem).items():
                yield from iter_params(member, f"{name}[type={tag}]")


def _type_name(tp: Any) -> str:
    if typing.get_origin(tp) is tuple:
        (elem, *_rest) = typing.get_args(tp)
        members = tagged_sections(elem)
        return f"list[{' | '.join(members) if members else _type_name(elem)}]"
    return tp.__name__


def to_dict(obj: Any) -> Any:
    """A section as plain YAML-able data (tuples become lists)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple):
        return [to_dict(v) for v in obj]
    return obj


def merge(base: Mapping, override: Mapping) -> dict:
    """Deep-merge two YAML mappings; lists and scalars in ``override`` replace those in ``base``."""
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out
