"""Fault cases: params — invalid parameter files and runtime changes, each refused naming the
parameter, nothing half-applied.

:data:`INVALID_FILES` is the table of invalid parameter files: each one a ROS parameter file that
overrides one value (or a few) of ``config/twin.yaml``, the class of error it makes, the node
whose section holds it, and the dotted parameter its refusal must name. A file is refused

- by the node itself (``refused_by="node"``): started on ``twin.yaml`` and the file, in-process
  through :func:`~aerial_manip_ros.nodes.common.run_node` as its console script would, it exits
  with status 2 and the one line ``[<node>] invalid parameter: <parameter>: …``, before it
  opens anything;
- or, when the value is valid for its node alone and wrong only next to another node's
  (``refused_by="check"``), by ``aerial-manip-check-params`` (:mod:`..nodes.check_params`): exit
  status 2 and a line ``<node>: <parameter>: …``.

``aerial-manip-check-params`` refuses every file of the table. One case per class of error runs
all the files of its class; ``params.runtime_change`` sends a real node bad and mixed
``set_parameters`` / ``set_parameters_atomically`` requests through its parameter services.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import math
import os
import signal
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .base import CaseContext, FaultCase, Outcome, expect

OA = "nsb.subtasks.obstacle_avoidance"


@dataclass(frozen=True)
class InvalidFile:
    """One invalid parameter file: ``params`` (the ``ros__parameters`` of ``node``, over
    ``twin.yaml``) and ``others`` (node -> ros__parameters of other nodes), refused naming
    ``key`` of ``node`` — and, for a value that is wrong next to another node's, mentioning
    ``also`` (that other parameter)."""

    name: str
    kind: str
    node: str
    params: dict
    key: str
    refused_by: str = "node"
    others: dict = field(default_factory=dict)
    also: str | None = None
    expected_node: str | None = None  # the node the refusal names, when not ``node``

    @property
    def named_node(self) -> str:
        return self.expected_node or self.node


def _obstacles(**entries: dict) -> dict:
    return {"nsb": {"subtasks": {"obstacle_avoidance": {"obstacles": {
        "names": list(entries), **entries}}}}}


_POST = {"center_m": [0.5, 0.0, 1.5], "activation_distance_m": 0.9, "safety_distance_m": 0.6}

INVALID_FILES: tuple[InvalidFile, ...] = (
    # -- wrong type ----------------------------------------------------------------------------
    InvalidFile("mocap-gate-string", "wrong_type", "mocap",
                {"filter": {"gate_m": "0.2"}}, "filter.gate_m"),
    InvalidFile("reference-rate-integer", "wrong_type", "reference",
                {"rate_hz": 100}, "rate_hz"),
    InvalidFile("uav-url-integer", "wrong_type", "uav_controller",
                {"link": {"url": 6550}}, "link.url"),
    InvalidFile("uav-k1-integers", "wrong_type", "uav_controller",
                {"controller": {"k1": [1, 1, 1]}}, "controller.k1"),
    InvalidFile("arm-servo-id-double", "wrong_type", "arm_controller",
                {"bus": {"joints": {"joint1": {"servo_id": 1.0}}}},
                "bus.joints.joint1.servo_id"),
    InvalidFile("twin-on-ground-string", "wrong_type", "twin",
                {"plant": {"on_ground": "yes"}}, "plant.on_ground"),
    # -- out of range --------------------------------------------------------------------------
    InvalidFile("mocap-tf-every-0", "out_of_range", "mocap",
                {"tf": {"every_n_poses": 0}}, "tf.every_n_poses"),
    InvalidFile("mocap-gate-nan", "out_of_range", "mocap",
                {"filter": {"gate_m": math.nan}}, "filter.gate_m"),
    InvalidFile("reference-marker-rate-0", "out_of_range", "reference",
                {"marker_rate_hz": 0.0}, "marker_rate_hz"),
    InvalidFile("uav-rate-1000", "out_of_range", "uav_controller",
                {"rate_hz": 1000.0}, "rate_hz"),
    InvalidFile("uav-mass-estimate-outside-bounds", "out_of_range", "uav_controller",
                {"controller": {"m_hat0_kg": 9.0}}, "controller.m_hat0_kg"),
    InvalidFile("arm-watchdog-3000", "out_of_range", "arm_controller",
                {"bus": {"bus_watchdog_ms": 3000}}, "bus.bus_watchdog_ms"),
    InvalidFile("arm-limits-reversed", "out_of_range", "arm_controller",
                {"bus": {"joints": {"joint2": {"limits_rad": [2.2, -0.7]}}}},
                "bus.joints.joint2.limits_rad"),
    InvalidFile("twin-physics-100", "out_of_range", "twin",
                {"physics_hz": 100.0}, "physics_hz"),
    # -- wrong length --------------------------------------------------------------------------
    InvalidFile("mocap-offset-2", "wrong_length", "mocap",
                {"filter": {"transform": {"offset_m": [0.0, 0.0]}}}, "filter.transform.offset_m"),
    InvalidFile("reference-lambda-2", "wrong_length", "reference",
                {"nsb": {"lambda_task": [1.0, 1.0]}}, "nsb.lambda_task"),
    InvalidFile("uav-gamma-fq-2", "wrong_length", "uav_controller",
                {"controller": {"gamma_Fq": [0.01, 0.01]}}, "controller.gamma_Fq"),
    InvalidFile("arm-inertia-bounds-1", "wrong_length", "arm_controller",
                {"controller": {"inertia_diag_bounds_kgm2": [0.002]}},
                "controller.inertia_diag_bounds_kgm2"),
    InvalidFile("arm-limits-1", "wrong_length", "arm_controller",
                {"bus": {"joints": {"joint1": {"limits_rad": [-3.0]}}}},
                "bus.joints.joint1.limits_rad"),
    InvalidFile("twin-start-2", "wrong_length", "twin",
                {"plant": {"start_position_m": [0.0, 0.0]}}, "plant.start_position_m"),
    # -- r ≥ R ---------------------------------------------------------------------------------
    InvalidFile("reference-r-equals-R", "r_not_below_R", "reference",
                _obstacles(post={**_POST, "safety_distance_m": 0.9}),
                f"{OA}.obstacles.post.safety_distance_m"),
    InvalidFile("reference-r-above-R", "r_not_below_R", "reference",
                _obstacles(post={**_POST, "safety_distance_m": 1.2}),
                f"{OA}.obstacles.post.safety_distance_m"),
    InvalidFile("reference-second-obstacle-r-above-R", "r_not_below_R", "reference",
                _obstacles(post=_POST, tree={"center_m": [2.0, 0.0, 1.0],
                                             "activation_distance_m": 0.5,
                                             "safety_distance_m": 0.7}),
                f"{OA}.obstacles.tree.safety_distance_m"),
    # -- unknown key ---------------------------------------------------------------------------
    InvalidFile("mocap-gate-typo", "unknown_key", "mocap",
                {"filter": {"gate_mm": 0.2}}, "filter.gate_mm"),
    InvalidFile("reference-subtask-typo", "unknown_key", "reference",
                {"nsb": {"subtasks": {"joint_limit": {"gain": 1.0}}}},
                "nsb.subtasks.joint_limit.gain"),
    InvalidFile("uav-url-typo", "unknown_key", "uav_controller",
                {"link": {"urll": "udpin:127.0.0.1:6550"}}, "link.urll"),
    InvalidFile("arm-servo-id-typo", "unknown_key", "arm_controller",
                {"bus": {"joints": {"joint1": {"servoid": 1}}}}, "bus.joints.joint1.servoid"),
    InvalidFile("arm-joint-not-in-names", "unknown_key", "arm_controller",
                {"bus": {"joints": {"joint4": {"servo_id": 4, "limits_rad": [-1.0, 1.0]}}}},
                "bus.joints.joint4.limits_rad"),
    InvalidFile("twin-px4-typo", "unknown_key", "twin",
                {"px4": {"sys_id": 1}}, "px4.sys_id"),
    # -- missing key ---------------------------------------------------------------------------
    InvalidFile("arm-joint-without-servo", "missing_key", "arm_controller",
                {"bus": {"joints": {"names": ["joint1", "joint2", "joint3", "joint4"]}}},
                "bus.joints.joint4.servo_id"),
    InvalidFile("reference-obstacle-without-r", "missing_key", "reference",
                _obstacles(post=_POST, bare={"center_m": [2.0, 0.0, 1.5],
                                             "activation_distance_m": 0.9}),
                f"{OA}.obstacles.bare.safety_distance_m"),
    # -- an obstacle containing the start pose (the twin's start against the reference's
    #    obstacles: a value of each node's is fine alone) -------------------------------------
    InvalidFile("obstacle-around-the-start", "start_in_obstacle", "reference",
                _obstacles(post=_POST, pad={"center_m": [0.0, 0.0, 0.5],
                                            "activation_distance_m": 0.9,
                                            "safety_distance_m": 0.6}),
                f"{OA}.obstacles.pad.safety_distance_m", "check",
                also="plant.start_position_m"),
    InvalidFile("obstacle-r-reaching-the-start", "start_in_obstacle", "reference",
                _obstacles(post={**_POST, "center_m": [0.0, 0.0, 1.0],
                                 "activation_distance_m": 1.0, "safety_distance_m": 0.7}),
                f"{OA}.obstacles.post.safety_distance_m", "check",
                also="plant.start_position_m"),
    InvalidFile("twin-starting-inside-the-obstacle", "start_in_obstacle", "twin",
                {"plant": {"start_position_m": [0.5, 0.0, 1.3], "on_ground": False}},
                f"{OA}.obstacles.post.safety_distance_m", "check",
                also="plant.start_position_m", expected_node="reference"),
    # -- a joint limit outside the bus safety limits (the reference's against the arm
    #    controller's) -------------------------------------------------------------------------
    InvalidFile("reference-joint2-past-the-bus", "joint_limit_outside_bus", "reference",
                {"rig": {"arm": {"joints": {"joint2": {"limits_rad": [-0.5, 2.5]}}}}},
                "rig.arm.joints.joint2.limits_rad", "check", also="bus.joints.joint2.limits_rad"),
    InvalidFile("reference-joint1-past-the-bus", "joint_limit_outside_bus", "reference",
                {"rig": {"arm": {"joints": {"joint1": {"limits_rad": [-3.2, 3.2]}}}}},
                "rig.arm.joints.joint1.limits_rad", "check", also="bus.joints.joint1.limits_rad"),
    InvalidFile("bus-joint3-narrower-than-the-reference", "joint_limit_outside_bus",
                "arm_controller",
                {"bus": {"joints": {"joint3": {"limits_rad": [-1.5, 1.5]}}}},
                "rig.arm.joints.joint3.limits_rad", "check", also="bus.joints.joint3.limits_rad",
                expected_node="reference"),
    # -- the twin and the drivers not meeting --------------------------------------------------
    InvalidFile("arm-bus-port-not-the-twins", "endpoint_mismatch", "arm_controller",
                {"bus": {"port": "/tmp/aerial_manip_ros/ttyOTHER"}}, "bus.port", "check",
                also="dxl_port_link"),
    InvalidFile("arm-servo-not-on-the-twin", "endpoint_mismatch", "arm_controller",
                {"bus": {"joints": {"joint3": {"servo_id": 7}}}}, "bus.joints.joint3.servo_id",
                "check", also="servos"),
    InvalidFile("uav-listening-elsewhere", "endpoint_mismatch", "uav_controller",
                {"link": {"url": "udpin:127.0.0.1:6551"}}, "link.url", "check",
                also="px4.url"),
)
"""The invalid parameter files (names unique)."""

KINDS = ("wrong_type", "out_of_range", "wrong_length", "r_not_below_R", "unknown_key",
         "missing_key", "start_in_obstacle", "joint_limit_outside_bus", "endpoint_mismatch")
"""The classes of error, in the campaign's order."""

