"""MCAP files as rosbag2 writes them (profile ros2, ros2msg schemas, cdr).

No rclpy here: the writer takes serialized CDR bytes; readers decode with
the installed message classes only when asked (``decode``).
"""

from __future__ import annotations

import importlib
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from mml_msgs_py.schema import schema_text

COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
               "none": CompressionType.NONE}


def default_path(folder: str | Path = "recordings") -> Path:
    """recordings/mml_YYYYmmdd_HHMMSS[_k].mcap, never an existing name."""
    folder = Path(folder)
    stem = time.strftime("mml_%Y%m%d_%H%M%S")
    p = folder / f"{stem}.mcap"
    k = 1
    while p.exists():
        p = folder / f"{stem}_{k}.mcap"
        k += 1
    return p


def qos_yaml(profiles: list[dict]) -> str:
    """offered_qos_profiles metadata in rosbag2's YAML layout."""
    out = []
    for q in profiles:
        out.append(
            f"- history: {q.get('history', 3)}\n"
            f"  depth: {q.get('depth', 0)}\n"
            f"  reliability: {q.get('reliability', 1)}\n"
            f"  durability: {q.get('durability', 2)}\n"
            "  deadline:\n    sec: 2147483647\n    nsec: 4294967295\n"
            "  lifespan:\n    sec: 2147483647\n    nsec: 4294967295\n"
            f"  liveliness: {q.get('liveliness', 1)}\n"
            "  liveliness_lease_duration:\n    sec: 2147483647\n    nsec: 4294967295\n"
            "  avoid_ros_namespace_conventions: false")
    return "\n".join(out) if out else "[]"


@dataclass
class TopicCount:
    type: str
    received: int = 0
    written: int = 0


class BagWriter:
    """An MCAP writer that bounds what a crash can lose.

    Chunks are closed and the file flushed at least every ``flush_period_s``
    (and whenever a chunk reaches ``chunk_size``), so after SIGKILL or power
    loss at most that much data is lost; a torn file is repaired by
    :func:`recover`.  Opening never overwrites an existing file.
    """

    def __init__(self, path: str | Path, compression: str = "zstd",
                 chunk_size: int = 256 * 1024, flush_period_s: float = 0.5, fsync: bool = False):
        if compression not in COMPRESSION:
            raise ValueError(f"compression: one of {sorted(COMPRESSION)}, got {compression!r}")
        if not (1024 <= int(chunk_size) <= 1 << 30):
            raise ValueError(f"chunk_size: must be in [1 KiB, 1 GiB], got {chunk_size!r}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # 'x': fail if it exists -- never overwrite a recording
        self._f = open(self.path, "xb")
        self._w = Writer(self._f, chunk_size=int(chunk_size), compression=COMPRESSION[compression])
        self._w.start(profile="ros2", library="mml_sim recorder")
        self._schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.counts: dict[str, TopicCount] = {}
        self.flush_period = flush_period_s
        self.fsync = fsync
        self._last_flush = time.monotonic()
        self._seq: dict[int, int] = {}
        self.closed = False

    def add_topic(self, topic: str, type_name: str, offered_qos: list[dict] | None = None,
                  qos_metadata: str | None = None) -> int:
        """Register a channel; ``qos_metadata`` (YAML text) overrides ``offered_qos``."""
        if topic in self.channels:
            return self.channels[topic]
        if type_name not in self._schemas:
            self._schemas[type_name] = self._w.register_schema(
                name=type_name, encoding="ros2msg", data=schema_text(type_name).encode())
        cid = self._w.register_channel(topic=topic, message_encoding="cdr",
                                       schema_id=self._schemas[type_name],
                                       metadata={"offered_qos_profiles": qos_metadata if qos_metadata
                                                 is not None else qos_yaml(offered_qos or [])})
        self.channels[topic] = cid
        self.counts[topic] = TopicCount(type_name)
        return cid

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        cid = self.channels[topic]
        seq = self._seq.get(cid, 0)
        self._seq[cid] = seq + 1
        self._w.add_message(cid, log_time=int(log_time_ns), data=bytes(data),
                            publish_time=int(publish_time_ns), sequence=seq)
        self.counts[topic].written += 1
        if time.monotonic() - self._last_flush >= self.flush_period:
            self.flush()

    def flush(self) -> None:
        """Close the open chunk and push the bytes to the OS (and disk with fsync)."""
        # mcap 1.6.0 (pinned) has no public "close chunk now"; its private
        # finaliser is what add_message itself calls at chunk_size.
        self._w._Writer__finalize_chunk()  # noqa: SLF001
        self._f.flush()
        if self.fsync:
            os.fsync(self._f.fileno())
        self._last_flush = time.monotonic()

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        try:
            self._w.finish()
        finally:
            self._f.close()


# ------------------------------------------------------------------ reading
def get_message_class(type_name: str):
    """The Python class of 'pkg/msg/Type' from the installed packages."""
    pkg, _, name = type_name.partition("/msg/")
    if not name:
        raise ValueError(f"type: expected 'pkg/msg/Type', got {type_name!r}")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


@dataclass
class BagInfo:
    path: Path
    topics: dict[str, dict] = field(default_factory=dict)   # topic -> {type, count}
    start_ns: int = 0
    end_ns: int = 0
    messages: int = 0
    indexed: bool = True

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) * 1e-9


