"""The README's main demo, shortened to 60 s, in lockstep: four processes
leave a recording that holds every head state the swimmer published; that
path is the offline closed loop's (to 1e-9 m; it is bit for bit), it follows
the square within issue 17's targets, and every message decodes with
Foxglove."""

import json
import subprocess
import sys

import numpy as np
from mcap_ros2.reader import read_ros2_messages

from mml_field_controller import demo
from mml_field_controller.loop import simulate
from mml_msgs_py import names
from mml_msgs_py.codecs import time_to_ns
from mml_sim.model import ChainModel
from mml_sim.model.params import table1
from mml_sim.recording import bagfile as mcap_io

from foxglove import foxglove_decode, leaves


def test_demo_lockstep_recording_is_the_offline_loop(ros, tmp_path):
    T = 60.0
    p = subprocess.Popen([sys.executable, "-m", "mml_field_controller.demo", "--lockstep",
                          "--sim-time", str(T), "--out", str(tmp_path)], env=ros.env,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out, _ = p.communicate(timeout=300)
    assert p.returncode == 0, out
    summary = json.loads((tmp_path / "demo_summary.json").read_text())
    assert summary["clock_mode"] == "lockstep" and summary["simulated_s"] >= T
    assert summary["real_time_factor"] > 0
    assert (tmp_path / "demo_path.png").stat().st_size > 20_000
    rec = {time_to_ns(m.ros_msg.header.stamp): (m.ros_msg.pose.pose.position.x,
                                                 m.ros_msg.pose.pose.position.y)
           for m in read_ros2_messages(summary["recording"], topics=[names.resolve(names.HEAD_ODOM)])}
    # the swimmer starts paused until every node has subscribed, so the
    # recording holds every state it published, from t = 0 to the end
    rate = demo.LOCKSTEP_SWIMMER["publish_rate_hz"]
    period = int(round(1e9 / rate))
    assert sorted(rec) == list(range(0, int(T * 1e9) + 1, period))
    # and it is the offline loop with the demo's settings, to the last bit
    model = ChainModel(table1())
    y0 = model.straight_state(demo.START_UM[0] * 1e-6, demo.START_UM[1] * 1e-6, 0.0)
    off = simulate(model, np.reshape(demo.SQUARE_UM, (-1, 2)) * 1e-6, t_end=T,
                   stop_when_done=False, feedback_rate_hz=rate, y0=y0, **demo.LOCKSTEP_GENERATOR)
    offline = {s: tuple(xy) for s, xy, _ in off["odom"]}
    both = sorted(set(offline) & set(rec))
    assert len(both) >= T * rate - 2
    assert max(np.hypot(rec[k][0] - offline[k][0], rec[k][1] - offline[k][1]) for k in both) <= 1e-9
    # the start is not a waypoint, and the path is followed -- issue 17's
    # targets, measured from the recorded odometry (the summary's figures)
    tr = summary["tracking"]
    assert min(np.hypot(*(np.reshape(demo.SQUARE_UM, (-1, 2)) - tr["start_um"]).T)) > 10
    assert tr["reached_in_order"] and all(a is not None for a in tr["arrivals_s"])
    assert tr["cross_track_rms_um"] <= 8 and tr["cross_track_max_um"] <= 25
    assert tr["final_error_um"] <= 5
    # every message of every channel decodes with Foxglove's own parser and
    # CDR reader, to the same values as the independent Python decoder
    fx_schemas, fx = foxglove_decode(summary["recording"])
    assert set(fx_schemas.values()) == {"ok"}, fx_schemas
    bad = [(t, v) for t, ok, v in fx if not ok]
    assert not bad, bad[:3]
    topics = {t for t, _, _ in fx}
    for want in ("/mml/head/odom", "/mml/segments", "/mml/markers", "/mml/field/samples",
                 "/mml/heading", "/mml/swimmer/design", "/mml/field/waveform",
                 "/mml/controller/status", "/mml/waypoints", "/diagnostics", "/clock"):
        assert want in topics, want
    fx_odom = {leaves(v)["header.stamp.sec"] * 10**9 + leaves(v)["header.stamp.nanosec"]:
               (leaves(v)["pose.pose.position.x"], leaves(v)["pose.pose.position.y"])
               for t, _, v in fx if t == "/mml/head/odom"}
    assert fx_odom == rec
    # the timeline is simulated time (the demo records with use_sim_time)
    bi = mcap_io.info(summary["recording"])
    assert abs(bi.duration_s - T) < 0.5 and bi.start_ns < 10**9
    md = mcap_io.bag_metadata(summary["recording"])
    assert md["ros_distro"] == "jazzy" and md["message_count"] == bi.messages


def test_demo_in_space_reaches_waypoints_in_space_as_offline(ros, tmp_path):
    """mml-demo --lockstep --space: the four processes with the swimmer,
    generator and controller in space steer the 3D swimmer round the square
    that climbs to 40 um and comes down (demo.CLIMB_UM); the recording's
    odometry, in space, is the offline loop's (to 1e-8 m: measured 2.6e-9,
    growing from 3e-17 m at the first odometry -- the in-process rig is bit
    for bit, test_rig3d; where the separate processes differ is not found
    yet), and every waypoint is reached in order with the averaged head
    within the 5 um tolerance of each in space."""
    from mml_sim.model.chain3d import Chain3D
    T = 60.0
    p = subprocess.Popen([sys.executable, "-m", "mml_field_controller.demo", "--lockstep",
                          "--space", "--sim-time", str(T), "--out", str(tmp_path)], env=ros.env,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out, _ = p.communicate(timeout=400)
    assert p.returncode == 0, out
    summary = json.loads((tmp_path / "demo_summary.json").read_text())
    assert summary["in_space"] and summary["tracking"]["reached_in_order"]
    assert all(d < 5.0 for d in summary["closest_approach_um"]), summary["closest_approach_um"]
    rec = {time_to_ns(m.ros_msg.header.stamp): (m.ros_msg.pose.pose.position.x,
                                                 m.ros_msg.pose.pose.position.y,
                                                 m.ros_msg.pose.pose.position.z)
           for m in read_ros2_messages(summary["recording"], topics=[names.resolve(names.HEAD_ODOM)])}
    assert max(abs(v[2]) for v in rec.values()) > 30e-6
    model = Chain3D(table1())
    y0 = model.straight_state(demo.START_UM[0] * 1e-6, demo.START_UM[1] * 1e-6, 0.0)
    rate = demo.LOCKSTEP_SWIMMER["publish_rate_hz"]
    off = simulate(model, np.reshape(demo.CLIMB_UM, (-1, 3)) * 1e-6, t_end=T,
                   stop_when_done=False, feedback_rate_hz=rate, y0=y0, **demo.LOCKSTEP_GENERATOR)
    offline = {s: tuple(x) for s, x, _ in off["odom"]}
    both = sorted(set(offline) & set(rec))
    assert len(both) >= T * rate - 2
    assert max(np.linalg.norm(np.subtract(rec[k], offline[k])) for k in both) <= 1e-8
