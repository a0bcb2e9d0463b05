"""URDF of the rig, generated from the same :class:`~.rig.RigConfig` the controller flies with.

Why generated: a hand-written URDF would be a second copy of the arm's geometry that drifts from
the rig section of the parameter file; robot_state_publisher and RViz would then show an arm that
is not the one the NSB generator and the controllers compute with. Here every number of the
kinematic chain comes from the rig model, so URDF forward kinematics equal
:meth:`~.rig.RigModel.arm_frames` (``test/core/test_urdf.py`` checks it).

The chain, in the rig model's conventions (module docstring of :mod:`.rig`):

- ``base_link`` is the body frame B (FLU), the child of the MOCAP node's ``world → base_link``
  transform; its visual is a simple hexarotor (hub, six arms, motors, propeller discs, battery,
  the sizes of the twin's MuJoCo model).
- One revolute joint per arm joint, named as the joint (the name the arm controller publishes in
  ``joint_states``): origin ``xyz`` = the joint's ``offset_m`` in the previous link's frame,
  ``rpy`` = 0 (the rig model has no fixed rotation between joints), ``axis`` = the joint's axis,
  limits = ``limits_rad`` (a joint without limits is ``continuous``). Its child link is
  ``<joint>_link``: a servo box at the joint and a bar to the next joint (or the end-effector).
- A fixed joint ``ee_joint`` to the link ``ee`` at ``ee_offset_m`` in the last link's frame.

The URDF is for visualization and TF (robot_state_publisher, RViz): it carries no inertias (the
dynamics live in the rig model and the twin's MuJoCo model). URDF requires an effort and a
velocity limit on a revolute joint; they are the XM430-W350's at 12 V, for display only.

ROS-free: plain Python (``xml.etree``); the console script ``aerial-manip-urdf`` that reads a
parameter file is :mod:`aerial_manip_ros.nodes.urdf_tool`.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Sequence

from .errors import ConfigError
from .rig import RigConfig, RigModel

ROBOT_NAME = "aerial_manipulator"
BASE_LINK = "base_link"
"""The body frame B; the same name as the MOCAP node's default ``body_frame_id``."""
EE_LINK = "ee"
EE_JOINT = "ee_joint"
JOINT_EFFORT_N_M = 4.1
"""XM430-W350-T stall torque at 12 V: the URDF's mandatory effort limit (display only)."""
JOINT_VELOCITY_RAD_S = 4.8
"""XM430-W350-T no-load speed at 12 V (46 rpm): the URDF's mandatory velocity limit."""

# the hexarotor's visual: the twin's model (aerial_manip_ros/twin/models/hexarotor_arm.xml)
_HUB_RADIUS_M, _HUB_HEIGHT_M = 0.12, 0.06
_ARM_LENGTH_M, _ARM_RADIUS_M = 0.425, 0.012
_MOTOR_RADIUS_M, _MOTOR_HEIGHT_M, _MOTOR_Z_M = 0.025, 0.04, 0.02
_PROP_RADIUS_M, _PROP_HEIGHT_M, _PROP_Z_M = 0.19, 0.004, 0.045
_BATTERY_SIZE_M, _BATTERY_Z_M = (0.16, 0.10, 0.06), 0.06
_SERVO_SIZE_M = (0.0285, 0.034, 0.0465)  # XM430: x, y (output shaft), z
_BAR_RADIUS_M = 0.01
_EE_RADIUS_M = 0.015
_MATERIALS = {
    "carbon": (0.15, 0.15, 0.15, 1.0),
    "propeller": (0.6, 0.6, 0.65, 0.35),
    "metal": (0.7, 0.7, 0.72, 1.0),
    "servo": (0.1, 0.1, 0.1, 1.0),
    "print": (0.95, 0.55, 0.1, 1.0),
    "ee": (0.1, 0.4, 1.0, 1.0),
}


def link_name(joint_name: str) -> str:
    """The URDF link that follows the arm joint ``joint_name``."""
    return f"{joint_name}_link"


def _num(x: float) -> str:
    """Shortest text that reads back as the same float (no digits lost between rig and URDF)."""
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"not a finite number: {x!r}")
    return repr(x + 0.0)  # + 0.0: -0.0 as 0.0


def _vec(v: Iterable[float]) -> str:
    return " ".join(_num(x) for x in v)


def _z_to(v: Sequence[float]) -> tuple[float, float, float]:
    """URDF rpy (roll, pitch, yaw) of a rotation that turns +z onto the direction of ``v``.

    URDF: R = Rz(yaw)·Ry(pitch)·Rx(roll); Rz(yaw)·Ry(pitch)·e_z = (cy·sp, sy·sp, cp).
    """
    x, y, z = (float(c) for c in v)
    return 0.0, math.atan2(math.hypot(x, y), z), math.atan2(y, x)


