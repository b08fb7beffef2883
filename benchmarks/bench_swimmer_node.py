"""Benchmark of the swimmer node as a separate process (prints figures).

1. 100 Hz state output with eq. 11 field input at 1 kHz (wall), real-time
   factor 1: the real-time factor the node reaches (its diagnostics), its CPU
   use (/proc), and the output rate received.
2. Field input rate against what the node does with it (3 s bursts): every
   command must be counted, and each acts from its own receive instant
   unless it comes closer than min_hold_s (0.1 ms of simulated time) to
   the previous one, when the two merge (counted): the rate at which
   commands start to merge.

    python benchmarks/bench_swimmer_node.py [received|sent]   (inside scripts/env.sh's environment)
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Vector3
from nav_msgs.msg import Odometry

from mml_msgs_py import names, qos

HZ = os.sysconf("SC_CLK_TCK")


def cpu_s(pid):
    f = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / HZ


def main():
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    when = sys.argv[1] if len(sys.argv) > 1 else "received"
    print(f"command_time:={when}")
    sw = subprocess.Popen([sys.executable, "-m", "mml_sim.swimmer_node", "--ros-args",
                           "-p", "publish_rate_hz:=100.0", "-p", "real_time_factor:=1.0",
                           "-p", "field_timeout_s:=30.0", "-p", f"command_time:={when}"],
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    rclpy.init()
    node = rclpy.create_node("bench")
    pub = node.create_publisher(Vector3, names.FIELD, qos.COMMAND)
    odom, diag = [], {}

    def on_diag(m):
        for st in m.status:
            if st.name == "mml: swimmer":
                diag.update({kv.key: kv.value for kv in st.values})
    node.create_subscription(Odometry, names.HEAD_ODOM, lambda m: odom.append(time.monotonic()),
                             qos.STATE)
    node.create_subscription(DiagnosticArray, names.DIAGNOSTICS, on_diag, qos.DIAGNOSTICS)
    try:
        t0 = time.monotonic()
        while pub.get_subscription_count() == 0 and time.monotonic() - t0 < 20:
            rclpy.spin_once(node, timeout_sec=0.01)

        def burst(rate, seconds):
            n, t0 = 0, time.monotonic()
            while time.monotonic() - t0 < seconds:
                due = t0 + n / rate
                while time.monotonic() < due:
                    rclpy.spin_once(node, timeout_sec=0)
                t = time.monotonic() - t0
                pub.publish(Vector3(x=0.01, y=0.01 * math.sin(2 * math.pi * 8 * t), z=0.0))
                n += 1
            return n

        # 1. steady operation
        burst(1000, 1.0)                        # warm up
        odom.clear()
        c0, w0 = cpu_s(sw.pid), time.monotonic()
        sent = burst(1000, 10.0)
        c1, w1 = cpu_s(sw.pid), time.monotonic()
        end = time.monotonic() + 1.5
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        print("1 kHz field input, 100 Hz output, real-time factor 1 requested:")
        print(f"  real-time factor reached (node's 2 s window): "
              f"{float(diag.get('real_time_factor_achieved', 'nan')):.3f}")
        print(f"  swimmer CPU: {100 * (c1 - c0) / (w1 - w0):.0f}% of one core")
        n_in = sum(1 for t in odom if w0 <= t <= w1)
        print(f"  odometry received: {n_in / (w1 - w0):.1f} Hz; field sent {sent / (w1 - w0):.0f} Hz")
        # 2. loss against input rate
        print("field input rate vs commands counted by the node (3 s bursts):")
        best = 0
        for rate in (500, 1000, 2000, 3000, 5000, 8000):
            end = time.monotonic() + 1.5
            while time.monotonic() < end:
                rclpy.spin_once(node, timeout_sec=0.05)
            before = int(diag.get("commands", 0))
            merged0 = int(diag.get("merged", 0))
            n = burst(rate, 3.0)
            end = time.monotonic() + 2.5
            while time.monotonic() < end:
                rclpy.spin_once(node, timeout_sec=0.05)
            got = int(diag.get("commands", 0)) - before
            merged = int(diag.get("merged", 0)) - merged0
            achieved = n / 3.0
            print(f"  requested {rate:5d} Hz, sent {achieved:6.0f} Hz: node counted {got} of {n}"
                  + ("" if got == n else f"  (lost {n - got})")
                  + f", merged {merged} ({100 * merged / max(n, 1):.1f} %), "
                  f"real-time factor {float(diag.get('real_time_factor_achieved', 'nan')):.2f}")
            if got == n:
                best = max(best, achieved)
        print(f"highest input rate without loss: {best:.0f} Hz")
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        sw.send_signal(signal.SIGINT)
        sw.wait(timeout=10)


if __name__ == "__main__":
    main()
