"""numpy <-> message conversions (SI units; planar: z = 0, rotation about z, or in
space where a function says so)."""

from __future__ import annotations

import math
import struct

import numpy as np
from geometry_msgs.msg import Pose, PoseArray, Vector3
from nav_msgs.msg import Odometry

from . import names
from .geometry import quaternion_to_yaw, yaw_to_quaternion  # noqa: F401 (re-exported)


def vector3_to_np(msg: Vector3) -> np.ndarray:
    """(3,) array of a Vector3."""
    return np.array([msg.x, msg.y, msg.z], dtype=float)


def np_to_vector3(v) -> Vector3:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.size not in (2, 3):
        raise ValueError(f"vector: expected 2 or 3 components, got {a.size}")
    return Vector3(x=float(a[0]), y=float(a[1]), z=float(a[2]) if a.size == 3 else 0.0)


def make_pose(x: float, y: float, yaw: float) -> Pose:
    p = Pose()
    p.position.x, p.position.y, p.position.z = float(x), float(y), 0.0
    (p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w) = yaw_to_quaternion(yaw)
    return p


def poses_to_posearray(xy: np.ndarray, yaw: np.ndarray, stamp=None,
                       frame_id: str = names.WORLD_FRAME) -> PoseArray:
    """PoseArray from (N, 2) positions and (N,) angles."""
    xy = np.asarray(xy, dtype=float)
    yaw = np.asarray(yaw, dtype=float)
    if xy.ndim != 2 or xy.shape[1] != 2 or yaw.shape != (xy.shape[0],):
        raise ValueError(f"poses: expected (N, 2) and (N,), got {xy.shape} and {yaw.shape}")
    msg = PoseArray()
    msg.header.frame_id = frame_id
    if stamp is not None:
        msg.header.stamp = stamp
    msg.poses = [make_pose(x, y, a) for (x, y), a in zip(xy, yaw)]
    return msg


