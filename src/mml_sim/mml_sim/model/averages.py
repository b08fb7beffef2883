"""Averages over the stroke: the one home of every cycle average.

A swimmer's position oscillates at the field frequency around a slow drift;
what a tracker, a figure or a controller calls "the position" is a mean over
one period.  There are two kinds, named apart:

* a **block mean** takes consecutive whole periods from the first sample
  (``block_means`` for uniform samples, ``period_means`` for any sampling,
  ``uniform_window_means`` for chosen windows of a uniform grid);
* a **sliding mean** takes the period that ends at each sample
  (``sliding_means``; ``trailing_mean`` is its newest value, and the mean of
  what there is while the history is shorter than the window).

Sliding and trailing means are exact integrals of the piecewise-linear path
(trapezoids, the window's start interpolated): a plain mean of the samples
in a window aliases the stroke when the sampling is not a multiple of the
field frequency (a 30 Hz camera sees 3 or 4 frames of an 8 Hz period, and
the mean of those is off by up to ~7% of the stroke amplitude).
"""
from __future__ import annotations

import numpy as np

__all__ = ["block_means", "period_means", "uniform_window_means", "sliding_means",
           "trailing_mean"]


def block_means(t: np.ndarray, xy: np.ndarray, period: float) -> tuple[np.ndarray, np.ndarray]:
    """Means of the samples over consecutive whole periods of a uniform
    sampling whose step divides ``period`` (the rectangle rule: exact for a
    periodic signal sampled at a whole number of points per period).
    Returns (the mean sample time of each block (K,), means (K, d))."""
    dt = t[1] - t[0]
    spp = int(round(period / dt))
    k = (len(t) - 1) // spp
    seg = xy[: k * spp].reshape(k, spp, -1).mean(1)
    tc = t[: k * spp].reshape(k, spp).mean(1)
    return tc, seg


def period_means(t: np.ndarray, xy: np.ndarray, period: float) -> tuple[np.ndarray, np.ndarray]:
    """Time averages of a sampled path over consecutive whole periods from
    t[0], for any sampling (linear interpolation between samples, so an
    uneven rate or a lost sample leaves them unbiased).  Returns (period
    centres (K,), means (K, d))."""
    t = np.asarray(t, dtype=float)
    xy = np.asarray(xy, dtype=float).reshape(len(t), -1)
    k = int((t[-1] - t[0]) // period) if len(t) > 1 else 0
    centres, means = [], []
    for i in range(k):
        grid = np.linspace(t[0] + i * period, t[0] + (i + 1) * period, 201)
        means.append([np.trapezoid(np.interp(grid, t, xy[:, j]), grid) / period
                      for j in range(xy.shape[1])])
        centres.append(grid[100])
    return np.array(centres), np.array(means).reshape(k, xy.shape[1])


def uniform_window_means(x: np.ndarray, ends, m: int) -> np.ndarray:
    """Trapezoid means of uniform samples ``x`` (K, ...) over the windows of
    ``m`` steps that end at the indices ``ends`` (each >= m)."""
    x = np.asarray(x, dtype=float)
    c = np.cumsum(np.concatenate([np.zeros((1,) + x.shape[1:]), (x[1:] + x[:-1]) / 2]), axis=0)
    ends = np.asarray(ends)
    return (c[ends] - c[ends - m]) / m


def _integral(t: np.ndarray, x: np.ndarray, cum: np.ndarray, at: np.ndarray) -> np.ndarray:
    """The integral of the piecewise-linear path from t[0] to each ``at``."""
    i = np.clip(np.searchsorted(t, at, side="right") - 1, 0, len(t) - 2)
    shape = (-1,) + (1,) * (x.ndim - 1)
    dt = (at - t[i]).reshape(shape)
    slope = (x[i + 1] - x[i]) / (t[i + 1] - t[i]).reshape(shape)
    return cum[i] + x[i] * dt + slope * dt ** 2 / 2


def _cumulative(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    shape = (-1,) + (1,) * (x.ndim - 1)
    seg = np.diff(t).reshape(shape) * (x[1:] + x[:-1]) / 2
    return np.concatenate([np.zeros((1,) + x.shape[1:]), np.cumsum(seg, axis=0)])


def sliding_means(t, x, period: float) -> tuple[np.ndarray, np.ndarray]:
    """(times, means): the time average of the interpolated path over the
    window of one ``period`` that ends at each sample from t[0] + period on.
    ``x`` is (K, ...) for K sample times."""
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    if len(t) < 2 or t[-1] - t[0] < period:
        return np.zeros(0), np.zeros((0,) + x.shape[1:])
    cum = _cumulative(t, x)
    te = t[t >= t[0] + period]
    return te, (_integral(t, x, cum, te) - _integral(t, x, cum, te - period)) / period


def trailing_mean(t, x, window: float) -> np.ndarray | None:
    """The time average of the interpolated path over the last ``window``
    (the newest value of ``sliding_means``), or over all of it while it is
    shorter; None without samples.  ``x`` is (K, ...)."""
    if len(t) == 0:
        return None
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    if len(t) == 1 or t[-1] <= t[0]:
        return x.mean(axis=0)
    t0 = max(t[0], t[-1] - window)
    cum = _cumulative(t, x)
    ends = np.array([t0, t[-1]])
    a, b = _integral(t, x, cum, ends)
    return (b - a) / (t[-1] - t0)
