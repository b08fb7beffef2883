"""Radau IIA collocation on the banded swimmer: high order at O(N) per step.

Why: the drift per cycle is a small second-order effect of the stroke, so
a 1e-4 accuracy on it asks for ~1e-5 on the trajectory.  A third-order
method needs ~450 steps per period for that; the s-stage Radau IIA method
(order 2s - 1, L-stable, stiffly accurate) needs a few tens, so the cost is
in the number of Python-level operations per step, which this module keeps
small and independent of N.

The method (Hairer & Wanner, Solving ODEs II, IV.5 and IV.8), written for
the swimmer's implicit form R(q) q' = f(q, t) (eq. 8) instead of q' = F(q):

* unknowns: the stage velocities K_i, i = 1..s, with stage states
  Q_i = q_0 + h sum_j a_ij K_j;
* equations: the residual R(Q_i) K_i - f(Q_i, t_0 + c_i h) = 0, evaluated for
  all stages in one vectorised O(N) call, never a solve
  (``ChainModel.residual``);
* simplified Newton with one exact matrix per step, taken at the step's
  predicted midpoint (at its start after a restart):
  I (x) R_0 + h A (x) C_0, where C_0 = d(R v - f)/dq.  Diagonalising
  A = T Lambda T^-1 splits it into one real and (s-1)/2 complex systems
  R_0 + h lambda_k C_0, each banded in the Newton-Euler form
  (``ChainModel.newton_setup``); they are stacked as one block-diagonal
  complex banded matrix, so one LAPACK call factors them all and one
  solves them all, O(N) each;
* error estimate: the embedded order-s formula with the extra node 0
  (weight gamma_0 = the real eigenvalue of A), filtered by
  (R_0 + h gamma_0 C_0)^-1 R_0 = (I - h gamma_0 J)^-1 as in RADAU5, so that
  stiff components do not shrink the step;
* dense output: the collocation polynomial through (0, q_0), (c_i, Q_i),
  which also predicts the next step's stages (Newton starting guess).

Each step therefore costs one velocity solve (for the Newton matrix), one
banded factorisation and, per Newton iteration, one batched residual and
one banded solve.  The step size is mostly limited by the Newton
iteration's convergence (the tail turns by up to ~0.5 rad within a step),
so the controller also steers towards ~4 iterations per step.

At small N an iteration in numpy is ~45 array operations whose call
overhead is the whole cost, so the compiled kernel (``_kernel.c``, built
with the package) does one whole attempted step in one call: the
prediction, the Newton matrix and its shape derivative, the banded
factorisations (the real shift in real arithmetic), the simplified Newton
iteration and the error estimate -- in a uniform field or one linear in
space (``fields.LinearGradient``: the kernel evaluates each segment's field,
torque and gradient force), with the paper's drag or a side wall's, and
with a uniform flow or a head force.  Python keeps the step-size control
and the dense output, so both paths share every decision.  The numpy
attempt (``RadauCore._attempt_numpy`` with ``_iterate`` / ``_filter``)
stays the reference the tests hold the kernel to, and serves when the
kernel is not built or the model is outside it (``kernel=False`` chooses
it).
"""

from __future__ import annotations


from functools import lru_cache

import numpy as np
from numpy.polynomial import Polynomial

from .bands import KL, KU
from .chain import ChainModel
from .forces import SideWall
from .stepping import (SolverError, check_tolerances, error_scale, first_step, out_of_budget,
                       scaled_rms)

from .compiled import kernel as _kernel   # the compiled step (_kernel.c), or None
from scipy.linalg.lapack import dgetrf as _dgetrf, dgetrs as _dgetrs, zgetrf as _zgetrf, \
    zgetrs as _zgetrs

__all__ = ["RadauIIA", "radau_iia", "RadauCore"]


