"""Rotation vectors (axis times angle, rad) to and from rotation matrices, for one rotation.

The tracker's motion model and pose filter convert a few rotations per frame; scipy's
``Rotation`` costs tens of microseconds a conversion in set-up alone. These are the same maps
(the matrix through its unit quaternion, Shepperd's choice of the largest component, so that
the angle is precise near 0 and near pi), on plain floats.
"""

from __future__ import annotations

import math

import numpy as np


def quaternion_from_matrix(R) -> tuple[float, float, float, float]:
    """The unit quaternion ``(w, x, y, z)`` of a rotation matrix (3, 3), ``w >= 0``."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = np.asarray(R, dtype=float).tolist()
    trace = r00 + r11 + r22
    if trace >= max(r00, r11, r22):
        s = 2.0 * math.sqrt(max(1.0 + trace, 0.0))
        w, x, y, z = 0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s
    elif r00 >= r11 and r00 >= r22:
        s = 2.0 * math.sqrt(max(1.0 + r00 - r11 - r22, 0.0))
        w, x, y, z = (r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s
    elif r11 >= r22:
        s = 2.0 * math.sqrt(max(1.0 + r11 - r00 - r22, 0.0))
        w, x, y, z = (r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s
    else:
        s = 2.0 * math.sqrt(max(1.0 + r22 - r00 - r11, 0.0))
        w, x, y, z = (r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    return w, x, y, z


def rotvec_from_matrix(R) -> np.ndarray:
    """The rotation vector of a rotation matrix (3, 3), angle in [0, pi], shape (3,)."""
    w, x, y, z = quaternion_from_matrix(R)
    norm = math.sqrt(x * x + y * y + z * z)
    if norm < 1e-300:
        return np.zeros(3)
    angle = 2.0 * math.atan2(norm, w)
    f = angle / norm
    return np.array([f * x, f * y, f * z])


def matrix_from_rotvec(rotvec) -> np.ndarray:
    """The rotation matrix (3, 3) of a rotation vector (3,), rad (Rodrigues' formula)."""
    x, y, z = (float(v) for v in np.asarray(rotvec, dtype=float).reshape(3))
    t2 = x * x + y * y + z * z
    if t2 < 1e-12:
        # Taylor series of sin(t) / t and (1 - cos t) / t^2: exact to round-off here
        a = 1.0 - t2 / 6.0
        b = 0.5 - t2 / 24.0
    else:
        t = math.sqrt(t2)
        a = math.sin(t) / t
        b = (1.0 - math.cos(t)) / t2
    return np.array([[1.0 - b * (y * y + z * z), b * x * y - a * z, b * x * z + a * y],
                     [b * x * y + a * z, 1.0 - b * (x * x + z * z), b * y * z - a * x],
                     [b * x * z - a * y, b * y * z + a * x, 1.0 - b * (x * x + y * y)]])
