"""A point force above a plane no-slip wall (Blake, 1971), and a sphere near
the wall solved with it: the independent check of the head's wall law
(:func:`.walls.sphere_parallel`).  numpy only; offline.

The wall is the plane z = 0, the fluid z > 0.  A force f at y = (y1, y2, h)
drives the velocity ``8 pi mu u = G(x, y) f`` with Blake's image system

    G_ij = S_ij(r) - S_ij(R) + 2 h M_jk d/dR_k [h R_i / |R|^3 - (delta_i3 / |R|
           + R_i R_3 / |R|^3)],

r = x - y, R = x - y*, y* = (y1, y2, -h) the mirror point, M = diag(1, 1, -1)
and S_ij(r) = delta_ij / |r| + r_i r_j / |r|^3 the free-space Stokeslet:
the mirror Stokeslet, a Stokes doublet and a source doublet at y*.  The
velocity it gives vanishes on z = 0 for every x (tested to rounding) and is
divergence-free.

The sphere (radius 1, centre height H, mu = 1) is a surface of n points
(a Fibonacci lattice, :func:`sphere_points`) carrying regularised Stokeslets (Cortez's blob,
S_eps_ij = delta_ij (r^2 + 2 eps^2) / (r^2 + eps^2)^(3/2) + r_i r_j /
(r^2 + eps^2)^(3/2), eps a fixed fraction of the point spacing); the
wall's images are singular (they lie at least twice the gap away).  Given a
rigid motion of the surface, the point forces follow from one dense solve;
their sum is the drag.  The ratios to the same discretisation in free space
cancel most of the discretisation error; what is left shrinks with the
spacing (first order) and is estimated by refining n
(:func:`sphere_wall_factors`).  Rotation about the wall's normal has an
exact answer (Jeffery, 1915: :func:`jeffery_rotation`): the solver meets it
to 0.2 % at n = 2000, which is its check.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import scipy.linalg as sl

from .convergence import extrapolate


# a line of regularised Stokeslets (Cortez's blob, size eps) acts as a rod of
# radius 0.65 eps (fitted to slender-body theory, tests/test_hydro.py)
BLOB_RADIUS = 0.65


def sphere_points(n: int, radius: float = 1.0, mirror: bool = False) -> np.ndarray:
    """n nearly evenly spaced points on a sphere (a Fibonacci lattice), (n, 3).

    ``mirror``: symmetric about the plane z = 0 -- a Fibonacci lattice of
    n / 2 points on the upper half (even in area), then the same points
    with z negated, in the same order (n even)."""
    if n < 2:
        raise ValueError(f"n: at least 2 points, got {n!r}")
    if mirror:
        if n % 2:
            raise ValueError(f"n: an even number of points for a mirrored lattice, got {n!r}")
        half = n // 2
        i = np.arange(half) + 0.5
        z = 1 - i / half
        phi = math.pi * (1 + math.sqrt(5)) * i
        r = np.sqrt(1 - z * z)
        up = np.stack([r * np.cos(phi), r * np.sin(phi), z], -1)
        return radius * np.vstack([up, up * [1.0, 1.0, -1.0]])
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = math.pi * (1 + math.sqrt(5)) * i
    r = np.sqrt(1 - z * z)
    return radius * np.stack([r * np.cos(phi), r * np.sin(phi), z], -1)


def stokeslet(X: np.ndarray, Y: np.ndarray, eps=0.0) -> np.ndarray:
    """Free-space (regularised for eps > 0) Stokeslets from sources Y to
    targets X: (len(X), len(Y), 3, 3), ``8 pi mu u = G f``; ``eps`` a
    number or one per pair (len(X), len(Y))."""
    r = X[:, None, :] - Y[None, :, :]
    r2 = np.einsum("...k,...k->...", r, r)
    eps = np.asarray(eps, dtype=float)
    d3 = (r2 + eps * eps) ** 1.5
    G = r[..., :, None] * r[..., None, :] / d3[..., None, None]
    G += np.eye(3) * ((r2 + 2 * eps * eps) / d3)[..., None, None]
    return G


def blake_image(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """The wall's part of Blake's tensor (everything but S(r)) for sources Y
    above z = 0 and targets X: (len(X), len(Y), 3, 3)."""
    if np.any(Y[:, 2] <= 0):
        raise ValueError("blake_image: the sources must be above the wall (z > 0)")
    R = X[:, None, :] - (Y * np.array([1.0, 1.0, -1.0]))[None, :, :]
    Rn = np.sqrt(np.einsum("...k,...k->...", R, R))
    R3, R5 = (Rn ** 3)[..., None, None], (Rn ** 5)[..., None, None]
    h = Y[None, :, 2][..., None, None]
    eye = np.eye(3)
    e3 = np.array([0.0, 0.0, 1.0])
    RR = R[..., :, None] * R[..., None, :]
    Rz = R[..., 2][..., None, None]
    # d/dR_k of h R_i/|R|^3 - delta_i3/|R| - R_i R_3/|R|^3, as D[i, k]
    D = (h * (eye / R3 - 3 * RR / R5) + e3[:, None] * R[..., None, :] / R3
         - (eye * Rz + R[..., :, None] * e3[None, :]) / R3 + 3 * RR * Rz / R5)
    return -(eye / Rn[..., None, None] + RR / R3) + 2 * h * D * np.array([1.0, 1.0, -1.0])


def sphere_drag(n: int, height: float | None, eps_fraction: float = 0.25):
    """Drag of the unit sphere (mu = 1) translating parallel to the wall
    (along x) and towards it (along z), and torque rotating about the wall's
    normal, centre at ``height`` (None: free space), over Stokes' 6 pi and
    8 pi: (ft, fn, fr)."""
    P = sphere_points(n)
    eps = eps_fraction * math.sqrt(4 * math.pi / n)
    if height is None:
        X = P
        A = stokeslet(X, X, eps)
    else:
        if not height > 1.0:
            raise ValueError(f"height: the sphere must clear the wall (> 1), got {height!r}")
        X = P + np.array([0.0, 0.0, height])
        A = stokeslet(X, X, eps) + blake_image(X, X)
    lu = sl.lu_factor(A.transpose(0, 2, 1, 3).reshape(3 * n, 3 * n), check_finite=False)
    U = np.zeros((n, 3))
    U[:, 0] = 1.0
    f = sl.lu_solve(lu, U.ravel(), check_finite=False).reshape(n, 3)
    U = np.zeros((n, 3))
    U[:, 2] = 1.0
    fz = sl.lu_solve(lu, U.ravel(), check_finite=False).reshape(n, 3)
    W = np.cross([0.0, 0.0, 1.0], P)
    g = sl.lu_solve(lu, W.ravel(), check_finite=False).reshape(n, 3)
    # 8 pi u = G f: the force is 8 pi sum f; over 6 pi and 8 pi
    return 8 * f[:, 0].sum() / 6, 8 * fz[:, 2].sum() / 6, np.cross(P, g)[:, 2].sum()


def sphere_wall_factors(heights, ns=(1000, 2000, 4000), eps_fraction: float = 0.25):
    """The wall factors of a sphere at centre heights ``heights`` (in radii)
    for each point count in ``ns``, each over the same discretisation in free
    space (parallel and normal translation, rotation about the normal), and
    their extrapolation to zero spacing (first order in the spacing,
    :func:`.convergence.extrapolate`) with its estimated error: a dict
    ``{height: {"n": [...], "ft": [...], "fr": [...], "ft_inf", "ft_err",
    "fr_inf", "fr_err"}}``."""
    ns = list(ns)
    if len(ns) < 2:
        raise ValueError("ns: at least two point counts to extrapolate")
    keys = ("ft", "fn", "fr")
    rows = {float(H): {"n": ns, **{k: [] for k in keys}} for H in heights}
    for n in ns:
        free = sphere_drag(n, None, eps_fraction)
        for H in rows:
            for key, v, v0 in zip(keys, sphere_drag(n, H, eps_fraction), free):
                rows[H][key].append(v / v0)
    for row in rows.values():
        for key in keys:
            row[f"{key}_inf"], row[f"{key}_err"] = _extrapolate(ns, row[key])
    return rows


def _extrapolate(ns, values):
    """Zero-spacing limit of values with an error ~ spacing ~ n^-1/2 (the
    regularisation's first order), and its uncertainty."""
    lim = extrapolate([n ** -0.5 for n in ns], values, order=1.0, measure=False)
    return lim.value, lim.error


def jeffery_rotation(height: float, terms: int = 200) -> float:
    """Exact torque on a sphere rotating about the normal of a plane wall,
    over 8 pi mu a^3 Omega, centre at ``height`` radii (Jeffery, 1915):
    sinh^3(alpha) sum_n csch^3(n alpha), cosh(alpha) = height; 1.20206
    (zeta(3)) at contact, 1 + 1/(8 height^3) far away."""
    if not height > 1.0:
        raise ValueError(f"height: must exceed the radius (1), got {height!r}")
    alpha = math.acosh(height)
    total = 0.0
    for k in range(1, terms + 1):
        x = k * alpha
        if x > 200:
            break
        total += (math.sinh(alpha) / math.sinh(x)) ** 3
    return total


@lru_cache(maxsize=256)
def filament_wall_factors(length_m: float, radius_m: float, height_m: float,
                          spacing_m: float | None = None) -> tuple[float, float, float]:
    """A straight filament (length L, radius a) parallel to a plane wall,
    its axis at ``height_m`` from it: its resistance to translation along
    its axis, across it parallel to the wall, and towards the wall, each
    over the same filament's in free space -- (f_tangential,
    f_normal_along, f_normal_towards).  Solved here: a line of regularised
    Stokeslets (eps = a / BLOB_RADIUS, points every ``spacing_m``, default
    0.65 eps) with Blake's images, the free reference on the same points
    (the ratios move < 0.2 % from spacing 1 um to 0.25 um for Table 1's
    tail at 6 um)."""
    if not (length_m > 2 * radius_m > 0):
        raise ValueError("filament: length > width > 0")
    if not height_m >= 2 * radius_m:
        raise ValueError(f"filament: its axis must be >= two radii from the wall, got "
                         f"{height_m!r} m for radius {radius_m!r} m")
    eps = radius_m / BLOB_RADIUS
    ds = BLOB_RADIUS * eps if spacing_m is None else spacing_m
    n = max(4, int(math.ceil(length_m / ds)))
    s = ((np.arange(n) + 0.5) / n - 0.5) * length_m
    X = np.stack([s, np.zeros(n), np.full(n, height_m)], 1) / radius_m   # in radii
    e = eps / radius_m
    out = []
    for wall in (False, True):
        A = stokeslet(X, X, e) + (blake_image(X, X) if wall else 0.0)
        c = sl.cho_factor(A.transpose(0, 2, 1, 3).reshape(3 * n, 3 * n), check_finite=False)
        row = []
        for k in (0, 1, 2):              # along the axis, across it along the wall, towards it
            U = np.zeros((n, 3))
            U[:, k] = 1.0
            row.append(sl.cho_solve(c, U.ravel(), check_finite=False).reshape(n, 3)[:, k].sum())
        out.append(row)
    free, near = out
    return tuple(float(b / a) for a, b in zip(free, near))
