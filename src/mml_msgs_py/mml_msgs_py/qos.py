"""QoS of every topic, chosen on purpose, in one place.

Writers (what each node offers):

* Commands (field, heading): reliable, keep-last 10, volatile.  A dropped
  field sample is a wrong torque; a late one is replaced by the next.
* State a controller relies on (odometry, segments): reliable, keep-last 100
  (turtlesim made its pose reliable after a dropped best-effort message hung
  a client).  In lockstep the swimmer runs up to the generator's lead_s
  ahead of its readers (16 messages at 100 Hz and 0.16 s): a reliable writer
  keeps only ``depth`` unacknowledged, so the depth bounds what a reader may
  lag without losing odometry.
* Announcements (the swimmer's design, the generator's waveform, every
  node's status): reliable + transient-local, depth 1 -- latched, as
  robot_state_publisher's /robot_description: whoever joins later gets the
  newest.  The statuses (10 Hz, the nodes' heartbeats too: status.py) keep
  the newest 10, so that a reader a few behind never sees a gap.
* Visualisation (markers): reliable, depth 1 (only the newest body matters).
* /clock: best effort keep-last 1, as ROS 2's own clock publisher.
* /diagnostics: reliable, depth 10 (diagnostic_updater's default).
* Lockstep (field samples, frames, stamped heading): reliable +
  transient-local, depth 100: every message matters; the loop keeps only a
  few in flight.

Readers: every subscription is reliable + volatile (rclpy's default
profile, what ``ros2 topic pub`` and RViz's tools publish with), which
matches volatile and transient-local writers alike, reliable ones for
certain.  A volatile reader gets nothing sent before it matched, so the
lockstep loop never relies on history: the swimmer repeats its pending
frame when a new frame reader matches, the generator serves frames only
once its samples have a reader, the controller repeats its newest answer
when a new heading reader matches.  Waypoints sent before the controller
started are not seen by it (send them again, or use its ``waypoints``
parameter).  The one exception: the readers of announcements are
transient-local, since getting the newest on joining is their point (our
own writers of them are transient-local; a hand-made volatile publisher of
a design or waveform is not heard).
"""

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)


def _profile(depth: int, reliable: bool = True, transient: bool = False) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE)


COMMAND = _profile(10)
STATE = _profile(100)
LATCHED = _profile(1, transient=True)
# every node's status, 10 Hz: latched, and deep enough that a reader a few
# messages behind (a CLI just joining) is never handed a gap ("lost")
STATUS = _profile(10, transient=True)
VIEW = _profile(1)
CLOCK = _profile(1, reliable=False)
DIAGNOSTICS = _profile(10)
LOCKSTEP = _profile(100, transient=True)
# Field input at kHz rates: a queue deep enough for what arrives while one
# tick integrates (its budget, 20 ms), many times over.
FIELD_IN = _profile(1000)
# every other subscription: rclpy's default profile (reliable, volatile)
READER = _profile(10)
# lockstep readers: volatile as every reader, deep as the writers
LOCKSTEP_IN = _profile(100)
# services: a request queue deep enough for a burst from a test harness or a
# script firing calls without waiting (each is answered in order)
SERVICE = _profile(1000)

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
    _n.WAYPOINTS: COMMAND,
    _n.STATUS: STATUS,
    _n.SWIMMER_STATUS: STATUS,
    _n.GENERATOR_STATUS: STATUS,
    _n.DESIGN: LATCHED,
    _n.WAVEFORM: LATCHED,
    _n.COIL_SETPOINTS: STATE,
    _n.COIL_CURRENTS: STATE,
    _n.FIELD_PRODUCED: STATE,
    _n.CLOCK: CLOCK,
    _n.DIAGNOSTICS: DIAGNOSTICS,
}


def writer(topic: str) -> QoSProfile:
    """The profile every writer of ``topic`` (a name of .names) uses: the
    one table above, which docs/interfaces.md states and the tests check."""
    try:
        return BY_TOPIC[topic]
    except KeyError:
        raise KeyError(f"{topic!r}: not a topic of mml_msgs_py.names") from None
