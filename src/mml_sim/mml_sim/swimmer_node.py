"""``ros2 run mml_sim swimmer``: the simulated swimmer in its coil workspace.

The adapter between ROS and :class:`mml_sim.rig.swimmer.SwimmerRig` (the
clock, inputs, swimmers and state, no rclpy): it declares the parameters
of :class:`mml_sim.rig.config.SwimmerConfig`, hands the rig the field
commands (with the instant the middleware received them) and the sample
batches, and publishes what the rig gives back -- segment poses, head
odometry, markers, frames, /clock, the status and /diagnostics.  Two clock
modes (``clock_mode``, docs/interfaces.md): ``wall`` (simulated time
follows the wall clock at ``real_time_factor``) and ``lockstep`` (it
advances only as far as the stamped samples reach; each batch's end is a
frame on ``mml/frame`` that asks the generator for more).

Timers run on the steady clock, each tick works at most 20 ms, and
``use_sim_time`` is refused: this node is the clock.
"""

from __future__ import annotations

import time
from dataclasses import replace

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseArray, Vector3
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import TimeReference
from std_msgs.msg import String
from std_srvs.srv import SetBool, Trigger
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from mml_msgs_py import names, qos
from mml_msgs_py.codecs import body_markers, frame_msg, ns_to_time, samples_of
from mml_msgs_py.convert import make_odometry, make_odometry_3d, posearray_cdr
from mml_msgs_py.node_utils import (NodeLog, Parameters, PeerWatch, diagnostic, drain,
                                    run_node, steady_clock)
from mml_msgs_py.status import STATUS_HZ, make_status, new_instance, read_status
from mml_msgs_py.watch import SequenceGaps

from . import rig
from .rig.config import SPECS, SwimmerConfig
from .rig.swimmer import SwimmerRig

# lockstep: /clock at most once per this much simulated time (20 Hz)
CLOCK_MIN_NS = 50_000_000


