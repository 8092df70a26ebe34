"""The idle poller's trade, measured: ``python -m hil.system.idle_poll_gaps [--seconds S]``.

A SCHED_FIFO thread pinned to the control core sleeps 1 ms at a time for S seconds, and its
largest gap between wake-ups is taken, with no poller, the poller that always spins (as before
issue 18), and the poller that backs off while the other cores are busy; each without and with
one CPU hog (``while 1: pass``) pinned to core 0. On a VM a halted vCPU wakes late (the poller's
reason), and both vCPUs busy make the host pause the whole VM (~100 ms: the back-off's reason).
Prints one row per case: the max gap, the gaps over 10 ms, the 99.9th percentile, ms.

Decisions taken here:

* The sleeper is this process's main thread (FIFO at ``hil.system.rt.RT_PRIORITY``, pinned), the
  loop's own set-up, restored after each case; the poller and the hog are separate processes.
* The always-spinning poller is the same poller with its back-off threshold above 100 %, so the
  two differ in the back-off only.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

from hil.system import rt

#: a gap longer than this is counted as a pause, s
PAUSE_S = 0.010


def _sleeper(cpu: int, seconds: float) -> list[float]:
    """Gaps between 1 ms sleeps of a FIFO thread on ``cpu``, s."""
    old = os.sched_getaffinity(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt.RT_PRIORITY))
    except OSError:
        pass  # measured as an ordinary thread then; the header says which
    os.sched_setaffinity(0, {cpu})
    gaps: list[float] = []
    try:
        end = time.perf_counter() + seconds
        last = time.perf_counter()
        while last < end:
            time.sleep(0.001)
            now = time.perf_counter()
            gaps.append(now - last)
            last = now
    finally:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        os.sched_setaffinity(0, old)
    return gaps


def measure(seconds: float) -> list[tuple[str, str, float, int, float]]:
    """Every case: (poller, hog, max gap s, gaps over PAUSE_S, p99.9 s).

    Raises:
        RuntimeError: on a machine with fewer than two cores (there is no other core to load).
    """
    cores = sorted(os.sched_getaffinity(0))
    if len(cores) < 2:
        raise RuntimeError("the experiment needs two cores: the control core and one to load")
    cpu = cores[-1]
    rows = []
    for hog_on in (False, True):
        for poller in ("none", "always spins", "backs off"):
            hog = (subprocess.Popen(["taskset", "-c", str(cores[0]), sys.executable, "-c", "while 1: pass"])
                   if hog_on else None)
            try:
                if poller != "none":
                    above = 2.0 if poller == "always spins" else rt.IDLE_POLL_BUSY_ABOVE
                    rt.start_idle_poller(cpu, busy_above=above, idle_below=rt.IDLE_POLL_IDLE_BELOW)
                gaps = sorted(_sleeper(cpu, seconds))
            finally:
                rt.stop_idle_poller()
                if hog is not None:
                    hog.kill()
                    hog.wait()
            p999 = gaps[min(len(gaps) - 1, int(0.999 * len(gaps)))]
            rows.append((poller, "one hog on cpu %d" % cores[0] if hog_on else "none", gaps[-1],
                         sum(g > PAUSE_S for g in gaps), p999))
    return rows


def main(argv: list[str] | None = None) -> int:
    """Run the experiment and print its table; the exit status is 0.

    Raises:
        RuntimeError: on a one-core machine.
    """
    ap = argparse.ArgumentParser(prog="python -m hil.system.idle_poll_gaps", description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="length of each case, s (default 10)")
    args = ap.parse_args(argv)
    with open("/proc/loadavg") as fh:
        load = fh.read().split()[:3]
    print(f"idle poller trade: FIFO 1 ms sleeper on the last core, {args.seconds:g} s per case, "
          f"load average before {' '.join(load)}")
    print(f"{'poller':>13} {'hog':>16} {'max gap ms':>11} {'gaps>10ms':>10} {'p99.9 ms':>9}")
    for poller, hog, mx, n, p999 in measure(args.seconds):
        print(f"{poller:>13} {hog:>16} {mx * 1e3:11.2f} {n:10d} {p999 * 1e3:9.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
