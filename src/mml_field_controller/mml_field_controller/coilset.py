"""The coils and their field (no rclpy): geometry, the exact field of a
circular loop, coil sets with amplifier limits, the backward model, the
presets and coil files.

* :class:`Coil` -- a circular coil of N turns: centre, axis, radius; its
  resistance (given, or from the wire) and inductance (given, or from the
  geometry: L = mu0 N^2 a (ln(8a/b) - 7/4) for a round winding of radius b); the
  copper must fit its winding and no two windings may intersect (checked).
* :func:`loop_field` -- the exact field of a circular current loop off its
  axis (Biot-Savart in closed form with the complete elliptic integrals K and
  E, ``scipy.special.ellipk`` / ``ellipe``), and :meth:`CoilSet.gradient`.
* :class:`CoilSet` -- coils with amplifier limits (current I_max, voltage
  V_max), loaded from a JSON file or a preset (``helmholtz``: three nested
  Helmholtz pairs for a 20 mm workspace; ``emns8``: eight coils aimed at the
  centre in the style of OctoMag/Navion -- geometry from first principles,
  not calibrated data).  :meth:`CoilSet.currents_for` is the backward model:
  the currents within +-I_max that make a wanted field (and optionally a
  gradient) at a point, by bounded least squares
  (``scipy.optimize.lsq_linear``), the least power among equals.

The amplifiers in time are :mod:`.coilsys`'s.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.special import ellipe, ellipk

MU0 = 4e-7 * math.pi
RHO_CU = 1.72e-8                 # ohm m, copper at 20 C
ALPHA_CU = 3.93e-3               # 1/K, its temperature coefficient


# ------------------------------------------------------------------ a loop
def loop_field(a: float, rho, z) -> tuple[np.ndarray, np.ndarray]:
    """(B_rho, B_z) per ampere-turn (T/A) of a circular loop of radius ``a``
    in its own cylindrical coordinates (rho from the axis, z along it).

    With m = 4 a rho / ((a + rho)^2 + z^2) and the complete elliptic
    integrals K(m), E(m) (parameter m):

        B_z   = mu0 / (2 pi)  / sqrt((a+rho)^2+z^2) [K + (a^2-rho^2-z^2)/((a-rho)^2+z^2) E]
        B_rho = mu0 / (2 pi rho) z / sqrt((a+rho)^2+z^2) [-K + (a^2+rho^2+z^2)/((a-rho)^2+z^2) E]

    and on the axis B_z0(z) = mu0 a^2 / (2 (a^2 + z^2)^(3/2)).  Within
    1e-3 a of the axis, where -K + (...) E cancels to O(m), the series about
    the axis is used instead (from div B = 0 and curl B = 0), with
    d1, d2, d3 the z-derivatives of B_z0: B_z = B_z0 - rho^2/4 d2,
    B_rho = -rho/2 d1 + rho^3/16 d3, exact to (rho/a)^4 < 1e-12."""
    rho = np.asarray(rho, dtype=float)
    z = np.asarray(z, dtype=float)
    near = rho < 1e-3 * a
    r_ = np.where(near, a, rho)                  # (any value there: replaced below)
    q = (a + r_) ** 2 + z ** 2
    m = 4 * a * r_ / q
    K, E = ellipk(m), ellipe(m)
    d = (a - r_) ** 2 + z ** 2
    sq = np.sqrt(q)
    with np.errstate(divide="ignore", invalid="ignore"):
        bz = MU0 / (2 * math.pi) / sq * (K + (a ** 2 - r_ ** 2 - z ** 2) / d * E)
        br = MU0 / (2 * math.pi * r_) * z / sq * (-K + (a ** 2 + r_ ** 2 + z ** 2) / d * E)
    s2 = a ** 2 + z ** 2
    b0 = MU0 * a ** 2 / (2 * s2 ** 1.5)
    d1 = -1.5 * MU0 * a ** 2 * z / s2 ** 2.5
    d2 = 1.5 * MU0 * a ** 2 * (4 * z ** 2 - a ** 2) / s2 ** 3.5
    d3 = 7.5 * MU0 * a ** 2 * z * (3 * a ** 2 - 4 * z ** 2) / s2 ** 4.5
    bz_s = b0 - rho ** 2 / 4 * d2
    br_s = -rho / 2 * d1 + rho ** 3 / 16 * d3
    return np.where(near, br_s, br), np.where(near, bz_s, bz)


@dataclass(frozen=True)
class Coil:
    name: str
    centre_m: tuple
    axis: tuple
    radius_m: float
    turns: int
    resistance_ohm: float
    inductance_h: float
    heat_capacity_j_per_k: float = 400.0
    thermal_resistance_k_per_w: float = 1.5
    # the winding as built, where known: the radius b of its (round) cross
    # section and the wire's diameter (for the fill and intersection checks)
    winding_radius_m: float | None = None
    wire_diameter_m: float | None = None

    def __post_init__(self):
        c = np.asarray(self.centre_m, dtype=float)
        ax = np.asarray(self.axis, dtype=float)
        if c.shape != (3,) or ax.shape != (3,) or not np.all(np.isfinite(c)) or \
                not np.all(np.isfinite(ax)) or np.linalg.norm(ax) == 0:
            raise ValueError(f"coil {self.name!r}: centre and axis must be 3 finite numbers "
                             "(axis non-zero)")
        for k in ("radius_m", "resistance_ohm", "inductance_h", "heat_capacity_j_per_k",
                  "thermal_resistance_k_per_w"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"coil {self.name!r}: {k} must be finite and > 0, got {v!r}")
        if not (isinstance(self.turns, int) and self.turns > 0):
            raise ValueError(f"coil {self.name!r}: turns must be a positive integer")
        fill = self.copper_fill
        if fill is not None and fill > MAX_FILL:
            raise ValueError(
                f"coil {self.name!r}: {self.turns} turns of {self.wire_diameter_m * 1e3:g} mm "
                f"wire do not fit a winding of radius {self.winding_radius_m * 1e3:g} mm "
                f"(copper fill {fill:.2f}; round wire packs at most {MAX_FILL:.3f})")

    @property
    def copper_fill(self) -> float | None:
        """The copper's share of the winding's cross-section, N (d/2)^2 / b^2
        (None where the winding or the wire is not given)."""
        if self.winding_radius_m is None or self.wire_diameter_m is None:
            return None
        return self.turns * (self.wire_diameter_m / 2) ** 2 / self.winding_radius_m ** 2

    @property
    def unit_axis(self) -> np.ndarray:
        a = np.asarray(self.axis, dtype=float)
        return a / np.linalg.norm(a)

    def field_per_amp(self, x) -> np.ndarray:
        """B (T) per ampere at points x (..., 3)."""
        x = np.asarray(x, dtype=float)
        n = self.unit_axis
        r = x - np.asarray(self.centre_m, dtype=float)
        z = r @ n
        radial = r - z[..., None] * n
        rho = np.linalg.norm(radial, axis=-1)
        br, bz = loop_field(self.radius_m, rho, z)
        e = np.divide(radial, rho[..., None], out=np.zeros_like(radial),
                      where=rho[..., None] > 1e-12 * self.radius_m)
        return self.turns * (bz[..., None] * n + br[..., None] * e)


# the densest packing of round wire, hexagonal: pi / (2 sqrt 3) of the area
MAX_FILL = math.pi / (2 * math.sqrt(3))
# what the presets are designed to (a wound coil reaches 0.5-0.7; orthocyclic
# winding approaches MAX_FILL)
PRESET_FILL = 0.65


def winding_gap(c1: "Coil", c2: "Coil") -> float:
    """The clearance (m) between two windings: the smallest distance between
    the two coils' centre circles minus the sum of their winding radii
    (negative: they intersect; a winding of unknown radius counts as 0).
    The closest pair of points is found on a grid of 360 x 360 angles and
    then refined (Nelder-Mead on the two angles)."""
    from scipy.optimize import minimize

    def circle(c):
        n = c.unit_axis
        e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        o = np.asarray(c.centre_m, dtype=float)
        return lambda t: o + c.radius_m * (np.cos(t)[..., None] * e1 + np.sin(t)[..., None] * e2)
    p1, p2 = circle(c1), circle(c2)
    t = np.linspace(0.0, 2 * math.pi, 360, endpoint=False)
    d = np.linalg.norm(p1(t)[:, None, :] - p2(t)[None, :, :], axis=-1)
    i, j = np.unravel_index(np.argmin(d), d.shape)
    res = minimize(lambda z: float(np.linalg.norm(p1(np.array(z[0])) - p2(np.array(z[1])))),
                   [t[i], t[j]], method="Nelder-Mead",
                   options={"xatol": 1e-10, "fatol": 1e-12 * c1.radius_m})
    return float(min(res.fun, d[i, j])) - ((c1.winding_radius_m or 0.0)
                                            + (c2.winding_radius_m or 0.0))


def inductance_from_geometry(radius_m: float, turns: int, winding_radius_m: float) -> float:
    """L of a circular coil of N turns wound in a round cross-section of
    radius b << a, the current spread evenly over it (low frequency):
    L = mu0 N^2 a (ln(8a/b) - 7/4) -- the thin ring's ln(8a/g) - 2 with
    the cross-section's geometric mean distance from itself, g = b e^(-1/4)."""
    return MU0 * turns ** 2 * radius_m * (math.log(8 * radius_m / winding_radius_m) - 1.75)


