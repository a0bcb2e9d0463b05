"""Rig kinematics against finite differences and quaternions; RigConfig validation by key."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from aerial_manip_ros.core.errors import ConfigError
from aerial_manip_ros.core.params import load, to_dict
from aerial_manip_ros.core.rig import ArmConfig, ArmJointConfig, RigConfig, RigModel
from aerial_manip_ros.core.rotations import euler_zxy_to_R, quat_to_R

N_SAMPLES = 30
TILTED = (0.48, -0.6, 0.64)  # unit, on no coordinate axis


def rig_with(joints: tuple[ArmJointConfig, ...], ee_offset_m=(0.0, 0.0, -0.13)) -> RigModel:
    return RigModel(RigConfig(arm=ArmConfig(joints=joints, ee_offset_m=ee_offset_m)))


TWO_JOINT = (
    ArmJointConfig("yaw", (0.0, 0.0, 1.0), (0.02, 0.0, -0.05)),
    ArmJointConfig("tilted", TILTED, (0.0, 0.1, -0.2), (-1.0, 1.0)),
)
FIVE_JOINT = (
    ArmJointConfig("j1", (0.0, 0.0, -1.0), (0.0, 0.0, -0.05)),
    ArmJointConfig("j2", (1.0, 0.0, 0.0), (0.0, 0.0, -0.1)),
    ArmJointConfig("j3", TILTED, (0.05, 0.0, -0.1)),
    ArmJointConfig("j4", (0.0, -1.0, 0.0), (0.0, 0.03, -0.1)),
    ArmJointConfig("j5", (0.0, 0.6, 0.8), (0.0, 0.0, -0.08)),
)
RIGS = {
    "default3": RigModel(RigConfig()),
    "two": rig_with(TWO_JOINT, (0.1, 0.0, -0.1)),
    "five": rig_with(FIVE_JOINT, (0.0, 0.02, -0.07)),
}


@pytest.mark.parametrize("name", sorted(RIGS))
def test_fk_jacobian_matches_finite_differences(name, random_q, fd_jacobian):
    rig = RIGS[name]
    rng = np.random.default_rng(20)
    for _ in range(N_SAMPLES):
        q = random_q(rig, rng)
        p_e, J = rig.fk_jacobian(q)
        assert J.shape == (3, 6 + rig.n_joints)
        np.testing.assert_allclose(p_e, rig.fk(q), atol=1e-14)
        np.testing.assert_allclose(J, fd_jacobian(rig.fk, q), atol=1e-7)


@pytest.mark.parametrize("name", sorted(RIGS))
def test_fk_is_the_body_pose_applied_to_the_arm(name, random_q):
    """p_W_E = p + R_v(Θ)·p_B_E(η) (eq. 1), however fk arranges the arithmetic; arm_frames'
    p_B_E is ee_position_B."""
    rig = RIGS[name]
    rng = np.random.default_rng(22)
    for _ in range(N_SAMPLES):
        q = random_q(rig, rng)
        p_B_E = rig.ee_position_B(q[6:])
        np.testing.assert_array_equal(rig.arm_frames(q[6:])[2], p_B_E)
        np.testing.assert_allclose(rig.fk(q), q[:3] + euler_zxy_to_R(*q[3:6]) @ p_B_E,
                                   atol=1e-14)


@pytest.mark.parametrize("name", sorted(RIGS))
def test_jacobian_translation_block_is_identity(name, random_q):
    rig = RIGS[name]
    rng = np.random.default_rng(21)
    for _ in range(5):
        np.testing.assert_array_equal(rig.fk_jacobian(random_q(rig, rng))[1][:, :3], np.eye(3))


def test_fk_at_zero_joints_hangs_straight_down():
    rig = RIGS["default3"]
    rng = np.random.default_rng(22)
    for _ in range(N_SAMPLES):
        q = np.concatenate([rng.uniform(-1.0, 1.0, 6), np.zeros(3)])
        expected = q[:3] + euler_zxy_to_R(*q[3:6]) @ np.array([0.0, 0.0, -0.45])
        np.testing.assert_allclose(rig.fk(q), expected, atol=1e-14)


def test_default_arm_positive_pitch_swings_forward():
    """Joints 2 and 3 turn about −y: a positive angle moves the end-effector toward +x_B."""
    rig = RIGS["default3"]
    assert rig.ee_position_B(np.array([0.0, 0.3, 0.0]))[0] > 0.0
    assert rig.ee_position_B(np.array([0.0, 0.0, 0.3]))[0] > 0.0
    np.testing.assert_allclose(rig.ee_position_B(np.array([0.0, math.pi / 2, 0.0])),
                               [0.26, 0.0, -0.19], atol=1e-14)


@pytest.mark.parametrize("axis", [(0.0, 0.0, 1.0), (0.0, -1.0, 0.0), (-1.0, 0.0, 0.0), TILTED])
def test_joint_rotation_is_the_axis_angle_rotation(axis):
    """One joint: p_B_E = offset + Rot(axis, η)·ee_offset, Rot from the quaternion of the axis."""
    offset = np.array([0.01, -0.02, -0.05])
    ee = np.array([0.1, 0.05, -0.2])
    rig = rig_with((ArmJointConfig("j", axis, tuple(offset)),), tuple(ee))
    a = np.array(axis)
    for eta in np.linspace(-3.0, 3.0, 13):
        q = np.array([math.cos(eta / 2), *(math.sin(eta / 2) * a)])
        np.testing.assert_allclose(rig.ee_position_B(np.array([eta])),
                                   offset + quat_to_R(q) @ ee, atol=1e-14)


def test_rig_masses_and_limits():
    rig = RIGS["two"]
    assert rig.n_q == 8 and rig.joint_names == ("yaw", "tilted")
    assert rig.total_mass_kg == pytest.approx(2.7 + 2 * 0.17)
    assert np.isnan(rig.joint_limits_rad[0]).all()
    np.testing.assert_array_equal(rig.joint_limits_rad[1], [-1.0, 1.0])


# --- Validation through params.load ------------------------------------------------------------

def default_rig_dict() -> dict:
    return to_dict(RigConfig())


def test_default_rig_round_trips_through_load():
    assert RigConfig.from_dict(default_rig_dict()) == RigConfig()
    assert RigConfig.from_dict(None) == RigConfig()


def _set(data: dict, path: tuple, value) -> dict:
    data = copy.deepcopy(data)
    node = data
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return data


INVALID = {
    "non-unit axis": (("arm", "joints", 1, "axis"), [0.0, 1.0, 1.0], "rig.arm.joints[1].axis"),
    "limits reversed": (("arm", "joints", 0, "limits_rad"), [1.0, -1.0],
                        "rig.arm.joints[0].limits_rad"),
    "limits equal": (("arm", "joints", 2, "limits_rad"), [0.5, 0.5],
                     "rig.arm.joints[2].limits_rad"),
    "duplicate names": (("arm", "joints", 2, "name"), "joint1", "rig.arm.joints"),
    "short offset": (("arm", "joints", 2, "offset_m"), [0.0, -0.1], "rig.arm.joints[2].offset_m"),
    "long inertia": (("uav", "inertia_kgm2"), [0.1, 0.1, 0.1, 0.1], "rig.uav.inertia_kgm2"),
    "string mass": (("uav", "mass_kg"), "heavy", "rig.uav.mass_kg"),
    "string element": (("arm", "ee_offset_m"), [0.0, "x", 0.0], "rig.arm.ee_offset_m[1]"),
    "nan mass": (("uav", "mass_kg"), math.nan, "rig.uav.mass_kg"),
    "inf axis": (("arm", "joints", 1, "axis"), [0.0, 0.0, math.inf], "rig.arm.joints[1].axis[2]"),
    "negative mass": (("uav", "mass_kg"), -1.0, "rig.uav.mass_kg"),
    "bool gravity": (("gravity_m_s2",), True, "rig.gravity_m_s2"),
    "unknown key": (("uav", "colour"), "red", "rig.uav.colour"),
    "unknown joint key": (("arm", "joints", 0, "gear_ratio"), 2.0, "rig.arm.joints[0].gear_ratio"),
    "no joints": (("arm", "joints"), [], "rig.arm.joints"),
    "joints not a list": (("arm", "joints"), {"name": "j"}, "rig.arm.joints"),
    "null mass": (("uav", "mass_kg"), None, "rig.uav.mass_kg"),
}


@pytest.mark.parametrize("case", sorted(INVALID))
def test_invalid_rig_config_names_its_key(case):
    path, value, key = INVALID[case]
    with pytest.raises(ConfigError) as info:
        load(RigConfig, _set(default_rig_dict(), path, value), "rig")
    assert info.value.key == key
    assert str(info.value).startswith(key + ":")


def test_missing_joint_name_is_required():
    data = default_rig_dict()
    del data["arm"]["joints"][1]["name"]
    with pytest.raises(ConfigError, match="required") as info:
        RigConfig.from_dict(data)
    assert info.value.key == "rig.arm.joints[1].name"


def test_joint_without_limits_loads_as_none():
    data = _set(default_rig_dict(), ("arm", "joints", 0, "limits_rad"), None)
    config = RigConfig.from_dict(data)
    assert config.arm.joints[0].limits_rad is None
    assert np.isnan(RigModel(config).joint_limits_rad[0]).all()