NODE_CLASSES = {
    "mocap": ("aerial_manip_ros.nodes.mocap_node", "MocapNode"),
    "reference": ("aerial_manip_ros.nodes.reference_node", "ReferenceNode"),
    "uav_controller": ("aerial_manip_ros.nodes.uav_controller_node", "UavControllerNode"),
    "arm_controller": ("aerial_manip_ros.nodes.arm_controller_node", "ArmControllerNode"),
    "twin": ("aerial_manip_ros.nodes.twin_node", "TwinNode"),
    "recorder": ("aerial_manip_ros.bags.recorder", "RecorderNode"),
    "player": ("aerial_manip_ros.bags.player", "PlayerNode"),
}
"""Node -> (module, Node class)."""


def node_class(node: str) -> type:
    module, cls = NODE_CLASSES[node]
    return getattr(importlib.import_module(module), cls)


def base_file() -> Path:
    """``config/twin.yaml``: the valid files the invalid ones override."""
    from ..nodes.common import resolve_config_path

    return resolve_config_path("twin.yaml", "base")


def write_file(f: InvalidFile, folder: Path) -> Path:
    """``f`` as a ROS parameter file in ``folder``."""
    data = {f"/**/{f.node}": {"ros__parameters": f.params}}
    for node, params in f.others.items():
        data[f"/**/{node}"] = {"ros__parameters": params}
    path = folder / f"{f.name}.yaml"
    path.write_text(f"# {f.kind}: refused by the {f.refused_by}, naming {f.named_node} "
                    f"{f.key}\n" + yaml.safe_dump(data, sort_keys=False))
    return path


