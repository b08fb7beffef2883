"""Time integration of the swimmer: adaptive, error-controlled, stiff.

The elastic relaxation of a tail segment takes ~1e-5 s while a field period
is ~0.1 s, so the problem is stiff.  This module is the driver (breakpoints,
dense output at requested times, counters: ``integrate``; piecewise input
for a node or a loop: ``Stepper``) over the cores of :mod:`.cores`, which
says their contract and chooses one:

* ``method="radau"`` (the default): Radau IIA
  collocation with 5 stages on the banded chain (:mod:`.radau`).  High
  order, so a period takes ~10 steps at the 1e-4 accuracy the drift
  measurements need.
* ``method="ros34pw2"``: the Rosenbrock-W method ROS34PW2, O(N) a step and
  no Newton iteration, order 3.  Both take a field that varies in space.
* a dense (hydrodynamic) model always takes scipy's Radau IIA.

Jumps of the input (a new field command each ROS tick) are handled by
restarting at the jump: one-step methods carry no history, steps never
straddle a breakpoint, and the step size is chosen by the error control
alone, never by the caller's tick.
"""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field as dc_field
from typing import Sequence

import numpy as np

from .chain import ChainModel
from .cores import METHODS, make_core
from .stepping import SolverError, check_tolerances

__all__ = ["Solution", "integrate", "Stepper", "SolverError", "METHODS", "BudgetExceeded",
           "time_budget"]


def _field_breakpoints(field, t0: float, t1: float) -> list[float]:
    bp = getattr(field, "breakpoints", None)
    if bp is None:
        return []
    return [float(t) for t in bp(t0, t1) if t0 < t < t1]


@dataclass
class Solution:
    """Result of :func:`integrate` (SI units).

    Attributes
    ----------
    t : (K,) array, s
    y : (K, n) array, the reduced state (x_1, y_1, theta_1..theta_B) in m, rad
    B : (K, 2) array, T, the field at ``t``
    nsteps, nrejected, nfev, nlu : int, solver counters (accepted steps,
        rejected steps, velocity solves, matrix factorisations)
    status, message : as scipy.integrate.solve_ivp's: 0 and why it stopped
        (a failure raises SolverError instead of returning)
    """

    t: np.ndarray
    y: np.ndarray
    B: np.ndarray
    nsteps: int = 0
    nrejected: int = 0
    nfev: int = 0
    nlu: int = 0
    model: ChainModel | None = dc_field(default=None, repr=False)
    status: int = 0
    message: str = "The solver successfully reached the end of the integration interval."

    @property
    def success(self) -> bool:
        return self.status >= 0


def integrate(model: ChainModel, field, t_span: Sequence[float], y0=None, *,
              t_eval=None, rtol: float = 1e-6, atol: float = 1e-9,
              max_step: float = np.inf, breakpoints: Sequence[float] = (),
              method: str | None = None, stages: int = 5,
              fixed_step: float | None = None,
              kernel: bool | None = None) -> Solution:
    """Integrate the swimmer from ``t_span[0]`` to ``t_span[1]``.

    Parameters
    ----------
    model : ChainModel
    field : callable ``field(t) -> (Bx, By)`` in tesla (a waveform object)
    t_span : (t0, t1), s
    y0 : (n,) SI state, default the straight swimmer at rest at the origin
    t_eval : times (s) to report; default the accepted steps.  Times that are
        also in ``breakpoints`` are hit exactly, others are interpolated with
        the method's own dense output (the collocation polynomial for
        Radau IIA, cubic Hermite for ROS34PW2).
    rtol, atol : tolerances; atol a number in units of the longest segment /
        rad, or one value per state component in SI (m, m, rad, ...), as
        scipy's solve_ivp takes it
    max_step : s
    breakpoints : times where the input jumps or values must be exact
    method : "radau" (Radau IIA, order 2 stages - 1; the default, also for
        a field that varies in space, :class:`mml_sim.fields.SpatialField`:
        compiled for a linear one, else through its numpy attempt) or
        "ros34pw2" (Rosenbrock-W, order 3)
    stages : Radau IIA stages, odd (3: order 5, 5: order 9, 7: order 13)
    fixed_step : Radau IIA only: steps of exactly this size (s), no error
        control (the Newton iteration still converges to rtol); for
        convergence studies
    kernel : Radau IIA only: the compiled step (True; None = when built and
        the model's drag and forcing have a compiled form, the default) or
        its numpy reference (False); same results to rounding

    Returns
    -------
    Solution
    """
    t0, t1 = _check_span(model, field, t_span)
    core = make_core(model, method, rtol, atol, max_step,
                     spatial=getattr(field, "at", None) is not None, stages=stages,
                     fixed_step=fixed_step, kernel=kernel)
    y0 = model.straight_state() if y0 is None else model.check_state(y0, "y0")
    te = _check_t_eval(t_eval, t0, t1)
    # breakpoints closer than rounding to an end would make empty intervals
    tiny = 1e-12 * max(1.0, abs(t0), abs(t1))
    bps = sorted(b for b in {float(b) for b in breakpoints if t0 < b < t1} |
                 set(_field_breakpoints(field, t0, t1)) if t0 + tiny < b < t1 - tiny)
    nfev0, nlu0 = model.nfev, model.nlu
    ts, ys = [t0], [model.to_internal(y0)]
    dense: list[tuple] = []

    def on_step(ta, tb, poly):
        _check_budget()
        if te is None:
            ts.append(tb)
            ys.append(poly(1.0)[0])
        else:
            dense.append((ta, tb, poly))

    y = model.to_internal(y0)
    t = t0
    for tb in bps + [t1]:
        y, _ = core.step_to(t, y, tb, field, g=None, on_step=on_step)
        t = tb
        if not np.all(np.isfinite(y)):
            raise SolverError(f"non-finite state at t={t:.6g} s")
    if te is not None:
        T, Y = te, _dense_eval(dense, te, model.to_internal(y0))
    else:
        T, Y = np.array(ts), np.array(ys)
    Y = model.to_si(Y)
    values = getattr(field, "values", None)
    Bs = (np.asarray(values(T), dtype=float) if values is not None else
          np.array([np.asarray(field(tt), dtype=float) for tt in T])).reshape(-1, 2)
    return Solution(T, Y, Bs, core.nsteps, core.nrejected, model.nfev - nfev0,
                    model.nlu - nlu0, model)


