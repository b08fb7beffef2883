"""``ros2 run mml_field_controller controller``: closed-loop waypoint follower.

Subscribes /mml/head/odom, takes waypoints from the ``waypoints`` parameter
(flat [x0, y0, x1, y1, ...] in metres) or /mml/waypoints (nav_msgs/Path),
and commands the field's mean axis on /mml/heading (std_msgs/Float64, rad)
and /mml/heading/stamped (geometry_msgs/Vector3Stamped: the unit axis,
stamped with the odometry it answers -- what the generator's lockstep waits
for).  NaN / a zero axis means "field off": sent when there is nothing to do
or feedback is stale (no odometry for feedback_timeout_s of ROS time or of
wall time: a frozen clock cannot keep the field on).
"""

from __future__ import annotations

import math

import numpy as np
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Vector3Stamped
from nav_msgs.msg import Odometry, Path
from rclpy.node import Node
from std_msgs.msg import Float64

from mml_msgs_py import names, qos
from mml_msgs_py.convert import odometry_to_np
from mml_msgs_py.geometry import axis_of_heading
from mml_msgs_py.node_utils import (OK, WARN, Parameters, RateLimited, Spec, diagnostic, run_node,
                                    steady_clock, time_to_ns)

from .guidance import Guidance, GuidanceSettings, check_waypoints


def _check_wp(v):
    if len(v) == 0:
        return None            # no waypoints: idle
    if len(v) % 2:
        return "needs an even number of values (x0, y0, x1, y1, ...)"
    try:
        check_waypoints(list(v))
    except ValueError as exc:
        return str(exc)
    return None


SPECS = {
    "waypoints": Spec([0.0], "flat list x0, y0, x1, y1, ... (m, world frame); "
                      "[0.0] placeholder = none", check=lambda v: None if list(v) == [0.0] else _check_wp(v)),
    "tolerance_m": Spec(5e-6, "arrival tolerance on the cycle-averaged head position (m)", 1e-9, 1e-2),
    "lookahead_m": Spec(20e-6, "line-of-sight look-ahead along the leg (m)", 1e-9, 1e-2),
    "turn_rate_rad_s": Spec(0.5, "limit on the commanded heading's turn rate (rad/s)", 1e-3, 100.0),
    "average_s": Spec(0.125, "window of the cycle average, one field period (s)", 1e-3, 100.0),
    "pivot_offset_m": Spec(39e-6, "head centre -> swimmer's centre of rotation along the body "
                           "(m); Table 1: 39e-6", 0.0, 1e-2),
    "waypoint_timeout_s": Spec(120.0, "skip a waypoint not reached in this time (s)", 0.1, 1e6),
    "feedback_timeout_s": Spec(1.0, "field off when no odometry for this long (s, ROS time "
                               "or wall time, whichever passes first)", 0.01, 3600.0),
    "rate_hz": Spec(20.0, "rate of the watchdog / diagnostics check (Hz)", 0.1, 1000.0),
}