class RadauIIA:
    """Coefficients of the s-stage Radau IIA method (s odd), computed exactly
    enough from their definition: the nodes are the zeros of
    d^{s-1}/dx^{s-1} [x^{s-1} (x - 1)^s] (right Radau points, c_s = 1) and
    a_ij = int_0^{c_i} l_j, with l_j the Lagrange basis on the nodes."""

    def __init__(self, s: int):
        s = _stages(s)
        self.s = s
        self.order = 2 * s - 1
        P = Polynomial([0.0, 1.0]) ** (s - 1) * Polynomial([-1.0, 1.0]) ** s
        dP = P.deriv(s - 1)
        c = np.sort(dP.roots().real)
        for _ in range(3):                     # polish the roots (Newton)
            c = c - dP(c) / dP.deriv()(c)
        c[-1] = 1.0
        self.c = c
        k = np.arange(1, s + 1)
        V = c[:, None] ** (k - 1)              # V[i, k] = c_i^(k-1)
        L = np.linalg.inv(V)                   # l_j(x) = sum_k L[k, j] x^(k-1)
        self.A = (c[:, None] ** k / k) @ L
        self.b = self.A[-1].copy()             # stiffly accurate
        self.Ainv = np.linalg.inv(self.A)
        lam, T = np.linalg.eig(self.A)
        real = np.nonzero(np.abs(lam.imag) < 1e-12)[0]
        assert real.size == 1
        self.i_real = int(real[0])
        self.gamma0 = float(lam[self.i_real].real)
        self.pairs = [(int(i), int(j)) for i in np.nonzero(lam.imag > 1e-12)[0]
                      for j in [np.argmin(np.abs(lam - np.conj(lam[i])))]]
        self.lam = lam
        self.T = T
        self.Tinv = np.linalg.inv(T)
        # the decoupled systems: the real eigenvalue first, then one of each
        # complex pair (its conjugate's solution is the conjugate); with
        # dK = T dZ, a pair contributes 2 Re(T_i dz_i)
        sel = [self.i_real] + [i for i, _ in self.pairs]
        self.shifts = lam[sel].astype(complex)
        T_sel = T[:, sel] * np.r_[1.0, 2.0 * np.ones(len(self.pairs))]
        # (T^-1 negated: the Newton right-hand side is minus the residual)
        self.Tinv_re, self.Tinv_im = -self.Tinv[sel].real.copy(), -self.Tinv[sel].imag.copy()
        self.T_re, self.T_im = T_sel.real.copy(), T_sel.imag.copy()
        # embedded order-s solution with the extra node 0 (weight gamma0):
        # sum_i e_i c_i^(k-1) = -gamma0 [k == 1], k = 1..s
        rhs = np.zeros(s)
        rhs[0] = -self.gamma0
        self.e = np.linalg.solve(V.T, rhs)
        self.err_exponent = -1.0 / (s + 1)
        self.c_mid = np.r_[c, 0.5]             # stage times and the step's midpoint
        # dense output: Lagrange basis on (0, c_1..c_s), monomial coefficients
        nodes = np.r_[0.0, c]
        self.dense_coef = np.linalg.inv(nodes[:, None] ** np.arange(s + 1))

    def basis(self, tau) -> np.ndarray:
        """Lagrange weights (len(tau), s+1) of the nodes (0, c) at tau (in steps)."""
        tau = np.atleast_1d(np.asarray(tau, dtype=float))
        return (tau[:, None] ** np.arange(self.s + 1)) @ self.dense_coef


def _stages(s) -> int:
    """The stage count as an int, or ValueError: Radau IIA here needs s odd
    (one real eigenvalue of A for the error estimate's filter)."""
    if not (isinstance(s, (int, np.integer)) and s >= 1 and s % 2 == 1):
        raise ValueError(f"stages: must be an odd integer >= 1, got {s!r}")
    return int(s)


def radau_iia(s: int) -> RadauIIA:
    """The (cached) coefficients for s stages."""
    return _radau_iia(_stages(s))


@lru_cache(maxsize=None)
def _radau_iia(s: int) -> RadauIIA:
    return RadauIIA(s)


