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

from mml_sim import fields

MODES = ("off", "constant", "oscillating", "rotating", "turn", "steer")


@dataclass(frozen=True)
class SourceSettings:
    mode: str = "oscillating"
    b_par_t: float = 0.01        # Bx of eq. 11 / B_par of eq. 13 (T)
    b_perp_t: float = 0.01       # By of eq. 11 / B_perp of eq. 13 (T)
    frequency_hz: float = 8.0
    t_max_s: float = 40.0        # slow period of eqs. 14-15
    heading_rad: float = 0.0     # axis of the constant / oscillating modes

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"mode: one of {MODES}, got {self.mode!r}")
        for name in ("b_par_t", "b_perp_t", "heading_rad"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name}: must be finite")
        for name in ("frequency_hz", "t_max_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be > 0, got {v!r}")


class FieldSource:
    """B(t) for the current mode; settings may change at any time t.

    The oscillation's phase is accumulated, so a change of frequency keeps
    sin(phase) continuous.  Rotating and turn modes measure their slow time
    from the moment the mode was selected.  In steer mode the axis is the
    last heading given; a non-finite heading means "field off".
    """

    def __init__(self, settings: SourceSettings = SourceSettings(), t0: float = 0.0):
        self.s = settings
        self._phase0 = 0.0
        self._t_phase = t0
        self._t_mode = t0
        self.heading = math.nan
        self._wave = self._build()

    def _phase(self, t: float) -> float:
        return self._phase0 + 2 * math.pi * self.s.frequency_hz * (t - self._t_phase)

    def update(self, settings: SourceSettings, t: float) -> None:
        if settings.frequency_hz != self.s.frequency_hz:
            self._phase0 = self._phase(t)
            self._t_phase = t
        if settings.mode != self.s.mode:
            self._t_mode = t
        self.s = settings
        self._wave = self._build()

    def set_heading(self, theta: float) -> None:
        self.heading = float(theta)

    def _build(self):
        s = self.s
        # phase offset so that sin(omega t + offset) = sin(accumulated phase)
        off = self._phase0 - 2 * math.pi * s.frequency_hz * self._t_phase
        tm = self._t_mode
        if s.mode == "oscillating":
            return fields.Steered(lambda t: s.heading_rad, s.b_par_t, s.b_perp_t, s.frequency_hz, off)
        if s.mode == "rotating":
            return fields.Steered(lambda t: fields.circle_heading(t - tm, s.t_max_s),
                                  s.b_par_t, s.b_perp_t, s.frequency_hz, off)
        if s.mode == "turn":
            return fields.Steered(lambda t: fields.turn_heading(t - tm, s.t_max_s),
                                  s.b_par_t, s.b_perp_t, s.frequency_hz, off)
        if s.mode == "steer":
            return fields.Steered(lambda t: self.heading, s.b_par_t, s.b_perp_t, s.frequency_hz, off)
        if s.mode == "constant":
            c, sn = math.cos(s.heading_rad), math.sin(s.heading_rad)
            return fields.Constant(s.b_par_t * c - s.b_perp_t * sn, s.b_par_t * sn + s.b_perp_t * c)
        return fields.Constant(0.0, 0.0)

    def __call__(self, t: float) -> np.ndarray:
        if self.s.mode == "steer" and not math.isfinite(self.heading):
            return np.zeros(2)
        return np.asarray(self._wave(t), dtype=float)


class CoilLimits:
    """|B| <= b_max and |dB/dt| <= slew (vector), like real coil drivers.

    ``apply(B_cmd, dt)`` returns the field the coils produce and counts how
    often each limit acted.
    """

    def __init__(self, b_max_t: float = 0.05, slew_t_per_s: float = math.inf):
        self.set(b_max_t, slew_t_per_s)
        self.B = np.zeros(2)
        self.clamped = 0
        self.slew_limited = 0

    def set(self, b_max_t: float, slew_t_per_s: float) -> None:
        if not (math.isfinite(b_max_t) and b_max_t >= 0):
            raise ValueError(f"b_max_t: must be finite and >= 0, got {b_max_t!r}")
        if not (slew_t_per_s > 0):
            raise ValueError(f"slew_t_per_s: must be > 0, got {slew_t_per_s!r}")
        self.b_max, self.slew = float(b_max_t), float(slew_t_per_s)

    def apply(self, B_cmd, dt: float) -> np.ndarray:
        B = np.asarray(B_cmd, dtype=float).copy()
        mag = float(np.hypot(*B))
        if mag > self.b_max:
            B *= self.b_max / mag
            self.clamped += 1
        if math.isfinite(self.slew) and dt > 0:
            d = B - self.B
            step = float(np.hypot(*d))
            lim = self.slew * dt
            if step > lim:
                B = self.B + d * (lim / step)
                self.slew_limited += 1
        self.B = B
        return B.copy()
