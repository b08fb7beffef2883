"""mml_msgs_py: the interface contract in code."""

import math
import re
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import Vector3
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

from mml_msgs_py import names, qos
from mml_msgs_py.convert import (make_odometry, np_to_vector3, odometry_to_np, posearray_to_np,
                                 poses_to_posearray, quaternion_to_yaw, vector3_to_np,
                                 yaw_to_quaternion)
from mml_msgs_py.schema import SEPARATOR, dependencies, msg_text, schema_text


DOC = Path(__file__).resolve().parents[1] / "docs" / "interfaces.md"


def _doc_rows(heading: str) -> list[list[str]]:
    """The table rows (cells, backticks stripped) under a heading of docs/interfaces.md."""
    text = DOC.read_text()
    part = text[text.index(heading) + len(heading):]
    part = part[:part.find("\n#", 1)] if "\n#" in part[1:] else part
    rows = []
    for line in part.splitlines():
        if line.startswith("|") and not set(line) <= set("|-: "):
            rows.append([c.strip().strip("`") for c in line.strip("|").split("|")])
    return rows[1:]                       # without the header row


def test_names_follow_interfaces_md():
    """docs/interfaces.md (the project's interface reference) and the code
    name the same topics with the same types, and the same services."""
    topics = {r[0]: r[1] for r in _doc_rows("## Topics")}
    assert topics == names.TOPIC_TYPES
    services = {r[0] for r in _doc_rows("## Services")}
    assert services == {names.RESET, names.PAUSE, names.STEP}
    assert (names.WORLD_FRAME, names.HEAD_FRAME) == ("world", "head")


def test_the_parameter_tables_are_the_code_s():
    """docs/interfaces.md's parameter tables are what the nodes'
    configurations make (tools/interfaces_tables.py writes them): every
    parameter, its default, range, read-only flag and description."""
    import subprocess
    import sys
    tool = Path(__file__).resolve().parents[1] / "tools" / "interfaces_tables.py"
    r = subprocess.run([sys.executable, str(tool), "--check"], capture_output=True, text=True)
    assert r.returncode == 0, ("docs/interfaces.md's parameter tables differ from the code: "
                               "run python tools/interfaces_tables.py", r.stderr)


def test_every_status_key_is_documented(ros):
    """Each key of each node's status (what it really publishes) is named in
    docs/interfaces.md's row of that topic; every writer uses qos.BY_TOPIC."""
    from diagnostic_msgs.msg import DiagnosticStatus
    from lockstep_helpers import params
    from mml_field_controller.controller_node import ControllerNode
    from mml_field_controller.field_generator_node import FieldGeneratorNode
    from mml_msgs_py.status import read_status
    from mml_sim.swimmer_node import SwimmerNode
    ros.add(SwimmerNode(context=ros.context))
    ros.add(FieldGeneratorNode(context=ros.context, parameter_overrides=params(
        {"mode": "steer", "coil_model": "helmholtz"})))
    ros.add(ControllerNode(context=ros.context, parameter_overrides=params({"law": "mpc"})))
    got = {}
    n = ros.node("probe")
    for topic in (names.SWIMMER_STATUS, names.GENERATOR_STATUS, names.STATUS):
        n.create_subscription(DiagnosticStatus, topic,
                              lambda m, t=topic: got.__setitem__(t, read_status(m)), qos.LATCHED)
    assert ros.spin_until(lambda: len(got) == 3, 20)
    # every writer of ours offers its topic's profile of the one table
    checked = set()
    for topic, want in qos.BY_TOPIC.items():
        for info in n.get_publishers_info_by_topic(names.resolve(topic)):
            if info.node_name in ("swimmer", "field_generator", "controller"):
                got_qos = info.qos_profile
                assert (got_qos.reliability, got_qos.durability) == \
                    (want.reliability, want.durability), (topic, info.node_name)
                checked.add(topic)
    assert len(checked) >= 15, sorted(set(qos.BY_TOPIC) - checked)
    rows = {r[0]: r[-1] for r in _doc_rows("## Topics")}
    for topic, values in got.items():
        keys = set(values) - {"level", "message", "name"}
        named = set(re.findall(r"[a-z_]+", rows[topic]))
        missing = sorted(keys - named)
        assert not missing, (topic, missing)


def test_qos_choices():
    for t in (names.FIELD, names.HEADING, names.HEAD_ODOM, names.SEGMENTS, names.WAYPOINTS):
        assert qos.BY_TOPIC[t].reliability == ReliabilityPolicy.RELIABLE
    # announcements are latched; the readers' profiles match rclpy's default
    for t in (names.DESIGN, names.WAVEFORM, names.STATUS):
        assert qos.BY_TOPIC[t].durability == DurabilityPolicy.TRANSIENT_LOCAL
    for p in (qos.READER, qos.LOCKSTEP_IN, qos.FIELD_IN, qos.STATE):
        assert (p.reliability, p.durability) == (ReliabilityPolicy.RELIABLE,
                                                 DurabilityPolicy.VOLATILE)
    assert set(qos.BY_TOPIC) == set(names.TOPIC_TYPES)


def test_resolve():
    assert names.resolve(names.FIELD) == "/mml/field"
    assert names.resolve(names.FIELD, "/rig2") == "/rig2/mml/field"
    assert names.resolve(names.FIELD, "/lab/rig2/") == "/lab/rig2/mml/field"
    assert names.resolve(names.CLOCK, "/rig2") == "/clock"


