"""Trajectory analysis: the quantities of docs/science.md and the paper.

Definitions (docs/science.md): the reference point is the head's free end x_1;
the steady displacement per cycle is (x_1(t0 + kT) - x_1(t0)) / k over whole
periods after the start-up transient; the first-cycle displacement is
x_1(T) - x_1(0) from the straight start; speed = steady displacement x f.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .chain import ChainModel
from .integrate import Solution, integrate
from .params import SwimmerParams

__all__ = ["run_periods", "CycleStats", "cycle_stats", "fourier_mode", "LinearModeFit",
           "fit_linear_mode", "loop_area", "theta_loop", "curl_closed_form",
           "curl_numerical", "two_link_g", "fit_circle",
           "heading_of_motion", "default_periods", "relaxation_time", "TRANSIENT_RELAXATIONS",
           "mean_field_along_axis"]


TRANSIENT_RELAXATIONS = 10      # the transient: this many slowest relaxation times


def relaxation_time(model: ChainModel, bx_t: float) -> float:
    """The slowest relaxation time (s): the smallest non-zero decay rate of
    the linearised swimmer lying straight along a constant field (Bx, 0).
    It is the body's alignment with the mean field -- 26.7 ms for Table 1,
    53.3 ms for the multilayer -- far slower than the elastic modes
    (< 2 ms), so it sets how long the start-up transient lasts."""
    J = model.jac(0.0, model.straight_state(), lambda t: np.array([bx_t, 0.0]))
    rates = np.sort(-np.linalg.eigvals(J).real)
    nz = rates[rates > 1e-9 * max(1.0, rates.max())]
    return float(1.0 / nz[0]) if nz.size else math.inf


def default_periods(frequency_hz: float, relaxation_s: float) -> tuple[int, int]:
    """(total, steady) periods for a frequency: TRANSIENT_RELAXATIONS slowest
    relaxation times of transient (at least 2 periods; the drift is then
    settled to e^-10 ~ 5e-5 of itself), then the steady periods averaged
    (4 up to 12 Hz, 5 above)."""
    f = float(frequency_hz)
    if not (f > 0 and math.isfinite(relaxation_s) and relaxation_s > 0):
        raise ValueError(f"default_periods: need f > 0 and a finite relaxation time, got "
                         f"{frequency_hz!r}, {relaxation_s!r}")
    steady = 4 if f <= 12 else 5
    transient = max(2, math.ceil(TRANSIENT_RELAXATIONS * relaxation_s * f))
    return transient + steady, steady


def mean_field_along_axis(wave) -> float:
    """|mean B| over a period of a periodic waveform (T): what aligns the body."""
    T = wave.period
    ts = np.arange(64) * T / 64
    return float(np.hypot(*np.mean([wave(t) for t in ts], axis=0)))


def run_periods(model: ChainModel, wave, n_periods: int, samples_per_period: int = 0,
                rtol: float = 1e-8, atol: float = 1e-10, y0=None) -> Solution:
    """Integrate ``n_periods`` periods of a periodic waveform.

    Period boundaries are breakpoints (hit exactly).  With
    ``samples_per_period > 0`` the solution is reported on a uniform grid
    of that many samples per period (plus the end point); else at every
    period boundary only.
    """
    if n_periods < 1:
        raise ValueError(f"n_periods: must be >= 1, got {n_periods!r}")
    T = wave.period
    bounds = np.arange(1, n_periods) * T
    if samples_per_period > 0:
        t_eval = np.arange(n_periods * samples_per_period + 1) * (T / samples_per_period)
    else:
        t_eval = np.arange(n_periods + 1) * T
    t_eval[-1] = n_periods * T
    return integrate(model, wave, (0.0, n_periods * T), y0, t_eval=t_eval,
                     breakpoints=bounds, rtol=rtol, atol=atol)


@dataclass(frozen=True)
class CycleStats:
    """Displacements per cycle (m) and speeds (m/s) at the head's free end."""

    frequency_hz: float
    first_cycle: float          # x_1(T) - x_1(0)
    steady: float               # mean over the steady periods, along x
    steady_y: float
    steady_periods: tuple[int, int]   # (first, last) period indices used
    speed: float                # steady * f
    spread: float               # max - min of the per-period values used

    def as_dict(self) -> dict:
        return {"frequency_hz": self.frequency_hz, "first_cycle_m": self.first_cycle,
                "steady_m": self.steady, "steady_y_m": self.steady_y,
                "steady_periods": list(self.steady_periods), "speed_m_s": self.speed,
                "spread_m": self.spread}


