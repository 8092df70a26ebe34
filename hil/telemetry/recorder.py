"""MCAP recording of a run: every telemetry sample, the loop stats and the events.

File layout (opens as is in Foxglove and PlotJuggler):

- channel ``/telemetry``: one JSON message per sample, a flat object ``{"t": 0.002, "f": 4.9,
  ...}`` with every field of the run, schema ``hil.Telemetry``: the sample schema's
  (``hil.wire.schema``: the fields, their units, the encoding, and why a non-finite value is
  ``null``).
- channel ``/stats``: JSON objects of loop statistics (about 1 Hz), schema ``hil.Stats``.
- channel ``/event``: JSON objects of events, schema ``hil.Event``.
- metadata record ``hil``: rig, controller, fields (JSON list), start time (ns since the Unix
  epoch and ISO 8601), plus whatever the caller passes.
- metadata record ``hil.rerun`` (values JSON) and attachment ``rig.toml``: what decides the run
  (the rig file and its overrides, seed, duration, faults, controller and parameters, version),
  so ``hil rerun`` repeats a lockstep run from the file alone.

Log times are ``t0_ns + round(t * 1e9)`` for samples (``t`` is the sample's first field, in s).

Crash safety: the chunk in progress is finalized, written and fsynced (``fdatasync``) every
``FLUSH_PERIOD_S`` of sample time, so a killed run or a power loss loses at most about one
second of samples (in lockstep, ``sync_flushes=False``, the chunks are written at the same
points but synced only when the file is finished: a killed process still loses at most one
second, a power loss may lose the page cache, and the run can be repeated with ``hil rerun``); :func:`read_messages` reads such a file (no summary, possibly a torn last
record) up to its last complete chunk, and ``hil recover`` (:mod:`hil.telemetry.mcap_index`) finishes it.

Files are created exclusively: a recording is never overwritten.

A full disk (or any ``OSError`` writing the file) stops the recording, never the caller: the
file is cut back to its last complete chunk and finished there (or, if even the summary cannot
be written, left cut at that chunk, readable by :func:`read_messages` and ``hil recover``),
:attr:`McapRecorder.failure` says what happened, and every later write is a no-op.

The mcap ``Writer`` writes into an in-memory sink; only the recorder touches the file, at the
flush points, with explicit offsets. So the recorder always knows the offset of the last
complete chunk on disk, and a failed write leaves nothing behind in a Python buffer that a
later flush or close could append at the wrong place.

Decisions taken here (issue 10, lockstep speed):

* A sample's JSON is the sample schema's (``hil.wire.schema.RowEncoder``: one orjson dump of the
  row into a per-run template); orjson is a dependency for it. Messages and events stay on
  ``json`` (a handful a second).
* The summary is written from the recorder's own :class:`~hil.telemetry.mcap_index.DataIndex`
  (the failure path's and ``hil recover``'s), not by ``Writer.finish``: the writer keeps every
  chunk's index as Python objects (about 700 bytes a chunk, and a chunk is flushed every second:
  with the DataIndex's own list, 1.4 kB a recorded second, 5 MB an hour), while the DataIndex
  keeps them serialized, as the summary holds them (about 90 bytes a chunk). The writer's list
  is emptied after each flush (a private attribute, checked: a release that renamed it keeps
  its list, and the file is the same either way). Issue 18 item 4.
* The samples of one ``write_samples`` go into the chunk in one batch
  (``hil.telemetry.mcap_batch.BatchAppender``: the same bytes as ``Writer.add_message`` one by one, at a
  seventh of the cost: about 1 µs a message), or one by one where the installed mcap keeps its
  writer differently.
* ``write_samples`` encodes its rows in one :meth:`~hil.wire.schema.RowEncoder.encode_many` and
  builds the messages' log times and sequences by comprehension and ``zip`` (issue 18 item 3). A
  row of the wrong length still has the rows before it written; a value that cannot be written
  as a JSON number at all (never a ring's row) now fails the whole call, none of it written.
"""
from __future__ import annotations

