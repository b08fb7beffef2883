"""The swimmer's equations of motion (eqs. 1-9 of the paper), two ways.

``ChainModel`` is the production formulation: reduced coordinates
``q = (x_1, y_1, theta_1 .. theta_B)`` (head free end and one angle per rigid
body) and, for every velocity solve, a *banded* Newton-Euler system in which
each body carries its own force and torque balance and the joint reaction
forces are unknowns.  That system is equivalent to the paper's eq. 8 (force
balance plus torque balance of every tail subsystem k..N about x_k: each of
those is a sum of the per-body balances) but couples only neighbours, so a
solve costs O(N) (LAPACK gbsv with bandwidth 5).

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

Both work in internal units (length unit = the longest segment, drag unit =
the largest drag coefficient, time in seconds) so that the matrices are
O(1); the public API takes and returns SI.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dgbsv, dgbtrf, dgbtrs, zgbsv, zgbtrf, zgbtrs

from .forces import RFT, Drag, Forcing, body_resistance, magnetic_torque, spring_torques
from .params import SwimmerParams

__all__ = ["ChainModel", "LiteralEq10", "Units"]

KL = KU = 5  # half bandwidths of the Newton-Euler system (see _pattern)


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


class ChainModel:
    """Reduced-coordinate model of a head + magnetic tail chain.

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
        # what the compiled kernel takes: the paper's three terms, a constant
        # body-frame drag, no further loads
        self.kernel_ok = not self.position_dependent and not self.forcing
        self.nfev = 0      # velocity solves
        self.nlu = 0       # W factorisations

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

    def velocity_internal(self, yi: np.ndarray, B) -> np.ndarray:
        """dy/dt in internal units for the internal state ``yi`` and field B."""
        th = yi[2:]
        cs = (np.cos(th), np.sin(th))
        return self._solve(th, *self._loads(yi, B, cs), cs, yi)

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

    def resistance_apply(self, yi: np.ndarray, v: np.ndarray) -> np.ndarray:
        """R(q) v: minus the generalised drag force of generalised velocity v.

        Virtual work: a change of theta_b turns body b about x_b and carries
        the bodies after it along by L_b n_b.  ``yi`` and ``v`` (internal
        units) may be (n,) or a batch (s, n); O(N) per state.
        """
        v = np.asarray(v, dtype=float)
        Q = np.asarray(yi, dtype=float).reshape(-1, self.n_state)
        out = self._residual(Q, v.reshape(-1, self.n_state), None)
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
        return self._residual(Q, K, (B[:, 0] + 1j * B[:, 1])[:, None])

    def _residual(self, Q, K, Bc):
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
