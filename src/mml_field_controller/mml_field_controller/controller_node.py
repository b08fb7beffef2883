"""``ros2 run mml_field_controller controller``: closed-loop waypoint follower.

Subscribes mml/head/odom, takes waypoints from the ``waypoints`` parameter
(flat [x0, y0, x1, y1, ...] in metres) or mml/waypoints (nav_msgs/Path in
``world``; an empty one stops), and commands the field's mean axis on
mml/heading (std_msgs/Float64, rad) and mml/heading/stamped
(geometry_msgs/Vector3Stamped: the unit axis, stamped with the odometry it
answers -- what the generator's lockstep waits for).  NaN / a zero axis
means "field off": sent when there is nothing to do or feedback is stale
(no odometry for feedback_timeout_s of ROS time or of wall time: a frozen
clock cannot keep the field on).

What the law needs to know about the rig it reads from the rig itself: the
swimmer's pivot offset from its latched design (mml/swimmer/design) and the
averaging window, one field period, from the generator's latched waveform
(mml/field/waveform).  A value set by hand wins, with a warning when it
disagrees.  Progress is latched on mml/controller/status.
"""

from __future__ import annotations

import json
import math
import numbers
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Vector3Stamped
from nav_msgs.msg import Odometry, Path
from rclpy.node import Node
from std_msgs.msg import Float64, String

from mml_msgs_py import names, qos
from mml_msgs_py.convert import odometry_to_np
from mml_msgs_py.geometry import axis_of_heading
from mml_msgs_py.node_utils import (ERROR, OK, WARN, Parameters, PeerWatch, RateLimited, Spec,
                                    StartupError, diagnostic, run_node, steady_clock, time_to_ns)
from mml_msgs_py.status import STATUS_HZ, make_status, new_instance
from mml_sim.model import ChainModel
from mml_sim.model.params import SwimmerParams, table1
from mml_sim.model.rigid import pivot_offset

from .guidance import LAWS, Guidance, GuidanceSettings, check_waypoints
from .mpc import MPC, MPCSettings
from .policy import observe
from .tracking import distance_to_polyline

# used until the rig has announced itself (and said so): Table 1 at 8 Hz
FALLBACK_PIVOT_M = pivot_offset(table1())
FALLBACK_AVERAGE_S = 0.125
FALLBACK_LATENCY_S = 0.16
# a hand-set value further than this (relative) from the announced one warns
MISMATCH_REL = 0.02
# frames a Path may be given in ("" = world: there is no TF here)
ACCEPTED_FRAMES = (names.WORLD_FRAME, "")
# a law module that has not finished importing after this long is refused (s)
LAW_IMPORT_TIMEOUT_S = 20.0
# odometry stamped further ahead of the newest than this is refused (s)
MAX_ODOM_JUMP_S = 60.0


def _flat_waypoints(v) -> list:
    """The waypoints parameter as a flat list of numbers ([0.0] and [] = none)."""
    if v is None or isinstance(v, (str, bytes, bool, int, float)):
        raise ValueError(f"expected a list of numbers, got {v!r}")
    v = list(v)
    if any(isinstance(x, (bool, str, bytes)) for x in v):
        raise ValueError("expected a list of numbers")
    return [] if v == [0.0] else [float(x) for x in v]


