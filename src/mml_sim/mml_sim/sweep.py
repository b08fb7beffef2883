"""``mml-sweep`` (``ros2 run mml_sim sweep``): displacement per cycle and speed
against frequency for a preset or a parameter file (eq. 11 drive).

    mml-sweep --preset table1 --freqs 3 5 8 12 20 50 [--json] [--jobs 2]
    mml-sweep --params my_swimmer.json --bx 0.01 --by 0.01

Runs in parallel over cores (one process per frequency), shows progress on
stderr, prints a table (um, um/s) or JSON (SI).  Steady values use the last
periods after the start-up transient (science.md; see default_periods).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed

from .fields import Oscillating
from .model import ChainModel, SwimmerParams, load_params, preset
from .model.analysis import cycle_stats

DEFAULT_FREQS = [3, 4, 5, 6, 8, 10, 12, 16, 20, 25, 30, 40, 50, 60, 70]


def _one(args):
    params_dict, f, bx, by, rtol, periods = args
    p = SwimmerParams.from_dict(params_dict)
    t0 = time.perf_counter()
    n, k = periods if periods else (None, None)
    cs = cycle_stats(ChainModel(p), Oscillating(bx, by, f), n, k, rtol=rtol, atol=rtol * 1e-2)
    d = cs.as_dict()
    d["wall_s"] = time.perf_counter() - t0
    return d


def sweep(params: SwimmerParams, freqs, bx: float = 0.01, by: float = 0.01, jobs: int | None = None,
          rtol: float = 1e-7, progress=None, periods: tuple[int, int] | None = None) -> list[dict]:
    """CycleStats dicts for each frequency, in frequency order; ``periods``
    (total, steady) overrides :func:`default_periods`."""
    freqs = [float(f) for f in freqs]
    if not freqs or any(not (f > 0) for f in freqs):
        raise ValueError(f"freqs: need positive frequencies, got {freqs!r}")
    jobs = jobs or os.cpu_count() or 1
    if periods is not None and not (1 <= periods[1] < periods[0]):
        raise ValueError(f"periods: need 1 <= steady < total, got {periods!r}")
    work = [(params.to_dict(), f, bx, by, rtol, periods) for f in freqs]
    out = []
    if jobs == 1:
        for i, w in enumerate(work):
            out.append(_one(w))
            if progress:
                progress(i + 1, len(work), out[-1])
    else:
        with ProcessPoolExecutor(max_workers=jobs) as ex:
            futs = [ex.submit(_one, w) for w in work]
            for i, fu in enumerate(as_completed(futs)):
                r = fu.result()
                out.append(r)
                if progress:
                    progress(i + 1, len(work), r)
    return sorted(out, key=lambda r: r["frequency_hz"])


def table(rows: list[dict]) -> str:
    lines = [f"{'f (Hz)':>8} {'steady disp/cycle (um)':>24} {'speed (um/s)':>13} "
             f"{'first cycle (um)':>17} {'periods':>9}"]
    for r in rows:
        a, b = r["steady_periods"]
        lines.append(f"{r['frequency_hz']:8.2f} {r['steady_m'] * 1e6:24.4f} {r['speed_m_s'] * 1e6:13.3f} "
                     f"{r['first_cycle_m'] * 1e6:17.4f} {a:>4}-{b:<4}")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(prog="mml-sweep", description="frequency sweep (eq. 11)")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--preset", default="table1", help="table1 | multilayer | central_joint | two_link")
    g.add_argument("--params", help="JSON swimmer file (SwimmerParams.to_dict)")
    ap.add_argument("--freqs", type=float, nargs="+", default=DEFAULT_FREQS)
    ap.add_argument("--bx", type=float, default=0.01, help="T")
    ap.add_argument("--by", type=float, default=0.01, help="T")
    ap.add_argument("--rtol", type=float, default=1e-7)
    ap.add_argument("--periods", type=int, default=None,
                    help="periods simulated (default: default_periods of each frequency)")
    ap.add_argument("--steady", type=int, default=None,
                    help="of them, the last ones averaged (with --periods)")
    ap.add_argument("--wall-height", type=float, default=None, metavar="H",
                    help="a plane no-slip wall parallel to the swimming plane, H metres below "
                         "the swimmer's axis (mml_sim.model.walls: Katz et al. tail, Faxen head)")
    ap.add_argument("--jobs", type=int, default=None, help="processes (default: all cores)")
    ap.add_argument("--json", action="store_true", help="JSON (SI units) instead of a table")
    a = ap.parse_args(argv)
    try:
        p = load_params(a.params) if a.params else preset(a.preset)
        if a.wall_height is not None:
            from .model.walls import near_wall
            p = near_wall(p, a.wall_height)
        t0 = time.perf_counter()

        def prog(i, n, r):
            print(f"[{i}/{n}] {r['frequency_hz']:g} Hz: {r['steady_m'] * 1e6:.4f} um/cycle "
                  f"({r['wall_s']:.1f} s)", file=sys.stderr, flush=True)
        if (a.periods is None) != (a.steady is None):
            raise ValueError("--periods and --steady go together")
        per = (a.periods, a.steady) if a.periods is not None else None
        rows = sweep(p, a.freqs, a.bx, a.by, a.jobs, a.rtol, prog, per)
    except ValueError as exc:
        print(f"mml-sweep: {exc}", file=sys.stderr)
        return 2
    if a.json:
        print(json.dumps({"swimmer": p.to_dict(), "bx_t": a.bx, "by_t": a.by,
                          "results": rows}, indent=1))
    else:
        print(f"# {p.name}: Bx = {a.bx} T, By = {a.by} T; x_1, steady = last periods "
              f"(see default_periods); {time.perf_counter() - t0:.1f} s")
        print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
