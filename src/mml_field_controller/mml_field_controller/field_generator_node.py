"""``ros2 run mml_field_controller field_generator``: the coil system's waveform source.

Two clock modes (``clock_mode``, docs/interfaces.md):

* ``wall``: publishes mml/field (geometry_msgs/Vector3) at ``output_rate_hz``
  in ROS time (so it follows /clock with use_sim_time), from the core's
  waveforms through coil limits;
* ``lockstep``: answers each of the swimmer's frames (mml/frame) with the
  stamped samples up to ``lead_s`` ahead (mml/field/samples,
  trajectory_msgs/JointTrajectory: value and rate per sample), through the
  same coil limits (:class:`.coil.SampleEmitter`).  In steer mode a frame
  is served once the controller's stamped heading answering the frame's
  odometry is in, so the loop is deterministic.

In steer mode the mean axis comes from the controller (mml/heading/stamped,
or std_msgs/Float64 on mml/heading in wall mode; NaN / zero axis = off).
Safety runs on the wall clock whatever the mode: no heading for
``heading_timeout_s`` or a ROS clock that stopped for ``clock_timeout_s``
turns the field off.
"""

from __future__ import annotations

import collections
import json
import math
import time

from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Vector3, Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import JointState, MagneticField, TimeReference
from std_msgs.msg import Float64, String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from mml_msgs_py import names, qos
from mml_msgs_py.geometry import heading_of_axis
from mml_msgs_py.node_utils import (OK, WARN, Parameters, RateLimited, Spec, diagnostic,
                                    ns_to_time, run_node, steady_clock, time_to_ns)

from .coil import MODES, CoilLimits, FieldSource, SampleEmitter, SourceSettings
from .coilsys import PRESETS as COIL_PRESETS, CoilDriver, load_coilset


def _check_coil_model(v) -> str | None:
    if v == "ideal":
        return None
    try:
        load_coilset(v)
    except ValueError as exc:
        return str(exc)
    return None

SPECS = {
    "mode": Spec("oscillating", "off | constant | oscillating (eq. 11) | rotating (eqs. 13-14) "
                 "| turn (eqs. 13, 15) | steer (axis from the controller)", choices=MODES),
    "clock_mode": Spec("wall", "wall: mml/field at output_rate_hz of ROS time; lockstep: "
                       "stamped samples answering the swimmer's frames", read_only=True,
                       choices=("wall", "lockstep")),
    "b_par_t": Spec(0.01, "field along the mean axis: Bx of eq. 11, B_par of eq. 13 (T)", -1.0, 1.0),
    "b_perp_t": Spec(0.01, "oscillating transverse amplitude: By / B_perp (T)", -1.0, 1.0),
    "frequency_hz": Spec(8.0, "oscillation frequency (Hz); the phase stays continuous "
                         "when it changes", 0.01, 1000.0),
    "t_max_s": Spec(40.0, "slow period T_max of eqs. 14-15 (s)", 0.01, 1e6),
    "heading_rad": Spec(0.0, "mean axis of the constant / oscillating modes (rad)", -10.0, 10.0),
    "output_rate_hz": Spec(500.0, "wall mode: output rate in ROS time (Hz)", 1.0, 10000.0),
    "sample_rate_hz": Spec(100.0, "lockstep: sample rate in simulated time (Hz); the swimmer "
                           "interpolates cubic Hermite (100 Hz: drift within 2e-4 of the "
                           "continuous field at 8 Hz)", 1.0, 100000.0, read_only=True),
    "lead_s": Spec(0.16, "lockstep: samples are sent this far ahead of the swimmer's clock (s); "
                   "in steer mode, the loop's control latency", 1e-5, 100.0, read_only=True),
    "batch_s": Spec(0.04, "lockstep: one message per this much simulated time (s), a whole "
                    "number of sample periods; each batch end is a swimmer frame",
                    1e-5, 100.0, read_only=True),
    "ack_timeout_s": Spec(10.0, "lockstep steer: serve a frame without the controller's answer "
                          "after this long (wall s; WARN: no longer deterministic).  Longer "
                          "than a DDS repair of a message dropped under load (seconds)",
                          0.01, 3600.0),
    "b_max_t": Spec(0.05, "coil limit on |B| (T)", 0.0, 10.0),
    "slew_rate_t_per_s": Spec(100.0, "coil slew-rate limit on |dB/dt| (T/s)", 1e-6, 1e9),
    "heading_timeout_s": Spec(2.0, "steer mode: field off if no heading for this long (s, ROS "
                              "time and wall time)", 0.01, 3600.0),
    "stop_ramp_s": Spec(2.0, "steer mode: when the controller turns the field off (done, or "
                        "no feedback) it fades to zero over this long, so the swimmer rests at "
                        "its mean position; 0 = at once.  The generator's own timeouts always cut "
                        "it at once (s)", 0.0, 60.0, read_only=True),
    "coil_model": Spec("ideal", "ideal (the waveform is the field, clamped by b_max_t and the "
                       "slew rate) | helmholtz | emns8 | the path of a coil-set JSON file: the "
                       f"field the coils' actual currents make (presets {sorted(COIL_PRESETS)})",
                       read_only=True, check=_check_coil_model),
    "clock_timeout_s": Spec(1.0, "wall mode: field off when ROS time has not advanced for this "
                            "long (wall s), e.g. the swimmer owning /clock died", 0.01, 3600.0),
}


