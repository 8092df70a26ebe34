"""Whether a rerun matched its original: the ``/telemetry`` messages, byte for byte, in order.

``hil rerun`` promises the same ``/telemetry`` bytes from the same recording; this module checks
the promise after the rerun and names the first sample where it broke.

Decisions taken here:

* Only ``/telemetry`` is compared: ``/stats`` carries wall-clock timing figures and ``/event``
  the run's wall-clock start (``t0_epoch_ns``), which differ between any two runs; the samples
  are what a lockstep run fixes. Message log times are left out for the same reason (they are
  ``t0 + t``, with the run's own ``t0``).
* A split recording is compared part after part, as one stream (``recording_parts``), so a
  rerun whose parts were cut elsewhere still matches when the samples do.
* The first differing sample is named by its ``tick`` field (and its ``t``), decoded from the
  original's message, else the rerun's; a stream that is a prefix of the other is named at
  the first sample the shorter one lacks.
* A message whose bytes differ but whose decoded JSON is equal value for value (``12.0`` against
  ``12``) counts as matched "by value", and the sentence says how many were: releases before
  tick, mode, contact and valid became JSON integers wrote them as floats, and a rerun of such a
  recording by a newer release cannot repeat those bytes, only those numbers. Any other
  difference (a value, a key, the count) is a mismatch.
"""
from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from itertools import zip_longest
from pathlib import Path


@dataclass(frozen=True)
class Comparison:
    """The outcome of comparing two recordings' ``/telemetry`` messages.

    Attributes:
        matched: every message equal, and as many in each.
        original: messages in the original.
        rerun: messages in the rerun.
        index: 0-based index of the first differing message, None when matched.
        tick: that sample's ``tick`` field, None when matched or not readable.
        t_s: that sample's loop time, s, None when matched or not readable.
    """

    matched: bool
    original: int
    rerun: int
    index: int | None = None
    tick: int | None = None
    t_s: float | None = None
    by_value: int = 0

    def text(self) -> str:
        """One sentence: ``matched: 1234 /telemetry messages byte for byte`` or where it differed."""
        if self.matched and self.by_value:
            return (f"matched the original: {self.original} /telemetry messages, equal value for value; "
                    f"{self.by_value} of them are encoded differently (integers the original wrote as "
                    f"floats: it was recorded by an older release)")
        if self.matched:
            return f"matched the original: {self.original} /telemetry messages, byte for byte"
        where = f"tick {self.tick}" if self.tick is not None else f"sample {self.index}"
        at = f", t = {self.t_s:g} s" if self.t_s is not None else ""
        return (f"did NOT match the original: the /telemetry messages differ from {where} on ({self.index} "
                f"equal before it{at}; {self.original} messages in the original, {self.rerun} in the rerun)")


def telemetry_messages(path: str | Path) -> Iterator[bytes]:
    """The ``/telemetry`` message payloads of a recording (every part of a split one), in order."""
    from mcap.reader import make_reader

    from hil.telemetry.split import recording_parts
    from hil.wire.schema import TELEMETRY_TOPIC

    for part in recording_parts(path):
        with open(part, "rb") as fh:
            for _schema, _channel, message in make_reader(fh).iter_messages(topics=[TELEMETRY_TOPIC]):
                yield bytes(message.data)


def _where(payload: bytes | None) -> tuple[int | None, float | None]:
    if payload is None:
        return None, None
    try:
        d = json.loads(payload)
    except ValueError:
        return None, None
    if not isinstance(d, dict):
        return None, None
    tick, t = d.get("tick"), d.get("t")
    tick_i = int(tick) if isinstance(tick, (int, float)) and not isinstance(tick, bool) and tick == tick else None
    t_s = float(t) if isinstance(t, (int, float)) and not isinstance(t, bool) else None
    return tick_i, t_s


def _equal_values(a: bytes, b: bytes) -> bool:
    """Whether two samples decode to equal JSON (``1.0 == 1``; NaN is written as null, so no NaN)."""
    try:
        return bool(json.loads(a) == json.loads(b))
    except ValueError:
        return False


def compare_telemetry(original: str | Path, rerun: str | Path) -> Comparison:
    """Compare two recordings' ``/telemetry`` messages byte for byte (else value for value).

    Args:
        original: the recording that was rerun.
        rerun: the rerun's recording.

    Returns:
        The comparison (counts of both, and the first difference).

    Raises:
        OSError: a file cannot be read.
        ValueError: a file is not an MCAP recording (the mcap reader's errors).
    """
    n_a = n_b = by_value = 0
    first: int | None = None
    payload: bytes | None = None
    for i, (a, b) in enumerate(zip_longest(telemetry_messages(original), telemetry_messages(rerun))):
        n_a += a is not None
        n_b += b is not None
        if first is None and a != b:
            if a is not None and b is not None and _equal_values(a, b):
                by_value += 1
            else:
                first, payload = i, a if a is not None else b
    if first is None:
        return Comparison(True, n_a, n_b, by_value=by_value)
    tick, t_s = _where(payload)
    return Comparison(False, n_a, n_b, first, tick, t_s)
