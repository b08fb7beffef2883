"""The swimmer of the rig without ROS: simulated clock, input, events, outputs.

One implementation serves the swimmer node (wall or lockstep clock) and the
offline closed loop (``mml_field_controller.loop``), so both integrate the
same stretches of time with the same input and give the same numbers.

Time is an integer nanosecond clock.  The input is either

* a held field (``command(t_ns, B)``: from t_ns on, B; a jump there), what a
  ``geometry_msgs/Vector3`` on ``mml/field`` gives, or
* a :class:`~mml_sim.fields.SampleTrack` of stamped samples (``samples``),
  what the generator sends in lockstep; the input is known up to its newest
  sample (``horizon_ns``), and each batch's last sample is a *frame*: when
  the clock gets there the swimmer reports it (:class:`Frame`), which is how
  the generator knows when to send more.

``advance(limit_ns)`` integrates from event to event -- input changes,
frames, outputs (state at ``publish_period_ns``, camera exposures and
deliveries; markers go out with the first state at or after they are due,
so the drawing rate never changes the numbers) -- never across one, and returns what is due at each, in
time order.  Where the input is smooth the integration continues across
events without a restart; a wall-clock ``deadline`` may end a call between
two steps, and the next call resumes exactly where it stopped.
"""

from __future__ import annotations

import bisect
import math
from time import monotonic as _monotonic
from dataclasses import dataclass

import numpy as np

from mml_msgs_py.clock import seconds_to_ns

from ..fields import Constant, LinearGradient, SampleTrack
from ..model import ChainModel, Stepper
from ..model.tracking import Camera

__all__ = ["State", "Odometry", "Frame", "Markers", "SwimmerSim", "MAX_STEPS"]

# attempted steps for one stretch between two events before the solver
# counts as stalled (a healthy stretch takes 1-20)
MAX_STEPS = 20000


@dataclass(frozen=True)
class State:
    """The body at t_ns: segment start points (N, 2), angles (N,), and the
    head's centre, angle and velocity (the ground-truth odometry); ``y`` and
    ``dy`` the whole model's state and velocity (SI; for a group of coupled
    swimmers, all of theirs: :func:`body_state` of each part)."""
    t_ns: int
    starts: np.ndarray
    angles: np.ndarray
    head: np.ndarray
    yaw: float
    v: np.ndarray
    yaw_rate: float
    odometry: bool       # True: this state is also the odometry (no camera)
    y: np.ndarray | None = None
    dy: np.ndarray | None = None
    # in space (the 3D chain): starts (N, 3), head (3,) and v (3,) are 3D,
    # angles and yaw the headings of the axes' projections on the x-y plane,
    # and these carry the orientations: each segment's unit quaternion
    # (N, 4, scalar last), the head's, and its angular velocity (3,)
    quaternions: np.ndarray | None = None
    head_q: np.ndarray | None = None
    w: np.ndarray | None = None


def body_state(model, y: np.ndarray, dy: np.ndarray):
    """One swimmer's (starts (N, 2), angles (N,), head centre, yaw, head
    centre velocity, yaw rate) from its state y and velocity dy (SI); for
    the 3D chain see :func:`body_state_3d`."""
    if getattr(model, "dims", 2) == 3:
        return body_state_3d(model, y, dy)[:6]
    th, w = float(y[2]), float(dy[2])
    l2 = model.params.lengths[0] / 2
    vc = dy[:2] + l2 * w * np.array([-math.sin(th), math.cos(th)])
    return (model.segment_starts(y), model.segment_angles(y), model.head_center(y), th, vc, w)


def body_state_3d(model, y: np.ndarray, dy: np.ndarray):
    """body_state of the 3D chain: (starts (N, 3), headings (N,), head centre
    (3,), the head's heading, head centre velocity (3,), the head's yaw rate,
    segment quaternions (N, 4), the head's, its angular velocity (3,))."""
    q = model.segment_quaternions(y)
    q0 = q[0]
    dq0 = np.asarray(dy, dtype=float)[3:7]
    # w = 2 dq q* (the vector part; q of unit norm)
    qc = q0 * np.array([-1.0, -1.0, -1.0, 1.0])
    w = 2.0 * (qc[3] * dq0[:3] + dq0[3] * qc[:3] + np.cross(dq0[:3], qc[:3]))
    e0 = model.segment_axes(y)[0]
    vc = np.asarray(dy, dtype=float)[:3] + np.cross(w, 0.5 * model.params.lengths[0] * e0)
    ang = model.segment_angles(y)
    return (model.segment_starts(y), ang, model.head_center(y), float(ang[0]), vc, float(w[2]),
            q, q0, w)


