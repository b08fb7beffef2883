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
import yaml
from geometry_msgs.msg import PoseArray, Vector3
from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages
from nav_msgs.msg import Odometry
from rclpy.parameter import Parameter
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from mml_msgs_py import names, qos
from mml_msgs_py.convert import make_odometry, poses_to_posearray
from mml_msgs_py.codecs import ns_to_time
from mml_sim.recording import bag, bagfile as mcap_io
from mml_sim.recording.recorder import RecorderNode

from conftest import killed_shm, remove_orphaned_shm, shm_files
from foxglove import foxglove_decode, leaves

TALKER = """
import sys, time, rclpy
from rclpy.duration import Duration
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
# a reliable writer's last samples may still be waiting for their
# acknowledgement: leaving now would drop them where no receiver can see a
# hole (nothing follows them); wait until the recorder has them all
# (argv[3] = seconds to wait; none when the recorder is killed on purpose)
acked = pub.wait_for_all_acked(Duration(seconds=float(sys.argv[3]) if len(sys.argv) > 3 else 0.0))
print("acked" if acked else "unacked", k, flush=True)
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
    # QoS as jazzy writes it: policies as words (as the graph reports them)
    for c in summary.channels.values():
        q = yaml.safe_load(c.metadata["offered_qos_profiles"])
        assert q and q[0]["reliability"] == "reliable" and q[0]["history"] in ("unknown",
                                                                               "keep_last")
        assert q[0]["deadline"] == {"sec": 9223372036, "nsec": 854775807}     # infinite
        assert c.metadata["topic_type_hash"].startswith("RIHS01_")
    # dependencies named as the fields spell them (rosbag2 jazzy; Foxglove needs it)
    marker_schema = next(s for s in summary.schemas.values()
                         if s.name == "visualization_msgs/msg/MarkerArray").data.decode()
    assert marker_schema.startswith("Marker[] markers")
    assert "\n\n" + "=" * 80 + "\nMSG: visualization_msgs/Marker\n" in marker_schema
    assert "\nMSG: builtin_interfaces/Time\n" in marker_schema
    assert "/msg/" not in "".join(l for l in marker_schema.splitlines() if l.startswith("MSG:"))
    # the rosbag2 metadata record: what `ros2 bag info` reads
    with open(out, "rb") as f:
        metas = [m for m in make_reader(f).iter_metadata() if m.name == "rosbag2"]
    md = yaml.safe_load(metas[-1].metadata["serialized_metadata"])
    assert (md["version"], md["storage_identifier"], md["ros_distro"]) == (9, "mcap", "jazzy")
    assert md["message_count"] == 8 == summary.statistics.message_count
    assert md["duration"]["nanoseconds"] == \
        summary.statistics.message_end_time - summary.statistics.message_start_time
    counts = {t["topic_metadata"]["name"]: t["message_count"]
              for t in md["topics_with_message_count"]}
    assert counts == {names.resolve(names.FIELD): 5, names.resolve(names.SEGMENTS): 1,
                      names.resolve(names.HEAD_ODOM): 1, names.resolve(names.MARKERS): 1}
    assert md["relative_file_paths"] == [out.name] and md["files"][0]["message_count"] == 8
    # Foxglove's own parser and CDR reader decode every message, to the same values
    fx_schemas, fx = foxglove_decode(out)
    assert set(fx_schemas.values()) == {"ok"}, fx_schemas
    assert all(ok for _, ok, _ in fx), [v for _, ok, v in fx if not ok][:3]
    fx_field = [v for t, _, v in fx if t == names.resolve(names.FIELD)]
    assert [(v["x"], v["y"], v["z"]) for v in fx_field] == [(v.x, v.y, v.z) for v in sent_f]
    fo = leaves(next(v for t, _, v in fx if t == names.resolve(names.HEAD_ODOM)))
    assert fo["pose.pose.position.x"] == sent_o.pose.pose.position.x
    assert fo["twist.twist.linear.y"] == sent_o.twist.twist.linear.y


def start_recorder(ros, out, *extra):
    cmd = [sys.executable, "-m", "mml_sim.recording.recorder", "--ros-args", "-p", f"output:={out}",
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


def test_1khz_from_another_process_counted_to_the_last_message(ros, tmp_path):
    """A talker process at 1 kHz (reliable, depth 10), the recorder another
    one, stopped cleanly after the talker ends: what the file holds plus
    what the recorder reports lost (holes in the publication sequence
    numbers) is every message the talker sent -- nothing goes missing
    without being counted -- and the file holds them in order."""
    out = tmp_path / "counted.mcap"
    p = start_recorder(ros, out)
    try:
        talker = subprocess.run([sys.executable, "-c", TALKER, "8.0", "1000", "10"], env=ros.env,
                                capture_output=True, text=True, timeout=120)
        acked, sent = talker.stdout.split()[-2], int(talker.stdout.split()[-1])
        time.sleep(1.0)
        p.send_signal(signal.SIGINT)
        stdout, _ = p.communicate(timeout=30)
    finally:
        p.kill()
    assert sent >= 7000
    assert acked == "acked", talker.stdout
    xs = [m.ros_msg.x for m in read_ros2_messages(str(out))]
    assert xs == sorted(xs) and len(set(xs)) == len(xs)
    line = next(ln for ln in stdout.splitlines() if "/mml/field " in ln)
    lost = int(line.split("LOST")[1]) if "LOST" in line else 0
    # (the talker's first messages may go out before the recorder subscribed:
    # counted from the first one the recorder got)
    first = int(xs[0])
    assert len(xs) + lost == sent - first, (len(xs), lost, sent, first, line)
    print(f"\n1 kHz from another process: sent {sent}, recorded {len(xs)}, reported lost {lost}")


def test_a_loss_is_counted_and_reported(ros, tmp_path):
    """The recorder stopped (SIGSTOP) for 1.5 s while a talker goes on at
    1 kHz with a writer queue of 10: messages are lost on the way, and the
    recorder says how many (summary, /diagnostics): recorded + lost = sent."""
    out = tmp_path / "lossy.mcap"
    p = start_recorder(ros, out)
    # (the talker waits up to 20 s for its last messages' acknowledgements:
    # a loss at the very end has nothing after it to show its hole)
    talker = subprocess.Popen([sys.executable, "-c", TALKER, "5.0", "1000", "20"], env=ros.env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.monotonic()
        while (not out.exists() or out.stat().st_size < 4000) and time.monotonic() - t0 < 30:
            time.sleep(0.05)
        p.send_signal(signal.SIGSTOP)
        time.sleep(1.5)
        p.send_signal(signal.SIGCONT)
        sent = int(talker.communicate(timeout=60)[0].split()[-1])
        time.sleep(1.0)
        p.send_signal(signal.SIGINT)
        stdout, _ = p.communicate(timeout=30)
    finally:
        p.kill()
        talker.kill()
    xs = [m.ros_msg.x for m in read_ros2_messages(str(out))]
    line = next(ln for ln in stdout.splitlines() if "/mml/field " in ln)
    assert "LOST" in line, line
    lost = int(line.split("LOST")[1])
    assert lost > 0 and len(xs) + lost == sent - int(xs[0]), (len(xs), lost, sent, xs[0])


def test_sigkill_then_recover_loses_at_most_the_flush_period(ros, tmp_path):
    """SIGKILL mid-stream: after ``recover``, everything the recorder took up
    to one flush period before the kill is in the file, in order, with the
    file's own schema bytes and channel metadata.  Recorder and publisher
    both in subprocesses (so this process never maps the killed recorder's
    shared memory, which is then cleaned up)."""
    out = tmp_path / "crash.mcap"
    flush = 0.5
    p = start_recorder(ros, out, "-p", f"flush_period_s:={flush}")
    talker = subprocess.Popen([sys.executable, "-c", TALKER, "6.0", "200"], env=ros.env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # kill once the recording has run a while (the file grows at each flush)
        t0 = time.monotonic()
        while (not out.exists() or out.stat().st_size < 20000) and time.monotonic() - t0 < 30:
            time.sleep(0.05)
        time.sleep(1.2)
        t_kill = time.time_ns()
        p.send_signal(signal.SIGSTOP)        # (still while its files are noted)
        leftovers = killed_shm(p.pid)
        p.send_signal(signal.SIGKILL)
        p.communicate(timeout=10)
        talker.communicate(timeout=60)
    finally:
        p.kill()
        talker.kill()
    remove_orphaned_shm(leftovers)          # what a SIGKILLed participant leaves
    with pytest.raises(Exception):
        list(read_ros2_messages(str(out)))          # torn: no summary, open chunk lost
    torn_schemas = {s.name: s.data for s, _, _ in mcap_io.iter_messages(out, tolerate_torn=True)}
    r = mcap_io.recover(out)
    kept = list(read_ros2_messages(str(r.path)))      # a valid, indexed file
    xs = [m.ros_msg.x for m in kept]
    assert len(xs) > 200 and xs == [float(k) for k in range(len(xs))] and r.messages == len(xs)
    # the loss bound: the newest kept message was taken within one flush
    # period (+ 0.25 s of scheduling slack) of the kill
    assert (t_kill - kept[-1].log_time_ns) * 1e-9 <= flush + 0.25
    bi = mcap_io.info(r.path)
    assert bi.indexed and bi.topics[names.resolve(names.FIELD)]["count"] == len(xs)
    with open(r.path, "rb") as f:                   # the stored schema and QoS survive as they were
        summary = make_reader(f).get_summary()
    ch = next(iter(summary.channels.values()))
    assert "reliability: reliable" in ch.metadata["offered_qos_profiles"]
    assert {s.name: s.data for s in summary.schemas.values()} == torn_schemas
    assert not r.rebuilt_schemas and not r.lost_channels
    with pytest.raises(mcap_io.RefusedError, match="--force"):
        mcap_io.recover(out)                        # never over an earlier result
    assert mcap_io.recover(out, force=True).messages == len(xs)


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


UDP_ONLY_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>udp_only</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="udp_only_participant" is_default_profile="true">
    <rtps>
      <userTransports><transport_id>udp_only</transport_id></userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
"""


