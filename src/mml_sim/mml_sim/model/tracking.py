"""A tracking camera's view of the head: rate, latency and Gaussian noise.

Pure (no ROS): the swimmer node and offline studies share it.  Ground
truth is the special case rate = 0 (every call reports the truth).
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Measurement:
    t: float            # s, when the frame was exposed (the message stamp)
    xy: np.ndarray      # m, measured head centre
    yaw: float          # rad
    v: np.ndarray       # m/s, from the last two frames (zero for the first)
    yaw_rate: float


class Camera:
    """Frames at ``rate_hz`` in simulated time, each delivered ``latency_s``
    after exposure, with N(0, noise_m^2) added to each coordinate."""

    def __init__(self, rate_hz: float = 30.0, latency_s: float = 0.05, noise_m: float = 1e-6,
                 noise_rad: float = 0.0, seed: int | None = 0):
        for name, v in (("rate_hz", rate_hz), ("latency_s", latency_s), ("noise_m", noise_m),
                        ("noise_rad", noise_rad)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: must be finite and >= 0, got {v!r}")
        if rate_hz <= 0:
            raise ValueError(f"rate_hz: must be > 0, got {rate_hz!r}")
        self.period = 1.0 / rate_hz
        self.latency = latency_s
        self.noise = noise_m
        self.noise_rad = noise_rad
        self.rng = np.random.default_rng(seed)
        self._next_exposure = 0.0
        self._pending: collections.deque[Measurement] = collections.deque()
        self._last: Measurement | None = None

    def reset(self, t: float) -> None:
        self._next_exposure = t
        self._pending.clear()
        self._last = None

    def expose_due(self, t: float) -> bool:
        return t + 1e-12 >= self._next_exposure

    def expose(self, t: float, xy, yaw: float) -> None:
        """Take a frame of the true pose at time t (call when expose_due)."""
        xy = np.asarray(xy, dtype=float) + self.rng.normal(0.0, self.noise, 2) if self.noise \
            else np.asarray(xy, dtype=float).copy()
        yaw = yaw + (self.rng.normal(0.0, self.noise_rad) if self.noise_rad else 0.0)
        if self._last is None:
            v, w = np.zeros(2), 0.0
        else:
            dt = t - self._last.t
            v = (xy - self._last.xy) / dt
            w = (yaw - self._last.yaw) / dt
        m = Measurement(t, xy, yaw, v, w)
        self._last = m
        self._pending.append(m)
        while self._next_exposure <= t + 1e-12:
            self._next_exposure += self.period

    def next_event(self) -> float:
        """The next exposure or delivery time (s)."""
        t = self._next_exposure
        if self._pending:
            t = min(t, self._pending[0].t + self.latency)
        return t

    def deliver(self, t: float) -> list[Measurement]:
        """Frames whose latency has elapsed by time t, oldest first."""
        out = []
        while self._pending and self._pending[0].t + self.latency <= t + 1e-12:
            out.append(self._pending.popleft())
        return out
