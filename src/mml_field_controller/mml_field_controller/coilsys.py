"""The coil system: coil geometry, the field the coils make, currents for a
wanted field, and the amplifiers that drive them (no rclpy).

* :class:`Coil` -- a circular coil of N turns: centre, axis, radius; its
  resistance (given, or from the wire) and inductance (given, or from the
  geometry: L = mu0 N^2 a (ln(8a/b) - 2) for a winding of radius b).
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
* :class:`CoilDriver` -- the amplifiers and coils in time: each coil obeys
  L di/dt = V - R i; a PI current loop (bandwidth ``bandwidth_hz``, the
  pole-zero cancelling gains Kp = w L, Ki = w R) sets V, clipped to
  +-V_max; dissipation i^2 R heats a lumped thermal mass (heat capacity C,
  thermal resistance R_th to ambient) and above ``t_warn_c`` the current
  limit derates linearly to zero at ``t_max_c``.  ``apply(B_cmd, dt)`` has
  the interface of :class:`.coil.CoilLimits`: the generator asks for a field
  and gets the one the actual currents make.

Mutual inductance between the coils is neglected (each amplifier's current
loop rejects it as a disturbance well inside its bandwidth).
"""

from __future__ import annotations

import json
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


def inductance_from_geometry(radius_m: float, turns: int, winding_radius_m: float) -> float:
    """L of a circular coil of N turns whose winding has radius b
    (Maxwell's thin-ring formula): mu0 N^2 a (ln(8 a / b) - 2)."""
    return MU0 * turns ** 2 * radius_m * (math.log(8 * radius_m / winding_radius_m) - 2.0)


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
                    float(d.get("thermal_resistance_k_per_w", 1.5)))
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
                           "thermal_resistance_k_per_w": c.thermal_resistance_k_per_w}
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
    20 mm workspace: radii 60 / 50 / 40 mm along x / y / z, each pair R
    apart, 200 turns of 1.0 mm copper; at the centre ~2.4-3.6 mT/A per pair
    (Helmholtz: (4/5)^(3/2) mu0 N I / R), so the paper's 10 mT needs ~2-4 A."""
    coils = []
    for ax, R in (("x", 0.06), ("y", 0.05), ("z", 0.04)):
        n = np.array({"x": (1, 0, 0), "y": (0, 1, 0), "z": (0, 0, 1)}[ax], dtype=float)
        for sgn, tag in ((1, "+"), (-1, "-")):
            coils.append(coil_from_dict({
                "name": f"{ax}{tag}", "centre_m": list(sgn * R / 2 * n), "axis": list(n),
                "radius_m": R, "turns": 200, "wire_diameter_m": 1.0e-3,
                "winding_radius_m": 0.006}))
    return CoilSet("helmholtz", tuple(coils), i_max_a=8.0, v_max_v=48.0)


def emns8() -> CoilSet:
    """Eight air-core coils aimed at the centre, OctoMag/Navion-like: four in
    the swimming plane at azimuths 45 + 90k degrees and four above at
    azimuths 90k, 50 degrees up; coil centres 60 mm from the workspace
    centre, radius 25 mm, 800 turns of 0.8 mm copper.  Geometry from first
    principles only (real systems use iron cores and calibrated maps)."""
    coils = []
    k = 0
    for elev, az0 in ((0.0, 45.0), (50.0, 0.0)):
        for j in range(4):
            az = math.radians(az0 + 90 * j)
            el = math.radians(elev)
            u = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
            coils.append(coil_from_dict({
                "name": f"c{k}", "centre_m": list(0.06 * u), "axis": list(-u),
                "radius_m": 0.025, "turns": 800, "wire_diameter_m": 0.8e-3,
                "winding_radius_m": 0.008}))
            k += 1
    return CoilSet("emns8", tuple(coils), i_max_a=10.0, v_max_v=96.0)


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


# ----------------------------------------------------------- the amplifiers
# the coils' time grid: every interval they run is a whole number of these
# (a remainder is carried over), so that the exact transitions of the
# intervals a timer gives can be cached (10 us: 1/5 of the 20 kHz loop tick)
BASE_STEP_S = 1e-5
SUB_STEPS = 5                   # grid steps per tick of the current loop when saturated


