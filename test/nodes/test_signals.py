"""The stop signals of a node process (nodes/common.py: install_stop_signals, _interrupt,
stop_signals_raise): a terminal's Ctrl-C reaches `ros2 launch` and every node of its process
group, launch then sends each node SIGINT again and, a few seconds later, SIGTERM. The first
signal requests the stop; the ones after it must neither cut the clean-up short nor kill the
process: exit status 0, clean-up done, no traceback."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from rclpy.node import Node
from sensor_msgs.msg import JointState

from aerial_manip_ros.nodes.common import SENSOR_QOS, SpinThread
from aerial_manip_ros.twin.dxl_emulator import DxlBusEmulator, DxlBusEmulatorConfig
from aerial_manip_ros.twin.plant import TwinPlant
from aerial_manip_ros.twin.realtime import RealtimeTwin

REPO = Path(__file__).resolve().parents[2]
TWIN_YAML = REPO / "config" / "twin.yaml"

SEQUENCES = {
    "SIGINT-then-SIGTERM": (signal.SIGINT, signal.SIGTERM),
    "SIGTERM-then-SIGINT": (signal.SIGTERM, signal.SIGINT),
    "Ctrl-C-then-launch": (signal.SIGINT, signal.SIGINT, signal.SIGTERM),
}

# A process that waits as a node's main thread does, then cleans up for 1 s — while the
# further signals arrive. Modes: "raise", in Python code, the request raising
# KeyboardInterrupt; "poll", a loop that polls stop_requested(); "busy", that loop in C code
# (as rclpy's spin_once waits), so that the signals sent meanwhile are all pending when the
# interpreter gets to its handlers. "exit": a non-daemon thread still cleaning up for 1 s
# when the main thread ends, joined by the interpreter on its way out.
PROBE = textwrap.dedent("""
    import hashlib, sys, threading, time
    from aerial_manip_ros.nodes import common
    mode = sys.argv[1]
    common.install_stop_signals(raise_interrupt=mode == "raise")
    print("ready", flush=True)
    try:
        while not common.stop_requested():
            if mode == "busy":
                hashlib.pbkdf2_hmac("sha256", b"x", b"y", 200_000)  # ~0.15 s in C
            else:
                time.sleep(0.01)
    except KeyboardInterrupt:
        print("interrupted", flush=True)
    print("cleaning up", flush=True)
    if mode == "exit":
        threading.Thread(target=lambda: time.sleep(1.0) or print("clean-up done", flush=True)
                         ).start()
    else:
        time.sleep(1.0)
        print("clean-up done", flush=True)
""")


def wait(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


@pytest.mark.parametrize("mode", ["raise", "poll", "busy", "exit"])
@pytest.mark.parametrize("sigs", SEQUENCES.values(), ids=SEQUENCES.keys())
def test_the_first_stop_signal_stops_and_the_later_ones_are_ignored(sigs, mode):
    """Also with the later signals received before the first one is handled (busy): a handler
    that switched them to SIG_IGN would leave them to CPython's "OSError: Signal 15 ignored due
    to race condition" and its traceback."""
    proc = subprocess.Popen([sys.executable, "-c", PROBE, mode], cwd=REPO, env=dict(os.environ),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready", proc.communicate()[1]
        time.sleep(0.05)  # (busy: into a C call)
        for sig in sigs:
            proc.send_signal(sig)
            time.sleep(0.01 if mode == "busy" else 0.1)  # busy: all within one C call
        stdout, stderr = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, stderr
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr
    assert ("interrupted" in stdout) == (mode == "raise"), stdout
    assert stdout.rstrip().endswith("clean-up done"), stdout


def test_a_process_started_with_sigint_ignored_still_stops_on_it():
    """A background job of a non-interactive shell starts with SIGINT ignored."""
    proc = subprocess.Popen([sys.executable, "-c", PROBE, "poll"], cwd=REPO, env=dict(os.environ),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        assert proc.stdout.readline().strip() == "ready", proc.communicate()[1]
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, stderr
    assert stdout.rstrip().endswith("clean-up done"), stdout


SERVOS = {1: (0, 2048, 1), 2: (1, 2048, 1), 3: (2, 2048, 1)}  # as config/twin.yaml wires them


@pytest.mark.ros
@pytest.mark.twin
@pytest.mark.flaky(reruns=2)  # real time on a shared machine: a stalled host can trip the bus
@pytest.mark.parametrize("sigs", [SEQUENCES["SIGINT-then-SIGTERM"],
                                  SEQUENCES["Ctrl-C-then-launch"]],
                         ids=["SIGINT-then-SIGTERM", "Ctrl-C-then-launch"])
def test_the_arm_controller_stops_on_sigint_then_sigterm_with_the_torque_off(sigs, ros):
    """The arm controller under torque gets SIGINT and, while it stops, SIGTERM (and a second
    SIGINT): exit 0, no traceback, and its safe shutdown done — every servo's torque off."""
    ros()
    plant = TwinPlant(timestep_s=0.002)
    plant.place(np.zeros(3), 0.0, np.array([0.0, 0.5, 1.0]), on_ground=True)
    twin = RealtimeTwin(plant, physics_hz=500.0)
    bus = DxlBusEmulator(DxlBusEmulatorConfig(physics_loop_hz=500.0), twin, SERVOS)
    twin.start()
    bus.start()
    probe = Node("probe")
    states: list[JointState] = []
    probe.create_subscription(JointState, "/joint_states", states.append, SENSOR_QOS)
    spinner = SpinThread(probe)
    proc = subprocess.Popen(
        [sys.executable, "-m", "aerial_manip_ros.nodes.arm_controller_node", "--ros-args",
         "--params-file", str(TWIN_YAML), "-p", f"bus.port:={bus.port_path}"],
        cwd=REPO, env=dict(os.environ), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True)
    try:
        assert wait(lambda: len(states) >= 20 or proc.poll() is not None, 30.0), \
            "no joint states"
        assert proc.poll() is None, proc.communicate()[1]
        assert bus.any_torque_enabled()
        for sig in sigs:
            proc.send_signal(sig)
            time.sleep(0.02)  # the later ones while the node closes the bus
        _, stderr = proc.communicate(timeout=20)
        assert proc.returncode == 0, stderr
        assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr
        assert not bus.any_torque_enabled(), "a servo kept its torque on after the stop"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        spinner.stop()
        probe.destroy_node()
        bus.stop()
        twin.stop()
