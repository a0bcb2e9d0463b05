"""Checks of a graph's parameters that no single node can make: values in two nodes' sections.

Each node validates its own section when it starts (:mod:`aerial_manip_ros.nodes.ros_params`);
what it cannot see is a value that must agree with another node's:

- the reference's joint limits (``rig.arm.joints.<j>.limits_rad``, the JAL subtask's) must lie
  within the arm controller's bus safety limits (``bus.joints.<j>.limits_rad``), joint by joint,
  and both must name the same joints: a JAL that steers a joint past the bus's limit trips the
  bus (torque off) in flight, and a joint the reference does not know gets no reference;
- no obstacle may contain the UAV's start (the twin's ``plant.start_position_m``: on the ground,
  its z is the base's resting height): the obstacle-avoidance subtask pushes outwards at its
  strongest inside r, so the take-off would start with a jump;
- the twin and the drivers must meet: the arm controller's ``bus.port`` is the twin's
  ``dxl_port_link``, every ``bus.joints.<j>.servo_id`` is one of the twin's servos, and the
  UAV controller's ``link.url`` listens on the UDP port the twin's ``px4.url`` sends to.

The checks are pure: :func:`check_graph` takes the nodes' configurations (the section
dataclasses, as the nodes load them), :func:`configs_from_tree` makes those from a loaded ROS
parameter file (a mapping, no ROS needed), and :func:`check_param_tree` does both. Each problem
names the node and the dotted parameter, as the node's own refusals do.
:func:`obstacles_containing` is also the check a node can make at run time on a measured
position (the reference at the mission start).
"""

from __future__ import annotations

import dataclasses
import math
import re
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from .errors import ConfigError
from .params import _is_section, _strip_optional, load, merge, to_dict

OBSTACLES = "nsb.subtasks.obstacle_avoidance.obstacles"
"""The reference's obstacle list (ROS name)."""


@dataclass(frozen=True)
class Problem:
    """A value of ``node``'s parameter ``key`` that does not fit the rest of the graph."""

    node: str
    key: str
    value: Any
    reason: str

    def __str__(self) -> str:
        return f"{self.node}: {self.key}: {self.reason} (got {self.value})"


# -- the checks, on the nodes' configurations --------------------------------------------------


def joint_limits_within_bus(rig_joints: Sequence[Any], bus_joints: Sequence[Any]
                            ) -> list[Problem]:
    """The reference's joints (``rig.arm.joints``: name, limits_rad or None) against the arm
    controller's (``bus.joints``: name, limits_rad): the same names, and each JAL limit within
    the bus safety limit of its joint (a joint without JAL limits claims none)."""
    problems = []
    bus = {j.name: j for j in bus_joints}
    rig_names = [j.name for j in rig_joints]
    for joint in rig_joints:
        other = bus.get(joint.name)
        if other is None:
            problems.append(Problem("reference", "rig.arm.joints.names", rig_names, (
                f"joint {joint.name!r} is not on the arm bus (arm_controller bus.joints.names "
                f"{list(bus)})")))
            continue
        if joint.limits_rad is None:
            continue
        lo, hi = joint.limits_rad
        bus_lo, bus_hi = other.limits_rad
        if not (bus_lo <= lo and hi <= bus_hi):
            problems.append(Problem(
                "reference", f"rig.arm.joints.{joint.name}.limits_rad", list(joint.limits_rad),
                f"must lie within the bus safety limits [{bus_lo:g}, {bus_hi:g}] rad "
                f"(arm_controller bus.joints.{joint.name}.limits_rad): the JAL subtask would "
                "steer the joint past the point where the bus stops"))
    missing = [name for name in bus if name not in rig_names]
    if missing:
        problems.append(Problem("arm_controller", "bus.joints.names", list(bus), (
            f"joint(s) {missing} are not joints of the reference's rig (reference "
            f"rig.arm.joints.names {rig_names}): they would get no reference")))
    return problems


def obstacles_containing(p_m: Sequence[float], obstacles: Sequence[Any]
                         ) -> list[tuple[int, float]]:
    """(index, distance in m) of every obstacle whose safety distance r the point ``p_m``
    (m, world) is not farther than."""
    inside = []
    for i, obstacle in enumerate(obstacles):
        d = math.dist(tuple(float(v) for v in p_m), obstacle.center_m)
        if d <= obstacle.safety_distance_m:
            inside.append((i, d))
    return inside


