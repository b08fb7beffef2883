"""QoS of every topic, chosen on purpose, in one place.

* Commands (field, heading): reliable, keep-last 10, volatile.  A dropped
  field sample is a wrong torque; a late one is replaced by the next.
* State a controller relies on (odometry, segments): reliable, keep-last 100
  (turtlesim made its pose reliable after a dropped best-effort message hung
  a client).  In lockstep the swimmer runs up to the generator's lead_s
  ahead of its readers (16 messages at 100 Hz and 0.16 s): a reliable writer
  keeps only ``depth`` unacknowledged, so the depth bounds what a reader may
  lag without losing odometry.
* Configuration (waypoints): reliable + transient-local, depth 1, so a
  controller started later still gets the last path (as nav2's map/amcl).
* Visualisation (markers): reliable, depth 1 (only the newest body matters).
* /clock: best effort keep-last 1, as ROS 2's own clock publisher.
* /diagnostics: reliable, depth 10 (diagnostic_updater's default).
* Lockstep (field samples, frames, stamped heading): reliable +
  transient-local, depth 100: every message matters and a reader that
  matches late still gets what was sent before it matched (the generator
  answers the first frame however the processes start); the loop keeps
  only a few in flight.
"""

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)


def _profile(depth: int, reliable: bool = True, transient: bool = False) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE)


COMMAND = _profile(10)
STATE = _profile(100)
CONFIG = _profile(1, transient=True)
VIEW = _profile(1)
CLOCK = _profile(1, reliable=False)
DIAGNOSTICS = _profile(10)
LOCKSTEP = _profile(100, transient=True)
# Field input at kHz rates: a queue deep enough for what arrives while one
# tick integrates (its budget, 20 ms), many times over.
FIELD_IN = _profile(1000)

from . import names as _n  # noqa: E402

BY_TOPIC = {
    _n.FIELD: COMMAND,
    _n.FIELD_SAMPLES: LOCKSTEP,
    _n.FRAME: LOCKSTEP,
    _n.HEADING_STAMPED: LOCKSTEP,
    _n.HEADING: COMMAND,
    _n.SEGMENTS: STATE,
    _n.HEAD_ODOM: STATE,
    _n.MARKERS: VIEW,
    _n.WAYPOINTS: CONFIG,
    _n.CLOCK: CLOCK,
    _n.DIAGNOSTICS: DIAGNOSTICS,
}
