"""Start the whole graph as separate processes, as a launch file would, without ``launch``.

:class:`Graph` starts each node as its console script does (``python -m aerial_manip_ros.entry
<script>``: a stop signal counts from the first instant) with ``--ros-args --params-file`` for
every parameter file, a namespace, and its output in ``<out>/logs/<node>.log``;
:meth:`Graph.stop` sends SIGINT (Ctrl-C, the clean shutdown of every node), then SIGTERM, then
SIGKILL to any process still running — to the twin last.

A parameter file with a ``twin`` section brings the twin up first; such a graph is local, so the
MAVLink port and the bus pseudo-terminal are moved to a free loopback port and a path in the run
directory, and two twin graphs can run side by side; the link is signed with a fresh key of the
run (``<out>/mavlink_signing.key``, mode 0600).
"""

from __future__ import annotations

import os
import random
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from rclpy.node import Node
from rclpy.parameter import Parameter

from ..core.errors import ConfigError
from .ros_params import ParamBinding

NODES = ("twin", "mocap", "arm_controller", "reference", "uav_controller")
"""Start order: the hardware (or its twin) first, the consumers of its streams after."""

SCRIPTS = {**{n: n for n in NODES}, "recorder": "aerial-manip-record"}
"""Each node's console script (:data:`aerial_manip_ros.entry.SCRIPTS`)."""


def node_sections(params: dict, node: str, namespace: str = "") -> dict:
    """The ``ros__parameters`` of ``node`` in a parameter file's mapping (``/**``, ``/**/node``,
    ``node`` and ``/<ns>/node`` sections, merged in that order)."""
    fq = f"{namespace.rstrip('/')}/{node}" if namespace else f"/{node}"
    merged: dict = {}
    for key in ("/**", f"/**/{node}", node, f"/{node}", fq):
        section = params.get(key)
        if isinstance(section, dict):
            merged = _merge(merged, section.get("ros__parameters") or {})
    return merged


def _merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def flatten(tree: dict, prefix: str = "") -> dict[str, Any]:
    out = {}
    for k, v in tree.items():
        name = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, dict):
            out.update(flatten(v, name))
        else:
            out[name] = v
    return out


def read_yaml(path: Path) -> dict:
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise ConfigError("<file>", str(path), f"cannot read: {err.strerror}") from None
    except yaml.YAMLError as err:
        raise ConfigError("<file>", str(path), f"not valid YAML: {err}") from None
    if not isinstance(data, dict):
        raise ConfigError("<file>", str(path), "expected a ROS parameter file (a mapping)")
    return data


def node_config(cls: type, node: str, files: list[Path], namespace: str = "") -> Any:
    """The configuration ``node`` would start with from ``files``, validated by the same
    binding (needs an initialized rclpy context)."""
    values: dict = {}
    for path in files:
        values = _merge(values, node_sections(read_yaml(path), node, namespace))
    overrides = [Parameter(k, value=v) for k, v in flatten(values).items()]
    probe = Node(f"{node}_config_probe", parameter_overrides=overrides,
                 start_parameter_services=False)
    try:
        binding = ParamBinding(probe, cls)
        binding.check_undeclared()
        return binding.config
    finally:
        probe.destroy_node()


_PORT_RANGE_FILE = Path("/proc/sys/net/ipv4/ip_local_port_range")


