"""What every node shares: start-up with validated parameters, QoS, diagnostics, rates, time.

A node module defines a ``Node`` subclass whose constructor takes its parameters through a
:class:`~.ros_params.ParamBinding` and a ``main(args=None)`` that calls :func:`run_node`. An
invalid parameter stops the node at start-up with one line naming it (exit status 2); Ctrl-C
and SIGTERM close it cleanly (its ``close()`` stops its drivers), exit status 0.

Executors are chosen here, for every process: :func:`make_executor` builds rclpy's
EventsExecutor (C++, about a third of the CPU per callback of the SingleThreadedExecutor on a
small machine) unless the node's ``executor`` parameter says ``single_threaded``; either is
driven by :func:`spin_until_shutdown` (a ``spin_once`` loop: the EventsExecutor's ``spin()``
does not deliver here) or, beside a main thread that does other work, by :class:`SpinThread`.
"""

from __future__ import annotations

import atexit
import collections
import logging
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from pathlib import Path

import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy._rclpy_pybind11 import RCLError
from rclpy.context import Context
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.impl.rcutils_logger import RcutilsLogger
from rclpy.lifecycle import LifecycleNode, State, TransitionCallbackReturn
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)
from rclpy.signals import SignalHandlerOptions

from .. import entry
from ..core.errors import ConfigError
from ..core.params import param

SENSOR_QOS = qos_profile_sensor_data
"""Subscriptions to sensor streams (MOCAP poses, odometry, joint states): best effort, depth 5
(a late sample is worth nothing; the newest counts). Matches reliable and best-effort
publishers alike."""
SENSOR_PUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                            reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.VOLATILE)
"""Publishers of sensor streams: reliable, so that a subscriber with the default (reliable) QoS
— RViz, MoveIt, ``ros2 topic echo`` — connects too; to a best-effort subscriber a reliable
writer sends best effort (no acknowledgements, no resends)."""
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
"""References and commands: reliable, depth 1 (only the newest matters)."""
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
"""Events a late subscriber must still see (the mission start)."""

REALTIME_SWITCH_INTERVAL_S = 0.0005
OK, WARN, ERROR, STALE = 0, 1, 2, 3  # diagnostic_msgs/DiagnosticStatus levels


def resolve_config_path(name: str, key: str) -> Path:
    """``name`` as given, else under the package's installed ``config/`` (share directory),
    else under the source tree's; ConfigError(key) when it is nowhere."""
    candidates = [Path(name)]
    if not Path(name).is_absolute():
        try:
            from ament_index_python.packages import get_package_share_directory

            candidates.append(Path(get_package_share_directory("aerial_manip_ros")) / "config"
                              / name)
        except (ImportError, LookupError, ValueError, OSError):
            pass
        candidates.append(Path(__file__).resolve().parents[2] / "config" / name)
    for path in candidates:
        if path.is_file():
            return path
    raise ConfigError(key, name, "no such file (looked in "
                                 f"{', '.join(str(c) for c in candidates)})")


def stamp_to_s(stamp: Time) -> float:
    """A message stamp in seconds (ROS time: the system clock)."""
    return stamp.sec + 1e-9 * stamp.nanosec