import datetime as _dt
import errno as _errno
import json
import os
import struct
import time
import types
from collections.abc import Iterator, Mapping, Sequence
from typing import Any, Self

from mcap.exceptions import EndOfFile
from mcap.reader import NonSeekingReader
from mcap.records import Channel, Message, Schema
from mcap.writer import CompressionType, Writer

from hil.telemetry.mcap_batch import BatchAppender
from hil.telemetry.mcap_index import DataIndex
from hil.wire.schema import RowEncoder, channels, encode_json, event_log

FLUSH_PERIOD_S = 1.0
"""Sample time between forced chunk flushes and fsyncs: the most a killed run or a power loss
loses."""
CHUNK_SIZE_BYTES = 1 << 20
"""Upper bound on an (uncompressed) chunk; at 1 kHz with ~20 fields a second is ~0.3 MB."""
PROFILE = ""
"""MCAP profile: none of the ROS ones apply to JSON channels."""

#: metadata record and attachment of what decides a run (``hil rerun``)
RERUN_METADATA = "hil.rerun"
RIG_ATTACHMENT = "rig.toml"
_EMPTY: Mapping[str, str] = types.MappingProxyType({})


class _Sink:
    """The mcap Writer's output stream: bytes collect here until the recorder writes them."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._pos = 0

    def write(self, data: bytes | bytearray | memoryview) -> int:
        self._buf += data
        self._pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        """Nothing: the recorder decides when bytes reach the file."""

    def take(self) -> bytes:
        data = bytes(self._buf)
        self._buf.clear()
        return data


def _errno_text(err: OSError) -> str:
    name = _errno.errorcode.get(err.errno or 0)
    text = err.strerror or str(err)
    return f"{text} ({name})" if name else text


class McapRecorder:
    """Writes one run's MCAP file.

    Args:
        path: output file; created, never overwritten.
        rig: rig name, for the metadata record.
        controller: controller name, for the metadata record.
        fields: sample field names; ``fields[0]`` must be ``"t"`` (sample time in s).
        metadata: extra string pairs for the metadata record.
        rerun: what decides the run (metadata ``hil.rerun`` and the rig attachment), or empty.
        sync_flushes: fdatasync every periodic flush (real time: a power loss loses at most
            ``FLUSH_PERIOD_S``). False (lockstep) writes the chunks without syncing them and
            syncs once when the file is finished: a lockstep run is rerunnable, so the sync's
            durability buys nothing while it costs the loop's thread.

    Attributes:
        failure: None while recording; once writing the file failed (disk full, file too
            large, I/O error), a message naming the path, the error and how many samples the
            file keeps. From then on every write method and ``finish()`` is a no-op. Cheap to
            poll after each drain.
        failure_errno: the errno of that failure, or None.
        samples_written: samples handed to ``write_samples`` (before a failure).

    Raises:
        ValueError: if fields is empty, has duplicates, or does not start with ``"t"``.
        FileExistsError: if path exists: recordings are never overwritten.
        OSError: if the file cannot be created or its header written (the empty file is
            removed again); the run has not started, so this is raised, not recorded.
    """

    def __init__(self, path: str, *, rig: str, controller: str, fields: Sequence[str],
                 metadata: Mapping[str, str] = _EMPTY, rerun: Mapping[str, Any] = _EMPTY,
                 sync_flushes: bool = True) -> None:
        self._rows = RowEncoder(fields)
        self._sync_flushes = sync_flushes
        fields = self._rows.fields
        self.path = path
        self.fields = fields
        self._n = len(fields)
        self.failure: str | None = None
        self.failure_errno: int | None = None
        self.samples_written = 0
        self._seq = 0
        self._flush_at_s: float | None = None
        self._finished = False
        # Its own chunks, just written: indexed from their headers and message indexes.
        self._index = DataIndex(trust_chunks=True)
        self._sink = _Sink()
        try:
            self._file = open(path, "xb", buffering=0)
        except FileExistsError:
            raise FileExistsError(_errno.EEXIST, f"recording {path} already exists: recordings "
                                  "are never overwritten; choose a new path", path) from None
        self._fd = self._file.fileno()
        try:
            self._writer = Writer(self._sink, chunk_size=CHUNK_SIZE_BYTES,
                                  compression=CompressionType.ZSTD)
            # samples go into the chunk a batch at a time; None: mcap's add_message, one by one
            self._batch = BatchAppender.for_writer(self._writer, CHUNK_SIZE_BYTES)
            self._start(rig, controller, metadata)
            if rerun:
                self._rerun(rerun)
            self._commit(sync=sync_flushes)
            if sync_flushes:
                _fsync_dir(path)
        except OSError as err:
            self._file.close()
            os.unlink(path)  # created exclusively just now: it holds nothing of anybody's
            raise OSError(err.errno, f"cannot start recording {path}: "
                          f"{_errno_text(err)}", path) from err
        except BaseException:
            self._file.close()
            os.unlink(path)
            raise

    def _rerun(self, rerun: Mapping[str, Any]) -> None:
        """What decides the run (``hil.telemetry.provenance.rerun_record``): metadata ``hil.rerun`` (each value as
        JSON) and the rig file's text as the attachment ``rig.toml``, for ``hil rerun``."""
        meta = {str(k): json.dumps(v) for k, v in rerun.items() if k != "config"}
        self._writer.add_metadata(RERUN_METADATA, meta)
        text = str(rerun.get("config", ""))
        now = time.time_ns()
        self._writer.add_attachment(create_time=now, log_time=now, name=RIG_ATTACHMENT, media_type="application/toml",
                                    data=text.encode("utf-8"))

    def _start(self, rig: str, controller: str, metadata: Mapping[str, str]) -> None:
        self._writer.start(profile=PROFILE, library="force-hil")
        specs = channels(self.fields)
        self._schema_records = [(self._writer.register_schema(c.schema_name, c.schema_encoding, c.schema),
                                 c.schema_name, c.schema) for c in specs]
        self._rig = rig  # the name of each /log message
        self._tele, self._stats, self._event, self._log = (
            self._writer.register_channel(c.topic, c.message_encoding, r[0])
            for c, r in zip(specs, self._schema_records))
        # The writer puts schemas and channels into the first chunk; the failure path's
        # summary lists them even if that chunk never reached the disk.
        self._index.schemas.update(
            (sid, Schema(id=sid, data=data, encoding="jsonschema", name=name))
            for sid, name, data in self._schema_records)
        self._index.channels.update(
            (cid, Channel(id=cid, topic=c.topic, message_encoding=c.message_encoding, metadata={},
                          schema_id=r[0]))
            for cid, c, r in zip((self._tele, self._stats, self._event, self._log), specs, self._schema_records))
        now_ns = time.time_ns()
        meta = {
            "rig": rig,
            "controller": controller,
            "fields": json.dumps(list(self.fields)),
            "start_time_ns": str(now_ns),
            "start_time": _dt.datetime.fromtimestamp(now_ns / 1e9, _dt.timezone.utc).isoformat(),
        }
        meta.update({str(k): str(v) for k, v in metadata.items()})
        self._writer.add_metadata("hil", meta)

    def _commit(self, sync: bool = True) -> None:
        """Write what the mcap Writer produced since the last commit, then fdatasync it.

        Args:
            sync: fdatasync after the write (False: the page cache holds it until a later
                sync; the lockstep flushes).

        Called only at record boundaries (after ``Writer.flush()`` or ``finish()``), so on
        success the file ends with a complete record and ``self._index.end`` is that offset.

        Raises:
            OSError: from the write or the sync; the file may then hold a partial commit
                beyond ``self._index.end``.
        """
        data = self._sink.take()
        if data:
            view = memoryview(data)
            done = 0
            while done < len(view):
                # pwrite at explicit offsets: a short write (EFBIG at the limit) is resumed
                # exactly, and nothing depends on the file position after a failure.
                done += os.pwrite(self._fd, view[done:], self._index.end + done)
        if sync:
            _datasync(self._fd)
        if data:
            # Indexed only once durable: after a failed sync the last durable chunk is the
            # one the failure path cuts back to.
            self._index.feed(data, self._index.end)

    def _drop_writer_chunk_indexes(self) -> None:
        """Empty the mcap writer's list of chunk indexes (700 bytes a chunk, a chunk a second,
        for ever): the recorder writes the summary from its own compact index."""
        kept = getattr(self._writer, "_Writer__chunk_indices", None)
        if isinstance(kept, list):
            kept.clear()

    def _fail(self, err: OSError, doing: str) -> None:
        """Stop recording: finish the file at its last complete chunk, set ``failure``."""
        self._finished = True
        end = self._index.end
        kept = self._index.message_counts.get(self._tele, 0)
        try:
            os.ftruncate(self._fd, end)  # frees the partial chunk's bytes
            tail = self._index.finish_bytes()
            done = 0
            while done < len(tail):
                done += os.pwrite(self._fd, tail[done:], end + done)
            _datasync(self._fd)
            state = "finished there"
        except OSError as err2:
            try:
                os.ftruncate(self._fd, end)
            except OSError:
                pass  # nothing else to try: the readers stop at the first torn record anyway
            state = (f"left without a summary ({_errno_text(err2)}): read it with "
                     "hil.telemetry.recorder.read_messages or finish it with `hil recover`")
        finally:
            self._sink = _Sink()  # drop whatever the writer still had for the file
            self._file.close()
        self.failure_errno = err.errno
        self.failure = (f"recording {self.path} stopped: {_errno_text(err)} while {doing}; the "
                        f"file keeps {kept} of {self.samples_written} samples, up to its last "
                        f"complete chunk, and was {state}")

    def write_samples(self, rows: Sequence[Sequence[float]], t0_ns: int,
                      texts: Sequence[Sequence[str]] | None = None) -> None:
        """Append samples to ``/telemetry``.

        Args:
            rows: samples of ``len(fields)`` floats; ``row[0]`` is the sample time t in s.
            t0_ns: epoch of t = 0, in ns (log_time = t0_ns + t).
            texts: optionally ``hil.wire.schema.number_texts(row)`` of every row, already computed.

        Every ``FLUSH_PERIOD_S`` of sample time the chunk is written and fsynced; an
        ``OSError`` doing so stops the recording (see :attr:`failure`) instead of raising.

        Raises:
            ValueError: if a row has the wrong number of values, texts does not match rows,
                or after ``finish()`` (not after a failure: then this is a no-op).
        """
        if self.failure is not None:
            return
        if self._finished:
            raise ValueError(f"recorder {self.path} is finished: cannot write samples")
        if texts is not None and len(texts) != len(rows):
            raise ValueError(f"write_samples got {len(texts)} texts for {len(rows)} rows")
        n = self._n
        bad = None
        if len(rows) and set(map(len, rows)) != {n}:
            # the rows before a bad one are written, as when they went in one by one
            bad = next(k for k, row in enumerate(rows) if len(row) != n)
            bad_len, rows = len(rows[bad]), rows[:bad]
            texts = None if texts is None else texts[:bad]
        datas = (self._rows.encode_many(rows) if texts is None
                 else [self._rows.encode_texts(x) for x in texts])
        seq = self._seq
        batch = list(zip([t0_ns + round(row[0] * 1e9) for row in rows], range(seq + 1, seq + 1 + len(rows)),
                         datas))
        if self._batch is not None:
            self._batch.add(self._tele, batch)
        else:
            add, channel = self._writer.add_message, self._tele
            for log_time, s, data in batch:
                add(channel, log_time, data, log_time, s)
        self.samples_written += len(batch)
        self._seq = seq + len(batch)
        if bad is not None:
            raise ValueError(f"sample row has {bad_len} values, expected {n} ({', '.join(self.fields)})")
        if len(rows) == 0:
            return
        t = rows[-1][0]
        if self._flush_at_s is None:
            self._flush_at_s = t + FLUSH_PERIOD_S
        elif t >= self._flush_at_s:
            self._flush_at_s = t + FLUSH_PERIOD_S
            try:
                self._writer.flush()
                self._commit(sync=self._sync_flushes)
            except OSError as err:
                self._fail(err, "writing a chunk")
            else:
                self._drop_writer_chunk_indexes()

    def _write_json(self, channel: int, d: Mapping[str, Any], log_time_ns: int) -> None:
        # Messages only reach the in-memory chunk here (the file is written at the flush
        # points), so there is no OSError to catch; after a failure this is a no-op.
        if self.failure is not None:
            return
        if self._finished:
            raise ValueError(f"recorder {self.path} is finished: cannot write messages")
        self._writer.add_message(channel, int(log_time_ns), encode_json(d), int(log_time_ns))

    def write_stats(self, d: Mapping[str, Any], log_time_ns: int) -> None:
        """Append one stats object to ``/stats``.

        Args:
            d: JSON-serializable statistics (non-finite numbers are written as null).
            log_time_ns: its log time, ns since the Unix epoch.

        Raises:
            ValueError: after ``finish()`` (not after a failure: then this is a no-op).
            TypeError: if d is not JSON-serializable.
        """
        self._write_json(self._stats, d, log_time_ns)

    def write_event(self, d: Mapping[str, Any], log_time_ns: int) -> None:
        """Append one event object to ``/event``, and the same event as ``foxglove.Log`` to ``/log``.

        Args:
            d: JSON-serializable event description (non-finite numbers are written as null).
            log_time_ns: its log time, ns since the Unix epoch.

        Raises:
            ValueError: after ``finish()`` (not after a failure: then this is a no-op).
            TypeError: if d is not JSON-serializable.
        """
        self._write_json(self._event, d, log_time_ns)
        # the same event for Foxglove's Log panel (hil.wire.schema.event_log)
        self._write_json(self._log, event_log(d, log_time_ns, self._rig), log_time_ns)

    def finish(self) -> None:
        """Write the last chunk, the summary and the index, and close the file (idempotent).

        An ``OSError`` here stops the recording as in ``write_samples`` (the file is finished
        at its last complete chunk, :attr:`failure` is set); it is not raised. A no-op after a
        failure.
        """
        if self._finished:
            return
        self._finished = True
        try:
            # The last chunk first, committed on its own: if the summary then does not fit,
            # the failure path still keeps the chunk.
            self._writer.flush()
            self._commit(sync=self._sync_flushes)
            # the summary from the recorder's own index (the writer's chunk indexes were dropped)
            tail = self._index.finish_bytes()
            done = 0
            while done < len(tail):
                done += os.pwrite(self._fd, tail[done:], self._index.end + done)
            _datasync(self._fd)  # always: a finished file is durable (this syncs every chunk)
            if not self._sync_flushes:
                _fsync_dir(self.path)  # the new entry, synced at the start in real time
        except OSError as err:
            self._fail(err, "finishing the file")
        finally:
            self._file.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.finish()


