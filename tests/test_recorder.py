"""The MCAP recorder and its companion commands.

Files are read back with mcap's own ros2 decoder (mcap-ros2-support), an
implementation independent of rclpy."""

import math
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from geometry_msgs.msg import PoseArray, Vector3
from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages
from nav_msgs.msg import Odometry
from rclpy.parameter import Parameter
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from mml_msgs_py import names, qos
from mml_msgs_py.convert import make_odometry, poses_to_posearray
from mml_sim import bag, mcap_io
from mml_sim.recorder import RecorderNode

from conftest import mapped_shm, remove_orphaned_shm

TALKER = """
import sys, time, rclpy
from geometry_msgs.msg import Vector3
from mml_msgs_py import names, qos
rclpy.init()
n = rclpy.create_node("talker")
pub = n.create_publisher(Vector3, names.FIELD, qos.COMMAND)
t0 = time.monotonic()
while pub.get_subscription_count() == 0 and time.monotonic() - t0 < 20:
    rclpy.spin_once(n, timeout_sec=0.01)
k, t0 = 0, time.monotonic()
while time.monotonic() - t0 < float(sys.argv[1]):
    while time.monotonic() < t0 + k / float(sys.argv[2]):
        time.sleep(0.0005)
    pub.publish(Vector3(x=float(k), y=0.0, z=0.0))
    k += 1
print(k, flush=True)
n.destroy_node()
rclpy.try_shutdown()
"""


def make_recorder(ros, out, **params):
    """A recorder node writing ``out`` that looks for topics every 50 ms."""
    overrides = {"output": str(out), "discovery_period_s": 0.05, **params}
    return ros.add(RecorderNode(context=ros.context, parameter_overrides=[
        Parameter(k, value=v) for k, v in overrides.items()]))


def wait_matched(ros, pubs, n=1, timeout=10.0):
    assert ros.spin_until(lambda: all(p.get_subscription_count() >= n for p in pubs), timeout)


def test_round_trip_read_by_an_independent_decoder(ros, tmp_path):
    out = tmp_path / "rt.mcap"
    rec = make_recorder(ros, out)
    n = ros.node("talker")
    pf = n.create_publisher(Vector3, names.FIELD, qos.COMMAND)
    ps = n.create_publisher(PoseArray, names.SEGMENTS, qos.STATE)
    po = n.create_publisher(Odometry, names.HEAD_ODOM, qos.STATE)
    pm = n.create_publisher(MarkerArray, names.MARKERS, qos.VIEW)
    wait_matched(ros, [pf, ps, po, pm])
    sent_f = [Vector3(x=0.01 * k, y=-0.002 * k, z=0.0) for k in range(5)]
    xy = np.array([[1e-6, 2e-6], [3e-6, -4e-6]])
    sent_s = poses_to_posearray(xy, np.array([0.1, -0.2]))
    sent_o = make_odometry([5e-6, 1e-6], 0.3, [1e-6, 2e-6], 0.05)
    mk = Marker(ns="body", id=3, type=Marker.LINE_STRIP)
    mk.color = ColorRGBA(r=0.5, g=0.25, b=1.0, a=1.0)
    sent_m = MarkerArray(markers=[mk])
    for m in sent_f:
        pf.publish(m)
    ps.publish(sent_s)
    po.publish(sent_o)
    pm.publish(sent_m)
    assert ros.spin_until(lambda: sum(c.written for c in rec.bag.counts.values()) == 8, 5)
    rec.close()
    got = {}
    for m in read_ros2_messages(str(out)):
        got.setdefault(m.channel.topic, []).append(m.ros_msg)
    assert [(v.x, v.y, v.z) for v in got[names.resolve(names.FIELD)]] == [(v.x, v.y, v.z) for v in sent_f]
    s = got[names.resolve(names.SEGMENTS)][0]
    assert [(p.position.x, p.position.y, p.orientation.z, p.orientation.w) for p in s.poses] == \
           [(p.position.x, p.position.y, p.orientation.z, p.orientation.w) for p in sent_s.poses]
    o = got[names.resolve(names.HEAD_ODOM)][0]
    assert (o.pose.pose.position.x, o.twist.twist.linear.y, o.child_frame_id) == \
           (sent_o.pose.pose.position.x, sent_o.twist.twist.linear.y, "head")
    mm = got[names.resolve(names.MARKERS)][0].markers[0]
    assert (mm.ns, mm.id, mm.type, mm.color.b) == ("body", 3, Marker.LINE_STRIP, 1.0)
    # what rosbag2's MCAP storage writes
    with open(out, "rb") as f:
        r = make_reader(f)
        header = r.get_header()
        summary = r.get_summary()
    assert header.profile == "ros2"
    assert all(s.encoding == "ros2msg" for s in summary.schemas.values())
    assert all(c.message_encoding == "cdr" for c in summary.channels.values())
    assert all("offered_qos_profiles" in c.metadata and "reliability:" in
               c.metadata["offered_qos_profiles"] for c in summary.channels.values())
    marker_schema = next(s for s in summary.schemas.values()
                         if s.name == "visualization_msgs/msg/MarkerArray").data.decode()
    assert "=" * 80 + "\nMSG: visualization_msgs/msg/Marker" in marker_schema
    assert "MSG: builtin_interfaces/msg/Time" in marker_schema


