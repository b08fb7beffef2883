"""The optimiser's local stage: the design problem with its constraints
written out (not folded into a penalty), solved by SLSQP from a point of the
global search, and the first-order optimality (KKT) check of the answer.

Why not a penalty here: differential evolution needs one number per design,
so the global stage scores ``-speed + 100 x violation``.  That function has
a kink on every constraint, and a derivative-free polish (Powell) stalls
on it short of the optimum -- the point the global stage reports sits a few
nm inside a thickness bound while a faster feasible design lies along it.
SLSQP takes the constraints as they are and stops at a point where the
gradient of the speed is balanced by the active constraints with
non-negative multipliers; :func:`kkt` checks that balance independently of
the solver.

The local variables are the continuous ones that change the design
smoothly: the thickness profile, the coating (when the design is coated)
and the freed frequency / field angle / tail length.  The uncoated joints'
positions (they round to a joint) and the integers are held.

Constraints, each scaled to be >= 0 when met and O(1) (values in
result.json):

* ``thickness k``: (t_k + 2 c) / t_min - 1 for every tail segment k;
* ``bare film j-1|j``: t / t_min - 1 for the two segments of an uncoated
  joint j;
* ``joint angle``: 1 - max |joint angle| / max_joint_rad;
* ``turn``: 1 - |turn per period| / MAX_TURN_PER_PERIOD (a periodic state);
* ``relaxation``: 1 - slowest relaxation / max_relaxation_s.

Gradients are central differences (one-sided at a bound) with steps of
1e-3 in the unit variables (0.1 nm of Permalloy) and 1e-3 in log frequency;
the evaluations run at ``rtol`` 1e-7, where the integrator's noise in the
speed (< 1e-9 relative) is far below what such a step resolves.
"""
from __future__ import annotations

import numpy as np

from .design_space import Space, decode, thickness_margins
from .steady import MAX_TURN_PER_PERIOD, evaluate

LOCAL_RTOL = 1e-7
STEP = 1e-3
ACTIVE = 1e-4          # a scaled constraint (or a bound, in its variable's unit) this close is active
KKT_TOL = 1e-3         # the stationarity residual (relative to |f|, per unit variable) that passes


def local_mask(space: Space, x) -> np.ndarray:
    """The entries of the decision vector that the local stage moves."""
    d = decode(x, space)
    out = []
    for name, _, _, integer in space.slots():
        out.append(not integer and not name.startswith("uncoated")
                   and not (name == "coat" and d.coat_m == 0.0))
    return np.array(out, dtype=bool)


class Problem:
    """The design problem around the point ``x`` of the decision vector,
    in the local variables z (``local_mask``); evaluations are cached, so
    the objective and the constraints at one z cost one evaluation."""

    def __init__(self, x, space: Space, rtol: float = LOCAL_RTOL):
        self.space, self.rtol = space, rtol
        self.x = np.array(x, dtype=float)
        self.mask = local_mask(space, self.x)
        bounds, _ = space.bounds()
        sl = space.slots()
        self.names = [sl[i][0] for i in np.flatnonzero(self.mask)]
        self.lo = np.array([bounds[i][0] for i in np.flatnonzero(self.mask)], dtype=float)
        self.hi = np.array([bounds[i][1] for i in np.flatnonzero(self.mask)], dtype=float)
        self.z0 = np.clip(self.x[self.mask], self.lo, self.hi)
        # the constraints' structure is the start's: its uncoated joints
        # (held, like every discrete variable) each have their bare films
        self.uncoated = list(decode(self.x, space).uncoated)
        self._cache: dict = {}
        self.nfev = 0

    def full(self, z) -> np.ndarray:
        xx = self.x.copy()
        xx[self.mask] = np.clip(np.asarray(z, dtype=float), self.lo, self.hi)
        return xx

    def run(self, z) -> dict:
        key = self.full(z).tobytes()
        if key not in self._cache:
            d = decode(self.full(z), self.space)
            self.nfev += 1
            self._cache[key] = evaluate(d.params, d.frequency_hz, d.bx_t, d.by_t, self.rtol,
                                        max_relaxation_s=10 * self.space.max_relaxation_s,
                                        hydro=self.space.medium())
        return self._cache[key]

    def value(self, z) -> float:
        """The objective's value (um/s or um per cycle; larger is better)."""
        r = self.run(z)
        return (r["speed_m_s"] if self.space.objective == "speed" else abs(r["steady_m"])) * 1e6

    def f(self, z) -> float:
        return -self.value(z)

    def constraint_names(self) -> list[str]:
        d = decode(self.x, self.space)
        names = [f"thickness {k}" for k in range(d.thickness_m.size)]
        for j in self.uncoated:
            names += [f"bare film {j - 1}|{j}", f"bare film {j}|{j}"]
        return names + ["joint angle", "turn", "relaxation"]

    def g(self, z) -> np.ndarray:
        sp = self.space
        d = decode(self.full(z), sp)
        out = list(thickness_margins(sp, d.thickness_m, d.coat_m, self.uncoated))
        r = self.run(z)
        out += [1.0 - r["max_joint_rad"] / sp.max_joint_rad,
                1.0 - abs(r.get("turn_per_period_rad", 0.0)) / MAX_TURN_PER_PERIOD,
                1.0 - r["relaxation_s"] / sp.max_relaxation_s]
        return np.array(out)

    def _steps(self, z, i) -> tuple[np.ndarray, np.ndarray, float]:
        """Central difference points for variable i (one-sided at a bound)."""
        h = STEP
        a, b = z.copy(), z.copy()
        a[i] = min(self.hi[i], z[i] + h)
        b[i] = max(self.lo[i], z[i] - h)
        return a, b, a[i] - b[i]

    def grad_f(self, z) -> np.ndarray:
        z = np.asarray(z, dtype=float)
        out = np.empty(z.size)
        for i in range(z.size):
            a, b, dz = self._steps(z, i)
            out[i] = (self.f(a) - self.f(b)) / dz
        return out

    def jac_g(self, z) -> np.ndarray:
        z = np.asarray(z, dtype=float)
        cols = []
        for i in range(z.size):
            a, b, dz = self._steps(z, i)
            cols.append((self.g(a) - self.g(b)) / dz)
        return np.array(cols).T


