"""``mml-optimize`` (``ros2 run mml_sim optimize``): the fastest magneto-elastic
tail under stated constraints -- the paper's question (can multilayers propel
sperm-like swimmers?) answered over the whole design space instead of three
hand-picked designs.

    mml-optimize [--seed 1] [--budget 3000] [--out optimum/] [--objective speed]
                 [--free frequency,ratio,segments,length] [--profile-points 5] [--jobs 2]
                 [--report reproduce/report.md] [--waveform-budget 400]

The design space (every bound is a parameter of :class:`Space`, printed in
the output):

* the tail's Permalloy thickness along its length, a piecewise-linear
  profile through ``profile_points`` control points, each in [0, t_max]
  (t_max = Table 1's t = 100 nm, the thickest magnetic layer of the paper);
  it sets each segment's moment M_i = Ms t_i w (Table 1's M = Ms t w) and,
  with the coating, its bending stiffness;
* an aluminium coating of thickness c in [0, c_max] on both faces (the
  multilayer of the Discussion has c = 25 nm on a 50 nm core; c_max =
  50 nm), with (EJ)_eff = w/12 (E1 t^3 + 8 E2 ((t/2 + c)^3 - (t/2)^3)), the
  Discussion's formula, which is Table 1's E t^3 w / 12 at c = 0;
* up to ``max_uncoated`` uncoated joints (the central-joint design removes
  the coating over one segment length around a joint): where, and how many;
* the number of tail segments and the tail length (fixed at 10 x 10 um
  unless freed), the driving frequency (free by default) and the field ratio
  By/Bx (free with ``--free ratio``) under the coil limit |B| <= the paper's
  field, sqrt(Bx^2 + By^2) = 14.1 mT at the peak of eq. 11;
* the head as in Table 1.

Joint springs follow the central-joint preset's mapping: joint j stands for
one segment length of tail centred on it, and the half-segments on either
side add compliances, kappa_j = 1 / ((l/2) / EJ_{j-1} + (l/2) / EJ_j) (the
head joint takes the first tail segment's EJ, as eq. 2 does).  With a
uniform profile this reproduces the three paper designs exactly (tested).

Constraints, as penalties on the objective (each stated in result.json):

* every segment at least ``min_thickness`` thick in total (t + 2c >= 50 nm:
  a free-standing film thinner than the multilayer's core is not handled in
  fabrication), and the bare film of an uncoated joint too;
* the largest joint angle over the steady cycle <= ``max_joint_rad``
  (0.5 rad): the chain of rigid 10 um links stands for a continuous
  elastic tail, and at 0.5 rad per joint the chord of a constant-curvature
  arc is 1.0 % shorter than the arc (sin(x/2) / (x/2)); beyond that the
  discrete model, and the small-deflection RFT drag, lose their footing;
* the slowest relaxation (the body's alignment with the mean field, 26.7 ms
  for Table 1) <= ``max_relaxation_s`` (0.2 s): slower swimmers lag a
  steering field by more than 0.1 rad at the controller's 0.5 rad/s.

The objective is one steady speed (or displacement per cycle) at one
frequency: the swimmer from the straight start, 10 slowest relaxation times
of transient (:func:`periods_for`), then 4 or 5 steady periods, measured at the
head's free end as docs/science.md defines it.  The global stage is scipy's
``differential_evolution`` (seeded, ``workers`` = the cores, deferred
updating, so the result depends on the seed only), then Powell's method
polishes the continuous variables with the discrete ones fixed (gradients
by finite differences do not pay here: the adaptive integrator makes the
objective piecewise smooth at the 1e-6 level).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from mml_msgs_py.files import check_range, writable_dir, writable_file

from ..fields import Oscillating, Waveform
from ..model import ChainModel, SwimmerParams
from ..model.analysis import default_periods, relaxation_time, run_periods
from ..model.params import E2_AL, TABLE1, central_joint, multilayer, table1
from .report import insert_section

B_LIMIT_T = math.hypot(TABLE1.Bx, TABLE1.By)      # the paper's field at its peak: 14.1 mT
RATIO_PAPER = math.atan2(TABLE1.By, TABLE1.Bx)    # By/Bx = 1: 45 degrees
# a steady (periodic) state: the body turns less than this per period
MAX_TURN_PER_PERIOD = 1e-3
# the waveform study: the field never points backwards
MAX_SWING_RAD = math.pi / 2


# ----------------------------------------------------------------- the space
@dataclass(frozen=True)
class Space:
    """The design variables, their bounds and the constraints."""
    profile_points: int = 5
    t_max_m: float = 100e-9            # Permalloy thickness: 0 .. Table 1's t
    coat_max_m: float = 50e-9          # Al coating on each face: 0 .. 50 nm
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

    def __post_init__(self):
        if self.objective not in ("speed", "displacement"):
            raise ValueError(f"objective: speed or displacement, got {self.objective!r}")
        if not (isinstance(self.profile_points, int) and 1 <= self.profile_points <= 20):
            raise ValueError("profile_points: an integer 1..20")
        for name in ("n_segments", "tail_length_m", "frequency_hz", "ratio_rad"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
                raise ValueError(f"{name}: need 0 < lo <= hi, got {(lo, hi)!r}")
        if self.ratio_rad[1] >= math.pi / 2:
            raise ValueError("ratio_rad: must stay below pi/2 (Bx > 0)")

    # the decision vector: the profile (K values in [0, 1] of t_max), then
    # the coating (fraction of coat_max), the uncoated joints (a count and
    # max_uncoated positions in [0, 1] along the tail) and the freed ones
    # among n_segments, tail length, log frequency, field angle; a variable
    # whose range is empty is left out
    def slots(self) -> list[tuple[str, float, float, bool]]:
        """(name, low, high, integer) of each entry of the decision vector."""
        out = [(f"t{k}", 0.0, 1.0, False) for k in range(self.profile_points)]
        if self.coat_max_m > 0:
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


def decode(x, space: Space) -> Design:
    v = dict(zip(space.labels(), np.asarray(x, dtype=float)))
    K = space.profile_points
    prof = np.clip([v[f"t{k}"] for k in range(K)], 0.0, 1.0) * space.t_max_m
    coat = float(np.clip(v.get("coat", 0.0), 0.0, 1.0)) * space.coat_max_m
    n_unc = int(round(v.get("n_uncoated", 0)))
    pos = [v[f"uncoated{k}"] for k in range(space.max_uncoated)]
    n = int(round(v.get("n_segments", space.n_segments[0])))
    L = v.get("tail_length_m", space.tail_length_m[0])
    f = math.exp(v["log_frequency_hz"]) if "log_frequency_hz" in v else space.frequency_hz[0]
    ratio = v.get("ratio_rad", space.ratio_rad[0])
    t = segment_profile(prof, n)
    unc = sorted({int(min(n - 1, max(1, round(1 + p * (n - 2))))) for p in pos[:n_unc]}) \
        if n > 1 else []
    total = t + 2 * coat
    need = space.min_thickness_m
    viol = float(np.sum(np.maximum(0.0, need - total)) / need)
    for j in unc:                                 # the bare film at an uncoated joint
        viol += float(max(0.0, need - t[j - 1]) + max(0.0, need - t[j])) / need
    p = build_layers(np.maximum(t, 0.0), coat, unc, L, name="optimum",
                     notes="mml-optimize: Permalloy profile + Al coating, see result.json")
    return Design(p, f, space.b_limit_t * math.cos(ratio), space.b_limit_t * math.sin(ratio),
                  t, coat, unc, viol)


# ---------------------------------------------------------------- evaluation
def relaxation_s(model: ChainModel, bx_t: float) -> float:
    """The slowest relaxation time (s): :func:`.model.analysis.relaxation_time`."""
    return relaxation_time(model, bx_t)


def periods_for(tau_s: float, frequency_hz: float) -> tuple[int, int]:
    """(total, steady) periods: the core's rule (:func:`default_periods`,
    10 relaxation times of transient), the same mml-sweep uses."""
    return default_periods(frequency_hz, tau_s)


def evaluate(params: SwimmerParams, frequency_hz: float, bx_t: float = TABLE1.Bx,
             by_t: float = TABLE1.By, rtol: float = 1e-5, wave: Waveform | None = None,
             max_relaxation_s: float = math.inf) -> dict:
    """Steady speed, displacement per cycle, largest joint angle and the
    relaxation time of one design at one frequency (eq. 11, or ``wave``)."""
    t0 = time.perf_counter()
    model = ChainModel(params)
    tau = relaxation_s(model, bx_t if wave is None else float(np.hypot(*wave(0.0))))
    out = {"frequency_hz": float(frequency_hz), "relaxation_s": tau}
    if not math.isfinite(tau) or tau > max_relaxation_s:
        out.update(speed_m_s=0.0, steady_m=0.0, max_joint_rad=0.0, periods=[0, 0],
                   wall_s=time.perf_counter() - t0, evaluated=False)
        return out
    wave = Oscillating(bx_t, by_t, frequency_hz) if wave is None else wave
    total, steady = periods_for(tau, frequency_hz)
    spp = 16
    sol = run_periods(model, wave, total, spp, rtol=rtol, atol=rtol * 1e-2)
    y = sol.y[::spp]
    k0 = total - steady
    d = (y[-1, 0] - y[k0, 0]) / steady
    dy = (y[-1, 1] - y[k0, 1]) / steady
    # a periodic state does not turn: the head's angle per steady period
    turn = float(y[-1, 2] - y[k0, 2]) / steady
    th = model.segment_angles(sol.y[k0 * spp:])
    joint = float(np.abs(np.diff(th, axis=1)).max()) if th.shape[1] > 1 else 0.0
    out.update(speed_m_s=float(abs(d) * frequency_hz), steady_m=float(d), steady_y_m=float(dy),
               drift_m=float(math.hypot(d, dy)), turn_per_period_rad=turn,
               max_joint_rad=joint, periods=[total, steady], wall_s=time.perf_counter() - t0,
               evaluated=True)
    return out


def objective(x, space: Space, rtol: float = 1e-5) -> float:
    """What differential evolution minimises: minus the speed (um/s) or the
    displacement per cycle (um), plus penalties for broken constraints."""
    d = decode(x, space)
    pen = 100.0 * d.violation
    r = evaluate(d.params, d.frequency_hz, d.bx_t, d.by_t, rtol,
                 max_relaxation_s=space.max_relaxation_s)
    if not r["evaluated"]:
        return 50.0 + pen + min(50.0, r["relaxation_s"])
    val = r["speed_m_s"] * 1e6 if space.objective == "speed" else abs(r["steady_m"]) * 1e6
    pen += 100.0 * max(0.0, r["max_joint_rad"] - space.max_joint_rad)
    pen += 100.0 * max(0.0, abs(r["turn_per_period_rad"]) - MAX_TURN_PER_PERIOD)
    return -val + pen


# ------------------------------------------------------------ paper designs
def paper_designs() -> dict:
    """The paper's three designs with the field of eq. 11 (Bx = By = 10 mT)."""
    return {"table1": table1(), "multilayer": multilayer(), "central_joint": central_joint()}


