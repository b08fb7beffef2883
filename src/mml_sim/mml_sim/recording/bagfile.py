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

from mcap.reader import make_reader as _make_reader
from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

from mml_msgs_py.schema import schema_text

from .writer import McapWriter

COMPRESSION = ("zstd", "lz4", "none")
ROS_DISTRO = "jazzy"
INFINITE_NS = 2**63 - 1            # RMW_DURATION_INFINITE, as rmw reports it

# rmw's QoS enums (rclpy's have the same values) -> the words rosbag2 jazzy
# writes (rmw_qos_*_to_str; "unknown" for UNKNOWN and anything unnamed)
_HISTORY = {0: "system_default", 1: "keep_last", 2: "keep_all", 3: "unknown"}
_RELIABILITY = {0: "system_default", 1: "reliable", 2: "best_effort", 3: "unknown",
                4: "best_available"}
_DURABILITY = {0: "system_default", 1: "transient_local", 2: "volatile", 3: "unknown",
               4: "best_available"}
_LIVELINESS = {0: "system_default", 1: "automatic", 3: "manual_by_topic", 4: "unknown",
               5: "best_available"}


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


# ------------------------------------------------------ rosbag2's YAML forms
def _duration(ns: int, indent: str) -> str:
    ns = int(ns)
    return f"\n{indent}  sec: {ns // 1_000_000_000}\n{indent}  nsec: {ns % 1_000_000_000}"


def _profile_lines(q: dict, indent: str) -> str:
    """One QoS profile as a YAML block mapping (the first line unindented)."""
    word = lambda table, key, default: table.get(int(q.get(key, default)), "unknown")  # noqa: E731
    return (f"history: {word(_HISTORY, 'history', 3)}\n"
            f"{indent}depth: {int(q.get('depth', 0))}\n"
            f"{indent}reliability: {word(_RELIABILITY, 'reliability', 1)}\n"
            f"{indent}durability: {word(_DURABILITY, 'durability', 2)}\n"
            f"{indent}deadline:{_duration(q.get('deadline_ns', INFINITE_NS), indent)}\n"
            f"{indent}lifespan:{_duration(q.get('lifespan_ns', INFINITE_NS), indent)}\n"
            f"{indent}liveliness: {word(_LIVELINESS, 'liveliness', 1)}\n"
            f"{indent}liveliness_lease_duration:"
            f"{_duration(q.get('liveliness_lease_ns', INFINITE_NS), indent)}\n"
            f"{indent}avoid_ros_namespace_conventions: "
            f"{'true' if q.get('avoid_ros_namespace_conventions') else 'false'}")


def qos_yaml(profiles: list[dict], indent: str = "") -> str:
    """offered_qos_profiles as rosbag2 jazzy writes them (metadata version 9:
    the policies as words, the publishers' real deadline, lifespan and
    lease).  ``profiles``: dicts of history, depth, reliability, durability,
    liveliness (rmw enum values), deadline_ns, lifespan_ns,
    liveliness_lease_ns, avoid_ros_namespace_conventions."""
    if not profiles:
        return "[]"
    return "\n".join(f"{indent}- " + _profile_lines(q, indent + "  ") for q in profiles)


def _yaml_str(v: str) -> str:
    return '""' if v == "" else v


def serialized_metadata(path: Path, topics: list[dict], start_ns: int | None,
                        end_ns: int | None, compression: str = "") -> str:
    """The ``serialized_metadata`` of the ``rosbag2`` metadata record, as
    rosbag2 jazzy's MCAP storage writes it (BagMetadata version 9, the
    layout of metadata.yaml).  ``topics``: dicts of name, type, offered
    (profiles), type_hash, count."""
    n = sum(int(t["count"]) for t in topics)
    start = INFINITE_NS if start_ns is None else int(start_ns)
    dur = 0 if start_ns is None or end_ns is None else int(end_ns) - int(start_ns)
    lines = ["version: 9", "storage_identifier: mcap",
             f"duration:\n  nanoseconds: {dur}",
             f"starting_time:\n  nanoseconds_since_epoch: {start}",
             f"message_count: {n}"]
    if topics:
        block = ["topics_with_message_count:"]
        for t in sorted(topics, key=lambda t: t["name"]):
            offered = qos_yaml(t["offered"], indent="        ")
            block.append(
                f"  - topic_metadata:\n"
                f"      name: {t['name']}\n"
                f"      type: {t['type']}\n"
                f"      serialization_format: cdr\n"
                f"      offered_qos_profiles:\n"
                f"{offered if t['offered'] else '        []'}\n"
                f"      type_description_hash: {_yaml_str(t.get('type_hash', ''))}\n"
                f"    message_count: {int(t['count'])}")
        lines.append("\n".join(block))
    else:
        lines.append("topics_with_message_count:\n  []")
    lines += ['compression_format: ""', 'compression_mode: ""',
              f"relative_file_paths:\n  - {path.name}",
              f"files:\n  - path: {path.name}\n    starting_time:\n"
              f"      nanoseconds_since_epoch: {start}\n    duration:\n"
              f"      nanoseconds: {dur}\n    message_count: {n}",
              "custom_data: ~", f"ros_distro: {ROS_DISTRO}"]
    return "\n".join(lines)


