"""The rig as a ROS 2 citizen (docs/interfaces.md): relative names that
follow the namespace, two rigs on one domain, one /clock owner, readers that
default-profile publishers reach, the latched announcements the controller
learns from, waypoints as a user expects, the scripting client, bursts of
service calls, markers where the data is."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseArray, PoseStamped, Vector3
from nav_msgs.msg import Odometry, Path
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from visualization_msgs.msg import MarkerArray

from lockstep_helpers import (SQUARE_UM, assert_equals_offline, call, odom_arrays, params,
                              run_until, start_rig)
from mml_field_controller.client import RigNavigator
from mml_field_controller.controller_node import ControllerNode
from mml_field_controller.field_generator_node import FieldGeneratorNode
from mml_field_controller.loop import simulate
from mml_msgs_py import names, qos
from mml_msgs_py.convert import make_odometry
from mml_msgs_py.codecs import ns_to_time
from mml_sim.model import ChainModel, preset
from mml_sim.model.params import PRESETS, table1
from mml_sim.model.rigid import pivot_offset
from mml_sim.recording.recorder import RecorderNode
from mml_sim.swimmer_node import SwimmerNode

DEFAULT = 10                     # rclpy's default profile: reliable, volatile, depth 10
LATCHED_TOPICS = {names.DESIGN, names.WAVEFORM, names.STATUS, names.SWIMMER_STATUS,
                  names.GENERATOR_STATUS}


def _four_nodes(ros, tmp_path, namespace=None):
    ns = {"namespace": namespace} if namespace else {}
    sw = ros.add(SwimmerNode(context=ros.context, parameter_overrides=params(
        {"marker_rate_hz": 20.0}), **ns))
    gen = ros.add(FieldGeneratorNode(context=ros.context, parameter_overrides=params(
        {"mode": "steer"}), **ns))
    ctl = ros.add(ControllerNode(context=ros.context, **ns))
    rec = ros.add(RecorderNode(context=ros.context, parameter_overrides=params(
        {"output": str(tmp_path / "r.mcap")}), **ns))
    return sw, gen, ctl, rec


# ---------------------------------------------------------------- names, QoS
def test_every_reader_takes_default_profile_publishers(ros, tmp_path):
    """Each subscription of the four nodes is reliable + volatile (the
    announcements' readers transient-local), every topic they use is in
    docs/interfaces.md, and publishers on rclpy's default profile reach
    them: a field command, a batch of samples, a heading, a path."""
    sw, gen, ctl, rec = _four_nodes(ros, tmp_path)
    ours = {"swimmer", "field_generator", "controller"}
    ros.spin_for(1.0)
    probe = ros.node("probe")
    used = {}
    for topic, _types in probe.get_topic_names_and_types():
        for info in probe.get_subscriptions_info_by_topic(topic):
            if info.node_name in ours:
                used.setdefault(topic, []).append(info)
        for info in probe.get_publishers_info_by_topic(topic):
            if info.node_name in ours:
                used.setdefault(topic, [])
    doc = {names.resolve(t) for t in names.TOPIC_TYPES}
    assert set(used) - {"/rosout", "/parameter_events"} <= doc
    assert {names.resolve(t) for t in (names.FIELD, names.FIELD_SAMPLES, names.WAYPOINTS,
                                       names.HEAD_ODOM, names.DESIGN, names.WAVEFORM)} <= set(used)
    for topic, subs in used.items():
        for info in subs:
            if topic in ("/parameter_events",):
                continue
            q = info.qos_profile
            latched = topic in {names.resolve(t) for t in LATCHED_TOPICS}
            assert q.reliability == ReliabilityPolicy.RELIABLE, (topic, info.node_name)
            assert q.durability == (DurabilityPolicy.TRANSIENT_LOCAL if latched
                                    else DurabilityPolicy.VOLATILE), (topic, info.node_name)
    # default-profile publishers reach the swimmer, the generator, the controller
    pf = probe.create_publisher(Vector3, names.FIELD, DEFAULT)
    ps = probe.create_publisher(JointTrajectory, names.FIELD_SAMPLES, DEFAULT)
    ph = probe.create_publisher(Float64, names.HEADING, DEFAULT)
    pp = probe.create_publisher(Path, names.WAYPOINTS, DEFAULT)
    assert ros.spin_until(lambda: all(p.get_subscription_count() >= 1 for p in (pf, ps, ph, pp)))
    pf.publish(Vector3(x=0.01))
    batch = JointTrajectory(joint_names=list(names.FIELD_JOINTS))
    batch.header.stamp = ns_to_time(10**10)
    batch.points = [JointTrajectoryPoint(positions=[0.01, 0.0, 0.0])]
    ps.publish(batch)
    path = Path()
    path.header.frame_id = "world"
    path.poses = [PoseStamped()]
    path.poses[0].pose.position.x = 50e-6
    pp.publish(path)
    # (each on its own: the generator's heading goes stale 2 s after it came)
    headings = []
    orig = gen.core.source.set_heading
    gen.core.source.set_heading = lambda th, *a: (headings.append(th), orig(th, *a))
    ph.publish(Float64(data=0.5))
    assert ros.spin_until(lambda: sw.rig.stats["commands"] >= 1, 10)
    assert ros.spin_until(lambda: sw.rig.stats["sample_batches"] >= 1, 10)
    assert ros.spin_until(lambda: 0.5 in headings, 10)
    assert ros.spin_until(lambda: ctl.core.state == "following", 10)


def test_two_namespaced_rigs_on_one_domain(ros):
    """/rig1 and /rig2, nothing but the namespace set, on one domain: each
    steers its own swimmer (each equal, to 1e-9 m, to the offline loop with
    its own waypoints: neither hears the other), the graph keeps them apart,
    and only /rig1's swimmer publishes /clock."""
    T = 10.0
    wp1 = SQUARE_UM[:2] * 1e-6
    wp2 = np.array([[5.0, -100.0], [105.0, -100.0]]) * 1e-6
    r1 = start_rig(ros, t_end=T, waypoints=wp1, namespace="/rig1")
    r2 = start_rig(ros, t_end=T, waypoints=wp2, namespace="/rig2")
    run_until(ros, r1[0], T)
    run_until(ros, r2[0], T)
    for (sw, gen, ctl, odom), wp in ((r1, wp1), (r2, wp2)):
        assert_equals_offline(odom, wp, T, ros=ros)
        assert gen.core.late_frames == 0
    # the two runs differ (rig1 swims along +x, rig2 turns towards (5, -100)
    # um): neither steered the other's swimmer
    e1, e2 = odom_arrays(r1[3])[1][-25:].mean(axis=0), odom_arrays(r2[3])[1][-25:].mean(axis=0)
    assert np.hypot(*(e1 - e2)) > 10e-6                        # (exact: lockstep)
    probe = ros.node("graph")
    for rig in ("rig1", "rig2"):
        pubs = probe.get_publishers_info_by_topic(f"/{rig}/mml/field/samples")
        assert [(p.node_namespace, p.node_name) for p in pubs] == [(f"/{rig}", "field_generator")]
        subs = probe.get_subscriptions_info_by_topic(f"/{rig}/mml/head/odom")
        assert {p.node_namespace for p in subs} == {f"/{rig}"}
    assert not probe.get_publishers_info_by_topic("/mml/head/odom")
    # one clock owner: /rig2's swimmer sees /rig1's and stops its own
    sw1, sw2 = r1[0], r2[0]
    sw1._check_clock_owner()
    sw2._check_clock_owner()
    assert (sw1.owns_clock, sw2.owns_clock) == (True, False)
    assert sw2.clock_owner == "/rig1/swimmer"
    # publish_clock false: no /clock writer at all, so the graph shows the one owner
    assert sw2.set_parameters([Parameter("publish_clock", value=False)])[0].successful
    assert ros.spin_until(lambda: [(p.node_namespace, p.node_name) for p in
                                   probe.get_publishers_info_by_topic("/clock")] ==
                          [("/rig1", "swimmer")], 10)


# ----------------------------------------------------- what the rig announces
def test_announcements_and_what_the_controller_derives(ros):
    """The swimmer's design and the generator's waveform are latched (a
    reader that joins later gets them); the controller takes its pivot
    offset and averaging window from them, and a hand-set value that
    disagrees is used but reported."""
    ros.add(SwimmerNode(context=ros.context, parameter_overrides=params(
        {"preset": "two_link", "start_paused": True})))
    gen = ros.add(FieldGeneratorNode(context=ros.context, parameter_overrides=params(
        {"mode": "steer", "frequency_hz": 5.0})))
    ros.spin_for(0.5)
    late = ros.node("late")
    got = {}
    late.create_subscription(String, names.DESIGN, lambda m: got.__setitem__("d", m), qos.LATCHED)
    late.create_subscription(String, names.WAVEFORM, lambda m: got.__setitem__("w", m),
                             qos.LATCHED)
    assert ros.spin_until(lambda: len(got) == 2)
    d, w = json.loads(got["d"].data), json.loads(got["w"].data)
    assert d["pivot_offset_m"] == pivot_offset(preset("two_link"))
    assert d["n_segments"] == 3 and d["params"]["name"] == preset("two_link").name
    assert (w["mode"], w["frequency_hz"], w["period_s"]) == ("steer", 5.0, 0.2)
    ctl = ros.add(ControllerNode(context=ros.context))
    assert ros.spin_until(lambda: ctl.core.design is not None and ctl.core.waveform is not None)
    assert ctl.core.guidance.s.pivot_offset_m == d["pivot_offset_m"]
    assert ctl.core.guidance.s.average_s == pytest.approx(0.2)
    # the frequency changes: the window follows
    gen.set_parameters([Parameter("frequency_hz", value=10.0)])
    assert ros.spin_until(lambda: ctl.core.guidance.s.average_s == pytest.approx(0.1))
    # set by hand and wrong: used, and reported
    assert ctl.set_parameters([Parameter("pivot_offset_m", value=20e-6)])[0].successful
    assert ctl.core.guidance.s.pivot_offset_m == 20e-6
    assert "pivot_offset_m" in ctl.core.mismatch and ctl.core.level()[0] == 1   # WARN
    assert ctl.set_parameters([Parameter("pivot_offset_m", value=-1.0)])[0].successful
    assert ctl.core.guidance.s.pivot_offset_m == d["pivot_offset_m"] and not ctl.core.mismatch
    # a generator that does not steer: following a path is reported as WARN
    assert ctl.set_parameters([Parameter("waypoints", value=[1e-4, 0.0])])[0].successful
    assert ctl.core.level()[0] == 0
    gen.set_parameters([Parameter("mode", value="oscillating")])
    assert ros.spin_until(lambda: ctl.core.level()[0] == 1 and "not steer" in ctl.core.level()[1])


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_every_preset_reaches_the_square_with_derived_settings(name):
    """The closed loop, with the settings derived from the swimmer as the
    controller derives them (pivot offset, one period), reaches every
    waypoint of the 100 um square in order with each preset (offline loop:
    the same cores and law as the nodes in lockstep)."""
    r = simulate(ChainModel(preset(name)), SQUARE_UM * 1e-6, t_end=200.0)
    assert not r["skipped"]
    assert [i for i, _, _ in r["reached"]] == [0, 1, 2, 3]
    assert all(miss <= 5e-6 for _, _, miss in r["reached"])
    # and the head follows the path (issue 17's targets), measured from its path
    from mml_field_controller.tracking import measure
    tr = measure(r["t"], r["xy"], SQUARE_UM * 1e-6)
    assert tr.reached_in_order and tr.cross_track_rms_m <= 8e-6 and tr.cross_track_max_m <= 25e-6


# ----------------------------------------------------------------- waypoints
def _status(ros, node):
    got = []
    node.create_subscription(DiagnosticStatus, names.STATUS, got.append, qos.LATCHED)
    return got


def test_waypoints_frames_workspace_stop_and_latched_status(ros):
    ctl = ros.add(ControllerNode(context=ros.context))
    probe = ros.node("probe")
    pp = probe.create_publisher(Path, names.WAYPOINTS, DEFAULT)
    headings = []
    probe.create_subscription(Float64, names.HEADING, lambda m: headings.append(m.data),
                              qos.COMMAND)
    op = probe.create_publisher(Odometry, names.HEAD_ODOM, qos.STATE)
    assert ros.spin_until(lambda: pp.get_subscription_count() and op.get_subscription_count())

    def path(pts, frame="world"):
        m = Path()
        m.header.frame_id = frame
        for x, y in pts:
            ps = PoseStamped()
            ps.header.frame_id = frame
            ps.pose.position.x, ps.pose.position.y = x, y
            m.poses.append(ps)
        return m

    pp.publish(path([(1e-4, 0.0)], frame="map"))
    assert ros.spin_until(lambda: ctl.core.rejected_paths == 1)
    assert ctl.core.state == "idle" and "'map'" in ctl.core.last_rejection
    pp.publish(path([(1e-4, 0.0), (6e-3, 0.0)]))           # outside the 5 mm workspace
    assert ros.spin_until(lambda: ctl.core.rejected_paths == 2)
    assert "#1" in ctl.core.last_rejection and "radius" in ctl.core.last_rejection
    pp.publish(path([(1e-4, 0.0), (1e-4, 8e-6)]))          # 8 um apart: both "reached" at once
    assert ros.spin_until(lambda: ctl.core.rejected_paths == 3)
    assert "twice the arrival tolerance" in ctl.core.last_rejection
    pp.publish(path([(1e-4, 0.0), (1e-4, 1e-4)]))
    assert ros.spin_until(lambda: ctl.core.state == "following")
    for k in range(30):                    # 0.3 s of odometry: one averaging window
        op.publish(make_odometry([5e-6, 0.0], 0.0, [0, 0], 0.0, stamp=ns_to_time(k * 10**7)))
    assert ros.spin_until(lambda: len(headings) >= 30 and math.isfinite(headings[-1]))
    # a late reader gets the status at once, with the progress in it (once a
    # second it is sent again with the newest distance)
    late = ros.node("late")
    st = _status(ros, late)
    assert ros.spin_until(lambda: st and math.isfinite(float(
        {kv.key: kv.value for kv in st[-1].values}["distance_m"])), 3)
    v = {kv.key: kv.value for kv in st[-1].values}
    assert (v["state"], v["waypoint_index"], v["waypoints"]) == ("following", "0", "2")
    assert float(v["distance_m"]) == pytest.approx(95e-6, rel=1e-3)
    # an empty path stops: field off, idle
    headings.clear()
    pp.publish(Path())
    assert ros.spin_until(lambda: ctl.core.state == "idle" and headings and math.isnan(headings[-1]))
    assert ros.spin_until(lambda: {kv.key: kv.value for kv in st[-1].values}["state"] == "idle")
    # the parameter too: set, then emptied at run time (it used to kill the node)
    assert ctl.set_parameters([Parameter("waypoints", value=[1e-4, 0.0])])[0].successful
    assert ctl.core.state == "following"
    r = ctl.set_parameters([Parameter("waypoints", type_=Parameter.Type.DOUBLE_ARRAY,
                                      value=[])])[0]
    assert r.successful and ctl.core.state == "idle"
    assert not ctl.set_parameters([Parameter("waypoints", value=[1.0, 0.0])])[0].successful


def test_rig_navigator_drives_a_lockstep_rig(ros):
    """The scripting client: follow_waypoints, feedback, is_task_complete,
    result; a refused path raises with the controller's reason; cancel
    stops (in lockstep, the numbers are the offline loop's)."""
    wp = SQUARE_UM[:2] * 1e-6
    sw, gen, ctl, odom = start_rig(ros, t_end=200.0, waypoints=None)
    nav = RigNavigator(node=ros.node("nav"), spin=lambda dt: ros.spin_for(dt))
    nav.wait_until_ready()
    with pytest.raises(ValueError, match="radius"):
        nav.follow_waypoints([(0.1, 0.0)])
    nav.follow_waypoints([tuple(w) for w in wp])
    seen = []
    while not nav.is_task_complete():
        seen.append(nav.feedback())
    assert nav.result() == "succeeded"
    assert [i for i, _, _ in ctl.core.guidance.reached] == [0, 1]
    # the tracking figures, online, in the status and diagnostics
    v = ctl._values()
    assert v["law"] == "corner" and 0 < v["cross_track_rms_m"] <= 8e-6
    assert v["cross_track_max_m"] <= 25e-6
    assert "cross_track_rms_m" in nav.status
    assert {f["waypoint_index"] for f in seen} >= {0, 1}
    assert all(f["distance_m"] < 200e-6 for f in seen if math.isfinite(f["distance_m"]))
    nav.follow_waypoints([(5e-6, 100e-6)])
    assert nav.result() == "running"
    nav.cancel()
    assert nav.is_task_complete() and nav.result() == "canceled" and ctl.core.state == "idle"


# ------------------------------------------------------------------- services
def test_a_burst_of_500_service_calls_is_answered_in_full(ros):
    sw = ros.add(SwimmerNode(context=ros.context, parameter_overrides=params(
        {"start_paused": True})))
    n = ros.node("caller")
    step = n.create_client(Trigger, names.STEP)
    assert ros.spin_until(step.service_is_ready)
    futs = [step.call_async(Trigger.Request()) for _ in range(500)]
    assert ros.spin_until(lambda: all(f.done() for f in futs), 60)
    assert all(f.result().success for f in futs)
    assert ros.spin_until(lambda: sw.sim_ns == 500 * sw.cfg.step_ns, 60)   # every step counted
    assert call(ros, step, Trigger.Request()).success


# -------------------------------------------------------------------- markers
def test_markers_are_drawn_at_true_scale_where_the_poses_are(ros):
    ros.add(SwimmerNode(context=ros.context, parameter_overrides=params(
        {"initial_x_m": 20e-6, "initial_theta_rad": 0.3})))
    n = ros.node("viewer")
    marks, segs = [], []
    n.create_subscription(MarkerArray, names.MARKERS, marks.append, qos.VIEW)
    n.create_subscription(PoseArray, names.SEGMENTS, segs.append, qos.STATE)
    assert ros.spin_until(lambda: marks and segs, 10)
    body = marks[-1].markers[0]
    seg = min(segs, key=lambda s: abs((s.header.stamp.sec + s.header.stamp.nanosec * 1e-9) -
                                      (body.header.stamp.sec + body.header.stamp.nanosec * 1e-9)))
    assert body.header.frame_id == seg.header.frame_id == names.WORLD_FRAME
    pts = np.array([(p.x, p.y) for p in body.points])
    starts = np.array([(p.position.x, p.position.y) for p in seg.poses])
    assert pts.shape[0] == starts.shape[0] + 1
    assert np.allclose(pts[0], [20e-6, 0.0], atol=1e-12)            # the head's free end, in m
    span = float(np.hypot(*(pts[-1] - pts[0])))
    assert 50e-6 < span <= table1().total_length + 1e-12            # ~110 um: true scale
