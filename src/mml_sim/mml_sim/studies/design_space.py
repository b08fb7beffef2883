"""The optimiser's design space (mml-optimize): the variables and their
bounds (:class:`Space`), a point of it decoded into a swimmer
(:func:`decode`: Permalloy thickness profile, Al coating, uncoated joints,
segments, length, frequency and field ratio), and the layered tail's
stiffness (the Discussion's (EJ)_eff) and springs."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..model import SwimmerParams
from ..model.params import E2_AL, TABLE1

B_LIMIT_T = math.hypot(TABLE1.Bx, TABLE1.By)      # the paper's field at its peak: 14.1 mT
RATIO_PAPER = math.atan2(TABLE1.By, TABLE1.Bx)    # By/Bx = 1: 45 degrees


# ----------------------------------------------------------------- the space
@dataclass(frozen=True)
class Space:
    """The design variables, their bounds and the constraints."""
    profile_points: int = 5
    t_max_m: float = 100e-9            # Permalloy thickness: 0 .. Table 1's t
    coat_max_m: float = 50e-9          # Al coating on each face: none, or coat_min .. 50 nm
    # the thinnest coating that is a film: Al grows 3-4 nm of native oxide
    # in air, so a coating of a few nm is mostly oxide; below this, none
    coat_min_m: float = 10e-9
    max_uncoated: int = 2              # uncoated joints: 0 .. this many
    n_segments: tuple = (10, 10)       # tail segments (lo, hi); fixed when equal
    tail_length_m: tuple = (100e-6, 100e-6)   # (lo, hi); fixed when equal
    frequency_hz: tuple = (2.0, 80.0)  # (lo, hi); fixed when equal
    ratio_rad: tuple = (RATIO_PAPER, RATIO_PAPER)   # atan(By/Bx) (lo, hi); fixed when equal
    b_limit_t: float = B_LIMIT_T
    min_thickness_m: float = 50e-9
    max_joint_rad: float = 0.5
    max_relaxation_s: float = 0.2
    objective: str = "speed"           # or "displacement" (per cycle)
    # a no-slip wall parallel to the swimming plane at this height (m; the
    # coverslip, model.walls.near_wall), every design and the paper's swim
    # near it; 0: free space
    wall_height_m: float = 0.0
    # any other medium, as model.medium.build's keywords (every design and
    # the paper's swim in it): {"hydro": "wall", "side_wall_y_m": Y} (a
    # channel side), {"hydro": "stokeslet", "points_per_segment": 8,
    # "head_points": 96} (hydrodynamic interactions); None: free space
    hydro: dict | None = None

    def __post_init__(self):
        if self.objective not in ("speed", "displacement"):
            raise ValueError(f"objective: speed or displacement, got {self.objective!r}")
        if not (isinstance(self.profile_points, int) and 1 <= self.profile_points <= 20):
            raise ValueError("profile_points: an integer 1..20")
        for name in ("n_segments", "tail_length_m", "frequency_hz", "ratio_rad"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
                raise ValueError(f"{name}: need 0 < lo <= hi, got {(lo, hi)!r}")
        if self.coat_min_m < 0 or (self.coat_max_m > 0 and self.coat_min_m > self.coat_max_m):
            raise ValueError(f"coat_min_m: need 0 <= coat_min_m <= coat_max_m, got "
                             f"{self.coat_min_m!r}, {self.coat_max_m!r}")
        if not (math.isfinite(self.wall_height_m) and 0.0 <= self.wall_height_m <= 1e-2):
            raise ValueError(f"wall_height_m: 0 (none) or a height up to 1 cm, got "
                             f"{self.wall_height_m!r}")
        if self.hydro is not None:
            if not isinstance(self.hydro, dict) or "wall_height_m" in self.hydro:
                raise ValueError("hydro: a dict of model.medium.build's keywords (the coverslip "
                                 "is wall_height_m)")
            if self.hydro.get("hydro", "rft") == "rft" and len(self.hydro) > 0 and \
                    set(self.hydro) != {"hydro"}:
                raise ValueError(f"hydro: keywords {sorted(self.hydro)} need a 'hydro' of "
                                 "'wall' or 'stokeslet'")
        if self.wall_height_m or self.hydro:
            from ..model.medium import build
            from ..model.params import table1
            # every design has Table 1's head and starts straight at the
            # origin: it must clear the walls there, and the keywords must
            # make a medium (a clear error now, not in the search)
            m = build(table1(), **self.medium())
            m.fun(0.0, m.straight_state(), lambda t: np.zeros(2))
        if self.ratio_rad[1] >= math.pi / 2:
            raise ValueError("ratio_rad: must stay below pi/2 (Bx > 0)")

    # the decision vector: the profile (K values in [0, 1] of t_max), then
    # the coating (with coat_min > 0: whether there is one, an integer, and
    # its thickness, coat_min + [0, 1] x (coat_max - coat_min); with
    # coat_min = 0: a fraction of coat_max), the uncoated joints (a count and
    # max_uncoated positions in [0, 1] along the tail) and the freed ones
    # among n_segments, tail length, log frequency, field angle; a variable
    # whose range is empty is left out
    def slots(self) -> list[tuple[str, float, float, bool]]:
        """(name, low, high, integer) of each entry of the decision vector."""
        out = [(f"t{k}", 0.0, 1.0, False) for k in range(self.profile_points)]
        if self.coat_max_m > 0:
            if self.coat_min_m > 0:
                out.append(("coated", 0, 1, True))
            out.append(("coat", 0.0, 1.0, False))
        if self.max_uncoated > 0:
            out.append(("n_uncoated", 0, self.max_uncoated, True))
            out += [(f"uncoated{k}", 0.0, 1.0, False) for k in range(self.max_uncoated)]
        for name in self.free():
            lo, hi = getattr(self, name)
            if name == "n_segments":
                out.append((name, int(lo), int(hi), True))
            elif name == "frequency_hz":
                out.append(("log_frequency_hz", math.log(lo), math.log(hi), False))
            else:
                out.append((name, lo, hi, False))
        return out

    def medium(self) -> dict:
        """What every design swims in, as the keywords of
        :func:`mml_sim.model.medium.build` ({}: free space, the paper's
        RFT); the design itself stays the free-space one."""
        spec = dict(self.hydro or {})
        if self.wall_height_m:
            if spec.get("hydro", "rft") == "rft":
                spec["hydro"] = "wall"
            spec["wall_height_m"] = self.wall_height_m     # (refused with Stokeslets)
        return spec if spec.get("hydro", "rft") != "rft" else {}

    def free(self) -> list[str]:
        out = []
        for name in ("n_segments", "tail_length_m", "frequency_hz", "ratio_rad"):
            lo, hi = getattr(self, name)
            if hi > lo:
                out.append(name)
        return out

    def bounds(self) -> tuple[list, list]:
        """(bounds, integrality) of the decision vector."""
        sl = self.slots()
        return [(lo, hi) for _, lo, hi, _ in sl], [i for *_, i in sl]

    def labels(self) -> list[str]:
        return [n for n, *_ in self.slots()]

    def continuous(self) -> np.ndarray:
        """Mask of the continuous entries of the decision vector."""
        return ~np.array([i for *_, i in self.slots()])


@dataclass
class Design:
    """A decoded decision vector: the swimmer, the drive and the layers."""
    params: SwimmerParams
    frequency_hz: float
    bx_t: float
    by_t: float
    thickness_m: np.ndarray            # Permalloy per tail segment
    coat_m: float
    uncoated: list                      # tail joint indices (1 = between tail segments 1, 2)
    violation: float = 0.0              # thickness constraint, relative

    def describe(self) -> dict:
        return {"n_tail_segments": int(self.thickness_m.size),
                "tail_length_m": float(self.params.lengths[1:].sum()),
                "permalloy_thickness_m": [float(t) for t in self.thickness_m],
                "al_coating_m": float(self.coat_m), "uncoated_joints": list(self.uncoated),
                "frequency_hz": self.frequency_hz, "bx_t": self.bx_t, "by_t": self.by_t}


def ej_layers(t: np.ndarray, coat: float, w: float = TABLE1.w_tail, E1: float = TABLE1.E,
              E2: float = E2_AL) -> np.ndarray:
    """(EJ)_eff of a Permalloy film t coated by Al ``coat`` on both faces
    (the Discussion's tri-layer formula; c = 0 gives E t^3 w / 12)."""
    t = np.asarray(t, dtype=float)
    return w / 12.0 * (E1 * t ** 3 + 8.0 * E2 * ((t / 2 + coat) ** 3 - (t / 2) ** 3))


def build_layers(thickness_m, coat_m: float, uncoated=(), tail_length_m: float = 100e-6,
                 name: str = "design", notes: str = "") -> SwimmerParams:
    """A head (Table 1) and a tail of len(thickness_m) equal segments with
    these layers (see the module docstring for the mapping onto springs)."""
    m = TABLE1
    t = np.asarray(thickness_m, dtype=float)
    n = t.size
    l = tail_length_m / n
    ej = ej_layers(t, coat_m)
    ej_bare = ej_layers(t, 0.0)
    kappa = np.empty(n)
    kappa[0] = ej[0] / l                         # head joint: the first tail segment's EJ
    for j in range(1, n):
        a, b = (ej_bare[j - 1], ej_bare[j]) if j in uncoated else (ej[j - 1], ej[j])
        kappa[j] = 1.0 / ((l / 2) / a + (l / 2) / b) if a > 0 and b > 0 else 0.0
    lengths = np.r_[m.l_head, np.full(n, l)]
    xi = np.r_[m.zeta_head, np.full(n, m.zeta_par)]
    eta = np.r_[m.zeta_head, np.full(n, m.zeta_perp)]
    mag = np.r_[0.0, m.Ms * t * m.w_tail]        # the head is not magnetic (eqs. 6-7)
    return SwimmerParams(lengths, xi, eta, mag, np.maximum(kappa, 1e-30), name=name, notes=notes)


def segment_profile(points, n: int) -> np.ndarray:
    """The thickness of each of n tail segments (at its midpoint) from the
    profile's control points, spread evenly from the head end to the free end."""
    points = np.asarray(points, dtype=float)
    if points.size == 1:
        return np.full(n, points[0])
    return np.interp((np.arange(n) + 0.5) / n, np.linspace(0.0, 1.0, points.size), points)


def thickness_margins(space: Space, t, coat: float, uncoated=()) -> np.ndarray:
    """Each thickness constraint as a signed margin in units of the handling
    minimum (>= 0: met): t_k + 2 c for every segment k, then the bare film
    t of both segments of each uncoated joint."""
    t = np.asarray(t, dtype=float)
    need = space.min_thickness_m
    out = list((t + 2 * coat) / need - 1.0)
    for j in uncoated:
        out += [t[j - 1] / need - 1.0, t[j] / need - 1.0]
    return np.array(out)


def thickness_violation(space: Space, t, coat: float, uncoated=()) -> float:
    """How far a tail is below the handling minimum, summed over its
    thickness constraints (:func:`thickness_margins`; 0: met)."""
    return float(np.sum(np.maximum(0.0, -thickness_margins(space, t, coat, uncoated))))


def decode(x, space: Space) -> Design:
    v = dict(zip(space.labels(), np.asarray(x, dtype=float)))
    K = space.profile_points
    prof = np.clip([v[f"t{k}"] for k in range(K)], 0.0, 1.0) * space.t_max_m
    coat = coat_of(space, v.get("coated", 1.0), v.get("coat", 0.0))
    n_unc = int(round(v.get("n_uncoated", 0)))
    pos = [v[f"uncoated{k}"] for k in range(space.max_uncoated)]
    n = int(round(v.get("n_segments", space.n_segments[0])))
    L = v.get("tail_length_m", space.tail_length_m[0])
    f = math.exp(v["log_frequency_hz"]) if "log_frequency_hz" in v else space.frequency_hz[0]
    ratio = v.get("ratio_rad", space.ratio_rad[0])
    t = segment_profile(prof, n)
    # (an uncoated joint is one where the coating is removed: none without one)
    unc = sorted({int(min(n - 1, max(1, round(1 + p * (n - 2))))) for p in pos[:n_unc]}) \
        if n > 1 and coat > 0 else []
    viol = thickness_violation(space, t, coat, unc)
    p = build_layers(np.maximum(t, 0.0), coat, unc, L, name="optimum",
                     notes="mml-optimize: Permalloy profile + Al coating, see result.json")
    return Design(p, f, space.b_limit_t * math.cos(ratio), space.b_limit_t * math.sin(ratio),
                  t, coat, unc, viol)


def coat_of(space: Space, coated: float, u: float) -> float:
    """The coating (m) of the decision vector's coating entries."""
    u = float(np.clip(u, 0.0, 1.0))
    if space.coat_max_m == 0.0:
        return 0.0
    if space.coat_min_m == 0.0:
        return u * space.coat_max_m
    if int(round(coated)) == 0:
        return 0.0
    return space.coat_min_m + u * (space.coat_max_m - space.coat_min_m)


# ---------------------------------------------------------------- evaluation
def vector_of(space: Space, profile01, coat01, n_unc: int = 0, pos=()) -> np.ndarray:
    """The decision vector of a design given by its profile and coating
    (``coat01``: a fraction of coat_max, 0 for none; the free variables at
    the middle of their bounds).  A coating thinner than the space's
    coat_min is a ValueError."""
    coat = float(coat01) * space.coat_max_m
    if 0.0 < coat < space.coat_min_m * (1 - 1e-12) or coat > space.coat_max_m * (1 + 1e-12):
        raise ValueError(f"a coating of {coat * 1e9:.3g} nm is outside the space's "
                         f"{space.coat_min_m * 1e9:.3g}..{space.coat_max_m * 1e9:.3g} nm "
                         "(use 0 for none)")
    given = {f"t{k}": float(p) for k, p in enumerate(profile01)}
    if space.coat_min_m > 0:
        span = space.coat_max_m - space.coat_min_m
        u = (coat - space.coat_min_m) / span if coat > 0 and span > 0 else 0.0
        given.update(coated=float(coat > 0), coat=u)
    else:
        given.update(coat=float(coat01))
    given.update(n_uncoated=float(n_unc))
    given.update({f"uncoated{k}": float(p) for k, p in enumerate(pos)})
    return np.array([given.get(n, 0.5 * (lo + hi)) for n, lo, hi, _ in space.slots()])


def objective_unit(space: Space) -> tuple[str, float, str]:
    return ("speed_m_s", 1e6, "um/s") if space.objective == "speed" else ("steady_m", 1e6, "um")
