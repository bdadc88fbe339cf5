"""Random access to the messages of one MCAP file, through its index or, for a file cut short,
through an index rebuilt from its complete chunks.

Used by both MCAP readers (``mcap_episode.py``, ``rosbag.py``) and by ``mcap_amend.py``.
Reading follows the MCAP specification (https://mcap.dev/spec): a file is the magic, a Header,
the data section (Schema, Channel, Message records, mostly inside Chunks, each Chunk followed by
one MessageIndex per channel it holds; Metadata and Attachment records), DataEnd, the summary
section (Schema, Channel, Statistics, ChunkIndex, MetadataIndex... records grouped by opcode),
SummaryOffset records, the Footer and the magic again.

What this adds to ``mcap.reader``:

- message ``i`` of a channel (in log-time order) reads one MessageIndex record per chunk walked
  and decompresses one chunk; the walk starts from whichever end of the file is nearer, so the
  last message costs what the first does;
- the first message of several channels at once decompresses only the chunks it must
  (the same answer as ``SeekingReader.iter_messages(topics, log_time_order=True)``);
- a file whose writer was killed, or that was cut short, gets an index rebuilt by walking its
  top-level records: every complete chunk is recovered, and ``recovery`` says how much.
"""

from __future__ import annotations

import bisect
import io
import os
import struct
import threading
import zlib
from collections import OrderedDict
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    ChunkIndex,
    Header,
    Message,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
)

MAGIC = b"\x89MCAP0\r\n"
RECORD_PREFIX = 9  # opcode (1) + length (8)
FOOTER_RECORD = RECORD_PREFIX + 8 + 8 + 4
DATA_END_RECORD = RECORD_PREFIX + 4

_U64 = struct.Struct("<Q")
_PREFIX = struct.Struct("<BQ")
_MSG_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
# Messages outside chunks are indexed as pseudo-chunks: runs of top-level records read raw.
TOPLEVEL = "\x00top-level"


class McapFileError(Exception):
    """The file cannot be read as MCAP at all (bad magic, no header, unreadable)."""


class McapTruncated(Exception):
    """The file has no valid footer/summary (its writer did not finish, or it was cut short)."""

    def __init__(self, recovery: Recovery):
        self.recovery = recovery
        super().__init__(recovery.describe())


@dataclass
class Recovery:
    """What a rebuilt index holds of a file that was not finished."""

    file_size: int
    recovered_until: int  # byte offset after the last complete record kept
    chunks: int
    dropped_chunks: int
    messages: int
    message_counts: dict[str, int] = field(default_factory=dict)  # topic -> messages
    start_ns: int | None = None
    end_ns: int | None = None
    reason: str = ""
    data_complete: bool = False  # the data section is whole; only its index is damaged
    data_end_at: int | None = None  # offset of the DataEnd record, when there is one

    @property
    def lost_bytes(self) -> int:
        return self.file_size - self.recovered_until

    def describe(self) -> str:
        span = ""
        if self.start_ns is not None and self.end_ns is not None:
            span = f", {(self.end_ns - self.start_ns) / 1e9:.1f} s"
        if self.data_complete:
            lost = "; only the index at its end is damaged"
        elif self.lost_bytes:
            lost = f"; the last {human_bytes(self.lost_bytes)} are unreadable"
        else:
            lost = ""
        return (f"{self.reason or 'not finished'}: {self.messages} messages in "
                f"{self.chunks} complete chunks are recoverable{span}{lost}")


def human_bytes(n: int) -> str:
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n} B"  # pragma: no cover


class _ChunkCache:
    """A small process-wide LRU of decompressed chunks, bounded in bytes."""

    def __init__(self, max_bytes: int = 48 << 20, max_items: int = 16):
        self.max_bytes = max_bytes
        self.max_items = max_items
        self._items: OrderedDict[tuple, bytes] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()

    def get(self, key: tuple) -> bytes | None:
        with self._lock:
            data = self._items.get(key)
            if data is not None:
                self._items.move_to_end(key)
            return data

    def put(self, key: tuple, data: bytes) -> None:
        if len(data) > self.max_bytes:
            return
        with self._lock:
            if key in self._items:
                return
            self._items[key] = data
            self._bytes += len(data)
            while self._bytes > self.max_bytes or len(self._items) > self.max_items:
                _, old = self._items.popitem(last=False)
                self._bytes -= len(old)

    def clear(self) -> None:
        with self._lock:
            self._items.clear()
            self._bytes = 0


