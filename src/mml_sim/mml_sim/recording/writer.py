"""A small MCAP writer of our own (MCAP format v0, https://mcap.dev/spec).

Why not the ``mcap`` package's Writer: it closes a chunk only when the chunk
is full, and the recorder must close one at least every flush period (that
bounds what a crash loses) -- which that Writer offers only through a
private method.  Here a chunk is closed whenever asked.  Reading stays with
the ``mcap`` package (an independent implementation checks what we write).

What is written, in order: magic, Header; then, as they come, Schema and
Channel records (outside chunks, so a torn file keeps every one written
before the tear), chunks of Message records each followed by its
MessageIndex records, Metadata records; at ``finish``: DataEnd, the summary
(Schema, Channel, Statistics, ChunkIndex, MetadataIndex groups, each with a
SummaryOffset), Footer, magic.  All CRCs are filled in.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_STATISTICS = 0x07, 0x08, 0x0B
OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0C, 0x0D, 0x0E, 0x0F


def _str(s: str) -> bytes:
    b = s.encode("utf-8")
    return struct.pack("<I", len(b)) + b


def _bytes32(b: bytes) -> bytes:
    return struct.pack("<I", len(b)) + b


def _map_str(m: dict[str, str]) -> bytes:
    body = b"".join(_str(k) + _str(v) for k, v in m.items())
    return struct.pack("<I", len(body)) + body


def _record(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def _compressor(name: str):
    if name == "zstd":
        import zstandard
        c = zstandard.ZstdCompressor()
        return "zstd", c.compress
    if name == "lz4":
        import lz4.frame
        return "lz4", lz4.frame.compress
    if name in ("none", ""):
        return "", None
    raise ValueError(f"compression: one of zstd, lz4, none; got {name!r}")


@dataclass
class _Chunk:
    buf: bytearray = field(default_factory=bytearray)
    start: int = 0
    end: int = 0
    index: dict[int, list[tuple[int, int]]] = field(default_factory=dict)


class McapWriter:
    """Writes an MCAP file to a binary stream ``f`` (seek not needed)."""

    def __init__(self, f, *, profile: str = "ros2", library: str = "mml_sim",
                 compression: str = "zstd", chunk_size: int = 256 * 1024):
        self._f = f
        self._pos = 0
        self._crc = 0                      # of the data section so far
        self.compression, self._compress = _compressor(compression)
        self.chunk_size = int(chunk_size)
        self._schemas: dict[int, bytes] = {}
        self._channels: dict[int, bytes] = {}
        self._chunk_indexes: list[bytes] = []
        self._metadata_indexes: list[bytes] = []
        self._counts: dict[int, int] = {}
        self._n_messages = 0
        self._n_metadata = 0
        self._t0 = None
        self._t1 = None
        self._chunk = _Chunk()
        self._finished = False
        self._emit(MAGIC)
        self._emit(_record(OP_HEADER, _str(profile) + _str(library)))

    # ---------------------------------------------------------------- bytes
    def _emit(self, b: bytes) -> None:
        self._f.write(b)
        self._pos += len(b)
        self._crc = zlib.crc32(b, self._crc)

    # --------------------------------------------------------------- records
    def add_schema(self, schema_id: int, name: str, encoding: str, data: bytes) -> None:
        if not 0 < schema_id < 65536:
            raise ValueError("schema id must be in 1..65535")
        rec = _record(OP_SCHEMA, struct.pack("<H", schema_id) + _str(name) + _str(encoding) +
                      _bytes32(data))
        self._schemas[schema_id] = rec
        self._emit(rec)

    def add_channel(self, channel_id: int, schema_id: int, topic: str, message_encoding: str,
                    metadata: dict[str, str]) -> None:
        if schema_id not in self._schemas:
            raise ValueError(f"channel {topic}: unknown schema {schema_id}")
        rec = _record(OP_CHANNEL, struct.pack("<HH", channel_id, schema_id) + _str(topic) +
                      _str(message_encoding) + _map_str(metadata))
        self._channels[channel_id] = rec
        self._counts.setdefault(channel_id, 0)
        self._emit(rec)

    def add_message(self, channel_id: int, sequence: int, log_time: int, publish_time: int,
                    data: bytes) -> None:
        if channel_id not in self._channels:
            raise ValueError(f"unknown channel {channel_id}")
        c = self._chunk
        if not c.buf:
            c.start = c.end = log_time
        c.start, c.end = min(c.start, log_time), max(c.end, log_time)
        c.index.setdefault(channel_id, []).append((log_time, len(c.buf)))
        c.buf += _record(OP_MESSAGE, struct.pack("<HIQQ", channel_id, sequence & 0xFFFFFFFF,
                                                 log_time, publish_time) + data)
        self._counts[channel_id] += 1
        self._n_messages += 1
        self._t0 = log_time if self._t0 is None else min(self._t0, log_time)
        self._t1 = log_time if self._t1 is None else max(self._t1, log_time)
        if len(c.buf) >= self.chunk_size:
            self.close_chunk()

    def add_metadata(self, name: str, metadata: dict[str, str]) -> None:
        rec = _record(OP_METADATA, _str(name) + _map_str(metadata))
        offset = self._pos
        self._emit(rec)
        self._n_metadata += 1
        self._metadata_indexes.append(_record(OP_METADATA_INDEX, struct.pack(
            "<QQ", offset, len(rec)) + _str(name)))

    def close_chunk(self) -> None:
        """Write the open chunk (if any) and its message indexes."""
        c = self._chunk
        if not c.buf:
            return
        raw = bytes(c.buf)
        data = self._compress(raw) if self._compress else raw
        body = struct.pack("<QQQI", c.start, c.end, len(raw), zlib.crc32(raw)) + \
            _str(self.compression) + struct.pack("<Q", len(data)) + data
        chunk_offset = self._pos
        rec = _record(OP_CHUNK, body)
        self._emit(rec)
        index_start = self._pos
        offsets = {}
        for cid, entries in c.index.items():
            offsets[cid] = self._pos
            arr = b"".join(struct.pack("<QQ", t, o) for t, o in entries)
            self._emit(_record(OP_MESSAGE_INDEX, struct.pack("<HI", cid, len(arr)) + arr))
        index_len = self._pos - index_start
        offs = b"".join(struct.pack("<HQ", k, v) for k, v in offsets.items())
        self._chunk_indexes.append(_record(OP_CHUNK_INDEX, struct.pack(
            "<QQQQ", c.start, c.end, chunk_offset, len(rec)) + struct.pack("<I", len(offs)) +
            offs + struct.pack("<Q", index_len) + _str(self.compression) +
            struct.pack("<QQ", len(data), len(raw))))
        self._chunk = _Chunk()

    # ---------------------------------------------------------------- finish
    def finish(self) -> None:
        if self._finished:
            return
        self._finished = True
        self.close_chunk()
        self._emit(_record(OP_DATA_END, struct.pack("<I", self._crc)))
        summary_start = self._pos
        crc = 0
        groups = []

        def group(op: int, recs: list[bytes]) -> None:
            nonlocal crc
            if not recs:
                return
            start = self._pos
            for r in recs:
                self._f.write(r)
                self._pos += len(r)
                crc = zlib.crc32(r, crc)
            groups.append((op, start, self._pos - start))

        counts = b"".join(struct.pack("<HQ", k, v) for k, v in sorted(self._counts.items()))
        stats = _record(OP_STATISTICS, struct.pack(
            "<QHIIII", self._n_messages, len(self._schemas), len(self._channels), 0,
            self._n_metadata, len(self._chunk_indexes)) + struct.pack(
            "<QQ", self._t0 or 0, self._t1 or 0) + struct.pack("<I", len(counts)) + counts)
        group(OP_SCHEMA, list(self._schemas.values()))
        group(OP_CHANNEL, list(self._channels.values()))
        group(OP_STATISTICS, [stats])
        group(OP_CHUNK_INDEX, self._chunk_indexes)
        group(OP_METADATA_INDEX, self._metadata_indexes)
        offset_start = self._pos
        group(OP_SUMMARY_OFFSET, [_record(OP_SUMMARY_OFFSET, struct.pack("<BQQ", op, s, n))
                                  for op, s, n in list(groups)])
        footer_head = struct.pack("<BQ", OP_FOOTER, 8 + 8 + 4) + struct.pack(
            "<QQ", summary_start, offset_start)
        crc = zlib.crc32(footer_head, crc)
        self._f.write(footer_head + struct.pack("<I", crc) + MAGIC)
        self._pos += len(footer_head) + 4 + len(MAGIC)

    @property
    def position(self) -> int:
        return self._pos
