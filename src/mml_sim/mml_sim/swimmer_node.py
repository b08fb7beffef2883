"""``ros2 run mml_sim swimmer``: the simulated swimmer in its coil workspace.

A thin adapter over :class:`mml_sim.rig.SwimmerSim` (clock, input, events,
outputs; no rclpy).  The node owns simulated time: it stamps everything with
it and publishes /clock.  Two clock modes (``clock_mode``, docs/interfaces.md):

* ``wall``: simulated time follows the wall clock at ``real_time_factor``.
  Every field command acts from the simulated instant it was *received*
  (the middleware's receive timestamp mapped onto simulated time), not from
  the next tick; commands closer than ``min_hold_s`` merge (counted, WARN).
* ``lockstep``: simulated time advances only as far as the input is known --
  the stamped samples on ``mml/field/samples`` -- and at most at
  ``real_time_factor``.  Each batch's end is a frame (``mml/frame``) that
  tells the generator to send more, so a loop of swimmer, generator and
  controller gives the same numbers however busy the machine is.

Timers run on the steady clock, each tick works at most ``TICK_BUDGET_S``
of wall time (the node keeps answering services), and ``use_sim_time`` is
refused: this node is the clock.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Point, PoseArray, Vector3
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import TimeReference
from std_msgs.msg import ColorRGBA, String
from std_srvs.srv import SetBool, Trigger
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import Marker, MarkerArray

from diagnostic_msgs.msg import DiagnosticStatus

from mml_msgs_py import names, qos
from mml_msgs_py.convert import make_odometry, make_pose, posearray_cdr
from mml_msgs_py.geometry import clamp_norm
from mml_msgs_py.node_utils import (ERROR, OK, WARN, Parameters, PeerWatch, RateLimited, Spec,
                                    diagnostic, drain, ns_to_time, run_node, steady_clock,
                                    time_to_ns)
from mml_msgs_py.status import STATUS_HZ, make_status, new_instance, read_status
from mml_msgs_py.watch import SequenceGaps, Watchdog

from . import rig
from .model import SolverError, load_params, preset
from .model.medium import HYDRO, build, describe
from .model.params import PRESETS, design_spec
from .model.rigid import pivot_offset
from .model.tracking import Camera

# wall time one tick may spend integrating before it yields to the executor
TICK_BUDGET_S = 0.02
# lockstep: /clock at most once per this much simulated time (20 Hz)
CLOCK_MIN_NS = 50_000_000
# wall mode: a sample batch stamped further ahead of the clock than this is refused
MAX_AHEAD_NS = 10_000_000_000
# lockstep: a gap after the track's end of up to this many sample spacings is
# lost batches (the loop stops); a wider one is a mis-stamped batch (refused)
MAX_LOST_SPACINGS = 200
CLOCK_MODES = ("wall", "lockstep")


def _check_params_file(v: str):
    if v == "":
        return None
    try:
        load_params(v)
    except ValueError as exc:
        return str(exc)
    return None


def parse_swimmer(entry: str):
    """'NAME=DESIGN[@x,y[,theta]]' -> (name, SwimmerParams, (x, y, theta)):
    DESIGN a preset or a JSON file, x and y in um, theta in rad
    (:func:`mml_sim.model.params.design_spec`)."""
    name, eq, rest = entry.partition("=")
    if not eq or not names.is_token(name):
        raise ValueError(f"{entry!r}: expected NAME=DESIGN[@x,y[,theta]], NAME a ROS name "
                         "token (letters, digits, _)")
    try:
        p, pose = design_spec(rest)
    except ValueError as exc:
        raise ValueError(f"{entry!r}: {exc}") from None
    pose = pose or (0.0, 0.0)
    return name, p, pose + (0.0,) * (3 - len(pose))


def _check_swimmers(v) -> str | None:
    seen = set()
    for e in v:
        if e == "":
            continue
        try:
            name = parse_swimmer(e)[0]
        except ValueError as exc:
            return str(exc)
        if name in seen:
            return f"swimmer name {name!r} given twice"
        seen.add(name)
    return None


SPECS = {
    # structural (read-only after start)
    "preset": Spec("table1", "swimmer design: a preset of the paper", read_only=True,
                   choices=tuple(PRESETS)),
    "n_tail": Spec(10, "tail segments of a chain preset (same total length)", 1, 400,
                   read_only=True),
    "params_file": Spec("", "JSON swimmer file (SwimmerParams.to_dict); overrides preset",
                        read_only=True, check=_check_params_file),
    "clock_mode": Spec("wall", "wall: simulated time follows the wall clock at "
                       "real_time_factor; lockstep: it advances only as far as the stamped "
                       "field samples reach (deterministic loops)", read_only=True,
                       choices=CLOCK_MODES),
    "integrator": Spec("radau", "radau (Radau IIA, order 9) or ros34pw2 (Rosenbrock-W, "
                       "order 3)", read_only=True, choices=("radau", "ros34pw2")),
    "hydro": Spec("rft", "hydrodynamics: rft (free space, the paper), wall (near-wall RFT: "
                  "wall_height_m and/or side_wall) or stokeslet (hydrodynamic interactions; "
                  "dense and ~100x slower than real time: lockstep)", read_only=True,
                  choices=HYDRO),
    "wall_height_m": Spec(0.0, "hydro wall: a plane wall parallel to the swimming plane this "
                          "far below the swimmer's axis (m); 0 = none", 0.0, 1.0, read_only=True),
    "side_wall": Spec(False, "hydro wall: a wall perpendicular to the plane, the line y = "
                      "side_wall_y_m (the drag depends on the distance to it)", read_only=True),
    "side_wall_y_m": Spec(-50e-6, "where the side wall is (m); the fluid is above it",
                          -1.0, 1.0, read_only=True),
    "stokeslet_points_per_segment": Spec(4, "hydro stokeslet: points per tail segment (the "
                                         "head sphere gets 12 times as many)", 1, 64,
                                         read_only=True),
    "gradient_axial_t_per_m": Spec(0.0, "a field gradient about the origin: dBx/dx = -dBy/dy "
                                   "(T/m); each magnetic segment feels B where it is and the "
                                   "force grad(m.B); takes integrator ros34pw2", -1e3, 1e3,
                                   read_only=True),
    "gradient_shear_t_per_m": Spec(0.0, "the gradient's dBx/dy = dBy/dx (T/m)", -1e3, 1e3,
                                   read_only=True),
    "swimmers": Spec([""], "more swimmers under the same field, each NAME=DESIGN[@x,y[,theta]] "
                     "(DESIGN a preset or JSON file, x and y in um): topics NAME/mml/segments, "
                     "NAME/mml/head/odom, NAME/mml/markers, NAME/mml/swimmer/design "
                     "(independent under rft and wall; with hydro stokeslet all swim in one "
                     "flow, coupled)", read_only=True, check=_check_swimmers),
    "start_paused": Spec(False, "start with the physics paused (resume: /mml/pause false), "
                         "e.g. until the other nodes and a recorder have subscribed",
                         read_only=True),
    # run time
    "initial_x_m": Spec(0.0, "head free end x at start and after reset (m)", -1.0, 1.0),
    "initial_y_m": Spec(0.0, "head free end y at start and after reset (m)", -1.0, 1.0),
    "initial_theta_rad": Spec(0.0, "initial direction of the straight swimmer (rad)", -10.0, 10.0),
    "real_time_factor": Spec(1.0, "simulated seconds per wall second (wall mode); the most "
                             "allowed (lockstep)", 0.01, 1000.0),
    "max_advance_s": Spec(0.25, "most simulated time the clock may run ahead of what was "
                          "integrated before it is re-anchored (falling behind) (s)", 1e-3, 10.0),
    "tick_hz": Spec(500.0, "wall-clock rate of the simulation timer (Hz)", 10.0, 5000.0),
    "publish_rate_hz": Spec(100.0, "state output rate in simulated time (Hz)", 0.1, 2000.0),
    "marker_rate_hz": Spec(20.0, "marker output rate in simulated time (Hz)", 0.0, 200.0),
    "b_max_t": Spec(0.05, "coil workspace field limit |B| (T); larger commands are clamped",
                    0.0, 10.0),
    "field_timeout_s": Spec(1.0, "watchdog: wall mode, the field is set to zero after this "
                            "long without a command or sample batch; lockstep, a generator "
                            "silent this long is reported gone (wall s)", 0.01, 3600.0),
    "command_time": Spec("received", "wall mode: a field command acts from when the middleware "
                         "received it (received) or when its publisher sent it (sent: the "
                         "sender's spacing, unbunched by delivery; a late one acts at once)",
                         choices=("received", "sent")),
    "min_hold_s": Spec(1e-4, "commands closer than this in simulated time merge (the later "
                       "replaces the earlier; counted as merged) (s)", 0.0, 1.0),
    "rtol": Spec(1e-4, "integrator tolerance (relative to body length / 1 rad); 1e-4 keeps the "
                 "drift per cycle within ~1e-4 of the offline core", 1e-7, 1e-2),
    "run_until_s": Spec(-1.0, "pause when simulated time reaches this (s); -1 = never",
                        -1.0, 1e9),
    "step_s": Spec(0.01, "simulated time one /mml/step call advances (s)", 1e-6, 1e4),
    "camera_rate_hz": Spec(0.0, "tracking camera frame rate (Hz, simulated); 0 = ground truth",
                           0.0, 1000.0),
    "camera_latency_s": Spec(0.0, "camera latency (s)", 0.0, 10.0),
    "camera_noise_m": Spec(0.0, "camera position noise, std dev per axis (m)", 0.0, 1e-3),
    "publish_clock": Spec(True, "publish /clock (this node owns simulated time).  /clock is "
                          "global: of several swimmers that publish it, the one whose full "
                          "name sorts first keeps it, the others stop (WARN)"),
}


class Passenger:
    """One more swimmer of the node and its namespaced publishers: its own
    rig.SwimmerSim on the same input (uncoupled), or (``sim`` None) member
    ``index`` of the coupled group the node integrates."""

    def __init__(self, name: str, sim, pose, model, index: int):
        self.name, self.sim, self.pose, self.model, self.index = name, sim, pose, model, index

    def initial_state(self):
        return self.model.straight_state(*self.pose)


class SwimmerNode(Node):
    """The swimmer: mml/field and mml/field/samples in; mml/segments,
    mml/head/odom, mml/markers, mml/frame, /clock, /diagnostics out;
    mml/reset, mml/pause and mml/step services."""

    def __init__(self, **kwargs):
        super().__init__("swimmer", **kwargs)
        self._refuse_sim_time()
        self.params = Parameters(self, SPECS, self._on_change)
        v = self.params.values()
        p = load_params(v["params_file"]) if v["params_file"] else \
            preset(v["preset"], **({"n_tail": v["n_tail"]} if v["preset"] != "two_link" else {}))
        # the node's own swimmer and, for hydro stokeslet with more swimmers,
        # the group they make in one flow (the integrated model)
        self.body_model = self._build_model(v, p)
        self._entries = [parse_swimmer(e) + (e,) for e in v["swimmers"] if e]
        self.coupled = bool(self._entries) and getattr(self.body_model, "dense", False)
        self.model = self.body_model
        if self.coupled:
            from .model.hydro import StokesletGroup
            self._members = [self._build_model(v, ep, mu=self.body_model.mu)
                             for _, ep, _, _ in self._entries]
            self.model = StokesletGroup([self.body_model] + self._members)
        self.gradient = np.array([[v["gradient_axial_t_per_m"], v["gradient_shear_t_per_m"]],
                                  [v["gradient_shear_t_per_m"], -v["gradient_axial_t_per_m"]]])
        method = v["integrator"]
        if np.any(self.gradient != 0) and method != "ros34pw2":
            self.get_logger().info("a field gradient: integrator ros34pw2 (the Rosenbrock-W "
                                   "core takes fields that vary in space)")
            method = "ros34pw2"
        self.lockstep = v["clock_mode"] == "lockstep"
        self.warn = RateLimited(self.get_logger())
        self.stats = dict(commands=0, rejected_nonfinite=0, clamped=0, z_ignored=0,
                          merged=0, late=0, held_while_paused=0, sample_batches=0, samples=0,
                          rejected_batches=0, frames=0, watchdog_trips=0, solver_failures=0,
                          resets=0, lost_commands=0, lost_batches=0, mode_mismatch=0)
        self.instance = new_instance()
        # the input's sequence numbers (what the middleware never handed us)
        self._gaps = {"field": SequenceGaps(), "samples": SequenceGaps()}
        self.broken = ""               # lockstep: the sample stream has a hole (stopped)
        self._cfg(v)
        self.sim = rig.SwimmerSim(self.model, self._initial_state(), rtol=v["rtol"],
                                  method=method, publish_period_ns=self.pub_period_ns,
                                  marker_period_ns=self.marker_period_ns,
                                  camera=self._make_camera(v), gradient_t_per_m=self.gradient)
        self._method = method
        # every input that can hold the field, watched on wall time
        self.input_dog = Watchdog(v["field_timeout_s"])
        self.watchdog = False
        self.paused = bool(v["start_paused"])
        self._started = False          # the first state and frame are out
        self._step_target = None
        self._clock_ns = -1
        self._sync_clock()
        self._rtf_window = [(time.monotonic(), 0)]
        self.rtf_achieved = 0.0
        self.last_error = ""
        self.waiting = False
        self._frame_msg = None         # the newest frame, repeated for a reader that matches late
        self._frame_readers = 0

        # (a callback that takes two arguments gets the message info from the
        # executor too -- rclpy passes it only then -- so a command acts at its
        # receive instant whether the tick's drain or the executor took it)
        self.sub = self.create_subscription(Vector3, names.FIELD,
                                            lambda msg, info: self._on_field(msg, info),
                                            qos.FIELD_IN)
        # (samples are taken as they come, and in lockstep the physics runs on
        # at once: the loop's latency, not the tick, sets its pace)
        self.sub_samples = self.create_subscription(JointTrajectory, names.FIELD_SAMPLES,
                                                    self._on_samples_now, qos.LOCKSTEP_IN)
        self.pub_seg = self.create_publisher(PoseArray, names.SEGMENTS, qos.STATE)
        self.pub_odom = self.create_publisher(Odometry, names.HEAD_ODOM, qos.STATE)
        self.pub_mark = self.create_publisher(MarkerArray, names.MARKERS, qos.VIEW)
        # (a /clock writer exists only while publish_clock is true, so that the
        # graph shows who would own the clock)
        self.pub_clock = self.create_publisher(Clock, names.CLOCK, qos.CLOCK) \
            if v["publish_clock"] else None
        self.pub_frame = self.create_publisher(TimeReference, names.FRAME, qos.LOCKSTEP)
        self.pub_diag = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, qos.DIAGNOSTICS)
        self.pub_status = self.create_publisher(DiagnosticStatus, names.SWIMMER_STATUS,
                                                qos.STATUS)
        self._clock_wall = 0.0          # when /clock last went out (monotonic s)
        # the generator's heartbeat (lockstep: a silent one is reported), and
        # this swimmer's own status topic: a second swimmer of the same name
        # speaks there too (the older instance keeps the clock)
        self.gen_peer = PeerWatch(self, names.GENERATOR_STATUS, v["field_timeout_s"])
        self._twins: dict[str, float] = {}
        self.create_subscription(DiagnosticStatus, names.SWIMMER_STATUS, self._on_twin,
                                 qos.LATCHED)
        self.pub_design = self.create_publisher(String, names.DESIGN, qos.LATCHED)
        self.pub_design.publish(String(data=json.dumps(self._design(v, p, self.body_model))))
        self.passengers = [self._passenger(v, k, entry) for k, entry in enumerate(self._entries)]
        self.owns_clock = True
        self.clock_owner = self.get_fully_qualified_name()
        self._check_clock_owner()
        self.srv_reset = self.create_service(Trigger, names.RESET, self._on_reset,
                                              qos_profile=qos.SERVICE)
        self.srv_pause = self.create_service(SetBool, names.PAUSE, self._on_pause,
                                              qos_profile=qos.SERVICE)
        self.srv_step = self.create_service(Trigger, names.STEP, self._on_step,
                                              qos_profile=qos.SERVICE)
        self._steady = steady_clock()
        self.timer = self.create_timer(1.0 / v["tick_hz"], self._tick, clock=self._steady)
        self.diag_timer = self.create_timer(1.0, self._publish_diagnostics, clock=self._steady)
        self.status_timer = self.create_timer(1.0 / STATUS_HZ, self._heartbeat,
                                              clock=self._steady)
        if not self.paused:
            self._start()
        self.get_logger().info(
            f"swimmer {p.name}: {p.n_segments} segments, {p.total_length * 1e6:.1f} um, "
            f"clock {v['clock_mode']}, real-time factor {self.rtf}")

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

    def _cfg(self, v: dict) -> None:
        self.rtf = v["real_time_factor"]
        self.max_advance_ns = int(v["max_advance_s"] * 1e9)
        self.pub_period_ns = int(1e9 / v["publish_rate_hz"])
        self.marker_period_ns = int(1e9 / v["marker_rate_hz"]) if v["marker_rate_hz"] > 0 else 0
        self.b_max = v["b_max_t"]
        self.timeout = v["field_timeout_s"]
        if hasattr(self, "input_dog"):
            self.input_dog.timeout = self.gen_peer.dog.timeout = self.timeout
        self.min_hold_ns = int(v["min_hold_s"] * 1e9)
        self.command_sent = v["command_time"] == "sent"
        self.publish_clock = v["publish_clock"]
        self.run_until_ns = int(v["run_until_s"] * 1e9) if v["run_until_s"] >= 0 else None
        self.step_ns = max(1, int(round(v["step_s"] * 1e9)))

    def _on_change(self, changed: dict) -> None:
        v = self.params.values()
        old_rtf = self.rtf
        self._cfg(v)
        sim = self.sim
        sim.publish_period_ns, sim.marker_period_ns = self.pub_period_ns, self.marker_period_ns
        if "rtol" in changed:
            sim.set_rtol(v["rtol"])
        if any(k.startswith("camera_") for k in changed):
            sim.set_camera(self._make_camera(v))
        if "publish_clock" in changed:
            if v["publish_clock"] and self.pub_clock is None:
                self.pub_clock = self.create_publisher(Clock, names.CLOCK, qos.CLOCK)
            elif not v["publish_clock"] and self.pub_clock is not None:
                self.destroy_publisher(self.pub_clock)
                self.pub_clock = None
            self._check_clock_owner()
        if "tick_hz" in changed:
            self.destroy_timer(self.timer)
            self.timer = self.create_timer(1.0 / v["tick_hz"], self._tick, clock=self._steady)
        if old_rtf != self.rtf or "run_until_s" in changed:
            self._sync_clock()

    @staticmethod
    def _build_model(v: dict, p, mu=None):
        """The model for the hydrodynamic setting of the parameters."""
        return build(p, v["hydro"],
                     wall_height_m=v["wall_height_m"] if v["wall_height_m"] > 0 else None,
                     side_wall_y_m=v["side_wall_y_m"] if v["side_wall"] else None,
                     points_per_segment=v["stokeslet_points_per_segment"],
                     head_points=12 * v["stokeslet_points_per_segment"], mu=mu)

    @staticmethod
    def _design(v: dict, p, model, source: str | None = None) -> dict:
        """What the rest of the rig needs to know about this swimmer (latched
        on mml/swimmer/design as JSON)."""
        if source is None:
            source = f"params_file {v['params_file']}" if v["params_file"] \
                else f"preset {v['preset']}"
        return {"name": p.name, "source": source, "n_segments": int(p.n_segments),
                "total_length_m": float(p.total_length), "head_length_m": float(p.lengths[0]),
                "pivot_offset_m": float(pivot_offset(p)), "hydro": describe(model),
                "params": p.to_dict()}

    def _passenger(self, v: dict, k: int, parsed) -> "Passenger":
        """One more swimmer under this node's field (the ``swimmers`` parameter):
        its own sim (uncoupled), or member k + 1 of the coupled group."""
        name, p, pose, entry = parsed
        if self.coupled:
            model, sim = self._members[k], None
        else:
            model = self._build_model(v, p)
            sim = rig.SwimmerSim(model, model.straight_state(*pose), rtol=v["rtol"],
                                 method=self._method, publish_period_ns=self.pub_period_ns,
                                 marker_period_ns=self.marker_period_ns,
                                 gradient_t_per_m=self.gradient)
        ps = Passenger(name, sim, pose, model, k + 1)
        ps.pub_seg = self.create_publisher(PoseArray, f"{name}/{names.SEGMENTS}", qos.STATE)
        ps.pub_odom = self.create_publisher(Odometry, f"{name}/{names.HEAD_ODOM}", qos.STATE)
        ps.pub_mark = self.create_publisher(MarkerArray, f"{name}/{names.MARKERS}", qos.VIEW)
        ps.pub_design = self.create_publisher(String, f"{name}/{names.DESIGN}", qos.LATCHED)
        d = self._design(v, p, model, f"swimmers entry {entry}")
        if self.coupled:
            d["hydro"] = describe(self.model)
        ps.pub_design.publish(String(data=json.dumps(d)))
        self.get_logger().info(f"swimmer {name}: {p.name} at ({pose[0] * 1e6:g}, "
                               f"{pose[1] * 1e6:g}) um under the same field"
                               + (", coupled through the fluid" if self.coupled else ""))
        return ps

    def _check_clock_owner(self) -> None:
        """/clock is one per domain: of the swimmers publishing it, the one
        whose fully qualified name sorts first owns it; the others stop
        publishing theirs (and say so) until it is gone."""
        me = self.get_fully_qualified_name()
        others = sorted(names.resolve(i.node_name, i.node_namespace)
                        for i in self.get_publishers_info_by_topic(names.CLOCK)
                        if names.resolve(i.node_name, i.node_namespace) != me)
        want = bool(self.params.value("publish_clock"))
        owner = min([me] + others) if want else (others[0] if others else "")
        owns = want and owner == me
        # a second swimmer of this very name (heard on our own status topic):
        # the older instance keeps the clock, deterministically
        now = time.monotonic()
        self._twins = {k: t for k, t in self._twins.items() if now - t < 2.0}
        if owns and any(inst < self.instance for inst in self._twins):
            owns = False
            owner = f"{me} (an older swimmer of the same name)"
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

    @staticmethod
    def _make_camera(v) -> Camera | None:
        if v["camera_rate_hz"] > 0:
            return Camera(v["camera_rate_hz"], v["camera_latency_s"], v["camera_noise_m"])
        return None

    def _initial_state(self) -> np.ndarray:
        v = self.params.values()
        y = self.body_model.straight_state(v["initial_x_m"], v["initial_y_m"],
                                           v["initial_theta_rad"])
        if self.coupled:
            y = np.concatenate([y] + [m.straight_state(*pose) for m, (_, _, pose, _)
                                      in zip(self._members, self._entries)])
        return y

    @property
    def sim_ns(self) -> int:
        return self.sim.t_ns

    @property
    def stepper(self):
        return self.sim.stepper

    @property
    def B(self) -> np.ndarray:
        return self.sim.field

    def _sync_clock(self) -> None:
        """Anchor simulated time to the wall clock (after start, pause, rtf change)."""
        self._wall0 = time.time_ns()
        self._sim0_ns = self.sim.now_ns

    def _sim_at(self, wall_ns: int) -> int:
        return self._sim0_ns + int(self.rtf * (wall_ns - self._wall0))

    def _start(self) -> None:
        """The state at t = 0 (and, in lockstep, the frame that asks for input)."""
        self._started = True
        self._sync_clock()
        for ps in self._own_sims():
            self._publish_passenger(ps, ps.sim.outputs(force=True))
        self._publish(self.sim.outputs(force=True))
        if self.lockstep:
            self._publish([self.sim.frame()])

    # ------------------------------------------------------------- inputs
    def _check_field(self, x: float, y: float, z: float):
        """The field a command asks for, clamped to the workspace; None if unusable."""
        if not all(math.isfinite(c) for c in (x, y, z)):
            self.stats["rejected_nonfinite"] += 1
            self.warn.warn("nan", f"dropped a field command with a non-finite component ({x}, {y}, {z})")
            return None
        if z != 0.0:
            self.stats["z_ignored"] += 1
            self.warn.warn("z", f"field z = {z} T ignored: the model is planar")
        B, over = clamp_norm([x, y], self.b_max)
        if over:
            self.stats["clamped"] += 1
            self.warn.warn("clamp", f"|B| of ({x:.4g}, {y:.4g}) T over the coil limit "
                           f"{self.b_max} T: clamped")
        return B

    def _count_lost(self, kind: str, info) -> int:
        """Messages of this input the middleware never handed us (gaps in
        the publication sequence numbers)."""
        seq = info.get("publication_sequence_number") if isinstance(info, dict) else None
        gap = self._gaps[kind].note(seq)
        key = "lost_commands" if kind == "field" else "lost_batches"
        self.stats[key] = self._gaps[kind].lost
        if gap > 0:
            self.warn.warn(key, f"{gap} {'field commands' if kind == 'field' else 'sample batches'}"
                           f" never arrived ({self.stats[key]} so far: the reader's queue was "
                           "full, or the writer dropped them)")
        return gap

    def _input_seen(self) -> None:
        if self.input_dog.feed(time.monotonic()) or self.watchdog:
            self.watchdog = False
            self.get_logger().info("field input resumed")

    def _on_field(self, msg: Vector3, info=None) -> None:
        self.stats["commands"] += 1
        self._count_lost("field", info)
        B = self._check_field(msg.x, msg.y, msg.z)
        if B is None:
            return
        if self.lockstep:
            # a held field acts now and never moves lockstep time: a steady
            # stream of them means a wall-mode generator on a lockstep rig
            self.stats["mode_mismatch"] += 1
            self.warn.warn("mismatch", "a field command on mml/field in lockstep: held from "
                           "now, it does not advance the clock (is the generator in "
                           "clock_mode wall?)")
        timed = not (self.lockstep or self.paused or info is None)
        at = self._sim_at(int(info["source_timestamp" if self.command_sent else
                                   "received_timestamp"])) if timed else self.sim.now_ns
        # (paused: every command replaces the held value; nothing merges)
        gap = 1 << 62 if self.paused else self.min_hold_ns
        used, merged = self.sim.command(at, B, gap)
        for ps in self._own_sims():
            ps.sim.command(used, B, gap)       # the same input, same instant
        if timed and used > at and not merged:
            self.stats["late"] += 1            # its instant was integrated already: at once
        if merged and self.paused:
            self.stats["held_while_paused"] += 1
        elif merged:
            self.stats["merged"] += 1
            self.warn.warn("merged", "field commands closer than min_hold_s merged "
                           f"({self.stats['merged']} so far)")
        self._input_seen()

    def _on_samples_now(self, msg: JointTrajectory, info=None) -> None:
        self._on_samples(msg, info)
        if self.lockstep:
            self._tick()

    def _on_samples(self, msg: JointTrajectory, info=None) -> None:
        """A batch of stamped samples; a bad batch is refused whole.  In
        lockstep a batch lost on the way stops the loop (the swimmer never
        interpolates across the hole): ERROR, until the swimmer restarts."""
        lost = self._count_lost("samples", info)
        if self.broken:
            self.stats["rejected_batches"] += 1
            return
        try:
            t, B, dB = self._batch(msg)
            if self.lockstep:
                self._check_continuous(t, lost)
            elif int(t[0]) > self.sim.now_ns + MAX_AHEAD_NS:
                raise ValueError(f"first sample at {int(t[0]) * 1e-9:.3f} s, more than "
                                 f"{MAX_AHEAD_NS * 1e-9:g} s ahead of the clock "
                                 f"({self.sim.now_ns * 1e-9:.3f} s)")
            self.sim.samples(t, B, dB)
            for ps in self._own_sims():
                ps.sim.samples(t, B, dB)
        except ValueError as exc:
            self.stats["rejected_batches"] += 1
            self.warn.warn("batch", f"field samples refused: {exc}")
            return
        if not self.lockstep:
            self.stats["mode_mismatch"] += 1
            self.warn.warn("mismatch", "field samples in clock_mode wall: taken as a track "
                           "from their first stamp (is the generator in lockstep?)")
        self.stats["sample_batches"] += 1
        self.stats["samples"] += len(t)
        self._input_seen()

    def _check_continuous(self, t, lost: int) -> None:
        """Lockstep: a batch must continue the track where it ends, one
        sample spacing on; a wider gap means a batch was lost."""
        h = self.sim.horizon_ns
        why = ""
        # (a hole in the sequence numbers alone is counted, not trusted to
        # stop the loop: the samples' times say whether one is missing)
        if h is not None and len(t) > 1 and self.sim.track.spacing_ns:
            gap = int(t[0]) - h
            spacing = max(int(t[1] - t[0]), self.sim.track.spacing_ns)
            if gap > MAX_LOST_SPACINGS * spacing:
                # not a lost batch: a batch stamped far ahead (refused, counted)
                raise ValueError(f"first sample at {int(t[0]) * 1e-9:.6f} s, "
                                 f"{gap * 1e-9:.3f} s after the track's end: mis-stamped")
            if gap > 1.5 * spacing:
                why = (f"samples missing between {h * 1e-9:.6f} s and {int(t[0]) * 1e-9:.6f} s "
                       "(a batch was lost)")
        if why:
            self.broken = why + ": the lockstep loop stops here (restart the swimmer)"
            self.get_logger().error(self.broken)
            self._status()
            raise ValueError(why)

    def _batch(self, msg: JointTrajectory):
        jn = list(msg.joint_names)
        if jn[:2] != list(names.FIELD_JOINTS[:2]):
            raise ValueError(f"joint_names must start with {list(names.FIELD_JOINTS[:2])}, got {jn}")
        if not msg.points:
            raise ValueError("no points")
        t0 = time_to_ns(msg.header.stamp)
        t = np.array([t0 + int(p.time_from_start.sec) * 1_000_000_000 +
                      int(p.time_from_start.nanosec) for p in msg.points], dtype=np.int64)
        try:
            P = np.array([list(p.positions)[:len(jn)] for p in msg.points], dtype=float)
            has_v = [len(p.velocities) > 0 for p in msg.points]
            V = np.array([list(p.velocities)[:len(jn)] for p in msg.points], dtype=float) \
                if all(has_v) else None
        except ValueError:
            raise ValueError("every point needs one position per joint") from None
        if P.shape != (len(t), len(jn)) or (V is not None and V.shape != P.shape):
            raise ValueError("every point needs one position (and velocity) per joint")
        if any(has_v) and not all(has_v):
            raise ValueError("velocities must be given for every point or none")
        if not (np.all(np.isfinite(P)) and (V is None or np.all(np.isfinite(V)))):
            self.stats["rejected_nonfinite"] += 1
            raise ValueError("non-finite value")
        if P.shape[1] > 2 and np.any(P[:, 2] != 0.0):
            self.stats["z_ignored"] += 1
            self.warn.warn("z", "field samples with bz != 0: z ignored (the model is planar)")
        B, dB = P[:, :2].copy(), None if V is None else V[:, :2].copy()
        clamped, over = clamp_norm(B, self.b_max)
        if np.any(over):
            self.stats["clamped"] += int(over.sum())
            self.warn.warn("clamp", f"field samples over the coil limit {self.b_max} T: clamped")
            if dB is not None:          # the rate scaled with the value it belongs to
                big = np.max(np.abs(B[over]), axis=1)
                scale = self.b_max / (big * np.sqrt(np.sum((B[over] / big[:, None]) ** 2, 1)))
                dB[over] *= scale[:, None]
            B = clamped
        return t, B, dB

    def _on_reset(self, request, response):
        self._publish(self.sim.reset(self._initial_state()))
        for ps in self._own_sims():
            self._publish_passenger(ps, ps.sim.reset(ps.initial_state()))
        self.stats["resets"] += 1
        response.success = True
        response.message = f"reset to the straight start at t = {self.sim_ns * 1e-9:.6f} s"
        return response

    def _on_pause(self, request, response):
        self.paused = bool(request.data)
        if not self.paused:
            self._step_target = None
            self.last_error = ""
            if not self._started:
                self._start()
            self._sync_clock()
        response.success = True
        response.message = "paused" if self.paused else "running"
        return response

    def _on_step(self, request, response):
        if not self.paused:
            response.success = False
            response.message = "not paused: pause first (/mml/pause true), then step"
            return response
        if not self._started:
            self._start()
        base = self._step_target if self._step_target is not None else self.sim.now_ns
        self._step_target = base + self.step_ns
        self._sync_clock()
        response.success = True
        response.message = f"stepping to t = {self._step_target * 1e-9:.9f} s"
        return response

    # -------------------------------------------------------------- physics
    def _limit(self, wall_ns: int):
        """(limit, start_before) of this tick's advance, or None to stay.

        A /mml/step runs as fast as it can; lockstep runs as far as the
        samples reach, starting no stretch ahead of real_time_factor; wall
        mode runs to the wall clock's simulated time."""
        sim = self.sim
        cap = None
        if self._step_target is not None:
            limit = self._step_target
            if self.lockstep and sim.using_track:
                limit = min(limit, sim.horizon_ns)
        elif self.paused:
            return None
        elif self.lockstep:
            limit = sim.horizon_ns
            if limit is None:
                return None
            cap = self._sim_at(wall_ns)
            if cap - sim.now_ns > self.max_advance_ns:     # idle credit: at most max_advance_s
                self._wall0, self._sim0_ns = wall_ns, sim.now_ns + self.max_advance_ns
                cap = self._sim0_ns
            cap += 1                       # a stretch may start at the cap
        else:
            limit = self._sim_at(wall_ns)
            if limit - sim.now_ns > self.max_advance_ns:
                limit = sim.now_ns + self.max_advance_ns
                self._wall0, self._sim0_ns = wall_ns, limit
        if self.run_until_ns is not None:
            limit = min(limit, self.run_until_ns)
        return limit, cap

    def _tick(self) -> None:
        wall_ns = time.time_ns()
        drain(self.sub_samples, self._on_samples)
        drain(self.sub, self._on_field)     # every command, at the instant it was received
        now = time.monotonic()
        self._watch_input(now)
        lim = self._limit(wall_ns) if self._started else None
        self.waiting = self.lockstep and not self.paused and (lim is None or lim[0] <= self.sim.t_ns)
        if self.waiting:
            self._repeat_frame()
        if lim is not None and lim[0] > self.sim.t_ns:
            # lockstep: up to the next frame, published at once, then back to
            # the executor (nodes composed in this process take their input,
            # the generator and controller answer while the physics goes on;
            # each batch that arrives runs the next frame)
            try:
                outs = self.sim.advance(lim[0], start_before_ns=lim[1],
                                        deadline=now + TICK_BUDGET_S, until_frame=self.lockstep)
            except (SolverError, ValueError, np.linalg.LinAlgError) as exc:
                self._solver_failure(exc)
                outs = []
            # the other swimmers to the same instant, their outputs before
            # the frame goes out (a loop then sees every swimmer's state)
            self._advance_passengers()
            self._publish(outs)
        if self._step_target is not None and self.sim.t_ns >= self._step_target:
            self._step_target = None
        if self.run_until_ns is not None and self.sim.t_ns >= self.run_until_ns and not self.paused:
            self.paused = True
            self.get_logger().info(f"paused at run_until_s = {self.run_until_ns * 1e-9:g} s")
        # /clock when time moved; in lockstep at most every CLOCK_MIN_NS of
        # simulated time while it runs (it goes ten times faster than real
        # time), and always where it stops
        if self.pub_clock is not None and self.owns_clock and self.sim_ns != self._clock_ns and (
                not self.lockstep or self.sim_ns - self._clock_ns >= CLOCK_MIN_NS
                or self.sim_ns >= (lim or (0,))[0]):
            self._publish_clock()
        self._rtf_window.append((now, self.sim_ns))
        while len(self._rtf_window) > 2 and now - self._rtf_window[0][0] > 2.0:
            self._rtf_window.pop(0)

    def _publish_clock(self) -> None:
        self._clock_ns = self.sim_ns
        self._clock_wall = time.monotonic()
        self.pub_clock.publish(Clock(clock=ns_to_time(self.sim_ns)))

    def _watch_input(self, now: float) -> None:
        """Wall mode: no field command or sample batch for field_timeout_s
        of wall time -> the field is zero from now (the coils' safe state)."""
        if self.lockstep or not self.input_dog.check(now) or self.watchdog:
            return
        self.watchdog = True
        self.stats["watchdog_trips"] += 1
        at, _ = self.sim.command(self.sim.now_ns, np.zeros(2))
        for ps in self._own_sims():
            ps.sim.command(at, np.zeros(2))
        self.get_logger().error(f"no field input for {self.timeout} s: field at zero "
                                "(the coils' safe state)")
        self._status()

    def _heartbeat(self) -> None:
        """STATUS_HZ of wall time, whatever the physics does: the status
        (the heartbeat the generator and the controller watch), /clock held
        at its value while time stands (paused, waiting: as Gazebo does),
        the input watchdogs."""
        now = time.monotonic()
        self._watch_input(now)
        self.gen_peer.check(now)
        if self.pub_clock is not None and self.owns_clock and \
                now - self._clock_wall >= 1.0 / STATUS_HZ:
            self._publish_clock()
        self._status()

    def before_shutdown(self) -> None:
        """SIGINT / SIGTERM: say so on the status (the generator turns the
        field off at once instead of after its timeout)."""
        from rclpy.duration import Duration
        self._exiting = True
        self._status()
        try:
            self.pub_status.wait_for_all_acked(Duration(seconds=0.5))
        except Exception:  # noqa: BLE001 - going down anyway
            pass

    def _state(self) -> tuple[int, str, str]:
        """(level, state word, message) of the swimmer now."""
        if getattr(self, "_exiting", False):
            return OK, "exiting", "the swimmer is stopping"
        if self.last_error and self.paused:
            return ERROR, "stopped", f"paused after solver failure: {self.last_error}"
        if self.broken:
            return ERROR, "stopped", self.broken
        mode = self.gen_peer.get("clock_mode")
        mine = "lockstep" if self.lockstep else "wall"
        if mode is not None and mode != mine and not self.gen_peer.gone:
            return ERROR, "mismatch", (f"clock_mode mismatch: the swimmer is in {mine}, the "
                                       f"field generator in {mode}: nothing moves")
        if self.paused:
            return OK, "paused", "paused"
        if self.watchdog:
            return ERROR, "running", "no field input: field at zero (watchdog)"
        if self.lockstep and self.waiting:
            if self.gen_peer.gone:
                return ERROR, "waiting", ("lockstep: no field samples and no field generator "
                                          f"for {self.timeout:g} s (is it gone?)")
            return OK, "waiting", "lockstep: waiting for field samples"
        return OK, "running", "running"

    def _status(self) -> None:
        if not hasattr(self, "pub_status"):
            return
        lvl, state, msg = self._state()
        self.pub_status.publish(make_status("mml: swimmer", self.get_fully_qualified_name(),
                                            lvl, msg, self._status_values(state)))

    def _status_values(self, state: str) -> dict:
        return {"state": state, "instance": self.instance,
                "clock_mode": "lockstep" if self.lockstep else "wall",
                "sim_time_s": self.sim_ns * 1e-9, "paused": self.paused,
                "publish_clock": bool(self.params.value("publish_clock")),
                "owns_clock": self.owns_clock, "clock_owner": self.clock_owner,
                "field_x_t": float(self.B[0]), "field_y_t": float(self.B[1]),
                "watchdog_active": self.watchdog,
                "input_horizon_s": (self.sim.horizon_ns or 0) * 1e-9,
                "odometry_subscribers": self.pub_odom.get_subscription_count(),
                "frame_subscribers": self.pub_frame.get_subscription_count(),
                "frames": self.stats["frames"]}

    def _repeat_frame(self) -> None:
        """Frame readers are volatile (they get nothing sent before they
        matched): while waiting for input, a frame reader that has matched
        since the newest frame went out gets it again.  A generator ignores
        a frame it has served, so repeating one never changes the run."""
        n = self.pub_frame.get_subscription_count()
        if n > self._frame_readers and self._frame_msg is not None:
            self.pub_frame.publish(self._frame_msg)
        self._frame_readers = n

    def _own_sims(self):
        """The extra swimmers with sims of their own (not a coupled group's)."""
        return [ps for ps in self.passengers if ps.sim is not None]

    def _advance_passengers(self) -> None:
        for ps in self._own_sims():
            if ps.sim.t_ns >= self.sim.t_ns:
                continue
            try:
                outs = ps.sim.advance(self.sim.t_ns)
            except (SolverError, ValueError, np.linalg.LinAlgError) as exc:
                self.stats["solver_failures"] += 1
                self.get_logger().error(f"swimmer {ps.name}: solver failure ({exc}); it is "
                                        "reset to its start")
                outs = ps.sim.reset(ps.initial_state())
            self._publish_passenger(ps, outs)

    def _publish_passenger(self, ps: Passenger, outs) -> None:
        for o in outs:
            if isinstance(o, rig.State):
                ps.pub_seg.publish(posearray_cdr(o.starts, o.angles, o.t_ns))
                ps.pub_odom.publish(make_odometry(o.head, o.yaw, o.v, o.yaw_rate,
                                                  stamp=ns_to_time(o.t_ns)))
            elif isinstance(o, rig.Markers):
                ps.pub_mark.publish(self._markers(o.starts, o.angles, ns_to_time(o.t_ns),
                                                  ps.model.params))

    def _publish_members(self, o) -> None:
        """A coupled group's other swimmers at the instant of the node's own
        state (their parts of the group's state)."""
        ys = self.model.split(o.y)
        if isinstance(o, rig.State):
            dys = self.model.split(o.dy)
        for ps in self.passengers:
            if isinstance(o, rig.State):
                st, an, head, yaw, vc, w = rig.body_state(ps.model, ys[ps.index], dys[ps.index])
                self._publish_passenger(ps, [rig.State(o.t_ns, st, an, head, yaw, vc, w, True)])
            else:
                self._publish_passenger(ps, [rig.Markers(o.t_ns, ps.model.segment_starts(
                    ys[ps.index]), ps.model.segment_angles(ys[ps.index]))])

    def _solver_failure(self, exc) -> None:
        self.stats["solver_failures"] += 1
        self.last_error = str(exc)
        self._status()
        self.get_logger().error(f"solver failure ({exc}); swimmer reset, physics paused")
        self._publish(self.sim.reset(self._initial_state()))
        self.paused = True
        self._step_target = None

    # -------------------------------------------------------------- outputs
    def _publish(self, outs) -> None:
        for o in outs:
            if self.coupled and isinstance(o, (rig.State, rig.Markers)):
                self._publish_members(o)
            if isinstance(o, rig.State):
                stamp = ns_to_time(o.t_ns)
                self.pub_seg.publish(posearray_cdr(o.starts, o.angles, o.t_ns))
                if o.odometry:
                    self.pub_odom.publish(make_odometry(o.head, o.yaw, o.v, o.yaw_rate, stamp=stamp))
            elif isinstance(o, rig.Odometry):
                self.pub_odom.publish(make_odometry(o.head, o.yaw, o.v, o.yaw_rate,
                                                    stamp=ns_to_time(o.stamp_ns)))
            elif isinstance(o, rig.Markers):
                self.pub_mark.publish(self._markers(o.starts, o.angles, ns_to_time(o.t_ns)))
            elif isinstance(o, rig.Frame):
                self.stats["frames"] += 1
                msg = TimeReference(source="odometry" if o.odom_stamp_ns >= 0 else "none")
                msg.header.stamp = ns_to_time(o.t_ns)
                msg.header.frame_id = names.WORLD_FRAME
                msg.time_ref = ns_to_time(max(o.odom_stamp_ns, 0))
                self.pub_frame.publish(msg)
                self._frame_msg = msg
                self._frame_readers = self.pub_frame.get_subscription_count()

    def _markers(self, starts, angles, stamp, params=None) -> MarkerArray:
        """The body at true scale in ``world``, where the poses and odometry
        are (zoom in: it is ~110 um long)."""
        params = self.model.params if params is None else params
        ends = starts + params.lengths[:, None] * np.stack([np.cos(angles),
                                                                        np.sin(angles)], 1)
        body = Marker(ns="mml_body", id=0, type=Marker.LINE_STRIP, action=Marker.ADD)
        body.header.frame_id = names.WORLD_FRAME
        body.header.stamp = stamp
        body.pose = make_pose(0.0, 0.0, 0.0)
        body.scale.x = 2e-6                 # line width (m)
        body.color = ColorRGBA(r=0.2, g=0.5, b=1.0, a=1.0)
        pts = np.vstack([starts, ends[-1:]])
        body.points = [Point(x=float(px), y=float(py), z=0.0) for px, py in pts]
        head = Marker(ns="mml_body", id=1, type=Marker.SPHERE, action=Marker.ADD)
        head.header = body.header
        c = (starts[0] + ends[0]) / 2
        head.pose = make_pose(c[0], c[1], float(angles[0]))
        d = float(params.lengths[0])
        head.scale.x = head.scale.y = head.scale.z = d
        head.color = ColorRGBA(r=1.0, g=0.6, b=0.1, a=1.0)
        return MarkerArray(markers=[body, head])

    def _publish_diagnostics(self) -> None:
        self._check_clock_owner()
        (w0, s0), (w1, s1) = self._rtf_window[0], self._rtf_window[-1]
        self.rtf_achieved = (s1 - s0) * 1e-9 / (w1 - w0) if w1 > w0 else 0.0
        level, _, msg = self._state()
        if level != OK:
            pass
        elif not self.lockstep and not self.paused and self.rtf_achieved < 0.9 * self.rtf \
                and w1 - w0 > 1.0:
            level, msg = WARN, f"falling behind: real-time factor {self.rtf_achieved:.3g} of {self.rtf}"
            self.warn.warn("behind", msg)
        if level == OK and self.publish_clock and not self.owns_clock:
            level, msg = WARN, f"/clock owned by {self.clock_owner}: not publishing it"
        if level == OK and self.stats["merged"]:
            level, msg = WARN, f"{self.stats['merged']} field commands merged (closer than min_hold_s)"
        if level == OK and self.stats["mode_mismatch"]:
            level, msg = WARN, (f"{self.stats['mode_mismatch']} inputs of the other clock "
                                "mode (a generator in the other clock_mode?)")
        values = {"instance": self.instance, "clock_mode": "lockstep" if self.lockstep else "wall",
                  "sim_time_s": self.sim_ns * 1e-9, "real_time_factor_target": self.rtf,
                  "real_time_factor_achieved": self.rtf_achieved, "paused": self.paused,
                  "waiting_for_input": self.waiting,
                  "input_horizon_s": (self.sim.horizon_ns or 0) * 1e-9,
                  # readers this node's writers have matched (a harness starts a
                  # paused lockstep run once everyone is matched on both sides)
                  "odometry_subscribers": self.pub_odom.get_subscription_count(),
                  "frame_subscribers": self.pub_frame.get_subscription_count(),
                  "clock_owner": self.clock_owner,
                  "watchdog_active": self.watchdog, "field_x_t": float(self.B[0]),
                  "field_y_t": float(self.B[1]), "solver_steps": self.stepper.nsteps,
                  **self.stats}
        self.pub_diag.publish(diagnostic("mml: swimmer", self.get_fully_qualified_name(), level,
                                         msg, values, stamp=ns_to_time(self.sim_ns)))


def main(args=None):
    return run_node(SwimmerNode, args, specs=SPECS, prog="swimmer",
                    about="The simulated magneto-elastic swimmer; owns simulated time (/clock).")


if __name__ == "__main__":
    import sys
    sys.exit(main())
