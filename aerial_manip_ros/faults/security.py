"""Fault cases: security — no parameter makes a node open a file, a device or a port other than
those it was started with, and a bag stays inside its folder.

- ``security.read_only_endpoints``: the real nodes in-process (the twin on private endpoints,
  the controllers unconfigured, the recorder and the player on bags of the case's own folder);
  every parameter that names a file, a device, a port or a URL (:data:`ENDPOINT`) is declared
  read-only, and a ``set_parameters`` of it through the node's parameter service — what ``ros2
  param set`` sends — is refused naming it, the value and the configuration unchanged.
- ``security.bag_path_escape``: the recorder and the player given a ``bag_path`` that leaves
  their ``bag_folder`` (``..``, an absolute path, a symbolic link pointing out) refuse to start
  (exit status 2) naming ``bag_path``, and nothing is made outside the folder; the player
  refuses a bag whose storage file is a link to a file outside the bag.
- ``security.unfinished_bag``: while the recorder records, nothing is at ``bag_path`` (the bag
  is written in a hidden directory beside it); closed, the bag is there and reads end to end.
"""

from __future__ import annotations

import os
import re
import tempfile
from pathlib import Path

from ..nodes.graph import free_udp_port
from .base import CaseContext, FaultCase, Outcome, expect
from .params import ParameterClient, base_file, node_class, ros_domain, start_node

ENDPOINT = re.compile(r"(^|[._])(url|port|path|file|folder|link)$")
"""Parameter names that name a file, a device, a port or a URL."""

_OTHER_VALUE = {"url": "udpin:0.0.0.0:14550", "port": "/dev/ttyS0", "link": "/tmp/elsewhere",
                "path": "/tmp/elsewhere", "file": "/etc/passwd", "folder": "/"}
"""What a parameter of each kind is tried with: somewhere else."""


def fresh_dir(context: CaseContext) -> Path:
    """A new directory of the case's own (its workdir may hold an earlier run's files)."""
    context.workdir.mkdir(parents=True, exist_ok=True)
    return Path(tempfile.mkdtemp(prefix="run-", dir=context.workdir))


def write_bag(path: Path) -> None:
    """A small closed bag: 5 Headers on /test/a."""
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Header

    from ..bags.bagio import BagWriter

    with BagWriter(path, "mcap") as writer:
        writer.add_topic("/test/a", "std_msgs/msg/Header")
        for i in range(5):
            writer.write("/test/a", 1_000_000_000 + i * 10_000_000,
                         serialize_message(Header(frame_id=str(i))))


def endpoint_nodes(workdir: Path) -> dict[str, dict]:
    """Each node with an endpoint parameter -> its Node keyword arguments, on the case's own
    endpoints (nothing shared with a graph running on this machine)."""
    from rclpy.parameter import Parameter

    bag = workdir / "played"
    if not bag.exists():
        write_bag(bag)
    return {
        "reference": {},
        "uav_controller": {"parameter_overrides": [Parameter("autostart", value=False)]},
        "arm_controller": {"parameter_overrides": [Parameter("autostart", value=False)]},
        "twin": {"parameter_overrides": [
            Parameter("dxl_port_link", value=str(workdir / "ttyDXL")),
            Parameter("px4.url", value=f"udpout:127.0.0.1:{free_udp_port()}")]},
        "recorder": {"parameter_overrides": [
            Parameter("bag_folder", value=str(workdir)), Parameter("bag_path", value="rec"),
            Parameter("topics", value=["test/a"])]},
        "player": {"parameter_overrides": [
            Parameter("bag_folder", value=str(workdir)), Parameter("bag_path", value="played"),
            Parameter("start_delay_s", value=30.0)]},
    }


def read_only_endpoints(context: CaseContext) -> Outcome:
    import rclpy

    checks: list[tuple[bool, str]] = []
    tried: dict[str, str] = {}
    with ros_domain(context.ros_domain_id):
        rclpy.init(args=["--ros-args", "--params-file", str(base_file())])
        nodes = endpoint_nodes(fresh_dir(context))
        try:
            for name, kwargs in nodes.items():
                node = node_class(name)(**kwargs)
                client = None
                try:
                    client = ParameterClient(node.get_fully_qualified_name())
                    endpoints = sorted(n for n in node.get_parameters_by_prefix("")
                                       if ENDPOINT.search(n))
                    checks.append((bool(endpoints), f"{name} has endpoint parameters"))
                    before = node.params.config
                    for param_name in endpoints:
                        checks += _try_to_move(node, client, name, param_name, before, tried)
                finally:
                    if client is not None:
                        client.destroy()
                    close = getattr(node, "close", None)
                    if close is not None:
                        close()
                    node.destroy_node()
        finally:
            rclpy.try_shutdown()
    return expect(f"{len(tried)} file, device, port and URL parameters of "
                  f"{len(nodes)} nodes read-only: every set refused "
                  "naming it, the values kept", checks, **tried)


def _try_to_move(node, client, name: str, param_name: str, before, tried: dict
                 ) -> list[tuple[bool, str]]:
    from rclpy.parameter import Parameter

    kind = ENDPOINT.search(param_name).group(2)
    old = node.get_parameter(param_name).value
    descriptor = node.describe_parameter(param_name)
    (result,) = client.call(node, "set_parameters",
                            [Parameter(param_name, value=_OTHER_VALUE[kind])])
    tried[f"{name} {param_name}"] = result.reason
    return [(descriptor.read_only, f"{name} {param_name} declared read-only"),
            (not result.successful and param_name in result.reason
             and "read-only" in result.reason,
             f"{name} {param_name} set refused naming it ({result.reason})"),
            (node.get_parameter(param_name).value == old and node.params.config == before,
             f"{name} {param_name} kept its value")]


