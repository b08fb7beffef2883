"""One design's steady speed at one frequency: the optimiser's objective
evaluation (10 slowest relaxation times of transient, then the steady
periods, as docs/science.md defines them and mml-sweep measures them)."""
from __future__ import annotations

import math
import time

import numpy as np

from ..fields import Oscillating, Waveform
from ..model import ChainModel, SwimmerParams
from ..model.analysis import default_periods, relaxation_time, run_periods, stats_from_periods
from ..model.params import TABLE1

__all__ = ["MAX_TURN_PER_PERIOD", "evaluate"]

# a steady (periodic) state: the body turns less than this per period
MAX_TURN_PER_PERIOD = 1e-3


def evaluate(params: SwimmerParams, frequency_hz: float, bx_t: float = TABLE1.Bx,
             by_t: float = TABLE1.By, rtol: float = 1e-5, wave: Waveform | None = None,
             max_relaxation_s: float = math.inf, hydro: dict | None = None) -> dict:
    """Steady speed, displacement per cycle, largest joint angle and the
    relaxation time of one design at one frequency (eq. 11, or ``wave``),
    in free space or in the medium ``hydro`` (the keywords of
    :func:`mml_sim.model.medium.build`: walls, hydrodynamic interactions)."""
    t0 = time.perf_counter()
    if hydro:
        from ..model.medium import build
        model = build(params, **hydro)
    else:
        model = ChainModel(params)
    tau = relaxation_time(model, bx_t if wave is None else float(np.hypot(*wave(0.0))))
    out = {"frequency_hz": float(frequency_hz), "relaxation_s": tau}
    if not math.isfinite(tau) or tau > max_relaxation_s:
        out.update(speed_m_s=0.0, steady_m=0.0, max_joint_rad=0.0, periods=[0, 0],
                   wall_s=time.perf_counter() - t0, evaluated=False)
        return out
    wave = Oscillating(bx_t, by_t, frequency_hz) if wave is None else wave
    total, steady = default_periods(frequency_hz, tau)
    spp = 16
    sol = run_periods(model, wave, total, spp, rtol=rtol, atol=rtol * 1e-2)
    y = sol.y[::spp]
    k0 = total - steady
    cs = stats_from_periods(frequency_hz, y[:, 0], y[:, 1], steady)   # the drift, as sweeps take it
    d, dy = cs.steady, cs.steady_y
    # a periodic state does not turn: the head's angle per steady period
    turn = float(y[-1, 2] - y[k0, 2]) / steady
    th = model.segment_angles(sol.y[k0 * spp:])
    joint = float(np.abs(np.diff(th, axis=1)).max()) if th.shape[1] > 1 else 0.0
    out.update(speed_m_s=float(abs(d) * frequency_hz), steady_m=float(d), steady_y_m=float(dy),
               drift_m=float(math.hypot(d, dy)), turn_per_period_rad=turn,
               max_joint_rad=joint, periods=[total, steady], wall_s=time.perf_counter() - t0,
               evaluated=True)
    return out
