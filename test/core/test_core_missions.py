"""Mission segments (waypoints, circle, lemniscate, line, hold, arc): C² against finite
differences, their geometry, the joining rule, and YAML errors that name the key."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from aerial_manip_ros.core.errors import ConfigError
from aerial_manip_ros.core.params import iter_params, load, merge, to_dict
from aerial_manip_ros.core.trajectory import (
    CircleSegment,
    MinimumJerkSpline,
    MissionConfig,
    MissionTrajectory,
    quintic,
    ramp_cruise,
)

P_E0 = np.array([-0.5, 0.1, 0.05])
H = 1e-5
MISSIONS_YAML = Path(__file__).resolve().parents[2] / "config" / "scenarios" / "missions.yaml"

CIRCLE = {"type": "circle", "center_m": [-0.5, 0.0, 1.0], "radius_m": 0.3,
          "start_angle_rad": 0.5, "turns": 1.5, "duration_s": 12.0, "ramp_s": 2.5}
CIRCLE_START = [-0.5 + 0.3 * math.cos(0.5), 0.3 * math.sin(0.5), 1.0]
CIRCLE_END = [-0.5 + 0.3 * math.cos(0.5 + 3 * math.pi), 0.3 * math.sin(0.5 + 3 * math.pi), 1.0]
EIGHT = {"type": "lemniscate", "center_m": [-0.4, 0.1, 0.9], "half_length_m": 0.35,
         "heading_rad": 0.7, "laps": 2, "duration_s": 16.0, "ramp_s": 3.0}
WAYPOINTS = {"type": "waypoints", "points": [
    {"t_s": 0.0, "p_m": [-0.4, 0.0, 0.9]}, {"t_s": 2.0, "p_m": [-0.2, 0.2, 1.0]},
    {"t_s": 3.0, "p_m": [-0.3, 0.4, 1.1]}, {"t_s": 6.5, "p_m": [-0.6, 0.1, 0.9]}]}
MISSIONS = {
    "circle": [CIRCLE],
    "lemniscate": [EIGHT],
    "waypoints": [WAYPOINTS],
    "line_hold": [{"type": "line", "from_m": [-0.5, 0.0, 1.0], "to_m": [-0.1, 0.3, 1.1],
                   "duration_s": 4.0}, {"type": "hold", "duration_s": 2.0}],
    "arc": [{"type": "arc"}],
    "sequence": [
        CIRCLE,
        {"type": "line", "to_m": [-0.4, 0.1, 0.9], "duration_s": 3.0},
        {**EIGHT, "laps": 1, "duration_s": 10.0},
        {"type": "hold", "duration_s": 1.0},
        {"type": "waypoints", "points": [{"t_s": 1.5, "p_m": [-0.2, 0.0, 1.0]},
                                         {"t_s": 4.0, "p_m": [-0.3, -0.2, 0.8]}]},
        {"type": "line", "from_m": [-0.3, -0.2, 0.8], "to_m": [-0.5, 0.0, 1.2],
         "duration_s": 2.0},
        {"type": "arc", "center_m": [-0.5, -0.3, 1.2], "radius_m": 0.3,
         "start_angle_rad": math.pi / 2, "sweep_rad": -math.pi, "duration_s": 6.0},
    ],
}


def mission(segments, **extra) -> MissionConfig:
    return load(MissionConfig, {"takeoff": {"duration_s": 3.0, "hold_s": 0.5},
                                "segments": segments, "final_hold_s": 1.0, **extra}, "mission")


def trajectory(name: str) -> MissionTrajectory:
    return MissionTrajectory(mission(MISSIONS[name]), P_E0)


def fd(f, t: float, h: float = H) -> np.ndarray:
    return (np.asarray(f(t + h)) - np.asarray(f(t - h))) / (2 * h)


# -- the time laws and the spline --------------------------------------------------------------


@pytest.mark.parametrize(("T", "r"), [(10.0, 2.0), (4.0, 2.0), (7.0, 0.1)])
def test_ramp_cruise_is_c2_from_rest_to_rest_with_a_constant_rate_between_the_ramps(T, r):
    assert ramp_cruise(0.0, T, r) == (0.0, 0.0, 0.0) and ramp_cruise(T, T, r) == (1.0, 0.0, 0.0)
    assert ramp_cruise(-1.0, T, r) == (0.0, 0.0, 0.0) and ramp_cruise(T + 1, T, r)[0] == 1.0
    assert ramp_cruise(T / 2, T, r)[0] == pytest.approx(0.5, abs=1e-14)  # symmetric
    for t in np.linspace(1e-3, T - 1e-3, 301):
        s, ds, dds = ramp_cruise(t, T, r)
        assert ds == pytest.approx(fd(lambda x: ramp_cruise(x, T, r)[0], t), abs=1e-8)
        assert dds == pytest.approx(fd(lambda x: ramp_cruise(x, T, r)[1], t), abs=1e-6)
        assert 0.0 <= s <= 1.0 and 0.0 <= ds <= 1.0 / (T - r) + 1e-15
        if r <= t <= T - r:
            assert (ds, dds) == pytest.approx((1.0 / (T - r), 0.0), abs=1e-12)
    for t in (0.0, r, T - r, T):  # s̈ continuous where the ramps meet the cruise and the rests
        before, after = ramp_cruise(t - 1e-9, T, r), ramp_cruise(t + 1e-9, T, r)
        assert before == pytest.approx(after, abs=1e-7)


def test_a_two_point_minimum_jerk_spline_is_the_quintic_move():
    start, end = np.array([0.1, -0.2, 0.3]), np.array([0.5, 0.4, -0.1])
    spline = MinimumJerkSpline(np.array([0.0, 3.0]), np.array([start, end]))
    for t in np.linspace(-0.5, 3.5, 41):
        s, ds, dds = quintic(t / 3.0)
        p, v, a = spline.sample(t)
        np.testing.assert_allclose(p, start + s * (end - start), atol=1e-13)
        np.testing.assert_allclose(v, ds / 3.0 * (end - start), atol=1e-13)
        np.testing.assert_allclose(a, dds / 9.0 * (end - start), atol=1e-13)


def test_minimum_jerk_spline_interpolates_at_rest_at_its_ends_and_is_c4_inside():
    rng = np.random.default_rng(7)
    times = np.cumsum(np.concatenate(([0.0], rng.uniform(0.5, 3.0, 5))))
    points = rng.uniform(-1.0, 1.0, (6, 3))
    spline = MinimumJerkSpline(times, points)
    for t, p in zip(times, points, strict=True):
        np.testing.assert_allclose(spline.sample(t)[0], p, atol=1e-12)
    for t in (times[0], times[-1]):
        np.testing.assert_allclose(spline.sample(t)[1:], 0.0, atol=1e-12)

    for t in times[1:-1]:  # jerk and snap from either side: a is a cubic on each piece
        one_sided = []
        for side in (-1.0, 1.0):
            offsets = side * np.linspace(0.02, 0.2, 6)
            acc = np.array([spline.sample(t + d)[2] for d in offsets])
            cubic = np.polynomial.polynomial.polyfit(offsets, acc, 3)  # (4, 3): a(t + d)
            one_sided.append((cubic[1], 2.0 * cubic[2]))  # jerk, snap at t
            np.testing.assert_allclose(cubic[0], spline.sample(t)[2], atol=1e-9)
        (j_left, s_left), (j_right, s_right) = one_sided
        np.testing.assert_allclose(j_left, j_right, atol=1e-7)
        np.testing.assert_allclose(s_left, s_right, atol=1e-6)
        assert np.abs(j_left).max() > 0.1  # not trivially at rest


# -- each mission kind: C² over the whole mission ---------------------------------------------


@pytest.mark.parametrize("name", sorted(MISSIONS))
def test_mission_rates_are_the_derivatives_of_the_mission(name):
    traj = trajectory(name)
    t = np.linspace(-0.3, traj.duration_s + 0.3, 1500)
    at, plus, minus = (np.array([traj.sample(ti) for ti in t + dt]) for dt in (0.0, H, -H))
    rates = (plus - minus) / (2 * H)  # (time, p/v/a, xyz)
    np.testing.assert_allclose(at[:, 1], rates[:, 0], atol=1e-6)
    np.testing.assert_allclose(at[:, 2], rates[:, 1], atol=1e-4)


@pytest.mark.parametrize("name", sorted(MISSIONS))
def test_mission_is_continuous_in_p_v_a_at_every_boundary(name):
    traj = trajectory(name)
    n_segments = len(MISSIONS[name])
    assert len(traj.boundaries_s) == n_segments + 2  # take-off, its hold, the segments
    assert traj.boundaries_s[-1] == traj.path_end_s == pytest.approx(traj.duration_s - 1.0)
    for t in (0.0, *traj.boundaries_s):
        before, after = traj.sample(t - 1e-9), traj.sample(t + 1e-9)
        for x, y in zip(before, after, strict=True):
            np.testing.assert_allclose(x, y, atol=1e-7)
        np.testing.assert_allclose(traj.sample(t)[1:], 0.0, atol=1e-10)  # at rest between them


@pytest.mark.parametrize("name", sorted(MISSIONS))
def test_takeoff_flies_to_the_first_segment_and_the_end_is_held(name):
    traj = trajectory(name)
    np.testing.assert_allclose(traj.sample(-1.0)[0], P_E0, atol=1e-15)
    np.testing.assert_allclose(traj.sample(traj.takeoff_end_s)[0], traj.path_start_m,
                               atol=1e-12)
    np.testing.assert_allclose(traj.sample(traj.path_start_s)[0], traj.path_start_m, atol=1e-12)
    end = traj.sample(traj.path_end_s)[0]
    for t in (traj.duration_s, traj.duration_s + 10.0):
        np.testing.assert_allclose(traj.sample(t)[0], end, atol=1e-12)
    cfg = mission(MISSIONS[name])
    assert traj.duration_s == pytest.approx(3.5 + sum(s.duration_s for s in cfg.segments) + 1.0)


# -- geometry of each kind ---------------------------------------------------------------------


def segment_window(traj: MissionTrajectory, index: int, n: int = 201) -> np.ndarray:
    """Times along segment ``index`` of the path."""
    t0 = traj.boundaries_s[index + 1]
    return np.linspace(t0, traj.boundaries_s[index + 2], n)


def test_circle_turns_at_its_radius_horizontally_at_constant_speed_between_the_ramps():
    traj = trajectory("circle")
    c = np.array(CIRCLE["center_m"])
    np.testing.assert_allclose(traj.path_start_m, CIRCLE_START, atol=1e-15)
    angles = []
    for t in segment_window(traj, 0, 601):
        p, v, _ = traj.sample(t)
        assert p[2] == c[2] and v[2] == 0.0
        assert np.linalg.norm(p[:2] - c[:2]) == pytest.approx(0.3, abs=1e-12)
        angles.append(math.atan2(p[1] - c[1], p[0] - c[0]))
        if traj.path_start_s + 2.5 <= t <= traj.path_end_s - 2.5:
            assert np.linalg.norm(v) == pytest.approx(2 * math.pi * 0.3 * 1.5 / (12.0 - 2.5))
    swept = np.unwrap(angles)
    assert swept[-1] - swept[0] == pytest.approx(3 * math.pi, abs=1e-9)
    assert np.all(np.diff(swept) >= 0.0)
    np.testing.assert_allclose(traj.sample(traj.path_end_s)[0], CIRCLE_END, atol=1e-12)


def test_lemniscate_is_geronos_eight_about_its_centre_from_and_back_to_it():
    traj = trajectory("lemniscate")
    c, a, heading = np.array(EIGHT["center_m"]), EIGHT["half_length_m"], EIGHT["heading_rad"]
    np.testing.assert_allclose(traj.path_start_m, c, atol=1e-15)
    np.testing.assert_allclose(traj.sample(traj.path_end_s)[0], c, atol=1e-12)
    rot = np.array([[math.cos(heading), math.sin(heading)],
                    [-math.sin(heading), math.cos(heading)]])  # world → the eight's frame
    crossings = 0
    for t in segment_window(traj, 0, 801):
        p = traj.sample(t)[0]
        assert p[2] == c[2]
        x, y = rot @ (p[:2] - c[:2])
        assert x ** 4 == pytest.approx(a * a * (x * x - y * y), abs=1e-12)  # x⁴ = a²(x² − y²)
        assert abs(x) <= a + 1e-12 and abs(y) <= a / 2 + 1e-12
        crossings += np.linalg.norm(p - c) < 1e-3
    assert crossings >= 5  # start, middle of each of the 2 laps, end


def test_waypoints_are_passed_at_their_times():
    traj = trajectory("waypoints")
    for w in WAYPOINTS["points"]:
        np.testing.assert_allclose(traj.sample(traj.path_start_s + w["t_s"])[0], w["p_m"],
                                   atol=1e-12)


def test_waypoints_without_a_point_at_zero_start_at_the_previous_end():
    traj = trajectory("sequence")
    start_s = traj.boundaries_s[5]  # the waypoints follow the hold at the eight's centre
    np.testing.assert_allclose(traj.sample(start_s)[0], EIGHT["center_m"], atol=1e-12)
    np.testing.assert_allclose(traj.sample(start_s + 1.5)[0], [-0.2, 0.0, 1.0], atol=1e-12)


def test_line_is_straight_and_hold_is_still():
    traj = trajectory("line_hold")
    start, end = np.array([-0.5, 0.0, 1.0]), np.array([-0.1, 0.3, 1.1])
    for t in segment_window(traj, 0):
        p = traj.sample(t)[0]
        np.testing.assert_allclose(np.cross(p - start, end - start), 0.0, atol=1e-15)
    for t in segment_window(traj, 1):
        p, v, a = traj.sample(t)
        np.testing.assert_allclose(p, end, atol=1e-15)
        assert not v.any() and not a.any()


def test_arc_segment_is_the_c_path():
    by_segment = MissionTrajectory(mission([{"type": "arc", "radius_m": 0.4}]), P_E0)
    by_c_path = MissionTrajectory(load(MissionConfig, {
        "takeoff": {"duration_s": 3.0, "hold_s": 0.5}, "c_path": {"radius_m": 0.4},
        "final_hold_s": 1.0}, "mission"), P_E0)
    assert by_c_path.config.segments == () and by_segment.config.c_path is None
    assert by_segment.duration_s == by_c_path.duration_s
    for t in np.linspace(-1.0, by_c_path.duration_s + 1, 301):
        for x, y in zip(by_segment.sample(t), by_c_path.sample(t), strict=True):
            np.testing.assert_array_equal(x, y)


def test_sample_returns_fresh_arrays():
    traj = trajectory("sequence")
    for t in (0.5, *traj.boundaries_s, traj.boundaries_s[3] + 1.0):
        expected = [x.copy() for x in traj.sample(t)]
        for x in traj.sample(t):
            x += 1.0
        for x, y in zip(traj.sample(t), expected, strict=True):
            np.testing.assert_array_equal(x, y)


# -- YAML --------------------------------------------------------------------------------------


def raises_at(key: str, segments, **extra) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        mission(segments, **extra)
    assert info.value.key == key, info.value
    return info.value


@pytest.mark.parametrize(("segments", "key"), [
    ({"type": "hold"}, "mission.segments"),
    ([5], "mission.segments[0]"),
    ([CIRCLE, {"duration_s": 2.0}], "mission.segments[1].type"),
    ([CIRCLE, {"type": "spiral"}], "mission.segments[1].type"),
    ([CIRCLE, {"type": 3}], "mission.segments[1].type"),
    ([{**CIRCLE, "radius_m": None}], "mission.segments[0].radius_m"),
    ([{k: v for k, v in CIRCLE.items() if k != "radius_m"}], "mission.segments[0].radius_m"),
    ([{**CIRCLE, "radius_m": "big"}], "mission.segments[0].radius_m"),
    ([{**CIRCLE, "radius_m": -0.3}], "mission.segments[0].radius_m"),
    ([{**CIRCLE, "center_m": [0.0, 1.0]}], "mission.segments[0].center_m"),
    ([{**CIRCLE, "sweep_rad": 1.0}], "mission.segments[0].sweep_rad"),
    ([{**CIRCLE, "turns": 0.0}], "mission.segments[0].turns"),
    ([{**CIRCLE, "ramp_s": 6.5}], "mission.segments[0].ramp_s"),
    ([{**EIGHT, "laps": 0}], "mission.segments[0].laps"),
    ([{**EIGHT, "laps": 1.5}], "mission.segments[0].laps"),
    ([{**EIGHT, "ramp_s": 9.0}], "mission.segments[0].ramp_s"),
    ([CIRCLE, {"type": "line", "duration_s": 1.0}], "mission.segments[1].to_m"),
    ([CIRCLE, {"type": "hold", "duration_s": 0.0}], "mission.segments[1].duration_s"),
    ([{"type": "waypoints", "points": []}], "mission.segments[0].points"),
    ([{"type": "waypoints", "points": [{"t_s": 0.0, "p_m": [0, 0, 1]}]}],
     "mission.segments[0].points[0].t_s"),
    ([{"type": "waypoints", "points": [{"t_s": 0.0, "p_m": [0, 0, 1]}, {"t_s": 2.0},
                                       ]}], "mission.segments[0].points[1].p_m"),
    ([{"type": "waypoints", "points": [{"t_s": 0.0, "p_m": [0, 0, 1]},
                                       {"t_s": 2.0, "p_m": [0, 1, 1]},
                                       {"t_s": 2.0, "p_m": [1, 1, 1]}]}],
     "mission.segments[0].points[2].t_s"),
    ([{"type": "waypoints", "points": [{"t_s": -1.0, "p_m": [0, 0, 1]}]}],
     "mission.segments[0].points[0].t_s"),
    ([{"type": "waypoints", "points": {"t_s": 0.0}}], "mission.segments[0].points"),
])
def test_segment_errors_name_the_key(segments, key):
    raises_at(key, segments)


@pytest.mark.parametrize(("segments", "key"), [
    ([{"type": "hold", "duration_s": 1.0}], "mission.segments[0].type"),
    ([{"type": "line", "to_m": [0, 0, 1], "duration_s": 1.0}], "mission.segments[0].from_m"),
    ([{"type": "waypoints", "points": [{"t_s": 1.0, "p_m": [0, 0, 1]}]}],
     "mission.segments[0].points[0].t_s"),
    ([CIRCLE, {**CIRCLE, "start_angle_rad": 0.0}], "mission.segments[1].center_m"),
    ([CIRCLE, {"type": "line", "from_m": CIRCLE_START, "to_m": [0, 0, 1], "duration_s": 1.0}],
     "mission.segments[1].from_m"),
    ([CIRCLE, {"type": "waypoints", "points": [{"t_s": 0.0, "p_m": CIRCLE_START},
                                               {"t_s": 1.0, "p_m": [0, 0, 1]}]}],
     "mission.segments[1].points[0].p_m"),
    ([CIRCLE, {**EIGHT, "center_m": CIRCLE_START}], "mission.segments[1].center_m"),
    ([CIRCLE, {"type": "arc"}], "mission.segments[1].center_m"),
])
def test_segments_that_do_not_join_name_the_segment(segments, key):
    err = raises_at(key, segments)
    if key.startswith("mission.segments[1]"):
        assert "segment 0 ends" in err.reason and f"{CIRCLE_END[0]:.6f}"[:7] in err.reason


def test_segments_join_within_a_micrometre():
    def line_from(offset_m: float) -> list[dict]:
        start = [c + offset_m / math.sqrt(3) for c in CIRCLE_END]
        return [CIRCLE, {"type": "line", "from_m": start, "to_m": [0, 0, 1], "duration_s": 1.0}]

    assert len(mission(line_from(0.5e-6)).segments) == 2
    raises_at("mission.segments[1].from_m", line_from(10e-6))


def test_c_path_and_segments_together_name_segments_and_c_path_null_allows_them():
    err = raises_at("mission.segments", [CIRCLE], c_path={"radius_m": 0.3})
    assert "c_path: null" in err.reason
    assert mission([CIRCLE], c_path=None).c_path is None


def test_the_default_mission_is_the_c():
    assert MissionConfig().c_path is not None and MissionConfig().segments == ()
    assert load(MissionConfig, {"c_path": None}, "mission") == MissionConfig()


@pytest.mark.parametrize("name", sorted(MISSIONS))
def test_segments_round_trip_through_to_dict(name):
    cfg = mission(MISSIONS[name])
    data = to_dict(cfg)
    assert [s["type"] for s in data["segments"]] == [s["type"] for s in MISSIONS[name]]
    assert load(MissionConfig, data, "mission") == cfg


def test_python_construction_validates_too():
    with pytest.raises(ConfigError) as info:
        CircleSegment(center_m=(0.0, 0.0, 1.0), radius_m=0.3, duration_s=3.0, ramp_s=2.0)
    assert info.value.key == "ramp_s"


def test_every_segment_field_is_declared_for_the_parameter_tables():
    rows = {r.name: r for r in iter_params(MissionConfig, "mission")}
    assert rows["mission.segments"].type_name == \
        "list[waypoints | circle | lemniscate | line | hold | arc]"
    assert rows["mission.segments[type=circle].radius_m"].required
    assert rows["mission.segments[type=circle].radius_m"].spec.units == "m"
    assert rows["mission.segments[type=waypoints].points[].t_s"].spec.units == "s"
    assert rows["mission.segments[type=arc].radius_m"].default == 0.5
    assert rows["mission.c_path.radius_m"].default == 0.5
    assert all(r.spec.description for r in rows.values())


# -- the scenario file of missions -------------------------------------------------------------


def missions_yaml_cases() -> list[tuple[str, dict]]:
    data = yaml.safe_load(MISSIONS_YAML.read_text(encoding="utf-8"))
    base = data.get("mission", {})
    return [(c["name"], merge(base, c.get("set", {}).get("mission", {}))) for c in data["cases"]]


def test_missions_yaml_has_one_valid_c2_mission_per_kind():
    cases = missions_yaml_cases()
    kinds = set()
    for name, data in cases:
        cfg = load(MissionConfig, data, f"{name}.mission")
        kinds.update(s.type for s in cfg.segments)
        traj = MissionTrajectory(cfg, np.array([0.0, 0.0, 0.05]))
        for t in traj.boundaries_s:
            for x, y in zip(traj.sample(t - 1e-9), traj.sample(t + 1e-9), strict=True):
                np.testing.assert_allclose(x, y, atol=1e-7)
    assert kinds == {"waypoints", "circle", "lemniscate", "line", "hold", "arc"}
    assert len(cases) >= 5