def start_recorder(ros, out, *extra):
    cmd = [sys.executable, "-m", "mml_sim.recorder", "--ros-args", "-p", f"output:={out}",
           "-p", "discovery_period_s:=0.1", *extra]
    return subprocess.Popen(cmd, env=ros.env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def publish_for(ros, pub, seconds, rate_hz):
    """Publish Vector3 k = 0, 1, ... at rate_hz (wall), spinning in between."""
    n = 0
    t0 = time.monotonic()
    period = 1.0 / rate_hz
    while time.monotonic() - t0 < seconds:
        due = t0 + n * period
        while time.monotonic() < due:
            ros.executor.spin_once(timeout_sec=0)
        pub.publish(Vector3(x=float(n), y=0.0, z=0.0))
        n += 1
    return n


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signals_close_the_file_cleanly(ros, tmp_path, sig):
    out = tmp_path / "sig.mcap"
    p = start_recorder(ros, out)
    try:
        pub = ros.node("talker").create_publisher(Vector3, names.FIELD, qos.COMMAND)
        wait_matched(ros, [pub], timeout=20)
        n = publish_for(ros, pub, 1.0, 200)
        ros.spin_for(0.5)
        p.send_signal(sig)
        stdout, stderr = p.communicate(timeout=20)
    finally:
        p.kill()
    assert p.returncode == 0, stderr
    assert f"written {n:8d}" in stdout        # the per-topic counts at close
    with open(out, "rb") as f:
        summary = make_reader(f).get_summary()   # summary and index present
    assert summary is not None and summary.statistics.message_count == n
    xs = [m.ros_msg.x for m in read_ros2_messages(str(out))]
    assert xs == [float(k) for k in range(n)]


def test_1khz_for_10s_nothing_lost(ros, tmp_path):
    out = tmp_path / "fast.mcap"
    p = start_recorder(ros, out)
    try:
        pub = ros.node("talker").create_publisher(Vector3, names.FIELD, qos.COMMAND)
        wait_matched(ros, [pub], timeout=20)
        n = publish_for(ros, pub, 10.0, 1000)
        ros.spin_for(1.0)
        p.send_signal(signal.SIGINT)
        p.communicate(timeout=30)
    finally:
        p.kill()
    assert n >= 9000
    xs = [m.ros_msg.x for m in read_ros2_messages(str(out))]
    assert xs == [float(k) for k in range(n)]


def test_sigkill_then_recover_loses_at_most_the_flush_period(ros, tmp_path):
    """Recorder and publisher both in subprocesses (so this process never maps
    the killed recorder's shared memory, which is then cleaned up)."""
    out = tmp_path / "crash.mcap"
    p = start_recorder(ros, out, "-p", "flush_period_s:=0.5")
    talker = subprocess.Popen([sys.executable, "-c", TALKER, "3.0", "200"], env=ros.env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        t_out, t_err = talker.communicate(timeout=60)
        n = int(t_out.split()[-1])
        leftovers = mapped_shm(p.pid)
        p.send_signal(signal.SIGKILL)        # right after the last message
        p.communicate(timeout=10)
    finally:
        p.kill()
        talker.kill()
    remove_orphaned_shm(leftovers)          # what a SIGKILLed participant leaves
    with pytest.raises(Exception):
        list(read_ros2_messages(str(out)))          # torn: no summary, open chunk lost
    fixed, kept = mcap_io.recover(out)
    xs = [m.ros_msg.x for m in read_ros2_messages(str(fixed))]   # a valid, indexed file
    assert xs == [float(k) for k in range(len(xs))]
    # at most 1 s of data (200 messages) lost: the 0.5 s flush period + slack
    assert n >= 500 and kept >= n - 200
    bi = mcap_io.info(fixed)
    assert bi.indexed and bi.topics[names.resolve(names.FIELD)]["count"] == kept
    with open(fixed, "rb") as f:                    # the channel's QoS metadata survives
        ch = next(iter(make_reader(f).get_summary().channels.values()))
    assert "reliability: 1" in ch.metadata["offered_qos_profiles"]


def test_bad_paths_give_a_clear_error(ros, tmp_path):
    existing = tmp_path / "keep.mcap"
    existing.write_bytes(b"precious")
    for target in (existing, "/proc/forbidden/x.mcap"):
        p = start_recorder(ros, target)
        _, err = p.communicate(timeout=20)
        assert p.returncode == 2 and "cannot record" in err
    assert existing.read_bytes() == b"precious"          # never overwritten


def test_info_export_plot_and_play(ros, tmp_path):
    out = tmp_path / "src.mcap"
    rec = make_recorder(ros, out)
    n = ros.node("talker")
    pf = n.create_publisher(Vector3, names.FIELD, qos.COMMAND)
    po = n.create_publisher(Odometry, names.HEAD_ODOM, qos.STATE)
    wait_matched(ros, [pf, po])
    for k in range(50):
        pf.publish(Vector3(x=1e-3 * k, y=math.sin(k / 5) * 1e-3, z=0.0))
        po.publish(make_odometry([k * 1e-6, 0.5e-6 * k], 0.0, [0, 0], 0.0))
        ros.spin_for(0.01)
    assert ros.spin_until(lambda: rec.bag.counts[names.resolve(names.FIELD)].written == 50 and
                          rec.bag.counts[names.resolve(names.HEAD_ODOM)].written == 50)
    rec.close()
    bi = mcap_io.info(out)
    assert bi.topics[names.resolve(names.FIELD)] == {"type": "geometry_msgs/msg/Vector3", "count": 50}
    assert 0.3 < bi.duration_s < 5
    arr = bag.to_numpy(out, names.resolve(names.HEAD_ODOM))
    assert np.allclose(arr["pose.pose.position.x"], np.arange(50) * 1e-6, rtol=0, atol=1e-15)
    csv_path = tmp_path / "f.csv"
    assert bag.export_csv(out, names.resolve(names.FIELD), csv_path) == 50
    assert csv_path.read_text().splitlines()[0].startswith("log_time_ns,publish_time_ns,x,y,z")
    png = bag.plot(out, tmp_path / "p.png")
    assert png.stat().st_size > 10_000
    # play it back into a subscriber: same messages, same order, similar timing
    got, t_got = [], []
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    ros.node("listener").create_subscription(
        Vector3, names.FIELD, lambda m: (got.append(m.x), t_got.append(time.monotonic())), deep)
    count = bag.play(out, rate=1.0, topics=[names.resolve(names.FIELD)], context=ros.context,
                     executor_spin=lambda dt: ros.executor.spin_once(timeout_sec=dt))
    assert count == 50
    ros.spin_until(lambda: len(got) == 50, 5)
    assert got == [1e-3 * k for k in range(50)]
    rec_t = bag.to_numpy(out, names.resolve(names.FIELD))["t"]
    assert (t_got[-1] - t_got[0]) == pytest.approx(rec_t[-1] - rec_t[0], abs=0.1)


def test_full_disk_stops_recording_clearly_and_the_node_survives(ros, tmp_path):
    """A write that fails (here the file is swapped for /dev/full: ENOSPC) stops
    the recording with an error in the log and diagnostics; the node lives on."""
    from diagnostic_msgs.msg import DiagnosticArray
    out = tmp_path / "full.mcap"
    rec = make_recorder(ros, out, flush_period_s=0.05)
    diags = []
    n = ros.node("talker")
    n.create_subscription(DiagnosticArray, names.DIAGNOSTICS, diags.append, qos.DIAGNOSTICS)
    pf = n.create_publisher(Vector3, names.FIELD, qos.COMMAND)
    wait_matched(ros, [pf])
    pf.publish(Vector3(x=1.0, y=0.0, z=0.0))
    assert ros.spin_until(lambda: rec.bag.counts[names.resolve(names.FIELD)].written == 1)
    rec.bag._f.flush()
    full = open("/dev/full", "wb", buffering=0)
    rec.bag._f = full                      # the recorder's file object ...
    rec.bag._w._Writer__stream = full      # ... and the mcap writer's (name-mangled) one
    for k in range(20):
        pf.publish(Vector3(x=float(k), y=0.0, z=0.0))
        ros.spin_for(0.01)
    assert ros.spin_until(lambda: bool(rec.failed), 5)
    assert "No space left" in rec.failed or "28" in rec.failed
    assert ros.spin_until(lambda: any(d.status[0].level == b"\x02" and
                                      d.status[0].name == "mml: recorder" for d in diags), 3)
    received = rec.bag.counts[names.resolve(names.FIELD)].received
    pf.publish(Vector3(x=99.0, y=0.0, z=0.0))                     # still alive and counting
    assert ros.spin_until(lambda: rec.bag.counts[names.resolve(names.FIELD)].received == received + 1)
    rec.bag.closed = True                                          # nothing more to finish


@pytest.mark.parametrize("compression", ["lz4", "none"])
def test_compression_topic_list_and_times(ros, tmp_path, compression):
    out = tmp_path / f"{compression}.mcap"
    t_start = time.time_ns()
    rec = make_recorder(ros, out, compression=compression, chunk_size=4096,
                        topics=[names.resolve(names.FIELD)])
    n = ros.node("talker")
    pf = n.create_publisher(Vector3, names.FIELD, qos.COMMAND)
    po = n.create_publisher(Odometry, names.HEAD_ODOM, qos.STATE)
    wait_matched(ros, [pf])
    for k in range(300):
        pf.publish(Vector3(x=float(k), y=0.0, z=0.0))
        po.publish(make_odometry([0.0, 0.0], 0.0, [0, 0], 0.0))
        ros.spin_for(0.001)
    assert ros.spin_until(lambda: rec.bag.counts[names.resolve(names.FIELD)].written == 300)
    rec.close()
    assert set(rec.bag.counts) == {names.resolve(names.FIELD)}              # only the listed topic
    msgs = list(read_ros2_messages(str(out)))
    assert [m.ros_msg.x for m in msgs] == [float(k) for k in range(300)]
    t_end = time.time_ns()
    for m in msgs:   # publish time = the sender's send time, log time = receive time
        assert t_start <= m.publish_time_ns <= m.log_time_ns <= t_end
    with open(out, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) > 1                                     # chunk_size honoured
    assert {c.compression for c in chunks} == {"" if compression == "none" else "lz4"}