CHUNK_CACHE = _ChunkCache()


def decompress(compression: str, data: bytes, uncompressed_size: int) -> bytes:
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=uncompressed_size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    if compression == "":
        return bytes(data)
    raise McapError(f"unsupported chunk compression {compression!r}")


def parse_message(buf: bytes | memoryview, pos: int) -> Message:
    """The Message record whose opcode byte is at ``pos`` of a decompressed chunk."""
    opcode, length = _PREFIX.unpack_from(buf, pos)
    if opcode != Opcode.MESSAGE:
        raise McapError(f"expected a message record at chunk offset {pos}, found opcode {opcode}")
    channel_id, sequence, log_time, publish_time = _MSG_HEAD.unpack_from(buf, pos + RECORD_PREFIX)
    start = pos + RECORD_PREFIX + _MSG_HEAD.size
    end = pos + RECORD_PREFIX + length
    if end > len(buf):
        raise McapError("message record runs past the end of its chunk")
    return Message(channel_id=channel_id, sequence=sequence, log_time=log_time,
                   publish_time=publish_time, data=bytes(buf[start:end]))


def iter_chunk_records(buf: bytes) -> Iterable[tuple[int, int, int]]:
    """(opcode, position, length) of each record inside a decompressed chunk."""
    pos, n = 0, len(buf)
    while pos + RECORD_PREFIX <= n:
        opcode, length = _PREFIX.unpack_from(buf, pos)
        if pos + RECORD_PREFIX + length > n:
            raise McapError("record runs past the end of its chunk")
        yield opcode, pos, length
        pos += RECORD_PREFIX + length


def _read_record_at(f, offset: int, expect: int | None = None) -> tuple[int, bytes]:
    f.seek(offset)
    head = f.read(RECORD_PREFIX)
    if len(head) < RECORD_PREFIX:
        raise McapError(f"record at offset {offset} is cut short")
    opcode, length = _PREFIX.unpack(head)
    if expect is not None and opcode != expect:
        raise McapError(f"expected opcode {expect:#x} at offset {offset}, found {opcode:#x}")
    body = f.read(length)
    if len(body) < length:
        raise McapError(f"record at offset {offset} is cut short")
    return opcode, body


class _Buf:
    """A cursor over a record body, for the record kinds read often (summary, metadata)."""

    __slots__ = ("b", "p")

    def __init__(self, b: bytes):
        self.b, self.p = b, 0

    def u16(self) -> int:
        (v,) = struct.unpack_from("<H", self.b, self.p)
        self.p += 2
        return v

    def u32(self) -> int:
        (v,) = struct.unpack_from("<I", self.b, self.p)
        self.p += 4
        return v

    def u64(self) -> int:
        (v,) = struct.unpack_from("<Q", self.b, self.p)
        self.p += 8
        return v

    def raw(self, n: int) -> bytes:
        if self.p + n > len(self.b):
            raise McapError("record field runs past the end of its record")
        v = self.b[self.p:self.p + n]
        self.p += n
        return v

    def str(self) -> str:
        return self.raw(self.u32()).decode()

    def str_map(self) -> dict[str, str]:
        end = self.p + self.u32()
        out = {}
        while self.p < end:
            k = self.str()
            out[k] = self.str()
        return out


