"""Rig model: masses, inertias and arm geometry from YAML; end-effector kinematics in q = [p, Θ, η].

The arm is a serial chain of revolute joints mounted under the hexarotor (Remark 1 of the paper:
any number of joints). Joint i sits at ``offset_m`` from the previous joint's frame (joint 1: from
B) and turns about its unit ``axis`` (in that frame) by η_i; the end-effector E is at
``ee_offset_m`` in the last joint's frame. The default is the rig's arm: joint 1 about z_B under
the body, joints 2 and 3 pitch about −y (positive swings the arm forward), 0.13 m links; at η = 0
the arm hangs straight down and p_B_E = (0, 0, −0.45) m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import load, param, require, section
from .rotations import euler_zxy_to_R_entries, floats


@dataclass(frozen=True)
class ArmJointConfig:
    """One revolute joint of the arm and the link that follows it."""

    name: str = param(description="joint name (also the JointState name)")
    axis: tuple[float, ...] = param(length=3, description="unit rotation axis in the parent frame")
    offset_m: tuple[float, ...] = param(length=3, units="m",
                                        description="joint origin in the parent joint's frame")
    limits_rad: tuple[float, ...] | None = param(
        None, length=2, units="rad", description="[lower, upper] for the JAL subtask; null: none")
    link_mass_kg: float = param(0.17, units="kg", min=0.0, description="mass of the link")

    def __post_init__(self) -> None:
        norm = math.sqrt(sum(a * a for a in self.axis))
        require(abs(norm - 1.0) < 1e-6, "axis", self.axis, "must be a unit vector")
        if self.limits_rad is not None:
            require(self.limits_rad[0] < self.limits_rad[1], "limits_rad", self.limits_rad,
                    "lower limit must be below the upper limit")


_DEFAULT_JOINTS = (
    ArmJointConfig("joint1", (0.0, 0.0, 1.0), (0.0, 0.0, -0.06), (-math.pi, math.pi), 0.17),
    ArmJointConfig("joint2", (0.0, -1.0, 0.0), (0.0, 0.0, -0.13), (-0.5, 2.0), 0.17),
    ArmJointConfig("joint3", (0.0, -1.0, 0.0), (0.0, 0.0, -0.13), (-2.0, 2.0), 0.16),
)


@dataclass(frozen=True)
class ArmConfig:
    """The arm: its joints in order from the mount, and the end-effector offset."""

    joints: tuple[ArmJointConfig, ...] = param(_DEFAULT_JOINTS,
                                               description="joints from the mount outwards")
    ee_offset_m: tuple[float, ...] = param((0.0, 0.0, -0.13), length=3, units="m",
                                           description="end-effector in the last joint's frame")

    def __post_init__(self) -> None:
        require(len(self.joints) >= 1, "joints", self.joints, "needs at least one joint")
        names = [j.name for j in self.joints]
        require(len(set(names)) == len(names), "joints", names, "joint names must be unique")


@dataclass(frozen=True)
class UavConfig:
    """The hexarotor without the arm."""

    mass_kg: float = param(2.7, units="kg", positive=True, description="UAV mass without the arm")
    inertia_kgm2: tuple[float, ...] = param((0.045, 0.045, 0.08), length=3, units="kg·m²",
                                            positive=True, description="principal inertia, FLU")


@dataclass(frozen=True)
class RigConfig:
    """The aerial manipulator: UAV, arm and gravity."""

    uav: UavConfig = section(UavConfig)
    arm: ArmConfig = section(ArmConfig)
    gravity_m_s2: float = param(9.81, units="m/s²", positive=True, description="gravity")

    @classmethod
    def from_dict(cls, data: dict | None, path: str = "rig") -> RigConfig:
        return load(cls, data, path)


_EYE3_COLS = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def _principal(axis: tuple[float, ...]) -> tuple[int, int, int, float] | None:
    """(k, (k + 1) mod 3, (k + 2) mod 3, ±1) for an ``axis`` that is exactly ±e_k, else None."""
    for k in range(3):
        u, v = (k + 1) % 3, (k + 2) % 3
        if abs(axis[k]) == 1.0 and axis[u] == 0.0 and axis[v] == 0.0:
            return k, u, v, float(axis[k])
    return None


class RigModel:
    """Kinematics of the end-effector in the generalized coordinates q = [p, Θ, η] ∈ R^(6+n).

    p = p_W_B (m), Θ = (φ, θ, ψ) Euler z-x-y (rad), η the joint angles (rad).
    """

    def __init__(self, config: RigConfig) -> None:
        self.config = config
        self.n_joints = len(config.arm.joints)
        self.n_q = 6 + self.n_joints
        self.joint_names = tuple(j.name for j in config.arm.joints)
        # per joint: axis, offset (floats) and, for an axis ±e_k, (k, k + 1, k + 2 (mod 3), ±1)
        self._joints_f = [(tuple(map(float, j.axis)), tuple(map(float, j.offset_m)),
                           _principal(j.axis)) for j in config.arm.joints]
        self._ee_offset_f = tuple(map(float, config.arm.ee_offset_m))
        self.arm_mass_kg = sum(j.link_mass_kg for j in config.arm.joints)
        self.total_mass_kg = config.uav.mass_kg + self.arm_mass_kg
        self.joint_limits_rad = np.array(
            [j.limits_rad if j.limits_rad is not None else (np.nan, np.nan)
             for j in config.arm.joints], dtype=float)

    def _chain(self, eta: list[float], cols: list[tuple[float, float, float]]
               ) -> tuple[list[tuple[float, float, float]], list[tuple[float, float, float]],
                          tuple[float, float, float]]:
        """Joint origins o_i, axes a_i and the end-effector E relative to B's origin, for
        ``eta`` (rad), as float tuples, in the frame F whose columns of R_F_B are ``cols``
        (B: the identity's, W: those of R_v).

        Plain float arithmetic on the columns of R_F_i: on 3-vectors it is several times
        cheaper than numpy calls, and the same IEEE double arithmetic.
        """
        ox = oy = oz = 0.0
        origins, axes = [], []
        for (axis, (tx, ty, tz), principal), angle in zip(self._joints_f, eta, strict=True):
            (x0, x1, x2), (y0, y1, y2), (z0, z1, z2) = cols
            ox += x0 * tx + y0 * ty + z0 * tz
            oy += x1 * tx + y1 * ty + z1 * tz
            oz += x2 * tx + y2 * ty + z2 * tz
            origins.append((ox, oy, oz))
            c, s = math.cos(angle), math.sin(angle)
            if principal is not None:
                # about ±e_k only the two other columns U, V turn: U' = cU + sV, V' = cV − sU
                k, u, v, sign = principal
                a0, a1, a2 = cols[k]
                axes.append((sign * a0, sign * a1, sign * a2))
                s *= sign
                (u0, u1, u2), (v0, v1, v2) = cols[u], cols[v]
                cols[u] = (c * u0 + s * v0, c * u1 + s * v1, c * u2 + s * v2)
                cols[v] = (c * v0 - s * u0, c * v1 - s * u1, c * v2 - s * u2)
                continue
            ax, ay, az = axis
            axes.append((x0 * ax + y0 * ay + z0 * az, x1 * ax + y1 * ay + z1 * az,
                         x2 * ax + y2 * ay + z2 * az))
            k = 1.0 - c
            # Rodrigues: rotation by `angle` about the unit axis (ax, ay, az), row-major
            m0, m1, m2 = c + ax * ax * k, ax * ay * k - az * s, ax * az * k + ay * s
            m3, m4, m5 = ay * ax * k + az * s, c + ay * ay * k, ay * az * k - ax * s
            m6, m7, m8 = az * ax * k - ay * s, az * ay * k + ax * s, c + az * az * k
            cols = [(x0 * m0 + y0 * m3 + z0 * m6, x1 * m0 + y1 * m3 + z1 * m6,
                     x2 * m0 + y2 * m3 + z2 * m6),
                    (x0 * m1 + y0 * m4 + z0 * m7, x1 * m1 + y1 * m4 + z1 * m7,
                     x2 * m1 + y2 * m4 + z2 * m7),
                    (x0 * m2 + y0 * m5 + z0 * m8, x1 * m2 + y1 * m5 + z1 * m8,
                     x2 * m2 + y2 * m5 + z2 * m8)]
        tx, ty, tz = self._ee_offset_f
        (x0, x1, x2), (y0, y1, y2), (z0, z1, z2) = cols
        return origins, axes, (ox + x0 * tx + y0 * ty + z0 * tz, oy + x1 * tx + y1 * ty + z1 * tz,
                               oz + x2 * tx + y2 * ty + z2 * tz)

    def arm_frames(self, eta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Joint origins o_i (n, 3) and axes a_i (n, 3) in B, and p_B_E, for ``eta`` (rad)."""
        origins, axes, r_B = self._chain(floats(eta), list(_EYE3_COLS))
        return np.array(origins), np.array(axes), np.array(r_B)

    def ee_position_B(self, eta: np.ndarray) -> np.ndarray:
        """p_B_E: the end-effector in the body frame, m."""
        return np.array(self._chain(floats(eta), list(_EYE3_COLS))[2])

    def fk(self, q: np.ndarray) -> np.ndarray:
        """p_W_E(q) = p + R_v(Θ)·p_B_E(η), m."""
        x, y, z, phi, theta, psi, *eta = floats(q)
        r0, r1, r2, r3, r4, r5, r6, r7, r8 = euler_zxy_to_R_entries(phi, theta, psi)
        wx, wy, wz = self._chain(eta, [(r0, r3, r6), (r1, r4, r7), (r2, r5, r8)])[2]
        return np.array([x + wx, y + wy, z + wz])

    def fk_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(p_W_E, J) with J = ∂p_W_E/∂q ∈ R^(3×(6+n)), the paper's J_v (eq. 10).

        With w = R_v·p_B_E: ∂w/∂Θ_k = n_k × w, n_k the axis in W of the Euler angle Θ_k
        (φ: Rz(ψ)·e_x, θ: R_v·e_y, ψ: e_z; ω_W = Σ_k n_k·Θ̇_k), and ∂w/∂η_i = a_i × (w − o_i)
        for joint i at o_i (from p) with axis a_i, both in W. Float arithmetic, as in
        :meth:`_chain`.
        """
        x, y, z, phi, theta, psi, *eta = floats(q)
        r0, r1, r2, r3, r4, r5, r6, r7, r8 = euler_zxy_to_R_entries(phi, theta, psi)
        origins, axes, (wx, wy, wz) = self._chain(eta, [(r0, r3, r6), (r1, r4, r7),
                                                         (r2, r5, r8)])
        cp, sp = math.cos(psi), math.sin(psi)
        J0 = [1.0, 0.0, 0.0, sp * wz, r4 * wz - r7 * wy, -wy]
        J1 = [0.0, 1.0, 0.0, -cp * wz, r7 * wx - r1 * wz, wx]
        J2 = [0.0, 0.0, 1.0, cp * wy - sp * wx, r1 * wy - r4 * wx, 0.0]
        for (ax, ay, az), (ox, oy, oz) in zip(axes, origins, strict=True):
            dx, dy, dz = wx - ox, wy - oy, wz - oz
            J0.append(ay * dz - az * dy)
            J1.append(az * dx - ax * dz)
            J2.append(ax * dy - ay * dx)
        return np.array([x + wx, y + wy, z + wz]), np.array(J0 + J1 + J2).reshape(3, self.n_q)
