"""Waypoint guidance for a magneto-elastic swimmer (no rclpy).

What the physics asks of a controller:
* the swimmer swims tail first along the mean field direction, so the
  command is a heading theta for the field's mean axis (eq. 13);
* its net motion (~1 um per cycle) is small next to its oscillation (~5 um),
  so guidance works on the position averaged over the last field period;
* it turns by following the field's axis, so the commanded heading turns at
  a bounded rate.

* when the field axis turns, the swimmer turns about its centre of
  rotation, which lies ``pivot_offset`` (~40 um for Table 1) from the
  tracked head point along the body axis: the head swings sideways by
  offset x turn angle.  Steering on the head would fold that swing into the
  loop and go unstable; the law steers the pivot, which only swims.

The law is line-of-sight with look-ahead along the current leg (previous
waypoint, or the start, -> waypoint): the averaged pivot aims at the point
``lookahead`` ahead of its projection on the leg, up to the leg's end for
the pivot (the waypoint + the pivot offset); the head trails the pivot on the
same line and arrives when its averaged position is within ``tolerance`` of
the waypoint.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np

from mml_sim.model.averages import trailing_mean
from mml_sim.model.params import table1
from mml_sim.model.rigid import pivot_offset

from .paths import corner_path


LAWS = ("lookahead", "corner", "mpc")


# the default swimmer's (Table 1's) pivot: 39.2 um ahead of the head's centre
TABLE1_PIVOT_M = pivot_offset(table1())


@dataclass(frozen=True)
class GuidanceSettings:
    tolerance_m: float = 5e-6
    lookahead_m: float = 10e-6
    turn_rate_rad_s: float = 0.5
    average_s: float = 0.125          # one field period at 8 Hz
    waypoint_timeout_s: float = 120.0
    pivot_offset_m: float = TABLE1_PIVOT_M   # the default swimmer's (see pivot_offset)
    law: str = "corner"               # "corner" (the pivot rounds each corner so the head
    #                                   stays on the path), "lookahead" (line of sight per leg)
    #                                   or "mpc" (model-predictive, see .mpc; needs a planner)

    def __post_init__(self):
        if self.law not in LAWS:
            raise ValueError(f"law: one of {list(LAWS)}, got {self.law!r}")
        if not (math.isfinite(self.pivot_offset_m) and self.pivot_offset_m >= 0):
            raise ValueError(f"pivot_offset_m: must be finite and >= 0, got {self.pivot_offset_m!r}")
        for name in ("tolerance_m", "lookahead_m", "turn_rate_rad_s", "average_s",
                     "waypoint_timeout_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be finite and > 0, got {v!r}")

    @classmethod
    def for_rig(cls, params, frequency_hz: float, **kw) -> "GuidanceSettings":
        """The settings the controller node derives from what the rig
        announces: the swimmer's pivot offset and one period of the field."""
        return cls(pivot_offset_m=pivot_offset(params), average_s=1.0 / frequency_hz, **kw)


def check_waypoints(points, radius_m: float | None = None,
                    tolerance_m: float | None = None) -> np.ndarray:
    """(K, 2) finite array, or ValueError saying what is wrong; with
    ``radius_m``, every waypoint within that distance of the workspace
    centre (the origin of ``world``); with ``tolerance_m``, no waypoint
    within twice the arrival tolerance of the one before it (it would count
    as reached together with it, so "in order" would mean nothing)."""
    try:
        w = np.asarray(points, dtype=float)
    except (TypeError, ValueError):
        raise ValueError("waypoints: not numbers") from None
    if w.size == 0:
        raise ValueError("waypoints: the list is empty")
    w = w.reshape(-1, 2) if w.ndim == 1 and w.size % 2 == 0 else w
    if w.ndim != 2 or w.shape[1] != 2:
        raise ValueError(f"waypoints: expected (x, y) pairs, got shape {w.shape}")
    if not np.all(np.isfinite(w)):
        raise ValueError("waypoints: contain NaN or inf")
    if radius_m is not None:
        r = np.hypot(w[:, 0], w[:, 1])
        if np.any(r > radius_m):
            i = int(np.argmax(r > radius_m))
            raise ValueError(f"waypoints: #{i} ({w[i, 0]:.6g}, {w[i, 1]:.6g}) m is "
                             f"{r[i]:.6g} m from the workspace centre, outside its radius "
                             f"{radius_m:.6g} m")
    if tolerance_m is not None and len(w) > 1:
        gaps = np.hypot(*np.diff(w, axis=0).T)
        if np.any(gaps <= 2 * tolerance_m):
            i = int(np.argmax(gaps <= 2 * tolerance_m)) + 1
            raise ValueError(f"waypoints: #{i} is {gaps[i - 1]:.3g} m from #{i - 1}, within "
                             f"twice the arrival tolerance ({tolerance_m:.3g} m): it cannot be "
                             "reached on its own")
    return w


