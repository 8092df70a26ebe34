"""Indexing MCAP data sections as they are read or written: what ``hil recover`` finishes files with.

A recording cut off by SIGKILL or a power loss has a complete data section up to its last
complete chunk, then maybe a torn record, and no summary or footer, so seeking readers
(``mcap``'s ``make_reader``, Foxglove's indexed loader) refuse it. :class:`DataIndex` indexes the
readable prefix as it is read, so that ``hil recover`` can copy it byte for byte into a new file
and append the summary it would have had:
schemas, channels, statistics, chunk, attachment and metadata indexes, footer. The messages,
their chunks, the schemas, channels and metadata are the input's own bytes.

``hil recover`` itself (the copy, the report, the command) is :mod:`hil.tools.recover`.

:class:`DataIndex` is the part shared with :class:`hil.telemetry.recorder.McapRecorder`: it indexes the
records of a data section as they are read (here) or written (the recorder, so that after a
full disk it can finish its file at the last complete chunk without the mcap writer's state).
"""
from __future__ import annotations

import dataclasses
import io
import struct
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field

import zstandard
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import (Attachment, AttachmentIndex, Channel, ChunkIndex, DataEnd, Footer,
                          Header, McapRecord, Metadata, MetadataIndex, Schema, Statistics,
                          SummaryOffset)

try:
    import lz4.frame as _lz4
except ImportError:  # only needed for lz4 chunks, which this project never writes
    _lz4 = None

MAGIC = b"\x89MCAP0\r\n"
"""The 8 bytes every MCAP file starts and ends with."""

_RECORD = struct.Struct("<BQ")           # opcode, body length
_MESSAGE_HEAD = struct.Struct("<HIQ")    # channel id, sequence, log time
_CHUNK_HEAD = struct.Struct("<QQQII")    # start, end, uncompressed size, crc, compression len
_MESSAGE_INDEX_HEAD = struct.Struct("<HI")
_DATA_END_SIZE = _RECORD.size + 4
# Records that belong to the summary section: meeting one in the data section means the
# bytes are not a data section any more.
_SUMMARY_OPCODES = frozenset({Opcode.FOOTER, Opcode.CHUNK_INDEX, Opcode.ATTACHMENT_INDEX,
                              Opcode.METADATA_INDEX, Opcode.STATISTICS, Opcode.SUMMARY_OFFSET})


class NotMcapError(ValueError):
    """The input is not an MCAP file (or holds not even a complete header)."""


MAX_CHUNK_BYTES = 64 << 20
"""The largest uncompressed chunk any reader of this project decompresses: 64 times the
recorder's chunk size (``hil.telemetry.recorder.CHUNK_SIZE_BYTES``, 1 MiB). A chunk declaring
more is refused unread, so a crafted 90-byte file cannot make a reader allocate gigabytes."""


class ChunkError(ValueError):
    """A chunk that cannot be decompressed within its declared size and ``MAX_CHUNK_BYTES``."""


def decompress_chunk(compression: str, data: bytes | memoryview, declared_size: int,
                     cap: int = MAX_CHUNK_BYTES) -> bytes:
    """A chunk's records, decompressed to exactly its declared size and never past ``cap``.

    Args:
        compression: the chunk's compression: ``"zstd"``, ``"lz4"`` or ``""``.
        data: the compressed bytes.
        declared_size: the chunk's ``uncompressed_size`` field.
        cap: the largest size decompressed, bytes.

    Raises:
        ChunkError: a declared size above ``cap``, output of another size, an unknown compression
            or data the decompressor refuses.
    """
    if not 0 <= declared_size <= cap:
        raise ChunkError(f"chunk declares {declared_size} bytes uncompressed: expected at most {cap} "
                         "(this project's chunks are 1 MiB)")
    try:
        if compression == "":
            out = bytes(data)
        elif compression == "zstd":
            # bounded twice: a frame without a content size is given a buffer of declared_size, and
            # one whose header claims more than that is refused by zstd before it allocates
            out = zstandard.ZstdDecompressor().decompress(data, max_output_size=declared_size)
        elif compression == "lz4" and _lz4 is not None:
            d = _lz4.LZ4FrameDecompressor()
            out = d.decompress(bytes(data), max_length=declared_size)
            if not d.eof and not d.needs_input:
                raise ChunkError(f"lz4 chunk decompresses past its declared {declared_size} bytes")
        else:
            raise ChunkError(f"chunk compression {compression!r}: expected 'zstd', 'lz4' or ''")
    except (zstandard.ZstdError, RuntimeError, MemoryError) as err:  # RuntimeError: lz4's
        raise ChunkError(f"chunk data does not decompress ({type(err).__name__}: {err})") from None
    if len(out) != declared_size:
        raise ChunkError(f"chunk decompresses to {len(out)} bytes, expected its declared {declared_size}")
    return out