def resistance_from_wire(radius_m: float, turns: int, wire_diameter_m: float) -> float:
    """Copper wire, 20 C: rho N 2 pi a / (pi d^2 / 4)."""
    return RHO_CU * turns * 2 * math.pi * radius_m / (math.pi * wire_diameter_m ** 2 / 4)


# the physical ranges a coil's numbers must lie in (a file with a zero wire,
# a 1e300 m radius or 1e400 turns is refused by name, not computed with)
COIL_RANGES = {"radius_m": (1e-4, 10.0), "wire_diameter_m": (1e-6, 0.1),
               "winding_radius_m": (1e-6, 10.0), "resistance_ohm": (1e-6, 1e6),
               "inductance_h": (1e-9, 1e3), "heat_capacity_j_per_k": (1e-3, 1e9),
               "thermal_resistance_k_per_w": (1e-6, 1e6)}
MAX_TURNS = 10**6


def _check_coil_numbers(d: dict) -> None:
    name = d.get("name", "?")
    for k, (lo, hi) in COIL_RANGES.items():
        if k in d:
            v = d[k]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or \
                    not (math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"coil {name!r}: {k} must be a number in [{lo:g}, {hi:g}], "
                                 f"got {v!r}")
    n = d.get("turns")
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_TURNS:
        raise ValueError(f"coil {name!r}: turns must be an integer in [1, {MAX_TURNS}], "
                         f"got {n!r}")
    if "winding_radius_m" in d and "radius_m" in d and d["winding_radius_m"] >= d["radius_m"]:
        raise ValueError(f"coil {name!r}: winding_radius_m must be smaller than radius_m")
    for k in ("centre_m", "axis"):
        v = d.get(k)
        if not (isinstance(v, list) and len(v) == 3 and all(
                isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c)
                and abs(c) <= 100.0 for c in v)):
            raise ValueError(f"coil {name!r}: {k} must be 3 finite numbers (m, |x| <= 100)")