def _limit_file_size(limit_bytes):
    """preexec_fn: a file-size limit for the child, so its disk is 'full' at
    that size (writes beyond fail with EFBIG, as with ENOSPC; Python ignores
    SIGXFSZ).  Needs no privileges, so the test always runs."""
    import resource

    def apply():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))
    return apply


def test_a_full_disk_stops_the_recorder_with_counts_and_nothing_lost_before(ros, tmp_path):
    """The disk fills mid-recording: the recorder stops by itself with an
    ERROR, prints its per-topic counts, exits 1, and what it flushed before
    is all there (recover gives a valid file of consecutive messages)."""
    from diagnostic_msgs.msg import DiagnosticArray
    out = tmp_path / "full.mcap"
    # (the limit would also cap Fast DDS's shared-memory files: the child
    # talks over UDP only, by a Fast DDS profile without the SHM transport)
    profile = tmp_path / "udp_only.xml"
    profile.write_text(UDP_ONLY_PROFILE)
    env = {**ros.env, "FASTRTPS_DEFAULT_PROFILES_FILE": str(profile),
           "RMW_FASTRTPS_USE_QOS_FROM_XML": "0"}
    shm_before = shm_files()
    p = subprocess.Popen([sys.executable, "-m", "mml_sim.recording.recorder", "--ros-args", "-p",
                          f"output:={out}", "-p", "flush_period_s:=0.05", "-p",
                          "compression:=none", "-p", "min_free_mb:=0.0"], env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=_limit_file_size(60_000))
    n = ros.node("talker")
    diags = []
    n.create_subscription(DiagnosticArray, names.DIAGNOSTICS, diags.append, qos.DIAGNOSTICS)
    pf = n.create_publisher(Vector3, names.FIELD, qos.COMMAND)
    try:
        assert ros.spin_until(lambda: pf.get_subscription_count() > 0, 30)
        k = 0
        while p.poll() is None and k < 20000:
            pf.publish(Vector3(x=float(k), y=0.0, z=0.0))
            k += 1
            ros.spin_for(0.001)
        out_s, err = p.communicate(timeout=30)
    finally:
        p.kill()
    # what the size-limited child could not tidy away (its limit applies to
    # every file it writes, Fast DDS's lock files too: a 1-byte one stays);
    # only files no live process maps are removed
    remove_orphaned_shm(killed_shm(files=shm_files() - shm_before))
    assert p.returncode == 1, err[-2000:]
    assert "recording stopped:" in err and "File too large" in err
    assert "/mml/field" in out_s and "written" in out_s and "ERROR" in out_s   # the counts
    assert any(st.level == b"\x02" and st.name == "mml: recorder"
               for d in diags for st in d.status)
    written = int(out_s.split("written")[1].split()[0])
    r = mcap_io.recover(out)
    topics = {m.channel.topic for m in read_ros2_messages(str(r.path))}
    assert topics == {names.resolve(names.FIELD)}, topics
    xs = [m.ros_msg.x for m in read_ros2_messages(str(r.path))]
    assert len(xs) > 100 and xs == [float(i) for i in range(len(xs))]
    assert written - len(xs) <= 200          # at most the unflushed tail (0.05 s) is lost