class CoilDriver:
    """Amplifiers, coils and their heating in time; ``apply(B_cmd, dt)``
    returns the in-plane field the actual currents make at ``point`` (the
    interface of :class:`.coil.CoilLimits`).  Unsaturated, the PI loop and
    the coil are one linear system, run exactly; an amplifier at its
    voltage limit is run in ticks of the 20 kHz current loop (SUB_STEPS grid
    steps), the voltage held between ticks and the current following
    L di/dt = V - R(T) i exactly."""

    def __init__(self, coils: CoilSet, point=(0.0, 0.0, 0.0)):
        self.cs = coils
        self.point = np.asarray(point, dtype=float)
        self.A = coils.actuation(self.point)
        n = len(coils.coils)
        self.L = np.array([c.inductance_h for c in coils.coils])
        self.R0 = np.array([c.resistance_ohm for c in coils.coils])
        self.C = np.array([c.heat_capacity_j_per_k for c in coils.coils])
        self.Rth = np.array([c.thermal_resistance_k_per_w for c in coils.coils])
        w = 2 * math.pi * coils.bandwidth_hz
        self.kp, self.ki = w * self.L, w * self.R0
        self.i = np.zeros(n)
        self.i_set = np.zeros(n)
        self.integ = np.zeros(n)
        self.v = np.zeros(n)
        self.temp = np.full(n, coils.ambient_c)
        self.B = np.zeros(2)                    # the in-plane field made (CoilLimits' B)
        self.B3 = np.zeros(3)
        self.error_t = 0.0                      # wanted - made, at the last setpoint
        self.unreachable = 0                    # setpoints the coils could not make
        self.clamped = 0                        # (CoilLimits' counters, for diagnostics)
        self.slew_limited = 0
        self.voltage_limited = 0
        self.energy_j = 0.0
        self._pinv = None
        self._carry = 0.0                       # grid steps owed to the next call (< 1)
        self._full_limit = np.full(n, coils.i_max_a)
        self._R_cached = None
        self._powers: list = []
        self._multiples: dict = {}

    def set_point(self, x) -> None:
        """Where the field is made and felt (m, 3): the swimmer's head."""
        x = np.asarray(x, dtype=float).reshape(3)
        if not np.array_equal(x, self.point):
            self.point = x
            self.A = self.cs.actuation(x)
            self._pinv = None

    # ---- the limits of CoilLimits (the generator's b_max / slew): here the
    # coils' own limits act; kept so the generator can treat both alike
    def set(self, b_max_t: float, slew_t_per_s: float) -> None:
        pass

    def current_limit(self) -> np.ndarray:
        """I_max, derated linearly from t_warn_c to zero at t_max_c."""
        cs = self.cs
        if self.temp.max() <= cs.t_warn_c:
            return self._full_limit
        f = np.clip((cs.t_max_c - self.temp) / (cs.t_max_c - cs.t_warn_c), 0.0, 1.0)
        return cs.i_max_a * f

    @property
    def resistance(self) -> np.ndarray:
        return self.R0 * (1 + ALPHA_CU * (self.temp - 20.0))

    @property
    def power_w(self) -> float:
        return float(np.sum(self.i ** 2 * self.resistance))

    def setpoint(self, B_cmd, lim=None) -> None:
        """Currents for a wanted in-plane field (Bx, By) at the point: the
        least-power currents (pseudo-inverse) when they are within the
        limits (``lim``, default the present current limit), else the
        bounded least squares of the backward model."""
        b = np.asarray(B_cmd, dtype=float).reshape(-1)
        want = np.array([b[0], b[1], 0.0])
        if lim is None:
            lim = self.current_limit()
        if self._pinv is None:
            self._pinv = np.linalg.pinv(self.A)
        i = self._pinv @ want
        if np.all(np.abs(i) <= lim):
            self.i_set = i
            self.error_t = float(np.linalg.norm(self.A @ i - want))
        else:
            r = self.cs.currents_for(want, self.point, i_max=lim)
            self.i_set = r["currents_a"]
            self.error_t = r["error_t"]
        if self.error_t > 1e-6:
            self.unreachable += 1

    def _base(self, R: np.ndarray):
        """(Phi, Gamma) of each coil's closed current loop over one grid step
        BASE_STEP_S, unsaturated: x = (i, z = integral of the error),
        x' = M x + g s with M = [[-(Kp + R)/L, Ki/L], [-1, 0]], g = [Kp/L, 1];
        x(h) = Phi x0 + Gamma s (from the matrix exponential of
        [[M, g], [0, 0]]).  Recomputed (with the cache of multiples) when R,
        which follows the temperature, has moved by more than 1e-4."""
        if self._R_cached is not None and np.all(np.abs(self._R_cached - R) <= 1e-4 * R):
            return
        from scipy.linalg import expm
        n = len(R)
        aug = np.zeros((n, 3, 3))
        aug[:, 0, 0] = -(self.kp + R) / self.L
        aug[:, 0, 1] = self.ki / self.L
        aug[:, 1, 0] = -1.0
        aug[:, 0, 2] = self.kp / self.L
        aug[:, 1, 2] = 1.0
        E = expm(aug * BASE_STEP_S)
        self._R_cached = R.copy()
        self._powers = [(E[:, :2, :2].copy(), E[:, :2, 2].copy())]   # 2^k grid steps
        self._multiples = {}

    @staticmethod
    def _compose(a, b):
        """The transition of a then b: Phi_b Phi_a, Phi_b Gamma_a + Gamma_b."""
        (Pa, Ga), (Pb, Gb) = a, b
        return np.einsum("kij,kjl->kil", Pb, Pa), np.einsum("kij,kj->ki", Pb, Ga) + Gb

    def _transition(self, n: int):
        """(Phi, Gamma) over n grid steps: exact (the loop is linear), from
        the binary powers of one step, the multiples that occur cached (a
        steady timer's intervals take a few values)."""
        got = self._multiples.get(n)
        if got is not None:
            return got
        while (1 << (len(self._powers) - 1)) < n:
            p = self._powers[-1]
            self._powers.append(self._compose(p, p))
        out = None
        k, m = 0, n
        while m:
            if m & 1:
                out = self._powers[k] if out is None else self._compose(out, self._powers[k])
            m >>= 1
            k += 1
        if len(self._multiples) >= 256:
            self._multiples.clear()
        self._multiples[n] = out
        return out

    def _advance(self, i, z, n: int, target):
        """(current, integral) of every coil after n grid steps towards target."""
        (P, G) = self._transition(n)
        return (P[:, 0, 0] * i + P[:, 0, 1] * z + G[:, 0] * target,
                P[:, 1, 0] * i + P[:, 1, 1] * z + G[:, 1] * target)

    def step(self, dt: float, lim=None) -> None:
        """Run the current loops and the coils for dt seconds, on a grid of
        BASE_STEP_S (the fraction of a step left over is carried to the next
        call, so the coils' time never drifts from the caller's): exactly,
        in two halves, while no amplifier saturates; where one does, in
        ticks of the loop rate with the voltage clipped to +-V_max until
        none does, and exactly from there on."""
        self._carry += dt / BASE_STEP_S
        n = int(math.floor(self._carry + 1e-6))
        self._carry -= n
        if n <= 0:
            return
        vmax = self.cs.v_max_v
        lim = self.current_limit() if lim is None else lim
        target = np.clip(self.i_set, -lim, lim)
        R = self.resistance
        self._base(R)
        i0, z0 = self.i, self.integ
        half = n // 2
        im, zm = self._advance(i0, z0, half, target) if half else (i0, z0)
        i1, z1 = self._advance(im, zm, n - half, target)
        kp, ki = self.kp, self.ki
        v1 = kp * (target - i1) + ki * z1
        vpeak = max(np.abs(kp * (target - i0) + ki * z0).max(),
                    np.abs(kp * (target - im) + ki * zm).max(), np.abs(v1).max())
        if vpeak <= vmax:
            self.i, self.integ, self.v = i1, z1, v1
            # Simpson's rule for the heat of the interval
            self._heat((i0 * i0 + 4 * im * im + i1 * i1) * (R / 6), n * BASE_STEP_S)
        else:
            self.voltage_limited += 1
            done = self._saturated(n, target, vmax)
            if done < n:
                self._base(self.resistance)
                i1, z1 = self._advance(self.i, self.integ, n - done, target)
                R = self.resistance
                self._heat((self.i ** 2 + i1 ** 2) / 2 * R, (n - done) * BASE_STEP_S)
                self.i, self.integ = i1, z1
                self.v = self.kp * (target - self.i) + self.ki * self.integ
        self.B3 = self.A @ self.i
        self.B = self.B3[:2].copy()

    def _saturated(self, n: int, target, vmax) -> int:
        """Ticks of the loop rate (each SUB_STEPS grid steps) with the voltage
        clipped, while any amplifier saturates; returns the grid steps done."""
        done = 0
        v = self.v
        while done < n:
            k = min(SUB_STEPS, n - done)
            h = k * BASE_STEP_S
            R = self.resistance
            e = target - self.i
            v = self.kp * e + self.ki * self.integ
            sat = np.abs(v) > vmax
            if done and not np.any(sat):
                break
            v = np.clip(v, -vmax, vmax)
            # anti-windup: integrate only where the amplifier is not saturated
            self.integ += np.where(sat, 0.0, e * h)
            a = np.exp(-h * R / self.L)
            iss = v / R
            self.i = iss + (self.i - iss) * a
            self._heat(self.i ** 2 * R, h)
            done += k
        self.v = v
        return done

    def _heat(self, p: np.ndarray, h: float) -> None:
        self.energy_j += float(p.sum()) * h
        self.temp += h * (p - (self.temp - self.cs.ambient_c) / self.Rth) / self.C

    def apply(self, B_cmd, dt: float) -> np.ndarray:
        """As CoilLimits.apply, causally: the coils run the dt since the
        last sample on the setpoint sent then (a DAQ holds each output
        sample), the field they make now is returned, and ``B_cmd`` becomes
        the setpoint of the next interval."""
        lim = self.current_limit()
        if dt > 0:
            self.step(dt, lim)
        else:
            self.B3 = self.A @ self.i
            self.B = self.B3[:2].copy()
        self.setpoint(B_cmd, lim)
        return self.B.copy()

    def reset(self) -> None:
        self.i[:] = 0.0
        self.i_set[:] = 0.0
        self.integ[:] = 0.0
        self.B[:] = 0.0
        self.B3[:] = 0.0

    def status(self) -> dict:
        cs = self.cs
        hot = float(self.temp.max())
        return {"coil_set": cs.name, "currents_a": self.i.tolist(),
                "setpoints_a": self.i_set.tolist(), "temperatures_c": self.temp.tolist(),
                "max_temperature_c": hot, "power_w": self.power_w,
                "current_limit_a": float(self.current_limit().min()),
                "derating": hot > cs.t_warn_c, "error_t": self.error_t,
                "unreachable": self.unreachable, "voltage_limited": self.voltage_limited}


