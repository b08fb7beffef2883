"""``mml-bag`` (``ros2 run mml_sim bag``): look at and use MCAP recordings.

    mml-bag info FILE                              as ros2 bag info: distro, duration, counts
    mml-bag export FILE TOPIC [-o CSV] [--force]   one topic to CSV (flattened fields)
    mml-bag plot FILE [-o PNG] [--force]           head path and field, to PNG
    mml-bag play FILE [--rate R] [--clock] [--start-offset S] [--topics T ...]
    mml-bag recover FILE [-o OUT] [--force]        rewrite a torn file into a valid one

Nothing is ever overwritten without ``--force``, and an output is never the
input.  From Python: ``to_numpy(path, topic)`` gives the flattened fields.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from pathlib import Path

import numpy as np
from mcap.exceptions import McapError

from . import bagfile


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


class BagError(ValueError):
    """A request the file cannot answer, or an output that would destroy
    data (exit 2)."""


def check_topic(path, topic) -> None:
    topics = bagfile.info(path).topics
    if topic not in topics:
        raise BagError(f"topic {topic} is not in {path} (it has: {', '.join(sorted(topics))})")


def check_output(src, out, force: bool) -> Path:
    """The output path, refused if it is the input, or exists without force."""
    out = Path(out)
    if out.exists() and out.resolve() == Path(src).resolve():
        raise BagError(f"the output {out} is the input: refused")
    if out.exists() and not force:
        raise BagError(f"{out} exists: refused (use --force to replace it)")
    return out


def rows(path, topic):
    for sch, ch, m in bagfile.iter_messages(path, topics=[topic], tolerate_torn=True):
        row = {"log_time_ns": m.log_time, "publish_time_ns": m.publish_time}
        row.update(flatten(bagfile.decode(sch, m.data)))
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


def export_csv(path, topic, out, force: bool = False) -> int:
    """CSV (LF line ends) of every message of ``topic``; the number written."""
    check_topic(path, topic)
    out = check_output(path, out, force)
    data = list(rows(path, topic))
    keys: list[str] = []
    for r in data:
        for k in r:
            if k not in keys:
                keys.append(k)
    tmp = out.with_name(f".{out.name}.part")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys, lineterminator="\n")
        w.writeheader()
        for r in data:
            w.writerow(r)
    tmp.replace(out)
    return len(data)


def envelope(t: np.ndarray, y: np.ndarray, bins: int = 1500):
    """(t, min, max) over ``bins`` equal time bins: a fast oscillation drawn
    as its band instead of a solid block of lines."""
    if len(t) <= 2 * bins:
        return t, y, y
    edges = np.linspace(t[0], t[-1], bins + 1)
    k = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, bins - 1)
    lo = np.full(bins, np.nan)
    hi = np.full(bins, np.nan)
    np.fmin.at(lo, k, y)
    np.fmax.at(hi, k, y)
    mid = (edges[:-1] + edges[1:]) / 2
    ok = np.isfinite(lo)
    return mid[ok], lo[ok], hi[ok]


def plot(path, out, force: bool = False) -> Path:
    """PNG: the head path, and each field component as its envelope."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    out = check_output(path, out, force)
    topics = bagfile.info(path).topics
    odom = next((t for t in topics if t.endswith("/mml/head/odom")), None)
    field = next((t for t in topics if t.endswith("/mml/field")), None)
    if odom is None and field is None:
        raise BagError(f"{path} has neither <ns>/mml/head/odom nor <ns>/mml/field")
    od = to_numpy(path, odom) if odom else {}
    fl = to_numpy(path, field) if field else {}
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.5))
    if od:
        a.plot(od["pose.pose.position.x"] * 1e6, od["pose.pose.position.y"] * 1e6, lw=0.8)
        a.set_aspect("equal")
    a.set(xlabel="x (um)", ylabel="y (um)", title=f"head path ({odom})")
    if fl:
        t = fl["t"] - fl["t"][0]
        for comp, color in (("x", "C0"), ("y", "C1")):
            tm, lo, hi = envelope(t, fl[comp] * 1e3)
            if tm is t:
                b.plot(t, lo, lw=0.6, color=color, label=f"B{comp}")
            else:
                b.fill_between(tm, lo, hi, color=color, alpha=0.45, lw=0,
                               label=f"B{comp} (envelope)")
        b.legend()
    b.set(xlabel="log time (s)", ylabel="B (mT)", title=f"field ({field})")
    fig.tight_layout()
    tmp = out.with_name(f".{out.name}.part.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(out)
    return out


def recorded_qos(offered_yaml: str, depth: int = 100):
    """The profile ``play`` offers a topic: what its recorded publishers
    offered (rosbag2's metadata, version 9 words or version 8 numbers) --
    reliable / transient-local only if every one of them was, as rosbag2's
    player adapts it; keep-last ``depth``; deadline, lifespan and lease as
    recorded when all publishers agree."""
    import yaml
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    try:
        profiles = yaml.safe_load(offered_yaml) or []
    except yaml.YAMLError:
        profiles = []
    rel = [str(p.get("reliability")) for p in profiles]
    dur = [str(p.get("durability")) for p in profiles]
    q = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth)
    q.reliability = ReliabilityPolicy.RELIABLE if profiles and all(
        r in ("reliable", "1") for r in rel) else ReliabilityPolicy.BEST_EFFORT
    q.durability = DurabilityPolicy.TRANSIENT_LOCAL if profiles and all(
        d in ("transient_local", "1") for d in dur) else DurabilityPolicy.VOLATILE
    def ns(d):
        return int(d["sec"]) * 1_000_000_000 + int(d["nsec"]) if isinstance(d, dict) else None

    for key in ("deadline", "lifespan", "liveliness_lease_duration"):
        vals = {ns(p.get(key)) for p in profiles}
        if len(vals) == 1 and None not in vals and next(iter(vals)) < bagfile.INFINITE_NS:
            setattr(q, key, Duration(nanoseconds=next(iter(vals))))
    return q


