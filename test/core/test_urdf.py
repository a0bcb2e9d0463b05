"""The generated URDF against the rig model: the same kinematic chain, limits and joint names.

Oracle: the URDF is read back with ``xml.etree`` and its forward kinematics composed here from
the URDF's own numbers (origin xyz + rpy as Rz·Ry·Rx, each joint's rotation as the quaternion
(cos q/2, sin q/2·axis)), independently of :meth:`RigModel.arm_frames` (Rodrigues, row-major
floats). The console script is run as a process on the package's parameter files.
"""

from __future__ import annotations

import math
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import yaml

from aerial_manip_ros.core.errors import ConfigError
from aerial_manip_ros.core.rig import ArmConfig, ArmJointConfig, RigConfig, RigModel
from aerial_manip_ros.core.rotations import quat_to_R, rot_x, rot_y, rot_z
from aerial_manip_ros.core.urdf import BASE_LINK, EE_JOINT, EE_LINK, link_name, rig_urdf

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "config"
N_SAMPLES = 50
TILTED = (0.48, -0.6, 0.64)  # unit, on no coordinate axis

MODIFIED = RigConfig(arm=ArmConfig(
    joints=(
        ArmJointConfig("yaw", (0.0, 0.0, -1.0), (0.03, -0.01, -0.05), None),  # continuous
        ArmJointConfig("shoulder", TILTED, (0.0, 0.02, -0.11), (-1.2, 0.7)),
        ArmJointConfig("elbow", (1.0, 0.0, 0.0), (0.01, 0.0, -0.17), (-2.5, 0.3)),
        ArmJointConfig("wrist", (0.0, 0.6, 0.8), (0.0, 0.0, -0.09), (-0.4, 1.9)),
    ),
    ee_offset_m=(0.02, -0.03, -0.07)))


def _rig_yaml_rig() -> RigConfig:
    """The rig config/rig.yaml flies with: its reference section has no rig key, so the
    defaults of RigConfig (test_console_script_... checks that through the node's binding)."""
    return RigConfig()


RIGS = {"rig.yaml": _rig_yaml_rig(), "modified": MODIFIED}


# -- URDF forward kinematics, from the XML alone ------------------------------------------------


def _floats(text: str | None, n: int) -> np.ndarray:
    assert text is not None
    values = np.array([float(x) for x in text.split()])
    assert values.shape == (n,), text
    return values


def _origin(element: ET.Element) -> np.ndarray:
    """4×4 transform of a joint's <origin xyz rpy> (URDF: R = Rz(yaw)·Ry(pitch)·Rx(roll))."""
    origin = element.find("origin")
    T = np.eye(4)
    if origin is None:
        return T
    roll, pitch, yaw = _floats(origin.get("rpy", "0 0 0"), 3)
    T[:3, :3] = rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)
    T[:3, 3] = _floats(origin.get("xyz", "0 0 0"), 3)
    return T


def _axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    T = np.eye(4)
    T[:3, :3] = quat_to_R(np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis]))
    return T


