"""Rotations: the paper's Euler z-x-y angles, unit quaternions (w, x, y, z), ENU/FLU <-> NED/FRD.

The attitude of the UAV is Θ = (φ, θ, ψ) with R_W_B = Rz(ψ)·Rx(φ)·Ry(θ) (paper eq. 1, whose
entry (2,1) is misprinted there; see doc/derivation.md). Quaternions are Hamilton, scalar first,
and represent the same rotation as R (v_W = q ⊗ v_B ⊗ q*).
"""

from __future__ import annotations

import math

import numpy as np

_SQRT1_2 = math.sqrt(0.5)


def floats(v) -> list[float]:
    """The elements of a vector as Python floats: their arithmetic is the same IEEE double
    arithmetic as numpy's, without numpy's per-call cost on 3-vectors."""
    return v.tolist() if type(v) is np.ndarray else list(map(float, v))


def _entries(R: np.ndarray) -> list[float]:
    """The entries of a 3×3 matrix, row-major, as floats."""
    return R.ravel().tolist() if type(R) is np.ndarray else [float(x) for row in R for x in row]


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


def euler_zxy_to_R_entries(phi: float, theta: float, psi: float) -> tuple[float, ...]:
    """The entries of :func:`euler_zxy_to_R`, row-major, as floats (for float arithmetic)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return (cp * ct - sf * sp * st, -cf * sp, cp * st + ct * sf * sp,
            ct * sp + cp * sf * st, cf * cp, sp * st - cp * ct * sf,
            -cf * st, sf, cf * ct)


def euler_zxy_to_R(phi: float, theta: float, psi: float) -> np.ndarray:
    """Eq. (1): R_v = Rz(ψ)·Rx(φ)·Ry(θ), closed form; angles in rad."""
    return np.array(euler_zxy_to_R_entries(phi, theta, psi)).reshape(3, 3)


def thrust_axis(phi: float, theta: float, psi: float) -> np.ndarray:
    """R_μ = R_v·μ₃, the last column of eq. (1): the body z axis in W."""
    return np.array(euler_zxy_to_R_entries(phi, theta, psi)[2::3])


def R_to_euler_zxy(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`euler_zxy_to_R` for φ in (−π/2, π/2): returns (φ, θ, ψ) in rad."""
    _, r01, _, _, r11, _, r20, r21, r22 = _entries(R)
    return np.array([math.asin(max(-1.0, min(1.0, r21))), math.atan2(-r20, r22),
                     math.atan2(-r01, r11)])


def euler_zxy_rates_matrix(phi: float, theta: float) -> np.ndarray:
    """E such that ω_B = E(φ, θ)·[φ̇, θ̇, ψ̇] for R = Rz(ψ)Rx(φ)Ry(θ) (body angular velocity)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    # ω_B = Ryᵀ e_x φ̇ + e_y θ̇ + Ryᵀ Rxᵀ e_z ψ̇
    return np.array([ct, 0.0, -cf * st,
                     0.0, 1.0, sf,
                     st, 0.0, cf * ct]).reshape(3, 3)


def euler_zxy_rates_from_body(phi: float, theta: float, omega_B: np.ndarray) -> np.ndarray:
    """Θ̇ = E(φ, θ)⁻¹·ω_B in closed form (rad/s); singular at φ = ±π/2."""
    ct, st = math.cos(theta), math.sin(theta)
    wx, wy, wz = floats(omega_B)
    psi_dot = (-st * wx + ct * wz) / math.cos(phi)
    return np.array([ct * wx + st * wz, wy - math.sin(phi) * psi_dot, psi_dot])


def thrust_direction_to_euler_zxy(b3_W: np.ndarray, psi: float) -> tuple[float, float]:
    """(φ, θ) in rad such that Rz(ψ)Rx(φ)Ry(θ)·e_z is the unit vector ``b3_W``."""
    c, s = math.cos(psi), math.sin(psi)
    bx, by, cz = floats(b3_W)
    a = c * bx + s * by  # Rz(ψ)ᵀ b3 = (sθ, −sφ·cθ, cφ·cθ)
    b = -s * bx + c * by
    phi = math.atan2(-b, cz)
    theta = math.atan2(a, math.hypot(b, cz))
    return phi, theta


def quat_to_R(q_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = floats(q_wxyz)
    return np.array([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ]).reshape(3, 3)


def R_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) with w >= 0 of a rotation matrix (Shepperd's method)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _entries(R)
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s]
    elif r00 > r11 and r00 > r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        q = [(r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s]
    elif r11 > r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        q = [(r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
        q = [(r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s]
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        n = -n
    return np.array([w / n, x / n, y / n, z / n])


def quat_multiply(a_wxyz: np.ndarray, b_wxyz: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b."""
    aw, ax, ay, az = floats(a_wxyz)
    bw, bx, by, bz = floats(b_wxyz)
    return np.array([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ])


def quat_normalize(q_wxyz: np.ndarray) -> np.ndarray:
    """q/|q|; raises ValueError for a zero or non-finite quaternion."""
    w, x, y, z = floats(q_wxyz)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or n < 1e-9:
        raise ValueError(f"quaternion {q_wxyz!r} cannot be normalized")
    return np.array([w / n, x / n, y / n, z / n])


def quat_enu_flu_to_ned_frd(q_wxyz: np.ndarray) -> np.ndarray:
    """Attitude of FLU-in-ENU → attitude of FRD-in-NED: ((w+z), (x+y), (x−y), (w−z))/√2.

    q_NED_FRD = q_NED_ENU ⊗ q_ENU_FLU ⊗ q_FLU_FRD, with q_NED_ENU the rotation (x↔y, z→−z)
    and q_FLU_FRD the rotation by π about x.
    """
    w, x, y, z = floats(q_wxyz)
    return np.array([_SQRT1_2 * (w + z), _SQRT1_2 * (x + y), _SQRT1_2 * (x - y),
                     _SQRT1_2 * (w - z)])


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
