"""Benchmark of the 3D chain (prints figures; not a test).

Table 1 at 8 Hz in eq. 11's field, 10 periods from the straight start (in
the plane, where the 3D model must give the planar drift), the steady
displacement per cycle (the mean of the last 4) against the planar core's
at a tight tolerance, and the wall time per simulated period of

* the planar core (banded Radau IIA, compiled step) at the loosest rtol
  whose drift is within 1e-4 of the reference, and
* the 3D chain: simulate3d's default core (Radau IIA, 5 stages, in each
  step's body chart, the chart's velocities and Jacobian compiled:
  ``_kernel.chain3d_chart``) and scipy's Radau on the quaternions
  (``core="scipy"``, compiled velocities ``_kernel.chain3d``; numpy with
  --numpy), at each rtol, the loosest within 1e-4 marked;

then the same 3D run from a start tilted 0.05 rad out of the plane (its
cost with the out-of-plane motion alive).  Each timing is the best of
--repeat runs (the machine is shared).

    python benchmarks/bench_3d.py [--repeat 3] [--numpy]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.spatial.transform import Rotation

from mml_sim.fields import Oscillating
from mml_sim.model import ChainModel, integrate
from mml_sim.model.chain3d import Chain3D, simulate3d
from mml_sim.model.params import table1

W = Oscillating(0.01, 0.01, 8.0)
T = W.period
NP = 10


def steady(x):
    return (x[NP] - x[NP - 4]) / 4


def best_of(fn, repeat):
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return out, best / NP


def planar(rtol, repeat):
    m = ChainModel(table1())

    def run():
        sol = integrate(m, W, (0, NP * T), t_eval=np.arange(NP + 1) * T,
                        breakpoints=np.arange(1, NP) * T, rtol=rtol, atol=rtol * 1e-2)
        return steady(sol.y[:, 0]), sol.nsteps / NP
    return best_of(run, repeat)


def spatial3d(rtol, repeat, kernel=True, tilt=0.0, core="chart"):
    m = Chain3D(table1())
    m.kernel = kernel
    y0 = m.straight_state()
    if tilt:
        q = (Rotation.from_rotvec([0.0, tilt, 0.0])).as_quat()
        y0[3:] = np.tile(q, m.n_bodies)

    def run():
        sol = simulate3d(m, W, y0, (0, NP * T), t_eval=np.arange(NP + 1) * T, rtol=rtol,
                         core=core)
        return steady(sol.y[0]), None if sol.nsteps is None else sol.nsteps / NP
    (d, n), w = best_of(run, repeat)
    return d, w, n


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--numpy", action="store_true", help="also the numpy 3D velocities")
    a = ap.parse_args(argv)
    (ref, _), _ = planar(1e-10, 1)
    print(f"reference drift (planar core, rtol 1e-10): {ref * 1e6:.6f} um/cycle")
    print("| core | rtol | drift error | ms / period | steps / period |")
    print("|---|---|---|---|---|")
    best_planar = None
    for rtol in (1e-3, 3e-4, 1e-4, 3e-5, 1e-5):
        (d, n), w = planar(rtol, a.repeat)
        err = abs(d - ref) / abs(ref)
        mark = ""
        if err < 1e-4 and best_planar is None:
            best_planar, mark = w, " (loosest within 1e-4)"
        print(f"| planar Radau IIA, compiled step | {rtol:.0e} | {err:.1e} | {w * 1e3:.2f}{mark} "
              f"| {n:.1f} |")
    kinds = [("3D, body chart, compiled", True, "chart"),
             ("3D, scipy Radau, compiled velocities", True, "scipy")]
    if a.numpy:
        kinds.append(("3D, scipy Radau, numpy", False, "scipy"))
    first = None
    for label, kern, core in kinds:
        found = None
        for rtol in (1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 3e-6, 1e-6):
            d, w, n = spatial3d(rtol, a.repeat if kern else 1, kern, core=core)
            err = abs(d - ref) / abs(ref)
            mark = ""
            if err < 1e-4 and found is None:
                found, mark = (rtol, w), " (loosest within 1e-4)"
            steps = "-" if n is None else f"{n:.1f}"
            print(f"| {label} | {rtol:.0e} | {err:.1e} | {w * 1e3:.1f}{mark} | {steps} |")
            if found is not None and not kern:
                break
        if found is not None and best_planar:
            print(f"{label}: x{found[1] / best_planar:.0f} the planar core at the same accuracy")
        first = first or found
    if best_planar:
        d, w, _ = spatial3d(first[0] if first else 1e-6, a.repeat, True, tilt=0.05)
        print(f"3D compiled from a start tilted 0.05 rad out of the plane: "
              f"{w * 1e3:.1f} ms / period (drift {d * 1e6:.4f} um/cycle along x)")


if __name__ == "__main__":
    main()
