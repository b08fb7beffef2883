"""``ros2 run mml_sim swimmer``: the simulated swimmer in its coil workspace.

A thin adapter over the physics core.  Callbacks only store the latest
field command; a wall-clock timer advances the physics in simulated time on
an integer nanosecond clock, holding the latest command (zero-order hold:
a command takes effect at the next tick).  Inside a tick the integrator's
steps are error-controlled, so the physics never depends on the timer's
period; it restarts only at ticks, where the input may jump.
The node owns simulated time: it stamps everything with it and publishes
/clock.
"""

from __future__ import annotations

import math
import time

import numpy as np
import rclpy
from geometry_msgs.msg import Point, PoseArray, Vector3
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_msgs.msg import ColorRGBA
from std_srvs.srv import SetBool, Trigger
from visualization_msgs.msg import Marker, MarkerArray
from diagnostic_msgs.msg import DiagnosticArray

from mml_msgs_py import names, qos
from mml_msgs_py.convert import make_odometry, make_pose, poses_to_posearray
from mml_msgs_py.node_utils import (ERROR, OK, WARN, Parameters, RateLimited, Spec, diagnostic,
                                    drain, ns_to_time, run_node)

from .model import ChainModel, SolverError, Stepper, load_params, preset
from .model.params import PRESETS
from .model.tracking import Camera


def _check_params_file(v: str):
    if v == "":
        return None
    try:
        load_params(v)
    except ValueError as exc:
        return str(exc)
    return None


SPECS = {
    # structural (read-only after start)
    "preset": Spec("table1", "swimmer design: a preset of the paper", read_only=True,
                   choices=tuple(PRESETS)),
    "n_tail": Spec(10, "tail segments of a chain preset (same total length)", 1, 400,
                   read_only=True),
    "params_file": Spec("", "JSON swimmer file (SwimmerParams.to_dict); overrides preset",
                        read_only=True, check=_check_params_file),
    # run time
    "initial_x_m": Spec(0.0, "head free end x at start and after reset (m)", -1.0, 1.0),
    "initial_y_m": Spec(0.0, "head free end y at start and after reset (m)", -1.0, 1.0),
    "initial_theta_rad": Spec(0.0, "initial direction of the straight swimmer (rad)", -10.0, 10.0),
    "real_time_factor": Spec(1.0, "simulated seconds per wall second", 0.01, 1000.0),
    "max_advance_s": Spec(0.25, "most simulated time one timer tick may advance (s); "
                          "beyond it the node reports that it falls behind", 1e-3, 10.0),
    "tick_hz": Spec(500.0, "wall-clock rate of the simulation timer (Hz)", 10.0, 5000.0),
    "publish_rate_hz": Spec(100.0, "state output rate in simulated time (Hz)", 0.1, 2000.0),
    "marker_rate_hz": Spec(20.0, "marker output rate in simulated time (Hz)", 0.0, 200.0),
    "marker_scale": Spec(1000.0, "scale of the drawn body (the real one is ~100 um)", 1.0, 1e7),
    "b_max_t": Spec(0.05, "coil workspace field limit |B| (T); larger commands are clamped",
                    0.0, 10.0),
    "field_timeout_s": Spec(1.0, "watchdog: field set to zero after this long without a "
                            "command (wall s)", 0.01, 3600.0),
    "rtol": Spec(1e-5, "integrator tolerance (relative to body length / 1 rad)", 1e-12, 1e-2),
    "camera_rate_hz": Spec(0.0, "tracking camera frame rate (Hz, simulated); 0 = ground truth",
                           0.0, 1000.0),
    "camera_latency_s": Spec(0.0, "camera latency (s)", 0.0, 10.0),
    "camera_noise_m": Spec(0.0, "camera position noise, std dev per axis (m)", 0.0, 1e-3),
    "publish_clock": Spec(True, "publish /clock (this node owns simulated time)"),
    "start_paused": Spec(False, "start with the physics paused (resume: /mml/pause false), "
                         "e.g. until a recorder has subscribed", read_only=True),
}


