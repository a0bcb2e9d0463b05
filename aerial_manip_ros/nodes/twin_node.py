"""The twin node: the hardware of the rig, played by MuJoCo in real time.

It is not part of the rig's software: it stands where the vehicle, the MOCAP system and the
OpenCR bus are, and the rig's nodes reach it through the same interfaces as the hardware:

- PX4: MAVLink over UDP (:class:`~aerial_manip_ros.twin.px4_emulator.Px4Emulator`);
- the XM430 servos: Dynamixel Protocol 2.0 on a pseudo-terminal, linked at ``dxl_port_link``
  (like /dev/ttyACM0; :class:`~aerial_manip_ros.twin.dxl_emulator.DxlBusEmulator`);
- MOCAP: geometry_msgs/PoseStamped on ``mocap/pose`` at 120 Hz, as vrpn_mocap or natnet_ros2
  publish it, stamped at the capture time, with configurable noise, latency and dropouts
  (random ones, and ``twin/mocap_enabled`` (std_srvs/SetBool) to cut the stream at will).

Faults, one injection per set of the string parameter ``fault`` (what the fault campaign
uses; the parameter then holds the last injection, a bad value is refused naming it)::

    ros2 param set /twin fault "mocap.dropout:1.0"

``<target>.<name>[:<arg>]``, target ``mocap`` (:class:`MocapFaults`: ``dropout:<s>``,
``jump:<m>``, ``nan_quaternion``, ``freeze:<s>``, ``backwards:<s>``, ``half_rate:<s>``,
``offset:<m>``, ``clear``), ``px4`` (``Px4Emulator.inject(name, arg)``) or ``bus``
(``DxlBusEmulator.inject(name, arg)``); ``arg`` goes to the emulators as the text after the
colon (None without one). Each injection is logged (INFO) and counted in the ``faults``
diagnostics status; the active MOCAP faults are in the ``mocap`` status (WARN).

For evaluation only it publishes the truth: ``twin/odom_truth`` (nav_msgs/Odometry of the base)
and ``twin/ee_truth`` (geometry_msgs/PointStamped of the end-effector). Until a servo's torque
goes on, the arm rests on a stand (a joint PD at its start angles), as on the bench.
"""

from __future__ import annotations

import heapq
import math
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from geometry_msgs.msg import PointStamped, PoseStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_srvs.srv import SetBool

from ..core.errors import ConfigError
from ..core.params import param, require, section
from ..core.rotations import quat_multiply, quat_normalize
from ..twin.dxl_emulator import DxlBusEmulator, DxlBusEmulatorConfig
from ..twin.plant import TwinPlant
from ..twin.px4_emulator import Px4Emulator, Px4EmulatorConfig
from ..twin.realtime import RealtimeTwin
from ..twin.scenario import PlantConfig
from .common import (
    ERROR,
    OK,
    SENSOR_PUB_QOS,
    WARN,
    Diagnostics,
    RateMeter,
    ros_now_s,
    run_node,
    s_to_stamp,
    status,
)
from .msgs import BASE_FRAME, WORLD_FRAME, OdometrySample, odometry_msg, quat_msg
from .ros_params import ParamBinding


@dataclass(frozen=True)
class MocapSimConfig:
    """The simulated MOCAP system."""

    rate_hz: float = param(120.0, units="Hz", positive=True, max=1000.0, read_only=True,
                           description="pose rate")
    position_noise_m: float = param(0.001, units="m", min=0.0, description="σ per axis")
    attitude_noise_rad: float = param(0.0087, units="rad", min=0.0,
                                      description="σ per axis of a small rotation")
    latency_s: float = param(0.004, units="s", min=0.0, max=0.5,
                             description="capture to publication")
    dropout_probability: float = param(0.0, min=0.0, max=1.0,
                                       description="chance that a sample is lost")
    frame_id: str = param("world", description="header.frame_id of the poses")
    seed: int = param(0, min=0, read_only=True, description="noise seed")


