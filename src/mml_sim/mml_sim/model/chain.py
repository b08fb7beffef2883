"""The swimmer's equations of motion (eqs. 1-9 of the paper), two ways.

``ChainModel`` is the production formulation: reduced coordinates
``q = (x_1, y_1, theta_1 .. theta_B)`` (head free end and one angle per rigid
body) and, for every velocity solve, a *banded* Newton-Euler system in which
each body carries its own force and torque balance and the joint reaction
forces are unknowns.  That system is equivalent to the paper's eq. 8 (force
balance plus torque balance of every tail subsystem k..N about x_k: each of
those is a sum of the per-body balances) but couples only neighbours, so a
solve costs O(N) (LAPACK gbsv with bandwidth 5).

``LiteralEq10`` (:mod:`.literal`, the independent cross-check) assembles the
paper's own form, eq. 10, dense, written from the main text; that module
lists the typos of Appendix A it corrects.

Both work in internal units (length unit = the longest segment, drag unit =
the largest drag coefficient, time in seconds) so that the matrices are
O(1); the public API takes and returns SI.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dgbsv, zgbsv

from .bands import KL, KU
from .chain_implicit import ImplicitForms
from .chain_spatial import SpatialForms
from .chain_w import WForms
from .forces import RFT, Drag, Forcing, body_resistance, magnetic_torque, spring_torques
from .params import SwimmerParams

__all__ = ["ChainModel", "Units"]


@dataclass(frozen=True)
class Units:
    """Internal unit system: length ``L`` (m), drag ``Z`` (N s m^-2), time 1 s."""

    L: float
    Z: float

    @property
    def torque(self) -> float:
        """N m s per internal torque-rate unit (torques divide by Z L^3)."""
        return self.Z * self.L ** 3


def _units(p: SwimmerParams) -> Units:
    return Units(L=float(p.lengths.max()), Z=float(max(p.xi.max(), p.eta.max())))


class ChainModel(ImplicitForms, WForms, SpatialForms):
    """Reduced-coordinate model of a head + magnetic tail chain.

    This module holds the units, the drag, the banded Newton-Euler assembly
    and solve, the velocity and the geometry; the implicit forms for Radau
    IIA, the W-method's and the spatial forces are in the mixins of
    :mod:`.chain_implicit`, :mod:`.chain_w` and :mod:`.chain_spatial`.

    Parameters
    ----------
    params : SwimmerParams
        The swimmer.  Segments joined by a rigid joint (``kappa = inf``) are
        merged into one rigid body.
    drag : forces.Drag, optional
        The drag law (default: resistive-force theory with the params'
        coefficients, the paper's eqs. 3-5).  Every form of the drag this
        model uses is derived from it (see :mod:`.forces`).
    forcing : sequence of forces.Forcing, optional
        Further applied loads (beyond the magnetic torque and the springs).

    Notes
    -----
    State (SI): ``y = (x_1, y_1, theta_1, ..., theta_B)``, shape ``(B + 2,)``,
    metres and radians, with ``B`` the number of rigid bodies (``B = N`` when
    no joint is rigid).  ``x_1`` is the head's free end (eq. 1).  Field
    ``B = (Bx, By)`` in tesla.  ``fun(t, y, field)`` follows
    ``scipy.integrate`` conventions and returns ``dy/dt`` in m/s and rad/s.
    """

    def __init__(self, params: SwimmerParams, drag: Drag | None = None, forcing=()):
        if not isinstance(params, SwimmerParams):
            raise ValueError("params: expected a SwimmerParams")
        if drag is None:
            drag = RFT(params)
        if not isinstance(drag, Drag):
            raise ValueError("drag: expected a mml_sim.model.forces.Drag")
        self.forcing = tuple(forcing)
        if not all(isinstance(f, Forcing) for f in self.forcing):
            raise ValueError("forcing: expected mml_sim.model.forces.Forcing terms")
        self.params = params
        self.drag = drag
        self.units = u = _units(params)
        p = params
        l = p.lengths / u.L
        # Group segments into rigid bodies.
        body = np.zeros(p.n_segments, dtype=int)
        for j, rigid in enumerate(p.rigid_joints):
            body[j + 1] = body[j] + (0 if rigid else 1)
        nb = int(body[-1]) + 1
        offset = np.zeros(p.n_segments)   # segment's first end along its body axis
        for i in range(1, p.n_segments):
            if body[i] == body[i - 1]:
                offset[i] = offset[i - 1] + l[i - 1]
        self.body_of_segment = body
        self.segment_offset = offset * u.L            # SI, along the body axis
        self.n_bodies = nb
        self.n_state = nb + 2
        self.Lb = np.bincount(body, l, nb)            # body length (joint to joint)
        # Magnetic moment of each body, eqs. 6-7: |M_i| = M l_i along e_i.
        self.mag = np.bincount(body, p.magnetization * p.lengths, nb) / u.torque
        # Springs between bodies (eq. 2), internal units 1/s.
        self.kap = p.kappa[~p.rigid_joints] / u.torque
        # the springs as one matrix, tau_el = K th, by applying the law to
        # unit vectors (one matrix product is the fastest form for one state)
        self._kmat = spring_torques(self.kap, np.eye(nb)).T.copy()
        self._kmat_diag = np.diag(self._kmat).copy()
        self._iL = 1j * self.Lb
        # the drag: each body's body-frame resistance, from the law
        self.position_dependent = bool(drag.position_dependent)
        self._set_drag(self._drag_internal(None if not self.position_dependent
                                           else self.to_internal(drag.reference_state(self))))
        self._pattern()
        # what the compiled kernel takes of the drag and the further loads
        # (None: it has no form of one of them, the numpy path runs)
        self.kernel_drag = drag.kernel_table(self)
        self.kernel_loads = self._kernel_loads()
        self.kernel_ok = self.kernel_drag is not None and self.kernel_loads is not None
        self.nfev = 0      # velocity solves
        self.nlu = 0       # W factorisations

    def _kernel_loads(self):
        """The compiled kernel's loads (``frc`` at read_drag in _kernel.c):
        the forcing terms' total head force and flow in internal units, the
        head's lever; empty without forcing, None when a term has no
        compiled form."""
        if not self.forcing:
            return np.empty(0)
        loads = [f.kernel_load() for f in self.forcing]
        if any(x is None for x in loads):
            return None
        u = self.units
        F = sum(np.asarray(x[0], dtype=float) for x in loads) / (u.Z * u.L ** 2)
        U = sum(np.asarray(x[1], dtype=float) for x in loads) / u.L
        return np.array([F[0], F[1], self.params.lengths[0] / 2 / u.L, U[0], U[1]])

    # ------------------------------------------------------------ the drag
    def _drag_internal(self, yi):
        """Body-frame resistances (..., nb, 3, 3) in internal units at the
        internal state(s) yi (None: position-independent drag)."""
        u = self.units
        y_si = None
        if yi is not None:
            y_si = np.array(yi, copy=True)
            y_si[..., :2] *= u.L
        D = body_resistance(self, self.drag, y_si)
        scale = np.array([[u.Z * u.L, u.Z * u.L, u.Z * u.L ** 2],
                          [u.Z * u.L, u.Z * u.L, u.Z * u.L ** 2],
                          [u.Z * u.L ** 2, u.Z * u.L ** 2, u.torque]])
        return D / scale

    @staticmethod
    def _drag_constants(D):
        """What the assembly and the residual need of body-frame resistances D
        (..., nb, 3, 3): the coefficient table of the banded matrix's
        angle-dependent entries over the basis (cc, ss, cs, s, c), the
        rotational entry and the complex-number forms of the residual."""
        Dee, Den, Dnn = D[..., 0, 0], D[..., 0, 1], D[..., 1, 1]
        Dew, Dnw, Dww = D[..., 0, 2], D[..., 1, 2], D[..., 2, 2]
        z = np.zeros_like(Dee)
        # the world-frame block of body b is R D R^T with R = rot(theta_b):
        # e e^T Dee + (e n^T + n e^T) Den + n n^T Dnn, e = (c, s), n = (-s, c)
        coef = np.stack([
            np.stack([Dee, Dnn, -2 * Den, z, z], -2),      # xx
            np.stack([Den, -Den, Dee - Dnn, z, z], -2),    # xy
            np.stack([z, z, z, -Dnw, Dew], -2),            # x-w
            np.stack([Dnn, Dee, 2 * Den, z, z], -2),       # yy
            np.stack([z, z, z, Dew, Dnw], -2),             # y-w
        ], -3)
        # minus the drag force in the body frame, as complex numbers with
        # vl = (v.e) + i (v.n): al vl + bec conj(vl) + dw w; minus the torque
        # Re(conj(dw) vl) + Dww w
        al = (Dee + Dnn) / 2
        bec = (Dee - Dnn) / 2 + 1j * Den
        if not np.any(Den):
            bec = bec.real
        dw = Dew + 1j * Dnw
        return coef, Dww, al, bec, dw

    def _set_drag(self, D) -> None:
        """Constants of the drag at one configuration (all of them when the
        drag does not depend on position)."""
        self.D = D
        coef5, self.m2n, self._al, self._be, self._dw = self._drag_constants(D)
        self._coef5 = coef5

    def drag_at(self, yi):
        """(coef5, Dww, al, bec, dw) at internal state(s) yi: the constants
        themselves for a position-independent drag."""
        if not self.position_dependent:
            return self._coef5, self.m2n, self._al, self._be, self._dw
        return self._drag_constants(self._drag_internal(yi))

    # ------------------------------------------------------------------ units
    def to_internal(self, y: np.ndarray) -> np.ndarray:
        y = np.array(y, dtype=float, copy=True)
        y[..., :2] /= self.units.L
        return y

    def to_si(self, y: np.ndarray) -> np.ndarray:
        y = np.array(y, copy=True)
        y[..., :2] *= self.units.L
        return y

    def straight_state(self, x0: float = 0.0, y0: float = 0.0, theta0: float = 0.0) -> np.ndarray:
        """SI state of the straight swimmer at rest, head's free end at (x0, y0)."""
        s = np.full(self.n_state, float(theta0))
        s[0], s[1] = x0, y0
        return s

    def check_state(self, y: np.ndarray, name: str = "y") -> np.ndarray:
        y = np.asarray(y, dtype=float)
        if y.shape != (self.n_state,):
            raise ValueError(f"{name}: expected shape ({self.n_state},), got {y.shape}")
        if not np.all(np.isfinite(y)):
            raise ValueError(f"{name}: contains NaN or inf")
        return y

    # ------------------------------------------------------------ structure
    def _pattern(self) -> None:
        """Index pattern of the banded Newton-Euler matrix.

        Unknowns per body b: [v_bx, v_by, w_b, Lam_x, Lam_y] (block 5b), where
        v_b is the velocity of the body's first end and Lam the force body b
        exerts on body b+1 at their joint; the last body has no Lam.  Rows
        per body: force x, force y, torque about x_b, and the two components
        of the differentiated joint constraint (eq. 9).
        """
        nb = self.n_bodies
        n = 5 * nb - 2
        rows, cols, kinds = [], [], []

        def add(r, c, k):
            rows.append(r), cols.append(c), kinds.append(k)

        for b in range(nb):
            r = 5 * b
            last = b == nb - 1
            add(r, r, 0); add(r, r + 1, 1); add(r, r + 2, 2)
            add(r + 1, r, 1); add(r + 1, r + 1, 3); add(r + 1, r + 2, 4)
            add(r + 2, r, 2); add(r + 2, r + 1, 4); add(r + 2, r + 2, 5)
            if b > 0:
                add(r, r - 2, 6); add(r + 1, r - 1, 6)          # + joint force from b-1
                add(r + 2, r - 3, 7)                            # spring coupling to b-1
            if not last:
                add(r, r + 3, 8); add(r + 1, r + 4, 8)          # - force on b+1
                add(r + 2, r + 3, 9); add(r + 2, r + 4, 10)     # its moment about x_b
                add(r + 2, r + 7, 11)                           # spring coupling to b+1
                add(r + 3, r, 12); add(r + 3, r + 2, 13); add(r + 3, r + 5, 14)
                add(r + 4, r + 1, 12); add(r + 4, r + 2, 15); add(r + 4, r + 6, 14)
        self._n = n
        self._rows = np.array(rows)
        self._cols = np.array(cols)
        self._kinds = np.array(kinds)
        self._bodyrow = self._rows // 5
        # storage row in LAPACK's gbtrf layout (2*KL+KU+1 rows)
        self._ab_r_lu = KL + KU + self._rows - self._cols
        assert np.all(np.abs(self._rows - self._cols) <= 5)
        self._w_index = 5 * np.arange(nb) + 2
        self._q_index = np.r_[0, 1, self._w_index]   # generalised velocity in the solution
        self._build_template()

    def _build_template(self) -> None:
        """Constant entries in a template; angle-dependent ones by one scatter."""
        nb = self.n_bodies
        const = {6: -1.0, 8: 1.0, 12: -1.0, 14: 1.0}
        # Fortran order, as LAPACK wants it (f2py would copy a C array each call)
        nrow = 2 * KL + KU + 1
        tmpl = np.zeros((nrow, self._n), order="F")
        k, b = self._kinds, self._bodyrow
        flat = self._ab_r_lu + self._cols * nrow
        tview = tmpl.reshape(-1, order="F")
        for kind, v in const.items():
            tview[flat[k == kind]] = v
        m2 = (k == 5)
        tview[flat[m2]] = self.m2n[b[m2]]
        self._tmpl = tmpl
        # angle-dependent kinds are linear in the basis (cc, ss, cs, s, c):
        # the drag's five (from the law, _drag_constants) and the joints'
        # kinematics (eq. 1 / eq. 9), which are no force law
        vary = [0, 1, 2, 3, 4, 9, 10, 13, 15]
        self._coef = self._full_coef(self._coef5)
        sel, where, idx = [], [], []
        for row, kind in enumerate(vary):
            m = np.nonzero(k == kind)[0]
            sel.append(row * nb + b[m])
            where.append(flat[m])
            idx.append(m)
        self._sel = np.concatenate(sel)
        self._flat_vary = np.concatenate(where)
        idx = np.concatenate(idx)
        self._rows_vary = self._rows[idx]
        self._cols_vary = self._cols[idx]
        # every angle-dependent entry of row r depends on the angle of the body
        # that owns r; d(A u)/d theta_b therefore lands in column w_b of r
        r_all = np.arange(self._n)
        c_w = 5 * (r_all // 5) + 2
        self._flat_dcol = (KL + KU + r_all - c_w) + c_w * nrow
        # entries = take(einsum(coef, basis)): O(N) (a dense map would cost O(N^2))
        # W's spring-coupling entries (kinds 7, 11) and its diagonal (kind 5)
        self._flat_diag = flat[k == 5]
        self._body_diag = b[k == 5]
        self._flat_low = flat[k == 7]
        self._flat_up = flat[k == 11]

    def _full_coef(self, coef5):
        """The (9, 5, nb) table of every angle-dependent kind (see _pattern)."""
        nb = self.n_bodies
        kin = np.zeros((4, 5, nb))
        L = self.Lb
        kin[0, 3] = -L                                 # -L s   (moment of joint force)
        kin[1, 4] = L                                  # L c
        kin[2, 3] = L                                  # L s    (constraint, eq. 9)
        kin[3, 4] = -L                                 # -L c
        return np.concatenate([coef5, kin])

    def _table(self, theta, coef, cs=None):
        """Values of the angle-dependent kinds, (9, nb); complex theta (a
        complex step) gives their derivative in the imaginary part."""
        c, s = (np.cos(theta), np.sin(theta)) if cs is None else cs
        basis = np.stack([c * c, s * s, c * s, s, c])
        return np.einsum("kjb,jb->kb", coef, basis)

    def _assemble(self, theta, jdiag=None, jlow=None, jup=None, cs=None, drag=None):
        """Banded matrix (LAPACK gbtrf layout) of the Newton-Euler system.

        It is minus the linear map from the unknowns to drag + joint forces
        (+ h gamma J_f for W), so that ``A u = applied``.  ``cs = (cos, sin)``
        of the body angles may be passed to save recomputing them; ``drag``
        (:meth:`drag_at`) for a drag that depends on position.
        """
        if drag is None or not self.position_dependent:
            coef, dww = self._coef, None
        else:
            coef, dww = self._full_coef(drag[0]), drag[1]
        table = self._table(theta, coef, cs)
        ab = self._tmpl.astype(table.dtype, order="F")
        flat = ab.reshape(-1, order="F")
        flat[self._flat_vary] = table.reshape(-1)[self._sel]
        if dww is not None:
            flat[self._flat_diag] = dww[self._body_diag]
        if jdiag is not None:
            flat[self._flat_diag] -= jdiag[self._body_diag]
            flat[self._flat_low] = -jlow
            flat[self._flat_up] = -jup
        return ab

    # --------------------------------------------------------------- physics
    # The applied torques are the terms of .forces: the magnetic torque of
    # eqs. 6-7 and the springs of eq. 2 / eq. 8; their rate and Jacobian
    # are derived from those functions (linearity in B, complex step).
    H_CS = 1e-30      # complex-step size (no cancellation: any tiny h works)

    def torques(self, yi: np.ndarray, B, cs=None) -> np.ndarray:
        """Generalised forces on the body angles (internal units, 1/s): the
        magnetic torque (:func:`.forces.magnetic_torque`) plus the springs
        (:func:`.forces.spring_torques`, as the matrix derived from it).
        (The ``forcing`` terms come on top: :meth:`applied`.)"""
        th = yi[2:]
        c, s = (np.cos(th), np.sin(th)) if cs is None else cs
        return magnetic_torque(self.mag, c, s, float(B[0]), float(B[1])) + self._kmat @ th

    def _loads(self, yi, B, cs):
        """(force on x_1, torques on the angles) of the magnetic torque, the
        springs and any ``forcing`` terms at internal state yi: what the
        Newton-Euler system is solved for."""
        tq = self.torques(yi, B, cs)
        if not self.forcing:
            return 0.0, tq
        g = self.applied(yi)
        return g[:2], tq + g[2:]

    def applied(self, Q) -> np.ndarray:
        """The ``forcing`` terms' generalised forces at internal states Q
        (..., n), internal units (zero without forcing)."""
        Q = np.asarray(Q)
        out = np.zeros(Q.shape, dtype=np.result_type(Q, float))
        if not self.forcing:
            return out
        u = self.units
        Y = np.array(Q, copy=True)
        Y[..., :2] *= u.L
        for f in self.forcing:
            out += f.generalised(self, Y)
        out[..., :2] /= u.Z * u.L ** 2
        out[..., 2:] /= u.torque
        return out


    def _gbsv(self, ab, applied_force, applied_torque):
        """Solve the banded Newton-Euler system ``ab`` (overwritten) for a
        force at x_1 and torques on the bodies: the whole solution u (body
        velocities and joint forces), real or complex (complex step, jac)."""
        if ab.dtype.kind == "c" or np.iscomplexobj(applied_torque):
            rhs = np.zeros(self._n, dtype=complex)
            gbsv = zgbsv
            ab = ab.astype(complex, order="F")
        else:
            rhs = np.zeros(self._n)
            gbsv = dgbsv
        rhs[0:2] = applied_force
        rhs[self._w_index] = applied_torque
        _, _, u, info = gbsv(KL, KU, ab, rhs, overwrite_ab=1, overwrite_b=1)
        if info != 0:
            raise np.linalg.LinAlgError(f"drag matrix is singular (gbsv info={info})")
        self.nfev += 1
        return u

    def _solve(self, theta, applied_force, applied_torque, cs=None, yi=None):
        """Solve the Newton-Euler system for generalised velocities (internal);
        ``yi`` (the whole state) when the drag depends on position."""
        drag = self.drag_at(yi) if self.position_dependent else None
        return self._gbsv(self._assemble(theta, cs=cs, drag=drag), applied_force,
                          applied_torque)[self._q_index]


    def velocity_internal(self, yi: np.ndarray, B) -> np.ndarray:
        """dy/dt in internal units for the internal state ``yi`` and field B."""
        th = yi[2:]
        cs = (np.cos(th), np.sin(th))
        return self._solve(th, *self._loads(yi, B, cs), cs, yi)


    # ------------------------------------------------------------ public SI
    def fun(self, t: float, y: np.ndarray, field) -> np.ndarray:
        """dy/dt (SI) at time t for SI state y; ``field(t) -> (Bx, By)`` in T."""
        yi = self.to_internal(y)
        B = np.asarray(field(t), dtype=float)
        return self.to_si(self.velocity_internal(yi, B))

    def jac(self, t: float, y: np.ndarray, field) -> np.ndarray:
        """Exact Jacobian d fun / d y (SI), by complex-step differentiation."""
        y = np.asarray(y, dtype=float)
        B = np.asarray(field(t), dtype=float)
        yi = self.to_internal(y)
        n = self.n_state
        J = np.empty((n, n))
        h = 1e-30
        for j in range(n):
            yc = yi.astype(complex)
            yc[j] += 1j * h
            J[:, j] = self._solve(yc[2:], *self._loads(yc, B, None), yi=yc).imag / h
        J[:2, :] *= self.units.L
        J[:, :2] /= self.units.L
        return J

    # -------------------------------------------------------------- geometry
    def segment_angles(self, y: np.ndarray) -> np.ndarray:
        """theta_i of every segment, shape (..., N)."""
        y = np.asarray(y)
        return y[..., 2:][..., self.body_of_segment]

    def segment_starts(self, y: np.ndarray) -> np.ndarray:
        """First ends x_i of every segment (eq. 1), SI, shape (..., N, 2)."""
        y = np.asarray(y, dtype=float)
        th = self.segment_angles(y)
        lengths = self.params.lengths
        dx = lengths * np.cos(th)
        dy = lengths * np.sin(th)
        x = y[..., :1] + np.concatenate([np.zeros_like(dx[..., :1]), np.cumsum(dx, -1)[..., :-1]], -1)
        yy = y[..., 1:2] + np.concatenate([np.zeros_like(dy[..., :1]), np.cumsum(dy, -1)[..., :-1]], -1)
        return np.stack([x, yy], -1)

    def head_center(self, y: np.ndarray) -> np.ndarray:
        """Midpoint of the head segment (what a tracking camera sees), SI."""
        y = np.asarray(y, dtype=float)
        th = y[..., 2]
        l0 = self.params.lengths[0] / 2
        return np.stack([y[..., 0] + l0 * np.cos(th), y[..., 1] + l0 * np.sin(th)], -1)


