"""The arm controller node: the XM430 bus at 100 Hz and the paper's adaptive arm loop.

The bus thread (:class:`~aerial_manip_ros.drivers.xm430_bus.Xm430BusRunner`) reads the joints,
runs :class:`~aerial_manip_ros.core.arm_control.ArmController` (eqs. 23-25) on the newest arm
reference (:func:`~aerial_manip_ros.core.loops.arm_tick`) and writes Goal Current, all in one
10 ms cycle, then publishes ``joint_states`` (sensor_msgs/JointState; effort: the servo model's
torque of Present Current, N·m). Both messages are handled as CDR bytes (:mod:`.cdr`), never as
Python messages.

With no reference yet, or one older than ``reference_timeout_s``, the arm holds the position it
had when the reference went missing (zero rates). In a cycle where a joint gave no valid reply
(the driver retried once) the last torque is sent again and the adaptive laws do not step; while
a joint is limp (its torque off: a latched shutdown error, a restarted servo not recovered) the
loop keeps controlling the others but its estimates stay as they were (they would integrate the
error of a joint no torque reaches).

Faults of the bus (:mod:`~aerial_manip_ros.drivers.xm430_bus`) show in the ``bus`` status of
``diagnostics``, never as OK: ERROR for a joint not under control (a latched shutdown error, a
tripped watchdog, a restarted servo, the torque off), WARN for a stale joint, a saturated current
limit, an error bit outside the Shutdown set, and for ``EVENT_HOLD_S`` after each action the
driver took (a re-armed watchdog, a recovered servo); each names the joint and the servo. A bus
that stopped (``max_consecutive_failures``, a safety limit, the port gone: the torque off on every
servo) takes the node out of ``active`` through its own lifecycle transitions — deactivate, then
cleanup, from the executor's thread (a timer at ``BUS_WATCH_HZ``) — so ``ros2 lifecycle get``
says ``unconfigured`` and the ``bus`` status says why (ERROR) until ``configure`` and
``activate`` start it again.

A managed (lifecycle) node, as ros2_control's dynamixel_hardware_interface: the constructor
declares the parameters, ``joint_states`` and ``reference/arm``; **configure** waits up to
``port_wait_s`` for ``bus.port``, opens the bus and checks every servo (PING, model, firmware,
hardware errors, registers, a first read within the safety limits) with the torque OFF;
**activate** turns the torque on and starts the cycle (``joint_states`` flowing);
**deactivate** stops the cycle and turns the torque off, the bus staying open; **cleanup**
closes the bus; **shutdown** (and :meth:`close`, on Ctrl-C/SIGTERM) does the safe shutdown
from any state. With ``autostart`` (default) the process configures and activates at
start-up. The ``bus`` status of the diagnostics is never OK while the torque is off.

Time: the node clock throughout (ROS time; /clock with use_sim_time): the reference's age, and
the ``joint_states`` stamp (the read's instant on the driver's monotonic clock, put on the node
clock).
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass

import numpy as np
from rclpy.lifecycle import TransitionCallbackReturn
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from ..core.arm_control import ArmControlConfig, ArmController
from ..core.loops import arm_tick
from ..core.params import param, require, section
from ..drivers.xm430_bus import (
    JointReading,
    Xm430Bus,
    Xm430BusConfig,
    Xm430BusError,
    Xm430BusRunner,
)
from .cdr import decode_joint_reference, encode_joint_state
from .common import (
    COMMAND_QOS,
    ERROR,
    OK,
    SENSOR_PUB_QOS,
    WARN,
    Diagnostics,
    HardwareNode,
    RateMeter,
    TransitionRefused,
    monotonic_to_ros_s,
    ros_now_s,
    run_node,
    status,
)
from .msgs import JointReference
from .ros_params import ParamBinding

EVENT_HOLD_S = 5.0
"""An action of the bus driver (a re-armed watchdog, a recovered servo) shows as WARN this long."""
SUCCESS = TransitionCallbackReturn.SUCCESS
BUS_WATCH_HZ = 10.0
"""How often the executor's thread looks whether the bus stopped (to leave ``active``)."""