class RadauCore:
    """Adaptive Radau IIA integrator on the internal state of a ChainModel.

    The core contract of :mod:`.cores`; a step's dense output is its
    collocation polynomial.
    """

    KAPPA = 0.03       # Newton stops when the predicted remaining error is < KAPPA
    MAX_NEWTON = 7
    # largest step-size factor after a step that took k Newton iterations
    NEWTON_GROWTH = (4.0, 4.0, 4.0, 1.25, 1.0, 0.85, 0.7)

    def __init__(self, model: ChainModel, rtol: float, atol: float,
                 max_step: float, first_step: float | None, stages: int = 5,
                 fixed_step: float | None = None, kernel: bool | None = None):
        check_tolerances(rtol, atol, max_step)
        if kernel and _kernel is None:
            raise ValueError("kernel: the compiled kernel mml_sim.model._kernel is not built")
        if fixed_step is not None and not (np.isfinite(fixed_step) and fixed_step > 0):
            raise ValueError(f"fixed_step: must be > 0, got {fixed_step!r}")
        self.fixed = fixed_step
        # a fixed step has no step-size fallback: give Newton more room
        self.max_newton = self.MAX_NEWTON if fixed_step is None else 4 * self.MAX_NEWTON
        self.m = model
        self.M = radau_iia(stages)
        self.rtol, self.atol, self.max_step = rtol, atol, max_step
        self.h = first_step
        self.sc = error_scale(model, rtol, atol)
        # the Newton iteration and the error filter: compiled (kernel None or
        # True, when built) or the numpy reference (kernel=False); the same
        # arithmetic either way
        if kernel and not model.kernel_ok:
            raise ValueError("kernel: the compiled kernel has no form of this model's drag law "
                             "or of one of its forcing terms (kernel=None or False)")
        self.kernel = kernel is not False and _kernel is not None and model.kernel_ok
        if self.kernel:
            self._ictx, self._ctx = _kernel_context(model, self.M, self.sc)
            self._sint, m_floats = model.step_constants()
            kappa = max(self.KAPPA, 10 * np.finfo(float).eps / rtol)
            M = self.M
            self._sdbl = np.concatenate([m_floats, M.A.ravel(), M.Ainv.ravel(),
                                         M.dense_coef.ravel(), M.c_mid, M.e, [M.gamma0],
                                         M.shifts.real, M.shifts.imag, [kappa]])
            self._attempt = self._attempt_kernel
        else:
            self._attempt = self._attempt_numpy
        self.nsteps = 0
        self.nrejected = 0
        self.nnewton = 0
        self._eta = 1.0
        self._nit = 0          # Newton iterations of the last attempt
        self._hacc = self._eacc = None   # last accepted step and its error
        self._prev = None      # (t0, t1, h, dense) of the last accepted step
        self._spc = _EMPTY     # the kernel's segment table of a linear gradient
        self._gtab = None      # (G, its table): the last gradient's

    def _norm(self, x) -> float:
        return scaled_rms(x, self.sc)

    def _first_step(self, g0) -> float:
        """A first step from the velocity scale, at least 1e-8 s."""
        return first_step(g0, self.sc, 1e-8)

    def _grow(self, h: float, en: float, accepted: bool) -> float:
        """Step-size factor: the error's own prediction, and on accepted steps
        Gustafsson's predictive controller (as RADAU5), which looks at the
        last two accepted errors and keeps the step from oscillating around
        the tolerance."""
        x = self.M.err_exponent
        en = max(en, 1e-10)
        grow = min(4.0, max(0.2, 0.9 * en ** x))
        if accepted:
            if self._hacc is not None:
                gus = 0.9 * (h / self._hacc) * (en * en / self._eacc) ** x
                grow = min(grow, min(4.0, max(0.2, gus)))
            self._hacc, self._eacc = h, max(1e-2, en)
            # On this problem the step is mostly limited by the Newton
            # iteration (the frozen matrix drifts from the stages' own as h
            # grows), not by the error: steer towards ~4 iterations rather
            # than grow into a failed iteration (which costs a whole step).
            grow = min(grow, self.NEWTON_GROWTH[min(self._nit, len(self.NEWTON_GROWTH) - 1)])
        return grow

    def _poly(self, t):
        """The previous step's collocation polynomial if it ends at t, else None."""
        p = self._prev
        return p[3] if p is not None and p[1] == t else None

    def step_to(self, t: float, y: np.ndarray, t_end: float, field,
                g: np.ndarray | None = None, on_step=None, *, jump: bool | None = None,
                deadline: float | None = None, max_steps: int | None = None):
        """Advance from t to t_end (see the class docstring); returns (y, g).

        ``jump``: True restarts at t (the input jumps there), False continues
        the previous step's polynomial (the input is smooth across t), None
        compares the field on both sides of t.  ``deadline`` (time.monotonic
        seconds): return early, after an accepted step, once it has passed;
        ``self.t_reached`` tells where the call stopped, and calling again
        from there with ``jump=False`` gives the same steps as one call.
        ``max_steps``: SolverError after that many attempted steps in this
        call (a solver that no longer advances is a failure).
        """
        M = self.M
        s = M.s
        h_min = 1e-14 * max(1.0, abs(t_end))
        # a field that varies in space: a linear one on the compiled step
        # (its segment table, made once per gradient), any other on the
        # numpy attempt with its forces
        attempt = self._attempt
        self._spc = _EMPTY
        if getattr(field, "at", None) is not None:
            if self.kernel and getattr(field, "linear", False):
                G = np.asarray(field.G, dtype=float)
                if self._gtab is None or not np.array_equal(self._gtab[0], G):
                    self._gtab = (G.copy(), self.m.gradient_table(G))
                self._spc = self._gtab[1]
            else:
                attempt = self._attempt_numpy
        # a Newton failure on the first attempt may be an undeclared jump
        entry = jump is None
        attempts = 0
        if jump:
            self._prev = None
        if self.h is None:
            self.h = self._first_step(self._velocity(y, field, t))
        if jump is None and self._poly(t) is not None:
            # the input jumps here: extrapolating across it predicts nothing
            # (a smooth field changes by ~1e-17 T over one ulp of t)
            before = np.asarray(field(np.nextafter(t, -np.inf)), dtype=float)
            after = np.asarray(field(t), dtype=float)
            if np.abs(after - before).max() > 1e-9 * np.abs(after).max() + 1e-15:
                self._prev = None
                self.h = min(self.h, self._first_step(self._velocity(y, field, t)))
        self.t_reached = t
        while t < t_end:
            attempts += 1
            if out_of_budget(attempts, max_steps, deadline, t, t_end):
                break
            h = min(self.h if self.fixed is None else self.fixed, self.max_step, t_end - t)
            if t_end - (t + h) < 1e-12 * max(1.0, abs(t_end)):
                h = t_end - t
            last = h == t_end - t
            # the stage times and the midpoint; the last node from the left
            # (the field may jump at the step's end)
            ts = t + M.c_mid * h
            ts[s - 1] = np.nextafter(t + h, -np.inf)
            Bs = _field_values(field, ts)
            poly = self._poly(t)
            try:
                ok, K, nodes, en, g = attempt(t, y, h, Bs, poly, g, field)
            except np.linalg.LinAlgError as exc:
                raise SolverError(str(exc)) from None
            if not ok and self.fixed is not None:
                raise SolverError(f"Newton failure with the fixed step {h:.3g} s at t={t:.6g} s")
            if not ok:
                self.nrejected += 1
                self.h = h * 0.5
                if entry:
                    self._prev = None     # maybe a jump of the input: restart cleanly
                if self.h < h_min:
                    raise SolverError(f"Newton failure / step size underflow at t={t:.6g} s")
                continue
            y_new = nodes[-1]
            if en <= 1.0:
                t_new = t_end if last else t + h
                dense = _Dense(M, nodes)
                if on_step is not None:
                    on_step(t, t_new, dense)
                self._prev = (t, t_new, t_new - t, dense)
                t, y, g = t_new, y_new, K[-1]
                self.t_reached = t
                self.nsteps += 1
                entry = False
                grow = self._grow(h, en, accepted=True)
                if self.fixed is None and (not last or grow < 1.0):
                    self.h = h * grow
            else:
                self.nrejected += 1
                self.h = h * self._grow(h, en, accepted=False)
                if self.h < h_min:
                    raise SolverError(f"step size underflow at t={t:.6g} s")
        if g is None:
            g = self._velocity(y, field, np.nextafter(t, -np.inf))
        return y, g

    def _velocity(self, y, field, t):
        """The velocity at (t, y) (internal units), in a uniform field or one
        that varies in space."""
        if getattr(field, "at", None) is not None:
            return self.m.velocity_spatial(y, field, t)
        return self.m.velocity_internal(y, np.asarray(field(t), dtype=float))

    def _attempt_numpy(self, t, y, h, Bs, poly, g, field):
        """One attempted step from (t, y) with step h: the prediction (or a
        restart), the Newton matrix, simplified Newton and the error
        estimate.  Returns (converged, K, the nodes (y, Q_1..Q_s) of the
        collocation polynomial, scaled error, the velocity at (t, y)).  ``Bs``: the field at the stage times and the midpoint;
        ``poly``: the previous step's polynomial ending at t, or None.  The
        reference for the compiled ``_attempt_kernel``."""
        m, M = self.m, self.M
        s = M.s
        spatial = getattr(field, "at", None) is not None
        if poly is None:
            # a restart: the velocity at t from the right, the Newton
            # matrix at the step's start, a constant first guess
            g0, A0, C0 = m.newton_setup(
                y, self._matrix_field(field, t, y, np.asarray(field(t), dtype=float)))
            if spatial:
                g0 = m.velocity_spatial(y, field, t)
            yJ = y
            K = np.tile(g0, (s, 1))
        else:
            # continuing: f(t, y) is the last stage velocity (FSAL) but
            # at the start of a call (the input may have jumped at t),
            # and the Newton matrix is taken at the predicted
            # midpoint, which halves its distance to the stages' own
            g0 = g if g is not None else self._velocity(y, field, t)
            pred = poly(1.0 + M.c_mid * (h / self._prev[2]))
            K = (M.Ainv @ (pred[:-1] - y)) / h
            yJ = pred[-1]
            _, A0, C0 = m.newton_setup(yJ, self._matrix_field(field, t + h / 2, yJ, Bs[s]))
        fac = m.factor_shifted(A0, C0, h * M.shifts)
        if spatial:
            ts = t + M.c[:s] * h
            ts[s - 1] = np.nextafter(t + h, -np.inf)
            Bc = _SpatialStages(field, ts)
        else:
            Bc = (Bs[:s, 0] + 1j * Bs[:s, 1])[:, None]
        ok, K, Q = self._newton(y, h, K, Bc, fac)
        en = 0.0
        if ok and self.fixed is None:         # (a fixed step: no error control)
            en = self._estimate(fac, y, yJ, h, g0, K, poly is None, field, t)
        return ok, K, np.vstack([y, Q]), en, g0

    def _matrix_field(self, field, t, y, B):
        """The uniform field the Newton matrix is taken in: B itself, or for
        a field that varies in space the field at the chain's first end
        (its torque Jacobian then leaves out the gradient: an approximate
        Newton matrix, which changes the iteration's rate, not its result)."""
        if getattr(field, "at", None) is None:
            return B
        Bx, _ = field.at(t, (y[:2] * self.m.units.L).reshape(1, 2))
        return np.asarray(Bx[0], dtype=float)

    def _attempt_kernel(self, t, y, h, Bs, poly, g, field):
        """:meth:`_attempt_numpy` in one call of the compiled kernel."""
        m, M = self.m, self.M
        s, ns = M.s, m.n_state
        restart = poly is None
        flags = ((0 if g is None else 1) | (2 if restart else 0)
                 | (4 if self.fixed is None else 0))
        B0 = 0j
        if restart or g is None:
            b = field(t)
            B0 = complex(float(b[0]), float(b[1]))
        gb = np.empty(ns) if g is None else np.array(g, dtype=float)
        K = np.empty((s, ns))
        nodes = np.empty((s + 1, ns))
        nodes[0] = y
        prev = _EMPTY if restart else poly.nodes
        ratio = 1.0 if restart else h / self._prev[2]
        status, en, nit, eta, nsolve = _kernel.radau_attempt(
            self._ictx, self._ctx, self._sint, self._sdbl, y, h,
            # (B (s + 1, 2) C-ordered is the complex Bx + i By the kernel reads)
            np.ascontiguousarray(Bs, dtype=float), B0, prev, ratio, gb, flags,
            self._eta, self.max_newton, K, nodes[1:], self._spc, m.kernel_drag, m.kernel_loads)
        self.nnewton += nit
        self._nit = nit
        m.nfev += nsolve
        if status == 2:
            raise np.linalg.LinAlgError("Newton matrix is singular (banded LU)")
        if status == 3:
            raise ValueError(SideWall.TOUCHING)
        m.nlu += 1
        if status == 0:
            self._eta = eta
        return status == 0, K, nodes, en, gb

    def _estimate(self, fac, y, yJ, h, g0, K, restart, field, t) -> float:
        """Scaled norm of the embedded error estimate (1 = at the tolerance)."""
        M = self.M
        err_raw = (h * M.gamma0) * g0 + h * (M.e @ K)
        err = self._filter(fac, yJ, err_raw)
        en = self._norm(err)
        if en > 1.0 and restart:
            # RADAU5's second estimate where the first may be spoiled by a
            # stiff transient: re-evaluate f at y0 + err.
            g1 = self._velocity(y + err, field, t)
            err_raw = (h * M.gamma0) * g1 + h * (M.e @ K)
            en = self._norm(self._filter(fac, yJ, err_raw))
        return en if np.isfinite(en) else 1e10

    def _filter(self, fac, q, v):
        """(R + h gamma0 C)^-1 R(q) v, the real block of the factored system
        applied to the drag of the raw estimate v (the compiled attempt's
        filter is its twin)."""
        rr = np.zeros((len(self.M.shifts), self.m.n_state))
        rr[0] = self.m.resistance_apply(q, v)
        return self.m.solve_shifted(fac, rr)[0].real

    def _newton(self, y, h, K, Bc, fac):
        """Simplified Newton on the collocation equations; (converged, K, Q).

        The corrections of the frozen-matrix iteration on this problem often
        alternate between small and large, so the rate is measured over two
        iterations where it can be (sqrt(dn_k / dn_{k-2})).
        """
        hA = h * self.M.A
        dns = []
        eta = max(self._eta, 1e-10) ** 0.8
        # below ~10 eps / rtol the corrections are roundoff (as RADAU5)
        kappa = max(self.KAPPA, 10 * np.finfo(float).eps / self.rtol)
        Q = y + hA @ K
        K = np.array(K, dtype=float, order="C")    # both updated in place
        for it in range(self.max_newton):
            dn = self._iterate(Q, K, hA, Bc, fac)
            self.nnewton += 1
            self._nit = it + 1
            verdict, eta = _newton_verdict(dns, dn, it, eta, self.max_newton, kappa)
            if verdict is not None:
                if verdict:
                    self._eta = eta
                return verdict, K, Q
        return False, K, Q

    def _iterate(self, Q, K, hA, Bc, fac) -> float:
        """One Newton iteration: K += dK, Q += hA dK in place; the scaled
        RMS of hA dK (the compiled attempt's iterate() is its twin)."""
        m, M = self.m, self.M
        if isinstance(Bc, _SpatialStages):
            r = m.residual_spatial(Q, K, Bc.field, Bc.ts)
        else:
            r = m.residual_c(Q, K, Bc)
        # transformed corrections: one per real eigenvalue and complex pair
        # (real matrix products only: a complex BLAS product here was
        # measured to slow the next LAPACK call five-fold)
        dz = m.solve_shifted(fac, (M.Tinv_re @ r) + 1j * (M.Tinv_im @ r))
        dK = M.T_re @ dz.real - M.T_im @ dz.imag
        K += dK
        dQ = hA @ dK
        Q += dQ
        return self._norm(dQ)