class _Started(Exception):
    """The node was built from a file it should have refused."""


@contextlib.contextmanager
def ros_domain(domain_id: int) -> Iterator[None]:
    """``ROS_DOMAIN_ID`` set to ``domain_id`` meanwhile (read by each rclpy init)."""
    before = os.environ.get("ROS_DOMAIN_ID")
    os.environ["ROS_DOMAIN_ID"] = str(domain_id)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("ROS_DOMAIN_ID", None)
        else:
            os.environ["ROS_DOMAIN_ID"] = before


def start_node(node: str, files: list[Path], ros_args: list[str] = ()) -> tuple[int, str]:
    """``node`` started in-process as its console script does (``run_node``, ``--ros-args
    --params-file`` each of ``files``, then ``ros_args``): (exit status, what it printed on
    stderr). A node that gets built is closed at once and reported as status 1, ``started``.
    The caller's signal handlers are restored afterwards (run_node installs its own)."""
    from ..nodes.common import NodeStartupError, run_node

    node_cls = node_class(node)

    def factory():
        built = node_cls()
        close = getattr(built, "close", None)
        if close is not None:
            close()
        built.destroy_node()
        raise NodeStartupError("started")

    args = ["--ros-args"]
    for path in files:
        args += ["--params-file", str(path)]
    args += list(ros_args)
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            code = run_node(node, factory, args)
    finally:
        for s, h in handlers.items():
            signal.signal(s, h)
    return code, err.getvalue()


