"""What live viewers get beside the recording: a decimated sample stream and the recent events.

The recording keeps every sample at the loop's rate; zenoh's ``hil/<rig>/telemetry`` and the
Foxglove view get the samples at most ``[telemetry] live_rate_hz`` per second of sample time
(:class:`Decimator`). A viewer that joins late asks ``hil/<rig>/info``, whose answer carries the
last ``[telemetry] event_history`` events (:class:`EventHistory`) beside the latest state.

Decisions taken here:

* The default live rate is :data:`DEFAULT_LIVE_RATE_HZ` = 1000 per second of sample time: every
  rig at or below 1 kHz (all but seed 003) publishes every sample, as before; the 10 kHz rig
  publishes every tenth. 10 000 JSON rows a second (about 2 MB/s of zenoh traffic, and most of
  the sidecar's CPU formatting them) buy a viewer nothing: a plot or Foxglove panel a few
  hundred pixels wide cannot show 10 kHz, and the file keeps every sample for analysis.
* Decimation picks samples on a grid of sample time (as the state snapshots do), so a lockstep
  drain of several seconds and real time pick the same samples, and a jump in t (a missed
  deadline) restarts the grid at the sample after it rather than bursting to catch up. A sample
  within half a microsecond before its grid point counts as on it, so that at exactly the
  loop's rate float rounding of ``t`` never skips a sample.
* The history keeps :data:`DEFAULT_EVENT_HISTORY` = 100 events: a run's events are a handful a
  second (faults, contact, modes, commands, a refusal summary at most once a second), so 100
  covers the start of a typical run (the loop's ``info`` event, the bring-up, the first
  contact) and the recent minute; the answer stays around 20 kB. Older events are in the file.
* The history is in the *public* ``info`` answer: the same events go to anyone subscribed to
  ``hil/<rig>/event``, so they reveal nothing new, and a viewer without the token needs them.
"""
from __future__ import annotations

import threading
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any

DEFAULT_LIVE_RATE_HZ = 1000.0
"""Samples per second of sample time published live when the rig sets no ``live_rate_hz``."""
DEFAULT_EVENT_HISTORY = 100
"""Events kept for late joiners when the rig sets no ``event_history``."""
_GRID_SLACK_S = 0.5e-6


class Decimator:
    """Picks the samples published live: at most one per ``1 / rate_hz`` of sample time.

    Args:
        rate_hz: samples per second of sample time, > 0; None keeps every sample.

    Raises:
        ValueError: if rate_hz is not a positive finite number.
    """

    def __init__(self, rate_hz: float | None) -> None:
        if rate_hz is not None and not (rate_hz > 0 and rate_hz < float("inf")):
            raise ValueError(f"live rate {rate_hz!r} Hz: expected a positive number of samples per second")
        self.period_s = None if rate_hz is None else 1.0 / rate_hz
        self._next_t: float | None = None

    def pick(self, rows: Sequence[Sequence[float]]) -> list[int]:
        """Indexes of the rows (``row[0]`` = t in s, oldest first) to publish, in order.

        Args:
            rows: consecutive samples.

        Returns:
            The chosen indexes (all of them when the period is None or shorter than the rows' step).
        """
        period = self.period_s
        if period is None:
            return list(range(len(rows)))
        chosen = []
        nxt = self._next_t
        for i, row in enumerate(rows):
            t = row[0]
            if nxt is not None and t < nxt - _GRID_SLACK_S:
                continue
            chosen.append(i)
            # on the grid, unless the run jumped past its next point: then restart from here
            nxt = nxt + period if nxt is not None and t < nxt + period - _GRID_SLACK_S else t + period
        self._next_t = nxt
        return chosen


class EventHistory:
    """The last ``size`` events, kept for ``info`` answers (appended by the draining thread,
    read by the command server's worker thread).

    Args:
        size: how many events are kept, >= 0 (0 keeps none).

    Raises:
        ValueError: if size is negative.
    """

    def __init__(self, size: int) -> None:
        if size < 0:
            raise ValueError(f"event history of {size} events: expected 0 or more")
        self._events: deque[Mapping[str, Any]] = deque(maxlen=size)
        self._lock = threading.Lock()
        self.seen = 0
        """Events offered so far (kept or pushed out)."""

    def add(self, event: Mapping[str, Any]) -> None:
        """Keep one event (the oldest one goes once ``size`` are kept)."""
        with self._lock:
            self._events.append(event)
            self.seen += 1

    def snapshot(self) -> list[Mapping[str, Any]]:
        """The kept events, oldest first."""
        with self._lock:
            return list(self._events)


__all__ = ["DEFAULT_EVENT_HISTORY", "DEFAULT_LIVE_RATE_HZ", "Decimator", "EventHistory"]
