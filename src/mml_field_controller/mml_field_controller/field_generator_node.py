"""``ros2 run mml_field_controller field_generator``: the coil system's waveform source.

The adapter between ROS and :class:`.generator.GeneratorCore` (source,
coils, lockstep emitter, the safety rule; no rclpy).  Two clock modes
(``clock_mode``, docs/interfaces.md):

* ``wall``: mml/field (geometry_msgs/Vector3) at ``output_rate_hz`` of wall
  time (a steady timer, whatever ``use_sim_time`` says), the waveform
  taken at ROS time;
* ``lockstep``: each of the swimmer's frames (mml/frame) answered with the
  stamped samples up to ``lead_s`` ahead (mml/field/samples); in steer
  mode a frame is served once the controller's stamped heading answering
  the frame's odometry is in, so the loop is deterministic.

Safety (docs/interfaces.md, *Safety*): the swimmer's status heartbeat gone,
the controller gone (steer mode), ROS time stopped (``use_sim_time``), a
lockstep answer overdue, or the swimmer in the other clock mode turns the
field off within its timeout, says so, and comes back with the input.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Vector3, Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import JointState, MagneticField, TimeReference
from std_msgs.msg import Float64, String
from trajectory_msgs.msg import JointTrajectory

from mml_msgs_py import names, qos
from mml_msgs_py.announcements import Waveform
from mml_msgs_py.codecs import frame_of, heading3_of, ns_to_time, samples_msg, time_to_ns
from mml_msgs_py.node_utils import (NodeLog, Parameters, PeerWatch, diagnostic, run_node,
                                    steady_clock)
from mml_msgs_py.status import STATUS_HZ, make_status, new_instance

from .config import GENERATOR_SPECS as SPECS, GeneratorConfig
from .generator import GeneratorCore

WATCH_HZ = 20.0          # the safety check's rate (wall Hz)


class FieldGeneratorNode(Node):
    def __init__(self, **kwargs):
        super().__init__("field_generator", **kwargs)
        self.params = Parameters(self, SPECS, self._on_change)
        self.cfg = GeneratorConfig(**self.params.values())
        self.instance = new_instance()
        sim_time = bool(self.get_parameter("use_sim_time").value)
        swimmer = PeerWatch(self, names.SWIMMER_STATUS, self.cfg.clock_timeout_s)
        controller = PeerWatch(self, names.STATUS, self.cfg.heading_timeout_s)
        self.core = GeneratorCore(self.cfg, lambda: self.get_clock().now().nanoseconds,
                                  sim_time, NodeLog(self), swimmer, controller)
        controller.on_new_instance = self.core.controller_restarted
        self.pub = self.create_publisher(Vector3, names.FIELD, qos.writer(names.FIELD))
        self.pub_samples = self.create_publisher(JointTrajectory, names.FIELD_SAMPLES, qos.writer(names.FIELD_SAMPLES))
        self.pub_diag = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, qos.writer(names.DIAGNOSTICS))
        self.pub_waveform = self.create_publisher(String, names.WAVEFORM, qos.writer(names.WAVEFORM))
        self.pub_status = self.create_publisher(DiagnosticStatus, names.GENERATOR_STATUS, qos.writer(names.GENERATOR_STATUS))
        if self.core.driver:
            # the field is made and felt at the swimmer's head
            self.create_subscription(Odometry, names.HEAD_ODOM, self._on_odom, qos.STATE)
            self.pub_setpoints = self.create_publisher(JointState, names.COIL_SETPOINTS, qos.writer(names.COIL_SETPOINTS))
            self.pub_currents = self.create_publisher(JointState, names.COIL_CURRENTS, qos.writer(names.COIL_CURRENTS))
            self.pub_produced = self.create_publisher(MagneticField, names.FIELD_PRODUCED, qos.writer(names.FIELD_PRODUCED))
        self._announce()
        if not self.cfg.lockstep:   # lockstep steer follows the stamped heading only
            self.create_subscription(Float64, names.HEADING,
                                     lambda m: self.core.heading(m.data), qos.COMMAND)
        self.create_subscription(Vector3Stamped, names.HEADING_STAMPED, self._on_heading_stamped,
                                 qos.LOCKSTEP_IN)
        if sim_time and not self.cfg.lockstep:
            # nothing goes out before ROS time exists (the first /clock)
            from rosgraph_msgs.msg import Clock
            self.create_subscription(Clock, names.CLOCK, lambda m: self.core.clock(), qos.CLOCK)
        self._steady = steady_clock()
        self.timer = None
        if self.cfg.lockstep:
            self.create_subscription(TimeReference, names.FRAME, self._on_frame, qos.LOCKSTEP_IN)
        else:
            self.timer = self.create_timer(1.0 / self.cfg.output_rate_hz, self._tick,
                                           clock=self._steady)
        self.create_timer(1.0 / WATCH_HZ, self._watch, clock=self._steady)
        self.create_timer(1.0 / STATUS_HZ, self._status, clock=self._steady)
        self.create_timer(1.0, self._diagnostics, clock=self._steady)

    def _announce(self) -> None:
        """The waveform's settings, latched on mml/field/waveform (JSON): the
        controller takes its averaging window, one period, from them."""
        c = self.cfg
        self.pub_waveform.publish(String(data=Waveform(
            mode=c.mode, clock_mode=c.clock_mode, frequency_hz=c.frequency_hz,
            period_s=1.0 / c.frequency_hz, b_par_t=c.b_par_t, b_perp_t=c.b_perp_t,
            t_max_s=c.t_max_s, heading_rad=c.heading_rad, b_max_t=c.b_max_t,
            slew_rate_t_per_s=c.slew_rate_t_per_s, lead_s=c.lead_s).to_json()))

    def _on_change(self, changed):
        self.cfg = replace(self.cfg, **changed)
        self._announce()
        self.core.reconfigure(self.cfg)
        self.core.swimmer.dog.timeout = self.cfg.clock_timeout_s
        self.core.controller.dog.timeout = self.cfg.heading_timeout_s
        if "output_rate_hz" in changed and self.timer is not None:
            self.destroy_timer(self.timer)
            self.timer = self.create_timer(1.0 / self.cfg.output_rate_hz, self._tick,
                                           clock=self._steady)

    # -------------------------------------------------------------- inputs
    def _has_reader(self) -> bool:
        return self.pub_samples.get_subscription_count() > 0

    def _on_heading_stamped(self, msg: Vector3Stamped):
        try:
            stamp, th, el = heading3_of(msg)
        except ValueError as exc:
            self.core._refuse("not_finite", str(exc))
            return
        if self.core.stamped_heading(stamp, th, el):
            self._send(self.core.serve(self._has_reader()))

    def _on_odom(self, msg: Odometry) -> None:
        """With a coil model: the head's position, where the field is made."""
        x, y = msg.pose.pose.position.x, msg.pose.pose.position.y
        if not (math.isfinite(x) and math.isfinite(y)):
            self.core._say("warn", "odom", "non-finite odometry ignored")
            return
        self.core.odometry(time_to_ns(msg.header.stamp), x, y)
        if self.cfg.lockstep:
            self._send(self.core.serve(self._has_reader()))

    def _on_frame(self, msg: TimeReference):
        self.core.frame(*frame_of(msg))
        self._send(self.core.serve(self._has_reader()))

    def _tick(self):
        self._send(self.core.tick())

    def _watch(self) -> None:
        events, changed = self.core.watch(time.monotonic(), self.get_clock().now().nanoseconds,
                                          self._has_reader())
        self._send(events)
        if changed:
            self._status()

    # ------------------------------------------------------------- outputs
    def _send(self, events) -> None:
        for ev in events:
            if ev[0] == "field":
                B = ev[1]
                self.pub.publish(Vector3(x=float(B[0]), y=float(B[1]),
                                         z=float(B[2]) if len(B) > 2 else 0.0))
            elif ev[0] == "samples":
                self.pub_samples.publish(samples_msg(*ev[1:]))
            elif ev[0] == "coils":
                self._coil_state(ev[1])

    def _coil_state(self, t_ns: int) -> None:
        """With a coil model: setpoints, currents and the field they make."""
        d = self.core.coils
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

    def before_shutdown(self) -> None:
        """SIGINT / SIGTERM: the field to zero before the node goes (what
        the swimmer holds next is zero, not the last value), said on the
        status, each acknowledged by its readers (at most 0.5 s)."""
        from rclpy.duration import Duration
        self._send(self.core.stop(self._has_reader()))
        self._status()
        for pub in (self.pub, self.pub_samples, self.pub_status):
            try:
                pub.wait_for_all_acked(Duration(seconds=0.5))
            except Exception:  # noqa: BLE001 - going down anyway
                pass

    def _status(self) -> None:
        """The heartbeat (mml/field/status, STATUS_HZ of wall time)."""
        lvl, state, msg = self.core.level()
        self.pub_status.publish(make_status(
            "mml: field_generator", self.get_fully_qualified_name(), lvl, msg,
            {"state": state, "instance": self.instance, **self.core.status_values(),
             "sample_subscribers": self.pub_samples.get_subscription_count(),
             "field_subscribers": self.pub.get_subscription_count()}))

    def _diagnostics(self):
        lvl, _, msg = self.core.level()
        self.pub_diag.publish(diagnostic("mml: field_generator", self.get_fully_qualified_name(),
                                         lvl, msg, {"instance": self.instance,
                                                    **self.core.diag_values()}))


def main(args=None):
    return run_node(FieldGeneratorNode, args, specs=SPECS, prog="field_generator",
                    about="The coil system's waveform source (mml/field, or mml/field/samples "
                          "in lockstep).")


if __name__ == "__main__":
    import sys
    sys.exit(main())
