"""The chain's force laws, each written once (beyond the paper's fixed form).

A law is a *term*: the chain model (``ChainModel``) is the rigid-body
mechanics (eq. 1's kinematics, eq. 8's balances, eq. 9's joints) and takes
its forces from three terms, in the spirit of PyElastica's
``add_forcing_to(rod).using(Law, ...)``::

    ChainModel(params)                          # RFT drag, the paper's model
    ChainModel(params, drag=SideWall(params, wall_y_m=-20e-6))

* **drag** (:class:`Drag`): a *local* resistance, force per unit length
  ``f = -K(x, e) u`` at the point x of a segment with axis e moving at u
  (eq. 4 is ``K = xi e e^T + eta n n^T``).  Every other form the model needs
  is derived from this one density:

  - each rigid body's resistance about its first end, the 3x3 map from
    (v, w) to minus (force, torque) (eqs. 3-5 integrated), by Gauss-Legendre
    quadrature of the density along its segments (:func:`body_resistance`);
    exact for the paper's constant coefficients (degree-2 integrands);
  - from those, the banded Newton-Euler matrix (a generic rotation of the
    body-frame matrices), its exact shape derivative (complex step of that
    same assembly), the batched collocation residual and the constants of
    the compiled kernel (``ChainModel``), the literal eq. 10
    (``LiteralEq10``) and the pivot of a straight swimmer
    (``rigid.pivot_offset``).

  A drag whose density depends on position (:class:`SideWall`) is evaluated
  at the current state; the Newton matrices then freeze its body-frame
  matrices (a simplified Newton / W-method keeps its accuracy with an
  approximate matrix; only the convergence rate depends on it).
* **magnetic torque** of a uniform field, eqs. 6-7 (:func:`magnetic_torque`),
  and, for a field varying in space, torque and gradient force at each
  segment (``ChainModel.spatial_forces``).
* **springs**, eq. 2 / eq. 8 (:func:`spring_torques`).
* any further applied load, a :class:`Forcing` (``ChainModel(params,
  forcing=[HeadForce((0, 1e-12))])``): generalised forces that depend on
  the state, added wherever the magnetic and spring torques are.

The torque Jacobians are derived from the same two functions (complex step;
the springs' matrix by applying the law to unit vectors), and the field's
rate term by linearity in B.  The compiled kernel (``_kernel.c``) is the
compiled twin of the paper's three terms -- a constant body-frame
resistance, a uniform magnetic torque and linear springs -- and of the
project's own: a field linear in space, the side wall's drag
(:meth:`Drag.kernel_table`) and the head force and uniform flow
(:meth:`Forcing.kernel_load`); it takes its constants from them.  The
model falls back to the numpy reference for any other term (a law written
outside the project); tests hold the two to rounding.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from .params import SwimmerParams
from .walls import JOIN_GAPS, filament_table, sphere_normal, sphere_parallel

__all__ = ["Drag", "RFT", "SideWall", "Forcing", "HeadForce", "UniformFlow", "body_resistance",
           "magnetic_torque", "spring_torques", "GAUSS_NODES", "axis_tensor_3d",
           "magnetic_torque_3d", "spring_torques_3d",
           "GAUSS_WEIGHTS"]

# 3-point Gauss-Legendre on [0, 1]: exact to degree 5 (RFT needs degree 2)
GAUSS_NODES = 0.5 + 0.5 * np.array([-math.sqrt(3 / 5), 0.0, math.sqrt(3 / 5)])
GAUSS_WEIGHTS = np.array([5 / 18, 8 / 18, 5 / 18])


# ------------------------------------------------------------------ drag
class Drag:
    """A local drag law: ``tensor(seg, X, e)`` is the resistance per unit
    length K (N s m^-2, symmetric 2x2) at points X (SI, (..., 2)) of the
    segments ``seg`` (int, broadcastable) with unit axes e (..., 2); the
    force per unit length on a point moving at u is -K u.

    ``position_dependent``: False when K depends on the segment and the
    axis only (then each body's body-frame resistance is a constant).
    """

    position_dependent = False
    name = "drag"

    def tensor(self, seg, X, e):  # pragma: no cover - abstract
        raise NotImplementedError

    def reference_state(self, model) -> np.ndarray:
        """An SI state where the law can be evaluated, for the constants a
        position-dependent drag's model starts from (replaced at every
        evaluation): the straight swimmer at the origin."""
        return model.straight_state()

    def describe(self) -> str:
        return self.name

    def kernel_table(self, model):
        """What the compiled kernel takes of this law on ``model`` (the
        float64 table ``dlt`` at read_drag in _kernel.c): empty for a drag
        that does not depend on position (the model's constant body-frame
        resistances are all it needs), None when the kernel has no form of
        the law (the numpy path then runs it)."""
        return None if self.position_dependent else np.empty(0)


def _axis_tensor(par, perp, e):
    """par e e^T + perp n n^T, n = e rotated by +90 degrees: (..., 2, 2)."""
    ex, ey = e[..., 0], e[..., 1]
    K = np.empty(e.shape[:-1] + (2, 2), dtype=np.result_type(e, par, perp))
    K[..., 0, 0] = par * ex * ex + perp * ey * ey
    K[..., 1, 1] = par * ey * ey + perp * ex * ex
    K[..., 0, 1] = K[..., 1, 0] = (par - perp) * ex * ey
    return K


class RFT(Drag):
    """Resistive-force theory, eqs. 3-4: K = xi_i e e^T + eta_i n n^T with
    the segment's own coefficients (Table 1)."""

    name = "rft"

    def __init__(self, params: SwimmerParams):
        self.xi = np.asarray(params.xi, dtype=float)
        self.eta = np.asarray(params.eta, dtype=float)

    def tensor(self, seg, X, e):
        return _axis_tensor(self.xi[seg], self.eta[seg], e)


