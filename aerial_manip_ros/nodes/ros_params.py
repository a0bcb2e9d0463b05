"""ROS parameters from the core's declarations: descriptors, start-up validation, live changes.

A node's configuration is one section dataclass (see :mod:`aerial_manip_ros.core.params`).
:class:`ParamBinding` declares each of its parameters on the node with the declared type,
default, units, description, range and read-only flag, reads the values the node was started
with (``--ros-args --params-file``) into a typed, validated instance, and validates every later
change (``ros2 param set``) against the whole section before accepting it.

Naming: nested sections become dotted names (``controller.k1``), as a nested YAML mapping under
``ros__parameters`` flattens to. A list of sections (e.g. obstacles, servos) uses the map idiom
of ROS 2 parameter files, since parameters cannot hold lists of mappings::

    obstacles:
      names: [post]                       # the entries, in order (read-only)
      post: {center_m: [0.5, 0.0, 1.5], activation_distance_m: 0.9, safety_distance_m: 0.6}

An entry section with a ``name`` field takes it from its key. In ``X | None`` parameters ``""``
(strings) or ``[]`` (lists) means None.

Start-up refuses, with a :class:`~aerial_manip_ros.core.errors.ConfigError` that names the
parameter: values of the wrong type, values the section rejects, required parameters that are
missing, and parameters in the file that the node does not declare (a typo must not pass as a
default silently).

Changes at run time are all or nothing. rclpy's ``set_parameters`` service sets the parameters
of one request one by one, each checked alone: a request of two values that are only valid
together (``controller.mass_bounds_kg`` and ``controller.m_hat0_kg``) would apply the one whose
check passes first and refuse the other — half a change. A node with a binding answers both
``set_parameters`` and ``set_parameters_atomically`` by checking every value of the request
together (declared, not read-only, of the declared type, then the whole section with all of
them) and applying all of them or none; every result of a refused request carries the reason,
which names the parameter. (``Node.set_parameters`` called in-process keeps rclpy's one-by-one
semantics.)
"""

from __future__ import annotations

import dataclasses
import math
import typing
import weakref
from collections.abc import Callable, Iterable
from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rcl_interfaces.srv import SetParameters, SetParametersAtomically
from rclpy.exceptions import ParameterNotDeclaredException, ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter

from ..core.errors import ConfigError
from ..core.params import ParamSpec, _is_section, _strip_optional, constraints, load
from .common import PROCESS_PARAMETERS

_NAMES = "names"
# parameters every rclpy node declares itself
_BUILTIN = {"use_sim_time", "start_type_description_service", "qos_overrides"}


@dataclasses.dataclass(frozen=True)
class _Leaf:
    name: str  # ROS parameter name
    path: tuple[str | int, ...]  # where its value goes in the nested mapping
    ros_type: Parameter.Type
    default: Any  # dataclasses.MISSING when required
    spec: ParamSpec
    optional: bool  # ``X | None``: "" means None for strings
    live: bool  # may change at run time


def _ros_type(tp: Any, key: str) -> Parameter.Type:
    if tp is bool:
        return Parameter.Type.BOOL
    if tp is int:
        return Parameter.Type.INTEGER
    if tp is float:
        return Parameter.Type.DOUBLE
    if tp is str:
        return Parameter.Type.STRING
    if typing.get_origin(tp) is tuple:
        elem = typing.get_args(tp)[0]
        arrays = {float: Parameter.Type.DOUBLE_ARRAY, int: Parameter.Type.INTEGER_ARRAY,
                  str: Parameter.Type.STRING_ARRAY, bool: Parameter.Type.BOOL_ARRAY}
        if elem in arrays:
            return arrays[elem]
    raise TypeError(f"{key}: no ROS parameter type for {tp!r}")


def _entry_names(entries: tuple, field: str) -> list[str]:
    names = []
    for i, entry in enumerate(entries):
        name = getattr(entry, "name", None)
        names.append(name if isinstance(name, str) and name else f"{field}{i}")
    return names


def _descriptor(leaf: _Leaf) -> ParameterDescriptor:
    spec = leaf.spec
    text = spec.description + (f" [{spec.units}]" if spec.units else "")
    words = constraints(spec) + (['"" or [] for none'] if leaf.optional else [])
    descriptor = ParameterDescriptor(
        name=leaf.name, type=leaf.ros_type.value, description=text,
        additional_constraints="; ".join(words), read_only=not leaf.live)
    if spec.min is not None and spec.max is not None:
        if leaf.ros_type == Parameter.Type.DOUBLE:
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=float(spec.min), to_value=float(spec.max), step=0.0)]
        elif leaf.ros_type == Parameter.Type.INTEGER:
            descriptor.integer_range = [IntegerRange(
                from_value=int(math.ceil(spec.min)), to_value=int(math.floor(spec.max)), step=1)]
    return descriptor