def _messages_in_log_time_order(path, topics):
    """Stream (schema, channel, message) in log-time order from an indexed
    file (chunk by chunk, never the whole file in memory); a torn file is
    streamed in file order."""
    with open(path, "rb") as f:
        try:
            reader = bagfile.make_reader(f)
            indexed = reader.get_summary() is not None
        except Exception:  # noqa: BLE001 - torn
            indexed = False
        if indexed:
            yield from reader.iter_messages(topics=topics, log_time_order=True)
            return
    yield from bagfile.iter_messages(path, topics=topics, tolerate_torn=True)


def play(path, rate: float = 1.0, clock: bool = False, topics=None, context=None,
         executor_spin=None, start_offset_s: float = 0.0, progress=None,
         reliability: str | None = None, durability: str | None = None,
         wait_s: float = 3.0) -> int:
    """Republish with the recorded timing (log time deltas / rate), as
    ``ros2 bag play`` does.  Returns the number of messages published.

    * each topic is offered the QoS its publishers offered when recorded
      (:func:`recorded_qos`); ``reliability`` ("reliable" / "best_effort") and
      ``durability`` ("volatile" / "transient_local") override it for all;
    * ``clock``: the player publishes /clock itself, from the recording's
      log time, and the recorded /clock is not replayed -- never two clocks
      on one topic.  Without it, a recorded /clock is replayed like any
      topic;
    * ``start_offset_s``: skip that much of the recording's start;
    * ``progress(t_s, duration_s, count)`` is called about twice a second.
    """
    import rclpy
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock

    from mml_msgs_py import qos
    from mml_msgs_py.codecs import ns_to_time
    if not (rate > 0 and math.isfinite(rate)):
        raise BagError(f"rate: must be > 0, got {rate!r}")
    if not (start_offset_s >= 0 and math.isfinite(start_offset_s)):
        raise BagError(f"start offset: must be >= 0, got {start_offset_s!r}")
    bi = bagfile.info(path)
    wanted = set(topics) if topics else set(bi.topics)
    missing = wanted - set(bi.topics)
    if missing:
        raise BagError(f"not in {path}: {', '.join(sorted(missing))}")
    if clock:
        wanted.discard("/clock")           # the player's own clock replaces it
    own = context is None
    if own:
        rclpy.init()
    node = Node("mml_bag_play", context=context)
    spin = executor_spin or time.sleep
    n = 0
    try:
        pubs = _Publishers(node, reliability, durability)
        clock_pub = node.create_publisher(Clock, "/clock", qos.CLOCK) if clock else None
        # the publishers first, then let subscribers match (bounded, no fixed sleep)
        for ch in _summary_channels(path):
            if ch.topic in wanted:
                pubs.of(bi.topics[ch.topic]["type"], ch)
        waiting = list(pubs.made.values()) + ([clock_pub] if clock_pub is not None else [])
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline and any(p.get_subscription_count() == 0
                                                   for p in waiting):
            spin(0.01)
        start = bi.start_ns + int(start_offset_s * 1e9)
        t0 = None
        shown = time.monotonic()
        for sch, ch, m in _messages_in_log_time_order(path, sorted(wanted)):
            if m.log_time < start:
                continue
            if t0 is None:
                t0 = time.monotonic() - (m.log_time - start) * 1e-9 / rate
            if not _sleep_until(node, t0 + (m.log_time - start) * 1e-9 / rate, spin):
                return n                # stopped (SIGINT / SIGTERM) while waiting
            if clock_pub is not None:
                clock_pub.publish(Clock(clock=ns_to_time(m.log_time)))
            pubs.of(sch.name, ch).publish(m.data)     # serialized CDR, as recorded
            n += 1
            if progress is not None and time.monotonic() - shown >= 0.5:
                shown = time.monotonic()
                progress((m.log_time - bi.start_ns) * 1e-9, bi.duration_s, n)
        if progress is not None:
            progress(bi.duration_s, bi.duration_s, n)
        return n
    finally:
        node.destroy_node()
        if own:
            rclpy.try_shutdown()


