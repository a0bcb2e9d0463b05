"""The reference node: the NSB generator (eq. 10 with the JAL and OA subtasks) on the measured
state, from the end-effector reference to the UAV and arm references.

Inputs: ``odom`` (nav_msgs/Odometry), ``joint_states`` (sensor_msgs/JointState) and the
end-effector reference, either the mission of a scenario file (``ee_reference.source:
scenario``: take-off, then the C or the mission's segments, started by ``mission/start`` from
the UAV controller) or the topic ``reference/ee`` (trajectory_msgs/MultiDOFJointTrajectory,
joint ``ee``; held at rest once older than ``ee_reference.timeout_s``). Before the mission
starts the end-effector reference is the point where the end-effector was when the state first
arrived.

Outputs at ``rate_hz``: ``reference/uav`` (MultiDOFJointTrajectory: p_W_Bd, ψ_d and rates),
``reference/arm`` (JointTrajectory: η_d, η̇_d, η̈_d) and, at half that rate,
``reference/ee_desired`` (PointStamped, the end-effector reference in use); ``markers``
(visualization_msgs/MarkerArray: obstacles as spheres of radius R and r, the end-effector
path, the UAV reference path) at ``marker_rate_hz``.

While the odometry or the joint states are older than ``state_timeout_s`` (node clock: with
``use_sim_time``, sim time) the NSB does not step and no reference is published: the controllers
hold (their reference timeouts) and ``arm`` is refused, rather than a reference integrated
against a stopped bus or a lost MOCAP.

Landing: when the UAV controller's ``flight_state`` (std_msgs/String, latched) becomes
``stowing``, ``landing``, ``pilot`` or ``killed``, the arm reference leaves the NSB and moves the
arm to ``stow.joints_rad`` in ``stow.duration_s`` (a quintic: zero rate and acceleration at
both ends), from the joints where they are, with or without odometry; the UAV reference holds
the measured position at rest (where the UAV controller, or PX4, holds it). The arm stays
stowed through ``idle``; ``resuming``, ``armed`` or ``flying`` hand it back to the NSB, restarted
from the measured state. The UAV controller waits ``land_stow_s`` before AUTO.LAND.

Odometry, joint states and the UAV and arm references are handled as CDR bytes (:mod:`.cdr`),
never as Python messages.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import Point, PointStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA, Header, String
from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory
from visualization_msgs.msg import Marker, MarkerArray

from ..core.config_checks import OBSTACLES, start_clear_of_obstacles
from ..core.errors import ConfigError
from ..core.nsb import NsbConfig, NsbGenerator
from ..core.params import param, require, section
from ..core.rig import RigConfig, RigModel
from ..core.rotations import R_to_euler_zxy, quat_to_R
from ..core.trajectory import MissionConfig, MissionTrajectory, rest_to_rest
from .cdr import (
    decode_joint_state,
    decode_odometry,
    encode_joint_reference,
    encode_point_reference,
)
from .common import (
    COMMAND_QOS,
    ERROR,
    LATCHED_QOS,
    OK,
    SENSOR_QOS,
    WARN,
    Diagnostics,
    RateMeter,
    resolve_config_path,
    ros_now_s,
    run_node,
    s_to_stamp,
    stamp_to_s,
    status,
)
from .msgs import (
    WORLD_FRAME,
    JointReference,
    OdometrySample,
    PointReference,
    from_point_reference,
)
from .ros_params import ParamBinding

_UAV_PATH_POINTS = 600  # the UAV reference path marker: its newest points, 0.2 s apart


@dataclass(frozen=True)
class EeReferenceConfig:
    """Where the end-effector reference comes from."""

    source: str = param("scenario", choices=("scenario", "topic"), read_only=True,
                        description="a scenario file's mission, or the topic reference/ee")
    scenario_file: str = param("scenarios/example2_oa.yaml", read_only=True,
                               description="scenario YAML (absolute, or under the package's "
                                           "config/)")
    case: str = param("", read_only=True, description="case of the scenario whose mission is "
                                                      "flown (\"\": the first)")
    timeout_s: float = param(0.2, units="s", positive=True,
                             description="topic source: an older reference is held at rest")


STOW_STATES = ("stowing", "landing", "pilot", "killed")
"""Flight states (of the UAV controller's ``flight_state``) in which the arm is stowed."""

NSB_STATES = ("armed", "flying", "resuming")
"""Flight states that hand the arm back to the NSB."""


@dataclass(frozen=True)
class StowConfig:
    """The arm's pose for landing and the move there."""

    joints_rad: tuple[float, ...] | None = param(None, units="rad", description=(
        "joint angles of the stowed arm, clear of the ground and the skids (config/rig.yaml: "
        "the folded stand pose); null: the joints held where they are at landing"))
    duration_s: float = param(1.5, units="s", positive=True, max=10.0,
                              description="time to move there (quintic profile)")


@dataclass(frozen=True)
class ReferenceNodeConfig:
    rate_hz: float = param(100.0, units="Hz", min=50.0, max=500.0, read_only=True,
                           description="NSB step rate")
    marker_rate_hz: float = param(10.0, units="Hz", positive=True, max=50.0, read_only=True,
                                  description="RViz markers rate")
    state_timeout_s: float = param(0.2, units="s", positive=True,
                                   description="odometry or joint states older: reported stale")
    ee_reference: EeReferenceConfig = section(EeReferenceConfig)
    rig: RigConfig = section(RigConfig)
    nsb: NsbConfig = section(NsbConfig)
    stow: StowConfig = section(StowConfig, "the arm stowed for landing")

    def __post_init__(self) -> None:
        joints = self.rig.arm.joints
        require(bool(joints), "rig.arm.joints", joints, "the arm needs at least one joint")
        stow = self.stow.joints_rad
        if stow is None:
            return
        require(len(stow) == len(joints), "stow.joints_rad", list(stow),
                f"needs one angle per joint ({len(joints)})")
        for j, eta in zip(joints, stow, strict=True):
            if j.limits_rad is not None:
                require(j.limits_rad[0] <= eta <= j.limits_rad[1], "stow.joints_rad",
                        list(self.stow.joints_rad), f"{j.name} = {eta} is outside its limits "
                                                    f"{list(j.limits_rad)} (rig.arm.joints)")


def load_mission(cfg: EeReferenceConfig) -> MissionConfig:
    """The mission of the configured scenario case."""
    from ..twin.scenario import load_scenario  # the scenario format lives with the twin

    path = resolve_config_path(cfg.scenario_file, "ee_reference.scenario_file")
    try:
        scenario = load_scenario(path)
    except ConfigError as err:
        raise ConfigError("ee_reference.scenario_file", str(path), str(err)) from None
    cases = {c.name: c for c in scenario.cases}
    if cfg.case and cfg.case not in cases:
        raise ConfigError("ee_reference.case", cfg.case, f"not a case of {path.name}; expected "
                                                         f"one of {sorted(cases)}")
    return (cases[cfg.case] if cfg.case else scenario.cases[0]).config.mission


class ReferenceNode(Node):
    def __init__(self, **node_options) -> None:
        """``node_options``: rclpy Node keyword arguments (namespace, …)."""
        super().__init__("reference", **node_options)
        self.params = ParamBinding(self, ReferenceNodeConfig,
                                   live=("state_timeout_s", "ee_reference.timeout_s"))
        self.params.check_undeclared()
        cfg: ReferenceNodeConfig = self.params.config
        self.rig = RigModel(cfg.rig)
        self.names = tuple(j.name for j in cfg.rig.arm.joints)
        self.nsb = NsbGenerator(cfg.nsb, self.rig)
        self.mission_config = (load_mission(cfg.ee_reference)
                               if cfg.ee_reference.source == "scenario" else None)
        self.mission: MissionTrajectory | None = None
        self._mission_start_s: float | None = None
        self._start_requested_s: float | None = None  # a mission/start not yet begun
        self._lock = threading.Lock()
        # the newest messages, serialized as they came: decoded (and validated) only at the
        # tick that uses them (odometry comes at 120 Hz, the tick is at rate_hz)
        self._odom_raw: bytes | None = None
        self._joints_raw: bytes | None = None
        self._odom: OdometrySample | None = None
        self._joints: tuple[float, np.ndarray, np.ndarray] | None = None
        self._ee_topic: PointReference | None = None
        self._hold_W_E: np.ndarray | None = None
        self._paused: list[str] = []  # the stale inputs the NSB waits for
        self._dt = 1.0 / cfg.rate_hz
        self._rate = RateMeter()
        self._ee_msg = PointStamped()  # published, rewritten in place
        self._ee_msg.header.frame_id = WORLD_FRAME
        self._markers = MarkerArray(markers=self._obstacle_markers(
            cfg.nsb.subtasks.obstacle_avoidance.obstacles))
        self._ee_path: Marker | None = None
        self._uav_path = self._line("uav_reference_path", ColorRGBA(r=0.1, g=0.8, b=0.2, a=1.0))
        self.create_subscription(Odometry, "odom", self._on_odometry, SENSOR_QOS, raw=True)
        self.create_subscription(JointState, "joint_states", self._on_joints, SENSOR_QOS,
                                 raw=True)
        self.create_subscription(Header, "mission/start", self._on_start, LATCHED_QOS)
        self.create_subscription(String, "flight_state", self._on_flight_state, LATCHED_QOS)
        self._flight_state = ""
        self._stow: tuple[float | None, np.ndarray | None] | None = None  # (t0, η0) stowing
        self._restart_nsb = False  # the NSB restarts from the measured state at its next step
        self._last_eta_d: np.ndarray | None = None
        if cfg.ee_reference.source == "topic":
            self.create_subscription(MultiDOFJointTrajectory, "reference/ee", self._on_ee,
                                     COMMAND_QOS)
        self._uav_pub = self.create_publisher(MultiDOFJointTrajectory, "reference/uav",
                                              COMMAND_QOS)
        self._arm_pub = self.create_publisher(JointTrajectory, "reference/arm", COMMAND_QOS)
        self._ee_pub = self.create_publisher(PointStamped, "reference/ee_desired", 10)
        self._marker_pub = self.create_publisher(MarkerArray, "markers", 1)
        self.create_timer(self._dt, self._tick)
        self.create_timer(1.0 / cfg.marker_rate_hz, self._publish_markers)
        Diagnostics(self, self._diagnostics)

    # -- inputs --------------------------------------------------------------------------------

    def _on_odometry(self, raw: bytes) -> None:
        self._odom_raw = raw

    def _on_joints(self, raw: bytes) -> None:
        self._joints_raw = raw

    def _take_state(self) -> None:
        """Convert the newest odometry and joint states if they are new; an invalid one keeps
        the last valid state."""
        raw, self._odom_raw = self._odom_raw, None
        if raw is not None:
            sample = decode_odometry(raw)
            if sample is not None:
                self._odom = sample
        raw, self._joints_raw = self._joints_raw, None
        if raw is not None:
            joints = decode_joint_state(raw, self.names)
            if joints is not None:
                self._joints = joints

    def _on_ee(self, msg: MultiDOFJointTrajectory) -> None:
        ref = from_point_reference(msg)
        if ref is not None:
            self._ee_topic = ref

    def _on_start(self, msg: Header) -> None:
        if self.mission_config is None:
            self.get_logger().warning("mission/start ignored: ee_reference.source is topic")
            return
        with self._lock:
            if self._mission_start_s is not None:
                return
            # begun at once, or at the tick that first holds a pose (a start may come before
            # it: the flight state that hands the arm back to the NSB and the start arrive on
            # two topics, in either order)
            self._start_requested_s = stamp_to_s(msg.stamp)
            if self._hold_W_E is not None:
                self._begin_mission()

    def _begin_mission(self) -> None:
        """(lock held) Start the requested mission from the held pose, unless the UAV is inside
        an obstacle's safety distance."""
        start_s, self._start_requested_s = self._start_requested_s, None
        problems = start_clear_of_obstacles(
            self._odom.p_W_B, self.params.config.nsb.subtasks.obstacle_avoidance.obstacles,
            self.params.entry_names(OBSTACLES),
            start_what="the UAV's position at the mission start")
        if problems:
            self.get_logger().error(f"mission refused: {problems[0]}")
            return
        self.mission = MissionTrajectory(self.mission_config, self._hold_W_E)
        self._mission_start_s = start_s
        self.get_logger().info(f"mission started ({self.mission.duration_s:.1f} s)")

    def _on_flight_state(self, msg: String) -> None:
        state = msg.data
        with self._lock:
            self._flight_state = state
            if state in STOW_STATES and self._stow is None:
                self._stow = (None, None)  # started at the next tick, from the joints then
                stow = self.params.config.stow.joints_rad
                self.get_logger().info(f"flight state {state}: stowing the arm "
                                       f"({'where it is' if stow is None else list(stow)} rad)")
            elif state in NSB_STATES and self._stow is not None:
                self._stow = None
                self._restart_nsb = True
                self.get_logger().info(f"flight state {state}: the arm back to the NSB")

    def _stow_tick(self, now: float, odom: OdometrySample | None, joints) -> None:
        """(stowing) The arm reference along the quintic to the stow pose; the UAV reference
        at rest where the UAV is."""
        cfg = self.params.config.stow
        t0, eta0 = self._stow
        if t0 is None:
            if joints is not None:  # from where the joints are
                eta0 = joints[1]
            elif self._last_eta_d is not None:  # no joint states: from the last reference
                eta0 = self._last_eta_d
            elif cfg.joints_rad is not None:
                eta0 = np.array(cfg.joints_rad)
            else:  # nothing known of the arm, nowhere to go: nothing to publish
                return
            t0, eta0 = now, np.array(eta0, dtype=float)
            self._stow = (t0, eta0)
        target = eta0 if cfg.joints_rad is None else np.array(cfg.joints_rad)
        eta, eta_dot, eta_ddot = rest_to_rest(now - t0, cfg.duration_s, eta0, target)
        self._arm_pub.publish(encode_joint_reference(JointReference(
            now, self.names, eta, eta_dot, eta_ddot)))
        if odom is not None and now - odom.stamp_s <= self.params.config.state_timeout_s:
            psi = R_to_euler_zxy(quat_to_R(odom.quat_W_B_wxyz))[2]
            self._uav_pub.publish(encode_point_reference(PointReference(
                now, odom.p_W_B, np.zeros(3), np.zeros(3), psi, 0.0, 0.0), "base_link"))
        self._rate.tick()

    # -- the NSB step --------------------------------------------------------------------------

    def _ee_reference(self, now: float) -> tuple[np.ndarray, np.ndarray]:
        """(p_W_Ed, ṗ_W_Ed) now."""
        if self.mission is not None:
            p, v, _ = self.mission.sample(now - self._mission_start_s)
            return p, v
        ref = self._ee_topic
        if ref is not None:
            if now - ref.stamp_s <= self.params.config.ee_reference.timeout_s:
                return ref.p_W, ref.v_W
            return ref.p_W, np.zeros(3)
        return self._hold_W_E, np.zeros(3)

    def _ages(self, now: float) -> dict[str, float]:
        """Age (s, node clock) of the newest odometry and joint states; inf before the first."""
        return {"odometry_age_s": now - self._odom.stamp_s if self._odom else math.inf,
                "joint_states_age_s": now - self._joints[0] if self._joints else math.inf}

    def _stale(self, now: float) -> list[str]:
        """The inputs older than ``state_timeout_s`` (names as in :meth:`_ages`)."""
        timeout = self.params.config.state_timeout_s
        return [k for k, v in self._ages(now).items() if v > timeout]

    def _tick(self) -> None:
        self._take_state()
        odom, joints = self._odom, self._joints
        now = ros_now_s(self)
        if self._stow is not None:
            self._stow_tick(now, odom, joints)
            return
        if odom is None or joints is None:
            return
        # a step on a stale state would integrate the reference against a vehicle or an arm
        # that is not where the state says (a stopped bus: the arm's rates never happen, and
        # the UAV reference drifts to make up for them): no reference at all, so that the
        # controllers hold (their reference timeouts) and arming is refused
        stale = self._stale(now)
        if stale:
            if stale != self._paused:
                ages = self._ages(now)
                self.get_logger().warning(
                    "not stepping the NSB: " + ", ".join(
                        f"{k.removesuffix('_age_s')} {ages[k]:.2f} s old" for k in stale)
                    + f" (state_timeout_s {self.params.config.state_timeout_s} s)")
            self._paused = stale
            return
        if self._paused:
            self.get_logger().info("odometry and joint states fresh again: stepping the NSB")
            self._paused = []
        euler = R_to_euler_zxy(quat_to_R(odom.quat_W_B_wxyz))
        q = np.concatenate([odom.p_W_B, euler, joints[1]])
        with self._lock:
            if self._hold_W_E is None:
                self._hold_W_E = self.rig.fk(q)
                self.nsb.reset(q)
                if self._start_requested_s is not None:
                    self._begin_mission()
            elif self._restart_nsb:
                self.nsb.reset(q)
            self._restart_nsb = False
            p_ed, v_ed = self._ee_reference(now)
        ref = self.nsb.step(self._dt, q, p_ed, v_ed)
        self._uav_pub.publish(encode_point_reference(PointReference(
            now, ref.p_W_Bd, ref.v_W_Bd, ref.a_W_Bd, ref.psi_d, ref.psi_dot_d, ref.psi_ddot_d),
            "base_link"))
        self._arm_pub.publish(encode_joint_reference(JointReference(
            now, self.names, ref.eta_d, ref.eta_dot_d, ref.eta_ddot_d)))
        self._last_eta_d = ref.eta_d
        self._rate.tick()
        if self._rate.count % 2 == 0:  # for the report, which samples at 50 Hz
            ee = self._ee_msg
            ee.header.stamp = s_to_stamp(now)
            ee.point.x, ee.point.y, ee.point.z = np.asarray(p_ed, dtype=float).tolist()
            self._ee_pub.publish(ee)
        if self._rate.count % 20 == 0:
            points = self._uav_path.points
            points.append(Point(x=float(ref.p_W_Bd[0]), y=float(ref.p_W_Bd[1]),
                                z=float(ref.p_W_Bd[2])))
            if len(points) > _UAV_PATH_POINTS:
                del points[0]

    # -- markers, diagnostics ------------------------------------------------------------------

    @staticmethod
    def _obstacle_markers(obstacles) -> list[Marker]:
        """Spheres of radius R (activation) and r (safety) around every obstacle."""
        markers = []
        for i, obstacle in enumerate(obstacles):
            for ns, radius, colour in (("obstacle_R", obstacle.activation_distance_m,
                                        ColorRGBA(r=1.0, g=0.8, b=0.0, a=0.15)),
                                       ("obstacle_r", obstacle.safety_distance_m,
                                        ColorRGBA(r=1.0, g=0.1, b=0.1, a=0.35))):
                m = Marker(ns=ns, id=i, type=Marker.SPHERE, action=Marker.ADD, color=colour)
                m.header.frame_id = WORLD_FRAME
                m.pose.position = Point(x=obstacle.center_m[0], y=obstacle.center_m[1],
                                        z=obstacle.center_m[2])
                m.pose.orientation.w = 1.0
                m.scale.x = m.scale.y = m.scale.z = 2.0 * radius
                markers.append(m)
        return markers

    def _publish_markers(self) -> None:
        markers = self._markers.markers
        if self.mission is not None and self._ee_path is None:  # the mission does not change
            t = np.arange(0.0, self.mission.duration_s, 0.1)
            self._ee_path = self._line("ee_path", ColorRGBA(r=0.1, g=0.4, b=1.0, a=1.0),
                                       [self.mission.sample(ti)[0] for ti in t])
            markers.append(self._ee_path)
        if self._uav_path.points and not any(m is self._uav_path for m in markers):
            markers.append(self._uav_path)
        stamp = self.get_clock().now().to_msg()
        for m in markers:
            m.header.stamp = stamp
        self._marker_pub.publish(self._markers)

    @staticmethod
    def _line(ns: str, colour: ColorRGBA, points=()) -> Marker:
        m = Marker(ns=ns, id=0, type=Marker.LINE_STRIP, action=Marker.ADD, color=colour)
        m.header.frame_id = WORLD_FRAME
        m.pose.orientation.w = 1.0
        m.scale.x = 0.01
        m.points = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in points]
        return m

    def _diagnostics(self):
        now = ros_now_s(self)
        ages = self._ages(now)
        stale = self._stale(now)
        started = self._mission_start_s is not None
        never = [k for k in stale if math.isinf(ages[k])]
        if self._stow is not None:
            level, message = OK, f"arm stowed for flight state {self._flight_state}"
        elif stale:
            level = ERROR if started else WARN
            message = (f"waiting for {', '.join(never)}" if never else
                       f"not stepping: {', '.join(stale)} over {self.params.config.state_timeout_s}"
                       " s")
        else:
            level = OK
            message = (f"mission at {now - self._mission_start_s:.1f} s" if started
                       else "holding")
        degraded = self.nsb.degradations(self.params.entry_names(OBSTACLES))
        if degraded and self._stow is None:
            level, message = max(level, WARN), "; ".join(degraded)
        return [status("nsb", level, message, rate_hz=self._rate.rate_hz(),
                       damping=float(self.nsb.last_damping), degradations="; ".join(degraded),
                       **ages)]


def main(args=None) -> int:
    return run_node("reference", ReferenceNode, args)


if __name__ == "__main__":  # python -m: the stop signals recorded from here (see ..entry)
    from ..entry import run_main

    raise SystemExit(run_main(main))
