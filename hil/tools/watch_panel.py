"""The model of ``hil watch``'s view: what it shows, fed with decoded zenoh messages.

:class:`Panel` keeps the latest state and stats, the recent events and the force history; it
merges a late joiner's ``info`` answer (the rig's recent events) with the events received
live. The decisions are :mod:`hil.tools.watch`'s, which draws it.
"""
from __future__ import annotations

import json
import math
import time
from collections import deque
from collections.abc import Mapping
from typing import Any

from hil.runtime.modes import MODE_NAMES

STALE_S = 2.0
"""Wall time without a state message after which the view says it is waiting for the rig."""
EVENTS_SHOWN = 5
"""Most recent events kept on the panel."""
HISTORY_MAX = 4096
"""Most (t, f, fd) states kept for the sparkline (10 s at 30 Hz is 300; lockstep is faster)."""
SEEN_EVENTS_MAX = 1000
"""Most recently received events remembered to merge the history without repeats."""


def _finite(v: Any) -> float | None:
    if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
        return float(v)
    return None


def _num(v: Any, fmt: str) -> str:
    x = _finite(v)
    if x is None:
        return "—"
    return format(int(x) if fmt == "d" else x, fmt)


def _mm(v: Any) -> str:
    """A position in m, shown in mm."""
    x = _finite(v)
    return "—" if x is None else f"{x * 1e3:.4f}"


def _canon(d: Mapping[str, Any]) -> str:
    return json.dumps(d, sort_keys=True, separators=(",", ":"), default=str)


def mode_name(mode: Any) -> str:
    """A mode for display.

    Args:
        mode: a mode name, a mode index (as in a sample's ``mode`` field), or anything else.

    Returns:
        The name; "—" for None, NaN or an index out of range.
    """
    if isinstance(mode, str):
        return mode
    x = _finite(mode)
    if x is None or x != int(x) or not 0 <= int(x) < len(MODE_NAMES):
        return "—"
    return MODE_NAMES[int(x)]