def start_clear_of_obstacles(start_m: Sequence[float], obstacles: Sequence[Any],
                             names: Sequence[str] | None = None, *,
                             start_what: str = "the UAV's start") -> list[Problem]:
    """A problem of the reference's obstacle (named by its entry name in ``names``) for each
    obstacle whose safety distance r contains ``start_m``."""
    problems = []
    for i, d in obstacles_containing(start_m, obstacles):
        name = names[i] if names is not None else f"{i}"
        o = obstacles[i]
        problems.append(Problem(
            "reference", f"{OBSTACLES}.{name}.safety_distance_m", o.safety_distance_m,
            f"obstacle {name!r} at {list(o.center_m)} contains {start_what} "
            f"{[round(float(v), 3) for v in start_m]}: {d:.3f} m from its centre, not farther "
            "than r"))
    return problems


def twin_start_m(plant: Any, ground_height_m: float | None) -> tuple[float, ...]:
    """Where the twin's base starts (m): ``plant.start_position_m`` with, on the ground, the
    base's resting height as z (when known; the configured z otherwise)."""
    x, y, z = plant.start_position_m
    if plant.on_ground and ground_height_m is not None:
        z = ground_height_m
    return (x, y, z)


def _udp_port(url: str) -> int | None:
    m = re.fullmatch(r"udp(?:in|out)?:[^:]*:(\d+)", url)
    return int(m.group(1)) if m else None


def twin_meets_drivers(twin: Any, arm: Any | None, uav: Any | None) -> list[Problem]:
    """The arm controller's bus at the twin's bus, its servos among the twin's, the UAV
    controller listening where the twin's PX4 sends."""
    problems = []
    if arm is not None:
        if arm.bus.port != twin.dxl_port_link:
            problems.append(Problem("arm_controller", "bus.port", arm.bus.port, (
                f"is not the twin's bus (twin dxl_port_link {twin.dxl_port_link!r})")))
        ids = sorted(s.servo_id for s in twin.servos)
        for joint in arm.bus.joints:
            if joint.servo_id not in ids:
                problems.append(Problem(
                    "arm_controller", f"bus.joints.{joint.name}.servo_id", joint.servo_id,
                    f"is not a servo of the twin's bus (twin servos ids {ids})"))
    if uav is not None:
        sends_to, listens = _udp_port(twin.px4.url), _udp_port(uav.link.url)
        if sends_to is not None and listens != sends_to:
            problems.append(Problem("uav_controller", "link.url", uav.link.url, (
                f"does not listen on the port the twin's PX4 sends to (twin px4.url "
                f"{twin.px4.url!r})")))
    return problems


def check_graph(configs: Mapping[str, Any], *, obstacle_names: Sequence[str] | None = None,
                ground_height_m: float | None = None) -> list[Problem]:
    """Every cross-check among the nodes of ``configs`` (node name -> its configuration:
    ``reference``, ``arm_controller``, ``uav_controller``, ``twin``; a node left out is not
    checked against). ``obstacle_names``: the reference's obstacle entry names (for the keys);
    ``ground_height_m``: the twin base's resting height (the twin model's)."""
    reference, arm = configs.get("reference"), configs.get("arm_controller")
    uav, twin = configs.get("uav_controller"), configs.get("twin")
    problems = []
    if reference is not None and arm is not None:
        problems += joint_limits_within_bus(reference.rig.arm.joints, arm.bus.joints)
    if reference is not None and twin is not None:
        problems += start_clear_of_obstacles(
            twin_start_m(twin.plant, ground_height_m),
            reference.nsb.subtasks.obstacle_avoidance.obstacles, obstacle_names,
            start_what="the UAV's start (twin plant.start_position_m)")
    if twin is not None:
        problems += twin_meets_drivers(twin, arm, uav)
    return problems


# -- from a loaded ROS parameter file ----------------------------------------------------------


def node_params(data: Mapping, node: str, namespace: str = "") -> dict | None:
    """The ``ros__parameters`` of ``node`` in a loaded ROS parameter file (the ``/**``,
    ``/**/<node>``, ``<node>``, ``/<node>`` and ``/<namespace>/<node>`` sections, merged in
    that order); None when the file has no section of the node (``/**`` alone is not one)."""
    fq = f"/{namespace.strip('/')}/{node}" if namespace.strip("/") else f"/{node}"
    merged: dict = {}
    found = False
    for key in ("/**", f"/**/{node}", node, f"/{node}", fq):
        section = data.get(key)
        if isinstance(section, Mapping):
            merged = merge(merged, section.get("ros__parameters") or {})
            found = found or key != "/**"
    return merged if found else None


