"""The paper's own form of the equations of motion, for cross-checks.

``LiteralEq10`` assembles the paper's own form, eq. 10: 3N unknowns
(x_i', y_i', theta_i'), 2 force rows, N subsystem torque rows and the
2(N-1) differentiated constraints (eq. 9), dense.  It is written from the
main text, not from Appendix A, whose typos it corrects:

* eq. 5 / App. A: the rotational drag term is ``-eta l^3/3 theta'`` (the drag
  opposes rotation); App. A's T rows mix both signs.
* eq. 8: the spring at joint k acts on the subsystem k..N with torque
  ``-kappa (theta_k - theta_{k-1})``, so the balance reads
  ``sum(T^h + T^m) - kappa (theta_k - theta_{k-1}) = 0``.
* App. A's F_1, F_2 use ``Ms`` where ``M l_i`` belongs (eq. 7) and sum from
  i = 1, taking in the non-magnetic head; here each sum runs over the
  magnetic segments with their own ``M_i l_i``.
* eq. 9's second line: d/dt (l sin theta) = l cos theta theta', so
  ``y_{i+1}' - y_i' - l_i cos(theta_i) theta_i' = 0``.
* App. A labels F_{x,y'} twice and T_{x'} twice (the second is T_{y'}).

It works in the internal units of :class:`.chain.ChainModel`.
"""
from __future__ import annotations

import numpy as np

from .chain import ChainModel, _units
from .forces import Drag
from .params import SwimmerParams

__all__ = ["LiteralEq10"]


class LiteralEq10:
    """The paper's eq. 10, A(X) X' = F0 + F1 Bx + F2 By, with 3N unknowns.

    State (SI): ``Y = (x_1..x_N, y_1..y_N, theta_1..theta_N)``.  Every
    segment is a straight piece with uniform drag (eq. 4-5); rigid joints
    are not representable here (use ``ChainModel``).  Dense: a solve costs
    O(N^3).  Used as an independent cross-check and as the benchmark
    baseline.
    """

    def __init__(self, params: SwimmerParams, drag: Drag | None = None):
        if np.any(params.rigid_joints):
            raise ValueError("params: LiteralEq10 has no rigid joints (kappa=inf)")
        self.params = params
        self.units = u = _units(params)
        self.N = params.n_segments
        self.l = params.lengths / u.L
        # each segment's resistance about its first end from the same drag
        # law (forces.body_resistance; every segment is its own body here):
        # eq. 4-5's l xi, l eta, l^2/2 eta, l^3/3 eta for RFT
        chain = ChainModel(params, drag)
        if chain.position_dependent:
            raise ValueError("drag: the literal eq. 10 has constant coefficients; this drag "
                             "depends on position")
        D = chain.D
        if np.any(D[:, 0, 1]) or np.any(D[:, 0, 2]):
            raise ValueError("drag: eq. 10's form needs a drag without tangential-normal "
                             "coupling (K = xi e e^T + eta n n^T)")
        self.d_par, self.d_perp = D[:, 0, 0], D[:, 1, 1]
        self.d_1, self.d_2 = D[:, 1, 2], D[:, 2, 2]
        self.ml = params.magnetization * params.lengths / u.torque
        self.kap = params.kappa / u.torque
        self.nfev = 0

    def from_reduced(self, y: np.ndarray) -> np.ndarray:
        """Full SI state from a reduced one (x_1, y_1, theta_1..theta_N) via eq. 1."""
        y = np.asarray(y, dtype=float)
        th = y[2:]
        l = self.params.lengths
        x = y[0] + np.r_[0.0, np.cumsum(l * np.cos(th))[:-1]]
        yy = y[1] + np.r_[0.0, np.cumsum(l * np.sin(th))[:-1]]
        return np.r_[x, yy, th]

    def system(self, Yi: np.ndarray):
        """A, F0, F1, F2 of eq. 10 in internal units for internal state Yi."""
        N = self.N
        x, y, th = Yi[:N], Yi[N:2 * N], Yi[2 * N:]
        c, s = np.cos(th), np.sin(th)
        l = self.l
        lxi, leta, d1, d2 = self.d_par, self.d_perp, self.d_1, self.d_2
        A = np.zeros((3 * N, 3 * N))
        ix, iy, it = np.arange(N), N + np.arange(N), 2 * N + np.arange(N)
        # eq. 4: F_i = a_xx x' + a_xy y' + a_xt th'  (x comp.) etc., with
        # lxi = l xi, leta = l eta, d1 = l^2/2 eta, d2 = l^3/3 eta
        fxx = -(lxi * c * c + leta * s * s)
        fxy = -(lxi - leta) * s * c
        fxt = d1 * s
        fyx = fxy
        fyy = -(lxi * s * s + leta * c * c)
        fyt = -d1 * c
        # eq. 8, first line: total force = 0
        A[0, ix], A[0, iy], A[0, it] = fxx, fxy, fxt
        A[1, ix], A[1, iy], A[1, it] = fyx, fyy, fyt
        # eq. 5: torque of segment i about x_i, plus the moment of F_i about x_k
        tx = d1 * s                       # -l^2/2 eta (x'.e_perp), x' part
        ty = -d1 * c
        tt = -d2
        up = np.triu(np.ones((N, N)))     # up[k, i] = 1 for i >= k
        dx = (x[None, :] - x[:, None]) * up   # x_i - x_k
        dy = (y[None, :] - y[:, None]) * up
        # (x_i - x_k) x F_i = dx F_iy - dy F_ix
        A[2:2 + N, ix] = up * tx + dx * fyx - dy * fxx
        A[2:2 + N, iy] = up * ty + dx * fyy - dy * fxy
        A[2:2 + N, it] = up * tt + dx * fyt - dy * fxt
        # eq. 9, corrected signs
        r0 = 2 + N
        k = np.arange(N - 1)
        A[r0 + k, k] = -1.0
        A[r0 + k, k + 1] = 1.0
        A[r0 + k, 2 * N + k] = l[:-1] * s[:-1]
        r1 = r0 + N - 1
        A[r1 + k, N + k] = -1.0
        A[r1 + k, N + k + 1] = 1.0
        A[r1 + k, 2 * N + k] = -l[:-1] * c[:-1]
        F0 = np.zeros(3 * N)
        F1 = np.zeros(3 * N)
        F2 = np.zeros(3 * N)
        # subsystem k: sum(T^h + T^m) = kappa (th_k - th_{k-1});  T^m_i = M l_i (c By - s Bx)
        F0[3:2 + N] = self.kap * (th[1:] - th[:-1])
        F1[2:2 + N] = np.cumsum((self.ml * s)[::-1])[::-1]
        F2[2:2 + N] = -np.cumsum((self.ml * c)[::-1])[::-1]
        return A, F0, F1, F2

    def to_internal(self, Y):
        Y = np.array(Y, dtype=float, copy=True)
        Y[:2 * self.N] /= self.units.L
        return Y

    def fun_internal(self, t, Yi, field):
        A, F0, F1, F2 = self.system(Yi)
        Bx, By = field(t)
        self.nfev += 1
        return np.linalg.solve(A, F0 + F1 * Bx + F2 * By)

    def fun(self, t, Y, field):
        """dY/dt (SI)."""
        d = self.fun_internal(t, self.to_internal(Y), field)
        d[:2 * self.N] *= self.units.L
        return d