class SideWall(Drag):
    """A plane no-slip wall perpendicular to the swimming plane (a channel's
    side), the line y = ``wall_y_m``, the fluid on the side of ``side`` (+1:
    y > wall_y_m).  The drag depends on each point's distance d to it:

    * tail segments (slender, radius a): the whole tail's wall factors for
      a straight filament parallel to the wall at distance d, solved by
      regularised Stokeslets with Blake's images (:class:`.walls.FilamentTable`,
      the same solution as the coverslip's, :mod:`.walls`): f_t along the
      axis, f_n across it along the wall, f_w towards the wall.  The
      paper's coefficients are scaled by them at each quadrature point's own
      distance (a tilted segment's points are at different distances; the
      law is a parallel filament's there -- the near-wall resistance of a
      filament inclined to the wall is not modelled), the segment's normal n
      split into its parts along the wall and towards it:
      K = f_t xi e e^T + eta (f_n n_par^2 + f_w n_wall^2) n n^T.
    * the head (a sphere of radius l_head / 2, isotropic drag zeta): a
      sphere's wall factors parallel and normal to the wall at distance d,
      each the lubrication form near contact joined to the method of
      reflections' series far away (:func:`.walls.sphere_parallel`,
      :func:`.walls.sphere_normal`; checked against a solution of the Stokes
      problem, :mod:`.blake`), as K = zeta (f_par t t^T + f_norm w w^T), t
      along the wall, w its normal.

    Far from the wall every factor goes to 1: the tail's smoothly (1.004 at
    1 mm, 1 beyond 1 cm), the head's as 1 + O(a/d).
    """

    position_dependent = True
    name = "side_wall"
    TOUCHING = ("side wall: the swimmer touches the wall (a tail point closer "
                "than two tail radii or the head closer than its radius)")

    def __init__(self, params: SwimmerParams, wall_y_m: float, side: int = 1,
                 tail_radius_m: float = 0.5e-6, head_radius_m: float | None = None):
        if not math.isfinite(wall_y_m):
            raise ValueError(f"wall_y_m: must be finite, got {wall_y_m!r}")
        if side not in (1, -1):
            raise ValueError(f"side: +1 or -1, got {side!r}")
        if not (math.isfinite(tail_radius_m) and tail_radius_m > 0):
            raise ValueError(f"tail_radius_m: must be > 0, got {tail_radius_m!r}")
        self.wall_y, self.side, self.a = float(wall_y_m), side, float(tail_radius_m)
        self.xi = np.asarray(params.xi, dtype=float)
        self.eta = np.asarray(params.eta, dtype=float)
        n = params.n_segments
        self.head = np.zeros(n, dtype=bool)
        self.head[0] = params.has_head
        self.head_radius = (params.lengths[0] / 2 if head_radius_m is None else head_radius_m)
        # the whole tail's factors (not one segment's: the wall's reach must
        # not depend on the discretisation)
        self.table = filament_table(params.tail_length, self.a)

    def distance(self, X):
        """Signed distance of points X from the wall, positive in the fluid."""
        return self.side * (X[..., 1] - self.wall_y)

    def tensor(self, seg, X, e):
        d = self.distance(X)
        tail = ~self.head[np.broadcast_to(seg, np.shape(d))]
        if np.any(np.real(d)[tail] < 2 * self.a) or \
                np.any(np.real(d)[~tail] <= 1.05 * self.head_radius):
            raise ValueError(self.TOUCHING)
        seg = np.broadcast_to(seg, d.shape)
        f = self.table.factors(np.where(tail, d, 2 * self.a + 0 * d))
        f_t, f_n, f_w = f[..., 0], f[..., 1], f[..., 2]
        nx, ny = -e[..., 1], e[..., 0]           # normal; the wall's normal is y
        perp = self.eta[seg] * (f_n * nx * nx + f_w * ny * ny)
        K = _axis_tensor(self.xi[seg] * f_t, perp, e)
        if self.head.any():
            dh = np.where(self.head[seg], d, 2 * self.head_radius)   # the head's points
            f_par = sphere_parallel(self.head_radius, dh)
            f_nor = sphere_normal(self.head_radius, dh)
            z = self.xi[seg]
            H = np.zeros_like(K)
            H[..., 0, 0] = z * f_par
            H[..., 1, 1] = z * f_nor
            K = np.where(self.head[seg][..., None, None], H, K)
        return K

    def kernel_table(self, model):
        """The compiled twin's table (layout at read_drag in _kernel.c): the
        wall, the radii, the units, the joined head law's gaps, the Gauss
        rule of :func:`body_resistance`, the tail's factor table and each
        segment's body, offset, length, head flag and coefficients."""
        p, u, t = model.params, model.units, self.table
        head = [p.n_segments, len(t.x), self.wall_y, self.side, self.a, self.head_radius,
                u.L, u.Z, *JOIN_GAPS, *GAUSS_NODES, *GAUSS_WEIGHTS]
        seg = np.stack([model.body_of_segment.astype(float), model.segment_offset, p.lengths,
                        self.head.astype(float), self.xi, self.eta], 1)
        return np.concatenate([head, t.x, t.f.ravel(), t.df.ravel(), seg.ravel()]).astype(float)

    def reference_state(self, model) -> np.ndarray:
        """The straight swimmer 1 mm clear of the wall."""
        return model.straight_state(0.0, self.wall_y + self.side * 1e-3)

    def describe(self) -> str:
        return f"side wall at y = {self.wall_y * 1e6:g} um"


