"""``aerial-manip-check-params [--namespace NS] FILE...``: a graph's ROS parameter files checked
before any node starts.

The files are read as the nodes would read them, later files overriding earlier ones (as
``--params-file`` does): every node with a section is given them, through the same
:class:`~.ros_params.ParamBinding` it starts with, so whatever would stop it at start-up — a
value of the wrong type or out of range, a wrong length, r ≥ R, an unknown or a missing key, the
reference's scenario file or case — is found here too, naming the node and the parameter. Then
the checks between nodes (:mod:`aerial_manip_ros.core.config_checks`: the reference's joint
limits within the bus safety limits, no obstacle around the twin's start, the twin's bus and
MAVLink endpoints where the drivers look for them).

Prints one line per problem on stderr (``<node>: <parameter>: <reason> (got <value>)``) and
exits with status 2 if there is any (0: none); the launch files and the bring-up run it before
starting the nodes.

The nodes are made in a private rclpy context with ROS discovery off: nothing of the check
appears in the ROS graph (a node of the same name is not seen twice).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import rclpy
import yaml
from rclpy._rclpy_pybind11 import RCLError
from rclpy.context import Context
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from ..core.config_checks import OBSTACLES, Problem, check_graph, node_params
from ..core.errors import ConfigError
from ..core.params import merge
from .ros_params import ParamBinding

NODE_CLASSES = {
    "twin": ("twin_node", "TwinNodeConfig"),
    "mocap": ("mocap_node", "MocapNodeConfig"),
    "arm_controller": ("arm_controller_node", "ArmControllerNodeConfig"),
    "reference": ("reference_node", "ReferenceNodeConfig"),
    "uav_controller": ("uav_controller_node", "UavControllerNodeConfig"),
}
"""Node -> (module of aerial_manip_ros.nodes, configuration class): the nodes checked."""


def config_class(node: str) -> type:
    module, cls = NODE_CLASSES[node]
    return getattr(importlib.import_module(f"{__package__}.{module}"), cls)


def read_files(paths: Sequence[str | Path]) -> tuple[dict, list[Problem]]:
    """The files merged (later ones override), and a problem for each that cannot be read."""
    merged: dict = {}
    problems = []
    for path in paths:
        try:
            data = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
        except OSError as err:
            problems.append(Problem("<file>", str(path), str(path), f"cannot read: "
                                                                   f"{err.strerror}"))
            continue
        except yaml.YAMLError as err:
            problems.append(Problem("<file>", str(path), str(path), f"not valid YAML: {err}"))
            continue
        if not isinstance(data, dict):
            problems.append(Problem("<file>", str(path), type(data).__name__,
                                    "expected a ROS parameter file (a mapping)"))
            continue
        merged = merge(merged, data)
    return merged, problems


def _private_context(paths: Sequence[str | Path]) -> Context:
    """An rclpy context given the files as ``--params-file``, its discovery off."""
    context = Context()
    args = ["--ros-args"]
    for path in paths:
        args += ["--params-file", str(path)]
    before = os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE")
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "OFF"  # read by rcl's init, not later
    try:
        rclpy.init(args=args, context=context, signal_handler_options=SignalHandlerOptions.NO)
    finally:
        if before is None:
            os.environ.pop("ROS_AUTOMATIC_DISCOVERY_RANGE", None)
        else:
            os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = before
    return context


def _node_check(node: str, cls: type, context: Context, namespace: str
                ) -> tuple[Any, dict[str, list[str]]]:
    """The node's configuration from the context's files, as its start-up makes it; its
    ConfigError otherwise."""
    probe = Node(node, namespace=namespace or None, context=context,
                 start_parameter_services=False, enable_rosout=False)
    try:
        binding = ParamBinding(probe, cls)
        binding.check_undeclared()
        config = binding.config
        names = {OBSTACLES: binding.entry_names(OBSTACLES)} if node == "reference" else {}
    finally:
        probe.destroy_node()
    if node == "reference" and config.ee_reference.source == "scenario":
        from .reference_node import load_mission

        load_mission(config.ee_reference)  # the scenario file and its case
    return config, names


def ground_height_m() -> float:
    """The twin base's resting height on the ground (the twin's model)."""
    from ..twin.plant import TwinPlant

    return TwinPlant().ground_height_m()


def check_files(paths: Sequence[str | Path], namespace: str = "") -> list[Problem]:
    """Every problem of the parameter files ``paths`` (later ones override earlier ones) for a
    graph under ``namespace``: each node's own (nodes with a section), then those between
    nodes. Empty: the graph can start with them."""
    data, problems = read_files(paths)
    if problems:
        return problems
    nodes = [n for n in NODE_CLASSES if node_params(data, n, namespace) is not None]
    try:
        context = _private_context(paths)
    except RCLError as err:  # rcl's own parser refuses a file: a node would not start either
        return [Problem("<files>", ", ".join(map(str, paths)), "",
                        f"rcl cannot parse them: {str(err).split(', at ')[0]}")]
    configs: dict[str, Any] = {}
    names: dict[str, dict[str, list[str]]] = {}
    try:
        for node in nodes:
            try:
                configs[node], names[node] = _node_check(node, config_class(node), context,
                                                         namespace)
            except ConfigError as err:
                problems.append(Problem(node, err.key, err.value, err.reason))
    finally:
        rclpy.try_shutdown(context=context)
    twin = configs.get("twin")
    height = ground_height_m() if twin is not None and twin.plant.on_ground else None
    return problems + check_graph(configs, obstacle_names=names.get("reference", {}).get(
        OBSTACLES), ground_height_m=height)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="aerial-manip-check-params",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="+", type=Path, metavar="FILE",
                        help="ROS parameter files, in --params-file order")
    parser.add_argument("--namespace", default="", help="the graph's namespace")
    args = parser.parse_args(argv)
    problems = check_files(args.files, args.namespace)
    for problem in problems:
        print(f"[check_params] {problem}", file=sys.stderr, flush=True)
    if problems:
        print(f"[check_params] {len(problems)} problem(s) in {', '.join(map(str, args.files))}",
              file=sys.stderr, flush=True)
        return 2
    print(f"[check_params] {', '.join(map(str, args.files))}: OK", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
