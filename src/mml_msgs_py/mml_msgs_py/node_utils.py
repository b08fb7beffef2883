"""Helpers every mml node uses: declared parameters with ranges and checks,
rate-limited warnings, diagnostics and time conversions.

One implementation, so the four nodes validate and report the same way.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Callable

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)


@dataclass
class Spec:
    """A parameter: default, description, optional range / choices / check."""

    default: Any
    description: str
    lo: float | None = None
    hi: float | None = None
    read_only: bool = False
    choices: tuple | None = None
    check: Callable[[Any], str | None] | None = None   # returns a reason or None


class Parameters:
    """Declares a node's parameters and validates every later change.

    ``on_change`` is called with the dict of accepted new values after a
    successful set; a rejected set changes nothing and returns the reason.
    """

    def __init__(self, node, specs: dict[str, Spec], on_change: Callable[[dict], None] | None = None):
        self.node = node
        self.specs = specs
        self.on_change = on_change
        self._empty_lists(node, specs)
        for name, s in specs.items():
            desc = ParameterDescriptor(description=s.description, read_only=s.read_only)
            if s.lo is not None and isinstance(s.default, float):
                desc.floating_point_range = [FloatingPointRange(from_value=float(s.lo),
                                                                to_value=float(s.hi), step=0.0)]
            elif s.lo is not None and isinstance(s.default, int) and not isinstance(s.default, bool):
                desc.integer_range = [IntegerRange(from_value=int(s.lo), to_value=int(s.hi), step=1)]
            if s.choices:
                desc.additional_constraints = "one of: " + ", ".join(map(str, s.choices))
            node.declare_parameter(name, s.default, desc)
        # check the values given at start-up (overrides, YAML) too
        for name in specs:
            reason = self.reason(name, node.get_parameter(name).value)
            if reason:
                raise ValueError(f"parameter {name}: {reason}")
        node.add_on_set_parameters_callback(self._validate)
        node.add_post_set_parameters_callback(self._applied)

    @staticmethod
    def _empty_lists(node, specs) -> None:
        """``-p name:=[]`` gives rclpy an override without a type, which it
        then refuses to declare (nor can it hold an empty typed array as an
        override).  Every list parameter here has a placeholder default that
        means "none" ([0.0], [""]), so an empty list at start-up is taken as
        that default.  (rclpy keeps the start-up overrides in
        ``_parameter_overrides``; nothing public reaches them.)"""
        from rclpy.parameter import Parameter
        overrides = getattr(node, "_parameter_overrides", {})
        for name, s in specs.items():
            ov = overrides.get(name)
            if isinstance(s.default, list) and ov is not None and \
                    ov.type_ == Parameter.Type.NOT_SET:
                del overrides[name]

    def value(self, name: str):
        return self.node.get_parameter(name).value

    def values(self) -> dict:
        return {n: self.value(n) for n in self.specs}

    def reason(self, name: str, v) -> str | None:
        s = self.specs[name]
        if isinstance(s.default, float):
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                return f"expected a number, got {v!r}"
            if not math.isfinite(v):
                return f"must be finite, got {v!r}"
        if s.lo is not None and isinstance(v, (int, float)) and not (s.lo <= v <= s.hi):
            return f"{v!r} is outside [{s.lo}, {s.hi}]"
        if s.choices and v not in s.choices:
            return f"{v!r} is not one of {list(s.choices)}"
        if s.check is not None:
            return s.check(v)
        return None

    def _validate(self, params) -> SetParametersResult:
        for p in params:
            if p.name not in self.specs:
                continue
            r = self.reason(p.name, p.value)
            if r:
                self.node.get_logger().warn(f"rejected {p.name}: {r}")
                return SetParametersResult(successful=False, reason=f"{p.name}: {r}")
        return SetParametersResult(successful=True)

    def _applied(self, params) -> None:
        if self.on_change:
            self.on_change({p.name: p.value for p in params if p.name in self.specs})


class RateLimited:
    """Log at most once per ``period`` s per key, counting what was held back."""

    def __init__(self, logger, period: float = 2.0):
        self.logger = logger
        self.period = period
        self._last: dict[str, float] = {}
        self._held: dict[str, int] = {}

    def warn(self, key: str, text: str) -> None:
        now = time.monotonic()
        if now - self._last.get(key, -1e9) >= self.period:
            held = self._held.pop(key, 0)
            suffix = f" ({held} more since last report)" if held else ""
            self.logger.warn(text + suffix)
            self._last[key] = now
        else:
            self._held[key] = self._held.get(key, 0) + 1


def diagnostic(name: str, hardware_id: str, level: int, message: str, values: dict,
               stamp=None) -> DiagnosticArray:
    """A DiagnosticArray with one status."""
    arr = DiagnosticArray()
    if stamp is not None:
        arr.header.stamp = stamp
    st = DiagnosticStatus(level=bytes([level]) if isinstance(level, int) else level,
                          name=name, message=message, hardware_id=hardware_id)
    st.values = [KeyValue(key=str(k), value=_fmt(v)) for k, v in values.items()]
    arr.status = [st]
    return arr


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


OK, WARN, ERROR, STALE = 0, 1, 2, 3


def ns_to_time(ns: int) -> Time:
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def time_to_ns(t: Time) -> int:
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


def usage(prog: str, specs: dict[str, Spec], about: str = "") -> str:
    """``--help`` text: every parameter with its default, range and meaning."""
    lines = [f"usage: {prog} [--ros-args -p NAME:=VALUE ... -r __ns:=/NAMESPACE ...]", ""]
    if about:
        lines += [about.strip(), ""]
    lines.append("parameters (set at start with -p NAME:=VALUE, later with ros2 param set;")
    lines.append("write SI micro-values with a decimal point, 1.0e-5, not 1e-5):")
    for name, s in specs.items():
        extra = []
        if s.lo is not None:
            extra.append(f"[{s.lo:g}, {s.hi:g}]")
        if s.choices:
            extra.append("one of " + "|".join(map(str, s.choices)))
        if s.read_only:
            extra.append("read-only after start")
        lines.append(f"  {name} (default {s.default!r}{'; ' if extra else ''}{'; '.join(extra)})")
        lines.append(f"      {s.description}")
    return "\n".join(lines)


def _wants_help(argv) -> bool:
    """-h / --help among the program's own arguments (before --ros-args)."""
    own = []
    for a in argv[1:]:
        if a == "--ros-args":
            break
        own.append(a)
    return "-h" in own or "--help" in own


