"""A clock paced by a device: the control loop waits on the hardware's own sample clock.

This is ros2_control's "hardware paces the loop" idea: instead of sleeping to deadlines of its own
(``hil.runtime.clock.RealtimeClock``), the loop blocks in a call the device answers once per sample, e.g.
DAQmx's wait for the next sample clock in hardware-timed single point
(``drivers.daqmx.device.DaqmxDevice.sample_clock_waiter``). The period is then the DAQ's, set by
its crystal, and the device itself says when the loop fell behind.

``DeviceClock(period_s, wait_for_sample)`` implements ``hil.runtime.clock.Clock``. ``wait_for_sample()``
blocks until the next sample and returns True when the loop was late (one or more samples passed
since the previous call).

Decisions taken here:

* A late return is a missed deadline. How many slots were lost the device does not say (DAQmx:
  "one or more"); the clock counts the grid slots (below) that passed unseen, at least one, as
  ``RealtimeClock`` counts every skipped deadline. A return that is not late loses nothing,
  whatever the wall clock says (the device knows best): a sample that came a period or more
  after its grid slot moves the grid instead. Not the gap since the previous wake: a device that
  delivers in bursts (the twin, when its world process was held up) makes gaps short while many
  samples pass; counted by the gap, a measured run fell behind the device's count and showed
  lateness p50 of 3 ms where the grid count shows 2 µs.
* ``now_s()`` is sample-clock time: samples elapsed since ``start`` times the period, lost slots
  included (a late tick runs at the time of the sample it got, as ``RealtimeClock.now_s`` is its
  deadline's time), so the loop's time stays the DAQ's.
* Lateness, for the histogram, is the wake-up time against a ``perf_counter`` grid of the period
  anchored at the first wake. perf_counter and the DAQ's crystal drift apart (tens of ppm: µs per
  second), so the grid is refitted: moved back at once to any wake that comes before it, and
  moved forward every ``REFIT_TICKS`` ticks by the window's smallest lateness. A device clock
  slower than perf_counter's idea of the period thus adds at most two windows' drift to the
  lateness (20 µs at 100 ppm and 10 kHz). Learning the period as well was tried and dropped:
  against the twin's bursty, sleep-paced clock the drift estimate from window minima was noise
  that the lateness then showed. Lateness thus shows the loop's
  wake-up jitter and delays; a wake-up latency that is the same on every tick is not observable
  from software and does not show.
* An exception from ``wait_for_sample`` (a device timeout, a device gone) is raised once, for the
  loop to enter its safe stop (issue 17, Medium 15: it escaped the loop, and ``hil run`` exited
  without the retract); from then on the clock paces the loop on its perf_counter grid itself
  (sleeping to each slot), so the retract gets its ticks at the same period. ``failure`` keeps
  the exception.
* What the tick does not need before its work is done after it (issue 18: at 10 kHz the wait's
  bookkeeping after the wake-up was 1-2 µs that delayed the DAQ's read): ``wait`` computes only
  what the tick uses (its time, lateness, lost slots, the gap) and keeps the lateness pending;
  ``tick_done`` (after the execution time is taken) adds it to the histogram and refits the grid.
  The refit takes effect from the next wait, as before, so the figures are the same; a caller
  that never calls ``tick_done`` has the pending lateness accounted at its next ``wait`` (before
  it blocks) or when it reads ``lateness``.
* The wait sleeps first, as ``RealtimeClock`` does, to ``spin_fraction`` of the period before the
  sample the grid expects, and only then calls the device (issue 18). A device wait that spins
  until its sample (the twin's, and DAQmx's poll wait mode) kept the 10 kHz loop at 96-98 % of its
  core, and Linux stops a SCHED_FIFO thread over its budget (``sched_rt_runtime_us``, 95 %) for
  ~50 ms a second: 500 lost samples each time. Measured on the 2-vCPU VM, a FIFO thread pinned to
  one core: spinning 100 % showed 3-6 gaps of 45-54 ms in 3 s; the same thread sleeping 15 µs of
  each 100 µs period showed none over 0.5 ms, with the sleep's overshoot 8 µs at p50, 24-29 µs at
  p99 (1 ns timer slack). The sleep is to the grid, never past it: a grid that runs ahead of the
  device (its crystal slower than perf_counter's idea of the period) is pulled back by the refit,
  and a late wake is caught by the device's own count as before. ``spin_fraction = None`` (the
  default of the class, for callers that pace nothing else) leaves the wait to the device alone.
"""
from __future__ import annotations