@dataclass
class TopicCount:
    type: str
    received: int = 0
    written: int = 0
    dropped_too_large: int = 0


@dataclass
class _Topic:
    channel_id: int
    type: str
    offered: list
    type_hash: str


class BagWriter:
    """An MCAP file as rosbag2 jazzy's MCAP storage writes it, which bounds
    what a crash can lose.

    Profile ``ros2``, ros2msg schemas (:func:`schema_text`), ``cdr``
    channels with ``offered_qos_profiles`` and ``topic_type_hash``, and a
    ``rosbag2`` metadata record (``serialized_metadata``) at open and at
    close, so that ``ros2 bag info`` shows distro, counts and duration.
    Chunks are closed and the file flushed at least every
    ``flush_period_s`` (and whenever a chunk reaches ``chunk_size``), so
    after SIGKILL or power loss at most that much data is lost; a torn file
    is repaired by :func:`recover`.  Opening never overwrites a file.
    """

    def __init__(self, path: str | Path, compression: str = "zstd",
                 chunk_size: int = 256 * 1024, flush_period_s: float = 0.5, fsync: bool = False):
        if compression not in COMPRESSION:
            raise ValueError(f"compression: one of {list(COMPRESSION)}, got {compression!r}")
        if not (1024 <= int(chunk_size) <= 1 << 30):
            raise ValueError(f"chunk_size: must be in [1 KiB, 1 GiB], got {chunk_size!r}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # 'x': fail if it exists -- never overwrite a recording
        self._f = open(self.path, "xb")
        self._w = McapWriter(self._f, profile="ros2", library="mml_sim recorder",
                             compression=compression, chunk_size=int(chunk_size))
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, _Topic] = {}
        self.counts: dict[str, TopicCount] = {}
        self.flush_period = flush_period_s
        self.fsync = fsync
        self._last_flush = time.monotonic()
        self._seq: dict[int, int] = {}
        self._t0 = None
        self._t1 = None
        self.closed = False
        self._w.add_metadata("rosbag2", {"serialized_metadata": self._metadata()})

    @property
    def channels(self) -> dict[str, int]:
        return {t: v.channel_id for t, v in self._topics.items()}

    @property
    def bytes_written(self) -> int:
        return self._w.position

    def _metadata(self) -> str:
        return serialized_metadata(self.path, [
            {"name": name, "type": t.type, "offered": t.offered, "type_hash": t.type_hash,
             "count": self.counts[name].written} for name, t in self._topics.items()],
            self._t0, self._t1)

    def add_topic(self, topic: str, type_name: str, offered_qos: list[dict] | None = None,
                  type_hash: str = "", schema: tuple[str, bytes] | None = None,
                  qos_metadata: str | None = None) -> int:
        """Register a channel.  ``schema`` = (encoding, bytes) to store as
        given (recover copies what the file held); else the rosbag2 text of
        the installed .msg files.  ``qos_metadata`` (YAML text) is stored as
        given instead of ``offered_qos``."""
        if topic in self._topics:
            return self._topics[topic].channel_id
        if type_name not in self._schemas:
            sid = len(self._schemas) + 1
            enc, data = schema if schema is not None else ("ros2msg",
                                                           schema_text(type_name).encode())
            self._w.add_schema(sid, type_name, enc, data)
            self._schemas[type_name] = sid
        cid = len(self._topics) + 1
        meta = {"offered_qos_profiles": qos_metadata if qos_metadata is not None
                else qos_yaml(offered_qos or []), "topic_type_hash": type_hash}
        self._w.add_channel(cid, self._schemas[type_name], topic, "cdr", meta)
        self._topics[topic] = _Topic(cid, type_name, list(offered_qos or []), type_hash)
        self.counts[topic] = TopicCount(type_name)
        return cid

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        cid = self._topics[topic].channel_id
        seq = self._seq.get(cid, 0)
        self._seq[cid] = seq + 1
        self._w.add_message(cid, seq, int(log_time_ns), int(publish_time_ns), bytes(data))
        self._t0 = log_time_ns if self._t0 is None else min(self._t0, log_time_ns)
        self._t1 = log_time_ns if self._t1 is None else max(self._t1, log_time_ns)
        self.counts[topic].written += 1
        if time.monotonic() - self._last_flush >= self.flush_period:
            self.flush()

    def flush(self) -> None:
        """Close the open chunk and push the bytes to the OS (and disk with fsync)."""
        self._w.close_chunk()
        self._f.flush()
        if self.fsync:
            os.fsync(self._f.fileno())
        self._last_flush = time.monotonic()

    def close(self) -> None:
        """The final rosbag2 metadata, the summary and the index.  After a
        write error the summary may not fit: the file is closed anyway (what
        was flushed is readable, and ``recover`` rebuilds the index)."""
        if self.closed:
            return
        self.closed = True
        try:
            self._w.close_chunk()
            self._w.add_metadata("rosbag2", {"serialized_metadata": self._metadata()})
            self._w.finish()
            self._f.flush()
        finally:
            try:
                self._f.close()
            except OSError:
                pass           # the error that matters was raised above


