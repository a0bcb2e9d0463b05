"""The UAV controller node: the paper's adaptive backstepping position loop at 200 Hz, to PX4.

Each tick (:func:`~aerial_manip_ros.core.loops.uav_tick`, which the offline evaluator replays)
takes the newest odometry, predicts it to now (p + v·age), takes the newest UAV reference, runs
:class:`~aerial_manip_ros.core.uav_control.UavPositionController` (eqs. 15-19, 22) and hands
the attitude + thrust setpoint to the PX4 link (MAVLink SET_ATTITUDE_TARGET; PX4
closes the attitude loop). Odometry is also forwarded to PX4's EKF2 (ODOMETRY, VISION).

Flight states, published on ``flight_state`` (std_msgs/String, latched) at every change:

- ``idle``: streaming a level, zero-thrust setpoint so that PX4 can enter OFFBOARD — only while
  PX4 is heard and reports disarmed (a controller restarted under a flying vehicle never sends
  it a zero thrust);
- ``armed`` (service ``arm``) → ``flying`` (service ``start_mission``; publishes the mission start
  on ``mission/start``);
- ``stowing`` (service ``land`` in flight): the UAV holds where it was while the reference node
  stows the arm (``land_stow_s``), then ``landing``: PX4's AUTO.LAND (also at once when the
  odometry is older than ``odometry_timeout_s`` in flight: the failsafe) → ``idle`` once PX4
  reports disarmed;
- ``pilot``: PX4 left OFFBOARD while we flew (a pilot's RC mode switch, PX4's own failsafe, a
  ground station of its own) or reports armed when we did not arm it (this node restarted in
  flight): no setpoint is streamed (PX4 ignores them outside OFFBOARD, and a stream would let an
  RC switch back to OFFBOARD hand the vehicle to a controller that stopped flying it); the
  ground station re-engages only when asked: ``resume`` (fresh odometry, a reference within
  0.5 m: the setpoints stream for the offboard hand-shake, then OFFBOARD → ``flying``), or
  ``land``; → ``idle`` once PX4 reports disarmed;
- ``killed`` (service ``kill``: motors stopped at once) is final.

``arm`` is refused unless the odometry is fresh, the reference valid and fresh and PX4 alive and
disarmed.
Publishes, every ``log_every_n_ticks`` ticks, the setpoint it sent: ``setpoint/attitude``
(QuaternionStamped, FLU body in ENU world) and ``setpoint/thrust`` (WrenchStamped, force.z =
collective thrust in N); and ``estimates`` (Float64MultiArray, labels in
``layout.dim[0].label``) at a fifth of that rate, each only while somebody subscribes. (On a
small ground station every message a Python node handles costs; every tick sends its setpoint to
PX4 itself, at ``rate_hz``.)

A managed (lifecycle) node, as a ros2_control hardware interface: the constructor declares the
parameters, topics and services; **configure** opens the MAVLink link (``link.url``: a missing
serial device is refused as "link.url '/dev/ttyUSB0:921600': no such device") and forwards
odometry to EKF2 from then on; **activate** starts the ``rate_hz`` loop streaming setpoints to
PX4; **deactivate** stops it — refused while armed, flying or landing (a ground station must not
stop streaming in flight; land or kill first); **cleanup** closes the link; **shutdown** (and
:meth:`close`, on Ctrl-C/SIGTERM) stops the loop and closes the link from any state. ``arm``,
``start_mission`` and ``land`` are refused unless active; ``kill`` works whenever the link is
open. The services are under the node: ``/<ns>/uav_controller/arm``, ``…/start_mission``,
``…/land``, ``…/kill``. With ``autostart`` (default) the process configures and activates at
start-up.

Time: the node clock throughout (ROS time; /clock with use_sim_time): ages of odometry and
references, and the conversion of a message stamp to the driver's monotonic clock.
"""

from __future__ import annotations

import enum
import math
import threading
import time
from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import QuaternionStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, Header, MultiArrayDimension, String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import MultiDOFJointTrajectory