def _parse_body(opcode: int, body: bytes):
    """Parse a record body (what mcap's record classes hold)."""
    b = _Buf(body)
    if opcode == Opcode.CHUNK_INDEX:
        start, end, offset, length = b.u64(), b.u64(), b.u64(), b.u64()
        n = b.u32() // 10
        flat = struct.unpack_from("<" + "HQ" * n, body, b.p)
        b.p += 10 * n
        return ChunkIndex(message_start_time=start, message_end_time=end,
                          chunk_start_offset=offset, chunk_length=length,
                          message_index_offsets=dict(zip(flat[0::2], flat[1::2], strict=True)),
                          message_index_length=b.u64(), compression=b.str(),
                          compressed_size=b.u64(), uncompressed_size=b.u64())
    if opcode == Opcode.CHANNEL:
        cid, sid = b.u16(), b.u16()
        topic, enc = b.str(), b.str()
        return Channel(id=cid, schema_id=sid, topic=topic, message_encoding=enc,
                       metadata=b.str_map())
    if opcode == Opcode.SCHEMA:
        sid, name, enc = b.u16(), b.str(), b.str()
        return Schema(id=sid, name=name, encoding=enc, data=b.raw(b.u32()))
    if opcode == Opcode.METADATA_INDEX:
        return MetadataIndex(offset=b.u64(), length=b.u64(), name=b.str())
    if opcode == Opcode.METADATA:
        name = b.str()
        return Metadata(name=name, metadata=b.str_map())
    cls = {Opcode.HEADER: Header, Opcode.STATISTICS: Statistics}[opcode]
    return cls.read(ReadDataStream(io.BytesIO(body)))


_SUMMARY_KINDS = (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.CHUNK_INDEX, Opcode.METADATA_INDEX,
                  Opcode.STATISTICS)


def _parse_message_index(body: bytes) -> tuple[int, list[tuple[int, int]]]:
    (channel_id,) = struct.unpack_from("<H", body, 0)
    (nbytes,) = struct.unpack_from("<I", body, 2)
    count = nbytes // 16
    flat = struct.unpack_from(f"<{2 * count}Q", body, 6)
    return channel_id, list(zip(flat[0::2], flat[1::2], strict=True))


def _chunk_header(body: bytes) -> dict:
    """The fields of a Chunk record before its records, and where its records start."""
    start, end, usize = struct.unpack_from("<QQQ", body, 0)
    (crc,) = struct.unpack_from("<I", body, 24)
    (clen,) = struct.unpack_from("<I", body, 28)
    compression = body[32:32 + clen].decode()
    (rlen,) = struct.unpack_from("<Q", body, 32 + clen)
    return {"start": start, "end": end, "usize": usize, "crc": crc, "compression": compression,
            "records_at": 32 + clen + 8, "records_len": rlen}


@dataclass
class _ChannelChunks:
    """Where one channel's messages are: the chunks holding it, in time order, with message
    index entries read on demand."""

    chunks: list[int]  # positions in McapIndex.chunk_indexes
    overlapping: bool
    entries: dict[int, list[tuple[int, int]]] = field(default_factory=dict)  # chunk -> (t, off)
    merged: list[tuple[int, int, int]] | None = None  # (t, chunk, off), for overlapping chunks