def body_resistance(model, drag: Drag, y_si=None):
    """Each body's resistance about its first end, in its own frame (e, n):
    (..., nb, 3, 3) mapping (v.e, v.n, w) to minus (force.e, force.n, torque),
    by quadrature of ``drag``'s density (eqs. 3-5).  ``y_si`` (..., n_state):
    where the bodies are (needed when the drag depends on position; None:
    the straight swimmer at the origin along x).  SI units; complex states
    (a complex step) are carried through."""
    p = model.params
    n = p.n_segments
    l = p.lengths
    s_local = l[:, None] * GAUSS_NODES[None, :]              # from the segment's start
    off = model.segment_offset[:, None] + s_local            # from the body's first end
    w = l[:, None] * GAUSS_WEIGHTS[None, :]
    seg = np.arange(n)
    if y_si is None:
        y_si = np.zeros(model.n_state)
    y_si = np.asarray(y_si)
    th = y_si[..., 2:][..., model.body_of_segment]            # (..., N)
    e = np.stack([np.cos(th), np.sin(th)], -1)               # (..., N, 2)
    step = l[:, None] * e                                    # eq. 1
    starts = y_si[..., None, :2] + np.cumsum(step, -2) - step
    X = starts[..., :, None, :] + s_local[:, :, None] * e[..., :, None, :]
    K = drag.tensor(seg[:, None], X, np.broadcast_to(e[..., :, None, :], X.shape))  # (..., N, G, 2, 2)
    # body frame: K_b = R^T K R with R = [e n]
    c, s = e[..., 0][..., None], e[..., 1][..., None]        # (..., N, 1)
    Kee = c * c * K[..., 0, 0] + 2 * c * s * K[..., 0, 1] + s * s * K[..., 1, 1]
    Knn = s * s * K[..., 0, 0] - 2 * c * s * K[..., 0, 1] + c * c * K[..., 1, 1]
    Ken = -c * s * K[..., 0, 0] + (c * c - s * s) * K[..., 0, 1] + c * s * K[..., 1, 1]
    # a point at offset o moves at v + o w n: minus the force is K (v + o w n),
    # minus its torque about the first end o n.K (v + o w n)
    per = np.stack([
        np.stack([Kee, Ken, Ken * off], -1),
        np.stack([Ken, Knn, Knn * off], -1),
        np.stack([Ken * off, Knn * off, Knn * off * off], -1)], -2)   # (..., N, G, 3, 3)
    seg_sum = np.einsum("...ngij,ng->...nij", per, w)
    onehot = np.zeros((model.n_bodies, n))
    onehot[model.body_of_segment, seg] = 1.0
    return np.einsum("bn,...nij->...bij", onehot, seg_sum)


