"""Linux RT throttling, read at start: what ``kernel.sched_rt_runtime_us`` means for a rig's loop.

The kernel lets SCHED_FIFO/RR tasks use ``sched_rt_runtime_us`` of every ``sched_rt_period_us``
on each core (default 950000 of 1000000: 95 %). A FIFO loop that uses more is stopped until the
period ends: measured on the 2-vCPU CI VM, a FIFO busy loop pinned to one core showed a 50.1 ms
gap three times in 3.5 s. The loop's share of its core is at least its clock's spin (it spins the
last ``spin_fraction`` of each period) plus the tick's own work; a 10 kHz tick of 0.56 T plus the
spin is near 100 %. ``-1`` turns throttling off (``deploy/sysctl.d/90-hil-realtime.conf``, whose
header says the risk).

Decisions taken here:

* The finding is one line, in the real-time report (``hil: real-time setup: ... rt_throttle ...``
  and the run's ``info`` event) and in ``hil perf loop``. At start the load is not yet measured:
  the line gives the floor the clock's spin sets; ``hil perf loop`` and the end of a run give the
  measured share (the control process's CPU time over the loop's wall time).
* A share within 2 percentage points of the limit counts as "at the limit": the measured share
  averages over the run, while the kernel's budget is per period (1 s), so a run averaging 94 %
  has periods over 95 %.
* Unreadable files (a container without /proc/sys, another OS) give "unknown", never an error:
  like every real-time measure here, this is reported, never required.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

#: where the kernel publishes the RT bandwidth
PROC_SYS_KERNEL = "/proc/sys/kernel"
#: a measured share this close below the limit (fraction of a core) is reported as at the limit
AT_LIMIT_MARGIN = 0.02


@dataclass(frozen=True)
class RtThrottle:
    """The kernel's RT bandwidth: FIFO tasks may run ``runtime_us`` of every ``period_us`` per core.

    ``runtime_us`` is -1 when throttling is off; both are None when they could not be read.
    """

    runtime_us: int | None
    period_us: int | None

    @property
    def limit(self) -> float | None:
        """The share of a core a FIFO task may use (0-1), 1.0 when off, None when unknown."""
        if self.runtime_us is None or self.period_us is None or self.period_us <= 0:
            return None
        return 1.0 if self.runtime_us < 0 else min(1.0, self.runtime_us / self.period_us)

    @property
    def stop_s(self) -> float:
        """How long a FIFO task over its budget is stopped each period, s (0 when off or unknown)."""
        if self.runtime_us is None or self.period_us is None or self.runtime_us < 0:
            return 0.0
        return max(0, self.period_us - self.runtime_us) * 1e-6


def read_rt_throttle(proc_sys_kernel: str = PROC_SYS_KERNEL) -> RtThrottle:
    """Read ``sched_rt_runtime_us`` and ``sched_rt_period_us``.

    Args:
        proc_sys_kernel: the directory holding them (a test points it elsewhere).

    Returns:
        The values, or None for each that could not be read.
    """
    def read(name: str) -> int | None:
        try:
            return int(Path(proc_sys_kernel, name).read_text().strip())
        except (OSError, ValueError):
            return None

    return RtThrottle(read("sched_rt_runtime_us"), read("sched_rt_period_us"))


def rt_throttle_finding(throttle: RtThrottle, rate_hz: float, *, spin_fraction: float | None = None,
                        load: float | None = None) -> str:
    """One line: the RT throttle as read, and what it means for this loop.

    Args:
        throttle: the kernel's values.
        rate_hz: the loop's rate, Hz.
        spin_fraction: the fraction of each period the clock spins (the load's floor), if known.
        load: the measured share of its core the loop used (0-1), if known.

    Returns:
        The finding, e.g. ``"950000/1000000 us (95 %): ... "``.

    Raises:
        ValueError: if ``rate_hz`` is not positive.
    """
    if not rate_hz > 0:
        raise ValueError(f"rate_hz = {rate_hz!r}: expected a positive rate, Hz")
    limit = throttle.limit
    if limit is None:
        return "unknown (kernel.sched_rt_runtime_us unreadable): a FIFO loop may be stopped by the kernel"
    if throttle.runtime_us is not None and throttle.runtime_us < 0:
        return "off (kernel.sched_rt_runtime_us = -1): the kernel never stops the FIFO loop"
    head = (f"{throttle.runtime_us}/{throttle.period_us} us ({limit:.0%}): a FIFO thread over {limit:.0%} of a core "
            f"is stopped {throttle.stop_s * 1e3:g} ms each {throttle.period_us * 1e-6:g} s, "
            f"{throttle.stop_s * rate_hz:.0f} deadlines at {rate_hz:g} Hz")
    if load is not None:
        if load >= limit - AT_LIMIT_MARGIN:
            verdict = "at the limit: expect those stops (kernel.sched_rt_runtime_us = -1 lifts it)"
        else:
            verdict = "below the limit"
        return f"{head}; this loop used {load:.0%} of its core, {verdict}"
    if spin_fraction is not None:
        return f"{head}; this loop uses at least {spin_fraction:.0%} of its core (its clock's spin) plus its ticks"
    return head
