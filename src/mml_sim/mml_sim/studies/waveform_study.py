"""Beyond eq. 11: a field of constant magnitude whose direction swings as
a few optimised harmonics (mml-optimize's waveform study)."""
from __future__ import annotations

import math

import numpy as np

from ..fields import Waveform
from ..model import SwimmerParams
from .design_space import B_LIMIT_T
from .steady import MAX_TURN_PER_PERIOD, evaluate

# the field never points backwards
MAX_SWING_RAD = math.pi / 2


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


def _wave_obj(z, params, f, b, rtol, hydro=None):
    """Minus the drift speed (um/s, its magnitude: an asymmetric swing may
    swim at an angle to x), penalised when the swimmer does not settle into
    a periodic state."""
    w = _feasible_wave(z, f, b)
    r = evaluate(params, f, rtol=rtol, wave=w, hydro=hydro)
    if not r["evaluated"]:
        return 50.0
    pen = 100.0 * max(0.0, abs(r["turn_per_period_rad"]) - MAX_TURN_PER_PERIOD)
    return -r["drift_m"] * f * 1e6 + pen


def wave_task(z, params: dict, f: float, b: float, rtol: float, hydro=None) -> float:
    """_wave_obj as a study evaluation (JSON inputs)."""
    return float(_wave_obj(np.array(z, dtype=float), SwimmerParams.from_dict(params), f, b, rtol,
                           hydro))


def wave_polish_task(z, params: dict, f: float, b: float, rtol: float, budget: int,
                     hydro=None) -> dict:
    """The bounded Powell polish of a direction history (one evaluation)."""
    from scipy.optimize import minimize
    nd = len(z)
    pol = minimize(_wave_obj, np.array(z, dtype=float),
                   args=(SwimmerParams.from_dict(params), f, b, rtol, hydro), method="Powell",
                   bounds=[(-math.pi / 2, math.pi / 2)] * nd,
                   options={"maxfev": budget, "xtol": 1e-3, "ftol": 1e-6})
    return {"x": [float(v) for v in pol.x], "fun": float(pol.fun), "nfev": int(pol.nfev)}


BASELINE_SWINGS_DEG = (45, 60, 75, 90)


def baselines(params: SwimmerParams, frequency_hz: float, harmonics: int = 3,
              b_t: float = B_LIMIT_T, rtol: float = 1e-5, hydro=None) -> list[dict]:
    """The plainest members of the space: a pure sinusoidal swing
    phi(t) = A sin(w t) for A in BASELINE_SWINGS_DEG, each as (coefficients,
    speed).  The search starts from the best of them and must match it."""
    out = []
    for deg in BASELINE_SWINGS_DEG:
        z = np.zeros(2 * harmonics)
        z[0] = math.radians(deg) * (1 - 1e-9)
        out.append({"swing_deg": deg, "z": z, "objective": _wave_obj(z, params, frequency_hz,
                                                                     b_t, rtol, hydro)})
        out[-1]["speed_m_s"] = -out[-1]["objective"] * 1e-6
    return out


def optimise_waveform(params: SwimmerParams, frequency_hz: float, harmonics: int = 3,
                      budget: int = 400, seed: int = 1, jobs: int | None = None,
                      b_t: float = B_LIMIT_T, rtol: float = 1e-5, study=None,
                      hydro: dict | None = None) -> dict:
    """The best direction history (``harmonics`` sine and cosine
    coefficients, |phi(t)| <= MAX_SWING_RAD by scaling, see _feasible_wave)
    at |B| = b_t, against eq. 11 at the same peak |B| (Bx = By = b_t / sqrt 2)
    and against the pure sinusoidal swings (:func:`baselines`): differential
    evolution seeded with the best swing, then a bounded Powell polish of
    its best (a fifth of the budget); the result is never below the best
    swing.  The search's evaluations run where ``study`` puts them
    (:class:`.runner.Study`; default a local pool of ``jobs``); ``hydro``:
    the medium (see :func:`.steady.evaluate`)."""
    from scipy.optimize import differential_evolution

    from .runner import given_or_new
    nd = 2 * harmonics
    hydro = dict(hydro or {})
    base = baselines(params, frequency_hz, harmonics, b_t, rtol, hydro)
    best_base = min(base, key=lambda r: r["objective"])
    search = max(nd * 5, budget - len(base) - budget // 5)
    popsize = max(5, min(15, search // (nd * 10)))
    maxiter = max(1, search // (popsize * nd) - 1)
    bounds = [(-math.pi / 2, math.pi / 2)] * nd
    args = (params, frequency_hz, b_t, rtol, hydro)
    pd = params.to_dict()
    common = {"params": pd, "f": float(frequency_hz), "b": float(b_t), "rtol": float(rtol),
              "hydro": hydro}
    with given_or_new(study, jobs=jobs) as st:
        workers = st.scipy_map("waveform.objective", wave_task,
                               lambda z: dict(common, z=[float(v) for v in z]), 1.0e4)
        de = differential_evolution(_wave_obj, bounds, args=args, seed=seed, x0=best_base["z"],
                                    maxiter=maxiter, popsize=popsize, tol=0.0, polish=False,
                                    init="latinhypercube", updating="deferred",
                                    workers=workers)
        x, fx, nfev = de.x, de.fun, int(de.nfev)
        polish_error = ""
        if budget // 5 > 0:
            rec = st.call("waveform.polish", wave_polish_task,
                          dict(common, z=[float(v) for v in x], budget=budget // 5))
            polish_error = "" if rec.ok else f"{rec.status}: {rec.error}"
            if rec.ok:
                nfev += rec.outputs["nfev"]
                if rec.outputs["fun"] < fx:
                    x, fx = np.array(rec.outputs["x"]), rec.outputs["fun"]
    if best_base["objective"] < fx:          # the search never reports less than a swing
        x, fx = best_base["z"], best_base["objective"]
    w = _feasible_wave(x, frequency_hz, b_t)
    best = evaluate(params, frequency_hz, rtol=rtol, wave=w, hydro=hydro)
    eq11 = evaluate(params, frequency_hz, b_t / math.sqrt(2), b_t / math.sqrt(2), rtol,
                    hydro=hydro)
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
            "baselines": [{"swing_deg": r["swing_deg"], "speed_m_s": r["speed_m_s"]}
                          for r in base],
            "nfev": nfev + len(base), "polish_error": polish_error}


# ----------------------------------------------------------------- checking