class _Publishers:
    """play's publishers, one per topic, each offering the QoS its
    publishers offered when recorded (and the overrides for all)."""

    def __init__(self, node, reliability: str | None, durability: str | None):
        self.node, self.reliability, self.durability = node, reliability, durability
        self.made: dict = {}

    def of(self, type_name: str, ch):
        from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
        if ch.topic not in self.made:
            prof = recorded_qos(ch.metadata.get("offered_qos_profiles", ""))
            if self.reliability:
                prof.reliability = ReliabilityPolicy.RELIABLE \
                    if self.reliability == "reliable" else ReliabilityPolicy.BEST_EFFORT
            if self.durability:
                prof.durability = DurabilityPolicy.TRANSIENT_LOCAL \
                    if self.durability == "transient_local" else DurabilityPolicy.VOLATILE
            self.made[ch.topic] = self.node.create_publisher(
                bagfile.get_message_class(type_name), ch.topic, prof)
        return self.made[ch.topic]


def _summary_channels(path):
    """The channels of the file's summary (none for a torn file: play then
    learns them while streaming)."""
    with open(path, "rb") as f:
        try:
            return list(bagfile.make_reader(f).get_summary().channels.values())
        except Exception:  # noqa: BLE001 - torn: learn the channels while streaming
            return []


def _sleep_until(node, due: float, spin) -> bool:
    """Wait (spinning) until time.monotonic() reaches ``due``; False if the
    node's context stopped meanwhile."""
    while True:
        dt = due - time.monotonic()
        if dt <= 0:
            return node.context.ok()
        if not node.context.ok():
            return False
        spin(min(dt, 0.01))