class SwimmerNode(Node):
    """The swimmer: /mml/field in; /mml/segments, /mml/head/odom, /mml/markers,
    /clock, /diagnostics out; /mml/reset and /mml/pause services."""

    def __init__(self, **kwargs):
        super().__init__("swimmer", **kwargs)
        self.params = Parameters(self, SPECS, self._on_change)
        v = self.params.values()
        p = load_params(v["params_file"]) if v["params_file"] else \
            preset(v["preset"], **({"n_tail": v["n_tail"]} if v["preset"] != "two_link" else {}))
        self.model = ChainModel(p)
        self.warn = RateLimited(self.get_logger())
        self.stats = dict(commands=0, rejected_nonfinite=0, clamped=0, z_ignored=0,
                          watchdog_trips=0, solver_failures=0, resets=0)
        self._cfg(v)
        self.B = np.zeros(2)
        self.last_cmd_wall = None
        self.watchdog = False
        self.paused = bool(v["start_paused"])
        self.sim_ns = 0
        self.stepper = Stepper(self.model, self._initial_state(), 0.0, rtol=v["rtol"],
                               atol=v["rtol"] * 1e-3)
        self._next_pub_ns = 0
        self._next_marker_ns = 0
        self._camera = None
        self._setup_camera()
        self._sync_clock()
        self._rtf_window = [(time.monotonic(), 0)]
        self.rtf_achieved = 0.0
        self.last_error = ""

        self.sub = self.create_subscription(Vector3, names.FIELD, self._on_field, qos.FIELD_IN)
        self.pub_seg = self.create_publisher(PoseArray, names.SEGMENTS, qos.STATE)
        self.pub_odom = self.create_publisher(Odometry, names.HEAD_ODOM, qos.STATE)
        self.pub_mark = self.create_publisher(MarkerArray, names.MARKERS, qos.VIEW)
        self.pub_clock = self.create_publisher(Clock, names.CLOCK, qos.CLOCK)
        self.pub_diag = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, qos.DIAGNOSTICS)
        self.srv_reset = self.create_service(Trigger, names.RESET, self._on_reset)
        self.srv_pause = self.create_service(SetBool, names.PAUSE, self._on_pause)
        self.timer = self.create_timer(1.0 / v["tick_hz"], self._tick)
        self.diag_timer = self.create_timer(1.0, self._publish_diagnostics)
        self._publish_state(force=True)
        self.get_logger().info(
            f"swimmer {p.name}: {p.n_segments} segments, {p.total_length * 1e6:.1f} um, "
            f"real-time factor {self.rtf}")

    # ----------------------------------------------------------- settings
    def _cfg(self, v: dict) -> None:
        self.rtf = v["real_time_factor"]
        self.max_advance_ns = int(v["max_advance_s"] * 1e9)
        self.pub_period_ns = int(1e9 / v["publish_rate_hz"])
        self.marker_period_ns = int(1e9 / v["marker_rate_hz"]) if v["marker_rate_hz"] > 0 else 0
        self.marker_scale = v["marker_scale"]
        self.b_max = v["b_max_t"]
        self.timeout = v["field_timeout_s"]
        self.publish_clock = v["publish_clock"]

    def _on_change(self, changed: dict) -> None:
        v = self.params.values()
        old_rtf = getattr(self, "rtf", None)
        self._cfg(v)
        if "rtol" in changed:
            self.stepper.rtol, self.stepper.atol = v["rtol"], v["rtol"] * 1e-3
            self.stepper.reset(self.stepper.y, self.stepper.t)
        if any(k.startswith("camera_") for k in changed):
            self._setup_camera()
        if "tick_hz" in changed:
            self.timer.cancel()
            self.destroy_timer(self.timer)
            self.timer = self.create_timer(1.0 / v["tick_hz"], self._tick)
        if old_rtf is not None and old_rtf != self.rtf:
            self._sync_clock()

    def _setup_camera(self) -> None:
        v = self.params.values()
        if v["camera_rate_hz"] > 0:
            self._camera = Camera(v["camera_rate_hz"], v["camera_latency_s"], v["camera_noise_m"])
            self._camera.reset(self.sim_ns * 1e-9)
        else:
            self._camera = None

    def _initial_state(self) -> np.ndarray:
        v = self.params.values()
        return self.model.straight_state(v["initial_x_m"], v["initial_y_m"], v["initial_theta_rad"])

    def _sync_clock(self) -> None:
        """Anchor simulated time to the wall clock (after start, pause, rtf change)."""
        self._wall0 = time.monotonic()
        self._sim0_ns = self.sim_ns

    # ------------------------------------------------------------- inputs
    def _on_field(self, msg: Vector3) -> None:
        self.stats["commands"] += 1
        x, y, z = msg.x, msg.y, msg.z
        if not all(math.isfinite(c) for c in (x, y, z)):
            self.stats["rejected_nonfinite"] += 1
            self.warn.warn("nan", f"dropped a field command with a non-finite component ({x}, {y}, {z})")
            return
        if z != 0.0:
            self.stats["z_ignored"] += 1
            self.warn.warn("z", f"field z = {z} T ignored: the model is planar")
        B = np.array([x, y])
        mag = float(np.hypot(x, y))
        if mag > self.b_max:
            self.stats["clamped"] += 1
            self.warn.warn("clamp", f"|B| = {mag:.4g} T over the coil limit {self.b_max} T: clamped")
            B = B * (self.b_max / mag) if mag > 0 else B
        self.B = B
        self.last_cmd_wall = time.monotonic()
        if self.watchdog:
            self.watchdog = False
            self.get_logger().info("field commands resumed")

    def _on_reset(self, request, response):
        self.stepper.reset(self._initial_state(), self.stepper.t)
        if self._camera is not None:
            self._camera.reset(self.sim_ns * 1e-9)
        self.stats["resets"] += 1
        self._publish_state(force=True)
        response.success = True
        response.message = f"reset to the straight start at t = {self.sim_ns * 1e-9:.6f} s"
        return response

    def _on_pause(self, request, response):
        self.paused = bool(request.data)
        if not self.paused:
            self._sync_clock()
        response.success = True
        response.message = "paused" if self.paused else "running"
        return response

    # -------------------------------------------------------------- physics
    def _tick(self) -> None:
        drain(self.sub, self._on_field)     # every command since the last tick, in order
        now = time.monotonic()
        if self.last_cmd_wall is not None and not self.watchdog and \
                now - self.last_cmd_wall > self.timeout:
            self.watchdog = True
            self.stats["watchdog_trips"] += 1
            self.B = np.zeros(2)
            self.get_logger().warn(
                f"no field command for {self.timeout} s: coils to zero (safe state)")
        if self.paused:
            return
        target = self._sim0_ns + int(self.rtf * (now - self._wall0) * 1e9)
        if target - self.sim_ns > self.max_advance_ns:
            target = self.sim_ns + self.max_advance_ns
            self._wall0, self._sim0_ns = now, target
        # The field is constant until the next command: integrate straight to
        # each output instant (the integrator restarts only here, where the
        # input may have jumped; its steps inside are error-controlled).
        while self.sim_ns < target:
            nxt = min(target, self._next_output_ns())
            try:
                self.stepper.advance_to(nxt * 1e-9, self.B)
            except (SolverError, ValueError, np.linalg.LinAlgError) as exc:
                self.stats["solver_failures"] += 1
                self.last_error = str(exc)
                self.get_logger().error(f"solver failure ({exc}); swimmer reset, physics paused")
                self.sim_ns = nxt
                self.stepper.reset(self._initial_state(), self.sim_ns * 1e-9)
                self.paused = True
                break
            self.sim_ns = nxt
            self._publish_state()
        if self.publish_clock:
            self.pub_clock.publish(Clock(clock=ns_to_time(self.sim_ns)))
        self._rtf_window.append((now, self.sim_ns))
        while len(self._rtf_window) > 2 and now - self._rtf_window[0][0] > 2.0:
            self._rtf_window.pop(0)

    # -------------------------------------------------------------- outputs
    def _next_output_ns(self) -> int:
        nxt = self._next_pub_ns
        if self._camera is not None:
            nxt = min(nxt, int(self._camera.next_event() * 1e9) + 1)
        if self.marker_period_ns:
            nxt = min(nxt, self._next_marker_ns)
        return max(nxt, self.sim_ns + 1)

    def _publish_state(self, force: bool = False) -> None:
        ns = self.sim_ns
        y = self.stepper.y
        if self._camera is not None:
            t = ns * 1e-9
            if self._camera.expose_due(t):
                self._camera.expose(t, self.model.head_center(y), float(y[2]))
            for m in self._camera.deliver(t):
                self.pub_odom.publish(make_odometry(m.xy, m.yaw, m.v, m.yaw_rate,
                                                    stamp=ns_to_time(int(round(m.t * 1e9)))))
        pub_due = force or ns >= self._next_pub_ns
        mark_due = bool(self.marker_period_ns) and (force or ns >= self._next_marker_ns)
        if not (pub_due or mark_due):
            return
        stamp = ns_to_time(ns)
        starts = self.model.segment_starts(y)
        angles = self.model.segment_angles(y)
        if pub_due:
            self._next_pub_ns = ns + self.pub_period_ns
            self.pub_seg.publish(poses_to_posearray(starts, angles, stamp=stamp))
            if self._camera is None:
                v = self.stepper.velocity
                th, w = float(y[2]), float(v[2])
                l2 = self.model.params.lengths[0] / 2
                vc = v[:2] + l2 * w * np.array([-math.sin(th), math.cos(th)])
                self.pub_odom.publish(make_odometry(self.model.head_center(y), th, vc, w,
                                                    stamp=stamp))
        if mark_due:
            self._next_marker_ns = ns + self.marker_period_ns
            self.pub_mark.publish(self._markers(starts, angles, stamp))

    def _markers(self, starts, angles, stamp) -> MarkerArray:
        s = self.marker_scale
        ends = starts + self.model.params.lengths[:, None] * np.stack([np.cos(angles),
                                                                        np.sin(angles)], 1)
        body = Marker(ns="mml_body", id=0, type=Marker.LINE_STRIP, action=Marker.ADD)
        body.header.frame_id = names.WORLD_FRAME
        body.header.stamp = stamp
        body.pose = make_pose(0.0, 0.0, 0.0)
        body.scale.x = 1e-6 * s
        body.color = ColorRGBA(r=0.2, g=0.5, b=1.0, a=1.0)
        pts = np.vstack([starts, ends[-1:]]) * s
        body.points = [Point(x=float(px), y=float(py), z=0.0) for px, py in pts]
        head = Marker(ns="mml_body", id=1, type=Marker.SPHERE, action=Marker.ADD)
        head.header = body.header
        c = (starts[0] + ends[0]) / 2 * s
        head.pose = make_pose(c[0], c[1], float(angles[0]))
        d = self.model.params.lengths[0] * s
        head.scale.x = head.scale.y = head.scale.z = d
        head.color = ColorRGBA(r=1.0, g=0.6, b=0.1, a=1.0)
        return MarkerArray(markers=[body, head])

    def _publish_diagnostics(self) -> None:
        (w0, s0), (w1, s1) = self._rtf_window[0], self._rtf_window[-1]
        self.rtf_achieved = (s1 - s0) * 1e-9 / (w1 - w0) if w1 > w0 else 0.0
        level, msg = OK, "running"
        if self.paused:
            level, msg = (ERROR, f"paused after solver failure: {self.last_error}") \
                if self.last_error else (OK, "paused")
        elif self.watchdog:
            level, msg = WARN, "no field commands: coils at zero (watchdog)"
        elif self.rtf_achieved < 0.9 * self.rtf and w1 - w0 > 1.0:
            level, msg = WARN, f"falling behind: real-time factor {self.rtf_achieved:.3g} of {self.rtf}"
            self.warn.warn("behind", msg)
        values = {"sim_time_s": self.sim_ns * 1e-9, "real_time_factor_target": self.rtf,
                  "real_time_factor_achieved": self.rtf_achieved, "paused": self.paused,
                  "watchdog_active": self.watchdog, "field_x_t": float(self.B[0]),
                  "field_y_t": float(self.B[1]), "solver_steps": self.stepper.nsteps,
                  **self.stats}
        self.pub_diag.publish(diagnostic("mml: swimmer", self.get_fully_qualified_name(), level,
                                         msg, values, stamp=ns_to_time(self.sim_ns)))


def main(args=None):
    run_node(SwimmerNode, args)


if __name__ == "__main__":
    main()
