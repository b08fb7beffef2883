"""Paths in the plane (no rclpy): the one home of polyline geometry -- the
distance of points to a polyline and their arc length along it
(:class:`Polyline`), and the corner law's path for the swimmer's pivot
(:func:`corner_path`)."""

from __future__ import annotations

import math

import numpy as np


def distance_to_polyline(p: np.ndarray, poly: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """Distance of each point (N, 2) to the polyline (M, 2) (vectorised over
    the segments, in chunks of points: O(N M) work, no Python loop per
    segment)."""
    p = np.asarray(p, dtype=float).reshape(-1, 2)
    poly = np.asarray(poly, dtype=float).reshape(-1, 2)
    a, ab = poly[:-1], np.diff(poly, axis=0)
    L2 = np.einsum("ij,ij->i", ab, ab)
    inv = np.divide(1.0, L2, out=np.zeros_like(L2), where=L2 > 0)
    out = np.empty(len(p))
    for i in range(0, len(p), chunk):
        q = p[i:i + chunk, None, :] - a[None]                  # (n, S, 2)
        s = np.clip(np.einsum("nsj,sj->ns", q, ab) * inv, 0.0, 1.0)
        d = q - s[..., None] * ab[None]
        out[i:i + chunk] = np.sqrt(np.min(np.einsum("nsj,nsj->ns", d, d), axis=1))
    return out


class Polyline:
    """The head's path: arc length and distance of points from it."""

    def __init__(self, pts):
        self.p = np.asarray(pts, dtype=float)
        d = np.diff(self.p, axis=0)
        self.L = np.hypot(d[:, 0], d[:, 1])
        self.u = d / self.L[:, None]
        self.cum = np.r_[0.0, np.cumsum(self.L)]

    def window(self, s_lo: float, s_hi: float) -> tuple[int, int]:
        """The segments that overlap arc lengths [s_lo, s_hi]."""
        i0 = max(0, int(np.searchsorted(self.cum, s_lo, side="right")) - 1)
        i1 = min(len(self.L), max(i0 + 1, int(np.searchsorted(self.cum, s_hi))))
        return i0, i1

    def project(self, x: np.ndarray, first: int = 0, last: int | None = None):
        """(distance, arc length) of each point (K, 2) to the segments
        ``first`` .. ``last`` - 1 (default: to the end)."""
        last = len(self.L) if last is None else last
        a = self.p[first:last]
        u = self.u[first:last]
        L = self.L[first:last]
        rel = x[:, None, :] - a[None]                       # (K, S, 2)
        s = np.clip(np.einsum("ksj,sj->ks", rel, u), 0.0, L[None])
        foot = a[None] + s[..., None] * u[None]
        dist = np.hypot(*(x[:, None, :] - foot).transpose(2, 0, 1))
        j = np.argmin(dist, axis=1)
        k = np.arange(len(x))
        return dist[k, j], self.cum[first + j] + s[k, j]


def corner_path(head_start, waypoints, offset: float, step: float = 0.25e-6):
    """The path for the pivot of the corner law (points (M, 2), arc lengths
    (M,)), sampled every ``step``.

    The swimmer turns about its pivot, ``offset`` ahead of the head along the
    body, so the head follows the pivot like a point dragged at that
    distance.  If the pivot runs along each leg's line and rounds each corner
    on the arc tangent to both legs at ``offset`` before and after the corner
    (radius offset / tan(turn / 2)), the head stays on the incoming leg's
    line up to the corner -- dipping inside by at most (sqrt(2) - 1) x offset
    for a right angle -- and leaves the corner exactly on the outgoing leg,
    facing along it.  Past the last waypoint the pivot runs on by ``offset``,
    so the head arrives there.  (A tangent length is shortened to half of a
    shorter leg.)"""
    w = np.vstack([np.asarray(head_start, dtype=float).reshape(1, 2),
                   np.asarray(waypoints, dtype=float).reshape(-1, 2)])
    keep = [0] + [i for i in range(1, len(w)) if np.hypot(*(w[i] - w[i - 1])) > 1e-12]
    w = w[keep]
    if len(w) < 2:
        return np.array([w[0], w[0]]), np.array([0.0, 1e-12])
    u_last = (w[-1] - w[-2]) / np.hypot(*(w[-1] - w[-2]))
    out = [w[0]]
    for k in range(1, len(w) - 1):
        a, c, b = w[k - 1], w[k], w[k + 1]
        u_in = (c - a) / np.hypot(*(c - a))
        u_out = (b - c) / np.hypot(*(b - c))
        turn = math.atan2(u_in[0] * u_out[1] - u_in[1] * u_out[0], float(u_in @ u_out))
        if abs(turn) < 1e-3:
            out.append(c)
            continue
        T = min(offset, np.hypot(*(c - a)) / 2, np.hypot(*(b - c)) / 2)
        R = T / math.tan(abs(turn) / 2)
        p0 = c - T * u_in
        side = 1.0 if turn > 0 else -1.0
        n_in = side * np.array([-u_in[1], u_in[0]])
        centre = p0 + R * n_in
        a0 = math.atan2(*(p0 - centre)[::-1])
        n = max(2, int(abs(turn) * R / step) + 1)
        for th in np.linspace(0.0, turn, n):
            out.append(centre + R * np.array([math.cos(a0 + th), math.sin(a0 + th)]))
    out.append(w[-1])
    out.append(w[-1] + offset * u_last)
    # resample evenly
    pts = np.array(out)
    seg = np.hypot(*np.diff(pts, axis=0).T)
    cum = np.r_[0.0, np.cumsum(seg)]
    s = np.arange(0.0, cum[-1] + step, step)
    s[-1] = min(s[-1], cum[-1])
    return np.stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])], 1), s


