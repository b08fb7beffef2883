"""``ros2 run mml_field_controller controller``: closed-loop waypoint follower.

The adapter between ROS and :class:`.controller.ControllerCore` (what it
learns from the rig, the path, the law, the tracking figures, the stale
rule; no rclpy).  It subscribes mml/head/odom, takes waypoints from the
``waypoints`` parameter (flat [x0, y0, x1, y1, ...] in metres) or
mml/waypoints (nav_msgs/Path in ``world``; an empty one stops), and
commands the field's mean axis on mml/heading (std_msgs/Float64, rad) and
mml/heading/stamped (geometry_msgs/Vector3Stamped: the unit axis, stamped
with the odometry it answers -- what the generator's lockstep waits for).
NaN / a zero axis means "field off": sent when there is nothing to do or
feedback is stale.  Progress, and the heartbeat the generator watches, is
the latched mml/controller/status.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Vector3Stamped
from nav_msgs.msg import Odometry, Path
from rclpy.node import Node
from std_msgs.msg import Float64, String

from mml_msgs_py import names, qos
from mml_msgs_py.announcements import Design, Waveform
from mml_msgs_py.codecs import heading_msg, time_to_ns
from mml_msgs_py.convert import axis_of_quaternion, odometry_3d_to_np, odometry_to_np
from mml_msgs_py.node_utils import (NodeLog, Parameters, PeerWatch, StartupError,
                                    diagnostic, run_node, steady_clock)
from mml_msgs_py.status import STATUS_HZ, make_status, new_instance

from .config import CONTROLLER_SPECS as SPECS, ControllerConfig
from .controller import ControllerCore, flat_waypoints, path_problem
from .policy import load_law

# frames a Path may be given in ("" = world: there is no TF here)
ACCEPTED_FRAMES = (names.WORLD_FRAME, "")


def _context_checks(node, specs: dict) -> dict:
    """The checks that read the rest of the configuration: the waypoints
    against the workspace and tolerance, and a run-time workspace,
    tolerance or cap against the path being followed."""
    def waypoints(v):
        try:
            wp = flat_waypoints(v)
        except ValueError as exc:
            return str(exc)
        if not wp:
            return None
        k = node.current_config().dims
        if len(wp) % k:
            return ("needs an even number of values (x0, y0, x1, y1, ...)" if k == 2 else
                    "needs triples (x0, y0, z0, x1, ...) with dims 3")
        return path_problem(np.reshape(wp, (-1, k)), node.current_config())

    def against_path(name):
        def check(v):
            core = getattr(node, "core", None)
            if core is None or core.state != "following" or len(core.guidance.waypoints) == 0:
                return None
            why = path_problem(core.guidance.waypoints, replace(core.cfg, **{name: v}))
            return None if why is None else f"the path being followed would be refused: {why}"
        return check
    out = dict(specs)
    out["waypoints"] = replace(specs["waypoints"], check=waypoints)
    for name in ("workspace_radius_m", "tolerance_m", "max_waypoints"):
        out[name] = replace(specs[name], check=against_path(name))
    return out


class ControllerNode(Node):
    def __init__(self, **kwargs):
        super().__init__("controller", **kwargs)
        self.params = Parameters(self, _context_checks(self, SPECS), self._on_change)
        self.cfg = self.current_config()
        self.instance = new_instance()
        try:
            law = load_law(self.cfg.law) if self.cfg.law.startswith("python:") else None
        except ValueError as exc:
            raise StartupError(f"parameter law: {exc}") from None
        self.swimmer = PeerWatch(self, names.SWIMMER_STATUS, self.cfg.feedback_timeout_s)
        self.core = ControllerCore(self.cfg, NodeLog(self), self.swimmer, law)
        self._last_stamp = None
        self._last_answer = None       # the newest stamped heading, repeated for late readers
        self._heading_readers = 0
        self.pub = self.create_publisher(Float64, names.HEADING, qos.writer(names.HEADING))
        self.pub_stamped = self.create_publisher(Vector3Stamped, names.HEADING_STAMPED, qos.writer(names.HEADING_STAMPED))
        self.pub_diag = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, qos.writer(names.DIAGNOSTICS))
        self.pub_status = self.create_publisher(DiagnosticStatus, names.STATUS, qos.writer(names.STATUS))
        wp = flat_waypoints(self.cfg.waypoints)
        if wp:
            self.core.follow(np.reshape(wp, (-1, self.cfg.dims)), None, "parameter")
        self.create_subscription(Odometry, names.HEAD_ODOM, self._on_odom, qos.STATE)
        self.create_subscription(Path, names.WAYPOINTS, self._on_path, qos.READER)
        self.create_subscription(String, names.DESIGN, self._on_design, qos.LATCHED)
        self.create_subscription(String, names.WAVEFORM, self._on_waveform, qos.LATCHED)
        self._steady = steady_clock()
        self.create_timer(1.0 / self.cfg.rate_hz, self._check, clock=self._steady)
        self.create_timer(1.0, self._diagnostics, clock=self._steady)
        self.create_timer(1.0 / STATUS_HZ, self._status, clock=self._steady)
        self._status()

    def current_config(self) -> ControllerConfig:
        return ControllerConfig(**{n: self.get_parameter(n).value for n in SPECS})

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_change(self, changed):
        self.cfg = self.current_config()
        self.core.reconfigure(self.cfg)
        self.swimmer.dog.timeout = self.cfg.feedback_timeout_s
        if "waypoints" in changed:
            wp = flat_waypoints(changed["waypoints"])
            if wp:
                self.core.follow(np.reshape(wp, (-1, self.cfg.dims)), self._now(), "parameter")
                self._status()
            else:
                self._stop("empty waypoints parameter")

    def _on_design(self, msg: String) -> None:
        try:
            self.core.announced_design(Design.from_json(msg.data))
        except ValueError as exc:
            self.core.log.warn("design", f"swimmer design ignored: {exc}")

    def _on_waveform(self, msg: String) -> None:
        try:
            self.core.announced_waveform(Waveform.from_json(msg.data))
        except ValueError as exc:
            self.core.log.warn("waveform", f"field waveform ignored: {exc}")

    # ------------------------------------------------------------ waypoints
    def _stop(self, why: str) -> None:
        self.core.stop(why)
        self._command(math.nan, self._last_stamp)
        self._status()

    def _on_path(self, msg: Path):
        frames = {msg.header.frame_id} | {p.header.frame_id for p in msg.poses}
        bad = sorted(f for f in frames if f not in ACCEPTED_FRAMES)
        if bad:
            why = f"frame {bad[0]!r}: waypoints must be in {names.WORLD_FRAME!r} (there is no TF here)"
        elif not msg.poses:
            self._stop("empty path")
            return
        elif len(msg.poses) > self.cfg.max_waypoints:
            why = f"{len(msg.poses)} waypoints, more than max_waypoints ({self.cfg.max_waypoints})"
        else:
            pts = [(p.pose.position.x, p.pose.position.y, p.pose.position.z)[:self.cfg.dims]
                   for p in msg.poses]
            why = path_problem(pts, self.cfg)
            if why is None:
                self.core.follow(pts, self._now(), "topic")
                self._status()
                return
        self.core.refuse(why)
        self._status()

    # ------------------------------------------------------------ the loop
    def _on_odom(self, msg: Odometry):
        o = odometry_to_np(msg)
        if not (np.all(np.isfinite(o["xy"])) and math.isfinite(o["yaw"])):
            self.core.log.warn("odom", "non-finite odometry ignored")
            return
        head = axis = None
        if self.cfg.dims == 3:                 # in space: the height and the body's axis
            o3 = odometry_3d_to_np(msg)
            if not (np.all(np.isfinite(o3["position"])) and np.all(np.isfinite(o3["q"]))):
                self.core.log.warn("odom", "non-finite odometry ignored")
                return
            head, axis = o3["position"], axis_of_quaternion(o3["q"])
        c = self.core
        before = (c.guidance.index, c.state, c.law_error)
        taken, h = c.odometry(time_to_ns(msg.header.stamp), o["xy"], o["yaw"], self._now(),
                              head, axis)
        if not taken:
            return
        self._last_stamp = msg.header.stamp
        if (c.guidance.index, c.state, c.law_error) != before:
            self._status()
        self._command(h, msg.header.stamp)

    def _command(self, heading: float, stamp) -> None:
        """The heading on both topics (NaN / zero axis = off)."""
        self.pub.publish(Float64(data=heading))
        self._last_answer = heading_msg(heading, stamp,
                                        self.core.elevation if self.cfg.dims == 3 else 0.0)
        self.pub_stamped.publish(self._last_answer)

    def _check(self):
        """On the steady clock: the stale rule; the newest answer again for a
        heading reader that matched since (its reader is volatile)."""
        n = self.pub_stamped.get_subscription_count()
        if n > self._heading_readers and self._last_answer is not None:
            self.pub_stamped.publish(self._last_answer)
        self._heading_readers = n
        if self.core.check(self._now()):
            self._status()
        if self.core.stale:
            # stamped with the last odometry: "off" answers nothing new, so a
            # lockstep generator never takes it for the answer to a later frame
            self._command(math.nan, self._last_stamp)

    def before_shutdown(self) -> None:
        """SIGINT / SIGTERM: the field off (a NaN heading) before the node goes."""
        from rclpy.duration import Duration
        self.core.state = "idle"
        self._command(math.nan, self._last_stamp)
        self._status()
        for pub in (self.pub, self.pub_status):
            try:
                pub.wait_for_all_acked(Duration(seconds=0.5))
            except Exception:  # noqa: BLE001 - going down anyway
                pass

    # ------------------------------------------------------------ reporting
    def _values(self) -> dict:
        return {**self.core.values(), "instance": self.instance,
                "heading_subscribers": self.pub_stamped.get_subscription_count()}

    def _status(self) -> None:
        """The latched progress (mml/controller/status), and the heartbeat
        the generator watches: on every change and STATUS_HZ of wall time."""
        if not hasattr(self, "pub_status"):
            return
        lvl, msg = self.core.level()
        self.pub_status.publish(make_status("mml: controller", self.get_fully_qualified_name(),
                                            lvl, msg, self._values()))

    def _diagnostics(self):
        lvl, msg = self.core.level()
        self.pub_diag.publish(diagnostic("mml: controller", self.get_fully_qualified_name(),
                                         lvl, msg, self._values()))


def main(args=None):
    return run_node(ControllerNode, args, specs=SPECS, prog="controller",
                    about="Closed-loop waypoint follower: steers the field's mean axis.")


if __name__ == "__main__":
    import sys
    sys.exit(main())
