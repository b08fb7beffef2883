"""A plane no-slip wall parallel to the swimming plane (beyond the paper):
the usual lab condition, sperm-like swimmers swim near the coverslip.

The swimmer lies in a plane at height h above the wall (its axis; h
measured to the centre line).  Its motion stays parallel to the wall, so
the wall only changes the resistance coefficients, the same along the body
for a given h -- the chain model takes them as they are:

* the tail (slender, radius a = half its width, length L): near a wall,
  for a << h << L, Katz, Blake & Paveri-Fontana (1975) give
  C_perp = 4 pi mu / ln(2h/a), C_par = 2 pi mu / ln(2h/a) (Brennen & Winet
  1977): ratio 2, the paper's free-space ratio too.  Far from walls
  slender-body theory for the filament gives C_perp = 4 pi mu /
  (ln(L/a) + 1/2).  We keep the paper's free-space coefficients (Table 1)
  and multiply both by the ratio of the two logarithms where the wall's is
  the smaller, f(h) = max(1, (ln(L/a) + 1/2) / ln(2h/a)): continuous, 1
  beyond h* = (a/2) e^(ln(L/a) + 1/2) (82 um for Table 1's 100 um tail
  1 um wide), the ratio stays 2 as Katz et al.  L is the physical
  filament's length -- the whole tail, not one of its segments: the
  segments are the model's discretisation, and with the segment length
  in the log the wall's reach and strength would change with N (the
  factor at 6 um was 1.32 / 1.10 / 1.00 for 5 / 10 / 20 segments).  (The
  paper's ratio is not slender-body theory's free (ln(L/a) + 1/2) /
  (ln(L/a) - 1/2) x 2, so one factor for both keeps the model consistent
  with both limits.)
* the head (a sphere of radius l_head / 2): Faxen's wall correction for a
  sphere translating parallel to a wall, 1 / (1 - 9/16 s + 1/8 s^3 -
  45/256 s^4 - 1/16 s^5), s = a / h, applied to both of its coefficients
  (its rotation near a wall rises similarly; the series is the method of
  reflections' and loses accuracy as the gap closes, below h ~ 1.5 a).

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

from .params import SwimmerParams


def faxen_parallel(radius_m: float, height_m: float) -> float:
    """Drag of a sphere moving parallel to a plane wall, over its free value."""
    s = radius_m / height_m
    if not (0 < s < 1):
        raise ValueError(f"wall: the head (radius {radius_m:g} m) must clear the wall "
                         f"(centre height {height_m:g} m)")
    return 1.0 / (1 - 9 / 16 * s + s ** 3 / 8 - 45 / 256 * s ** 4 - s ** 5 / 16)


def slender_factor(filament_m: float, radius_m: float, height_m: float) -> float:
    """A slender filament's resistance per length near the wall over its
    free-space value, both directions (see the module docstring):
    ``filament_m`` is the whole filament's length (the tail's)."""
    if not (height_m > radius_m > 0):
        raise ValueError(f"wall: height {height_m:g} m must exceed the tail's radius "
                         f"{radius_m:g} m")
    return max(1.0, (math.log(filament_m / radius_m) + 0.5) / math.log(2 * height_m / radius_m))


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
    f = slender_factor(params.tail_length, tail_radius_m, height_m)
    eta[start:] *= f
    xi[start:] *= f
    if has_head:
        a = params.lengths[0] / 2 if head_radius_m is None else head_radius_m
        k = faxen_parallel(a, height_m)
        xi[0] *= k
        eta[0] *= k
    return params.replace(xi=xi, eta=eta, name=f"{params.name}_wall_{height_m * 1e6:g}um",
                          notes=f"{params.notes}; plane wall at {height_m * 1e6:g} um "
                                "(Katz et al. tail, Faxen head)")