# ------------------------------------------------------------ test paths
# Paths the steering is judged on (benchmarks/bench_paths.py, the tests):
# head waypoints (K, 2) in m for a swimmer that starts straight along +x
# with its head's free end at the origin.
def _turtle(legs_um, turns_deg, heading_deg: float = 0.0) -> np.ndarray:
    """Waypoints of legs (um), turning by turns_deg before each leg after
    the first."""
    p, h, out = np.zeros(2), math.radians(heading_deg), []
    for k, L in enumerate(legs_um):
        if k:
            h += math.radians(turns_deg[k - 1])
        p = p + L * 1e-6 * np.array([math.cos(h), math.sin(h)])
        out.append(p)
    return np.array(out)


def square() -> np.ndarray:
    """The demo's 100 um square (the first leg 105 um)."""
    return np.array([[105, 0], [105, 100], [5, 100], [5, 0]]) * 1e-6


def zigzag() -> np.ndarray:
    """Legs of 80-150 um and a 400 um straight; turns +45, -135, +135, -45,
    -45 deg."""
    return _turtle([100, 80, 150, 120, 400, 100], [45, -135, 135, -45, -45])


def figure_eight(n: int = 12, r_um: float = 46.0) -> np.ndarray:
    """A figure eight through the origin (Gerono's lemniscate x = 2r sin t,
    y = r sin 2t), ``n`` waypoints equally spaced along it (45-47 um
    apart), the last at the start."""
    t = np.linspace(0.0, 2 * math.pi, 4001)
    xy = np.stack([2 * r_um * np.sin(t), r_um * np.sin(2 * t)], 1)
    cum = np.r_[0.0, np.cumsum(np.hypot(*np.diff(xy, axis=0).T))]
    s = cum[-1] * np.arange(1, n + 1) / n
    return np.stack([np.interp(s, cum, xy[:, 0]), np.interp(s, cum, xy[:, 1])], 1) * 1e-6


def spiral() -> np.ndarray:
    """A square spiral inwards: legs 200 um shrinking by 20 um, 90 deg left
    turns, down to 60 um."""
    legs = list(range(200, 59, -20))
    return _turtle(legs, [90] * (len(legs) - 1))


TEST_PATHS = {"square": square, "zigzag": zigzag, "figure_eight": figure_eight,
              "spiral": spiral}