def _visual(parent: ET.Element, geometry: str, size: dict[str, str], material: str,
            xyz: Sequence[float] = (0.0, 0.0, 0.0),
            rpy: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
    visual = ET.SubElement(parent, "visual")
    # shapes for the eye: rounded to µm and µrad (the joints' numbers are exact)
    ET.SubElement(visual, "origin", xyz=_vec(round(float(c), 6) for c in xyz),
                  rpy=_vec(round(float(c), 6) for c in rpy))
    ET.SubElement(ET.SubElement(visual, "geometry"), geometry, size)
    ET.SubElement(visual, "material", name=material)


def _cylinder(parent: ET.Element, radius: float, length: float, material: str,
              xyz: Sequence[float] = (0.0, 0.0, 0.0),
              rpy: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
    _visual(parent, "cylinder", {"radius": _num(radius), "length": _num(length)}, material,
            xyz, rpy)


def _hexarotor_visual(link: ET.Element) -> None:
    """Hub, battery, six arms at 30° + k·60° with motors and propeller discs at their tips."""
    _cylinder(link, _HUB_RADIUS_M, _HUB_HEIGHT_M, "carbon")
    _visual(link, "box", {"size": _vec(_BATTERY_SIZE_M)}, "carbon",
            (0.0, 0.0, _BATTERY_Z_M))
    for k in range(6):
        angle = math.radians(30.0 + 60.0 * k)
        c, s = math.cos(angle), math.sin(angle)
        half = 0.5 * _ARM_LENGTH_M
        _cylinder(link, _ARM_RADIUS_M, _ARM_LENGTH_M, "carbon", (half * c, half * s, 0.0),
                  (0.0, 0.5 * math.pi, angle))
        tip = (_ARM_LENGTH_M * c, _ARM_LENGTH_M * s)
        _cylinder(link, _MOTOR_RADIUS_M, _MOTOR_HEIGHT_M, "metal", (*tip, _MOTOR_Z_M))
        _cylinder(link, _PROP_RADIUS_M, _PROP_HEIGHT_M, "propeller", (*tip, _PROP_Z_M))


def _arm_link_visual(link: ET.Element, to_next: Sequence[float]) -> None:
    """A servo at the joint and a bar from it to the next joint (``to_next``, in the link)."""
    _visual(link, "box", {"size": _vec(_SERVO_SIZE_M)}, "servo")
    length = math.sqrt(sum(float(c) ** 2 for c in to_next))
    if length > 1e-9:
        _cylinder(link, _BAR_RADIUS_M, length, "print", [0.5 * float(c) for c in to_next],
                  _z_to(to_next))


def _check_names(rig: RigConfig, base_link: str) -> None:
    """Link and joint names must be unique in a URDF: refuse arm joints whose derived names
    collide with the fixed ones (a joint called ``base`` would make a second ``base_link``)."""
    names = [j.name for j in rig.arm.joints]
    links = [base_link, *(link_name(n) for n in names), EE_LINK]
    joints = [*names, EE_JOINT]
    for kind, items in (("link", links), ("joint", joints)):
        duplicates = sorted({n for n in items if items.count(n) > 1})
        if duplicates:
            raise ConfigError("rig.arm.joints", names,
                              f"URDF {kind} name {duplicates[0]!r} would appear twice "
                              f"(links: {links}, joints: {joints})")


def rig_urdf(rig: RigConfig | RigModel, robot_name: str = ROBOT_NAME,
             base_link: str = BASE_LINK) -> str:
    """The URDF (XML text) of ``rig``: ``base_link`` → one revolute joint per arm joint → ``ee``.

    ``base_link``: the root link's name, the MOCAP node's ``body_frame_id`` (TF parent chain
    ``world → base_link``). Raises ConfigError (key ``rig.arm.joints``) when joint names give
    clashing URDF names.
    """
    config = rig.config if isinstance(rig, RigModel) else rig
    _check_names(config, base_link)
    robot = ET.Element("robot", name=robot_name)
    robot.append(ET.Comment(
        " generated by aerial_manip_ros (aerial_manip_ros.core.urdf) from the rig section of "
        "the parameter file: edit that, not this "))
    for name, rgba in _MATERIALS.items():
        ET.SubElement(ET.SubElement(robot, "material", name=name), "color", rgba=_vec(rgba))
    _hexarotor_visual(ET.SubElement(robot, "link", name=base_link))
    joints = config.arm.joints
    parent = base_link
    for i, joint in enumerate(joints):
        child = link_name(joint.name)
        to_next = joints[i + 1].offset_m if i + 1 < len(joints) else config.arm.ee_offset_m
        _arm_link_visual(ET.SubElement(robot, "link", name=child), to_next)
        kind = "continuous" if joint.limits_rad is None else "revolute"
        element = ET.SubElement(robot, "joint", name=joint.name, type=kind)
        ET.SubElement(element, "parent", link=parent)
        ET.SubElement(element, "child", link=child)
        ET.SubElement(element, "origin", xyz=_vec(joint.offset_m), rpy="0.0 0.0 0.0")
        ET.SubElement(element, "axis", xyz=_vec(joint.axis))
        limit = {"effort": _num(JOINT_EFFORT_N_M), "velocity": _num(JOINT_VELOCITY_RAD_S)}
        if joint.limits_rad is not None:
            limit = {"lower": _num(joint.limits_rad[0]), "upper": _num(joint.limits_rad[1]),
                     **limit}
        ET.SubElement(element, "limit", limit)
        parent = child
    ee = ET.SubElement(robot, "link", name=EE_LINK)
    _visual(ee, "sphere", {"radius": _num(_EE_RADIUS_M)}, "ee")
    element = ET.SubElement(robot, "joint", name=EE_JOINT, type="fixed")
    ET.SubElement(element, "parent", link=parent)
    ET.SubElement(element, "child", link=EE_LINK)
    ET.SubElement(element, "origin", xyz=_vec(config.arm.ee_offset_m), rpy="0.0 0.0 0.0")
    ET.indent(robot, space="  ")
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"
