"""Fault cases that need the whole graph in flight: MOCAP and PX4 faults seen end to end, nodes
killed, hung, restarted and started twice, a reference that jumps, and the landing.

Each case is a flight of its own (:mod:`.flight`): the twin and the four rig nodes as processes
with ``config/twin.yaml``, Example 2's mission, the fault injected once the UAV is in the air,
the outcome watched through the nodes' own outputs (``flight_state``, diagnostics, the PX4
emulator's counters) and the twin's truth; then the landing, a clean stop, and the checks of
:meth:`.flight.Flight.finish` (bag readable, no non-finite command, torque off).
"""

from __future__ import annotations

import signal
import subprocess
import time

from .base import FaultCase, Outcome, expect
from .flight import Flight, in_subprocess

AIRBORNE_M = 0.6
"""Altitude above the stand (m, truth) from which a case injects its fault."""

KEPT_FLYING_M = 0.3
"""A UAV that stays above this altitude (m) through a fault kept flying."""


def _airborne(f: Flight, timeout_s: float = 25.0) -> None:
    t0 = time.monotonic()
    while f.altitude() < AIRBORNE_M:
        if time.monotonic() - t0 > timeout_s:
            raise RuntimeError(f"not airborne within {timeout_s} s (altitude "
                               f"{f.altitude():.2f} m, states {'→'.join(f.states_seen())}, "
                               f"reference: {f.diagnostic('reference: nsb').get('message')})")
        f.sleep(0.1)
    f.sleep(1.0)


def _landing_checks(f: Flight) -> list[tuple[bool, str]]:
    end = f.finish()
    return [(end["landed"], "landed and disarmed"),
            (end["stowed"], f"arm stowed at touchdown (η {end['eta_at_touchdown']})"),
            (not any(e.startswith("arm bus") for e in end["events"]), "no bus trip")]


def _failsafe_landing(f: Flight, what: str, max_s: float) -> Outcome:
    """After a fault that must end in the failsafe landing: landing within ``max_s``."""
    took = f.wait_state(("landing",), max_s)
    checks = [(took is not None, f"failsafe landing within {max_s} s")]
    checks += _landing_checks(f)
    end = f.finish()
    observed = (f"{what}: failsafe AUTO.LAND after {took:.2f} s, " if took is not None else
                f"{what}: no failsafe landing, ") + \
        f"{'landed' if end['landed'] else 'not landed'}, arm " \
        f"{'stowed' if end['stowed'] else 'not stowed'}"
    return expect(observed, checks, took_s=took)


# -- MOCAP --------------------------------------------------------------------------------------

def mocap_glitches(f: Flight) -> Outcome:
    """Short MOCAP faults one after the other: each must leave the flight as it was."""
    _airborne(f)
    lows = {}
    for fault, settle_s in (("mocap.dropout:0.2", 2.0), ("mocap.jump:1.0", 1.5),
                            ("mocap.nan_quaternion", 1.5), ("mocap.backwards:0.05", 1.5),
                            ("mocap.half_rate:3.0", 4.0)):
        f.inject(fault)
        lows[fault] = round(f.min_altitude(settle_s), 3)
    states = f.states_seen()
    odometry = f.diagnostic("mocap: odometry")
    checks = [(set(states[states.index("flying"):]) == {"flying"} if "flying" in states
               else False, "flying throughout (no failsafe)"),
              (min(lows.values()) > KEPT_FLYING_M, f"altitude above {KEPT_FLYING_M} m")]
    checks += _landing_checks(f)
    return expect(f"flew through all five (lowest {min(lows.values()):.2f} m), states "
                  f"{'→'.join(dict.fromkeys(states))}", checks, lowest_m=lows,
                  mocap_diagnostics=odometry)


def mocap_dropout(f: Flight, seconds: float) -> Outcome:
    _airborne(f)
    f.inject(f"mocap.dropout:{seconds}")
    return _failsafe_landing(f, f"MOCAP dropout {seconds} s", 1.0)


def mocap_frozen(f: Flight) -> Outcome:
    _airborne(f)
    f.inject("mocap.freeze:3.0")
    return _failsafe_landing(f, "frozen MOCAP", 1.5)


# -- PX4 ----------------------------------------------------------------------------------------