def best_frequency(params: SwimmerParams, bx_t: float, by_t: float, lo: float, hi: float,
                   objective_name: str = "speed", n_scan: int = 13, rtol: float = 1e-5) -> dict:
    """A design's best frequency in [lo, hi]: a log scan, then a bounded
    Brent refinement around the best scan point."""
    from scipy.optimize import minimize_scalar

    def val(r):
        return r["speed_m_s"] if objective_name == "speed" else abs(r["steady_m"])
    fs = np.geomspace(lo, hi, n_scan)
    rows = [evaluate(params, f, bx_t, by_t, rtol) for f in fs]
    k = int(np.argmax([val(r) for r in rows]))
    a, b = math.log(fs[max(0, k - 1)]), math.log(fs[min(n_scan - 1, k + 1)])
    res = minimize_scalar(lambda u: -val(evaluate(params, math.exp(u), bx_t, by_t, rtol)),
                          bounds=(a, b), method="bounded", options={"xatol": 1e-3})
    best = evaluate(params, math.exp(res.x), bx_t, by_t, rtol)
    if val(rows[k]) > val(best):
        best = rows[k]
    return {"best": best, "scan": rows}


# ---------------------------------------------------------------- the search
@dataclass
class Progress:
    """Best objective per generation (the convergence plot) and a bar."""
    total: int
    out: object = sys.stderr
    history: list = field(default_factory=list)
    t0: float = field(default_factory=time.perf_counter)

    def __call__(self, xk, convergence=None, f_best=None):
        g = len(self.history) + 1
        self.history.append(float(f_best) if f_best is not None else math.nan)
        frac = min(1.0, g / max(1, self.total))
        bar = "#" * int(30 * frac)
        print(f"\r[{bar:<30s}] generation {g}/{self.total}  best {-self.history[-1]:.3f}  "
              f"{time.perf_counter() - self.t0:.0f} s", end="", file=self.out, flush=True)
        return False