class Urdf:
    """The parsed URDF: its chain from the root link to ``ee``, joint by joint."""

    def __init__(self, text: str) -> None:
        self.root = ET.fromstring(text)
        assert self.root.tag == "robot"
        self.links = [link.get("name") for link in self.root.findall("link")]
        self.joints = {j.get("name"): j for j in self.root.findall("joint")}
        children = {j.find("child").get("link") for j in self.joints.values()}
        roots = [link for link in self.links if link not in children]
        assert roots == [BASE_LINK], f"one root link, base_link: {roots}"
        by_parent = {j.find("parent").get("link"): j for j in self.joints.values()}
        assert len(by_parent) == len(self.joints), "the URDF is a chain"
        self.chain: list[ET.Element] = []
        link = BASE_LINK
        while link in by_parent:
            joint = by_parent[link]
            self.chain.append(joint)
            link = joint.find("child").get("link")
        assert link == EE_LINK and len(self.chain) == len(self.joints)

    @property
    def moving(self) -> list[ET.Element]:
        return [j for j in self.chain if j.get("type") != "fixed"]

    def frames(self, eta: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
        """Each moving joint's frame origin and axis in base_link, and the ee position."""
        T = np.eye(4)
        origins, axes = [], []
        angles = iter(eta)
        for joint in self.chain:
            T = T @ _origin(joint)
            if joint.get("type") == "fixed":
                continue
            axis = _floats(joint.find("axis").get("xyz"), 3)
            origins.append(T[:3, 3].copy())
            axes.append(T[:3, :3] @ axis)
            T = T @ _axis_rotation(axis, next(angles))
        return origins, axes, T[:3, 3].copy()


def _random_eta(rig: RigConfig, rng: np.random.Generator) -> np.ndarray:
    lims = [j.limits_rad or (-math.pi, math.pi) for j in rig.arm.joints]
    return np.array([rng.uniform(lo, hi) for lo, hi in lims])


# -- tests ------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(RIGS))
def test_urdf_forward_kinematics_equal_the_rig_model(name):
    rig = RIGS[name]
    model = RigModel(rig)
    urdf = Urdf(rig_urdf(rig))
    rng = np.random.default_rng(20240607)
    for _ in range(N_SAMPLES):
        eta = _random_eta(rig, rng)
        origins, axes, p_ee = urdf.frames(eta)
        o_rig, a_rig, p_rig = model.arm_frames(eta)
        np.testing.assert_allclose(p_ee, p_rig, atol=1e-12, err_msg=f"ee at η = {eta}")
        np.testing.assert_allclose(np.array(origins), o_rig, atol=1e-12)
        np.testing.assert_allclose(np.array(axes), a_rig, atol=1e-12)
    # at η = 0 the default arm hangs straight down: p_B_E = (0, 0, −0.45) m
    if name == "rig.yaml":
        np.testing.assert_allclose(urdf.frames(np.zeros(3))[2], [0.0, 0.0, -0.45], atol=1e-15)


@pytest.mark.parametrize("name", sorted(RIGS))
def test_urdf_joint_names_types_and_limits_are_the_rigs(name):
    rig = RIGS[name]
    urdf = Urdf(rig_urdf(rig))
    moving = urdf.moving
    assert [j.get("name") for j in moving] == [j.name for j in rig.arm.joints]
    for element, joint in zip(moving, rig.arm.joints, strict=True):
        assert element.find("child").get("link") == link_name(joint.name)
        limit = element.find("limit")
        assert float(limit.get("effort")) > 0 and float(limit.get("velocity")) > 0
        if joint.limits_rad is None:
            assert element.get("type") == "continuous"
            assert limit.get("lower") is None and limit.get("upper") is None
        else:
            assert element.get("type") == "revolute"
            assert (float(limit.get("lower")), float(limit.get("upper"))) == joint.limits_rad
        assert tuple(_floats(element.find("axis").get("xyz"), 3)) == joint.axis  # exact
        assert tuple(_floats(element.find("origin").get("xyz"), 3)) == joint.offset_m
    ee = urdf.joints[EE_JOINT]
    assert ee.get("type") == "fixed" and ee.find("child").get("link") == EE_LINK
    assert tuple(_floats(ee.find("origin").get("xyz"), 3)) == rig.arm.ee_offset_m
    assert set(urdf.links) == {BASE_LINK, EE_LINK, *(link_name(j.name) for j in rig.arm.joints)}


def test_urdf_every_link_has_a_visual_and_every_material_is_defined():
    root = ET.fromstring(rig_urdf(MODIFIED))
    defined = {m.get("name") for m in root.findall("material")}
    for link in root.findall("link"):
        visuals = link.findall("visual")
        assert visuals, link.get("name")
        for visual in visuals:
            assert visual.find("material").get("name") in defined
            (shape,) = list(visual.find("geometry"))
            assert shape.tag in {"box", "cylinder", "sphere"}
    base = next(link for link in root.findall("link") if link.get("name") == BASE_LINK)
    discs = [v for v in base.findall("visual") if v.find("material").get("name") == "propeller"]
    assert len(discs) == 6  # a hexarotor


def test_urdf_base_link_name_is_the_mocap_nodes_body_frame():
    pytest.importorskip("rclpy", reason="the nodes' frame names live with rclpy's messages")
    from aerial_manip_ros.nodes.msgs import BASE_FRAME

    assert BASE_LINK == BASE_FRAME


@pytest.mark.parametrize("bad", ["base", "ee_joint"])
def test_urdf_refuses_joint_names_that_clash_with_the_fixed_names(bad):
    rig = RigConfig(arm=ArmConfig(joints=(ArmJointConfig(bad, (0.0, 0.0, 1.0),
                                                         (0.0, 0.0, -0.1)),)))
    with pytest.raises(ConfigError) as info:
        rig_urdf(rig)
    assert info.value.key == "rig.arm.joints" and bad in str(info.value)


# -- the console script -----------------------------------------------------------------------


def _console_script(*args: str) -> subprocess.CompletedProcess:
    """``aerial-manip-urdf`` as installed next to this Python, else its module."""
    script = Path(sys.executable).parent / "aerial-manip-urdf"
    command = [str(script)] if script.is_file() else [
        sys.executable, "-m", "aerial_manip_ros.nodes.urdf_tool"]
    return subprocess.run([*command, *args], capture_output=True, text=True, timeout=120,
                          cwd=ROOT)


@pytest.mark.ros
@pytest.mark.parametrize("param_file", ["rig.yaml", "twin.yaml"])
def test_console_script_prints_the_urdf_of_the_parameter_files_rig(param_file):
    result = _console_script(str(CONFIG / param_file))
    assert result.returncode == 0, result.stderr
    assert "warning" not in result.stderr  # the arm publishes the rig's joint names
    urdf = Urdf(result.stdout)  # valid XML, one chain base_link → ee
    assert result.stdout == rig_urdf(RigConfig())  # no rig key: the nodes fly the defaults
    assert [j.get("name") for j in urdf.moving] == ["joint1", "joint2", "joint3"]


@pytest.mark.ros
def test_console_script_reads_a_rig_section_as_the_reference_node_and_writes_a_file(tmp_path):
    """A rig in the map idiom of parameter files (joints: names + entries), to -o FILE."""
    joints = {"names": [j.name for j in MODIFIED.arm.joints]}
    for j in MODIFIED.arm.joints:
        joints[j.name] = {"axis": list(j.axis), "offset_m": list(j.offset_m)}
        if j.limits_rad is not None:  # left out: None, a continuous joint
            joints[j.name]["limits_rad"] = list(j.limits_rad)
    params = tmp_path / "modified.yaml"
    params.write_text(yaml.safe_dump({"/**/reference": {"ros__parameters": {
        "rig": {"arm": {"joints": joints, "ee_offset_m": list(MODIFIED.arm.ee_offset_m)}}}}}))
    out = tmp_path / "rig.urdf"
    result = _console_script(str(params), "--node", "reference", "-o", str(out))
    assert result.returncode == 0, result.stderr
    assert result.stdout == ""
    assert out.read_text() == rig_urdf(MODIFIED)


@pytest.mark.ros
def test_console_script_names_the_offending_key(tmp_path):
    params = tmp_path / "typo.yaml"
    params.write_text(yaml.safe_dump({"/**/reference": {"ros__parameters": {
        "rig": {"arm": {"ee_ofset_m": [0.0, 0.0, -0.1]}}}}}))
    result = _console_script(str(params))
    assert result.returncode == 2
    assert "rig.arm.ee_ofset_m" in result.stderr and result.stdout == ""
