"""Real-time process setup: attempted, reported, never required (docs/architecture.md, "Clocks").

On a virtual machine the control core also gets an *idle poller*: a SCHED_IDLE busy loop in its
own process, pinned to that core. Measured on the CI's 2-vCPU firecracker VMs (``hil perf loop``
with per-tick traces, ftrace and /proc/stat steal time): while the loop sleeps its vCPU halts,
and a halted vCPU is woken by the host, not by its own timer, often 0.3-20 ms late; every halt
and wake also invites host steal (30 % steal on the control vCPU in a rig run, 0.5 % with the
poller). With the poller the vCPU never halts, so the loop's timer interrupt arrives on time and
the FIFO loop preempts the poller at once (SCHED_IDLE yields to every other task too). It is
``idle=poll`` for one core, from user space. Bare metal wakes from idle in microseconds, so there
it stays off unless asked for (``HIL_IDLE_POLL=1``; ``HIL_IDLE_POLL=0`` turns it off anywhere).
The poller is started deaf to the stop signals (``hil.system.signals.children_deaf``), as the
daemon's other children: it ends when its stdin closes, or by PR_SET_PDEATHSIG with the daemon.

The poller backs off while the other cores are busy. Measured on the same 2-vCPU VM, quiet
otherwise (issue 18): a FIFO thread sleeping 1 ms at a time on the control core beside the poller
had a max gap of 1.1 ms in 10 s; add one CPU hog on core 0 and it had 8 gaps of ~100 ms: with both
vCPUs busy the host pauses the whole VM. The hog without the poller: max gap 1.7 ms. So every
window (``IDLE_POLL_WINDOW_S``) the poller reads the other cores' busy time from /proc/stat (in
its own process, one ``pread``, ~35 us) and sleeps while they are over ``IDLE_POLL_BUSY_ABOVE``,
spinning again under ``IDLE_POLL_IDLE_BELOW``. The trade: while it is backed off the control vCPU
may halt again and the loop's wake-ups can be late by the host's 0.3-20 ms; but a busy other core
is the case where the VM pause (~100 ms, a fault at 1 kHz) is the worse one, and a busy machine
also keeps a halted vCPU's wake-ups shorter. ``python -m hil.system.idle_poll_gaps`` repeats the
experiment (docs/performance.md has three runs of 2026-12-23 on the same VM shared with other
work, load average 2-10: no case showed the ~100 ms pause, not even the always-spinning poller
beside the hog, so the pause was not reproduced then and the figures above are the issue's).

Decisions taken here:

* The measure is /proc/stat's per-CPU time (user, nice, system, irq, softirq and steal count as
  busy; idle and iowait as idle) of every core but the poller's own: it is what the host sees as
  a vCPU running, whatever the scheduling class; steal counts as busy because that vCPU wanted to
  run. /proc/schedstat would be finer (ns) but is absent on this kernel (no CONFIG_SCHEDSTATS).
* Thresholds 60 % / 40 % over 50 ms windows: /proc/stat counts in 10 ms units, so a window holds
  5 counts per core; the gap between the two keeps a load near one level from flapping. A rig's
  own world process (the default rig's: 13-15 % of core 0, measured) stays under them; seed
  003's 10 kHz world, which the issue saw keep core 0 busy, would make it back off (not measured
  here).
* A missing or unreadable measure (no /proc) leaves the poller spinning as before.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import select
import subprocess
import sys

from hil.system.rt_throttle import read_rt_throttle, rt_throttle_finding
from hil.system.signals import children_deaf

#: SCHED_FIFO priority of the control loop: above ordinary threads, below kernel IRQ threads (50)
RT_PRIORITY = 40
PR_SET_TIMERSLACK = 29
MCL_CURRENT, MCL_FUTURE = 1, 2
#: environment switch for the idle poller: "1" on, "0" off, unset: on under a hypervisor
IDLE_POLL_ENV = "HIL_IDLE_POLL"
#: how long restore waits for the poller to exit after its stdin closes, s
IDLE_POLL_STOP_TIMEOUT_S = 2.0
#: how long the poller may take to say it is ready, s
IDLE_POLL_START_TIMEOUT_S = 10.0
PR_SET_NAME = 15

#: the poller backs off (sleeps) while the other cores are busier than this fraction of their time
IDLE_POLL_BUSY_ABOVE = 0.6
#: ... and spins again once they are less busy than this (a hysteresis: no flapping at one level)
IDLE_POLL_IDLE_BELOW = 0.4
#: how often the poller reads the other cores' load (and, backed off, how long it sleeps), s:
#: /proc/stat counts in 10 ms units, so a shorter window would see 0 % or 100 % only
IDLE_POLL_WINDOW_S = 0.05
#: where the poller reads the cores' busy time (a test points it at a file it writes)
PROC_STAT = "/proc/stat"

#: the poller: pin, drop to SCHED_IDLE, ask for SIGKILL if the parent dies, spin; every 2**14
#: iterations (~0.5 ms) a zero-timeout select on stdin sees the parent close it (or vanish), and
#: every window it reads the other cores' busy time from /proc/stat (35 us a read: 0.07 % of its
#: core) and backs off while they are busy (see the module docstring). Each change of state is one
#: line on stdout, written non-blocking: nobody reads it in a run, and a full pipe drops lines
#: rather than stopping the poller.
_IDLE_POLL_CODE = """
import ctypes, os, select, signal, sys, time
for sig in (signal.SIGINT, signal.SIGHUP, signal.SIGQUIT, signal.SIGTSTP, signal.SIGTTIN, signal.SIGTTOU):
    signal.signal(sig, signal.SIG_IGN)  # the parent ends it (stdin closed) or it dies with the parent
