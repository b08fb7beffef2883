"""Steering in space (issue 29, item 5): the planar law in the x-y plane and
an elevation law for the climb (no rclpy).

The swimmer swims along the mean of its field, and the generator's steer
mode in space (``dims`` 3) turns that mean axis to the heading the planar
law gives, tilted by an elevation above the plane, with the stroke's
normal kept horizontal (:class:`mml_sim.fields.Steered3D`).  By the model's
symmetry the swimmer then does its planar stroke in the tilted plane: seen
from above it is the planar swimmer a little slower (cos e), so the planar
law (:mod:`.guidance`, its corner geometry and its rules for missed
waypoints, unchanged) steers the horizontal part, and this law the height.

The height is the pivot's, like the planar law's steering point: a pitch
turns the body about its pivot, c (the design's ``pivot_offset_m``) ahead
of the head, so the head first moves against the turn, and a law on the
head's own height would chase that.  With the body along a leg of slope s
the pivot lies c sin(s) above the head, so the pivot is held at the height
of the leg's line at the head's horizontal progress plus c sin(s):

    e = s + atan((z_target - z_pivot) / gain_length_m),

clipped to +-max_rad and turned at most rate_rad_s (the heights averaged
over one field period, so the stroke's swing does not enter).  Leg i runs
from waypoint i-1 (the head's start for the first) to waypoint i, as the
planar law's waypoint index says.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["ElevationSettings", "Elevation"]


@dataclass(frozen=True)
class ElevationSettings:
    pivot_offset_m: float = 0.0
    gain_length_m: float = 20e-6
    max_rad: float = 0.8
    rate_rad_s: float = 0.3
    period_s: float = 0.125

    def __post_init__(self):
        for name in ("gain_length_m", "max_rad", "rate_rad_s", "period_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be a finite number > 0, got {v!r}")
        if not (math.isfinite(self.pivot_offset_m) and self.pivot_offset_m >= 0):
            raise ValueError(f"pivot_offset_m: must be >= 0, got {self.pivot_offset_m!r}")
        if self.max_rad >= math.pi / 2:
            raise ValueError("max_rad: below pi/2 (a vertical axis has no heading)")


class Elevation:
    """The elevation law's state for one path: ``waypoints`` (K, 3) and the
    head's position at the path's start (3,)."""

    def __init__(self, waypoints, start, settings: ElevationSettings = ElevationSettings()):
        w = np.array(waypoints, dtype=float)
        if w.ndim != 2 or w.shape[1] != 3 or not np.all(np.isfinite(w)):
            raise ValueError(f"waypoints: expected (K, 3) finite positions (m), got shape "
                             f"{np.shape(waypoints)}")
        self.waypoints = w
        self.start = np.asarray(start, dtype=float).reshape(3).copy()
        self.s = settings
        self.value = 0.0                 # the elevation commanded last (rad)
        self._t = None
        self._heights: collections.deque = collections.deque()    # (t, pivot z)

    def update(self, t: float, head, axis, index: int) -> float:
        """The elevation (rad) at time t for the head at ``head`` (3,), its
        body axis ``axis`` (3,, the head segment's), the planar law's
        waypoint ``index`` (past the last: the last leg)."""
        s = self.s
        head = np.asarray(head, dtype=float)
        e_body = np.asarray(axis, dtype=float)
        self._heights.append((t, float(head[2] + s.pivot_offset_m * e_body[2])))
        while self._heights and self._heights[0][0] < t - s.period_s:
            self._heights.popleft()
        z = float(np.mean([v for _, v in self._heights]))
        if len(self.waypoints) == 0:
            return self.value
        i = min(max(index, 0), len(self.waypoints) - 1)
        A = self.start if i == 0 else self.waypoints[i - 1]
        B = self.waypoints[i]
        d = B[:2] - A[:2]
        L = float(np.hypot(*d))
        if L == 0.0:
            slope, frac = (math.copysign(s.max_rad, B[2] - A[2]) if B[2] != A[2] else 0.0), 1.0
        else:
            slope = math.atan2(B[2] - A[2], L)
            frac = max(0.0, float((head[:2] - A[:2]) @ d) / (L * L))
        target = A[2] + frac * (B[2] - A[2]) + s.pivot_offset_m * math.sin(slope)
        e = slope + math.atan((target - z) / s.gain_length_m)
        e = min(s.max_rad, max(-s.max_rad, e))
        if self._t is not None:
            step = s.rate_rad_s * max(0.0, t - self._t)
            e = self.value + min(step, max(-step, e - self.value))
        self._t = t
        self.value = float(e)
        return self.value
