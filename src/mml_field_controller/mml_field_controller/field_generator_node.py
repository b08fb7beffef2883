"""``ros2 run mml_field_controller field_generator``: the coil system's waveform source.

Two clock modes (``clock_mode``, docs/interfaces.md):

* ``wall``: publishes mml/field (geometry_msgs/Vector3) at ``output_rate_hz``
  of wall time (a steady timer, whatever ``use_sim_time`` says), the
  waveform taken at ROS time, from the core's waveforms through coil limits;
* ``lockstep``: answers each of the swimmer's frames (mml/frame) with the
  stamped samples up to ``lead_s`` ahead (mml/field/samples,
  trajectory_msgs/JointTrajectory: value and rate per sample), through the
  same coil limits (:class:`.coil.SampleEmitter`).  In steer mode a frame
  is served once the controller's stamped heading answering the frame's
  odometry is in, so the loop is deterministic.

In steer mode the mean axis comes from the controller (mml/heading/stamped,
or std_msgs/Float64 on mml/heading in wall mode; NaN / zero axis = off).

Safety runs on wall time in both modes (docs/interfaces.md, *Safety*): the
swimmer's status heartbeat gone, the controller gone (steer mode: neither a
heading nor its status), ROS time stopped (``use_sim_time``), a lockstep
answer overdue, or the swimmer in the other clock mode -- each turns the
field off within its timeout: zero on mml/field (and one zero sample batch
in lockstep), the coil setpoints to zero and the currents driven down and
published, ERROR in /diagnostics and on mml/field/status; the field comes
back when the input does.
"""

from __future__ import annotations

import collections
import json
import math
import time

import numpy as np
from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Vector3, Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import JointState, MagneticField, TimeReference
from std_msgs.msg import Float64, String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from mml_msgs_py import names, qos
from mml_msgs_py.geometry import heading_of_axis
from mml_msgs_py.node_utils import (ERROR, OK, WARN, Parameters, PeerWatch, RateLimited, Spec,
                                    diagnostic, ns_to_time, run_node, steady_clock, time_to_ns)
from mml_msgs_py.status import STATUS_HZ, make_status, new_instance
from mml_msgs_py.watch import Watchdog

from .coil import MODES, CoilLimits, FieldSource, SampleEmitter, SourceSettings
from .coilsys import PRESETS as COIL_PRESETS, CoilDriver, load_coilset