SPECS = {
    "waypoints": Spec([0.0], "flat list x0, y0, x1, y1, ... (m, world frame); [0.0] or an "
                      "empty list = none (stops: field off, state idle)", dynamic=True),
    "max_waypoints": Spec(1000, "the most waypoints a path may have (a longer one is refused)",
                          1, 100000),
    "workspace_radius_m": Spec(5e-3, "coil workspace: waypoints farther than this from the "
                               "world origin are refused (m)", 1e-6, 1.0),
    "tolerance_m": Spec(5e-6, "arrival tolerance on the cycle-averaged head position (m)", 1e-9, 1e-2),
    "law": Spec("corner", "guidance law: corner (the pivot rounds each corner on the arc "
                "tangent to both legs at the pivot offset, so the head stays on the path and "
                "arrives facing the next leg), lookahead (line of sight per leg: the head "
                "swings out at corners), mpc (model-predictive: chooses the heading over a "
                "receding horizon by simulating the announced swimmer in the announced field, "
                "mml_field_controller.mpc), or python:module.function -- any callable "
                "f(observation) -> heading (rad), with the learning environment's observation "
                "(mml_field_controller.learning.observe)", read_only=True,
                check=lambda v: _check_law(v)),
    "lookahead_m": Spec(10e-6, "pursuit distance along the path (corner) or the leg "
                        "(lookahead) (m)", 1e-9, 1e-2),
    "turn_rate_rad_s": Spec(0.5, "limit on the commanded heading's turn rate (rad/s)", 1e-3, 100.0),
    "average_s": Spec(-1.0, "window of the cycle average (s); -1 = one period of the "
                      "generator's frequency (mml/field/waveform)", -1.0, 100.0,
                      check=lambda v: None if v == -1.0 or v >= 1e-3 else
                      "must be -1 (from the generator) or >= 1e-3 s"),
    "pivot_offset_m": Spec(-1.0, "head centre -> swimmer's centre of rotation along the body "
                           "(m); -1 = from the swimmer's design (mml/swimmer/design)", -1.0, 1e-2,
                           check=lambda v: None if v == -1.0 or v >= 0.0 else
                           "must be -1 (from the swimmer) or >= 0 m"),
    "mpc_horizon_m": Spec(50e-6, "law mpc: each plan looks as far ahead as the swimmer swims "
                          "this far at its straight speed (m), ...", 1e-6, 1e-2),
    "mpc_horizon_s": Spec(8.0, "law mpc: ... but at most this long, after the latency (s)",
                          0.25, 30.0),
    "mpc_step_s": Spec(1.0, "law mpc: time between decisions (s; each costs ~0.5 s of CPU "
                       "with the default horizon)", 0.05, 10.0),
    "latency_s": Spec(-1.0, "law mpc: command -> field delay (s); -1 = the generator's lead_s "
                      "(mml/field/waveform)", -1.0, 10.0,
                      check=lambda v: None if v == -1.0 or v >= 0.0 else
                      "must be -1 (from the generator) or >= 0 s"),
    "waypoint_timeout_s": Spec(120.0, "skip a waypoint not reached in this time (s)", 0.1, 1e6),
    "feedback_timeout_s": Spec(1.0, "field off when no odometry for this long (s, ROS time "
                               "or wall time, whichever passes first)", 0.01, 3600.0),
    "rate_hz": Spec(20.0, "rate of the watchdog / diagnostics check (Hz)", 0.1, 1000.0),
}


def _load_law(v: str):
    """The callable of ``python:module.function``.  A module that fails at
    import in any way (an exception, ``sys.exit()``) or has not finished
    importing after LAW_IMPORT_TIMEOUT_S is a ValueError, not a crash or a
    hang of the node."""
    import importlib
    import threading
    mod, _, fn = v[len("python:"):].rpartition(".")
    if not mod or not fn:
        raise ValueError(f"{v!r}: expected python:module.function")
    out: dict = {}

    def load():
        try:
            out["module"] = importlib.import_module(mod)
        except BaseException as exc:  # noqa: BLE001 - a user's module: anything can happen
            out["error"] = exc

    th = threading.Thread(target=load, daemon=True, name="law-import")
    th.start()
    th.join(LAW_IMPORT_TIMEOUT_S)
    if th.is_alive():
        raise ValueError(f"{v!r}: importing {mod} did not finish within "
                         f"{LAW_IMPORT_TIMEOUT_S:g} s")
    if "error" in out:
        exc = out["error"]
        raise ValueError(f"{v!r}: cannot load ({type(exc).__name__}: {exc})") from None
    f = getattr(out["module"], fn, None)
    if f is None:
        raise ValueError(f"{v!r}: {mod} has no {fn!r}")
    if not callable(f):
        raise ValueError(f"{v!r}: not callable")
    return f


def _check_law(v) -> str | None:
    if v in LAWS:
        return None
    if isinstance(v, str) and v.startswith("python:"):
        try:
            _load_law(v)
        except ValueError as exc:
            return str(exc)
        return None
    return f"{v!r} is not one of {list(LAWS)} or python:module.function"


def _check_path(points, node, radius_m=None, tolerance_m=None, max_n=None) -> str | None:
    """Why the controller would refuse this path (None: it takes it)."""
    par = node.get_parameter
    max_n = par("max_waypoints").value if max_n is None else max_n
    if len(points) > max_n:
        return f"{len(points)} waypoints, more than max_waypoints ({max_n})"
    try:
        check_waypoints(points, par("workspace_radius_m").value if radius_m is None else radius_m,
                        par("tolerance_m").value if tolerance_m is None else tolerance_m)
    except ValueError as exc:
        return str(exc)
    return None