def solve(x, space: Space, rtol: float = LOCAL_RTOL, budget: int = 600) -> dict:
    """SLSQP from ``x`` with the constraints explicit; at most about
    ``budget`` evaluations.  Returns the new decision vector, its value,
    the KKT check at the start and at the answer, and SLSQP's message.  The
    start is kept when SLSQP ends infeasible or slower than a feasible
    start."""
    from scipy.optimize import minimize
    pb = Problem(x, space, rtol)
    n = pb.z0.size
    start = {"value": pb.value(pb.z0), "kkt": kkt(pb, pb.z0)}
    if n == 0:
        return {"x": [float(v) for v in pb.x], "value": start["value"], "start": start,
                "kkt": start["kkt"], "nfev": pb.nfev, "iterations": 0,
                "message": "no continuous variable to move", "variables": []}
    per_iter = 2 * n + 1
    res = minimize(pb.f, pb.z0, jac=pb.grad_f, method="SLSQP",
                   bounds=list(zip(pb.lo, pb.hi)),
                   constraints=[{"type": "ineq", "fun": pb.g, "jac": pb.jac_g}],
                   options={"maxiter": max(3, budget // per_iter), "ftol": 1e-9})
    z = np.clip(res.x, pb.lo, pb.hi)
    end = kkt(pb, z)
    better = end["feasible"] and (not start["kkt"]["feasible"]
                                  or pb.value(z) >= start["value"])
    if not better:
        z, end = pb.z0, start["kkt"]
    return {"x": [float(v) for v in pb.full(z)], "value": pb.value(z), "start": start,
            "kkt": end, "nfev": pb.nfev, "iterations": int(res.nit),
            "message": str(res.message), "kept_start": not better, "variables": pb.names}


def kkt(pb: Problem, z) -> dict:
    """First-order optimality of the local problem at z (minimise f subject
    to g(z) >= 0 and the bounds): the gradient of f must be a non-negative
    combination of the active constraints' gradients (bounds included),
    grad f = sum_i lambda_i grad g_i with lambda_i >= 0.  The multipliers
    come from non-negative least squares; ``stationarity`` is what no
    active constraint holds, |grad f - J^T lambda| / |f|: the relative
    gain in the objective per unit step of the (unit-scaled) variables
    still on offer.  At a KKT point it is the finite differences' error
    (~1e-6 here); a point short of the optimum shows the gain it leaves
    (Table 1's tail at 30 Hz, 80 nm against the best 59.6 nm: 0.75)."""
    from scipy.optimize import nnls
    z = np.asarray(z, dtype=float)
    gf = pb.grad_f(z)
    gv = pb.g(z)
    J = pb.jac_g(z)
    names = pb.constraint_names()
    rows, labels = [], []
    for i in np.flatnonzero(gv < ACTIVE):
        rows.append(J[i])
        labels.append(names[i])
    for i, name in enumerate(pb.names):
        span = pb.hi[i] - pb.lo[i]
        if z[i] - pb.lo[i] <= ACTIVE * span:
            rows.append(np.eye(z.size)[i])
            labels.append(f"{name} >= lower bound")
        if pb.hi[i] - z[i] <= ACTIVE * span:
            rows.append(-np.eye(z.size)[i])
            labels.append(f"{name} <= upper bound")
    norm = float(np.linalg.norm(gf))
    if rows:
        lam, resid = nnls(np.array(rows).T, gf)
    else:
        lam, resid = np.zeros(0), norm
    scale = abs(pb.f(z))
    stat = resid / scale if scale > 0 else (0.0 if resid == 0 else np.inf)
    feasible = bool(gv.min() >= -1e-6)
    return {"feasible": feasible, "stationarity": float(stat),
            "gradient": {n: float(v) for n, v in zip(pb.names, gf)}, "gradient_norm": norm,
            "active": {lab: float(v) for lab, v in zip(labels, lam)},
            "constraints": {n: float(v) for n, v in zip(names, gv)},
            "ok": bool(feasible and stat <= KKT_TOL and np.all(np.isfinite(gf))),
            "tolerance": KKT_TOL}


def describe(k: dict) -> str:
    """One line for a KKT check."""
    act = ", ".join(f"{n} ({v:.3g})" for n, v in k["active"].items() if v > 0) or "none"
    return (f"{'KKT point' if k['ok'] else 'not a KKT point'}: feasible {k['feasible']}, "
            f"stationarity residual {k['stationarity']:.2e} (tolerance {k['tolerance']:g}); "
            f"active constraints (multipliers): {act}")