def cycle_stats(model: ChainModel, wave, n_periods: int | None = None,
                steady: int | None = None, rtol: float = 1e-8, atol: float = 1e-10) -> CycleStats:
    """Run the swimmer from the straight start and measure its cycles."""
    n_periods, steady = resolve_periods([model], wave, n_periods, steady)
    sol = run_periods(model, wave, n_periods, 0, rtol=rtol, atol=atol)
    return stats_from_periods(1.0 / wave.period, sol.y[:, 0], sol.y[:, 1], steady)


def resolve_periods(models, wave, n_periods: int | None, steady: int | None):
    """(total, steady) periods: as given, or :func:`default_periods` from the
    slowest relaxation time among ``models`` for what is not given."""
    if n_periods is None or steady is None:
        tau = max(relaxation_time(m, mean_field_along_axis(wave)) for m in models)
        tot, st = default_periods(1.0 / wave.period, tau)
        n_periods = tot if n_periods is None else n_periods
        steady = st if steady is None else steady
    if not (1 <= steady < n_periods):
        raise ValueError("steady: need 1 <= steady < n_periods")
    return n_periods, steady


def stats_from_periods(f: float, x: np.ndarray, y: np.ndarray, steady: int) -> CycleStats:
    """CycleStats of x_1, y_1 sampled at the period boundaries 0, T, .., nT."""
    n_periods = len(x) - 1
    per = np.diff(x)[-steady:]
    k0 = n_periods - steady
    d = (x[-1] - x[k0]) / steady
    dy = (y[-1] - y[k0]) / steady
    return CycleStats(f, float(x[1] - x[0]), float(d), float(dy), (k0 + 1, n_periods),
                      float(d * f), float(per.max() - per.min()))


def arc_positions(params: SwimmerParams) -> np.ndarray:
    """Arc length (m) of each segment's midpoint from the head's free end."""
    l = params.lengths
    return np.cumsum(l) - l / 2


def fourier_mode(model: ChainModel, sol: Solution, period: float, n: int = 1):
    """Psi_hat_n(s) = int_0^T Psi(s, t) exp(i n w t) dt on the segments (eq. 12).

    ``sol`` must be sampled uniformly with a whole number of samples per
    period; the last full period is used.  Returns (s, psi_hat) with s at
    the segment midpoints (Psi is piecewise constant: theta_i on segment i).
    """
    t = sol.t
    dt = np.diff(t)
    if not np.allclose(dt, dt[0], rtol=1e-6):
        raise ValueError("sol: needs uniform samples")
    spp = int(round(period / dt[0]))
    if spp < 8 or not math.isclose(spp * dt[0], period, rel_tol=1e-6):
        raise ValueError("sol: needs a whole number (>= 8) of samples per period")
    seg = model.segment_angles(sol.y)[-spp - 1:-1]        # one period, periodic rule
    tt = t[-spp - 1:-1]
    w = 2 * math.pi / period
    phase = np.exp(1j * n * w * (tt - tt[0]))
    psi = (seg * phase[:, None]).sum(0) * dt[0]
    return arc_positions(model.params), psi


@dataclass(frozen=True)
class LinearModeFit:
    """Fit Psi_hat(s) ~ lambda + mu s exp(i phi), normalised so Psi_hat(0) is real."""

    lam: complex
    mu: float
    phi: float
    rel_residual: float     # ||fit - data|| / ||data||
    s: np.ndarray
    normalised: np.ndarray


def fit_linear_mode(s: np.ndarray, psi: np.ndarray, tail_only: bool = True,
                    head_segments: int = 1) -> LinearModeFit:
    """Least-squares fit of the normalised mode by a straight line in C.

    Normalisation as the paper's Fig. 3: multiply by conj(psi(0)) / |psi(0)|
    with psi(0) the head's value.  The fit runs over the tail segments when
    ``tail_only`` (the head is one rigid piece).
    """
    psi = np.asarray(psi)
    z = psi * np.conj(psi[0]) / abs(psi[0])
    ss, zz = (s[head_segments:], z[head_segments:]) if tail_only else (s, z)
    A = np.stack([np.ones_like(ss), ss], 1).astype(complex)
    coef, *_ = np.linalg.lstsq(A, zz, rcond=None)
    res = np.linalg.norm(A @ coef - zz) / np.linalg.norm(zz)
    return LinearModeFit(complex(coef[0]), float(abs(coef[1])), float(np.angle(coef[1])),
                         float(res), s, z)