def _to_ros(value: Any, leaf: _Leaf) -> Any:
    if value is None:  # "" or [] stand for None
        return "" if leaf.ros_type == Parameter.Type.STRING else []
    if isinstance(value, tuple):
        return list(value)
    return value


def _from_ros(value: Any, leaf: _Leaf) -> Any:
    if leaf.optional and (value is None or len(value) == 0):
        return None
    if value is None and leaf.ros_type.name.endswith("_ARRAY"):
        return []  # an empty YAML list arrives untyped
    if hasattr(value, "tolist"):  # array.array for numeric arrays
        return value.tolist()
    return list(value) if isinstance(value, tuple) else value


def _set_in(tree: dict, path: tuple, value: Any) -> None:
    node: Any = tree
    for key, nxt in zip(path[:-1], path[1:], strict=True):
        if isinstance(key, int):
            while len(node) <= key:
                node.append({})
            node = node[key]
        else:
            node = node.setdefault(key, [] if isinstance(nxt, int) else {})
    last = path[-1]
    if isinstance(last, int):
        while len(node) <= last:
            node.append({})
        node[last] = value
    else:
        node[last] = value


class ParamBinding:
    """The parameters of section ``cls`` on ``node``; ``config`` is the validated instance.

    Parameters under the dotted prefixes in ``live`` may change at run time (unless declared
    read-only); all others are read-only, because the node applies them only at start-up.
    ``on_change(config)`` is called with the new section after a change has been accepted
    (and may refuse it by raising ConfigError).
    """

    def __init__(self, node: Node, cls: type, *, live: Iterable[str] = (),
                 on_change: Callable[[Any], None] | None = None, prefix: str = "") -> None:
        self._node = node
        self._cls = cls
        self._live = tuple(live)
        self._on_change = on_change
        self._prefix = prefix
        self._leaves: dict[str, _Leaf] = {}
        self._entry_lists: dict[str, list[str]] = {}  # list field name -> entry names
        self._values: dict[str, Any] = {}
        self._declare(cls, cls(), prefix, ())
        self.config = self._build(self._values)
        node.add_on_set_parameters_callback(self._on_set)
        _bindings_of(node).add(self)

    # -- declaration ---------------------------------------------------------------------------

    def _is_live(self, name: str, spec: ParamSpec) -> bool:
        return not spec.read_only and any(name == p or name.startswith(p + ".")
                                          for p in self._live)

    def _declare(self, cls: type, defaults: Any, prefix: str, path: tuple) -> None:
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            name = f"{prefix}.{f.name}" if prefix else f.name
            tp, optional = _strip_optional(hints[f.name])
            default = getattr(defaults, f.name) if defaults is not None else f.default
            if _is_section(tp):
                self._declare(tp, default, name, path + (f.name,))
                continue
            spec = f.metadata.get("aerial_manip_ros.param")
            if spec is None:
                continue
            if typing.get_origin(tp) is tuple and _is_section(typing.get_args(tp)[0]):
                self._declare_list(typing.get_args(tp)[0], default, spec, name, path + (f.name,))
                continue
            self._declare_leaf(_Leaf(name, path + (f.name,), _ros_type(tp, name), default, spec,
                                     optional, self._is_live(name, spec)))

    def _declare_list(self, entry_cls: type, default: Any, spec: ParamSpec, name: str,
                      path: tuple) -> None:
        defaults = default if default is not dataclasses.MISSING else ()
        names_leaf = _Leaf(f"{name}.{_NAMES}", (), Parameter.Type.STRING_ARRAY,
                           tuple(_entry_names(defaults, path[-1])),
                           dataclasses.replace(spec, read_only=True, length=None), False, False)
        names = self._declare_leaf(names_leaf, store=False) or []
        if len(set(names)) != len(names) or _NAMES in names or any(
                not n or "." in n for n in names):
            raise ConfigError(names_leaf.name, names, "entry names must be unique, non-empty, "
                                                      f"without '.', and not {_NAMES!r}")
        self._entry_lists[name] = list(names)
        by_name = dict(zip(_entry_names(defaults, path[-1]), defaults, strict=True))
        fields = {f.name for f in dataclasses.fields(entry_cls)}
        for i, entry in enumerate(names):
            entry_path = path + (i,)
            if "name" in fields:
                self._values[f"{name}.{entry}.name"] = entry
                self._leaves[f"{name}.{entry}.name"] = _Leaf(
                    f"{name}.{entry}.name", entry_path + ("name",), Parameter.Type.STRING,
                    entry, ParamSpec("", "entry name"), False, False)
            self._declare_entry(entry_cls, by_name.get(entry), f"{name}.{entry}", entry_path)
        if not names:
            self._values[f"{name}.{_NAMES}"] = []
            self._leaves[f"{name}.{_NAMES}"] = dataclasses.replace(names_leaf, path=path)

    def _declare_entry(self, cls: type, defaults: Any, prefix: str, path: tuple) -> None:
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if f.name == "name":
                continue
            name = f"{prefix}.{f.name}"
            tp, optional = _strip_optional(hints[f.name])
            if _is_section(tp):
                self._declare_entry(tp, getattr(defaults, f.name, None), name,
                                    path + (f.name,))
                continue
            spec = f.metadata.get("aerial_manip_ros.param")
            if spec is None:
                continue
            default = getattr(defaults, f.name) if defaults is not None else f.default
            self._declare_leaf(_Leaf(name, path + (f.name,), _ros_type(tp, name), default, spec,
                                     optional, self._is_live(name, spec)))

    def _declare_leaf(self, leaf: _Leaf, store: bool = True) -> Any:
        node = self._node
        descriptor = _descriptor(leaf)
        default = None if leaf.default is dataclasses.MISSING else _to_ros(leaf.default, leaf)
        try:
            if default is None or (isinstance(default, list) and not default):
                # typed without a value: ROS cannot infer the type of an empty list
                param = node.declare_parameter(leaf.name, leaf.ros_type, descriptor)
            else:
                param = node.declare_parameter(leaf.name, default, descriptor)
            value = param.value
        except ParameterUninitializedException:
            raise ConfigError(leaf.name, None, "required parameter is missing") from None
        except Exception as err:  # rclpy's type and range refusals
            raise ConfigError(leaf.name, _override(node, leaf.name),
                              _clean(str(err), leaf.name)) from None
        if value is None and leaf.default is dataclasses.MISSING:
            raise ConfigError(leaf.name, None, "required parameter is missing")
        value = _from_ros(value, leaf)
        if store:
            self._leaves[leaf.name] = leaf
            self._values[leaf.name] = value
        return value

    # -- building and checking -----------------------------------------------------------------

    def _build(self, values: dict[str, Any]) -> Any:
        tree: dict = {}
        for name, value in values.items():
            _set_in(tree, self._leaves[name].path, value)
        try:
            return load(self._cls, tree, "")
        except ConfigError as err:
            raise ConfigError(self._ros_key(err.key), err.value, err.reason) from None

    def _ros_key(self, key: str) -> str:
        """``obstacles[0].center_m`` (the loader's key) as ``obstacles.post.center_m``."""
        for list_name, entries in self._entry_lists.items():
            head = list_name[len(self._prefix) + 1:] if self._prefix else list_name
            for i, entry in enumerate(entries):
                marker = f"{head}[{i}]"
                if key == marker or key.startswith(marker + "."):
                    key = f"{list_name}.{entry}" + key[len(marker):]
                    return key
        return f"{self._prefix}.{key}" if self._prefix and key else key

    def ros_key(self, key: str) -> str:
        """A dotted key of the section as the loader names it (``obstacles[0].center_m``, the
        key of a ConfigError raised on the config) as the ROS parameter
        (``obstacles.post.center_m``)."""
        return self._ros_key(key)

    def entry_names(self, list_name: str) -> list[str]:
        """The entry names of the list of sections ``list_name`` (its ROS name, e.g.
        ``nsb.subtasks.obstacle_avoidance.obstacles``), in order."""
        return list(self._entry_lists[list_name])

    def refusal(self, p: Parameter) -> str | None:
        """Why ``p`` cannot be set on its own grounds — read-only, or not of the declared type —
        naming it; None when it may be set (or is not one of this binding's parameters)."""
        leaf = self._leaves.get(p.name)
        if leaf is None:
            return None
        if not leaf.live:
            return (f"{p.name}: read-only: it is applied at start-up only (from the parameter "
                    "file or the command line)")
        if p.type_ != leaf.ros_type and not (
                p.type_ == Parameter.Type.NOT_SET and leaf.ros_type.name.endswith("_ARRAY")):
            hint = " (write 4.0, not 4)" if (leaf.ros_type == Parameter.Type.DOUBLE and
                                             p.type_ == Parameter.Type.INTEGER) else ""
            return (f"{p.name}: expected {_TYPE_WORDS[leaf.ros_type]}, got "
                    f"{_TYPE_WORDS.get(p.type_, p.type_.name.lower())}{hint}")
        return None

    def check_undeclared(self) -> None:
        """Refuse parameters given to the node (file or command line) that it never declared."""
        declared = set(self._node._parameters)  # noqa: SLF001 (rclpy has no public list)
        overrides = getattr(self._node, "_parameter_overrides", {})
        unknown = sorted(n for n in overrides if n not in declared and n not in _BUILTIN
                         and n not in PROCESS_PARAMETERS
                         and not n.startswith("qos_overrides."))
        if unknown:
            raise ConfigError(unknown[0], overrides[unknown[0]].value,
                              "unknown parameter for node "
                              f"{self._node.get_fully_qualified_name()!r}")

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        values = dict(self._values)
        for p in params:
            leaf = self._leaves.get(p.name)
            if leaf is None:
                continue  # not ours (use_sim_time, …)
            if p.type_ != leaf.ros_type and not (p.value is None and leaf.ros_type.name.endswith(
                    "_ARRAY")):
                return SetParametersResult(successful=False, reason=(
                    f"{p.name}: expected {leaf.ros_type.name}, got {p.type_.name}"))
            values[p.name] = _from_ros(p.value, leaf)
        try:
            config = self._build(values)
            if self._on_change is not None and config != self.config:
                self._on_change(config)
        except ConfigError as err:
            self._node.get_logger().warning(f"parameter change refused: {err}")
            return SetParametersResult(successful=False, reason=str(err))
        self._values, self.config = values, config
        return SetParametersResult(successful=True)


