"""Benchmark of the coil model on the generator's wall-mode path (prints figures).

1. The cost of one output tick of ``CoilDriver.apply`` (backward model,
   amplifiers and coils, forward model) for the presets, with the intervals
   a 500 Hz steady timer really gives (2 ms with 0.3 ms of jitter), and the
   cost of the same interval when every dt is new (the cache cold).
2. The field generator as its own process, wall mode, ``coil_model``
   helmholtz, ``output_rate_hz`` 500, for 10 s: the rate of mml/field a
   reader receives and of mml/coils/currents -- on an idle machine and with
   both cores loaded by busy loops (``--busy``).

    python benchmarks/bench_coils.py [--busy]     (inside scripts/env.sh's environment)
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np


def tick_cost(preset: str, n: int = 3000, jitter_s: float = 3e-4, seed: int = 0) -> dict:
    from mml_field_controller.coilsys import CoilDriver, load_coilset
    rng = np.random.default_rng(seed)
    d = CoilDriver(load_coilset(preset))
    dts = 2e-3 + rng.uniform(-jitter_s, jitter_s, n)
    t = 0.0
    t0 = time.perf_counter()
    for dt in dts:
        t += dt
        d.apply([0.01, 0.01 * np.sin(2 * np.pi * 8 * t)], dt)
    warm = (time.perf_counter() - t0) / n
    # every interval new: the transitions are built each time
    t0 = time.perf_counter()
    for k, dt in enumerate(dts[:300]):
        d._multiples.clear()
        d.apply([0.01, 0.0], dt)
    cold = (time.perf_counter() - t0) / 300
    return {"preset": preset, "tick_us": warm * 1e6, "cold_tick_us": cold * 1e6,
            "voltage_limited": d.voltage_limited}


def node_rate(seconds: float = 10.0) -> dict:
    import rclpy
    from geometry_msgs.msg import Vector3
    from sensor_msgs.msg import JointState

    from mml_msgs_py import names, qos
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    gen = subprocess.Popen([sys.executable, "-m", "mml_field_controller.field_generator_node",
                            "--ros-args", "-p", "coil_model:=helmholtz", "-p",
                            "output_rate_hz:=500.0", "-p", "mode:=oscillating"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
                           start_new_session=True)
    rclpy.init()
    node = rclpy.create_node("bench_coils")
    # (counted by the sender's timestamp: a backlog drained late does not count twice)
    field, currents = [], []
    node.create_subscription(Vector3, names.FIELD,
                             lambda m, i: field.append(i["source_timestamp"] * 1e-9),
                             qos.FIELD_IN)
    node.create_subscription(JointState, names.COIL_CURRENTS,
                             lambda m, i: currents.append(i["source_timestamp"] * 1e-9),
                             qos.STATE)
    try:
        t0 = time.monotonic()
        while not field and time.monotonic() - t0 < 30:
            rclpy.spin_once(node, timeout_sec=0.05)
        t0 = time.time() + 1.0
        while time.time() < t0 + seconds + 1.0:
            rclpy.spin_once(node, timeout_sec=0.01)
        f = np.array([t for t in field if t0 <= t < t0 + seconds])
        c = [t for t in currents if t0 <= t < t0 + seconds]
        gaps = np.diff(f) if len(f) > 1 else np.zeros(1)
        return {"field_hz": len(f) / seconds, "currents_hz": len(c) / seconds,
                "max_gap_ms": float(gaps.max() * 1e3), "p99_gap_ms":
                float(np.percentile(gaps, 99) * 1e3)}
    finally:
        os.killpg(gen.pid, signal.SIGINT)
        gen.wait(10)
        node.destroy_node()
        rclpy.try_shutdown()


def main() -> int:
    busy = "--busy" in sys.argv
    loops = []
    if busy:
        loops = [subprocess.Popen(["sh", "-c", "while :; do :; done"]) for _ in range(2)]
    try:
        for p in ("helmholtz", "emns8"):
            r = tick_cost(p)
            print(f"{p:10s} one 500 Hz tick of CoilDriver.apply: {r['tick_us']:7.1f} us "
                  f"(cache cold {r['cold_tick_us']:7.1f} us; voltage-limited ticks "
                  f"{r['voltage_limited']})")
        r = node_rate()
        print(f"field generator, wall mode, helmholtz, output_rate_hz 500"
              f"{' (both cores busy)' if busy else ''}: mml/field received at "
              f"{r['field_hz']:.0f} Hz (longest gap {r['max_gap_ms']:.1f} ms, p99 "
              f"{r['p99_gap_ms']:.1f} ms), mml/coils/currents at {r['currents_hz']:.0f} Hz")
    finally:
        for p in loops:
            p.kill()
    return 0


if __name__ == "__main__":
    sys.exit(main())