class BudgetExceeded(SolverError):
    """An integration ran past the wall-clock budget of :func:`time_budget`."""


_BUDGET = threading.local()


@contextmanager
def time_budget(seconds: float):
    """Within the block, integrate() in this thread raises BudgetExceeded at
    the first accepted step after ``seconds`` of wall time (a study's time
    limit per evaluation; the integration itself is unchanged)."""
    prev = getattr(_BUDGET, "limit", None)
    _BUDGET.limit = (time.monotonic() + float(seconds), float(seconds))   # (deadline, budget)
    try:
        yield
    finally:
        _BUDGET.limit = prev


def _check_budget() -> None:
    lim = getattr(_BUDGET, "limit", None)
    if lim is not None and time.monotonic() > lim[0]:
        raise BudgetExceeded(f"past its time budget of {lim[1]:g} s")


def _check_span(model, field, t_span) -> tuple[float, float]:
    """integrate()'s checks of the model, the field and the span: (t0, t1)."""
    if not (isinstance(model, ChainModel) or getattr(model, "dense", False)):
        raise ValueError("model: expected a ChainModel (or a dense model of .hydro)")
    try:
        t0, t1 = (float(v) for v in t_span)
    except (TypeError, ValueError):
        raise ValueError(f"t_span: expected (t0, t1), got {t_span!r}") from None
    if not (np.isfinite(t0) and np.isfinite(t1) and t1 > t0):
        raise ValueError(f"t_span: need finite t1 > t0, got {t_span!r}")
    if not callable(field):
        raise ValueError("field: must be callable field(t) -> (Bx, By)")
    return t0, t1


def _check_t_eval(t_eval, t0: float, t1: float):
    if t_eval is None:
        return None
    te = np.asarray(t_eval, dtype=float)
    if te.ndim != 1 or np.any(np.diff(te) < 0) or (te.size and (te[0] < t0 or te[-1] > t1)):
        raise ValueError("t_eval: must be sorted and within t_span")
    return te


def _dense_eval(steps, te, y0):
    """Evaluate the accepted steps' interpolants at the times te."""
    out = np.empty((te.size, y0.size))
    if not steps:
        out[:] = y0
        return out
    tb = np.array([s[1] for s in steps])
    idx = np.clip(np.searchsorted(tb, te, side="left"), 0, len(steps) - 1)
    M = getattr(steps[0][2], "M", None)
    if M is not None and all(getattr(p, "M", None) is M for _, _, p in steps):
        # Radau IIA's collocation polynomials: every time in one product
        # with the Lagrange weights of its step
        ta = np.array([s[0] for s in steps])
        tau = np.clip((te - ta[idx]) / (tb[idx] - ta[idx]), 0.0, 1.0)
        nodes = np.stack([p.nodes for _, _, p in steps])
        return np.einsum("pk,pkn->pn", M.basis(tau), nodes[idx])
    # one call of a step's interpolant for all the times in it (te is
    # sorted, so they are one run of consecutive indices)
    cuts = np.flatnonzero(np.diff(idx)) + 1
    for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, te.size]):
        ta, tB, poly = steps[idx[lo]]
        tau = np.clip((te[lo:hi] - ta) / (tB - ta), 0.0, 1.0)
        out[lo:hi] = poly(tau)
    return out


