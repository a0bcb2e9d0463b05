"""Rotations: the paper's Euler z-x-y angles, unit quaternions (w, x, y, z), ENU/FLU <-> NED/FRD.

The attitude of the UAV is Θ = (φ, θ, ψ) with R_W_B = Rz(ψ)·Rx(φ)·Ry(θ) (paper eq. 1, whose
entry (2,1) is misprinted there; see doc/derivation.md). Quaternions are Hamilton, scalar first,
and represent the same rotation as R (v_W = q ⊗ v_B ⊗ q*).
"""

from __future__ import annotations

import math

import numpy as np

_SQRT1_2 = math.sqrt(0.5)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b for 3-vectors (np.cross costs ten times more on arrays this small)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def rot_x(a: float) -> np.ndarray:
    """Rotation about x by ``a`` rad."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    """Rotation about y by ``a`` rad."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    """Rotation about z by ``a`` rad."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def euler_zxy_to_R(phi: float, theta: float, psi: float) -> np.ndarray:
    """Eq. (1): R_v = Rz(ψ)·Rx(φ)·Ry(θ), closed form; angles in rad."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array([
        [cp * ct - sf * sp * st, -cf * sp, cp * st + ct * sf * sp],
        [ct * sp + cp * sf * st, cf * cp, sp * st - cp * ct * sf],
        [-cf * st, sf, cf * ct],
    ])


def thrust_axis(phi: float, theta: float, psi: float) -> np.ndarray:
    """R_μ = R_v·μ₃, the last column of eq. (1): the body z axis in W."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array([cp * st + ct * sf * sp, sp * st - cp * ct * sf, cf * ct])


def R_to_euler_zxy(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`euler_zxy_to_R` for φ in (−π/2, π/2): returns (φ, θ, ψ) in rad."""
    phi = math.asin(max(-1.0, min(1.0, R[2, 1])))
    theta = math.atan2(-R[2, 0], R[2, 2])
    psi = math.atan2(-R[0, 1], R[1, 1])
    return np.array([phi, theta, psi])


def euler_zxy_rates_matrix(phi: float, theta: float) -> np.ndarray:
    """E such that ω_B = E(φ, θ)·[φ̇, θ̇, ψ̇] for R = Rz(ψ)Rx(φ)Ry(θ) (body angular velocity)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    # ω_B = Ryᵀ e_x φ̇ + e_y θ̇ + Ryᵀ Rxᵀ e_z ψ̇
    return np.array([
        [ct, 0.0, -cf * st],
        [0.0, 1.0, sf],
        [st, 0.0, cf * ct],
    ])


def euler_zxy_rates_from_body(phi: float, theta: float, omega_B: np.ndarray) -> np.ndarray:
    """Θ̇ = E(φ, θ)⁻¹·ω_B in closed form (rad/s); singular at φ = ±π/2."""
    ct, st = math.cos(theta), math.sin(theta)
    wx, wy, wz = omega_B
    psi_dot = (-st * wx + ct * wz) / math.cos(phi)
    return np.array([ct * wx + st * wz, wy - math.sin(phi) * psi_dot, psi_dot])


def thrust_direction_to_euler_zxy(b3_W: np.ndarray, psi: float) -> tuple[float, float]:
    """(φ, θ) in rad such that Rz(ψ)Rx(φ)Ry(θ)·e_z is the unit vector ``b3_W``."""
    c, s = math.cos(psi), math.sin(psi)
    a = c * b3_W[0] + s * b3_W[1]  # Rz(ψ)ᵀ b3 = (sθ, −sφ·cθ, cφ·cθ)
    b = -s * b3_W[0] + c * b3_W[1]
    cz = b3_W[2]
    phi = math.atan2(-b, cz)
    theta = math.atan2(a, math.hypot(b, cz))
    return phi, theta


def _floats(v) -> list[float]:
    """The elements as Python floats: their arithmetic is the same IEEE double arithmetic as
    numpy's, without the per-scalar overhead."""
    return np.asarray(v, dtype=float).tolist()


def quat_to_R(q_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = _floats(q_wxyz)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def R_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) with w >= 0 of a rotation matrix (Shepperd's method)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0.0 else -q


def quat_multiply(a_wxyz: np.ndarray, b_wxyz: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b."""
    aw, ax, ay, az = _floats(a_wxyz)
    bw, bx, by, bz = _floats(b_wxyz)
    return np.array([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ])


def quat_normalize(q_wxyz: np.ndarray) -> np.ndarray:
    """q/|q|; raises ValueError for a zero or non-finite quaternion."""
    n = float(np.linalg.norm(q_wxyz))
    if not math.isfinite(n) or n < 1e-9:
        raise ValueError(f"quaternion {q_wxyz!r} cannot be normalized")
    return np.asarray(q_wxyz, dtype=float) / n


def quat_enu_flu_to_ned_frd(q_wxyz: np.ndarray) -> np.ndarray:
    """Attitude of FLU-in-ENU → attitude of FRD-in-NED: ((w+z), (x+y), (x−y), (w−z))/√2.

    q_NED_FRD = q_NED_ENU ⊗ q_ENU_FLU ⊗ q_FLU_FRD, with q_NED_ENU the rotation (x↔y, z→−z)
    and q_FLU_FRD the rotation by π about x.
    """
    w, x, y, z = q_wxyz
    return _SQRT1_2 * np.array([w + z, x + y, x - y, w - z])


def quat_ned_frd_to_enu_flu(q_wxyz: np.ndarray) -> np.ndarray:
    """Inverse of :func:`quat_enu_flu_to_ned_frd` (the map is an involution)."""
    return quat_enu_flu_to_ned_frd(q_wxyz)


def vec_enu_to_ned(v: np.ndarray) -> np.ndarray:
    """(x, y, z)_ENU → (y, x, −z)_NED; also NED → ENU."""
    return np.array([v[1], v[0], -v[2]])


def vec_flu_to_frd(v: np.ndarray) -> np.ndarray:
    """(x, y, z)_FLU → (x, −y, −z)_FRD; body rates (p, q, r) alike; also FRD → FLU."""
    return np.array([v[0], -v[1], -v[2]])


def wrap_angle(a: float) -> float:
    """Angle wrapped to [−π, π)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi
