"""The swimmer in three dimensions: the paper's chain with every body free
to turn in space (issue 29, first part).

The planar model (:mod:`.chain`) has one angle per rigid body.  Here each
body carries an orientation in SO(3), stored as a unit quaternion (no
Euler-angle singularity), and the forces are the paper's terms written in
space (:mod:`.forces`):

* drag, eqs. 3-5: resistive-force theory K = xi e e^T + eta (I - e e^T)
  per unit length along each segment (:func:`.forces.axis_tensor_3d`),
  integrated in closed form (the coefficients are constant along a
  segment), plus a rotational drag about each segment's own axis, which the
  line theory has not (``axial_drag``, torque per unit length per rad/s:
  without it a straight tail's spin about its axis would cost nothing);
* magnetic torque, eqs. 6-7: m e x B in a uniform field B = (Bx, By, Bz)
  (:func:`.forces.magnetic_torque_3d`); the moment along each segment's axis;
* springs, eq. 2 generalised: each joint stores 1/2 phi^T K phi for the
  rotation phi of a body relative to its parent, K = diag(twist, bending
  out of the swimming plane, bending in it) (:func:`.forces.spring_torques_3d`).
  The in-plane stiffness is the paper's kappa; for a ribbon w wide (out of
  the plane) and t thick (in it) the out-of-plane bend is (w / t)^2 stiffer
  (E t w^3 / 12 against E w t^3 / 12) and the twist G J / (E w t^3 / 12) =
  2 (1 - 0.63 t / w) / (1 + nu) (a thin strip's J = w t^3 (1 - 0.63 t/w) / 3,
  G = E / (2 (1 + nu))): :func:`ribbon_ratios`.

The balance is the paper's, inertia-free (eq. 8 in space): with the
generalised velocities v = (the head's free end's velocity, each body's
angular velocity), the drag's virtual power is -v^T R(q) v and the loads'
v^T F, so R v = F, a dense (3 + 3B) system (R symmetric positive definite;
the banded form of the planar model is not used here yet).  The state is
(x_1 (3), q_1 .. q_B (4 each, scalar last)); dq/dt = 1/2 (0, w) q.

In the plane (a planar state and a field in the plane) every body's
angular velocity is along z and the velocities are the planar model's
(tested to rounding), so the 3D model reproduces the planar results.

The velocities and the Newton Jacobian are compiled (``_kernel.chain3d``,
and in a step's chart ``_kernel.chain3d_chart``; one call per evaluation,
the numpy methods stay the reference the tests hold it to); the
integrator is Radau IIA in each step's body chart (:func:`simulate3d`,
radau.RadauODECore), or scipy's Radau on the quaternions.  Left for later
(the issue): a compiled Radau step, field gradients and the further loads
in 3D.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from .forces import (axis_tensor_3d, cross, magnetic_torque_3d, spring_torques_3d, _hat,
                     _inv_right_jacobian)
from .params import TABLE1, SwimmerParams
from .compiled import kernel as _kernel   # the compiled velocities (_kernel.c), or None

__all__ = ["Chain3D", "ribbon_ratios", "planar_to_3d", "simulate3d"]

_ZERO3 = np.zeros(3)
POISSON = 0.3          # Permalloy's Poisson ratio (an assumed handbook value)


def ribbon_ratios(width_m: float = TABLE1.w_tail, thickness_m: float = TABLE1.t_tail,
                  poisson: float = POISSON) -> tuple[float, float]:
    """(out-of-plane bending, twist) stiffness over the in-plane bending
    stiffness of a ribbon of that width (out of the plane) and thickness."""
    for name, v in (("width_m", width_m), ("thickness_m", thickness_m)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name}: must be > 0, got {v!r}")
    if not (-1.0 < poisson < 0.5):
        raise ValueError(f"poisson: must lie in (-1, 0.5), got {poisson!r}")
    w, t = width_m, thickness_m
    in_plane = w * t ** 3 / 12.0                   # the paper's J (E J / l = kappa)
    out_of_plane = t * w ** 3 / 12.0
    long, short = max(w, t), min(w, t)
    torsion = long * short ** 3 * (1.0 - 0.63 * short / long) / 3.0   # a thin strip's J_t
    bend = out_of_plane / in_plane
    twist = torsion / (2.0 * (1.0 + poisson)) / in_plane            # G = E / (2 (1 + nu))
    return float(bend), float(twist)


class Chain3D:
    """The head + magnetic tail chain in space.

    Parameters
    ----------
    params : SwimmerParams
        The planar swimmer's parameters; ``kappa`` is the in-plane bending.
    bend_ratio, twist_ratio : float
        Out-of-plane bending and twist stiffness over kappa (default: Table
        1's ribbon, :func:`ribbon_ratios`).
    axial_drag : float or (N,) array
        Rotational drag per unit length about each segment's axis (N s);
        default 4 pi mu a^2, a circular cylinder's of radius a = 0.5 um (the
        tail's half width) in the fluid of
        :func:`.hydro.fluid_viscosity` -- an estimate: it sets the time
        scale of twist only, and nothing in the plane.
    """

    def __init__(self, params: SwimmerParams, bend_ratio: float | None = None,
                 twist_ratio: float | None = None, axial_drag=None):
        if not isinstance(params, SwimmerParams):
            raise ValueError("params: expected a SwimmerParams")
        p = self.params = params
        rb, rt = ribbon_ratios()
        self.bend_ratio = float(rb if bend_ratio is None else bend_ratio)
        self.twist_ratio = float(rt if twist_ratio is None else twist_ratio)
        for name, v in (("bend_ratio", self.bend_ratio), ("twist_ratio", self.twist_ratio)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be > 0, got {v!r}")
        if axial_drag is None:
            from .hydro import fluid_viscosity
            mu = fluid_viscosity(p) if p.n_segments > 1 else float(p.eta[0]) / 4.0
            axial_drag = 4.0 * math.pi * mu * 0.5e-6 ** 2
        ad = np.broadcast_to(np.asarray(axial_drag, dtype=float), (p.n_segments,)).copy()
        if not (np.all(np.isfinite(ad)) and np.all(ad > 0)):
            raise ValueError(f"axial_drag: must be > 0, got {axial_drag!r}")
        self.axial_drag = ad
        n = p.n_segments
        body = np.zeros(n, dtype=int)
        for j, rigid in enumerate(p.rigid_joints):
            body[j + 1] = body[j] + (0 if rigid else 1)
        nb = self.n_bodies = int(body[-1]) + 1
        offset = np.zeros(n)
        for i in range(1, n):
            if body[i] == body[i - 1]:
                offset[i] = offset[i - 1] + p.lengths[i - 1]
        self.body_of_segment = body
        self.segment_offset = offset
        self.body_length = np.bincount(body, p.lengths, nb)
        self.moment = np.bincount(body, p.magnetization * p.lengths, nb)   # eqs. 6-7
        kap = p.kappa[~p.rigid_joints]
        # each joint's K = diag(twist, out-of-plane bend, in-plane bend)
        self.joint_stiffness = np.stack([self.twist_ratio * kap, self.bend_ratio * kap, kap], -1)
        o, l = offset, p.lengths
        self._moments = np.stack([l, ((o + l) ** 2 - o ** 2) / 2, ((o + l) ** 3 - o ** 3) / 3])
        self._spin = np.bincount(body, ad * l, nb)        # spin drag of each body
        self.n_state = 3 + 4 * nb
        self.n_vel = 3 + 3 * nb
        self.nfev = 0
        # the compiled twin of fun / newton_jacobian (_kernel.chain3d), its
        # constants in the kernel's layout; kernel=False keeps numpy
        self.kernel = _kernel is not None
        self._kint = np.r_[nb, n, body].astype(np.int32)
        self._kdbl = np.ascontiguousarray(np.concatenate([
            np.broadcast_to(p.xi, (n,)), np.broadcast_to(p.eta, (n,)), self._moments.ravel(),
            self.body_length, self.moment, self._spin, self.joint_stiffness.ravel()]),
            dtype=float)
        self._kout = np.empty(self.n_state + self.n_state ** 2)

    dims = 3             # the field's components it takes (the planar model: 2)

    # ------------------------------------------------------------ states
    def straight_state(self, x0=(0.0, 0.0, 0.0), theta0: float = 0.0, z0=None) -> np.ndarray:
        """The straight swimmer from x0 along (cos theta0, sin theta0, 0).
        ``x0`` a 3-vector, or (the planar model's call) x0, theta0 -> y0 and
        z0 -> theta0: ``straight_state(x, y, theta)``."""
        if np.ndim(x0) == 0:                 # straight_state(x, y[, theta])
            x0, theta0 = (float(x0), float(theta0), 0.0), (0.0 if z0 is None else float(z0))
        q = Rotation.from_rotvec([0.0, 0.0, theta0]).as_quat()
        return np.r_[np.asarray(x0, dtype=float), np.tile(q, self.n_bodies)]

    def check_state(self, y, name: str = "y") -> np.ndarray:
        y = np.asarray(y, dtype=float)
        if y.shape != (self.n_state,):
            raise ValueError(f"{name}: expected shape ({self.n_state},), got {y.shape}")
        if not np.all(np.isfinite(y)):
            raise ValueError(f"{name}: contains NaN or inf")
        q = y[3:].reshape(self.n_bodies, 4)
        if np.any(np.linalg.norm(q, axis=1) < 1e-6):
            raise ValueError(f"{name}: a zero quaternion")
        return y

    # the state is its own internal form (SI; the integrator cores' interface)
    def to_internal(self, y):
        return np.array(y, dtype=float, copy=True)

    def to_si(self, y):
        return np.array(y, dtype=float, copy=True)

    def segment_quaternions(self, y) -> np.ndarray:
        """Each segment's unit quaternion (N, 4), scalar last."""
        q = np.asarray(y, dtype=float)[3:].reshape(self.n_bodies, 4)
        q = q / np.linalg.norm(q, axis=1, keepdims=True)
        return q[self.body_of_segment]

    def segment_angles(self, y) -> np.ndarray:
        """Each segment's heading in the x-y plane (rad), the planar model's
        angle of its axis' projection."""
        e = self.segment_axes(y)
        return np.arctan2(e[:, 1], e[:, 0])

    def rotations(self, y) -> np.ndarray:
        """Each body's rotation matrix (..., B, 3, 3) (the quaternions
        normalised); y one state (n,) or a batch (..., n)."""
        y = np.asarray(y, dtype=float)
        q = y[..., 3:].reshape(y.shape[:-1] + (self.n_bodies, 4))
        q = q / np.linalg.norm(q, axis=-1, keepdims=True)
        return Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(q.shape[:-1] + (3, 3))

    def segment_axes(self, y) -> np.ndarray:
        """e_i of every segment (N, 3): each body's x axis."""
        return self.rotations(y)[self.body_of_segment, :, 0]

    def segment_starts(self, y) -> np.ndarray:
        """First ends x_i (eq. 1 in space), (N, 3)."""
        e = self.segment_axes(y)
        step = self.params.lengths[:, None] * e
        return np.asarray(y, dtype=float)[:3] + np.cumsum(step, 0) - step

    def head_center(self, y) -> np.ndarray:
        e = self.segment_axes(y)[0]
        return np.asarray(y, dtype=float)[:3] + 0.5 * self.params.lengths[0] * e

    # ------------------------------------------------------------ physics
    def resistance(self, y) -> np.ndarray:
        """R (3 + 3B, 3 + 3B): minus the drag's generalised force is R v.

        The velocity at arc length s' from its body's first end, on a
        segment of body b, is u + sum_{c<b} G_c w_c + s' H_b w_b with
        G_c = -L_c [e_c]_x, H_b = -[e_b]_x (w x e = -[e]_x w).  With each
        body's drag moments A_b, B_b, C_b = sum over its segments of the
        integrals of 1, s', s'^2 times K (eq. 4, constant along a segment)
        and S_b = sum of A over the bodies after b:
            R_uu = sum A,  R_ub = S_b G_b + B_b H_b,
            R_bb = G_b^T S_b G_b + H_b^T C_b H_b (+ the spin about the axis),
            R_cb = G_c^T R_ub for c < b."""
        p = self.params
        nb = self.n_bodies
        R_b = self.rotations(y)
        eb = R_b[:, :, 0]                                         # (B, 3)
        bs = self.body_of_segment
        K = axis_tensor_3d(p.xi, p.eta, eb[bs])                   # eq. 4, (N, 3, 3)
        m = self._moments                                         # (3, N)
        A = np.zeros((nb, 3, 3))
        Bm = np.zeros((nb, 3, 3))
        C = np.zeros((nb, 3, 3))
        np.add.at(A, bs, m[0][:, None, None] * K)
        np.add.at(Bm, bs, m[1][:, None, None] * K)
        np.add.at(C, bs, m[2][:, None, None] * K)
        S = np.zeros_like(A)                                      # sum of A after each body
        S[:-1] = np.cumsum(A[::-1], 0)[::-1][1:]
        H = -_hat(eb)
        G = H * self.body_length[:, None, None]
        Rub = S @ G + Bm @ H                                       # (B, 3, 3)
        GT = np.swapaxes(G, 1, 2)
        Rbb = GT @ S @ G + np.swapaxes(H, 1, 2) @ C @ H
        Rbb += np.einsum("b,bi,bj->bij", self._spin, eb, eb)       # the spin about the axis
        Rcb = np.einsum("cji,bjk->cbik", G, Rub)                   # G_c^T R_ub
        nv = self.n_vel
        R = np.empty((nv, nv))
        R[:3, :3] = A.sum(0)
        R[:3, 3:] = Rub.transpose(1, 0, 2).reshape(3, 3 * nb)
        R[3:, :3] = R[:3, 3:].T
        up = np.triu(np.ones((nb, nb), dtype=bool), 1)
        blocks = np.where(up[:, :, None, None], Rcb, 0.0)
        blocks = blocks + np.swapaxes(blocks, 0, 1).swapaxes(2, 3)
        blocks[np.arange(nb), np.arange(nb)] = Rbb
        R[3:, 3:] = blocks.transpose(0, 2, 1, 3).reshape(3 * nb, 3 * nb)
        return R

    def loads(self, y, B) -> np.ndarray:
        """The generalised force F (3 + 3B): no net force from a uniform
        field and the springs, each body's torque (magnetic + springs); for
        a batch of states (..., n) a batch (..., 3 + 3B)."""
        R_b = self.rotations(y)                                   # (..., B, 3, 3)
        tau = magnetic_torque_3d(self.moment, R_b[..., 0], B)     # (..., B, 3)
        if self.n_bodies > 1:
            tp, tc = spring_torques_3d(self.joint_stiffness, R_b[..., :-1, :, :],
                                       R_b[..., 1:, :, :])
            tau[..., :-1, :] += tp
            tau[..., 1:, :] += tc
        lead = tau.shape[:-2]
        return np.concatenate([np.zeros(lead + (3,)), tau.reshape(lead + (-1,))], -1)

    def velocities(self, y, B) -> np.ndarray:
        """v = (dx_1/dt, w_1 .. w_B) (m/s, rad/s, world frame) in field B (T)."""
        self.nfev += 1
        return np.linalg.solve(self.resistance(y), self.loads(y, B))

    def fun(self, t: float, y, field, frame=None) -> np.ndarray:
        """dy/dt for ``scipy.integrate``; ``field(t) -> (Bx, By[, Bz])`` (T).
        Compiled when the kernel is built and ``self.kernel`` (then
        :meth:`fun_numpy` is the reference).

        ``frame``: None (the lab), or Omega (3,), rad/s: y is the state seen
        from a frame turning at Omega (the lab's at t = 0).  The physics
        there is the lab's rotated (the model is frame invariant, tested),
        with the field rotated back, R(Omega t)^T B(t), and the frame's
        motion taken from every velocity: dx/dt - Omega x x, w - Omega.  For
        a field turning steadily about Omega the problem becomes autonomous
        and the stiff Jacobian stays valid over many steps."""
        if self.kernel:
            return self._compiled(t, y, field, frame, False)[:self.n_state].copy()
        return self.fun_numpy(t, y, field, frame)

    def _compiled(self, t, y, field, frame, jac: bool) -> np.ndarray:
        """_kernel.chain3d's output: dy/dt, then with ``jac`` the Newton
        Jacobian (row major)."""
        self.nfev += 1
        y = np.ascontiguousarray(y, dtype=float)
        if y.shape != (self.n_state,):
            raise ValueError(f"y: expected {self.n_state} values, got shape {y.shape}")
        B = _field3(field, t, frame)
        om = _ZERO3 if frame is None else np.ascontiguousarray(frame, dtype=float)
        out = self._kout[:self.n_state * (self.n_state + 1) if jac else self.n_state]
        try:
            _kernel.chain3d(self._kint, self._kdbl, y, B, om, out, jac)
        except ArithmeticError as exc:
            raise np.linalg.LinAlgError(str(exc)) from None
        return out

    # the integrator cores' interface (radau.RadauODECore): the state is SI
    def fun_internal(self, t: float, y, field) -> np.ndarray:
        return self.fun(t, y, field)

    def error_scale(self, rtol: float, atol: float = 0.0) -> np.ndarray:
        """The integrators' error scale: rtol times the swimmer's length on
        x_1 (m) and rtol on the quaternions, plus atol (the same units)."""
        return np.r_[np.full(3, rtol * float(self.params.lengths.sum())),
                     np.full(4 * self.n_bodies, rtol)] + atol

    def chart(self, y, sc=None) -> "_BodyChart":
        """Local coordinates about y for one integrator step
        (radau.RadauODECore): x_1 and each body's rotation from its
        orientation in y as a rotation vector (in its own frame)."""
        return _BodyChart(self, y, sc)

    def fun_numpy(self, t: float, y, field, frame=None) -> np.ndarray:
        """:meth:`fun` in numpy (the reference of the compiled kernel)."""
        y = np.asarray(y, dtype=float)
        v = self.velocities(y, _field3(field, t, frame))
        q = y[3:].reshape(self.n_bodies, 4)
        w = v[3:].reshape(self.n_bodies, 3)
        dx = v[:3]
        if frame is not None:
            dx = dx - cross(frame, y[:3])
            w = w - np.asarray(frame)
        # dq/dt = 1/2 (w, 0) * q (Hamilton product, scalar last, w in the world frame)
        qv, qs = q[:, :3], q[:, 3:]
        dqv = 0.5 * (qs * w + cross(w, qv))
        dqs = -0.5 * np.sum(w * qv, 1, keepdims=True)
        return np.r_[dx, np.concatenate([dqv, dqs], 1).reshape(-1)]

    def jac(self, t: float, y, field, frame=None) -> np.ndarray:
        """d fun / d y by forward differences (steps 1e-7 of the swimmer's
        length and 1e-7 in each quaternion component); for the Newton
        iteration of an implicit integrator, whose result does not depend
        on it."""
        y = np.asarray(y, dtype=float)
        f0 = self.fun(t, y, field, frame)
        J = np.empty((self.n_state, self.n_state))
        h = np.r_[np.full(3, 1e-7 * float(self.params.lengths.sum())),
                  np.full(4 * self.n_bodies, 1e-7)]
        for j in range(self.n_state):
            yj = y.copy()
            yj[j] += h[j]
            J[:, j] = (self.fun(t, yj, field, frame) - f0) / h[j]
        return J


def _qmul(a, b):
    """Hamilton products of quaternions (..., 4), scalar last."""
    av, aw, bv, bw = a[..., :3], a[..., 3:], b[..., :3], b[..., 3:]
    return np.concatenate([aw * bv + bw * av + cross(av, bv),
                           aw * bw - np.sum(av * bv, -1, keepdims=True)], -1)


def _qexp(phi):
    """The unit quaternions of rotation vectors phi (..., 3)."""
    th = np.sqrt(np.sum(phi * phi, -1, keepdims=True))
    small = th < 1e-4
    f = np.where(small, 0.5 - th * th / 48.0, np.sin(0.5 * th) / np.where(small, 1.0, th))
    return np.concatenate([f * phi, np.cos(0.5 * th)], -1)


def _qlog(q):
    """The rotation vectors (..., 3) of unit quaternions (the shorter way)."""
    v, w = q[..., :3], q[..., 3:]
    sg = np.where(w < 0, -1.0, 1.0)
    v, w = v * sg, w * sg
    sn = np.sqrt(np.sum(v * v, -1, keepdims=True))
    small = sn < 1e-8
    f = np.where(small, 2.0 / np.where(w > 0, w, 1.0),
                 2.0 * np.arctan2(sn, w) / np.where(small, 1.0, sn))
    return f * v


class _BodyChart:
    """A step's local coordinates for the 3D chain (a Munthe-Kaas chart):
    z = (x_1, phi_1 .. phi_B), the state q_b = q_b0 exp(phi_b) (the rotation
    phi_b in body b's frame at the step's start), so that z' = (dx_1/dt,
    J_r(phi_b)^-1 w_b in the body frame) and z0 = (x_1, 0).  In the plane
    phi_b = (0, 0, theta_b - theta_b0): the planar model's angles."""

    def __init__(self, model: Chain3D, y, sc=None):
        self.m = model
        y = np.asarray(y, dtype=float)
        q = y[3:].reshape(model.n_bodies, 4)
        self.q0 = np.ascontiguousarray(q / np.linalg.norm(q, axis=1, keepdims=True))
        self.q0c = self.q0 * np.array([-1.0, -1.0, -1.0, 1.0])
        self.z0 = np.r_[y[:3], np.zeros(3 * model.n_bodies)]
        if sc is None:
            sc = model.error_scale(1e-6)
        sc = np.asarray(sc, dtype=float)
        self.scale = np.r_[sc[:3], np.full(3 * model.n_bodies, float(sc[3:].min()))]

    def states(self, Z):
        Z = np.asarray(Z, dtype=float)
        nb = self.m.n_bodies
        phi = Z[..., 3:].reshape(Z.shape[:-1] + (nb, 3))
        q = _qmul(self.q0, _qexp(phi))
        return np.concatenate([Z[..., :3], q.reshape(Z.shape[:-1] + (4 * nb,))], -1)

    def coords(self, Y):
        Y = np.asarray(Y, dtype=float)
        nb = self.m.n_bodies
        q = Y[..., 3:].reshape(Y.shape[:-1] + (nb, 4))
        q = q / np.linalg.norm(q, axis=-1, keepdims=True)
        phi = _qlog(_qmul(self.q0c, q))
        return np.concatenate([Y[..., :3], phi.reshape(Y.shape[:-1] + (3 * nb,))], -1)

    def _compiled(self, t, z, field, jac: bool, B=None):
        m = self.m
        z = np.ascontiguousarray(z, dtype=float)
        nz = z.shape[-1]
        m.nfev += z.size // nz
        out = np.empty(nz * (nz + 1)) if jac else np.empty(z.shape)
        try:
            _kernel.chain3d_chart(m._kint, m._kdbl, self.q0, z,
                                  _field3(field, t, None) if B is None else B, out, jac)
        except ArithmeticError as exc:
            raise np.linalg.LinAlgError(str(exc)) from None
        return out

    def rhs_many(self, ts, Z, field):
        """rhs at the rows of Z, the i-th at ts[i] (one compiled call)."""
        if not self.m.kernel:
            return np.array([self.rhs_numpy(t, z, field) for t, z in zip(ts, Z)])
        B = np.ascontiguousarray([_field3(field, t, None) for t in ts])
        return self._compiled(None, Z, field, False, B)

    def rhs(self, t, z, field):
        """z' at z (compiled when the model's kernel is; :meth:`rhs_numpy`)."""
        if self.m.kernel:
            return self._compiled(t, z, field, False)
        return self.rhs_numpy(t, z, field)

    def rhs_numpy(self, t, z, field):
        nb = self.m.n_bodies
        y = self.states(z)
        dy = self.m.fun_internal(t, y, field)
        q = y[3:].reshape(nb, 4)
        qc = q * np.array([-1.0, -1.0, -1.0, 1.0])
        wb = 2.0 * _qmul(qc, dy[3:].reshape(nb, 4))[:, :3]        # body-frame w
        phi = z[3:].reshape(nb, 3)
        dphi = np.einsum("bij,bj->bi", _inv_right_jacobian(phi), wb)    # J_r(phi)^-1 w
        return np.r_[dy[:3], dphi.reshape(-1)]

    def jacobian(self, t, z, field):
        """d rhs / dz by forward differences (1e-7 in each phi; nothing
        depends on x_1 in a uniform field); compiled when the kernel is."""
        if self.m.kernel:
            n = z.size
            return self._compiled(t, z, field, True)[n:].reshape(n, n)
        return self.jacobian_numpy(t, z, field)

    def jacobian_numpy(self, t, z, field):
        f0 = self.rhs_numpy(t, z, field)
        n = z.size
        J = np.empty((n, n))
        J[:, :3] = 0.0
        for j in range(3, n):
            zj = z.copy()
            zj[j] += 1e-7
            J[:, j] = (self.rhs_numpy(t, zj, field) - f0) / 1e-7
        return J


def _field3(field, t, frame):
    """B (3,) at t, seen from the frame turning at ``frame`` (or the lab)."""
    B = np.zeros(3)
    b = np.asarray(field(t), dtype=float).reshape(-1)
    B[:b.size] = b
    if frame is not None:
        B = Rotation.from_rotvec(np.asarray(frame) * t).inv().apply(B)
    return B


def newton_jacobian(model: Chain3D, t: float, y, field, frame=None) -> np.ndarray:
    """The Jacobian an implicit integrator's Newton iteration takes for
    :meth:`Chain3D.fun`: the resistance frozen at y (the stiff part -- the
    springs' and the magnetic torque's change with the orientations --
    through R^-1 dF/dq, dF/dq by forward differences of the loads alone,
    no solve per column; the slow change of R with the shape left out),
    and the quaternions' kinematics exact.  One solve instead of the
    n_state + 1 of :meth:`Chain3D.jac`; the result of the iteration does not
    depend on it, its rate does.  Compiled when ``model.kernel`` (the same
    differences; :func:`newton_jacobian_numpy` is the reference)."""
    if model.kernel:
        n = model.n_state
        return model._compiled(t, y, field, frame, True)[n:].reshape(n, n).copy()
    return newton_jacobian_numpy(model, t, y, field, frame)


def newton_jacobian_numpy(model: Chain3D, t: float, y, field, frame=None) -> np.ndarray:
    """:func:`newton_jacobian` in numpy."""
    y = np.asarray(y, dtype=float)
    nb = model.n_bodies
    B = _field3(field, t, frame)
    R = model.resistance(y)
    F0 = model.loads(y, B)
    n = model.n_state
    dF = np.zeros((model.n_vel, n))
    Y = np.tile(y, (n - 3, 1))                  # (the loads do not depend on x)
    Y[:, 3:] += 1e-7 * np.eye(n - 3)
    dF[:, 3:] = ((model.loads(Y, B) - F0) / 1e-7).T
    v = np.linalg.solve(R, F0)
    dv = np.linalg.solve(R, dF)                 # (n_vel, n)
    J = np.zeros((n, n))
    J[:3] = dv[:3]
    q = y[3:].reshape(nb, 4)
    w = v[3:].reshape(nb, 3)
    if frame is not None:
        J[:3, :3] -= _hat(np.asarray(frame, dtype=float))
        w = w - np.asarray(frame, dtype=float)
    for b in range(nb):
        qv, qs = q[b, :3], q[b, 3]
        rows = slice(3 + 4 * b, 7 + 4 * b)
        # dq/dt = 1/2 (w, 0) * q: d/dw and d/dq of fun's expression
        M = np.zeros((4, 3))
        M[:3] = 0.5 * (qs * np.eye(3) - _hat(qv))
        M[3] = -0.5 * qv
        J[rows] = M @ dv[3 + 3 * b:6 + 3 * b]
        Nq = np.zeros((4, 4))
        Nq[:3, :3] = 0.5 * _hat(w[b])
        Nq[:3, 3] = 0.5 * w[b]
        Nq[3, :3] = -0.5 * w[b]
        J[rows, rows] += Nq
    return J


def planar_to_3d(model3d: Chain3D, y_planar) -> np.ndarray:
    """The 3D state of a planar state (x_1, y_1, theta_1 .. theta_B)."""
    y = np.asarray(y_planar, dtype=float)
    q = Rotation.from_rotvec(np.c_[np.zeros((model3d.n_bodies, 2)), y[2:]]).as_quat()
    return np.r_[y[0], y[1], 0.0, q.reshape(-1)]


def simulate3d(model: Chain3D, field, y0, t_span, t_eval=None, rtol: float = 1e-8,
               atol: float | None = None, frame_omega=None, core: str = "chart"):
    """Integrate the 3D chain from y0 over t_span; ``field(t) -> (Bx, By[,
    Bz])``.  Returns a solution with ``.t``, ``.y`` of shape (n_state,
    len(t)) (lab frame; the quaternions normalised), ``.nsteps`` (accepted
    steps; None for scipy's core with t_eval).
    ``atol``: default rtol times the body's length for positions and rtol
    for the quaternions.

    ``core``: "chart" (default) -- Radau IIA (5 stages) in each step's
    body chart (radau.RadauODECore with :meth:`Chain3D.chart`; ~7 steps per
    period of Table 1's stroke at rtol 1e-4), or "scipy" -- scipy's Radau
    on the quaternions with :func:`newton_jacobian` (~125 steps per period
    at any tolerance, see RadauODECore).  ``frame_omega`` (3,), rad/s:
    integrate in the frame turning at it (see :meth:`Chain3D.fun`, scipy's
    core), e.g. a conical field's angular velocity; the states are turned
    back to the lab's."""
    from types import SimpleNamespace
    y0 = np.asarray(y0, dtype=float)
    if y0.shape != (model.n_state,) or not np.all(np.isfinite(y0)):
        raise ValueError(f"y0: expected {model.n_state} finite values")
    if not (0 < rtol < 1):
        raise ValueError(f"rtol: must lie in (0, 1), got {rtol!r}")
    if core not in ("chart", "scipy"):
        raise ValueError(f"core: expected 'chart' or 'scipy', got {core!r}")
    frame = None
    if frame_omega is not None:
        frame = np.asarray(frame_omega, dtype=float).reshape(-1)
        if frame.shape != (3,) or not np.all(np.isfinite(frame)):
            raise ValueError(f"frame_omega: expected three finite numbers, got {frame_omega!r}")
    if frame is None and core == "chart":
        from .radau import RadauODECore
        sc = model.error_scale(rtol) if atol is None else \
            model.error_scale(rtol, np.broadcast_to(np.asarray(atol, dtype=float),
                                                    (model.n_state,)))
        t0, t1 = float(t_span[0]), float(t_span[1])
        c = RadauODECore(model, rtol, 1.0, np.inf, None, stages=5, sc=sc)
        want = None if t_eval is None else np.asarray(t_eval, dtype=float)
        ts, ys = ([t0], [y0]) if want is None or (want.size and want[0] == t0) else ([], [])

        def on_step(ta, tb, dense):
            if want is None:
                ts.append(tb)
                ys.append(dense(1.0)[0])
                return
            sel = want[(want > ta) & (want <= tb)]
            if sel.size:
                ts.extend(sel)
                ys.extend(dense((sel - ta) / (tb - ta)))
        try:
            c.step_to(t0, y0, t1, field, on_step=on_step, jump=True)
        except Exception as exc:
            raise RuntimeError(f"3D integration failed: {exc}") from None
        Y = np.array(ys, dtype=float).T.reshape(model.n_state, -1)
        sol = SimpleNamespace(t=np.array(ts, dtype=float), y=Y, success=True,
                              nsteps=c.nsteps, nfev=model.nfev)
    else:
        from scipy.integrate import solve_ivp
        if atol is None:
            atol = model.error_scale(rtol)
        t0 = float(t_span[0])
        if frame is not None and t0 != 0.0:      # the state at t0, seen from the turning frame
            y0 = _turn(model, y0, Rotation.from_rotvec(frame * t0).inv())
        sol = solve_ivp(model.fun, t_span, y0, method="Radau", t_eval=t_eval, rtol=rtol,
                        atol=atol, args=(field, frame),
                        jac=lambda tt, yy, f, fr: newton_jacobian(model, tt, yy, f, fr))
        if not sol.success:
            raise RuntimeError(f"3D integration failed: {sol.message}")
        sol.nsteps = len(sol.t) - 1 if t_eval is None else None   # (accepted steps)
    q = sol.y[3:].reshape(model.n_bodies, 4, -1)
    sol.y[3:] = (q / np.linalg.norm(q, axis=1, keepdims=True)).reshape(4 * model.n_bodies, -1)
    if frame is not None:
        for k, t in enumerate(sol.t):
            sol.y[:, k] = _turn(model, sol.y[:, k], Rotation.from_rotvec(frame * t))
    return sol


def _turn(model: Chain3D, y, rot: Rotation) -> np.ndarray:
    """The state y turned by ``rot`` about the origin."""
    q = Rotation.from_quat(y[3:].reshape(model.n_bodies, 4))
    return np.r_[rot.apply(y[:3]), (rot * q).as_quat().reshape(-1)]