class _Hold:
    """The field held constant."""

    def __init__(self, B):
        self.B = B
        self._zero = np.zeros_like(B)

    def __call__(self, t):
        return self.B

    def values(self, ts):
        return np.tile(self.B, (len(ts), 1))

    def rate(self, t):
        return self._zero


class Stepper:
    """Piecewise integration for a node or a loop: the input is given one
    stretch of time at a time, and the caller says where it jumps.

    ``advance_to(t_end, B)`` holds the field at ``B`` (a jump where B
    changes); ``advance_field(t_end, field, jump)`` follows a waveform
    (e.g. a :class:`~mml_sim.fields.SampleTrack`) and continues the
    integration smoothly across the call unless ``jump``.  Inside a call the
    steps are error-controlled, so the result does not depend on how the
    caller slices time (to the tolerance); where the input is smooth, slicing
    does not even restart the method.  Default: Radau IIA (the offline
    method, with its compiled kernel), rtol 1e-4 (the drift per cycle to
    ~3e-5 relative, see benchmarks/bench_swimmer_node.py).
    """

    def __init__(self, model: ChainModel, y0=None, t0: float = 0.0, *,
                 rtol: float = 1e-4, atol: float | None = None, method: str = "radau"):
        if method not in METHODS:
            raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
        self.model = model
        self.method = method
        self.rtol = rtol
        self.atol = rtol * 1e-3 if atol is None else atol
        check_tolerances(self.rtol, self.atol, np.inf)
        self.reset(y0, t0)

    def reset(self, y0=None, t0: float | None = None) -> None:
        y0 = self.model.straight_state() if y0 is None else self.model.check_state(y0, "y0")
        self._y = self.model.to_internal(y0)
        if t0 is not None:
            self.t = float(t0)
        self._core = make_core(self.model, self.method, self.rtol, self.atol)
        self._g = None
        self._held = None
        self.velocity = np.zeros(self.model.n_state)

    @property
    def y(self) -> np.ndarray:
        return self.model.to_si(self._y)

    def advance(self, dt: float, B) -> np.ndarray:
        """Integrate over ``dt`` seconds with the field held at ``B`` (T)."""
        dt = float(dt)
        if not (np.isfinite(dt) and dt >= 0):
            raise ValueError(f"dt: must be finite and >= 0, got {dt!r}")
        return self.advance_to(self.t + dt, B)

    def advance_to(self, t_end: float, B, *, jump: bool | None = None, **kw) -> np.ndarray:
        """Integrate up to the absolute time ``t_end`` (s) with B held; a jump
        of the input wherever B differs from the last held value (or where
        the caller says so: ``jump=True``).

        Prefer this with an integer clock (t_end = k * tick) so that time
        does not drift by accumulated rounding.
        """
        k = getattr(self.model, "dims", 2)       # the field components the model takes
        Bv = np.asarray(B, dtype=float).reshape(-1)[:k]
        if Bv.shape != (k,) or not np.all(np.isfinite(Bv)):
            raise ValueError(f"B: expected {k} finite components, got {B!r}")
        if jump is None:
            jump = self._held is None or not np.array_equal(self._held.B, Bv)
        if jump:
            self._held = _Hold(Bv.copy())
        return self.advance_field(t_end, self._held, jump=jump, **kw)

    def advance_field(self, t_end: float, field, jump: bool = True, *,
                      deadline: float | None = None, max_steps: int | None = None) -> np.ndarray:
        """Integrate up to ``t_end`` (s) following ``field(t)``.

        ``jump=False`` continues the last call (the field is smooth at the
        current time).  With ``deadline`` (time.monotonic s) the call may
        return before t_end, after a whole step: ``self.t`` says where, and
        calling again with ``jump=False`` continues exactly as one call would.
        ``max_steps``: SolverError when that many steps do not get there.
        """
        t_end = float(t_end)
        if not (np.isfinite(t_end) and t_end >= self.t):
            raise ValueError(f"t_end: must be finite and >= t={self.t!r}, got {t_end!r}")
        if field is not self._held:
            self._held = None
        if t_end == self.t:
            return self.y
        y, g = self._core.step_to(self.t, self._y, t_end, field, g=None if jump else self._g,
                                  jump=jump, deadline=deadline, max_steps=max_steps)
        if not np.all(np.isfinite(y)):
            raise SolverError("non-finite state")
        reached = self._core.t_reached
        self._y, self._g = y, g
        self.t = t_end if reached >= t_end else reached
        self.velocity = self.model.to_si(g)
        return self.y

    @property
    def nsteps(self) -> int:
        return self._core.nsteps