@dataclass(frozen=True)
class TwinServoConfig:
    """One servo of the emulated bus."""

    servo_id: int = param(1, min=0, max=252, read_only=True, description="DYNAMIXEL ID")
    joint: int = param(0, min=0, read_only=True, description="joint index in the plant")
    zero_offset_ticks: int = param(2048, units="tick", read_only=True,
                                   description="Present Position at η = 0")
    direction: int = param(1, min=-1, max=1, read_only=True,
                           description="+1: servo and joint turn the same way, -1: opposite")


_SERVOS = (TwinServoConfig(1, 0, 2048, 1), TwinServoConfig(2, 1, 2048, 1),
           TwinServoConfig(3, 2, 2048, 1))


@dataclass(frozen=True)
class TwinNodeConfig:
    physics_hz: float = param(1000.0, units="Hz", min=250.0, read_only=True,
                              description="MuJoCo step rate")
    truth_rate_hz: float = param(50.0, units="Hz", positive=True, read_only=True,
                                 description="rate of twin/odom_truth and twin/ee_truth")
    dxl_port_link: str = param("/tmp/aerial_manip_ros/ttyDXL", read_only=True,
                               description="symlink made to the bus pseudo-terminal")
    stand_kp: float = param(8.0, units="N·m/rad", min=0.0, read_only=True,
                            description="stiffness of the arm's stand before torque-on")
    stand_kd: float = param(0.4, units="N·m·s/rad", min=0.0, read_only=True,
                            description="damping of the arm's stand")
    stop_grace_s: float = param(1.0, units="s", min=0.0, max=10.0, read_only=True, description=(
        "on a stop (Ctrl-C, SIGTERM), keep the bus and PX4's link served, the physics running, "
        "up to this long while a client still talks (the arm controller turning its torque "
        "off on the same Ctrl-C), then close; 0: close at once"))
    plant: PlantConfig = section(PlantConfig)
    mocap: MocapSimConfig = section(MocapSimConfig)
    px4: Px4EmulatorConfig = section(Px4EmulatorConfig)
    dxl: DxlBusEmulatorConfig = section(DxlBusEmulatorConfig)
    servos: tuple[TwinServoConfig, ...] = param(_SERVOS, read_only=True,
                                                description="the servos on the bus")

    def __post_init__(self) -> None:
        ids = [s.servo_id for s in self.servos]
        require(len(set(ids)) == len(ids), "servos", ids, "servo ids must be unique")


STOP_QUIET_S = 0.25
"""How long the clients must have sent nothing for the stop's grace to end early (the arm's bus
cycles at 100 Hz, the flight controller's setpoints at 50 Hz and more)."""
_GRACE_POLL_S = 0.02