from ..core.loops import euler_of, idle_setpoint, uav_tick
from ..core.params import param, section
from ..core.uav_control import UavControlConfig, UavPositionController
from ..drivers.px4_link import Px4Aborted, Px4Link, Px4LinkConfig, Px4LinkError, Px4OpenError
from ..drivers.timing import make_thread_realtime, next_deadline
from .cdr import decode_odometry, decode_point_reference
from .common import (
    COMMAND_QOS,
    ERROR,
    LATCHED_QOS,
    OK,
    SENSOR_QOS,
    WARN,
    Diagnostics,
    HardwareNode,
    RateMeter,
    SpinThread,
    TransitionRefused,
    ros_now_s,
    ros_to_monotonic_s,
    run_node,
    s_to_stamp,
    status,
)
from .msgs import BASE_FRAME, WORLD_FRAME, OdometrySample, PointReference
from .ros_params import ParamBinding


@dataclass(frozen=True)
class UavControllerNodeConfig:
    autostart: bool = param(True, read_only=True, description=(
        "at start-up configure (MAVLink link opened) and activate (setpoints streaming to "
        "PX4); false: the node waits unconfigured for `ros2 lifecycle set uav_controller "
        "configure`, then `activate`"))
    rate_hz: float = param(200.0, units="Hz", min=50.0, max=500.0, read_only=True,
                           description="position loop rate")
    gravity_m_s2: float = param(9.81, units="m/s²", positive=True, read_only=True,
                                description="gravity")
    odometry_timeout_s: float = param(0.3, units="s", positive=True, max=1.0,
                                      description="odometry older than this in flight: land")
    arm_max_odometry_age_s: float = param(0.05, units="s", positive=True, max=1.0,
                                          description="arming needs odometry younger than this")
    reference_timeout_s: float = param(0.1, units="s", positive=True, max=1.0,
                                       description="an older reference is held (zero rates)")
    max_reference_error_m: float = param(1.0, units="m", positive=True, max=10.0, description=(
        "a UAV reference farther than this from the vehicle (its odometry) is refused and "
        "reported; the last one holds (a reference that jumps)"))
    log_every_n_ticks: int = param(4, min=1, max=100,
                                   description="publish setpoint/* every n-th tick (4: 50 Hz) "
                                               "and estimates every 5n-th")
    realtime_priority: int = param(0, min=0, max=99, read_only=True,
                                   description="SCHED_FIFO priority of the control loop thread, "
                                               "which sends the setpoints itself (0: normal "
                                               "scheduling; link.setpoint_rate_hz and "
                                               "link.sender_realtime_priority do not apply)")
    forward_mocap: bool = param(True, read_only=True,
                                description="forward odometry to PX4's EKF2 (ODOMETRY)")
    land_stow_s: float = param(2.0, units="s", min=0.0, max=10.0, description=(
        "on `land` in flight, hold position this long while the reference node stows the arm "
        "(flight_state 'stowing'), then AUTO.LAND (0: land at once)"))
    controller: UavControlConfig = section(UavControlConfig)
    link: Px4LinkConfig = section(Px4LinkConfig)


class FlightState(enum.Enum):
    IDLE = "idle"
    ARMED = "armed"
    FLYING = "flying"
    STOWING = "stowing"
    LANDING = "landing"
    PILOT = "pilot"
    RESUMING = "resuming"
    KILLED = "killed"


ESTIMATE_LABELS = ("m_hat_kg", "Fq_hat_x_N", "Fq_hat_y_N", "Fq_hat_z_N")


COMMANDS = ("arm", "start_mission", "land", "resume")
"""The services that block (PX4's hand-shakes), on the helper node, named under this one."""

IN_FLIGHT = (FlightState.ARMED, FlightState.FLYING, FlightState.STOWING, FlightState.LANDING,
             FlightState.PILOT, FlightState.RESUMING)
"""Flight states in which the node must not stop (deactivate is refused)."""

OFFBOARD_STATES = (FlightState.ARMED, FlightState.FLYING, FlightState.STOWING)
"""Flight states in which this node flies the vehicle and PX4 must be in OFFBOARD (resuming:
not yet)."""

STREAMING = (FlightState.FLYING, FlightState.STOWING, FlightState.RESUMING)
"""Flight states whose setpoints come from the position loop."""