_TYPE_WORDS = {
    Parameter.Type.NOT_SET: "no value", Parameter.Type.BOOL: "a bool",
    Parameter.Type.INTEGER: "an integer", Parameter.Type.DOUBLE: "a double",
    Parameter.Type.STRING: "a string", Parameter.Type.BYTE_ARRAY: "a byte array",
    Parameter.Type.BOOL_ARRAY: "a bool array", Parameter.Type.INTEGER_ARRAY: "an integer array",
    Parameter.Type.DOUBLE_ARRAY: "a double array", Parameter.Type.STRING_ARRAY: "a string array",
}

_BINDINGS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
"""node -> its ParamBindings (a process node has two: its own and run_node's ProcessConfig),
held weakly: a binding holds its node, the node its binding's callback."""


def _bindings_of(node: Node) -> weakref.WeakSet:
    bindings = _BINDINGS.get(node)
    if bindings is None:
        bindings = _BINDINGS[node] = weakref.WeakSet()
        _answer_all_or_none(node)
    return bindings


def set_all_or_none(node: Node, params: list[Parameter]) -> SetParametersResult:
    """Set ``params`` on ``node`` together or not at all: refused, naming the parameter, when
    one is not declared, is read-only or of the wrong type (checked by the node's bindings),
    or when rclpy's range checks or the node's sections refuse the values taken together."""
    for p in params:
        if not node.has_parameter(p.name):
            return SetParametersResult(successful=False, reason=(
                f"{p.name}: not a parameter of {node.get_fully_qualified_name()}"))
        for binding in _BINDINGS.get(node, ()):
            reason = binding.refusal(p)
            if reason is not None:
                return SetParametersResult(successful=False, reason=reason)
    try:
        return node.set_parameters_atomically(params)
    except ParameterNotDeclaredException as err:  # (declared above: only a race)
        return SetParametersResult(successful=False, reason=str(err))