def coil_from_dict(d: dict) -> Coil:
    if not isinstance(d, dict):
        raise ValueError(f"coil file: each coil must be a JSON object, got {type(d).__name__}")
    known = {"name", "centre_m", "axis", "radius_m", "turns", "resistance_ohm", "wire_diameter_m",
             "inductance_h", "winding_radius_m", "heat_capacity_j_per_k",
             "thermal_resistance_k_per_w"}
    unknown = set(d) - known
    if unknown:
        raise ValueError(f"coil {d.get('name', '?')!r}: unknown keys {sorted(unknown)}")
    for k in ("name", "radius_m", "turns", "centre_m", "axis"):
        if k not in d:
            raise ValueError(f"coil {d.get('name', '?')!r}: missing {k!r}")
    _check_coil_numbers(d)
    try:
        a = float(d["radius_m"])
        n = d["turns"]
        if not isinstance(n, int):
            raise ValueError(f"coil {d.get('name', '?')!r}: turns must be an integer")
        if "resistance_ohm" in d:
            R = float(d["resistance_ohm"])
        elif "wire_diameter_m" in d:
            R = resistance_from_wire(a, n, float(d["wire_diameter_m"]))
        else:
            raise ValueError(f"coil {d.get('name', '?')!r}: give resistance_ohm or "
                             "wire_diameter_m")
        L = float(d["inductance_h"]) if "inductance_h" in d else inductance_from_geometry(
            a, n, float(d.get("winding_radius_m", a / 10)))
        return Coil(str(d["name"]), tuple(float(v) for v in d["centre_m"]),
                    tuple(float(v) for v in d["axis"]), a, n, R, L,
                    float(d.get("heat_capacity_j_per_k", 400.0)),
                    float(d.get("thermal_resistance_k_per_w", 1.5)),
                    float(d["winding_radius_m"]) if "winding_radius_m" in d else None,
                    float(d["wire_diameter_m"]) if "wire_diameter_m" in d else None)
    except KeyError as exc:
        raise ValueError(f"coil {d.get('name', '?')!r}: missing {exc}") from None
    except (TypeError, ValueError) as exc:
        if "coil" in str(exc):
            raise
        raise ValueError(f"coil {d.get('name', '?')!r}: {exc}") from None