def _obj_vec(x, space, rtol):
    return objective(x, space, rtol)


def optimise(space: Space, seed: int = 1, budget: int = 3000, jobs: int | None = None,
             rtol: float = 1e-5, log=sys.stderr) -> dict:
    """Differential evolution (85 % of the budget), then Powell on the
    continuous variables (the rest).  Returns x, value, history, counts."""
    from scipy.optimize import differential_evolution, minimize
    bounds, integ = space.bounds()
    ndim = len(bounds)
    popsize = max(5, min(15, budget // (ndim * 20)))
    pop = popsize * ndim
    de_budget = int(0.85 * budget)
    maxiter = max(1, de_budget // pop - 1)
    jobs = jobs or os.cpu_count() or 1
    prog = Progress(maxiter + 1, log)
    best_per_gen: list = []

    def cb(intermediate_result):
        best_per_gen.append(float(intermediate_result.fun))
        prog(intermediate_result.x, None, intermediate_result.fun)

    t0 = time.perf_counter()
    de = differential_evolution(_obj_vec, bounds, args=(space, rtol), seed=seed,
                                maxiter=maxiter, popsize=popsize, tol=0.0, atol=0.0,
                                integrality=integ, polish=False, init="latinhypercube",
                                updating="deferred", workers=jobs if jobs > 1 else 1,
                                callback=cb)
    print(file=log)
    de_nfev = int(de.nfev)
    x = np.array(de.x, dtype=float)
    f_de = float(de.fun)
    # polish: the continuous variables, the discrete ones held
    mask = space.continuous()
    lo = np.array([b[0] for b in bounds], dtype=float)[mask]
    hi = np.array([b[1] for b in bounds], dtype=float)[mask]
    polish_budget = max(0, budget - de_nfev)
    n_polish = 0
    f_best = f_de
    if polish_budget > 2 * mask.sum():
        def sub(z):
            nonlocal n_polish
            n_polish += 1
            xx = x.copy()
            xx[mask] = np.clip(z, lo, hi)
            return objective(xx, space, rtol)
        res = minimize(sub, x[mask], method="Powell", bounds=list(zip(lo, hi)),
                       options={"maxfev": polish_budget, "xtol": 1e-4, "ftol": 1e-6})
        if res.fun < f_best:
            x[mask] = np.clip(res.x, lo, hi)
            f_best = float(res.fun)
    return {"x": x, "fun": f_best, "fun_de": f_de, "history": best_per_gen,
            "nfev_de": de_nfev, "nfev_polish": n_polish, "wall_s": time.perf_counter() - t0,
            "generations": len(best_per_gen), "popsize": popsize}


def sensitivity(x, space: Space, rtol: float = 1e-5, rel: float = 0.10) -> list[dict]:
    """Speed at +-10 % of each physical quantity of the optimum (each
    profile point's thickness, the coating, and the freed frequency, field
    angle and length), as a fabrication error would make it: computed also
    where it leaves the design's bounds (flagged ``*_outside``)."""
    d0 = decode(x, space)
    base = evaluate(d0.params, d0.frequency_hz, d0.bx_t, d0.by_t, rtol)["speed_m_s"]
    names = {"coat": "Al coating", "log_frequency_hz": "frequency",
             "ratio_rad": "field angle atan(By/Bx)", "tail_length_m": "tail length"}
    out = []
    for i, (name, lo, hi, integer) in enumerate(space.slots()):
        if integer or name.startswith("uncoated"):
            continue
        label = names.get(name, f"Permalloy t at profile point {name[1:]}")
        row = {"variable": label}
        for sgn, key in ((-1, "minus_10pct"), (1, "plus_10pct")):
            xx = np.array(x, dtype=float)
            if name == "log_frequency_hz":
                xx[i] += math.log(1 + sgn * rel)
            else:
                xx[i] *= 1 + sgn * rel
            over = (name.startswith("t") and name[1:].isdigit() or name == "coat") and xx[i] > 1.0
            if over:                                # decode clips at the bound: scale instead
                xx[i] = 1.0
            d = decode(xx, space)
            if over:
                k = int(name[1:]) if name != "coat" else None
                scale = 1 + sgn * rel
                if k is None:
                    p = build_layers(d.thickness_m, x[i] * space.coat_max_m * scale, d.uncoated,
                                     float(d.params.lengths[1:].sum()))
                else:
                    prof = np.array([x[j] for j in range(space.profile_points)]) * space.t_max_m
                    prof[k] *= scale
                    p = build_layers(segment_profile(prof, d.thickness_m.size), d.coat_m,
                                     d.uncoated, float(d.params.lengths[1:].sum()))
                d = replace(d, params=p)
            row[key + "_outside"] = bool(over or d.violation > 1e-3)
            r = evaluate(d.params, d.frequency_hz, d.bx_t, d.by_t, rtol)
            row[key] = (r["speed_m_s"] - base) / base if base else math.nan
        out.append(row)
    return out


# ------------------------------------------------------------- the waveform
class DirectionWaveform(Waveform):
    """A field of constant magnitude |B| = b whose direction swings about x
    as a Fourier series: phi(t) = sum_k a_k sin(k w t) + b_k cos(k w t) -
    sum_k b_k (so phi(0) = 0, the straight start's alignment).  Eq. 11 at By/Bx = 1 swings |phi| to 45
    degrees with |B| from 10 to 14.1 mT; this uses the whole limit always."""

    def __init__(self, b_t: float, frequency_hz: float, sin_coeffs, cos_coeffs=()):
        self.b = float(b_t)
        self.f = float(frequency_hz)
        self.omega = 2 * math.pi * self.f
        self.a = np.asarray(sin_coeffs, dtype=float)
        self.c = np.asarray(cos_coeffs, dtype=float) if len(cos_coeffs) else np.zeros_like(self.a)
        self.k = np.arange(1, self.a.size + 1)

    @property
    def period(self) -> float:
        return 1.0 / self.f

    def max_swing(self, samples: int = 256) -> float:
        """max |phi| over a period (rad)."""
        return max(abs(self._phi(t)) for t in np.arange(samples) / (samples * self.f))

    def _phi(self, t):
        ph = self.k * self.omega * t
        return float(self.a @ np.sin(ph) + self.c @ np.cos(ph) - self.c.sum())

    def value(self, t):
        p = self._phi(t)
        return np.array([self.b * math.cos(p), self.b * math.sin(p)])

    def rate(self, t):
        ph = self.k * self.omega * t
        dp = float((self.a * self.k * self.omega) @ np.cos(ph)
                   - (self.c * self.k * self.omega) @ np.sin(ph))
        p = self._phi(t)
        return np.array([-self.b * math.sin(p) * dp, self.b * math.cos(p) * dp])


def _feasible_wave(z, f: float, b: float) -> "DirectionWaveform":
    """The waveform of coefficients ``z`` (sines, then cosines), scaled down
    as a whole where it would swing past MAX_SWING_RAD (so every candidate
    keeps the field from pointing backwards)."""
    n = len(z) // 2
    w = DirectionWaveform(b, f, z[:n], z[n:])
    m = w.max_swing()
    if m > MAX_SWING_RAD:
        k = MAX_SWING_RAD / m * (1 - 1e-9)
        w = DirectionWaveform(b, f, np.asarray(z[:n]) * k, np.asarray(z[n:]) * k)
    return w


def _wave_obj(z, params, f, b, rtol):
    """Minus the drift speed (um/s, its magnitude: an asymmetric swing may
    swim at an angle to x), penalised when the swimmer does not settle into
    a periodic state."""
    w = _feasible_wave(z, f, b)
    r = evaluate(params, f, rtol=rtol, wave=w)
    if not r["evaluated"]:
        return 50.0
    pen = 100.0 * max(0.0, abs(r["turn_per_period_rad"]) - MAX_TURN_PER_PERIOD)
    return -r["drift_m"] * f * 1e6 + pen


def optimise_waveform(params: SwimmerParams, frequency_hz: float, harmonics: int = 3,
                      budget: int = 400, seed: int = 1, jobs: int | None = None,
                      b_t: float = B_LIMIT_T, rtol: float = 1e-5) -> dict:
    """The best direction history (``harmonics`` sine and cosine
    coefficients, |phi(t)| <= MAX_SWING_RAD by scaling, see _feasible_wave)
    at |B| = b_t, against eq. 11 at the same peak |B| (Bx = By = b_t / sqrt 2)."""
    from scipy.optimize import differential_evolution
    nd = 2 * harmonics
    popsize = max(5, min(15, budget // (nd * 10)))
    maxiter = max(1, budget // (popsize * nd) - 1)
    jobs = jobs or os.cpu_count() or 1
    de = differential_evolution(_wave_obj, [(-math.pi / 2, math.pi / 2)] * nd,
                                args=(params, frequency_hz, b_t, rtol), seed=seed,
                                maxiter=maxiter, popsize=popsize, tol=0.0, polish=False,
                                init="latinhypercube", updating="deferred",
                                workers=jobs if jobs > 1 else 1)
    w = _feasible_wave(de.x, frequency_hz, b_t)
    best = evaluate(params, frequency_hz, rtol=rtol, wave=w)
    eq11 = evaluate(params, frequency_hz, b_t / math.sqrt(2), b_t / math.sqrt(2), rtol)
    speed = best["drift_m"] * frequency_hz
    return {"frequency_hz": frequency_hz, "b_t": b_t, "harmonics": harmonics,
            "sin_coeffs_rad": [float(v) for v in w.a],
            "cos_coeffs_rad": [float(v) for v in w.c],
            "max_swing_rad": w.max_swing(), "feasible": bool(w.max_swing() <= MAX_SWING_RAD),
            "turn_per_period_rad": best["turn_per_period_rad"],
            "direction_rad": math.atan2(best["steady_y_m"], best["steady_m"]),
            "speed_m_s": speed, "steady_m": best["drift_m"],
            "max_joint_rad": best["max_joint_rad"],
            "eq11_speed_m_s": eq11["speed_m_s"], "eq11_steady_m": eq11["steady_m"],
            "gain": speed / eq11["speed_m_s"] if eq11["speed_m_s"] else math.nan,
            "nfev": int(de.nfev)}


# ----------------------------------------------------------------- checking
def reevaluate_with_sweep(best_json: Path, frequency_hz: float, bx_t: float, by_t: float,
                          periods: tuple[int, int], rtol: float = 1e-7) -> dict:
    """The optimum's speed from its JSON by ``mml-sweep`` in a separate
    process (the same periods), as the honesty check asks."""
    cmd = [sys.executable, "-m", "mml_sim.studies.sweep", "--params", str(best_json), "--freqs",
           repr(float(frequency_hz)), "--bx", repr(float(bx_t)), "--by", repr(float(by_t)),
           "--periods", str(periods[0]), "--steady", str(periods[1]), "--rtol", repr(rtol),
           "--jobs", "1", "--json"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if r.returncode != 0:
        raise RuntimeError(f"mml-sweep failed ({r.returncode}): {r.stderr.strip()}")
    row = json.loads(r.stdout)["results"][0]
    return {"command": " ".join(["mml-sweep"] + cmd[3:]), "speed_m_s": abs(row["speed_m_s"]),
            "steady_m": row["steady_m"]}


# ------------------------------------------------------------------ outputs
def _plots(out: Path, result: dict, curves: dict) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    files = []

    def save(fig, name: str) -> str:
        fig.tight_layout()
        fig.savefig(out / name, dpi=120)
        plt.close(fig)
        return name

    opt = result["optimum"]["design"]
    t = np.array(opt["permalloy_thickness_m"]) * 1e9
    n = t.size
    L = opt["tail_length_m"] * 1e6
    s = (np.arange(n) + 0.5) * L / n
    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    ax.step(np.r_[0, s + L / n / 2], np.r_[t[0], t], where="pre", color="C0",
            label="Permalloy (optimum)")
    ax.axhline(100, color="C1", ls="--", lw=1, label="Table 1: 100 nm Permalloy")
    ax.axhline(50, color="C2", ls=":", lw=1, label="multilayer core: 50 nm")
    c = opt["al_coating_m"] * 1e9
    if c > 0:
        ax.fill_between(np.r_[0, s + L / n / 2], 0, 2 * c, step="pre", color="0.85",
                        label=f"Al coating, 2 x {c:.0f} nm", zorder=0)
    for j in opt["uncoated_joints"]:
        ax.axvline(j * L / n, color="C3", lw=1)
    ax.set(xlabel="arc length along the tail (um)", ylabel="thickness (nm)",
           title="the optimum's layers (red: uncoated joints)", ylim=(0, 110))
    ax.legend(fontsize=7, loc="lower left")
    files.append(save(fig, "thickness_profile.png"))
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for i, (label, rows) in enumerate(curves.items()):
        f = [r["frequency_hz"] for r in rows]
        v = [r["speed_m_s"] * 1e6 for r in rows]
        ax.plot(f, v, "o-", ms=3, color=f"C{i}", label=label)
    ax.set(xscale="log", xlabel="frequency (Hz)", ylabel="steady speed (um/s)",
           title="speed against frequency (eq. 11 at the optimum's field)")
    ax.legend(fontsize=8)
    files.append(save(fig, "speed_vs_frequency.png"))
    h = -np.array(result["search"]["history"])
    fig, ax = plt.subplots(figsize=(6.5, 3.4))
    ax.plot(np.arange(1, h.size + 1), h, "-", color="C0", label="differential evolution")
    ax.axhline(result["optimum"]["value"], color="C3", ls="--", lw=1, label="after polish")
    best_paper = max(r["value"] for r in result["paper"].values())
    ax.axhline(best_paper, color="k", ls=":", lw=1, label="best paper design")
    ax.set(xlabel="generation", ylabel=f"best {result['space']['objective']}",
           title="convergence")
    ax.legend(fontsize=8)
    files.append(save(fig, "convergence.png"))
    return files


def _unit(space: Space) -> tuple[str, float, str]:
    return ("speed_m_s", 1e6, "um/s") if space.objective == "speed" else ("steady_m", 1e6, "um")


def table_md(result: dict) -> str:
    rows = ["| design | speed (um/s) | displacement per cycle (um) | best frequency (Hz) | "
            "largest joint angle (rad) | gain |", "|---|---|---|---|---|---|"]
    ref = max(r["value"] for r in result["paper"].values())
    for name, r in list(result["paper"].items()) + [("optimum", result["optimum"])]:
        rows.append(f"| {name} | {r['speed_m_s'] * 1e6:.2f} | {abs(r['steady_m']) * 1e6:.3f} | "
                    f"{r['frequency_hz']:.2f} | {r['max_joint_rad']:.3f} | "
                    f"x{r['value'] / ref:.2f} |")
    return "\n".join(rows)


FREE_NAMES = {"frequency_hz": "the driving frequency", "ratio_rad": "the field ratio By/Bx",
              "n_segments": "the number of segments", "tail_length_m": "the tail length"}
BEGIN = "<!-- mml-optimize: begin (generated; do not edit) -->"
END = "<!-- mml-optimize: end -->"


def report_section(result: dict, rel: str) -> str:
    """The report's section, from the computed values only."""
    sp = result["space"]
    opt = result["optimum"]
    d = opt["design"]
    bestp = max(result["paper"].items(), key=lambda kv: kv[1]["value"])
    gain = opt["value"] / bestp[1]["value"]
    t = np.array(d["permalloy_thickness_m"]) * 1e9
    wf = result.get("waveform")
    lines = [BEGIN, "", "## Can multilayers propel sperm-like swimmers? The optimum", "",
             f"`mml-optimize --seed {result['seed']} --budget {result['budget']}` searched "
             f"{result['search']['nfev_de'] + result['search']['nfev_polish']} designs in "
             f"{result['search']['wall_s'] / 60:.1f} min on {result['jobs']} cores "
             f"(one evaluation of Table 1's tail: {result['evaluation_s']['median'] * 1e3:.0f} "
             f"ms; over the search, {result['evaluation_s']['search_mean'] * 1e3:.0f} ms of a "
             f"core on average).  Variables: the Permalloy "
             f"thickness along the tail ({sp['profile_points']} control points, 0 to "
             f"{sp['t_max_m'] * 1e9:.0f} nm), an Al coating on both faces (0 to "
             f"{sp['coat_max_m'] * 1e9:.0f} nm), up to {sp['max_uncoated']} uncoated joints"
             + "".join(f", {FREE_NAMES[n]}" for n in result["free"]) +
             f".  Constraints: the head of Table 1, |B| <= {sp['b_limit_t'] * 1e3:.1f} mT (the "
             f"paper's field at its peak), every segment at least "
             f"{sp['min_thickness_m'] * 1e9:.0f} nm thick, joint angles <= "
             f"{sp['max_joint_rad']} rad over the cycle, the slowest relaxation <= "
             f"{sp['max_relaxation_s']} s.", "",
             table_md(result), "",
             f"The optimum is **{gain:.2f}x** the best of the paper's designs under the same "
             f"constraints and field ({bestp[0]}, {bestp[1]['speed_m_s'] * 1e6:.2f} um/s at "
             f"{bestp[1]['frequency_hz']:.1f} Hz): {opt['speed_m_s'] * 1e6:.2f} um/s at "
             f"{opt['frequency_hz']:.1f} Hz with "
             f"{'By/Bx = %.2f' % (d['by_t'] / d['bx_t'])}.  Its tail: "
             f"{d['n_tail_segments']} segments over {d['tail_length_m'] * 1e6:.0f} um, Permalloy "
             f"from {t.min():.0f} to {t.max():.0f} nm (head end {t[0]:.0f} nm, free end "
             f"{t[-1]:.0f} nm), Al coating {d['al_coating_m'] * 1e9:.1f} nm, uncoated joints "
             f"{d['uncoated_joints'] or 'none'}; largest joint angle "
             f"{opt['max_joint_rad']:.3f} rad.  Re-evaluated from `best.json` by `mml-sweep` in "
             f"a separate process (rtol 1e-7): {result['reevaluated']['speed_m_s'] * 1e6:.3f} "
             f"um/s, {100 * result['reevaluated']['relative_difference']:+.3f} % from the "
             "optimiser's value.", "",
             f"![thickness profile]({rel}/thickness_profile.png)", "",
             f"![speed against frequency]({rel}/speed_vs_frequency.png)", "",
             f"![convergence]({rel}/convergence.png)", "",
             "Sensitivity: the speed when each quantity of the optimum is 10 % off, as a "
             "fabrication error would make it (°: outside the design's bounds -- thinner "
             "than the handling minimum or thicker than t_max -- computed all the same):", "",
             "| quantity | -10 % | +10 % |", "|---|---|---|"]
    for r in result["sensitivity"]:
        def fmt(key):
            return f"{100 * r[key]:+.1f} %" + (" °" if r.get(key + "_outside") else "")
        lines.append(f"| {r['variable']} | {fmt('minus_10pct')} | {fmt('plus_10pct')} |")
    if wf:
        lines += ["", f"Beyond eq. 11: for the optimum at {wf['frequency_hz']:.1f} Hz, a field of "
                  f"constant magnitude {wf['b_t'] * 1e3:.1f} mT whose direction swings as "
                  f"{wf['harmonics']} harmonics (optimised, {wf['nfev']} evaluations) gives "
                  f"{wf['speed_m_s'] * 1e6:.2f} um/s against {wf['eq11_speed_m_s'] * 1e6:.2f} "
                  f"um/s for eq. 11 at the same peak |B| (x{wf['gain']:.2f}), swimming "
                  f"{math.degrees(wf['direction_rad']):.1f} deg from x; the swing stays within "
                  f"{math.degrees(wf['max_swing_rad']):.0f} deg (bound 90), the largest joint "
                  f"angle {wf['max_joint_rad']:.3f} rad.  Coefficients (rad): sin "
                  f"{[round(v, 3) for v in wf['sin_coeffs_rad']]}, cos "
                  f"{[round(v, 3) for v in wf['cos_coeffs_rad']]}."]
    lines += ["", END]
    return "\n".join(lines)


def run(space: Space, out: Path, seed: int = 1, budget: int = 3000, jobs: int | None = None,
        rtol: float = 1e-5, waveform_budget: int = 400, report: Path | None = None,
        log=sys.stderr) -> dict:
    """The whole study: search, paper designs, check, sensitivity, plots."""
    out.mkdir(parents=True, exist_ok=True)
    jobs = jobs or os.cpu_count() or 1
    t_all = time.perf_counter()
    # the cost of one evaluation, measured on Table 1's tail in the space
    x_t1 = _vector_of(space, np.ones(space.profile_points), 0.0)
    ev = []
    for _ in range(5):
        t0 = time.perf_counter()
        objective(x_t1, space, rtol)
        ev.append(time.perf_counter() - t0)
    search = optimise(space, seed, budget, jobs, rtol, log)
    d = decode(search["x"], space)
    key, scale, unit = _unit(space)
    opt = evaluate(d.params, d.frequency_hz, d.bx_t, d.by_t, rtol)
    opt["value"] = abs(opt[key]) * scale
    opt["design"] = d.describe()
    # the paper's designs at their own best frequency, the optimum's field
    flo, fhi = space.frequency_hz if space.frequency_hz[1] > space.frequency_hz[0] else \
        (0.5 * space.frequency_hz[0], 2 * space.frequency_hz[0])
    paper, curves = {}, {}
    for name, p in paper_designs().items():
        if space.frequency_hz[1] > space.frequency_hz[0]:
            bf = best_frequency(p, d.bx_t, d.by_t, flo, fhi, space.objective, rtol=rtol)
            r, curves[name] = bf["best"], bf["scan"]
        else:
            r = evaluate(p, space.frequency_hz[0], d.bx_t, d.by_t, rtol)
            curves[name] = [evaluate(p, f, d.bx_t, d.by_t, rtol)
                            for f in np.geomspace(flo, fhi, 13)]
        r["value"] = abs(r[key]) * scale
        paper[name] = r
    curves["optimum"] = [evaluate(d.params, f, d.bx_t, d.by_t, rtol)
                         for f in np.geomspace(flo, fhi, 13)]
    best_json = out / "best.json"
    best_json.write_text(json.dumps(d.params.to_dict(), indent=1))
    chk = reevaluate_with_sweep(best_json, d.frequency_hz, d.bx_t, d.by_t, tuple(opt["periods"]))
    chk["relative_difference"] = (chk["speed_m_s"] - opt["speed_m_s"]) / opt["speed_m_s"]
    sens = sensitivity(search["x"], space, rtol)
    n_search = search["nfev_de"] + search["nfev_polish"]
    wf = optimise_waveform(d.params, d.frequency_hz, budget=waveform_budget, seed=seed,
                           jobs=jobs, rtol=rtol) if waveform_budget > 0 else None
    sp = asdict(space)
    result = {"seed": seed, "budget": budget, "jobs": jobs, "rtol": rtol,
              "space": sp, "free": space.free(), "labels": space.labels(),
              "x": [float(v) for v in search["x"]],
              "evaluation_s": {"median": float(np.median(ev)), "max": float(np.max(ev)),
                               "search_mean": search["wall_s"] * jobs / max(1, n_search)},
              "search": {k: v for k, v in search.items() if k != "x"},
              "optimum": opt, "paper": paper, "reevaluated": chk, "sensitivity": sens,
              "waveform": wf, "wall_s": time.perf_counter() - t_all,
              "units": "SI (m, s, T, rad); value: " + unit}
    result["search"]["history"] = [float(v) for v in search["history"]]
    result["files"] = _plots(out, result, curves)
    (out / "result.json").write_text(json.dumps(result, indent=1, default=_json_default))
    section = report_section(result, os.path.relpath(out, report.parent) if report else ".")
    (out / "report_section.md").write_text(section + "\n")
    if report is not None:
        insert_section(report, section, BEGIN, END)
    return result


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


def _vector_of(space: Space, profile01, coat01, n_unc: int = 0, pos=()) -> np.ndarray:
    """The decision vector of a design given by its profile and coating (the
    free variables at the middle of their bounds)."""
    given = {f"t{k}": float(p) for k, p in enumerate(profile01)}
    given.update(coat=float(coat01), n_uncoated=float(n_unc))
    given.update({f"uncoated{k}": float(p) for k, p in enumerate(pos)})
    return np.array([given.get(n, 0.5 * (lo + hi)) for n, lo, hi, _ in space.slots()])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="mml-optimize", description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--budget", type=int, default=3000, help="objective evaluations")
    ap.add_argument("--out", default="optimum", help="folder for best.json, result.json, plots")
    ap.add_argument("--objective", choices=("speed", "displacement"), default="speed")
    ap.add_argument("--free", default="frequency",
                    help="comma list of frequency, ratio, segments, length (default: frequency)")
    ap.add_argument("--profile-points", type=int, default=5,
                    help="control points of the thickness profile (as many as tail segments: "
                         "one thickness per segment)")
    ap.add_argument("--frequency", type=float, default=8.0,
                    help="the driving frequency when it is not free (Hz)")
    ap.add_argument("--jobs", type=int, default=None, help="processes (default: all cores)")
    ap.add_argument("--rtol", type=float, default=1e-5)
    ap.add_argument("--waveform-budget", type=int, default=400,
                    help="evaluations for the waveform study (0: skip)")
    ap.add_argument("--report", default=None, help="a Markdown report to put the section in")
    a = ap.parse_args(argv)
    try:
        writable_dir(a.out)
        if a.report:
            writable_file(a.report)
        check_range("--rtol", a.rtol, 1e-12, 1e-2)
        if not 1 <= a.profile_points <= 50:
            raise ValueError(f"--profile-points: {a.profile_points} is outside [1, 50]")
        if a.jobs is not None and not 1 <= a.jobs <= 1024:
            raise ValueError(f"--jobs: {a.jobs} is outside [1, 1024]")
        if not 0 <= a.waveform_budget <= 10**6:
            raise ValueError(f"--waveform-budget: {a.waveform_budget} is outside [0, 1e6]")
        if not a.budget <= 10**7:
            raise ValueError(f"--budget: {a.budget} is more than 1e7 evaluations")
    except ValueError as exc:
        print(f"mml-optimize: {exc}", file=sys.stderr)
        return 2
    free = {s.strip() for s in a.free.split(",") if s.strip()}
    unknown = free - {"frequency", "ratio", "segments", "length"}
    if unknown:
        print(f"mml-optimize: --free: unknown {sorted(unknown)}", file=sys.stderr)
        return 2
    if a.budget < 50:
        print("mml-optimize: --budget: at least 50 evaluations", file=sys.stderr)
        return 2
    kw = {"objective": a.objective, "profile_points": a.profile_points}
    if "frequency" not in free:
        if not (0 < a.frequency <= 1000.0):
            print("mml-optimize: --frequency: must be in (0, 1000] Hz", file=sys.stderr)
            return 2
        kw["frequency_hz"] = (a.frequency, a.frequency)
    if "ratio" in free:
        kw["ratio_rad"] = (math.radians(10.0), math.radians(80.0))
    if "segments" in free:
        kw["n_segments"] = (5, 20)
    if "length" in free:
        kw["tail_length_m"] = (50e-6, 200e-6)
    try:
        space = Space(**kw)
        r = run(space, Path(a.out), a.seed, a.budget, a.jobs, a.rtol, a.waveform_budget,
                Path(a.report) if a.report else None)
    except (ValueError, RuntimeError) as exc:
        print(f"mml-optimize: {exc}", file=sys.stderr)
        return 2
    print(table_md(r))
    bestp = max(r["paper"].values(), key=lambda v: v["value"])
    print(f"\ngain over the best paper design: x{r['optimum']['value'] / bestp['value']:.2f}; "
          f"mml-sweep re-evaluation: {100 * r['reevaluated']['relative_difference']:+.3f} %; "
          f"{r['wall_s'] / 60:.1f} min; {Path(a.out) / 'result.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