def refusal_of_node(f: InvalidFile, path: Path) -> tuple[bool, str]:
    """(refused as designed, the line) for a file its node refuses: exit status 2 and the one
    line ``[<node>] invalid parameter: <key>: …``."""
    code, stderr = start_node(f.node, [base_file(), path])
    lines = [line for line in stderr.splitlines() if line.strip()]
    line = lines[-1] if lines else ""
    prefix = f"[{f.node}] invalid parameter: {f.key}: "
    return code == 2 and len(lines) == 1 and line.startswith(prefix), \
        f"exit {code}: {line or '(nothing on stderr)'}"


def refusal_of_check(f: InvalidFile, path: Path) -> tuple[bool, str]:
    """(refused as designed, the problem) by aerial-manip-check-params: a problem naming the
    node and the key (and the other node's parameter, for a value wrong next to it)."""
    from ..nodes.check_params import check_files

    problems = check_files([base_file(), path])
    named = [p for p in problems if p.node == f.named_node and p.key == f.key
             and (f.also is None or f.also in p.reason)]
    if f.refused_by == "check":  # the node alone accepts it: nothing else is refused
        ok = bool(named) and len(problems) == len(named)
    else:
        ok = bool(named)
    return ok, "; ".join(map(str, problems)) or "no problem found"


