"""``ros2 run mml_sim recorder``: records topics to MCAP without rosbag2.

Raw (serialized) subscriptions: the CDR bytes go to the file untouched, in
the file form rosbag2 jazzy's MCAP storage writes (``bagfile.BagWriter``).
Topics are picked up as they appear: every ``<ns>/mml/*`` topic of the rig
in this node's namespace and ``/clock`` by default, or ``topics`` /
``pattern``; the first look is at once, then every 50 ms for the first
seconds, then every ``discovery_period_s``.

Log time is the receive time on the wall clock, or with ``use_sim_time``
the ROS time of /clock when the message was taken (as ``ros2 bag record
--use-sim-time``); publish time is the sender's source timestamp.  SIGINT /
SIGTERM close the file with its summary and index; a crash loses at most
``flush_period_s``.  ``max_bytes`` / ``max_duration_s`` split the recording
into numbered files (as ``ros2 bag record -b / -d``); messages larger than
``max_message_bytes`` are not written (counted, WARN).  A disk with less
than ``min_free_mb`` free is refused at start; a failed write stops the
recording with an ERROR, and the node exits 1 with per-topic counts.
"""

from __future__ import annotations

import re
import shutil
import sys
import time
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.duration import Duration
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from mml_msgs_py import names, qos
from mml_msgs_py.config import Spec
from mml_msgs_py.node_utils import Parameters, diagnostic, drain, run_node, steady_clock
from mml_msgs_py.status import ERROR, OK, WARN
from mml_msgs_py.watch import SequenceGaps

from .bagfile import BagWriter, default_path, get_message_class


def _check_pattern(v):
    try:
        re.compile(v)
    except re.error as exc:
        return f"not a regular expression ({exc})"
    return None


SPECS = {
    "output": Spec("", "MCAP file to write; empty = recordings/mml_<time>.mcap; an "
                   "existing file is never overwritten", read_only=True),
    "topics": Spec([""], "explicit topic list (overrides pattern); [''] = use pattern",
                   read_only=True),
    "pattern": Spec("", "regular expression of topics to record; empty = the rig of this "
                    "node's namespace: ^<ns>/mml/ and /clock", read_only=True,
                    check=_check_pattern),
    "compression": Spec("zstd", "chunk compression", read_only=True, choices=("zstd", "lz4", "none")),
    "chunk_size": Spec(262144, "chunk size (bytes)", 1024, 1 << 30, read_only=True),
    "flush_period_s": Spec(0.5, "close the open chunk at least this often: the most a crash "
                           "can lose (s)", 0.01, 60.0),
    "queue_depth": Spec(1000, "subscription queue depth", 1, 100000, read_only=True),
    "discovery_period_s": Spec(0.5, "how often new topics are looked for, after the first "
                               "seconds (looked for every 50 ms then) (s)", 0.05, 60.0),
    "max_bytes": Spec(0, "split: start the next numbered file when this one reaches this "
                      "size (bytes); 0 = no limit", 0, 1 << 50, read_only=True),
    "max_duration_s": Spec(0.0, "split: start the next numbered file after this much log "
                           "time (s); 0 = no limit", 0.0, 1e9, read_only=True),
    "max_message_bytes": Spec(1 << 20, "messages larger than this are not written (counted, "
                              "WARN) (bytes)", 1, 1 << 31, read_only=True),
    "min_free_mb": Spec(50.0, "refuse to start when the output's disk has less free space "
                        "(MiB)", 0.0, 1e9, read_only=True),
}

# the first seconds: look for topics this often (late joiners are caught fast)
STARTUP_DISCOVERY_S = (0.05, 3.0)


