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
        # (an odd count of arc samples, one on the arc's middle: the count the
        # demo's and the docs' figures were measured with)
        n = max(3, int(abs(turn) * R / step) + 1) | 1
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


def pivot_of_head_path(head: np.ndarray, s: np.ndarray, offset: float,
                       max_slip: float = math.radians(60.0)):
    """The pivot's path that makes the head run along ``head`` exactly
    (points (M, 2), the body's angle at each (M,)).

    The pivot swims along the body axis e and the body turns about it, so
    the head, ``offset`` behind, moves at v e - offset (d theta / dt) n:
    along its path, d theta / d sigma = -sin(phi - theta) / offset (phi: the
    head path's direction, sigma its arc length).  Forward that is unstable
    (why steering on the head fails); backwards from the end, where the body
    lies along the path, it settles, and gives the one body angle along the
    whole path for which the head stays on it.  The pivot is head + offset e.
    Where that would have the head move at more than ``max_slip`` to the
    body (the pivot slowing to cos(slip) of the swimming speed; a turn the
    body cannot make in time), the body is held at that angle, and the head
    leaves the path there.  Returns (pivot points, body angles, the head
    the pivot really drags: pivot - offset x the pivot path's tangent)."""
    d = np.gradient(head, axis=0)
    phi = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    theta = np.empty_like(phi)
    theta[-1] = phi[-1]
    ds = np.diff(s)
    for i in range(len(s) - 2, -1, -1):
        # one backward step (explicit; ds << offset keeps it accurate)
        th = theta[i + 1]
        th = th + ds[i] * math.sin(phi[i + 1] - th) / offset
        theta[i] = phi[i] - max(-max_slip, min(max_slip, phi[i] - th))
    e = np.stack([np.cos(theta), np.sin(theta)], 1)
    piv = head + offset * e
    d = np.gradient(piv, axis=0)
    t = d / np.maximum(np.hypot(*d.T), 1e-30)[:, None]
    return piv, theta, piv - offset * t


def steering_path(head_start, waypoints, offset: float, step: float = 0.25e-6,
                  pass_tol: float = 0.5e-6) -> dict:
    """The corner law's path: where the pivot runs (``pivot`` (M, 2), its arc
    length ``s``, the body's angle ``theta``) and where the head then is
    (``head``), such that the head passes every waypoint.

    The pivot of :func:`corner_path` (arcs tangent to the legs at ``offset``
    from each corner) takes the head through every corner whose legs are
    at least 2 x ``offset`` long.  With shorter legs it would cut the
    corners; then the head is given the polyline itself, corners included,
    and the pivot is what makes the head run along it
    (:func:`pivot_of_head_path`) -- feasible while the turns stay moderate
    (the body's angle to the head's direction of motion is at most the
    turn).  Of the two, the one whose head passes every waypoint within
    ``pass_tol`` with the gentler body motion is taken."""
    w = np.asarray(waypoints, dtype=float).reshape(-1, 2)
    start = np.asarray(head_start, dtype=float).reshape(2)

    def closest(head):
        return max(float(np.min(np.hypot(*(head - c).T))) for c in w)
    pts, s = corner_path(start, w, offset, step)
    d = np.gradient(pts, axis=0)
    theta = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    head = pts - offset * np.stack([np.cos(theta), np.sin(theta)], 1)
    best = {"pivot": pts, "s": s, "theta": theta, "head": head, "kind": "corner arcs",
            "miss_m": closest(head)}
    if best["miss_m"] > pass_tol:
        # the head along the polyline (and on past the end), the pivot from it
        poly = np.vstack([start, w])
        u_last = w[-1] - poly[-2]
        u_last = u_last / (np.hypot(*u_last) or 1.0)
        poly = np.vstack([poly, w[-1] + 2 * offset * u_last])
        seg = np.hypot(*np.diff(poly, axis=0).T)
        cum = np.r_[0.0, np.cumsum(seg)]
        sh = np.arange(0.0, cum[-1] + step, step)
        sh[-1] = min(sh[-1], cum[-1])
        hp = np.stack([np.interp(sh, cum, poly[:, 0]), np.interp(sh, cum, poly[:, 1])], 1)
        piv, _, real = pivot_of_head_path(hp, sh, offset)
        sp = np.r_[0.0, np.cumsum(np.hypot(*np.diff(piv, axis=0).T))]
        d = np.gradient(piv, axis=0)
        th = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        alt = {"pivot": piv, "s": sp, "theta": th, "head": real, "kind": "head on the polyline",
               "miss_m": closest(real)}
        if alt["miss_m"] < best["miss_m"]:
            best = alt
    return best


# ------------------------------------------------------------ test paths
# Paths the steering is judged on (benchmarks/bench_paths.py, the tests):
# head waypoints (K, 2) in m for a swimmer that starts straight along +x
# with its head's free end at the origin.
def turtle(legs_um, turns_deg, heading_deg: float = 0.0) -> np.ndarray:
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
    return turtle([100, 80, 150, 120, 400, 100], [45, -135, 135, -45, -45])


def figure_eight(n: int = 12, r_um: float = 45.0) -> np.ndarray:
    """A figure eight through the origin: two circles of radius ``r_um``
    touching there, the first turned left, the second right, ``n`` / 2
    waypoints on each (45 um apart, 60 deg turns), the last at the start."""
    k = np.arange(1, n // 2 + 1)
    a = -math.pi / 2 + 2 * math.pi * k / (n // 2)
    left = np.stack([r_um * np.cos(a), r_um + r_um * np.sin(a)], 1)
    right = np.stack([r_um * np.cos(a), -r_um - r_um * np.sin(a)], 1)
    return np.vstack([left, right]) * 1e-6


def spiral() -> np.ndarray:
    """A square spiral inwards: legs 200 um shrinking by 20 um, 90 deg left
    turns, down to 60 um."""
    legs = list(range(200, 59, -20))
    return turtle(legs, [90] * (len(legs) - 1))


TEST_PATHS = {"square": square, "zigzag": zigzag, "figure_eight": figure_eight,
              "spiral": spiral}
