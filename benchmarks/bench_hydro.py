"""Benchmark of the hydrodynamic models (prints figures; not a test).

Wall time per simulated period of Table 1 (8 Hz, eq. 11 field, from the
straight start, the best of --repeat runs) for each hydrodynamic model of
``mml_sim.model.medium``, at N = 11 and 41 bodies (the same total length):

* ``rft`` -- the paper's free-space RFT (banded, compiled Radau kernel);
* ``wall (parallel)`` -- near-wall RFT 10 um above a coverslip: constant
  coefficients, the same compiled path;
* ``wall (side)`` -- a channel side 45 um from the axis: a drag that depends
  on position, the numpy Radau iteration (the kernel takes constant
  body-frame resistances);
* ``stokeslet local`` / ``stokeslet full`` -- regularised Stokeslets, each
  piece alone or all interacting: M points, a dense O(M^3) solve per
  evaluation, scipy's Radau with a finite-difference Jacobian.

The RFT row is the reference for "the RFT path must not slow down"
(benchmarks/bench_core.py has its history).

    python benchmarks/bench_hydro.py [--periods 2] [--repeat 2] [--quick]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from mml_sim.fields import Oscillating  # noqa: E402
from mml_sim.model import integrate  # noqa: E402
from mml_sim.model.medium import build  # noqa: E402
from mml_sim.model.params import table1  # noqa: E402

F = Oscillating(0.01, 0.01, 8.0)


def per_period(model, periods: int, repeat: int, rtol: float) -> tuple[float, float]:
    """(best ms per simulated period, x_1 after the run in um)."""
    best, x = float("inf"), 0.0
    for _ in range(repeat):
        t0 = time.perf_counter()
        sol = integrate(model, F, (0.0, periods * F.period), rtol=rtol, atol=rtol * 1e-2)
        best = min(best, (time.perf_counter() - t0) / periods)
        x = sol.y[-1, 0]
    return best * 1e3, x * 1e6


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--periods", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--rtol", type=float, default=1e-4)
    ap.add_argument("--quick", action="store_true", help="N = 11 only, one run")
    ap.add_argument("--more", action="store_true",
                    help="also full interactions at 16 points per segment and 2 and 4 "
                         "coupled swimmers (minutes)")
    a = ap.parse_args(argv)
    sizes = (10,) if a.quick else (10, 40)
    repeat = 1 if a.quick else a.repeat
    print(f"Table 1 at 8 Hz, {a.periods} periods from the straight start, rtol {a.rtol:g}; "
          f"best of {repeat}")
    print(f"{'model':>18} {'N':>4} {'points M':>9} {'ms/period':>11} {'x_1 (um)':>10}")
    for n_tail in sizes:
        p = table1(n_tail)
        rows = [("rft", build(p), None),
                ("wall (parallel)", build(p, "wall", wall_height_m=10e-6), None),
                ("wall (side)", build(p, "wall", side_wall_y_m=-45e-6), None),
                ("stokeslet local", build(p, "stokeslet", local=True,
                                          points_per_segment=max(2, 80 // n_tail)), None),
                ("stokeslet full", build(p, "stokeslet",
                                         points_per_segment=max(2, 80 // n_tail)), None),
                ("full, mirror head", build(p, "stokeslet", mirror=True,
                                            points_per_segment=max(2, 80 // n_tail)), None)]
        for name, m, _ in rows:
            dense = getattr(m, "dense", False)
            ms, x = per_period(m, 1 if dense else a.periods, 1 if dense else repeat, a.rtol)
            pts = len(m.seg) if dense else "-"
            print(f"{name:>18} {n_tail + 1:>4} {pts:>9} {ms:11.2f} {x:10.4f}", flush=True)
    if a.more:
        from mml_sim.model.hydro import StokesletGroup
        p = table1()
        m16 = build(p, "stokeslet", points_per_segment=16)
        ms, x = per_period(m16, 1, 1, a.rtol)
        print(f"{'full, 16 per seg':>18} {11:>4} {len(m16.seg):>9} {ms:11.2f} {x:10.4f}",
              flush=True)
        for k in (2, 4):
            g = StokesletGroup([build(p, "stokeslet") for _ in range(k)])
            y0 = g.straight_state([(0.0, 60e-6 * j) for j in range(k)])
            t0 = time.perf_counter()
            sol = integrate(g, F, (0.0, F.period), y0=y0, rtol=a.rtol, atol=a.rtol * 1e-2)
            ms = (time.perf_counter() - t0) * 1e3
            pts = sum(len(s.seg) for s in g.swimmers)
            print(f"{f'{k} coupled, 60 um':>18} {11:>4} {pts:>9} {ms:11.2f} "
                  f"{sol.y[-1, 0] * 1e6:10.4f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
