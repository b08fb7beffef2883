"""The coil system's waveform source and hardware limits (no rclpy).

``FieldSource`` turns a mode and its settings into B(t) using the core's
waveforms (mml_sim.fields: eqs. 11, 13-15), keeping the phase of the
oscillation continuous when the frequency changes.  ``CoilLimits`` applies
what real coils and amplifiers impose: a maximum |B| and a slew rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mml_msgs_py.geometry import clamp_norm
from mml_sim import fields

MODES = ("off", "constant", "oscillating", "rotating", "turn", "steer", "conical")


@dataclass(frozen=True)
class SourceSettings:
    mode: str = "oscillating"
    b_par_t: float = 0.01        # Bx of eq. 11 / B_par of eq. 13 (T)
    b_perp_t: float = 0.01       # By of eq. 11 / B_perp of eq. 13 (T)
    frequency_hz: float = 8.0
    t_max_s: float = 40.0        # slow period of eqs. 14-15
    heading_rad: float = 0.0     # axis of the constant / oscillating modes
    axis: tuple = (1.0, 0.0, 0.0)   # the conical mode's axis (a field in space)
    dims: int = 2                # 3: every mode's field in space (z = 0 in the planar
    #                              ones), and steer mode takes an elevation too

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"mode: one of {MODES}, got {self.mode!r}")
        if self.dims not in (2, 3):
            raise ValueError(f"dims: 2 or 3, got {self.dims!r}")
        fields.Conical(axis=self.axis)          # (checks it: ValueError)
        for name in ("b_par_t", "b_perp_t", "heading_rad"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name}: must be finite")
        for name in ("frequency_hz", "t_max_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be > 0, got {v!r}")


class FieldSource:
    """B(t) for the current mode; settings may change at any time t.  The
    values have 2 components (the plane), or 3 in the conical mode
    (:class:`mml_sim.fields.Conical`: B_axis = b_par_t along ``axis``, a
    part b_perp_t turning about it at frequency_hz: a field in space, for
    the swimmer's ``dims`` 3); ``dims`` says which.

    The oscillation's phase is accumulated, so a change of frequency keeps
    sin(phase) continuous.  Rotating and turn modes measure their slow time
    from the moment the mode was selected.  In steer mode the axis is the
    last heading given; a non-finite heading means "field off".

    ``stop_ramp_s`` > 0: a heading turned off *at a known time* (the
    controller's "done" or "no feedback" answer) fades the whole steered
    field linearly to zero over that long along the last axis, so the
    stroke shrinks and the swimmer comes to rest at its mean position
    instead of wherever its ±10 um stroke was; an off without a time (a
    safety timeout) cuts the field at once.
    """

    def __init__(self, settings: SourceSettings = SourceSettings(), t0: float = 0.0,
                 stop_ramp_s: float = 0.0):
        if not (math.isfinite(stop_ramp_s) and stop_ramp_s >= 0):
            raise ValueError(f"stop_ramp_s: must be finite and >= 0, got {stop_ramp_s!r}")
        self.s = settings
        self._phase0 = 0.0
        self._t_phase = t0
        self._t_mode = t0
        self.heading = math.nan
        self.elevation = 0.0           # steer mode in space: the axis' angle above the plane
        self.stop_ramp_s = float(stop_ramp_s)
        # (time the fade began, its axis (heading, elevation), the field it fades from)
        self._stop = None
        self._wave = self._build()

    def _phase(self, t: float) -> float:
        return self._phase0 + 2 * math.pi * self.s.frequency_hz * (t - self._t_phase)

    def update(self, settings: SourceSettings, t: float) -> None:
        if settings.frequency_hz != self.s.frequency_hz:
            self._phase0 = math.remainder(self._phase(t), 2 * math.pi)
            self._t_phase = t
        if settings.mode != self.s.mode:
            self._t_mode = t
        self.s = settings
        self._wave = self._build()
        if self._stop is not None:           # a fade under way: from the new settings
            t0, axis, _ = self._stop
            self._stop = (t0, axis, self._fade_wave(*axis))

    def set_heading(self, theta: float, t: float | None = None, elevation: float = 0.0) -> None:
        """The steer axis (rad; with ``dims`` 3 also its elevation above the
        plane, rad); NaN = off: faded out over ``stop_ramp_s`` from ``t``
        when given, at once otherwise."""
        theta = float(theta)
        if not math.isfinite(theta) and math.isfinite(self.heading) and \
                self.stop_ramp_s > 0 and t is not None:
            axis = (self.heading, self.elevation)
            self._stop = (float(t), axis, self._fade_wave(*axis))
        elif math.isfinite(theta) or t is None:
            self._stop = None
        self.heading = theta
        if math.isfinite(theta):
            self.elevation = float(elevation) if math.isfinite(elevation) else 0.0

    def _fade_wave(self, axis: float, elevation: float = 0.0):
        """The steered field along a fixed axis, the one a stop fades from."""
        s = self.s
        if s.dims == 3:
            return fields.Steered3D(lambda: axis, lambda: elevation, s.b_par_t, s.b_perp_t,
                                    s.frequency_hz, self._phase0)
        return fields.Steered(lambda tau: axis, s.b_par_t, s.b_perp_t, s.frequency_hz,
                              self._phase0)

    def _fade(self, t: float):
        """(factor, d factor / dt, the waveform along the stop axis) while a
        stop fades the field, else None."""
        if self._stop is None or self.s.mode != "steer":
            return None
        t0, _, wave = self._stop
        x = (t - t0) / self.stop_ramp_s
        if not (0.0 <= x < 1.0):
            return None
        return 1.0 - x, -1.0 / self.stop_ramp_s, wave

    def _build(self):
        """The mode's waveform in local time tau = t - t_phase (from the last
        change of phase origin): with t on the system clock (~1.8e9 s) the
        phase omega t would be ~1e11 rad, where sin keeps only ~1e-5 of it."""
        s = self.s
        ph = self._phase0
        since_mode = self._t_phase - self._t_mode     # tau of the mode's start, negated
        if s.mode == "oscillating":
            return fields.Steered(lambda tau: s.heading_rad, s.b_par_t, s.b_perp_t, s.frequency_hz, ph,
                                  headings=lambda tau: np.full(np.shape(tau), s.heading_rad))
        if s.mode == "rotating":
            return fields.Steered(lambda tau: fields.circle_heading(tau + since_mode, s.t_max_s),
                                  s.b_par_t, s.b_perp_t, s.frequency_hz, ph,
                                  headings=lambda tau: fields.circle_heading(
                                      np.asarray(tau) + since_mode, s.t_max_s))
        if s.mode == "turn":
            return fields.Steered(lambda tau: fields.turn_heading(tau + since_mode, s.t_max_s),
                                  s.b_par_t, s.b_perp_t, s.frequency_hz, ph)
        if s.mode == "steer" and s.dims == 3:
            return fields.Steered3D(lambda: self.heading, lambda: self.elevation, s.b_par_t,
                                    s.b_perp_t, s.frequency_hz, ph)
        if s.mode == "steer":
            return fields.Steered(lambda tau: self.heading, s.b_par_t, s.b_perp_t, s.frequency_hz, ph,
                                  headings=lambda tau: np.full(np.shape(tau), self.heading))
        if s.mode == "conical":
            return fields.Conical(s.b_par_t, s.b_perp_t, s.frequency_hz, s.axis, ph)
        if s.mode == "constant":
            c, sn = math.cos(s.heading_rad), math.sin(s.heading_rad)
            return fields.Constant(s.b_par_t * c - s.b_perp_t * sn, s.b_par_t * sn + s.b_perp_t * c)
        return fields.Constant(0.0, 0.0)

    @property
    def dims(self) -> int:
        """The field's components: 3 in the conical mode or with ``dims`` 3."""
        return 3 if self.s.mode == "conical" or self.s.dims == 3 else 2

    def _pad(self, B) -> np.ndarray:
        B = np.asarray(B, dtype=float)
        k = self.dims
        if B.shape[-1] == k:
            return B
        return np.concatenate([B, np.zeros(B.shape[:-1] + (k - B.shape[-1],))], -1)

    def __call__(self, t: float) -> np.ndarray:
        if self.s.mode == "steer" and not math.isfinite(self.heading):
            f = self._fade(t)
            if f is None:
                return np.zeros(self.dims)
            r, _, wave = f
            return self._pad(r * np.asarray(wave(t - self._t_phase), dtype=float))
        return self._pad(self._wave(t - self._t_phase))

    def batch(self, ts):
        """(B (K, 2), dB/dt (K, 2)) at the times ts in one vectorised
        evaluation where the mode's waveform offers it (the heading held, no
        fade under way), else None (then call and rate per time)."""
        if self.s.mode == "steer" and not math.isfinite(self.heading):
            return None
        rates = getattr(self._wave, "rates", None)
        if rates is None:
            return None
        tau = np.asarray(ts, dtype=float) - self._t_phase
        dB = rates(tau)
        if dB is None:
            return None
        return self._pad(self._wave.values(tau)), self._pad(dB)

    def rate(self, t: float) -> np.ndarray:
        """dB/dt (T/s) of the current mode at t (the heading held)."""
        if self.s.mode == "steer" and not math.isfinite(self.heading):
            f = self._fade(t)
            if f is None:
                return np.zeros(self.dims)
            r, dr, wave = f
            tau = t - self._t_phase
            return self._pad(dr * np.asarray(wave(tau), dtype=float)
                             + r * np.asarray(wave.rate(tau), dtype=float))
        return self._pad(self._wave.rate(t - self._t_phase))


class CoilLimits:
    """|B| <= b_max and |dB/dt| <= slew (vector), like real coil drivers.

    ``apply(B_cmd, dt)`` returns the field the coils produce and counts how
    often each limit acted.  Fields of 2 components (the plane) or 3; the
    limits act on the vector in space (a planar field has z = 0), and the
    result has the command's components.
    """

    def __init__(self, b_max_t: float = 0.05, slew_t_per_s: float = math.inf):
        self.set(b_max_t, slew_t_per_s)
        self.B3 = np.zeros(3)           # the field now, in space
        self.clamped = 0
        self.slew_limited = 0

    def set(self, b_max_t: float, slew_t_per_s: float) -> None:
        if not (math.isfinite(b_max_t) and b_max_t >= 0):
            raise ValueError(f"b_max_t: must be finite and >= 0, got {b_max_t!r}")
        if not (slew_t_per_s > 0):
            raise ValueError(f"slew_t_per_s: must be > 0, got {slew_t_per_s!r}")
        self.b_max, self.slew = float(b_max_t), float(slew_t_per_s)

    def within(self, Bs: np.ndarray, dt: float, first: bool = False) -> bool:
        """Whether :meth:`apply` would pass every row of Bs (K, 2), one every
        dt from the field now, unchanged (``first``: the first row is the
        very first sample, which the slew rate does not limit)."""
        Bs = _space(Bs)
        n = np.sqrt(np.sum(Bs * Bs, 1))
        if not bool(np.all(n <= self.b_max)):      # (NaN: not within)
            return False
        if not math.isfinite(self.slew):
            return True
        d = np.diff(np.vstack([self.B3.reshape(1, 3), Bs]), axis=0)
        step = np.sqrt(np.sum(d * d, 1))
        if first:
            step = step[1:]
        return bool(np.all(step <= self.slew * dt))

    @property
    def B(self) -> np.ndarray:
        """The field now: its in-plane part (the planar modes' view)."""
        return self.B3[:2]

    @B.setter
    def B(self, value) -> None:
        self.B3 = _space(np.asarray(value, dtype=float).reshape(1, -1))[0]

    def apply(self, B_cmd, dt: float) -> np.ndarray:
        B = np.array(B_cmd, dtype=float)
        k = B.size
        # (the common case, a finite field inside the limit, without the
        # general clamp's array work: the same result, it changes nothing)
        if not (k == 2 and math.isfinite(n := math.hypot(B[0], B[1])) and n <= self.b_max):
            B, over = clamp_norm(B_cmd, self.b_max)
            if over:
                self.clamped += 1
        B = _space(B.reshape(1, -1))[0]
        if math.isfinite(self.slew) and dt > 0:
            d = B - self.B3
            step = float(np.sqrt(d @ d))
            lim = self.slew * dt
            if step > lim:
                B = self.B3 + d * (lim / step)
                self.slew_limited += 1
        self.B3 = B
        return B[:k].copy()


def _space(Bs) -> np.ndarray:
    """Rows of 2 (the plane, z = 0) or 3 components as rows in space (K, 3)."""
    Bs = np.asarray(Bs, dtype=float)
    if Bs.shape[1] == 3:
        return Bs
    return np.hstack([Bs, np.zeros((len(Bs), 3 - Bs.shape[1]))])


def _same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


class SampleEmitter:
    """The generator's output in lockstep: stamped samples sent ahead of the
    swimmer's clock, as a DAQ buffers its output waveform (no rclpy).

    Samples lie on the grid k * ``sample_period_ns``, each with its value
    and rate (dB/dt, so the swimmer interpolates cubic Hermite between
    them), through the coil limits.  Batches end on the grid
    k * ``batch_ns``; the swimmer reports a frame when its clock reaches a
    batch's end, and on the frame at t the emitter sends every sample up to
    t + ``lead_ns`` (so the swimmer never waits while the loop answers).

    Steer mode closes the loop: the heading that answers the odometry
    stamped s applies to the samples sent on the first frame whose newest
    odometry is s, i.e. from about ``lead_ns`` after that odometry was
    published -- the loop's control latency, fixed and known.  A frame is
    ``ready`` once the answer to its odometry is in; which heading a sample
    gets therefore never depends on message timing.
    """

    def __init__(self, source: FieldSource, coils: CoilLimits, *,
                 sample_period_ns: int = 10_000_000, lead_ns: int = 160_000_000,
                 batch_ns: int = 40_000_000):
        for name, v in (("sample_period_ns", sample_period_ns), ("lead_ns", lead_ns),
                        ("batch_ns", batch_ns)):
            if not (isinstance(v, (int, np.integer)) and v > 0):
                raise ValueError(f"{name}: must be a positive integer, got {v!r}")
        if batch_ns % sample_period_ns:
            raise ValueError("batch_ns: must be a whole number of sample periods")
        if lead_ns < batch_ns:
            raise ValueError("lead_ns: must be at least one batch (batch_ns)")
        self.source, self.coils = source, coils
        self.period, self.lead, self.batch = int(sample_period_ns), int(lead_ns), int(batch_ns)
        self.sent_ns = -1                  # newest sample time sent
        # (odometry stamp, (heading, elevation)) not yet used
        self._headings: list[tuple[int, tuple[float, float]]] = []
        self.answered_ns = -1             # newest odometry stamp a heading answered
        # a coil model takes the field at the swimmer's head: the head of the
        # odometry each frame names (so which position a sample uses never
        # depends on message timing either)
        self.wants_position = hasattr(coils, "set_point")
        self._positions: dict = {}

    @property
    def closed_loop(self) -> bool:
        return self.source.s.mode == "steer"

    def heading(self, stamp_ns: int, theta: float, elevation: float = 0.0) -> None:
        """The controller's heading (rad; NaN = off; in space with its
        elevation, rad) answering the odometry stamped ``stamp_ns``."""
        if int(stamp_ns) <= self.answered_ns:
            raise ValueError(f"heading stamped {int(stamp_ns)} ns: not after the newest answer "
                             f"({self.answered_ns} ns)")
        self._headings.append((int(stamp_ns), (float(theta), float(elevation))))
        self.answered_ns = int(stamp_ns)

    def forget_headings(self) -> None:
        """Drop the answers not used yet (the field went off: they are stale)."""
        self._headings.clear()

    def zero_batch(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One batch of zero field after the newest sample sent (the field
        off, e.g. on a fault): (times ns, B (K, 3), dB (K, 3)) -- zero in
        space, whatever the mode."""
        k0 = self.sent_ns // self.period + 1 if self.sent_ns >= 0 else 0
        n = max(1, self.batch // self.period)
        times = np.arange(k0, k0 + n, dtype=np.int64) * self.period
        self.sent_ns = int(times[-1])
        return times, np.zeros((times.size, 3)), np.zeros((times.size, 3))

    def position(self, stamp_ns: int, head_xy) -> None:
        """The head position (m) of the odometry stamped ``stamp_ns`` (for a
        coil model: the field is made and felt there)."""
        if self.wants_position:
            self._positions[int(stamp_ns)] = (float(head_xy[0]), float(head_xy[1]))
            if len(self._positions) > 10000:        # (bounded: mis-stamped ones never go)
                for k in sorted(self._positions)[:5000]:
                    del self._positions[k]

    def ready(self, odom_stamp_ns: int) -> bool:
        """Whether a frame whose newest odometry is stamped ``odom_stamp_ns``
        can be served (always, open loop or before any odometry; with a coil
        model, once that odometry's head position is in too)."""
        if odom_stamp_ns < 0:
            return True
        if self.wants_position and odom_stamp_ns not in self._positions:
            return False
        if not self.closed_loop:
            return True
        return self.answered_ns >= odom_stamp_ns

    def on_frame(self, t_ns: int, odom_stamp_ns: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """The batches (times ns, B (K, k), dB (K, k)) to send on a frame (k:
        the source's components, 2 or 3)."""
        if self.wants_position and odom_stamp_ns in self._positions:
            x, y = self._positions[odom_stamp_ns]
            self.coils.set_point((x, y, 0.0))
            self._positions = {k: v for k, v in self._positions.items() if k >= odom_stamp_ns}
        if self.closed_loop:
            use = [h for s, h in self._headings if s <= odom_stamp_ns]
            if use:
                # (it applies from the first sample this frame sends)
                first = (self.sent_ns // self.period + 1) * self.period if self.sent_ns >= 0 else 0
                self.source.set_heading(use[-1][0], first * 1e-9, use[-1][1])
            self._headings = [(s, h) for s, h in self._headings if s > odom_stamp_ns]
        end = int(t_ns) + self.lead
        k0 = self.sent_ns // self.period + 1 if self.sent_ns >= 0 else 0
        k1 = end // self.period
        if k1 < k0:
            return []
        times = np.arange(k0, k1 + 1, dtype=np.int64) * self.period
        k = self.source.dims
        B = np.empty((times.size, k))
        dB = np.empty((times.size, k))
        dt = self.period * 1e-9
        # the common case in one evaluation: ideal coils, and neither limit
        # acts on any sample of the batch (|B| <= b_max, each change within
        # the slew rate), so each sample is the waveform's value and rate
        fast = self.source.batch(times * 1e-9) if type(self.coils) is CoilLimits else None
        times_loop = times
        if fast is not None and self.coils.within(fast[0], dt, first=self.sent_ns < 0):
            B[:], dB[:] = fast
            self.coils.B = B[-1].copy()
            times_loop = ()
        for i, tn in enumerate(times_loop):
            t = tn * 1e-9
            want = self.source(t)
            before = self.coils.B3[:k].copy()
            got = self.coils.apply(want, 0.0 if self.sent_ns < 0 and i == 0 else dt)
            B[i] = got
            # the waveform's own rate where the coils follow it; where a
            # limit acted, the chord from the previous sample
            same = got.shape == want.shape and bool((got == want).all())
            dB[i] = self.source.rate(t) if same else (got - before) / dt
        self.sent_ns = int(times[-1])
        # split on the batch grid: each batch ends at a multiple of batch_ns
        # (or at the newest sample), and each end is a frame of the swimmer
        cut = np.nonzero(np.diff(-(-times // self.batch)) > 0)[0] + 1
        return [(t, b, d) for t, b, d in zip(np.split(times, cut), np.split(B, cut),
                                            np.split(dB, cut))]