class _BadRecord(Exception):
    """A complete-looking record whose content is invalid: the readable data ends before it."""


def _stream(body: bytes | memoryview) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(body))


@dataclass
class _ChunkEntry:
    index: ChunkIndex
    channels: frozenset[int] | None   # channels with messages in it; None: not looked inside


@dataclass
class DataIndex:
    """What a summary section needs, gathered from a data section's records in file order.

    Feed it the file's bytes from offset 0 (in one piece or in consecutive pieces); it checks
    each complete record (chunks are decompressed and their CRC checked), indexes it, and stops
    at the first torn or invalid record or at the ``DataEnd`` record.

    Attributes:
        trust_chunks: do not look inside chunks: count messages from the message index
            records and take times from the chunk headers. For a writer indexing its own
            output (microseconds instead of milliseconds per chunk); never for a file read back.
        end: file offset just past the last complete, valid data record.
        stopped: why feeding stopped early (a torn or invalid record), or None.
        data_end: whether the ``DataEnd`` record (start of a summary) was reached.
        schemas: schemas by id, first definition wins.
        channels: channels by id, first definition wins.
        message_counts: messages per channel id.
        first_log_time: smallest message log time (ns), None before any message.
        last_log_time: largest message log time (ns), None before any message.
        header: the file's header record, once read.
    """

    trust_chunks: bool = False
    end: int = 0
    stopped: str | None = None
    data_end: bool = False
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    message_counts: dict[int, int] = field(default_factory=dict)
    first_log_time: int | None = None
    last_log_time: int | None = None
    header: Header | None = None
    chunk_count: int = 0
    # The finished chunks' ChunkIndex records, serialized (about 90 bytes a chunk, as the
    # summary holds them): a list of ChunkIndex objects cost 700 bytes a chunk in memory.
    _chunk_records: bytearray = field(default_factory=bytearray)
    _open_chunk: _ChunkEntry | None = None   # the last chunk, its message indexes still coming
    _metadata: list[MetadataIndex] = field(default_factory=list)
    _attachments: list[AttachmentIndex] = field(default_factory=list)
    _after_chunk: bool = False   # only message indexes since the last chunk

    def feed(self, buf: bytes | bytearray | memoryview, offset: int) -> int:
        """Index the complete records of ``buf``, which holds the file's bytes from ``offset``.

        Args:
            buf: file content starting at ``offset``; must continue where the last call's
                consumed bytes ended.
            offset: file offset of ``buf[0]``; 0 for the first call (buf starts with the magic).

        Returns:
            How many bytes of ``buf`` were consumed (complete, valid records).

        Raises:
            NotMcapError: if the first call's bytes do not start with the MCAP magic.
            ValueError: if offset does not continue the indexed data.
        """
        if offset != self.end:
            raise ValueError(f"DataIndex.feed at offset {offset}: expected {self.end}, where "
                             "the indexed data ends")
        mv = memoryview(buf)
        pos = 0
        if offset == 0:
            if bytes(mv[:len(MAGIC)]) != MAGIC:
                raise NotMcapError(f"expected the MCAP magic {MAGIC.hex(' ')} at offset 0, "
                                   f"found {bytes(mv[:len(MAGIC)]).hex(' ') or 'nothing'}")
            pos = len(MAGIC)
            self.end = len(MAGIC)
        n = len(mv)
        while self.stopped is None and not self.data_end:
            if pos + _RECORD.size > n:
                if pos < n:
                    self.stopped = f"torn record header at offset {offset + pos}"
                break
            opcode, length = _RECORD.unpack_from(mv, pos)
            stop = pos + _RECORD.size + length
            if stop > n:
                self.stopped = (f"torn record (opcode 0x{opcode:02x}, {length} bytes) at "
                                f"offset {offset + pos}")
                break
            if opcode == Opcode.DATA_END:
                self.data_end = True
                break
            try:
                self._add(opcode, offset + pos, mv[pos + _RECORD.size:stop])
            except (_BadRecord, EndOfFile, struct.error, UnicodeDecodeError,
                    zstandard.ZstdError, RuntimeError) as err:   # RuntimeError: lz4's
                self.stopped = (f"invalid record (opcode 0x{opcode:02x}) at offset "
                                f"{offset + pos}: {err or type(err).__name__}")
                break
            pos = stop
            self.end = offset + pos
        return pos

    def _add(self, opcode: int, offset: int, body: memoryview) -> None:
        if self.header is None:
            if opcode != Opcode.HEADER:
                raise _BadRecord(f"expected the Header record first, got opcode 0x{opcode:02x}")
            self.header = Header.read(_stream(body))
            return
        after_chunk, self._after_chunk = self._after_chunk, False
        if not (after_chunk and opcode == Opcode.MESSAGE_INDEX):
            self._seal_chunk()
        if opcode == Opcode.CHUNK:
            self._add_chunk(offset, body)
            self._after_chunk = True
        elif opcode == Opcode.MESSAGE_INDEX:
            channel_id, size = _MESSAGE_INDEX_HEAD.unpack_from(body)
            if size % 16 or _MESSAGE_INDEX_HEAD.size + size != len(body):
                raise _BadRecord(f"message index of {size} bytes in a {len(body)}-byte record")
            if after_chunk and self._open_chunk is not None:
                entry = self._open_chunk
                entry.index.message_index_offsets.setdefault(channel_id, offset)
                entry.index.message_index_length += _RECORD.size + len(body)
                if entry.channels is None:
                    self.message_counts[channel_id] = (self.message_counts.get(channel_id, 0)
                                                       + size // 16)
                self._after_chunk = True
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE):
            self._add_inner(opcode, body)
        elif opcode == Opcode.METADATA:
            meta = Metadata.read(_stream(body))
            self._metadata.append(MetadataIndex(offset, _RECORD.size + len(body), meta.name))
        elif opcode == Opcode.ATTACHMENT:
            att = Attachment.read(_stream(body))
            crc = struct.unpack_from("<I", body, len(body) - 4)[0]
            if crc and zlib.crc32(body[:-4]) != crc:
                raise _BadRecord("attachment CRC mismatch")
            self._attachments.append(AttachmentIndex(
                offset, _RECORD.size + len(body), att.log_time, att.create_time, len(att.data),
                att.name, att.media_type))
        elif opcode == Opcode.HEADER or opcode in _SUMMARY_OPCODES or opcode < 0x80:
            # 0x00 (zeroed blocks after a power loss), a second header, a summary record or a
            # reserved opcode: whatever follows is not this file's data section
            raise _BadRecord("not a data section record here")
        # 0x80 and up: user records, kept as they are

    def _add_inner(self, opcode: int, body: memoryview | bytes) -> frozenset[int]:
        if opcode == Opcode.MESSAGE:
            if len(body) < 22:
                raise _BadRecord(f"message record of {len(body)} bytes, expected at least 22")
            channel_id, _seq, log_time = _MESSAGE_HEAD.unpack_from(body)
            self.message_counts[channel_id] = self.message_counts.get(channel_id, 0) + 1
            if self.first_log_time is None or log_time < self.first_log_time:
                self.first_log_time = log_time
            if self.last_log_time is None or log_time > self.last_log_time:
                self.last_log_time = log_time
            return frozenset((channel_id,))
        if opcode == Opcode.SCHEMA:
            schema = Schema.read(_stream(body))
            self.schemas.setdefault(schema.id, schema)
        elif opcode == Opcode.CHANNEL:
            channel = Channel.read(_stream(body))
            self.channels.setdefault(channel.id, channel)
        return frozenset()

    def _add_chunk(self, offset: int, body: memoryview) -> None:
        start, stop, size, crc, clen = _CHUNK_HEAD.unpack_from(body)
        p = _CHUNK_HEAD.size
        compression = bytes(body[p:p + clen]).decode()
        p += clen
        (dlen,) = struct.unpack_from("<Q", body, p)
        p += 8
        if p + dlen != len(body):
            raise _BadRecord(f"chunk data of {dlen} bytes in a {len(body)}-byte record")
        index = ChunkIndex(
            message_start_time=start, message_end_time=stop, chunk_start_offset=offset,
            chunk_length=_RECORD.size + len(body), message_index_offsets={},
            message_index_length=0, compression=compression, compressed_size=dlen,
            uncompressed_size=size)
        if self.trust_chunks:
            self._open_chunk = _ChunkEntry(index, None)
            self.chunk_count += 1
            self.first_log_time = start if self.first_log_time is None else min(
                self.first_log_time, start)
            self.last_log_time = stop if self.last_log_time is None else max(
                self.last_log_time, stop)
            return
        data = self._decompress(compression, body[p:], size)
        if len(data) != size:
            raise _BadRecord(f"chunk decompresses to {len(data)} bytes, expected {size}")
        if crc and zlib.crc32(data) != crc:
            raise _BadRecord("chunk CRC mismatch")
        # Count into a scratch index first: a chunk counts whole or not at all.
        scratch = DataIndex(schemas=dict(self.schemas), channels=dict(self.channels))
        channels: set[int] = set()
        q = 0
        while q < size:
            if q + _RECORD.size > size:
                raise _BadRecord("torn record inside the chunk")
            op, ln = _RECORD.unpack_from(data, q)
            e = q + _RECORD.size + ln
            if e > size:
                raise _BadRecord("record overruns the chunk")
            channels |= scratch._add_inner(op, data[q + _RECORD.size:e])
            q = e
        self.schemas, self.channels = scratch.schemas, scratch.channels
        for ch, k in scratch.message_counts.items():
            self.message_counts[ch] = self.message_counts.get(ch, 0) + k
        for t in (scratch.first_log_time, scratch.last_log_time):
            if t is not None:
                self.first_log_time = t if self.first_log_time is None else min(
                    self.first_log_time, t)
                self.last_log_time = t if self.last_log_time is None else max(
                    self.last_log_time, t)
        self._open_chunk = _ChunkEntry(index, frozenset(channels))
        self.chunk_count += 1

    @staticmethod
    def _chunk_record(entry: _ChunkEntry) -> bytes:
        ci = entry.index
        if entry.channels is not None and set(ci.message_index_offsets) != entry.channels:
            # Message indexes missing or torn: an index naming only some of the chunk's
            # channels would make topic-filtered readers skip it, so name none (readers
            # then open the chunk whatever the topic).
            ci = dataclasses.replace(ci, message_index_offsets={}, message_index_length=0)
        out = RecordBuilder()
        ci.write(out)
        return out.end()

    def _seal_chunk(self) -> None:
        """The open chunk's message indexes are complete: keep its index record, serialized."""
        if self._open_chunk is not None:
            self._chunk_records += self._chunk_record(self._open_chunk)
            self._open_chunk = None

    @staticmethod
    def _decompress(compression: str, data: memoryview, size: int) -> bytes:
        try:
            return decompress_chunk(compression, data, size)
        except ChunkError as err:
            raise _BadRecord(str(err)) from None

    @property
    def message_count(self) -> int:
        """Messages indexed so far, over all channels."""
        return sum(self.message_counts.values())

    def finish_bytes(self) -> bytes:
        """The bytes that make the indexed data a finished file when written at ``end``.

        DataEnd, the summary section (schemas, channels, statistics, chunk, attachment and
        metadata indexes, summary offsets), the footer and the closing magic, as mcap's Writer
        lays them out.

        Returns:
            The tail to append at offset ``end``.
        """
        out = RecordBuilder()
        DataEnd(0).write(out)
        summary_start = self.end + out.count
        summary = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: int, records: Sequence[McapRecord]) -> None:
            if not records:
                return
            begin = summary.count
            for r in records:
                r.write(summary)
            offsets.append(SummaryOffset(opcode, summary_start + begin, summary.count - begin))

        group(Opcode.SCHEMA, list(self.schemas.values()))
        group(Opcode.CHANNEL, list(self.channels.values()))
        group(Opcode.STATISTICS, [Statistics(
            attachment_count=len(self._attachments), channel_count=len(self.channels),
            channel_message_counts=dict(self.message_counts), chunk_count=self.chunk_count,
            message_count=self.message_count,
            message_end_time=self.last_log_time or 0,
            message_start_time=self.first_log_time or 0,
            metadata_count=len(self._metadata), schema_count=len(self.schemas))])
        records = bytes(self._chunk_records)
        if self._open_chunk is not None:   # not sealed here: feeding may still go on
            records += self._chunk_record(self._open_chunk)
        if records:
            offsets.append(SummaryOffset(Opcode.CHUNK_INDEX, summary_start + summary.count, len(records)))
            summary.write(records)
        group(Opcode.ATTACHMENT_INDEX, list(self._attachments))
        group(Opcode.METADATA_INDEX, list(self._metadata))
        offset_start = summary_start + summary.count
        for so in offsets:
            so.write(summary)
        data = summary.end()
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, offset_start),
                         zlib.crc32(data))
        tail = out.end() + data
        footer = RecordBuilder()
        Footer(summary_start=summary_start, summary_offset_start=offset_start,
               summary_crc=crc).write(footer)
        return tail + footer.end() + MAGIC


def is_finished(mv: memoryview, index: DataIndex) -> bool:
    """Whether the file ``mv`` (indexed by ``index``) is finished: its DataEnd reached and a footer
    and the magic closing it, as a writer leaves it."""
    n = len(mv)
    tail = _RECORD.size + 20 + len(MAGIC)
    if not index.data_end or n < index.end + _DATA_END_SIZE + tail:
        return False
    opcode, length = _RECORD.unpack_from(mv, n - tail)
    return bytes(mv[n - len(MAGIC):]) == MAGIC and opcode == Opcode.FOOTER and length == 20


__all__ = ["DataIndex", "MAGIC", "NotMcapError", "is_finished"]