class FieldGeneratorNode(Node):
    def __init__(self, **kwargs):
        super().__init__("field_generator", **kwargs)
        self.params = Parameters(self, SPECS, self._on_change)
        self.warn = RateLimited(self.get_logger())
        v = self.params.values()
        self.lockstep = v["clock_mode"] == "lockstep"
        # lockstep: the source's time is simulated time from 0, as the samples'
        self.source = FieldSource(self._settings(v), 0.0 if self.lockstep else self._now(),
                                  stop_ramp_s=v["stop_ramp_s"])
        self.coil_model = v["coil_model"]
        self.coils = CoilLimits(v["b_max_t"], v["slew_rate_t_per_s"]) if self.coil_model == \
            "ideal" else CoilDriver(load_coilset(self.coil_model))
        self.emitter = None
        if self.lockstep:
            to_ns = lambda s: int(round(s * 1e9))   # noqa: E731
            self.emitter = SampleEmitter(self.source, self.coils,
                                         sample_period_ns=to_ns(1.0 / v["sample_rate_hz"]),
                                         lead_ns=to_ns(v["lead_s"]), batch_ns=to_ns(v["batch_s"]))
        self.last_t = None
        self.last_heading_t = None
        self.last_heading_wall = None
        self.heading_stale = False
        self.clock_stale = False
        self._clock_seen = (None, time.monotonic())    # (ROS time ns, wall when it last moved)
        self.published = 0
        self.rejected_headings = 0
        self.late_frames = 0
        self.frames = 0
        self._frames: collections.deque = collections.deque()
        self._served_ns = -1
        self.pub = self.create_publisher(Vector3, names.FIELD, qos.COMMAND)
        self.pub_samples = self.create_publisher(JointTrajectory, names.FIELD_SAMPLES, qos.LOCKSTEP)
        self.pub_diag = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, qos.DIAGNOSTICS)
        self.pub_waveform = self.create_publisher(String, names.WAVEFORM, qos.LATCHED)
        if self.coil_model != "ideal":
            # the field is made and felt at the swimmer's head
            self.create_subscription(Odometry, names.HEAD_ODOM, self._on_odom, qos.STATE)
            self.pub_setpoints = self.create_publisher(JointState, names.COIL_SETPOINTS, qos.STATE)
            self.pub_currents = self.create_publisher(JointState, names.COIL_CURRENTS, qos.STATE)
            self.pub_produced = self.create_publisher(MagneticField, names.FIELD_PRODUCED,
                                                      qos.STATE)
        self._announce()
        if not self.lockstep:   # lockstep steer follows the stamped heading only
            self.create_subscription(Float64, names.HEADING, self._on_heading, qos.COMMAND)
        self.create_subscription(Vector3Stamped, names.HEADING_STAMPED, self._on_heading_stamped,
                                 qos.LOCKSTEP_IN)
        self._steady = steady_clock()
        if self.lockstep:
            self.create_subscription(TimeReference, names.FRAME, self._on_frame, qos.LOCKSTEP_IN)
            self.timer = None
        else:
            self.timer = self.create_timer(1.0 / v["output_rate_hz"], self._tick)
        self.watch_timer = self.create_timer(0.05, self._watch, clock=self._steady)
        self.diag_timer = self.create_timer(1.0, self._diagnostics, clock=self._steady)

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _source_now(self) -> float:
        """The source's present: ROS time, or in lockstep the newest sample sent."""
        if self.lockstep:
            return max(self.emitter.sent_ns, 0) * 1e-9
        return self._now()

    @staticmethod
    def _settings(v) -> SourceSettings:
        return SourceSettings(v["mode"], v["b_par_t"], v["b_perp_t"], v["frequency_hz"],
                              v["t_max_s"], v["heading_rad"])

    def _announce(self) -> None:
        """The waveform's settings, latched on mml/field/waveform (JSON): the
        controller takes its averaging window, one period, from them."""
        v = self.params.values()
        self.pub_waveform.publish(String(data=json.dumps({
            "mode": v["mode"], "clock_mode": v["clock_mode"], "frequency_hz": v["frequency_hz"],
            "period_s": 1.0 / v["frequency_hz"], "b_par_t": v["b_par_t"],
            "b_perp_t": v["b_perp_t"], "t_max_s": v["t_max_s"], "heading_rad": v["heading_rad"],
            "b_max_t": v["b_max_t"], "slew_rate_t_per_s": v["slew_rate_t_per_s"],
            "lead_s": v["lead_s"]})))

    def _on_change(self, changed):
        v = self.params.values()
        self._announce()
        self.source.update(self._settings(v), self._source_now())
        self.coils.set(v["b_max_t"], v["slew_rate_t_per_s"])
        if "output_rate_hz" in changed and self.timer is not None:
            self.destroy_timer(self.timer)
            self.timer = self.create_timer(1.0 / v["output_rate_hz"], self._tick)

    # ------------------------------------------------------------- headings
    def _set_heading(self, th: float) -> None:
        self.source.set_heading(th, self._now())     # (an "off" fades: stop_ramp_s)
        self.last_heading_t = self._now()
        self.last_heading_wall = time.monotonic()
        self.heading_stale = False

    def _on_heading(self, msg: Float64):
        th = msg.data
        if math.isinf(th):
            self.rejected_headings += 1
            self.warn.warn("heading", f"heading {th} rejected (NaN means off; inf is invalid)")
            return
        self._set_heading(th)

    def _on_heading_stamped(self, msg: Vector3Stamped):
        x, y = msg.vector.x, msg.vector.y
        if not (math.isfinite(x) and math.isfinite(y)):
            self.rejected_headings += 1
            self.warn.warn("heading", "stamped heading with a non-finite axis rejected")
            return
        th = heading_of_axis(x, y)
        if self.lockstep:
            self.emitter.heading(time_to_ns(msg.header.stamp), th)
            self.last_heading_wall = time.monotonic()
            self._serve()
        else:
            self._set_heading(th)

    def _on_odom(self, msg: Odometry) -> None:
        """With a coil model: the head's position, where the field is made."""
        x, y = msg.pose.pose.position.x, msg.pose.pose.position.y
        if not (math.isfinite(x) and math.isfinite(y)):
            self.warn.warn("odom", "non-finite odometry ignored")
            return
        if self.lockstep:
            self.emitter.position(time_to_ns(msg.header.stamp), (x, y))
            self._serve()
        else:
            self.coils.set_point((x, y, 0.0))

    # ------------------------------------------------------------- lockstep
    def _on_frame(self, msg: TimeReference):
        t_ns = time_to_ns(msg.header.stamp)
        newest = self._frames[-1][0] if self._frames else self._served_ns
        if t_ns <= newest:
            return          # a frame repeated for a late reader: already had
        stamp = time_to_ns(msg.time_ref) if msg.source == "odometry" else -1
        self._frames.append((t_ns, stamp, time.monotonic()))
        self._serve()

    def _serve(self) -> None:
        """Answer the waiting frames in order, each once its heading is in."""
        timeout = self.params.value("ack_timeout_s")
        if self._frames and self.pub_samples.get_subscription_count() == 0:
            return          # the swimmer's (volatile) sample reader has not matched yet
        while self._frames:
            t_ns, stamp, wall = self._frames[0]
            if not self.emitter.ready(stamp):
                if time.monotonic() - wall < timeout:
                    return
                self.late_frames += 1
                self.warn.warn("ack", f"no heading answering the odometry at {stamp * 1e-9:.3f} s "
                               f"within {timeout} s: frame served with the last heading "
                               "(the run is no longer deterministic)")
            self._frames.popleft()
            self._served_ns = t_ns
            self.frames += 1
            for times, B, dB in self.emitter.on_frame(t_ns, stamp):
                self.pub_samples.publish(self._batch(times, B, dB))
                self.published += len(times)
                self._coil_state(int(times[-1]))

    def _coil_state(self, t_ns: int) -> None:
        """With a coil model: setpoints, currents and the field they make."""
        if self.coil_model == "ideal":
            return
        d = self.coils
        stamp = ns_to_time(t_ns)
        for pub, values in ((self.pub_setpoints, d.i_set), (self.pub_currents, d.i)):
            m = JointState(name=list(d.cs.names), effort=[float(v) for v in values])
            m.header.stamp = stamp
            m.header.frame_id = names.WORLD_FRAME
            pub.publish(m)
        f = MagneticField()
        f.header.stamp = stamp
        f.header.frame_id = names.WORLD_FRAME
        f.magnetic_field.x, f.magnetic_field.y, f.magnetic_field.z = (float(v) for v in d.B3)
        self.pub_produced.publish(f)

    @staticmethod
    def _batch(times, B, dB) -> JointTrajectory:
        msg = JointTrajectory(joint_names=list(names.FIELD_JOINTS))
        t0 = int(times[0])
        msg.header.stamp = ns_to_time(t0)
        msg.header.frame_id = names.WORLD_FRAME
        for tn, b, d in zip(times, B, dB):
            off = int(tn) - t0
            msg.points.append(JointTrajectoryPoint(
                positions=[float(b[0]), float(b[1]), 0.0],
                velocities=[float(d[0]), float(d[1]), 0.0],
                time_from_start=Duration(sec=off // 1_000_000_000, nanosec=off % 1_000_000_000)))
        return msg

    # ------------------------------------------------------------- wall mode
    def _tick(self):
        t = self._now()
        if self.clock_stale:
            return                         # the watchdog holds the field at zero
        if self.source.s.mode == "steer" and self.last_heading_t is not None and \
                t - self.last_heading_t > self.params.value("heading_timeout_s") and \
                not self.heading_stale:
            self._heading_lost()
        dt = 0.0 if self.last_t is None else max(0.0, t - self.last_t)
        self.last_t = t
        B = self.coils.apply(self.source(t), dt)
        self.pub.publish(Vector3(x=float(B[0]), y=float(B[1]), z=0.0))
        self.published += 1
        self._coil_state(self.get_clock().now().nanoseconds)

    def _heading_lost(self) -> None:
        self.heading_stale = True
        self.source.set_heading(math.nan)
        self.get_logger().warn("no heading from the controller: field off")

    def _watch(self) -> None:
        """Wall-clock safety: a silent controller or a stopped ROS clock turns
        the field off, however simulated time behaves."""
        wall = time.monotonic()
        if self.lockstep:
            self._serve()                  # frames whose answer timed out
            return
        if self.source.s.mode == "steer" and self.last_heading_wall is not None and \
                not self.heading_stale and \
                wall - self.last_heading_wall > self.params.value("heading_timeout_s"):
            self._heading_lost()
        now_ns = self.get_clock().now().nanoseconds
        seen, since = self._clock_seen
        if now_ns != seen:
            self._clock_seen = (now_ns, wall)
            if self.clock_stale:
                self.clock_stale = False
                self.get_logger().info("ROS time moves again: field output resumed")
        elif wall - since > self.params.value("clock_timeout_s"):
            if not self.clock_stale:
                self.clock_stale = True
                self.get_logger().warn("ROS time has stopped (is the swimmer, which owns /clock, "
                                       "gone?): field off")
            if isinstance(self.coils, CoilDriver):
                # the amplifiers drive the currents to zero (within V_max)
                B = self.coils.apply((0.0, 0.0), 0.05)
                self.pub.publish(Vector3(x=float(B[0]), y=float(B[1]), z=0.0))
            else:
                self.coils.B[:] = 0.0
                self.pub.publish(Vector3(x=0.0, y=0.0, z=0.0))

    def _diagnostics(self):
        lvl, msg = OK, f"mode {self.source.s.mode}"
        if self.clock_stale:
            lvl, msg = WARN, "ROS time stopped: field off"
        elif self.heading_stale:
            lvl, msg = WARN, "steer mode without heading: field off"
        elif self.late_frames:
            lvl, msg = WARN, f"{self.late_frames} lockstep frames served without the heading"
        elif isinstance(self.coils, CoilDriver) and self.coils.status()["derating"]:
            st = self.coils.status()
            lvl, msg = WARN, (f"coil at {st['max_temperature_c']:.1f} C (limit "
                              f"{self.coils.cs.t_max_c:g} C): currents derated to "
                              f"{st['current_limit_a']:.2f} A")
        elif self.coils.clamped or self.coils.slew_limited:
            lvl, msg = WARN, "coil limits acting"
        self.pub_diag.publish(diagnostic(
            "mml: field_generator", self.get_fully_qualified_name(), lvl, msg,
            {"mode": self.source.s.mode, "clock_mode": "lockstep" if self.lockstep else "wall",
             "published": self.published, "frames": self.frames,
             "late_frames": self.late_frames, "clamped": self.coils.clamped,
             "slew_limited": self.coils.slew_limited,
             "rejected_headings": self.rejected_headings,
             "heading_rad": self.source.heading, "coil_model": self.coil_model,
             **self._coil_values()}))

    def _coil_values(self) -> dict:
        if not isinstance(self.coils, CoilDriver):
            return {}
        st = self.coils.status()
        return {"coil_set": st["coil_set"], "max_temperature_c": st["max_temperature_c"],
                "temperatures_c": " ".join(f"{t:.2f}" for t in st["temperatures_c"]),
                "power_w": st["power_w"], "current_limit_a": st["current_limit_a"],
                "max_current_a": max(abs(i) for i in st["currents_a"]),
                "field_error_t": st["error_t"], "unreachable": st["unreachable"],
                "voltage_limited": st["voltage_limited"]}


def main(args=None):
    return run_node(FieldGeneratorNode, args, specs=SPECS, prog="field_generator",
                    about="The coil system's waveform source (mml/field, or mml/field/samples "
                          "in lockstep).")


if __name__ == "__main__":
    import sys
    sys.exit(main())