def test_a_nearly_full_disk_is_refused_at_start(ros, tmp_path):
    out = tmp_path / "x.mcap"
    free_mb = __import__("shutil").disk_usage(tmp_path).free / (1 << 20)
    p = start_recorder(ros, out, "-p", f"min_free_mb:={free_mb + 1e6:.1f}")
    _, err = p.communicate(timeout=30)
    assert p.returncode == 2 and "refusing to start" in err and "MiB free" in err
    assert not out.exists()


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


# ------------------------------------------------ files are never destroyed
def _small_bag(ros, tmp_path, name="src.mcap", k=30):
    out = tmp_path / name
    rec = make_recorder(ros, out)
    n = ros.node("talker_" + name.split(".")[0])
    pf = n.create_publisher(Vector3, names.FIELD, qos.COMMAND)
    wait_matched(ros, [pf])
    for i in range(k):
        pf.publish(Vector3(x=float(i), y=math.sin(i) * 1e-3, z=0.0))
        ros.spin_for(0.002)
    assert ros.spin_until(lambda: rec.bag.counts[names.resolve(names.FIELD)].written == k)
    rec.close()
    return out


def test_export_plot_recover_refuse_to_overwrite_and_absent_topics_fail(ros, tmp_path):
    src = _small_bag(ros, tmp_path)
    before = src.read_bytes()
    field = names.resolve(names.FIELD)
    run = lambda *a: bag.main([str(x) for x in a])              # noqa: E731
    # never over the input, with or without --force
    assert run("export", src, field, "-o", src) == 2
    assert run("export", src, field, "-o", src, "--force") == 2
    assert run("plot", src, "-o", src, "--force") == 2
    assert run("recover", src, "-o", src, "--force") == 2
    assert src.read_bytes() == before
    # never over an existing file without --force
    keep = tmp_path / "keep.csv"
    keep.write_text("precious\n")
    assert run("export", src, field, "-o", keep) == 2 and keep.read_text() == "precious\n"
    assert run("export", src, field, "-o", keep, "--force") == 0
    text = keep.read_bytes()
    assert b"\r" not in text and text.count(b"\n") == 31          # LF, header + 30 rows
    png = tmp_path / "p.png"
    png.write_bytes(b"x")
    assert run("plot", src, "-o", png) == 2 and png.read_bytes() == b"x"
    assert run("plot", src, "-o", png, "--force") == 0 and png.stat().st_size > 10_000
    # an absent topic is an error, and writes nothing
    assert run("export", src, "/mml/nope", "-o", tmp_path / "n.csv") == 2
    assert not (tmp_path / "n.csv").exists()
    assert run("play", src, "--topics", "/mml/nope") == 2
    assert src.read_bytes() == before


