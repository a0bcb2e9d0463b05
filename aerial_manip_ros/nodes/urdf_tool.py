"""``aerial-manip-urdf``: the rig's URDF from a ROS parameter file, as the nodes read it.

    aerial-manip-urdf PARAMS_YAML [PARAMS_YAML ...] [--node reference] [-o FILE]

The rig section is read the way the node that flies with it reads it: the node's own parameter
binding (:func:`~.graph.node_config`: ``/**``, ``/**/<node>``, ``<node>`` sections merged, the
``names:`` idiom for lists, every key checked against the node's declarations, values validated),
so a typo in the file fails here exactly as it fails the node, naming the key. The URDF itself is
:func:`aerial_manip_ros.core.urdf.rig_urdf`. rig.launch.py calls :func:`urdf_from_params` at launch
time for robot_state_publisher's ``robot_description``.

A warning (stderr) when the file's arm controller publishes ``joint_states`` under other names
than the rig's joints: robot_state_publisher would then leave those joints without a position.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ..core.errors import ConfigError
from ..core.rig import RigConfig
from ..core.urdf import rig_urdf

RIG_NODES = {"reference": ("aerial_manip_ros.nodes.reference_node", "ReferenceNodeConfig")}
"""Nodes whose configuration has a ``rig`` section -> (module, configuration class)."""


def _with_rclpy(read: Callable[[], Any]) -> Any:
    """``read()`` with rclpy's default context initialized (a parameter binding needs a node);
    shut down again only if initialized here (in a test or a launch process it may be up)."""
    import rclpy

    started = not rclpy.ok()
    if started:
        rclpy.init(args=[])
    try:
        return read()
    finally:
        if started:
            rclpy.try_shutdown()


def _node_config(cls: type, node: str, files: Sequence[Path], namespace: str) -> Any:
    from .graph import node_config

    return node_config(cls, node, [Path(f) for f in files], namespace)


def _config_class(node: str) -> type:
    if node not in RIG_NODES:
        raise ConfigError("--node", node, f"no rig section in that node; expected one of "
                                          f"{sorted(RIG_NODES)}")
    module, cls = RIG_NODES[node]
    return getattr(importlib.import_module(module), cls)


def rig_config_from_params(files: Sequence[Path | str], node: str = "reference",
                           namespace: str = "") -> RigConfig:
    """The RigConfig ``node`` would fly with from the parameter ``files`` (later ones override).

    Raises ConfigError naming the offending parameter (or ``<file>`` for a file that does not
    read as YAML).
    """
    cls = _config_class(node)
    return _with_rclpy(lambda: _node_config(cls, node, [Path(f) for f in files], namespace)).rig


def joint_state_names(files: Sequence[Path | str], namespace: str = "") -> tuple[str, ...] | None:
    """The names the arm controller of ``files`` publishes in ``joint_states`` (its
    ``bus.joints``); None when the files have no arm controller section."""
    from .graph import node_sections, read_yaml

    if not any(node_sections(read_yaml(Path(f)), "arm_controller", namespace) for f in files):
        return None
    from .arm_controller_node import ArmControllerNodeConfig

    cfg = _with_rclpy(lambda: _node_config(ArmControllerNodeConfig, "arm_controller",
                                           [Path(f) for f in files], namespace))
    return tuple(j.name for j in cfg.bus.joints)


def urdf_from_params(files: Sequence[Path | str], node: str = "reference",
                     namespace: str = "") -> str:
    """The URDF of the rig section of ``node`` in the parameter ``files``."""
    return rig_urdf(rig_config_from_params(files, node, namespace))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="aerial-manip-urdf",
        description="Print the rig's URDF (robot_description) from the rig section of a ROS "
                    "parameter file, read as the node reads it.")
    parser.add_argument("params", nargs="+", type=Path, metavar="PARAMS_YAML",
                        help="ROS parameter file(s), e.g. config/rig.yaml (later ones override)")
    parser.add_argument("--node", default="reference", choices=sorted(RIG_NODES),
                        help="the node whose rig section is read (default: reference)")
    parser.add_argument("--namespace", default="",
                        help="the graph's namespace, for /<ns>/<node> sections (default: none)")
    parser.add_argument("-o", "--output", type=Path, default=None, metavar="FILE",
                        help="write the URDF to FILE instead of stdout")
    args = parser.parse_args(argv)
    try:
        rig, published = _with_rclpy(lambda: (  # one rclpy context for both reads
            rig_config_from_params(args.params, args.node, args.namespace),
            joint_state_names(args.params, args.namespace)))
        urdf = rig_urdf(rig)
    except ConfigError as err:
        print(f"aerial-manip-urdf: {', '.join(map(str, args.params))}: {err}", file=sys.stderr)
        return 2
    rig_names = tuple(j.name for j in rig.arm.joints)
    if published is not None and published != rig_names:
        print(f"aerial-manip-urdf: warning: the arm controller publishes joint_states as "
              f"{list(published)}, the rig's joints (URDF) are {list(rig_names)}",
              file=sys.stderr)
    if args.output is None:
        sys.stdout.write(urdf)
    else:
        try:
            args.output.write_text(urdf, encoding="utf-8")
        except OSError as err:
            print(f"aerial-manip-urdf: cannot write {args.output}: {err.strerror}",
                  file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
