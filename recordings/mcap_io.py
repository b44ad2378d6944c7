"""Low-level MCAP access that survives truncated and unindexed files.

``scan_channels`` lists channels and schemas (from the summary when there is one, else
by a linear pass); ``iter_raw`` streams undecoded messages of chosen topics in log-time
order where an index allows, in file order otherwise; ``Decoders`` turns raw messages
into objects for the ROS 2 (cdr), protobuf and JSON encodings.
"""
from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass, field
from typing import Iterable, Iterator, Optional

from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, SeekingReader
from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from .errors import BadMessageError, RecordingError

__all__ = ["ChannelInfo", "FileScan", "scan_file", "iter_raw", "check_chunks", "DamagedChunk", "Decoders", "ReadStats"]

log = logging.getLogger(__name__)

_READ_ERRORS = (McapError, EOFError, ValueError, OSError, KeyError, IndexError, AssertionError,
                __import__("struct").error)


@dataclass
class ChannelInfo:
    id: int
    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    message_count: Optional[int] = None


@dataclass
class FileScan:
    """What a file holds, read without decoding messages."""
    path: str
    channels: list[ChannelInfo]
    indexed: bool
    truncated: bool
    message_count: Optional[int] = None
    start_ns: Optional[int] = None
    end_ns: Optional[int] = None
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    profile: str = ""
    library: str = ""
    error: str = ""

    def by_topic(self) -> dict[str, ChannelInfo]:
        return {c.topic: c for c in self.channels}

    def describe_channels(self) -> str:
        if not self.channels:
            return "no channels"
        return ", ".join(f"{c.topic} [{c.schema_name or c.message_encoding}]" for c in self.channels)


def _open(path: str):
    if not os.path.exists(path):
        raise RecordingError(f"{path}: no such file")
    f = open(path, "rb")
    head = f.read(8)
    f.seek(0)
    if head != b"\x89MCAP0\r\n":
        f.close()
        raise RecordingError(f"{path}: not an MCAP file (bad magic bytes)")
    return f


def scan_file(path: str | os.PathLike, *, with_counts: bool = True, with_attachments: bool = True) -> FileScan:
    """Channels, schemas, counts, time range, metadata and attachments of an MCAP file."""
    path = os.fspath(path)
    with _open(path) as f:
        summary = None
        try:
            r = SeekingReader(f)
            header = r.get_header()
            summary = r.get_summary()
        except _READ_ERRORS:
            header = None
            summary = None
        if summary is not None and summary.channels:
            stats = summary.statistics
            counts = stats.channel_message_counts if stats else {}
            chans = [ChannelInfo(c.id, c.topic, c.message_encoding,
                                 summary.schemas[c.schema_id].name if c.schema_id in summary.schemas else "",
                                 summary.schemas[c.schema_id].encoding if c.schema_id in summary.schemas else "",
                                 counts.get(c.id, 0) if stats else None)
                     for c in summary.channels.values()]
            scan = FileScan(path, chans, indexed=bool(summary.chunk_indexes), truncated=False,
                            message_count=stats.message_count if stats else None,
                            start_ns=stats.message_start_time if stats and stats.message_count else None,
                            end_ns=stats.message_end_time if stats and stats.message_count else None,
                            profile=header.profile if header else "", library=header.library if header else "")
            if summary.chunk_indexes or stats:
                try:
                    for m in r.iter_metadata():
                        scan.metadata[m.name] = dict(m.metadata)
                    if with_attachments:
                        for a in r.iter_attachments():
                            scan.attachments[a.name] = bytes(a.data)
                    return scan
                except _READ_ERRORS:
                    pass  # fall through to a linear pass
        f.seek(0)
        return _linear_scan(path, f, with_counts, with_attachments)