# wall mode, with a coil model: setpoints, currents and the field they make
# go out at most this often (wall Hz); the field itself at output_rate_hz
COIL_STATE_HZ = 100.0
# the safety check's rate (wall Hz)
WATCH_HZ = 20.0
# wall mode: a stamped heading more than this far ahead of the swimmer's clock
# (its status; it comes 10 times a second) is refused (s of simulated time)
MAX_AHEAD_S = 60.0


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
    "clock_mode": Spec("wall", "wall: mml/field at output_rate_hz of wall time, the waveform "
                       "at ROS time; lockstep: stamped samples answering the swimmer's frames",
                       read_only=True, choices=("wall", "lockstep")),
    "b_par_t": Spec(0.01, "field along the mean axis: Bx of eq. 11, B_par of eq. 13 (T)", -1.0, 1.0),
    "b_perp_t": Spec(0.01, "oscillating transverse amplitude: By / B_perp (T)", -1.0, 1.0),
    "frequency_hz": Spec(8.0, "oscillation frequency (Hz); the phase stays continuous "
                         "when it changes", 0.01, 1000.0),
    "t_max_s": Spec(40.0, "slow period T_max of eqs. 14-15 (s)", 0.01, 1e6),
    "heading_rad": Spec(0.0, "mean axis of the constant / oscillating modes (rad)", -10.0, 10.0),
    "output_rate_hz": Spec(500.0, "wall mode: output rate (Hz of wall time)", 1.0, 10000.0),
    "sample_rate_hz": Spec(100.0, "lockstep: sample rate in simulated time (Hz); the swimmer "
                           "interpolates cubic Hermite (100 Hz: drift within 2e-4 of the "
                           "continuous field at 8 Hz)", 1.0, 100000.0, read_only=True),
    "lead_s": Spec(0.16, "lockstep: samples are sent this far ahead of the swimmer's clock (s); "
                   "in steer mode, the loop's control latency", 1e-5, 100.0, read_only=True),
    "batch_s": Spec(0.04, "lockstep: one message per this much simulated time (s), a whole "
                    "number of sample periods; each batch end is a swimmer frame",
                    1e-5, 100.0, read_only=True),
    "ack_timeout_s": Spec(10.0, "lockstep steer: a frame whose answer (the controller's stamped "
                          "heading) has not come this long, while the controller is alive, is "
                          "served with the field off (ERROR; never with a stale heading).  "
                          "Longer than a DDS repair of a message dropped under load (wall s)",
                          0.01, 3600.0),
    "b_max_t": Spec(0.05, "coil limit on |B| (T)", 0.0, 10.0),
    "slew_rate_t_per_s": Spec(100.0, "coil slew-rate limit on |dB/dt| (T/s)", 1e-6, 1e9),
    "heading_timeout_s": Spec(1.0, "steer mode: field off when neither a heading nor the "
                              "controller's status (its heartbeat) has come for this long "
                              "(wall s)", 0.01, 3600.0),
    "stop_ramp_s": Spec(2.0, "steer mode: when the controller turns the field off (done, or "
                        "no feedback) it fades to zero over this long, so the swimmer rests at "
                        "its mean position; 0 = at once.  The generator's own timeouts always cut "
                        "it at once (s)", 0.0, 60.0, read_only=True),
    "coil_model": Spec("ideal", "ideal (the waveform is the field, clamped by b_max_t and the "
                       "slew rate) | helmholtz | emns8 | the path of a coil-set JSON file: the "
                       f"field the coils' actual currents make (presets {sorted(COIL_PRESETS)})",
                       read_only=True, check=_check_coil_model),
    "clock_timeout_s": Spec(1.0, "field off when the swimmer's status (its heartbeat) has not "
                            "come for this long, or with use_sim_time ROS time has not "
                            "advanced while the swimmer is not paused (wall s)", 0.01, 3600.0),
}