def info(path: str | Path) -> BagInfo:
    """Topics, types, counts and duration (from the summary, or by scanning)."""
    path = Path(path)
    bi = BagInfo(path)
    with open(path, "rb") as f:
        try:
            summary = make_reader(f).get_summary()
        except Exception:  # noqa: BLE001 - torn file (no summary): scan instead
            summary = None
        if summary is not None and summary.statistics is not None:
            st = summary.statistics
            for cid, ch in summary.channels.items():
                sch = summary.schemas.get(ch.schema_id)
                bi.topics[ch.topic] = {"type": sch.name if sch else "?",
                                       "count": st.channel_message_counts.get(cid, 0)}
            bi.start_ns, bi.end_ns = st.message_start_time, st.message_end_time
            bi.messages = st.message_count
            return bi
    bi.indexed = False
    for sch, ch, msg in iter_messages(path, tolerate_torn=True):
        t = bi.topics.setdefault(ch.topic, {"type": sch.name, "count": 0})
        t["count"] += 1
        bi.messages += 1
        bi.start_ns = msg.log_time if bi.messages == 1 else min(bi.start_ns, msg.log_time)
        bi.end_ns = max(bi.end_ns, msg.log_time)
    return bi


def iter_messages(path: str | Path, topics=None, tolerate_torn: bool = False
                  ) -> Iterator[tuple[Schema, Channel, Message]]:
    """(schema, channel, message) in file order; a torn file yields every
    complete message when ``tolerate_torn`` (the non-seeking reader)."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with open(path, "rb") as f:
        reader = StreamReader(f, skip_magic=False, emit_chunks=False)
        try:
            for rec in reader.records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Message):
                    ch = channels.get(rec.channel_id)
                    if ch is None or (topics and ch.topic not in topics):
                        continue
                    yield schemas.get(ch.schema_id), ch, rec
        except Exception:  # noqa: BLE001 - end of a torn file
            if not tolerate_torn:
                raise


def decode(schema: Schema, data: bytes):
    from rclpy.serialization import deserialize_message
    return deserialize_message(data, get_message_class(schema.name))


def recover(src: str | Path, dst: str | Path | None = None, compression: str = "zstd") -> tuple[Path, int]:
    """Rewrite a torn file into a valid, indexed one; returns (path, messages kept)."""
    src = Path(src)
    dst = Path(dst) if dst else src.with_name(src.stem + "_recovered.mcap")
    w = BagWriter(dst, compression=compression, flush_period_s=1e9)
    n = 0
    try:
        for sch, ch, msg in iter_messages(src, tolerate_torn=True):
            if ch.topic not in w.channels:      # keep the channel's QoS metadata
                w.add_topic(ch.topic, sch.name,
                            qos_metadata=ch.metadata.get("offered_qos_profiles", "[]"))
            w.write(ch.topic, msg.data, msg.log_time, msg.publish_time)
            n += 1
    finally:
        w.close()
    return dst, n
