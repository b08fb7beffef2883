"""The README's main demo, shortened: it leaves a recording that opens and
holds exactly the head path the swimmer published (all of it), a PNG and a
summary."""

import json
import subprocess
import sys

import numpy as np
from mcap_ros2.reader import read_ros2_messages
from nav_msgs.msg import Odometry

from mml_msgs_py import names, qos
from mml_msgs_py.node_utils import time_to_ns


def test_demo_recording_holds_the_published_head_path(ros, tmp_path):
    seen = {}
    ros.node("witness").create_subscription(
        Odometry, names.HEAD_ODOM,
        lambda m: seen.__setitem__(time_to_ns(m.header.stamp),
                                   (m.pose.pose.position.x, m.pose.pose.position.y)), qos.STATE)
    p = subprocess.Popen([sys.executable, "-m", "mml_field_controller.demo", "--sim-time", "20",
                          "--out", str(tmp_path)], env=ros.env, stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True)
    while p.poll() is None:
        ros.executor.spin_once(timeout_sec=0.01)
    out = p.stdout.read()
    assert p.returncode == 0, out
    summary = json.loads((tmp_path / "demo_summary.json").read_text())
    assert summary["simulated_s"] >= 20.0
    assert (tmp_path / "demo_path.png").stat().st_size > 20_000
    rec = {time_to_ns(m.ros_msg.header.stamp): (m.ros_msg.pose.pose.position.x,
                                                 m.ros_msg.pose.pose.position.y)
           for m in read_ros2_messages(summary["recording"], topics=[names.HEAD_ODOM])}
    common = set(seen) & set(rec)
    # the swimmer starts paused until the recorder has subscribed, so the
    # recording holds everything a witness saw (but the state published at
    # start-up, before anyone could subscribe)
    assert len(seen) > 200 and len(seen) - len(common) <= 2, (len(seen), len(common))
    assert all(rec[k] == seen[k] for k in common)
    # and the swimmer made progress towards the first waypoint (105, 0) um
    xy = np.array([rec[k] for k in sorted(rec)])
    assert xy[-1, 0] - xy[0, 0] > 50e-6
