"""Helpers every mml node uses: declared parameters with ranges and checks,
rate-limited warnings, diagnostics and time conversions.

One implementation, so the four nodes validate and report the same way.
"""

from __future__ import annotations

import time
from typing import Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)

from .config import Spec, usage
from .status import make_status, read_status
from .watch import Watchdog


# parameters every node has or rclpy adds, besides a node's own
STANDARD_PARAMETERS = ("use_sim_time", "start_type_description_service")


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
            desc = ParameterDescriptor(description=s.description, read_only=s.read_only,
                                       dynamic_typing=s.dynamic)
            if s.lo is not None and isinstance(s.default, float):
                desc.floating_point_range = [FloatingPointRange(from_value=float(s.lo),
                                                                to_value=float(s.hi), step=0.0)]
            elif s.lo is not None and isinstance(s.default, int) and not isinstance(s.default, bool):
                desc.integer_range = [IntegerRange(from_value=int(s.lo), to_value=int(s.hi), step=1)]
            if s.choices:
                desc.additional_constraints = "one of: " + ", ".join(map(str, s.choices))
            node.declare_parameter(name, s.default, desc)
        self._refuse_unknown(node, specs)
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

    @staticmethod
    def _refuse_unknown(node, specs) -> None:
        """A start-up value for a parameter the node does not have is a typo
        (``real_time_facter:=5.0``): refused, naming the closest one, instead
        of being ignored silently.  (rclpy keeps every start-up override of
        the node in ``_parameter_overrides``, declared or not.)"""
        import difflib
        known = set(specs) | set(STANDARD_PARAMETERS)
        for name in getattr(node, "_parameter_overrides", {}):
            if name in known or name.startswith("qos_overrides."):
                continue
            close = difflib.get_close_matches(name, sorted(known), n=1)
            hint = f"; did you mean {close[0]!r}?" if close else \
                " (--help lists the parameters)"
            raise StartupError(f"unknown parameter {name!r}{hint}")

    def value(self, name: str):
        return self.node.get_parameter(name).value

    def values(self) -> dict:
        return {n: self.value(n) for n in self.specs}

    def reason(self, name: str, v) -> str | None:
        return self.specs[name].reason(v)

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


class NodeLog:
    """What a ROS-free core speaks through, in a node: info and error to the
    node's logger, warnings rate-limited per key (:class:`RateLimited`)."""

    def __init__(self, node):
        self.node, self.rl = node, RateLimited(node.get_logger())

    def info(self, text: str) -> None:
        self.node.get_logger().info(text)

    def warn(self, key: str, text: str) -> None:
        self.rl.warn(key, text)

    def error(self, text: str) -> None:
        self.node.get_logger().error(text)


def diagnostic(name: str, hardware_id: str, level: int, message: str, values: dict,
               stamp=None) -> DiagnosticArray:
    """A DiagnosticArray with one status."""
    arr = DiagnosticArray()
    if stamp is not None:
        arr.header.stamp = stamp
    arr.status = [make_status(name, hardware_id, level, message, values)]
    return arr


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


class _OrderlyStop:
    """run_node's signal handling: the first SIGINT / SIGTERM runs the node's
    ``before_shutdown()`` in the executor (a guard condition) and then shuts
    the context down; a second one interrupts whatever runs."""

    def __init__(self):
        self.asked = 0
        self.gc = None

    def on_signal(self, signum, frame):
        import rclpy
        self.asked += 1
        if self.asked > 1:
            raise KeyboardInterrupt        # a second signal: stop whatever runs
        if self.gc is not None:
            self.gc.trigger()              # the orderly stop, in the executor
        else:
            rclpy.try_shutdown()

    def arm(self, node) -> None:
        import rclpy

        def stop():
            try:
                hook = getattr(node, "before_shutdown", None)
                if hook is not None:
                    hook()
            finally:
                rclpy.try_shutdown()

        self.gc = node.create_guard_condition(stop)
        if self.asked:                     # a signal came while the node was made
            self.gc.trigger()