@dataclass(frozen=True)
class ArmControllerNodeConfig:
    autostart: bool = param(True, read_only=True, description=(
        "at start-up configure (bus opened, servos checked, torque off) and activate (torque "
        "on, cycling); false: the node waits unconfigured for `ros2 lifecycle set "
        "arm_controller configure`, then `activate`"))
    rate_hz: float = param(100.0, units="Hz", min=10.0, max=500.0, read_only=True,
                           description="bus cycle and arm loop rate")
    reference_timeout_s: float = param(0.1, units="s", positive=True, max=2.0,
                                       description="an older arm reference: hold position")
    port_wait_s: float = param(10.0, units="s", min=0.0, read_only=True,
                               description="wait this long for the bus device to appear")
    startup_attempts: int = param(3, min=1, max=20, read_only=True,
                                  description="bus start-ups tried (1 s apart) before giving up")
    controller: ArmControlConfig = section(ArmControlConfig)
    bus: Xm430BusConfig = section(Xm430BusConfig)

    def __post_init__(self) -> None:
        n = len(self.bus.joints)
        for key in ("k9", "k10", "I_eta_hat0_kgm2"):
            value = getattr(self.controller, key)
            require(len(value) == n, f"controller.{key}", value,
                    f"expected {n} elements, one per joint of bus.joints")


