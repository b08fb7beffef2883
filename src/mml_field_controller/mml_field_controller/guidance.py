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

from .paths import corner_path, steering_path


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
    integral_gain: float = 3000.0     # corner law: rad of heading per (m s) of the head's
    #                                   cross-track error, integrated as a world-frame vector
    #                                   (rejects a flow; 0 = none)
    integral_limit_rad: float = 0.6   # the most heading the integral may add
    flow_time_s: float = 0.0          # corner law: time constant of an estimate of the
    #                                   background flow, crabbed into (0 = none: it helps on
    #                                   the zig-zag and the figure eight, costs the square)
    hold: bool = True                 # hold station at the last waypoint (see _hold)
    max_reapproaches: int = 2         # a missed waypoint is approached again this often,
    #                                   then skipped

    def __post_init__(self):
        if self.law not in LAWS:
            raise ValueError(f"law: one of {list(LAWS)}, got {self.law!r}")
        if not (math.isfinite(self.pivot_offset_m) and self.pivot_offset_m >= 0):
            raise ValueError(f"pivot_offset_m: must be finite and >= 0, got {self.pivot_offset_m!r}")
        if not (math.isfinite(self.flow_time_s) and self.flow_time_s >= 0):
            raise ValueError(f"flow_time_s: must be finite and >= 0, got {self.flow_time_s!r}")
        if not (math.isfinite(self.integral_gain) and self.integral_gain >= 0):
            raise ValueError(f"integral_gain: must be finite and >= 0, got {self.integral_gain!r}")
        if not (isinstance(self.max_reapproaches, int) and 0 <= self.max_reapproaches <= 100):
            raise ValueError("max_reapproaches: an integer 0..100")
        for name in ("tolerance_m", "lookahead_m", "turn_rate_rad_s", "average_s",
                     "waypoint_timeout_s", "integral_limit_rad"):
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

    LOST_M = 25e-6         # corner law: a pivot this far from its path starts a new one

    def __init__(self, settings: GuidanceSettings = GuidanceSettings()):
        self.s = settings
        self.waypoints = np.zeros((0, 2))
        self.index = 0
        self.leg_start = None
        self.leg_t0 = None
        self.heading = None
        self._hist: collections.deque = collections.deque()
        self._mean = None              # _window_mean of the history as it is (None: not yet)
        self.reached: list[tuple[int, float, float]] = []   # (index, time, miss distance)
        self.skipped: list[int] = []
        self.last_t = None
        self._reset_path()
        self.planner = None            # mpc law: an .mpc.MPC (the model is the rig's)

    # -------------------------------------------------------------- input
    def set_waypoints(self, points, t: float | None = None) -> None:
        self.waypoints = check_waypoints(points)
        self.index = 0
        self.leg_start = None
        self.leg_t0 = t
        self.reached.clear()
        self.skipped.clear()
        self._reset_path()
        if self.planner is not None:
            self.planner.reset()

    def _reset_path(self) -> None:
        """The state of following one path, as before its first update."""
        self.done_t = math.inf         # when the last waypoint was done
        self._path_start = None        # the averaged head at the path's first update
        self._path = None              # mpc law: the corner pivot path (points, arc lengths)
        self._s = 0.0                  # its progress
        self._steer = None             # corner law: paths.steering_path (pivot and head)
        self._sp = 0.0                 # corner law: the pivot's progress along it (m)
        self._integral = np.zeros(2)   # corner law: time integral of the head's cross-track
        self._lost_replans = 0         # corner law: new paths after being thrown off
        self._give_up = False          # ... three of them for this waypoint: skip it
        self.flow = np.zeros(2)        # corner law: the estimated background flow (m/s)
        self.swim_speed = 0.0          # ... and the swimmer's own speed along its body
        self._flow_hist: collections.deque = collections.deque()   # (t, pivot, heading)
        self._dmin = math.inf          # closest the head came to the current waypoint
        self._tries: dict = {}         # re-approaches per waypoint
        self.reapproaches: list[tuple[int, float, float]] = []   # (index, time, closest)
        self._holding = False          # station keeping: the field on to come back
        self._hold_dmin = math.inf     # ... closest it came while on
        self._hold_d_off = math.inf    # ... closest it came while off
        self._off_s = 0.0              # ... how long the field has been off
        self._on_s = 0.0               # ... how long it has been on
        self._drift = np.zeros(2)      # ... the head's drift while passive (m/s): the flow
        self._drift_s = 0.0            # ... over how long it was measured
        self._hold_prev = None         # ... the averaged head at the last update

    @property
    def done(self) -> bool:
        return self.index >= len(self.waypoints)

    @property
    def station(self) -> str:
        """Station keeping at the last waypoint: "no" (not there yet, or
        not holding), "field off" (resting within tolerance) or "field on"
        (swimming back)."""
        if not (self.done and self.s.hold and len(self.waypoints)):
            return "no"
        return "field on" if self._holding else "field off"

    def averaged(self) -> np.ndarray | None:
        """Cycle-averaged head position (m)."""
        m = self._window_mean()
        return None if m is None else m[0]

    def averaged_pose(self) -> tuple[np.ndarray, float] | None:
        """(cycle-averaged head position (m), the averaged body's direction
        (rad): from the averaged head to the averaged pivot), or None before
        the first measurement."""
        m = self._window_mean()
        if m is None:
            return None
        (p, q) = m
        return p, math.atan2(q[1] - p[1], q[0] - p[0])

    @property
    def leg_origin(self) -> np.ndarray | None:
        """Where the leg to the current waypoint starts: the waypoint before
        it, or the averaged head where the path began (None before that)."""
        if self.index > 0:
            return self.waypoints[min(self.index, len(self.waypoints)) - 1]
        return self._path_start

    def _window_mean(self) -> np.ndarray | None:
        """Time averages (2, 2) of the head and the pivot position over the
        last ``average_s`` (averages.trailing_mean)."""
        h = self._hist
        if not h:
            return None
        if self._mean is None:           # (computed once per measurement)
            self._mean = trailing_mean([e[0] for e in h], [(e[1], e[2]) for e in h],
                                       self.s.average_s)
        return self._mean.copy()

    def update(self, t: float, xy, yaw: float = 0.0) -> float | None:
        """Feed a measurement (time s, head position m, head angle rad);
        return the heading command (rad), or None when there is nothing to do."""
        xy = np.asarray(xy, dtype=float)
        piv = xy + self.s.pivot_offset_m * np.array([math.cos(yaw), math.sin(yaw)])
        self._hist.append((t, xy, piv))
        self._mean = None
        # keep one sample at or before the window's start (for interpolation)
        while len(self._hist) > 1 and self._hist[1][0] <= t - self.s.average_s:
            self._hist.popleft()
        dt = 0.0 if self.last_t is None else max(0.0, t - self.last_t)
        self.last_t = t
        if len(self.waypoints) == 0:
            return None
        p, q = self._window_mean()
        if self.s.flow_time_s > 0:
            self._estimate_flow(t, p, q, dt)
        if self.done:
            return self._hold(p, q, dt)
        if self.leg_start is None:
            self.leg_start = q.copy()
            self.leg_t0 = t
            self._path_start = p.copy()
        w = self.waypoints[self.index]
        # arrival (on the averaged position), a miss, or timeout -> next waypoint
        d = float(np.hypot(*(w - p)))
        if d <= self.s.tolerance_m:
            self.reached.append((self.index, t, d))
            self._next(t, q)
        elif self._give_up:
            # the corner law lost its path for this waypoint three times: skip it
            self._give_up = False
            self.skipped.append(self.index)
            self._next(t, q)
            self._steer = None
        elif self._missed(d):
            k = self.index
            self._tries[k] = self._tries.get(k, 0) + 1
            if self._tries[k] > self.s.max_reapproaches or self.s.law == "mpc":
                self.skipped.append(k)
                self._next(t, q)
            else:                          # turn back to it: a new path from here
                self.reapproaches.append((k, t, self._dmin))
                self._replan(q, t)
        elif t - self.leg_t0 > self.s.waypoint_timeout_s:
            self.skipped.append(self.index)
            self._next(t, q)
        else:
            self._dmin = min(self._dmin, d)
        if self.done:
            return self._hold(p, q, dt)
        w = self.waypoints[self.index]
        if self.s.law == "mpc":
            return self._plan(t, p, q, xy, yaw)
        if self.s.law == "corner":
            if self._steer is None:
                self._new_steer(p)
            desired = self._track(p, q, dt)
        else:
            target = self._aim(q, w)
            desired = math.atan2(target[1] - q[1], target[0] - q[0])
        return self._turn_to(desired, p, q, dt)

    def _turn_to(self, desired: float, p, q, dt: float) -> float:
        """The heading, turned towards ``desired`` at most turn_rate_rad_s;
        the first one starts from the body's own direction (no jump)."""
        if self.heading is None:
            self.heading = math.atan2(q[1] - p[1], q[0] - p[0])
        err = math.remainder(desired - self.heading, 2 * math.pi)
        lim = self.s.turn_rate_rad_s * dt
        self.heading += max(-lim, min(lim, err))
        return self.heading

    def _missed(self, d: float) -> bool:
        """The head has gone past the current waypoint: it came within 4 x
        tolerance of it, and is now a tolerance further away than it came."""
        tol = self.s.tolerance_m
        return self._dmin <= 4 * tol and d > self._dmin + tol

    def _replan(self, q, t) -> None:
        """A missed waypoint: the corner law builds its path again from here
        (on the next update), the look-ahead law starts the leg here."""
        self._steer = None
        self._dmin = math.inf
        self.leg_start = q.copy()
        self.leg_t0 = t

    def _new_steer(self, p) -> None:
        """Corner law: a path from the head's averaged position through the
        waypoints still to come."""
        self._steer = steering_path(p, self.waypoints[self.index:], self.s.pivot_offset_m)
        self._sp = 0.0

    def _track(self, p, q, dt: float) -> float:
        """Corner law: the body's angle where the pivot is on its path, a
        correction for the pivot's distance from the path (atan of that over
        ``lookahead_m``) and the integral of the head's distance from where
        it should be (a flow, a bias)."""
        st = self._steer
        pts, s, theta, head = st["pivot"], st["s"], st["theta"], st["head"]
        # the pivot's nearest point a little behind or ahead of the progress
        # so far (the progress never jumps: a crossing path stays apart)
        lo = int(np.searchsorted(s, self._sp - 5e-6))
        hi = max(lo + 2, int(np.searchsorted(s, self._sp + 15e-6)))
        dist = np.hypot(*(pts[lo:hi] - q).T)
        i = lo + int(np.argmin(dist))
        at_end = float(s[i]) >= s[-1] - 1e-9
        if dist[i - lo] <= 0.5 * self.LOST_M:
            st["joined"] = True                # (a new path is joined before it is judged)
        st.setdefault("t0", self.last_t)
        # lost: off a path it had joined, never joined within a minute, or
        # far off any way (no run-away with the field on)
        lost = (st.get("joined", False) and dist[i - lo] > self.LOST_M) or \
            dist[i - lo] > 3 * self.LOST_M or \
            (not st.get("joined", False) and self.last_t - st["t0"] > 60.0)
        if (lost or at_end) and self._lost_replans < 3:
            # thrown off the path (a flow, a disturbance), or at its end with
            # the waypoint not reached: a new path from here
            self._lost_replans += 1
            self._new_steer(p)
            return self._track(p, q, 0.0)
        if lost or at_end:
            self._give_up = True           # (update() skips this waypoint next time)
        self._sp = max(self._sp, float(s[i]))
        i = int(np.searchsorted(s, self._sp))
        i = min(i, len(s) - 1)
        n = np.array([-math.sin(theta[i]), math.cos(theta[i])])
        e_p = float(n @ (q - pts[i]))
        e_h = float(n @ (p - head[i]))
        lim = self.s.integral_limit_rad
        if self.s.integral_gain > 0 and abs(e_h) < 2 * self.s.tolerance_m:
            # (only near the path: a turn back or a swing is not a bias)
            # a world-frame vector (the error times the path's normal): a
            # flow's push is a vector, so after a turn its projection on
            # the new leg's normal is what the new leg needs
            self._integral = self._integral + e_h * dt * n
            cap = lim / self.s.integral_gain
            mag = float(np.hypot(*self._integral))
            if mag > cap:
                self._integral = self._integral * (cap / mag)
        j = min(int(np.searchsorted(s, self._sp + 2e-6)), len(s) - 1)
        # crab into the estimated flow: swimming at angle c to the path so
        # that swim + flow runs along it; the body then lies at c, and the
        # head stays on its path when the pivot is offset x sin(c) aside
        n_j = np.array([-math.sin(theta[j]), math.cos(theta[j])])
        v = self.swim_speed
        c = math.asin(max(-0.8, min(0.8, -float(self.flow @ n_j) / v))) if v > 1e-6 else 0.0
        e_p -= self.s.pivot_offset_m * math.sin(c)
        return float(theta[j]) + c - math.atan(e_p / self.s.lookahead_m) \
            - self.s.integral_gain * float(self._integral @ n_j)

    def _estimate_flow(self, t: float, p, q, dt: float) -> None:
        """The background flow from the pivot's motion: the swimmer swims
        along its body and turns about the pivot, so the pivot's velocity
        across the body is the flow's component there; as the body turns
        along a path every component is seen.  Along the body, what is left
        is the swimmer's own speed.  Both filtered over ``flow_time_s``, from
        the averaged pivot's motion over the last second."""
        h = self._flow_hist
        h.append((t, q.copy(), self.heading))
        while len(h) > 1 and h[0][0] < t - 1.0:
            h.popleft()
        if len(h) < 2 or h[-1][0] - h[0][0] < 0.9 or dt <= 0:
            return
        if h[0][2] is None or h[-1][2] is None or abs(h[-1][2] - h[0][2]) > 0.15:
            return                              # turning: the pivot's average moves aside too
        v = (h[-1][1] - h[0][1]) / (h[-1][0] - h[0][0])
        e = q - p
        e = e / max(float(np.hypot(*e)), 1e-12)
        n = np.array([-e[1], e[0]])
        k = min(1.0, dt / self.s.flow_time_s)
        self.flow += k * (float(v @ n) - float(self.flow @ n)) * n
        if self.heading is not None:           # swimming (the field on)
            self.swim_speed += k * (float(v @ e) - float(self.flow @ e) - self.swim_speed)

    def _hold(self, p, q, dt: float):
        """Station keeping at the last waypoint.  On arrival the field goes
        off at once (the generator's lead and 2 s fade carry the swimmer on
        by about the tolerance, onto the waypoint).  Without a flow (a drift
        below HOLD_DRIFT_M_S once measured) it comes on again only when the
        head has drifted out of tolerance and is not coming back, swimming
        straight on while the waypoint is ahead, turning to it only from
        further than twice the tolerance (a turn swings the head by offset x
        angle); in a flow, :meth:`_hold_in_flow`."""
        if not self.s.hold or len(self.waypoints) == 0:
            return None
        w = self.waypoints[-1]
        d = float(np.hypot(*(w - p)))
        tol = self.s.tolerance_m
        self._measure_drift(p, dt)
        up = self._upstream()
        if up is not None and d <= 2 * tol:
            b = math.atan2(q[1] - p[1], q[0] - p[0])       # the averaged body's direction
            off_axis = math.remainder(math.atan2(up[1], up[0]) - b, 2 * math.pi)
            if abs(off_axis) <= 0.5:
                return self._hold_in_flow(p, q, dt, w, up, b, off_axis)
        if self._drift_s < self.HOLD_MEASURE_S and not self._holding and d < 2 * tol:
            return None                    # first measure the drift (a flow?), unless far
        h = self.heading if self.heading is not None else math.atan2(*(q - p)[::-1])
        e = np.array([math.cos(h), math.sin(h)])
        ahead = float((w - p) @ e)
        if self._holding:
            # swimming back: off once on it (its first stroke carries it a
            # few um, the fade a little more), or once past its closest point
            if ahead <= 0.2 * tol or d > self._hold_dmin + 0.5 * tol:
                self._holding = False
            self._hold_dmin = min(self._hold_dmin, d)
        else:
            receding = d > self._hold_d_off + 0.1 * tol
            self._hold_d_off = min(self._hold_d_off, d)
            if d > tol and receding:
                self._holding, self._hold_dmin = True, d
        if not self._holding:
            self._hold_d_off = min(self._hold_d_off, d)
            return None
        self._hold_d_off = math.inf
        u = (w - p) / max(d, 1e-12)
        if float(u @ e) < 0.7 and d > 2 * tol:
            e = u                          # behind or aside and far: turn to it
        target = w + self.s.pivot_offset_m * e
        return self._turn_to(math.atan2(target[1] - q[1], target[0] - q[0]), p, q, dt)

    # Station keeping in a flow.  With the field off the swimmer is passive
    # and its averaged head moves with the flow, so the drift measured then
    # (from HOLD_SETTLE_S after the field went off: the generator's lead and
    # fade) says where upstream is.  Within twice the tolerance and facing
    # upstream (within 0.5 rad) it holds in pulses: the field on when the head
    # has drifted HOLD_ON x tolerance downstream of the waypoint, off again
    # after at least HOLD_MIN_ON_S once it is within HOLD_OFF x tolerance
    # (the 2 s fade carries it on by about a tolerance, across the waypoint),
    # the heading the body's own: a turn would swing the head about the
    # pivot.  Square, 1 and 2 um/s against the last leg: within tolerance
    # 99 % of the time (tests/test_steering.py).  Otherwise (far, or the
    # body across the flow or with it) the rule without a flow applies: a
    # turn to face upstream swings the head by up to twice the pivot offset,
    # and coming back onto the waypoint from downstream with the body
    # upstream needs a re-approach that is not built yet.
    HOLD_SETTLE_S = 2.4
    HOLD_MEASURE_S = 0.5
    HOLD_DRIFT_M_S = 0.3e-6           # a drift below this is no flow
    HOLD_ON = 0.6
    HOLD_OFF = 0.5
    HOLD_MIN_ON_S = 0.25

    def _measure_drift(self, p, dt: float) -> None:
        if self._holding:
            self._off_s = 0.0
            self._on_s += dt
        else:
            self._on_s = 0.0
            self._off_s += dt
            if self._hold_prev is not None and dt > 0 and self._off_s >= self.HOLD_SETTLE_S:
                v = (p - self._hold_prev) / dt
                k = min(1.0, dt / 2.0) if self._drift_s > 0 else 1.0
                self._drift += k * (v - self._drift)
                self._drift_s += dt
        self._hold_prev = p.copy()

    def _upstream(self):
        """The unit vector against the measured drift, or None (no flow)."""
        if self._drift_s < self.HOLD_MEASURE_S:
            return None
        v = float(np.hypot(*self._drift))
        return None if v < self.HOLD_DRIFT_M_S else -self._drift / v

    def _hold_in_flow(self, p, q, dt: float, w, up, b: float, off_axis: float):
        """The pulses (see above); ``b``: the averaged body's direction,
        ``off_axis``: the angle from it to upstream (rad)."""
        tol = self.s.tolerance_m
        down = float((p - w) @ -up)            # how far downstream of the waypoint
        side = float((p - w) @ np.array([-up[1], up[0]]))
        if self._holding:
            if down <= self.HOLD_OFF * tol and self._on_s >= self.HOLD_MIN_ON_S:
                self._holding = False
        elif down >= self.HOLD_ON * tol:
            self._holding = True
        if not self._holding:
            return None
        # the body's own direction, drawn slowly upstream.  A heading a little
        # off the body swings the head about the pivot by offset x angle,
        # sideways: that cancels a sideways offset.
        lean = max(-0.15, min(0.15, side / max(self.s.pivot_offset_m, 1e-6)))
        return self._turn_to(b + 0.3 * off_axis + lean, p, q, dt)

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
        self._dmin = math.inf
        self._lost_replans = 0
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
