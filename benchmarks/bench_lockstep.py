"""Benchmark of the lockstep rig, separate processes (prints figures).

1. Open loop: swimmer + generator (eq. 11 at 8 Hz, lockstep), run as fast
   as they go for ``--open-sim`` s: the real-time factor, and the drift per
   cycle from the odometry against the offline core fed the same samples
   (integrate, rtol 1e-9) and against the continuous eq. 11.
2. Closed loop: the four-process demo (``mml-demo --lockstep``, swimmer,
   generator in steer mode, controller, recorder) ``--runs`` times: the
   real-time factor of each run (from the resume to the end).

    source scripts/env.sh && python benchmarks/bench_lockstep.py [--runs 3]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def open_loop(sim_s: float, generator: dict, label: str) -> None:
    import rclpy
    from nav_msgs.msg import Odometry
    from std_srvs.srv import SetBool
    from trajectory_msgs.msg import JointTrajectory

    from mml_field_controller.demo import start
    from mml_msgs_py import names, qos
    from mml_msgs_py.codecs import time_to_ns
    from mml_sim.fields import Oscillating, SampleTrack
    from mml_sim.model import ChainModel, integrate
    from mml_sim.model.analysis import cycle_stats
    from mml_sim.model.params import table1

    rate = 40.0                        # odometry: 5 samples per 8 Hz period
    env = dict(os.environ)
    log = Path(tempfile.mkdtemp())
    procs = [start("mml_field_controller", "field_generator", {
                 "mode": "oscillating", "clock_mode": "lockstep", **generator},
                 log / "gen.log", env),
             start("mml_sim", "swimmer", {
                 "clock_mode": "lockstep", "real_time_factor": 1000.0, "start_paused": True,
                 "publish_rate_hz": rate, "marker_rate_hz": 0.0, "run_until_s": sim_s},
                 log / "sw.log", env)]
    rclpy.init()
    node = rclpy.create_node("bench_open_loop")
    odom, batches = [], []
    node.create_subscription(Odometry, names.HEAD_ODOM, odom.append, qos.STATE)
    node.create_subscription(JointTrajectory, names.FIELD_SAMPLES, batches.append, qos.LOCKSTEP)
    try:
        def matched(topic, who):
            return any(i.node_name == who for i in node.get_subscriptions_info_by_topic(topic))
        t0 = time.monotonic()
        while not (matched(names.FRAME, "field_generator") and matched(names.FIELD_SAMPLES, "swimmer")
                   and node.count_publishers(names.HEAD_ODOM) > 0):
            rclpy.spin_once(node, timeout_sec=0.05)
            if time.monotonic() - t0 > 30:
                raise TimeoutError("nodes did not come up")
        time.sleep(1.0)               # our own subscriptions match too
        cli = node.create_client(SetBool, names.PAUSE)
        cli.wait_for_service(timeout_sec=10)
        fut = cli.call_async(SetBool.Request(data=False))
        rclpy.spin_until_future_complete(node, fut, timeout_sec=10)
        t_run = time.monotonic()
        end_ns = int(sim_s * 1e9)
        while not odom or time_to_ns(odom[-1].header.stamp) < end_ns:
            rclpy.spin_once(node, timeout_sec=0.05)
            if time.monotonic() - t_run > 60 + sim_s:
                raise TimeoutError("open loop stuck")
        wall = time.monotonic() - t_run
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        for p in procs:
            os.killpg(p.pid, signal.SIGINT)
        for p in procs:
            p.wait(timeout=20)
    t = np.array([time_to_ns(m.header.stamp) for m in odom]) * 1e-9
    x = np.array([m.pose.pose.position.x for m in odom])
    track = SampleTrack()
    for b in batches:
        t0 = time_to_ns(b.header.stamp)
        track.extend(np.array([t0 + p.time_from_start.sec * 1_000_000_000 + p.time_from_start.nanosec
                               for p in b.points], dtype=np.int64),
                     [p.positions[:2] for p in b.points], [p.velocities[:2] for p in b.points])
    T = 0.125
    n = int(sim_s / T)
    k0, k1 = [int(np.argmin(np.abs(t - j * T))) for j in (n - 4, n)]
    d_node = (x[k1] - x[k0]) / 4
    m = ChainModel(table1())
    off = integrate(m, track, (0.0, t[k1]), t_eval=t[[k0, k1]], rtol=1e-9, atol=1e-11,
                    breakpoints=track.t[(track.t > 0) & (track.t < t[k1])])
    xo = m.head_center(off.y)[:, 0]
    d_off = (xo[1] - xo[0]) / 4
    d_eq11 = cycle_stats(m, Oscillating(0.01, 0.01, 8.0)).steady
    print(f"open loop, {label}: {sim_s:.0f} s simulated in {wall:.2f} s: "
          f"real-time factor {sim_s / wall:.1f}")
    print(f"  drift per cycle {d_node * 1e6:.5f} um: vs the offline core on the same samples "
          f"{100 * (d_node / d_off - 1):+.4f} %, vs eq. 11 {100 * (d_node / d_eq11 - 1):+.4f} %")


def closed_loop(runs: int, sim_s: float) -> None:
    rtfs = []
    for k in range(runs):
        out = Path(tempfile.mkdtemp())
        r = subprocess.run([sys.executable, "-m", "mml_field_controller.demo", "--lockstep",
                            "--sim-time", str(sim_s), "--out", str(out)],
                           capture_output=True, text=True)
        if r.returncode != 0:
            print(r.stdout[-2000:], r.stderr[-2000:])
            raise SystemExit("demo failed")
        s = json.loads((out / "demo_summary.json").read_text())
        rtfs.append(s["real_time_factor"])
        print(f"closed loop (4 processes, lockstep), run {k + 1}: {sim_s:.0f} s simulated in "
              f"{s['run_wall_s']:.1f} s: real-time factor {s['real_time_factor']:.1f}; "
              f"closest approach {s['closest_approach_um']} um")
    print(f"closed loop real-time factor: median {np.median(rtfs):.1f}, "
          f"range {min(rtfs):.1f}-{max(rtfs):.1f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--sim-time", type=float, default=90.0)
    ap.add_argument("--open-sim", type=float, default=40.0)
    a = ap.parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    open_loop(a.open_sim, {}, "generator defaults (100 Hz samples, 40 ms batches, 160 ms ahead)")
    open_loop(a.open_sim, {"batch_s": 0.1, "lead_s": 0.3},
              "100 Hz samples, 100 ms batches, 300 ms ahead")
    closed_loop(a.runs, a.sim_time)


if __name__ == "__main__":
    main()