class RecorderNode(Node):
    """``stop_on_failure``: after a failed write, finish what can be
    finished and shut the process's ROS context down (the executable does;
    a node embedded in a bigger process keeps running and reports ERROR)."""

    def __init__(self, stop_on_failure: bool = False, **kwargs):
        super().__init__("recorder", **kwargs)
        self.stop_on_failure = stop_on_failure
        self.params = Parameters(self, SPECS, self._on_change)
        v = self.params.values()
        path = Path(v["output"] or str(default_path()))
        self._check_free(path, v["min_free_mb"])
        self._base = path
        self._split = (int(v["max_bytes"]), int(v["max_duration_s"] * 1e9))
        self.files = [path]
        # OSError (unwritable path, exists, full disk) reaches the caller as is
        self.bag = self._open(path)
        self._file_t0 = None
        self.topics = [t for t in v["topics"] if t]
        ns = self.get_namespace().rstrip("/")
        self.pattern = re.compile(v["pattern"] or rf"^{re.escape(ns)}/mml/.*|^/clock$")
        self.sim_time = bool(self.get_parameter("use_sim_time").value)
        self.subs = {}
        self.types = {}
        self.failed = ""
        self.too_large = 0
        self.totals: dict[str, list[int]] = {}      # topic -> [received, written], all files
        # what never reached us: holes in each topic's publication sequence
        # numbers, and the middleware's own lost-sample events
        self.gaps: dict[str, SequenceGaps] = {}
        self.lost_events: dict[str, int] = {}
        self.pub_diag = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, qos.writer(names.DIAGNOSTICS))
        self._discover()
        self._t_start = time.monotonic()
        # (timers on the steady clock: with use_sim_time the flush period,
        # the crash-loss bound, stays one of wall time, and a paused rig
        # does not stop discovery)
        self._steady = steady_clock()
        self.disc_timer = self.create_timer(STARTUP_DISCOVERY_S[0], self._discover_startup,
                                            clock=self._steady)
        self.flush_timer = self.create_timer(v["flush_period_s"], self._flush, clock=self._steady)
        self.diag_timer = self.create_timer(1.0, self._diagnostics, clock=self._steady)
        self.get_logger().info(f"recording to {self.bag.path}"
                               + (" (log time: /clock)" if self.sim_time else ""))

    def _open(self, path: Path) -> BagWriter:
        v = self.params.values()
        return BagWriter(path, v["compression"], v["chunk_size"], v["flush_period_s"])

    @staticmethod
    def _check_free(path: Path, min_free_mb: float) -> None:
        folder = path.parent if str(path.parent) else Path(".")
        probe = folder
        while not probe.exists() and probe != probe.parent:
            probe = probe.parent
        free = shutil.disk_usage(probe).free
        if free < min_free_mb * (1 << 20):
            raise OSError(f"only {free / (1 << 20):.1f} MiB free on {probe} (min_free_mb "
                          f"{min_free_mb:g}): refusing to start")

    def _discover_startup(self) -> None:
        self._discover()
        if time.monotonic() - self._t_start >= STARTUP_DISCOVERY_S[1]:
            self.destroy_timer(self.disc_timer)
            self.disc_timer = self.create_timer(self.params.value("discovery_period_s"),
                                                self._discover, clock=self._steady)

    def _on_change(self, changed):
        if "flush_period_s" in changed:
            self.bag.flush_period = changed["flush_period_s"]

    def _wanted(self, topic: str) -> bool:
        if self.topics:
            return topic in self.topics
        return bool(self.pattern.search(topic))

    def _qos_for(self, topic: str):
        """(the subscription's profile, the publishers' offered profiles as
        rosbag2 records them, the type hash)."""
        infos = self.get_publishers_info_by_topic(topic)
        offered = []
        reliable, transient = True, bool(infos)
        type_hash = ""
        for i in infos:
            q = i.qos_profile
            offered.append({"history": int(q.history), "depth": int(q.depth),
                            "reliability": int(q.reliability), "durability": int(q.durability),
                            "liveliness": int(q.liveliness),
                            "deadline_ns": q.deadline.nanoseconds,
                            "lifespan_ns": q.lifespan.nanoseconds,
                            "liveliness_lease_ns": q.liveliness_lease_duration.nanoseconds,
                            "avoid_ros_namespace_conventions":
                                bool(q.avoid_ros_namespace_conventions)})
            type_hash = type_hash or str(i.topic_type_hash)
            reliable &= q.reliability == ReliabilityPolicy.RELIABLE
            transient &= q.durability == DurabilityPolicy.TRANSIENT_LOCAL
        profile = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=self.params.value("queue_depth"),
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE)
        return profile, offered, type_hash

    def _discover(self):
        if self.failed:
            return
        for topic, types in self.get_topic_names_and_types():
            if topic in self.subs or not self._wanted(topic) or not types:
                continue
            type_name = types[0]
            try:
                cls = get_message_class(type_name)
                profile, offered, type_hash = self._qos_for(topic)
                if not offered:
                    continue        # no publisher yet: wait to learn its QoS
                self.bag.add_topic(topic, type_name, offered, type_hash=type_hash)
            except (LookupError, ImportError, ValueError) as exc:
                self.get_logger().warn(f"cannot record {topic} ({type_name}): {exc}")
                self.subs[topic] = None
                continue
            except OSError as exc:
                self._fail(f"write failed: {exc}")
                return
            self.types[topic] = (type_name, offered, type_hash)
            self.totals.setdefault(topic, [0, 0])
            self.gaps.setdefault(topic, SequenceGaps())
            self.lost_events.setdefault(topic, 0)
            events = SubscriptionEventCallbacks(
                message_lost=lambda st, t=topic: self._on_lost(t, st))
            self.subs[topic] = self.create_subscription(
                cls, topic, lambda data, info, t=topic: self._on_burst(t, data, info), profile,
                raw=True, event_callbacks=events)
            self.get_logger().info(f"recording {topic} [{type_name}]")

    def _log_time(self) -> int:
        return self.get_clock().now().nanoseconds if self.sim_time else time.time_ns()

    def _on_lost(self, topic, status) -> None:
        n = int(getattr(status, "total_count_change", 0) or 0)
        self.lost_events[topic] = self.lost_events.get(topic, 0) + n
        self.get_logger().warn(f"{topic}: the middleware lost {n} messages before they reached "
                               "the recorder", throttle_duration_sec=2.0)

    def _on_burst(self, topic, data, info):
        """One message from the executor, then every other one waiting on
        that topic: the executor's work per wake-up, not per message, bounds
        the rate the recorder keeps up with."""
        self._on_msg(topic, data, info)
        sub = self.subs.get(topic)
        if sub is not None:
            drain(sub, lambda d, i: self._on_msg(topic, d, i))

    def take_pending(self) -> int:
        """Every message still waiting in a reader's queue, written (before
        the file closes)."""
        n = 0
        for topic, sub in list(self.subs.items()):
            if sub is not None:
                try:
                    n += drain(sub, lambda d, i, t=topic: self._on_msg(t, d, i))
                except Exception:  # noqa: BLE001 - a handle already gone at shutdown
                    pass
        return n

    def before_shutdown(self) -> None:
        """SIGINT / SIGTERM: what is queued goes into the file first."""
        self.take_pending()

    def _on_msg(self, topic, data, info):
        now = self._log_time()
        self.gaps[topic].note(info.get("publication_sequence_number"))
        c = self.bag.counts[topic]
        c.received += 1
        self.totals[topic][0] += 1
        if self.failed or self.bag.closed:
            return
        if len(data) > self.params.value("max_message_bytes"):
            c.dropped_too_large += 1
            self.too_large += 1
            self.get_logger().warn(f"{topic}: a {len(data)}-byte message is over "
                                   f"max_message_bytes: not written ({self.too_large} so far)",
                                   throttle_duration_sec=2.0)
            return
        try:
            self._maybe_split(now)
            self.bag.write(topic, data, now, int(info.get("source_timestamp", 0)) or time.time_ns())
            self.totals[topic][1] += 1
        except OSError as exc:
            self._fail(f"write failed: {exc}")

    def _maybe_split(self, now: int) -> None:
        """Start the next numbered file when this one is full (bytes or log time)."""
        max_bytes, max_ns = self._split
        if self._file_t0 is None:
            self._file_t0 = now
        if not ((max_bytes and self.bag.bytes_written >= max_bytes) or
                (max_ns and now - self._file_t0 >= max_ns)):
            return
        self.bag.close()
        k = len(self.files)
        nxt = self._base.with_name(f"{self._base.stem}_{k}{self._base.suffix}")
        old = self.bag
        self.bag = self._open(nxt)
        self.files.append(nxt)
        self._file_t0 = now
        for topic, (type_name, offered, type_hash) in self.types.items():
            self.bag.add_topic(topic, type_name, offered, type_hash=type_hash)
        self.get_logger().info(f"split: {old.path.name} done, recording to {nxt}")

    def _flush(self):
        if self.failed or self.bag.closed:
            return
        try:
            self.bag.flush()
        except OSError as exc:
            self._fail(f"flush failed: {exc}")

    def _fail(self, why: str):
        """Stop recording: close the file as far as the disk lets us (what
        was flushed stays readable; ``mml-bag recover`` rebuilds an index the
        disk had no room for), report ERROR, and with ``stop_on_failure``
        end the process (exit 1, with the per-topic counts)."""
        if self.failed:
            return
        self.failed = why
        self.get_logger().error(f"recording stopped: {why} (file {self.bag.path})")
        try:
            self.bag.close()
        except OSError as exc:
            self.get_logger().error(f"the file could not be finished ({exc}): run "
                                    f"`mml-bag recover {self.bag.path}`")
        self._diagnostics()
        if self.stop_on_failure:
            # the ERROR must reach /diagnostics before the process goes: wait
            # (at most 2 s) until every matched reader has acknowledged it
            try:
                self.pub_diag.wait_for_all_acked(Duration(seconds=2))
            except Exception:  # noqa: BLE001 - a context already going down
                pass
            self.context.try_shutdown()

    def lost(self, topic: str) -> int:
        """Messages of ``topic`` its publishers sent that never reached the
        recorder (the larger of the sequence gaps and the middleware's
        lost-sample count)."""
        return max(self.gaps[topic].lost, self.lost_events.get(topic, 0))

    def summary(self) -> str:
        """Per-topic counts over every file of the recording."""
        lines = [", ".join(str(f) for f in self.files) + ":"]
        for t, (received, written) in sorted(self.totals.items()):
            lost = self.lost(t)
            lines.append(f"  {t:28s} {self.types[t][0]:40s} received {received:8d}  "
                         f"written {written:8d}" + (f"  LOST {lost:8d}" if lost else ""))
        if self.too_large:
            lines.append(f"  {self.too_large} messages over max_message_bytes not written")
        if self.failed:
            lines.append(f"  ERROR: {self.failed}")
        return "\n".join(lines)

    def _diagnostics(self):
        vals = {"file": str(self.bag.path), "files": len(self.files),
                "bytes": self.bag.bytes_written, "too_large": self.too_large}
        lost_total = 0
        for t, (received, written) in self.totals.items():
            vals[f"{t} received"] = received
            vals[f"{t} written"] = written
            vals[f"{t} lost"] = self.lost(t)
            lost_total += self.lost(t)
        vals["lost"] = lost_total
        lvl, msg = (ERROR, self.failed) if self.failed else (OK, f"recording to {self.bag.path}")
        if not self.failed and lost_total:
            lvl, msg = WARN, (f"{lost_total} messages never reached the recorder (per topic: "
                              "'<topic> lost')")
        self.pub_diag.publish(diagnostic("mml: recorder", self.get_fully_qualified_name(),
                                         lvl, msg, vals))

    def close(self):
        """Finish the file (summary, index) first -- with what is still queued
        -- later messages are counted, not written.  Tolerates a context
        already shut down (SIGINT during a callback)."""
        if not self.bag.closed and not self.failed:
            self.take_pending()
        try:
            self.bag.close()
        except OSError as exc:
            self.failed = self.failed or f"closing failed: {exc}"
        for sub in list(self.subs.values()):
            if sub is not None:
                try:
                    self.destroy_subscription(sub)
                except Exception:  # noqa: BLE001 - handle already gone at shutdown
                    pass
        self.subs.clear()
        try:
            self.disc_timer.cancel()
        except Exception:  # noqa: BLE001
            pass


def _finish(node) -> int:
    node.close()
    print(node.summary(), flush=True)
    return 1 if node.failed else 0


def main(args=None):
    try:
        code = run_node(lambda: RecorderNode(stop_on_failure=True), args, on_exit=_finish,
                        specs=SPECS, prog="recorder",
                        about="Records the rig's topics to MCAP (no rosbag2 needed).")
    except OSError as exc:   # unwritable path, existing file, full disk at open
        print(f"recorder: cannot record: {exc}", file=sys.stderr)
        code = 2
    except Exception as exc:  # noqa: BLE001 - a callback failed as the context went down
        if "context" not in str(exc).lower():
            raise
        code = 1
    sys.exit(code)


if __name__ == "__main__":
    main()