# fdatasync: the data and the file size, without the timestamps; fsync where it is missing.
_datasync = getattr(os, "fdatasync", os.fsync)


def _fsync_dir(path: str) -> None:
    # The new file's directory entry must survive a power loss too. Best effort: some
    # filesystems refuse fsync on a directory, and the data fsyncs still hold.
    try:
        fd = os.open(os.path.dirname(os.path.abspath(path)), os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def read_messages(path: str, topics: Sequence[str] | None = None
                  ) -> Iterator[tuple[str, Message]]:
    """Read a recording sequentially, tolerating a missing summary and a torn tail.

    A run killed mid-write leaves no summary or footer and perhaps half a record; this yields
    every message of the complete chunks and stops quietly at the first incomplete record.

    Args:
        path: the MCAP file.
        topics: only these topics, or all if None.

    Yields:
        ``(topic, message)`` in file order.
    """
    with open(path, "rb") as f:
        it = NonSeekingReader(f).iter_messages(topics=topics, log_time_order=False)
        while True:
            try:
                _schema, channel, message = next(it)
            except StopIteration:
                return
            except (EndOfFile, struct.error):
                # A torn record: the stream ends inside its length-prefixed body (EndOfFile
                # from a short read, struct.error from a short fixed-size field).
                return
            yield channel.topic, message
