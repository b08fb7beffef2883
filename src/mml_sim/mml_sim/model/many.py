"""Several swimmers under one field (beyond the paper; its conclusion's
"several swimmers" and a known problem of microrobotics: one global field,
many robots).  Under resistive-force theory (free space or near walls) the
swimmers do not interact, so each follows the shared field on its own model
(possibly different designs); with hydrodynamic interactions
(``coupled=True``, :class:`.hydro.StokesletGroup`) all their points share
one Stokes flow and every swimmer moves the others.

:func:`simulate` runs K swimmers through one field; :func:`selective` is
the classic use of their different frequency responses: alternate the field
between two frequencies with its axis reversed, the time at each chosen so
that one swimmer's net motion cancels while the other's does not -- one
swimmer travels, the other stays, under the same field.
"""

from __future__ import annotations

import math

import numpy as np

from .. import fields
from .analysis import cycle_stats, resolve_periods, stats_from_periods
from .chain import ChainModel
from .integrate import Solution, integrate


def simulate(models, field, t_span, y0s=None, *, t_eval=None, rtol: float = 1e-6,
             atol: float = 1e-9, coupled: bool = False) -> list:
    """One :class:`.integrate.Solution` per swimmer, all in the same field.

    ``coupled``: the swimmers (each a :class:`.hydro.StokesletSwimmer`)
    interact through the fluid, integrated as one system; otherwise each
    runs on its own (they cannot feel each other under RFT)."""
    models = list(models)
    if not models:
        raise ValueError("models: need at least one swimmer")
    y0s = [None] * len(models) if y0s is None else list(y0s)
    if len(y0s) != len(models):
        raise ValueError("y0s: one start state per swimmer")
    if not coupled:
        return [integrate(m, field, t_span, y0, t_eval=t_eval, rtol=rtol, atol=atol)
                for m, y0 in zip(models, y0s)]
    from .hydro import StokesletGroup
    group = StokesletGroup(models)
    Y0 = np.concatenate([m.straight_state() if y0 is None else m.check_state(y0, "y0")
                         for m, y0 in zip(models, y0s)])
    sol = integrate(group, field, t_span, Y0, t_eval=t_eval, rtol=rtol, atol=atol)
    return [Solution(sol.t, part, sol.B, sol.nsteps, sol.nrejected, sol.nfev, sol.nlu, m)
            for m, part in zip(models, group.split(sol.y))]


def cycle_stats_many(models, wave, n_periods: int | None = None, steady: int | None = None,
                     y0s=None, *, coupled: bool = False, rtol: float = 1e-7,
                     atol: float = 1e-9) -> list:
    """:func:`.analysis.cycle_stats` of each swimmer, all under ``wave`` at
    once (coupled or not, as :func:`simulate`); the default periods are the
    slowest swimmer's."""
    models = list(models)
    n_periods, steady = resolve_periods(models, wave, n_periods, steady)
    if not coupled and y0s is None:
        # independent swimmers: each exactly as cycle_stats measures it alone
        return [cycle_stats(m, wave, n_periods, steady, rtol=rtol, atol=atol) for m in models]
    te = np.arange(n_periods + 1) * wave.period
    sols = simulate(models, wave, (0.0, te[-1]), y0s, t_eval=te, rtol=rtol, atol=atol,
                    coupled=coupled)
    return [stats_from_periods(1.0 / wave.period, s.y[:, 0], s.y[:, 1], steady) for s in sols]


class TwoFrequencyField(fields.Waveform):
    """Eq. 11 at f1 along +x for t1, then at f2 along -x for t2, repeated
    (each phase a whole number of its own periods, so every switch happens
    at a zero of the oscillation)."""

    def __init__(self, f1: float, n1: int, f2: float, n2: int, bx: float = 0.01,
                 by: float = 0.01):
        if not (f1 > 0 and f2 > 0 and n1 >= 1 and n2 >= 1):
            raise ValueError("TwoFrequencyField: need f1, f2 > 0 and n1, n2 >= 1 periods")
        self.f1, self.f2, self.n1, self.n2 = float(f1), float(f2), int(n1), int(n2)
        self.t1, self.t2 = n1 / f1, n2 / f2
        self.bx, self.by = bx, by
        self.period = self.t1 + self.t2

    def _phase(self, t):
        k, r = divmod(t, self.period)
        return (True, r) if r < self.t1 else (False, r - self.t1)

    def value(self, t):
        first, r = self._phase(t)
        f = self.f1 if first else self.f2
        s = 1.0 if first else -1.0
        return np.array([s * self.bx, s * self.by * math.sin(2 * math.pi * f * r)])

    def rate(self, t):
        first, r = self._phase(t)
        f = self.f1 if first else self.f2
        s = 1.0 if first else -1.0
        return np.array([0.0, s * self.by * 2 * math.pi * f * math.cos(2 * math.pi * f * r)])

    def breakpoints(self, t0, t1):
        out = []
        k = math.floor(t0 / self.period)
        while k * self.period < t1:
            for b in (k * self.period, k * self.period + self.t1):
                if t0 < b < t1:
                    out.append(b)
            k += 1
        return out


def net_drift(model: ChainModel, field: TwoFrequencyField, cycles: int = 4) -> float:
    """The swimmer's x-drift per cycle of the two-frequency field (m),
    after a first cycle of transient."""
    T = field.period
    s = integrate(model, field, (0.0, (cycles + 1) * T), t_eval=[T, (cycles + 1) * T],
                  rtol=1e-7, atol=1e-10)
    return float(s.y[1, 0] - s.y[0, 0]) / cycles


def selective(mover: ChainModel, stayer: ChainModel, f1: float, f2: float, n1: int = 40,
              bx: float = 0.01, by: float = 0.01) -> dict:
    """The number of f2 periods n2 for which ``stayer``'s net drift per
    cycle is smallest (a scan around the ratio of its steady speeds), and
    both swimmers' drifts then."""
    from .analysis import cycle_stats
    v1 = cycle_stats(stayer, fields.Oscillating(bx, by, f1)).speed
    v2 = cycle_stats(stayer, fields.Oscillating(bx, by, f2)).speed
    guess = n1 / f1 * v1 / v2 * f2            # t2 = t1 v1 / v2
    best = None
    for n2 in range(max(1, int(guess) - 3), int(guess) + 4):
        f = TwoFrequencyField(f1, n1, f2, n2, bx, by)
        d = net_drift(stayer, f)
        if best is None or abs(d) < abs(best[1]):
            best = (n2, d, f)
    n2, d_stay, f = best
    return {"f1_hz": f1, "n1": n1, "f2_hz": f2, "n2": n2, "cycle_s": f.period,
            "stayer_drift_m_per_cycle": d_stay,
            "mover_drift_m_per_cycle": net_drift(mover, f), "field": f}