# ---------------------------------------------------------- applied torques
def magnetic_torque(mag, c, s, Bx, By):
    """Eqs. 6-7: e_z . (m e x B) = m (cos(theta) By - sin(theta) Bx) on a
    body of moment m along its axis e = (cos, sin) in a uniform field B.
    Analytic in theta (complex-step differentiable) and linear in B."""
    return mag * (c * By - s * Bx)


def spring_torques(kap, th):
    """Eq. 2 / eq. 8: the spring between bodies k-1 and k acts with
    -kappa (theta_k - theta_{k-1}) on body k and the opposite on body k-1.
    ``th`` (..., nb), ``kap`` (nb - 1,)."""
    out = np.zeros_like(th)
    d = kap * (th[..., 1:] - th[..., :-1])
    out[..., :-1] += d
    out[..., 1:] -= d
    return out


# ------------------------------------------------ the same laws in space
# The 3D chain (:mod:`.chain3d`) takes the paper's terms in three dimensions;
# in the swimming plane each reduces to its planar form above (tested).

def axis_tensor_3d(par, perp, e):
    """Eq. 4 in space: K = par e e^T + perp (I - e e^T) for unit axes e
    (..., 3); in the plane it is :func:`_axis_tensor`'s 2x2 block."""
    e = np.asarray(e)
    par = np.asarray(par)[..., None, None]
    perp = np.asarray(perp)[..., None, None]
    ee = e[..., :, None] * e[..., None, :]
    return perp * np.eye(3) + (par - perp) * ee


