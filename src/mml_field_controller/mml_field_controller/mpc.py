"""Model-predictive steering on the swimmer's own model (no rclpy).

The law ``mpc`` of the controller.  Every ``step_s`` it chooses the field
axis's heading over the next ``horizon_s`` by simulating the swimmer with
the core (:mod:`mml_sim.model`, the same equations the swimmer node
integrates) and minimising a least-squares cost on the predicted,
period-averaged head path:

* cross-track: the distance of the averaged head from the path
  (start -> waypoints), at every half period of the horizon;
* progress: how far the averaged head falls behind a point that runs along
  the path at the swimmer's own straight-line speed (measured on the model
  at start-up);
* turning: a small price on each heading change, so the plan is smooth.

The decision variables are the heading changes over ``intervals`` equal
parts of the horizon (the heading is piecewise linear in time), bounded by
the turn-rate limit.  A decision is one Gauss-Newton (Levenberg-Marquardt)
step with a finite-difference Jacobian from the previous plan shifted in
time -- a real-time iteration: the iterations accumulate over decisions --
so its cost is fixed.  It takes one rollout of the horizon on the model;
the finite-difference Jacobian and the trial steps turn that rollout
instead of repeating it (:func:`rotated`: the model is invariant under
rotations, so a field axis turned by a slowly changing angle turns the
motion's increments by it), which makes a decision one rollout (~25 ms)
instead of 5 to 7 (``rotated_trials=False`` keeps them all full rollouts).

The horizon must be long.  The head trails the pivot by ~40 um, so a turn
begun now shows its benefit for the head only after the swimmer has covered
about twice that (~12 s at 6.5 um/s); over a short horizon turning only
makes the head swing out and the optimum is to go straight past the corner.
The pivot's path of the corner law (its arcs keep the head on the path) in
the cost carries that far-sighted part; the head's own distance from the
path, weighted as much as the horizon allows, trims it.

What the controller cannot measure it simulates: the tail's shape and the
stroke.  A *shadow* swimmer runs on the model alongside the real one, driven
by the headings the controller has actually sent, delayed by the loop's
latency (the generator's send-ahead: a heading takes effect ``latency_s``
after the odometry it answers).  At each decision the shadow is re-anchored
to the measurements: rotated and shifted so that its head and pivot,
averaged over the last field period, match the measured averages.  The
shape it keeps is right after a few relaxation times (~27 ms for Table 1),
because it follows from the field alone.

Why not CasADi / do-mpc / OSQP: the model is a stiff ODE with a compiled
implicit integrator, and the problem has 3 variables; a QP solver would need
a linearisation we get as cheaply from 3 extra rollouts (scipy's
least_squares was tried: its trust region starts at the size of the warm
start, ~1e-3 rad, and did not move in 3 iterations), and an algebraic
modelling layer would mean writing the physics a fifth time.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from mml_sim import fields
from mml_sim.model import ChainModel
from mml_sim.model.averages import uniform_window_means
from mml_sim.model.integrate import integrate
from mml_sim.model.rigid import pivot_offset

from .paths import Polyline, corner_path


@dataclass(frozen=True)
class MPCSettings:
    horizon_m: float = 50e-6        # how far the plan looks: the time to swim this far...
    horizon_s: float = 8.0          # ...but at most this long (after the latency)
    intervals: int = 3              # heading changes per plan (decision variables)
    step_s: float = 1.0             # time between decisions
    latency_s: float = 0.16         # command -> field (the generator's lead_s)
    cross_weight: float = 0.5       # per um of the head's distance from the path
    pivot_weight: float = 1.0       # per um of the pivot's distance from its path
    progress_weight: float = 0.3    # per um behind the reference point
    turn_weight: float = 2.0        # per rad of heading change
    waypoint_weight: float = 3.0    # per um the head misses the next waypoint by (beyond
    #                                 half the arrival tolerance), once the plan passes it
    tolerance_m: float = 5e-6       # the arrival tolerance (the controller's)
    iterations: int = 1             # Gauss-Newton iterations per decision
    rtol: float = 1e-3              # integrator tolerance of the rollouts
    # the Jacobian's and the trial's rollouts as the base rollout turned
    # (:func:`rotated`): one rollout of the model per decision instead of
    # 5 to 7; False: every one a rollout of the model
    rotated_trials: bool = True

    def __post_init__(self):
        for name in ("horizon_m", "horizon_s", "step_s", "cross_weight", "progress_weight", "rtol"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be finite and > 0, got {v!r}")
        for name in ("latency_s", "turn_weight", "pivot_weight", "waypoint_weight",
                     "tolerance_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: must be finite and >= 0, got {v!r}")
        if not (isinstance(self.intervals, int) and 1 <= self.intervals <= 10):
            raise ValueError(f"intervals: an integer 1..10, got {self.intervals!r}")
        if not (isinstance(self.iterations, int) and 1 <= self.iterations <= 20):
            raise ValueError(f"iterations: an integer 1..20, got {self.iterations!r}")


def _heading_fn(tk: np.ndarray, hk: np.ndarray):
    """theta(t): linear between the knots, constant outside."""
    def theta(t):
        return float(np.interp(t, tk, hk))
    return theta


class Shadow:
    """The swimmer simulated alongside the real one (times in seconds from
    the first measurement, so the phase stays exact on a wall clock)."""

    SAMPLES = 16                    # per field period, for the period averages

    def __init__(self, model: ChainModel, b_par_t: float, b_perp_t: float,
                 frequency_hz: float, latency_s: float, rtol: float = 1e-4):
        self.model = model
        self.b_par, self.b_perp, self.f = float(b_par_t), float(b_perp_t), float(frequency_hz)
        self.T = 1.0 / self.f
        self.latency = float(latency_s)
        self.rtol = rtol
        self.offset = pivot_offset(model.params)
        self.t0 = None               # the clock's time of the shadow's t = 0
        self.t = 0.0
        self.y = None
        self._ct: list[float] = []   # command times (shadow time)
        self._ch: list[float] = []   # commanded headings (unwrapped, rad)

    # ------------------------------------------------------------- input
    def start(self, t: float, head_xy, yaw: float) -> None:
        """A straight swimmer with its head centre at ``head_xy`` facing ``yaw``."""
        self.t0, self.t = float(t), 0.0
        l0 = self.model.params.lengths[0] / 2
        x0 = np.asarray(head_xy, dtype=float) - l0 * np.array([math.cos(yaw), math.sin(yaw)])
        self.y = self.model.straight_state(x0[0], x0[1], yaw)
        self._ct, self._ch = [], []

    def command(self, t: float, heading: float) -> None:
        """The heading sent at clock time ``t`` (unwrapped onto the last one)."""
        h = float(heading)
        if self._ch:
            h = self._ch[-1] + math.remainder(h - self._ch[-1], 2 * math.pi)
        tt = t - self.t0
        if self._ct and tt <= self._ct[-1]:
            self._ch[-1] = h
            return
        self._ct.append(tt)
        self._ch.append(h)

    @property
    def last_heading(self) -> float:
        return self._ch[-1]

    # ----------------------------------------------------------- physics
    def _field(self, tk, hk):
        return fields.Steered(_heading_fn(tk, hk), self.b_par, self.b_perp, self.f,
                              headings=lambda ts: np.interp(ts, tk, hk))

    def _applied(self):
        """Knots of the heading the coils apply: the commands, ``latency`` later."""
        return np.asarray(self._ct) + self.latency, np.asarray(self._ch)

    def head_and_pivot(self, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h = self.model.head_center(ys)
        th = ys[..., 2]
        return h, h + self.offset * np.stack([np.cos(th), np.sin(th)], -1)

    def advance(self, t: float):
        """Run the shadow to clock time ``t``; return its head and pivot
        averaged over the last field period (None if it has not run a
        whole period since the last call)."""
        t1 = t - self.t0
        if t1 <= self.t + 1e-9:
            return None
        tk, hk = self._applied()
        n = self.SAMPLES
        te = None
        if t1 - self.t >= self.T:
            te = np.linspace(t1 - self.T, t1, n + 1)
        # (the applied heading changes every command, ~100 times a second, by
        # a little: no breakpoints, the error control follows it)
        sol = integrate(self.model, self._field(tk, hk), (self.t, t1), self.y, t_eval=te,
                        rtol=self.rtol)
        ys = sol.y
        self.y = ys[-1].copy()
        self.t = t1
        if te is None:
            return None
        h, q = self.head_and_pivot(ys)
        return (uniform_window_means(h, [len(h) - 1], len(h) - 1)[0],
                uniform_window_means(q, [len(q) - 1], len(q) - 1)[0])

    def anchor(self, shadow_avg, measured_avg) -> float:
        """Rotate and shift the shadow so its averaged head and pivot match
        the measured ones; returns the position correction (m)."""
        (ps, qs), (pm, qm) = shadow_avg, measured_avg
        d = math.atan2(*(qm - pm)[::-1]) - math.atan2(*(qs - ps)[::-1])
        d = math.remainder(d, 2 * math.pi)
        c, s = math.cos(d), math.sin(d)
        R = np.array([[c, -s], [s, c]])
        y = self.y.copy()
        y[:2] = R @ (y[:2] - ps) + pm
        y[2:] += d
        self.y = y
        return float(np.hypot(*(pm - ps)))

    def rollout(self, tk_future, hk_future, t_end: float, t_eval: np.ndarray) -> np.ndarray:
        """(head centres, pivots) at ``t_eval`` (shadow time) from the
        shadow's state, with the applied heading history followed by future
        command knots."""
        tk, hk = self._applied()
        keep = tk < tk_future[0] + self.latency
        tk = np.r_[tk[keep], np.asarray(tk_future) + self.latency]
        hk = np.r_[hk[keep], hk_future]
        kinks = [b for b in tk if self.t < b < t_end]
        sol = integrate(self.model, self._field(tk, hk), (self.t, t_end), self.y,
                        t_eval=t_eval, rtol=self.rtol_rollout, breakpoints=kinks)
        ys = sol.y
        return self.head_and_pivot(ys)

    rtol_rollout = 1e-3


def rotated(base: dict, dphi: np.ndarray):
    """(heads, pivots) of a rollout whose field axis turns by ``dphi`` (at
    each sample, rad) more than the base rollout's: the base's motion with
    every pivot increment, and the head about its pivot, turned by that
    much.  Exact for the base itself, and to first order in how fast dphi
    changes against the swimmer's alignment (~27 ms for Table 1) for any
    size of turn: the swimmer's stroke in a turned field is the turned
    stroke (the model is invariant under rotations)."""
    heads, pivots = base["heads"], base["pivots"]
    mid = 0.5 * (dphi[1:] + dphi[:-1])
    d = np.diff(pivots, axis=0)
    c, s = np.cos(mid), np.sin(mid)
    inc = np.stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1]], -1)
    p = np.empty_like(pivots)
    p[0] = pivots[0]
    np.cumsum(inc, axis=0, out=p[1:])
    p[1:] += pivots[0]
    r = heads - pivots
    c, s = np.cos(dphi), np.sin(dphi)
    h = p + np.stack([c * r[:, 0] - s * r[:, 1], s * r[:, 0] + c * r[:, 1]], -1)
    return h, p


def straight_speed(model: ChainModel, b_par_t, b_perp_t, frequency_hz) -> float:
    """The swimmer's steady speed along a fixed field axis (m/s), on the model."""
    T = 1.0 / frequency_hz
    f = fields.Steered(lambda t: 0.0, b_par_t, b_perp_t, frequency_hz)
    te = np.array([4 * T, 12 * T])
    sol = integrate(model, f, (0.0, 12 * T), model.straight_state(), t_eval=te, rtol=1e-6)
    ys = sol.y
    h = model.head_center(ys)
    return float(np.hypot(*(h[1] - h[0]))) / (8 * T)


