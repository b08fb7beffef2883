"""A plane no-slip wall parallel to the swimming plane (beyond the paper):
the usual lab condition, sperm-like swimmers swim near the coverslip.

The swimmer lies in a plane at height h above the wall (its axis; h
measured to the centre line).  Its motion stays parallel to the wall, so
the wall only changes the resistance coefficients, the same along the body
for a given h -- the chain model takes them as they are:

* the tail (slender, radius a = half its width, length L): its wall
  factors are solved, not taken from an asymptotic law.  A straight
  filament of the tail's length and radius parallel to the wall at height h
  is a line of regularised Stokeslets with Blake's images
  (:func:`.blake.filament_wall_factors`); its resistance to moving along
  its axis and across it (both parallel to the wall) over the same
  filament's in free space multiplies the paper's xi and eta.  The log
  laws of Katz, Blake & Paveri-Fontana (1975) -- C_par = 2 pi mu /
  ln(2h/a), C_perp = 4 pi mu / ln(2h/a), joined to free slender-body
  theory's ln(L/a) + 1/2, which this model used before -- hold for
  a << h << L only and to leading order in the logs: against the solution
  they put the factors at 6 um 22 % (along) and 5 % (across) too high and
  the wall's reach at a sharp 82 um, where the solution's factors go
  smoothly to 1 (1.004 at 1 mm).  L is the physical filament's length --
  the whole tail, not one of its segments: the segments are the model's
  discretisation, and the wall must not move with N (with the segment
  length in a log law the factor at 6 um was 1.32 / 1.10 / 1.00 for 5 /
  10 / 20 segments).  The same straight-filament factors, at each point's
  own distance, make the channel side's law (:class:`.forces.SideWall`).
* the head (a sphere of radius a = l_head / 2, centre at h, gap delta =
  h/a - 1 in radii): a sphere translating parallel to a wall,
  :func:`sphere_parallel`, applied to both of its coefficients.  Far from
  the wall the method of reflections' series (Faxen): 1 / (1 - 9/16 s +
  1/8 s^3 - 45/256 s^4 - 1/16 s^5), s = a / h; near contact the lubrication
  form (Goldman, Cox & Brenner 1967, with O'Neill & Stewartson's next term):
  8/15 ln(1/delta) + 0.9588 + 64/375 delta ln(1/delta).  Each fails where
  the other holds (at delta = 0.2 Faxen is 4 % high, the lubrication form
  4 % low), so the two are joined by a smooth step in ln(delta) from
  delta = 0.05 (lubrication) to 0.5 (Faxen).  The joined law is checked
  against the project's own solution of the Stokes problem (a sphere of
  regularised Stokeslets with Blake's wall images, :mod:`.blake`, refined
  to 4000 points and extrapolated): within 1.6 % at h/a = 1.1-3, where the
  solver's own uncertainty is 2 % at h/a = 1.1 and 0.1 % at 3.  (The
  head's rotation keeps the same factor: the paper's head is an isotropic
  segment whose rotational drag is a rod's, not a sphere's, so a sphere's
  rotational wall factor -- at most 1.2, Jeffery's exact series -- has no
  separate place in it.)

So the limit h -> infinity is the paper's RFT: exactly for the tail beyond
h* (a few tens of um), and for the head as 1 + 9/16 a/h -- 2.9 % at
h = 100 body widths (100 um), 1 % only from h ~ 280 um: the head's wall
correction decays as a/h, slowly, because a sphere's disturbance of the
flow decays as 1/r.  A wall perpendicular to the plane (a channel side)
makes the drag depend on position along the body: :class:`.forces.SideWall`
(a drag law of its own), measured by
:func:`mml_sim.studies.walls_study.side_wall_study`.
"""

from __future__ import annotations

import math

import numpy as np

from .params import SwimmerParams


def _gap_ratio(radius_m, height_m):
    """s = a / h, refused unless the sphere clears the wall (0 < s < 1)."""
    s = radius_m / height_m
    if not np.all((0 < np.real(s)) & (np.real(s) < 1)):
        raise ValueError(f"wall: the head (radius {radius_m!r} m) must clear the wall "
                         f"(centre height {height_m!r} m)")
    return s