def _run_kind(kind: str, context: CaseContext) -> Outcome:
    files = [f for f in INVALID_FILES if f.kind == kind]
    checks: list[tuple[bool, str]] = []
    details: dict[str, Any] = {}
    with ros_domain(context.ros_domain_id):
        for f in files:
            path = write_file(f, context.workdir)
            if f.refused_by == "node":
                ok, line = refusal_of_node(f, path)
                checks.append((ok, f"{f.name}: node exits 2 naming {f.key} ({line})"))
                details[f.name] = line
            else:
                ok, line = refusal_of_check(f, path)
                checks.append((ok, f"{f.name}: check-params names {f.named_node} {f.key} "
                                   f"({line})"))
                details[f.name] = line
    refused_by = sorted({f.refused_by for f in files})
    who = " and ".join("its node (exit 2)" if r == "node" else "aerial-manip-check-params"
                       for r in refused_by)
    return expect(f"{len(files)} files refused by {who}, each naming the parameter", checks,
                  **details)


def _kind_case(kind: str, what: str, expected: str) -> FaultCase:
    return FaultCase(f"params.{kind}", what, expected,
                     lambda context, kind=kind: _run_kind(kind, context))


RUNTIME_GOOD = ("controller.gamma_m", 0.5)
"""A change the UAV controller accepts on its own."""


def runtime_changes(context: CaseContext) -> Outcome:
    """The UAV controller (not configured: nothing opened) in-process, with twin.yaml, sent
    requests through its parameter services by a client node."""
    import rclpy
    from rclpy.parameter import Parameter

    from ..nodes.uav_controller_node import UavControllerNode

    checks: list[tuple[bool, str]] = []
    seen: dict[str, str] = {}
    with ros_domain(context.ros_domain_id):
        rclpy.init(args=["--ros-args", "--params-file", str(base_file()),
                         "-p", "autostart:=false"])
        node = client = None
        try:
            node = UavControllerNode()
            client = ParameterClient(node.get_fully_qualified_name())
            before = node.params.config
            good = Parameter(RUNTIME_GOOD[0], value=RUNTIME_GOOD[1])
            bad = {
                "wrong type": Parameter("controller.m_hat0_kg", value=3),
                "out of range": Parameter("odometry_timeout_s", value=5.0),
                "wrong length": Parameter("controller.k1", value=[1.0, 1.0]),
                "negative gain": Parameter("controller.k2", value=[1.0, -1.0, 1.0]),
                "not finite": Parameter("controller.gamma_m", value=math.nan),
                "read-only": Parameter("link.url", value="udpin:0.0.0.0:14550"),
                "unknown": Parameter("controller.k11", value=[1.0, 1.0, 1.0]),
            }
            for what, p in bad.items():
                for service in ("set_parameters", "set_parameters_atomically"):
                    results = client.call(node, service, [good, p])
                    refused = all(not r.successful for r in results)
                    named = all(p.name in r.reason for r in results)
                    unchanged = (node.params.config == before and
                                 node.get_parameter(good.name).value == before.controller.gamma_m)
                    checks.append((refused and named and unchanged,
                                   f"{service} of a good value and a {what} one refused whole, "
                                   f"naming {p.name}, nothing applied ({results[0].reason})"))
                    seen[f"{service} {what}"] = results[0].reason
            # the pair rclpy's set_parameters would half-apply: each alone is invalid
            pair = [Parameter("controller.mass_bounds_kg", value=[4.0, 8.0]),
                    Parameter("controller.m_hat0_kg", value=5.0)]
            results = client.call(node, "set_parameters", pair)
            cfg = node.params.config.controller
            checks.append((all(r.successful for r in results) and
                           cfg.mass_bounds_kg == (4.0, 8.0) and cfg.m_hat0_kg == 5.0 and
                           node.controller.config.mass_bounds_kg == (4.0, 8.0),
                           "a pair valid only together applied together (set_parameters)"))
        finally:
            if client is not None:
                client.destroy()
            if node is not None:
                node.close()
                node.destroy_node()
            rclpy.try_shutdown()
    return expect("every bad change refused whole naming the parameter, the old values kept; a "
                  "consistent pair applied together", checks, **seen)