class McapIndex:
    """Schemas, channels, chunk indexes and metadata of one MCAP file; messages on demand.

    Holds no open file: every read opens the file, reads a few records and closes it.
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        self.header: Header | None = None
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.chunk_indexes: list[ChunkIndex] = []
        self.metadata_indexes: list[MetadataIndex] = []
        self.statistics: Statistics | None = None
        self.recovery: Recovery | None = None
        self.summary_ok = False
        self._metadata_cache: dict[int, Metadata] = {}
        self._by_channel: dict[int, _ChannelChunks] = {}
        self._counts: dict[int, int] | None = None
        self._identity: tuple = ()
        self._scanned: dict[int, dict[int, list[tuple[int, int]]]] = {}  # chunk off -> entries

    # ---- opening ----------------------------------------------------------------------------

    @classmethod
    def open(cls, path: str | Path, *, recover: bool = False) -> McapIndex:
        """Read the file's index. A file without a valid footer raises ``McapTruncated`` (its
        ``recovery`` says what is recoverable) unless ``recover``, in which case the index is
        rebuilt from its complete chunks and ``self.recovery`` is set."""
        idx = cls(Path(path))
        try:
            with open(idx.path, "rb") as f:
                st = os.fstat(f.fileno())
                idx._identity = (st.st_ino, st.st_size, st.st_mtime_ns)
                idx._open(f, st.st_size, recover)
        except OSError as e:
            raise McapFileError(f"cannot read file ({e.strerror or e})") from None
        return idx

    def _open(self, f, size: int, recover: bool) -> None:
        head = f.read(len(MAGIC))
        if head != MAGIC:
            raise McapFileError("not an MCAP file (its first bytes are not the MCAP magic)")
        try:
            opcode, body = _read_record_at(f, len(MAGIC), Opcode.HEADER)
            self.header = _parse_body(opcode, body)
        except (McapError, struct.error, UnicodeDecodeError):
            raise McapFileError("not an MCAP file (no header record after the magic)") from None
        footer = self._read_footer(f, size)
        if footer is not None:
            summary_start, _summary_offset_start = footer
            if summary_start == 0:
                self._rebuild(f, size, complete=True)  # valid but unindexed: walk it
                return
            try:
                self._read_summary(f, summary_start, size)
                self.summary_ok = True
                self._check_metadata_indexed(f, size)
                self._preload_metadata(f)
                stats = self.statistics
                if not self.chunk_indexes and (stats is None or stats.message_count > 0):
                    self._rebuild(f, size, complete=True)  # messages outside chunks: walk
                return
            except (McapError, struct.error, ValueError, UnicodeDecodeError, KeyError):
                pass  # fall through: treat like a cut file
        self._rebuild(f, size, complete=False)
        if footer is not None and self.recovery is not None:
            self.recovery.reason = "its summary section is unreadable"
        if not recover:
            raise McapTruncated(self.recovery)

    @staticmethod
    def _read_footer(f, size: int) -> tuple[int, int] | None:
        if size < len(MAGIC) * 2 + FOOTER_RECORD:
            return None
        f.seek(size - len(MAGIC) - FOOTER_RECORD)
        tail = f.read(FOOTER_RECORD + len(MAGIC))
        if tail[-len(MAGIC):] != MAGIC:
            return None
        opcode, length = _PREFIX.unpack_from(tail, 0)
        if opcode != Opcode.FOOTER or length != FOOTER_RECORD - RECORD_PREFIX:
            return None
        summary_start, summary_offset_start = struct.unpack_from("<QQ", tail, RECORD_PREFIX)
        if summary_start > size - len(MAGIC) - FOOTER_RECORD:
            return None
        return summary_start, summary_offset_start

    def _read_summary(self, f, summary_start: int, size: int) -> None:
        f.seek(summary_start)
        buf = f.read(size - len(MAGIC) - FOOTER_RECORD - summary_start)
        pos, n = 0, len(buf)
        while pos < n:
            if pos + RECORD_PREFIX > n:
                raise McapError("summary section ends inside a record")
            opcode, length = _PREFIX.unpack_from(buf, pos)
            end = pos + RECORD_PREFIX + length
            if end > n:
                raise McapError("summary section ends inside a record")
            if opcode in _SUMMARY_KINDS:
                rec = _parse_body(opcode, buf[pos + RECORD_PREFIX:end])
                if opcode == Opcode.SCHEMA:
                    self.schemas[rec.id] = rec
                elif opcode == Opcode.CHANNEL:
                    self.channels[rec.id] = rec
                elif opcode == Opcode.CHUNK_INDEX:
                    self.chunk_indexes.append(rec)
                elif opcode == Opcode.METADATA_INDEX:
                    self.metadata_indexes.append(rec)
                else:
                    self.statistics = rec
            pos = end
        self.chunk_indexes.sort(key=lambda c: (c.message_start_time, c.chunk_start_offset))
        if self.statistics is not None:
            self._counts = dict(self.statistics.channel_message_counts)
        if self.chunk_indexes and not self.channels:
            raise McapError("summary lists chunks but no channels")

    def _preload_metadata(self, f, prefix: str = "stagecraft.") -> None:
        """Read our own (small) metadata records now, while the file is open."""
        for mi in self.metadata_indexes:
            if mi.name.startswith(prefix) and mi.offset not in self._metadata_cache:
                opcode, body = _read_record_at(f, mi.offset, Opcode.METADATA)
                self._metadata_cache[mi.offset] = _parse_body(opcode, body)

    def _check_metadata_indexed(self, f, size: int) -> None:
        """A summary that counts metadata records it does not index: find them by walking."""
        stats = self.statistics
        if stats is None or stats.metadata_count <= len(self.metadata_indexes):
            return
        walked = _walk(f, size)
        self.metadata_indexes = [MetadataIndex(offset=o, length=n, name=m.name)
                                 for o, n, m in walked.metadata]
        self._metadata_cache = {o: m for o, _, m in walked.metadata}

    def _rebuild(self, f, size: int, *, complete: bool) -> None:
        walked = _walk(f, size)
        self.schemas.update(walked.schemas)
        self.channels.update(walked.channels)
        self.metadata_indexes = [MetadataIndex(offset=o, length=n, name=m.name)
                                 for o, n, m in walked.metadata]
        self._metadata_cache = {o: m for o, _, m in walked.metadata}
        if not complete and walked.chunks and walked.data_end is None:
            # The cut may have fallen among the last chunk's message indexes: scan that chunk.
            last = walked.chunks[-1]
            last.message_index_offsets = {}
            last.message_index_length = 0
            walked.index_counts[last.chunk_start_offset] = {}
        kept: list[ChunkIndex] = []
        dropped = 0
        counts: dict[int, int] = {}
        for ci in walked.chunks:
            need_scan = not ci.message_index_offsets or any(
                cid not in self.channels for cid in ci.message_index_offsets)
            if need_scan:
                try:
                    buf = self._chunk_bytes(f, ci, validate=True)
                    per_channel = self._scan_chunk(buf)
                except (McapError, struct.error, UnicodeDecodeError, ValueError, KeyError):
                    dropped += 1
                    continue
                if not ci.message_index_offsets:
                    # No message index after the chunk: remember what the scan found.
                    self._scanned[ci.chunk_start_offset] = per_channel
                    for cid, entries in per_channel.items():
                        counts[cid] = counts.get(cid, 0) + len(entries)
                    kept.append(ci)
                    continue
            for cid, n in walked.index_counts.get(ci.chunk_start_offset, {}).items():
                counts[cid] = counts.get(cid, 0) + n
            kept.append(ci)
        self.chunk_indexes = sorted(kept, key=lambda c: (c.message_start_time,
                                                         c.chunk_start_offset))
        self._counts = counts
        if not complete:
            topic_counts: dict[str, int] = {}
            for cid, n in counts.items():
                ch = self.channels.get(cid)
                if ch is not None:
                    topic_counts[ch.topic] = topic_counts.get(ch.topic, 0) + n
            self.recovery = Recovery(
                file_size=size, recovered_until=walked.good_until, chunks=len(kept),
                dropped_chunks=dropped, messages=sum(counts.values()),
                message_counts=topic_counts,
                start_ns=min((c.message_start_time for c in kept), default=None),
                end_ns=max((c.message_end_time for c in kept), default=None),
                reason=walked.stop_reason or "no valid footer",
                data_complete=walked.data_end is not None, data_end_at=walked.data_end)

    def _scan_chunk(self, buf: bytes) -> dict[int, list[tuple[int, int]]]:
        """Schemas and channels inside a chunk are registered; returns its message entries."""
        entries: dict[int, list[tuple[int, int]]] = {}
        for opcode, pos, length in iter_chunk_records(buf):
            if opcode == Opcode.MESSAGE:
                cid, _seq, log_time, _pub = _MSG_HEAD.unpack_from(buf, pos + RECORD_PREFIX)
                entries.setdefault(cid, []).append((log_time, pos))
            elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                rec = _parse_body(opcode, buf[pos + RECORD_PREFIX: pos + RECORD_PREFIX + length])
                (self.schemas if opcode == Opcode.SCHEMA else self.channels)[rec.id] = rec
        return entries

    # ---- metadata ---------------------------------------------------------------------------

    def metadata(self, name: str | None = None) -> list[Metadata]:
        """Metadata records (with this name), in file order."""
        out = []
        want = [mi for mi in self.metadata_indexes if name is None or mi.name == name]
        if not want:
            return out
        missing = [mi for mi in want if mi.offset not in self._metadata_cache]
        if missing:
            with open(self.path, "rb") as f:
                for mi in missing:
                    opcode, body = _read_record_at(f, mi.offset, Opcode.METADATA)
                    self._metadata_cache[mi.offset] = _parse_body(opcode, body)
        for mi in sorted(want, key=lambda m: m.offset):
            out.append(self._metadata_cache[mi.offset])
        return out

    def last_metadata(self, name: str) -> dict[str, str] | None:
        records = self.metadata(name)
        return dict(records[-1].metadata) if records else None

    # ---- channels ---------------------------------------------------------------------------

    def channels_by_topic(self) -> dict[str, Channel]:
        return {c.topic: c for c in sorted(self.channels.values(), key=lambda c: c.id)}

    def schema_for(self, channel: Channel) -> Schema | None:
        return self.schemas.get(channel.schema_id) if channel.schema_id else None

    def message_count(self, channel_id: int) -> int:
        if self._counts is not None and channel_id in self._counts:
            return self._counts[channel_id]
        if self._counts is not None and self.summary_ok:
            return 0
        return self._count_by_walking(channel_id)

    def _count_by_walking(self, channel_id: int) -> int:
        cc = self._channel_chunks(channel_id)
        with open(self.path, "rb") as f:
            return sum(len(self._entries(f, cc, k, channel_id)) for k in cc.chunks)

    # ---- messages ---------------------------------------------------------------------------

    def _chunk_bytes(self, f, ci: ChunkIndex, validate: bool = False) -> bytes:
        key = (str(self.path), self._identity, ci.chunk_start_offset)
        data = CHUNK_CACHE.get(key)
        if data is not None:
            return data
        if ci.compression == TOPLEVEL:
            f.seek(ci.chunk_start_offset)
            data = f.read(ci.chunk_length)
            if len(data) != ci.chunk_length:
                raise McapError("file cut short")
            CHUNK_CACHE.put(key, data)
            return data
        _opcode, body = _read_record_at(f, ci.chunk_start_offset, Opcode.CHUNK)
        h = _chunk_header(body)
        raw = memoryview(body)[h["records_at"]: h["records_at"] + h["records_len"]]
        data = decompress(h["compression"], raw, h["usize"])
        if len(data) != h["usize"]:
            raise McapError("chunk decompressed to the wrong size")
        if validate and h["crc"] and zlib.crc32(data) != h["crc"]:
            raise McapError("chunk CRC mismatch")
        CHUNK_CACHE.put(key, data)
        return data

    def _channel_chunks(self, channel_id: int) -> _ChannelChunks:
        cc = self._by_channel.get(channel_id)
        if cc is not None:
            return cc
        chunks = [k for k, ci in enumerate(self.chunk_indexes)
                  if channel_id in ci.message_index_offsets
                  or (not ci.message_index_offsets
                      and channel_id in self._scanned.get(ci.chunk_start_offset,
                                                          {channel_id: []}))]
        overlapping = False
        last_end = None
        for k in chunks:
            ci = self.chunk_indexes[k]
            if last_end is not None and ci.message_start_time < last_end:
                overlapping = True
                break
            last_end = ci.message_end_time if last_end is None else max(last_end,
                                                                         ci.message_end_time)
        cc = _ChannelChunks(chunks=chunks, overlapping=overlapping)
        self._by_channel[channel_id] = cc
        return cc

    def _entries(self, f, cc: _ChannelChunks, k: int, cid: int) -> list[tuple[int, int]]:
        """Sorted (log time, offset in chunk) of the channel's messages in chunk ``k``."""
        got = cc.entries.get(k)
        if got is not None:
            return got
        ci = self.chunk_indexes[k]
        offset = ci.message_index_offsets.get(cid)
        if offset is not None:
            opcode, body = _read_record_at(f, offset, Opcode.MESSAGE_INDEX)
            mcid, entries = _parse_message_index(body)
            if mcid != cid:
                raise McapError("message index names the wrong channel")
        else:
            scanned = self._scanned.get(ci.chunk_start_offset)
            if scanned is None:
                scanned = self._scanned[ci.chunk_start_offset] = self._scan_chunk(
                    self._chunk_bytes(f, ci))
            entries = scanned.get(cid, [])
        entries = sorted(entries)
        cc.entries[k] = entries
        return entries

    def _message_at(self, f, k: int, offset: int) -> Message:
        return parse_message(self._chunk_bytes(f, self.chunk_indexes[k]), offset)

    def message(self, channel_id: int, index: int) -> Message:
        """Message ``index`` (0-based, log-time order; negative counts from the end)."""
        cc = self._channel_chunks(channel_id)
        with open(self.path, "rb") as f:
            if cc.overlapping:
                merged = self._merged(f, cc, channel_id)
                t, k, off = merged[index]
                return self._message_at(f, k, off)
            total = self.message_count(channel_id)
            if index < 0:
                index += total
            if not 0 <= index < total:
                raise IndexError(f"message {index} of {total}")
            if index < total / 2:
                seen = 0
                for k in cc.chunks:
                    entries = self._entries(f, cc, k, channel_id)
                    if index < seen + len(entries):
                        return self._message_at(f, k, entries[index - seen][1])
                    seen += len(entries)
            else:
                from_end = total - 1 - index
                seen = 0
                for k in reversed(cc.chunks):
                    entries = self._entries(f, cc, k, channel_id)
                    if from_end < seen + len(entries):
                        j = len(entries) - 1 - (from_end - seen)
                        return self._message_at(f, k, entries[j][1])
                    seen += len(entries)
        raise IndexError(f"message {index} of channel {channel_id} not found in its chunks")

    def _merged(self, f, cc: _ChannelChunks, channel_id: int) -> list[tuple[int, int, int]]:
        if cc.merged is None:
            merged = []
            for k in cc.chunks:
                merged.extend((t, k, off) for t, off in self._entries(f, cc, k, channel_id))
            merged.sort()
            cc.merged = merged
        return cc.merged

    def log_times(self, channel_id: int) -> list[int]:
        """Log times of all the channel's messages, sorted (reads message indexes only)."""
        cc = self._channel_chunks(channel_id)
        with open(self.path, "rb") as f:
            return [t for t, _k, _o in self._merged(f, cc, channel_id)]

    def nearest(self, channel_id: int, log_time: int) -> Message:
        """The channel's message whose log time is nearest ``log_time``."""
        cc = self._channel_chunks(channel_id)
        with open(self.path, "rb") as f:
            merged = self._merged(f, cc, channel_id)
            if not merged:
                raise IndexError(f"channel {channel_id} has no messages")
            i = bisect.bisect_left(merged, (log_time, -1, -1))
            cands = [j for j in (i - 1, i) if 0 <= j < len(merged)]
            j = min(cands, key=lambda j: abs(merged[j][0] - log_time))
            _t, k, off = merged[j]
            return self._message_at(f, k, off)

    def first_messages(self, channel_ids: Iterable[int]) -> dict[int, Message]:
        """The earliest message of each channel (ties: earliest in the file), decompressing only
        the chunks that can hold one: what ``SeekingReader.iter_messages(topics)`` yields first
        for each topic."""
        wanted = set(channel_ids)
        best: dict[int, tuple[int, int, int]] = {}  # cid -> (log time, chunk offset, position)
        bufs: dict[int, bytes] = {}
        plan = []
        for ci in self.chunk_indexes:  # sorted by start time
            chans = wanted & set(ci.message_index_offsets) if ci.message_index_offsets else wanted
            if chans:
                plan.append((ci, chans))
        present = set().union(*(c for _, c in plan)) if plan else set()
        with open(self.path, "rb") as f:
            for ci, chans in plan:
                if best.keys() >= present and all(ci.message_start_time > best[c][0]
                                                  for c in present):
                    break  # later chunks start later still
                useful = [c for c in chans if c not in best or ci.message_start_time <= best[c][0]]
                if not useful:
                    continue
                buf = self._chunk_bytes(f, ci)
                for opcode, pos, _length in iter_chunk_records(buf):
                    if opcode != Opcode.MESSAGE:
                        continue
                    cid, _seq, log_time, _pub = _MSG_HEAD.unpack_from(buf, pos + RECORD_PREFIX)
                    if cid in wanted:
                        key = (log_time, ci.chunk_start_offset, pos)
                        if cid not in best or key < best[cid]:
                            best[cid] = key
                            bufs[cid] = buf
        return {cid: parse_message(bufs[cid], key[2]) for cid, key in best.items()}