class SwimmerNode(Node):
    """The swimmer: mml/field and mml/field/samples in; mml/segments,
    mml/head/odom, mml/markers, mml/frame, /clock, the status and
    /diagnostics out; mml/reset, mml/pause and mml/step services."""

    def __init__(self, **kwargs):
        super().__init__("swimmer", **kwargs)
        self._refuse_sim_time()
        self.params = Parameters(self, SPECS, self._on_change)
        self.cfg = SwimmerConfig(**self.params.values())
        self.log = NodeLog(self)
        notes: list = []
        self.rig = SwimmerRig(self.cfg, self.log, notes)
        for n in notes:
            self.get_logger().info(n)
        self.instance = new_instance()
        self._gaps = {"field": SequenceGaps(), "samples": SequenceGaps()}
        self._clock_ns, self._clock_wall = -1, 0.0
        self._frame_msg, self._frame_readers = None, 0
        # (a callback that takes two arguments gets the message info too, so a
        # command acts at its receive instant whether the tick's drain or the
        # executor took it)
        self.sub = self.create_subscription(Vector3, names.FIELD,
                                            lambda m, i: self._on_field(m, i), qos.FIELD_IN)
        # (the same for the samples: a batch the executor delivers must carry
        # its sequence number too, or the drained ones after it look lost)
        self.sub_samples = self.create_subscription(JointTrajectory, names.FIELD_SAMPLES,
                                                    lambda m, i: self._on_samples_now(m, i),
                                                    qos.LOCKSTEP_IN)
        self.pubs = {"": self._state_publishers("")}
        self.pub_odom = self.pubs[""]["odom"]
        self.pub_clock = self.create_publisher(Clock, names.CLOCK, qos.writer(names.CLOCK)) \
            if self.cfg.publish_clock else None
        self.pub_frame = self.create_publisher(TimeReference, names.FRAME, qos.writer(names.FRAME))
        self.pub_diag = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, qos.writer(names.DIAGNOSTICS))
        self.pub_status = self.create_publisher(DiagnosticStatus, names.SWIMMER_STATUS, qos.writer(names.SWIMMER_STATUS))
        # the generator's heartbeat, and our own status topic: a second
        # swimmer of the same name speaks there too (the older keeps /clock)
        self.gen_peer = PeerWatch(self, names.GENERATOR_STATUS, self.cfg.field_timeout_s)
        self._twins: dict[str, float] = {}
        self.create_subscription(DiagnosticStatus, names.SWIMMER_STATUS, self._on_twin,
                                 qos.LATCHED)
        sw = self.rig.swimmers
        self.pubs[""]["design"].publish(String(data=sw.design(self.cfg).to_json()))
        for m in sw.members:
            self.pubs[m.name] = self._state_publishers(f"{m.name}/")
            self.pubs[m.name]["design"].publish(String(data=sw.member_design(m).to_json()))
            self.get_logger().info(f"swimmer {m.name}: {m.params.name} at ({m.pose[0] * 1e6:g}, "
                                   f"{m.pose[1] * 1e6:g}) um under the same field"
                                   + (", coupled through the fluid" if sw.coupled else ""))
        self.owns_clock, self.clock_owner = True, self.get_fully_qualified_name()
        self._check_clock_owner()
        for srv, kind, cb in ((names.RESET, Trigger, self._on_reset),
                              (names.PAUSE, SetBool, self._on_pause),
                              (names.STEP, Trigger, self._on_step)):
            self.create_service(kind, srv, cb, qos_profile=qos.SERVICE)
        self._steady = steady_clock()
        self.timer = self.create_timer(1.0 / self.cfg.tick_hz, self._tick, clock=self._steady)
        self.create_timer(1.0, self._publish_diagnostics, clock=self._steady)
        self.create_timer(1.0 / STATUS_HZ, self._heartbeat, clock=self._steady)
        if not self.rig.paused:
            self._publish(self.rig.start())
        p = sw.params
        self.get_logger().info(
            f"swimmer {p.name}: {p.n_segments} segments, {p.total_length * 1e6:.1f} um, "
            f"clock {self.cfg.clock_mode}, real-time factor {self.cfg.real_time_factor}")

    def _state_publishers(self, prefix: str) -> dict:
        return {"seg": self.create_publisher(PoseArray, prefix + names.SEGMENTS, qos.writer(names.SEGMENTS)),
                "odom": self.create_publisher(Odometry, prefix + names.HEAD_ODOM, qos.writer(names.HEAD_ODOM)),
                "mark": self.create_publisher(MarkerArray, prefix + names.MARKERS, qos.writer(names.MARKERS)),
                "design": self.create_publisher(String, prefix + names.DESIGN, qos.writer(names.DESIGN))}

    # ----------------------------------------------------------- settings
    def _refuse_sim_time(self) -> None:
        """This node publishes /clock; following it would freeze the node."""
        if self.get_parameter("use_sim_time").value:
            self.get_logger().error("use_sim_time:=true ignored: the swimmer owns simulated "
                                    "time (it publishes /clock)")
            self.set_parameters([Parameter("use_sim_time", value=False)])

        def no_sim_time(params):
            for prm in params:
                if prm.name == "use_sim_time" and prm.value:
                    return SetParametersResult(
                        successful=False, reason="use_sim_time: the swimmer owns simulated time")
            return SetParametersResult(successful=True)

        self.add_on_set_parameters_callback(no_sim_time)

    def _on_change(self, changed: dict) -> None:
        self.cfg = replace(self.cfg, **changed)
        self.rig.reconfigure(self.cfg, changed)
        self.gen_peer.dog.timeout = self.cfg.field_timeout_s
        if "publish_clock" in changed:
            if self.cfg.publish_clock and self.pub_clock is None:
                self.pub_clock = self.create_publisher(Clock, names.CLOCK, qos.writer(names.CLOCK))
            elif not self.cfg.publish_clock and self.pub_clock is not None:
                self.destroy_publisher(self.pub_clock)
                self.pub_clock = None
            self._check_clock_owner()
        if "tick_hz" in changed:
            self.destroy_timer(self.timer)
            self.timer = self.create_timer(1.0 / self.cfg.tick_hz, self._tick,
                                           clock=self._steady)

    # ------------------------------------------------------------- /clock
    def _check_clock_owner(self) -> None:
        """/clock is one per domain: of the swimmers publishing it, the one
        whose fully qualified name sorts first owns it (of two of the same
        name, the older instance); the others stop publishing theirs (and
        say so) until it is gone."""
        me = self.get_fully_qualified_name()
        others = sorted(names.resolve(i.node_name, i.node_namespace)
                        for i in self.get_publishers_info_by_topic(names.CLOCK)
                        if names.resolve(i.node_name, i.node_namespace) != me)
        want = self.cfg.publish_clock
        owner = min([me] + others) if want else (others[0] if others else "")
        owns = want and owner == me
        now = time.monotonic()
        self._twins = {k: t for k, t in self._twins.items() if now - t < 2.0}
        if owns and any(inst < self.instance for inst in self._twins):
            owns, owner = False, f"{me} (an older swimmer of the same name)"
        if owns != self.owns_clock and want:
            if owns:
                self.get_logger().info("/clock: no other owner any more, publishing it")
            else:
                self.get_logger().warn(f"/clock is owned by {owner}: not publishing it (one "
                                       "clock per domain; this swimmer's stamps are its own)")
        self.owns_clock, self.clock_owner = owns, owner

    def _on_twin(self, msg: DiagnosticStatus) -> None:
        """Our own status topic: another node with our full name and a
        publish_clock of its own is a twin (the same name started twice)."""
        v = read_status(msg)
        inst = v.get("instance", "")
        if inst and inst != self.instance and v.get("publish_clock") == "true":
            self._twins[inst] = time.monotonic()

    def _publish_clock(self) -> None:
        self._clock_ns, self._clock_wall = self.sim_ns, time.monotonic()
        self.pub_clock.publish(Clock(clock=ns_to_time(self.sim_ns)))

    @property
    def sim_ns(self) -> int:
        return self.rig.sim.t_ns

    # ------------------------------------------------------------- inputs
    def _count_lost(self, kind: str, info) -> None:
        seq = info.get("publication_sequence_number") if isinstance(info, dict) else None
        gap = self._gaps[kind].note(seq)
        key = "lost_commands" if kind == "field" else "lost_batches"
        self.rig.stats[key] = self._gaps[kind].lost
        if gap > 0:
            self.log.warn(key, f"{gap} {'field commands' if kind == 'field' else 'sample batches'}"
                          f" never arrived ({self.rig.stats[key]} so far: the reader's queue was "
                          "full, or the writer dropped them)")

    def _on_field(self, msg: Vector3, info=None) -> None:
        self._count_lost("field", info)
        at = None
        if isinstance(info, dict):
            at = info["source_timestamp" if self.cfg.command_time == "sent" else
                      "received_timestamp"]
        self.rig.field(msg.x, msg.y, msg.z, at)

    def _on_samples_now(self, msg: JointTrajectory, info=None) -> None:
        self._on_samples(msg, info)
        if self.cfg.lockstep:
            self._tick()

    def _on_samples(self, msg: JointTrajectory, info=None) -> None:
        """A batch of stamped samples; a bad batch is refused whole."""
        self._count_lost("samples", info)
        try:
            batch = samples_of(msg)
        except ValueError as exc:
            self.rig.stats["rejected_batches"] += 1
            self.log.warn("batch", f"field samples refused: {exc}")
            return
        try:
            self.rig.samples(*batch)
        except ValueError as exc:
            self.log.warn("batch", f"field samples refused: {exc}")
        if self.rig.broken:
            self._status()

    # ------------------------------------------------------------- services
    def _on_reset(self, request, response):
        self._publish(self.rig.reset())
        response.success = True
        response.message = f"reset to the straight start at t = {self.sim_ns * 1e-9:.6f} s"
        return response

    def _on_pause(self, request, response):
        self._publish(self.rig.set_paused(request.data))
        response.success = True
        response.message = "paused" if self.rig.paused else "running"
        return response

    def _on_step(self, request, response):
        ok, response.message, outs = self.rig.step()
        self._publish(outs)
        response.success = ok
        return response

    # -------------------------------------------------------------- physics
    def _tick(self) -> None:
        drain(self.sub_samples, self._on_samples)
        drain(self.sub, self._on_field)     # every command, at the instant it was received
        before = (self.rig.watchdog, self.rig.last_error)
        outs, limit = self.rig.tick(time.time_ns(), time.monotonic())
        if self.rig.waiting:
            self._repeat_frame()
        self._publish(outs)
        if (self.rig.watchdog, self.rig.last_error) != before:
            self._status()                     # a trip or a failure: said at once
        # /clock when time moved; in lockstep at most every CLOCK_MIN_NS of
        # simulated time while it runs (it goes ten times faster than real
        # time), and always where it stops
        if self.pub_clock is not None and self.owns_clock and self.sim_ns != self._clock_ns and (
                not self.cfg.lockstep or self.sim_ns - self._clock_ns >= CLOCK_MIN_NS
                or self.sim_ns >= (limit or 0)):
            self._publish_clock()

    def _repeat_frame(self) -> None:
        """Frame readers are volatile (they get nothing sent before they
        matched): while waiting for input, a frame reader that has matched
        since the newest frame went out gets it again.  A generator ignores
        a frame it has served, so repeating one never changes the run."""
        n = self.pub_frame.get_subscription_count()
        if n > self._frame_readers and self._frame_msg is not None:
            self.pub_frame.publish(self._frame_msg)
        self._frame_readers = n

    # -------------------------------------------------------------- outputs
    def _publish(self, outs) -> None:
        """The rig's (name, output) pairs as messages."""
        for who, o in outs:
            pubs = self.pubs[who]
            if isinstance(o, rig.State) and o.quaternions is not None:     # in space
                pubs["seg"].publish(posearray_cdr(o.starts, None, o.t_ns,
                                                  quaternions=o.quaternions))
                if o.odometry:
                    pubs["odom"].publish(make_odometry_3d(o.head, o.head_q, o.v, o.w,
                                                          stamp=ns_to_time(o.t_ns)))
            elif isinstance(o, rig.State):
                pubs["seg"].publish(posearray_cdr(o.starts, o.angles, o.t_ns))
                if o.odometry:
                    pubs["odom"].publish(make_odometry(o.head, o.yaw, o.v, o.yaw_rate,
                                                       stamp=ns_to_time(o.t_ns)))
            elif isinstance(o, rig.Odometry):
                pubs["odom"].publish(make_odometry(o.head, o.yaw, o.v, o.yaw_rate,
                                                   stamp=ns_to_time(o.stamp_ns)))
            elif isinstance(o, rig.Markers):
                params = self.rig.swimmers.params if not who else \
                    next(m.params for m in self.rig.swimmers.members if m.name == who)
                axes = None if self.rig.sim.dims == 2 else \
                    self.rig.swimmers.model.segment_axes(o.y)
                pubs["mark"].publish(body_markers(o.starts, o.angles, params.lengths,
                                                  ns_to_time(o.t_ns), axes))
            elif isinstance(o, rig.Frame):
                self.rig.stats["frames"] += 1
                self._frame_msg = frame_msg(o.t_ns, o.odom_stamp_ns)
                self.pub_frame.publish(self._frame_msg)
                self._frame_readers = self.pub_frame.get_subscription_count()

    def _heartbeat(self) -> None:
        """STATUS_HZ of wall time, whatever the physics does: the status
        (the heartbeat the generator and the controller watch), /clock held
        at its value while time stands (paused, waiting: as Gazebo does),
        the input watchdogs."""
        now = time.monotonic()
        self.rig.watch_input(now)
        self.gen_peer.check(now)
        if self.pub_clock is not None and self.owns_clock and \
                now - self._clock_wall >= 1.0 / STATUS_HZ:
            self._publish_clock()
        self._status()

    def before_shutdown(self) -> None:
        """SIGINT / SIGTERM: say so on the status (the generator turns the
        field off at once instead of after its timeout)."""
        from rclpy.duration import Duration
        self.rig.exiting = True
        self._status()
        try:
            self.pub_status.wait_for_all_acked(Duration(seconds=0.5))
        except Exception:  # noqa: BLE001 - going down anyway
            pass

    def _state(self):
        return self.rig.state(self.gen_peer.get("clock_mode"), self.gen_peer.gone)

    def _status(self) -> None:
        if not hasattr(self, "pub_status"):
            return
        lvl, state, msg = self._state()
        self.pub_status.publish(make_status(
            "mml: swimmer", self.get_fully_qualified_name(), lvl, msg,
            {"state": state, "instance": self.instance, **self.rig.values(),
             "publish_clock": self.cfg.publish_clock, "owns_clock": self.owns_clock,
             "clock_owner": self.clock_owner,
             "odometry_subscribers": self.pub_odom.get_subscription_count(),
             "frame_subscribers": self.pub_frame.get_subscription_count(),
             "frames": self.rig.stats["frames"]}))

    def _publish_diagnostics(self) -> None:
        self._check_clock_owner()
        lvl, _, msg = self._state()
        lvl, msg = self.rig.health(lvl, msg)
        if lvl == 0 and self.cfg.publish_clock and not self.owns_clock:
            lvl, msg = 1, f"/clock owned by {self.clock_owner}: not publishing it"
        values = {"instance": self.instance, **self.rig.values(),
                  "real_time_factor_target": self.cfg.real_time_factor,
                  "real_time_factor_achieved": self.rig.rtf_achieved,
                  "odometry_subscribers": self.pub_odom.get_subscription_count(),
                  "frame_subscribers": self.pub_frame.get_subscription_count(),
                  "clock_owner": self.clock_owner,
                  "solver_steps": self.rig.sim.stepper.nsteps, **self.rig.stats}
        self.pub_diag.publish(diagnostic("mml: swimmer", self.get_fully_qualified_name(), lvl,
                                         msg, values, stamp=ns_to_time(self.sim_ns)))


def main(args=None):
    return run_node(SwimmerNode, args, specs=SPECS, prog="swimmer",
                    about="The simulated magneto-elastic swimmer; owns simulated time (/clock).")


if __name__ == "__main__":
    import sys
    sys.exit(main())