def _linear_scan(path, f, with_counts, with_attachments) -> FileScan:
    schemas: dict[int, Schema] = {}
    chans: dict[int, ChannelInfo] = {}
    counts: dict[int, int] = {}
    scan = FileScan(path, [], indexed=False, truncated=False)
    n, t0, t1 = 0, None, None
    try:
        for rec in StreamReader(f, skip_magic=False).records:
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                s = schemas.get(rec.schema_id)
                chans[rec.id] = ChannelInfo(rec.id, rec.topic, rec.message_encoding,
                                            s.name if s else "", s.encoding if s else "")
            elif isinstance(rec, Message):
                n += 1
                counts[rec.channel_id] = counts.get(rec.channel_id, 0) + 1
                t0 = rec.log_time if t0 is None else min(t0, rec.log_time)
                t1 = rec.log_time if t1 is None else max(t1, rec.log_time)
            elif isinstance(rec, Metadata):
                scan.metadata[rec.name] = dict(rec.metadata)
            elif isinstance(rec, Attachment) and with_attachments:
                scan.attachments[rec.name] = bytes(rec.data)
            elif type(rec).__name__ == "Header":
                scan.profile, scan.library = rec.profile, rec.library
    except _READ_ERRORS as e:
        scan.truncated = True
        scan.error = f"{type(e).__name__}: {e}"
    for cid, c in chans.items():
        c.message_count = counts.get(cid, 0)
    scan.channels = list(chans.values())
    scan.message_count, scan.start_ns, scan.end_ns = n, t0, t1
    return scan


@dataclass(frozen=True)
class DamagedChunk:
    """A chunk whose data fails its CRC (or does not decompress / parse): its messages are lost.
    Times are log times (ns) of its first and last message; ``offset`` is its byte offset."""
    offset: int
    start_ns: int
    end_ns: int
    reason: str

    def describe(self) -> str:
        return (f"chunk at byte {self.offset} (log time {self.start_ns * 1e-9:.3f}-{self.end_ns * 1e-9:.3f} s): "
                f"{self.reason}")


@dataclass
class ReadStats:
    """What a streaming pass read and what it had to give up on."""
    messages: int = 0
    truncated: bool = False
    error: str = ""
    damaged: list = field(default_factory=list)     # DamagedChunk


def _chunk_records(f, ci):
    """Records of the chunk of chunk index ``ci``, CRC-checked; raises on damage."""
    from mcap.data_stream import ReadDataStream
    from mcap.reader import breakup_chunk
    from mcap.records import Chunk
    f.seek(ci.chunk_start_offset + 1 + 8)
    return breakup_chunk(Chunk.read(ReadDataStream(f)), validate_crc=True)


def _codec_errors() -> tuple:
    """The decompressors' own error types: zstandard's ZstdError derives from Exception only."""
    try:
        from zstandard import ZstdError
        return (ZstdError,)
    except ImportError:
        return ()


# lz4 raises RuntimeError & co on a damaged payload, zstandard its ZstdError
_DAMAGE_ERRORS = _READ_ERRORS + (RuntimeError, MemoryError, OverflowError) + _codec_errors()


def _damage_reason(e: Exception) -> str:
    name = type(e).__name__
    return "CRC mismatch" if "CRC" in name else f"cannot be read ({name}: {e})"


def _iter_chunks_checked(f, summary, topics: list, stats: ReadStats):
    """Messages of ``topics`` from every chunk, CRC-checked, merged in log-time order; a
    damaged chunk is recorded in ``stats.damaged`` and skipped."""
    import heapq
    wanted = {cid for cid, c in summary.channels.items() if c.topic in set(topics)}
    chunks = sorted((ci for ci in summary.chunk_indexes if wanted & set(ci.message_index_offsets)),
                    key=lambda ci: (ci.message_start_time, ci.chunk_start_offset))
    heap: list = []
    order = 0
    k = 0

    def load(ci):
        nonlocal order
        try:
            records = _chunk_records(f, ci)
        except _DAMAGE_ERRORS as e:
            stats.damaged.append(DamagedChunk(ci.chunk_start_offset, ci.message_start_time, ci.message_end_time,
                                              _damage_reason(e)))
            return
        for r in records:
            if isinstance(r, Message) and r.channel_id in wanted:
                heapq.heappush(heap, (r.log_time, order, r))
                order += 1

    while k < len(chunks) or heap:
        if not heap:
            load(chunks[k])
            k += 1
            continue
        while k < len(chunks) and chunks[k].message_start_time <= heap[0][0]:
            load(chunks[k])
            k += 1
        _, _, msg = heapq.heappop(heap)
        ch = summary.channels[msg.channel_id]
        yield summary.schemas.get(ch.schema_id), ch, msg


