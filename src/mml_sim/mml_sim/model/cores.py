"""The integrator cores, and the one place a core is chosen.

Three cores advance a swimmer's internal state (positions in units of the
segment length, see ChainModel.to_internal):

* ``RadauCore`` (:mod:`.radau`): Radau IIA collocation on the banded chain,
  each attempted step one call of the compiled kernel; the default, also
  for a field that varies in space (compiled for one linear in space, the
  numpy attempt with the spatial forces for any other: ~10x fewer steps
  than ROS34PW2 at the same accuracy), near a side wall and with a flow or
  a head force (compiled; a drag law or forcing term the kernel has no
  form of runs on the numpy attempt).
* ``RosenbrockCore``: the Rosenbrock-W method ROS34PW2 (Rang & Angermann
  2005: 4 stages, order 3, embedded order 2, L-stable, stiffly accurate).
  A W-method keeps its order with *any* matrix in place of the Jacobian,
  which lets it use the cheap, banded

      W = R(q_n) - h gamma J_f(q_n)

  where R is the drag (resistance) matrix and J_f the exact Jacobian of the
  magnetic and elastic torques (tridiagonal): the stiff part of the ODE
  R(q) q' = f(q, t) is exactly this; the variation of R with the shape is
  not stiff.  Each step costs 4 banded velocity solves and one banded
  factorisation, O(N), and no Newton iteration (a cheap step, but order 3:
  ~50x the steps of Radau IIA at the drift's 1e-4).
* ``DenseCore``: scipy's Radau IIA for a model with a dense resistance
  (the hydrodynamic interactions of :mod:`.hydro`).

The contract every core keeps (tests/test_integrator_cores.py holds each to
it):

* ``Core(model, rtol, atol, max_step, first_step)`` (RadauCore takes its
  stages, fixed step and kernel choice after these);
* ``step_to(t, y, t_end, field, g=None, on_step=None, *, jump=None,
  deadline=None, max_steps=None) -> (y, g)``: advance the internal state
  ``y`` from ``t`` to exactly ``t_end``.  The field must be smooth on the
  open interval (t, t_end); at ``t_end`` it is seen from the left.  ``g``
  is the velocity at (t, y) if the caller has it.  ``jump``: True restarts
  at t (the input jumps there), False continues the previous call (smooth
  across t), None lets the core decide.  ``deadline`` (time.monotonic
  seconds): return early after an accepted step once it has passed;
  calling again from ``t_reached`` with ``jump=False`` takes the same steps
  as one call would.  ``max_steps``: SolverError after that many attempts
  in one call.  A step-size underflow or a failed factorisation raises
  SolverError.  The returned ``g`` is the velocity at (t_end, y): exact for
  RosenbrockCore and DenseCore, Radau IIA's last stage (converged to its
  Newton tolerance) for RadauCore;
* after every accepted step ``on_step(t0, t1, step)``, where ``step(tau)``
  (tau an array in [0, 1]) gives the states (len(tau), n) at
  t0 + tau (t1 - t0): the core's own dense output, ``step(1.0)[0]`` the
  step's end state;
* attributes ``t_reached`` (where the last call stopped), ``nsteps`` and
  ``nrejected`` (accepted and rejected steps so far).
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from .chain import ChainModel
from .stepping import (SolverError, check_tolerances, error_scale, first_step, out_of_budget,
                       scaled_rms)

__all__ = ["METHODS", "ROS34PW2", "RosenbrockCore", "DenseCore", "make_core"]

METHODS = ("radau", "ros34pw2")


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


class RosenbrockCore:
    """Adaptive ROS34PW2 (a Rosenbrock-W method, see the module's docstring)
    on the internal state of a ChainModel."""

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

        The contract of the module's docstring; the dense output of a step
        is the cubic Hermite interpolant of its ends (a one-step method
        without a predictor: a jump only means that g is evaluated afresh).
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
                    on_step(t, t_new, _HermiteStep(y, g, y_new, g_new, t_new - t))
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
    on ``model.fun_internal``, with the model's ``newton_jacobian`` where it
    has one (the resistance frozen) or scipy's finite differences, the same
    absolute error scale as the banded cores and the module's contract.  A call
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
            nj = getattr(self.m, "newton_jacobian", None)
            jac = None if nj is None else (lambda tt, yy: nj(min(tt, left), yy, field))
            solver = Radau(fun, t, np.asarray(y, dtype=float), t_end, rtol=1e-12,
                           atol=self.sc, max_step=self.max_step,
                           first_step=h0 if h0 and h0 > 0 else None, jac=jac)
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


def make_core(model, method: str | None = None, rtol: float = 1e-6, atol=1e-9,
              max_step: float = np.inf, *, spatial: bool = False, stages: int = 5,
              fixed_step: float | None = None, kernel: bool | None = None):
    """The core for ``model`` (the one place a core is chosen): DenseCore for
    a dense (hydrodynamic) model, otherwise ``method`` -- "radau" (the
    default) or "ros34pw2"; a field that varies in space (``spatial``)
    takes either (Radau IIA compiled for one linear in space, else
    through its numpy attempt).  ``stages``,
    ``fixed_step`` and ``kernel`` are Radau IIA's (see integrate())."""
    if method is None:
        method = "radau"
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    if getattr(model, "chart", None) is not None:
        # the 3D chain: Radau IIA in each step's body chart; atol, like the
        # planar cores' internal units, relative to the swimmer's length and
        # to 1 rad
        if spatial or method != "radau" or fixed_step is not None or kernel is not None:
            raise ValueError("the 3D chain integrates with Radau IIA in its body chart: "
                             "uniform field, method='radau', no fixed_step or kernel")
        from .radau import RadauODECore
        sc = model.error_scale(rtol) * (1.0 + float(atol) / rtol)
        return RadauODECore(model, rtol, atol, max_step, None, stages=3, sc=sc)
    if getattr(model, "dense", False):
        if spatial or method != "radau" or fixed_step is not None or kernel is not None:
            raise ValueError("a dense (hydrodynamic) model integrates with scipy's Radau: "
                             "uniform field, method='radau', no fixed_step or kernel")
        return DenseCore(model, rtol, atol, max_step, None)
    if spatial and kernel:
        raise ValueError("kernel: the compiled kernel takes a uniform field; a field that "
                         "varies in space integrates with the numpy Radau IIA attempt "
                         "(kernel=None or False) or method='ros34pw2'")
    if method == "radau":
        from .radau import RadauCore
        return RadauCore(model, rtol, atol, max_step, None, stages, fixed_step, kernel)
    if fixed_step is not None:
        raise ValueError("fixed_step: only with method='radau'")
    if kernel is not None:
        raise ValueError("kernel: only with method='radau'")
    return RosenbrockCore(model, rtol, atol, max_step, None)