def _newton_verdict(dns: list, dn: float, it: int, eta: float, max_newton: int, kappa: float):
    """The simplified Newton iteration's decision after iteration ``it``
    (0-based) with scaled correction ``dn`` (appended to ``dns``): (True:
    converged, False: failed, None: go on; the rate estimate eta).

    The corrections of the frozen-matrix iteration on this problem often
    alternate between small and large, so the rate is measured over two
    iterations where it can be (sqrt(dn_k / dn_{k-2}))."""
    if not np.isfinite(dn):
        return False, eta
    dns.append(dn)
    if it >= 1:
        theta = dn / dns[-2] if it == 1 else np.sqrt(dn / dns[-3])
        if theta >= 0.9 or dn / dns[-2] > 2.0:
            return False, eta
        eta = theta / (1.0 - theta)
        # give up early when the rate says it cannot converge in time
        if it >= 2 and theta ** (max_newton - 1 - it) * eta * dn > kappa:
            return False, eta
    # converged: the last correction and the predicted remaining error are
    # both below kappa (the rate from two corrections can be wildly
    # optimistic when the first one was all predictor error)
    if dn <= kappa and (it >= 1 or dn <= 1e-3 * kappa) and eta * dn <= kappa:
        return True, eta
    return None, eta


def _kernel_context(m: ChainModel, M: RadauIIA, sc: np.ndarray):
    """The integer and float constants of the compiled iteration (the layout
    is documented at the top of _kernel.c)."""
    nb, s, k = m.n_bodies, M.s, len(M.shifts)
    n, w_index, be, al, dw = m.kernel_constants()
    ictx = np.r_[nb, s, k, n, 2 * KL + KU + 1, KL, KU, w_index].astype(np.int32)
    bec = np.broadcast_to(np.asarray(be, dtype=complex), (nb,))
    ctx = np.concatenate([m.Lb, al, bec.real, bec.imag, dw.real, dw.imag, m.m2n,
                          m.mag, m.kap,
                          M.Tinv_re.ravel(), M.Tinv_im.ravel(),
                          M.T_re.ravel(), M.T_im.ravel(), sc]).astype(float)
    return ictx, ctx