def posearray_cdr(xy: np.ndarray, yaw: np.ndarray, stamp_ns: int,
                  frame_id: str = names.WORLD_FRAME, quaternions=None) -> bytes:
    """The serialized (CDR, little endian) ``geometry_msgs/PoseArray`` of
    :func:`poses_to_posearray`, built in one numpy pass; a publisher sends
    bytes as they are.  Building the message object pose by pose costs the
    swimmer ~90 us per state, this ~10 us (it publishes one per state).
    In space: ``xy`` (N, 3) positions and ``quaternions`` (N, 4) (x, y, z, w)
    instead of the angles (``yaw`` is then not used)."""
    xy = np.asarray(xy, dtype=float)
    if quaternions is not None:
        q = np.asarray(quaternions, dtype=float)
        if xy.ndim != 2 or xy.shape[1] != 3 or q.shape != (xy.shape[0], 4):
            raise ValueError(f"poses: expected (N, 3) and (N, 4), got {xy.shape} and {q.shape}")
    else:
        yaw = np.asarray(yaw, dtype=float)
        if xy.ndim != 2 or xy.shape[1] != 2 or yaw.shape != (xy.shape[0],):
            raise ValueError(f"poses: expected (N, 2) and (N,), got {xy.shape} and {yaw.shape}")
    fid = frame_id.encode() + b"\0"
    body = bytearray(struct.pack("<iII", int(stamp_ns // 1_000_000_000),
                                 int(stamp_ns % 1_000_000_000), len(fid)) + fid)
    body += b"\0" * (-len(body) % 4)                 # the sequence length is 4-aligned
    body += struct.pack("<I", xy.shape[0])
    body += b"\0" * (-len(body) % 8)                 # float64 members are 8-aligned
    poses = np.zeros((xy.shape[0], 7))
    poses[:, :xy.shape[1]] = xy
    if quaternions is not None:
        poses[:, 3:] = q
    else:
        poses[:, 5] = np.sin(yaw / 2)
        poses[:, 6] = np.cos(yaw / 2)
    return b"\x00\x01\x00\x00" + bytes(body) + poses.astype("<f8").tobytes()


def posearray_to_np(msg: PoseArray) -> tuple[np.ndarray, np.ndarray]:
    """((N, 2) positions, (N,) yaw angles) of a PoseArray."""
    xy = np.array([[p.position.x, p.position.y] for p in msg.poses], dtype=float).reshape(-1, 2)
    yaw = np.array([quaternion_to_yaw(p.orientation.x, p.orientation.y, p.orientation.z,
                                      p.orientation.w) for p in msg.poses], dtype=float)
    return xy, yaw


def make_odometry(xy, yaw: float, v_world, yaw_rate: float, stamp=None,
                  frame_id: str = names.WORLD_FRAME,
                  child_frame_id: str = names.HEAD_FRAME) -> Odometry:
    """Odometry with the pose in ``frame_id`` and the twist in the child frame (REP 105)."""
    msg = Odometry()
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    if stamp is not None:
        msg.header.stamp = stamp
    msg.pose.pose = make_pose(xy[0], xy[1], yaw)
    c, s = math.cos(yaw), math.sin(yaw)
    vx, vy = float(v_world[0]), float(v_world[1])
    msg.twist.twist.linear.x = c * vx + s * vy      # world velocity rotated into the head frame
    msg.twist.twist.linear.y = -s * vx + c * vy
    msg.twist.twist.angular.z = float(yaw_rate)
    return msg


def _rotate(q, v, inverse: bool = False) -> np.ndarray:
    """v (3,) turned by the unit quaternion q (x, y, z, w), or back."""
    u, w = np.asarray(q[:3], dtype=float), float(q[3])
    if inverse:
        u = -u
    v = np.asarray(v, dtype=float)
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def axis_of_quaternion(q) -> np.ndarray:
    """The body x axis (3,) of a unit quaternion (x, y, z, w)."""
    return _rotate(q, [1.0, 0.0, 0.0])


def make_odometry_3d(position, q, v_world, w_world, stamp=None,
                     frame_id: str = names.WORLD_FRAME,
                     child_frame_id: str = names.HEAD_FRAME) -> Odometry:
    """Odometry in space: the pose (position (3,), unit quaternion q (x, y,
    z, w)) in ``frame_id``, the linear and angular velocity (world frame
    given) rotated into the child frame (REP 105)."""
    msg = Odometry()
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    if stamp is not None:
        msg.header.stamp = stamp
    p = msg.pose.pose
    p.position.x, p.position.y, p.position.z = (float(c) for c in position)
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = (float(c) for c in q)
    vb, wb = _rotate(q, v_world, inverse=True), _rotate(q, w_world, inverse=True)
    t = msg.twist.twist
    t.linear.x, t.linear.y, t.linear.z = (float(c) for c in vb)
    t.angular.x, t.angular.y, t.angular.z = (float(c) for c in wb)
    return msg


def odometry_3d_to_np(msg: Odometry) -> dict:
    """Position, orientation (x, y, z, w) and the world-frame velocities of
    an Odometry (the inverse of :func:`make_odometry_3d`)."""
    p = msg.pose.pose
    q = np.array([p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w])
    t = msg.twist.twist
    return {"position": np.array([p.position.x, p.position.y, p.position.z]), "q": q,
            "v_world": _rotate(q, [t.linear.x, t.linear.y, t.linear.z]),
            "w_world": _rotate(q, [t.angular.x, t.angular.y, t.angular.z])}


def odometry_to_np(msg: Odometry) -> dict:
    """Pose (world) and twist (rotated back to world) of an Odometry."""
    p = msg.pose.pose
    yaw = quaternion_to_yaw(p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w)
    c, s = math.cos(yaw), math.sin(yaw)
    vb = msg.twist.twist.linear
    return {"xy": np.array([p.position.x, p.position.y]), "yaw": yaw,
            "v_world": np.array([c * vb.x - s * vb.y, s * vb.x + c * vb.y]),
            "yaw_rate": msg.twist.twist.angular.z}