cpu = int(sys.argv[1])
busy_above, idle_below, window = float(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
own = b"cpu%d" % cpu
os.sched_setaffinity(0, {cpu})
os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
try:
    libc = ctypes.CDLL(None)
    libc.prctl(1, 9, 0, 0, 0)  # PR_SET_PDEATHSIG, SIGKILL
    libc.prctl(15, ctypes.c_char_p(b"hil-idle"), 0, 0, 0)  # PR_SET_NAME: /proc/<pid>/comm
except (OSError, AttributeError):
    pass
try:
    stat = os.open(sys.argv[5], os.O_RDONLY)
except OSError:
    stat = -1  # no measure: spin always, as before the back-off existed


def others():
    busy = total = 0
    for line in os.pread(stat, 1 << 16, 0).split(b"\\n")[1:]:
        if not line.startswith(b"cpu"):
            break
        f = line.split()
        if f[0] == own:
            continue
        v = [int(x) for x in f[1:9]]  # user nice system idle iowait irq softirq steal (steal: busy for the host)
        total += sum(v)
        busy += sum(v) - v[3] - v[4]
    return busy, total


def say(text):
    try:
        os.write(1, text)
    except OSError:
        pass


sys.stdout.write("ready\\n")
sys.stdout.flush()
os.set_blocking(1, False)
last = others() if stat >= 0 else (0, 0)
t_last = time.monotonic()
spinning = True
n = 0
while True:
    if spinning:
        n += 1
        if n & 0x3FFF:
            continue
        if select.select([0], [], [], 0)[0]:
            break
        if stat < 0 or time.monotonic() - t_last < window:
            continue
    elif select.select([0], [], [], window)[0]:
        break
    t_last = time.monotonic()
    now = others()
    d_busy, d_total = now[0] - last[0], now[1] - last[1]
    last = now
    if d_total <= 0:
        continue
    frac = d_busy / d_total
    if spinning and frac > busy_above:
        spinning = False
        say(b"backoff %.2f\\n" % frac)
    elif not spinning and frac < idle_below:
        spinning = True
        say(b"spin %.2f\\n" % frac)
"""

_idle_poller: subprocess.Popen[bytes] | None = None
_idle_poller_status = ""
_idle_poller_cpu = -1
#: the process's CPU affinity before setup_realtime pinned it (None: not pinned)
_affinity_before: set[int] | None = None


def _libc() -> ctypes.CDLL | None:
    name = ctypes.util.find_library("c")
    try:
        return ctypes.CDLL(name or "libc.so.6", use_errno=True)
    except OSError:
        return None


def set_process_name(name: str) -> bool:
    """Set ``/proc/self/comm`` (what ``ps``, ``top`` and ``pgrep`` show) to ``name``.

    Args:
        name: at most 15 bytes of ASCII (the kernel's TASK_COMM_LEN less the NUL).

    Returns:
        True if the kernel took it.

    Raises:
        ValueError: if the name is empty, not ASCII or longer than 15 bytes.
    """
    raw = name.encode("ascii", "strict") if name.isascii() else b""
    if not 0 < len(raw) <= 15:
        raise ValueError(f"process name {name!r}: expected 1 to 15 ASCII characters")
    libc = _libc()
    return libc is not None and libc.prctl(PR_SET_NAME, ctypes.c_char_p(raw), 0, 0, 0) == 0


def _under_hypervisor() -> bool:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("flags"):
                    return "hypervisor" in line.split()
    except OSError:
        pass
    return False


def idle_poll_wanted(idle_poll: bool | None = None) -> tuple[bool, str]:
    """Whether to run the idle poller, and why: ``HIL_IDLE_POLL``, else ``idle_poll``, else VM or not."""
    env = os.environ.get(IDLE_POLL_ENV, "").strip()
    if env in ("0", "1"):
        return env == "1", f"{IDLE_POLL_ENV}={env}"
    if idle_poll is not None:
        return idle_poll, "asked for" if idle_poll else "not asked for"
    return (True, "virtual machine") if _under_hypervisor() else (False, "bare metal")


def start_idle_poller(cpu: int, *, busy_above: float = IDLE_POLL_BUSY_ABOVE,
                      idle_below: float = IDLE_POLL_IDLE_BELOW, stat_path: str = PROC_STAT) -> str:
    """Start the SCHED_IDLE busy loop on ``cpu`` (see the module docstring); return the outcome.

    Idempotent: a poller already running on ``cpu`` is kept (the runtime starts it before the
    devices come up, so that ``setup_realtime`` between bring-up and the first tick stays short);
    one on another core is stopped first.

    Args:
        cpu: the control core.
        busy_above: back off while the other cores are busier than this fraction (0-1).
        idle_below: spin again once they are less busy than this fraction.
        stat_path: the per-CPU busy times, in /proc/stat's format.

    Raises:
        ValueError: if the thresholds are not 0 <= idle_below <= busy_above.
    """
    global _idle_poller, _idle_poller_status, _idle_poller_cpu
    if not 0.0 <= idle_below <= busy_above:
        raise ValueError(f"idle poller thresholds idle_below = {idle_below!r}, busy_above = {busy_above!r}: "
                         f"expected 0 <= idle_below <= busy_above")
    if _idle_poller is not None and _idle_poller.poll() is None and _idle_poller_cpu == cpu:
        return _idle_poller_status
    stop_idle_poller()
    try:
        with children_deaf():  # a signal to the whole group is the daemon's: the poller ends with it
            proc = subprocess.Popen(
                [sys.executable, "-S", "-c", _IDLE_POLL_CODE, str(cpu), repr(busy_above), repr(idle_below),
                 repr(IDLE_POLL_WINDOW_S), stat_path],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, close_fds=True,
            )
    except OSError as err:
        return f"refused: {err.strerror or err}"
    assert proc.stdout is not None
    # the poller is pinned and at SCHED_IDLE before it says so; a poller that never says so (stopped,
    # hung) must not hang the runtime
    ready, _, _ = select.select([proc.stdout], [], [], IDLE_POLL_START_TIMEOUT_S)
    line = proc.stdout.readline() if ready else b""
    if line.strip() != b"ready":
        proc.kill()
        proc.wait()
        return f"refused: the poller exited with status {proc.returncode}"
    _idle_poller, _idle_poller_cpu = proc, cpu
    _idle_poller_status = (f"ok (SCHED_IDLE poller on cpu {cpu}, pid {proc.pid}; backs off while the other cores "
                           f"are over {busy_above:.0%} busy, resumes under {idle_below:.0%})")
    return _idle_poller_status


def idle_poller_process() -> subprocess.Popen[bytes] | None:
    """The running idle poller (its stdout carries a line per back-off and resume), or None."""
    return _idle_poller


def stop_idle_poller() -> None:
    """Stop the idle poller if one runs (closing its stdin tells it to exit)."""
    global _idle_poller
    proc, _idle_poller = _idle_poller, None
    if proc is None:
        return
    for f in (proc.stdin, proc.stdout):
        if f is not None:
            f.close()
    try:
        proc.wait(IDLE_POLL_STOP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def setup_realtime(
    *, cpu: int | None = None, fifo: bool = True, lock_memory: bool = True, idle_poll: bool | None = None,
    rate_hz: float | None = None, spin_fraction: float | None = None,
) -> dict[str, str]:
    """Try each real-time measure on the calling process; return what was granted, by name.

    Values are "ok" or the reason it was refused ("EPERM", "not available", ...).
    ``idle_poll``: run the idle poller on ``cpu``; None decides by itself (on under a
    hypervisor); the ``HIL_IDLE_POLL`` environment variable ("0"/"1") overrides both.
    ``rate_hz`` (and the clock's ``spin_fraction``), if given, add ``rt_throttle``: the kernel's
    RT throttling as read and what it means at that rate (``hil.system.rt_throttle``).

    Raises:
        ValueError: if ``rate_hz`` is given and not positive.
    """
    global _affinity_before
    report: dict[str, str] = {}
    if rate_hz is not None:
        report["rt_throttle"] = rt_throttle_finding(read_rt_throttle(), rate_hz, spin_fraction=spin_fraction)
    if cpu is not None:
        want, why = idle_poll_wanted(idle_poll)
        # started before mlockall: the fork then copies no locked pages
        report["idle_poll"] = start_idle_poller(cpu) if want else f"off ({why})"
    libc = _libc()
    if fifo:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(RT_PRIORITY))
            report["sched_fifo"] = f"ok (priority {RT_PRIORITY})"
        except (OSError, AttributeError) as err:
            report["sched_fifo"] = f"refused: {getattr(err, 'strerror', None) or err}"
    if cpu is not None:
        try:
            _affinity_before = _affinity_before or os.sched_getaffinity(0)  # restore_after_realtime puts it back
            os.sched_setaffinity(0, {cpu})
            report["affinity"] = f"ok (cpu {cpu})"
        except (OSError, AttributeError) as err:
            report["affinity"] = f"refused: {getattr(err, 'strerror', None) or err}"
    if libc is not None:
        if lock_memory:
            rc = libc.mlockall(MCL_CURRENT | MCL_FUTURE)
            report["mlockall"] = "ok" if rc == 0 else f"refused: {os.strerror(ctypes.get_errno())}"
        rc = libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(1), 0, 0, 0)
        report["timer_slack"] = "ok (1 ns)" if rc == 0 else f"refused: {os.strerror(ctypes.get_errno())}"
    else:
        report["mlockall"] = report["timer_slack"] = "not available (no libc)"
    gc.collect()
    gc.freeze()
    gc.disable()
    report["gc"] = "frozen and disabled"
    return report


def restore_after_realtime() -> None:
    """Undo what must not outlive the run in this process (the collector; memory locks; the poller;
    the pinning: a process that runs again after it, a test session, ``hil perf``'s next loop,
    must not stay on one core)."""
    global _affinity_before
    stop_idle_poller()
    if _affinity_before is not None:
        try:
            os.sched_setaffinity(0, _affinity_before)
        except OSError:
            pass
        _affinity_before = None
    gc.enable()
    gc.unfreeze()
    libc = _libc()
    if libc is not None:
        libc.munlockall()
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError):
        pass
