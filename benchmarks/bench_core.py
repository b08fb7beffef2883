"""Benchmark of the physics core (prints figures; not a test).

1. Table 1 at 8 Hz, 10 periods from the straight start: wall time per
   simulated period of the production path (banded reduced model + our
   5-stage Radau IIA with the compiled Newton iteration; also with its
   numpy reference iteration) and of the Rosenbrock-W path (ROS34PW2, what the
   node steps with) against the literal eq. 10 (dense 3N system) with
   scipy's Radau and a finite-difference Jacobian, each at the loosest
   tolerance whose steady displacement per cycle is within 1e-4 (relative)
   of a tight-tolerance reference (ROS34PW2 at rtol 1e-11, cross-checked
   against Radau IIA at 1e-11).  Each timing is the best of --repeat runs
   (the machine is shared; the best is the least disturbed).
2. Cost per simulated period against N = 11, 21, 41, 81, 161 (same total
   length), at the tolerance found in 1.

    python benchmarks/bench_core.py [--quick]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.integrate import solve_ivp

from mml_sim.fields import LinearGradient, Oscillating
from mml_sim.model import ChainModel, LiteralEq10, integrate
from mml_sim.model.forces import SideWall, UniformFlow
from mml_sim.model.params import table1

W = Oscillating(0.01, 0.01, 8.0)
T = W.period
NP = 10


def steady(x):
    return (x[NP] - x[NP - 4]) / 4


REPEAT = 3


def best_of(fn):
    """Best wall time of REPEAT runs; fn() -> (value, steps/period)."""
    best = np.inf
    for _ in range(REPEAT):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return out, best / NP


def ours(p, rtol, method="radau", kernel=None, field=W, make=ChainModel):
    m = make(p)

    def run():
        sol = integrate(m, field, (0, NP * T), t_eval=np.arange(NP + 1) * T,
                        breakpoints=np.arange(1, NP) * T, rtol=rtol, atol=rtol * 1e-2,
                        method=method, kernel=kernel)
        return steady(sol.y[:, 0]), sol.nsteps / NP
    (d, n), w = best_of(run)
    return d, w, n


def ros(p, rtol):
    return ours(p, rtol, "ros34pw2")


def numpy_newton(p, rtol):
    return ours(p, rtol, kernel=False)


# a field that varies in space: eq. 11 plus a constant gradient about the
# origin (an eMNS near its centre; 2 T/m moves Table 1 by ~1 um per period)
WG = LinearGradient(W, [[2.0, 0.5], [0.5, -2.0]])


def spatial(method, kernel=None):
    return lambda p, rtol: ours(p, rtol, method, kernel, WG)


# a drag that depends on position: a channel side 45 um below the swimmer's
# axis (SideWall, the wall study's nearest distances), and a uniform flow of
# 1 um/s across the stroke (UniformFlow, the disturbance the steering
# benchmark rejects)
def walled(p):
    return ChainModel(p, drag=SideWall(p, wall_y_m=-45e-6))


def flowing(p):
    return ChainModel(p, forcing=[UniformFlow([0.0, 1e-6])])


def loaded(make, kernel=None):
    return lambda p, rtol: ours(p, rtol, kernel=kernel, make=make)


def lsoda(p, rtol):
    """scipy's LSODA on the same reduced model (ChainModel.fun, its own
    Jacobian ChainModel.jac): the best general-purpose scipy code here."""
    m = ChainModel(p)
    y0 = m.straight_state()

    def run():
        sol = solve_ivp(m.fun, (0, NP * T), y0, method="LSODA", rtol=rtol, atol=rtol * 1e-2 * np.r_[
            m.units.L, m.units.L, np.ones(m.n_state - 2)], t_eval=np.arange(NP + 1) * T,
            args=(W,), jac=lambda t, y, f: m.jac(t, y, f))
        return steady(sol.y[0]), 0
    (d, n), w = best_of(run)
    return d, w, n


def baseline(p, rtol):
    lit = LiteralEq10(p)
    m = ChainModel(p)
    Y0 = lit.to_internal(lit.from_reduced(m.straight_state()))

    def run():
        sol = solve_ivp(lit.fun_internal, (0, NP * T), Y0, method="Radau", rtol=rtol,
                        atol=rtol * 1e-2, t_eval=np.arange(NP + 1) * T, args=(W,))
        return steady(sol.y[0] * lit.units.L), None
    (d, _), w = best_of(run)
    return d, w, None


def loosest(fn, p, ref, rtols):
    """The loosest rtol meeting 1e-4; returns (rtol, value, s/period, steps/period)."""
    best = None
    for r in rtols:                       # from loose to tight
        d, w, n = fn(p, r)
        err = abs(d - ref) / abs(ref)
        print(f"    rtol {r:.0e}: {d * 1e6:.6f} um  err {err:.1e}  {w * 1e3:8.2f} ms/period"
              + (f"  {n:.0f} steps/period" if n else ""), flush=True)
        if err <= 1e-4:
            best = (r, d, w, n)
            break
    return best


def main():
    global REPEAT
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="skip the largest N")
    ap.add_argument("--repeat", type=int, default=3, help="runs per timing (best is kept)")
    a = ap.parse_args()
    p = table1()
    print("reference (ROS34PW2, rtol 1e-11) ...", flush=True)
    REPEAT = 1                      # not timed
    ref, _, _ = ros(p, 1e-11)
    ref2, _, _ = ours(p, 1e-11)
    REPEAT = max(1, a.repeat)
    print(f"  steady displacement per cycle at 8 Hz: {ref * 1e6:.7f} um "
          f"(Radau IIA at 1e-11: {ref2 * 1e6:.7f} um, {abs(ref2 - ref) / ref:.1e} apart)\n")
    print("production path (banded reduced model, Radau IIA 5 stages, compiled Newton iteration):")
    o = loosest(ours, p, ref, [1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 3e-6, 1e-6])
    print("the same with the numpy Newton iteration (the kernel's reference):")
    q = loosest(numpy_newton, p, ref, [1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 3e-6, 1e-6])
    print("node path (banded reduced model, ROS34PW2):")
    r = loosest(ros, p, ref, [1e-6, 3e-7, 1e-7, 3e-8, 1e-8, 3e-9, 1e-9])
    print("scipy LSODA on the same reduced model (ChainModel.fun and .jac):")
    ls = loosest(lsoda, p, ref, [1e-5, 3e-6, 1e-6, 3e-7, 1e-7, 3e-8, 1e-8])
    print("baseline (literal eq. 10, scipy Radau, finite-difference Jacobian):")
    b = loosest(baseline, p, ref, [1e-4, 3e-5, 1e-5, 3e-6, 1e-6])
    print()
    print(f"at 1e-4 accuracy: Radau IIA {o[2] * 1e3:.2f} ms/period (rtol {o[0]:.0e}; "
          f"numpy iteration {q[2] * 1e3:.2f}), "
          f"ROS34PW2 {r[2] * 1e3:.2f} ms/period (rtol {r[0]:.0e}), "
          f"baseline {b[2] * 1e3:.1f} ms/period (rtol {b[0]:.0e})")
    print(f"  against LSODA on the reduced model (rtol {ls[0]:.0e}, {ls[2] * 1e3:.2f} ms/period, "
          f"the same run): Radau IIA x{ls[2] / o[2]:.1f}")
    print(f"  speed-up vs baseline: Radau IIA x{b[2] / o[2]:.1f} (numpy iteration "
          f"x{b[2] / q[2]:.1f}), ROS34PW2 x{b[2] / r[2]:.1f}")
    print(f"  real-time factor at 8 Hz: Radau IIA {T / o[2]:.1f}, ROS34PW2 {T / r[2]:.1f}, "
          f"baseline {T / b[2]:.2f}\n")
    print("a field gradient (eq. 11 + [[2, 0.5], [0.5, -2]] T/m about the origin), the same "
          "drift accuracy:")
    REPEAT = 1
    gref, _, _ = spatial("radau")(p, 1e-11)
    REPEAT = max(1, a.repeat)
    print(f"  reference (Radau IIA, rtol 1e-11): {gref * 1e6:.7f} um per cycle")
    print("  Radau IIA, the compiled step (a field linear in space):")
    gr = loosest(spatial("radau"), p, gref, [1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 3e-6, 1e-6])
    print("  Radau IIA, the numpy attempt with ChainModel.spatial_forces (any such field):")
    gn = loosest(spatial("radau", False), p, gref, [1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 3e-6, 1e-6])
    print("  ROS34PW2:")
    gw = loosest(spatial("ros34pw2"), p, gref, [1e-6, 3e-7, 1e-7, 3e-8, 1e-8, 3e-9])
    print(f"  Radau IIA {gr[2] * 1e3:.2f} ms/period (x{gr[2] / o[2]:.2f} the uniform field's; "
          f"numpy attempt {gn[2] * 1e3:.1f}), ROS34PW2 {gw[2] * 1e3:.1f} ms/period: "
          f"x{gw[2] / gr[2]:.0f}\n")
    for label, make in (("a side wall 45 um from the axis (SideWall)", walled),
                        ("a uniform flow of 1 um/s across the stroke (UniformFlow)", flowing)):
        print(f"{label}, the same drift accuracy:")
        REPEAT = 1
        wref, _, _ = loaded(make)(p, 1e-11)
        REPEAT = max(1, a.repeat)
        print(f"  reference (Radau IIA, rtol 1e-11): {wref * 1e6:.7f} um per cycle")
        print("  Radau IIA, the compiled step:")
        wc = loosest(loaded(make), p, wref, [1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 3e-6, 1e-6])
        print("  Radau IIA, the numpy attempt (its reference):")
        wn = loosest(loaded(make, False), p, wref, [1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 3e-6, 1e-6])
        print(f"  Radau IIA {wc[2] * 1e3:.2f} ms/period (x{wc[2] / o[2]:.2f} the free "
              f"swimmer's; numpy attempt {wn[2] * 1e3:.1f} ms/period, x{wn[2] / wc[2]:.0f})\n")
    print(f"cost per simulated period against N (Table 1 geometry refined, Radau IIA, rtol {o[0]:.0e}):")
    print(f"{'N':>5} {'ms/period':>10} {'steps/period':>13} {'ms/step':>8} {'disp (um)':>10}")
    rows = []
    for n_tail in (10, 20, 40, 80) + (() if a.quick else (160,)):
        d, w, n = ours(table1(n_tail), o[0])
        rows.append((n_tail + 1, w))
        print(f"{n_tail + 1:5d} {w * 1e3:10.2f} {n:13.1f} {w / n * 1e3:8.3f} {d * 1e6:10.4f}",
              flush=True)
    N0, w0 = rows[0]
    N1, w1 = rows[-1]
    print(f"  N x{N1 / N0:.1f} -> cost x{w1 / w0:.2f} "
          f"(growth exponent {np.log(w1 / w0) / np.log(N1 / N0):.2f}; linear = 1)")


if __name__ == "__main__":
    main()