def test_vector3_round_trip_and_errors():
    v = np_to_vector3([0.01, -0.02])
    assert (v.x, v.y, v.z) == (0.01, -0.02, 0.0)
    assert np.array_equal(vector3_to_np(Vector3(x=1.0, y=2.0, z=3.0)), [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="components"):
        np_to_vector3([1.0])


def test_posearray_round_trip():
    xy = np.array([[1e-6, 2e-6], [3e-6, -1e-6], [0.0, 0.0]])
    yaw = np.array([0.3, -2.9, math.pi / 2])
    back_xy, back_yaw = posearray_to_np(poses_to_posearray(xy, yaw))
    assert np.array_equal(back_xy, xy)
    assert np.allclose(back_yaw, yaw, rtol=0, atol=1e-12)
    with pytest.raises(ValueError):
        poses_to_posearray(xy, yaw[:2])


def test_odometry_twist_is_in_the_child_frame():
    yaw = math.pi / 2
    o = make_odometry([1e-6, 2e-6], yaw, [0.0, 3e-6], 0.5)
    assert (o.header.frame_id, o.child_frame_id) == ("world", "head")
    # moving along world +y while facing +y is forward motion in the head frame
    assert o.twist.twist.linear.x == pytest.approx(3e-6) and abs(o.twist.twist.linear.y) < 1e-20
    d = odometry_to_np(o)
    assert np.allclose(d["v_world"], [0.0, 3e-6], rtol=0, atol=1e-20) and d["yaw"] == pytest.approx(yaw)
    assert quaternion_to_yaw(*yaw_to_quaternion(-1.0)) == pytest.approx(-1.0)


def test_schema_text_is_rosbag2_jazzys():
    """The layout rosbag2 jazzy writes: the .msg file as on disk; then per
    dependency, depth first and each once, a newline, 80 '=', 'MSG: ' and
    the name as the field spells it, in sorted order per text."""
    text = schema_text("nav_msgs/msg/Odometry")
    top = msg_text("nav_msgs", "Odometry")
    assert text.startswith(top + "\n" + SEPARATOR + "\nMSG: geometry_msgs/PoseWithCovariance\n")
    deps = [l[5:] for l in text.splitlines() if l.startswith("MSG: ")]
    assert deps == ["geometry_msgs/PoseWithCovariance", "geometry_msgs/Pose",
                    "geometry_msgs/Point", "geometry_msgs/Quaternion",
                    "geometry_msgs/TwistWithCovariance", "geometry_msgs/Twist",
                    "geometry_msgs/Vector3", "std_msgs/Header", "builtin_interfaces/Time"]
    # each block is that type's own file, unchanged
    blocks = text.split("\n" + SEPARATOR + "\n")
    assert blocks[0] == top
    assert blocks[-1] == "MSG: builtin_interfaces/Time\n" + msg_text("builtin_interfaces", "Time")
    assert dependencies("geometry_msgs", "float64 x\nfloat64 y\nfloat64 z\n") == []
    # constants, arrays, bare names (same package), spelled names; sorted, once
    assert dependencies("std_msgs", "uint8 A=1\nHeader header\nstring[] names\n"
                        "builtin_interfaces/Time[<=3] t\nHeader other\n") == \
        ["builtin_interfaces/Time", "std_msgs/Header"]
    with pytest.raises(LookupError):
        schema_text("no_such_pkg/msg/Nope")


def test_posearray_cdr_is_the_message_serialized():
    """The swimmer's pre-serialized PoseArray decodes to the message that
    poses_to_posearray builds (rclpy's own deserializer)."""
    from geometry_msgs.msg import PoseArray
    from rclpy.serialization import deserialize_message

    from mml_msgs_py.convert import posearray_cdr
    from mml_msgs_py.codecs import ns_to_time
    rng = np.random.default_rng(3)
    for n in (1, 2, 11, 41):
        xy, yaw = rng.normal(0, 1e-4, (n, 2)), rng.uniform(-7, 7, n)
        for frame in ("world", "ab", "rig_frame"):
            got = deserialize_message(posearray_cdr(xy, yaw, 12_345_678_901, frame), PoseArray)
            ref = poses_to_posearray(xy, yaw, stamp=ns_to_time(12_345_678_901), frame_id=frame)
            assert got.header == ref.header
            a, b = posearray_to_np(got), posearray_to_np(ref)
            assert np.array_equal(a[0], b[0]) and np.allclose(a[1], b[1], rtol=0, atol=1e-15)
            for p, q in zip(got.poses, ref.poses):
                assert p.position == q.position
                assert abs(p.orientation.z - q.orientation.z) < 1e-15
                assert abs(p.orientation.w - q.orientation.w) < 1e-15


def test_a_node_runs_blas_on_one_thread_unless_asked(monkeypatch):
    """run_node's first step: BLAS on one thread (OpenBLAS's idle threads
    spin against the other nodes on a 2-core machine); MML_BLAS_THREADS=N
    asks for N, 0 keeps the library's own; a bad value is one thread."""
    from threadpoolctl import threadpool_info, threadpool_limits

    from mml_msgs_py.node_utils import one_blas_thread

    def blas_threads():
        return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]

    with threadpool_limits(limits=2, user_api="blas"):    # restored on leaving
        for value, want in (("", 1), ("2", 2), ("x", 1)):
            threadpool_limits(limits=2, user_api="blas")
            if value:
                monkeypatch.setenv("MML_BLAS_THREADS", value)
            else:
                monkeypatch.delenv("MML_BLAS_THREADS", raising=False)
            one_blas_thread()
            assert blas_threads() and all(n == want for n in blas_threads()), (value, blas_threads())
        monkeypatch.setenv("MML_BLAS_THREADS", "0")
        threadpool_limits(limits=2, user_api="blas")
        one_blas_thread()                     # the library's own: left alone
        assert all(n == 2 for n in blas_threads())