def _pilot_has_it(f: Flight, fault: str, what: str) -> Outcome:
    """PX4 leaves OFFBOARD: the controller says pilot, stops streaming, does not re-engage by
    itself; ``resume`` re-engages it; then it lands."""
    _airborne(f)
    f.inject(fault)
    took = f.wait_state(("pilot",), 3.0)
    streamed = f.setpoints_received(1.0) if took is not None else -1
    f.sleep(1.0)
    still_pilot = f.state() == "pilot"
    low = f.min_altitude(1.0)
    resumed = f.call("resume") if still_pilot else None
    flying_again = resumed is not None and resumed.success and f.state() == "flying"
    if flying_again:
        low = min(low, f.min_altitude(3.0))
    checks = [(took is not None, "flight state pilot within 3 s"),
              (streamed == 0, f"no setpoint streamed while the pilot has it (got {streamed})"),
              (still_pilot, "no re-engagement unasked"),
              (low > KEPT_FLYING_M, f"held by PX4 above {KEPT_FLYING_M} m"),
              (flying_again, "resume re-engages OFFBOARD")]
    checks += _landing_checks(f)
    return expect(f"{what}: pilot after {took if took is None else round(took, 2)} s, "
                  f"{streamed} setpoints streamed in 1 s, "
                  f"resume: {resumed.message if resumed else '-'}", checks,
                  lowest_m=low)


def rc_mode_switch(f: Flight) -> Outcome:
    return _pilot_has_it(f, "px4.rc_mode:POSCTL", "RC switch to POSCTL")


def px4_failsafe(f: Flight) -> Outcome:
    return _pilot_has_it(f, "px4.failsafe:hold", "PX4 failsafe (hold)")


def heartbeat_loss(f: Flight) -> Outcome:
    _airborne(f)
    f.inject("px4.heartbeat_loss:3.0")
    f.sleep(2.8)
    lost = f.diagnostic("uav_controller: px4_link")
    low = f.min_altitude(3.0)
    back = f.diagnostic("uav_controller: px4_link")
    checks = [(lost.get("level", 0) >= 2, f"link reported lost ({lost.get('message')})"),
              (back.get("level", 2) == 0, f"link reported back ({back.get('message')})"),
              (f.state() == "flying", "flying on (setpoints still streamed)"),
              (low > KEPT_FLYING_M, f"altitude above {KEPT_FLYING_M} m")]
    checks += _landing_checks(f)
    return expect(f"link lost ({lost.get('message')}), back ({back.get('message')}), state "
                  f"{f.state()}", checks, lowest_m=low)


def battery_low(f: Flight) -> Outcome:
    _airborne(f)
    f.inject("px4.battery_low")
    f.sleep(1.5)
    link = f.diagnostic("uav_controller: px4_link")
    checks = [(link.get("level", 0) >= 1 and "battery" in link.get("message", "").lower(),
               f"battery low in the diagnostics ({link.get('message')})"),
              (f.state() == "flying", "flying on (PX4's battery failsafe decides)")]
    checks += _landing_checks(f)
    return expect(f"diagnostics: {link.get('message')}; state {f.state()}", checks)


# -- nodes killed, hung, restarted, doubled -----------------------------------------------------

def kill_uav_controller(f: Flight) -> Outcome:
    _airborne(f)
    f.kill("uav_controller")
    f.restart("uav_controller")  # at once: back while PX4 still holds
    took = f.wait_state(("pilot",), 15.0)
    armed = f.fresh_px4().get("armed") == "True"
    streamed = f.setpoints_received(1.0) if armed and f.state() == "pilot" else 0
    failsafes = [e for e in f.monitor.events if e.startswith("PX4 failsafe")]
    checks = [(bool(failsafes), "PX4's offboard-loss failsafe"),
              (took is not None, "the restarted controller says pilot (PX4 armed without it)"),
              (streamed == 0, f"it streams nothing while PX4 flies (got {streamed}: no zero "
                              f"thrust)")]
    checks += _landing_checks(f)
    return expect(f"{'; '.join(failsafes) or 'no PX4 failsafe'}; restarted: pilot after "
                  f"{took if took is None else round(took, 1)} s, {streamed} setpoints in 1 s",
                  checks)


