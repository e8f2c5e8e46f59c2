"""Rotations, one source for the whole stack: xyzw quaternions, row-major rotation 9-tuples, tilt.

Plain floats (the 10 kHz loops call these per step); ``pitch_theta`` is the one numpy (vectorised)
function, for records.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

Vec3 = tuple[float, float, float]


def quat_mul(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float, float]:
    """Hamilton product a*b of xyzw quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def quat_exp(rx: float, ry: float, rz: float) -> tuple[float, float, float, float]:
    """Unit quaternion of the rotation vector (rx, ry, rz) [rad]."""
    a2 = rx * rx + ry * ry + rz * rz
    if a2 < 1e-12:
        s = 0.5 - a2 / 48.0
        c = 1.0 - a2 / 8.0
    else:
        a = math.sqrt(a2)
        s = math.sin(0.5 * a) / a
        c = math.cos(0.5 * a)
    return (rx * s, ry * s, rz * s, c)


def quat_log(q: Sequence[float]) -> Vec3:
    """Rotation vector [rad] of a unit xyzw quaternion (shortest, |angle| <= pi)."""
    x, y, z, w = q
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    n = math.sqrt(x * x + y * y + z * z)
    if n < 1e-9:
        return (2.0 * x, 2.0 * y, 2.0 * z)
    k = 2.0 * math.atan2(n, w) / n
    return (x * k, y * k, z * k)


def quat_to_rotation(q: Sequence[float]) -> tuple[float, ...]:
    """Row-major 9-tuple R (body to world) of a unit xyzw quaternion."""
    x, y, z, w = q
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    return (1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy),
            2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx),
            2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy))


def rotation_from_quat(q: Sequence[float]) -> tuple:
    """Row-major rotation 9-tuple of the (normalised) xyzw quaternion."""
    if len(q) != 4:
        raise ValueError(f"quat_xyzw must have 4 elements, got {len(q)}")
    x, y, z, w = (float(c) for c in q)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not n > 1e-12 or not math.isfinite(n):
        raise ValueError(f"quat_xyzw must be a finite non-zero quaternion, got {tuple(q)}")
    return quat_to_rotation((x / n, y / n, z / n, w / n))


def quat_from_rotation(r: Sequence[float]) -> tuple:
    """xyzw quaternion (w >= 0) of a row-major rotation 9-tuple (Shepperd's method)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = ((r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s, 0.25 * s)
    elif r00 > r11 and r00 > r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        q = (0.25 * s, (r01 + r10) / s, (r02 + r20) / s, (r21 - r12) / s)
    elif r11 > r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        q = ((r01 + r10) / s, 0.25 * s, (r12 + r21) / s, (r02 - r20) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
        q = ((r02 + r20) / s, (r12 + r21) / s, 0.25 * s, (r10 - r01) / s)
    q0, q1, q2, q3 = q
    n = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    sign = 1.0 if q3 >= 0.0 else -1.0
    return (sign * q0 / n, sign * q1 / n, sign * q2 / n, sign * q3 / n)


def tilt_of_rotation(rotation: Sequence[float]) -> float:
    """Angle between body k and world K [rad], from the row-major rotation 9-tuple."""
    return math.acos(max(-1.0, min(1.0, rotation[8])))


def tilt_from_quat(xyzw: Sequence[float]) -> float:
    """Angle between body k and world K [rad] from a unit quaternion (xyzw)."""
    x, y, _z, _w = xyzw
    return tilt_of_rotation((0.0,) * 8 + (1.0 - 2.0 * (x * x + y * y),))


def pitch_theta(quat_xyzw: np.ndarray) -> np.ndarray:
    """Signed tilt theta about -J (eq. 43 convention) of each quaternion; (n,4) -> (n,)."""
    q = np.asarray(quat_xyzw, dtype=float)
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    kx = 2.0 * (x * z + w * y)
    kz = 1.0 - 2.0 * (x * x + y * y)
    return np.arctan2(-kx, kz)


def rotations_from_quats(quat_xyzw: np.ndarray) -> np.ndarray:
    """(n, 4) xyzw quaternions -> (n, 3, 3) rotation matrices (body -> world), vectorised."""
    q = np.asarray(quat_xyzw, float)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=1)], axis=1)
