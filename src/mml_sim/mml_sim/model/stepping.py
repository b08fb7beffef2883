"""What the integrators share: their error type, argument checks and the
error scale (no rclpy, no integrator logic)."""

from __future__ import annotations

from time import monotonic

import numpy as np

from .chain import ChainModel

__all__ = ["SolverError", "check_tolerances", "error_scale", "first_step", "scaled_rms",
           "out_of_budget"]


class SolverError(RuntimeError):
    """The integration could not proceed (step size underflow, NaN state)."""


def check_tolerances(rtol: float, atol, max_step: float) -> None:
    """ValueError naming the argument when a tolerance or max_step is invalid."""
    if not (np.isfinite(rtol) and 1e-13 <= rtol < 1):
        raise ValueError(f"rtol: must be in [1e-13, 1), got {rtol!r}")
    a = np.asarray(atol, dtype=float)
    if a.ndim > 1 or not (np.all(np.isfinite(a)) and np.all(a > 0)):
        raise ValueError(f"atol: must be > 0 (a number, or one per state component), "
                         f"got {atol!r}")
    if not (max_step > 0):
        raise ValueError(f"max_step: must be > 0, got {max_step!r}")


def scaled_rms(x: np.ndarray, sc: np.ndarray) -> float:
    """Root mean square of x / sc: the integrators' error norm (1 = at tolerance)."""
    z = (x / sc).ravel()
    with np.errstate(over="ignore"):      # a diverging step: inf, which callers reject
        return float(np.sqrt(z @ z / z.size))


def first_step(g: np.ndarray, sc: np.ndarray, h_floor: float) -> float:
    """A first step from the velocity scale g: 1% of the tolerance sc moved in
    one step, between ``h_floor`` and 0.1 ms (0.1 ms when nothing moves)."""
    d0 = scaled_rms(g, sc)
    return 1e-4 if d0 < 1e-12 else min(1e-4, max(h_floor, 0.01 / d0))


def error_scale(model: ChainModel, rtol: float, atol) -> np.ndarray:
    """Per-component error scale of the internal state.

    Positions and angles are frame-dependent, so the tolerance is absolute:
    rtol * (body length) on x_1, y_1 and rtol * (1 rad) on the angles, plus
    atol.  ``atol`` is a number in internal units (the longest segment for
    x_1, y_1; rad) or, as scipy's solve_ivp takes it, one value per state
    component in SI units (m, m, rad, ...).
    """
    ref = np.ones(model.n_state)
    ref[:2] = model.params.total_length / model.units.L
    a = np.asarray(atol, dtype=float)
    if a.ndim == 1:
        if a.shape != (model.n_state,):
            raise ValueError(f"atol: one per state component, {model.n_state}, got {a.size}")
        a = a.copy()
        a[:2] /= model.units.L
    return a + rtol * ref


def out_of_budget(attempts: int, max_steps: int | None, deadline: float | None,
                  t: float, t_end: float) -> bool:
    """The integrators' work limits for one call, checked before each
    attempted step: True to stop for the wall-clock ``deadline`` (after at
    least one attempt, so every call makes progress), SolverError after
    ``max_steps`` attempts (a solver that no longer advances is a failure)."""
    if max_steps is not None and attempts > max_steps:
        raise SolverError(f"the solver stopped advancing: {max_steps} steps without "
                          f"reaching t={t_end:.6g} s (at t={t:.6g} s)")
    return deadline is not None and attempts > 1 and monotonic() > deadline
