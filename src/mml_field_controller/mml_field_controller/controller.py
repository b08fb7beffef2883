"""The controller's logic without ROS (no rclpy): what it learns from the rig
(the swimmer's design, the field's waveform), the path it follows, the law
it asks for a heading on each odometry, its tracking figures, and when its
feedback is stale -- so that the node only translates messages
(``mml_field_controller.controller_node``).

Until the rig has announced itself it steers with the defaults of the
other nodes' configurations: the default swimmer's pivot offset, one
period and the lead of the default generator (said in the status).
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
from mml_msgs_py.announcements import Design, Waveform
from mml_msgs_py.status import ERROR, OK, WARN
from mml_sim.model import ChainModel
from mml_sim.model.params import SwimmerParams
from mml_sim.model.rigid import pivot_offset
from mml_sim.rig.config import SwimmerConfig

from .config import ControllerConfig, GeneratorConfig
from .elevation import Elevation, ElevationSettings
from .guidance import LAWS, Guidance, GuidanceSettings, check_waypoints
from .mpc import MPC, MPCSettings
from .paths import distance_to_polyline
from .policy import LawView, law_arity

# a hand-set value further than this (relative) from the announced one warns
MISMATCH_REL = 0.02
# odometry stamped further ahead of the newest than this is refused (s)
MAX_ODOM_JUMP_S = 60.0


def flat_waypoints(v) -> list:
    """The waypoints parameter as a flat list of numbers ([0.0] and [] = none)."""
    if v is None or isinstance(v, (str, bytes, bool, int, float)):
        raise ValueError(f"expected a list of numbers, got {v!r}")
    v = list(v)
    if any(isinstance(x, (bool, str, bytes)) for x in v):
        raise ValueError("expected a list of numbers")
    return [] if v == [0.0] else [float(x) for x in v]


def path_problem(points, cfg: ControllerConfig) -> str | None:
    """Why a controller so configured refuses this path (None: it takes it);
    points (K, 2), or (K, 3) in space (the height checked too: finite, the
    workspace a ball)."""
    if len(points) > cfg.max_waypoints:
        return f"{len(points)} waypoints, more than max_waypoints ({cfg.max_waypoints})"
    pts = np.asarray(points, dtype=float)
    try:
        if pts.ndim == 2 and pts.shape[1] == 3:
            if not np.all(np.isfinite(pts)):
                raise ValueError("waypoints: every coordinate must be finite")
            far = np.linalg.norm(pts, axis=1) > cfg.workspace_radius_m
            if np.any(far):
                k = int(np.argmax(far))
                raise ValueError(f"waypoint {k} lies outside the workspace (radius "
                                 f"{cfg.workspace_radius_m:g} m)")
            pts = pts[:, :2]
        check_waypoints(pts, cfg.workspace_radius_m, cfg.tolerance_m)
    except ValueError as exc:
        return str(exc)
    return None


class _Track:
    """Online tracking figures of a path: the cross-track distance of the
    cycle-averaged head to start -> waypoints, now, RMS and maximum."""

    def __init__(self):
        self.start, self.now, self.sq, self.n, self.max = None, math.nan, 0.0, 0, 0.0

    def step(self, avg, waypoints) -> None:
        if self.start is None:
            self.start = avg.copy()
        d = float(distance_to_polyline(avg, np.vstack([self.start, waypoints]))[0])
        self.now, self.sq, self.n, self.max = d, self.sq + d * d, self.n + 1, max(self.max, d)

    def values(self) -> dict:
        return {"cross_track_m": self.now,
                "cross_track_rms_m": math.sqrt(self.sq / self.n) if self.n else math.nan,
                "cross_track_max_m": self.max if self.n else math.nan}


class ControllerCore:
    """The controller: ``cfg``; ``swimmer`` the swimmer's heartbeat (an
    object with ``check()``, ``seen``, ``get(key)``); ``python_law`` a loaded
    ``python:`` law or None."""

    def __init__(self, cfg: ControllerConfig, log, swimmer, python_law=None):
        self.cfg = cfg
        self.log = log
        self.swimmer = swimmer
        self.python_law = python_law
        self.law_view = LawView()          # what the python law sees, how its answer reads
        self._law_arity = law_arity(python_law) if python_law is not None else 1
        self._law_reset, self._law_t = True, None
        self.law_error, self.law_errors = "", 0
        self.design: Design | None = None
        self.waveform: Waveform | None = None
        self.mismatch = self.mode_warning = ""
        self.guidance = Guidance(self.settings())
        self._planner_key = None
        self.state = "idle"
        self.track = _Track()
        self.paths = self.rejected_paths = self.refused_odometry = self.swimmer_restarts = 0
        self.last_rejection = ""
        self.last_odom_t = self.last_odom_wall = None
        self.last_stamp_ns = -1
        self.stale = False
        # steering in space (dims 3): the path's heights and its elevation law
        self.climb = None
        self._climb_points = np.zeros((0, 3))
        self.elevation = 0.0

    # ------------------------------------------------------------ settings
    def settings(self) -> GuidanceSettings:
        c = self.cfg
        return GuidanceSettings(c.tolerance_m, c.lookahead_m, c.turn_rate_rad_s,
                                self._average_s(), c.waypoint_timeout_s, self._pivot_m(),
                                c.law if c.law in LAWS else "corner",
                                integral_gain=c.integral_gain, hold=c.hold_station,
                                max_reapproaches=c.max_reapproaches)

    def _pivot_m(self) -> float:
        told = self.design.pivot_offset_m if self.design else None
        if self.cfg.pivot_offset_m >= 0:
            self._compare("pivot_offset_m", self.cfg.pivot_offset_m, told, "the swimmer's design")
            return self.cfg.pivot_offset_m
        self._clear("pivot_offset_m")
        return float(told) if told is not None else pivot_offset(SwimmerConfig().design_params())

    def _average_s(self) -> float:
        told = 1.0 / self.waveform.frequency_hz if self.waveform else None
        if self.cfg.average_s > 0:
            self._compare("average_s", self.cfg.average_s, told,
                          "one period of the generator's field")
            return self.cfg.average_s
        self._clear("average_s")
        return told if told is not None else 1.0 / GeneratorConfig().frequency_hz

    def _compare(self, name, given, told, what) -> None:
        if told is None:
            return
        if abs(given - told) > MISMATCH_REL * abs(told):
            self.mismatch = f"{name} = {given:.6g} differs from {what} ({told:.6g})"
            self.log.warn(name, f"{self.mismatch}: steering with the value set by hand")
        else:
            self._clear(name)

    def _clear(self, name) -> None:
        if self.mismatch.startswith(name):
            self.mismatch = ""

    def reconfigure(self, cfg: ControllerConfig) -> None:
        self.cfg = cfg
        self.retune()

    def retune(self) -> None:
        self.guidance.s = self.settings()
        self._build_planner()

    def _build_planner(self) -> None:
        """law mpc: the planner on the announced swimmer and field (rebuilt
        when either changes); without both, none (field off, WARN)."""
        c = self.cfg
        if c.law != "mpc":
            return
        key = None
        if self.design and self.waveform and self.design.params:
            w = self.waveform
            lat = c.latency_s if c.latency_s >= 0 else w.lead_s
            key = (json.dumps(self.design.params, sort_keys=True), w.b_par_t, w.b_perp_t,
                   w.frequency_hz, c.turn_rate_rad_s, c.mpc_horizon_s, c.mpc_step_s, lat,
                   c.mpc_horizon_m, c.tolerance_m)
        if key == self._planner_key:
            return
        self._planner_key = key
        self.guidance.planner = None
        if key is None:
            return
        try:
            model = ChainModel(SwimmerParams.from_dict(self.design.params))
            planner = MPC(model, float(key[1]), float(key[2]), float(key[3]), key[4],
                          MPCSettings(horizon_s=key[5], step_s=key[6], latency_s=key[7],
                                      horizon_m=key[8], tolerance_m=key[9]))
        except (ValueError, KeyError, TypeError) as exc:
            self.log.warn("mpc", f"law mpc: cannot model the rig ({exc}): field off")
            return
        self.guidance.planner = planner
        self.log.info(f"law mpc: planning on {self.design.name} at {key[3]:g} Hz, horizon "
                      f"{planner.horizon_s:.3g} s every {key[6]:g} s, latency {key[7]:g} s")

    def announced_design(self, d: Design) -> None:
        self.design = d
        self.retune()
        self.log.info(f"swimmer design: {d.name}, pivot offset "
                      f"{self.guidance.s.pivot_offset_m * 1e6:.2f} um")

    def announced_waveform(self, w: Waveform) -> None:
        self.waveform = w
        self.retune()
        self.mode_warning = "" if w.mode == "steer" else (
            f"the field generator is in mode {w.mode!r}, not steer: it does not follow this "
            "controller")
        if self.mode_warning:
            self.log.warn("mode", self.mode_warning)

    # ------------------------------------------------------------ paths
    def follow(self, pts, t, source: str) -> None:
        pts = np.asarray(pts, dtype=float)
        self.climb = None
        if pts.shape[1] == 3:          # in space: the planar law on x-y, the climb apart
            self._climb_points = pts
            pts = pts[:, :2]
        self.track = _Track()
        self.guidance.set_waypoints(pts, t)
        self._new_law_path()
        self.paths += 1
        self.state = "following"
        self.log.info(f"new path of {len(pts)} waypoints ({source})")

    def stop(self, why: str) -> None:
        self.guidance.waypoints = np.zeros((0, 2))
        self.guidance.index = 0
        self.paths += 1
        self.state = "idle"
        self.log.info(f"stopped ({why}): field off")

    def refuse(self, why: str) -> None:
        self.rejected_paths += 1
        self.last_rejection = why
        self.log.warn("path", f"rejected the path: {why}")

    # ------------------------------------------------------------ the loop
    def odometry(self, stamp: int, xy, yaw: float, ros_now: float, head=None,
                 axis=None) -> tuple[bool, float]:
        """One odometry: (taken, heading to send: NaN = off).  Refused
        (counted) when stamped before the newest or far after it; a stamp
        of 0 after later ones is a new swimmer (its path starts over).  In
        space (``dims`` 3) also the head's position ``head`` (3,) and body
        ``axis`` (3,): ``self.elevation`` is then the elevation to send."""
        if stamp <= self.last_stamp_ns:
            if stamp == 0 and self.last_stamp_ns > 0:
                self._swimmer_restarted()
            else:
                self.refused_odometry += 1
                self.log.warn("odom", f"odometry stamped {stamp * 1e-9:.6f} s, not after the "
                              f"newest ({self.last_stamp_ns * 1e-9:.6f} s): refused "
                              f"({self.refused_odometry} so far)")
                return False, math.nan
        if self.last_stamp_ns >= 0 and stamp - self.last_stamp_ns > MAX_ODOM_JUMP_S * 1e9:
            self.refused_odometry += 1
            self.log.warn("odom", f"odometry stamped {stamp * 1e-9:.3f} s, more than "
                          f"{MAX_ODOM_JUMP_S:g} s after the newest: refused")
            return False, math.nan
        self.last_stamp_ns = stamp
        self.last_odom_t, self.last_odom_wall = ros_now, time.monotonic()
        if self.stale:
            self.stale = False
            self.log.info("feedback back: resuming")
        g = self.guidance
        h = g.update(stamp * 1e-9, xy, yaw)
        avg = g.averaged()
        if avg is not None and self.state == "following" and len(g.waypoints):
            self.track.step(avg, g.waypoints)
        if self.python_law is not None and h is not None:
            h = self._ask_python_law(stamp * 1e-9, xy, yaw)
        if self.cfg.dims == 3 and head is not None and self.state == "following":
            if self.climb is None:     # the path's climb starts where the head is now
                self.climb = Elevation(self._climb_points, head, ElevationSettings(
                    self._pivot_m(), period_s=self._average_s()))
            self.elevation = self.climb.update(stamp * 1e-9, head, axis, g.index)
        if h is None and self.state == "following" and g.done:
            self.state = "done"
            self.log.info(f"all waypoints done: reached {len(g.reached)}, skipped "
                          f"{len(g.skipped)}")
        return True, math.nan if h is None else float(h)

    def _new_law_path(self) -> None:
        """A new path (or a restarted swimmer): the python law is told
        ``reset`` on its next call, and its view starts afresh."""
        self.law_view.reset()
        self._law_reset, self._law_t = True, None

    def _ask_python_law(self, t: float, xy, yaw) -> float | None:
        """The loaded law's heading: the law answers an action in [-1, 1]
        for the observation of policy.LawView (and, if it takes two
        arguments, an info dict: t_s, dt_s, reset, waypoint_index).  A law
        that raises (even SystemExit) or answers anything but a number in
        [-1, 1] puts the field in its safe state (off) with an ERROR
        status, and is asked again next time."""
        g = self.guidance
        try:
            obs = self.law_view.observe(g, xy, yaw)
            if self._law_arity == 2:
                info = {"t_s": t, "dt_s": 0.0 if self._law_t is None else t - self._law_t,
                        "reset": self._law_reset, "waypoint_index": g.index}
                got = self.python_law(obs, info)
            else:
                got = self.python_law(obs)
            self._law_reset, self._law_t = False, t
            h = self.law_view.heading(got)
        except BaseException as exc:  # noqa: BLE001 - a user's law must not take the node down
            self.law_errors += 1
            if not self.law_error:
                self.log.error(f"law {self.cfg.law}: {exc}: field off")
            self.law_error = f"law failed ({exc}): field off"
            return None
        if self.law_error:
            self.law_error = ""
            self.log.info("law answers again")
        return h

    def _swimmer_restarted(self) -> None:
        """Odometry from t = 0 again: a new swimmer.  Its path starts over."""
        self.swimmer_restarts += 1
        self.last_stamp_ns = -1
        wp = self.guidance.waypoints.copy()
        if self.cfg.dims == 3 and len(wp) == len(self._climb_points):
            wp = self._climb_points.copy()          # (in space: with the heights)
        self.guidance = Guidance(self.settings())
        self._planner_key = None
        self._build_planner()
        self.log.info("the swimmer restarted (odometry from t = 0): "
                      + ("the path starts over" if len(wp) else "idle"))
        if len(wp) and self.state in ("following", "done"):
            self.follow(wp, None, "restart")

    def stale_why(self, ros_now: float) -> str:
        """Why feedback is stale now ("" = it is not).  The swimmer's
        heartbeat gone, always; otherwise odometry overdue by
        feedback_timeout_s of ROS or wall time -- except where odometry is
        not expected: a paused swimmer, or one in lockstep (it publishes
        only as fast as the loop runs, and waits for this controller)."""
        sw = self.swimmer
        limit = self.cfg.feedback_timeout_s
        if sw.check():
            return f"no status from the swimmer for {limit:g} s"
        if sw.get("state") == "exiting":
            return "the swimmer has stopped"
        if self.last_odom_t is None:
            return ""
        if sw.seen and (sw.get("state") in ("paused", "waiting")
                        or sw.get("clock_mode") == "lockstep"):
            # (the heartbeat says it lives; the clock of the odometry stands)
            self.last_odom_t, self.last_odom_wall = ros_now, time.monotonic()
            return ""
        if ros_now - self.last_odom_t > limit or time.monotonic() - self.last_odom_wall > limit:
            return "no odometry"
        return ""

    def check(self, ros_now: float) -> bool:
        """The watchdog: True when feedback just went stale."""
        why = self.stale_why(ros_now)
        if why and not self.stale:
            self.stale = True
            self.log.warn("stale", f"{why}: field off until feedback returns")
            return True
        return False

    # ------------------------------------------------------------ reporting
    def level(self) -> tuple[int, str]:
        if self.law_error:
            return ERROR, self.law_error
        if self.stale:
            return ERROR, "stale feedback: field off"
        if self.mismatch:
            return WARN, self.mismatch
        if self.mode_warning and self.state == "following":
            return WARN, self.mode_warning
        if self.cfg.law == "mpc" and self.guidance.planner is None and \
                self.state == "following":
            return WARN, ("law mpc: waiting for the swimmer's design and the field's waveform "
                          "(field off)")
        if self.swimmer.get("state") == "paused" and self.state == "following":
            return OK, "following (the swimmer is paused)"
        return OK, self.state

    def values(self) -> dict:
        g = self.guidance
        avg = g.averaged()
        target = g.waypoints[g.index] if g.index < len(g.waypoints) else None
        dist = float(np.hypot(*(avg - target))) if avg is not None and target is not None \
            else math.nan
        return {"state": self.state, "paths": self.paths, "waypoint_index": g.index,
                "law": self.cfg.law, "law_errors": self.law_errors, **self.track.values(),
                "waypoints": len(g.waypoints), "reached": len(g.reached),
                "skipped": len(g.skipped), "reapproaches": len(g.reapproaches),
                "station_keeping": g.station,
                "distance_m": dist,
                "rejected_paths": self.rejected_paths, "last_rejection": self.last_rejection,
                "x_avg_m": float(avg[0]) if avg is not None else math.nan,
                "y_avg_m": float(avg[1]) if avg is not None else math.nan,
                "pivot_offset_m": g.s.pivot_offset_m, "average_s": g.s.average_s,
                "design": self.design.name if self.design else "",
                "feedback": "stale" if self.stale else "ok",
                "clock_mode": self.swimmer.get("clock_mode", "unknown"),
                "swimmer_state": self.swimmer.get("state", "unknown"),
                "refused_odometry": self.refused_odometry,
                "swimmer_restarts": self.swimmer_restarts, **self._mpc_values()}

    def _mpc_values(self) -> dict:
        """law mpc: decisions so far and their solve time (wall clock)."""
        if self.cfg.law != "mpc":
            return {}
        pl = self.guidance.planner
        sv = np.array(pl.solve_s[-200:]) if pl is not None and pl.solve_s else np.zeros(0)
        return {"mpc_decisions": len(pl.solve_s) if pl is not None else 0,
                "mpc_solve_median_s": float(np.median(sv)) if sv.size else math.nan,
                "mpc_solve_max_s": float(sv.max()) if sv.size else math.nan,
                "mpc_step_s": self.cfg.mpc_step_s}