class ControllerNode(Node):
    def __init__(self, **kwargs):
        super().__init__("controller", **kwargs)
        self.params = Parameters(self, SPECS, self._on_change)
        self.warn = RateLimited(self.get_logger())
        self.guidance = Guidance(self._settings())
        wp = list(self.params.value("waypoints"))
        if wp != [0.0]:
            self.guidance.set_waypoints(np.reshape(wp, (-1, 2)))
        self.last_odom_t = None
        self.last_odom_wall = None
        self._last_stamp = None
        self.stale = False
        self.rejected_paths = 0
        self.state = "idle" if len(self.guidance.waypoints) == 0 else "following"
        self.pub = self.create_publisher(Float64, names.HEADING, qos.COMMAND)
        self.pub_stamped = self.create_publisher(Vector3Stamped, names.HEADING_STAMPED,
                                                 qos.LOCKSTEP)
        self.pub_diag = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, qos.DIAGNOSTICS)
        self.create_subscription(Odometry, names.HEAD_ODOM, self._on_odom, qos.STATE)
        self.create_subscription(Path, names.WAYPOINTS, self._on_path, qos.CONFIG)
        self._steady = steady_clock()
        self.timer = self.create_timer(1.0 / self.params.value("rate_hz"), self._check,
                                       clock=self._steady)
        self.diag_timer = self.create_timer(1.0, self._diagnostics, clock=self._steady)

    def _settings(self) -> GuidanceSettings:
        v = self.params.values()
        return GuidanceSettings(v["tolerance_m"], v["lookahead_m"], v["turn_rate_rad_s"],
                                v["average_s"], v["waypoint_timeout_s"], v["pivot_offset_m"])

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_change(self, changed):
        self.guidance.s = self._settings()
        if "waypoints" in changed:
            wp = list(changed["waypoints"])
            if wp == [0.0]:
                self.guidance.waypoints = np.zeros((0, 2))
            else:
                self.guidance.set_waypoints(np.reshape(wp, (-1, 2)), self._now())
            self.state = "following" if len(self.guidance.waypoints) else "idle"

    def _on_path(self, msg: Path):
        pts = [(p.pose.position.x, p.pose.position.y) for p in msg.poses]
        try:
            check_waypoints(pts)
        except ValueError as exc:
            self.rejected_paths += 1
            self.warn.warn("path", f"rejected /mml/waypoints: {exc}")
            return
        self.guidance.set_waypoints(pts, self._now())
        self.state = "following"
        self.get_logger().info(f"new path of {len(pts)} waypoints")

    def _on_odom(self, msg: Odometry):
        o = odometry_to_np(msg)
        if not (np.all(np.isfinite(o["xy"])) and math.isfinite(o["yaw"])):
            self.warn.warn("odom", "non-finite odometry ignored")
            return
        stamp = time_to_ns(msg.header.stamp)
        self._last_stamp = msg.header.stamp
        self.last_odom_t = self._now()
        self.last_odom_wall = time.monotonic()
        if self.stale:
            self.stale = False
            self.get_logger().info("feedback back: resuming")
        h = self.guidance.update(stamp * 1e-9, o["xy"], o["yaw"])
        if h is None and self.state == "following" and self.guidance.done:
            self.state = "done"
            self.get_logger().info(f"all waypoints done: reached {len(self.guidance.reached)}, "
                                   f"skipped {len(self.guidance.skipped)}")
        self._command(math.nan if h is None else float(h), msg.header.stamp)

    def _command(self, heading: float, stamp) -> None:
        """The heading on both topics (NaN / zero axis = off)."""
        self.pub.publish(Float64(data=heading))
        m = Vector3Stamped()
        m.header.stamp = stamp
        m.header.frame_id = names.WORLD_FRAME
        m.vector.x, m.vector.y = axis_of_heading(heading)
        self.pub_stamped.publish(m)

    def _check(self):
        """On the steady clock: stale when either ROS time or wall time has
        gone feedback_timeout_s without odometry."""
        if self.last_odom_t is not None and not self.stale:
            limit = self.params.value("feedback_timeout_s")
            if self._now() - self.last_odom_t > limit or \
                    time.monotonic() - self.last_odom_wall > limit:
                self.stale = True
                self.get_logger().warn("no odometry: field off until feedback returns")
        if self.stale:
            # stamped with the last odometry: "off" answers nothing new, so a
            # lockstep generator never takes it for the answer to a later frame
            self._command(math.nan, self._last_stamp)

    def _diagnostics(self):
        g = self.guidance
        lvl, msg = OK, self.state
        if self.stale:
            lvl, msg = WARN, "stale feedback: field off"
        avg = g.averaged()
        self.pub_diag.publish(diagnostic(
            "mml: controller", self.get_fully_qualified_name(), lvl, msg,
            {"state": self.state, "waypoint_index": g.index, "waypoints": len(g.waypoints),
             "reached": len(g.reached), "skipped": len(g.skipped),
             "rejected_paths": self.rejected_paths,
             "x_avg_m": float(avg[0]) if avg is not None else math.nan,
             "y_avg_m": float(avg[1]) if avg is not None else math.nan}))


def main(args=None):
    run_node(ControllerNode, args)


if __name__ == "__main__":
    main()