# ------------------------------------------------------------------ reading
MAGIC = b"\x89MCAP0\r\n"


class NotMcapError(ValueError):
    """A file that is not an MCAP recording (no MCAP magic at its start)."""


def check_mcap(path) -> None:
    """NotMcapError unless ``path`` starts with the MCAP magic."""
    try:
        with open(path, "rb") as f:
            head = f.read(len(MAGIC))
    except OSError as exc:
        raise NotMcapError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if head != MAGIC:
        raise NotMcapError(f"{path} is not an MCAP file (no MCAP magic at its start)")


def make_reader(f):
    """The mcap package's indexed reader, checking every CRC it reads."""
    return _make_reader(f, validate_crcs=True)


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
    scan: "ScanReport" = field(default_factory=lambda: ScanReport())

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) * 1e-9


def info(path: str | Path) -> BagInfo:
    """Topics, types, counts and duration (from the summary, or by scanning).
    NotMcapError for a file that is not MCAP."""
    path = Path(path)
    check_mcap(path)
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
    for sch, ch, msg in iter_messages(path, tolerate_torn=True, report=bi.scan):
        t = bi.topics.setdefault(ch.topic, {"type": sch.name, "count": 0})
        t["count"] += 1
        bi.messages += 1
        bi.start_ns = msg.log_time if bi.messages == 1 else min(bi.start_ns, msg.log_time)
        bi.end_ns = max(bi.end_ns, msg.log_time)
    return bi


def bag_metadata(path) -> dict | None:
    """The newest ``rosbag2`` metadata record's ``serialized_metadata``, parsed
    (what ``ros2 bag info`` reads), or None."""
    import yaml
    found = None
    try:
        with open(path, "rb") as f:
            for m in make_reader(f).iter_metadata():
                if m.name == "rosbag2" and "serialized_metadata" in m.metadata:
                    found = m.metadata["serialized_metadata"]
    except Exception:  # noqa: BLE001 - torn file: scan the records
        for rec in _records(path):
            if isinstance(rec, Metadata) and rec.name == "rosbag2":
                found = rec.metadata.get("serialized_metadata", found)
    return yaml.safe_load(found) if found else None


@dataclass
class ScanReport:
    """What a scan of a file found besides its messages: chunks whose CRC
    or compression failed (left out, never passed on as good data) and
    whether the file ended in a tear."""
    corrupt_chunks: int = 0
    corrupt_bytes: int = 0
    torn: bool = False


def _records(path, tolerate_torn: bool = True, report: ScanReport | None = None):
    """Every record in file order (the non-seeking reader, chunks opened
    here with their CRC checked: a corrupt chunk is counted in ``report``
    and skipped); a torn file ends at the tear when ``tolerate_torn``, else
    the reader's error is raised."""
    report = report if report is not None else ScanReport()
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False, emit_chunks=True,
                                    validate_crcs=True).records:
                if isinstance(rec, Chunk):
                    try:
                        inner = breakup_chunk(rec, validate_crc=True)
                    except Exception:  # noqa: BLE001 - a CRC or decompression failure
                        report.corrupt_chunks += 1
                        report.corrupt_bytes += len(rec.data)
                        continue
                    yield from inner
                else:
                    yield rec
        except Exception:  # noqa: BLE001 - the tear
            report.torn = True
            if not tolerate_torn:
                raise