@dataclass(frozen=True)
class Odometry:
    """A camera measurement, published at t_ns, stamped ``stamp_ns`` (exposure)."""
    t_ns: int
    stamp_ns: int
    head: np.ndarray
    yaw: float
    v: np.ndarray
    yaw_rate: float


@dataclass(frozen=True)
class Frame:
    """The clock reached t_ns; ``odom_stamp_ns`` is the stamp of the newest
    odometry published so far (-1: none)."""
    t_ns: int
    odom_stamp_ns: int


@dataclass(frozen=True)
class Markers:
    t_ns: int
    starts: np.ndarray
    angles: np.ndarray
    y: np.ndarray | None = None


class SwimmerSim:
    """The swimmer, its input and its outputs on a nanosecond clock."""

    def __init__(self, model: ChainModel, y0=None, *, rtol: float = 1e-4,
                 method: str = "radau", publish_period_ns: int = 10_000_000,
                 marker_period_ns: int = 0, camera: Camera | None = None,
                 gradient_t_per_m=None):
        if publish_period_ns <= 0:
            raise ValueError(f"publish_period_ns: must be > 0, got {publish_period_ns!r}")
        # a field gradient about the origin (the coil centre): the input is
        # then B(t) + G x, each magnetic segment feels it where it is
        # (fields.LinearGradient; either core of a chain model takes it)
        self.gradient = None
        if gradient_t_per_m is not None and np.any(np.asarray(gradient_t_per_m) != 0):
            LinearGradient(Constant(0.0), gradient_t_per_m)      # checks it
            if getattr(model, "dense", False):
                raise ValueError("a field gradient integrates on a chain model (not with the "
                                 "hydrodynamic interactions)")
            self.gradient = np.array(gradient_t_per_m, dtype=float)
        self._gfield = (None, None)
        self.model = model
        # the swimmer this sim reports (the first of a coupled group)
        self.body = getattr(model, "swimmers", [model])[0]
        self._own = (lambda y: model.split(y)[0]) if hasattr(model, "split") else (lambda y: y)
        self.y0 = model.straight_state() if y0 is None else model.check_state(y0, "y0")
        self.stepper = Stepper(model, self.y0, 0.0, rtol=rtol, method=method)
        # the field's components: 2 for the planar models, 3 for the 3D chain
        self.dims = getattr(model, "dims", 2)
        if self.dims == 3 and camera is not None:
            raise ValueError("camera: the camera model is planar (the 3D chain publishes its "
                             "ground truth)")
        self.t_ns = 0
        self.publish_period_ns = int(publish_period_ns)
        self.marker_period_ns = int(marker_period_ns)
        self.camera = camera
        if camera is not None:
            camera.reset(0.0)
        self.hold = np.zeros(self.dims)
        self.track = SampleTrack(self.dims)
        self.using_track = False
        self._changes: list[tuple[int, int, str, np.ndarray | None]] = []   # (t, seq, kind, B)
        self._seq = 0
        self._frames: list[int] = []
        self._jump = True
        self._partial = False
        self.odom_stamp_ns = -1
        self._next_pub_ns = 0
        self._next_marker_ns = 0
        # set to a list to log every input change as (t_ns, "hold", B) or (t_ns, "track", None)
        self.input_log: list | None = None

    # ------------------------------------------------------------- inputs
    @property
    def now_ns(self) -> int:
        """The earliest instant a new input can act at: the clock, or just
        past where a stretch cut short by a deadline stopped."""
        if self._partial:
            return max(self.t_ns, int(math.ceil(self.stepper.t * 1e9)))
        return self.t_ns

    def command(self, t_ns: int, B, min_gap_ns: int = 0) -> tuple[int, bool]:
        """Hold B (T, 2 components; 3 for the 3D chain) from t_ns on -- or from the earliest
        instant still open: not before now_ns, nor before a command given
        earlier (inputs act in the order they came).  A command less than
        ``min_gap_ns`` after a held value that has not acted yet replaces it
        (its instant kept).  Returns (the instant used, whether it merged)."""
        last = self._changes[-1] if self._changes else None
        t = max(int(t_ns), self.now_ns, last[0] if last is not None else 0)
        B = np.asarray(B, dtype=float)[:self.dims].copy()
        if last is not None and last[2] == "hold" and t - last[0] < min_gap_ns:
            self._changes[-1] = (last[0], last[1], "hold", B)
            return last[0], True
        self._add_change(t, "hold", B)
        return t, False

    def samples(self, times_ns, B, dB=None) -> None:
        """Stamped samples after the horizon (ValueError, nothing changed, if
        not); the input follows the track from the first one, and the last
        one is a frame."""
        t, b, d = SampleTrack.check(times_ns, B, dB, self.dims)
        if t[0] < self.now_ns:
            raise ValueError(f"samples: first time {int(t[0])} ns is before the clock "
                             f"{self.now_ns} ns")
        self.track.extend(t, b, d)
        # switch to the track only where the held field would act otherwise:
        # a switch is a stretch boundary, so one too many would make the
        # numbers depend on when the batch arrived
        last = self._changes[-1][2] if self._changes else ("track" if self.using_track else "hold")
        if last == "hold":
            self._add_change(int(t[0]), "track", None)
        bisect.insort(self._frames, int(t[-1]))

    @property
    def horizon_ns(self) -> int | None:
        """Where the sample input ends (None before any sample)."""
        return self.track.horizon_ns

    def _add_change(self, t: int, kind: str, B) -> None:
        self._seq += 1
        bisect.insort(self._changes, (t, self._seq, kind, B))

    @property
    def field(self) -> np.ndarray:
        """The field acting now (T)."""
        if self.using_track:
            return self.track.value(self.t_ns * 1e-9)
        return self.hold

    # -------------------------------------------------------------- state
    def reset(self, y0=None) -> list:
        """Back to the straight start (time is kept); the state at once."""
        if y0 is not None:
            self.y0 = self.model.check_state(y0, "y0")
        self.stepper.reset(self.y0, self.t_ns * 1e-9)
        self._partial = False
        self._jump = True
        if self.camera is not None:
            self.camera.reset(self.t_ns * 1e-9)
        return self.outputs(force=True)

    def set_rtol(self, rtol: float) -> None:
        """A new integrator tolerance: the integrator restarts here."""
        st = self.stepper
        st.rtol, st.atol = rtol, rtol * 1e-3
        st.reset(st.y, st.t)
        self._jump = True

    def set_camera(self, camera: Camera | None) -> None:
        self.camera = camera
        if camera is not None:
            camera.reset(self.now_ns * 1e-9)

    # -------------------------------------------------------------- time
    def next_event_ns(self, limit_ns: int) -> int:
        # (markers ride on state instants: drawing never cuts the integration)
        nxt = min(limit_ns, self._next_pub_ns)
        if self.camera is not None:
            nxt = min(nxt, int(self.camera.next_event() * 1e9) + 1)
        if self._changes:
            nxt = min(nxt, self._changes[0][0])
        if self._frames:
            nxt = min(nxt, self._frames[0])
        return max(nxt, self.t_ns + 1)

    def _apply_changes(self) -> None:
        while self._changes and self._changes[0][0] <= self.t_ns:
            _, _, kind, B = self._changes.pop(0)
            if self.input_log is not None:
                self.input_log.append((self.t_ns, kind, B))
            if kind == "hold":
                if self.using_track or not np.array_equal(B, self.hold):
                    self._jump = True
                self.hold, self.using_track = B, False
            else:
                if not self.using_track:
                    self._jump = True
                self.using_track = True

    def advance(self, limit_ns: int, *, start_before_ns: int | None = None,
                deadline: float | None = None, max_steps: int = MAX_STEPS,
                until_frame: bool = False) -> list:
        """Integrate towards ``limit_ns``, event by event; returns the outputs
        due on the way (State, Odometry, Frame, Markers), in time order.

        A stretch starts only while the clock is before ``start_before_ns``
        (a rate cap that never cuts a stretch); past ``deadline``
        (time.monotonic s) the call returns between two steps and the next
        one resumes.  ``until_frame``: return right after a frame, so that
        it can go out at once (the loop answers while the swimmer goes on).
        SolverError (from the integrator, or after
        ``max_steps`` steps without reaching the next event) leaves the clock
        where the stretch started.
        """
        out: list = [] if self._partial else self.outputs()     # what is due already
        first = True
        while self.t_ns < limit_ns:
            if start_before_ns is not None and not self._partial and self.t_ns >= start_before_ns:
                break
            # the deadline between stretches too (a short stretch may take
            # one step, and the integrator checks it only between steps)
            if deadline is not None and not first and _monotonic() > deadline:
                break
            first = False
            self._apply_changes()
            nxt = self.next_event_ns(limit_ns)
            field = self.track if self.using_track else self.hold
            if self.gradient is not None:
                self.stepper.advance_field(nxt * 1e-9, self._spatial(field), jump=self._jump,
                                           deadline=deadline, max_steps=max_steps)
            elif self.using_track:
                self.stepper.advance_field(nxt * 1e-9, field, jump=self._jump,
                                           deadline=deadline, max_steps=max_steps)
            else:
                self.stepper.advance_to(nxt * 1e-9, field, jump=self._jump or None,
                                        deadline=deadline, max_steps=max_steps)
            self._jump = False
            if self.stepper.t < nxt * 1e-9:
                self._partial = True               # the deadline: resume next call
                break
            self._partial = False
            self.stepper.t = nxt * 1e-9             # exactly on the integer clock
            self.t_ns = nxt
            if self.using_track:
                self.track.drop_before(self.t_ns)
            new = self.outputs()
            out += new
            if until_frame and any(isinstance(o, Frame) for o in new):
                break
        return out

    def _spatial(self, base):
        """The input with the gradient: one LinearGradient per input object
        (each held command is its own array; the track is one all along)."""
        key, wave = self._gfield
        if key is not base:
            b = Constant(base[0], base[1]) if isinstance(base, np.ndarray) else base   # (planar)
            wave = LinearGradient(b, self.gradient)
            self._gfield = (base, wave)
        return wave

    # ------------------------------------------------------------- outputs
    def outputs(self, force: bool = False) -> list:
        """What is due at the current instant (all of it with ``force``)."""
        ns = self.t_ns
        y_all = self.stepper.y
        y = self._own(y_all)
        out: list = []
        cam = self.camera
        if cam is not None:
            t = ns * 1e-9
            if cam.expose_due(t):
                cam.expose(t, self.body.head_center(y), float(y[2]))
            for m in cam.deliver(t):
                stamp = seconds_to_ns(m.t)
                self.odom_stamp_ns = max(self.odom_stamp_ns, stamp)
                out.append(Odometry(ns, stamp, m.xy, m.yaw, m.v, m.yaw_rate))
        pub_due = force or ns >= self._next_pub_ns
        mark_due = bool(self.marker_period_ns) and pub_due and (force or ns >= self._next_marker_ns)
        if pub_due or mark_due:
            dy_all = self.stepper.velocity
            extra = {}
            if self.dims == 3:
                starts, angles, head, th, vc, w, qs, q0, w3 = body_state_3d(
                    self.body, y, self._own(dy_all))
                extra = {"quaternions": qs, "head_q": q0, "w": w3}
            else:
                starts, angles, head, th, vc, w = body_state(self.body, y, self._own(dy_all))
            if pub_due:
                self._next_pub_ns = ns + self.publish_period_ns
                if cam is None:
                    self.odom_stamp_ns = max(self.odom_stamp_ns, ns)
                out.append(State(ns, starts, angles, head, th, vc, w, cam is None,
                                 y_all, dy_all, **extra))
            if mark_due:
                self._next_marker_ns = ns + self.marker_period_ns
                out.append(Markers(ns, starts, angles, y_all))
        while self._frames and self._frames[0] <= ns:
            self._frames.pop(0)
            out.append(Frame(ns, self.odom_stamp_ns))
        return out

    def frame(self) -> Frame:
        """A frame at the current instant (the first one, that starts a lockstep run)."""
        return Frame(self.t_ns, self.odom_stamp_ns)
