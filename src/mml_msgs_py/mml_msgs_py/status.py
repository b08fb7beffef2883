"""The rig's status messages: one codec for every node's heartbeat.

Each node of the rig publishes its state as a latched
``diagnostic_msgs/DiagnosticStatus`` on ``mml/<role>/status`` (names.py)
at ``STATUS_HZ`` of wall time, and at once on every change: the swimmer
(``mml/swimmer/status``), the field generator (``mml/field/status``) and
the controller (``mml/controller/status``).  A status is the node's
heartbeat too: its peers watch it on wall time (docs/interfaces.md,
*Safety*) and turn the field off when it stops.  Every status carries
``instance`` (fixed for the life of the node, new on every start: a
restarted peer is told apart from one that went on) and ``clock_mode``.
"""

from __future__ import annotations

import os
import time

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

OK, WARN, ERROR, STALE = 0, 1, 2, 3
STATUS_HZ = 10.0
# a peer whose status has not come for this long is gone (wall s, default)
PEER_TIMEOUT_S = 1.0


def new_instance() -> str:
    """An id for one life of a node: its start (wall ns) and its pid, so
    that of two nodes the older one sorts first."""
    return f"{time.time_ns():020d}-{os.getpid()}"


def fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)


def make_status(name: str, hardware_id: str, level: int, message: str,
                values: dict) -> DiagnosticStatus:
    """A DiagnosticStatus with ``values`` as key/value strings."""
    st = DiagnosticStatus(level=bytes([int(level)]), name=name, message=message,
                          hardware_id=hardware_id)
    st.values = [KeyValue(key=str(k), value=fmt(v)) for k, v in values.items()]
    return st


def read_status(msg: DiagnosticStatus) -> dict:
    """The values of a status as strings, plus ``level`` (int), ``message``
    and ``name``."""
    out = {kv.key: kv.value for kv in msg.values}
    lvl = msg.level
    out["level"] = lvl[0] if isinstance(lvl, (bytes, bytearray)) else int(lvl)
    out["message"] = msg.message
    out["name"] = msg.name
    return out


def as_float(values: dict, key: str, default: float = float("nan")) -> float:
    try:
        return float(values[key])
    except (KeyError, TypeError, ValueError):
        return default


def as_int(values: dict, key: str, default: int = -1) -> int:
    try:
        return int(values[key])
    except (KeyError, TypeError, ValueError):
        return default


def as_bool(values: dict, key: str) -> bool:
    return str(values.get(key, "")).lower() in ("true", "1", "yes")