def _check_wp_param(node):
    def check(v):
        try:
            wp = _flat_waypoints(v)
        except ValueError as exc:
            return str(exc)
        if not wp:
            return None
        if len(wp) % 2:
            return "needs an even number of values (x0, y0, x1, y1, ...)"
        return _check_path(np.reshape(wp, (-1, 2)), node)
    return check


def _check_against_path(node, name):
    """A run-time change of the workspace, the tolerance or the cap must
    still admit the path being followed (else it is refused)."""
    def check(v):
        ctl = node if isinstance(node, ControllerNode) else None
        wp = getattr(getattr(ctl, "guidance", None), "waypoints", np.zeros((0, 2)))
        if ctl is None or len(wp) == 0 or ctl.state != "following":
            return None
        why = _check_path(wp, node, **{name: v})
        return None if why is None else f"the path being followed would be refused: {why}"
    return check


class ControllerNode(Node):
    def __init__(self, **kwargs):
        super().__init__("controller", **kwargs)
        # (the waypoints' check reads the workspace radius: every parameter is
        # declared before the start-up values are checked)
        from dataclasses import replace
        specs = dict(SPECS)
        specs["waypoints"] = replace(SPECS["waypoints"], check=_check_wp_param(self))
        for name, key in (("workspace_radius_m", "radius_m"), ("tolerance_m", "tolerance_m"),
                          ("max_waypoints", "max_n")):
            specs[name] = replace(SPECS[name], check=_check_against_path(self, key))
        self.params = Parameters(self, specs, self._on_change)
        self.instance = new_instance()
        law = self.params.value("law")
        try:
            self.python_law = _load_law(law) if law.startswith("python:") else None
        except ValueError as exc:
            raise StartupError(f"parameter law: {exc}") from None
        self.law_error = ""
        self.law_errors = 0
        self.warn = RateLimited(self.get_logger())
        self.design: dict | None = None
        self.waveform: dict | None = None
        self.mismatch = ""
        self.mode_warning = ""
        self.guidance = Guidance(self._settings())
        self._planner_key = None
        self.state = "idle"
        self._track = self._new_track()
        self.paths = 0                 # paths accepted (parameter or topic)
        self.rejected_paths = 0
        self.last_rejection = ""
        wp = _flat_waypoints(self.params.value("waypoints"))
        if wp:
            self._follow(np.reshape(wp, (-1, 2)), None, "parameter")
        self.last_odom_t = None
        self.last_odom_wall = None
        self._last_stamp = None
        self._last_stamp_ns = -1
        self.refused_odometry = 0
        self.swimmer_restarts = 0
        self._last_answer = None       # the newest stamped heading, repeated for late readers
        self._heading_readers = 0
        self.stale = False
        self.pub = self.create_publisher(Float64, names.HEADING, qos.COMMAND)
        self.pub_stamped = self.create_publisher(Vector3Stamped, names.HEADING_STAMPED,
                                                 qos.LOCKSTEP)
        self.pub_diag = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, qos.DIAGNOSTICS)
        self.pub_status = self.create_publisher(DiagnosticStatus, names.STATUS, qos.STATUS)
        self.create_subscription(Odometry, names.HEAD_ODOM, self._on_odom, qos.STATE)
        self.create_subscription(Path, names.WAYPOINTS, self._on_path, qos.READER)
        self.create_subscription(String, names.DESIGN, self._on_design, qos.LATCHED)
        self.create_subscription(String, names.WAVEFORM, self._on_waveform, qos.LATCHED)
        # the swimmer's heartbeat: feedback is stale when it goes (in
        # lockstep, odometry comes only as fast as the loop runs)
        self.swimmer = PeerWatch(self, names.SWIMMER_STATUS,
                                 self.params.value("feedback_timeout_s"))
        self._steady = steady_clock()
        self.timer = self.create_timer(1.0 / self.params.value("rate_hz"), self._check,
                                       clock=self._steady)
        self.diag_timer = self.create_timer(1.0, self._diagnostics, clock=self._steady)
        self.status_timer = self.create_timer(1.0 / STATUS_HZ, self._status, clock=self._steady)
        self._status()

    # ------------------------------------------------------------ settings
    def _settings(self) -> GuidanceSettings:
        v = self.params.values()
        return GuidanceSettings(v["tolerance_m"], v["lookahead_m"], v["turn_rate_rad_s"],
                                self._average_s(v), v["waypoint_timeout_s"], self._pivot_m(v),
                                v["law"] if v["law"] in LAWS else "corner")

    def _pivot_m(self, v) -> float:
        told = self.design.get("pivot_offset_m") if self.design else None
        if v["pivot_offset_m"] >= 0:
            self._compare("pivot_offset_m", v["pivot_offset_m"], told, "the swimmer's design")
            return v["pivot_offset_m"]
        self._clear("pivot_offset_m")
        return float(told) if told is not None else FALLBACK_PIVOT_M

    def _average_s(self, v) -> float:
        f = self.waveform.get("frequency_hz") if self.waveform else None
        told = 1.0 / float(f) if f else None
        if v["average_s"] > 0:
            self._compare("average_s", v["average_s"], told, "one period of the generator's field")
            return v["average_s"]
        self._clear("average_s")
        return told if told is not None else FALLBACK_AVERAGE_S

    def _compare(self, name, given, told, what) -> None:
        if told is None:
            return
        if abs(given - told) > MISMATCH_REL * abs(told):
            self.mismatch = f"{name} = {given:.6g} differs from {what} ({told:.6g})"
            self.get_logger().warn(f"{self.mismatch}: steering with the value set by hand")
        else:
            self._clear(name)

    def _clear(self, name) -> None:
        if self.mismatch.startswith(name):
            self.mismatch = ""

    def _retune(self) -> None:
        self.guidance.s = self._settings()
        self._build_planner()

    def _build_planner(self) -> None:
        """law mpc: the planner on the announced swimmer and field (rebuilt
        when either changes); without both, none (field off, WARN)."""
        v = self.params.values()
        if v["law"] != "mpc":
            return
        key = None
        if self.design and self.waveform and "params" in self.design:
            lat = v["latency_s"] if v["latency_s"] >= 0 else \
                float(self.waveform.get("lead_s", FALLBACK_LATENCY_S))
            key = (json.dumps(self.design["params"], sort_keys=True),
                   self.waveform["b_par_t"], self.waveform["b_perp_t"],
                   self.waveform["frequency_hz"], v["turn_rate_rad_s"], v["mpc_horizon_s"],
                   v["mpc_step_s"], lat, v["mpc_horizon_m"], v["tolerance_m"])
        if key == self._planner_key:
            return
        self._planner_key = key
        if key is None:
            self.guidance.planner = None
            return
        try:
            model = ChainModel(SwimmerParams.from_dict(self.design["params"]))
            planner = MPC(model, float(key[1]), float(key[2]), float(key[3]), key[4],
                          MPCSettings(horizon_s=key[5], step_s=key[6], latency_s=key[7],
                                      horizon_m=key[8], tolerance_m=key[9]))
        except (ValueError, KeyError, TypeError) as exc:
            self.warn.warn("mpc", f"law mpc: cannot model the rig ({exc}): field off")
            self.guidance.planner = None
            return
        self.guidance.planner = planner
        self.get_logger().info(f"law mpc: planning on {self.design.get('name', '?')} at "
                               f"{key[3]:g} Hz, horizon {planner.horizon_s:.3g} s every {key[6]:g} s, "
                               f"latency {key[7]:g} s")

    def _on_design(self, msg: String) -> None:
        try:
            d = json.loads(msg.data)
            pv = float(d["pivot_offset_m"])
            if not (math.isfinite(pv) and pv >= 0):
                raise ValueError("pivot_offset_m must be finite and >= 0")
        except (ValueError, KeyError, TypeError) as exc:
            self.warn.warn("design", f"swimmer design ignored: {exc}")
            return
        self.design = d
        self._retune()
        self.get_logger().info(f"swimmer design: {d.get('name', '?')}, pivot offset "
                               f"{self.guidance.s.pivot_offset_m * 1e6:.2f} um")

    def _on_waveform(self, msg: String) -> None:
        try:
            w = json.loads(msg.data)
            f = float(w["frequency_hz"])
            if not (math.isfinite(f) and f > 0):
                raise ValueError("frequency_hz must be finite and > 0")
        except (ValueError, KeyError, TypeError) as exc:
            self.warn.warn("waveform", f"field waveform ignored: {exc}")
            return
        self.waveform = w
        self._retune()
        self.mode_warning = "" if w.get("mode") == "steer" else (
            f"the field generator is in mode {w.get('mode')!r}, not steer: it does not "
            "follow this controller")
        if self.mode_warning:
            self.warn.warn("mode", self.mode_warning)

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    # ------------------------------------------------------------ waypoints
    @staticmethod
    def _new_track() -> dict:
        """Online tracking figures of a path: its start, now, sum of squares,
        samples, maximum."""
        return {"start": None, "now": math.nan, "sq": 0.0, "n": 0, "max": 0.0}

    def _track_step(self) -> None:
        """Cross-track error of the cycle-averaged head against the path
        (start -> waypoints), now, RMS and maximum since the path came: the
        tracking figures of mml_field_controller.tracking, online."""
        g = self.guidance
        avg = g.averaged()
        if avg is None or self.state != "following" or len(g.waypoints) == 0:
            return
        tr = self._track
        if tr["start"] is None:
            tr["start"] = avg.copy()
        poly = np.vstack([tr["start"], g.waypoints])
        d = float(distance_to_polyline(avg, poly)[0])
        tr["now"] = d
        tr["sq"] += d * d
        tr["n"] += 1
        tr["max"] = max(tr["max"], d)

    def _follow(self, pts, t, source: str) -> None:
        self._track = self._new_track()
        self.guidance.set_waypoints(pts, t)
        self.paths += 1
        self.state = "following"
        self.get_logger().info(f"new path of {len(pts)} waypoints ({source})")
        self._status()

    def _stop(self, why: str) -> None:
        self.guidance.waypoints = np.zeros((0, 2))
        self.guidance.index = 0
        self.paths += 1
        self.state = "idle"
        self.get_logger().info(f"stopped ({why}): field off")
        self._command(math.nan, self._last_stamp)
        self._status()

    def _refuse(self, why: str) -> None:
        self.rejected_paths += 1
        self.last_rejection = why
        self.warn.warn("path", f"rejected {names.WAYPOINTS}: {why}")
        self._status()

    def _on_change(self, changed):
        self._retune()
        self.swimmer.dog.timeout = self.params.value("feedback_timeout_s")
        if "waypoints" in changed:
            wp = _flat_waypoints(changed["waypoints"])
            if wp:
                self._follow(np.reshape(wp, (-1, 2)), self._now(), "parameter")
            else:
                self._stop("empty waypoints parameter")

    def _on_path(self, msg: Path):
        frames = {msg.header.frame_id} | {p.header.frame_id for p in msg.poses}
        bad = sorted(f for f in frames if f not in ACCEPTED_FRAMES)
        if bad:
            self._refuse(f"frame {bad[0]!r}: waypoints must be in {names.WORLD_FRAME!r} "
                         "(there is no TF here)")
            return
        if not msg.poses:
            self._stop("empty path")
            return
        cap = self.params.value("max_waypoints")
        if len(msg.poses) > cap:
            self._refuse(f"{len(msg.poses)} waypoints, more than max_waypoints ({cap})")
            return
        pts = [(p.pose.position.x, p.pose.position.y) for p in msg.poses]
        why = _check_path(pts, self)
        if why:
            self._refuse(why)
            return
        self._follow(pts, self._now(), "topic")

    # ------------------------------------------------------------ the loop
    def _on_odom(self, msg: Odometry):
        o = odometry_to_np(msg)
        if not (np.all(np.isfinite(o["xy"])) and math.isfinite(o["yaw"])):
            self.warn.warn("odom", "non-finite odometry ignored")
            return
        stamp = time_to_ns(msg.header.stamp)
        if stamp <= self._last_stamp_ns:
            if stamp == 0 and self._last_stamp_ns > 0:
                self._swimmer_restarted()
            else:
                self.refused_odometry += 1
                self.warn.warn("odom", f"odometry stamped {stamp * 1e-9:.6f} s, not after the "
                               f"newest ({self._last_stamp_ns * 1e-9:.6f} s): refused "
                               f"({self.refused_odometry} so far)")
                return
        if self._last_stamp_ns >= 0 and stamp - self._last_stamp_ns > MAX_ODOM_JUMP_S * 1e9:
            self.refused_odometry += 1
            self.warn.warn("odom", f"odometry stamped {stamp * 1e-9:.3f} s, more than "
                           f"{MAX_ODOM_JUMP_S:g} s after the newest: refused")
            return
        self._last_stamp_ns = stamp
        self._last_stamp = msg.header.stamp
        self.last_odom_t = self._now()
        self.last_odom_wall = time.monotonic()
        if self.stale:
            self.stale = False
            self.get_logger().info("feedback back: resuming")
        before = (self.guidance.index, self.state)
        h = self.guidance.update(stamp * 1e-9, o["xy"], o["yaw"])
        self._track_step()
        if self.python_law is not None and h is not None:
            h = self._ask_python_law(o)
        if h is None and self.state == "following" and self.guidance.done:
            self.state = "done"
            self.get_logger().info(f"all waypoints done: reached {len(self.guidance.reached)}, "
                                   f"skipped {len(self.guidance.skipped)}")
        if (self.guidance.index, self.state) != before:
            self._status()
        self._command(math.nan if h is None else float(h), msg.header.stamp)

    def _ask_python_law(self, o) -> float | None:
        """The loaded law's heading for this odometry; a law that raises or
        answers NaN/inf puts the field in its safe state (off) with an ERROR
        status, and the node lives on (the next odometry asks again)."""
        g = self.guidance
        obs = observe(o["xy"], o["yaw"], g.waypoints, g.index)
        try:
            got = self.python_law(obs)
            if isinstance(got, (bool, str, bytes)) or not isinstance(got, numbers.Real):
                raise TypeError(f"returned {got!r}, not a number (rad)")
            h = float(got)
            if not math.isfinite(h):
                raise ValueError(f"returned {h}")
        except BaseException as exc:  # noqa: BLE001 - a user's law (even sys.exit) must
            #                            not take the node down
            self.law_errors += 1
            if not self.law_error:
                self.get_logger().error(f"law {self.params.value('law')}: {exc}: field off")
            self.law_error = f"law failed ({exc}): field off"
            self._status()
            return None
        if self.law_error:
            self.law_error = ""
            self.get_logger().info("law answers again")
            self._status()
        return h

    def _command(self, heading: float, stamp) -> None:
        """The heading on both topics (NaN / zero axis = off)."""
        self.pub.publish(Float64(data=heading))
        m = Vector3Stamped()
        if stamp is not None:
            m.header.stamp = stamp
        m.header.frame_id = names.WORLD_FRAME
        m.vector.x, m.vector.y = axis_of_heading(heading)
        self.pub_stamped.publish(m)
        self._last_answer = m

    def _check(self):
        """On the steady clock: stale when either ROS time or wall time has
        gone feedback_timeout_s without odometry; the newest answer again
        for a heading reader that matched since (its reader is volatile)."""
        n = self.pub_stamped.get_subscription_count()
        if n > self._heading_readers and self._last_answer is not None:
            self.pub_stamped.publish(self._last_answer)
        self._heading_readers = n
        why = self._stale_why()
        if why and not self.stale:
            self.stale = True
            self.get_logger().warn(f"{why}: field off until feedback returns")
            self._status()
        if self.stale:
            # stamped with the last odometry: "off" answers nothing new, so a
            # lockstep generator never takes it for the answer to a later frame
            self._command(math.nan, self._last_stamp)

    def _stale_why(self) -> str:
        """Why feedback is stale now ("" = it is not).  The swimmer's
        heartbeat gone, always; otherwise odometry overdue by
        feedback_timeout_s of ROS or wall time -- except where odometry is
        not expected: a paused swimmer, or one in lockstep (it publishes
        only as fast as the loop runs, and waits for this controller)."""
        sw = self.swimmer
        limit = self.params.value("feedback_timeout_s")
        if sw.check():
            return f"no status from the swimmer for {limit:g} s"
        if sw.get("state") == "exiting":
            return "the swimmer has stopped"
        if self.last_odom_t is None:
            return ""
        if sw.seen and (sw.get("state") in ("paused", "waiting")
                        or sw.get("clock_mode") == "lockstep"):
            # (the heartbeat says it lives; the clock of the odometry stands)
            self.last_odom_wall = time.monotonic()
            self.last_odom_t = self._now()
            return ""
        if self._now() - self.last_odom_t > limit or \
                time.monotonic() - self.last_odom_wall > limit:
            return "no odometry"
        return ""

    def _swimmer_restarted(self) -> None:
        """Odometry from t = 0 again: a new swimmer.  Its path starts over."""
        self.swimmer_restarts += 1
        self._last_stamp_ns = -1
        wp = self.guidance.waypoints.copy()
        self.guidance = Guidance(self._settings())
        self._planner_key = None
        self._build_planner()
        self.get_logger().info("the swimmer restarted (odometry from t = 0): "
                               + ("the path starts over" if len(wp) else "idle"))
        if len(wp) and self.state in ("following", "done"):
            self._follow(wp, None, "restart")

    def before_shutdown(self) -> None:
        """SIGINT / SIGTERM: the field off (a NaN heading) before the node goes."""
        from rclpy.duration import Duration
        self.state = "idle"
        self._command(math.nan, self._last_stamp)
        self._status()
        for pub in (self.pub, self.pub_status):
            try:
                pub.wait_for_all_acked(Duration(seconds=0.5))
            except Exception:  # noqa: BLE001 - going down anyway
                pass

    # ------------------------------------------------------------ reporting
    def _values(self) -> dict:
        g = self.guidance
        avg = g.averaged()
        target = g.waypoints[g.index] if g.index < len(g.waypoints) else None
        dist = float(np.hypot(*(avg - target))) if avg is not None and target is not None \
            else math.nan
        tr = self._track
        return {"state": self.state, "paths": self.paths, "waypoint_index": g.index,
                "law": self.params.value("law"), "law_errors": self.law_errors,
                "cross_track_m": tr["now"], "cross_track_rms_m":
                math.sqrt(tr["sq"] / tr["n"]) if tr["n"] else math.nan,
                "cross_track_max_m": tr["max"] if tr["n"] else math.nan,
                "waypoints": len(g.waypoints), "reached": len(g.reached),
                "skipped": len(g.skipped), "distance_m": dist,
                "rejected_paths": self.rejected_paths, "last_rejection": self.last_rejection,
                "x_avg_m": float(avg[0]) if avg is not None else math.nan,
                "y_avg_m": float(avg[1]) if avg is not None else math.nan,
                "pivot_offset_m": g.s.pivot_offset_m, "average_s": g.s.average_s,
                "design": (self.design or {}).get("name", ""),
                "feedback": "stale" if self.stale else "ok", "instance": self.instance,
                "clock_mode": self.swimmer.get("clock_mode", "unknown"),
                "swimmer_state": self.swimmer.get("state", "unknown"),
                "refused_odometry": self.refused_odometry,
                "swimmer_restarts": self.swimmer_restarts,
                "heading_subscribers": self.pub_stamped.get_subscription_count(),
                **self._mpc_values()}

    def _mpc_values(self) -> dict:
        """law mpc: decisions so far and their solve time (wall clock)."""
        if self.params.value("law") != "mpc":
            return {}
        pl = self.guidance.planner
        sv = np.array(pl.solve_s[-200:]) if pl is not None and pl.solve_s else np.zeros(0)
        return {"mpc_decisions": len(pl.solve_s) if pl is not None else 0,
                "mpc_solve_median_s": float(np.median(sv)) if sv.size else math.nan,
                "mpc_solve_max_s": float(sv.max()) if sv.size else math.nan,
                "mpc_step_s": self.params.value("mpc_step_s")}

    def _level(self):
        if self.law_error:
            return ERROR, self.law_error
        if self.stale:
            return ERROR, "stale feedback: field off"
        if self.mismatch:
            return WARN, self.mismatch
        if self.mode_warning and self.state == "following":
            return WARN, self.mode_warning
        if self.params.value("law") == "mpc" and self.guidance.planner is None and \
                self.state == "following":
            return WARN, ("law mpc: waiting for the swimmer's design and the field's waveform "
                          "(field off)")
        if self.swimmer.get("state") == "paused" and self.state == "following":
            return OK, "following (the swimmer is paused)"
        return OK, self.state

    def _status(self) -> None:
        """The latched progress (mml/controller/status), and the heartbeat
        the generator watches: on every change and STATUS_HZ of wall time."""
        if not hasattr(self, "pub_status"):
            return
        lvl, msg = self._level()
        self.pub_status.publish(make_status("mml: controller", self.get_fully_qualified_name(),
                                            lvl, msg, self._values()))

    def _diagnostics(self):
        lvl, msg = self._level()
        self.pub_diag.publish(diagnostic("mml: controller", self.get_fully_qualified_name(),
                                         lvl, msg, self._values()))
        self._status()


def main(args=None):
    return run_node(ControllerNode, args, specs=SPECS, prog="controller",
                    about="Closed-loop waypoint follower: steers the field's mean axis.")


if __name__ == "__main__":
    import sys
    sys.exit(main())