def test_the_field_plot_draws_an_envelope():
    t = np.linspace(0, 10, 5000)
    y = np.sin(2 * np.pi * 8 * t)
    tm, lo, hi = bag.envelope(t, y, bins=100)
    assert len(tm) == 100 and np.all(lo <= hi)
    assert lo.min() == pytest.approx(-1, abs=1e-3) and hi.max() == pytest.approx(1, abs=1e-3)
    assert bag.envelope(t[:50], y[:50])[0] is t[:50] or len(bag.envelope(t[:50], y[:50])[0]) == 50


def test_play_offers_the_recorded_qos_and_one_clock(ros, tmp_path):
    """A transient-local topic is replayed transient-local (a late
    transient-local reader gets all of it); with --clock the player's
    /clock is the only one, from the log time, and the recorded /clock is
    not replayed; start offset skips the beginning."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import String
    out = tmp_path / "tl.mcap"
    rec = make_recorder(ros, out, topics=["/mml/tl", "/clock"])
    n = ros.node("talker")
    tl = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pt = n.create_publisher(String, "/mml/tl", tl)
    pc = n.create_publisher(Clock, "/clock", qos.CLOCK)
    wait_matched(ros, [pt, pc])
    for i in range(5):
        pc.publish(Clock(clock=ns_to_time(10**9 * (100 + i))))
        pt.publish(String(data=f"m{i}"))
        ros.spin_for(0.05)
    assert ros.spin_until(lambda: rec.bag.counts["/mml/tl"].written == 5)
    rec.close()
    with open(out, "rb") as f:
        ch = next(c for c in make_reader(f).get_summary().channels.values()
                  if c.topic == "/mml/tl")
    q = bag.recorded_qos(ch.metadata["offered_qos_profiles"])
    assert q.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert q.reliability == ReliabilityPolicy.RELIABLE
    for node in list(ros.nodes):                    # the recording's publishers go away
        if node.get_name() == "talker":
            ros.executor.remove_node(node)
            node.destroy_node()
            ros.nodes.remove(node)
    clocks, got = [], []
    listener = ros.node("listener")
    # best effort as the clock is offered, but a queue of 10: a queue of one
    # (qos.CLOCK, all a clock's user needs) keeps only the newest when two
    # arrive 10 ms apart between the listener's spins, as on a busy machine
    clock_reader = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
    listener.create_subscription(Clock, "/clock", lambda m: clocks.append(m), clock_reader)
    # a transient-local reader (a volatile replay would not even match it)
    listener.create_subscription(String, "/mml/tl", lambda m: got.append(m.data), tl)
    count = bag.play(out, rate=5.0, clock=True, context=ros.context,
                     executor_spin=lambda dt: ros.executor.spin_once(timeout_sec=dt))
    assert count == 5                               # /mml/tl only: the recorded /clock is not replayed
    assert ros.spin_until(lambda: len(got) == 5, 5) and got == [f"m{i}" for i in range(5)]
    ros.spin_for(0.2)
    stamps = [c.clock.sec * 10**9 + c.clock.nanosec for c in clocks]
    assert len(stamps) == 5 and stamps == sorted(stamps)          # one clock, never backwards
    assert all(s > 10**15 for s in stamps)          # the player's: log (wall) time, not 100 s
    # start offset: skip the first 0.12 s of the recording
    bi = mcap_io.info(out)
    rest = [m for _, c, m in mcap_io.iter_messages(out) if c.topic == "/mml/tl"
            and m.log_time >= bi.start_ns + int(0.12e9)]
    assert bag.play(out, rate=10.0, topics=["/mml/tl"], start_offset_s=0.12,
                    context=ros.context, wait_s=0.2,
                    executor_spin=lambda dt: ros.executor.spin_once(timeout_sec=dt)) == len(rest)
    assert 0 < len(rest) < 5


def test_use_sim_time_logs_the_rig_time(ros, tmp_path):
    """With use_sim_time the log time is ROS time from /clock (as rosbag2's
    --use-sim-time), so the file's timeline is simulated time."""
    from rosgraph_msgs.msg import Clock
    out = tmp_path / "sim.mcap"
    rec = make_recorder(ros, out, use_sim_time=True, topics=[names.resolve(names.FIELD)])
    n = ros.node("rig")
    pc = n.create_publisher(Clock, "/clock", qos.CLOCK)
    pf = n.create_publisher(Vector3, names.FIELD, qos.COMMAND)
    wait_matched(ros, [pf])
    for i in range(20):
        pc.publish(Clock(clock=ns_to_time(i * 500_000_000)))      # 0.5 s of sim time each
        ros.spin_for(0.03)
        pf.publish(Vector3(x=float(i)))
        ros.spin_for(0.01)
    assert ros.spin_until(lambda: rec.bag.counts[names.resolve(names.FIELD)].written == 20)
    rec.close()
    bi = mcap_io.info(out)
    assert bi.start_ns < 2 * 500_000_000 and bi.duration_s == pytest.approx(9.5, abs=1.0)
    md = mcap_io.bag_metadata(out)
    assert md["duration"]["nanoseconds"] == bi.end_ns - bi.start_ns


