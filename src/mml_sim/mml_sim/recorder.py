"""``ros2 run mml_sim recorder``: records topics to MCAP without rosbag2.

Raw (serialized) subscriptions: the CDR bytes go to the file untouched.
Topics are picked up as they appear (every <ns>/mml/* topic and /clock by
default -- of the rig in this node's namespace -- or ``topics`` / ``pattern``).  log time = receive time, publish
time = the sender's source timestamp.  SIGINT / SIGTERM close the file
with its summary and index; a crash loses at most ``flush_period_s``.
"""

from __future__ import annotations

import re
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from mml_msgs_py import names, qos
from mml_msgs_py.node_utils import ERROR, OK, Parameters, Spec, diagnostic, run_node

from .mcap_io import BagWriter, default_path, get_message_class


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
    "discovery_period_s": Spec(0.5, "how often new topics are looked for (s)", 0.05, 60.0),
}


class RecorderNode(Node):
    def __init__(self, **kwargs):
        super().__init__("recorder", **kwargs)
        self.params = Parameters(self, SPECS, self._on_change)
        v = self.params.values()
        path = v["output"] or str(default_path())
        # OSError (unwritable path, exists, full disk) reaches the caller as is
        self.bag = BagWriter(path, v["compression"], v["chunk_size"], v["flush_period_s"])
        self.topics = [t for t in v["topics"] if t]
        ns = self.get_namespace().rstrip("/")
        self.pattern = re.compile(v["pattern"] or rf"^{re.escape(ns)}/mml/.*|^/clock$")
        self.subs = {}
        self.failed = ""
        self.pub_diag = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, qos.DIAGNOSTICS)
        self._discover()
        self.disc_timer = self.create_timer(v["discovery_period_s"], self._discover)
        self.flush_timer = self.create_timer(v["flush_period_s"], self._flush)
        self.diag_timer = self.create_timer(1.0, self._diagnostics)
        self.get_logger().info(f"recording to {self.bag.path}")

    def _on_change(self, changed):
        if "flush_period_s" in changed:
            self.bag.flush_period = changed["flush_period_s"]

    def _wanted(self, topic: str) -> bool:
        if self.topics:
            return topic in self.topics
        return bool(self.pattern.search(topic))

    def _qos_for(self, topic: str):
        infos = self.get_publishers_info_by_topic(topic)
        offered = []
        reliable, transient = True, bool(infos)
        for i in infos:
            q = i.qos_profile
            offered.append({"history": int(q.history), "depth": int(q.depth),
                            "reliability": int(q.reliability), "durability": int(q.durability),
                            "liveliness": int(q.liveliness)})
            reliable &= q.reliability == ReliabilityPolicy.RELIABLE
            transient &= q.durability == DurabilityPolicy.TRANSIENT_LOCAL
        profile = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=self.params.value("queue_depth"),
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE)
        return profile, offered

    def _discover(self):
        if self.failed:
            return
        for topic, types in self.get_topic_names_and_types():
            if topic in self.subs or not self._wanted(topic) or not types:
                continue
            type_name = types[0]
            try:
                cls = get_message_class(type_name)
                profile, offered = self._qos_for(topic)
                if not offered:
                    continue        # no publisher yet: wait to learn its QoS
                self.bag.add_topic(topic, type_name, offered)
            except (LookupError, ImportError, ValueError) as exc:
                self.get_logger().warn(f"cannot record {topic} ({type_name}): {exc}")
                self.subs[topic] = None
                continue
            self.subs[topic] = self.create_subscription(
                cls, topic, lambda data, info, t=topic: self._on_msg(t, data, info), profile, raw=True)
            self.get_logger().info(f"recording {topic} [{type_name}]")

    def _on_msg(self, topic, data, info):
        now = time.time_ns()
        c = self.bag.counts[topic]
        c.received += 1
        if self.failed or self.bag.closed:
            return
        try:
            self.bag.write(topic, data, now, int(info.get("source_timestamp", now)) or now)
        except OSError as exc:
            self._fail(f"write failed: {exc}")

    def _flush(self):
        if self.failed or self.bag.closed:
            return
        try:
            self.bag.flush()
        except OSError as exc:
            self._fail(f"flush failed: {exc}")

    def _fail(self, why: str):
        self.failed = why
        self.get_logger().error(f"recording stopped: {why} (file {self.bag.path})")

    def summary(self) -> str:
        lines = [f"{self.bag.path}:"]
        for t, c in sorted(self.bag.counts.items()):
            lines.append(f"  {t:28s} {c.type:40s} received {c.received:8d}  written {c.written:8d}")
        return "\n".join(lines)

    def _diagnostics(self):
        vals = {}
        for t, c in self.bag.counts.items():
            vals[f"{t} received"] = c.received
            vals[f"{t} written"] = c.written
        lvl, msg = (ERROR, self.failed) if self.failed else (OK, f"recording to {self.bag.path}")
        self.pub_diag.publish(diagnostic("mml: recorder", self.get_fully_qualified_name(),
                                         lvl, msg, vals))

    def close(self):
        """Finish the file (summary, index) first; later messages are counted, not
        written.  Tolerates a context already shut down (SIGINT during a callback)."""
        self.bag.close()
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
        code = run_node(RecorderNode, args, on_exit=_finish, specs=SPECS, prog="recorder",
                        about="Records the rig's topics to MCAP (no rosbag2 needed).")
    except OSError as exc:   # unwritable path, existing file, full disk at open
        print(f"recorder: cannot record: {exc}", file=sys.stderr)
        code = 2
    sys.exit(code)


if __name__ == "__main__":
    main()
