"""arm_controller's diagnostics and lifecycle under the arm bus faults, in-process on the bus
emulator (its joint model, no MuJoCo): every fault the driver reports shows in the ``bus``
status (never OK, the joint and the servo named), a limp joint holds the adaptive estimates, and
a bus that stops takes the node to ``unconfigured`` (what ``ros2 lifecycle get`` says) until
configure and activate start it again."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.node import Node

from aerial_manip_ros.nodes.arm_controller_node import ArmControllerNode
from aerial_manip_ros.nodes.common import ERROR, OK, WARN, stamp_to_s
from aerial_manip_ros.twin.dxl_emulator import DxlBusEmulator, DxlBusEmulatorConfig

pytestmark = [pytest.mark.ros, pytest.mark.twin, pytest.mark.flaky(reruns=2)]

JOINTS = ("joint1", "joint2", "joint3")
SERVOS = {1: (0, 2048, 1), 2: (1, 2048, 1), 3: (2, 2048, 1)}


def arm_params(port: str, **bus) -> dict:
    limits = {"joint1": [-3.1416, 3.1416], "joint2": [-0.7, 2.2], "joint3": [-2.2, 2.2]}
    joints = {name: {"servo_id": i + 1, "limits_rad": limits[name], "zero_offset_ticks": 2048,
                     "direction": 1} for i, name in enumerate(JOINTS)}
    return {"reference_timeout_s": 0.3, "port_wait_s": 2.0,
            "bus": {"port": port, "bus_watchdog_ms": 500, "reply_timeout_ms": 20.0,
                    "error_poll_hz": 10.0, "joints": {"names": list(JOINTS), **joints}, **bus}}


def level(s) -> int:
    return s.level[0] if isinstance(s.level, (bytes, bytearray)) else int(s.level)


class Probe:
    """Records ``/diagnostics`` and calls the node's lifecycle services."""

    def __init__(self, node: ArmControllerNode, spin) -> None:
        self.node, self.spin = node, spin
        self.probe = Node("probe")
        self.nodes = [node, self.probe]
        self.diags: list[DiagnosticArray] = []
        self.probe.create_subscription(DiagnosticArray, "/diagnostics", self.diags.append, 10)
        self._get = self.probe.create_client(GetState, "/arm_controller/get_state")
        self._change = self.probe.create_client(ChangeState, "/arm_controller/change_state")

    def bus_status(self, predicate, timeout_s: float = 5.0):
        """The first ``bus`` status published from now on that satisfies ``predicate``."""
        t0 = time.time()

        def found():
            return next((s for a in self.diags if stamp_to_s(a.header.stamp) > t0
                         for s in a.status if s.name.endswith(": bus") and predicate(s)), None)

        assert self.spin(self.nodes, lambda: found() is not None, timeout_s), \
            f"no such bus status; last: {self.last_bus()}"
        return found()

    def last_bus(self) -> str:
        found = [f"{level(s)} {s.message}" for a in self.diags for s in a.status
                 if s.name.endswith(": bus")]
        return found[-1] if found else "none"

    def _call(self, client, request):
        assert self.spin(self.nodes, client.service_is_ready, 5.0)
        future = client.call_async(request)
        assert self.spin(self.nodes, future.done, 20.0)
        return future.result()

    def lifecycle(self) -> str:
        return self._call(self._get, GetState.Request()).current_state.label

    def transition(self, transition_id: int) -> bool:
        return self._call(self._change, ChangeState.Request(
            transition=Transition(id=transition_id))).success

    def destroy(self) -> None:
        self.probe.destroy_node()


