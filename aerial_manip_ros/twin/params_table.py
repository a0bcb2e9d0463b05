"""``python -m aerial_manip_ros.twin.params_table``: every parameter as Markdown tables.

Two parts: the scenario parameters (the keys of a scenario YAML, one table per top-level
section) and the ROS parameters of each node (one table per node, named as the node declares
them: see :mod:`aerial_manip_ros.nodes.ros_params`). Both are generated from the declarations
(:func:`aerial_manip_ros.core.params.iter_params` and the node configuration dataclasses), so
doc/parameters.md cannot drift from the code; a test checks it is current.

The node tables import the node modules, hence rclpy; the scenario tables need neither.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib
import inspect
import sys
import typing
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from ..core.params import (
    ParamSpec,
    _is_section,
    _strip_optional,
    constraints,
    iter_params,
    to_dict,
)
from .scenario import CaseConfig

NODES = {  # node name -> (module under aerial_manip_ros.nodes, configuration dataclass)
    "mocap": ("mocap_node", "MocapNodeConfig"),
    "reference": ("reference_node", "ReferenceNodeConfig"),
    "uav_controller": ("uav_controller_node", "UavControllerNodeConfig"),
    "arm_controller": ("arm_controller_node", "ArmControllerNodeConfig"),
    "twin": ("twin_node", "TwinNodeConfig"),
}
"""The nodes, in the order of their tables."""

ENTRY = "<name>"
"""Stands for an entry's name in the parameters of a list of sections."""

_NAMES = "names"  # as in ros_params
_SPEC = "aerial_manip_ros.param"
_ROS_TYPES = {bool: "bool", int: "integer", float: "double", str: "string"}


def _fmt(value) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"  # as in YAML
    value = to_dict(value)
    if isinstance(value, list):
        if value and isinstance(value[0], dict):
            return f"{len(value)} entries"
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _range(spec) -> str:
    return "; ".join(constraints(spec))


def _cell(text: str) -> str:
    """A table cell: a '|' in the text (|x| for a norm) would end it."""
    return text.replace("|", "\\|")


def _row(*cells: str) -> str:
    return "| " + " | ".join(_cell(c) for c in cells) + " |"


def scenario_markdown() -> list[str]:
    """Every parameter of a scenario case, one table per top-level section."""
    lines = ["## Scenario parameters", "",
             "Keys are dotted paths in a scenario YAML (see `config/scenarios/`)."]
    section = None
    for row in iter_params(CaseConfig):
        top = row.name.split(".")[0]
        if top != section:
            section = top
            lines += ["", f"### `{top}`", "",
                      "| key | type | default | units | range | description |",
                      "|---|---|---|---|---|---|"]
        default = "(required)" if row.required else _fmt(row.default)
        lines.append(_row(f"`{row.name}`", row.type_name, default, row.spec.units,
                          _range(row.spec), row.spec.description))
    return lines


# -- ROS parameters of the nodes ---------------------------------------------------------------


@dataclass(frozen=True)
class RosParamRow:
    """One ROS parameter of a node, as ``ros2 param describe`` shows it."""

    name: str  # dotted; ENTRY in place of an entry's name
    ros_type: str  # bool, integer, double, string, or one of these with [] (an array)
    default: str  # formatted
    spec: ParamSpec
    read_only: bool
    optional: bool  # ``X | None``: "" (strings) or [] (arrays) means none


def config_class(node: str) -> type:
    module, cls = NODES[node]
    return getattr(importlib.import_module(f"aerial_manip_ros.nodes.{module}"), cls)


def live_prefixes(node: str) -> tuple[str, ...]:
    """The ``live=`` prefixes the node gives its ParamBinding (read from the node's source: the
    node passes them in its constructor)."""
    module_name, cls = NODES[node]
    module = importlib.import_module(f"aerial_manip_ros.nodes.{module_name}")
    tree = ast.parse(inspect.getsource(module))
    found = []
    for call in ast.walk(tree):
        if isinstance(call, ast.Call) and getattr(call.func, "id", None) == "ParamBinding" \
                and len(call.args) >= 2 and getattr(call.args[1], "id", None) == cls:
            live = [k.value for k in call.keywords if k.arg == "live"]
            found.append(tuple(ast.literal_eval(live[0])) if live else ())
    if len(found) != 1:
        raise RuntimeError(f"{module.__name__}: expected one ParamBinding(self, {cls}, ...) "
                           f"call, found {len(found)}")
    return found[0]


def _ros_type(tp: Any) -> str:
    if typing.get_origin(tp) is tuple:
        return _ROS_TYPES[typing.get_args(tp)[0]] + "[]"
    return _ROS_TYPES[tp]


def _value(value: Any, tp: Any) -> str:
    """A default as the ROS parameter holds it (None as "" or [])."""
    if value is dataclasses.MISSING:
        return "(required)"
    if value is None:
        return "[]" if typing.get_origin(tp) is tuple else '""'
    if value == "":
        return '""'
    return _fmt(value)


def _entry_names(entries: tuple, field: str) -> list[str]:
    """As ros_params names the default entries: their ``name``, else ``<field><i>``."""
    names = []
    for i, entry in enumerate(entries):
        name = getattr(entry, "name", None)
        names.append(name if isinstance(name, str) and name else f"{field}{i}")
    return names


