"""Rotation vector <-> rotation matrix for one rotation, in plain numpy (no scipy objects).

The live responder converts one torso orientation per frame; building a
:class:`scipy.spatial.transform.Rotation` for that costs more than the maths. These agree
with scipy's ``from_rotvec(...).as_matrix()`` and ``from_matrix(...).as_rotvec()`` to
rounding (tested), including rotations by angles near pi.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

Rows = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
"""A 3 x 3 matrix as three rows of Python floats (the live path's form)."""


def rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) in rad -> rotation matrix (3, 3) (Rodrigues' formula)."""
    return np.array(rotvec_to_rows(float(rotvec[0]), float(rotvec[1]), float(rotvec[2])))


def rotvec_to_rows(x: float, y: float, z: float) -> Rows:
    """:func:`rotvec_to_matrix` of the rotation vector (x, y, z) in rad, as rows of floats."""
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < 1e-8:
        # Second-order series I + K + K^2 / 2: exact to rounding at these angles.
        xx, yy, zz = x * x, y * y, z * z
        xy, xz, yz = 0.5 * x * y, 0.5 * x * z, 0.5 * y * z
        return (
            (1.0 - 0.5 * (yy + zz), xy - z, xz + y),
            (xy + z, 1.0 - 0.5 * (xx + zz), yz - x),
            (xz - y, yz + x, 1.0 - 0.5 * (xx + yy)),
        )
    x, y, z = x / angle, y / angle, z / angle
    c, s = math.cos(angle), math.sin(angle)
    t = 1.0 - c
    return (
        (c + x * x * t, x * y * t - z * s, x * z * t + y * s),
        (y * x * t + z * s, c + y * y * t, y * z * t - x * s),
        (z * x * t - y * s, z * y * t + x * s, c + z * z * t),
    )


def matrix_to_rotvec(matrix: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) -> rotation vector (3,) in rad, angle in [0, pi].

    Through the unit quaternion by Shepperd's method (the largest of w, x, y, z first),
    which stays accurate near pi where the trace formula loses the axis.
    """
    return np.array(rows_to_rotvec(*np.asarray(matrix, dtype=np.float64).tolist()))


def rows_to_rotvec(
    row0: Sequence[float], row1: Sequence[float], row2: Sequence[float]
) -> tuple[float, float, float]:
    """:func:`matrix_to_rotvec` of the matrix with these rows, on Python floats.

    The live path's form: the caller already holds the rows as floats, and scalar maths
    on nine numbers costs less than indexing a numpy array nine times.
    """
    m00, m01, m02 = row0
    m10, m11, m12 = row1
    m20, m21, m22 = row2
    trace = m00 + m11 + m22
    if trace >= m00 and trace >= m11 and trace >= m22:
        r = math.sqrt(1.0 + trace) * 2.0
        w, x = 0.25 * r, (m21 - m12) / r
        y, z = (m02 - m20) / r, (m10 - m01) / r
    elif m00 >= m11 and m00 >= m22:
        r = math.sqrt(1.0 + m00 - m11 - m22) * 2.0
        w, x = (m21 - m12) / r, 0.25 * r
        y, z = (m01 + m10) / r, (m02 + m20) / r
    elif m11 >= m22:
        r = math.sqrt(1.0 + m11 - m00 - m22) * 2.0
        w, x = (m02 - m20) / r, (m01 + m10) / r
        y, z = 0.25 * r, (m12 + m21) / r
    else:
        r = math.sqrt(1.0 + m22 - m00 - m11) * 2.0
        w, x = (m10 - m01) / r, (m02 + m20) / r
        y, z = (m12 + m21) / r, 0.25 * r
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    sin_half = math.sqrt(x * x + y * y + z * z)
    if sin_half < 1e-12:
        return 0.0, 0.0, 0.0
    scale = 2.0 * math.atan2(sin_half, w) / sin_half
    return x * scale, y * scale, z * scale