def _loader_tree(cls: type, tree: Any, defaults: Any, path: str, names: dict[str, list[str]]
                 ) -> Any:
    """A node's ``ros__parameters`` (lists of sections as ``names`` + one mapping per entry)
    as :func:`~.params.load` takes it (lists of mappings), as ParamBinding reads it: entries
    named like a default entry take that entry's values as their defaults, ``[]`` and ``""``
    mean None where None is allowed. ``names``: list path (loader key) -> entry names."""
    if not isinstance(tree, Mapping):
        return tree  # load() refuses it, naming the key
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    out = {}
    for key, value in tree.items():
        f = fields.get(key)
        if f is None:
            out[key] = value  # unknown: load() refuses it
            continue
        tp, optional = _strip_optional(hints[key])
        default = getattr(defaults, key, None)
        sub = f"{path}.{key}" if path else key
        if _is_section(tp):
            out[key] = _loader_tree(tp, value, default, sub, names)
        elif typing.get_origin(tp) is tuple and _is_section(typing.get_args(tp)[0]):
            out[key] = _loader_entries(typing.get_args(tp)[0], value, default or (), sub, names)
        elif optional and value in ("", []):
            out[key] = None
        else:
            out[key] = value
    return out


def _loader_entries(entry_cls: type, tree: Any, defaults: tuple, path: str,
                    names: dict[str, list[str]]) -> Any:
    if not isinstance(tree, Mapping):
        return tree
    has_name = "name" in {f.name for f in dataclasses.fields(entry_cls)}
    by_name = {getattr(d, "name", None) or f"{path.rsplit('.', 1)[-1]}{i}": d
               for i, d in enumerate(defaults)}
    entry_names = tree.get("names", list(by_name))
    if not isinstance(entry_names, list) or not all(isinstance(n, str) for n in entry_names):
        raise ConfigError(f"{path}.names", entry_names, "expected a list of entry names")
    unknown = sorted(set(tree) - {"names", *entry_names}, key=str)
    if unknown:
        raise ConfigError(f"{path}.{unknown[0]}", tree[unknown[0]],
                          f"not an entry of {path}.names {entry_names}")
    names[path] = list(entry_names)
    entries = []
    for name in entry_names:
        default = by_name.get(name)
        entry = to_dict(default) if default is not None else {}
        entry = merge(entry, _loader_tree(entry_cls, tree.get(name) or {}, default,
                                          f"{path}.{name}", names))
        if has_name:
            entry["name"] = name
        entries.append(entry)
    return entries


def _ros_key(key: str, names: Mapping[str, list[str]]) -> str:
    for list_path, entries in names.items():
        for i, entry in enumerate(entries):
            marker = f"{list_path}[{i}]"
            if key == marker or key.startswith(marker + "."):
                return f"{list_path}.{entry}{key[len(marker):]}"
    return key


def load_section(cls: type, tree: Mapping | None) -> tuple[Any, dict[str, list[str]]]:
    """(configuration, entry names per list) of a node's ``ros__parameters`` (None: the
    defaults); ConfigError naming the ROS parameter. Lenient where ROS is strict (an integer for
    a double passes): the node's own start-up refuses that."""
    names: dict[str, list[str]] = {}
    try:
        converted = _loader_tree(cls, tree or {}, cls(), "", names)
        return load(cls, converted, ""), names
    except ConfigError as err:
        raise ConfigError(_ros_key(err.key, names), err.value, err.reason) from None


def configs_from_tree(data: Mapping, classes: Mapping[str, type], namespace: str = ""
                      ) -> tuple[dict[str, Any], dict[str, dict[str, list[str]]],
                                 list[Problem]]:
    """The configurations of the nodes of ``classes`` (node -> configuration class) that have
    a section in ``data`` (a loaded ROS parameter file): (configs, entry names per node,
    problems of the sections that do not load)."""
    configs, names, problems = {}, {}, []
    for node, cls in classes.items():
        tree = node_params(data, node, namespace)
        if tree is None:
            continue
        try:
            configs[node], names[node] = load_section(cls, tree)
        except ConfigError as err:
            problems.append(Problem(node, err.key, err.value, err.reason))
    return configs, names, problems


def check_param_tree(data: Mapping, classes: Mapping[str, type], namespace: str = "", *,
                     ground_height_m: float | None = None) -> list[Problem]:
    """:func:`check_graph` of the nodes of ``classes`` with a section in ``data``, after the
    problems of sections that do not load at all."""
    configs, names, problems = configs_from_tree(data, classes, namespace)
    return problems + check_graph(configs, obstacle_names=names.get("reference", {}).get(
        OBSTACLES), ground_height_m=ground_height_m)
