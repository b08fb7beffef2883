"""ChainModel's implicit forms, for the Radau IIA core (:mod:`.radau`): the
residual R(Q) K - f(Q, B) of eq. 8 batched over the stages, the simplified
Newton matrix with the drag's shape derivative, its shifted banded
factorisations, and the constants the compiled kernel takes.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg.lapack import zgbtrf, zgbtrs

from .bands import KL, KU
from .forces import magnetic_torque, spring_torques


class ImplicitForms:
    """Part of :class:`.chain.ChainModel` (a mixin: it uses the chain's
    assembly and drag constants)."""

    def resistance_apply(self, yi: np.ndarray, v: np.ndarray) -> np.ndarray:
        """R(q) v: minus the generalised drag force of generalised velocity v.

        Virtual work: a change of theta_b turns body b about x_b and carries
        the bodies after it along by L_b n_b.  ``yi`` and ``v`` (internal
        units) may be (n,) or a batch (s, n); O(N) per state.
        """
        v = np.asarray(v, dtype=float)
        Q = np.asarray(yi, dtype=float).reshape(-1, self.n_state)
        out = self.residual_c(Q, v.reshape(-1, self.n_state), None)
        return out.reshape(v.shape)

    def residual(self, Q: np.ndarray, K: np.ndarray, B: np.ndarray) -> np.ndarray:
        """R(Q) K - f(Q, B): how far K is from the velocity at state Q (eq. 8).

        Batched: ``Q``, ``K`` of shape (s, n), ``B`` of shape (s, 2), internal
        units.  Zero exactly when K = dQ/dt.  The rows are the generalised
        forces: the total force on the chain (2) and the torque on each
        body's angle, i.e. :meth:`resistance_apply` minus the magnetic
        (eqs. 6-7) and spring (eq. 2) torques.  O(N) per row, never a solve.
        """
        B = np.asarray(B, dtype=float)
        return self.residual_c(Q, K, (B[:, 0] + 1j * B[:, 1])[:, None])

    def residual_c(self, Q, K, Bc):
        """:meth:`residual` with the field as complex numbers Bx + i By (s, 1);
        with ``Bc=None``, the drag part R(Q) K alone (:meth:`resistance_apply`).

        Planar vectors are complex numbers here (e_b = exp(i theta_b),
        n_b = i e_b), which about halves the number of array operations: at
        small N that is what a Radau step costs.
        """
        th = Q[:, 2:]
        w = K[:, 2:]
        e = np.exp(1j * th)
        ec = e.conj()
        a = self._iL * w * e                    # L_b w_b n_b
        v = np.cumsum(a, axis=1)                # first-end velocities (eq. 1)
        v -= a
        v += (K[:, 0] + 1j * K[:, 1])[:, None]
        vl = v * ec                             # body frame: (v.e) + i (v.n)
        # the drag from the body-frame resistances (see _drag_constants):
        # minus the force al vl + bec conj(vl) + dw w, minus the torque about
        # x_b Re(conj(dw) vl) + Dww w
        _, dww, al, bec, dw = self.drag_at(Q)
        C = np.cumsum((al * vl + bec * vl.conj() + dw * w) * e, axis=1)
        out = np.empty_like(K)
        tot = C[:, -1]
        out[:, 0] = tot.real                    # total force on the chain
        out[:, 1] = tot.imag
        # plus the moment about x_b of the drag on the bodies after b
        moment = self.Lb[:-1] * ((tot[:, None] - C[:, :-1]) * ec[:, :-1]).imag
        tq = (dw.conj() * vl).real + dww * w
        tq[:, :-1] += moment
        if Bc is not None:
            # minus the applied torques: magnetic (eqs. 6-7) and springs (eq. 2)
            tq -= magnetic_torque(self.mag, e.real, e.imag, Bc.real, Bc.imag)
            tq -= spring_torques(self.kap, th)
        out[:, 2:] = tq
        if Bc is not None and self.forcing:
            out -= self.applied(Q)              # any further loads
        return out

    def newton_setup(self, yi: np.ndarray, B):
        """(velocity, A0, C0) at yi: the velocity and the banded pair with
        R(q) + z C(q) = the reduced form of A0 + z C0, from one assembly.

        A0 is the Newton-Euler matrix at yi; C0 is the exact derivative of
        the residual R(q) v - f(q) with respect to q at (yi, v), v the velocity
        there: the shape derivative of the drag, d(A(theta) u)/d theta with u
        the whole Newton-Euler solution (joint forces included), plus minus
        the torque Jacobian.  Both carry the sparsity of A, so any
        A0 + z C0 (z real or complex) factors in O(N).  Exactness: A(th) U*(th, v)
        equals the generalised drag R(th) v placed in the force/torque rows for
        every th, and U* keeps its velocity part v, so eliminating the joint
        forces turns d(A U)/d th into d(R v)/d q.

        A drag that depends on position enters with its body-frame matrices
        frozen at yi (C0 then holds their rotation only: an approximate
        Newton matrix, which changes the iteration's rate, not its result).
        """
        th = yi[2:]
        c, s = np.cos(th), np.sin(th)
        drag = self.drag_at(yi) if self.position_dependent else None
        A0 = self._assemble(th, cs=(c, s), drag=drag)
        u = self._gbsv(A0.copy(order="F"), *self._loads(yi, B, (c, s)))
        return u[self._q_index], A0, self._shape_jacobian(yi, B, u, c, s, A0, drag)

    def _shape_jacobian(self, yi, B, u, c, s, A0, drag=None):
        """C0 of :meth:`newton_setup` (banded, gbtrf layout like A0): the
        derivative of the assembly's own entries by one complex step of
        every angle (each row's entries depend on its body's angle only)."""
        coef = self._coef if drag is None else self._full_coef(drag[0])
        dtable = self._table(np.asarray(yi[2:], dtype=float) + 1j * self.H_CS, coef)
        dvals = dtable.reshape(-1)[self._sel].imag / self.H_CS
        g = np.bincount(self._rows_vary, dvals * u[self._cols_vary], minlength=self._n)
        C0 = np.zeros_like(A0, order="F")
        flat = C0.reshape(-1, order="F")
        flat[self._flat_dcol] = g
        jd, jl, ju = self.torque_jacobian(yi, B, (c, s))
        flat[self._flat_diag] -= jd[self._body_diag]
        flat[self._flat_low] -= jl
        flat[self._flat_up] -= ju
        return C0

    def factor_shifted(self, A0: np.ndarray, C0: np.ndarray, shifts):
        """LU factors of diag(A0 + z_k C0) for the shifts z_k, as one banded
        complex matrix (the blocks do not couple, so one LAPACK call factors
        them all and one call later solves them all)."""
        n = self._n
        shifts = np.asarray(shifts, dtype=complex)
        k = shifts.size
        ab = np.empty((A0.shape[0], k * n), dtype=complex, order="F")
        blocks = ab.reshape((A0.shape[0], n, k), order="F")    # a view: block i = [..., i]
        np.multiply(C0[:, :, None], shifts, out=blocks)
        blocks += A0[:, :, None]
        lu, piv, info = zgbtrf(ab, KL, KU, overwrite_ab=1)
        self.nlu += 1
        if info != 0:
            raise np.linalg.LinAlgError(f"Newton matrix is singular (gbtrf info={info})")
        return lu, piv, k

    def solve_shifted(self, fac, r: np.ndarray) -> np.ndarray:
        """Solve (A0 + z_k C0) x_k = r_k for generalised forces r (k, n): (k, n)."""
        lu, piv, k = fac
        rhs = np.zeros((k, self._n), dtype=complex)
        rhs[:, 0:2] = r[:, 0:2]
        rhs[:, self._w_index] = r[:, 2:]
        u, info = zgbtrs(lu, KL, KU, rhs.reshape(-1), piv, overwrite_b=1)
        return u.reshape(k, self._n)[:, self._q_index]

    def kernel_constants(self):
        """What the compiled Newton iteration takes of the chain (the layout
        is at the top of _kernel.c): (system size, rows of the angular
        velocities in the solution, the body-frame drag constants al, be,
        dw)."""
        return self._n, self._w_index, self._be, self._al, self._dw

    def step_constants(self):
        """What the compiled whole step (``_kernel.radau_attempt``) takes of
        the chain to assemble A0 and C0 itself (the layout is at read_step in
        _kernel.c): int32 index tables and the float constants (the
        template of constant entries, the coefficient table, the springs'
        diagonal)."""
        nb = self.n_bodies
        dpos = np.empty(nb, dtype=np.int64)
        dpos[self._body_diag] = self._flat_diag
        ints = np.concatenate([[self._n, self._sel.size], self._flat_vary,
                               self._sel // nb, self._sel % nb, self._rows_vary,
                               self._cols_vary, self._flat_dcol, dpos, self._flat_low,
                               self._flat_up]).astype(np.int32)
        floats = np.concatenate([self._tmpl.ravel(order="F"), self._coef.ravel(),
                                 self._kmat_diag]).astype(float)
        return ints, floats

