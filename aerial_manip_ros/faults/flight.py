"""A flight of the whole graph against the twin, for the faults that need all of it.

:class:`Flight` starts the twin and the four rig nodes as processes (:class:`..nodes.graph.Graph`
with ``config/twin.yaml`` and the case's overrides), a recorder, and a monitor node in this
process; arms, starts the mission, and gives the case what it needs to inject a fault and watch
the outcome: the twin's ``fault`` parameter, killing, stopping and restarting a node, the UAV
controller's services, its ``flight_state``, the true altitude of the UAV and the joint angles.
:meth:`Flight.finish` lands (if PX4 is still armed), stops the graph with Ctrl-C semantics and
checks that nothing was lost: every node that was not killed exited 0, the bag reads end to end,
no non-finite setpoint or joint effort is in it, and the twin closed the bus with every servo's
torque off.

Each flight runs in a process of its own (:func:`in_subprocess`): rclpy, the signals and the
children stay out of the caller's process (a test session, the campaign).
"""

from __future__ import annotations

import json
import math
import os
import pickle
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
import yaml
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import MultiDOFJointTrajectory

from ..bags.bagio import BagError, read_bag
from ..nodes.bringup import Monitor, arm_when_ready, start_recorder
from ..nodes.cdr import encode_point_reference
from ..nodes.common import (
    COMMAND_QOS,
    LATCHED_QOS,
    SENSOR_QOS,
    SpinThread,
    init_process,
    resolve_config_path,
)
from ..nodes.graph import Graph, node_config
from ..nodes.msgs import PointReference
from ..nodes.reference_node import ReferenceNodeConfig
from .base import CaseContext, Outcome

FLIGHT_TIMEOUT_S = 240.0
"""A flight case's process is killed after this long (a hung case is a failed case)."""

CHILDREN_FILE = "children.pids"

STOW_TOLERANCE_RAD = 0.15
"""At touchdown every joint within this of its stow angle counts as stowed."""