def test_split_by_size_and_the_message_size_cap(ros, tmp_path):
    from std_msgs.msg import String
    out = tmp_path / "split.mcap"
    rec = make_recorder(ros, out, topics=["/mml/big"], max_bytes=20_000, compression="none",
                        max_message_bytes=5000, flush_period_s=0.05)
    n = ros.node("talker")
    pb = n.create_publisher(String, "/mml/big", qos.COMMAND)
    wait_matched(ros, [pb])
    for i in range(60):
        pb.publish(String(data=f"{i:04d}" + "x" * 1000))
        ros.spin_for(0.005)
    pb.publish(String(data="y" * 10_000))                         # over the cap
    assert ros.spin_until(lambda: rec.totals["/mml/big"][0] == 61)
    rec.close()
    assert len(rec.files) >= 3 and all(f.exists() for f in rec.files)
    assert rec.files[1].name == "split_1.mcap"
    seen = []
    for f in rec.files:                          # each file a complete, valid recording
        assert mcap_io.info(f).indexed and mcap_io.bag_metadata(f)["ros_distro"] == "jazzy"
        seen += [m.ros_msg.data[:4] for m in read_ros2_messages(str(f))]
    assert seen == [f"{i:04d}" for i in range(60)]             # nothing lost across splits
    assert rec.too_large == 1 and "over max_message_bytes" in rec.summary()


