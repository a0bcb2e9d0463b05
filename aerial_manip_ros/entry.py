"""The console scripts of the node processes: a stop signal counts from the process's first
instant.

``ros2 run``, ``ros2 launch`` and a terminal start a node through its console script, whose
imports (rclpy, numpy, MuJoCo) take about 1.5 s on a small machine. A Ctrl-C meanwhile would
hit Python's default SIGINT handler (a KeyboardInterrupt traceback in the middle of an import,
exit status 1) or SIGTERM's default action (killed, -15), long before
:func:`~aerial_manip_ros.nodes.common.run_node` installs its handlers. So each script's
function here installs a minimal handler first — it only records the first SIGINT/SIGTERM and
ignores the later ones — and then imports the node's module and calls its ``main()``;
:func:`~aerial_manip_ros.nodes.common.install_stop_signals` takes over from it and counts a
recorded signal as a stop already requested (``run_node`` then returns 0 before building
anything).

This module imports nothing but the standard library's ``signal``, ``sys`` and ``importlib``:
the early handler must be in place before anything heavy is imported. (Python's own start-up,
a few tens of milliseconds before this module runs, is the only window left.)

``python -m aerial_manip_ros.entry <script> [--ros-args …]`` runs a script by its name the same
way (for a launcher that starts ``python -m`` rather than a console script); a node module's
``if __name__ == "__main__"`` block goes through :func:`run_main`.
"""

from __future__ import annotations

import importlib
import signal
import sys
from collections.abc import Callable
from types import FrameType

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
"""The signals that ask a node process to stop (Ctrl-C; systemd, a launcher, ``kill``)."""

SCRIPTS = {
    "mocap": "aerial_manip_ros.nodes.mocap_node",
    "reference": "aerial_manip_ros.nodes.reference_node",
    "uav_controller": "aerial_manip_ros.nodes.uav_controller_node",
    "arm_controller": "aerial_manip_ros.nodes.arm_controller_node",
    "twin": "aerial_manip_ros.nodes.twin_node",
    "aerial-manip-record": "aerial_manip_ros.bags.recorder",
    "aerial-manip-play": "aerial_manip_ros.bags.player",
}
"""Console script → the module whose ``main()`` it runs (every one through ``run_node``)."""

_early_signal: int | None = None


def _record(signum: int, frame: FrameType | None) -> None:
    # only records: no exception may escape into the import under way
    global _early_signal
    if _early_signal is None:
        _early_signal = signum


def install_early_stop() -> None:
    """Record the first SIGINT/SIGTERM from now on (the later ones are ignored) until
    :func:`~aerial_manip_ros.nodes.common.install_stop_signals` takes over."""
    for signum in STOP_SIGNALS:
        signal.signal(signum, _record)


def take_early_stop() -> int | None:
    """The signal the early handler recorded (None: none), forgotten: the caller, which has
    just installed its own handlers, takes the request over."""
    global _early_signal
    signum, _early_signal = _early_signal, None
    return signum


def run_main(main: Callable[[], int | None]) -> int:
    """``main()`` with the early handler installed first; its exit status."""
    install_early_stop()
    return main() or 0


def run_module(module: str) -> int:
    """Install the early handler, then import ``module`` and run its ``main()``."""
    install_early_stop()
    return importlib.import_module(module).main() or 0


def mocap() -> int:
    """``ros2 run aerial_manip_ros mocap``."""
    return run_module(SCRIPTS["mocap"])


def reference() -> int:
    """``ros2 run aerial_manip_ros reference``."""
    return run_module(SCRIPTS["reference"])


def uav_controller() -> int:
    """``ros2 run aerial_manip_ros uav_controller``."""
    return run_module(SCRIPTS["uav_controller"])


def arm_controller() -> int:
    """``ros2 run aerial_manip_ros arm_controller``."""
    return run_module(SCRIPTS["arm_controller"])


def twin() -> int:
    """``ros2 run aerial_manip_ros twin``."""
    return run_module(SCRIPTS["twin"])


def record() -> int:
    """``aerial-manip-record``."""
    return run_module(SCRIPTS["aerial-manip-record"])


def play() -> int:
    """``aerial-manip-play``."""
    return run_module(SCRIPTS["aerial-manip-play"])


def _cli(argv: list[str]) -> int:
    """``python -m aerial_manip_ros.entry <script> [args…]``: ``argv[1:]`` left to the node as
    its command line (``--ros-args …``)."""
    install_early_stop()
    if len(argv) < 2 or argv[1] not in SCRIPTS:
        print(f"usage: python -m aerial_manip_ros.entry {{{','.join(SCRIPTS)}}} [--ros-args …]",
              file=sys.stderr)
        return 2
    sys.argv = [argv[1], *argv[2:]]
    return run_module(SCRIPTS[argv[1]])


if __name__ == "__main__":
    # run as __main__ this module is a copy of its own: the request must be recorded in the
    # one that install_stop_signals reads
    from aerial_manip_ros.entry import _cli as _entry_cli

    raise SystemExit(_entry_cli(sys.argv))