class Flight:
    """See the module docstring. Use :func:`in_subprocess` to run a function of a Flight."""

    def __init__(self, workdir: Path, overrides: dict | None = None) -> None:
        self.workdir = workdir
        files = [resolve_config_path("twin.yaml", "files")]
        if overrides:
            path = workdir / "overrides.yaml"
            path.write_text(yaml.safe_dump(overrides, sort_keys=False))
            files.append(path)
        init_process([])
        self.graph = Graph(files, workdir)
        self.spinner: SpinThread | None = None
        try:
            self._start(files)
        except BaseException:  # a graph half up: stopped, rclpy shut down, then the error
            self._abort()
            raise

    def _start(self, files: list[Path]) -> None:
        try:
            self.graph.start()
        finally:
            self.record_children()
        self.monitor = FaultMonitor()
        stow = node_config(ReferenceNodeConfig, "reference", files).stow.joints_rad
        self.monitor.stow_rad = list(stow) if stow is not None else []
        self.spinner = SpinThread(self.monitor, name="fault_monitor")
        self.killed: set[str] = set()
        self.notes: list[str] = []
        try:
            self.bag = start_recorder(self.graph, self.monitor)
        finally:
            self.record_children()
        self.monitor.wait_for(tuple(t for t, _ in Monitor.STREAMS), 60.0, self.graph)
        self.z_ground = self.monitor.z()
        arm_when_ready(self.graph, self.monitor, 0.05, 0.1)
        answer = self.monitor.call("start_mission")
        if not answer.success:
            raise RuntimeError(f"start_mission refused: {answer.message}")
        self.t_start = time.monotonic()
        self.finished: dict[str, Any] | None = None

    def _abort(self) -> None:
        if self.spinner is not None:
            self.spinner.stop()
        self.graph.stop()
        rclpy.try_shutdown()

    # -- watching ------------------------------------------------------------------------------

    def sleep(self, seconds: float) -> None:
        """Wait, raising if a node that was not killed exits meanwhile."""
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            self.graph.check(*[n for n in self.graph.processes if n not in self.killed])
            time.sleep(min(0.1, left))

    def altitude(self) -> float:
        """Height of the UAV above where it stood (m, the twin's truth)."""
        return self.monitor.z() - self.z_ground

    def min_altitude(self, seconds: float) -> float:
        """The lowest altitude over the next ``seconds``."""
        low = math.inf
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            low = min(low, self.altitude())
            self.sleep(0.05)
        return low

    def state(self) -> str:
        return self.monitor.flight_state

    def states_seen(self) -> list[str]:
        return [s for _, s in self.monitor.flight_states]

    def wait_state(self, states: tuple[str, ...], timeout_s: float) -> float | None:
        """Seconds until the flight state is one of ``states`` (None: not within the timeout)."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            if self.state() in states:
                return time.monotonic() - t0
            self.sleep(0.02)
        return None

    def diagnostic(self, suffix: str) -> dict[str, Any]:
        return self.monitor.diagnostic(suffix) or {}

    def px4(self) -> dict[str, Any]:
        return self.diagnostic("twin: px4")

    def fresh_px4(self, timeout_s: float = 5.0) -> dict[str, Any]:
        """The PX4 emulator's next status (the twin reports at 1 Hz: the one at hand may be up
        to a second old)."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            status = self.px4()
            if status.get("received_s", 0.0) > t0:
                return status
            self.sleep(0.02)
        raise RuntimeError(f"no status of the PX4 emulator within {timeout_s} s")

    def setpoints_received(self, seconds: float) -> int:
        """Setpoints the PX4 emulator received from the next status on, over at least
        ``seconds`` (between two fresh statuses)."""
        first = self.fresh_px4()
        self.sleep(seconds)
        last = self.fresh_px4()
        return int(last.get("setpoints_received", 0)) - int(first.get("setpoints_received", 0))

    # -- acting --------------------------------------------------------------------------------

    def inject(self, fault: str) -> None:
        """Set the twin's ``fault`` parameter (``mocap.dropout:1.0``, ``px4.rc_mode:POSCTL``…)."""
        reason = self.monitor.set_twin_fault(fault)
        if reason is not None:
            raise RuntimeError(f"the twin refused fault {fault!r}: {reason}")
        self.notes.append(f"t={time.monotonic() - self.t_start:.1f} s: {fault}")

    def call(self, service: str):
        return self.monitor.call(service)

    def kill(self, node: str, sig: int = signal.SIGKILL) -> None:
        """Send ``sig`` to a node's process (SIGKILL: no clean-up at all) and wait for its end."""
        process = self.graph.processes[node]
        process.send_signal(sig)
        process.wait(10.0)
        self.killed.add(node)
        log = self.workdir / "logs" / f"{node}.log"
        if log.exists():
            log.rename(log.with_suffix(f".killed{len(self.killed)}.log"))

    def restart(self, node: str) -> subprocess.Popen:
        """Start a killed node again, as its console script would."""
        self.killed.discard(node)
        try:
            return self.graph.start_node(node)
        finally:
            self.record_children()

    def record_children(self, extra: tuple[int, ...] = ()) -> None:
        """Write the pids of the graph's processes to ``children.pids``: the caller's process
        kills what is left of them if this one dies without its clean-up (see
        :func:`in_subprocess`)."""
        pids = [p.pid for p in self.graph.processes.values()] + list(extra)
        (self.workdir / CHILDREN_FILE).write_text(" ".join(map(str, pids)))

    def freeze(self, node: str, seconds: float) -> None:
        """SIGSTOP a node for ``seconds`` (a hung process), then SIGCONT."""
        process = self.graph.processes[node]
        process.send_signal(signal.SIGSTOP)
        try:
            self.sleep(seconds)
        finally:
            process.send_signal(signal.SIGCONT)

    # -- the end -------------------------------------------------------------------------------

    def land_and_wait(self, timeout_s: float = 30.0) -> dict[str, Any]:
        """``land`` unless PX4 is disarmed already, then wait for the disarm; whether the arm
        was stowed then, and the answer."""
        answer = None
        if self.px4().get("armed") == "True" and self.state() not in ("landing", "killed"):
            answer = self.call("land")
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s and self.px4().get("armed") != "False":
            self.sleep(0.1)
        landed = self.px4().get("armed") == "False"
        eta = self.monitor.joints()
        stow = self.monitor.stow_rad
        stowed = eta is not None and len(stow) == len(eta) and all(
            abs(a - b) <= STOW_TOLERANCE_RAD for a, b in zip(eta, stow, strict=True))
        return {"land": None if answer is None else answer.message, "landed": landed,
                "landed_after_s": time.monotonic() - t0,
                "eta_at_touchdown": None if eta is None else [round(e, 3) for e in eta],
                "stowed": stowed}

    def finish(self) -> dict[str, Any]:
        """Land, stop the graph, check what was lost (see the module docstring)."""
        if self.finished is not None:
            return self.finished
        landing = {}
        try:
            landing = self.land_and_wait()
        except Exception as err:  # noqa: BLE001 (reported, the stop goes on)
            landing = {"landed": False, "error": str(err)}
        events = list(self.monitor.events)
        self.spinner.stop()
        codes = self.graph.stop()
        rclpy.try_shutdown()
        lost = []
        unclean = {k: v for k, v in codes.items() if v != 0 and k not in self.killed}
        if unclean:
            lost.append(f"nodes exited uncleanly: {unclean}")
        lost += bag_losses(self.bag)
        twin_log = (self.workdir / "logs" / "twin.log").read_text(errors="replace")
        if "every servo's torque off" not in twin_log:
            lost.append("the twin closed the bus with a servo's torque on (or did not say)")
        self.finished = {**landing, "events": events, "exit_codes": codes, "lost": lost,
                         "states": self.states_seen(), "notes": self.notes}
        return self.finished