def frequency_response(coils: CoilSet, freqs, amplitude_t: float = 0.01, axis=(0.0, 1.0),
                       offset_t=(0.01, 0.0), periods: int = 6, samples: int = 64) -> list[dict]:
    """The rig's response: commanded B = offset + amplitude sin(w t) along
    ``axis`` (in-plane), produced B through :class:`CoilDriver`; amplitude
    ratio and phase (rad, negative = lag) of the produced field's first
    harmonic along ``axis`` over the last two periods."""
    out = []
    u = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    off = np.asarray(offset_t, dtype=float)
    for f in freqs:
        d = CoilDriver(coils)
        T = 1.0 / f
        dt = T / samples
        ts, ys = [], []
        for k in range(periods * samples):
            t = (k + 1) * dt
            B = d.apply(off + amplitude_t * math.sin(2 * math.pi * f * t) * u, dt)
            ts.append(t)
            ys.append(float((B - off) @ u))
        ts = np.array(ts[-2 * samples:])
        ys = np.array(ys[-2 * samples:])
        s = 2 * np.mean(ys * np.sin(2 * math.pi * f * ts))
        c = 2 * np.mean(ys * np.cos(2 * math.pi * f * ts))
        out.append({"frequency_hz": float(f), "ratio": float(math.hypot(s, c) / amplitude_t),
                    "phase_rad": float(math.atan2(c, s)), "voltage_limited": d.voltage_limited > 0,
                    "max_current_a": float(np.abs(d.i).max())})
    return out