class Guidance:
    """State machine: following -> (arrived at each) -> done."""

    def __init__(self, settings: GuidanceSettings = GuidanceSettings()):
        self.s = settings
        self.waypoints = np.zeros((0, 2))
        self.index = 0
        self.leg_start = None
        self.leg_t0 = None
        self.heading = None
        self._hist: collections.deque = collections.deque()
        self.reached: list[tuple[int, float, float]] = []   # (index, time, miss distance)
        self.skipped: list[int] = []
        self.done_t = math.inf         # when the last waypoint was done
        self.last_t = None
        self._path = None              # corner law: the pivot's path (points, arc lengths)
        self._s = 0.0                  # corner law: progress along it
        self.planner = None            # mpc law: an .mpc.MPC (the model is the rig's)

    # -------------------------------------------------------------- input
    def set_waypoints(self, points, t: float | None = None) -> None:
        self.waypoints = check_waypoints(points)
        self.index = 0
        self.leg_start = None
        self._path = None
        self._s = 0.0
        self.leg_t0 = t
        self.reached.clear()
        self.skipped.clear()
        self.done_t = math.inf
        if self.planner is not None:
            self.planner.reset()

    @property
    def done(self) -> bool:
        return self.index >= len(self.waypoints)

    def averaged(self) -> np.ndarray | None:
        """Cycle-averaged head position (m)."""
        m = self._window_mean()
        return None if m is None else m[0]

    def _window_mean(self) -> np.ndarray | None:
        """Time averages (2, 2) of the head and the pivot position over the
        last ``average_s`` (averages.trailing_mean)."""
        h = self._hist
        if not h:
            return None
        return trailing_mean([e[0] for e in h], [(e[1], e[2]) for e in h], self.s.average_s)

    def update(self, t: float, xy, yaw: float = 0.0) -> float | None:
        """Feed a measurement (time s, head position m, head angle rad);
        return the heading command (rad), or None when there is nothing to do."""
        xy = np.asarray(xy, dtype=float)
        piv = xy + self.s.pivot_offset_m * np.array([math.cos(yaw), math.sin(yaw)])
        self._hist.append((t, xy, piv))
        # keep one sample at or before the window's start (for interpolation)
        while len(self._hist) > 1 and self._hist[1][0] <= t - self.s.average_s:
            self._hist.popleft()
        dt = 0.0 if self.last_t is None else max(0.0, t - self.last_t)
        self.last_t = t
        if self.done or len(self.waypoints) == 0:
            return None
        p, q = self._window_mean()
        if self.leg_start is None:
            self.leg_start = q.copy()
            self.leg_t0 = t
            self._path_start = p.copy()
        w = self.waypoints[self.index]
        # arrival (on the averaged position) or timeout -> next waypoint
        d = float(np.hypot(*(w - p)))
        if d <= self.s.tolerance_m:
            self.reached.append((self.index, t, d))
            self._next(t, q)
        elif t - self.leg_t0 > self.s.waypoint_timeout_s:
            self.skipped.append(self.index)
            self._next(t, q)
        if self.done:
            return None
        w = self.waypoints[self.index]
        if self.s.law == "mpc":
            return self._plan(t, p, q, xy, yaw)
        if self.s.law == "corner":
            if self._path is None:
                self._path = corner_path(p, self.waypoints, self.s.pivot_offset_m)
            target = self._pursue(q)
        else:
            target = self._aim(q, w)
        desired = math.atan2(target[1] - q[1], target[0] - q[0])
        if self.heading is None:
            self.heading = desired
        else:
            err = math.remainder(desired - self.heading, 2 * math.pi)
            lim = self.s.turn_rate_rad_s * dt
            self.heading += max(-lim, min(lim, err))
        return self.heading

    def _plan(self, t, p, q, xy, yaw):
        """mpc law: the planner's heading (None, field off, without one)."""
        if self.planner is None:
            return None
        if self._path is None:
            self._path = corner_path(p, self.waypoints, self.s.pivot_offset_m)
        if self.planner.path is None:
            self.planner.set_path(self._path_start, self.waypoints)
        first = None
        if not self.planner.started:       # the plan starts from the corner law's aim
            target = self._pursue(q)
            first = math.atan2(target[1] - q[1], target[0] - q[0])
        full = len(self._hist) > 1 and self._hist[0][0] <= t - self.s.average_s + 1e-12
        self.heading = self.planner.heading(t, xy, yaw, self.index, (p, q) if full else None,
                                            first)
        return self.heading

    def _next(self, t, p):
        # the next leg runs from the waypoint just reached to the next one
        self.leg_start = self.waypoints[self.index].copy()
        self.index += 1
        self.leg_t0 = t
        if self.done:
            self.done_t = t

    def _aim(self, q, w):
        """Look-ahead point for the pivot q on the leg (start -> w).

        The pivot leads the head by ``pivot_offset`` along the body, so the
        leg's end for the pivot is w + offset along the leg: the look-ahead
        point runs along the leg and stops there, and close to it the law
        homes on that fixed point -- an overshoot turns the swimmer back.
        """
        a = self.leg_start
        leg = w - a
        L = float(np.hypot(*leg))
        if L < 1e-12:
            return w
        u = leg / L
        s = float(np.dot(q - a, u))
        return a + u * min(max(0.0, s) + self.s.lookahead_m, L + self.s.pivot_offset_m)


    def _pursue(self, q):
        """Corner law: the point ``lookahead`` further along the pivot's path
        than the pivot's nearest point on it (searched a little behind and
        ahead of the progress so far, so the progress never jumps)."""
        pts, cum = self._path
        lo = np.searchsorted(cum, self._s - 5e-6)
        hi = max(lo + 2, np.searchsorted(cum, self._s + 60e-6))
        seg = pts[lo:hi]
        d = np.hypot(*(seg - q).T)
        i = lo + int(np.argmin(d))
        self._s = max(self._s, float(cum[i]))
        want = min(self._s + self.s.lookahead_m, float(cum[-1]))
        j = int(np.searchsorted(cum, want))
        return pts[min(j, len(pts) - 1)]