def bag_losses(bag: Path) -> list[str]:
    """What the bag lost: unreadable past some point, or a non-finite command in it."""
    checks = {"setpoint/thrust": lambda m: [m.wrench.force.z],
              "setpoint/attitude": lambda m: [m.quaternion.w, m.quaternion.x,
                                              m.quaternion.y, m.quaternion.z],
              "joint_states": lambda m: list(m.effort) + list(m.position)}
    counts: dict[str, int] = {}
    bad: dict[str, int] = {}
    try:
        for m in read_bag(bag):
            counts[m.topic] = counts.get(m.topic, 0) + 1
            short = m.topic.lstrip("/")
            if short in checks and not all(math.isfinite(v) for v in checks[short](m.msg)):
                bad[short] = bad.get(short, 0) + 1
    except BagError as err:
        return [f"bag: {err}"]
    lost = [f"{n} non-finite {topic} messages in the bag" for topic, n in bad.items()]
    if not counts.get("/odom"):
        lost.append("bag: no odometry recorded")
    return lost


class FaultMonitor(Monitor):
    """The bring-up's monitor, plus the flight state, the truth and the twin's faults."""

    def __init__(self) -> None:
        super().__init__()
        self.flight_state = ""
        self.flight_states: list[tuple[float, str]] = []
        self._z = math.nan
        self._eta: list[float] | None = None
        self.stow_rad: list[float] = []  # the reference's stow.joints_rad (Flight sets it)
        self.create_subscription(String, "flight_state", self._on_state, LATCHED_QOS)
        self.create_subscription(Odometry, "twin/odom_truth", self._on_truth, SENSOR_QOS)
        self.create_subscription(JointState, "joint_states", self._on_joints, SENSOR_QOS)
        self._set_params = self.create_client(SetParameters, "twin/set_parameters")
        self._p = np.full(3, math.nan)
        self._uav_ref_pub = self.create_publisher(MultiDOFJointTrajectory, "reference/uav",
                                                  COMMAND_QOS)

    def publish_uav_reference_offset(self, dx_m: float) -> None:
        """One UAV reference ``dx_m`` along x from where the UAV truly is, at rest (a
        reference that jumps), stamped now."""
        now = self.get_clock().now().nanoseconds * 1e-9
        self._uav_ref_pub.publish(encode_point_reference(PointReference(
            now, self._p + np.array([dx_m, 0.0, 0.0]), np.zeros(3), np.zeros(3), 0.0, 0.0,
            0.0), "base_link"))

    def _on_state(self, msg: String) -> None:
        self.flight_state = msg.data
        self.flight_states.append((time.monotonic(), msg.data))

    def _on_truth(self, msg: Odometry) -> None:
        p = msg.pose.pose.position
        self._z = p.z
        self._p = np.array([p.x, p.y, p.z])

    def _on_joints(self, msg: JointState) -> None:
        self._eta = list(msg.position)

    def z(self) -> float:
        deadline = time.monotonic() + 10.0
        while math.isnan(self._z) and time.monotonic() < deadline:
            time.sleep(0.05)
        return self._z

    def joints(self) -> list[float] | None:
        return self._eta

    def set_twin_fault(self, fault: str) -> str | None:
        """Set the twin's ``fault`` parameter; None when accepted, else the reason."""
        if not self._set_params.wait_for_service(timeout_sec=10.0):
            return "the twin's parameter service is not available"
        value = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=fault)
        future = self._set_params.call_async(SetParameters.Request(
            parameters=[Parameter(name="fault", value=value)]))
        deadline = time.monotonic() + 10.0
        while not future.done():
            if time.monotonic() > deadline:
                return "no answer within 10 s"
            time.sleep(0.01)
        result = future.result().results[0]
        return None if result.successful else result.reason


