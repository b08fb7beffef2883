"""The swimmer node's logic without ROS (no rclpy): what the node does with
its inputs, its clock and its state, so that the node only translates
messages (``mml_sim.swimmer_node``).

* inputs: field commands (checked, clamped, counted, each acting at its
  instant; merged when closer than ``min_hold_s``) and sample batches
  (checked, clamped; in lockstep a lost batch stops the loop), watched on
  wall time (wall mode: zero field after ``field_timeout_s``);
* the clock: simulated time follows the wall clock at the real-time factor
  (wall mode), or runs as far as the samples reach (lockstep); pause,
  ``/mml/step``, ``run_until_s``;
* the state: the word and level the status and diagnostics say, and their
  values.

Time is the integer nanosecond clock of :class:`.sim.SwimmerSim`.
"""

from __future__ import annotations

import math
import time

import numpy as np
from mml_msgs_py.geometry import clamp_factors, clamp_norm
from mml_msgs_py.status import ERROR, OK, WARN
from mml_msgs_py.watch import Watchdog

from ..model import SolverError
from .config import SwimmerConfig
from .swimmers import Swimmers

# wall time one tick may spend integrating before it yields
TICK_BUDGET_S = 0.02
# wall mode: a sample batch stamped further ahead of the clock than this is refused
MAX_AHEAD_NS = 10_000_000_000
# lockstep: a gap after the track's end of up to this many sample spacings is
# lost batches (the loop stops); a wider one is a mis-stamped batch (refused)
MAX_LOST_SPACINGS = 200
STATS = ("commands", "rejected_nonfinite", "clamped", "z_ignored", "merged", "late",
         "held_while_paused", "sample_batches", "samples", "rejected_batches", "frames",
         "watchdog_trips", "solver_failures", "resets", "lost_commands", "lost_batches",
         "mode_mismatch")


class Log:
    """Where the rig says things (the node gives its rate-limited logger)."""

    def info(self, text: str) -> None:
        pass

    def warn(self, key: str, text: str) -> None:
        pass

    def error(self, text: str) -> None:
        pass


