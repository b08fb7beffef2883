"""Time integration of the swimmer: adaptive, error-controlled, stiff.

The elastic relaxation of a tail segment takes ~1e-5 s while a field period
is ~0.1 s, so the problem is stiff.  Two one-step methods share this
module's driver (breakpoints, dense output, counters):

* ``method="radau"`` (the default for offline runs): Radau IIA collocation
  with 5 stages on the banded chain, see :mod:`.radau`.  High order, so a
  period takes ~10 steps at the 1e-4 accuracy the drift measurements need.
* ``method="ros34pw2"``: the Rosenbrock-W method ROS34PW2 (Rang &
  Angermann 2005: 4 stages, order 3, embedded order 2, L-stable, stiffly
  accurate).  A W-method keeps its order with *any* matrix in place of the
  Jacobian, which lets us use the cheap, banded

      W = R(q_n) - h gamma J_f(q_n)

  where R is the drag (resistance) matrix and J_f the exact Jacobian of the
  magnetic and elastic torques (tridiagonal): the stiff part of the ODE
  R(q) q' = f(q, t) is exactly this.  The neglected terms (the variation of
  R with the shape) are not stiff.  Each step costs 4 banded velocity
  solves and one banded factorisation: O(N) per step.  It needs no Newton
  iteration, which makes it the robust choice for the node's
  :class:`Stepper`, where every 1 ms tick is a restart.

Jumps of the input (a new field command each ROS tick) are handled by
restarting at the jump: one-step methods carry no history, steps never
straddle a breakpoint, and the step size is chosen by the error control
alone, never by the caller's tick.
"""

from __future__ import annotations

from dataclasses import dataclass, field as dc_field
from typing import Callable, Sequence

import numpy as np

from .chain import ChainModel
from .stepping import (SolverError, check_tolerances, error_scale, first_step, out_of_budget,
                       scaled_rms)

__all__ = ["ROS34PW2", "Solution", "integrate", "Stepper", "SolverError", "METHODS"]


