"""Hydrodynamic interactions (beyond the paper, its conclusion's first next
step): the swimmer's segments and head interact through the fluid, by
regularised Stokeslets (Cortez, Fauci & Medovikov 2005).

The body is a cloud of points: ``points_per_segment`` along each tail
segment's centre line and a sphere of ``head_points`` on the head's
surface.  A point force f_j at x_j moves the fluid at x_i by S(x_i - x_j)
f_j with the regularised Stokeslet

    S(r) = [(|r|^2 + 2 eps^2) I + r r^T] / (8 pi mu (|r|^2 + eps^2)^(3/2)).

The points move with the chain (u = J q', J from its kinematics), so the
forces on the fluid are f = S^-1 J q' and the generalised drag is
R_HI(q) q' with R_HI = J^T S^-1 J (symmetric, positive): it replaces the
resistive-force drag of eqs. 3-5 and couples every segment with every
other.  The magnetic and elastic torques are the chain model's own.  The
system R_HI(q) q' = f(q, t) is integrated by scipy's Radau (stiff; dense,
O(M^3) per evaluation for M points: this is the slow, offline path).

Calibration against the paper, from physics and fixed (it does not move
with the discretisation):

* the fluid: the paper's tail coefficients are resistive-force theory's for
  the whole filament, so mu follows from slender-body theory for the 100 um
  tail of radius a (Table 1's 1 um width: a = 0.5 um),
  eta = 4 pi mu / (ln(L/a) + 1/2): mu = 5.72 mPa s for Table 1
  (:func:`fluid_viscosity`).
  An isolated 10 um segment is then stiffer than the paper's per-length
  coefficient (its own log is ln(l/a)); the interactions between the
  segments bring a straight tail back to it -- this is what the "local"
  model (no interactions between pieces) and the full one tell apart.
* the tail's blob: eps = a / BLOB_RADIUS, fixed by the physical radius; the
  points per segment refine the line of blobs at that eps (the spacing is
  1.6 eps at 8 points per segment, 0.8 eps at 16).
* the head: a sphere with the paper's head drag, 6 pi mu R = zeta_head
  l_head (R = 4.64 um for Table 1), centred where the paper's head is
  (l_head / 2 from the free end) when it fits in the head's length, else
  tangent to the joint: it never reaches into the tail.  Its rotational
  drag is the sphere's, 8 pi mu R^3 (3.4 times the paper's rod-like head),
  a stated physical head.

With mu recalibrated per discretisation (as before) the calibration absorbed
the blob/spacing ratio and the sphere (7.9 um) reached 2.9 um into the first
tail segment; :func:`mml_sim.studies.hydro_study.convergence` measures how
far the drift moves with the points per segment and on the head.
:func:`~mml_sim.studies.hydro_study.compare` reports
the designs' speeds under RFT, under "local" hydrodynamics (each segment
and the head alone: the coefficients' own change) and with the full
interactions, so the two effects are told apart.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

from .blake import BLOB_RADIUS, sphere_points  # noqa: F401 (re-exported)
from .blake import sphere_drag as blake_sphere_drag
from .chain import ChainModel
from .compiled import kernel
from .params import SwimmerParams

# the discretisation's error against the converged full-interaction drift
# (relative, the worst of the three designs at 8 Hz; points per tail segment,
# the head at 96 points): the convergence study of reproduce/report.md
# ("How far the interactions are converged", reproduce/hydro_convergence.json),
# whose limit itself is uncertain by 3-4 %.  The model's default is 8.
DEFAULT_POINTS = 8
STATED_ERROR = {4: 0.18, 8: 0.051, 16: 0.057, 32: 0.049}


def stokeslet_matrix(X: np.ndarray, eps, mu: float, out: np.ndarray | None = None) -> np.ndarray:
    """(3P, 3P) mobility of P regularised Stokeslets at X (P, 3); ``eps``
    one blob size or one per point (the pair uses their mean).  Built by
    the compiled kernel when it is there (its twin of
    :func:`stokeslet_matrix_numpy`: the same numbers, ~10x faster), else by
    that; into ``out`` (float64, C- or Fortran-ordered: the matrix is
    symmetric) when given -- a new matrix of this size costs more in page
    faults than building it."""
    if kernel is None:
        S = stokeslet_matrix_numpy(X, eps, mu)
        if out is None:
            return S
        out[...] = S
        return out
    X = np.ascontiguousarray(X, dtype=float)
    P = len(X)
    e = np.ascontiguousarray(np.broadcast_to(np.asarray(eps, dtype=float), (P,)))
    S = np.empty((3 * P, 3 * P)) if out is None else out
    # (a Fortran-ordered buffer is written through its transpose, the same
    # matrix)
    kernel.stokeslet_matrix(X, e, float(mu), S if S.flags.c_contiguous else S.T)
    return S


def stokeslet_matrix_numpy(X: np.ndarray, eps, mu: float) -> np.ndarray:
    """:func:`stokeslet_matrix` in numpy (the reference)."""
    X = np.asarray(X, dtype=float)
    P = len(X)
    e = np.broadcast_to(np.asarray(eps, dtype=float), (P,))
    # blake.stokeslet's tensor, written straight into the (3P, 3P) layout
    # with its scale folded in (the same numbers to rounding; 3x faster)
    ep = (e[:, None] + e[None, :]) / 2
    ep *= ep
    r = [X[:, None, k] - X[None, :, k] for k in range(3)]        # (P, P) each
    r2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2]
    inv = r2 + ep
    inv = 1.0 / (inv * np.sqrt(inv) * (8 * math.pi * mu))        # 1 / (8 pi mu d^3)
    diag = (r2 + 2 * ep) * inv
    S = np.empty((P, 3, P, 3))
    for i in range(3):
        ri = r[i] * inv
        for j in range(i, 3):
            v = ri * r[j]
            if i == j:
                v += diag
            S[:, i, :, j] = v
            if j != i:
                S[:, j, :, i] = v
    return S.reshape(3 * P, 3 * P)


def sphere_drag(n: int, radius: float, mu: float, blob: float = 0.3) -> float:
    """Translational drag of a sphere of n surface points (blob = blob size
    over the points' spacing): tends to 6 pi mu a as n grows
    (:func:`.blake.sphere_drag` in free space)."""
    return 6 * math.pi * mu * radius * blake_sphere_drag(n, None, blob)[0]


def rod_drag(length: float, eps: float, mu: float, spacing: float | None = None):
    """(zeta_par, zeta_perp) per unit length of a straight line of
    regularised Stokeslets (a rod), translating along and across itself."""
    ds = eps / 2 if spacing is None else spacing
    n = max(2, int(round(length / ds)))
    X = np.zeros((n, 3))
    X[:, 0] = (np.arange(n) + 0.5) * length / n
    S = stokeslet_matrix(X, eps, mu)
    out = []
    for U in ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0]):
        f = np.linalg.solve(S, np.tile(U, n))
        out.append(float(f.reshape(n, 3) @ np.asarray(U) @ np.ones(n)) / length)
    return tuple(out)


def fluid_viscosity(params: SwimmerParams, tail_radius_m: float = 0.5e-6) -> float:
    """The viscosity for which slender-body theory gives the paper's
    perpendicular tail coefficient for the whole tail (Pa s):
    eta (ln(L/a) + 1/2) / (4 pi), L the tail's length, a its radius."""
    if not (math.isfinite(tail_radius_m) and tail_radius_m > 0):
        raise ValueError(f"tail_radius_m: must be > 0, got {tail_radius_m!r}")
    i = 1 if params.has_head else 0
    L = params.tail_length if params.has_head else params.total_length
    if not L > 2 * tail_radius_m:
        raise ValueError("the tail must be slender: length > its width")
    # free slender-body theory's C_perp = 4 pi mu / (ln(L/a) + 1/2)
    return float(params.eta[i] * (math.log(L / tail_radius_m) + 0.5) / (4 * math.pi))


def _resistance(X, J, eps, mu, pieces=None, work=None, sym=None) -> np.ndarray:
    """J^T S^-1 J for points X moving as J q' (the Stokeslet mobility S is
    symmetric positive definite: a Cholesky solve); ``pieces`` (one label per
    point): only points of the same piece interact (the "local" model).
    ``work``: a (3P, 3P) buffer for S and its factor (overwritten).

    ``sym`` (from :func:`_mirror_rows`): the points are symmetric about the
    swimming plane (each in it, or one of a mirrored pair) and move in it.
    By the symmetry the forces are even in z in the plane's directions and
    odd out of it (none on a point in the plane), f = P g with P's columns
    the symmetric combinations ``sym`` = (in-plane rows, pair rows +, pair
    rows - for x and y, pair rows + and - for z), so J^T S^-1 J =
    Jr^T (P^T S P)^-1 Jr with Jr = P^T J: the same resistance from a system
    ~0.58 the size (~0.2 the factorisation's cost)."""
    S = stokeslet_matrix(X, eps, mu, out=work)
    if pieces is not None:
        piece = np.repeat(pieces, 3)
        S *= piece[:, None] == piece[None, :]
    if sym is not None:
        a, pu, pl, zu, zl = sym

        def red(M, axis):
            take = (lambda i: M[i]) if axis == 0 else (lambda i: M[:, i])
            return np.concatenate([take(a), take(pu) + take(pl), take(zu) - take(zl)], axis)

        S, J = red(red(S, 1), 0), red(J, 0)
    # (factored in place: a copy of S would cost as much as the build)
    return J.T @ scipy.linalg.cho_solve(scipy.linalg.cho_factor(S, overwrite_a=True,
                                                               check_finite=False), J,
                                        check_finite=False)


def _mirror_rows(z: np.ndarray, pairs: np.ndarray):
    """The symmetric combinations of a point set: ``z`` each point's height
    above the plane, ``pairs`` (K, 2) the mirrored pairs (upper, lower);
    every other point must lie in the plane.  Rows (3 p + c) of
    :func:`_resistance`'s ``sym``."""
    paired = np.zeros(len(z), dtype=bool)
    paired[pairs.ravel()] = True
    if np.any(z[~paired] != 0.0) or np.any(z[pairs[:, 0]] != -z[pairs[:, 1]]):
        raise ValueError("mirror: points must lie in the plane or in mirrored pairs")
    inplane = np.flatnonzero(~paired)
    a = np.stack([3 * inplane, 3 * inplane + 1], 1).ravel()
    u, l_ = pairs[:, 0], pairs[:, 1]
    pu = np.stack([3 * u, 3 * u + 1], 1).ravel()
    pl = np.stack([3 * l_, 3 * l_ + 1], 1).ravel()
    return a, pu, pl, 3 * u + 2, 3 * l_ + 2


def _work(obj, size: int) -> np.ndarray:
    """obj's reused (size, size) buffer for the mobility and its factor
    (Fortran-ordered, as LAPACK factors it in place)."""
    w = obj.__dict__.get("_work_S")
    if w is None or w.shape[0] != size:
        w = np.empty((size, size), order="F")
        obj.__dict__["_work_S"] = w
    return w


class StokesletSwimmer:
    """The chain swimmer with hydrodynamic interactions (see the module
    docstring).  ``local=True`` drops the interactions between segments and
    the head (each piece with its own points only)."""

    def __init__(self, params: SwimmerParams, tail_radius_m: float = 0.5e-6,
                 points_per_segment: int = DEFAULT_POINTS, head_points: int = 96,
                 local: bool = False,
                 mu: float | None = None, mirror: bool = False):
        self.params = params
        self.model = ChainModel(params)
        self.local = local
        p = params
        eps_t = tail_radius_m / BLOB_RADIUS
        has_head = p.has_head
        if mu is None:
            mu = fluid_viscosity(p, tail_radius_m)
        if not (math.isfinite(mu) and mu > 0):
            raise ValueError(f"mu: must be > 0, got {mu!r}")
        self.mu = float(mu)
        # the points: (segment, position in the segment's frame from its first end)
        pts, seg, eps = [], [], []
        for i in range(p.n_segments):
            if i == 0 and has_head:
                Rh = p.xi[0] * p.lengths[0] / (6 * math.pi * mu)   # the paper's head drag
                self.head_radius = Rh
                # centred as the paper's head, or tangent to the joint if larger
                self.head_centre = min(p.lengths[0] / 2, p.lengths[0] - Rh)
                sp = sphere_points(head_points, Rh, mirror=mirror)
                h = math.sqrt(4 * math.pi * Rh ** 2 / head_points)
                pts.append(sp + np.array([self.head_centre, 0.0, 0.0]))
                eps += [0.3 * h] * head_points
                seg += [0] * head_points
            else:
                n = points_per_segment
                s = (np.arange(n) + 0.5) / n * p.lengths[i]
                pts.append(np.stack([s, np.zeros(n), np.zeros(n)], 1))
                eps += [eps_t] * n
                seg += [i] * n
        self.local_pts = np.vstack(pts)
        # a head lattice symmetric about the plane: the resistance from the
        # symmetric half-system (the same numbers; _resistance's sym)
        self.mirror = bool(mirror) and has_head
        self.pairs = self.sym = None
        if self.mirror:
            half = head_points // 2
            self.pairs = np.stack([np.arange(half), np.arange(half, head_points)], 1)
            self.sym = _mirror_rows(self.local_pts[:, 2], self.pairs)
        self.seg = np.array(seg)
        self.eps = np.array(eps)
        self.nfev = 0

    def _geometry(self, y: np.ndarray):
        """Points (P, 3) in the world and J (3P, n): their velocity per
        generalised velocity (x_1, y_1, theta_b)."""
        m = self.model
        th = y[2:]
        body = m.body_of_segment[self.seg]
        # each segment's first end, from the chain (eq. 1)
        starts = m.segment_starts(y)                      # (N, 2)
        # local coordinates are from each segment's first end, along it
        c, s = np.cos(th[body]), np.sin(th[body])
        lx, ly, lz = self.local_pts.T
        X = np.stack([starts[self.seg, 0] + c * lx - s * ly,
                      starts[self.seg, 1] + s * lx + c * ly, lz], 1)
        P = len(X)
        n = m.n_state
        J = np.zeros((P, 3, n))
        J[:, 0, 0] = 1.0
        J[:, 1, 1] = 1.0
        # d X / d theta_b: body b turns about its first end x_b (its points
        # move as z x (X - x_b)); the bodies after it keep their angles and
        # are carried along by z x (x_{b+1} - x_b) = L_b n_b (eq. 1)
        first_seg = np.array([np.argmax(m.body_of_segment == b) for b in range(m.n_bodies)])
        x_b = starts[first_seg]
        Lb = m.Lb * m.units.L
        for b in range(m.n_bodies):
            on = body == b
            r = X[on, :2] - x_b[b]
            J[on, 0, 2 + b] = -r[:, 1]
            J[on, 1, 2 + b] = r[:, 0]
            after = body > b
            J[after, 0, 2 + b] = -Lb[b] * math.sin(th[b])
            J[after, 1, 2 + b] = Lb[b] * math.cos(th[b])
        return X, J.reshape(3 * P, n)

    # integrated by the dense core (cores.DenseCore: scipy's Radau),
    # never by the banded ones; the chain model supplies the geometry
    dense = True
    _FROM_CHAIN = ("params", "units", "n_state", "n_bodies", "straight_state", "check_state",
                   "to_internal", "to_si", "segment_starts", "segment_angles", "head_center",
                   "body_of_segment", "torques")

    def __getattr__(self, name):
        if name in StokesletSwimmer._FROM_CHAIN:
            return getattr(self.__dict__["model"], name)
        raise AttributeError(name)

    nlu = 0

    def resistance(self, y: np.ndarray) -> np.ndarray:
        """R_HI(q) (SI): generalised drag per generalised velocity."""
        X, J = self._geometry(y)
        pieces = self.seg if self.local else None
        return _resistance(X, J, self.eps, self.mu, pieces, _work(self, 3 * len(X)), self.sym)

    def generalised_forces(self, t: float, y: np.ndarray, field) -> np.ndarray:
        """The chain's magnetic and spring torques on the angles (SI), no force."""
        m = self.model
        tq = m.torques(m.to_internal(y), np.asarray(field(t), dtype=float)) * m.units.torque
        return np.r_[0.0, 0.0, tq]

    def fun(self, t: float, y: np.ndarray, field) -> np.ndarray:
        """dy/dt (SI): R_HI(q) q' = the chain's magnetic and spring torques."""
        self.nfev += 1
        return np.linalg.solve(self.resistance(y), self.generalised_forces(t, y, field))

    def fun_internal(self, t: float, yi: np.ndarray, field) -> np.ndarray:
        m = self.model
        return m.to_internal(self.fun(t, m.to_si(yi), field))

    def newton_jacobian(self, t: float, yi: np.ndarray, field) -> np.ndarray:
        """The Jacobian the dense core's Newton iteration takes (internal
        units): R(q)^-1 dQ/dq with the resistance frozen at q -- the stiff
        part, the springs' and the magnetic torque's, exact; the slow
        change of R with the shape left out (it changes the iteration's
        rate, not its result).  One resistance instead of the 2 n + 1 of a
        finite-difference Jacobian: ~1.4x fewer evaluations per period."""
        m = self.model
        J = np.linalg.solve(self.resistance(m.to_si(yi)), self._torque_jacobian(t, yi, field))
        J[:2] /= m.units.L
        return J

    def _torque_jacobian(self, t: float, yi: np.ndarray, field) -> np.ndarray:
        """d(generalised forces, SI) / d(internal state): the springs' and
        the magnetic torque's, on the angles (tridiagonal)."""
        m = self.model
        jd, jl, ju = m.torque_jacobian(yi, np.asarray(field(t), dtype=float))
        n = m.n_state
        dQ = np.zeros((n, n))
        k = np.arange(n - 2)
        dQ[2 + k, 2 + k] = jd
        dQ[3 + k[:-1], 2 + k[:-1]] = jl
        dQ[2 + k[:-1], 3 + k[:-1]] = ju
        dQ *= m.units.torque
        return dQ

    def jac(self, t: float, y: np.ndarray, field) -> np.ndarray:
        """d fun / d y (SI) by central differences (1e-7 of a body length / rad)."""
        y = np.asarray(y, dtype=float)
        n = y.size
        h = np.full(n, 1e-7)
        h[:2] *= self.params.total_length
        J = np.empty((n, n))
        for j in range(n):
            d = np.zeros(n)
            d[j] = h[j]
            J[:, j] = (self.fun(t, y + d, field) - self.fun(t, y - d, field)) / (2 * h[j])
        return J


class StokesletGroup:
    """K swimmers in one fluid, coupled by their hydrodynamic interactions:
    all their points in one regularised-Stokeslet system, so the resistance
    of the group, J^T S^-1 J with J block-diagonal (each swimmer's own
    kinematics), couples every swimmer with every other.  The state is the
    swimmers' states one after the other; one field drives them all.  The
    swimmers must share the fluid's viscosity."""

    dense = True
    nlu = 0

    def __init__(self, swimmers):
        self.swimmers = list(swimmers)
        if not self.swimmers or not all(isinstance(s, StokesletSwimmer) for s in self.swimmers):
            raise ValueError("swimmers: need one or more StokesletSwimmer")
        mus = [s.mu for s in self.swimmers]
        if max(mus) > min(mus) * (1 + 1e-12):
            raise ValueError(f"swimmers: one fluid, one viscosity; got {mus}")
        self.mu = mus[0]
        self.sizes = [s.n_state for s in self.swimmers]
        self.cuts = np.cumsum([0] + self.sizes)
        self.n_state = int(self.cuts[-1])
        self.nfev = 0
        self.local = False

    def split(self, Y: np.ndarray) -> list:
        """Each swimmer's part of a group state (..., n_state)."""
        return [Y[..., a:b] for a, b in zip(self.cuts[:-1], self.cuts[1:])]

    def straight_state(self, starts=None) -> np.ndarray:
        """Straight swimmers at rest, swimmer k's head free end at starts[k]
        (x, y[, theta]) (default: 200 um apart along y)."""
        if starts is None:
            starts = [(0.0, 200e-6 * k) for k in range(len(self.swimmers))]
        if len(starts) != len(self.swimmers):
            raise ValueError("starts: one per swimmer")
        return np.concatenate([s.straight_state(*st) for s, st in zip(self.swimmers, starts)])

    def check_state(self, Y, name="y"):
        Y = np.asarray(Y, dtype=float)
        if Y.shape != (self.n_state,) or not np.all(np.isfinite(Y)):
            raise ValueError(f"{name}: expected {self.n_state} finite values")
        return Y

    def to_internal(self, Y):
        return np.concatenate([s.to_internal(y) for s, y in zip(self.swimmers, self.split(Y))],
                              -1)

    def to_si(self, Y):
        return np.concatenate([s.to_si(y) for s, y in zip(self.swimmers, self.split(Y))], -1)

    def resistance(self, Y: np.ndarray) -> np.ndarray:
        parts = [s._geometry(y) for s, y in zip(self.swimmers, self.split(Y))]
        X = np.vstack([p[0] for p in parts])
        J = scipy.linalg.block_diag(*[p[1] for p in parts])
        eps = np.concatenate([s.eps for s in self.swimmers])
        if "_sym" not in self.__dict__:          # mirrored only if every swimmer is
            offs = np.cumsum([0] + [len(s.seg) for s in self.swimmers])
            self._sym = None if not all(s.mirror for s in self.swimmers) else _mirror_rows(
                X[:, 2], np.vstack([s.pairs + o for s, o in zip(self.swimmers, offs)]))
        return _resistance(X, J, eps, self.mu, work=_work(self, 3 * len(X)), sym=self._sym)

    def fun(self, t: float, Y: np.ndarray, field) -> np.ndarray:
        self.nfev += 1
        Q = np.concatenate([s.generalised_forces(t, y, field)
                            for s, y in zip(self.swimmers, self.split(Y))])
        return np.linalg.solve(self.resistance(Y), Q)

    def fun_internal(self, t: float, Yi: np.ndarray, field) -> np.ndarray:
        return self.to_internal(self.fun(t, self.to_si(Yi), field))

    def newton_jacobian(self, t: float, Yi: np.ndarray, field) -> np.ndarray:
        """StokesletSwimmer.newton_jacobian for the group: the group's
        resistance frozen at Yi, each swimmer's own torque Jacobian (one
        resistance instead of the 2 n + 1 of finite differences)."""
        parts = self.split(Yi)
        dQ = scipy.linalg.block_diag(*[s._torque_jacobian(t, y, field)
                                        for s, y in zip(self.swimmers, parts)])
        J = np.linalg.solve(self.resistance(self.to_si(Yi)), dQ)
        k = 0
        for s in self.swimmers:
            J[k:k + 2] /= s.units.L
            k += s.n_state
        return J

    @property
    def params(self):
        return self.swimmers[0].params

    @property
    def units(self):
        return self.swimmers[0].units


def steady_drift(sw, field, periods: int = 6, steady: int = 2, rtol: float = 1e-6) -> float:
    """Steady displacement per cycle (m) of x_1 along x: a StokesletSwimmer,
    or a ChainModel (RFT, for comparison, on the same integrator)."""
    from scipy.integrate import solve_ivp
    T = field.period
    y0 = (sw if isinstance(sw, ChainModel) else sw.model).straight_state()
    te = np.arange(periods + 1) * T
    sol = solve_ivp(lambda t, y: sw.fun(t, y, field), (0.0, periods * T), y0, method="Radau",
                    t_eval=te, rtol=rtol, atol=1e-12)
    if not sol.success:
        raise RuntimeError(sol.message)
    x = sol.y[0]
    return float(x[-1] - x[-1 - steady]) / steady