def free_udp_port(rng: random.Random | None = None) -> int:
    """A loopback UDP port nobody holds now, below the kernel's ephemeral range: a port bound
    later (the link binds it seconds after the twin starts) is not taken meanwhile as the
    automatic source port of some other socket, as a port handed out by bind(0) can be."""
    rng = rng or random.SystemRandom()
    try:
        low = int(_PORT_RANGE_FILE.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        low = 0
    for _ in range(100) if low > 11000 else ():
        port = rng.randrange(10000, low)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # no such range here
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Graph:
    """The graph's processes; ``files``: ROS parameter files, later ones override earlier."""

    files: list[Path]
    out: Path
    namespace: str = ""
    nodes: tuple[str, ...] | None = None  # default: every node with a section, in start order
    processes: dict[str, subprocess.Popen] = field(default_factory=dict)
    run_files: list[Path] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.files = [Path(f).resolve() for f in self.files]
        merged: dict = {}
        for path in self.files:
            merged = _merge(merged, read_yaml(path))
        self.has_twin = bool(node_sections(merged, "twin", self.namespace))
        if self.nodes is None:
            self.nodes = tuple(n for n in NODES if n != "twin" or self.has_twin)
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "logs").mkdir(exist_ok=True)
        self.run_files = list(self.files)
        if self.has_twin:
            self.run_files.append(self._local_wiring())

    def _local_wiring(self) -> Path:
        """A parameter file that puts the twin's MAVLink and bus on private local endpoints,
        the link signed (MAVLink 2 signing, as on the rig) with a key of this run."""
        port = free_udp_port()
        pty = str(self.out.resolve() / "ttyDXL")
        key = self.out.resolve() / "mavlink_signing.key"
        key.unlink(missing_ok=True)
        fd = os.open(key, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(os.urandom(32))
        wiring = {
            "/**/twin": {"ros__parameters": {"dxl_port_link": pty, "px4": {
                "url": f"udpout:127.0.0.1:{port}", "signing_key_file": str(key)}}},
            "/**/uav_controller": {"ros__parameters": {"link": {
                "url": f"udpin:127.0.0.1:{port}", "signing_key_file": str(key)}}},
            "/**/arm_controller": {"ros__parameters": {"bus": {"port": pty}}},
        }
        path = self.out / "local_wiring.yaml"
        path.write_text("# written by the bring-up: this run's private loopback endpoints\n"
                        + yaml.safe_dump(wiring, sort_keys=False))
        return path

    def command(self, node: str, extra_files: list[Path] = (), name: str | None = None
                ) -> list[str]:
        """The command line of ``node`` (renamed to ``name`` if given)."""
        args = [sys.executable, "-m", "aerial_manip_ros.entry", SCRIPTS[node], "--ros-args"]
        for path in [*self.run_files, *extra_files]:
            args += ["--params-file", str(path)]
        if self.namespace:
            args += ["-r", f"__ns:={self.namespace}"]
        if name is not None:
            args += ["-r", f"__node:={name}"]
        return args

    def start_node(self, node: str, extra_files: list[Path] = (), name: str | None = None
                   ) -> subprocess.Popen:
        env = dict(os.environ)
        env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        env["PYTHONUNBUFFERED"] = "1"
        log = open(self.out / "logs" / f"{name or node}.log", "wb")  # noqa: SIM115 (the child's)
        process = subprocess.Popen(self.command(node, extra_files, name), stdout=log,
                                   stderr=subprocess.STDOUT, env=env, start_new_session=True)
        log.close()
        self.processes[name or node] = process
        return process

    def start(self) -> None:
        for node in self.nodes:
            self.start_node(node)
            if node == "twin":
                self._wait_for_port()

    def _wait_for_port(self, timeout_s: float = 30.0) -> None:
        pty = self.out / "ttyDXL"
        deadline = time.monotonic() + timeout_s
        while not pty.exists():
            self.check("twin")
            if time.monotonic() > deadline:
                raise RuntimeError(f"the twin did not come up within {timeout_s} s "
                                   f"(see {self.out / 'logs' / 'twin.log'})")
            time.sleep(0.1)

    def check(self, *names: str) -> None:
        """Raise if a process has exited."""
        for name in names or tuple(self.processes):
            code = self.processes[name].poll()
            if code is not None:
                log = (self.out / "logs" / f"{name}.log").read_text(errors="replace")[-2000:]
                raise RuntimeError(f"node {name} exited with status {code}:\n{log}")

    def alive(self) -> dict[str, bool]:
        return {name: p.poll() is None for name, p in self.processes.items()}

    def stop(self, timeout_s: float = 15.0) -> dict[str, int]:
        """Ctrl-C every node (consumers first) and wait, escalating to SIGTERM, then SIGKILL;
        the twin last, so that the drivers make the hardware safe (the arm's torque off) while
        it is still there. The exit statuses."""
        rest = [name for name in reversed(list(self.processes)) if name != "twin"]
        for group in (rest, [name for name in self.processes if name == "twin"]):
            self._stop(group, timeout_s)
        return {name: p.wait() for name, p in self.processes.items()}

    def _stop(self, names: list[str], timeout_s: float) -> None:
        processes = [self.processes[name] for name in names]
        for process in processes:
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        deadline = time.monotonic() + timeout_s
        for sig in (signal.SIGTERM, signal.SIGKILL):
            for process in processes:
                try:
                    process.wait(max(0.1, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    process.send_signal(sig)
            deadline = time.monotonic() + 5.0