class ArmControllerNode(HardwareNode):
    def __init__(self, **node_options) -> None:
        """``node_options``: rclpy Node keyword arguments (namespace, …). Nothing of the bus
        yet: see :meth:`configure_hardware`."""
        super().__init__("arm_controller", **node_options)
        self.params = ParamBinding(self, ArmControllerNodeConfig,
                                   live=("controller", "reference_timeout_s"),
                                   on_change=self._reconfigure)
        self.params.check_undeclared()
        cfg: ArmControllerNodeConfig = self.params.config
        self.names = tuple(j.name for j in cfg.bus.joints)
        self.controller = ArmController(cfg.controller)
        self.runner: Xm430BusRunner | None = None
        self._lock = threading.Lock()
        self._ref: JointReference | None = None
        self._hold: np.ndarray | None = None
        self._holding_since: float | None = None
        self._tau = np.zeros(len(self.names))
        self._stale_cycles = 0
        self._limp_cycles = 0  # cycles with a joint's torque off: estimates held
        self._bus_stopped: str | None = None  # why the bus stopped, until the next configure
        self._rate = RateMeter()
        self._pub = self.create_publisher(JointState, "joint_states", SENSOR_PUB_QOS)
        self.create_subscription(JointTrajectory, "reference/arm", self._on_reference,
                                 COMMAND_QOS, raw=True)
        Diagnostics(self, self._diagnostics)
        self.create_timer(1.0 / BUS_WATCH_HZ, self._watch_bus)

    # -- lifecycle -----------------------------------------------------------------------------

    def configure_hardware(self) -> None:
        """Wait for the port, open the bus and check every servo, the torque left off (retried
        ``startup_attempts`` times, 1 s apart); the adaptive estimates start afresh."""
        cfg: ArmControllerNodeConfig = self.params.config
        self._bus_stopped = None
        self._wait_for_port(cfg.bus.port, cfg.port_wait_s)
        for attempt in range(1, cfg.startup_attempts + 1):
            self.activity = (f"opening the bus on {cfg.bus.port!r} and checking the servos "
                             f"(attempt {attempt} of {cfg.startup_attempts})")
            runner = Xm430BusRunner(Xm430Bus(cfg.bus), cfg.rate_hz, command_timeout_s=None,
                                    control=self._control, on_cycle=self._publish)
            self.runner = runner  # from now on: a stop signal meanwhile, and close() stops it
            try:
                runner.open()
                break
            except Xm430BusError as err:
                self.runner = None  # open() has stopped it
                if attempt == cfg.startup_attempts:
                    raise TransitionRefused(f"arm bus start-up failed {attempt} times, last: "
                                            f"{err}") from None
                self.get_logger().warning(f"arm bus start-up failed ({err}): again in 1 s")
                self.activity = (f"waiting 1 s to open the bus on {cfg.bus.port!r} again "
                                 f"(attempt {attempt} failed: {err})")
                time.sleep(1.0)
        with self._lock:
            self.controller = ArmController(self.params.config.controller)

    def activate_hardware(self) -> None:
        """Torque on (after a fresh read within the safety limits) and the cycle running; the
        arm holds where it is until a fresh reference arrives."""
        with self._lock:
            self._hold, self._holding_since = None, None
            self._tau = np.zeros(len(self.names))
        self.activity = f"turning the torque on (bus {self.params.config.bus.port!r})"
        try:
            self._require_runner().activate()
        except Xm430BusError as err:
            raise TransitionRefused(f"torque on refused: {err}") from None

    def deactivate_hardware(self) -> None:
        """The cycle stopped, Goal Current 0 and the torque off; the bus stays open."""
        try:
            self._require_runner().deactivate()
        except Xm430BusError as err:
            raise TransitionRefused(f"torque off not confirmed: {err}") from None

    def cleanup_hardware(self) -> None:
        """The bus closed (torque off, if it was not)."""
        self.shutdown_hardware()

    def shutdown_hardware(self) -> None:
        """Goal Current 0, torque off, port closed, from any state; idempotent."""
        runner, self.runner = self.runner, None
        if runner is not None:
            runner.stop()

    def _watch_bus(self) -> None:
        """(executor thread, timer) A bus that stopped on a fault takes the node out of
        ``active``: deactivate, then cleanup, so that the lifecycle state tells the truth."""
        runner = self.runner
        if runner is None or runner.last_error is None or runner.running:
            return
        if self.lifecycle_state not in ("active", "inactive"):
            return  # a transition is under way: it will see the closed bus itself
        reason = str(runner.last_error) or repr(runner.last_error)
        self.get_logger().error(f"arm bus stopped ({reason}): leaving {self.lifecycle_state} "
                                f"(configure and activate to start it again)")
        self._bus_stopped = reason
        if self.lifecycle_state == "active" and self.trigger_deactivate() != SUCCESS:
            return  # (cannot fail on a closed bus) tried again at the next tick
        self.trigger_cleanup()

    def _require_runner(self) -> Xm430BusRunner:
        if self.runner is None:
            raise TransitionRefused("the bus is not open (configure first)")
        return self.runner

    def _wait_for_port(self, port: str, wait_s: float) -> None:
        """Until ``port`` exists (a USB device plugged in late, the twin's pty link), at most
        ``wait_s``; TransitionRefused then."""
        deadline = time.monotonic() + wait_s
        if not os.path.exists(port):  # said by run_node if a stop cuts the wait short
            self.activity = f"waiting for bus.port {port!r} (does not exist yet)"
        while not os.path.exists(port):
            if time.monotonic() > deadline:
                raise TransitionRefused(f"bus.port {port!r} does not exist (waited {wait_s} s)")
            time.sleep(0.05)

    # -- the cycle -----------------------------------------------------------------------------

    def _reconfigure(self, cfg: ArmControllerNodeConfig) -> None:
        with self._lock:
            self.controller.reconfigure(cfg.controller)

    def _on_reference(self, raw: bytes) -> None:
        ref = decode_joint_reference(raw, self.names)
        if ref is None:
            self.get_logger().warning(f"arm reference ignored: malformed, without a point of "
                                      f"the joints {list(self.names)} or with a non-finite "
                                      f"value")
            return
        with self._lock:
            self._ref = ref

    def _control(self, reading: JointReading) -> np.ndarray:
        """(bus thread) τ_η for this cycle; the last one again while a joint is stale (no
        adaptation on old encoder values)."""
        now = ros_now_s(self)  # the reference's stamp is on the node clock
        with self._lock:
            if any(reading.stale):
                self._stale_cycles += 1
                return self._tau
            cfg: ArmControllerNodeConfig = self.params.config
            ref = self._ref
            limp = not all(reading.torque_enabled)  # control the others, adapt nothing
            tick = arm_tick(self.controller, 1.0 / cfg.rate_hz, now, reading.eta_rad,
                            reading.eta_dot_rad_s, ref, cfg.reference_timeout_s, self._hold,
                            adapt=not limp)
            if tick.hold_eta_rad is None and self._hold is not None:
                self.get_logger().info("arm reference: tracking")
            elif tick.hold_eta_rad is not None and self._hold is None:
                self._holding_since = now
                if ref is not None:
                    self.get_logger().warning("arm reference stale: holding position")
            self._hold = tick.hold_eta_rad
            self._limp_cycles += limp
            self._tau = tick.tau_Nm
        return tick.tau_Nm

    def _publish(self, reading: JointReading) -> None:
        """(bus thread) joint_states of this cycle, stamped at the read (on the node clock)."""
        stamp = monotonic_to_ros_s(self, reading.stamp_s)
        self._pub.publish(encode_joint_state(stamp, self.names, reading.eta_rad,
                                             reading.eta_dot_rad_s, reading.tau_est_Nm))
        self._rate.tick()

    # -- diagnostics ---------------------------------------------------------------------------

    def _diagnostics(self):
        """``bus`` (hardware_id: the port): OK only while active, cycling, with every joint
        healthy (see the module docstring); ERROR once the bus stopped or a joint is not under
        control, WARN otherwise; ``reference`` while active."""
        port = self.params.config.bus.port
        lifecycle = self.lifecycle_state
        runner = self.runner
        if runner is None:
            if self._bus_stopped is not None:
                return [status("bus", ERROR, f"{lifecycle}: the bus stopped ({self._bus_stopped})"
                                             f": torque off; configure and activate to start it "
                                             f"again", hardware_id=port, lifecycle=lifecycle)]
            return [status("bus", WARN, f"{lifecycle}: bus closed, torque off",
                           hardware_id=port, lifecycle=lifecycle)]
        state = runner.state()
        values = {"lifecycle": lifecycle, "rate_hz": self._rate.rate_hz(),
                  "cycles": state.cycles, "stale_cycles": self._stale_cycles,
                  "limp_cycles": self._limp_cycles, "late_ticks": state.late_ticks,
                  "max_cycle_ms": 1e3 * state.max_cycle_s}
        if state.realtime_refused:
            values["realtime"] = state.realtime_refused
        bus = state.bus
        torque = bus.torque_enabled if bus is not None else ()
        if bus is not None:
            values.update(failures=str(list(bus.failures)), torque_enabled=str(list(torque)),
                          read_retries=bus.read_retries, corrupt_replies=bus.corrupt_replies,
                          hardware_error=str([f"0x{e:02X}" for e in bus.hardware_error]),
                          restarts=bus.restarts, recoveries=bus.recoveries,
                          watchdog_rearms=bus.watchdog_rearms,
                          tick_false_alarms=bus.tick_false_alarms,
                          clamped_commands=bus.clamped_commands,
                          nonfinite_commands=bus.nonfinite_commands)
        if state.last_error is not None or not state.running:
            return [status("bus", ERROR, f"bus stopped: {state.last_error}", hardware_id=port,
                           **values)]
        if not state.cycling:
            return [status("bus", WARN, f"{lifecycle}: torque off", hardware_id=port,
                           **values)]
        problems = bus.problems if bus is not None else ()
        severe = any(p.severe for p in problems)
        texts = [p.text for p in problems]
        off = [name for name, on in zip(self.names, torque, strict=False) if not on]
        if (off or not torque) and not severe:  # never OK, even if the driver gave no reason
            severe = True
            texts.append(f"torque off on {', '.join(off) or 'every joint'}")
        now = time.monotonic()
        texts += [f"recently: {e.text}" for e in (bus.events if bus is not None else ())
                  if now - e.stamp_s <= EVENT_HOLD_S]
        bus_status = (status("bus", ERROR if severe else WARN, "cycling; " + "; ".join(texts),
                             hardware_id=port, **values) if texts
                      else status("bus", OK, "cycling", hardware_id=port, **values))
        with self._lock:
            holding = self._hold is not None
        return [bus_status,
                status("reference", WARN if holding else OK,
                       "holding position (no fresh reference)" if holding else "tracking")]


def main(args=None) -> int:
    return run_node("arm_controller", ArmControllerNode, args)


if __name__ == "__main__":  # python -m: the stop signals recorded from here (see ..entry)
    from ..entry import run_main

    raise SystemExit(run_main(main))
