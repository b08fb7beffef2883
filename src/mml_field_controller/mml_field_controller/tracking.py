"""How well a run followed its path, measured from the head odometry alone
(no rclpy, no controller state): the figures the demo summary and the tests
report.

The head oscillates by ~±10 um each field period while it advances ~1 um,
so every figure is taken on the *cycle-averaged* head: at each odometry
instant t, the time average of the (linearly interpolated) head position
over [t - period, t].  The path is the polyline start -> waypoint 1 -> ...
-> waypoint K, the start being where the averaged head was first.

* cross-track error: distance of the averaged head to that polyline (RMS
  over time and maximum), over the run up to the last arrival (or the end);
* arrival in order: waypoint k counts as reached only once 1 .. k-1 are,
  when the averaged head first comes within ``tolerance_m`` of it;
* time per leg: between consecutive arrivals (the first from the start);
* corner overshoot: for each waypoint but the last, how far the averaged
  head went past it along the incoming leg's direction before the next
  waypoint was reached;
* final rest error: distance of the last averaged position to the last
  waypoint (and how much it still moved over the last period).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from mml_sim.model.averages import sliding_means

from .paths import distance_to_polyline  # noqa: F401 - the figures' path distance


@dataclass
class Tracking:
    reached_in_order: bool
    arrivals_s: list = field(default_factory=list)      # per waypoint, None if not reached
    leg_times_s: list = field(default_factory=list)
    cross_track_rms_m: float = float("nan")
    cross_track_max_m: float = float("nan")
    corner_overshoot_m: list = field(default_factory=list)
    final_error_m: float = float("nan")
    final_drift_m: float = float("nan")        # movement of the average over the last period
    start_m: tuple = (float("nan"), float("nan"))

    def as_dict(self, um: bool = True) -> dict:
        d = asdict(self)
        if um:
            s = 1e6
            out = {"reached_in_order": d["reached_in_order"],
                   "arrivals_s": [None if a is None else round(a, 3) for a in d["arrivals_s"]],
                   "leg_times_s": [round(x, 3) for x in d["leg_times_s"]],
                   "cross_track_rms_um": round(d["cross_track_rms_m"] * s, 2),
                   "cross_track_max_um": round(d["cross_track_max_m"] * s, 2),
                   "corner_overshoot_um": [round(x * s, 2) for x in d["corner_overshoot_m"]],
                   "final_error_um": round(d["final_error_m"] * s, 2),
                   "final_drift_um": round(d["final_drift_m"] * s, 3),
                   "start_um": [round(x * s, 2) for x in d["start_m"]]}
            return out
        return d


def measure(t, xy, waypoints, *, period: float = 0.125, tolerance_m: float = 5e-6) -> Tracking:
    """The tracking figures of a head path (t in s, xy in m) against its
    waypoints (K, 2) in m; see the module's docstring."""
    w = np.asarray(waypoints, dtype=float).reshape(-1, 2)
    ta, pa = sliding_means(t, np.asarray(xy, dtype=float).reshape(len(t), 2), period)
    if len(ta) == 0:
        return Tracking(False, [None] * len(w))
    start = pa[0]
    poly = np.vstack([start, w])
    # arrivals, in order
    arrivals: list = [None] * len(w)
    k = 0
    idx_arrival = []
    for i, p in enumerate(pa):
        if k < len(w) and np.hypot(*(p - w[k])) <= tolerance_m:
            arrivals[k] = float(ta[i])
            idx_arrival.append(i)
            k += 1
    end = idx_arrival[-1] + 1 if k == len(w) else len(pa)
    d = distance_to_polyline(pa[:end], poly)
    # time-weighted RMS (samples may be unevenly spaced)
    tt = ta[:end]
    if len(tt) > 1:
        wts = np.gradient(tt)
        rms = float(np.sqrt(np.sum(wts * d ** 2) / np.sum(wts)))
    else:
        rms = float(d[0]) if len(d) else float("nan")
    legs = []
    prev = float(ta[0])
    for a in arrivals:
        if a is None:
            break
        legs.append(a - prev)
        prev = a
    # overshoot past each reached corner, along the incoming leg
    over = []
    for j in range(len(w) - 1):
        if arrivals[j] is None:
            break
        u = w[j] - poly[j]
        u = u / (np.hypot(*u) or 1.0)
        i0 = idx_arrival[j]
        i1 = idx_arrival[j + 1] if j + 1 < len(idx_arrival) else len(pa)
        past = (pa[i0:i1 + 1] - w[j]) @ u
        over.append(float(max(0.0, past.max())))
    last = pa[-1]
    i_prev = max(0, np.searchsorted(ta, ta[-1] - period) - 1)
    return Tracking(
        reached_in_order=k == len(w), arrivals_s=arrivals, leg_times_s=legs,
        cross_track_rms_m=rms, cross_track_max_m=float(d.max()) if len(d) else float("nan"),
        corner_overshoot_m=over, final_error_m=float(np.hypot(*(last - w[-1]))),
        final_drift_m=float(np.hypot(*(last - pa[i_prev]))), start_m=(float(start[0]),
                                                                       float(start[1])))
