"""``mml-bag`` (``ros2 run mml_sim bag``): look at and use MCAP recordings.

    mml-bag info FILE                    topics, types, counts, duration
    mml-bag export FILE TOPIC [-o CSV]   one topic to CSV (flattened fields)
    mml-bag plot FILE [-o PNG]           head path and field, to PNG
    mml-bag play FILE [--rate R] [--clock] [--topics T ...]
    mml-bag recover FILE [-o OUT]        rewrite a torn file into a valid one

From Python: ``to_numpy(path, topic)`` gives the flattened fields as arrays.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from pathlib import Path

import numpy as np

from . import mcap_io


def flatten(msg, prefix: str = "") -> dict:
    """Numeric and string leaves of a message, 'a.b[i].c' -> value."""
    out = {}
    if hasattr(msg, "get_fields_and_field_types"):
        for name in msg.get_fields_and_field_types():
            out.update(flatten(getattr(msg, name), f"{prefix}{name}."))
        return out
    key = prefix[:-1]
    if isinstance(msg, (list, tuple)) or (hasattr(msg, "__len__") and hasattr(msg, "dtype")):
        for i, v in enumerate(msg):
            out.update(flatten(v, f"{key}[{i}]."))
        return out
    if isinstance(msg, (bytes, bytearray)):
        out[key] = int.from_bytes(msg, "little") if len(msg) == 1 else msg.hex()
    else:
        out[key] = msg
    return out


def rows(path, topic):
    for sch, ch, m in mcap_io.iter_messages(path, topics=[topic], tolerate_torn=True):
        row = {"log_time_ns": m.log_time, "publish_time_ns": m.publish_time}
        row.update(flatten(mcap_io.decode(sch, m.data)))
        yield row


def to_numpy(path, topic) -> dict[str, np.ndarray]:
    """Every numeric field of ``topic`` as an array (NaN where absent), plus
    ``t`` (log time, s) and ``t_pub`` (publish time, s)."""
    data = list(rows(path, topic))
    keys: list[str] = []
    for r in data:
        for k, v in r.items():
            if k not in keys and isinstance(v, (int, float)) and not isinstance(v, bool):
                keys.append(k)
    out = {k: np.array([r.get(k, math.nan) for r in data], dtype=float) for k in keys}
    if data:
        out["t"] = out["log_time_ns"] * 1e-9
        out["t_pub"] = out["publish_time_ns"] * 1e-9
    return out


def export_csv(path, topic, out) -> int:
    data = list(rows(path, topic))
    keys: list[str] = []
    for r in data:
        for k in r:
            if k not in keys:
                keys.append(k)
    with open(out, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in data:
            w.writerow(r)
    return len(data)


def plot(path, out) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    od = to_numpy(path, "/mml/head/odom")
    fl = to_numpy(path, "/mml/field")
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.5))
    if od:
        a.plot(od["pose.pose.position.x"] * 1e6, od["pose.pose.position.y"] * 1e6, lw=0.8)
        a.set_aspect("equal")
    a.set(xlabel="x (um)", ylabel="y (um)", title="head path (/mml/head/odom)")
    if fl:
        t = fl["t"] - fl["t"][0]
        b.plot(t, fl["x"] * 1e3, lw=0.6, label="Bx")
        b.plot(t, fl["y"] * 1e3, lw=0.6, label="By")
        b.legend()
    b.set(xlabel="receive time (s)", ylabel="B (mT)", title="field (/mml/field)")
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def play(path, rate: float = 1.0, clock: bool = False, topics=None, context=None,
         executor_spin=None) -> int:
    """Republish with the recorded timing (log time deltas / rate).  Returns count."""
    import rclpy
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock

    from mml_msgs_py import qos
    from mml_msgs_py.node_utils import ns_to_time
    if not (rate > 0 and math.isfinite(rate)):
        raise ValueError(f"rate: must be > 0, got {rate!r}")
    own = context is None
    if own:
        rclpy.init()
    node = Node("mml_bag_play", context=context)
    pubs = {}
    n = 0
    try:
        msgs = list(mcap_io.iter_messages(path, topics=topics, tolerate_torn=True))
        msgs.sort(key=lambda r: r[2].log_time)
        for sch, ch, m in msgs:
            if ch.topic not in pubs:
                prof = qos.BY_TOPIC.get(ch.topic, qos.STATE)
                pubs[ch.topic] = node.create_publisher(mcap_io.get_message_class(sch.name),
                                                       ch.topic, prof)
        clock_pub = node.create_publisher(Clock, "/clock", qos.CLOCK) if clock else None
        # let subscribers discover us (no fixed sleep: wait for matches, bounded)
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and any(p.get_subscription_count() == 0
                                                   for p in pubs.values()):
            (executor_spin or time.sleep)(0.01)
        if not msgs:
            return 0
        t0_log = msgs[0][2].log_time
        t0 = time.monotonic()
        for sch, ch, m in msgs:
            due = t0 + (m.log_time - t0_log) * 1e-9 / rate
            while True:
                dt = due - time.monotonic()
                if dt <= 0:
                    break
                (executor_spin or time.sleep)(min(dt, 0.01))
            if clock_pub is not None:
                clock_pub.publish(Clock(clock=ns_to_time(m.log_time)))
            pubs[ch.topic].publish(m.data)     # serialized CDR, as recorded
            n += 1
        return n
    finally:
        node.destroy_node()
        if own:
            rclpy.try_shutdown()


def main(argv=None):
    ap = argparse.ArgumentParser(prog="mml-bag", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("info"); p.add_argument("file")
    p = sub.add_parser("export"); p.add_argument("file"); p.add_argument("topic")
    p.add_argument("-o", "--output")
    p = sub.add_parser("plot"); p.add_argument("file"); p.add_argument("-o", "--output")
    p = sub.add_parser("play"); p.add_argument("file"); p.add_argument("--rate", type=float, default=1.0)
    p.add_argument("--clock", action="store_true"); p.add_argument("--topics", nargs="*")
    p = sub.add_parser("recover"); p.add_argument("file"); p.add_argument("-o", "--output")
    a = ap.parse_args(argv)
    path = Path(a.file)
    if not path.is_file():
        print(f"mml-bag: no such file: {path}", file=sys.stderr)
        return 2
    try:
        if a.cmd == "info":
            bi = mcap_io.info(path)
            print(f"Files:     {path}\nIndexed:   {'yes' if bi.indexed else 'no (torn: run recover)'}")
            print(f"Duration:  {bi.duration_s:.3f} s\nMessages:  {bi.messages}\nTopics:")
            for t, d in sorted(bi.topics.items()):
                print(f"  {t:28s} {d['type']:40s} {d['count']:8d}")
        elif a.cmd == "export":
            out = a.output or f"{path.stem}{a.topic.replace('/', '_')}.csv"
            n = export_csv(path, a.topic, out)
            print(f"{n} messages of {a.topic} -> {out}")
        elif a.cmd == "plot":
            print(plot(path, a.output or path.with_suffix(".png")))
        elif a.cmd == "play":
            print(f"played {play(path, a.rate, a.clock, a.topics)} messages")
        elif a.cmd == "recover":
            out, n = mcap_io.recover(path, a.output)
            print(f"recovered {n} messages -> {out}")
    except (ValueError, OSError) as exc:
        print(f"mml-bag: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
