"""What a learned or hand-written law sees and answers (no rclpy, no
gymnasium): the one definition of the observation and the action
(:class:`LawView`) shared by the learning environment (:mod:`.learning`)
and the controller node's ``law:=python:module.function``, and how such a
law is loaded
(:func:`load_law`: a module that raises, exits or hangs at import is a
ValueError, never a crash or a hang of the node)."""

from __future__ import annotations

import math

import numpy as np

# a law module that has not finished importing after this long is refused (s)
LAW_IMPORT_TIMEOUT_S = 20.0


# the observation's length unit and bound: positions / LENGTH_SCALE_M,
# clipped to +-OBS_CLIP (400 um: well past a leg of the test paths)
LENGTH_SCALE_M = 100e-6
OBS_CLIP = 4.0
# the action's full scale: +-1 turns the field's axis this far from the
# averaged body's direction (rad)
MAX_TURN_RAD = math.pi / 2
OBS_NAMES = ("waypoint_x", "waypoint_y", "next_x", "next_y", "cross_track",
             "yaw_cos", "yaw_sin", "command_cos", "command_sin", "done_fraction")
OBS_SIZE = len(OBS_NAMES)


def _body(v, c: float, s: float) -> tuple[float, float]:
    """A world vector in the averaged body's frame (x along it), scaled."""
    return ((c * v[0] + s * v[1]) / LENGTH_SCALE_M, (-s * v[0] + c * v[1]) / LENGTH_SCALE_M)


class LawView:
    """What a ``python:`` law (and the learning environment's agent) sees
    and how its answer becomes the field's heading: the one definition,
    used by the controller node and by :mod:`.learning`.

    The frame is the swimmer's own, averaged over a stroke (the 8 Hz swing
    of the raw head would otherwise alias into every sample): origin the
    cycle-averaged head, x along the averaged body.  The observation
    (float32, ``OBS_SIZE``; lengths in units of LENGTH_SCALE_M, each clipped
    to +-OBS_CLIP):

    0-1 the current waypoint (after the last one: the last, i.e. the station);
    2-3 the waypoint after it (the current one again at the end);
    4   the averaged head's signed distance from the leg it is on (the line
        from the previous waypoint, or from where the path began; + = left);
    5-6 cos, sin of the raw head angle in that frame (the stroke's phase);
    7-8 cos, sin of the heading last commanded, in that frame;
    9   the fraction of the waypoints done.

    The action is one number in [-1, 1]: the field's mean axis turned by
    ``action x MAX_TURN_RAD`` from the averaged body's direction (0 = swim
    on as you are).  Anything else -- NaN, outside [-1, 1], not one number
    -- is a ValueError."""

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        self.psi = None          # the averaged body's direction of the last observation
        self.command = None      # the last heading (rad)

    def observe(self, guidance, xy, yaw: float) -> np.ndarray:
        w = guidance.waypoints
        pose = guidance.averaged_pose()
        p, psi = (np.asarray(xy, dtype=float), float(yaw)) if pose is None else pose
        self.psi = psi
        c, s = math.cos(psi), math.sin(psi)
        out = np.zeros(OBS_SIZE)
        n = len(w)
        if n:
            k = min(guidance.index, n - 1)
            out[0:2] = _body(w[k] - p, c, s)
            out[2:4] = _body(w[min(k + 1, n - 1)] - p, c, s)
            a = guidance.leg_origin if guidance.index < n else None
            if a is not None:
                d = w[k] - a
                L = math.hypot(d[0], d[1])
                if L > 0:
                    out[4] = (d[0] * (p[1] - a[1]) - d[1] * (p[0] - a[0])) / L / LENGTH_SCALE_M
            out[9] = min(guidance.index, n) / n
        out[5], out[6] = math.cos(yaw - psi), math.sin(yaw - psi)
        cmd = psi if self.command is None else self.command
        out[7], out[8] = math.cos(cmd - psi), math.sin(cmd - psi)
        np.clip(out, -OBS_CLIP, OBS_CLIP, out=out)
        return out.astype(np.float32)

    @staticmethod
    def check_action(action) -> float:
        """The action as a float, or ValueError saying what is wrong."""
        if isinstance(action, (bool, str, bytes)):
            raise ValueError(f"action: expected a number in [-1, 1], got {action!r}")
        try:
            a = np.asarray(action, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"action: expected a number in [-1, 1], got {action!r}") from None
        if a.size != 1 or a.ndim > 1:
            raise ValueError(f"action: one number in [-1, 1] (shape (1,) or a scalar), got "
                             f"shape {a.shape}")
        v = float(a.reshape(-1)[0])
        if not math.isfinite(v):
            raise ValueError(f"action: must be finite, got {v!r}")
        if abs(v) > 1.0:
            raise ValueError(f"action: {v!r} is outside [-1, 1]")
        return v

    def heading(self, action) -> float:
        """The heading (rad) of an action, checked; remembered for the next
        observation.  Call :meth:`observe` first."""
        v = self.check_action(action)
        if self.psi is None:
            raise RuntimeError("heading before the first observation")
        self.command = self.psi + v * MAX_TURN_RAD
        return self.command

    def action_of(self, heading: float) -> float:
        """The action that asks for ``heading`` (clipped to [-1, 1]): how a
        built-in law's answer reads in this action space."""
        if self.psi is None:
            raise RuntimeError("action_of before the first observation")
        return max(-1.0, min(1.0, math.remainder(heading - self.psi, 2 * math.pi)
                             / MAX_TURN_RAD))


def aim_policy(obs, info=None) -> float:
    """The simplest law a ``python:`` controller can load: turn the field's
    axis towards the current waypoint as seen from the averaged head.  A
    poor law, on purpose: the swimmer turns about its pivot ~39 um ahead of
    the head, so the head swings wide of a corner (a good law knows the
    pivot: guidance.py's corner law, or a trained one, learned_square.py).
    It shows the plumbing: env and node give the same run."""
    return max(-1.0, min(1.0, math.atan2(float(obs[1]), float(obs[0])) / MAX_TURN_RAD))


def features(obs) -> np.ndarray:
    """What the linear law reads: the observation, the bearings of the
    current and the next waypoint (atan2 in the body frame, / pi) and 1."""
    o = np.asarray(obs, dtype=float)
    return np.r_[o, math.atan2(o[1], o[0]) / math.pi, math.atan2(o[3], o[2]) / math.pi, 1.0]


N_LINEAR = OBS_SIZE + 3


def linear_action(weights, obs) -> float:
    """A linear law squashed into the action's range: tanh(w . features)."""
    return float(np.tanh(np.dot(np.asarray(weights, dtype=float), features(obs))))


def law_arity(law) -> int:
    """1 for ``law(obs)``, 2 for ``law(obs, info)`` (info: ``t_s``, ``dt_s``,
    ``reset`` (True on a path's first call), ``waypoint_index``)."""
    import inspect
    try:
        sig = inspect.signature(law)
    except (TypeError, ValueError):
        return 1
    pos = [p for p in sig.parameters.values()
           if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD, p.VAR_POSITIONAL)]
    if any(p.kind == p.VAR_POSITIONAL for p in pos) or len(pos) >= 2:
        return 2
    return 1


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