def kill_arm_controller(f: Flight) -> Outcome:
    _airborne(f)
    f.kill("arm_controller")
    low = f.min_altitude(2.0)
    f.restart("arm_controller")
    t0 = time.monotonic()
    bus = {}
    while time.monotonic() - t0 < 20.0:
        bus = f.diagnostic("arm_controller: bus")
        if bus.get("level") == 0 and bus.get("received_s", 0) > t0:
            break
        f.sleep(0.2)
    low = min(low, f.min_altitude(2.0))
    checks = [(low > KEPT_FLYING_M, f"the UAV kept flying (lowest {low:.2f} m)"),
              (bus.get("level") == 0 and bus.get("received_s", 0) > t0,
               f"the restarted arm controller's bus OK ({bus.get('message')})"),
              (f.state() == "flying", "flying on")]
    checks += _landing_checks(f)
    return expect(f"UAV flew on (lowest {low:.2f} m); restarted bus: {bus.get('message')}",
                  checks)


def _held_or_odometry_failsafe(f: Flight, low: float) -> tuple[list[tuple[bool, str]], str]:
    """The UAV held its last reference and flies on — or, where the hung or joining process
    stalled the odometry's DDS publishing past odometry_timeout_s (seen on this 2-core machine:
    Fast DDS's shared-memory transport, see README), the odometry failsafe landed it. Both are
    safe; anything else is not."""
    failsafe = [e for e in f.monitor.events if "failsafe: odometry" in e]
    if failsafe:
        return [(f.state() in ("landing", "idle"), "the odometry failsafe landing")], \
            f"odometry stalled: {failsafe[0]}"
    return [(low > KEPT_FLYING_M, f"held at rest (lowest {low:.2f} m)"),
            (f.state() == "flying", "flying on")], f"held (lowest {low:.2f} m), flying on"


def kill_reference(f: Flight) -> Outcome:
    _airborne(f)
    f.kill("reference")
    low = f.min_altitude(3.0)
    f.restart("reference")
    f.sleep(5.0)
    low = min(low, f.min_altitude(2.0))
    nsb = f.diagnostic("reference: nsb")
    checks, what = _held_or_odometry_failsafe(f, low)
    checks.append((nsb.get("received_s", 0) > 0 and nsb.get("level", 2) < 2,
                   f"the restarted reference publishes ({nsb.get('message')})"))
    checks += _landing_checks(f)
    return expect(f"{what}; restarted reference: {nsb.get('message')}", checks)


def kill_mocap(f: Flight) -> Outcome:
    _airborne(f)
    f.kill("mocap")
    took = f.wait_state(("landing",), 1.0)
    f.restart("mocap")
    checks = [(took is not None, "failsafe landing within 1 s")]
    checks += _landing_checks(f)
    return expect(f"failsafe AUTO.LAND after {took if took is None else round(took, 2)} s; "
                  f"mocap restarted", checks)


def reference_stops(f: Flight) -> Outcome:
    _airborne(f)
    f.freeze("reference", 3.0)
    low = f.min_altitude(0.1)
    f.sleep(2.0)
    low = min(low, f.min_altitude(2.0))
    checks, what = _held_or_odometry_failsafe(f, low)
    checks += _landing_checks(f)
    return expect(f"reference hung 3 s: {what}", checks)


def reference_jump(f: Flight) -> Outcome:
    _airborne(f)
    f.monitor.publish_uav_reference_offset(2.0)
    f.sleep(0.5)
    controller = f.diagnostic("uav_controller: controller")
    low = f.min_altitude(2.0)
    checks = [("reference" in controller.get("message", ""),
               f"the jump refused and reported ({controller.get('message')})"),
              (low > KEPT_FLYING_M, "flying on at its reference"),
              (f.state() == "flying", "flying on")]
    checks += _landing_checks(f)
    return expect(f"{controller.get('message')}", checks)


def duplicate_node(f: Flight) -> Outcome:
    _airborne(f)
    command = f.graph.command("uav_controller")
    log = f.workdir / "logs" / "uav_controller.duplicate.log"
    with open(log, "wb") as out:
        twin = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True)
        try:
            code = twin.wait(30.0)
        except subprocess.TimeoutExpired:
            twin.send_signal(signal.SIGINT)
            code = twin.wait(10.0)
    said = log.read_text(errors="replace").strip().splitlines()
    streamed = f.setpoints_received(1.0)
    checks = [(code == 1, f"the second uav_controller refused to start (exit {code})"),
              (any("already running" in line or "in use by another process" in line
                   for line in said), "it says another one runs (by name or by its link)"),
              (streamed > 150, f"the first streams on ({streamed} setpoints in 1 s)"),
              (f.state() == "flying", "flying on")]
    checks += _landing_checks(f)
    return expect(f"second instance: exit {code}: {said[-1] if said else ''}", checks)


