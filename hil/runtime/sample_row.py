"""What the loop publishes: one sample row per tick, in the sample schema's order, and its messages.

The row's fields are ``hil.wire.schema.sample_fields`` of the run: the schema declares them once,
and :class:`SampleRow` fills them in that order (``BASE_FIELDS``, ``f_cmd`` on a torque axis, the
motion axes' pairs, the controller's signals). Events and stats are
JSON messages in the message ring: rare, so ``json`` costs nothing that matters off the steady
path; a message that does not fit is counted, never raised into the tick.
"""
from __future__ import annotations

import json
from collections.abc import Sequence

from hil.runtime.axes import MotionAxis
from hil.runtime.clock import Clock
from hil.wire.ring import MSG_EVENT, MSG_STATS, MessageRing, SampleRing
from hil.wire.schema import sample_fields


class SampleRow:
    """Pushes the tick's sample into the sample ring.

    Args:
        samples: the sample ring.
        force_command_kind: what the force axis takes (``"force"``: ``f_cmd`` is recorded).
        motion: the motion axes, in the rig's order.
        signal_names: the run's controller's signal names.

    Attributes:
        fields: the run's sample fields (``hil.wire.schema.sample_fields``), the row's order.
    """

    def __init__(self, samples: SampleRing, force_command_kind: str, motion: Sequence[MotionAxis],
                 signal_names: Sequence[str]) -> None:
        self.fields = sample_fields(force_command_kind, [m.name for m in motion], signal_names)
        self.samples = samples
        self._torque = force_command_kind == "force"
        self._motion = tuple(motion)
        self._push = samples.push  # bound once: this runs every tick

    def push(self, base: list[float], f_cmd_N: float, signals: Sequence[float]) -> None:
        """Push one row.

        Args:
            base: the values of ``BASE_FIELDS``, in order (extended in place).
            f_cmd_N: the actuator force last sent (recorded on a torque axis only), N.
            signals: the controller's signal values (or NaNs), in ``signal_names`` order.
        """
        if self._torque:
            base.append(f_cmd_N)
        for m in self._motion:
            base.extend((m.x_m, m.cmd_m))
        if signals:
            base.extend(signals)
        self._push(base)


class Messages:
    """Events and stats into the message ring.

    Attributes:
        dropped: messages that did not fit (the ring was full or a message larger than a slot).
    """

    def __init__(self, ring: MessageRing) -> None:
        self.ring = ring
        self.dropped = 0

    def event(self, t: float, kind: str, **data: object) -> None:
        """One event ``{"t": t, "kind": kind, **data}``."""
        # rare (a handful per run): JSON here costs ~15 µs, acceptable off the steady path
        msg = {"t": t, "kind": kind, **data}
        try:
            if not self.ring.push(MSG_EVENT, json.dumps(msg, default=str).encode()):
                self.dropped += 1
        except ValueError:  # larger than a message slot: counted, never raised into the tick
            self.dropped += 1

    def stats(self, t: float, clock: Clock, ring_dropped: int, clamped_ticks: int, mode: str) -> None:
        """One stats object: the clock's counts and histograms, the ring's drops, the supervisor's clamps, the mode."""
        msg = {
            "t": t,
            "ticks": clock.ticks,
            "misses": clock.misses,
            "period_s": clock.period_s,
            "lateness_us": clock.lateness.summary(),
            "exec_us": clock.execution.summary(),
            "ring_dropped": ring_dropped,
            "clamped_ticks": clamped_ticks,
            "mode": mode,
        }
        self.ring.push(MSG_STATS, json.dumps(msg).encode())


class StatsWindow:
    """When stats are due (once per ``period_s`` of loop time) and the deadlines missed since the last.

    Args:
        period_s: loop time between two stats, s.
    """

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        #: loop time at or after which the next stats are due, s (read by the loop before calling
        #: ``due``: a compare instead of a call on the ticks between two stats); read only
        self.next_s = period_s
        self._window = (0, 0)  # (misses, deadlines) at the start of this stats period

    def due(self, t: float) -> bool:
        """True once per period: at the first tick at or after its end."""
        if t < self.next_s:
            return False
        self.next_s += self.period_s
        return True

    def missed(self, clock: Clock) -> tuple[int, int]:
        """(deadlines missed, deadlines) since the last call."""
        c = clock
        missed, slots = c.misses - self._window[0], (c.ticks + c.misses) - self._window[1]
        self._window = (c.misses, c.ticks + c.misses)
        return missed, slots