_EMPTY = np.empty(0)


class _SpatialStages:
    """The stage field of a field that varies in space: the field and the
    stage times (the residual evaluates it at every segment)."""

    __slots__ = ("field", "ts")

    def __init__(self, field, ts):
        self.field, self.ts = field, ts


def _field_values(field, ts) -> np.ndarray:
    """B at the times ts, (len(ts), 2): one vectorised call where offered."""
    values = getattr(field, "values", None)
    if values is not None:
        return np.asarray(values(ts), dtype=float)
    return np.array([np.asarray(field(t), dtype=float) for t in ts])


class _Dense:
    """The collocation polynomial of one step, evaluated at fractions tau;
    ``nodes``: its values at 0 and the stage nodes, (s + 1, n)."""

    __slots__ = ("M", "nodes")

    def __init__(self, M: RadauIIA, nodes):
        self.M = M
        self.nodes = nodes

    def __call__(self, tau):
        return self.M.basis(tau) @ self.nodes


class RadauODECore:
    """Radau IIA on an explicit system y' = f(t, y) with a dense Jacobian,
    each step taken in local coordinates: the RadauCore's method and step
    control (the Newton matrix at the predicted midpoint, the filtered
    embedded estimate, Gustafsson's controller steered towards ~4 Newton
    iterations); the core contract of :mod:`.cores`.

    With R = I and C = -J the planar core's equations are this one's:
    stage residuals K_i - f(t + c_i h, Q_i), Newton systems
    (I - h lambda_k J) dz_k = -(T^-1 r)_k, the error filter
    (I - h gamma0 J)^-1.

    The model offers ``fun_internal(t, y, field)`` and ``chart(y, sc)``:
    local coordinates z about y in which each step is taken (``chart.z0``,
    ``chart.rhs(t, z, field)``, ``chart.rhs_many(ts, Z, field)``,
    ``chart.jacobian(t, z, field)``, ``chart.states(Z)`` back to states,
    ``chart.coords(Y)`` from them, ``chart.scale`` the error scale of z),
    and ``error_scale(rtol)`` (the default ``sc``).  The 3D chain's chart
    is each body's rotation from its orientation at the step's start as a
    rotation vector (:meth:`.chain3d.Chain3D.chart`, a Munthe-Kaas step):
    in quaternion coordinates the stiff directions (the bend and twist of
    each joint) turn with the bodies within a step and the frozen Newton
    matrix soon fails (scipy's Radau, or this core on the quaternions, take
    60-125 steps per period of Table 1's stroke at any tolerance); in the
    chart they stay put, and in the plane the chart's coordinates are the
    planar model's angles."""

    KAPPA = RadauCore.KAPPA
    MAX_NEWTON = RadauCore.MAX_NEWTON
    NEWTON_GROWTH = RadauCore.NEWTON_GROWTH

    def __init__(self, model, rtol: float, atol, max_step: float, first_step: float | None,
                 stages: int = 5, sc: np.ndarray | None = None):
        check_tolerances(rtol, atol, max_step)
        self.m = model
        self.M = radau_iia(stages)
        self.rtol, self.max_step = rtol, max_step
        self.h = first_step
        self.sc = np.asarray(model.error_scale(rtol) if sc is None else sc, dtype=float)
        self.kappa = max(self.KAPPA, 10 * np.finfo(float).eps / rtol)
        self.nsteps = self.nrejected = self.nnewton = self.njac = 0
        self._eta = 1.0
        self._nit = 0
        self._hacc = self._eacc = None
        self._prev = None
        self.t_reached = None

    _grow = RadauCore._grow
    _poly = RadauCore._poly

    def _chart(self, y):
        return self.m.chart(y, self.sc)

    def step_to(self, t: float, y: np.ndarray, t_end: float, field,
                g: np.ndarray | None = None, on_step=None, *, jump: bool | None = None,
                deadline: float | None = None, max_steps: int | None = None):
        """Advance from t to t_end; returns (y, g) (the contract of :mod:`.cores`)."""
        h_min = 1e-14 * max(1.0, abs(t_end))
        entry = jump is None
        attempts = 0
        y = np.asarray(y, dtype=float)
        if jump:
            self._prev = None
        if self.h is None:
            ch = self._chart(y)
            self.h = first_step(ch.rhs(t, ch.z0, field), ch.scale, 1e-8)
        if jump is None and self._poly(t) is not None:
            before = np.asarray(field(np.nextafter(t, -np.inf)), dtype=float)
            after = np.asarray(field(t), dtype=float)
            if np.abs(after - before).max() > 1e-9 * np.abs(after).max() + 1e-15:
                self._prev = None
        self.t_reached = t
        while t < t_end:
            attempts += 1
            if out_of_budget(attempts, max_steps, deadline, t, t_end):
                break
            h = min(self.h, self.max_step, t_end - t)
            if t_end - (t + h) < 1e-12 * max(1.0, abs(t_end)):
                h = t_end - t
            last = h == t_end - t
            poly = self._poly(t)
            try:
                ok, nodes, en = self._attempt(t, y, h, poly, field)
            except np.linalg.LinAlgError as exc:
                raise SolverError(str(exc)) from None
            if not ok:
                self.nrejected += 1
                self.h = h * 0.5
                if entry:
                    self._prev = None
                if self.h < h_min:
                    raise SolverError(f"Newton failure / step size underflow at t={t:.6g} s")
                continue
            if en <= 1.0:
                t_new = t_end if last else t + h
                dense = _Dense(self.M, nodes)
                if on_step is not None:
                    on_step(t, t_new, dense)
                self._prev = (t, t_new, t_new - t, dense)
                t, y = t_new, nodes[-1]
                self.t_reached = t
                self.nsteps += 1
                entry = False
                grow = self._grow(h, en, accepted=True)
                if not last or grow < 1.0:
                    self.h = h * grow
            else:
                self.nrejected += 1
                self.h = h * self._grow(h, en, accepted=False)
                if self.h < h_min:
                    raise SolverError(f"step size underflow at t={t:.6g} s")
        return y, self.m.fun_internal(np.nextafter(t, -np.inf), y, field)

    def _attempt(self, t, y, h, poly, field):
        """One attempted step in the chart about y: (converged, the nodes
        (y, Q_1..Q_s) as states, scaled error)."""
        M = self.M
        s = M.s
        ch = self._chart(y)
        z0 = ch.z0
        g0 = ch.rhs(t, z0, field)
        if poly is None:
            zJ, tJ = z0, t
            K = np.tile(g0, (s, 1))
        else:
            pred = ch.coords(poly(1.0 + M.c_mid * (h / self._prev[2])))
            K = (M.Ainv @ (pred[:-1] - z0)) / h
            zJ, tJ = pred[-1], t + h / 2
        J = ch.jacobian(tJ, zJ, field)
        self.njac += 1
        eye = np.eye(z0.size)
        fac = []
        for k, lam in enumerate(M.shifts):
            # (LAPACK's getrf / getrs: scipy's lu_factor / lu_solve wrappers
            # cost more than these small systems)
            A = eye - (h * lam) * J if k else eye - (h * lam.real) * J
            lu, piv, info = (_zgetrf if k else _dgetrf)(A, overwrite_a=True)
            if info != 0 or not np.all(np.isfinite(lu)):
                raise np.linalg.LinAlgError("Newton matrix is singular")
            fac.append((lu, piv))
        ts = t + M.c * h
        ts[s - 1] = np.nextafter(t + h, -np.inf)
        ok, K, Q = self._newton(ch, z0, h, K, ts, field, fac)
        en = 0.0
        if ok:
            err_raw = (h * M.gamma0) * g0 + h * (M.e @ K)
            err = _dgetrs(*fac[0], err_raw)[0]
            en = scaled_rms(err, ch.scale)
            if en > 1.0 and poly is None:     # RADAU5's second estimate after a restart
                g1 = ch.rhs(t, z0 + err, field)
                err = _dgetrs(*fac[0], (h * M.gamma0) * g1 + h * (M.e @ K))[0]
                en = scaled_rms(err, ch.scale)
            en = en if np.isfinite(en) else 1e10
        return ok, np.vstack([y, ch.states(Q)]), en

    def _newton(self, ch, z0, h, K, ts, field, fac):
        """Simplified Newton on the collocation equations (RadauCore._newton's
        convergence rules); (converged, K, Q)."""
        M = self.M
        hA = h * M.A
        dns = []
        eta = max(self._eta, 1e-10) ** 0.8
        kappa = self.kappa
        Q = z0 + hA @ K
        for it in range(self.MAX_NEWTON):
            r = K - ch.rhs_many(ts, Q, field)
            zr, zi = M.Tinv_re @ r, M.Tinv_im @ r
            dz = np.empty((len(fac), z0.size), dtype=complex)
            dz[0] = _dgetrs(*fac[0], zr[0])[0]          # (real)
            for k in range(1, len(fac)):
                dz[k] = _zgetrs(*fac[k], zr[k] + 1j * zi[k])[0]
            dK = M.T_re @ dz.real - M.T_im @ dz.imag
            K = K + dK
            dQ = hA @ dK
            Q = Q + dQ
            dn = scaled_rms(dQ, ch.scale)
            self.nnewton += 1
            self._nit = it + 1
            verdict, eta = _newton_verdict(dns, dn, it, eta, self.MAX_NEWTON, kappa)
            if verdict is not None:
                if verdict:
                    self._eta = eta
                return verdict, K, Q
        return False, K, Q