class Panel:
    """What the view shows (the model), fed with decoded messages.

    Args:
        rig: rig name, for the title.
        stale_s: wall time without state after which the rig counts as gone, s.
    """

    def __init__(self, rig: str, stale_s: float = STALE_S) -> None:
        self.rig = rig
        self.stale_s = stale_s
        self.state: Mapping[str, Any] | None = None
        self.stats: Mapping[str, Any] | None = None
        self.events: deque[Mapping[str, Any]] = deque(maxlen=EVENTS_SHOWN)
        self.unprinted_events: list[Mapping[str, Any]] = []
        self.history: deque[tuple[float, float | None, float | None]] = deque(
            maxlen=HISTORY_MAX)
        self.received = 0
        self.last_state_at: float | None = None
        """Monotonic wall time of the last state, s; None before the first."""
        self.runs = 0
        """States that started a new run or followed a silence (1 after the first state)."""
        self.info: Mapping[str, Any] | None = None
        """The rig's last ``info`` answer, None before one."""
        self._seen: deque[str] = deque(maxlen=SEEN_EVENTS_MAX)

    def on_state(self, d: Mapping[str, Any], now: float | None = None) -> None:
        """Take a ``hil/<rig>/state`` object.

        Args:
            d: the decoded payload.
            now: monotonic wall time it arrived, s (None: read the clock).
        """
        now = time.monotonic() if now is None else now
        t = _finite(d.get("t"))
        last_t = self.history[-1][0] if self.history else None
        if (self.last_state_at is None or not self.live(now)
                or (t is not None and last_t is not None and t < last_t)):
            self.history.clear()
            self.runs += 1
        if t is not None:
            self.history.append((t, _finite(d.get("f")), _finite(d.get("fd"))))
        self.state = d
        self.last_state_at = now
        self.received += 1

    def on_stats(self, d: Mapping[str, Any], now: float | None = None) -> None:
        """Take a ``hil/<rig>/stats`` object.

        Args:
            d: the decoded payload.
            now: monotonic wall time it arrived, s (unused; for symmetry).
        """
        self.stats = d
        self.received += 1

    def on_event(self, d: Mapping[str, Any], now: float | None = None) -> None:
        """Take a ``hil/<rig>/event`` object.

        Args:
            d: the decoded payload.
            now: monotonic wall time it arrived, s (unused; for symmetry).
        """
        self.events.append(d)
        self.unprinted_events.append(d)
        self._seen.append(_canon(d))
        self.received += 1

    def on_info(self, d: Mapping[str, Any], now: float | None = None) -> None:
        """Take a ``hil/<rig>/info`` answer: its state (if none arrived live yet) and its events.

        Events the view has not received live are put before the live ones, oldest first.

        Args:
            d: the decoded answer.
            now: monotonic wall time it arrived, s (None: read the clock).
        """
        self.info = d
        self.received += 1
        state = d.get("state")
        if self.state is None and isinstance(state, Mapping):
            self.on_state(state, now)
        events = d.get("events")
        if not isinstance(events, list):
            return
        seen = set(self._seen)
        missed = [e for e in events if isinstance(e, Mapping) and _canon(e) not in seen]
        if not missed:
            return
        for e in missed:
            self._seen.appendleft(_canon(e))
        self.events = deque([*missed, *self.events], maxlen=EVENTS_SHOWN)
        self.unprinted_events[:0] = missed

    def live(self, now: float) -> bool:
        """Whether state arrived within ``stale_s`` of ``now``.

        Args:
            now: monotonic wall time, s.

        Returns:
            True if the rig counts as running.
        """
        return self.last_state_at is not None and now - self.last_state_at <= self.stale_s

    def state_line(self) -> str:
        """One line: controller, mode, contact, t, f, fd, x, x_cmd."""
        s = self.state or {}
        contact = s.get("contact")
        return (f"hil/{self.rig}  controller {s.get('controller', '—')}  mode "
                f"{mode_name(s.get('mode'))}  contact "
                f"{'—' if contact is None else ('yes' if contact else 'no')}  "
                f"t {_num(s.get('t'), '.3f')} s  f {_num(s.get('f'), '.3f')} N  "
                f"fd {_num(s.get('fd'), '.3f')} N  x {_mm(s.get('x'))} mm  "
                f"x_cmd {_mm(s.get('x_cmd'))} mm")

    def stats_line(self) -> str:
        """One line: loop ticks, misses and lateness percentiles."""
        st = self.stats or {}
        lat = st.get("lateness_us")
        lat = lat if isinstance(lat, Mapping) else {}
        return (f"loop  ticks {_num(st.get('ticks'), 'd')}  misses "
                f"{_num(st.get('misses'), 'd')}  lateness p50 {_num(lat.get('p50'), '.0f')}  "
                f"p99 {_num(lat.get('p99'), '.0f')}  p99.9 {_num(lat.get('p999'), '.0f')}  "
                f"max {_num(lat.get('max'), '.0f')} µs")

    @staticmethod
    def event_line(d: Mapping[str, Any]) -> str:
        """One line for an event: its time, its kind, then the rest of its fields."""
        rest = {k: v for k, v in d.items() if k not in ("t", "kind")}
        return (f"event t {_num(d.get('t'), '.3f')} s  {d.get('kind', '?')}  "
                f"{json.dumps(rest, separators=(',', ':'))}")

    def lines(self) -> list[str]:
        """The plain panel, always ``3 + EVENTS_SHOWN`` lines."""
        events = [self.event_line(e) for e in self.events]
        events += [""] * (EVENTS_SHOWN - len(events))
        return [self.state_line(), self.stats_line(), "last events:", *events]


__all__ = ["EVENTS_SHOWN", "HISTORY_MAX", "Panel", "STALE_S", "mode_name"]