# --------------------------------------------------------------- a coil set
@dataclass(frozen=True)
class CoilSet:
    name: str
    coils: tuple
    i_max_a: float = 8.0
    v_max_v: float = 48.0
    bandwidth_hz: float = 500.0     # current loop
    ambient_c: float = 25.0
    t_warn_c: float = 90.0          # derating starts here ...
    t_max_c: float = 120.0          # ... and reaches zero current here
    workspace_radius_m: float = 10e-3

    def __post_init__(self):
        if not self.coils:
            raise ValueError("coil set: no coils")
        names = [c.name for c in self.coils]
        if len(set(names)) != len(names):
            raise ValueError("coil set: coil names must be unique")
        for k in ("i_max_a", "v_max_v", "bandwidth_hz", "workspace_radius_m"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"coil set: {k} must be finite and > 0, got {v!r}")
        if not (self.ambient_c < self.t_warn_c < self.t_max_c):
            raise ValueError("coil set: need ambient_c < t_warn_c < t_max_c")
        for k, c1 in enumerate(self.coils):
            for c2 in self.coils[k + 1:]:
                if c1.winding_radius_m is None and c2.winding_radius_m is None:
                    continue
                gap = winding_gap(c1, c2)
                if gap < 0:
                    raise ValueError(f"coil set: the windings of {c1.name!r} and {c2.name!r} "
                                     f"intersect (by {-gap * 1e3:.2f} mm)")

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.coils]

    def actuation(self, x) -> np.ndarray:
        """(3, n): the field at point x (3,) per ampere in each coil."""
        x = np.asarray(x, dtype=float).reshape(3)
        return np.stack([c.field_per_amp(x) for c in self.coils], axis=1)

    def field(self, x, currents) -> np.ndarray:
        """B (T) at points x (..., 3) with these currents (A)."""
        x = np.asarray(x, dtype=float)
        return sum(i * c.field_per_amp(x) for c, i in zip(self.coils, np.asarray(currents)))

    def gradient(self, x, currents, h: float | None = None) -> np.ndarray:
        """dB_i / dx_j (T/m, 3 x 3) at x, by central differences of the
        exact field (step 1e-6 of the smallest coil radius)."""
        h = h or 1e-6 * min(c.radius_m for c in self.coils)
        x = np.asarray(x, dtype=float)
        G = np.empty((3, 3))
        for j in range(3):
            e = np.zeros(3)
            e[j] = h
            G[:, j] = (self.field(x + e, currents) - self.field(x - e, currents)) / (2 * h)
        return G

    def gradient_actuation(self, x) -> np.ndarray:
        """(5, n): the five independent gradient entries (dBx/dx, dBx/dy,
        dBx/dz, dBy/dy, dBy/dz; the field is curl- and divergence-free) per
        ampere in each coil."""
        out = np.empty((5, len(self.coils)))
        for k in range(len(self.coils)):
            e = np.zeros(len(self.coils))
            e[k] = 1.0
            G = self.gradient(x, e)
            out[:, k] = [G[0, 0], G[0, 1], G[0, 2], G[1, 1], G[1, 2]]
        return out

    def currents_for(self, B, x=(0.0, 0.0, 0.0), gradient=None, i_max=None,
                     tol_t: float = 1e-6) -> dict:
        """The backward model: currents within +-i_max (A) that make field
        ``B`` (3,) T -- and ``gradient`` (the five entries of
        :meth:`gradient_actuation`, T/m) if given -- at ``x``, by bounded
        least squares; a small price on power picks the least-power
        solution among equals.  Returns currents, the field made, the
        error and whether the request is within reach (error <= tol_t)."""
        from scipy.optimize import lsq_linear
        A = self.actuation(x)
        b = np.asarray(B, dtype=float).reshape(3)
        rows, rhs = [A], [b]
        if gradient is not None:
            rows.append(self.gradient_actuation(x) * 1e-2)    # T/m -> weighted like 1 cm
            rhs.append(np.asarray(gradient, dtype=float).reshape(5) * 1e-2)
        M = np.vstack(rows)
        r = np.concatenate(rhs)
        lim = self.i_max_a if i_max is None else np.broadcast_to(i_max, (len(self.coils),))
        lim = np.broadcast_to(np.asarray(lim, dtype=float), (len(self.coils),))
        scale = np.abs(M).max() or 1.0
        reg = 1e-6 * scale
        sol = lsq_linear(np.vstack([M, reg * np.eye(len(self.coils))]),
                         np.concatenate([r, np.zeros(len(self.coils))]),
                         bounds=(-lim - 1e-15, lim + 1e-15), method="bvls")
        i = np.clip(sol.x, -lim, lim)
        made = A @ i
        err = float(np.linalg.norm(made - b))
        out = {"currents_a": i, "field_t": made, "error_t": err, "reachable": err <= tol_t,
               "saturated": bool(np.any(np.abs(i) >= lim * (1 - 1e-9)))}
        if gradient is not None:
            gerr = float(np.linalg.norm(self.gradient_actuation(x) @ i - rhs[1] * 1e2))
            out["gradient_error_t_per_m"] = gerr
            out["reachable"] = out["reachable"] and gerr <= tol_t * 100   # 1e-4 T/m
        return out

    def reachable_magnitude(self, direction, x=(0.0, 0.0, 0.0), i_max=None) -> float:
        """The largest |B| (T) the coils make along a unit ``direction`` at x
        within +-i_max: a linear programme (maximise s with A i = s u)."""
        from scipy.optimize import linprog
        A = self.actuation(x)
        u = np.asarray(direction, dtype=float)
        u = u / np.linalg.norm(u)
        n = len(self.coils)
        lim = self.i_max_a if i_max is None else i_max
        c = np.r_[np.zeros(n), -1.0]
        Aeq = np.hstack([A, -u[:, None]])
        res = linprog(c, A_eq=Aeq, b_eq=np.zeros(3), bounds=[(-lim, lim)] * n + [(0, None)],
                      method="highs")
        return float(res.x[-1]) if res.status == 0 else 0.0

    def to_dict(self) -> dict:
        return {"name": self.name, "i_max_a": self.i_max_a, "v_max_v": self.v_max_v,
                "bandwidth_hz": self.bandwidth_hz, "ambient_c": self.ambient_c,
                "t_warn_c": self.t_warn_c, "t_max_c": self.t_max_c,
                "workspace_radius_m": self.workspace_radius_m,
                "coils": [{"name": c.name, "centre_m": list(c.centre_m), "axis": list(c.axis),
                           "radius_m": c.radius_m, "turns": c.turns,
                           "resistance_ohm": c.resistance_ohm, "inductance_h": c.inductance_h,
                           "heat_capacity_j_per_k": c.heat_capacity_j_per_k,
                           "thermal_resistance_k_per_w": c.thermal_resistance_k_per_w,
                           **({"winding_radius_m": c.winding_radius_m}
                              if c.winding_radius_m is not None else {}),
                           **({"wire_diameter_m": c.wire_diameter_m}
                              if c.wire_diameter_m is not None else {})}
                          for c in self.coils]}


