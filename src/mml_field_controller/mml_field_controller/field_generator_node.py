"""``ros2 run mml_field_controller field_generator``: the coil system's waveform source.

Publishes /mml/field at ``output_rate_hz`` in ROS time (so it follows /clock
with use_sim_time), from the core's waveforms through coil limits.  In
``steer`` mode the mean axis comes from /mml/heading (NaN = field off).
"""

from __future__ import annotations

import math

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Vector3
from rclpy.node import Node
from std_msgs.msg import Float64

from mml_msgs_py import names, qos
from mml_msgs_py.node_utils import OK, WARN, Parameters, RateLimited, Spec, diagnostic, run_node

from .coil import MODES, CoilLimits, FieldSource, SourceSettings

SPECS = {
    "mode": Spec("oscillating", "off | constant | oscillating (eq. 11) | rotating (eqs. 13-14) "
                 "| turn (eqs. 13, 15) | steer (axis from /mml/heading)", choices=MODES),
    "b_par_t": Spec(0.01, "field along the mean axis: Bx of eq. 11, B_par of eq. 13 (T)", -1.0, 1.0),
    "b_perp_t": Spec(0.01, "oscillating transverse amplitude: By / B_perp (T)", -1.0, 1.0),
    "frequency_hz": Spec(8.0, "oscillation frequency (Hz); the phase stays continuous "
                         "when it changes", 0.01, 1000.0),
    "t_max_s": Spec(40.0, "slow period T_max of eqs. 14-15 (s)", 0.01, 1e6),
    "heading_rad": Spec(0.0, "mean axis of the constant / oscillating modes (rad)", -10.0, 10.0),
    "output_rate_hz": Spec(500.0, "output rate in ROS time (Hz)", 1.0, 10000.0),
    "b_max_t": Spec(0.05, "coil limit on |B| (T)", 0.0, 10.0),
    "slew_rate_t_per_s": Spec(100.0, "coil slew-rate limit on |dB/dt| (T/s)", 1e-6, 1e9),
    "heading_timeout_s": Spec(2.0, "steer mode: field off if no heading for this long (s, "
                              "ROS time)", 0.01, 3600.0),
}


class FieldGeneratorNode(Node):
    def __init__(self, **kwargs):
        super().__init__("field_generator", **kwargs)
        self.params = Parameters(self, SPECS, self._on_change)
        self.warn = RateLimited(self.get_logger())
        v = self.params.values()
        self.source = FieldSource(self._settings(v), self._now())
        self.coils = CoilLimits(v["b_max_t"], v["slew_rate_t_per_s"])
        self.last_t = None
        self.last_heading_t = None
        self.heading_stale = False
        self.published = 0
        self.rejected_headings = 0
        self.pub = self.create_publisher(Vector3, names.FIELD, qos.COMMAND)
        self.pub_diag = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, qos.DIAGNOSTICS)
        self.sub = self.create_subscription(Float64, names.HEADING, self._on_heading, qos.COMMAND)
        self.timer = self.create_timer(1.0 / v["output_rate_hz"], self._tick)
        self.diag_timer = self.create_timer(1.0, self._diagnostics)

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    @staticmethod
    def _settings(v) -> SourceSettings:
        return SourceSettings(v["mode"], v["b_par_t"], v["b_perp_t"], v["frequency_hz"],
                              v["t_max_s"], v["heading_rad"])

    def _on_change(self, changed):
        v = self.params.values()
        self.source.update(self._settings(v), self._now())
        self.coils.set(v["b_max_t"], v["slew_rate_t_per_s"])
        if "output_rate_hz" in changed:
            self.destroy_timer(self.timer)
            self.timer = self.create_timer(1.0 / v["output_rate_hz"], self._tick)

    def _on_heading(self, msg: Float64):
        th = msg.data
        if math.isinf(th):
            self.rejected_headings += 1
            self.warn.warn("heading", f"heading {th} rejected (NaN means off; inf is invalid)")
            return
        self.source.set_heading(th)
        self.last_heading_t = self._now()
        self.heading_stale = False

    def _tick(self):
        t = self._now()
        if self.source.s.mode == "steer" and self.last_heading_t is not None and \
                t - self.last_heading_t > self.params.value("heading_timeout_s") and \
                not self.heading_stale:
            self.heading_stale = True
            self.source.set_heading(math.nan)
            self.get_logger().warn("no heading from the controller: field off")
        dt = 0.0 if self.last_t is None else max(0.0, t - self.last_t)
        self.last_t = t
        B = self.coils.apply(self.source(t), dt)
        self.pub.publish(Vector3(x=float(B[0]), y=float(B[1]), z=0.0))
        self.published += 1

    def _diagnostics(self):
        lvl, msg = OK, f"mode {self.source.s.mode}"
        if self.heading_stale:
            lvl, msg = WARN, "steer mode without heading: field off"
        elif self.coils.clamped or self.coils.slew_limited:
            lvl, msg = WARN, "coil limits acting"
        self.pub_diag.publish(diagnostic(
            "mml: field_generator", self.get_fully_qualified_name(), lvl, msg,
            {"mode": self.source.s.mode, "published": self.published,
             "clamped": self.coils.clamped, "slew_limited": self.coils.slew_limited,
             "rejected_headings": self.rejected_headings,
             "heading_rad": self.source.heading}))


def main(args=None):
    run_node(FieldGeneratorNode, args)


if __name__ == "__main__":
    main()