class UavControllerNode(HardwareNode):
    def __init__(self, **node_options) -> None:
        """``node_options``: rclpy Node keyword arguments (namespace, …). No link yet: see
        :meth:`configure_hardware`."""
        super().__init__("uav_controller", **node_options)
        self.params = ParamBinding(self, UavControllerNodeConfig, live=(
            "controller", "odometry_timeout_s", "arm_max_odometry_age_s", "reference_timeout_s",
            "max_reference_error_m"),
            on_change=self._reconfigure)
        self.params.check_undeclared()
        cfg: UavControllerNodeConfig = self.params.config
        self.controller = UavPositionController(cfg.controller, cfg.gravity_m_s2)
        self.link: Px4Link | None = None  # from configure to cleanup
        self._lock = threading.Lock()
        self.state = FlightState.IDLE
        self._state_why = ""  # what made the state change last
        self._arming = False  # an arm hand-shake under way: deactivate waits for its end
        self._stop = threading.Event()
        self._loop: threading.Thread | None = None  # while active
        self._odom: OdometrySample | None = None
        self._ref: PointReference | None = None
        self._ref_held = False  # (loop thread) the reference is stale: held at rest
        self._odom_rate = RateMeter()
        self._euler_of: OdometrySample | None = None  # (loop thread) the sample of _euler_zxy
        self._euler_zxy = np.zeros(3)
        self._ticks = 0
        self._late_ticks = 0
        self._refused_refs = 0
        self._error = ("", -math.inf)  # (what went wrong, ROS time)
        self._dt = 1.0 / cfg.rate_hz

        # both decoded from their CDR bytes (.cdr): no Python messages
        self.create_subscription(Odometry, "odom", self._on_odometry, SENSOR_QOS, raw=True)
        self.create_subscription(MultiDOFJointTrajectory, "reference/uav", self._on_reference,
                                 COMMAND_QOS, raw=True)
        self._att_pub = self.create_publisher(QuaternionStamped, "setpoint/attitude", 10)
        self._thrust_pub = self.create_publisher(WrenchStamped, "setpoint/thrust", 10)
        self._est_pub = self.create_publisher(Float64MultiArray, "estimates", 10)
        # (loop thread) one message of each, refilled: a publish copies it out
        self._att_msg = QuaternionStamped()
        self._att_msg.header.frame_id = WORLD_FRAME
        self._thrust_msg = WrenchStamped()
        self._thrust_msg.header.frame_id = BASE_FRAME
        self._est_msg = Float64MultiArray()
        self._est_msg.layout.dim = [MultiArrayDimension(label=",".join(ESTIMATE_LABELS),
                                                        size=len(ESTIMATE_LABELS),
                                                        stride=len(ESTIMATE_LABELS))]
        self._start_pub = self.create_publisher(Header, "mission/start", LATCHED_QOS)
        self._state_pub = self.create_publisher(String, "flight_state", LATCHED_QOS)
        self._hold: PointReference | None = None  # (stowing) where the UAV holds
        self._mode_changes = -1  # the link's count when the loop last looked at PX4's mode
        # arm and land block (the offboard hand-shake takes seconds): they live on a node of
        # their own, in a thread of their own, so odometry keeps flowing meanwhile (not renamed
        # by a `__node:=` remap meant for this node: no global arguments), named under this
        # node (absolute names: /<ns>/uav_controller/arm). kill stays on this node, whose other
        # callbacks never block: it is served while arm or land runs, and aborts them
        # (Px4Aborted).
        self._commands = Node(f"{self.get_name()}_commands", namespace=self.get_namespace(),
                              start_parameter_services=False, use_global_arguments=False)
        here = self.get_fully_qualified_name()
        for name, handler in zip(COMMANDS, (self._srv_arm, self._srv_start, self._srv_land,
                                            self._srv_resume), strict=True):
            self._commands.create_service(Trigger, f"{here}/{name}", handler)
        self.create_service(Trigger, "~/kill", self._srv_kill)
        self._commands_spin = SpinThread(self._commands, name="uav_commands")
        Diagnostics(self, self._diagnostics)

    def _set_state(self, state: FlightState, why: str = "") -> None:
        """(lock held) The flight state, published and logged when it changes."""
        if state == self.state:
            return
        old, self.state = self.state, state
        self._state_why = why
        self.get_logger().info(f"flight state {old.value} -> {state.value}"
                               + (f": {why}" if why else ""))
        self._publish_state()

    def _publish_state(self) -> None:
        self._state_pub.publish(String(data=self.state.value))

    # -- lifecycle -----------------------------------------------------------------------------

    def configure_hardware(self) -> None:
        """Open the MAVLink link (its receiver and service threads: HEARTBEAT, odometry to
        EKF2); the flight state idle."""
        cfg: UavControllerNodeConfig = self.params.config
        link = Px4Link(cfg.link, caller_sends=True)  # each tick sends its setpoint
        with self._lock:
            self.link = link  # from now on: a stop signal meanwhile, and close() stops it
            self._set_state(FlightState.IDLE, "link opened")
        try:
            link.start()
        except Px4LinkError as err:
            with self._lock:
                self.link = None  # start() has closed what it opened
            if isinstance(err, Px4OpenError):
                raise TransitionRefused(f"link.url {err.url!r}: {err.detail}") from None
            raise TransitionRefused(f"link: {err}") from None
        self._publish_state()  # the first one: a node that cannot open its link says nothing

    def activate_hardware(self) -> None:
        """The position loop running: setpoints streaming to PX4 (idle: level, zero
        thrust)."""
        if self.link is None:
            raise TransitionRefused("no link to PX4 (configure first)")
        self._stop.clear()
        self._loop = threading.Thread(target=self._run, name="uav_control", daemon=True)
        self._loop.start()

    def deactivate_hardware(self) -> None:
        """The loop stopped (no more setpoints); refused while the vehicle is armed, flying
        or landing, or an arm hand-shake is under way."""
        with self._lock:
            armed = self.link is not None and self.link.state().armed
            if self.state in IN_FLIGHT or armed or self._arming:
                why = (f"the vehicle is {self.state.value}" if self.state in IN_FLIGHT
                       else "an arm hand-shake is under way" if self._arming
                       else "PX4 reports armed")
                raise TransitionRefused(f"{why}: a ground station must not stop streaming "
                                        f"setpoints in flight (land or kill first)")
            self._stop.set()  # under the lock: no arm can start meanwhile
        self._stop_loop()

    def cleanup_hardware(self) -> None:
        """The link closed."""
        self.shutdown_hardware()

    def shutdown_hardware(self) -> None:
        """The loop stopped and the link closed, from any state; idempotent."""
        self._stop_loop()
        with self._lock:
            link, self.link = self.link, None
        if link is not None:
            link.stop()

    def _stop_loop(self) -> None:
        self._stop.set()
        loop, self._loop = self._loop, None
        if loop is not None and loop is not threading.current_thread():
            loop.join(2.0)

    def _run(self) -> None:
        """(while active) The position loop on absolute deadlines (a late tick is caught up,
        never doubled)."""
        refused = make_thread_realtime(self.params.config.realtime_priority)
        if refused:
            self._report(f"control loop: {refused}", log=True)
        deadline = time.monotonic()
        while not self._stop.is_set():
            try:
                self._tick()
            except Exception as err:  # keep the loop alive: the link fails safe meanwhile
                self._report(f"control step failed: {err!r}", log=True)
            deadline, skipped = next_deadline(deadline, self._dt, time.monotonic())
            self._late_ticks += skipped
            # half the CPU of an Event.wait; close() waits one period at most
            time.sleep(max(0.0, deadline - time.monotonic()))

    def _report(self, what: str, log: bool = False) -> None:
        """An error for the diagnostics (shown for 5 s)."""
        self._error = (what, ros_now_s(self))
        if log:
            self.get_logger().error(what)

    def _reconfigure(self, cfg: UavControllerNodeConfig) -> None:
        with self._lock:
            self.controller.reconfigure(cfg.controller)

    # -- inputs --------------------------------------------------------------------------------

    def _on_odometry(self, raw: bytes) -> None:
        sample = decode_odometry(raw)
        if sample is None:
            self._report("odometry malformed, with a non-finite value or a bad quaternion "
                         "ignored")
            return
        self._odom = sample
        self._odom_rate.tick()
        link = self.link
        if link is not None and self.params.config.forward_mocap:  # from configure on
            link.set_mocap_pose(sample.p_W_B, sample.quat_W_B_wxyz,
                                ros_to_monotonic_s(self, sample.stamp_s), sample.v_W_B,
                                sample.omega_B)

    def _on_reference(self, raw: bytes) -> None:
        ref = decode_point_reference(raw)
        if ref is None:
            self._report("UAV reference malformed, with a missing or non-finite point ignored")
            return
        odom = self._odom
        if odom is not None:
            error = float(np.linalg.norm(ref.p_W - odom.p_W_B))
            limit = self.params.config.max_reference_error_m
            if error > limit:
                self._report(f"UAV reference {error:.2f} m from the vehicle refused "
                             f"(max_reference_error_m {limit} m); the last one holds")
                self._refused_refs += 1
                return
        self._ref = ref

    # -- the loop ------------------------------------------------------------------------------

    def _odometry_age(self, now_s: float) -> float:
        return math.inf if self._odom is None else now_s - self._odom.stamp_s

    def _euler(self, odom: OdometrySample) -> np.ndarray:
        """(loop thread) Θ = (φ, θ, ψ) (rad, z-x-y) of the sample, computed once per sample."""
        if odom is not self._euler_of:
            self._euler_of = odom
            self._euler_zxy = euler_of(odom)
        return self._euler_zxy

    def _tick(self) -> None:
        now = ros_now_s(self)
        self._ticks += 1
        link = self.link
        armed, mode, alive = link.flight_mode()
        with self._lock:
            self._supervise(armed, mode, alive)
            state = self.state
            odom = self._odom
            if state in (FlightState.FLYING, FlightState.STOWING) and \
                    self._odometry_age(now) > self.params.config.odometry_timeout_s:
                self._failsafe_land(f"odometry {self._odometry_age(now):.2f} s old in flight")
                return
            if state == FlightState.RESUMING and \
                    self._odometry_age(now) > self.params.config.odometry_timeout_s:
                self._set_state(FlightState.PILOT, "odometry lost while resuming")
                return
            if state == FlightState.IDLE and alive and (not armed or self._arming) or \
                    state == FlightState.ARMED:
                self._send_idle(now, odom)
                return
            if state not in STREAMING or odom is None:
                return  # landing, pilot, killed: PX4 flies; idle while PX4 is unheard or armed
            stowing = state == FlightState.STOWING
            ref = self._hold if stowing else self._ref
            if ref is None:
                return
            # the hold while stowing is at rest already: it never goes stale
            timeout = math.inf if stowing else self.params.config.reference_timeout_s
            tick = uav_tick(self.controller, self._dt, now, odom, ref, timeout,
                            self._euler(odom))
            if tick.reference_held and not self._ref_held:
                self.get_logger().warning("UAV reference stale: holding its last position")
            self._ref_held = tick.reference_held
        q, thrust = tick.quat_W_Bd_wxyz, tick.command.thrust_N
        if not link.set_attitude_setpoint(q, thrust, ros_to_monotonic_s(self, odom.stamp_s)):
            self._report("the link refused a non-finite setpoint; the last one holds")
            return
        self._publish_setpoint(now, q, thrust)

    def _supervise(self, armed: bool, mode: str, alive: bool) -> None:
        """(lock held) Follow what PX4 reports: OFFBOARD left or a disarm that was not ours
        (pilot, PX4's failsafe), landed, armed without us (this node restarted in flight).
        Nothing while PX4 is unheard (its mode is not known; the setpoints keep streaming, as
        a downlink-only loss leaves PX4 flying them)."""
        if not alive or self._arming:
            return
        state = self.state
        if state in OFFBOARD_STATES:
            if not armed:
                self._set_state(FlightState.IDLE, "PX4 disarmed (not by this node)")
                self._report(f"PX4 disarmed in state {state.value}", log=True)
            elif mode != "OFFBOARD":
                self._pilot(f"PX4 left OFFBOARD for {mode} (a pilot's mode switch or PX4's "
                            f"failsafe)")
        elif state == FlightState.LANDING:
            if not armed:
                self._set_state(FlightState.IDLE, "landed and disarmed")
            elif mode not in ("AUTO.LAND", "OFFBOARD"):  # OFFBOARD: the switch under way
                self._pilot(f"PX4 left AUTO.LAND for {mode} while landing")
        elif state == FlightState.PILOT:
            if not armed:
                self._set_state(FlightState.IDLE, "PX4 disarmed: idle")
        elif state == FlightState.IDLE and armed:
            self._pilot(f"PX4 armed in {mode} without this node (restarted in flight?)")

    def _pilot(self, why: str) -> None:
        """(lock held) PX4 (or its pilot) has the vehicle: stop streaming, say so."""
        self._set_state(FlightState.PILOT, why)
        self.get_logger().warning(f"{why}: setpoints stopped; `resume` re-engages, `land` "
                                  f"lands")

    def _send_idle(self, now: float, odom: OdometrySample | None) -> None:
        """Level attitude at the current yaw, zero thrust: keeps the stream up for OFFBOARD."""
        q = idle_setpoint(None if odom is None else self._euler(odom))
        self.link.set_attitude_setpoint(q, 0.0)
        self._publish_setpoint(now, q, 0.0)

    def _publish_setpoint(self, now: float, q: np.ndarray, thrust_N: float) -> None:
        """Every n-th tick, to the topics somebody subscribes to (nothing is built for none)."""
        every = self.params.config.log_every_n_ticks
        if self._ticks % every:
            return
        stamp = s_to_stamp(now)
        if self._att_pub.get_subscription_count():
            att = self._att_msg
            att.header.stamp = stamp
            quat = att.quaternion
            quat.w, quat.x, quat.y, quat.z = q.tolist()
            self._att_pub.publish(att)
        if self._thrust_pub.get_subscription_count():
            wrench = self._thrust_msg
            wrench.header.stamp = stamp
            wrench.wrench.force.z = float(thrust_N)
            self._thrust_pub.publish(wrench)
        if self._ticks % (5 * every) == 0 and self._est_pub.get_subscription_count():
            est = self.controller.estimates()
            self._est_msg.data = [float(est["m_hat_kg"]), *est["Fq_hat_N"].tolist()]
            self._est_pub.publish(self._est_msg)

    def _failsafe_land(self, reason: str) -> None:
        """(lock held) Hand the vehicle to PX4's AUTO.LAND (the reference node stows the arm
        meanwhile: flight_state 'landing')."""
        self._set_state(FlightState.LANDING, reason)
        self._report(f"failsafe: {reason}: landing", log=True)
        threading.Thread(target=self._land_quietly, args=(self.link, self.link.kills),
                         daemon=True).start()

    def _land_quietly(self, link: Px4Link, kills_seen: int) -> None:
        try:
            link.land(kills_seen)
        except Px4Aborted:
            self.get_logger().warning("failsafe landing aborted by a kill")
        except Px4LinkError as err:
            self._report(f"failsafe landing refused by PX4: {err}", log=True)

    # -- services ------------------------------------------------------------------------------

    def _inactive(self) -> str | None:
        """(lock held) Why the flight services refuse now: the node is not active."""
        if self.lifecycle_state != "active" or self._stop.is_set() or self.link is None:
            state = "deactivating" if self.lifecycle_state == "active" else self.lifecycle_state
            return f"{self.get_name()} is {state}"
        return None

    def _refusal(self, now: float) -> str | None:
        inactive = self._inactive()
        if inactive is not None:
            return inactive
        if self.state != FlightState.IDLE:
            return f"cannot arm in state {self.state.value}"
        armed, mode, alive = self.link.flight_mode()
        if not alive:
            return "no heartbeat from PX4"
        if armed:
            return f"PX4 is armed already (in {mode})"
        return self._fresh_state_refusal(now)

    def _fresh_state_refusal(self, now: float) -> str | None:
        """(lock held) Why the state is not good enough to take the vehicle: stale odometry,
        a missing, stale or distant reference."""
        cfg = self.params.config
        age = self._odometry_age(now)
        if age > cfg.arm_max_odometry_age_s:
            return (f"odometry is not fresh ({age:.3f} s old, limit "
                    f"{cfg.arm_max_odometry_age_s} s)")
        ref = self._ref
        if ref is None:
            return "no UAV reference received"
        if now - ref.stamp_s > cfg.reference_timeout_s:
            return f"UAV reference is {now - ref.stamp_s:.3f} s old"
        if np.linalg.norm(ref.p_W - self._odom.p_W_B) > 0.5:
            return "UAV reference is more than 0.5 m from the vehicle"
        return None

    def _srv_arm(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self._lock:
            refusal = self._refusal(ros_now_s(self))
            link = self.link
            if refusal is None:
                kills = link.kills  # a kill from now on aborts the hand-shake
                self._arming = True  # deactivate refused until the end of it
        if refusal is None:
            try:
                link.start_offboard(kills)  # OFFBOARD, then arm, each confirmed by PX4
            except Px4Aborted as err:
                refusal = str(err)
            except Px4LinkError as err:
                refusal = f"PX4 refused: {err}"
        with self._lock:
            self._arming = False
            if refusal is None and self.state != FlightState.IDLE:  # a kill came at the end
                refusal = f"armed, but the state is {self.state.value} now"
            if refusal is None:
                self._set_state(FlightState.ARMED, "armed in OFFBOARD")
        if refusal is not None:
            self.get_logger().error(f"arm refused: {refusal}")
            response.success, response.message = False, refusal
            return response
        response.success, response.message = True, "armed in OFFBOARD"
        return response

    def _srv_start(self, request: Trigger.Request, response: Trigger.Response
                   ) -> Trigger.Response:
        with self._lock:
            inactive = self._inactive()
            if inactive is not None:
                response.success, response.message = False, inactive
                return response
            if self.state != FlightState.ARMED:
                response.success = False
                response.message = f"start_mission needs state armed (now {self.state.value})"
                return response
            self._set_state(FlightState.FLYING, "mission started")
        header = Header(stamp=self.get_clock().now().to_msg(), frame_id=WORLD_FRAME)
        self._start_pub.publish(header)
        response.success, response.message = True, "mission started"
        return response

    def _srv_land(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        """In flight: hold position ``land_stow_s`` while the arm stows (flight_state
        'stowing'), then AUTO.LAND; otherwise AUTO.LAND at once."""
        cfg: UavControllerNodeConfig = self.params.config
        with self._lock:
            inactive = self._inactive()
            if inactive is not None:
                response.success, response.message = False, inactive
                return response
            if self.state == FlightState.KILLED:
                response.success, response.message = False, "cannot land in state killed"
                return response
            if self.state == FlightState.LANDING:
                response.success, response.message = True, "AUTO.LAND (already landing)"
                return response
            link = self.link
            kills = link.kills  # a kill from now on aborts the mode switch
            stow = self.state in (FlightState.FLYING, FlightState.RESUMING) and \
                cfg.land_stow_s > 0.0 and self._odom is not None
            if stow:
                odom = self._odom
                yaw = self._euler(odom)[2] if self._ref is None else self._ref.psi
                self._hold = PointReference(odom.stamp_s, odom.p_W_B.copy(), np.zeros(3),
                                            np.zeros(3), yaw)
                self._set_state(FlightState.STOWING, f"holding {cfg.land_stow_s} s while the "
                                                     f"arm stows, then AUTO.LAND")
        if stow:
            deadline = time.monotonic() + cfg.land_stow_s
            while time.monotonic() < deadline and self.state == FlightState.STOWING:
                time.sleep(0.02)
            with self._lock:
                if self.state != FlightState.STOWING:  # a kill, a failsafe, the pilot
                    response.success = self.state == FlightState.LANDING
                    response.message = f"land: state {self.state.value} while stowing"
                    return response
        try:
            link.land(kills)
        except Px4Aborted as err:
            response.success, response.message = False, str(err)
            return response
        except Px4LinkError as err:
            with self._lock:
                if self.state == FlightState.STOWING:
                    self._set_state(FlightState.FLYING, "AUTO.LAND refused: flying on")
            response.success, response.message = False, f"PX4 refused: {err}"
            return response
        with self._lock:
            if self.state != FlightState.KILLED:
                self._set_state(FlightState.LANDING, "AUTO.LAND")
        response.success = True
        response.message = "arm stowed, AUTO.LAND" if stow else "AUTO.LAND"
        return response

    def _srv_resume(self, request: Trigger.Request, response: Trigger.Response
                    ) -> Trigger.Response:
        """Re-engage after PX4 left OFFBOARD (state pilot): with fresh odometry and a
        reference within 0.5 m, stream the position loop's setpoints for the offboard
        hand-shake, then OFFBOARD → flying. PX4 ignores the stream until the switch."""
        with self._lock:
            refusal = self._inactive()
            if refusal is None and self.state != FlightState.PILOT:
                refusal = f"resume needs state pilot (now {self.state.value})"
            if refusal is None:
                refusal = self._fresh_state_refusal(ros_now_s(self))
            if refusal is None:
                link = self.link
                kills = link.kills
                self._set_state(FlightState.RESUMING, "resume asked: streaming for OFFBOARD")
        if refusal is None:
            deadline = time.monotonic() + 1.0  # the loop's first setpoints start the stream
            while link.stream_started_s is None and time.monotonic() < deadline:
                time.sleep(self._dt)
            try:
                link.start_offboard(kills)
            except Px4LinkError as err:
                refusal = f"PX4 refused: {err}"
            with self._lock:
                if refusal is None and self.state == FlightState.RESUMING:
                    self._set_state(FlightState.FLYING, "re-engaged in OFFBOARD")
                elif self.state == FlightState.RESUMING:
                    self._set_state(FlightState.PILOT, f"resume failed: {refusal}")
                elif refusal is None:
                    refusal = f"OFFBOARD, but the state is {self.state.value} now"
        if refusal is not None:
            self.get_logger().error(f"resume refused: {refusal}")
            response.success, response.message = False, refusal
            return response
        response.success, response.message = True, "re-engaged in OFFBOARD"
        return response

    def _srv_kill(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        with self._lock:
            link = self.link
            if link is None:  # in any lifecycle state with the link open, kill is served
                response.success = False
                response.message = (f"no link to PX4: {self.get_name()} is "
                                    f"{self.lifecycle_state}")
                return response
            self._set_state(FlightState.KILLED, "kill")
        try:
            link.kill()
        except Px4LinkError as err:
            response.success, response.message = False, f"kill not confirmed: {err}"
            return response
        response.success, response.message = True, "motors stopped"
        return response

    # -- diagnostics and shutdown --------------------------------------------------------------

    def _diagnostics(self):
        """``controller`` (WARN while not active) and ``px4_link`` (hardware_id: the link URL;
        WARN while the link is closed)."""
        now = ros_now_s(self)
        lifecycle = self.lifecycle_state
        url = self.params.config.link.url
        age = self._odometry_age(now)
        fresh = age <= self.params.config.odometry_timeout_s
        level = OK if fresh else (ERROR if self.state == FlightState.FLYING else WARN)
        error = self._error[0] if now - self._error[1] < 5.0 else ""
        if error:
            level, message = ERROR, error
        elif lifecycle != "active":
            level, message = max(level, WARN), lifecycle
        elif self.state in (FlightState.PILOT, FlightState.RESUMING, FlightState.KILLED):
            level, message = max(level, WARN), f"{self.state.value}: {self._state_why}"
        else:
            message = self.state.value
        degraded = self.controller.degradations()
        if degraded and level == OK and self.state in STREAMING:
            level, message = WARN, f"{message}: {'; '.join(degraded)}"
        controller = status("controller", level, message, lifecycle=lifecycle,
                            degradations="; ".join(degraded),
                            state=self.state.value, odometry_age_s=float(age),
                            reference_age_s=float(now - self._ref.stamp_s) if self._ref
                            else math.inf,
                            odometry_rate_hz=self._odom_rate.rate_hz(),
                            m_hat_kg=float(self.controller.m_hat))
        link = self.link
        if link is None:
            return [controller, status("px4_link", WARN, f"{lifecycle}: link closed",
                                       hardware_id=url, lifecycle=lifecycle)]
        ls = link.state()
        ages = np.array(link.setpoint_ages())  # every setpoint computed from a sample
        values = {"lifecycle": lifecycle, "mode": ls.mode, "armed": ls.armed,
                  "setpoints_sent": ls.setpoints_sent, "loop_late_ticks": self._late_ticks,
                  "setpoints_rejected": ls.setpoints_rejected,
                  "references_refused": self._refused_refs}
        battery = ls.battery
        if battery.remaining_pct is not None:
            values["battery_pct"] = battery.remaining_pct
        if battery.voltage_V is not None:
            values["battery_V"] = battery.voltage_V
        if ages.size:
            p50, p99 = (1e3 * np.percentile(ages, (50, 99))).tolist()
            values["sample_age_p50_ms"], values["sample_age_p99_ms"] = p50, p99
        if ls.statustexts:
            values["last_statustext"] = ls.statustexts[-1].text
        if not ls.link_alive:
            level, message = ERROR, ls.link_reason or "no autopilot"
        elif ls.battery_low:
            level, message = WARN, f"battery low ({battery.remaining_pct} %): {ls.mode}"
        else:
            level, message = OK, ls.link_reason or ls.mode
        px4 = status("px4_link", level, message, hardware_id=url, **values)
        return [controller, px4]

    def close(self) -> None:
        """The safe shutdown from any state (loop stopped, link closed), then the command
        services' thread; idempotent."""
        super().close()
        spin, self._commands_spin = self._commands_spin, None
        if spin is not None:
            spin.stop()
            self._commands.destroy_node()


def main(args=None) -> int:
    return run_node("uav_controller", UavControllerNode, args)


if __name__ == "__main__":  # python -m: the stop signals recorded from here (see ..entry)
    from ..entry import run_main

    raise SystemExit(run_main(main))