def one_blas_thread() -> None:
    """BLAS on one thread in this process.  A node's matrices are small, and
    OpenBLAS's worker threads busy-wait after each call: with the rig's four
    processes on a 2-core machine they took the cores from the other nodes
    (the learning environment ran 900-1700 steps/s with them, a steady 1700
    without).  ``MML_BLAS_THREADS=N`` asks for N instead (0: the library's
    default), e.g. for a swimmer with the hydrodynamic interactions on a
    machine with cores to spare.  A no-op without threadpoolctl."""
    import os
    try:
        n = int(os.environ.get("MML_BLAS_THREADS", "1"))
    except ValueError:
        n = 1
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:            # pragma: no cover - pinned in requirements.txt
        return
    if n > 0:
        threadpool_limits(limits=n)


def run_node(factory, args=None, on_exit=None, specs: dict | None = None,
             prog: str | None = None, about: str = "") -> int:
    """The one ``main`` of every mml node (the pattern of ros2/demos' talker).

    ``-h`` / ``--help`` prints the parameters (``specs``) and returns 0.
    init, spin until Ctrl-C / SIGTERM / external shutdown, destroy, shut down.
    An invalid start-up value (range, choice, type, file) is one line on
    stderr naming the parameter, and exit code 2, never a traceback.

    SIGINT and SIGTERM stop the node in order: the node's
    ``before_shutdown()`` (if it has one) runs in the executor, like any
    callback -- the recorder takes what is still queued and closes its
    file, the generator sends the field to zero -- and then the context
    shuts down.  A second signal interrupts whatever is running.  A
    callback caught by the shutdown half-way (its publisher's context just
    became invalid) is part of a normal stop, not a crash.
    """
    import os
    import signal
    import sys

    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions
    argv = sys.argv if args is None else list(args)
    prog = prog or os.path.basename(argv[0] if argv else "node")
    if specs is not None and _wants_help(argv):
        print(usage(prog, specs, about))
        return 0
    one_blas_thread()
    try:
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # noqa: BLE001 - malformed --ros-args
        print(f"{prog}: bad arguments: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    stopper = _OrderlyStop()
    signal.signal(signal.SIGINT, stopper.on_signal)
    signal.signal(signal.SIGTERM, stopper.on_signal)
    node = None
    code = 0
    try:
        try:
            node = factory()
        except (StartupError, ValueError, TypeError, ParameterException) as exc:
            print(f"{prog}: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}",
                  file=sys.stderr)
            return 2
        stopper.arm(node)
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


class PeerWatch:
    """Another rig node's status (``mml/<role>/status``), watched on wall
    time: its heartbeat.

    ``check(now)`` first takes every status waiting in the reader's queue
    (so a node busy for a while judges its peer by what arrived, not by
    when its executor got round to it), then says whether the peer is
    overdue (:class:`.watch.Watchdog`: armed by the first status, so a peer
    that never came is not a fault).  ``values`` is its newest status
    (:func:`.status.read_status`); ``on_new_instance(old, new)`` is called
    when a restarted peer (a new ``instance``) speaks."""

    def __init__(self, node, topic: str, timeout_s: float, on_new_instance=None):
        from . import qos
        self.topic = topic
        self.dog = Watchdog(timeout_s)
        self.values: dict | None = None
        self.instance = None
        self.on_new_instance = on_new_instance
        self.sub = node.create_subscription(DiagnosticStatus, topic, self._on, qos.LATCHED)

    def _on(self, msg: DiagnosticStatus, info=None) -> None:
        v = read_status(msg)
        inst = v.get("instance")
        if inst != self.instance:
            old, self.instance = self.instance, inst
            if old is not None and self.on_new_instance is not None:
                self.on_new_instance(old, inst)
        self.values = v
        self.dog.feed(time.monotonic())

    def check(self, now: float | None = None) -> bool:
        """True while the peer is overdue."""
        drain(self.sub, self._on)
        return self.dog.check(time.monotonic() if now is None else now)

    @property
    def seen(self) -> bool:
        return self.values is not None

    @property
    def gone(self) -> bool:
        return self.dog.tripped

    def get(self, key: str, default=None):
        return default if self.values is None else self.values.get(key, default)