def _answer_all_or_none(node: Node) -> None:
    """Serve ``node``'s set_parameters and set_parameters_atomically services with
    :func:`set_all_or_none` (rclpy's set_parameters service applies a request one parameter at
    a time). A node made without parameter services has none to serve."""
    ref = weakref.ref(node)

    def set_parameters(request, response):
        params = [Parameter.from_parameter_msg(m) for m in request.parameters]
        node = ref()
        if node is None or not params:
            return response
        result = set_all_or_none(node, params)
        if not result.successful and len(params) > 1:
            result.reason = f"nothing applied: {result.reason}"
        response.results = [SetParametersResult(successful=result.successful,
                                                reason=result.reason) for _ in params]
        return response

    def set_parameters_atomically(request, response):
        node = ref()
        if node is not None:
            response.result = set_all_or_none(
                node, [Parameter.from_parameter_msg(m) for m in request.parameters])
        return response

    for service in node.services:
        if service.srv_type is SetParameters:
            service.callback = set_parameters
        elif service.srv_type is SetParametersAtomically:
            service.callback = set_parameters_atomically


def _override(node: Node, name: str) -> Any:
    p = getattr(node, "_parameter_overrides", {}).get(name)
    return None if p is None else p.value


def _clean(message: str, name: str) -> str:
    suffix = f": {name}"
    return message[:-len(suffix)] if message.endswith(suffix) else message