def print_info(path) -> None:
    """What ``ros2 bag info`` shows, from the file's own records."""
    bi = bagfile.info(path)
    md = bagfile.bag_metadata(path)
    print(f"Files:             {path}")
    print(f"Bag size:          {Path(path).stat().st_size / 1024:.1f} KiB")
    print("Storage id:        mcap")
    print(f"ROS Distro:        {md.get('ros_distro', 'unknown') if md else 'unknown'}")
    print(f"Indexed:           {'yes' if bi.indexed else 'no (torn: run recover)'}")
    if bi.scan.corrupt_chunks:
        print(f"Corrupt chunks:    {bi.scan.corrupt_chunks} ({bi.scan.corrupt_bytes} bytes: "
              "failed their CRC, left out)")
    print(f"Duration:          {bi.duration_s:.3f} s")
    if bi.messages:
        print(f"Start:             {bi.start_ns * 1e-9:.9f} s")
        print(f"End:               {bi.end_ns * 1e-9:.9f} s")
    print(f"Messages:          {bi.messages}")
    print("Topic information:")
    for t, d in sorted(bi.topics.items()):
        print(f"  Topic: {t} | Type: {d['type']} | Count: {d['count']} | "
              "Serialization Format: cdr")


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mml-bag", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("info", help="topics, types, counts, duration, distro")
    p.add_argument("file")
    p = sub.add_parser("export", help="one topic to CSV")
    p.add_argument("file")
    p.add_argument("topic")
    p.add_argument("-o", "--output")
    p.add_argument("--force", action="store_true", help="replace an existing output")
    p = sub.add_parser("plot", help="head path and field to PNG")
    p.add_argument("file")
    p.add_argument("-o", "--output")
    p.add_argument("--force", action="store_true", help="replace an existing output")
    p = sub.add_parser("play", help="republish with the recorded timing and QoS")
    p.add_argument("file")
    p.add_argument("--rate", type=float, default=1.0)
    p.add_argument("--clock", action="store_true",
                   help="publish /clock from the recording's log time (the recorded /clock "
                        "is then not replayed)")
    p.add_argument("--start-offset", type=float, default=0.0, metavar="S",
                   help="skip the first S seconds of the recording")
    p.add_argument("--topics", nargs="*")
    p.add_argument("--qos-reliability", choices=("reliable", "best_effort"),
                   help="override the recorded reliability for every topic")
    p.add_argument("--qos-durability", choices=("volatile", "transient_local"),
                   help="override the recorded durability for every topic")
    p = sub.add_parser("recover", help="rewrite a torn file into a valid one")
    p.add_argument("file")
    p.add_argument("-o", "--output")
    p.add_argument("--force", action="store_true", help="replace an existing output")
    return ap


def _run(a, path: Path) -> None:
    """One subcommand on an MCAP file (checked)."""
    if a.cmd == "info":
        print_info(path)
    elif a.cmd == "export":
        out = a.output or f"{path.stem}{a.topic.replace('/', '_')}.csv"
        n = export_csv(path, a.topic, out, force=a.force)
        print(f"{n} messages of {a.topic} -> {out}")
    elif a.cmd == "plot":
        print(plot(path, a.output or path.with_suffix(".png"), force=a.force))
    elif a.cmd == "play":
        def show(t, dur, k):
            print(f"\r[playing] {t:8.2f} / {dur:.2f} s  x{a.rate:g}  {k} messages",
                  end="", file=sys.stderr, flush=True)
        n = play(path, a.rate, a.clock, a.topics, start_offset_s=a.start_offset,
                 progress=show, reliability=a.qos_reliability,
                 durability=a.qos_durability)
        print(f"\nplayed {n} messages", file=sys.stderr)
    elif a.cmd == "recover":
        r = bagfile.recover(path, a.output, force=a.force)
        print(f"recovered {r.messages} messages -> {r.path}")
        if r.corrupt_chunks:
            print(f"  {r.corrupt_chunks} chunks ({r.corrupt_bytes} bytes) failed their CRC "
                  "or would not decompress: left out, not rewritten")
        for t, k in r.lost_channels.items():
            print(f"  {t}: {k} messages skipped (its channel or schema record was lost)")
        for t in r.rebuilt_schemas:
            print(f"  {t}: schema record lost, rebuilt from the installed .msg files")


def main(argv=None):
    a = _parser().parse_args(argv)
    path = Path(a.file)
    if not path.is_file():
        print(f"mml-bag: no such file: {path}", file=sys.stderr)
        return 2
    try:
        bagfile.check_mcap(path)
    except bagfile.NotMcapError as exc:
        print(f"mml-bag: {exc}", file=sys.stderr)
        return 2
    if a.cmd == "play" and not (math.isfinite(a.rate) and a.rate > 0):
        print(f"mml-bag: --rate must be > 0, got {a.rate}", file=sys.stderr)
        return 2
    try:
        _run(a, path)
    except (BagError, FileExistsError, bagfile.DecodeError, bagfile.NotMcapError,
            McapError) as exc:
        print(f"mml-bag: {exc}", file=sys.stderr)
        return 2
    except (ValueError, OSError) as exc:
        print(f"mml-bag: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