def loop_area(a: np.ndarray, b: np.ndarray, method: str = "spectral") -> float:
    """Signed area of the closed curve (a(t), b(t)) sampled uniformly over one
    period (the last sample may repeat the first); > 0 counter-clockwise.

    ``spectral`` (default): A = 1/2 of the integral of a b' - b a' over the
    period with the samples' Fourier series, -4 pi sum_k k Im(conj(a_k) b_k),
    exact for a band-limited curve (to rounding at 256 samples of these
    loops); ``shoelace``: the inscribed polygon, which understates a smooth
    loop by O(1/n^2) (1e-4 at 256 samples)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if method == "shoelace":
        return 0.5 * float(np.sum(a * np.roll(b, -1) - np.roll(a, -1) * b))
    if method != "spectral":
        raise ValueError(f"method: spectral or shoelace, got {method!r}")
    if len(a) > 2 and a[0] == a[-1] and b[0] == b[-1] or \
            len(a) > 2 and np.hypot(a[-1] - a[0], b[-1] - b[0]) < 1e-9 * (np.ptp(a) + np.ptp(b)):
        a, b = a[:-1], b[:-1]
    n = len(a)
    A = np.fft.rfft(a) / n
    B = np.fft.rfft(b) / n
    k = np.arange(A.size)
    if n % 2 == 0:                     # the Nyquist term is its own conjugate: no area
        k = k[:-1]
        A, B = A[:-1], B[:-1]
    return float(-4 * math.pi * np.sum(k * np.imag(np.conj(A) * B)))


def theta_loop(model: ChainModel, sol: Solution, period: float):
    """theta_L = theta_1 and theta_R = theta_N over the last sampled period."""
    dt = sol.t[1] - sol.t[0]
    spp = int(round(period / dt))
    th = model.segment_angles(sol.y)[-spp - 1:]
    return th[:, 0], th[:, -1], th[:, 1]


def curl_closed_form(params: SwimmerParams | None = None, *, l=10e-6, zeta_head=0.05,
                     zeta_par=6.2e-3, zeta_perp=12.4e-3) -> float:
    """curl(g_L, g_R)(0, 0) as printed in eq. 16 / App. B (m / rad^2)."""
    zp, zl, zh = zeta_perp, zeta_par, zeta_head
    return -2.5 * l * (zp - zl) * (50 * zp + 11 * zh) / ((10 * zl + zh) * (10 * zp + zh))


def two_link_g(model: ChainModel, thL: float, thR: float) -> np.ndarray:
    """(g_L, g_R): x_1' = g_L thL' + g_R thR' for prescribed link rates (App. B).

    From the force balance alone (the first two rows of eq. 10): the
    translation that makes the total drag force vanish for given angle
    rates.  Built from the model's own resistance operator.
    """
    if model.n_bodies != 2:
        raise ValueError("model: two_link_g needs a two-body swimmer")
    yi = model.to_internal(np.array([0.0, 0.0, thL, thR]))
    R = np.stack([model.resistance_apply(yi, e) for e in np.eye(4)], 1)
    v = -np.linalg.solve(R[:2, :2], R[:2, 2:])      # (2, 2): d(x1, y1)/d(thL, thR)
    return v[0] * model.units.L


def curl_numerical(model: ChainModel, h: float = 1e-5) -> float:
    """d g_R / d thL - d g_L / d thR at (0, 0) by central differences (m / rad^2)."""
    dgR = (two_link_g(model, h, 0)[1] - two_link_g(model, -h, 0)[1]) / (2 * h)
    dgL = (two_link_g(model, 0, h)[0] - two_link_g(model, 0, -h)[0]) / (2 * h)
    return float(dgR - dgL)


def fit_circle(xy: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Algebraic (Kasa) circle fit: centre (2,), radius, rms residual (same units)."""
    x, y = xy[:, 0], xy[:, 1]
    A = np.stack([x, y, np.ones_like(x)], 1)
    bvec = x * x + y * y
    (a, b, c), *_ = np.linalg.lstsq(A, bvec, rcond=None)
    cx, cy = a / 2, b / 2
    r = math.sqrt(c + cx * cx + cy * cy)
    resid = float(np.sqrt(np.mean((np.hypot(x - cx, y - cy) - r) ** 2)))
    return np.array([cx, cy]), r, resid


def heading_of_motion(xy: np.ndarray) -> float:
    """Direction (rad) of the net motion between the first and last points."""
    d = xy[-1] - xy[0]
    return math.atan2(d[1], d[0])