class StartupError(Exception):
    """A start-up value that cannot work: reported in one line, exit 2."""


def run_node(factory, args=None, on_exit=None, specs: dict | None = None,
             prog: str | None = None, about: str = "") -> int:
    """The one ``main`` of every mml node (the pattern of ros2/demos' talker).

    ``-h`` / ``--help`` prints the parameters (``specs``) and returns 0.
    init, spin until Ctrl-C / SIGTERM / external shutdown, destroy, shut down.
    An invalid start-up value (range, choice, type, file) is one line on
    stderr naming the parameter, and exit code 2, never a traceback.
    A callback caught by the shutdown half-way (its publisher's context just
    became invalid) is part of a normal stop, not a crash.
    """
    import os
    import signal
    import sys

    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException
    argv = sys.argv if args is None else list(args)
    prog = prog or os.path.basename(argv[0] if argv else "node")
    if specs is not None and _wants_help(argv):
        print(usage(prog, specs, about))
        return 0
    try:
        rclpy.init(args=argv)
    except Exception as exc:  # noqa: BLE001 - malformed --ros-args
        print(f"{prog}: bad arguments: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, lambda *_: rclpy.try_shutdown())
    node = None
    code = 0
    try:
        try:
            node = factory()
        except (StartupError, ValueError, TypeError, ParameterException) as exc:
            print(f"{prog}: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}",
                  file=sys.stderr)
            return 2
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:  # noqa: BLE001
        if rclpy.ok():
            raise           # a real failure: let it show
    finally:
        if node is not None:
            if on_exit is not None:
                code = on_exit(node) or 0
            node.destroy_node()
        rclpy.try_shutdown()
    return code


def drain(subscription, callback, limit: int = 100000) -> int:
    """Take every message waiting on ``subscription`` and pass each to
    ``callback(msg, info)`` in arrival order; returns how many were taken.

    ``info`` is the middleware's message info: ``received_timestamp`` and
    ``source_timestamp`` in ns of the system clock (time.time_ns()).

    rclpy's executor takes one message per subscription per wait; a node
    whose timer keeps it busy (the swimmer's physics) would let a fast
    command stream overflow the queue.  Draining at the start of each tick
    keeps every command.  (``take_message`` on the subscription's handle is
    what rclpy's own executor calls; this is the one place we use it.)
    """
    n = 0
    with subscription.handle:
        while n < limit:
            got = subscription.handle.take_message(subscription.msg_type, subscription.raw)
            if got is None:
                break
            callback(got[0], got[1])
            n += 1
    return n


def steady_clock():
    """A clock for timers that must run on wall time whatever use_sim_time
    says (watchdogs, the swimmer's own tick)."""
    from rclpy.clock import Clock, ClockType
    return Clock(clock_type=ClockType.STEADY_TIME)
