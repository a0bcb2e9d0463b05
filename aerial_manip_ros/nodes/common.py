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
from rclpy.logging import LoggingSeverity
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)
from rclpy.signals import SignalHandlerOptions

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


def ros_to_monotonic_s(t_ros_s: float) -> float:
    """A ROS (system clock) time on the ``time.monotonic()`` clock the drivers use."""
    return t_ros_s - (time.time() - time.monotonic())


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

_SEVERITY = ((logging.CRITICAL, LoggingSeverity.FATAL), (logging.ERROR, LoggingSeverity.ERROR),
             (logging.WARNING, LoggingSeverity.WARN), (logging.INFO, LoggingSeverity.INFO))


class RosLogHandler(logging.Handler):
    """Python ``logging`` records to a ROS logger: the console as ROS prints it, the ROS log
    files and — once :attr:`target` is a node's logger — /rosout. Each message starts with the
    last part of the Python logger's name (``[xm430_bus] …``)."""

    def __init__(self, target: RcutilsLogger) -> None:
        super().__init__(logging.DEBUG)
        self.target = target

    def emit(self, record: logging.LogRecord) -> None:
        try:
            severity = next((sev for level, sev in _SEVERITY if record.levelno >= level),
                            LoggingSeverity.DEBUG)
            source = record.name.rpartition(".")[2]
            self.target.log(f"[{source}] {self.format(record)}", severity)
        except Exception:  # a log line must never take a driver thread down
            self.handleError(record)


def forward_python_logging(target: RcutilsLogger) -> RosLogHandler:
    """Route the package's Python log records (INFO and up) to ``target``; called again, it
    re-targets the one handler (the process's logger at start-up, the node's once built)."""
    log = logging.getLogger(PACKAGE_LOGGER)
    handler = next((h for h in log.handlers if isinstance(h, RosLogHandler)), None)
    if handler is None:
        handler = RosLogHandler(target)
        log.addHandler(handler)
    handler.target = target
    if log.level == logging.NOTSET:
        log.setLevel(logging.INFO)
    log.propagate = False  # not again on stderr through a root handler
    return handler


class NodeStartupError(RuntimeError):
    """The node cannot start (a device missing, a driver refusing): exit status 1."""


_stop_requested = threading.Event()
_stop_raises = True


def _interrupt(signum: int, frame: object) -> None:
    # only the first signal counts: a terminal's Ctrl-C and a launcher both send SIGINT, and
    # the second must not land in the clean-up the first one started, nor kill the
    # interpreter once it has restored the default handlers on its way out
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    if _stop_requested.is_set():
        return
    _stop_requested.set()
    if _stop_raises:
        raise KeyboardInterrupt


def install_stop_signals(raise_interrupt: bool = True) -> None:
    """SIGINT (Ctrl-C) and SIGTERM (systemd, a launcher, `kill`) request a stop once — also
    when the process was started with SIGINT ignored (a background job); from then on both are
    ignored while the process stops. The request raises KeyboardInterrupt in the main thread
    while ``raise_interrupt`` (see :func:`stop_signals_raise`); :func:`spin_until_shutdown`
    returns on it either way."""
    _stop_requested.clear()
    stop_signals_raise(raise_interrupt)
    signal.signal(signal.SIGINT, _interrupt)
    signal.signal(signal.SIGTERM, _interrupt)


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
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    install_stop_signals()
    # a thread woken for a deadline (a 200 Hz sender, the bus cycle) gets the GIL within
    # 0.5 ms instead of Python's default 5 ms
    sys.setswitchinterval(REALTIME_SWITCH_INTERVAL_S)


def run_node(name: str, factory: Callable[[], Node], args: Sequence[str] | None = None) -> int:
    """Init rclpy, build the node, spin until Ctrl-C/SIGTERM, close it, shut down.

    Returns the exit status: 0 after a clean stop, 1 when it cannot start, 2 when the
    parameters are invalid.
    """
    from .ros_params import ParamBinding  # (ros_params imports this module)

    try:
        init_process(args)
    except RCLError as err:  # a params file that does not exist or does not parse, …
        reason = str(err).split(", at ")[0]
        print(f"[{name}] cannot start: {reason}", file=sys.stderr, flush=True)
        return 2 if "param" in reason.lower() else 1
    forward_python_logging(rclpy.logging.get_logger(name))
    node = None
    code = 0
    try:
        node = factory()
        forward_python_logging(node.get_logger())
        process: ProcessConfig = ParamBinding(node, ProcessConfig).config
        executor = make_executor(process.executor)
        executor.add_node(node)
        stop_signals_raise(False)
        spin_until_shutdown(executor)
    except ConfigError as err:
        print(f"[{name}] invalid parameter: {err}", file=sys.stderr, flush=True)
        code = 2
    except NodeStartupError as err:
        print(f"[{name}] cannot start: {err}", file=sys.stderr, flush=True)
        code = 1
    except KeyboardInterrupt:  # a stop signal while the node was being built
        pass
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
    return code