def _entry_default(f: dataclasses.Field, tp: Any, names: list[str], values: list[Any]) -> str:
    """An entry field's default: per default entry where they differ from the field's own."""
    own = _value(f.default, tp)
    shown = [_value(v, tp) for v in values]
    if not shown or all(s == own for s in shown):
        return own
    if len(set(shown)) == 1 and f.default is dataclasses.MISSING:
        per_entry = f"{shown[0]} ({', '.join(names)})"
    else:
        per_entry = ", ".join(f"{n}: {s}" for n, s in zip(names, shown, strict=True))
    return f"{per_entry}; other entries: {own}"


def iter_ros_params(cls: type, live: tuple[str, ...] = ()) -> Iterator[RosParamRow]:
    """The ROS parameters that ``ParamBinding(node, cls, live=live)`` declares, in order."""

    def is_live(name: str, spec: ParamSpec) -> bool:
        return not spec.read_only and any(name == p or name.startswith(p + ".") for p in live)

    def walk(cls: type, defaults: Any, prefix: str) -> Iterator[RosParamRow]:
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            name = f"{prefix}.{f.name}" if prefix else f.name
            tp, optional = _strip_optional(hints[f.name])
            default = getattr(defaults, f.name)
            if _is_section(tp):
                yield from walk(tp, default, name)
                continue
            spec = f.metadata.get(_SPEC)
            if spec is None:
                continue
            if typing.get_origin(tp) is tuple and _is_section(typing.get_args(tp)[0]):
                entries = default if default is not dataclasses.MISSING else ()
                names = _entry_names(entries, f.name)
                yield RosParamRow(f"{name}.{_NAMES}", "string[]", _fmt(names),
                                  dataclasses.replace(spec, length=None), True, False)
                yield from walk_entry(typing.get_args(tp)[0], names, list(entries),
                                      f"{name}.{ENTRY}")
                continue
            yield RosParamRow(name, _ros_type(tp), _value(default, tp), spec,
                              not is_live(name, spec), optional)

    def walk_entry(cls: type, names: list[str], entries: list[Any], prefix: str
                   ) -> Iterator[RosParamRow]:
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if f.name == "name":  # an entry's name is its key
                continue
            name = f"{prefix}.{f.name}"
            tp, optional = _strip_optional(hints[f.name])
            values = [getattr(e, f.name) for e in entries]
            if _is_section(tp):
                yield from walk_entry(tp, names, values, name)
                continue
            spec = f.metadata.get(_SPEC)
            if spec is None:
                continue
            yield RosParamRow(name, _ros_type(tp), _entry_default(f, tp, names, values), spec,
                              not is_live(name, spec), optional)

    yield from walk(cls, cls(), "")


def node_params(node: str) -> list[RosParamRow]:
    """The ROS parameters of ``node``."""
    return list(iter_ros_params(config_class(node), live_prefixes(node)))


def _ros_range(row: RosParamRow) -> str:
    text = _range(row.spec)
    if row.optional:
        none = "[] for none" if row.ros_type.endswith("[]") else '"" for none'
        text = "; ".join(p for p in (text, none) if p)
    return text


def nodes_markdown() -> list[str]:
    """One table per node: its ROS parameters."""
    lines = [
        "## ROS node parameters", "",
        "Each node's parameters, as `ros2 param list` and `ros2 param describe` show them. Set",
        "them in a ROS parameter file under `/**/<node>: ros__parameters:` (`config/twin.yaml`,",
        "`config/rig.yaml`): a nested mapping flattens to the dotted name. A list of entries is",
        "`<field>.names` (the entries, in order) plus one mapping per entry, its parameters",
        f"`<field>.{ENTRY}.<subfield>`. A node refuses to start on a parameter it does not",
        "declare, a value of the wrong type (`1` for a double: write `1.0`) or out of range.",
        "Read-only parameters apply at start-up; the others can change at run time",
        "(`ros2 param set`), checked against the whole configuration first.",
    ]
    from ..nodes.common import ProcessConfig

    lines += ["", "### every node", "",
              "Declared on each node process by `run_node` (the recorder and the player too).",
              *_table(iter_ros_params(ProcessConfig))]
    for node in NODES:
        lines += ["", f"### `{node}`", *_table(node_params(node))]
    return lines


def _table(rows) -> list[str]:
    lines = ["", "| parameter | type | default | units | range | read-only | description |",
             "|---|---|---|---|---|---|---|"]
    for row in rows:
        lines.append(_row(f"`{row.name}`", row.ros_type, row.default, row.spec.units,
                          _ros_range(row), "yes" if row.read_only else "no",
                          row.spec.description))
    return lines


def markdown() -> str:
    """The whole of doc/parameters.md."""
    lines = ["# Parameters", "",
             "Generated by `python -m aerial_manip_ros.twin.params_table`; do not edit by hand.",
             "", *scenario_markdown(), "", *nodes_markdown()]
    return "\n".join(lines) + "\n"


def main() -> int:
    sys.stdout.write(markdown())
    return 0


if __name__ == "__main__":
    sys.exit(main())