@dataclass
class _Walked:
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    chunks: list[ChunkIndex] = field(default_factory=list)
    index_counts: dict[int, dict[int, int]] = field(default_factory=dict)  # chunk off -> counts
    metadata: list[tuple[int, int, Metadata]] = field(default_factory=list)  # offset, len, rec
    good_until: int = len(MAGIC)
    data_end: int | None = None
    stop_reason: str = ""


def _walk(f, size: int) -> _Walked:
    """Walk the top-level records of the data section, keeping every complete one."""
    w = _Walked()
    pos = len(MAGIC)
    last_chunk: ChunkIndex | None = None
    run: ChunkIndex | None = None  # the current run of top-level messages
    while True:
        if pos + RECORD_PREFIX > size:
            if pos < size or w.data_end is None:
                w.stop_reason = "truncated"
            break
        f.seek(pos)
        opcode, length = _PREFIX.unpack(f.read(RECORD_PREFIX))
        end = pos + RECORD_PREFIX + length
        if end > size:
            w.stop_reason = "truncated"
            break
        if opcode == Opcode.MESSAGE:
            head = f.read(_MSG_HEAD.size)
            if len(head) < _MSG_HEAD.size:
                w.stop_reason = "truncated"
                break
            _cid, _seq, log_time, _pub = _MSG_HEAD.unpack(head)
            if run is None:
                run = ChunkIndex(message_start_time=log_time, message_end_time=log_time,
                                 chunk_start_offset=pos, chunk_length=0,
                                 message_index_offsets={}, message_index_length=0,
                                 compression=TOPLEVEL, compressed_size=0, uncompressed_size=0)
                w.chunks.append(run)
                w.index_counts[pos] = {}
            run.message_start_time = min(run.message_start_time, log_time)
            run.message_end_time = max(run.message_end_time, log_time)
            run.chunk_length = end - run.chunk_start_offset
            run.compressed_size = run.uncompressed_size = run.chunk_length
            pos = end
            w.good_until = pos
            continue
        if run is not None and opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
            # inside a run, schema and channel records stay in it (its scan registers them)
            run.chunk_length = end - run.chunk_start_offset
            run.compressed_size = run.uncompressed_size = run.chunk_length
        run = None if opcode not in (Opcode.SCHEMA, Opcode.CHANNEL) else run
        try:
            if opcode == Opcode.CHUNK:
                head = f.read(min(length, 4096))
                h = _chunk_header(head)
                if h["records_at"] + h["records_len"] != length:
                    w.stop_reason = "truncated (a chunk record is inconsistent)"
                    break
                last_chunk = ChunkIndex(
                    message_start_time=h["start"], message_end_time=h["end"],
                    chunk_start_offset=pos, chunk_length=RECORD_PREFIX + length,
                    message_index_offsets={}, message_index_length=0,
                    compression=h["compression"], compressed_size=h["records_len"],
                    uncompressed_size=h["usize"])
                w.chunks.append(last_chunk)
                w.index_counts[pos] = {}
            elif opcode == Opcode.MESSAGE_INDEX:
                body = f.read(length)
                cid, entries = _parse_message_index(body)
                if last_chunk is not None:
                    last_chunk.message_index_offsets[cid] = pos
                    last_chunk.message_index_length += RECORD_PREFIX + length
                    w.index_counts[last_chunk.chunk_start_offset][cid] = len(entries)
            elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.METADATA, Opcode.HEADER):
                body = f.read(length)
                rec = _parse_body(opcode, body)
                if opcode == Opcode.SCHEMA:
                    w.schemas[rec.id] = rec
                elif opcode == Opcode.CHANNEL:
                    w.channels[rec.id] = rec
                elif opcode == Opcode.METADATA:
                    w.metadata.append((pos, RECORD_PREFIX + length, rec))
                last_chunk = None if opcode != Opcode.HEADER else last_chunk
            elif opcode == Opcode.DATA_END:
                w.data_end = pos
                w.good_until = end
                break
            elif opcode in (Opcode.FOOTER, Opcode.SUMMARY_OFFSET, Opcode.STATISTICS,
                            Opcode.CHUNK_INDEX):
                w.stop_reason = "truncated (summary without data end)"
                break
            else:
                last_chunk = None
            # ATTACHMENT and unknown records at top level: skipped.
        except (McapError, struct.error, UnicodeDecodeError, ValueError):
            w.stop_reason = "truncated (a record is unreadable)"
            break
        pos = end
        w.good_until = pos
    return w


def file_identity(path: str | Path) -> tuple:
    st = os.stat(path)
    return (st.st_ino, st.st_size, st.st_mtime_ns)
