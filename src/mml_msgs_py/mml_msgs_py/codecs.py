"""The rig contract's messages, each written and read in one place: what the
nodes send each other (docs/interfaces.md), as plain numbers on one side
and ROS messages on the other.

* stamps: :func:`ns_to_time` / :func:`time_to_ns`;
* field samples (lockstep) on ``trajectory_msgs/JointTrajectory``:
  :func:`samples_msg` / :func:`samples_of`;
* frames on ``sensor_msgs/TimeReference``: :func:`frame_msg` / :func:`frame_of`;
* the stamped heading on ``geometry_msgs/Vector3Stamped``:
  :func:`heading_msg` / :func:`heading_of`;
* the swimmer's design and the generator's waveform (latched JSON on
  ``std_msgs/String``) are :mod:`.announcements`, which needs no ROS;
* the body for RViz: :func:`body_markers`.

The statuses are :mod:`.status`; odometry and poses :mod:`.convert`.
"""

from __future__ import annotations

import math

import numpy as np
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Point, Vector3Stamped
from sensor_msgs.msg import TimeReference
from std_msgs.msg import ColorRGBA
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from visualization_msgs.msg import Marker, MarkerArray

from . import names
from .clock import NS_PER_S
from .convert import make_pose
from .geometry import axis3_of_heading, heading3_of_axis