def test_a_recorder_started_after_its_publisher_catches_up_fast(ros, tmp_path):
    """Started 1 s after a 200 Hz publisher: recording begins within 0.5 s of
    the recorder's start (its first discovery passes are 50 ms apart)."""
    n = ros.node("talker")
    pf = n.create_publisher(Vector3, names.FIELD, qos.COMMAND)
    ros.spin_for(1.0)
    out = tmp_path / "late.mcap"
    t_start = time.time_ns()
    rec = ros.add(RecorderNode(context=ros.context, parameter_overrides=[
        Parameter("output", value=str(out))]))            # default discovery period (0.5 s)
    t0 = time.monotonic()
    k = 0
    while time.monotonic() - t0 < 1.5:
        pf.publish(Vector3(x=float(k)))
        k += 1
        ros.spin_for(0.005)
    rec.close()
    first = next(iter(mcap_io.iter_messages(out)))[2]
    assert (first.log_time - t_start) * 1e-9 <= 0.5


def test_recover_keeps_going_without_a_schema_and_leaves_nothing_on_failure(tmp_path):
    """A torn file whose schema record is gone: the schema is rebuilt from the
    installed .msg files (and said so), every message kept.  Input that is
    not MCAP: an error, and no output file at all."""
    from rclpy.serialization import serialize_message
    from mml_sim.recording.writer import McapWriter
    path = tmp_path / "noschema.mcap"
    with open(path, "wb") as f:
        w = McapWriter(f, compression="none")
        w.add_schema(1, "geometry_msgs/msg/Vector3", "ros2msg", b"float64 x\nfloat64 y\nfloat64 z\n")
        w.add_channel(1, 1, "/mml/field", "cdr", {"offered_qos_profiles": "[]"})
        for i in range(10):
            w.add_message(1, i, 1000 + i, 1000 + i, serialize_message(Vector3(x=float(i))))
        w.close_chunk()                      # torn: no summary, no footer
    raw = path.read_bytes()
    at = raw.index(b"\x03")                  # the Schema record, right after the header
    assert raw[at + 9 + 2 + 4:].startswith(b"geometry_msgs/msg/Vector3")
    n = int.from_bytes(raw[at + 1:at + 9], "little")
    path.write_bytes(raw[:at] + raw[at + 9 + n:])        # cut it out
    r = mcap_io.recover(path)
    assert r.messages == 10 and r.rebuilt_schemas == ["geometry_msgs/msg/Vector3"]
    assert [m.ros_msg.x for m in read_ros2_messages(str(r.path))] == [float(i) for i in range(10)]
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    assert bag.main(["recover", str(junk)]) != 0
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["noschema.mcap", "noschema_recovered.mcap", "junk.mcap"])   # no 0-byte leftover


