"""What a learned or hand-written law sees and answers (no rclpy, no
gymnasium): the one definition of the observation shared by the learning
environment (:mod:`.learning`) and the controller node's
``law:=python:module.function``, and how such a law is loaded
(:func:`load_law`: a module that raises, exits or hangs at import is a
ValueError, never a crash or a hang of the node)."""

from __future__ import annotations

import math

import numpy as np

# a law module that has not finished importing after this long is refused (s)
LAW_IMPORT_TIMEOUT_S = 20.0


def observe(head_xy, yaw: float, waypoints, index: int) -> np.ndarray:
    """The observation of a law (float32, 6): current and next waypoint
    relative to the head (um), cos and sin of the head's direction.  Past
    the last waypoint both relative vectors are zero."""
    w = np.asarray(waypoints, dtype=float).reshape(-1, 2)
    h = np.asarray(head_xy, dtype=float)
    if index < len(w):
        a = (w[index] - h) * 1e6
        b = (w[min(index + 1, len(w) - 1)] - h) * 1e6
    else:
        a = b = np.zeros(2)
    return np.array([a[0], a[1], b[0], b[1], math.cos(yaw), math.sin(yaw)], dtype=np.float32)


def aim_policy(obs) -> float:
    """The simplest law a ``python:`` controller can load: aim the field's
    axis from the head at the current waypoint.  A poor law, on purpose: the
    swimmer turns about its pivot ~39 um ahead of the head, so it ends up
    circling the waypoint, and the raw 25 Hz head samples alias the 8 Hz
    stroke (~±17 um); a good law averages over a period and knows the pivot
    (guidance.py).  It shows the plumbing: env and node give the same run."""
    return math.atan2(float(obs[1]), float(obs[0]))


def load_law(v: str):
    """The callable of ``python:module.function``.  A module that fails at
    import in any way (an exception, ``sys.exit()``) or has not finished
    importing after LAW_IMPORT_TIMEOUT_S is a ValueError, not a crash or a
    hang of the node."""
    import importlib
    import threading
    mod, _, fn = v[len("python:"):].rpartition(".")
    if not mod or not fn:
        raise ValueError(f"{v!r}: expected python:module.function")
    out: dict = {}

    def load():
        try:
            out["module"] = importlib.import_module(mod)
        except BaseException as exc:  # noqa: BLE001 - a user's module: anything can happen
            out["error"] = exc

    th = threading.Thread(target=load, daemon=True, name="law-import")
    th.start()
    th.join(LAW_IMPORT_TIMEOUT_S)
    if th.is_alive():
        raise ValueError(f"{v!r}: importing {mod} did not finish within "
                         f"{LAW_IMPORT_TIMEOUT_S:g} s")
    if "error" in out:
        exc = out["error"]
        raise ValueError(f"{v!r}: cannot load ({type(exc).__name__}: {exc})") from None
    f = getattr(out["module"], fn, None)
    if f is None:
        raise ValueError(f"{v!r}: {mod} has no {fn!r}")
    if not callable(f):
        raise ValueError(f"{v!r}: not callable")
    return f


def check_law(v, builtin=("lookahead", "corner", "mpc")) -> str | None:
    if v in builtin:
        return None
    if isinstance(v, str) and v.startswith("python:"):
        try:
            load_law(v)
        except ValueError as exc:
            return str(exc)
        return None
    return f"{v!r} is not one of {list(builtin)} or python:module.function"
