"""The field generator's logic without ROS (no rclpy): the waveform source,
the coils, the lockstep emitter, the heading rules and the one safety rule
(docs/interfaces.md, *Safety*), so that the node only translates messages
(``mml_field_controller.field_generator_node``).

What the core asks the node to send comes back as events:
``("field", B)`` (wall mode: a Vector3 on mml/field), ``("samples", times,
B, dB)`` (lockstep: a batch on mml/field/samples) and ``("coils", t_ns)``
(with a coil model: setpoints, currents and the field they make, read from
``core.coils`` when sent).  Peers are objects with ``check(now)``,
``seen``, ``gone`` and ``get(key)`` (the node's
:class:`mml_msgs_py.node_utils.PeerWatch`)."""

from __future__ import annotations

import collections
import math
import time

import numpy as np
from mml_msgs_py.status import ERROR, OK, WARN
from mml_msgs_py.watch import Watchdog

from .coil import CoilLimits, FieldSource, SampleEmitter, SourceSettings
from .coilsys import CoilDriver, load_coilset
from .config import GeneratorConfig

# wall mode, with a coil model: coil state out at most this often (wall Hz)
COIL_STATE_HZ = 100.0
# wall mode: a stamped heading more than this far ahead of the swimmer's clock
# (its status; it comes 10 times a second) is refused (s of simulated time)
MAX_AHEAD_S = 60.0


def make_coils(cfg: GeneratorConfig):
    """The coils: ideal limits, or a coil system driven in time."""
    if cfg.coil_model == "ideal":
        return CoilLimits(cfg.b_max_t, cfg.slew_rate_t_per_s)
    return CoilDriver(load_coilset(cfg.coil_model))


def source_settings(cfg: GeneratorConfig) -> SourceSettings:
    return SourceSettings(cfg.mode, cfg.b_par_t, cfg.b_perp_t, cfg.frequency_hz, cfg.t_max_s,
                          cfg.heading_rad, tuple(float(c) for c in cfg.conical_axis), cfg.dims)


def make_emitter(cfg: GeneratorConfig, coils) -> SampleEmitter:
    """The lockstep output of a generator so configured (source time from 0)."""
    src = FieldSource(source_settings(cfg), 0.0, stop_ramp_s=cfg.stop_ramp_s)
    return SampleEmitter(src, coils, sample_period_ns=cfg.sample_period_ns,
                         lead_ns=cfg.lead_ns, batch_ns=cfg.batch_ns)


class _Alive:
    """A peer that is always there (the offline loop's, or none to watch)."""
    seen, gone = False, False

    def check(self, now=None) -> bool:
        return False

    def get(self, key, default=None):
        return default


