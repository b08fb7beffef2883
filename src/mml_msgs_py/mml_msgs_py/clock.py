"""The rig's one time base (pure Python, no ROS): simulated time is an integer
nanosecond clock, and every conversion of seconds to it is this one
(rounded to the nearest nanosecond), so a node and the offline loop that
run the same settings put their events at the same instants."""

from __future__ import annotations

import math

NS_PER_S = 1_000_000_000


def seconds_to_ns(seconds: float) -> int:
    """Seconds to integer nanoseconds, rounded to the nearest."""
    return int(round(float(seconds) * 1e9))


def period_ns(rate_hz: float) -> int:
    """The period of a rate (Hz) in integer nanoseconds (0 for a rate of 0:
    none), rounded as :func:`seconds_to_ns`."""
    if rate_hz == 0:
        return 0
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate: must be > 0 Hz, got {rate_hz!r}")
    return seconds_to_ns(1.0 / rate_hz)