def small_rotation_quat(rotvec: np.ndarray) -> np.ndarray:
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.array([1.0, 0.0, 0.0, 0.0])
    axis = rotvec / angle
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def mocap_measurement(p_W_B: np.ndarray, quat_W_B_wxyz: np.ndarray, cfg: MocapSimConfig,
                      rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """What the simulated MOCAP reports for the true pose: the position with white noise of σ
    ``position_noise_m`` per axis (m), the attitude turned by a small rotation of σ
    ``attitude_noise_rad`` per axis (in the body), as (p in m, q (w, x, y, z))."""
    p = p_W_B + rng.normal(0.0, cfg.position_noise_m, 3)
    dq = small_rotation_quat(rng.normal(0.0, cfg.attitude_noise_rad, 3))
    return p, quat_normalize(quat_multiply(quat_W_B_wxyz, dq))


# -- fault injection -------------------------------------------------------------------------

FAULT_PARAMETER = "fault"
FAULT_TARGETS = ("mocap", "px4", "bus")
FAULT_SYNTAX = ("<target>.<name>[:<arg>], target one of mocap, px4, bus; e.g. "
                "mocap.dropout:1.0, mocap.nan_quaternion, mocap.clear")


@dataclass(frozen=True)
class FaultRequest:
    """One value of the ``fault`` parameter: ``<target>.<name>[:<arg>]``."""

    target: str
    name: str
    arg: str | None  # the text after the colon, None without one

    def __str__(self) -> str:
        return f"{self.target}.{self.name}" + ("" if self.arg is None else f":{self.arg}")


def parse_fault(value: str) -> FaultRequest:
    """The request of a ``fault`` value; ValueError naming what is wrong with it."""
    head, colon, arg = str(value).strip().partition(":")
    target, dot, name = head.partition(".")
    if not dot or not name or target not in FAULT_TARGETS:
        raise ValueError(f"{value!r} is not {FAULT_SYNTAX}")
    if colon and not arg.strip():
        raise ValueError(f"{value!r}: nothing after the ':'")
    return FaultRequest(target, name, arg.strip() if colon else None)


MOCAP_FAULTS = {
    "dropout": "no pose for <s> s",
    "jump": "the next pose displaced by <m> m along x_W (one frame)",
    "nan_quaternion": "the next pose with a NaN quaternion (one frame)",
    "freeze": "the pose of the next capture repeated, bit for bit with new stamps, for <s> s",
    "backwards": ("the stamps step back by <s> s and stay behind, as after a MOCAP server "
                  "restart; clear steps them forward again"),
    "half_rate": "every other pose dropped for <s> s (120 Hz becomes 60 Hz)",
    "offset": ("every pose displaced by <m> m more along x_W from now on (a sustained jump: "
               "the rigid body re-defined); clear ends it"),
    "clear": "end every MOCAP fault",
}
"""The MOCAP faults of :class:`MocapFaults`: name → what it does."""
_MOCAP_DURATIONS = ("dropout", "freeze", "backwards", "half_rate")
_MOCAP_DISTANCES = ("jump", "offset")


def _mocap_argument(name: str, arg: str | None) -> float:
    """The number a MOCAP fault takes (s or m), 0 for those that take none."""
    if name not in MOCAP_FAULTS:
        raise ValueError(f"unknown MOCAP fault {name!r}: one of {', '.join(MOCAP_FAULTS)}")
    if name not in _MOCAP_DURATIONS + _MOCAP_DISTANCES:
        if arg is not None:
            raise ValueError(f"mocap.{name} takes no argument (got {arg!r})")
        return 0.0
    what = "a duration in s > 0" if name in _MOCAP_DURATIONS else "a distance in m ≠ 0"
    try:
        value = float(arg) if arg is not None else math.nan
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or value == 0.0 or (name in _MOCAP_DURATIONS and value < 0.0):
        raise ValueError(f"mocap.{name} needs {what}, e.g. mocap.{name}:1.0 (got {arg!r})")
    return value


class MocapFaults:
    """The MOCAP faults the twin plays (:data:`MOCAP_FAULTS`), applied to every captured pose
    on its way out. Times are those of the captures' stamps (s, the twin's ROS clock);
    thread-safe: injected from an executor thread, applied in the physics thread."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._reset()

    def _reset(self) -> None:
        self._until_s = dict.fromkeys(("dropout", "freeze", "half_rate"), -math.inf)
        self._frozen: tuple[np.ndarray, np.ndarray] | None = None
        self._half_count = 0
        self._jump_m = 0.0  # pending for the next pose
        self._nan_pending = False
        self._stamp_back_s = 0.0
        self._offset_m = 0.0

    def inject(self, name: str, arg: str | None, now_s: float) -> str:
        """Start fault ``name`` at ``now_s`` (s); what it does, in words. ValueError for an
        unknown name or a bad argument (nothing changes then)."""
        value = _mocap_argument(name, arg)
        with self._lock:
            if name == "clear":
                self._reset()
                return "every MOCAP fault ended"
            if name in self._until_s:
                self._until_s[name] = now_s + value
                if name == "freeze":
                    self._frozen = None  # the pose of the next capture
                elif name == "half_rate":
                    self._half_count = 0
            elif name == "jump":
                self._jump_m = value
            elif name == "nan_quaternion":
                self._nan_pending = True
            elif name == "backwards":
                self._stamp_back_s += value
            else:  # offset
                self._offset_m += value
        return MOCAP_FAULTS[name].replace("<s>", f"{value:g}").replace("<m>", f"{value:g}")

    def apply(self, stamp_s: float, p: np.ndarray, q_wxyz: np.ndarray
              ) -> tuple[float, np.ndarray, np.ndarray] | None:
        """The pose the MOCAP sends for a capture at ``stamp_s`` (stamp in s, p in m, q (w, x,
        y, z)), or None when it sends nothing."""
        with self._lock:
            if stamp_s < self._until_s["dropout"]:
                return None
            if stamp_s < self._until_s["half_rate"]:
                self._half_count += 1
                if self._half_count % 2 == 0:
                    return None
            if stamp_s < self._until_s["freeze"]:
                if self._frozen is None:
                    self._frozen = (p.copy(), q_wxyz.copy())
                p, q_wxyz = self._frozen[0].copy(), self._frozen[1].copy()
            else:
                self._frozen = None
            shift = self._offset_m + self._jump_m
            if shift:
                p = p + np.array([shift, 0.0, 0.0])
            self._jump_m = 0.0
            if self._nan_pending:
                q_wxyz = np.full(4, math.nan)
                self._nan_pending = False
            return stamp_s - self._stamp_back_s, p, q_wxyz

    def active(self, now_s: float) -> list[str]:
        """The faults in force at ``now_s`` (s), in words, for diagnostics."""
        with self._lock:
            out = [f"{name} ({until - now_s:.1f} s left)"
                   for name, until in self._until_s.items() if until > now_s]
            if self._jump_m:
                out.append(f"jump of {self._jump_m:g} m pending")
            if self._nan_pending:
                out.append("NaN quaternion pending")
            if self._stamp_back_s:
                out.append(f"stamps {self._stamp_back_s:g} s back")
            if self._offset_m:
                out.append(f"offset {self._offset_m:g} m")
            return out


class TwinNode(Node):
    def __init__(self, **node_options) -> None:
        """``node_options``: rclpy Node keyword arguments (namespace, …)."""
        super().__init__("twin", **node_options)
        self.params = ParamBinding(self, TwinNodeConfig, live=("mocap",))
        self._declare_fault_parameter()
        self.params.check_undeclared()
        cfg: TwinNodeConfig = self.params.config
        self._rng = np.random.default_rng(cfg.mocap.seed)
        plant = TwinPlant(timestep_s=1.0 / cfg.physics_hz, mass_scale=cfg.plant.mass_scale,
                          inertia_scale=cfg.plant.inertia_scale)
        plant.place(np.array(cfg.plant.start_position_m), cfg.plant.start_yaw_rad,
                    np.array(cfg.plant.initial_eta_rad), on_ground=cfg.plant.on_ground)
        self.twin = RealtimeTwin(plant, physics_hz=cfg.physics_hz)
        self.px4 = Px4Emulator(cfg.px4, self.twin)
        self.dxl = DxlBusEmulator(cfg.dxl, self.twin, {
            s.servo_id: (s.joint, s.zero_offset_ticks, s.direction) for s in cfg.servos})
        self._stand_eta = np.array(cfg.plant.initial_eta_rad)
        self.twin.add_loop(cfg.physics_hz, self._stand, name="arm_stand")
        self.twin.add_loop(cfg.mocap.rate_hz, self._capture, name="mocap")
        self.twin.add_loop(cfg.truth_rate_hz, self._capture_truth, name="truth")

        self._pose_pub = self.create_publisher(PoseStamped, "mocap/pose", SENSOR_PUB_QOS)
        self._truth_pub = self.create_publisher(Odometry, "twin/odom_truth", SENSOR_PUB_QOS)
        self._ee_pub = self.create_publisher(PointStamped, "twin/ee_truth", SENSOR_PUB_QOS)
        self.create_service(SetBool, "twin/mocap_enabled", self._set_mocap_enabled)
        self._mocap_enabled = True
        self._queue: list[tuple[float, int, object]] = []  # (release time, seq, message)
        self._seq = 0
        self._cv = threading.Condition()
        self._stop = threading.Event()
        self._published = RateMeter()
        self._dropped = 0
        self.mocap_faults = MocapFaults()
        self._dropped_by_faults = 0
        self._injections = 0
        self._last_injection = ("", math.nan)  # (the request, when: ROS time in s)

        self.twin.start()
        self.px4.start()
        self.dxl.start()
        self._link_port(cfg.dxl_port_link)
        self._sender = threading.Thread(target=self._send_loop, name="mocap_sender",
                                        daemon=True)
        self._sender.start()
        Diagnostics(self, self._diagnostics)
        self.get_logger().info(f"twin up: bus at {cfg.dxl_port_link} -> {self.dxl.port_path}, "
                               f"MAVLink {cfg.px4.url}")

    # -- the arm's stand, MOCAP and truth (physics thread) -------------------------------------

    def _stand(self, t_s: float, plant: TwinPlant) -> bool:
        """The stand's joint PD; ended (True) once a servo's torque is on."""
        if self.dxl.any_torque_enabled():
            return True
        cfg = self.params.config
        state = self.twin.snapshot()
        plant.set_joint_torques(cfg.stand_kp * (self._stand_eta - state.eta_rad)
                                - cfg.stand_kd * state.eta_dot_rad_s)
        return False

    def _capture(self, t_s: float, plant: TwinPlant) -> None:
        cfg = self.params.config.mocap
        if not self._mocap_enabled or self._rng.random() < cfg.dropout_probability:
            self._dropped += 1
            return
        state = self.twin.snapshot()
        p, q = mocap_measurement(state.p_W_B, state.quat_W_B_wxyz, cfg, self._rng)
        stamp = ros_now_s(self)  # captured now: the physics thread is where the vehicle is
        sent = self.mocap_faults.apply(stamp, p, q)
        if sent is None:
            self._dropped_by_faults += 1
            return
        stamp, p, q = sent
        msg = PoseStamped()
        msg.header.stamp = s_to_stamp(stamp)
        msg.header.frame_id = cfg.frame_id
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = map(float, p)
        msg.pose.orientation = quat_msg(q)
        self._enqueue(time.monotonic() + cfg.latency_s, msg)

    def _capture_truth(self, t_s: float, plant: TwinPlant) -> None:
        state = self.twin.snapshot()
        stamp = ros_now_s(self)
        odom = odometry_msg(OdometrySample(stamp, state.p_W_B, state.quat_W_B_wxyz,
                                           state.v_W_B, state.omega_B, np.zeros((6, 6)),
                                           np.zeros((6, 6))), WORLD_FRAME, BASE_FRAME)
        ee = PointStamped()
        ee.header.stamp = odom.header.stamp
        ee.header.frame_id = WORLD_FRAME
        ee.point.x, ee.point.y, ee.point.z = map(float, state.p_W_E)
        release = time.monotonic()
        self._enqueue(release, odom)
        self._enqueue(release, ee)

    def _enqueue(self, release_s: float, msg: object) -> None:
        """``msg`` to be published at ``release_s`` (``time.monotonic()``)."""
        with self._cv:
            self._seq += 1
            heapq.heappush(self._queue, (release_s, self._seq, msg))
            self._cv.notify()

    def _send_loop(self) -> None:
        """Publishes each message at its release time (the simulated MOCAP latency)."""
        publishers = {PoseStamped: self._pose_pub, PointStamped: self._ee_pub,
                      Odometry: self._truth_pub}
        while not self._stop.is_set():
            with self._cv:
                while not self._queue and not self._stop.is_set():
                    self._cv.wait(0.1)
                if self._stop.is_set():
                    return
                release, _, msg = self._queue[0]
                delay = release - time.monotonic()
                if delay > 0:
                    self._cv.wait(delay)
                    continue
                heapq.heappop(self._queue)
            publishers[type(msg)].publish(msg)
            if isinstance(msg, PoseStamped):
                self._published.tick()

    def _set_mocap_enabled(self, request: SetBool.Request, response: SetBool.Response
                           ) -> SetBool.Response:
        self._mocap_enabled = bool(request.data)
        response.success = True
        response.message = f"MOCAP {'on' if request.data else 'off'}"
        self.get_logger().warning(response.message)
        return response

    def _declare_fault_parameter(self) -> None:
        """``fault``: an action, not a configuration, so not in :class:`TwinNodeConfig`; a
        value at start-up is refused (a fault is injected into a running twin)."""
        descriptor = ParameterDescriptor(
            name=FAULT_PARAMETER, type=Parameter.Type.STRING.value, description=(
                "set to inject one fault; holds the last injection (see twin_node)"),
            additional_constraints=FAULT_SYNTAX)
        value = self.declare_parameter(FAULT_PARAMETER, "", descriptor).value
        if value:
            raise ConfigError(FAULT_PARAMETER, value, "a fault is injected into a running twin "
                                                      "(ros2 param set), not at start-up")
        self.add_on_set_parameters_callback(self._on_set_fault)

    def _on_set_fault(self, params: list[Parameter]) -> SetParametersResult:
        for p in params:
            if p.name != FAULT_PARAMETER:
                continue
            if p.type_ != Parameter.Type.STRING:
                return SetParametersResult(successful=False, reason=(
                    f"{FAULT_PARAMETER}: expected STRING, got {p.type_.name}"))
            try:
                self.inject_fault(p.value)
            except ValueError as err:
                self.get_logger().warning(f"fault refused: {err}")
                return SetParametersResult(successful=False, reason=f"{FAULT_PARAMETER}: {err}")
        return SetParametersResult(successful=True)

    def inject_fault(self, value: str) -> str:
        """Inject the fault ``value`` (:data:`FAULT_SYNTAX`) now; what was done, in words.
        ValueError naming what is wrong: the syntax, an unknown target or fault, a bad argument,
        an emulator without ``inject`` or one that refused."""
        request = parse_fault(value)
        if request.target == "mocap":
            done = self.mocap_faults.inject(request.name, request.arg, ros_now_s(self))
        else:
            emulator, what = ((self.px4, "PX4 emulator") if request.target == "px4"
                              else (self.dxl, "bus emulator"))
            inject = getattr(emulator, "inject", None)
            if inject is None:
                raise ValueError(f"{request}: the {what} has no inject() in this build")
            try:
                result = inject(request.name, request.arg)
            except Exception as err:  # the emulator's refusal, whatever its type
                raise ValueError(f"{request}: {err}") from None
            done = str(result) if result else f"{what}: {request.name} injected"
        self._injections += 1
        self._last_injection = (str(request), ros_now_s(self))
        self.get_logger().info(f"fault injected: {request}: {done}")
        return done

    def _link_port(self, link: str) -> None:
        path = Path(link)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}")
        tmp.unlink(missing_ok=True)
        tmp.symlink_to(self.dxl.port_path)
        tmp.replace(path)  # atomic: a bus driver never sees a half-made link

    # -- diagnostics and shutdown --------------------------------------------------------------

    def _traffic(self) -> tuple[int, ...]:
        """Counts of what the clients sent: bus instruction packets, MAVLink messages."""
        px4 = self.px4.status()
        return (self.dxl.status().packets_received, px4.setpoints_received,
                px4.odometry_received, px4.gcs_heartbeats, px4.commands_received)

    def serve_grace(self, grace_s: float) -> float:
        """Keep everything running (the emulators answering, the physics stepping) until the
        clients have been quiet for :data:`STOP_QUIET_S`, at most ``grace_s``; the time it
        took (s).

        The twin stands in for hardware that does not vanish on a Ctrl-C: the one that
        reaches the whole process group of ``ros2 launch`` also makes the arm controller turn
        its torque off, over the bus, at that very moment — and PX4 would still listen to the
        flight controller. A quiet bus (the clients gone, or stopped before the twin, as the
        bring-up does) ends the grace within :data:`STOP_QUIET_S`. Then the torques the twin
        closes the bus with: a warning if a servo's is still on."""
        if grace_s <= 0.0:
            return 0.0
        t0 = time.monotonic()
        deadline = t0 + grace_s
        seen, quiet_since = self._traffic(), t0
        while (now := time.monotonic()) < deadline and now - quiet_since < STOP_QUIET_S:
            time.sleep(_GRACE_POLL_S)
            traffic = self._traffic()
            if traffic != seen:
                seen, quiet_since = traffic, time.monotonic()
        took = time.monotonic() - t0
        on = [key for key, servo in self.dxl.status().servos.items() if servo.torque_enabled]
        if on:
            self.get_logger().warning(f"stopping after {took:.2f} s of grace, the torque still "
                                      f"on at servo(s) {on}: the arm goes limp")
        else:
            self.get_logger().info(f"stopping after {took:.2f} s of grace: every servo's "
                                   f"torque off")
        return took


    def _diagnostics(self):
        failures = []
        for what in (self.twin, self.px4, self.dxl):
            try:
                what.check()
            except Exception as err:
                failures.append(str(err))
        px4 = self.px4.status()
        physics = status("physics", ERROR if failures else (WARN if self.twin.overruns else OK),
                         "; ".join(failures) or "running", sim_time_s=self.twin.time_s,
                         overruns=self.twin.overruns)
        now = ros_now_s(self)
        active = self.mocap_faults.active(now)
        message = "publishing" if self._mocap_enabled else "cut by twin/mocap_enabled"
        if active:
            message += f"; faults: {', '.join(active)}"
        mocap = status("mocap", OK if self._mocap_enabled and not active else WARN, message,
                       rate_hz=self._published.rate_hz(), dropped=self._dropped,
                       dropped_by_faults=self._dropped_by_faults)
        last, when = self._last_injection
        faults = status("faults", OK, f"last: {last} ({now - when:.1f} s ago)" if last
                        else "none injected", injections=self._injections)
        px4_status = status("px4", OK, px4.mode, hardware_id=self.params.config.px4.url,
                            armed=px4.armed, failsafe=px4.failsafe,
                            setpoint_rate_hz=float(px4.setpoint_rate_hz),
                            setpoints_received=px4.setpoints_received,
                            odometry_received=px4.odometry_received)
        return [physics, mocap, px4_status, faults]

    def close(self) -> None:
        """Stop: after the grace of :meth:`serve_grace`, the MOCAP stream, the emulators and
        the physics; the port's link removed."""
        self.serve_grace(self.params.config.stop_grace_s)
        self._stop.set()
        with self._cv:
            self._cv.notify_all()
        for what in (self.dxl, self.px4, self.twin):
            try:
                what.stop()
            except Exception as err:  # report, keep stopping the rest
                self.get_logger().error(f"twin shutdown: {err}")
        link = Path(self.params.config.dxl_port_link)
        if link.is_symlink():
            link.unlink(missing_ok=True)


def main(args=None) -> int:
    return run_node("twin", TwinNode, args)


if __name__ == "__main__":  # python -m: the stop signals recorded from here (see ..entry)
    from ..entry import run_main

    raise SystemExit(run_main(main))