def test_a_finite_deadline_is_recorded_and_offered_on_replay(ros, tmp_path):
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile
    out = tmp_path / "dl.mcap"
    rec = make_recorder(ros, out, topics=[names.resolve(names.FIELD)])
    q = QoSProfile(depth=10)
    q.deadline = Duration(seconds=0.5)
    q.lifespan = Duration(seconds=2.0)
    pf = ros.node("talker").create_publisher(Vector3, names.FIELD, q)
    wait_matched(ros, [pf])
    pf.publish(Vector3(x=1.0))
    assert ros.spin_until(lambda: rec.bag.counts[names.resolve(names.FIELD)].written == 1)
    rec.close()
    with open(out, "rb") as f:
        ch = next(iter(make_reader(f).get_summary().channels.values()))
    prof = yaml.safe_load(ch.metadata["offered_qos_profiles"])[0]
    assert prof["deadline"] == {"sec": 0, "nsec": 500_000_000}
    assert prof["lifespan"] == {"sec": 2, "nsec": 0}
    assert list(prof) == ["history", "depth", "reliability", "durability", "deadline",
                          "lifespan", "liveliness", "liveliness_lease_duration",
                          "avoid_ros_namespace_conventions"]          # rosbag2's order
    replay = bag.recorded_qos(ch.metadata["offered_qos_profiles"])
    assert replay.deadline.nanoseconds == 500_000_000 and replay.lifespan.nanoseconds == 2 * 10**9
    md = mcap_io.bag_metadata(out)
    assert list(md) == ["version", "storage_identifier", "duration", "starting_time",
                        "message_count", "topics_with_message_count", "compression_format",
                        "compression_mode", "relative_file_paths", "files", "custom_data",
                        "ros_distro"]                                   # BagMetadata v9's order
    tm = md["topics_with_message_count"][0]["topic_metadata"]
    assert list(tm) == ["name", "type", "serialization_format", "offered_qos_profiles",
                        "type_description_hash"]
    assert tm["offered_qos_profiles"][0]["deadline"] == {"sec": 0, "nsec": 500_000_000}


def test_every_rig_type_decodes_with_foxglove(tmp_path):
    """Each type of the rig's interface (docs/interfaces.md), a filled-in
    message of it, written by the recorder's writer: Foxglove's parser and
    CDR reader take every one, and read the values back."""
    from rclpy.serialization import serialize_message
    out = tmp_path / "types.mcap"
    w = mcap_io.BagWriter(out)
    sent = {}
    for k, (topic, type_name) in enumerate(sorted(names.TOPIC_TYPES.items())):
        cls = mcap_io.get_message_class(type_name)
        msg = cls()
        if hasattr(msg, "header"):
            msg.header.frame_id = "world"
            msg.header.stamp.sec = 7 + k
        w.add_topic(names.resolve(topic), type_name, [])
        w.write(names.resolve(topic), serialize_message(msg), 1000 + k, 1000 + k)
        sent[names.resolve(topic)] = msg
    w.close()
    fx_schemas, fx = foxglove_decode(out)
    assert set(fx_schemas) == set(names.TOPIC_TYPES.values())
    assert set(fx_schemas.values()) == {"ok"}, fx_schemas
    assert len(fx) == len(sent) and all(ok for _, ok, _ in fx), [v for _, ok, v in fx if not ok]
    for topic, _, value in fx:
        if hasattr(sent[topic], "header"):
            assert value["header"]["frame_id"] == "world"
            assert value["header"]["stamp"]["sec"] == sent[topic].header.stamp.sec


def test_split_by_duration_and_the_namespace_default(ros, tmp_path):
    """max_duration_s splits on log time; a recorder in /rig2 records
    /rig2/mml/* (and /clock), not another rig's /mml/*."""
    out = tmp_path / "ns.mcap"
    rec = ros.add(RecorderNode(context=ros.context, namespace="/rig2", parameter_overrides=[
        Parameter("output", value=str(out)), Parameter("max_duration_s", value=0.3),
        Parameter("discovery_period_s", value=0.05)]))
    n = ros.node("talker")
    mine = n.create_publisher(Vector3, "/rig2/mml/field", qos.COMMAND)
    other = n.create_publisher(Vector3, "/mml/field", qos.COMMAND)
    wait_matched(ros, [mine])
    ros.spin_for(0.3)
    for i in range(40):
        mine.publish(Vector3(x=float(i)))
        other.publish(Vector3(x=-1.0))
        ros.spin_for(0.025)
    assert ros.spin_until(lambda: rec.totals["/rig2/mml/field"][1] == 40)
    rec.close()
    assert "/mml/field" not in rec.totals and other.get_subscription_count() == 0
    assert len(rec.files) >= 3
    xs = []
    for f in rec.files:
        bi = mcap_io.info(f)
        assert set(bi.topics) == {"/rig2/mml/field"} and bi.duration_s < 0.3 + 0.05
        xs += [m.ros_msg.x for m in read_ros2_messages(str(f))]
    assert xs == [float(i) for i in range(40)]
