"""mml_msgs_py: the interface contract in code."""

import math

import numpy as np
import pytest
from geometry_msgs.msg import Vector3
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

from mml_msgs_py import names, qos
from mml_msgs_py.convert import (make_odometry, np_to_vector3, odometry_to_np, posearray_to_np,
                                 poses_to_posearray, quaternion_to_yaw, vector3_to_np,
                                 yaw_to_quaternion)
from mml_msgs_py.schema import SEPARATOR, dependencies, msg_text, schema_text


def test_names_follow_interfaces_md():
    assert names.TOPIC_TYPES == {
        "/mml/field": "geometry_msgs/msg/Vector3", "/mml/segments": "geometry_msgs/msg/PoseArray",
        "/mml/head/odom": "nav_msgs/msg/Odometry", "/mml/markers": "visualization_msgs/msg/MarkerArray",
        "/mml/heading": "std_msgs/msg/Float64", "/mml/waypoints": "nav_msgs/msg/Path",
        "/clock": "rosgraph_msgs/msg/Clock", "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray"}
    assert (names.RESET, names.PAUSE) == ("/mml/reset", "/mml/pause")
    assert (names.WORLD_FRAME, names.HEAD_FRAME) == ("world", "head")


def test_qos_choices():
    for t in (names.FIELD, names.HEADING, names.HEAD_ODOM, names.SEGMENTS):
        assert qos.BY_TOPIC[t].reliability == ReliabilityPolicy.RELIABLE
    assert qos.BY_TOPIC[names.WAYPOINTS].durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert set(qos.BY_TOPIC) == set(names.TOPIC_TYPES)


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


def test_schema_text_has_every_dependency_once():
    text = schema_text("nav_msgs/msg/Odometry")
    assert text.startswith(msg_text("nav_msgs", "Odometry").rstrip("\n"))
    deps = [l[5:] for l in text.splitlines() if l.startswith("MSG: ")]
    assert len(deps) == len(set(deps))
    for needed in ("std_msgs/msg/Header", "builtin_interfaces/msg/Time",
                   "geometry_msgs/msg/PoseWithCovariance", "geometry_msgs/msg/TwistWithCovariance",
                   "geometry_msgs/msg/Quaternion", "geometry_msgs/msg/Vector3"):
        assert needed in deps
    assert text.count(SEPARATOR + "\nMSG: ") == len(deps)
    assert dependencies("geometry_msgs", "float64 x\nfloat64 y\nfloat64 z\n") == []
    assert dependencies("std_msgs", "uint8 A=1\nHeader header\nstring[] names\n") == \
        [("std_msgs", "Header")]
    with pytest.raises(LookupError):
        schema_text("no_such_pkg/msg/Nope")