class ROS34PW2:
    """Coefficients of ROS34PW2 in the (alpha, gamma) form of Hairer-Wanner."""

    gamma = 4.3586652150845900e-01
    alpha = np.array([
        [0.0, 0.0, 0.0, 0.0],
        [8.7173304301691801e-01, 0.0, 0.0, 0.0],
        [8.4457060015369423e-01, -1.1299064236484185e-01, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
    ])
    gam = np.array([
        [0.0, 0.0, 0.0, 0.0],
        [-8.7173304301691801e-01, 0.0, 0.0, 0.0],
        [-9.0338057013044082e-01, 5.4180672388095326e-02, 0.0, 0.0],
        [2.4212380706095346e-01, -1.2232505839045147e+00, 5.4526025533510214e-01, 0.0],
    ])
    b = np.array([2.4212380706095346e-01, -1.2232505839045147e+00,
                  1.5452602553351020e+00, 4.3586652150845900e-01])
    bhat = np.array([3.7810903145819369e-01, -9.6042292212423178e-02,
                     5.0000000000000000e-01, 2.1793326075422950e-01])
    c = alpha.sum(axis=1)
    gsum = (gam + gamma * np.eye(4)).sum(axis=1)   # gamma_i of the dt term
    order_embedded = 2
    err_exponent = -1.0 / (order_embedded + 1)   # local error of the estimate ~ h^3


def _rate(field, t: float, h: float) -> np.ndarray:
    """dB/dt at t, inside a step [t, t+h] where the field is smooth."""
    r = getattr(field, "rate", None)
    if r is not None:
        return np.asarray(r(t), dtype=float)
    d = 1e-3 * h
    return (np.asarray(field(t + d), dtype=float) - np.asarray(field(t), dtype=float)) / d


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


def _field_breakpoints(field, t0: float, t1: float) -> list[float]:
    bp = getattr(field, "breakpoints", None)
    if bp is None:
        return []
    return [float(t) for t in bp(t0, t1) if t0 < t < t1]


class _Core:
    """One adaptive ROS34PW2 integrator on the internal state."""

    def __init__(self, model: ChainModel, rtol: float, atol: float,
                 max_step: float, first_step: float | None):
        check_tolerances(rtol, atol, max_step)
        self.m = model
        self.rtol = rtol
        # atol: a number in internal units (positions in units of the
        # segment length), or per component in SI, converted here
        a = np.asarray(atol, dtype=float)
        if a.ndim == 1:
            a = error_scale(model, 0.0, a) if a.size == model.n_state else a
        self.atol = a if a.ndim == 1 else atol
        self.max_step = max_step
        self.h = first_step
        self.sc = error_scale(model, rtol, atol)
        self.nsteps = 0
        self.nrejected = 0

    def _initial_step(self, y, g):
        """First step from the velocity scale, relative to the state here."""
        return first_step(g, self.atol + self.rtol * np.abs(y), 1e-9)

    def step_to(self, t: float, y: np.ndarray, t_end: float, field: Callable,
                g: np.ndarray | None = None, on_step=None, *, jump: bool | None = None,
                deadline: float | None = None, max_steps: int | None = None):
        """Advance the internal state y from t to exactly t_end.

        The field must be smooth on (t, t_end); ``on_step(t0, y0, g0, t1, y1, g1)``
        is called after every accepted step (for dense output).
        Returns (y, g) at t_end.  ``jump``, ``deadline`` and ``max_steps`` as
        for :meth:`RadauCore.step_to` (a one-step method without a predictor:
        a jump only means that g is evaluated afresh).
        """
        if jump:
            g = None
        m = self.m
        M = ROS34PW2
        gam = M.gamma
        if getattr(field, "at", None) is not None:
            # a field that varies in space: the exact generalised forces at
            # every stage; the W matrix keeps the uniform field's Jacobian at
            # the origin (a W-method keeps its order with any matrix)
            def vel(yy, tt):
                return m.velocity_spatial(yy, field, tt)
        else:
            def vel(yy, tt):
                return m.velocity_internal(yy, np.asarray(field(tt), dtype=float))
        if g is None:
            g = vel(y, t)
        if self.h is None:
            self.h = self._initial_step(y, g)
        h_min = 1e-14 * max(1.0, abs(t_end))
        k = np.empty((4, y.size))
        attempts = 0
        self.t_reached = t
        while t < t_end:
            attempts += 1
            if out_of_budget(attempts, max_steps, deadline, t, t_end):
                break
            h = min(self.h, self.max_step, t_end - t)
            if t_end - (t + h) < 1e-12 * max(1.0, abs(t_end)):
                h = t_end - t
            last = h == t_end - t
            B0 = np.asarray(field(t), dtype=float)
            th = y[2:]
            cs = (np.cos(th), np.sin(th))
            jac = m.torque_jacobian(y, B0, cs)
            try:
                fac = m.factor_w(y, B0, h * gam, cs, jac)
            except np.linalg.LinAlgError as exc:
                raise SolverError(str(exc)) from None
            # non-autonomous term: the torques depend on t through B(t)
            ft = m.torques_rate(y, _rate(field, t, h), cs) * (h * h)
            # Stage equation, multiplied by R_n:
            #   (R_n - h gam J_f) k_i = h R_n g_i + h J_f s_i + gam_i h^2 f_t,
            # with s_i = sum_j gam_ij k_j.  Writing k_i = h g_i + d_i gives
            #   W d_i = J_f (h gam h g_i + h s_i) + gam_i h^2 f_t,
            # a pure torque: no product with R_n is needed.
            for i in range(4):
                if i == 0:
                    gi = g
                    acc = gam * h * gi[2:]
                else:
                    Yi = y + M.alpha[i, :i] @ k[:i]
                    gi = vel(Yi, t + M.c[i] * h)
                    acc = gam * h * gi[2:] + (M.gam[i, :i] @ k[:i])[2:]
                tq = h * m.jf_apply(jac, acc)
                if M.gsum[i] != 0.0:
                    tq += M.gsum[i] * ft
                k[i] = h * gi + m.solve_w(fac, tq)
            y_new = y + M.b @ k
            err = (M.b - M.bhat) @ k
            # Stiff-aware estimate (as RADAU5 filters its own): (I - h gam J)^-1 err
            # = W^-1 R_n err damps the stiff components, which the L-stable
            # method damps too, so a jump of the input does not force tiny
            # steps to resolve an elastic transient of no consequence.
            # Since R_n = W + h gam J_f:  W^-1 R_n err = err + h gam W^-1 J_f err.
            err = err + m.solve_w(fac, (h * gam) * m.jf_apply(jac, err[2:]))
            en = scaled_rms(err, self.sc)
            if not np.isfinite(en):
                en = 1e10
            if en <= 1.0:
                t_new = t_end if last else t + h
                # at the end of an interval the field may jump: evaluate from the left
                t_g = np.nextafter(t_end, -np.inf) if last else t_new
                g_new = vel(y_new, t_g)
                if on_step is not None:
                    on_step(t, y, g, t_new, y_new, g_new)
                t, y, g = t_new, y_new, g_new
                self.t_reached = t
                self.nsteps += 1
                fac_h = 0.9 * en ** M.err_exponent if en > 0 else 5.0
                grow = min(5.0, max(0.2, fac_h))
                if not last or grow < 1.0:
                    self.h = h * grow
            else:
                self.nrejected += 1
                self.h = h * max(0.1, 0.9 * en ** M.err_exponent)
                if self.h < h_min:
                    raise SolverError(f"step size underflow at t={t:.6g} s")
        return y, g


METHODS = ("radau", "ros34pw2")


def _dense_scale(model, rtol: float, atol) -> np.ndarray:
    """error_scale for a dense model, swimmer by swimmer for a group."""
    parts = getattr(model, "swimmers", None)
    if parts is None:
        return error_scale(model, rtol, atol)
    if np.ndim(atol) != 0:
        raise ValueError("atol: one number for a group of swimmers")
    return np.concatenate([error_scale(sw, rtol, atol) for sw in parts])


class DenseCore:
    """The core for a model with a dense resistance (``model.dense``: the
    hydrodynamic interactions of :mod:`.hydro`): scipy's Radau IIA (order 5)
    with its finite-difference Jacobian on ``model.fun_internal``, the same
    absolute error scale as the banded cores and the same ``step_to``
    contract (dense output, ``jump``, ``deadline``, ``max_steps``).  A call
    starts the scipy solver afresh with the last step size, except where it
    goes on with a stretch a deadline cut (the same solver, the same steps)."""

    def __init__(self, model, rtol: float, atol, max_step: float, first_step):
        check_tolerances(rtol, atol, max_step)
        self.m = model
        self.max_step = max_step
        self.sc = _dense_scale(model, rtol, atol)
        self.h = first_step
        self.nsteps = self.nrejected = 0
        self.t_reached = None
        self._live = None      # (field, t_end, solver) of a stretch a deadline cut

    def step_to(self, t: float, y: np.ndarray, t_end: float, field, g=None, on_step=None, *,
                jump: bool | None = None, deadline: float | None = None,
                max_steps: int | None = None):
        from scipy.integrate import Radau
        left = np.nextafter(t_end, -np.inf)

        def fun(tt, yy):
            # the field may jump at t_end: it is seen from the left there
            return self.m.fun_internal(min(tt, left), yy, field)

        live = self._live
        if not jump and live is not None and live[0] is field and live[1] == t_end and \
                live[2].t == t and np.array_equal(live[2].y, y):
            # the same stretch, cut by a deadline: go on with the same solver,
            # so that the steps do not depend on where the wall clock cut it
            solver = live[2]
        else:
            h0 = None if self.h is None else min(self.h, t_end - t)
            solver = Radau(fun, t, np.asarray(y, dtype=float), t_end, rtol=1e-12,
                           atol=self.sc, max_step=self.max_step,
                           first_step=h0 if h0 and h0 > 0 else None)
        attempts = 0
        self.t_reached = t
        while solver.status == "running":
            attempts += 1
            if out_of_budget(attempts, max_steps, deadline, solver.t, t_end):
                break
            msg = solver.step()
            if solver.status == "failed":
                raise SolverError(f"dense Radau: {msg} at t={solver.t:.6g} s")
            self.nsteps += 1
            if on_step is not None:
                on_step(solver.t_old, solver.t, _ScipyStep(solver.dense_output(),
                                                           solver.t_old, solver.t))
            self.t_reached = solver.t
            self.h = solver.step_size if solver.step_size else self.h
        if solver.status == "finished":
            self.t_reached = t_end
            self._live = None
        else:
            self._live = (field, t_end, solver)
        return solver.y, fun(solver.t, solver.y)


class _ScipyStep:
    """One scipy step's dense output as a function of the step fraction tau."""

    __slots__ = ("d", "t0", "h")

    def __init__(self, d, t0, t1):
        self.d, self.t0, self.h = d, t0, t1 - t0

    def __call__(self, tau):
        tau = np.atleast_1d(np.asarray(tau, dtype=float))
        return np.asarray(self.d(self.t0 + tau * self.h)).T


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
    method : "radau" (Radau IIA, order 2 stages - 1; the default for a
        uniform field) or "ros34pw2" (the Rosenbrock-W method the node's
        Stepper uses; the default, and the only choice, for a field that
        varies in space, :class:`mml_sim.fields.SpatialField`)
    stages : Radau IIA stages, odd (3: order 5, 5: order 9, 7: order 13)
    fixed_step : Radau IIA only: steps of exactly this size (s), no error
        control (the Newton iteration still converges to rtol); for
        convergence studies
    kernel : Radau IIA only: the compiled Newton iteration (True; None = when
        built, the default) or its numpy reference (False); same results
        to rounding

    Returns
    -------
    Solution
    """
    dense_model = bool(getattr(model, "dense", False))
    if not (isinstance(model, ChainModel) or dense_model):
        raise ValueError("model: expected a ChainModel (or a dense model of .hydro)")
    try:
        t0, t1 = (float(v) for v in t_span)
    except (TypeError, ValueError):
        raise ValueError(f"t_span: expected (t0, t1), got {t_span!r}") from None
    if not (np.isfinite(t0) and np.isfinite(t1) and t1 > t0):
        raise ValueError(f"t_span: need finite t1 > t0, got {t_span!r}")
    if not callable(field):
        raise ValueError("field: must be callable field(t) -> (Bx, By)")
    spatial = getattr(field, "at", None) is not None
    if method is None:
        method = "ros34pw2" if spatial else "radau"
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    if dense_model:
        if spatial or method != "radau" or fixed_step is not None or kernel is not None:
            raise ValueError("a dense (hydrodynamic) model integrates with scipy's Radau: "
                             "uniform field, method='radau', no fixed_step or kernel")
    if spatial and method != "ros34pw2":
        raise ValueError("a field that varies in space (fields.SpatialField) integrates with "
                         "method='ros34pw2' (the compiled Radau kernel takes a uniform field)")
    y0 = model.straight_state() if y0 is None else model.check_state(y0, "y0")
    te = None
    if t_eval is not None:
        te = np.asarray(t_eval, dtype=float)
        if te.ndim != 1 or np.any(np.diff(te) < 0) or (te.size and (te[0] < t0 or te[-1] > t1)):
            raise ValueError("t_eval: must be sorted and within t_span")
    # breakpoints closer than rounding to an end would make empty intervals
    tiny = 1e-12 * max(1.0, abs(t0), abs(t1))
    bps = sorted(b for b in {float(b) for b in breakpoints if t0 < b < t1} |
                 set(_field_breakpoints(field, t0, t1)) if t0 + tiny < b < t1 - tiny)
    if dense_model:
        core = DenseCore(model, rtol, atol, max_step, None)
    elif method == "radau":
        from .radau import RadauCore
        core = RadauCore(model, rtol, atol, max_step, None, stages, fixed_step, kernel)
    else:
        if fixed_step is not None:
            raise ValueError("fixed_step: only with method='radau'")
        if kernel is not None:
            raise ValueError("kernel: only with method='radau'")
        core = _Core(model, rtol, atol, max_step, None)
    nfev0, nlu0 = model.nfev, model.nlu
    ts, ys = [t0], [model.to_internal(y0)]
    dense: list[tuple] = []

    def on_step(ta, tb, poly):
        if te is None:
            ts.append(tb)
            ys.append(poly(1.0)[0])
        else:
            dense.append((ta, tb, poly))

    if method == "ros34pw2":
        def on_step_ros(ta, ya, ga, tb, yb, gb):
            on_step(ta, tb, _HermiteStep(ya, ga, yb, gb, tb - ta))
        cb = on_step_ros
    else:
        cb = on_step
    y = model.to_internal(y0)
    t = t0
    for tb in bps + [t1]:
        y, _ = core.step_to(t, y, tb, field, g=None, on_step=cb)
        t = tb
        if not np.all(np.isfinite(y)):
            raise SolverError(f"non-finite state at t={t:.6g} s")
    if te is not None:
        T, Y = te, _dense_eval(dense, te, model.to_internal(y0))
    else:
        T, Y = np.array(ts), np.array(ys)
    Y = model.to_si(Y)
    Bs = np.array([np.asarray(field(tt), dtype=float) for tt in T]).reshape(-1, 2)
    return Solution(T, Y, Bs, core.nsteps, core.nrejected, model.nfev - nfev0,
                    model.nlu - nlu0, model)


class _HermiteStep:
    """Cubic Hermite interpolant of one ROS34PW2 step (third order)."""

    __slots__ = ("ya", "ga", "yb", "gb", "h")

    def __init__(self, ya, ga, yb, gb, h):
        self.ya, self.ga, self.yb, self.gb, self.h = ya, ga, yb, gb, h

    def __call__(self, tau):
        s = np.atleast_1d(np.asarray(tau, dtype=float))[:, None]
        h00 = 2 * s ** 3 - 3 * s ** 2 + 1
        h10 = s ** 3 - 2 * s ** 2 + s
        h01 = -2 * s ** 3 + 3 * s ** 2
        h11 = s ** 3 - s ** 2
        return h00 * self.ya + h10 * self.h * self.ga + h01 * self.yb + h11 * self.h * self.gb


def _dense_eval(steps, te, y0):
    """Evaluate the accepted steps' interpolants at the times te."""
    out = np.empty((te.size, y0.size))
    if not steps:
        out[:] = y0
        return out
    tb = np.array([s[1] for s in steps])
    idx = np.clip(np.searchsorted(tb, te, side="left"), 0, len(steps) - 1)
    for n, (tt, i) in enumerate(zip(te, idx)):
        ta, tB, poly = steps[i]
        if tt <= ta:
            tau = 0.0
        elif tt >= tB:
            tau = 1.0
        else:
            tau = (tt - ta) / (tB - ta)
        out[n] = poly(tau)[0]
    return out


class _Hold:
    """The field held constant."""

    def __init__(self, B):
        self.B = B
        self._zero = np.zeros(2)

    def __call__(self, t):
        return self.B

    def values(self, ts):
        return np.tile(self.B, (len(ts), 1))

    def rate(self, t):
        return self._zero


STEPPER_METHODS = ("radau", "ros34pw2")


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
        if method not in STEPPER_METHODS:
            raise ValueError(f"method: expected one of {STEPPER_METHODS}, got {method!r}")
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
        if getattr(self.model, "dense", False):
            self._core = DenseCore(self.model, self.rtol, self.atol, np.inf, None)
        elif self.method == "radau":
            from .radau import RadauCore
            self._core = RadauCore(self.model, self.rtol, self.atol, np.inf, None)
        else:
            self._core = _Core(self.model, self.rtol, self.atol, np.inf, None)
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
        Bv = np.asarray(B, dtype=float).reshape(-1)[:2]
        if Bv.shape != (2,) or not np.all(np.isfinite(Bv)):
            raise ValueError(f"B: expected two finite components, got {B!r}")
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