def bag_path_escape(context: CaseContext) -> Outcome:
    work = fresh_dir(context)
    folder = work / "bags"
    folder.mkdir(exist_ok=True)
    outside = work / "outside"
    outside.mkdir(exist_ok=True)
    link = folder / "out"
    if not link.is_symlink():
        link.symlink_to(outside, target_is_directory=True)
    write_bag(outside / "bag")
    checks: list[tuple[bool, str]] = []
    lines: dict[str, str] = {}
    escapes = {"dot-dot": "../outside/new", "absolute": str(outside / "new"),
               "symlink": "out/new"}
    with ros_domain(context.ros_domain_id):
        for what, bag_path in escapes.items():
            for node in ("recorder", "player"):
                played = {"dot-dot": "../outside/bag", "absolute": str(outside / "bag"),
                          "symlink": "out/bag"}[what]
                code, stderr = start_node(node, [], [
                    "-p", f"bag_folder:={folder}",
                    "-p", f"bag_path:={bag_path if node == 'recorder' else played}"])
                line = stderr.strip().splitlines()[-1] if stderr.strip() else ""
                lines[f"{node} {what}"] = line
                checks.append((code == 2 and line.startswith(
                    f"[{node}] invalid parameter: bag_path: "),
                    f"{node} refuses a {what} bag_path with exit 2 naming it ({line})"))
        checks.append((not (outside / "new").exists() and
                       not any(p.name.startswith(".new") for p in outside.iterdir()),
                       "nothing made outside the bag folder"))
        # a bag inside the folder whose storage file is a link to a file outside it
        bag = folder / "linked"
        if not bag.exists():
            write_bag(bag)
            (mcap,) = bag.glob("*.mcap")
            mcap.unlink()
            (outside_mcap,) = (outside / "bag").glob("*.mcap")
            mcap.symlink_to(outside_mcap)
        code, stderr = start_node("player", [], ["-p", f"bag_folder:={folder}",
                                                 "-p", "bag_path:=linked"])
        line = stderr.strip().splitlines()[-1] if stderr.strip() else ""
        lines["player linked storage file"] = line
        checks.append((code == 1 and "outside the bag's directory" in line,
                       f"player refuses a storage file linked out of the bag ({line})"))
    return expect("every bag path out of its folder refused naming bag_path (exit 2), a "
                  "linked storage file refused, nothing made outside", checks, **lines)


def unfinished_bag(context: CaseContext) -> Outcome:
    import time

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from std_msgs.msg import Header

    from ..bags.bagio import read_bag
    from ..bags.recorder import RecorderNode

    bag = fresh_dir(context) / "bags" / "flight"
    checks: list[tuple[bool, str]] = []
    with ros_domain(context.ros_domain_id):
        rclpy.init(args=[])
        recorder = probe = None
        try:
            recorder = RecorderNode(parameter_overrides=[
                Parameter("bag_folder", value=str(bag.parent)),
                Parameter("bag_path", value=bag.name), Parameter("topics", value=["test/u"]),
                Parameter("discovery_period_s", value=0.05)])
            probe = Node("unfinished_probe")
            pub = probe.create_publisher(Header, "/test/u", 10)
            executor = SingleThreadedExecutor()
            executor.add_node(recorder)
            executor.add_node(probe)
            deadline = time.monotonic() + 10.0
            sent = 0
            while recorder.message_counts().get("/test/u", 0) < 20 and \
                    time.monotonic() < deadline:
                if pub.get_subscription_count() >= 1:  # (best effort: until 20 arrived)
                    pub.publish(Header(frame_id=str(sent)))
                    sent += 1
                executor.spin_once(timeout_sec=0.01)
            executor.shutdown(timeout_sec=1.0)
            staging = recorder._sink.staging  # noqa: SLF001
            checks.append((recorder.message_counts().get("/test/u", 0) >= 20,
                           "20 messages recorded"))
            checks.append((not os.path.lexists(bag) and staging.is_dir(),
                           "nothing at bag_path while recording (a hidden directory beside "
                           "it)"))
            recorder.close()
            recorded = recorder.message_counts().get("/test/u", 0)  # all written by now
            got = [int(m.msg.frame_id) for m in read_bag(bag)]
            checks.append((len(got) == recorded and got == sorted(got),
                           f"closed: the bag reads end to end ({len(got)} messages)"))
            checks.append((not staging.exists(), "the hidden directory gone"))
        finally:
            for node in (recorder, probe):
                if node is not None:
                    getattr(node, "close", lambda: None)()
                    node.destroy_node()
            rclpy.try_shutdown()
    return expect("nothing at bag_path until the bag is finished, then the whole bag", checks)


CASES: tuple[FaultCase, ...] = (
    FaultCase("security.read_only_endpoints", "ros2 param set of a device, port, URL, file or "
              "bag path of each node (link.url, bus.port, dxl_port_link, px4.url, key files, "
              "scenario file, bag_path, bag_folder)",
              "refused naming the parameter (read-only), the configured value kept",
              read_only_endpoints),
    FaultCase("security.bag_path_escape", "a bag_path out of bag_folder ('..', absolute, a "
              "symbolic link out) for the recorder and the player; a bag whose storage file "
              "links out of it", "refused at start-up naming bag_path (exit 2; the linked "
                                 "file: exit 1), nothing made outside", bag_path_escape),
    FaultCase("security.unfinished_bag", "the bag looked at while the recorder records",
              "nothing at bag_path until the bag is finished and readable end to end",
              unfinished_bag),
)