def in_subprocess(function: Callable[..., Outcome], *args: Any, overrides: dict | None = None
                  ) -> Callable[[CaseContext], Outcome]:
    """A case's ``run`` that flies ``function(flight, *args)`` in a process of its own (a
    module-level function: it is found again by name there); the Outcome comes back through a
    file; a process that hangs is killed after FLIGHT_TIMEOUT_S."""

    def run(context: CaseContext) -> Outcome:
        spec = context.workdir / "case.pickle"
        result = context.workdir / "outcome.json"
        spec.write_bytes(pickle.dumps((function.__module__, function.__qualname__, args,
                                        overrides)))
        env = dict(os.environ, ROS_DOMAIN_ID=str(context.ros_domain_id),
                   ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
        with open(context.workdir / "case.log", "wb") as log:
            try:
                code = subprocess.run([sys.executable, "-m", __name__, str(context.workdir)],
                                      stdout=log, stderr=subprocess.STDOUT, env=env,
                                      timeout=FLIGHT_TIMEOUT_S).returncode
            except subprocess.TimeoutExpired:
                return Outcome(f"the flight hung (killed after {FLIGHT_TIMEOUT_S:.0f} s)", False,
                               ["the flight did not end"])
            finally:  # also on an interrupt: no node of the flight outlives it
                left = kill_children(context.workdir / CHILDREN_FILE)
        if left:
            return Outcome(f"the flight left {len(left)} node processes running (killed)",
                           False, [f"processes left: {left}"])
        if not result.exists():
            tail = (context.workdir / "case.log").read_text(errors="replace")[-1500:]
            return Outcome(f"the flight process ended with status {code} without an outcome: "
                           f"{tail}", False)
        data = json.loads(result.read_text())
        return Outcome(data["observed"], data["passed"], data["lost"], data["details"])

    return run


LOG_EXCERPT_LINES = 12
"""Lines of each node's log a crashed flight reports (its warnings, errors and PX4's texts)."""


_EXCEPTION_LINE = re.compile(r"[A-Za-z_][\w.]*(Error|Exception|Interrupt): ")


def log_excerpt(logs: Path) -> dict[str, list[str]]:
    """The last warnings, errors and PX4 status texts of each node's log in ``logs``: what a
    crashed flight's report shows of why."""
    excerpt = {}
    for log in sorted(logs.glob("*.log")) if logs.is_dir() else ():
        lines = [line.strip() for line in log.read_text(errors="replace").splitlines()
                 if line.startswith(("[WARN", "[ERROR", "[FATAL")) or "PX4:" in line
                 or "mission" in line or "Traceback" in line or _EXCEPTION_LINE.match(line)]
        if lines:
            excerpt[log.stem] = lines[-LOG_EXCERPT_LINES:]
    return excerpt


def kill_children(pids_file: Path) -> list[int]:
    """SIGKILL the processes listed in ``pids_file`` that still run this package's code; the
    pids killed."""
    if not pids_file.exists():
        return []
    killed = []
    for pid in map(int, pids_file.read_text().split()):
        try:
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            continue  # gone
        if b"aerial_manip_ros" not in cmdline:
            continue  # the pid was reused
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            continue
        killed.append(pid)
    return killed


def _main(workdir: str) -> int:
    import importlib

    out = Path(workdir)
    module, qualname, args, overrides = pickle.loads((out / "case.pickle").read_bytes())
    function = getattr(importlib.import_module(module), qualname)
    flight = None
    try:
        flight = Flight(out, overrides)
        outcome = function(flight, *args)
        end = flight.finish()
        outcome.lost = list(outcome.lost) + end["lost"]
        outcome.details = {**outcome.details, **{k: v for k, v in end.items() if k != "lost"}}
    except Exception as err:  # a flight that failed to start or crashed: a failed outcome
        import traceback

        lost = []
        if flight is not None:
            try:
                lost = flight.finish()["lost"]
            except Exception as stop_err:  # noqa: BLE001
                lost = [f"the graph did not stop cleanly: {stop_err}"]
        outcome = Outcome(f"crashed: {type(err).__name__}: {str(err).splitlines()[0]}", False,
                          lost, {"traceback": traceback.format_exc(),
                                 "states": [] if flight is None else flight.states_seen(),
                                 "log_excerpt": log_excerpt(out / "logs")})
    (out / "outcome.json").write_text(json.dumps({
        "observed": outcome.observed, "passed": outcome.passed, "lost": outcome.lost,
        "details": outcome.details}, default=str, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(_main(sys.argv[1]))
