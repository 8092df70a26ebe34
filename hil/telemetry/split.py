"""A recording split into parts every ``split_every_s`` of sample time (issue 18 item 4).

A long run in one MCAP file grows without end, and so does its summary. With ``[telemetry]
split_every_s = S`` the sidecar's :class:`SplitRecorder` writes part 1 to the recording's path
and part k (k >= 2) beside it as ``<stem>.part<kkk>.mcap``: part k holds the samples with
``(k-1)·S <= t < k·S`` (a gap in t starts the next part at the sample after it, so there are no
empty parts). Each part is a complete recording of its own: its header, schemas, channels,
the ``hil`` metadata (plus ``split_part``, ``split_every_s``, ``split_run`` and ``split_first``),
the ``hil.rerun`` metadata and the ``rig.toml`` attachment, its summary; each is finished and
fsynced when the next one has taken over. :func:`recording_parts` finds the set from any part.

Decisions taken here:

* Part 1 keeps the path the run was asked to record to, so the start banner, ``--record`` and
  every tool that opens "the recording" open its first part; the names sort in order
  (``run.mcap`` < ``run.part002.mcap`` < ``run.part003.mcap``).
* A part's file is held open one drain longer than its samples: the stats and events of a drain
  come after its samples, and an object whose log time is before the next part's first sample
  time goes into the part it belongs to. Later ones go into the newest part.
* ``split_run`` (the first part's name and the wall time it was started, ns) ties the parts
  together: a file of the same name left by another run is not taken for a part. A part's
  name that is taken already stops the recording (recordings are never overwritten), as a
  full disk does, with a message naming the file.
* ``hil rerun`` takes the first part (or any part: it finds the first) and reads the commands
  and the end of the run from every part; the rerun's own recording is split the same way.
"""
from __future__ import annotations

import errno as _errno
import math
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from hil.telemetry.recorder import McapRecorder

#: ``hil`` metadata keys of a split recording's parts
SPLIT_KEYS = ("split_part", "split_every_s", "split_run", "split_first")


def part_path(first: str | Path, k: int) -> str:
    """The path of part ``k`` (1-based) of the recording whose first part is ``first``."""
    p = Path(first)
    return str(p) if k == 1 else str(p.with_name(f"{p.stem}.part{k:03d}{p.suffix or '.mcap'}"))


