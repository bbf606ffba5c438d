"""Quaternion helpers for the observation, in scalar math (faster than numpy for one)."""

from __future__ import annotations

import math


def quat_to_euler_xyz(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """Euler angles (a, b, c) with R = Rx(a) @ Ry(b) @ Rz(c), for a unit quaternion.

    This is the convention of the Fetch tasks' object orientation (static
    x-y-z / "rxyz"), derived from the rotation matrix entries:
    R[0,2] = sin b, R[1,2] = -sin a cos b, R[2,2] = cos a cos b,
    R[0,1] = -cos b sin c, R[0,0] = cos b cos c.
    """
    r00 = 1.0 - 2.0 * (y * y + z * z)
    r01 = 2.0 * (x * y - w * z)
    r02 = 2.0 * (x * z + w * y)
    r12 = 2.0 * (y * z - w * x)
    r22 = 1.0 - 2.0 * (x * x + y * y)
    cos_b = math.sqrt(r22 * r22 + r12 * r12)
    if cos_b > 1e-4:
        return (math.atan2(-r12, r22), math.atan2(r02, cos_b), math.atan2(-r01, r00))
    # Gimbal lock (b = +-90 deg): a and c are not separable; put it all in c.
    r10 = 2.0 * (x * y + w * z)
    r11 = 1.0 - 2.0 * (x * x + z * z)
    return (0.0, math.atan2(r02, cos_b), math.atan2(r10, r11))


def rotate_by_quat(
    w: float, x: float, y: float, z: float, vx: float, vy: float, vz: float
) -> tuple[float, float, float]:
    """The vector v rotated by the unit quaternion (w, x, y, z): R(q) @ v."""
    # v' = v + 2w (u x v) + 2 u x (u x v), u = (x, y, z)
    cx = y * vz - z * vy
    cy = z * vx - x * vz
    cz = x * vy - y * vx
    return (
        vx + 2.0 * (w * cx + y * cz - z * cy),
        vy + 2.0 * (w * cy + z * cx - x * cz),
        vz + 2.0 * (w * cz + x * cy - y * cx),
    )
