"""What the swimmer swims in: one place that builds the model for a
hydrodynamic setting, for the CLI (``mml-sweep --hydro``), the Python API
and the swimmer node's parameters.

* ``rft`` -- free space, resistive-force theory: the paper's model.
* ``wall`` -- near-wall resistive-force theory: a plane wall parallel to the
  swimming plane at ``wall_height_m`` below the axis (:mod:`.walls`: the
  coefficients change, the same along the body) and/or a wall perpendicular
  to it, the line y = ``side_wall_y_m`` (:class:`.forces.SideWall`: the drag
  depends on each point's distance).  With both, their factors multiply
  (each wall's correction on top of the other's; fine while one of them is
  far compared with the body's width).
* ``stokeslet`` -- hydrodynamic interactions among the segments and the head
  by regularised Stokeslets (:mod:`.hydro`), in free space; dense and slow
  (the offline path; ~0.1-10 s per simulated period, see
  benchmarks/bench_hydro.py).
"""

from __future__ import annotations

import math

import numpy as np

from .chain import ChainModel
from .params import SwimmerParams

HYDRO = ("rft", "wall", "stokeslet")


def build(params: SwimmerParams, hydro: str = "rft", *, wall_height_m: float | None = None,
          side_wall_y_m: float | None = None, side_wall_side: int = 1,
          tail_radius_m: float = 0.5e-6, points_per_segment: int = 8, head_points: int = 96,
          local: bool = False, mu: float | None = None, flow_m_s=None, head_force_n=None,
          mirror: bool = False):
    """The swimmer model for a hydrodynamic setting (see the module
    docstring): a ChainModel for ``rft`` and ``wall``, a
    :class:`.hydro.StokesletSwimmer` for ``stokeslet``.  Bad combinations
    are refused with a clear error.  ``mu``: the fluid's viscosity for
    ``stokeslet`` (default: calibrated to the params' tail, see .hydro;
    swimmers that share a fluid must share it).  ``flow_m_s`` (vx, vy): a
    uniform background flow, ``head_force_n`` (Fx, Fy): a constant force on
    the head (:class:`.forces.UniformFlow`, :class:`.forces.HeadForce`; RFT
    and walls).  ``mirror``: the head's Stokeslets on a lattice symmetric
    about the swimming plane, solved as its symmetric half
    (:class:`.hydro.StokesletSwimmer`)."""
    if hydro not in HYDRO:
        raise ValueError(f"hydro: expected one of {HYDRO}, got {hydro!r}")
    walls = wall_height_m is not None or side_wall_y_m is not None
    for name, v in (("wall_height_m", wall_height_m), ("side_wall_y_m", side_wall_y_m)):
        if v is not None and not math.isfinite(v):
            raise ValueError(f"{name}: must be finite, got {v!r}")
    from .forces import HeadForce, UniformFlow
    forcing = []
    if flow_m_s is not None and np.any(np.asarray(flow_m_s, dtype=float) != 0):
        forcing.append(UniformFlow(flow_m_s))
    if head_force_n is not None and np.any(np.asarray(head_force_n, dtype=float) != 0):
        forcing.append(HeadForce(head_force_n))
    if hydro == "rft":
        if walls:
            raise ValueError("walls need hydro='wall' (hydro='rft' is free space)")
        return ChainModel(params, forcing=forcing)
    if hydro == "wall":
        if not walls:
            raise ValueError("hydro='wall': give wall_height_m and/or side_wall_y_m")
        from .forces import SideWall
        from .walls import near_wall
        p = near_wall(params, wall_height_m, tail_radius_m) if wall_height_m is not None \
            else params
        drag = None if side_wall_y_m is None else \
            SideWall(p, side_wall_y_m, side_wall_side, tail_radius_m)
        return ChainModel(p, drag=drag, forcing=forcing)
    if forcing:
        raise ValueError("hydro='stokeslet': a background flow or a head force is not modelled "
                         "there (rft or wall)")
    if walls:
        raise ValueError("hydro='stokeslet' is free space: walls with Stokeslets need the "
                         "wall's image system (Blake), not modelled")
    from .hydro import StokesletSwimmer
    return StokesletSwimmer(params, tail_radius_m, points_per_segment, head_points, local, mu,
                            mirror)


def add_stokeslet_args(ap) -> None:
    """The command-line options of the Stokeslet discretisation (mml-sweep
    and mml-optimize: one definition); read back by :func:`stokeslet_options`."""
    ap.add_argument("--points-per-segment", type=int, default=None, metavar="K",
                    help="--hydro stokeslet: Stokeslets per tail segment (default 8)")
    ap.add_argument("--head-points", type=int, default=None, metavar="K",
                    help="--hydro stokeslet: Stokeslets on the head's sphere (default 96)")
    ap.add_argument("--mirror-head", action="store_true",
                    help="--hydro stokeslet: the head's Stokeslets symmetric about the plane, "
                         "solved as the symmetric half (~2x faster; the drift moves ~0.1 %%)")


def stokeslet_options(a, hydro: str) -> dict:
    """:func:`build`'s keywords from :func:`add_stokeslet_args`' options
    (``a``: the parsed arguments), for the hydrodynamics ``hydro``;
    ValueError when one is out of range or given without Stokeslets."""
    out: dict = {}
    for k, v in (("points_per_segment", a.points_per_segment), ("head_points", a.head_points)):
        if v is not None:
            if not 1 <= v <= 1000:
                raise ValueError(f"--{k.replace('_', '-')}: {v} is outside [1, 1000]")
            out[k] = v
    if a.mirror_head:
        out["mirror"] = True
    if out and hydro != "stokeslet":
        raise ValueError("--points-per-segment, --head-points, --mirror-head: only with "
                         "--hydro stokeslet")
    return out


def describe(model) -> str:
    """One line: which hydrodynamics a built model has."""
    if hasattr(model, "swimmers"):
        return (f"stokeslet, {len(model.swimmers)} swimmers coupled in one flow "
                f"({sum(len(s.seg) for s in model.swimmers)} points, mu {model.mu:.3g} Pa s)")
    if getattr(model, "dense", False):
        return (f"stokeslet ({'local' if model.local else 'full'} interactions, "
                f"{len(model.seg)} points, mu {model.mu:.3g} Pa s)")
    if getattr(model, "dims", 2) == 3:
        return f"rft in space (the 3D chain, {model.params.name})"
    d = model.drag
    return d.describe() if d.position_dependent else f"{d.describe()} ({model.params.name})"