class SwimmerRig:
    """The swimmer node without ROS: ``cfg`` its configuration, ``log`` where
    it speaks."""

    def __init__(self, cfg: SwimmerConfig, log: Log | None = None, notes=None):
        self.cfg = cfg
        self.log = log or Log()
        self.swimmers = Swimmers(cfg, notes)
        self.sim = self.swimmers.sim
        self.stats = {k: 0 for k in STATS}
        self.input_dog = Watchdog(cfg.field_timeout_s)
        self.watchdog = False
        self.paused = bool(cfg.start_paused)
        self.started = False
        self.step_target = None
        self.broken = ""               # lockstep: the sample stream has a hole (stopped)
        self.last_error = ""
        self.waiting = False
        self.exiting = False
        self._rtf_window = [(time.monotonic(), 0)]
        self.rtf_achieved = 0.0
        self.sync_clock()

    # ------------------------------------------------------------ settings
    @property
    def lockstep(self) -> bool:
        return self.cfg.lockstep

    def reconfigure(self, cfg: SwimmerConfig, changed) -> None:
        old = self.cfg
        self.cfg = cfg
        self.input_dog.timeout = cfg.field_timeout_s
        if self.sim.dims == 3 and any(k.startswith("camera_") for k in changed):
            self.log.error("camera parameters ignored: the swimmer in space (dims 3) "
                           "publishes its ground truth only")
        self.swimmers.reconfigure(cfg, changed)
        if old.real_time_factor != cfg.real_time_factor or "run_until_s" in changed:
            self.sync_clock()

    # ------------------------------------------------------------ the clock
    def sync_clock(self) -> None:
        """Anchor simulated time to the wall clock (after start, pause, rtf change)."""
        self._wall0 = time.time_ns()
        self._sim0_ns = self.sim.now_ns

    def sim_at(self, wall_ns: int) -> int:
        return self._sim0_ns + int(self.cfg.real_time_factor * (wall_ns - self._wall0))

    def _limit(self, wall_ns: int):
        """(limit, start_before) of this tick's advance, or None to stay.

        A /mml/step runs as fast as it can; lockstep runs as far as the
        samples reach, starting no stretch ahead of real_time_factor; wall
        mode runs to the wall clock's simulated time."""
        sim, c = self.sim, self.cfg
        cap = None
        if self.step_target is not None:
            limit = self.step_target
            if self.lockstep and sim.using_track:
                limit = min(limit, sim.horizon_ns)
        elif self.paused:
            return None
        elif self.lockstep:
            limit = sim.horizon_ns
            if limit is None:
                return None
            cap = self.sim_at(wall_ns)
            if cap - sim.now_ns > c.max_advance_ns:     # idle credit: at most max_advance_s
                self._wall0, self._sim0_ns = wall_ns, sim.now_ns + c.max_advance_ns
                cap = self._sim0_ns
            cap += 1                       # a stretch may start at the cap
        else:
            limit = self.sim_at(wall_ns)
            if limit - sim.now_ns > c.max_advance_ns:
                limit = sim.now_ns + c.max_advance_ns
                self._wall0, self._sim0_ns = wall_ns, limit
        if c.run_until_ns is not None:
            limit = min(limit, c.run_until_ns)
        return limit, cap

    def start(self) -> list:
        """The state at t = 0 of every swimmer (and, in lockstep, the frame
        that asks for input)."""
        self.started = True
        self.sync_clock()
        out = self.swimmers.start()
        if self.lockstep:
            out.append(("", self.sim.frame()))
        return out

    def tick(self, wall_ns: int, now: float) -> tuple[list, int | None]:
        """Advance as far as this tick may; (tagged outputs, the limit it ran
        to or None)."""
        self.watch_input(now)
        lim = self._limit(wall_ns) if self.started else None
        self.waiting = self.lockstep and not self.paused and (lim is None or
                                                              lim[0] <= self.sim.t_ns)
        outs: list = []
        if lim is not None and lim[0] > self.sim.t_ns:
            # lockstep: up to the next frame, then back to the executor (the
            # generator and controller answer while the physics goes on)
            try:
                outs = self.swimmers.advance(
                    lim[0], self._member_failure, start_before_ns=lim[1],
                    deadline=now + TICK_BUDGET_S, until_frame=self.lockstep)
            except (SolverError, ValueError, np.linalg.LinAlgError) as exc:
                outs = self._solver_failure(exc) + self.swimmers.advance_members(
                    self._member_failure)
        if self.step_target is not None and self.sim.t_ns >= self.step_target:
            self.step_target = None
        ru = self.cfg.run_until_ns
        if ru is not None and self.sim.t_ns >= ru and not self.paused:
            self.paused = True
            self.log.info(f"paused at run_until_s = {ru * 1e-9:g} s")
        self._rtf_window.append((now, self.sim.t_ns))
        while len(self._rtf_window) > 2 and now - self._rtf_window[0][0] > 2.0:
            self._rtf_window.pop(0)
        return outs, (lim[0] if lim is not None else None)

    def _member_failure(self, name, exc) -> None:
        self.stats["solver_failures"] += 1
        self.log.error(f"swimmer {name}: solver failure ({exc}); it is reset to its start")

    def _solver_failure(self, exc) -> list:
        self.stats["solver_failures"] += 1
        self.last_error = str(exc)
        self.log.error(f"solver failure ({exc}); swimmer reset, physics paused")
        self.paused = True
        self.step_target = None
        return self.swimmers.reset_main(self.swimmers.initial_state(self.cfg))

    # ------------------------------------------------------------ services
    def set_paused(self, paused: bool) -> list:
        """Pause or resume; the start's outputs if this resume starts the run."""
        self.paused = bool(paused)
        out = []
        if not self.paused:
            self.step_target = None
            self.last_error = ""
            if not self.started:
                out = self.start()
            self.sync_clock()
        return out

    def step(self) -> tuple[bool, str, list]:
        """/mml/step: (accepted, message, outputs of a start)."""
        if not self.paused:
            return False, "not paused: pause first (/mml/pause true), then step", []
        out = [] if self.started else self.start()
        base = self.step_target if self.step_target is not None else self.sim.now_ns
        self.step_target = base + self.cfg.step_ns
        self.sync_clock()
        return True, f"stepping to t = {self.step_target * 1e-9:.9f} s", out

    def reset(self) -> list:
        self.stats["resets"] += 1
        return self.swimmers.reset(self.swimmers.initial_state(self.cfg))

    # ------------------------------------------------------------ inputs
    def field(self, x: float, y: float, z: float, at_wall_ns: int | None) -> None:
        """A field command (T); ``at_wall_ns`` when it was received or sent
        (system clock ns; None: act now)."""
        self.stats["commands"] += 1
        B = self._check_field(x, y, z)
        if B is None:
            return
        if self.lockstep:
            # a held field acts now and never moves lockstep time: a steady
            # stream of them means a wall-mode generator on a lockstep rig
            self.stats["mode_mismatch"] += 1
            self.log.warn("mismatch", "a field command on mml/field in lockstep: held from "
                          "now, it does not advance the clock (is the generator in "
                          "clock_mode wall?)")
        timed = not (self.lockstep or self.paused or at_wall_ns is None)
        at = self.sim_at(int(at_wall_ns)) if timed else self.sim.now_ns
        # (paused: every command replaces the held value; nothing merges)
        gap = 1 << 62 if self.paused else self.cfg.min_hold_ns
        used, merged = self.swimmers.command(at, B, gap)
        if timed and used > at and not merged:
            self.stats["late"] += 1            # its instant was integrated already: at once
        if merged and self.paused:
            self.stats["held_while_paused"] += 1
        elif merged:
            self.stats["merged"] += 1
            self.log.warn("merged", "field commands closer than min_hold_s merged "
                          f"({self.stats['merged']} so far)")
        self._input_seen()

    def _check_field(self, x: float, y: float, z: float):
        """The field a command asks for, clamped to the workspace; None if unusable."""
        if not all(math.isfinite(c) for c in (x, y, z)):
            self.stats["rejected_nonfinite"] += 1
            self.log.warn("nan", f"dropped a field command with a non-finite component "
                          f"({x}, {y}, {z})")
            return None
        if self.sim.dims == 3:
            B, over = clamp_norm([x, y, z], self.cfg.b_max_t)
        else:
            if z != 0.0:
                self.stats["z_ignored"] += 1
                self.log.warn("z", f"field z = {z} T ignored: the model is planar (dims 2)")
            B, over = clamp_norm([x, y], self.cfg.b_max_t)
        if over:
            self.stats["clamped"] += 1
            self.log.warn("clamp", f"|B| of ({x:.4g}, {y:.4g}, {z:.4g}) T over the coil limit "
                          f"{self.cfg.b_max_t} T: clamped")
        return B

    def samples(self, t, P, V) -> None:
        """A batch of stamped samples (times ns, positions (K, J), velocities
        or None); ValueError (counted, nothing changed) if it is refused."""
        if self.broken:
            self.stats["rejected_batches"] += 1
            raise ValueError(self.broken)
        try:
            t, B, dB = self._check_batch(t, P, V)
            if self.lockstep:
                self._check_continuous(t)
            elif int(t[0]) > self.sim.now_ns + MAX_AHEAD_NS:
                raise ValueError(f"first sample at {int(t[0]) * 1e-9:.3f} s, more than "
                                 f"{MAX_AHEAD_NS * 1e-9:g} s ahead of the clock "
                                 f"({self.sim.now_ns * 1e-9:.3f} s)")
            self.swimmers.samples(t, B, dB)
        except ValueError:
            self.stats["rejected_batches"] += 1
            raise
        if not self.lockstep:
            self.stats["mode_mismatch"] += 1
            self.log.warn("mismatch", "field samples in clock_mode wall: taken as a track "
                          "from their first stamp (is the generator in lockstep?)")
        self.stats["sample_batches"] += 1
        self.stats["samples"] += len(t)
        self._input_seen()

    def _check_batch(self, t, P, V):
        if not (np.all(np.isfinite(P)) and (V is None or np.all(np.isfinite(V)))):
            self.stats["rejected_nonfinite"] += 1
            raise ValueError("non-finite value")
        k = self.sim.dims
        if k == 2 and P.shape[1] > 2 and np.any(P[:, 2] != 0.0):
            self.stats["z_ignored"] += 1
            self.log.warn("z", "field samples with bz != 0: z ignored (the model is planar)")
        if P.shape[1] < k:                   # (a planar batch: bz = 0)
            P = np.hstack([P, np.zeros((len(P), k - P.shape[1]))])
            V = None if V is None else np.hstack([V, np.zeros((len(V), k - V.shape[1]))])
        B, dB = P[:, :k].copy(), None if V is None else V[:, :k].copy()
        factor, over = clamp_factors(B, self.cfg.b_max_t)
        if np.any(over):
            self.stats["clamped"] += int(over.sum())
            self.log.warn("clamp", f"field samples over the coil limit {self.cfg.b_max_t} T: "
                          "clamped")
            B[over] *= factor[over, None]
            if dB is not None:          # the rate scaled with the value it belongs to
                dB[over] *= factor[over, None]
        return t, B, dB

    def _check_continuous(self, t) -> None:
        """Lockstep: a batch must continue the track where it ends, one
        sample spacing on; a wider gap means a batch was lost (the loop
        stops), a far wider one a mis-stamped batch (refused)."""
        h = self.sim.horizon_ns
        if h is None or len(t) < 2 or not self.sim.track.spacing_ns:
            return
        gap = int(t[0]) - h
        spacing = max(int(t[1] - t[0]), self.sim.track.spacing_ns)
        if gap > MAX_LOST_SPACINGS * spacing:
            raise ValueError(f"first sample at {int(t[0]) * 1e-9:.6f} s, {gap * 1e-9:.3f} s "
                             "after the track's end: mis-stamped")
        if gap > 1.5 * spacing:
            why = (f"samples missing between {h * 1e-9:.6f} s and {int(t[0]) * 1e-9:.6f} s "
                   "(a batch was lost)")
            self.broken = why + ": the lockstep loop stops here (restart the swimmer)"
            self.log.error(self.broken)
            raise ValueError(why)

    def _input_seen(self) -> None:
        if self.input_dog.feed(time.monotonic()) or self.watchdog:
            self.watchdog = False
            self.log.info("field input resumed")

    def watch_input(self, now: float) -> bool:
        """Wall mode: no field command or sample batch for field_timeout_s
        of wall time -> the field is zero from now (the coils' safe state).
        True when it tripped just now."""
        if self.lockstep or not self.input_dog.check(now) or self.watchdog:
            return False
        self.watchdog = True
        self.stats["watchdog_trips"] += 1
        self.swimmers.command(self.sim.now_ns, np.zeros(self.sim.dims), 0)
        self.log.error(f"no field input for {self.cfg.field_timeout_s} s: field at zero "
                       "(the coils' safe state)")
        return True

    # ------------------------------------------------------------ the state
    def state(self, generator_mode: str | None = None,
              generator_gone: bool = False) -> tuple[int, str, str]:
        """(level, state word, message) of the swimmer now, given what its
        generator says (its clock_mode; whether its heartbeat stopped)."""
        if self.exiting:
            return OK, "exiting", "the swimmer is stopping"
        if self.last_error and self.paused:
            return ERROR, "stopped", f"paused after solver failure: {self.last_error}"
        if self.broken:
            return ERROR, "stopped", self.broken
        mine = self.cfg.clock_mode
        if generator_mode is not None and generator_mode != mine and not generator_gone:
            return ERROR, "mismatch", (f"clock_mode mismatch: the swimmer is in {mine}, the "
                                       f"field generator in {generator_mode}: nothing moves")
        if self.paused:
            return OK, "paused", "paused"
        if self.watchdog:
            return ERROR, "running", "no field input: field at zero (watchdog)"
        if self.lockstep and self.waiting:
            if generator_gone:
                return ERROR, "waiting", ("lockstep: no field samples and no field generator "
                                          f"for {self.cfg.field_timeout_s:g} s (is it gone?)")
            return OK, "waiting", "lockstep: waiting for field samples"
        return OK, "running", "running"

    def health(self, level: int, msg: str) -> tuple[int, str]:
        """The diagnostics' level and message: the state's, or a WARN for what
        is worth knowing while all runs (falling behind, merged commands,
        inputs of the other clock mode)."""
        (w0, s0), (w1, s1) = self._rtf_window[0], self._rtf_window[-1]
        self.rtf_achieved = (s1 - s0) * 1e-9 / (w1 - w0) if w1 > w0 else 0.0
        rtf = self.cfg.real_time_factor
        if level != OK:
            return level, msg
        if not self.lockstep and not self.paused and self.rtf_achieved < 0.9 * rtf and \
                w1 - w0 > 1.0:
            text = f"falling behind: real-time factor {self.rtf_achieved:.3g} of {rtf}"
            self.log.warn("behind", text)
            return WARN, text
        if self.stats["merged"]:
            return WARN, f"{self.stats['merged']} field commands merged (closer than min_hold_s)"
        if self.stats["mode_mismatch"]:
            return WARN, (f"{self.stats['mode_mismatch']} inputs of the other clock mode (a "
                          "generator in the other clock_mode?)")
        return OK, msg

    def values(self) -> dict:
        """What the status and the diagnostics report of the physics."""
        B = self.sim.field
        return {"clock_mode": self.cfg.clock_mode, "sim_time_s": self.sim.t_ns * 1e-9,
                "paused": self.paused, "field_x_t": float(B[0]), "field_y_t": float(B[1]),
                "field_z_t": float(B[2]) if len(B) > 2 else 0.0,
                "watchdog_active": self.watchdog,
                "input_horizon_s": (self.sim.horizon_ns or 0) * 1e-9,
                "waiting_for_input": self.waiting}