def coilset_from_dict(d: dict) -> CoilSet:
    if not isinstance(d, dict):
        raise ValueError("coil file: expected a JSON object")
    known = {"name", "coils", "i_max_a", "v_max_v", "bandwidth_hz", "ambient_c", "t_warn_c",
             "t_max_c", "workspace_radius_m"}
    unknown = set(d) - known
    if unknown:
        raise ValueError(f"coil file: unknown keys {sorted(unknown)}")
    if not isinstance(d.get("coils"), list):
        raise ValueError("coil file: 'coils' must be a list")
    kw = {}
    for k in known - {"name", "coils"}:
        if k in d:
            v = d[k]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or abs(v) > 1e9:
                raise ValueError(f"coil file: {k} must be a finite number, got {v!r}")
            kw[k] = float(v)
    if not 1 <= len(d["coils"]) <= 64:
        raise ValueError(f"coil file: 1 to 64 coils, got {len(d['coils'])}")
    return CoilSet(str(d.get("name", "custom")), tuple(coil_from_dict(c) for c in d["coils"]),
                   **kw)


def helmholtz() -> CoilSet:
    """Three nested Helmholtz pairs (each coil on its own amplifier) for a
    20 mm workspace: radii 80 / 60 / 40 mm along x / y / z, each pair R
    apart, 200 turns of 1.0 mm copper in a round winding of radius 8.8 mm
    (copper fill 0.65; the nearest windings, y+ and z+, 4.8 mm apart); at
    the centre 2.2-3.6 mT/A per pair (Helmholtz: (4/5)^(3/2) mu0 N I / R),
    so the paper's 10 mT needs ~3-4.5 A."""
    coils = []
    for ax, R in (("x", 0.08), ("y", 0.06), ("z", 0.04)):
        n = np.array({"x": (1, 0, 0), "y": (0, 1, 0), "z": (0, 0, 1)}[ax], dtype=float)
        for sgn, tag in ((1, "+"), (-1, "-")):
            coils.append(coil_from_dict({
                "name": f"{ax}{tag}", "centre_m": list(sgn * R / 2 * n), "axis": list(n),
                "radius_m": R, "turns": 200, "wire_diameter_m": 1.0e-3,
                "winding_radius_m": 0.0088}))
    return CoilSet("helmholtz", tuple(coils), i_max_a=8.0, v_max_v=48.0)