class GeneratorCore:
    """The generator: ``cfg``; ``swimmer`` and ``controller`` its peers;
    ``ros_now_ns()`` ROS time (ns), ``use_sim_time`` whether that follows /clock."""

    def __init__(self, cfg: GeneratorConfig, ros_now_ns, use_sim_time: bool = False, log=None,
                 swimmer=None, controller=None):
        self.cfg = cfg
        self.ros_now_ns = ros_now_ns
        self.sim_time = use_sim_time
        self.log = log
        self.swimmer = swimmer or _Alive()
        self.controller = controller or _Alive()
        self.coils = make_coils(cfg)
        self.driver = isinstance(self.coils, CoilDriver)
        self._new_source()
        self.published = self.rejected_headings = self.late_frames = self.frames = 0
        self.zero_batches = self.restarts = self.fault_trips = 0
        self.refused = collections.Counter()
        self.frames_waiting: collections.deque = collections.deque()
        self._served_ns = -1
        self.faults: dict[str, str] = {}
        self.answer_late = ""
        self.heading_dog = Watchdog(cfg.heading_timeout_s)
        self.clock_heard = not use_sim_time
        self._clock_seen = (None, time.monotonic())
        self.last_t = None
        self._coil_wall = 0.0
        self._safe_wall = None
        self._safe_stamp_ns = 0

    def ros_now(self) -> float:
        return self.ros_now_ns() * 1e-9

    def _say(self, level: str, *text) -> None:
        if self.log is not None:
            getattr(self.log, level)(*text)

    def _new_source(self) -> None:
        """The waveform source (and in lockstep its emitter) from scratch."""
        c = self.cfg
        if c.lockstep:
            self.emitter = make_emitter(c, self.coils)
            self.source = self.emitter.source
        else:
            self.emitter = None
            self.source = FieldSource(source_settings(c), self.ros_now(),
                                      stop_ramp_s=c.stop_ramp_s)

    def source_now(self) -> float:
        """The source's present: ROS time, or in lockstep the newest sample sent."""
        return max(self.emitter.sent_ns, 0) * 1e-9 if self.cfg.lockstep else self.ros_now()

    def reconfigure(self, cfg: GeneratorConfig) -> None:
        self.cfg = cfg
        self.source.update(source_settings(cfg), self.source_now())
        self.coils.set(cfg.b_max_t, cfg.slew_rate_t_per_s)
        self.heading_dog.timeout = cfg.heading_timeout_s

    @property
    def steer(self) -> bool:
        return self.source.s.mode == "steer"

    # ------------------------------------------------------------- headings
    def _refuse(self, reason: str, text: str) -> None:
        self.rejected_headings += 1
        self.refused[reason] += 1
        self._say("warn", "heading", f"heading refused ({text}); {self.rejected_headings} so far")

    def heading(self, theta: float) -> None:
        """mml/heading (wall mode): NaN = off (it fades: stop_ramp_s)."""
        if math.isinf(theta):
            self._refuse("not_finite", f"{theta}: NaN means off, inf is invalid")
            return
        self.heading_dog.feed(time.monotonic())
        # (kept during a fault too: the output is zero then, and this is the
        # heading when the fault clears)
        self.source.set_heading(theta, self.ros_now())

    def stamped_heading(self, stamp: int, theta: float, elevation: float = 0.0) -> bool:
        """mml/heading/stamped: the answer to the odometry stamped ``stamp``
        (its axis' heading and, used with ``dims`` 3, elevation); True when
        it may let waiting frames go (lockstep: :meth:`serve`)."""
        if self.cfg.lockstep:
            em = self.emitter
            # an answer can only be to odometry the swimmer has published,
            # and the swimmer never runs past the samples sent
            if stamp > max(em.sent_ns, 0):     # (before any sample: the state at 0)
                self._refuse("future", f"stamped {stamp * 1e-9:.6f} s, after every sample "
                             f"sent ({em.sent_ns * 1e-9:.6f} s)")
                return False
            if stamp < em.answered_ns:
                self._refuse("past", f"stamped {stamp * 1e-9:.6f} s, before the newest answer "
                             f"({em.answered_ns * 1e-9:.6f} s)")
                return False
            self.heading_dog.feed(time.monotonic())
            if stamp == em.answered_ns:
                return False                # the controller's repeat for a late reader
            em.heading(stamp, theta, elevation)
            if self.answer_late:
                self.answer_late = ""
                self._say("info", "the controller answers again")
            return True
        # (the stamp is the odometry's: simulated time, which the swimmer's
        # status gives, or ROS time with use_sim_time)
        sim = self.swimmer.get("sim_time_s")
        bound = float(sim) + MAX_AHEAD_S if sim is not None else \
            (self.ros_now() + MAX_AHEAD_S if self.sim_time else math.inf)
        if stamp * 1e-9 > bound:
            self._refuse("future", f"stamped {stamp * 1e-9:.3f} s, ahead of the swimmer's clock")
            return False
        self.heading_dog.feed(time.monotonic())
        self.source.set_heading(theta, self.ros_now(), elevation)
        return False

    def odometry(self, stamp_ns: int, x: float, y: float) -> None:
        """With a coil model: the head's position, where the field is made."""
        if self.cfg.lockstep:
            self.emitter.position(stamp_ns, (x, y))
        else:
            self.coils.set_point((x, y, 0.0))

    # ------------------------------------------------------------- lockstep
    def frame(self, t_ns: int, odom_stamp_ns: int) -> None:
        """A swimmer's frame (queued; :meth:`serve` answers it)."""
        if t_ns == 0 and self._served_ns > 0:
            self._swimmer_restarted()
        newest = self.frames_waiting[-1][0] if self.frames_waiting else self._served_ns
        if t_ns <= newest:
            return          # a frame repeated for a late reader: already had
        em = self.emitter
        if em.sent_ns >= 0 and t_ns > em.sent_ns:
            # a swimmer's clock stops where the samples end: no frame lies beyond
            self.refused["future_frame"] += 1
            self._say("warn", "frame", f"a frame stamped {t_ns * 1e-9:.6f} s, after every sample "
                      f"sent ({em.sent_ns * 1e-9:.6f} s): refused")
            return
        if em.sent_ns < 0 < t_ns:
            # a swimmer already under way (this generator restarted): its
            # clock is adopted, the samples continue from its frame
            em.sent_ns = t_ns
            self._say("info", f"lockstep: joining a swimmer at {t_ns * 1e-9:.6f} s")
        self.frames_waiting.append((t_ns, odom_stamp_ns, time.monotonic()))

    def controller_restarted(self, old=None, new=None) -> None:
        """A new controller cannot answer odometry it never saw: the frames
        waiting for answers are served with the field off (at once, not
        after ack_timeout_s), and it answers the next ones."""
        if self.cfg.lockstep and self.frames_waiting:
            self.frames_waiting = collections.deque((t, s, -math.inf)
                                                    for t, s, _ in self.frames_waiting)
            self._say("info", "a new controller: the waiting frames go out with the field off")

    def _swimmer_restarted(self) -> None:
        """A new swimmer (its clock starts at 0 again): the lockstep output
        starts over with it (the coils keep their state)."""
        self.restarts += 1
        self.frames_waiting.clear()
        self._served_ns = -1
        self._new_source()
        self._say("info", "lockstep: a new swimmer (its clock restarted at 0): the samples "
                  "start over")

    def serve(self, has_reader: bool = True) -> list:
        """Answer the waiting frames in order, each once its heading is in
        (never while a fault holds the field off); their events."""
        out: list = []
        if self.faults or not self.frames_waiting or not has_reader:
            return out      # (no reader: the swimmer's volatile reader has not matched yet)
        timeout = self.cfg.ack_timeout_s
        while self.frames_waiting and not self.faults:
            t_ns, stamp, wall = self.frames_waiting[0]
            if not self.emitter.ready(stamp):
                if time.monotonic() - wall < timeout:
                    return out
                # overdue: served with the field off, never with a stale heading
                self.late_frames += 1
                self.answer_late = (f"no answer to the odometry at {stamp * 1e-9:.3f} s within "
                                    f"{timeout:g} s: frame served with the field off")
                self._say("error", self.answer_late)
                self.source.set_heading(math.nan)
                self.emitter.forget_headings()
            self.frames_waiting.popleft()
            self._served_ns = t_ns
            self.frames += 1
            for times, B, dB in self.emitter.on_frame(t_ns, stamp):
                out += self._batch(times, B, dB)
        return out

    def _batch(self, times, B, dB) -> list:
        self.published += len(times)
        return [("samples", times, B, dB)] + ([("coils", int(times[-1]))] if self.driver else [])

    # ------------------------------------------------------------- wall mode
    def clock(self) -> None:
        """/clock was heard (use_sim_time): ROS time exists."""
        self.clock_heard = True

    def tick(self) -> list:
        """Wall mode, every output period: the waveform at ROS time, the coils
        run the ROS time since the last tick."""
        if not self.clock_heard:
            return []
        t_ns = self.ros_now_ns()
        t = t_ns * 1e-9
        dt = 0.0 if self.last_t is None else max(0.0, t - self.last_t)
        self.last_t = t
        want = np.zeros(self.source.dims) if self.faults else self.source(t)
        B = self.coils.apply(want, dt)
        self.published += 1
        out = [("field", B)]
        if self.driver and time.monotonic() - self._coil_wall >= 1.0 / COIL_STATE_HZ:
            self._coil_wall = time.monotonic()
            out.append(("coils", t_ns))
        return out

    # ---------------------------------------------------------------- safety
    def check_faults(self, now: float, ros_now_ns: int) -> dict[str, str]:
        """What holds the field off now (empty: nothing)."""
        f: dict[str, str] = {}
        sw = self.swimmer
        if sw.check(now):
            f["swimmer"] = (f"no status from the swimmer for {self.cfg.clock_timeout_s:g} s (is "
                            "it gone?): field off")
        elif sw.get("state") == "exiting":
            f["swimmer"] = "the swimmer has stopped: field off"
        mine = self.cfg.clock_mode
        mode = sw.get("clock_mode")
        if mode is not None and mode != mine and "swimmer" not in f:
            f["mismatch"] = (f"clock_mode mismatch: the swimmer is in {mode}, this generator "
                             f"in {mine}: field off")
        if not self.cfg.lockstep and self.sim_time and self.clock_heard:
            seen, since = self._clock_seen
            if ros_now_ns != seen or sw.get("state") == "paused":
                self._clock_seen = (ros_now_ns, now)
            elif now - since > self.cfg.clock_timeout_s:
                f["clock"] = "ROS time has stopped (is the swimmer, which owns /clock, gone?)"
        if self.steer:
            h_over = self.heading_dog.check(now) if self.heading_dog.armed else None
            c_over = self.controller.check(now) if self.controller.seen else None
            known = [x for x in (h_over, c_over) if x is not None]
            if known and all(known):
                f["controller"] = (f"no heading and no status from the controller for "
                                   f"{self.cfg.heading_timeout_s:g} s: field off")
        return f

    def watch(self, now: float, ros_now_ns: int, has_reader: bool = True) -> tuple[list, bool]:
        """The one safety rule, every watch period: (events, whether the
        faults changed)."""
        new = self.check_faults(now, ros_now_ns)
        for key, why in new.items():
            if key not in self.faults:
                self._say("error", why)
        out: list = []
        if new and not self.faults:
            out += self._enter_fault(has_reader)
        for key in set(self.faults) - set(new):
            self._say("info", f"fault cleared: {self.faults[key]}")
        changed = set(new) != set(self.faults)
        self.faults = new
        if self.faults and self.cfg.lockstep:
            out += self._safe_step(now)
        elif not self.faults:
            self._safe_wall = None
            if self.cfg.lockstep:
                out += self.serve(has_reader)      # frames that waited, answers that timed out
        return out, changed

    def _enter_fault(self, has_reader: bool) -> list:
        """The field off at once (no fade); in lockstep one zero batch to
        the swimmer and the coils stepped on wall time from here."""
        self.fault_trips += 1
        self.source.set_heading(math.nan)
        out: list = []
        if self.cfg.lockstep:
            self.emitter.forget_headings()
            self._safe_wall = time.monotonic()
            self._safe_stamp_ns = max(self.emitter.sent_ns, 0)
            if has_reader:
                times, B, dB = self.emitter.zero_batch()
                self.zero_batches += 1
                self.published += len(times)
                out.append(("samples", times, B, dB))
        return out

    def _safe_step(self, now: float) -> list:
        """Lockstep, field off: the amplifiers drive the currents to zero on
        wall time (no samples are asked for), and say so."""
        dt = now - (self._safe_wall or now)
        self._safe_wall = now
        self._safe_stamp_ns += int(dt * 1e9)
        self.coils.apply(np.zeros(3), dt)
        return [("coils", self._safe_stamp_ns)] if self.driver else []

    def stop(self, has_reader: bool) -> list:
        """The generator is going (SIGINT / SIGTERM): the field to zero."""
        self.faults["stopping"] = "the field generator is stopping: field off"
        self.source.set_heading(math.nan)
        out: list = []
        if self.cfg.lockstep:
            if has_reader:
                out.append(("samples", *self.emitter.zero_batch()))
        else:
            out.append(("field", np.zeros(self.source.dims)))
        if self.driver:
            self.coils.reset()
            out.append(("coils", self.ros_now_ns() if not self.cfg.lockstep
                        else max(self.emitter.sent_ns, 0)))
        return out

    # ------------------------------------------------------------- reporting
    def level(self) -> tuple[int, str, str]:
        """(level, state word, message)."""
        if self.faults:
            return ERROR, "off", "; ".join(self.faults.values())
        if self.answer_late:
            return ERROR, "on", self.answer_late
        if self.steer and not math.isfinite(self.source.heading):
            return OK, "off", "steer mode: no heading (field off)"
        if self.swimmer.get("state") == "paused":
            return OK, "on", "the swimmer is paused"
        if self.cfg.lockstep and self.frames_waiting:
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

    def status_values(self) -> dict:
        return {"clock_mode": self.cfg.clock_mode, "mode": self.source.s.mode,
                "faults": ",".join(sorted(self.faults)), "heading_rad": self.source.heading,
                "frames_waiting": len(self.frames_waiting), "coil_model": self.cfg.coil_model,
                # (its watchdogs are armed: it has heard the swimmer, the controller)
                "swimmer_heard": self.swimmer.seen, "controller_heard": self.controller.seen,
                **({"max_current_a": float(np.abs(self.coils.i).max())} if self.driver else {})}

    def diag_values(self) -> dict:
        return {"mode": self.source.s.mode, "clock_mode": self.cfg.clock_mode,
                "faults": ",".join(sorted(self.faults)), "fault_trips": self.fault_trips,
                "published": self.published, "frames": self.frames,
                "late_frames": self.late_frames, "zero_batches": self.zero_batches,
                "swimmer_restarts": self.restarts, "clamped": self.coils.clamped,
                "slew_limited": self.coils.slew_limited,
                "rejected_headings": self.rejected_headings,
                **{f"refused_{k}": n for k, n in sorted(self.refused.items())},
                "heading_rad": self.source.heading, "coil_model": self.cfg.coil_model,
                **self._coil_values()}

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
