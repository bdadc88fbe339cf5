"""Add a Metadata record to a finished MCAP file without touching a byte of its data.

No MCAP library appends to a finished file, but the format allows amending its tail: the data
section ends with a DataEnd record, and everything after it (summary, summary offsets, footer) is
an index that can be rebuilt. ``append_metadata`` writes a copy made of

    the original bytes up to DataEnd  |  the new Metadata record  |  DataEnd (CRC continued)
    | the original summary, with a MetadataIndex for the new record and the Statistics
      metadata count raised by one | SummaryOffset records recomputed | Footer (summary CRC) | magic

checks that the copy reads back (indexed and streamed), then renames it over the original.
If anything fails the original is untouched. Labels are stored this way as ``stagecraft.label``
records; readers take the last one.

``recover_file`` writes a finished copy of a file whose writer died: every complete chunk, with a
rebuilt summary.
"""

from __future__ import annotations

import errno
import io
import os
import stat
import struct
import zlib
from datetime import UTC, datetime
from pathlib import Path

from mcap.data_stream import RecordBuilder
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import NonSeekingReader, SeekingReader
from mcap.records import (
    DataEnd,
    Footer,
    Metadata,
    MetadataIndex,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import StreamReader

from stagecraft_cli import __version__
from stagecraft_cli.episodes.mcap_episode import LABEL_METADATA
from stagecraft_cli.episodes.mcap_index import (
    DATA_END_RECORD,
    FOOTER_RECORD,
    MAGIC,
    RECORD_PREFIX,
    McapIndex,
    Recovery,
)
from stagecraft_cli.episodes.model import LabelRecord
from stagecraft_cli.errors import BadInput
from stagecraft_cli.util.atomic import atomic_path

_PREFIX = struct.Struct("<BQ")


class AmendError(BadInput):
    """The file cannot be amended; it was left as it was."""


def _record_bytes(record) -> bytes:
    rb = RecordBuilder()
    record.write(rb)
    return rb.end()


def _split_records(buf: bytes) -> list[tuple[int, bytes]]:
    """Top-level records of a byte range: (opcode, the whole record's bytes)."""
    out, pos = [], 0
    while pos < len(buf):
        if pos + RECORD_PREFIX > len(buf):
            raise McapError("summary section ends inside a record")
        opcode, length = _PREFIX.unpack_from(buf, pos)
        end = pos + RECORD_PREFIX + length
        if end > len(buf):
            raise McapError("summary section ends inside a record")
        out.append((opcode, buf[pos:end]))
        pos = end
    return out


def _tail(summary: list[tuple[int, bytes]], summary_start: int, *, with_offsets: bool,
          with_crc: bool) -> bytes:
    """Summary records + SummaryOffset records + Footer + magic, placed at ``summary_start``."""
    body = b"".join(raw for _op, raw in summary)
    offsets = b""
    if with_offsets and summary:
        groups: list[list] = []
        pos = summary_start
        for opcode, raw in summary:
            if groups and groups[-1][0] == opcode:
                groups[-1][2] += len(raw)
            else:
                groups.append([opcode, pos, len(raw)])
            pos += len(raw)
        offsets = b"".join(_record_bytes(SummaryOffset(group_opcode=op, group_start=start,
                                                       group_length=length))
                           for op, start, length in groups)
    has_summary = bool(summary)
    s_start = summary_start if has_summary else 0
    s_offset_start = summary_start + len(body) if offsets else 0
    footer_head = struct.pack("<BQQQ", Opcode.FOOTER, FOOTER_RECORD - RECORD_PREFIX, s_start,
                              s_offset_start)
    crc = zlib.crc32(footer_head, zlib.crc32(offsets, zlib.crc32(body))) if with_crc else 0
    return body + offsets + footer_head + struct.pack("<I", crc) + MAGIC


def _copy_range(src, dst, length: int) -> None:
    """Copy ``length`` bytes from the current position of ``src`` to ``dst`` (kernel-side when
    the platform allows)."""
    dst.flush()
    in_fd, out_fd = src.fileno(), dst.fileno()
    in_off, out_off = src.tell(), dst.tell()
    left = length
    try:
        while left > 0:
            n = os.copy_file_range(in_fd, out_fd, min(left, 1 << 30), in_off, out_off)
            if n == 0:
                break
            in_off, out_off, left = in_off + n, out_off + n, left - n
    except (AttributeError, OSError) as e:
        if isinstance(e, OSError) and e.errno not in (errno.EXDEV, errno.ENOSYS, errno.EINVAL,
                                                      errno.EOPNOTSUPP, errno.EPERM):
            raise
    src.seek(in_off)
    dst.seek(out_off)
    while left > 0:  # fallback, or finishing what copy_file_range did not
        block = src.read(min(left, 1 << 20))
        if not block:
            raise McapError("file ended while copying it")
        dst.write(block)
        left -= len(block)


def _read_tail_layout(f, size: int) -> dict:
    if size < 2 * len(MAGIC) + FOOTER_RECORD + DATA_END_RECORD:
        raise McapError("too short to be a finished MCAP file")
    f.seek(0)
    if f.read(len(MAGIC)) != MAGIC:
        raise McapError("not an MCAP file")
    footer_at = size - len(MAGIC) - FOOTER_RECORD
    f.seek(footer_at)
    tail = f.read(FOOTER_RECORD + len(MAGIC))
    opcode, length = _PREFIX.unpack_from(tail, 0)
    if tail[-len(MAGIC):] != MAGIC or opcode != Opcode.FOOTER or length != 20:
        raise McapError("no footer: the file is not finished (truncated, or its writer died)")
    summary_start, summary_offset_start, summary_crc = struct.unpack_from("<QQI", tail,
                                                                          RECORD_PREFIX)
    data_end_at = (summary_start or footer_at) - DATA_END_RECORD
    f.seek(data_end_at)
    de = f.read(DATA_END_RECORD)
    opcode, length = _PREFIX.unpack_from(de, 0)
    if opcode != Opcode.DATA_END or length != 4:
        raise McapError("no DataEnd record where the footer says the data section ends")
    (data_crc,) = struct.unpack_from("<I", de, RECORD_PREFIX)
    summary: list[tuple[int, bytes]] = []
    if summary_start:
        end = summary_offset_start or footer_at
        f.seek(summary_start)
        summary = _split_records(f.read(end - summary_start))
        summary = [(op, raw) for op, raw in summary if op != Opcode.SUMMARY_OFFSET]
    return {"footer_at": footer_at, "summary_start": summary_start,
            "summary_offset_start": summary_offset_start, "summary_crc": summary_crc,
            "data_end_at": data_end_at, "data_crc": data_crc, "summary": summary}


def _amended_summary(summary: list[tuple[int, bytes]], new_index: bytes) -> list[tuple[int, bytes]]:
    out: list[tuple[int, bytes]] = []
    for opcode, raw in summary:
        if opcode == Opcode.STATISTICS:
            from mcap.data_stream import ReadDataStream

            st = Statistics.read(ReadDataStream(io.BytesIO(raw[RECORD_PREFIX:])))
            st.metadata_count += 1
            raw = _record_bytes(st)
        out.append((opcode, raw))
    last_mi = max((i for i, (op, _r) in enumerate(out) if op == Opcode.METADATA_INDEX),
                  default=None)
    if last_mi is not None:
        out.insert(last_mi + 1, (Opcode.METADATA_INDEX, new_index))
    else:
        out.append((Opcode.METADATA_INDEX, new_index))
    return out


def append_metadata(path: str | Path, name: str, metadata: dict[str, str], *,
                    full_check: bool = False) -> None:
    """Append a Metadata record to the finished MCAP file ``path`` (copy, amend, check, rename).

    ``full_check`` also streams the whole copy through mcap's NonSeekingReader with CRC checks
    (reads every byte); by default the new tail is streamed and the copy is read back through
    its index.
    """
    path = Path(path)
    if not all(isinstance(k, str) and isinstance(v, str) for k, v in metadata.items()):
        raise TypeError("MCAP metadata keys and values must be strings")
    try:
        src = open(path, "rb")  # noqa: SIM115 (closed by the with below)
    except OSError as e:
        raise AmendError(f"cannot read it ({e.strerror or e})", path=path) from None
    with src:
        st = os.fstat(src.fileno())
        identity = (st.st_ino, st.st_size, st.st_mtime_ns)
        try:
            layout = _read_tail_layout(src, st.st_size)
        except (McapError, struct.error) as e:
            raise AmendError(f"cannot add a record to it: {e}", path=path) from None
        meta_rec = _record_bytes(Metadata(name=name, metadata=dict(metadata)))
        de_at = layout["data_end_at"]
        data_crc = zlib.crc32(meta_rec, layout["data_crc"]) if layout["data_crc"] else 0
        data_end = _record_bytes(DataEnd(data_section_crc=data_crc))
        summary_start = de_at + len(meta_rec) + len(data_end)
        if layout["summary_start"]:
            new_index = _record_bytes(MetadataIndex(offset=de_at, length=len(meta_rec), name=name))
            summary = _amended_summary(layout["summary"], new_index)
        else:
            summary = []  # an unindexed file stays unindexed; readers walk it
        tail = _tail(summary, summary_start, with_offsets=bool(layout["summary_offset_start"]),
                     with_crc=bool(layout["summary_crc"]))
        try:
            with atomic_path(path) as tmp:
                with open(tmp, "wb") as dst:
                    src.seek(0)
                    _copy_range(src, dst, de_at)
                    dst.write(meta_rec)
                    dst.write(data_end)
                    dst.write(tail)
                    dst.flush()
                    os.fsync(dst.fileno())
                os.chmod(tmp, stat.S_IMODE(st.st_mode))
                _verify(tmp, name, metadata, expect_chunks=_count(layout["summary"],
                                                                  Opcode.CHUNK_INDEX),
                        full=full_check, tail_from=de_at)
                now = os.stat(path)
                if (now.st_ino, now.st_size, now.st_mtime_ns) != identity:
                    raise McapError("the file changed while it was being amended")
        except OSError as e:
            raise AmendError(f"cannot write the amended file beside it ({e.strerror or e}); "
                             "the file is unchanged", path=path) from None
        except (McapError, ValueError, struct.error) as e:
            raise AmendError(f"the amended copy did not read back ({e}); the file is unchanged",
                             path=path) from None


def _count(summary: list[tuple[int, bytes]], opcode: int) -> int:
    return sum(1 for op, _r in summary if op == opcode)


def _verify(path: Path, name: str, metadata: dict[str, str], *, expect_chunks: int, full: bool,
            tail_from: int) -> None:
    with open(path, "rb") as f:
        reader = SeekingReader(f)
        reader.get_header()
        summary = reader.get_summary()
        if summary is not None and len(summary.chunk_indexes) != expect_chunks:
            raise McapError("chunk indexes were lost")
        last = [m for m in reader.iter_metadata() if m.name == name]
        if not last or last[-1].metadata != metadata:
            raise McapError("the new metadata record is not the last of its name")
        # stream the new tail: Metadata, DataEnd, summary, offsets, footer, magic
        f.seek(tail_from)
        kinds = [type(r) for r in StreamReader(f, skip_magic=True).records]
        if kinds[:2] != [Metadata, DataEnd] or kinds[-1] is not Footer:
            raise McapError("the new tail does not stream")
        if full:
            f.seek(0)
            stream = NonSeekingReader(f, validate_crcs=True)
            found = [m for m in stream.iter_metadata() if m.name == name]
            if not found or found[-1].metadata != metadata:
                raise McapError("the streamed file lacks the new record")


def write_label(path: str | Path, record: LabelRecord, *, episode_id: str) -> None:
    """Store ``record`` as a new ``stagecraft.label`` record (the last one wins)."""
    append_metadata(path, LABEL_METADATA, {
        "record": record.model_dump_json(exclude_none=True),
        "episode": episode_id,
        "tool": f"stagecraft {__version__}",
        "written_at": datetime.now(UTC).replace(microsecond=0).isoformat(),
    })


def recover_file(src: str | Path, dst: str | Path, *, force: bool = False) -> Recovery:
    """Write ``dst``: a finished copy of the unfinished MCAP ``src`` holding every complete chunk
    (and its metadata), with a rebuilt summary. ``src`` is not modified."""
    src, dst = Path(src), Path(dst)
    if dst.exists() and not force:
        raise BadInput("already exists (use --force to replace it)", path=dst)
    idx = McapIndex.open(src, recover=True)
    rec = idx.recovery
    if rec is None:
        raise BadInput("is a finished MCAP file; nothing to recover", path=src)
    counts: dict[int, int] = {}
    for cid in idx.channels:
        n = idx.message_count(cid)
        if n:
            counts[cid] = n
    times = [(c.message_start_time, c.message_end_time) for c in idx.chunk_indexes]
    summary: list[tuple[int, bytes]] = []
    summary += [(Opcode.SCHEMA, _record_bytes(s)) for s in sorted(idx.schemas.values(),
                                                                  key=lambda s: s.id)]
    summary += [(Opcode.CHANNEL, _record_bytes(c)) for c in sorted(idx.channels.values(),
                                                                   key=lambda c: c.id)]
    summary.append((Opcode.STATISTICS, _record_bytes(Statistics(
        message_count=sum(counts.values()), schema_count=len(idx.schemas),
        channel_count=len(idx.channels), attachment_count=0,
        metadata_count=len(idx.metadata_indexes), chunk_count=len(idx.chunk_indexes),
        message_start_time=min((a for a, _ in times), default=0),
        message_end_time=max((b for _, b in times), default=0),
        channel_message_counts=counts))))
    summary += [(Opcode.CHUNK_INDEX, _record_bytes(ci)) for ci in
                sorted(idx.chunk_indexes, key=lambda c: c.chunk_start_offset)]
    summary += [(Opcode.METADATA_INDEX, _record_bytes(mi)) for mi in idx.metadata_indexes]
    keep = rec.data_end_at if rec.data_end_at is not None else rec.recovered_until
    data_end = _record_bytes(DataEnd(data_section_crc=0))
    tail = _tail(summary, keep + len(data_end), with_offsets=True, with_crc=True)
    with open(src, "rb") as fsrc, atomic_path(dst) as tmp:
        with open(tmp, "wb") as fdst:
            _copy_range(fsrc, fdst, keep)
            fdst.write(data_end)
            fdst.write(tail)
        with open(tmp, "rb") as f:
            reader = SeekingReader(f)
            if len(reader.get_summary().chunk_indexes) != len(idx.chunk_indexes):
                raise McapError("recovered copy does not read back")
    return rec


__all__ = ["AmendError", "append_metadata", "recover_file", "write_label"]