class ParameterClient:
    """A node calling another node's set_parameters / set_parameters_atomically services."""

    def __init__(self, target: str) -> None:
        from rcl_interfaces.srv import SetParameters, SetParametersAtomically
        from rclpy.node import Node

        self.node = Node("param_client", start_parameter_services=False)
        self.clients = {
            "set_parameters": self.node.create_client(SetParameters,
                                                      f"{target}/set_parameters"),
            "set_parameters_atomically": self.node.create_client(
                SetParametersAtomically, f"{target}/set_parameters_atomically"),
        }
        self.types = {"set_parameters": SetParameters,
                      "set_parameters_atomically": SetParametersAtomically}

    def call(self, target_node, service: str, params: list, timeout_s: float = 10.0) -> list:
        """The results (one per parameter; the one of an atomic request repeated)."""
        import time

        from rclpy.executors import SingleThreadedExecutor

        client = self.clients[service]
        request = self.types[service].Request(parameters=[p.to_parameter_msg() for p in params])
        executor = SingleThreadedExecutor()
        executor.add_node(self.node)
        executor.add_node(target_node)
        try:
            deadline = time.monotonic() + timeout_s
            while not client.service_is_ready():
                if time.monotonic() > deadline:
                    raise TimeoutError(f"no {service} service")
                executor.spin_once(timeout_sec=0.05)
            future = client.call_async(request)
            while not future.done():
                if time.monotonic() > deadline:
                    raise TimeoutError(f"no answer from {service}")
                executor.spin_once(timeout_sec=0.05)
        finally:
            executor.remove_node(self.node)
            executor.remove_node(target_node)
            executor.shutdown(timeout_sec=1.0)
        response = future.result()
        if service == "set_parameters":
            return list(response.results)
        return [response.result] * len(params)

    def destroy(self) -> None:
        self.node.destroy_node()


CASES: tuple[FaultCase, ...] = (
    _kind_case("wrong_type", "parameter files with a value of the wrong type (a string, an "
               "integer for a double, a double for an integer)",
               "the node refuses to start (exit 2) naming the parameter"),
    _kind_case("out_of_range", "parameter files with values out of range (a zero rate, NaN, "
               "a watchdog past its register, limits reversed, an estimate outside its "
               "bounds)", "the node refuses to start (exit 2) naming the parameter"),
    _kind_case("wrong_length", "parameter files with vectors of the wrong length",
               "the node refuses to start (exit 2) naming the parameter"),
    _kind_case("r_not_below_R", "parameter files with an obstacle whose safety distance r is "
               "not below its activation distance R",
               "the reference refuses to start (exit 2) naming the obstacle's r"),
    _kind_case("unknown_key", "parameter files with an unknown key (a typo, an entry not in "
               "names)", "the node refuses to start (exit 2) naming the key"),
    _kind_case("missing_key", "parameter files with a list entry missing a required key",
               "the node refuses to start (exit 2) naming the key"),
    _kind_case("start_in_obstacle", "parameter files with an obstacle containing the UAV's "
               "start (the twin's start inside r)",
               "aerial-manip-check-params refuses them (exit 2) naming the obstacle's r"),
    _kind_case("joint_limit_outside_bus", "parameter files whose JAL joint limits leave the "
               "arm bus's safety limits", "aerial-manip-check-params refuses them (exit 2) "
                                         "naming the joint's limits"),
    _kind_case("endpoint_mismatch", "parameter files whose bus port, servo id or MAVLink port "
               "is not the twin's", "aerial-manip-check-params refuses them (exit 2) naming "
                                    "the parameter"),
    FaultCase("params.runtime_change", "set_parameters / set_parameters_atomically of a good "
              "value with one of the wrong type, out of range, of the wrong length, "
              "non-finite, read-only or unknown",
              "refused whole naming the parameter, every old value kept", runtime_changes),
)