def gauss_newton(fun, x0, bound: float, iterations: int, step: float = 0.01):
    """Minimise |fun(x)|^2 over the box |x_i| <= bound: Levenberg-Marquardt
    with a forward-difference Jacobian (``step`` rad), a fixed number of
    iterations (so a decision costs at most iterations x (len(x) + 2)
    rollouts) and every trial clipped to the box.  Returns (x, cost)."""
    x = np.clip(np.asarray(x0, dtype=float), -bound, bound)
    r = fun(x)
    cost = float(r @ r)
    lam = 1e-3
    for _ in range(iterations):
        J = np.empty((r.size, x.size))
        for i in range(x.size):
            xi = x.copy()
            h = step if xi[i] + step <= bound else -step
            xi[i] += h
            J[:, i] = (fun(xi) - r) / h
        g = J.T @ r
        A = J.T @ J
        for _ in range(3):               # at most two retries with more damping
            dx = np.linalg.solve(A + lam * (np.diag(np.diag(A)) + 1e-9 * np.eye(x.size)), -g)
            xt = np.clip(x + dx, -bound, bound)
            rt = fun(xt)
            ct = float(rt @ rt)
            if ct < cost:
                x, r, cost = xt, rt, ct
                lam = max(lam / 10, 1e-6)
                break
            lam *= 10
    return x, cost