def magnetic_torque_3d(mag, e, B):
    """Eqs. 6-7 in space: m e x B on a body of moment m along its axis e
    (..., 3) in a uniform field B (3,); its z component in the plane is
    :func:`magnetic_torque`."""
    return np.asarray(mag)[..., None] * cross(e, np.asarray(B, dtype=float))


def cross(a, b):
    """a x b for vectors (..., 3), broadcast (np.cross's numbers, without its
    axis handling, which costs more than the product at these sizes)."""
    a, b = np.asarray(a), np.asarray(b)
    out = np.empty(np.broadcast_shapes(a.shape, b.shape), dtype=np.result_type(a, b))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _hat(v):
    """[v]_x, the cross-product matrix of v (..., 3)."""
    v = np.asarray(v)
    out = np.zeros(v.shape[:-1] + (3, 3), dtype=v.dtype)
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _inv_right_jacobian(phi):
    """J_r(phi)^-1 of SO(3) for rotation vectors phi (..., 3):
    log(exp(phi) exp(d)) = phi + J_r^-1 d + O(d^2)."""
    phi = np.asarray(phi, dtype=float)
    th = np.linalg.norm(phi, axis=-1)
    P = _hat(phi)
    small = th < 1e-4
    ts = np.where(small, 1.0, th)
    c = np.where(small, 1.0 / 12.0 + th * th / 720.0,
                 1.0 / ts ** 2 - (1.0 + np.cos(ts)) / (2.0 * ts * np.sin(ts)))
    return np.eye(3) + 0.5 * P + c[..., None, None] * (P @ P)


def _log_rotation(R):
    """The rotation vector of rotation matrices (..., 3, 3): from the skew
    part, sin(th) n, and the trace, cos(th); exact at small angles, and
    through scipy for the few near a half turn (th > 3 rad)."""
    v = 0.5 * np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                        R[..., 1, 0] - R[..., 0, 1]], -1)
    sn = np.linalg.norm(v, axis=-1)
    cs = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    th = np.arctan2(sn, cs)
    small = sn < 1e-8
    f = np.where(small, 1.0 + th * th / 6.0, th / np.where(small, 1.0, sn))
    phi = f[..., None] * v
    far = th > 3.0
    if np.any(far):
        phi[far] = Rotation.from_matrix(R[far]).as_rotvec()
    return phi


def spring_torques_3d(stiffness, R_parent, R_child):
    """Eq. 2 in space: the joint's elastic energy is 1/2 phi^T K phi with phi
    the rotation vector of the child relative to its parent
    (log(R_parent^T R_child), the same in either body's frame) and
    K = diag(k_twist, k_out, k_in) in the body frame (axis, in-plane normal,
    plane normal at rest): twist, bending out of the plane and in it (the
    paper's kappa).  ``stiffness`` (..., 3), the rotations (..., 3, 3) (one
    joint or a batch).  Returns the world-frame torques (on the parent, on
    the child): the child's is -R_child J_r(phi)^-T K phi (minus the
    energy's derivative in a rotation of the child), the parent's its
    opposite.  In the plane phi = (0, 0, theta_child - theta_parent) and
    this is :func:`spring_torques`."""
    Rp, Rc = np.asarray(R_parent, dtype=float), np.asarray(R_child, dtype=float)
    rel = np.swapaxes(Rp, -1, -2) @ Rc
    phi = _log_rotation(rel)
    Kphi = np.asarray(stiffness) * phi
    g = np.einsum("...ji,...j->...i", _inv_right_jacobian(phi), Kphi)   # J_r^-T K phi
    tc = -np.einsum("...ij,...j->...i", Rc, g)
    return -tc, tc


# ---------------------------------------------------------- other loads
class Forcing:
    """An applied load that depends on the state (not on time):
    ``generalised(model, Y)`` is its generalised force (..., n_state) at SI
    states Y (..., n_state): newtons on (x_1, y_1), newton metres on each
    body angle (virtual work).  Its Jacobian is left out of the Newton
    matrices (approximate matrices change the iteration's rate, not its
    result)."""

    name = "forcing"

    def generalised(self, model, Y):  # pragma: no cover - abstract
        raise NotImplementedError

    def kernel_load(self):
        """(force at the head's centre (N), uniform flow (m/s)) when the
        compiled kernel has this term's form, else None (the numpy path)."""
        return None