def emns8() -> CoilSet:
    """Eight air-core coils aimed at the centre, OctoMag/Navion-like: four in
    the swimming plane at azimuths 45 + 90k degrees and four above at
    azimuths 90k, 50 degrees up; coil centres 65 mm from the workspace
    centre, radius 18 mm, 585 turns of 0.8 mm copper in a round winding of
    radius 12 mm (copper fill 0.65; neighbouring windings 3 mm apart), on
    15 A amplifiers: 22 mT in any direction of the plane.  The paper's
    field takes ~1.06 kW (9-13 A): air-core coils this small and this far
    out pay for their reach in heat, so a long run at that field derates.
    Geometry from first principles only (real systems use iron cores and
    calibrated maps)."""
    coils = []
    k = 0
    for elev, az0 in ((0.0, 45.0), (50.0, 0.0)):
        for j in range(4):
            az = math.radians(az0 + 90 * j)
            el = math.radians(elev)
            u = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
            coils.append(coil_from_dict({
                "name": f"c{k}", "centre_m": list(0.065 * u), "axis": list(-u),
                "radius_m": 0.018, "turns": 585, "wire_diameter_m": 0.8e-3,
                "winding_radius_m": 0.012}))
            k += 1
    return CoilSet("emns8", tuple(coils), i_max_a=15.0, v_max_v=96.0)


PRESETS = {"helmholtz": helmholtz, "emns8": emns8}
MAX_COIL_FILE_BYTES = 1 << 20


def load_coilset(spec: str) -> CoilSet:
    """A preset name or the path of a coil-set JSON file."""
    if spec in PRESETS:
        return PRESETS[spec]()
    from mml_msgs_py.files import load_json
    if not Path(spec).exists():
        raise ValueError(f"coil_model {spec!r}: not a preset ({sorted(PRESETS)}) nor a file")
    return coilset_from_dict(load_json(spec, "coil file", MAX_COIL_FILE_BYTES))