def faxen_parallel(radius_m, height_m):
    """Drag of a sphere moving parallel to a plane wall, over its free value,
    by the method of reflections (Faxen's series): good beyond h ~ 1.5 a.
    Arrays (and a complex step) are taken element by element."""
    s = _gap_ratio(radius_m, height_m)
    return 1.0 / (1 - 9 / 16 * s + s ** 3 / 8 - 45 / 256 * s ** 4 - s ** 5 / 16)


def lubrication_parallel(radius_m, height_m):
    """The same near contact: Goldman, Cox & Brenner's 8/15 ln(1/delta) +
    0.9588 with O'Neill & Stewartson's 64/375 delta ln(1/delta), delta = h/a
    - 1 the gap in radii; good below delta ~ 0.1."""
    s = _gap_ratio(radius_m, height_m)
    delta = 1.0 / s - 1.0
    log_inv = -np.log(delta)
    return 8 / 15 * log_inv + 0.9588 + 64 / 375 * delta * log_inv


def brenner_normal(radius_m, height_m):
    """Drag of a sphere moving towards a plane wall over its free value:
    Brenner's exact series (1961), alpha = arccosh(h / a),
    4/3 sinh(alpha) sum_n n(n+1) / ((2n-1)(2n+3)) [(2 sinh((2n+1) alpha) +
    (2n+1) sinh(2 alpha)) / (4 sinh^2((n+1/2) alpha) - (2n+1)^2 sinh^2(alpha))
    - 1]; summed until the terms are below 1e-15 (up to gaps of 1e-4 radii,
    where the lubrication form 1/delta + 1/5 ln(1/delta) + 0.971 of Cox &
    Brenner takes over)."""
    s = _gap_ratio(radius_m, height_m)
    h = 1.0 / s
    if np.any(np.real(h) - 1.0 < 1e-4):
        raise ValueError("wall: a sphere closer than 1e-4 radii to the wall")
    alpha = np.arccosh(h)
    n_terms = int(min(20000, math.ceil(20.0 / float(np.min(np.real(alpha)))) + 5))
    n = np.arange(1, n_terms + 1).reshape((-1,) + (1,) * np.ndim(alpha))
    k = 2 * n + 1
    with np.errstate(over="ignore", invalid="ignore"):
        num = 2 * np.sinh(k * alpha) + k * np.sinh(2 * alpha)
        den = 4 * np.sinh((n + 0.5) * alpha) ** 2 - (k * np.sinh(alpha)) ** 2
        # (past exp(700) both overflow; their ratio tends to 1 there, the
        # term to 0)
        ratio = np.where(np.real(k * alpha) < 700, num / den, 1.0)
    terms = n * (n + 1) / ((2 * n - 1) * (2 * n + 3)) * (ratio - 1)
    return 4 / 3 * np.sinh(alpha) * terms.sum(axis=0)


# the join of the parallel forms (in the gap over the radius): lubrication
# below the first, Faxen above the second, a smooth step in ln(gap)
# between; checked against the solver of .blake (module docstring)
JOIN_GAPS = (0.05, 0.5)


def _joined(near, far, radius_m, height_m):
    s = _gap_ratio(radius_m, height_m)
    delta = 1.0 / s - 1.0
    lo, hi = JOIN_GAPS
    x = np.log(delta / lo) / math.log(hi / lo)
    x = np.where(np.real(x) < 0, 0.0, np.where(np.real(x) > 1, 1.0, x))
    w = x * x * (3 - 2 * x)
    # the near form is only evaluated where it is used (it grows without
    # bound far away, harmlessly, but keep it finite)
    d_near = np.where(np.real(delta) < hi, delta, hi)
    n = near(1.0, 1.0 + d_near)
    out = (1 - w) * n + w * far(radius_m, height_m)
    return float(out) if np.ndim(out) == 0 and not np.iscomplexobj(out) else out


def sphere_parallel(radius_m, height_m):
    """Drag of a sphere translating parallel to a plane wall over its free
    value, at any gap: the lubrication form near contact joined to Faxen's
    series (see the module docstring; continuous with its slope)."""
    return _joined(lubrication_parallel, faxen_parallel, radius_m, height_m)


def sphere_normal(radius_m, height_m):
    """The same for translation towards the wall: Brenner's exact series."""
    out = brenner_normal(radius_m, height_m)
    return float(out) if np.ndim(out) == 0 and not np.iscomplexobj(out) else out