def _plane_vector(v, name: str, unit: str) -> np.ndarray:
    """``v`` as a finite (2,) vector in the swimming plane, or ValueError."""
    x = np.asarray(v, dtype=float).reshape(-1)
    if x.shape != (2,) or not np.all(np.isfinite(x)):
        raise ValueError(f"{name}: expected two finite components ({unit}), got {v!r}")
    return x


class HeadForce(Forcing):
    """A constant force F (N, world frame) at the head's centre: an optical
    trap's pull, or the weight of a dense head on a tilted stage.  Virtual
    work: F on (x_1, y_1) and its moment about x_1, (l_0/2) e_0 x F, on the
    first body's angle."""

    name = "head_force"

    def __init__(self, force_n):
        self.F = _plane_vector(force_n, "force_n", "N")

    def generalised(self, model, Y):
        Y = np.asarray(Y)
        out = np.zeros(Y.shape, dtype=np.result_type(Y, float))
        out[..., 0], out[..., 1] = self.F
        th = Y[..., 2]
        lever = model.params.lengths[0] / 2       # segment 0 starts at x_1
        out[..., 2] = lever * (np.cos(th) * self.F[1] - np.sin(th) * self.F[0])
        return out

    def kernel_load(self):
        return self.F, np.zeros(2)


class UniformFlow(Forcing):
    """A uniform background flow U (m/s, world frame) past the swimmer.

    The drag's density acts on the velocity relative to the fluid,
    f = -K(x, e) (u - U), so the flow adds the load the drag would exert on
    each body held still in it, +R_b (U, 0) (``body_resistance``: force and
    torque about the body's first end), taken to the generalised
    coordinates by virtual work: on (x_1, y_1) the sum of the forces, on
    body j's angle its torque plus L_j n_j . (the forces on the bodies after
    it).  For a drag that does not depend on position (RFT) the swimmer then
    moves exactly as without the flow, carried along by U t (tested); near a
    wall the flow is taken as uniform too (no shear layer modelled)."""

    name = "uniform_flow"

    def __init__(self, flow_m_s):
        self.U = _plane_vector(flow_m_s, "flow_m_s", "m/s")
        self._R = None                      # body-frame resistances of a position-free drag

    def generalised(self, model, Y):
        Y = np.asarray(Y)
        if model.position_dependent:
            R = body_resistance(model, model.drag, Y)          # (..., nb, 3, 3)
        else:
            if self._R is None or self._R[0] is not model:
                self._R = (model, body_resistance(model, model.drag))
            R = self._R[1]
        th = Y[..., 2:]
        c, s = np.cos(th), np.sin(th)
        ue = c * self.U[0] + s * self.U[1]                     # U in each body's frame
        un = -s * self.U[0] + c * self.U[1]
        Fe = R[..., 0, 0] * ue + R[..., 0, 1] * un
        Fn = R[..., 1, 0] * ue + R[..., 1, 1] * un
        T = R[..., 2, 0] * ue + R[..., 2, 1] * un
        Fx, Fy = c * Fe - s * Fn, s * Fe + c * Fn              # world frame
        out = np.zeros(Y.shape, dtype=np.result_type(Y, float))
        out[..., 0], out[..., 1] = Fx.sum(-1), Fy.sum(-1)
        # the forces on the bodies after j, and their moment about body j's first end
        after_x = np.cumsum(Fx[..., ::-1], -1)[..., ::-1] - Fx
        after_y = np.cumsum(Fy[..., ::-1], -1)[..., ::-1] - Fy
        L = model.Lb * model.units.L
        out[..., 2:] = T + L * (c * after_y - s * after_x)
        return out

    def kernel_load(self):
        return np.zeros(2), self.U
