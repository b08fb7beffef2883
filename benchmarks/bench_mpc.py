"""The model-predictive law (law:=mpc) against the corner and the old
look-ahead law on the issue-17 scenarios: the 100 um square, start off the
waypoints, Table 1 with 25 Hz ground-truth feedback and with camera-like
feedback (30 Hz, 50 ms latency, 1 um noise), and the other presets.
Tracking is measured from the true head path (mml_field_controller.tracking);
for mpc also the solve time per decision (wall clock, this machine).

Run: python benchmarks/bench_mpc.py [--quick] [--laws mpc,corner,lookahead]
(the full table takes ~5 min on 2 cores; --quick: Table 1 only)."""

import argparse
import time

import numpy as np

from mml_field_controller.guidance import GuidanceSettings
from mml_field_controller.loop import closed_loop, rig_configs
from mml_field_controller.tracking import measure
from mml_sim.model import ChainModel, preset
from mml_sim.model.tracking import Camera

SQ = np.array([[105, 0], [105, 100], [5, 100], [5, 0]]) * 1e-6


def run(law: str, name: str = "table1", camera: bool = False) -> dict:
    m = ChainModel(preset(name))
    g = GuidanceSettings.for_rig(m.params, 8.0, law=law,
                                 lookahead_m=20e-6 if law == "lookahead" else 10e-6)
    cam = Camera(30.0, 0.05, 1e-6) if camera else None
    t0 = time.perf_counter()
    r = closed_loop(m, SQ, g, *rig_configs(feedback_rate_hz=100.0 if camera else 25.0),
                    t_end=200.0, camera=cam, y0=m.straight_state(-20e-6, 0.0, 0.0),
                    stop_when_done=False)
    wall = time.perf_counter() - t0
    tr = measure(r["t"], r["xy"], SQ, period=0.125, tolerance_m=5e-6)
    out = {"law": law, "swimmer": name, "feedback": "camera" if camera else "truth 25 Hz",
           "in_order": tr.reached_in_order, "rms_um": tr.cross_track_rms_m * 1e6,
           "max_um": tr.cross_track_max_m * 1e6, "rest_um": tr.final_error_m * 1e6,
           "done_s": tr.arrivals_s[-1], "wall_s": wall}
    pl = r["guidance"].planner
    if pl is not None and pl.solve_s:
        s = np.array(pl.solve_s) * 1e3
        out.update(decisions=len(s), solve_median_ms=float(np.median(s)),
                   solve_p95_ms=float(np.percentile(s, 95)), solve_max_ms=float(s.max()),
                   step_ms=pl.s.step_s * 1e3)
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--laws", default="mpc,corner,lookahead")
    a = ap.parse_args(argv)
    cases = [("table1", False), ("table1", True)]
    if not a.quick:
        cases += [(n, False) for n in ("multilayer", "central_joint", "two_link")]
    print(f"{'law':10s} {'swimmer':14s} {'feedback':12s} {'order':5s} {'RMS um':>7s} "
          f"{'max um':>7s} {'rest um':>7s} {'done s':>7s}  solve ms (median/p95/max per decision)")
    for name, cam in cases:
        for law in a.laws.split(","):
            r = run(law, name, cam)
            done = "-" if r["done_s"] is None else f"{r['done_s']:.1f}"
            line = (f"{law:10s} {name:14s} {r['feedback']:12s} {str(r['in_order']):5s} "
                    f"{r['rms_um']:7.2f} {r['max_um']:7.2f} {r['rest_um']:7.2f} {done:>7s}")
            if "decisions" in r:
                line += (f"  {r['solve_median_ms']:.0f}/{r['solve_p95_ms']:.0f}/"
                         f"{r['solve_max_ms']:.0f} of a {r['step_ms']:.0f} ms step, "
                         f"{r['decisions']} decisions")
            print(line, flush=True)


if __name__ == "__main__":
    main()