def _messages(path, tolerate_torn: bool = True, report: ScanReport | None = None):
    """(schema or None, channel or None, message) for every Message record,
    with the Schema and Channel records seen before it."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    for rec in _records(path, tolerate_torn, report):
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, Message):
            ch = channels.get(rec.channel_id)
            yield (schemas.get(ch.schema_id) if ch is not None else None), ch, rec


def iter_messages(path: str | Path, topics=None, tolerate_torn: bool = False,
                  report: ScanReport | None = None
                  ) -> Iterator[tuple[Schema, Channel, Message]]:
    """(schema, channel, message) in file order; a torn file yields every
    complete message when ``tolerate_torn`` (the non-seeking reader).  A
    chunk that fails its CRC is never yielded (``report`` counts it)."""
    check_mcap(path)
    for sch, ch, rec in _messages(path, tolerate_torn, report):
        if ch is not None and not (topics and ch.topic not in topics):
            yield sch, ch, rec


class DecodeError(ValueError):
    """A message this installation cannot decode (its type is not
    installed, or its bytes are not that type's CDR)."""


def decode(schema: Schema, data: bytes):
    from rclpy.serialization import deserialize_message
    try:
        cls = get_message_class(schema.name)
    except (ImportError, AttributeError, ValueError):
        raise DecodeError(f"type {schema.name}: not installed here (its messages cannot be "
                          "decoded)") from None
    try:
        return deserialize_message(data, cls)
    except Exception as exc:  # noqa: BLE001 - the deserializer's own errors
        raise DecodeError(f"a {schema.name} message is not valid CDR ({exc})") from None


class RefusedError(FileExistsError):
    """An output that would destroy data (the input, or an existing file)."""


@dataclass
class Recovered:
    path: Path
    messages: int
    lost_channels: dict = field(default_factory=dict)    # topic or channel id -> messages skipped
    rebuilt_schemas: list = field(default_factory=list)  # types whose schema came from .msg files
    corrupt_chunks: int = 0          # chunks that failed their CRC: left out, never rewritten
    corrupt_bytes: int = 0
    torn: bool = False


def recover(src: str | Path, dst: str | Path | None = None, compression: str = "zstd",
            force: bool = False) -> Recovered:
    """Rewrite a torn file into a valid, indexed one.

    Every complete message is kept with the schema bytes and channel
    metadata the file stored.  A channel whose schema record was lost gets
    the schema rebuilt from the installed .msg files (listed in
    ``rebuilt_schemas``); messages of a channel whose record was lost are
    skipped and counted.  The output goes to a temporary name and is renamed
    only when complete, so a failed run leaves nothing behind; an existing
    output is refused unless ``force``, and the input never is the output.
    """
    src = Path(src)
    dst = Path(dst) if dst else src.with_name(src.stem + "_recovered.mcap")
    if dst.resolve() == src.resolve():
        raise RefusedError(f"recover: the output {dst} is the input: refused")
    if dst.exists() and not force:
        raise RefusedError(f"recover: {dst} exists: refused (use --force to replace it)")
    check_mcap(src)
    tmp = dst.with_name(f".{dst.name}.part-{os.getpid()}")
    out = Recovered(dst, 0)
    scan = ScanReport()
    w = BagWriter(tmp, compression=compression, flush_period_s=1e9)
    try:
        for sch, ch, rec in _messages(src, report=scan):   # everything before the tear
            if ch is None:
                key = f"channel {rec.channel_id}"
                out.lost_channels[key] = out.lost_channels.get(key, 0) + 1
                continue
            if ch.topic not in w.channels:
                if sch is not None:
                    type_name, schema = sch.name, (sch.encoding, sch.data)
                else:
                    type_name, schema = _type_of_lost_schema(ch), None
                    if type_name is None:
                        out.lost_channels[ch.topic] = out.lost_channels.get(ch.topic, 0) + 1
                        continue
                    out.rebuilt_schemas.append(type_name)
                w.add_topic(ch.topic, type_name, schema=schema,
                            qos_metadata=ch.metadata.get("offered_qos_profiles", "[]"),
                            type_hash=ch.metadata.get("topic_type_hash", ""))
            w.write(ch.topic, rec.data, rec.log_time, rec.publish_time)
            out.messages += 1
        w.close()
        out.corrupt_chunks, out.corrupt_bytes, out.torn = (scan.corrupt_chunks,
                                                           scan.corrupt_bytes, scan.torn)
        os.replace(tmp, dst)
    except BaseException:
        w.closed or w.close()
        tmp.unlink(missing_ok=True)
        raise
    return out


def _type_of_lost_schema(ch: Channel) -> str | None:
    """The type of a channel whose schema record is gone: only known when a
    recorder of ours wrote it (the rig's topic table)."""
    from mml_msgs_py import names
    for rel, type_name in names.TOPIC_TYPES.items():
        if ch.topic == rel or ch.topic.endswith("/" + rel.lstrip("/")):
            try:
                schema_text(type_name)
            except LookupError:
                return None
            return type_name
    return None