class FieldGeneratorNode(Node):
    def __init__(self, **kwargs):
        super().__init__("field_generator", **kwargs)
        self.params = Parameters(self, SPECS, self._on_change)
        self.warn = RateLimited(self.get_logger())
        v = self.params.values()
        self.instance = new_instance()
        self.lockstep = v["clock_mode"] == "lockstep"
        self.sim_time = bool(self.get_parameter("use_sim_time").value)
        self.coil_model = v["coil_model"]
        self.coils = CoilLimits(v["b_max_t"], v["slew_rate_t_per_s"]) if self.coil_model == \
            "ideal" else CoilDriver(load_coilset(self.coil_model))
        self.driver = isinstance(self.coils, CoilDriver)
        self._new_source(v)
        self.published = 0
        self.rejected_headings = 0
        self.refused = collections.Counter()     # stamped headings refused, by reason
        self.late_frames = 0
        self.frames = 0
        self.zero_batches = 0
        self.restarts = 0
        self._frames: collections.deque = collections.deque()
        self._served_ns = -1
        # ---- safety: every input that can hold the field, on wall time
        self.faults: dict[str, str] = {}
        self.fault_trips = 0
        self.answer_late = ""
        self.swimmer = PeerWatch(self, names.SWIMMER_STATUS, v["clock_timeout_s"])
        self.controller = PeerWatch(self, names.STATUS, v["heading_timeout_s"],
                                    on_new_instance=self._controller_restarted)
        self.heading_dog = Watchdog(v["heading_timeout_s"])
        self._clock_seen = (None, time.monotonic())  # (ROS time ns, wall when it last moved)
        self.last_t = None
        self._coil_wall = 0.0                       # wall time of the last coil state out
        self._safe_wall = None                      # lockstep: the coils stepped on wall time
        self._safe_stamp_ns = 0
        self.pub = self.create_publisher(Vector3, names.FIELD, qos.COMMAND)
        self.pub_samples = self.create_publisher(JointTrajectory, names.FIELD_SAMPLES, qos.LOCKSTEP)
        self.pub_diag = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, qos.DIAGNOSTICS)
        self.pub_waveform = self.create_publisher(String, names.WAVEFORM, qos.LATCHED)
        self.pub_status = self.create_publisher(DiagnosticStatus, names.GENERATOR_STATUS,
                                                qos.STATUS)
        if self.driver:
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
        self.timer = None
        # with use_sim_time, nothing goes out before ROS time exists (the
        # first /clock): the waveform is taken at ROS time
        self._clock_heard = not self.sim_time
        if self.sim_time and not self.lockstep:
            from rosgraph_msgs.msg import Clock
            self.create_subscription(Clock, names.CLOCK, self._on_clock, qos.CLOCK)
        if self.lockstep:
            self.create_subscription(TimeReference, names.FRAME, self._on_frame, qos.LOCKSTEP_IN)
        else:
            self.timer = self.create_timer(1.0 / v["output_rate_hz"], self._tick,
                                           clock=self._steady)
        self.watch_timer = self.create_timer(1.0 / WATCH_HZ, self._watch, clock=self._steady)
        self.status_timer = self.create_timer(1.0 / STATUS_HZ, self._status, clock=self._steady)
        self.diag_timer = self.create_timer(1.0, self._diagnostics, clock=self._steady)

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _new_source(self, v) -> None:
        """The waveform source (and in lockstep its emitter) from scratch:
        lockstep time is simulated time from 0, as the samples'."""
        self.source = FieldSource(self._settings(v), 0.0 if self.lockstep else self._now(),
                                  stop_ramp_s=v["stop_ramp_s"])
        self.emitter = None
        if self.lockstep:
            to_ns = lambda s: int(round(s * 1e9))   # noqa: E731
            self.emitter = SampleEmitter(self.source, self.coils,
                                         sample_period_ns=to_ns(1.0 / v["sample_rate_hz"]),
                                         lead_ns=to_ns(v["lead_s"]), batch_ns=to_ns(v["batch_s"]))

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
        self.swimmer.dog.timeout = v["clock_timeout_s"]
        self.controller.dog.timeout = self.heading_dog.timeout = v["heading_timeout_s"]
        if "output_rate_hz" in changed and self.timer is not None:
            self.destroy_timer(self.timer)
            self.timer = self.create_timer(1.0 / v["output_rate_hz"], self._tick,
                                           clock=self._steady)

    @property
    def steer(self) -> bool:
        return self.source.s.mode == "steer"

    # ------------------------------------------------------------- headings
    def _heading_seen(self) -> None:
        self.heading_dog.feed(time.monotonic())

    def _refuse(self, reason: str, text: str) -> None:
        self.rejected_headings += 1
        self.refused[reason] += 1
        self.warn.warn("heading", f"heading refused ({text}); {self.rejected_headings} so far")

    def _on_heading(self, msg: Float64):
        th = msg.data
        if math.isinf(th):
            self._refuse("not_finite", f"{th}: NaN means off, inf is invalid")
            return
        self._heading_seen()
        # (kept during a fault too: the output is zero then, and this is the
        # heading when the fault clears; an "off" fades over stop_ramp_s)
        self.source.set_heading(th, self._now())

    def _on_heading_stamped(self, msg: Vector3Stamped):
        x, y = msg.vector.x, msg.vector.y
        if not (math.isfinite(x) and math.isfinite(y)):
            self._refuse("not_finite", "a non-finite axis")
            return
        th = heading_of_axis(x, y)
        stamp = time_to_ns(msg.header.stamp)
        if self.lockstep:
            em = self.emitter
            # an answer can only be to odometry the swimmer has published,
            # and the swimmer never runs past the samples sent
            if stamp > max(em.sent_ns, 0):     # (before any sample: the state at 0)
                self._refuse("future", f"stamped {stamp * 1e-9:.6f} s, after every sample "
                             f"sent ({em.sent_ns * 1e-9:.6f} s)")
                return
            if stamp < em.answered_ns:
                self._refuse("past", f"stamped {stamp * 1e-9:.6f} s, before the newest answer "
                             f"({em.answered_ns * 1e-9:.6f} s)")
                return
            self._heading_seen()
            if stamp == em.answered_ns:
                return                      # the controller's repeat for a late reader
            em.heading(stamp, th)
            if self.answer_late:
                self.answer_late = ""
                self.get_logger().info("the controller answers again")
            self._serve()
        else:
            # (the stamp is the odometry's: simulated time, which the
            # swimmer's status gives, or ROS time with use_sim_time)
            sim = self.swimmer.get("sim_time_s")
            bound = float(sim) + MAX_AHEAD_S if sim is not None else \
                (self._now() + MAX_AHEAD_S if self.sim_time else math.inf)
            if stamp * 1e-9 > bound:
                self._refuse("future", f"stamped {stamp * 1e-9:.3f} s, ahead of the swimmer's "
                             "clock")
                return
            self._heading_seen()
            self.source.set_heading(th, self._now())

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
        if t_ns == 0 and self._served_ns > 0:
            self._swimmer_restarted()
        newest = self._frames[-1][0] if self._frames else self._served_ns
        if t_ns <= newest:
            return          # a frame repeated for a late reader: already had
        if self.emitter.sent_ns >= 0 and t_ns > self.emitter.sent_ns:
            # a swimmer's clock stops where the samples end: no frame lies beyond
            self.refused["future_frame"] += 1
            self.warn.warn("frame", f"a frame stamped {t_ns * 1e-9:.6f} s, after every sample "
                           f"sent ({self.emitter.sent_ns * 1e-9:.6f} s): refused")
            return
        if self.emitter.sent_ns < 0 < t_ns:
            # a swimmer already under way (this generator restarted): its
            # clock is adopted, the samples continue from its frame
            self.emitter.sent_ns = t_ns
            self.get_logger().info(f"lockstep: joining a swimmer at {t_ns * 1e-9:.6f} s")
        stamp = time_to_ns(msg.time_ref) if msg.source == "odometry" else -1
        self._frames.append((t_ns, stamp, time.monotonic()))
        self._serve()

    def _controller_restarted(self, old, new) -> None:
        """A new controller cannot answer odometry it never saw: the frames
        waiting for answers are served with the field off (at once, not
        after ack_timeout_s), and it answers the next ones."""
        if self.lockstep and self._frames:
            self._frames = collections.deque((t, s, -math.inf) for t, s, _ in self._frames)
            self.get_logger().info("a new controller: the waiting frames go out with the "
                                   "field off")

    def _swimmer_restarted(self) -> None:
        """A new swimmer (its clock starts at 0 again): the lockstep output
        starts over with it (the coils keep their state)."""
        self.restarts += 1
        self._frames.clear()
        self._served_ns = -1
        self._new_source(self.params.values())
        self.get_logger().info("lockstep: a new swimmer (its clock restarted at 0): "
                               "the samples start over")

    def _serve(self) -> None:
        """Answer the waiting frames in order, each once its heading is in
        (never while a fault holds the field off)."""
        if self.faults or not self._frames:
            return
        if self.pub_samples.get_subscription_count() == 0:
            return          # the swimmer's (volatile) sample reader has not matched yet
        timeout = self.params.value("ack_timeout_s")
        while self._frames and not self.faults:
            t_ns, stamp, wall = self._frames[0]
            if not self.emitter.ready(stamp):
                if time.monotonic() - wall < timeout:
                    return
                # overdue: served with the field off, never with a stale heading
                self.late_frames += 1
                self.answer_late = (f"no answer to the odometry at {stamp * 1e-9:.3f} s within "
                                    f"{timeout:g} s: frame served with the field off")
                self.get_logger().error(self.answer_late)
                self.source.set_heading(math.nan)
                self.emitter.forget_headings()
                self._status()
            self._frames.popleft()
            self._served_ns = t_ns
            self.frames += 1
            for times, B, dB in self.emitter.on_frame(t_ns, stamp):
                self._send_batch(times, B, dB)
                self._coil_state(int(times[-1]))

    def _send_batch(self, times, B, dB) -> None:
        self.pub_samples.publish(self._batch(times, B, dB))
        self.published += len(times)

    def _coil_state(self, t_ns: int) -> None:
        """With a coil model: setpoints, currents and the field they make."""
        if not self.driver:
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
        self._coil_wall = time.monotonic()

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
    def _on_clock(self, msg) -> None:
        self._clock_heard = True

    def _tick(self):
        """A steady timer at output_rate_hz of wall time; the waveform at ROS
        time, and the coils run the ROS time since the last tick."""
        if not self._clock_heard:
            return
        t = self._now()
        dt = 0.0 if self.last_t is None else max(0.0, t - self.last_t)
        self.last_t = t
        want = np.zeros(2) if self.faults else self.source(t)
        B = self.coils.apply(want, dt)
        self.pub.publish(Vector3(x=float(B[0]), y=float(B[1]), z=0.0))
        self.published += 1
        if self.driver and time.monotonic() - self._coil_wall >= 1.0 / COIL_STATE_HZ:
            self._coil_state(self.get_clock().now().nanoseconds)

    # ---------------------------------------------------------------- safety
    def _check_faults(self) -> dict[str, str]:
        """What holds the field off now (empty: nothing)."""
        now = time.monotonic()
        f: dict[str, str] = {}
        sw = self.swimmer
        if sw.check(now):
            f["swimmer"] = (f"no status from the swimmer for {sw.dog.timeout:g} s (is it "
                            "gone?): field off")
        elif sw.get("state") == "exiting":
            f["swimmer"] = "the swimmer has stopped: field off"
        mine = "lockstep" if self.lockstep else "wall"
        mode = sw.get("clock_mode")
        if mode is not None and mode != mine and "swimmer" not in f:
            f["mismatch"] = (f"clock_mode mismatch: the swimmer is in {mode}, this generator "
                             f"in {mine}: field off")
        if not self.lockstep and self.sim_time and self._clock_heard:
            now_ns = self.get_clock().now().nanoseconds
            seen, since = self._clock_seen
            if now_ns != seen or sw.get("state") == "paused":
                self._clock_seen = (now_ns, now)
            elif now - since > self.params.value("clock_timeout_s"):
                f["clock"] = "ROS time has stopped (is the swimmer, which owns /clock, gone?)"
        if self.steer:
            h_over = self.heading_dog.check(now) if self.heading_dog.armed else None
            c_over = self.controller.check(now) if self.controller.seen else None
            known = [x for x in (h_over, c_over) if x is not None]
            if known and all(known):
                f["controller"] = (f"no heading and no status from the controller for "
                                   f"{self.heading_dog.timeout:g} s: field off")
        return f

    def _watch(self) -> None:
        """WATCH_HZ of wall time: the one safety rule."""
        new = self._check_faults()
        for key, why in new.items():
            if key not in self.faults:
                self.get_logger().error(why)
        if new and not self.faults:
            self._enter_fault()
        for key in set(self.faults) - set(new):
            self.get_logger().info(f"fault cleared: {self.faults[key]}")
        changed = set(new) != set(self.faults)
        self.faults = new
        if self.faults and self.lockstep:
            self._safe_step()
        elif not self.faults:
            self._safe_wall = None
            if self.lockstep:
                self._serve()                  # frames that waited, answers that timed out
        if changed:
            self._status()

    def _enter_fault(self) -> None:
        """The field off at once (no fade); in lockstep one zero batch to
        the swimmer and the coils stepped on wall time from here."""
        self.fault_trips += 1
        self.source.set_heading(math.nan)
        if self.lockstep:
            self.emitter.forget_headings()
            self._safe_wall = time.monotonic()
            self._safe_stamp_ns = max(self.emitter.sent_ns, 0)
            if self.pub_samples.get_subscription_count() > 0:
                times, B, dB = self.emitter.zero_batch()
                self._send_batch(times, B, dB)
                self.zero_batches += 1

    def _safe_step(self) -> None:
        """Lockstep, field off: the amplifiers drive the currents to zero on
        wall time (no samples are asked for), and say so."""
        now = time.monotonic()
        dt = now - (self._safe_wall or now)
        self._safe_wall = now
        self._safe_stamp_ns += int(dt * 1e9)
        self.coils.apply(np.zeros(2), dt)
        if self.driver:
            self._coil_state(self._safe_stamp_ns)

    def before_shutdown(self) -> None:
        """SIGINT / SIGTERM: the field to zero before the node goes (what
        the swimmer holds next is zero, not the last value), said on the
        status, each acknowledged by its readers (at most 0.5 s)."""
        from rclpy.duration import Duration
        self.faults["stopping"] = "the field generator is stopping: field off"
        self.source.set_heading(math.nan)
        if self.lockstep:
            if self.pub_samples.get_subscription_count() > 0:
                self._send_batch(*self.emitter.zero_batch())
        else:
            self.pub.publish(Vector3(x=0.0, y=0.0, z=0.0))
        if self.driver:
            self.coils.reset()
            self._coil_state(self.get_clock().now().nanoseconds if not self.lockstep
                             else max(self.emitter.sent_ns, 0))
        self._status()
        for pub in (self.pub, self.pub_samples, self.pub_status):
            try:
                pub.wait_for_all_acked(Duration(seconds=0.5))
            except Exception:  # noqa: BLE001 - going down anyway
                pass

    # ------------------------------------------------------------- reporting
    def _level(self) -> tuple[int, str, str]:
        if self.faults:
            return ERROR, "off", "; ".join(self.faults.values())
        if self.answer_late:
            return ERROR, "on", self.answer_late
        if self.steer and not math.isfinite(self.source.heading):
            return OK, "off", "steer mode: no heading (field off)"
        if self.swimmer.get("state") == "paused":
            return OK, "on", "the swimmer is paused"
        if self.lockstep and self._frames:
            return OK, "waiting", "lockstep: a frame waits for its answer"
        if self.driver and self.coils.status()["derating"]:
            st = self.coils.status()
            return WARN, "on", (f"coil at {st['max_temperature_c']:.1f} C (limit "
                                f"{self.coils.cs.t_max_c:g} C): currents derated to "
                                f"{st['current_limit_a']:.2f} A")
        if self.coils.clamped or self.coils.slew_limited:
            return WARN, "on", "coil limits acting"
        if self.rejected_headings:
            return WARN, "on", f"{self.rejected_headings} headings refused"
        return OK, "on", f"mode {self.source.s.mode}"

    def _status(self) -> None:
        """The heartbeat (mml/field/status, STATUS_HZ of wall time)."""
        lvl, state, msg = self._level()
        self.pub_status.publish(make_status(
            "mml: field_generator", self.get_fully_qualified_name(), lvl, msg,
            {"state": state, "instance": self.instance,
             "clock_mode": "lockstep" if self.lockstep else "wall", "mode": self.source.s.mode,
             "faults": ",".join(sorted(self.faults)), "heading_rad": self.source.heading,
             "sample_subscribers": self.pub_samples.get_subscription_count(),
             "field_subscribers": self.pub.get_subscription_count(),
             "frames_waiting": len(self._frames), "coil_model": self.coil_model,
             # (its watchdogs are armed: it has heard the swimmer, the controller)
             "swimmer_heard": self.swimmer.seen, "controller_heard": self.controller.seen,
             **({"max_current_a": float(np.abs(self.coils.i).max())} if self.driver else {})}))

    def _diagnostics(self):
        lvl, _, msg = self._level()
        self.pub_diag.publish(diagnostic(
            "mml: field_generator", self.get_fully_qualified_name(), lvl, msg,
            {"instance": self.instance, "mode": self.source.s.mode,
             "clock_mode": "lockstep" if self.lockstep else "wall",
             "faults": ",".join(sorted(self.faults)), "fault_trips": self.fault_trips,
             "published": self.published, "frames": self.frames,
             "late_frames": self.late_frames, "zero_batches": self.zero_batches,
             "swimmer_restarts": self.restarts, "clamped": self.coils.clamped,
             "slew_limited": self.coils.slew_limited,
             "rejected_headings": self.rejected_headings,
             **{f"refused_{k}": n for k, n in sorted(self.refused.items())},
             "heading_rad": self.source.heading, "coil_model": self.coil_model,
             **self._coil_values()}))

    def _coil_values(self) -> dict:
        if not self.driver:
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
