"""Clocks for the control loop: real time (absolute deadlines, sleep then spin) and virtual (lockstep).

A deadline is *missed* when its tick could not start before the next deadline had passed
(lateness >= one period): that slot is lost. The loop then skips ahead to the next future deadline
instead of running a burst of catch-up ticks (a burst would send the axis a train of stale
commands). Every skipped deadline counts as a miss. Lateness and execution time of every tick go
into fixed histograms (no allocation per tick); percentiles are computed on demand.

Decisions taken here:

* The histogram's bins are an ``array('q')``, not a numpy array: a tick adds to two histograms, and
  ``numpy_array[i] += 1`` goes through numpy's scalar machinery (~0.3 µs each, measured in issue 18's
  prototype) where an ``array`` item is a plain C long. The percentiles still use numpy, on a
  zero-copy view of the same buffer, so the figures are those of the numpy histogram bin for bin.
"""
from __future__ import annotations

import time
from array import array
from typing import Protocol

import numpy as np

#: sleep until this fraction of the period before the deadline, then spin. a probe on this project's VMs saw a
#: plain sleep overshoot by ~100 µs (30 µs with 1 ns timer slack), which 200 µs of spin absorbs;
#: on the CI machines (2-vCPU VMs) a 0.5 ms sleep overshoots by 270 µs at p50, 1.4 ms at p99 and
#: 2 ms at worst, so 200 µs of spin left 0.4 % of 500 Hz deadlines missed even with SCHED_FIFO.
#: Spinning half the period costs half the control core and keeps the VM's misses near zero; a
#: lab PC with a good timer can lower it (``[rig] spin_fraction``).
DEFAULT_SPIN_FRACTION = 0.5
#: histogram resolution and range: 1 µs bins up to 20 ms; later values land in the last bin
#: (the exact maximum is kept separately)
HIST_BIN_US = 1.0
HIST_BINS = 20_000


class TickHistogram:
    """Fixed-bin histogram of per-tick durations in µs, with exact max and count."""

    def __init__(self) -> None:
        self.counts = array("q", bytes(8 * HIST_BINS))  # int64 bins, zeroed
        self.n = 0
        self.max_us = 0.0

    def add(self, value_us: float) -> None:
        """Count one value, µs (below 0 in the first bin, past the range in the last)."""
        i = int(value_us / HIST_BIN_US)
        if i >= HIST_BINS:
            i = HIST_BINS - 1
        elif i < 0:
            i = 0
        self.counts[i] += 1
        self.n += 1
        if value_us > self.max_us:
            self.max_us = value_us

    def percentile_us(self, q: float) -> float:
        """Upper edge of the bin holding the q-quantile (0 < q <= 1); 0 when empty."""
        return self._percentiles((q,))[0]

    def _percentiles(self, qs: tuple[float, ...]) -> list[float]:
        if self.n == 0:
            return [0.0] * len(qs)
        # one cumulative sum, over the bins in use only: this runs inside a tick once a second,
        # and a cumsum over all 20 000 bins per quantile cost ~0.3 ms there
        top = min(int(self.max_us / HIST_BIN_US), HIST_BINS - 1) + 1
        c = np.cumsum(np.frombuffer(self.counts, dtype=np.int64, count=top))
        out = []
        for q in qs:
            i = int(np.searchsorted(c, q * self.n, side="left"))
            out.append(min((i + 1) * HIST_BIN_US, self.max_us) if i < HIST_BINS - 1 else self.max_us)
        return out

    def summary(self) -> dict[str, float]:
        p50, p99, p999 = self._percentiles((0.5, 0.99, 0.999))
        return {"p50": p50, "p99": p99, "p999": p999, "max": self.max_us}


class Clock(Protocol):
    """What the control loop needs of a clock."""

    period_s: float
    ticks: int
    misses: int
    lateness: TickHistogram
    execution: TickHistogram
    last_gap_s: float
    last_lost: int

    def start(self) -> None: ...
    def wait(self) -> float: ...
    def now_s(self) -> float: ...
    def tick_done(self) -> None: ...


class RealtimeClock:
    """Absolute deadlines on ``perf_counter_ns``; sleep to shortly before each, then spin.

    ``wait()`` returns the lateness of the tick about to run, in seconds.
    """

    def __init__(self, period_s: float, spin_fraction: float = DEFAULT_SPIN_FRACTION) -> None:
        self.period_s = period_s
        self._period_ns = int(round(period_s * 1e9))
        self._spin_ns = int(spin_fraction * period_s * 1e9)
        self.ticks = 0
        self.misses = 0
        self.lateness = TickHistogram()
        self.execution = TickHistogram()
        self._t0_ns = 0
        self._deadline_ns = 0
        self._tick_start_ns = 0
        self._current_ns = 0
        #: wall time between the start of the previous tick (or of the clock) and this one, s
        self.last_gap_s = period_s
        #: deadlines this tick's wait skipped
        self.last_lost = 0

    def start(self) -> None:
        self._t0_ns = time.perf_counter_ns()
        self._deadline_ns = self._t0_ns + self._period_ns
        self._current_ns = self._t0_ns
        self._tick_start_ns = self._t0_ns

    def wait(self) -> float:
        pc = time.perf_counter_ns
        deadline = self._deadline_ns
        now = pc()
        remaining = deadline - now - self._spin_ns
        if remaining > 0:
            time.sleep(remaining * 1e-9)
        while pc() < deadline:
            pass
        now = pc()
        late_ns = now - deadline
        lost = 0
        if late_ns >= self._period_ns:
            lost = late_ns // self._period_ns
            self.misses += lost
            # run this tick now, on the latest passed deadline; the lost slots are skipped
            deadline += lost * self._period_ns
            late_ns = now - deadline
        self.lateness.add(late_ns * 1e-3)
        self.last_gap_s = (now - self._tick_start_ns) * 1e-9
        self.last_lost = lost
        self._tick_start_ns = now
        self._deadline_ns = deadline + self._period_ns
        self._current_ns = deadline
        self.ticks += 1
        return late_ns * 1e-9

    def now_s(self) -> float:
        """Scheduled time of the current tick since start, s (deadline time, not wake-up time)."""
        return (self._current_ns - self._t0_ns) * 1e-9

    def tick_done(self) -> None:
        self.execution.add((time.perf_counter_ns() - self._tick_start_ns) * 1e-3)


class VirtualClock:
    """Lockstep time: each ``wait()`` advances exactly one period and never sleeps."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.ticks = 0
        self.misses = 0
        self.lateness = TickHistogram()
        self.execution = TickHistogram()
        self._start_ns = 0
        # virtual time never stalls
        self.last_gap_s = period_s
        self.last_lost = 0

    def start(self) -> None:
        self.ticks = 0

    def wait(self) -> float:
        self.ticks += 1
        self._start_ns = time.perf_counter_ns()
        return 0.0

    def now_s(self) -> float:
        return self.ticks * self.period_s

    def tick_done(self) -> None:
        # execution time is real CPU time even in lockstep: it tells how far from real time we are
        self.execution.add((time.perf_counter_ns() - self._start_ns) * 1e-3)