# ------------------------------------------------------------------ stamps
def ns_to_time(ns: int) -> Time:
    return Time(sec=int(ns // NS_PER_S), nanosec=int(ns % NS_PER_S))


def time_to_ns(t: Time) -> int:
    return int(t.sec) * NS_PER_S + int(t.nanosec)


# ------------------------------------------------------------------ samples
def samples_msg(times_ns, B, dB) -> JointTrajectory:
    """A batch of stamped field samples: ``joint_names`` (bx, by, bz), each
    point's time from the header's stamp, its field (T) and rate (T/s)."""
    msg = JointTrajectory(joint_names=list(names.FIELD_JOINTS))
    t0 = int(times_ns[0])
    msg.header.stamp = ns_to_time(t0)
    msg.header.frame_id = names.WORLD_FRAME
    for tn, b, d in zip(times_ns, B, dB):
        off = int(tn) - t0
        msg.points.append(JointTrajectoryPoint(
            positions=[float(b[0]), float(b[1]), float(b[2]) if len(b) > 2 else 0.0],
            velocities=[float(d[0]), float(d[1]), float(d[2]) if len(d) > 2 else 0.0],
            time_from_start=Duration(sec=off // NS_PER_S, nanosec=off % NS_PER_S)))
    return msg


def samples_of(msg: JointTrajectory):
    """(times ns (K,), positions (K, J), velocities (K, J) or None) of a
    sample batch, or ValueError saying what is wrong with it (the checks of
    the message's form; the values' meaning is the swimmer's)."""
    jn = list(msg.joint_names)
    if jn[:2] != list(names.FIELD_JOINTS[:2]):
        raise ValueError(f"joint_names must start with {list(names.FIELD_JOINTS[:2])}, got {jn}")
    if not msg.points:
        raise ValueError("no points")
    t0 = time_to_ns(msg.header.stamp)
    t = np.array([t0 + int(p.time_from_start.sec) * NS_PER_S + int(p.time_from_start.nanosec)
                  for p in msg.points], dtype=np.int64)
    has_v = [len(p.velocities) > 0 for p in msg.points]
    if any(has_v) and not all(has_v):
        raise ValueError("velocities must be given for every point or none")
    try:
        P = np.array([list(p.positions)[:len(jn)] for p in msg.points], dtype=float)
        V = np.array([list(p.velocities)[:len(jn)] for p in msg.points], dtype=float) \
            if all(has_v) else None
    except ValueError:
        raise ValueError("every point needs one position per joint") from None
    if P.shape != (len(t), len(jn)) or (V is not None and V.shape != P.shape):
        raise ValueError("every point needs one position (and velocity) per joint")
    return t, P, V


# ------------------------------------------------------------------ frames
def frame_msg(t_ns: int, odom_stamp_ns: int) -> TimeReference:
    """The swimmer's frame: its clock reached ``t_ns``; ``odom_stamp_ns`` the
    stamp of the newest odometry published by then (-1: none)."""
    msg = TimeReference(source="odometry" if odom_stamp_ns >= 0 else "none")
    msg.header.stamp = ns_to_time(t_ns)
    msg.header.frame_id = names.WORLD_FRAME
    msg.time_ref = ns_to_time(max(odom_stamp_ns, 0))
    return msg


def frame_of(msg: TimeReference) -> tuple[int, int]:
    """(t_ns, odom_stamp_ns) of a frame (-1: no odometry yet)."""
    stamp = time_to_ns(msg.time_ref) if msg.source == "odometry" else -1
    return time_to_ns(msg.header.stamp), stamp


# ------------------------------------------------------------------ headings
def heading_msg(theta: float, stamp=None, elevation: float = 0.0) -> Vector3Stamped:
    """The controller's heading as the unit axis (zero = off), stamped with
    the odometry it answers; in space tilted by ``elevation`` (rad) above
    the x-y plane."""
    m = Vector3Stamped()
    if stamp is not None:
        m.header.stamp = stamp
    m.header.frame_id = names.WORLD_FRAME
    m.vector.x, m.vector.y, m.vector.z = axis3_of_heading(theta, elevation)
    return m


def heading_of(msg: Vector3Stamped) -> tuple[int, float]:
    """(stamp_ns, heading rad; NaN = off), or ValueError for a non-finite axis."""
    return heading3_of(msg)[:2]


def heading3_of(msg: Vector3Stamped) -> tuple[int, float, float]:
    """(stamp_ns, heading rad (NaN = off), elevation rad: the axis' angle
    above the x-y plane), or ValueError for a non-finite axis.  A vertical
    axis has no heading: ValueError too."""
    x, y, z = msg.vector.x, msg.vector.y, msg.vector.z
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        raise ValueError("a non-finite axis")
    return (time_to_ns(msg.header.stamp), *heading3_of_axis(x, y, z))


# ------------------------------------------------------------------ markers
def body_markers(starts, angles, lengths, stamp, axes=None) -> MarkerArray:
    """The body at true scale in ``world``, where the poses and odometry
    are: a line strip through the segments (2 um wide) and a sphere of the
    head's length for the head.  In space: ``starts`` (N, 3) and each
    segment's unit ``axes`` (N, 3) instead of the angles."""
    angles = np.asarray(angles, dtype=float)
    starts = np.asarray(starts, dtype=float)
    if axes is None:
        axes = np.stack([np.cos(angles), np.sin(angles)], 1)
    starts = np.hstack([starts, np.zeros((len(starts), 3 - starts.shape[1]))])
    axes = np.asarray(axes, dtype=float)
    axes = np.hstack([axes, np.zeros((len(axes), 3 - axes.shape[1]))])
    ends = starts + np.asarray(lengths)[:, None] * axes
    body = Marker(ns="mml_body", id=0, type=Marker.LINE_STRIP, action=Marker.ADD)
    body.header.frame_id = names.WORLD_FRAME
    body.header.stamp = stamp
    body.pose = make_pose(0.0, 0.0, 0.0)
    body.scale.x = 2e-6                 # line width (m)
    body.color = ColorRGBA(r=0.2, g=0.5, b=1.0, a=1.0)
    pts = np.vstack([starts, ends[-1:]])
    body.points = [Point(x=float(px), y=float(py), z=float(pz)) for px, py, pz in pts]
    head = Marker(ns="mml_body", id=1, type=Marker.SPHERE, action=Marker.ADD)
    head.header = body.header
    c = (starts[0] + ends[0]) / 2
    head.pose = make_pose(c[0], c[1], float(angles[0]))
    head.pose.position.z = float(c[2])          # (a sphere: its orientation does not show)
    d = float(lengths[0])
    head.scale.x = head.scale.y = head.scale.z = d
    head.color = ColorRGBA(r=1.0, g=0.6, b=0.1, a=1.0)
    return MarkerArray(markers=[body, head])