def tail_factors(params: SwimmerParams, tail_radius_m: float, height_m: float):
    """The tail's wall factors (along its axis, across it along the wall,
    towards the wall) at ``height_m`` (see the module docstring)."""
    from .blake import filament_wall_factors
    if not (math.isfinite(tail_radius_m) and tail_radius_m > 0):
        raise ValueError(f"tail_radius_m: must be > 0, got {tail_radius_m!r}")
    if not height_m >= 2 * tail_radius_m:
        raise ValueError(f"wall: height {height_m:g} m must be at least the tail's width "
                         f"{2 * tail_radius_m:g} m")
    return filament_wall_factors(float(params.tail_length), float(tail_radius_m),
                                 float(height_m))


class FilamentTable:
    """The tail's three wall factors against the distance d of a point from
    a wall (a channel side), for the whole filament (length, radius):
    solved at ``n`` distances from two radii to 1 cm, denser near the wall
    (:func:`.blake.filament_wall_factors`, cached per filament), and
    interpolated by cubic Hermite polynomials in ln(d) (continuous with
    their slope; complex-step safe); 1 beyond 1 cm (the factors are
    1.0004 there).  ``factors(d)`` -> (f_along, f_across, f_towards)."""

    D_MAX = 1e-2

    def __init__(self, length_m: float, radius_m: float, n: int = 28):
        from .blake import filament_wall_factors
        # denser near the wall, where the factors climb steeply
        u = np.linspace(0.0, 1.0, n)
        self.x = math.log(2 * radius_m) + (math.log(self.D_MAX) - math.log(2 * radius_m)) * u ** 2
        self.f = np.array([filament_wall_factors(float(length_m), float(radius_m),
                                                 float(math.exp(x))) for x in self.x])
        # slopes by finite differences (one-sided at the ends), per unit ln(d)
        self.df = np.gradient(self.f, self.x, axis=0)

    def factors(self, d):
        """(..., 3) factors at distances d (real or complex, >= two radii)."""
        x = np.log(d)
        xr = np.clip(np.real(x), self.x[0], self.x[-1])
        i = np.clip(np.searchsorted(self.x, xr, side="right") - 1, 0, len(self.x) - 2)
        h = self.x[i + 1] - self.x[i]
        t = ((x - self.x[i]) / h)[..., None]
        t = np.where(np.real(x)[..., None] > self.x[-1], 1.0, t)
        h00, h10 = 2 * t ** 3 - 3 * t ** 2 + 1, t ** 3 - 2 * t ** 2 + t
        h01, h11 = -2 * t ** 3 + 3 * t ** 2, t ** 3 - t ** 2
        out = (h00 * self.f[i] + h10 * h[..., None] * self.df[i] + h01 * self.f[i + 1]
               + h11 * h[..., None] * self.df[i + 1])
        return np.where(np.real(x)[..., None] > self.x[-1], 1.0, out)


_TABLES: dict = {}


def filament_table(length_m: float, radius_m: float) -> FilamentTable:
    """The :class:`FilamentTable` of a filament, made once per process."""
    key = (float(length_m), float(radius_m))
    if key not in _TABLES:
        _TABLES[key] = FilamentTable(*key)
    return _TABLES[key]


def near_wall(params: SwimmerParams, height_m: float, tail_radius_m: float = 0.5e-6,
              head_radius_m: float | None = None) -> SwimmerParams:
    """The swimmer at height ``height_m`` above a parallel no-slip wall:
    its coefficients scaled as the module docstring says (segment 0 is the
    head when its drag differs from the tail's; a headless chain has only
    slender segments)."""
    if not (math.isfinite(height_m) and height_m > 0):
        raise ValueError(f"wall height: must be finite and > 0, got {height_m!r}")
    xi, eta = params.xi.copy(), params.eta.copy()
    has_head = params.has_head
    start = 1 if has_head else 0
    f_along, f_across, _ = tail_factors(params, tail_radius_m, height_m)
    xi[start:] *= f_along
    eta[start:] *= f_across
    if has_head:
        a = params.lengths[0] / 2 if head_radius_m is None else head_radius_m
        k = sphere_parallel(a, height_m)
        xi[0] *= k
        eta[0] *= k
    return params.replace(xi=xi, eta=eta, name=f"{params.name}_wall_{height_m * 1e6:g}um",
                          notes=f"{params.notes}; plane wall at {height_m * 1e6:g} um "
                                "(solved filament factors on the tail, lubrication/Faxen head)")
