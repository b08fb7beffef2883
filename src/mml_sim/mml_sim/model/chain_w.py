"""ChainModel's forms for the Rosenbrock-W core (:mod:`.cores`): the exact
Jacobian of the magnetic and spring torques (tridiagonal), its product,
the torques' rate of change with the field, and the banded W matrix
R(q) - h gamma J_f with its solves.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg.lapack import dgbtrf, dgbtrs

from .bands import KL, KU
from .forces import magnetic_torque


class WForms:
    """Part of :class:`.chain.ChainModel` (a mixin)."""

    def torques_rate(self, yi: np.ndarray, dB, cs=None) -> np.ndarray:
        """d(torques)/dt at fixed shape, for a field changing at dB/dt (T/s):
        the magnetic torque is linear in B, so it is that torque of dB."""
        th = yi[2:]
        c, s = (np.cos(th), np.sin(th)) if cs is None else cs
        return magnetic_torque(self.mag, c, s, dB[0], dB[1])

    def jf_apply(self, jac, v: np.ndarray) -> np.ndarray:
        """J_f v for the tridiagonal torque Jacobian ``jac = (diag, low, up)``."""
        jd, jl, ju = jac
        out = jd * v
        if v.size > 1:
            out[:-1] += ju * v[1:]
            out[1:] += jl * v[:-1]
        return out

    def torque_jacobian(self, yi: np.ndarray, B, cs=None):
        """d(torques)/d(theta): diagonal, sub- and super-diagonal.  The
        magnetic torque on body b depends on theta_b only, so one complex
        step of all angles gives its diagonal; the springs' entries are
        their matrix's."""
        thc = np.asarray(yi[2:], dtype=float) + 1j * self.H_CS
        diag = magnetic_torque(self.mag, np.cos(thc), np.sin(thc), B[0], B[1]).imag / self.H_CS
        diag += self._kmat_diag
        return diag, self.kap, self.kap

    def factor_w(self, yi: np.ndarray, B, hgamma: float, cs=None, jac=None):
        """LU factors of W = R(q) - h gamma J_f(q) (banded)."""
        jd, jl, ju = self.torque_jacobian(yi, B, cs) if jac is None else jac
        drag = self.drag_at(yi) if self.position_dependent else None
        ab = self._assemble(yi[2:], hgamma * jd, hgamma * jl, hgamma * ju, cs=cs, drag=drag)
        lu, piv, info = dgbtrf(ab, KL, KU, overwrite_ab=1)
        self.nlu += 1
        if info != 0:
            raise np.linalg.LinAlgError(f"W matrix is singular (gbtrf info={info})")
        return lu, piv

    def solve_w(self, fac, torque: np.ndarray, force=None) -> np.ndarray:
        """Solve W k = (force, torque) for a generalised force (internal units).

        ``force`` (2,) acts at x_1 (the generalised force on x_1, y_1); the
        default is a pure torque.
        """
        lu, piv = fac
        rhs = np.zeros(self._n)
        rhs[self._w_index] = torque
        if force is not None:
            rhs[0:2] = force
        u, info = dgbtrs(lu, KL, KU, rhs, piv, overwrite_b=1)
        return u[self._q_index]
