"""ChainModel's forces in a field that varies in space (beyond the paper):
each magnetic segment feels the field at its own midpoint, the torque
m x B and the gradient force grad(m.B), as generalised forces by virtual
work; the velocity they give.
"""
from __future__ import annotations

import numpy as np


class SpatialForms:
    """Part of :class:`.chain.ChainModel` (a mixin)."""

    # ------------------------------------------------ fields varying in space
    def _spatial_setup(self) -> None:
        """Constants of :meth:`spatial_forces`: each segment's lever on each
        body angle, c[i, k] = d(midpoint of segment i) / d(theta_k) along
        n_k (SI m): the lengths of body k's segments before i, plus half of
        segment i when it belongs to body k."""
        p = self.params
        n, nb = p.n_segments, self.n_bodies
        c = np.zeros((n, nb))
        for i in range(n):
            for j in range(i):
                c[i, self.body_of_segment[j]] += p.lengths[j]
            c[i, self.body_of_segment[i]] += p.lengths[i] / 2
        self._lever = c
        self._m_seg = p.magnetization * p.lengths          # A m^2 per segment

    def spatial_forces(self, yi: np.ndarray, field, t: float):
        """Generalised forces (internal units) of a field that varies in space
        (a :class:`mml_sim.fields.SpatialField`): each magnetic segment i,
        moment m_i = M_i l_i e_i, feels the field B_i at its midpoint p_i --
        the torque m_i x B_i (eqs. 6-7, with B_i for B) on its body -- and the
        force F_i = grad(m_i . B) = G_i^T m_i at p_i, whose generalised force
        is F_i on (x_1, y_1) and F_i . dp_i/dtheta_k on each body angle
        (virtual work; the Newton-Euler system takes generalised forces, its
        mobility matrix is symmetric).  Returns (force (2,), torques (B,))."""
        if not hasattr(self, "_lever"):
            self._spatial_setup()
        u = self.units
        th = yi[2:]
        ths = th[self.body_of_segment]
        e = np.stack([np.cos(ths), np.sin(ths)], 1)          # (N, 2)
        L = self.params.lengths
        x1 = yi[:2] * u.L
        starts = x1 + np.vstack([np.zeros((1, 2)), np.cumsum(L[:-1, None] * e[:-1], 0)])
        mid = starts + 0.5 * L[:, None] * e
        B, G = field.at(t, mid)
        m = self._m_seg[:, None] * e                          # (N, 2)
        tq_seg = m[:, 0] * B[:, 1] - m[:, 1] * B[:, 0]        # e_z . (m x B)
        F = np.einsum("kij,ki->kj", G, m)                    # grad(m . B) = G^T m
        eb = np.stack([np.cos(th), np.sin(th)], 1)
        nb_ = np.stack([-eb[:, 1], eb[:, 0]], 1)              # n_k
        lever = self._lever.T @ F                             # (B, 2): sum_i c_ik F_i
        tq = np.bincount(self.body_of_segment, tq_seg, self.n_bodies) + \
            np.einsum("kj,kj->k", lever, nb_)
        return F.sum(0) / (u.Z * u.L ** 2), tq / u.torque

    def velocity_spatial(self, yi: np.ndarray, field, t: float) -> np.ndarray:
        """dy/dt (internal) in a field that varies in space: its generalised
        forces (:meth:`spatial_forces`) plus the springs of eq. 2."""
        force, tq = self.spatial_forces(yi, field, t)
        th = yi[2:]
        cs = (np.cos(th), np.sin(th))
        g = self.applied(yi)
        return self._solve(th, force + g[:2], tq + self._kmat @ th + g[2:], cs, yi)

    def residual_spatial(self, Q: np.ndarray, K: np.ndarray, field, ts) -> np.ndarray:
        """R(Q) K - f(Q, t) at the stages (s, n) at times ``ts`` in a field
        that varies in space: the drag of :meth:`residual_c` minus the
        generalised forces of :meth:`spatial_forces`, the springs (eq. 2)
        and any ``forcing`` terms (what :meth:`velocity_spatial` solves for,
        so that it is zero exactly when K = dQ/dt)."""
        r = self.residual_c(Q, K, None)
        for i, q in enumerate(Q):
            force, tq = self.spatial_forces(q, field, float(ts[i]))
            r[i, :2] -= force
            r[i, 2:] -= tq + self._kmat @ q[2:]
        if self.forcing:
            r -= self.applied(Q)
        return r

    def gradient_table(self, G) -> np.ndarray:
        """What the compiled Radau step takes of a field B0 + G x (layout at
        read_spatial in _kernel.c): the gradient, the length unit and each
        segment's body, length and offset in its body (internal lengths) and
        moment in internal torque and force units."""
        p, u = self.params, self.units
        m_seg = p.magnetization * p.lengths
        seg = np.stack([self.body_of_segment.astype(float), p.lengths / u.L,
                        self.segment_offset / u.L, m_seg / u.torque,
                        m_seg / (u.Z * u.L ** 2)], 1)
        return np.concatenate([[p.n_segments], np.asarray(G, dtype=float).reshape(4), [u.L],
                               seg.ravel()])