import time
from collections.abc import Callable

from hil.runtime.clock import TickHistogram

#: ticks per refit of the lateness grid (0.1 s at 10 kHz)
REFIT_TICKS = 1000


class DeviceClock:
    """The loop's clock paced by ``wait_for_sample`` (True: late), one tick per sample.

    Attributes:
        period_s: the device's sample period, s.
        ticks: ticks run.
        misses: sample slots lost (estimated from the gap when the device reports late).
        device_late: of those, the slots lost while the loop was waiting in time (the device's lateness).
        lateness: wake-up lateness against the refitted grid, µs (a property: the pending tick's is added first).
        execution: wake-up to ``tick_done``, µs.
        last_gap_s: wall time between this tick's wake and the previous one (or ``start``), s.
        last_lost: slots this tick's wait lost.
    """

    def __init__(self, period_s: float, wait_for_sample: Callable[[], bool], *,
                 clock_ns: Callable[[], int] = time.perf_counter_ns, spin_fraction: float | None = None) -> None:
        """Args:
            period_s: The device's sample period, s (> 0).
            wait_for_sample: Blocks until the next sample; True when the loop was late.
            clock_ns: The wall clock, ns (``time.perf_counter_ns``; tests give their own).
            spin_fraction: Sleep to this fraction of the period before the expected sample, then
                call the device's wait (``[rig] spin_fraction``); None: the device's wait alone.

        Raises:
            ValueError: A period that is not a finite number > 0, or a spin fraction outside [0, 1].
        """
        if not (isinstance(period_s, (int, float)) and 0.0 < period_s < float("inf")):
            raise ValueError(f"period_s = {period_s!r}: expected a finite number of seconds > 0")
        if spin_fraction is not None and not (isinstance(spin_fraction, (int, float)) and 0.0 <= spin_fraction <= 1.0):
            raise ValueError(f"spin_fraction = {spin_fraction!r}: expected None or a fraction of the period in [0, 1]")
        # ns before the expected sample at which the pre-sleep ends (None: no pre-sleep)
        self._spin_ns = None if spin_fraction is None else spin_fraction * period_s * 1e9
        self.period_s = float(period_s)
        self._period_ns = period_s * 1e9
        self._wait = wait_for_sample
        self._ns = clock_ns
        self.ticks = 0
        self.misses = 0
        self._lateness = TickHistogram()
        self.execution = TickHistogram()
        self._pending_ns: float | None = None  # this tick's lateness, accounted at tick_done
        self.last_gap_s = self.period_s
        self.last_lost = 0
        self._samples = 0  # sample slots since start, lost ones included
        self._grid0_ns: float | None = None  # the grid's slot 0, ns
        self._window_min_ns = float("inf")
        self._tick_start_ns = 0
        self.failure: Exception | None = None  # the device's wait raised: the clock paces itself since
        #: of ``misses``, the slots lost while the loop was already waiting before the sample was
        #: due: the device delivered late or in a burst (the twin's board behind its world), or
        #: the loop's own core stalled inside the wait (a host that pauses the vCPU), not its tick
        self.device_late = 0

    def start(self) -> None:
        """Begin counting; the first ``wait`` anchors the lateness grid."""
        if self._pending_ns is not None:  # a tick before a restart is booked as it was counted
            self._account()
        self.ticks = 0
        self._samples = 0
        self._grid0_ns = None
        self._window_min_ns = float("inf")
        self._tick_start_ns = self._ns()

    def wait(self) -> float:
        """Block until the next sample; the tick's lateness, s.

        Raises:
            Exception: what the device's wait raised, the first time only (then software pacing).
        """
        if self._pending_ns is not None:  # the last tick's bookkeeping, where tick_done did not do it
            self._account()
        if self.failure is not None:
            late = self._sleep_to_next_slot()
        else:
            spin = self._spin_ns
            grid0 = self._grid0_ns
            due_ns = grid0 + (self._samples + 1) * self._period_ns if grid0 is not None else None
            if spin is not None and due_ns is not None:  # leave the core idle until near the sample
                left_ns = due_ns - spin - self._ns()
                if left_ns > 0.0:
                    time.sleep(left_ns * 1e-9)
            entered_ns = self._ns()
            try:
                late = bool(self._wait())
            except Exception as err:
                self.failure = err
                self._samples += 1  # the slot waited for has passed
                raise
        now = self._ns()
        period = self._period_ns
        self._samples += 1
        if self._grid0_ns is None:
            self._grid0_ns = now - self._samples * period
        late_ns = now - (self._grid0_ns + self._samples * period)
        slots = int(late_ns // period) if late_ns >= period else 0
        lost = 0
        if late:
            lost = max(1, slots)
            self._samples += lost
            late_ns -= lost * period
            if due_ns is not None and entered_ns <= due_ns:  # the loop was waiting in time: the device skipped
                self.device_late += lost
        elif slots:  # the device says nothing was lost: the samples came late, the grid moves
            self._grid0_ns += slots * period
            late_ns -= slots * period
        if late_ns < 0:  # the grid was behind the device: it is where this wake says
            self._grid0_ns += late_ns
            late_ns = 0.0
        self.misses += lost
        self.last_gap_s = (now - self._tick_start_ns) * 1e-9
        self.last_lost = lost
        self._tick_start_ns = now
        self.ticks += 1
        self._pending_ns = late_ns
        return late_ns * 1e-9

    def _account(self) -> None:
        """The pending tick's lateness into the histogram and the refit window (see "Decisions taken here")."""
        late_ns = self._pending_ns
        assert late_ns is not None
        self._pending_ns = None
        if late_ns < self._window_min_ns:
            self._window_min_ns = late_ns
        if (self.ticks - 1) % REFIT_TICKS == REFIT_TICKS - 1:  # the tick's index, as counted before its wait
            assert self._grid0_ns is not None
            self._grid0_ns += self._window_min_ns
            self._window_min_ns = float("inf")
        self._lateness.add(late_ns * 1e-3)

    @property
    def lateness(self) -> TickHistogram:
        """Wake-up lateness against the refitted grid, µs (the pending tick's included)."""
        if self._pending_ns is not None:
            self._account()
        return self._lateness

    def _sleep_to_next_slot(self) -> bool:
        """After a failed wait: sleep to the grid's next slot (True when it had passed already)."""
        grid0 = self._grid0_ns if self._grid0_ns is not None else float(self._ns())
        self._grid0_ns = grid0
        due = grid0 + (self._samples + 1) * self._period_ns
        left_s = (due - self._ns()) * 1e-9
        if left_s > 0.0:
            time.sleep(left_s)
        return left_s < -self.period_s

    def now_s(self) -> float:
        """Sample-clock time of the current tick since ``start``, s."""
        return self._samples * self.period_s

    def tick_done(self) -> None:
        """The tick's work is done: its execution time goes into the histogram, then the wait's deferred bookkeeping."""
        self.execution.add((self._ns() - self._tick_start_ns) * 1e-3)
        late_ns = self._pending_ns
        if late_ns is not None:  # ``_account``, inline: this runs every tick
            self._pending_ns = None
            if late_ns < self._window_min_ns:
                self._window_min_ns = late_ns
            if (self.ticks - 1) % REFIT_TICKS == REFIT_TICKS - 1:
                self._grid0_ns += self._window_min_ns  # type: ignore[operator]
                self._window_min_ns = float("inf")
            self._lateness.add(late_ns * 1e-3)