# -- landing ------------------------------------------------------------------------------------

def landing(f: Flight) -> Outcome:
    _airborne(f)
    f.sleep(4.0)
    answer = f.call("land")
    stowing = f.state() == "stowing" or "stowing" in f.states_seen()
    checks = [(answer.success, f"land accepted ({answer.message})"),
              (stowing, "stowing before AUTO.LAND")]
    checks += _landing_checks(f)
    end = f.finish()
    return expect(f"{answer.message}; touchdown with η {end['eta_at_touchdown']}", checks)


def _flight_case(name: str, fault: str, expected: str, function, *args) -> FaultCase:
    return FaultCase(name, fault, expected, in_subprocess(function, *args), slow=True)


CASES: tuple[FaultCase, ...] = (
    _flight_case("graph.mocap_glitches", "in flight: MOCAP dropout 0.2 s, 1 m jump, NaN "
                 "quaternion, stamps 50 ms back, half rate 3 s",
                 "flies on: each sample rejected or bridged by prediction, no failsafe",
                 mocap_glitches),
    _flight_case("graph.mocap_dropout_1s", "MOCAP dropout 1 s in flight",
                 "failsafe AUTO.LAND after odometry_timeout_s, arm stowed", mocap_dropout, 1.0),
    _flight_case("graph.mocap_dropout_5s", "MOCAP dropout 5 s in flight",
                 "failsafe AUTO.LAND after odometry_timeout_s, arm stowed", mocap_dropout, 5.0),
    _flight_case("graph.mocap_frozen", "MOCAP frozen (same pose, new stamps) in flight",
                 "odometry stops: failsafe AUTO.LAND, arm stowed", mocap_frozen),
    _flight_case("graph.rc_mode_switch", "RC mode switch to POSCTL in flight",
                 "pilot: setpoints stopped, arm stowed, no re-engagement until `resume`",
                 rc_mode_switch),
    _flight_case("graph.px4_failsafe", "PX4's own failsafe engages (hold) in flight",
                 "pilot: setpoints stopped, arm stowed, no re-engagement until `resume`",
                 px4_failsafe),
    _flight_case("graph.heartbeat_loss", "no autopilot HEARTBEAT for 3 s in flight",
                 "link ERROR in diagnostics, setpoints streamed on, OK when back",
                 heartbeat_loss),
    _flight_case("graph.battery_low", "PX4 battery low (SYS_STATUS + STATUSTEXT)",
                 "WARN in diagnostics, flying on (PX4's battery failsafe decides)",
                 battery_low),
    _flight_case("graph.kill_uav_controller", "UAV controller killed (SIGKILL) in flight, "
                 "restarted", "PX4's offboard-loss failsafe; restarted: pilot, streams nothing",
                 kill_uav_controller),
    _flight_case("graph.kill_arm_controller", "arm controller killed (SIGKILL) in flight, "
                 "restarted", "servos stop (Bus Watchdog); UAV flies on; restarted: bus OK",
                 kill_arm_controller),
    _flight_case("graph.kill_reference", "reference killed (SIGKILL) in flight, restarted",
                 "UAV holds its last reference (or, if the odometry stalls with it, the "
                 "odometry failsafe lands); restarted: holds the end-effector",
                 kill_reference),
    _flight_case("graph.kill_mocap", "mocap killed (SIGKILL) in flight, restarted",
                 "failsafe AUTO.LAND, arm stowed", kill_mocap),
    _flight_case("graph.reference_stops", "reference hung 3 s (SIGSTOP) in flight",
                 "UAV holds its last reference at rest, flies on after (or, if the odometry "
                 "stalls with it, the odometry failsafe lands)", reference_stops),
    _flight_case("graph.reference_jump", "a UAV reference 2 m from the vehicle",
                 "refused (max_reference_error_m) and reported, flying on", reference_jump),
    _flight_case("graph.duplicate_node", "a second uav_controller with the same name",
                 "the second refuses to start (exit 1: its link is in use), the first flies on",
                 duplicate_node),
    _flight_case("landing.stowed", "`land` in flight",
                 "hold while the arm stows, then AUTO.LAND; touchdown stowed, no bus trip",
                 landing),
)
