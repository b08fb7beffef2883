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
from mml_msgs_py.status import as_bool, as_int, read_status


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
        self._canceled = False
        self.pub = node.create_publisher(Path, names.WAYPOINTS, qos.writer(names.WAYPOINTS))
        self.sub = node.create_subscription(DiagnosticStatus, names.STATUS, self._on_status,
                                            qos.LATCHED)
        # the other nodes' heartbeats, for wait_for_rig
        self._rig: dict = {}
        for role, topic in (("swimmer", names.SWIMMER_STATUS),
                            ("generator", names.GENERATOR_STATUS)):
            node.create_subscription(DiagnosticStatus, topic,
                                     lambda m, r=role: self._rig.__setitem__(r, read_status(m)),
                                     qos.LATCHED)

    # ---------------------------------------------------------------- plumbing
    def _on_status(self, msg: DiagnosticStatus) -> None:
        self._status = read_status(msg)
        self._rig["controller"] = self._status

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

    def rig_missing(self, controller: bool = True, odometry_readers: int | None = None) -> list:
        """What the rig still lacks before a run can start whole (empty:
        nothing): each node's status heard, and each writer of the loop
        matched to its reader -- in lockstep the swimmer's frames to the
        generator and the samples to the swimmer, in wall mode the field
        to the swimmer; the odometry to the controller (and to a coil
        model's generator), the controller's heading to the generator.
        ``odometry_readers``: how many readers the swimmer's odometry must
        have (default: the controller and a coil model's generator)."""
        sw, gen, ctl = (self._rig.get(k) for k in ("swimmer", "generator", "controller"))
        out = []
        if sw is None:
            out.append("the swimmer's status (mml/swimmer/status)")
        if gen is None:
            out.append("the field generator's status (mml/field/status)")
        if controller and ctl is None:
            out.append("the controller's status (mml/controller/status)")
        if out:
            return out
        lockstep = sw.get("clock_mode") == "lockstep"
        if gen.get("clock_mode") != sw.get("clock_mode"):
            out.append(f"the same clock_mode on swimmer ({sw.get('clock_mode')}) and generator "
                       f"({gen.get('clock_mode')})")
        if lockstep:
            if as_int(sw, "frame_subscribers", 0) < 1:
                out.append("the generator reading the swimmer's frames")
            if as_int(gen, "sample_subscribers", 0) < 1:
                out.append("the swimmer reading the generator's samples")
        elif as_int(gen, "field_subscribers", 0) < 1:
            out.append("the swimmer reading the generator's field")
        want = odometry_readers
        if want is None:
            want = int(controller) + int(gen.get("coil_model", "ideal") != "ideal")
        if as_int(sw, "odometry_subscribers", 0) < want:
            out.append(f"{want} readers of the swimmer's odometry "
                       f"({as_int(sw, 'odometry_subscribers', 0)} so far)")
        if controller and gen.get("mode") == "steer" and \
                as_int(ctl, "heading_subscribers", 0) < 1:
            out.append("the generator reading the controller's headings")
        # the generator's watchdogs armed: it has heard the nodes it guards against
        if not as_bool(gen, "swimmer_heard"):
            out.append("the generator hearing the swimmer's status")
        if controller and gen.get("mode") == "steer" and not as_bool(gen, "controller_heard"):
            out.append("the generator hearing the controller's status")
        return out

    def wait_for_rig(self, timeout_s: float = 60.0, controller: bool = True,
                     odometry_readers: int | None = None, resume: bool = False) -> None:
        """Until the rig is connected (:meth:`rig_missing` is empty); with
        ``resume``, then start the paused swimmer (``mml/pause`` false).  A
        lockstep run started so is the same on every run; one started after
        a fixed sleep may lose its first messages.  TimeoutError names what
        is still missing."""
        t0 = time.monotonic()
        while True:
            missing = self.rig_missing(controller, odometry_readers)
            if not missing:
                break
            if time.monotonic() - t0 > timeout_s:
                raise TimeoutError(f"the rig is not connected after {timeout_s:g} s: waiting "
                                   f"for {'; '.join(missing)}")
            self._spin(0.05)
        if resume:
            self.resume(max(1.0, timeout_s - (time.monotonic() - t0)))

    def resume(self, timeout_s: float = 30.0) -> None:
        """Resume the swimmer (``mml/pause`` false); RuntimeError if it refuses."""
        from std_srvs.srv import SetBool
        cli = self.node.create_client(SetBool, names.PAUSE)
        try:
            t0 = time.monotonic()
            while not cli.service_is_ready():
                if time.monotonic() - t0 > timeout_s:
                    raise TimeoutError("the swimmer's pause service did not appear")
                self._spin(0.05)
            fut = cli.call_async(SetBool.Request(data=False))
            while not fut.done():
                if time.monotonic() - t0 > timeout_s:
                    raise TimeoutError("the swimmer did not answer the resume")
                self._spin(0.05)
            if fut.result() is None or not fut.result().success:
                raise RuntimeError("the swimmer did not resume")
        finally:
            self.node.destroy_client(cli)

    # ---------------------------------------------------------------- the API
    def wait_until_ready(self, timeout_s: float = 30.0) -> None:
        """Until the controller's status is in and it listens for paths."""
        self._until(lambda: self._status is not None and self.pub.get_subscription_count() > 0,
                    timeout_s, f"no controller at {self.node.get_namespace()}")

    def follow_waypoints(self, points, frame_id: str = names.WORLD_FRAME,
                         timeout_s: float = 30.0) -> None:
        """Send the path ((x, y) or, in space, (x, y, z) in metres) and wait until the controller has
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
        for pt in points:
            ps = PoseStamped()
            ps.header.frame_id = frame_id
            ps.pose.position.x, ps.pose.position.y = float(pt[0]), float(pt[1])
            if len(pt) > 2:                      # in space (the controller's dims 3)
                ps.pose.position.z = float(pt[2])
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


def wait_main(argv=None) -> int:
    """mml-wait (ros2 run mml_field_controller wait): wait until the rig's
    nodes are up and connected to each other, then (with --resume) start
    the paused swimmer.  Exit 0 when connected, 1 on timeout (naming what
    is missing), 2 for a bad argument."""
    import argparse
    import sys

    import rclpy
    ap = argparse.ArgumentParser(prog="mml-wait", description=wait_main.__doc__.splitlines()[0])
    ap.add_argument("--namespace", default="", help="the rig's namespace (e.g. /rig2)")
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds (wall)")
    ap.add_argument("--no-controller", action="store_true",
                    help="the rig has no controller (open loop)")
    ap.add_argument("--odometry-readers", type=int, default=None,
                    help="readers the swimmer's odometry must have (default: the controller, "
                         "and the generator with a coil model)")
    ap.add_argument("--resume", action="store_true", help="then resume the paused swimmer")
    a = ap.parse_args(argv)
    if not (math.isfinite(a.timeout) and 0 < a.timeout <= 86400):
        print(f"mml-wait: --timeout must be in (0, 86400] s, got {a.timeout}", file=sys.stderr)
        return 2
    if a.namespace and not all(names.is_token(p) for p in a.namespace.strip("/").split("/")):
        print(f"mml-wait: --namespace {a.namespace!r} is not a ROS namespace", file=sys.stderr)
        return 2
    rclpy.init()
    nav = None
    try:
        nav = RigNavigator(namespace=a.namespace)
        nav.wait_for_rig(a.timeout, controller=not a.no_controller,
                         odometry_readers=a.odometry_readers, resume=a.resume)
        print("mml-wait: the rig is connected" + (" and running" if a.resume else ""))
        return 0
    except (TimeoutError, RuntimeError) as exc:
        print(f"mml-wait: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    finally:
        if nav is not None:
            nav.destroy()
        rclpy.try_shutdown()


if __name__ == "__main__":
    import sys
    sys.exit(wait_main())
