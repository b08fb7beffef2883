"""Planar rotations as messages carry them (pure math: no message types).

The offline loop applies the same conversions as the nodes, so that a run
without ROS and one through ROS see the same numbers to the last bit.
"""

from __future__ import annotations

import math


def yaw_to_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by ``yaw`` about z."""
    return 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    """Rotation about z of a quaternion (planar poses)."""
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def yaw_through_message(yaw: float) -> float:
    """The yaw a receiver reads back from a pose that carried ``yaw``."""
    return quaternion_to_yaw(*yaw_to_quaternion(yaw))


def axis_of_heading(theta: float) -> tuple[float, float]:
    """The unit field axis of a heading (rad); NaN (field off) -> (0, 0)."""
    if not math.isfinite(theta):
        return 0.0, 0.0
    return math.cos(theta), math.sin(theta)


def heading_of_axis(x: float, y: float) -> float:
    """The heading (rad) of a field axis; the zero vector -> NaN (off)."""
    if x == 0.0 and y == 0.0:
        return math.nan
    return math.atan2(y, x)


def axis3_of_heading(theta: float, elevation: float = 0.0) -> tuple[float, float, float]:
    """The unit field axis in space of a heading and an elevation above the
    x-y plane (rad); NaN heading (field off) -> (0, 0, 0)."""
    x, y = axis_of_heading(theta)
    if not (x or y) or not elevation:
        return x, y, 0.0
    c = math.cos(elevation)
    return x * c, y * c, math.sin(elevation)


def heading3_of_axis(x: float, y: float, z: float) -> tuple[float, float]:
    """(heading, elevation) of a field axis in space; the zero vector -> (NaN,
    0) (off); ValueError for a vertical axis (it has no heading)."""
    if x == 0.0 and y == 0.0:
        if z != 0.0:
            raise ValueError("a vertical axis (it has no heading)")
        return math.nan, 0.0
    return math.atan2(y, x), math.atan2(z, math.hypot(x, y))


def clamp_factors(rows, limit: float):
    """(factor (K,), over (K,)) for rows (K, n): the factor that brings each
    row longer than ``limit`` to that length (1 elsewhere).  Overflow-safe:
    a row of 1.7e308 components, whose length is inf in floating point, is
    measured after dividing by its largest component."""
    import numpy as np
    rows = np.asarray(rows, dtype=float)
    with np.errstate(over="ignore"):
        norm = np.hypot(rows[:, 0], rows[:, 1]) if rows.shape[1] == 2 else \
            np.sqrt(np.sum(rows ** 2, axis=1))
    over = norm > limit
    factor = np.ones(len(rows))
    fin = over & np.isfinite(norm)
    factor[fin] = limit / norm[fin]
    huge = over & ~np.isfinite(norm)
    if np.any(huge):
        big = np.max(np.abs(rows[huge]), axis=1)
        unit = rows[huge] / big[:, None]
        factor[huge] = limit / np.sqrt(np.sum(unit ** 2, axis=1)) / big
    return factor, over


def clamp_norm(v, limit: float):
    """(v scaled to length ``limit`` where longer, which rows were) for one
    vector (n,) or rows (K, n): the coil limit on |B| (see clamp_factors)."""
    import numpy as np
    a = np.array(v, dtype=float)
    rows = np.atleast_2d(a)
    factor, over = clamp_factors(rows, limit)
    if np.any(over):
        rows[over] *= factor[over, None]
    return (rows.reshape(a.shape), over if a.ndim > 1 else bool(over[0]))