def check_chunks(path: str | os.PathLike) -> list[DamagedChunk]:
    """Every chunk of an indexed file checked against its CRC (``csa6d info --check``)."""
    path = os.fspath(path)
    out = []
    with _open(path) as f:
        try:
            summary = SeekingReader(f).get_summary()
        except _READ_ERRORS as e:
            raise RecordingError(f"{path}: no readable summary to locate the chunks ({type(e).__name__}: {e})") \
                from None
        if summary is None or not summary.chunk_indexes:
            f.seek(0)
            try:
                for _ in StreamReader(f, skip_magic=False, validate_crcs=True).records:
                    pass
            except _DAMAGE_ERRORS as e:
                out.append(DamagedChunk(-1, 0, 0, f"unindexed file damaged ({_damage_reason(e)})"))
            return out
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            try:
                _chunk_records(f, ci)
            except _DAMAGE_ERRORS as e:
                out.append(DamagedChunk(ci.chunk_start_offset, ci.message_start_time, ci.message_end_time,
                                        _damage_reason(e)))
    return out


def iter_raw(path: str | os.PathLike, topics: Iterable[str], indexed: bool,
             stats: Optional[ReadStats] = None) -> Iterator[tuple[Schema | None, Channel, Message]]:
    """Undecoded (schema, channel, message) of ``topics``; stops cleanly at a truncation."""
    path = os.fspath(path)
    topics = list(topics)
    stats = stats if stats is not None else ReadStats()
    with _open(path) as f:
        summary = None
        if indexed:
            try:
                summary = SeekingReader(f).get_summary()
            except _READ_ERRORS:
                summary = None
            f.seek(0)
        if summary is not None and summary.chunk_indexes:
            it = _iter_chunks_checked(f, summary, topics, stats)
        else:
            it = NonSeekingReader(f, validate_crcs=True).iter_messages(topics=topics, log_time_order=False)
        try:
            for item in it:
                stats.messages += 1
                yield item
        except _DAMAGE_ERRORS as e:      # an unindexed file: the stream cannot go past the damage
            stats.truncated = True
            stats.error = f"{type(e).__name__}: {e}"


class Decoders:
    """Message decoding by encoding; one decoder per schema, built on first use."""

    def __init__(self):
        from mcap_protobuf.decoder import DecoderFactory as ProtobufFactory
        from mcap_ros2.decoder import DecoderFactory as Ros2Factory
        self._factories = [Ros2Factory(), ProtobufFactory()]
        self._cache: dict = {}

    def decode(self, schema: Optional[Schema], channel: Channel, message: Message):
        """The decoded message; a schema or payload the decoder cannot read raises
        :class:`BadMessageError` naming the topic and type (mcap_ros2 raises NotImplementedError,
        ValueError & co, some only at the first message)."""
        key = (channel.message_encoding, schema.id if schema else 0, schema.name if schema else "")
        try:
            fn = self._cache.get(key)
            if fn is None:
                fn = self._make(schema, channel)
                self._cache[key] = fn
            return fn(message.data)
        except RecordingError:
            raise
        except Exception as e:
            raise BadMessageError(f"topic {channel.topic}: messages of type {schema.name if schema else '?'} cannot "
                                  f"be decoded ({type(e).__name__}: {e})") from None

    def _make(self, schema, channel):
        if channel.message_encoding == "json":
            return lambda data: json.loads(data)
        for fac in self._factories:
            fn = fac.decoder_for(channel.message_encoding, schema)
            if fn is not None:
                return fn
        raise RecordingError(f"topic {channel.topic}: no decoder for message encoding "
                             f"{channel.message_encoding!r} (schema {schema.name if schema else 'none'})")