def s_to_stamp(t_s: float) -> Time:
    sec = int(t_s // 1)
    return Time(sec=sec, nanosec=min(int(round((t_s - sec) * 1e9)), 999_999_999))


def ros_now_s(node: Node) -> float:
    return node.get_clock().now().nanoseconds * 1e-9


def ros_to_monotonic_s(node: Node, t_ros_s: float) -> float:
    """A time on ``node``'s clock (ROS time: the system clock, or /clock with use_sim_time) on
    the ``time.monotonic()`` clock the drivers use: as long before monotonic now as it is
    before the node clock's now (so a simulated clock makes nothing look stale that is not)."""
    return time.monotonic() - (ros_now_s(node) - t_ros_s)


def monotonic_to_ros_s(node: Node, t_monotonic_s: float) -> float:
    """A driver's ``time.monotonic()`` time on ``node``'s clock (the inverse of
    :func:`ros_to_monotonic_s`): e.g. the stamp of a bus reading."""
    return ros_now_s(node) - (time.monotonic() - t_monotonic_s)


class RateMeter:
    """Events per second over the last ``window_s`` (s) of arrivals on the monotonic clock."""

    def __init__(self, window_s: float = 2.0) -> None:
        self.window_s = window_s
        self._times: collections.deque[float] = collections.deque()
        self.count = 0

    def tick(self, now_s: float | None = None) -> None:
        now = time.monotonic() if now_s is None else now_s
        self._times.append(now)
        self.count += 1
        self._trim(now)

    def _trim(self, now: float) -> None:
        while self._times and now - self._times[0] > self.window_s:
            self._times.popleft()

    def rate_hz(self, now_s: float | None = None) -> float:
        now = time.monotonic() if now_s is None else now_s
        self._trim(now)
        if len(self._times) < 2:
            return 0.0
        span = max(now - self._times[0], self._times[-1] - self._times[0])
        return (len(self._times) - 1) / span if span > 0 else 0.0


DIAGNOSTICS_TOPIC = "/diagnostics"
"""Where diagnostic_aggregator and rqt_robot_monitor look: absolute, whatever the namespace
(each status is named after the node's fully qualified name)."""


def status(name: str, level: int, message: str, hardware_id: str = "", **values: object
           ) -> DiagnosticStatus:
    """A DiagnosticStatus; ``hardware_id`` the device it is about (a serial port, a MAVLink
    URL), empty for a status of software; ``values`` become its key/value pairs (floats with 4
    significant digits)."""
    pairs = [KeyValue(key=k, value=f"{v:.4g}" if isinstance(v, float) else str(v))
             for k, v in values.items()]
    return DiagnosticStatus(level=bytes([level]), name=name, message=message,
                            hardware_id=hardware_id, values=pairs)


class Diagnostics:
    """Publishes on :data:`DIAGNOSTICS_TOPIC` at ``rate_hz`` the statuses ``collect()``
    returns, each named ``<node's fully qualified name>: <status name>``."""

    def __init__(self, node: Node, collect: Callable[[], Sequence[DiagnosticStatus]],
                 rate_hz: float = 2.0, callback_group=None) -> None:
        self._node = node
        self._collect = collect
        self._pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        self._timer = node.create_timer(1.0 / rate_hz, self.publish,
                                        callback_group=callback_group)

    def publish(self) -> None:
        node = self._node
        try:
            statuses = list(self._collect())
        except Exception as err:  # a diagnostics bug must not take the node down
            statuses = [status(node.get_name(), ERROR, f"diagnostics failed: {err!r}")]
        prefix = node.get_fully_qualified_name().lstrip("/")
        for s in statuses:
            s.name = f"{prefix}: {s.name}" if s.name else prefix
        msg = DiagnosticArray(status=statuses)
        msg.header.stamp = node.get_clock().now().to_msg()
        self._pub.publish(msg)


EXECUTORS = ("events", "single_threaded")
"""The executors a node may run on (parameter ``executor``)."""

SPIN_PERIOD_S = 0.1
"""Longest wait of one ``spin_once``: how soon a spin loop sees a stop or a shutdown."""


@dataclass(frozen=True)
class ProcessConfig:
    """Parameters of the process around a node, declared by :func:`run_node` on every node."""

    executor: str = param("events", choices=EXECUTORS, read_only=True, description=(
        "rclpy executor of the node's callbacks: events (rclpy.experimental.EventsExecutor, "
        "C++) or single_threaded (rclpy's SingleThreadedExecutor, the fallback)"))


PROCESS_PARAMETERS = frozenset(f.name for f in fields(ProcessConfig))
"""Declared by :func:`run_node` after the node is built: a node's own check of undeclared
parameters lets them pass."""


def make_executor(kind: str = "events", context: Context | None = None) -> Executor:
    """A new executor of ``kind`` (one of :data:`EXECUTORS`)."""
    if kind == "events":
        return EventsExecutor(context=context)
    if kind == "single_threaded":
        return SingleThreadedExecutor(context=context)
    raise ConfigError("executor", kind, f"must be one of {', '.join(EXECUTORS)}")


def spin_until_shutdown(executor: Executor, stop: threading.Event | None = None,
                        context: Context | None = None) -> None:
    """Run ``executor``'s callbacks until the context shuts down, a stop signal arrives (see
    :func:`install_stop_signals`) or ``stop`` is set."""
    context = context or rclpy.get_default_context()
    try:
        while context.ok() and not _stop_requested.is_set() and not (
                stop is not None and stop.is_set()):
            executor.spin_once(timeout_sec=SPIN_PERIOD_S)
    except ExternalShutdownException:  # the context shut down meanwhile
        pass


class SpinThread:
    """``nodes`` served by an executor of their own in a background thread (for a main thread
    that does other work, or callbacks that must not wait behind others); :meth:`stop` ends the
    thread and the executor."""

    def __init__(self, *nodes: Node, kind: str = "events", name: str = "spin") -> None:
        self.executor = make_executor(kind)
        for node in nodes:
            self.executor.add_node(node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        spin_until_shutdown(self.executor, self._stop)

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        self._thread.join(timeout_s)
        if not self._thread.is_alive():
            self.executor.shutdown(timeout_sec=timeout_s)


PACKAGE_LOGGER = "aerial_manip_ros"
"""The Python logger of the package's modules (drivers, twin): ``logging.getLogger(__name__)``."""

class RosLogHandler(logging.Handler):
    """Python ``logging`` records to a ROS logger: the console as ROS prints it, the ROS log
    files and — once :attr:`target` is a node's logger — /rosout. Each message starts with the
    last part of the Python logger's name (``[xm430_bus] …``)."""

    def __init__(self, target: RcutilsLogger) -> None:
        super().__init__(logging.DEBUG)
        self.target = target

    def emit(self, record: logging.LogRecord) -> None:
        try:
            message = f"[{record.name.rpartition('.')[2]}] {self.format(record)}"
            target, level = self.target, record.levelno
            # one call site per severity: rclpy's logger fixes the severity of each call site
            # (the first frame outside rclpy) at its first call, and refuses another one later
            if level >= logging.CRITICAL:
                target.fatal(message)
            elif level >= logging.ERROR:
                target.error(message)
            elif level >= logging.WARNING:
                target.warning(message)
            elif level >= logging.INFO:
                target.info(message)
            else:
                target.debug(message)
        except Exception:  # a log line must never take a driver thread down
            self.handleError(record)


def forward_python_logging(target: RcutilsLogger) -> RosLogHandler:
    """Route the package's Python log records (INFO and up) to ``target``; called again, it
    re-targets the one handler (the process's logger at start-up, the node's once built).

    The package's loggers that exist by then are made to propagate to it: a process that
    imported ``launch`` (a launch file's process, a test run in a Jazzy environment) creates
    its loggers as launch's LaunchLogger, which does not propagate."""
    log = logging.getLogger(PACKAGE_LOGGER)
    handler = next((h for h in log.handlers if isinstance(h, RosLogHandler)), None)
    if handler is None:
        handler = RosLogHandler(target)
        log.addHandler(handler)
    handler.target = target
    if log.level == logging.NOTSET:
        log.setLevel(logging.INFO)
    log.propagate = False  # not again on stderr through a root handler
    for name, child in list(logging.Logger.manager.loggerDict.items()):
        if name.startswith(PACKAGE_LOGGER + ".") and isinstance(child, logging.Logger):
            child.propagate = True
    return handler


class NodeStartupError(RuntimeError):
    """The node cannot start (a device missing, a driver refusing): exit status 1."""


_stop_requested = threading.Event()
_stop_raises = True
_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_ignore_at_exit_registered = False


def _interrupt(signum: int, frame: object) -> None:
    # only the first signal counts: a terminal's Ctrl-C and a launcher both send SIGINT (and
    # the launcher SIGTERM after a while); the later ones must not land in the clean-up the
    # first one started. The handler stays installed and returns on them: switching to
    # SIG_IGN here would leave a signal already received but not yet handled (a SIGTERM
    # right behind the SIGINT, while the main thread was in C code) without a handler, and
    # CPython prints "OSError: Signal 15 ignored due to race condition" with a traceback.
    if _stop_requested.is_set():
        return
    _stop_requested.set()
    if _stop_raises:
        raise KeyboardInterrupt


def _ignore_stop_signals_at_exit() -> None:
    # (atexit: after the non-daemon threads are joined, before the interpreter's finalization
    # puts SIG_DFL back in place of Python handlers, which would let a late signal kill the
    # process on its way out, status -2 or -15.) Out of a signal handler, signal.signal()
    # first runs the handlers of signals already received: no race.
    if threading.current_thread() is not threading.main_thread():
        return
    stop_signals_raise(False)  # a signal now only sets the request
    for signum in _STOP_SIGNALS:
        if signal.getsignal(signum) is _interrupt:
            signal.signal(signum, signal.SIG_IGN)


def install_stop_signals(raise_interrupt: bool = True) -> None:
    """SIGINT (Ctrl-C) and SIGTERM (systemd, a launcher, `kill`) request a stop once — also
    when the process was started with SIGINT ignored (a background job); from then on both are
    ignored while the process stops, and at its exit. The request raises KeyboardInterrupt in
    the main thread while ``raise_interrupt`` (see :func:`stop_signals_raise`);
    :func:`spin_until_shutdown` returns on it either way.

    These handlers take over from the early one of the console scripts
    (:mod:`aerial_manip_ros.entry`): a signal it recorded — one that arrived while the node's
    modules were being imported — counts as a stop already requested (with
    ``raise_interrupt``, KeyboardInterrupt is raised here at once)."""
    global _ignore_at_exit_registered
    if not _ignore_at_exit_registered:  # first: a KeyboardInterrupt below must not skip it
        atexit.register(_ignore_stop_signals_at_exit)
        _ignore_at_exit_registered = True
    _stop_requested.clear()
    stop_signals_raise(raise_interrupt)
    for signum in _STOP_SIGNALS:
        signal.signal(signum, _interrupt)
    # after the handlers are ours: a signal from now on is _interrupt's, one before was recorded
    if entry.take_early_stop() is not None and not _stop_requested.is_set():
        _stop_requested.set()
        if raise_interrupt:
            raise KeyboardInterrupt


def stop_signals_raise(raise_interrupt: bool) -> None:
    """Whether a stop signal raises KeyboardInterrupt in the main thread (a main thread that
    waits in Python code) or only sets the request (a main thread that spins an executor: the
    loop sees it within :data:`SPIN_PERIOD_S`, and no callback is cut off half-way)."""
    global _stop_raises
    _stop_raises = raise_interrupt


def stop_requested() -> bool:
    """A stop signal has arrived."""
    return _stop_requested.is_set()


def init_process(args: Sequence[str] | None = None) -> None:
    """Init rclpy for a process of the graph: the stop signals are this module's alone (rclpy's
    own handlers, restored at its shutdown, would let a late second Ctrl-C kill the process
    in its clean-up)."""
    install_stop_signals()
    init_rclpy(args)


def init_rclpy(args: Sequence[str] | None = None) -> None:
    """``rclpy.init`` without rclpy's signal handlers (see :func:`init_process`); raises
    RCLError for bad ROS arguments (a params file that does not exist or parse)."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    # a thread woken for a deadline (a 200 Hz sender, the bus cycle) gets the GIL within
    # 0.5 ms instead of Python's default 5 ms
    sys.setswitchinterval(REALTIME_SWITCH_INTERVAL_S)


def run_node(name: str, factory: Callable[[], Node], args: Sequence[str] | None = None) -> int:
    """Install the stop signals, init rclpy, build the node, spin until Ctrl-C/SIGTERM, close
    it, shut down.

    A :class:`HardwareNode` whose ``autostart`` parameter is true is configured, then
    activated, before the spinning starts (see :func:`autostart`); with it false the node
    waits unconfigured for its lifecycle services (``ros2 lifecycle set <node> configure``).

    A stop signal ends the process with status 0 whenever it arrives, without a traceback,
    after the safe shutdown of what was already opened (the later signals are ignored):

    * before the node is built — while the console script imported the modules (recorded by
      :mod:`aerial_manip_ros.entry`) or during ``rclpy.init`` — nothing is built;
    * while the node is built, the build completes (a constructor that starts threads or opens
      devices is never left half-made), then the node is closed without starting;
    * during the autostart, the transition under way is cut short (the configure may wait
      seconds for a device), the node's ``close()`` makes safe what it had opened, and the
      line ``[<name>] stopped during start-up: <what it was doing>`` goes to stderr (see
      :attr:`HardwareNode.activity`);
    * while spinning, or in the clean-up, the clean-up runs to its end.

    Returns the exit status: 0 after a stop, 1 when it cannot start (a transition of the
    autostart refused: the one line ``[<name>] cannot start: <reason>`` on stderr), 2 when the
    parameters are invalid.
    """
    from .ros_params import ParamBinding  # (ros_params imports this module)

    # a stop only sets the request, except during the autostart (_autostart_or_stop): never a
    # KeyboardInterrupt in the middle of rclpy.init, a constructor or the clean-up
    install_stop_signals(raise_interrupt=False)
    if stop_requested():  # while the modules were imported: nothing opened yet
        return 0
    try:
        init_rclpy(args)
    except RCLError as err:  # a params file that does not exist or does not parse, …
        reason = str(err).split(", at ")[0]
        print(f"[{name}] cannot start: {reason}", file=sys.stderr, flush=True)
        return 2 if "param" in reason.lower() else 1
    forward_python_logging(rclpy.logging.get_logger(name))
    node = None
    code = 0
    try:
        if not stop_requested():
            node = factory()
            forward_python_logging(node.get_logger())
            process: ProcessConfig = ParamBinding(node, ProcessConfig).config
            if isinstance(node, HardwareNode) and node.autostart and not stop_requested():
                _autostart_or_stop(name, node)
            if not stop_requested():
                executor = make_executor(process.executor)
                executor.add_node(node)
                spin_until_shutdown(executor)
    except ConfigError as err:
        print(f"[{name}] invalid parameter: {err}", file=sys.stderr, flush=True)
        code = 2
    except NodeStartupError as err:
        print(f"[{name}] cannot start: {err}", file=sys.stderr, flush=True)
        code = 1
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
    return code


def _autostart_or_stop(name: str, node: HardwareNode) -> None:
    """:func:`autostart`, cut short by a stop signal: the one stretch of :func:`run_node`
    where a stop raises KeyboardInterrupt in the main thread (a configure may wait seconds for
    a device, in Python code); a stop prints what the start-up was doing. NodeStartupError as
    :func:`autostart`."""
    try:
        try:
            stop_signals_raise(True)
            if stop_requested():  # it arrived before raising was on
                raise KeyboardInterrupt
            autostart(node)
        finally:
            stop_signals_raise(False)
    except KeyboardInterrupt:  # (at most one per process: only the first signal raises)
        print(f"[{name}] stopped during start-up: {node.activity or 'starting'}",
              file=sys.stderr, flush=True)


class TransitionRefused(Exception):
    """A lifecycle transition of a :class:`HardwareNode` cannot be made; the message is the
    reason (naming the offending parameter or device)."""


_ACTIVITIES = {"configure": "configuring", "activate": "activating",
               "deactivate": "deactivating", "cleanup": "cleaning up",
               "shutdown": "shutting down"}
"""A transition under way, in words (:attr:`HardwareNode.activity` before its hook says more)."""


class HardwareNode(LifecycleNode):
    """A managed (lifecycle) node in front of a device, modelled on ros2_control's hardware
    interfaces: the constructor declares the parameters and makes what needs no hardware;
    the subclass's hooks do the rest —

    * :meth:`configure_hardware` (configure): open the device and check it, nothing moving;
    * :meth:`activate_hardware` (activate): power and the control cycle on;
    * :meth:`deactivate_hardware` (deactivate): back to the configured, idle device;
    * :meth:`cleanup_hardware` (cleanup): the device closed;
    * :meth:`shutdown_hardware` (shutdown, error, :meth:`close`): the safe shutdown from any
      state; idempotent.

    A hook refuses its transition by raising :class:`TransitionRefused` (any other exception
    refuses it too, as ``<transition> failed: <error>``): the transition returns FAILURE, the
    reason is kept in :attr:`failure` and logged as one line; a refused configure leaves the
    device closed (:meth:`cleanup_hardware`). :attr:`lifecycle_state` is the primary state the
    node is in (the label of lifecycle_msgs/State), updated when a transition completes.
    """

    def __init__(self, node_name: str, **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        self.lifecycle_state = "unconfigured"
        self.failure: str | None = None
        self.log_refusals = True  # off while run_node's autostart prints the reason itself
        self.activity: str | None = None
        """What the transition under way is doing now, in words (``configuring``; a hook says
        more: ``waiting for bus.port '/dev/ttyACM0' (does not exist yet)``); None between
        transitions. run_node prints it when a stop signal cuts the autostart short."""

    @property
    def autostart(self) -> bool:
        """The ``autostart`` parameter (declared by the node's configuration): run_node
        configures and activates the node at start-up."""
        return not self.has_parameter("autostart") or bool(
            self.get_parameter("autostart").value)

    # hooks: the subclass's ------------------------------------------------------------------

    def configure_hardware(self) -> None:
        """Open and check the device, nothing moving; raise TransitionRefused."""

    def activate_hardware(self) -> None:
        """Power and the control cycle on; raise TransitionRefused."""

    def deactivate_hardware(self) -> None:
        """Back to the configured, idle device; raise TransitionRefused."""

    def cleanup_hardware(self) -> None:
        """Close the device."""

    def shutdown_hardware(self) -> None:
        """The safe shutdown from any state; idempotent."""

    # the lifecycle callbacks ----------------------------------------------------------------

    def on_configure(self, state: State) -> TransitionCallbackReturn:
        return self._transition("configure", self.configure_hardware, "inactive")

    def on_activate(self, state: State) -> TransitionCallbackReturn:
        return self._transition("activate", self.activate_hardware, "active")

    def on_deactivate(self, state: State) -> TransitionCallbackReturn:
        return self._transition("deactivate", self.deactivate_hardware, "inactive")

    def on_cleanup(self, state: State) -> TransitionCallbackReturn:
        return self._transition("cleanup", self.cleanup_hardware, "unconfigured")

    def on_shutdown(self, state: State) -> TransitionCallbackReturn:
        return self._transition("shutdown", self.shutdown_hardware, "finalized")

    def on_error(self, state: State) -> TransitionCallbackReturn:
        """(a transition raised past :meth:`_transition`) The safe shutdown; unconfigured."""
        self._transition("error processing", self.shutdown_hardware, "unconfigured")
        return TransitionCallbackReturn.SUCCESS

    def _transition(self, name: str, hook: Callable[[], None], target: str
                    ) -> TransitionCallbackReturn:
        self.activity = _ACTIVITIES.get(name, name)  # the hook may say more
        try:
            hook()
        except TransitionRefused as err:
            reason = str(err)
        except Exception as err:  # a driver's surprise: refused, never a traceback
            reason = f"{name} failed: {err!r}"
        else:
            self.lifecycle_state, self.failure, self.activity = target, None, None
            return TransitionCallbackReturn.SUCCESS
        self.failure, self.activity = reason, None
        if self.log_refusals:
            self.get_logger().error(f"{name} refused: {reason}")
        if name == "configure":
            try:
                self.cleanup_hardware()
            except Exception as err:
                self.get_logger().error(f"cleanup after the refused configure failed: {err!r}")
        return TransitionCallbackReturn.FAILURE

    def close(self) -> None:
        """The safe shutdown from any state (run_node calls it on Ctrl-C/SIGTERM): the
        shutdown transition where the state machine allows it (not in the middle of another
        one), then :meth:`shutdown_hardware` in any case."""
        if self.lifecycle_state in ("unconfigured", "inactive", "active"):
            try:
                self.trigger_shutdown()
            except Exception:  # RCLError: a transition under way (a stop signal cut it off)
                pass
        self.shutdown_hardware()

    def destroy_node(self) -> None:
        """Node.destroy_node, then the lifecycle state machine: it holds the rcl node, which
        (rclpy 7.1) would otherwise stay in the graph — its services still discoverable, a
        stale twin of the next node of the name — until the garbage collector finds the
        Python node."""
        super().destroy_node()
        self._state_machine.destroy_when_not_in_use()


def autostart(node: HardwareNode) -> None:
    """Configure, then activate, ``node``; NodeStartupError with the reason of the transition
    that was refused (not logged by the node: run_node prints it as its one line)."""
    node.log_refusals = False
    try:
        for trigger in (node.trigger_configure, node.trigger_activate):
            if trigger() != TransitionCallbackReturn.SUCCESS:
                raise NodeStartupError(node.failure or f"{trigger.__name__} failed")
    finally:
        node.log_refusals = True