# ----------------------------------------------------------------- the tool
def plots(coils: list, out: Path) -> dict:
    """frequency_response.png (commanded vs produced field, every coil set),
    reachable.png (the largest |B| in each direction of the swimming plane
    at the centre, and over the sphere of directions) and the numbers."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    out.mkdir(parents=True, exist_ok=True)
    freqs = np.geomspace(1.0, 2000.0, 28)
    summary = {}
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(6.5, 6), sharex=True)
    for k, s in enumerate(coils):
        fr = frequency_response(s, freqs, samples=128)
        at = {f: frequency_response(s, [f], samples=128)[0] for f in (8.0, 50.0)}
        summary[s.name] = {"response": fr, "at_8_hz": at[8.0], "at_50_hz": at[50.0]}
        a1.semilogx(freqs, [r["ratio"] for r in fr], "o-", ms=3, color=f"C{k}", label=s.name)
        a2.semilogx(freqs, np.degrees([r["phase_rad"] for r in fr]), "o-", ms=3, color=f"C{k}")
    for a in (a1, a2):
        for f in (8.0, 50.0):
            a.axvline(f, color="0.7", lw=0.8, ls=":")
    a1.set(ylabel="produced / commanded", title="the rig's frequency response: 10 mT on y over "
           "10 mT on x,\ncommands at 128 samples per period, each held (the flat -2.8 deg)")
    a1.legend(fontsize=8)
    a2.set(xlabel="frequency (Hz)", ylabel="phase (deg)")
    fig.tight_layout()
    fig.savefig(out / "frequency_response.png", dpi=120)
    plt.close(fig)
    fig = plt.figure(figsize=(10, 4.4))
    ax = fig.add_subplot(1, 2, 1, projection="polar")
    ang = np.linspace(0, 2 * np.pi, 73)
    for k, s in enumerate(coils):
        r = [s.reachable_magnitude([math.cos(a), math.sin(a), 0.0]) * 1e3 for a in ang]
        ax.plot(ang, r, color=f"C{k}", label=s.name)
        summary[s.name]["reach_in_plane_t"] = [min(r) * 1e-3, max(r) * 1e-3]
    ax.set_title("largest |B| in the swimming plane (mT)", fontsize=9)
    ax.legend(fontsize=8, loc="lower left")
    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    rng = np.random.default_rng(0)
    d = rng.normal(size=(300, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    for k, s in enumerate(coils):
        r = np.array([s.reachable_magnitude(u) for u in d]) * 1e3
        p = d * r[:, None]
        ax3.scatter(p[:, 0], p[:, 1], p[:, 2], s=3, color=f"C{k}", label=s.name)
        summary[s.name]["reach_any_direction_t"] = [float(r.min()) * 1e-3, float(r.max()) * 1e-3]
    ax3.set(xlabel="Bx (mT)", ylabel="By (mT)", zlabel="Bz (mT)")
    ax3.set_title("reachable field at the centre, |I| <= I_max", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "reachable.png", dpi=120)
    plt.close(fig)
    return summary


def main(argv=None) -> int:
    """mml-coils [--coils helmholtz,emns8|FILE] [--out coils/]: the coil sets'
    field at the centre, the currents for the paper's field, their frequency
    response and reach (plots and summary.json)."""
    import argparse
    import sys
    ap = argparse.ArgumentParser(prog="mml-coils", description=main.__doc__.splitlines()[0])
    ap.add_argument("--coils", default="helmholtz,emns8",
                    help="comma list of presets or coil-set JSON files")
    ap.add_argument("--out", default="coils")
    ap.add_argument("--write-preset", metavar="NAME",
                    help="print a preset as a coil-set file (a template) and exit")
    a = ap.parse_args(argv)
    try:
        if a.write_preset:
            print(json.dumps(load_coilset(a.write_preset).to_dict(), indent=1))
            return 0
        sets = [load_coilset(c.strip()) for c in a.coils.split(",") if c.strip()]
        if not sets:
            raise ValueError("--coils: no coil set given")
        from mml_msgs_py.files import writable_dir
        writable_dir(a.out)
    except ValueError as exc:
        print(f"mml-coils: {exc}", file=sys.stderr)
        return 2
    out = Path(a.out)
    summary = plots(sets, out)
    for s in sets:
        r = s.currents_for([0.01, 0.01, 0.0])
        d = CoilDriver(s)
        for _ in range(200):
            d.apply([0.01, 0.01], 0.01)
        summary[s.name].update(currents_for_paper_field_a=r["currents_a"].tolist(),
                               power_for_paper_field_w=d.power_w,
                               coils=s.to_dict()["coils"], i_max_a=s.i_max_a, v_max_v=s.v_max_v)
        print(f"{s.name}: {len(s.coils)} coils, I_max {s.i_max_a:g} A, V_max {s.v_max_v:g} V; "
              f"(10, 10, 0) mT at the centre: currents "
              f"{np.array2string(r['currents_a'], precision=2)} A, {d.power_w:.1f} W; "
              f"in-plane reach {summary[s.name]['reach_in_plane_t'][0] * 1e3:.1f}-"
              f"{summary[s.name]['reach_in_plane_t'][1] * 1e3:.1f} mT")
        for f in ("at_8_hz", "at_50_hz"):
            x = summary[s.name][f]
            print(f"  {x['frequency_hz']:g} Hz: amplitude x{x['ratio']:.4f}, phase "
                  f"{math.degrees(x['phase_rad']):.2f} deg")
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(out / "summary.json")
    return 0


if __name__ == "__main__":
    import sys
    sys.exit(main())