def split_meta(path: str | Path) -> dict[str, str] | None:
    """The ``hil`` metadata of a part of a split recording, or None (unsplit, unreadable, unfinished)."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as fh:
            for m in make_reader(fh).iter_metadata():
                if m.name == "hil":
                    return dict(m.metadata) if "split_run" in m.metadata else None
    except Exception:  # noqa: BLE001 - not a finished recording of this runtime: not a part
        return None
    return None


def recording_parts(path: str | Path) -> list[str]:
    """Every part of a split recording, in order, from any one of them (``[path]`` when unsplit).

    Args:
        path: a recording, or any part of a split one.

    Returns:
        The parts' paths, part 1 first; parts whose ``split_run`` differs are not taken.
    """
    meta = split_meta(path)
    if meta is None:
        return [str(path)]
    run = meta["split_run"]
    first = Path(path).with_name(meta["split_first"])
    head = split_meta(first)
    # the first part gone (or another run's): the set starts at the part given
    k = 1 if head is not None and head.get("split_run") == run else int(meta["split_part"])
    parts = [part_path(first, k)]
    while True:
        k += 1
        m = split_meta(part_path(first, k))
        if m is None or m.get("split_run") != run or m.get("split_part") != str(k):
            return parts
        parts.append(part_path(first, k))


def split_shortfall(path: str, expected_samples: int) -> str | None:
    """Why the finished recording at ``path`` (all its parts) lacks samples, or None.

    Args:
        path: the recording (its first part).
        expected_samples: samples the loop pushed and the ring did not drop.
    """
    from hil.run_guards import recording_shortfall

    parts = recording_parts(path)
    if len(parts) == 1:
        return recording_shortfall(path, expected_samples)
    from mcap.reader import make_reader

    from hil.wire.schema import TELEMETRY_TOPIC

    held = 0
    for p in parts:
        try:
            with open(p, "rb") as fh:
                summary = make_reader(fh).get_summary()
        except Exception as err:  # noqa: BLE001 - the reader's errors come in many types
            return f"its part {p} cannot be read back ({type(err).__name__}: {err})"
        if summary is None or summary.statistics is None:
            return f"its part {p} was not finished (no summary)"
        ids = [cid for cid, ch in summary.channels.items() if ch.topic == TELEMETRY_TOPIC]
        held += sum(summary.statistics.channel_message_counts.get(cid, 0) for cid in ids)
    if held < expected_samples:
        return f"its {len(parts)} parts hold {held} of the run's {expected_samples} samples"
    return None


class SplitRecorder:
    """:class:`McapRecorder`'s interface over consecutive part files.

    Args:
        path: the first part's path; created, never overwritten.
        split_every_s: sample time per part, s (> 0).
        rig: rig name.
        controller: controller name.
        fields: sample field names (``fields[0] == "t"``).
        metadata: extra ``hil`` metadata pairs, in every part.
        rerun: what decides the run, in every part.
        sync_flushes: as :class:`McapRecorder`'s.

    Raises:
        ValueError: a bad ``split_every_s`` or fields.
        FileExistsError: if path exists.
        OSError: if the first part cannot be started.
    """

    def __init__(self, path: str, *, split_every_s: float, rig: str, controller: str, fields: Sequence[str],
                 metadata: Mapping[str, str] = {}, rerun: Mapping[str, Any] = {},  # noqa: B006 - read only
                 sync_flushes: bool = True) -> None:
        if not (split_every_s > 0 and math.isfinite(split_every_s)):
            raise ValueError(f"split_every_s = {split_every_s!r}: expected a positive number of seconds")
        self.path = path
        self.every_s = float(split_every_s)
        self._kw: dict[str, Any] = dict(rig=rig, controller=controller, fields=fields, rerun=rerun,
                                        sync_flushes=sync_flushes)
        self._meta = {**metadata, "split_every_s": repr(self.every_s), "split_first": os.path.basename(path),
                      "split_run": f"{os.path.basename(path)}@{time.time_ns()}"}
        self.paths: list[str] = []
        self._failure: str | None = None
        self.failure_errno: int | None = None
        self._done_samples = 0
        self._current = self._open()
        self._previous: McapRecorder | None = None
        self._boundary_ns = 0
        self._end_t = self.every_s
        self.fields = self._current.fields

    def _open(self) -> McapRecorder:
        k = len(self.paths) + 1
        p = part_path(self.path, k)
        rec = McapRecorder(p, metadata={**self._meta, "split_part": str(k)}, **self._kw)
        self.paths.append(p)
        return rec

    @property
    def failure(self) -> str | None:
        """None while recording; else what stopped it (a part's failure, or a part not started)."""
        for rec in (self._previous, self._current):
            if rec is not None and rec.failure is not None:
                self.failure_errno = rec.failure_errno
                return rec.failure
        return self._failure

    @property
    def samples_written(self) -> int:
        """Samples handed to the parts."""
        return self._done_samples + self._current.samples_written + (
            self._previous.samples_written if self._previous is not None else 0)

    def _retire_previous(self) -> None:
        if self._previous is not None:
            self._previous.finish()
            if self._previous.failure is None:
                self._done_samples += self._previous.samples_written
                self._previous = None

    def _roll(self, t_s: float, t0_ns: int) -> bool:
        """Start the next part at sample time t_s; False (and ``failure`` set) if it cannot."""
        self._retire_previous()
        if self.failure is not None:
            return False
        self._end_t = (math.floor(t_s / self.every_s) + 1) * self.every_s
        try:
            nxt = self._open()
        except OSError as err:
            self._failure = (f"recording {self.path} stopped: part {len(self.paths) + 1} could not be started "
                             f"({err.strerror or err}); the parts {', '.join(self.paths)} keep the run so far")
            self.failure_errno = err.errno or _errno.EIO
            self._current.finish()
            return False
        self._previous, self._current = self._current, nxt
        self._boundary_ns = t0_ns + round(t_s * 1e9)
        return True

    def write_samples(self, rows: Sequence[Sequence[float]], t0_ns: int,
                      texts: Sequence[Sequence[str]] | None = None) -> None:
        """Append samples, each to its part (see :meth:`McapRecorder.write_samples`)."""
        if self.failure is not None:
            return
        self._retire_previous()
        i, n = 0, len(rows)
        while i < n:
            j = i
            while j < n and rows[j][0] < self._end_t:
                j += 1
            if j > i:
                self._current.write_samples(rows[i:j], t0_ns, None if texts is None else texts[i:j])
            if j == n:
                return
            if not self._current.samples_written:
                # nothing in this part yet (a run starting past its end): move its end instead
                self._end_t = (math.floor(rows[j][0] / self.every_s) + 1) * self.every_s
            elif not self._roll(rows[j][0], t0_ns):
                return
            i = j

    def _target(self, log_time_ns: int) -> McapRecorder:
        prev = self._previous
        return prev if prev is not None and log_time_ns < self._boundary_ns else self._current

    def write_stats(self, d: Mapping[str, Any], log_time_ns: int) -> None:
        """Append one stats object to the part its log time belongs to."""
        if self.failure is None:
            self._target(log_time_ns).write_stats(d, log_time_ns)

    def write_event(self, d: Mapping[str, Any], log_time_ns: int) -> None:
        """Append one event object to the part its log time belongs to."""
        if self.failure is None:
            self._target(log_time_ns).write_event(d, log_time_ns)

    def finish(self) -> None:
        """Finish every open part (idempotent)."""
        try:
            if self._previous is not None:
                self._previous.finish()
        finally:
            self._current.finish()


__all__ = ["SPLIT_KEYS", "SplitRecorder", "part_path", "recording_parts", "split_meta", "split_shortfall"]
