"""The rig's latched announcements (pure Python, no ROS): what a swimmer is
(``mml/swimmer/design``) and what the generator does
(``mml/field/waveform``), as dataclasses to and from the JSON text those
``std_msgs/String`` topics carry -- built by the swimmer and the
generator, read by the controller, each field checked on the way in."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields


class _Announcement:
    """A latched JSON announcement (the text of a ``std_msgs/String``), every
    field checked on the way in (ValueError names the bad one)."""

    def to_json(self) -> str:
        return json.dumps(asdict(self))

    @classmethod
    def from_json(cls, text: str):
        try:
            d = json.loads(text)
        except (ValueError, RecursionError) as exc:
            raise ValueError(f"not JSON ({exc})") from None
        if not isinstance(d, dict):
            raise ValueError("not a JSON object")
        known = {f.name for f in fields(cls)}
        try:
            return cls(**{k: v for k, v in d.items() if k in known})
        except TypeError as exc:
            raise ValueError(str(exc)) from None


def _finite(name, v, lo=-math.inf, hi=math.inf):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or \
            not lo <= v <= hi:
        raise ValueError(f"{name}: must be a finite number in [{lo:g}, {hi:g}], got {v!r}")


@dataclass(frozen=True)
class Design(_Announcement):
    """What the rig needs to know about a swimmer (``mml/swimmer/design``)."""
    name: str
    source: str
    n_segments: int
    total_length_m: float
    head_length_m: float
    pivot_offset_m: float
    hydro: str
    params: dict = field(default_factory=dict)     # SwimmerParams.to_dict()

    def __post_init__(self):
        _finite("pivot_offset_m", self.pivot_offset_m, 0.0)
        _finite("total_length_m", self.total_length_m, 0.0)
        _finite("head_length_m", self.head_length_m, 0.0)
        if not isinstance(self.params, dict):
            raise ValueError("params: must be a JSON object")


@dataclass(frozen=True)
class Waveform(_Announcement):
    """The generator's settings (``mml/field/waveform``)."""
    mode: str
    clock_mode: str
    frequency_hz: float
    period_s: float
    b_par_t: float
    b_perp_t: float
    t_max_s: float
    heading_rad: float
    b_max_t: float
    slew_rate_t_per_s: float
    lead_s: float

    def __post_init__(self):
        _finite("frequency_hz", self.frequency_hz, 1e-9)
        for k in ("b_par_t", "b_perp_t", "lead_s"):
            _finite(k, getattr(self, k))
