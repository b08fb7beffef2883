"""Steering off the square: each law on a set of paths, with and without a
background flow, through the offline lockstep loop (the rig's own swimmer,
generator and guidance: a ROS run in lockstep gives the same paths).

    python benchmarks/bench_paths.py [--laws corner lookahead mpc]
                                     [--paths square zigzag figure_eight spiral]
                                     [--flows 0 1] [--swimmer table1] [--hold 20]
                                     [--told multilayer]

Prints, per case: waypoints reached in order (and skipped), cross-track RMS
and max of the cycle-averaged head (to the arrival at the last waypoint),
the rest error (the averaged head against the last waypoint after holding
station for --hold s), the closest approach to the waypoint passed
furthest from ("close": the margin is the 5 um tolerance minus that), the
time, and whether the default
law's targets are met: in order, RMS <= 8 um, max <= 25 um, rest <= 5 um.
The flow (um/s) runs along +y, across the first leg.  ``--told``: a model
mismatch (the controller believes another design than the one swimming).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from mml_field_controller.guidance import GuidanceSettings
from mml_field_controller.loop import simulate
from mml_field_controller.paths import TEST_PATHS
from mml_field_controller.tracking import measure
from mml_sim.model import ChainModel, preset
from mml_sim.model.averages import sliding_means
from mml_sim.model.forces import UniformFlow

TARGETS = {"rms_um": 8.0, "max_um": 25.0, "rest_um": 5.0}


def run_case(law: str, path: str, flow_um_s: float, swimmer: str = "table1",
             hold_s: float = 20.0, t_end: float = 600.0, flow_time_s: float = 0.0,
             told: str | None = None) -> dict:
    p = preset(swimmer)
    forcing = [UniformFlow((0.0, flow_um_s * 1e-6))] if flow_um_s else []
    model = ChainModel(p, forcing=forcing)
    wp = TEST_PATHS[path]()
    belief = None if told is None else ChainModel(preset(told))
    g = GuidanceSettings.for_rig(p if told is None else belief.params, 8.0, law=law,
                                 flow_time_s=flow_time_s)
    t0 = time.perf_counter()
    r = simulate(model, wp, g, t_end=t_end, hold_s=hold_s, told=belief)
    wall = time.perf_counter() - t0
    tr = measure(r["t"], r["xy"], wp, period=1 / 8.0, tolerance_m=g.tolerance_m)
    order = [i for i, _, _ in r["reached"]]
    _, avg = sliding_means(r["t"], r["xy"], 1 / 8.0)
    closest = [float(np.min(np.hypot(*(avg - c).T))) for c in wp]
    return {"law": law, "path": path, "flow_um_s": flow_um_s,
            "reached": len(order), "of": len(wp), "in_order": order == list(range(len(wp)))
            and tr.reached_in_order, "skipped": len(r["skipped"]),
            "rms_um": tr.cross_track_rms_m * 1e6, "max_um": tr.cross_track_max_m * 1e6,
            "rest_um": tr.final_error_m * 1e6,
            "worst_closest_um": max(closest) * 1e6,
            "reapproaches": len(r["guidance"].reapproaches),
            "sim_s": float(r["t"][-1]), "wall_s": wall}


def ok(row: dict) -> bool:
    return bool(row["in_order"] and row["skipped"] == 0 and row["rms_um"] <= TARGETS["rms_um"]
                and row["max_um"] <= TARGETS["max_um"] and row["rest_um"] <= TARGETS["rest_um"])


def table(rows) -> str:
    head = (f"{'law':>9} {'path':>12} {'flow':>5} {'reached':>8} {'order':>5} {'skip':>4} "
            f"{'rms':>6} {'max':>6} {'rest':>6} {'close':>6} {'sim s':>6} {'wall s':>6}  targets")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['law']:>9} {r['path']:>12} {r['flow_um_s']:5.1f} "
                     f"{r['reached']:>4}/{r['of']:<3} {'yes' if r['in_order'] else 'no':>5} "
                     f"{r['skipped']:>4} {r['rms_um']:6.2f} {r['max_um']:6.2f} "
                     f"{r['rest_um']:6.2f} {r['worst_closest_um']:6.2f} {r['sim_s']:6.0f} "
                     f"{r['wall_s']:6.1f}  {'met' if ok(r) else 'NOT met'}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--laws", nargs="+", default=["corner", "lookahead", "mpc"])
    ap.add_argument("--paths", nargs="+", default=list(TEST_PATHS))
    ap.add_argument("--flows", nargs="+", type=float, default=[0.0, 1.0],
                    help="background flow along +y (um/s)")
    ap.add_argument("--swimmer", default="table1")
    ap.add_argument("--told", default=None, help="a model mismatch: the design the controller "
                    "believes (its pivot offset and mpc's model; default: the swimmer's)")
    ap.add_argument("--flow-time", type=float, default=0.0,
                    help="corner law: the flow estimate's time constant (s; 0 = none)")
    ap.add_argument("--hold", type=float, default=20.0, help="station keeping after the last "
                    "waypoint (s) before the rest error is taken")
    a = ap.parse_args(argv)
    rows = []
    for law in a.laws:
        for path in a.paths:
            for f in a.flows:
                rows.append(run_case(law, path, f, a.swimmer, a.hold,
                                     flow_time_s=a.flow_time, told=a.told))
                print(table(rows[-1:]).splitlines()[-1], flush=True)
    print()
    print(table(rows))
    n_ok = sum(ok(r) for r in rows)
    print(f"\n{n_ok}/{len(rows)} cases meet the targets (in order, RMS <= 8 um, max <= 25 um, "
          f"rest <= 5 um)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
