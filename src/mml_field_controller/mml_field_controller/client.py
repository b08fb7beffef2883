"""A small scripting client for the rig's controller, in the manner of
nav2_simple_commander's BasicNavigator (docs/interfaces.md, *Waypoints and
progress*).

    nav = RigNavigator(namespace="/rig2")
    nav.wait_until_ready()
    nav.follow_waypoints([(105e-6, 0.0), (105e-6, 100e-6)])
    while not nav.is_task_complete():
        print(nav.feedback())
    print(nav.result())

It speaks only the controller's public topics: it sends a ``nav_msgs/Path``
on ``mml/waypoints`` and reads the latched ``mml/controller/status``.  With
a node of its own (the default) it spins that node in its calls; given a
``node`` that something else spins (a test harness, the demo), it never
spins and the caller passes ``spin`` to let time pass.
"""

from __future__ import annotations

import math
import time
from typing import Callable

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path

from mml_msgs_py import names, qos


class RigNavigator:
    def __init__(self, node=None, namespace: str = "", *, context=None,
                 spin: Callable[[float], None] | None = None):
        import rclpy
        self._own = node is None
        if node is None:
            node = rclpy.create_node("mml_navigator", namespace=namespace or "", context=context)
            from rclpy.executors import SingleThreadedExecutor
            self._executor = SingleThreadedExecutor(context=context)
            self._executor.add_node(node)
            spin = spin or (lambda dt: self._executor.spin_once(timeout_sec=dt))
        elif spin is None:
            spin = lambda dt: time.sleep(dt)  # noqa: E731 - the owner spins the node
        self.node = node
        self._spin = spin
        self._status: dict | None = None
        self._mine = None              # the `paths` count that answers our newest request
        self._sent_paths = 0
        self._canceled = False
        self.pub = node.create_publisher(Path, names.WAYPOINTS, qos.COMMAND)
        self.sub = node.create_subscription(DiagnosticStatus, names.STATUS, self._on_status,
                                            qos.LATCHED)

    # ---------------------------------------------------------------- plumbing
    def _on_status(self, msg: DiagnosticStatus) -> None:
        self._status = {kv.key: kv.value for kv in msg.values}
        self._status["level"] = msg.level[0] if isinstance(msg.level, (bytes, bytearray)) \
            else int(msg.level)
        self._status["message"] = msg.message

    def _until(self, cond, timeout_s: float, what: str) -> None:
        t0 = time.monotonic()
        while not cond():
            if time.monotonic() - t0 > timeout_s:
                raise TimeoutError(f"RigNavigator: {what} within {timeout_s} s")
            self._spin(0.05)

    @property
    def status(self) -> dict | None:
        """The controller's newest status (strings, as published), or None."""
        return self._status

    def _paths(self) -> int:
        return int(self._status["paths"]) if self._status else -1

    # ---------------------------------------------------------------- the API
    def wait_until_ready(self, timeout_s: float = 30.0) -> None:
        """Until the controller's status is in and it listens for paths."""
        self._until(lambda: self._status is not None and self.pub.get_subscription_count() > 0,
                    timeout_s, f"no controller at {self.node.get_namespace()}")

    def follow_waypoints(self, points, frame_id: str = names.WORLD_FRAME,
                         timeout_s: float = 30.0) -> None:
        """Send the path ((x, y) in metres) and wait until the controller has
        taken it; ValueError with the controller's reason if it refused."""
        self.wait_until_ready(timeout_s)
        self._canceled = False
        self._send(points, frame_id, timeout_s)

    def cancel(self, timeout_s: float = 30.0) -> None:
        """Stop: an empty path (field off, state idle)."""
        self.wait_until_ready(timeout_s)
        self._canceled = True
        self._send([], names.WORLD_FRAME, timeout_s)

    def _send(self, points, frame_id, timeout_s) -> None:
        before = self._paths()
        rejected = int(self._status["rejected_paths"])
        msg = Path()
        msg.header.frame_id = frame_id
        for x, y in points:
            ps = PoseStamped()
            ps.header.frame_id = frame_id
            ps.pose.position.x, ps.pose.position.y = float(x), float(y)
            ps.pose.orientation.w = 1.0
            msg.poses.append(ps)
        self.pub.publish(msg)
        self._until(lambda: self._paths() > before or
                    int(self._status["rejected_paths"]) > rejected,
                    timeout_s, "the controller did not answer the path")
        if self._paths() <= before:
            raise ValueError(f"path refused: {self._status['last_rejection']}")
        self._mine = self._paths()

    def is_task_complete(self, spin_s: float = 0.05) -> bool:
        """Whether the newest path is done (or stopped); lets ``spin_s`` pass."""
        self._spin(spin_s)
        if self._mine is None or self._status is None:
            return True
        if self._paths() != self._mine:
            return True                # someone else sent a newer path
        return self._status["state"] in ("done", "idle")

    def feedback(self) -> dict:
        """Progress: state, waypoint_index, waypoints, reached, skipped,
        distance_m (cycle-averaged head to the current waypoint)."""
        s = self._status or {}
        def num(k, cast=float):
            try:
                return cast(s[k])
            except (KeyError, ValueError):
                return math.nan if cast is float else -1
        return {"state": s.get("state", "unknown"), "waypoint_index": num("waypoint_index", int),
                "waypoints": num("waypoints", int), "reached": num("reached", int),
                "skipped": num("skipped", int), "distance_m": num("distance_m")}

    def result(self) -> str:
        """succeeded (every waypoint reached), skipped (done, some skipped),
        canceled, superseded (a newer path came from elsewhere), running."""
        if self._canceled:
            return "canceled"
        if self._status is None or self._mine is None:
            return "unknown"
        if self._paths() != self._mine:
            return "superseded"
        if self._status["state"] != "done":
            return "running" if self._status["state"] == "following" else self._status["state"]
        return "skipped" if int(self._status["skipped"]) else "succeeded"

    def destroy(self) -> None:
        if self._own:
            self._executor.remove_node(self.node)
            self.node.destroy_node()