@contextlib.contextmanager
def active_node(ros, spin, **bus) -> Iterator[tuple[DxlBusEmulator, ArmControllerNode, Probe]]:
    with DxlBusEmulator(DxlBusEmulatorConfig(), None, SERVOS) as emulator:
        ros(arm_params(emulator.port_path, **bus), "arm_controller")
        node = ArmControllerNode()
        probe = Probe(node, spin)
        try:
            assert probe.transition(Transition.TRANSITION_CONFIGURE), node.failure
            assert probe.transition(Transition.TRANSITION_ACTIVATE), node.failure
            probe.bus_status(lambda s: level(s) == OK and s.message == "cycling")
            yield emulator, node, probe
        finally:
            node.close()
            node.destroy_node()
            probe.destroy()
        assert not emulator.any_torque_enabled()


def test_an_error_bit_outside_the_shutdown_set_is_a_warning_naming_the_servo(ros, spin):
    with active_node(ros, spin) as (emulator, node, probe):
        emulator.inject("input_voltage:1")
        s = probe.bus_status(lambda s: "input voltage" in s.message)
        assert level(s) == WARN
        assert "joint1 (servo 1): Hardware Error Status (70) = 0x01 (input voltage)" in s.message
        assert "torque stays on" in s.message
        assert emulator.status().servos[1].torque_enabled and node.runner.cycling


def test_an_overload_is_an_error_and_the_limp_joint_holds_the_estimates(ros, spin):
    with active_node(ros, spin) as (emulator, node, probe):
        emulator.inject("overload:2")
        s = probe.bus_status(lambda s: "overload" in s.message)
        assert level(s) == ERROR
        assert "joint2 (servo 2): Hardware Error Status (70) = 0x20 (overload): torque off by " \
               "the servo, latched until REBOOT" in s.message
        assert spin([node], lambda: node._limp_cycles > 5, 3.0)
        held = node.controller.N_hat.copy()
        limp = node._limp_cycles
        assert spin([node], lambda: node._limp_cycles > limp + 10, 3.0)
        np.testing.assert_array_equal(node.controller.N_hat, held)
        assert node.runner.cycling  # the others are still controlled
        assert not emulator.status().servos[2].torque_enabled


def test_a_restarted_servo_left_limp_is_an_error_never_ok(ros, spin):
    with active_node(ros, spin, recover_power_loss=False, max_consecutive_failures=100) as (
            emulator, node, probe):
        emulator.inject("power_loss:3:0.2")
        s = probe.bus_status(lambda s: "restarted" in s.message)
        assert level(s) == ERROR
        assert "joint3 (servo 3): torque off: servo restarted" in s.message
        time.sleep(0.5)
        s = probe.bus_status(lambda s: True)
        assert level(s) == ERROR and "servo restarted" in s.message  # still: limp
        assert not emulator.status().servos[3].torque_enabled


def test_a_recovered_servo_is_reported_as_a_recent_action(ros, spin):
    with active_node(ros, spin, max_consecutive_failures=100) as (emulator, node, probe):
        emulator.inject("power_loss:2:0.2")
        s = probe.bus_status(lambda s: "recovered after its restart" in s.message)
        assert level(s) == WARN and "recently: servo 2 (joint2)" in s.message
        assert emulator.status().servos[2].torque_enabled and node.runner.cycling


def test_a_bus_that_stops_takes_the_node_to_unconfigured_until_configure_and_activate(
        ros, spin):
    with active_node(ros, spin) as (emulator, node, probe):
        emulator.inject("no_reply:3")
        assert spin(probe.nodes, lambda: node.lifecycle_state == "unconfigured", 5.0)
        assert probe.lifecycle() == "unconfigured"
        assert not emulator.any_torque_enabled()
        s = probe.bus_status(lambda s: s.message.startswith("unconfigured"))
        assert level(s) == ERROR
        assert "the bus stopped (servo 3 (joint3): no valid status packet" in s.message
        assert "configure and activate to start it again" in s.message
        emulator.inject("clear")
        assert probe.transition(Transition.TRANSITION_CONFIGURE), node.failure
        assert probe.transition(Transition.TRANSITION_ACTIVATE), node.failure
        assert probe.lifecycle() == "active" and emulator.any_torque_enabled()
        probe.bus_status(lambda s: level(s) == OK and s.message == "cycling")