class MPC:
    """The decision maker: call :meth:`heading` with every measurement."""

    def __init__(self, model: ChainModel, b_par_t: float, b_perp_t: float,
                 frequency_hz: float, turn_rate_rad_s: float,
                 settings: MPCSettings = MPCSettings()):
        self.s = settings
        self.turn_rate = float(turn_rate_rad_s)
        self.shadow = Shadow(model, b_par_t, b_perp_t, frequency_hz, settings.latency_s)
        self.shadow.rtol_rollout = settings.rtol
        self.tol = settings.tolerance_m
        self.speed = straight_speed(model, b_par_t, b_perp_t, frequency_hz)
        # a horizon in distance: what the plan must see (the head ~1.3 pivot
        # offsets on) is a distance; a fast swimmer's long horizon reaches
        # past the next corner and cuts it
        self.horizon_s = min(settings.horizon_s, settings.horizon_m / max(self.speed, 1e-12))
        self.path: Polyline | None = None
        self.next_decision = None
        self.plan_t = None           # knots of the plan (shadow time) and headings
        self.plan_h = None
        self.solve_s: list[float] = []
        self.corrections: list[float] = []

    def reset(self) -> None:
        """Forget the path and the shadow (a new path: the field may have been
        off since the last one, which the shadow did not see)."""
        self.path = None
        self.shadow.t0 = None
        self.next_decision = None

    @property
    def started(self) -> bool:
        return self.shadow.t0 is not None

    def set_path(self, head_start, waypoints) -> None:
        """start -> waypoints, run on past the last one (the arrival check
        stops the field there; the cost must not ask to stop early)."""
        w = np.vstack([np.reshape(head_start, (1, 2)), np.reshape(waypoints, (-1, 2))])
        keep = [0] + [i for i in range(1, len(w)) if np.hypot(*(w[i] - w[i - 1])) > 1e-12]
        w = w[keep]
        if len(w) < 2:
            w = np.vstack([w, w[-1] + [1e-6, 0.0]])
        u = (w[-1] - w[-2]) / np.hypot(*(w[-1] - w[-2]))
        self.path = Polyline(np.vstack([w, w[-1] + 100e-6 * u]))
        # the pivot's path of the corner law (its arcs keep the head on the
        # path), run on past its end too; 1 um chords are plenty here
        pts, _ = corner_path(head_start, waypoints, self.shadow.offset, step=1e-6)
        self.pivot_path = Polyline(np.vstack([pts, pts[-1] + 100e-6 * u]))
        self.pivot_s = 0.0

    def heading(self, t: float, head_xy, yaw: float, leg: int, measured_avg, first_heading):
        """The heading (rad) to send at clock time ``t``.  ``leg``: index of
        the current leg of the path (0 = start -> first waypoint);
        ``measured_avg``: (head, pivot) averaged over the last period;
        ``first_heading``: a heading to start from (the corner law's)."""
        sh = self.shadow
        if sh.t0 is None:
            sh.start(t, head_xy, yaw)
            sh.command(t, first_heading)
            self.plan_t = np.array([0.0])
            self.plan_h = np.array([sh.last_heading])
            self.next_decision = t
        if t >= self.next_decision - 1e-9:
            self._decide(t, leg, measured_avg)
            self.next_decision = t + self.s.step_s
        h = float(np.interp(t - sh.t0, self.plan_t, self.plan_h))
        sh.command(t, h)
        return h

    # ---------------------------------------------------------- decision
    def _decide(self, t: float, leg: int, measured_avg) -> None:
        t_start = time.perf_counter()
        sh, s = self.shadow, self.s
        avg = sh.advance(t)
        if avg is not None and measured_avg is not None:
            self.corrections.append(sh.anchor(avg, measured_avg))
        tt = sh.t
        n = s.intervals
        dt = self.horizon_s / n
        knots = tt + dt * np.arange(n + 1)
        h0 = float(np.interp(tt, self.plan_t, self.plan_h))
        h0 = sh.last_heading + math.remainder(h0 - sh.last_heading, 2 * math.pi)
        # warm start: the previous plan's changes, shifted to now
        prev = np.interp(knots, self.plan_t, self.plan_h)
        x0 = np.clip(np.diff(prev), -self.turn_rate * dt, self.turn_rate * dt)
        t_end = tt + s.latency_s + self.horizon_s
        T = sh.T
        m = Shadow.SAMPLES
        te = np.linspace(tt, tt + m * math.floor((t_end - tt) / T) * T / m,
                         m * math.floor((t_end - tt) / T) + 1)
        # averaged head at every half period, each over the period before it
        ends = np.arange(m, len(te), m // 2)
        # the pivot's progress along its path: the nearest point a little
        # behind or ahead of the progress so far (it never jumps a corner)
        q_now = measured_avg[1] if measured_avg is not None else sh.head_and_pivot(sh.y)[1]
        pp = self.pivot_path
        lo, hi = pp.window(self.pivot_s - 5e-6, self.pivot_s + 20e-6)
        _, sq = pp.project(np.asarray(q_now).reshape(1, 2), lo, hi)
        self.pivot_s = max(self.pivot_s, float(sq[0]))
        s_ref = self.pivot_s + self.speed * (te[ends] - T / 2 - tt)
        lo, hi = pp.window(self.pivot_s - 5e-6, s_ref[-1] + 10e-6)
        um = 1e6
        wp = self.path.p[leg + 1]
        s_wp = self.path.cum[leg + 1]

        def period_means(x):
            return uniform_window_means(x, ends, m)

        # (the head against its current leg and the next: a fast swimmer's
        # horizon can reach past the next corner, and a point near a later
        # leg is not on the path)
        base = {}

        def residuals(x):
            hk = h0 + np.r_[0.0, np.cumsum(x)]
            if not base or not s.rotated_trials:
                heads, pivots = sh.rollout(knots, hk, t_end, te)
                base.update(hk=hk, heads=heads, pivots=pivots)
            else:
                heads, pivots = rotated(base, np.interp(te, knots + sh.latency, hk - base["hk"]))
            ah = period_means(heads)
            dist, sh_ = self.path.project(ah, leg, leg + 2)
            dq, sk = pp.project(period_means(pivots), lo, hi)
            # the waypoint must be passed within the tolerance: once the
            # plan takes the head past it, the closest approach counts
            miss = 0.0
            if sh_.max() > s_wp:
                miss = max(0.0, float(np.min(np.hypot(*(ah - wp).T))) - self.tol / 2)
            return np.r_[s.cross_weight * dist * um, s.pivot_weight * dq * um,
                         s.progress_weight * (s_ref - sk) * um, s.turn_weight * x,
                         s.waypoint_weight * miss * um]

        bound = self.turn_rate * dt
        x, _ = gauss_newton(residuals, x0, bound, s.iterations)
        self.plan_t = knots
        self.plan_h = h0 + np.r_[0.0, np.cumsum(x)]
        self.solve_s.append(time.perf_counter() - t_start)
