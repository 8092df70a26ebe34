"""The world process: a world paced by the wall clock, its twins behind OS transports.

In real time the world runs in its own process (``run_world_process``; ``hil.runtime.rig`` spawns
it), its twins behind OS transports (ptys, shared memory), as hardware would be; in lockstep the
runtime owns the world in its own process instead (``sim_devices.worlds.registry.make_world``).

Decisions taken here:

* The world's stop signals are blocked, not ignored, so that a SIGTERM from its parent can still
  be told apart (``sigtimedwait``'s sender pid) and end it: multiprocessing terminates a daemonic
  child at the parent's exit and then joins it, which a deaf world would hang. A SIGTERM from
  anyone else (the whole group's) is dropped. Checked once per device step: one syscall, 2.4 µs
  measured (0.24 % of a core at the 1 kHz device step).
* The world runs at SCHED_FIFO one step below the control loop (``WORLD_RT_PRIORITY`` = 39, the
  loop's is 40 in ``hil.system.rt``): it plays the hardware, whose timing does not wait for
  ordinary processes (a CPU hog beside it, the sidecar's MCAP flushes), yet the loop preempts it
  wherever they meet. Attempted and reported (one ``hil-world: real-time:`` line on stderr,
  the daemon's journal), never required, as the loop's own setup is. It is set in the world's
  own process before the twins start, so any thread a twin starts inherits it.
* An edge-paced world (its board's sample clock paces the loop: seed 003's DAQ) runs each step
  ahead of its clock edge and publishes at the edge (``_run_edge_paced``); the others step at
  their deadline, as a drive's cycle or a sensor's frame comes when its step is done.
* No garbage collection in the world once it is built (frozen, then disabled, as the loop's
  process in ``hil.system.rt``): a collection at 10 kHz is several steps long.
* Its core: ``HIL_WORLD_CPU`` in its environment when set (the runtime sets it to a core of the
  world's own where there is one: ``hil.system.cores``), else the ``cpu`` it is given.
"""
from __future__ import annotations

import gc
import os
import sys
import time
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any

from sim_devices.worlds.registry import make_world

#: SCHED_FIFO priority of the world process: one below the control loop's (hil.system.rt.RT_PRIORITY)
WORLD_RT_PRIORITY = 39
#: the world's core, when the runtime gives it one of its own (hil.system.cores)
WORLD_CPU_ENV = "HIL_WORLD_CPU"

#: the world sleeps to this long before each step, then spins to it, s (at most half a step). A
#: FIFO sleep with 1 ns slack on the 2-vCPU VMs overshot by 8 µs at p50 and 24-29 µs at p99
#: (issue 18, measured under load): 30 µs of spin kept the 10 kHz board's sample clock on time
#: at 30 % of a core, and costs a 1 kHz world 3 %. An edge-paced world does not spin to its edges
#: (``_run_edge_paced``: the board shows a sample from its edge).
WORLD_SPIN_S = 30e-6
#: how often the world checks whether it was told to stop, s of world time (at least every step):
#: a stop waits this much longer, far inside WORLD_STOP_TIMEOUT_S
STOP_CHECK_S = 1e-3
#: an edge-paced world (``WorldBase.edge_paced``: its board's sample clock paces the loop) starts a
#: step's physics when the runtime's command of the period is written, at the latest this
#: fraction of a step before the step's clock edge: the world's step took 34 µs at p50 and 57 µs
#: at p99 of the 100 µs at 10 kHz (seed 003, issue 18), the loop writes its command some 20 µs
#: after its wake-up
EDGE_LEAD_FRACTION = 0.5
#: an edge-paced world's sample published more than this fraction of a step after its edge is
#: counted late (``STATUS_LATE_EDGES``): the loop, paced by it, then woke that late
LATE_EDGE_FRACTION = 0.5
#: slots of the world process's status array (a shared ``RawArray('d')`` the runtime reads). An
#: edge-paced world also counts its steps begun at their cut without the period's command
#: (STATUS_LATE_COMMANDS) and its samples published late (STATUS_LATE_EDGES)
(STATUS_MAX_LAG_S, STATUS_RESYNCS, STATUS_FAULTS_FIRED, STATUS_T_S, STATUS_LATE_COMMANDS, STATUS_LATE_EDGES,
 STATUS_SIZE) = range(7)


def _deaf_to() -> set[int]:
    """The signals the world leaves to its parent (blocked): every asynchronous one whose default
    action would end it, but for those ignored outright."""
    import signal

    names = ("SIGTERM", "SIGUSR1", "SIGUSR2", "SIGALRM", "SIGVTALRM", "SIGPROF", "SIGXCPU", "SIGIO", "SIGPWR",
             "SIGSTKFLT", "SIGABRT")
    sigs = {int(getattr(signal, n)) for n in names if hasattr(signal, n)}
    if hasattr(signal, "SIGRTMIN"):
        sigs.update(range(int(signal.SIGRTMIN), int(signal.SIGRTMAX) + 1))
    return sigs


def _term_from(parent: int) -> bool:
    """A SIGTERM from ``parent`` is pending (consumed); one from anyone else is dropped."""
    import signal

    info = signal.sigtimedwait([signal.SIGTERM], 0)
    while info is not None:
        if info.si_pid == parent:
            return True
        info = signal.sigtimedwait([signal.SIGTERM], 0)
    return False


def _realtime(cpu: int | None) -> dict[str, str]:
    """Pin the world (``HIL_WORLD_CPU`` over ``cpu``) and raise it to SCHED_FIFO; what was granted, by name."""
    report: dict[str, str] = {}
    env = os.environ.get(WORLD_CPU_ENV, "").strip()
    if env.isdigit():
        cpu = int(env)
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
            report["affinity"] = f"ok (cpu {cpu})"
        except OSError as err:
            report["affinity"] = f"refused: {err.strerror or err}"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(WORLD_RT_PRIORITY))
        report["sched_fifo"] = f"ok (priority {WORLD_RT_PRIORITY})"
    except (OSError, AttributeError) as err:
        report["sched_fifo"] = f"refused: {getattr(err, 'strerror', None) or err}"
    return report


def run_world_process(
    scenario: Any, conn: Connection, stop: Connection, cpu: int | None = None,
    pacing: str = "sleep", status: Any = None,
) -> None:
    """Process main for real-time simulation: the world paced by the wall clock, step by step.

    Sends ``{"endpoints": {device: spec}, "realtime": {measure: outcome}}`` through ``conn`` once
    the twins are up (each spec for ``sim_devices.twins.base.open_endpoint``; the outcomes of the
    world's own FIFO and pinning, as its stderr line says them), then runs until something arrives
    on ``stop`` (the read end of a pipe), the pipe's other end is closed, or the parent dies. A pipe, not a
    ``multiprocessing.Event``: an Event's internal lock held by a process that is killed or
    stopped hangs every other user of it for good.

    ``status``, if given, is a shared ``RawArray('d', STATUS_SIZE)`` the world keeps current: its
    worst lateness behind the wall clock (s), how often it resynchronised after falling behind,
    how many scheduled faults have fired, and its time. The runtime reads it to tell a stalled
    simulation apart from a fault of the controller or the loop.

    ``pacing``: "sleep" (default) sleeps to ``WORLD_SPIN_S`` before each device step and spins the
    rest; "spin" busy-waits. Measured on the 2-vCPU CI VMs, spinning keeps this vCPU at 100 % and
    the host then steals more from the control loop's vCPU (the VM asks for two full cores), so
    the loop missed more deadlines than with sleeping; at SCHED_FIFO a thread at 100 % is also
    stopped ~50 ms a second by the kernel's RT budget. A late step delays the twins (``advance_to``
    catches up), and on a device-paced rig it is the loop's miss too: a board whose step came
    over a period late delivers two samples at once, and the loop, waiting for the next, is told
    one passed unseen (seed 003 at 10 kHz). Hence the short spin after the sleep (see
    ``WORLD_SPIN_S``). Timer slack is cut to 1 ns so a sleep ends near its step rather than up to
    50 µs after.
    """
    import ctypes
    import signal

    pr_set_timerslack, slack_ns = 29, 1
    # behind by more than this, drop the lag instead of catching up: a catch-up burst runs its
    # steps without fresh outputs, and a burst near the slave's 100 ms SM watchdog trips it
    resync_after_s = 0.02
    # the parent coordinates the stop: a terminal's signals reach the whole process group, and a
    # world that died of SIGHUP (or froze on SIGTSTP) would leave its shared memory behind
    for sig in (signal.SIGINT, signal.SIGHUP, signal.SIGQUIT, signal.SIGTSTP, signal.SIGTTIN, signal.SIGTTOU):
        signal.signal(sig, signal.SIG_IGN)
    # the rest of the signals that would end it are blocked (the runtime spawns it with them
    # blocked already: hil.system.signals.children_deaf); a group SIGTERM (`timeout -s TERM`)
    # must not end the world before the daemon's retract. A SIGTERM from the parent itself
    # (multiprocessing's terminate() at its exit) still ends it: see _term_from
    signal.pthread_sigmask(signal.SIG_BLOCK, _deaf_to())
    if pacing not in ("sleep", "spin"):
        raise ValueError(f"pacing = {pacing!r}: expected 'sleep' or 'spin'")
    pr_set_name = 15
    try:  # best effort: the default 50 µs slack would make every step late by up to that much
        libc = ctypes.CDLL(None)
        libc.prctl(pr_set_timerslack, ctypes.c_ulong(slack_ns), 0, 0, 0)
        # /proc/<pid>/comm = hil-world, so ps, top and a test can tell the processes apart
        libc.prctl(pr_set_name, ctypes.c_char_p(b"hil-world"), 0, 0, 0)
    except (OSError, AttributeError):
        pass
    granted = _realtime(cpu)
    print("hil-world: real-time: " + ", ".join(f"{k} {v}" for k, v in granted.items()), file=sys.stderr, flush=True)
    world = make_world(scenario, realtime=True)
    # as the loop's process (hil.system.rt): no collection pauses a step; what exists now is
    # never scanned again. At 10 kHz a collection is several steps long
    gc.collect()
    gc.freeze()
    gc.disable()
    step_s = world.step_s
    spin_s = min(WORLD_SPIN_S, 0.5 * step_s)
    parent = os.getppid()
    # the stop's three checks (the parent alive, the pipe, a SIGTERM from the parent) cost two
    # syscalls and a selector set-up: at 10 kHz they were an eighth of the world's time
    # (cProfile of seed 003's world process), so they run once per STOP_CHECK_S of steps
    check_every = max(1, int(STOP_CHECK_S / step_s + 1e-9))

    def running(n: int) -> bool:
        return bool(n % check_every) or (os.getppid() == parent and not stop.poll() and not _term_from(parent))

    try:
        # the runtime may report the real-time outcomes with its own, and the edge counts (STATUS_LATE_*)
        conn.send({"endpoints": world.endpoints, "realtime": granted, "edge_paced": world.edge_paced})
        if world.edge_paced:
            _run_edge_paced(world, running, pacing, spin_s, resync_after_s, status)
            return
        t0 = time.perf_counter()
        n = 0
        max_lag = 0.0
        while running(n):
            n += 1
            deadline = t0 + n * step_s
            delay = deadline - time.perf_counter()
            if delay > 0:
                if pacing == "sleep" and delay > spin_s:
                    time.sleep(delay - spin_s)
                while time.perf_counter() < deadline:
                    pass
            elif delay < -resync_after_s:  # fell far behind (machine stalled): resynchronise, do not burst
                t0 += -delay
                if status is not None:
                    status[STATUS_RESYNCS] += 1
            if status is not None and -delay > max_lag:
                max_lag = -delay
                status[STATUS_MAX_LAG_S] = max_lag
            world.service()
            world.advance_to(time.perf_counter() - t0)
            world.service()
            if status is not None:
                status[STATUS_FAULTS_FIRED] = len(world.faults.fired)
                status[STATUS_T_S] = world.t_s
    finally:
        world.close()
        conn.close()


def _run_edge_paced(world: Any, running: Callable[[int], bool], pacing: str, spin_s: float,
                    resync_after_s: float, status: Any) -> None:
    """The steps of an edge-paced world: each computed ahead of its clock edge, shown from the edge.

    A DAQ board samples at its clock's edge, and the sample is there at once; the world's Python
    step (physics, the amplifier's serial line) takes 23-57 µs of the 100 µs at 10 kHz, so a step
    begun at its edge published its sample that late, and as jittery: the loop, paced by that
    sample, saw a wake-up lateness p99 of 0.3-0.5 T (issue 18). Here step n begins once sample
    n - 1's edge has passed and the runtime has written the period's command (the board's writes
    counter moved), or at its cut (``EDGE_LEAD_FRACTION`` of a step before edge n), whichever
    comes later and first respectively; its sample is published as soon as it is computed and
    the board shows it to the runtime's reads from its edge on (``SimDaq.clock_edges``: the
    edges are this loop's grid in ``perf_counter_ns``, the clock every process shares). So the
    loop wakes at the edge on its own core's clock, as a loop on a real board would, and only a
    step that is not done by its edge delays it. The command a step integrates is the one it did
    before (the period's, written after the last edge), so the dynamics and the lockstep runs are
    unchanged; a command written after the cut reaches the next step instead (it had until the
    edge before, which a real HWTSP board's -209801 would not allow either), counted in
    ``STATUS_LATE_COMMANDS``. A world whose stage does not follow the board's output
    (``commands_written()`` None) steps right after the last edge. Behind the wall clock, steps
    run back to back, each shown at once; over ``resync_after_s`` behind, the grid moves.
    """
    world.hold_edges()
    step_ns = round(world.step_s * 1e9)
    lead_ns = round(EDGE_LEAD_FRACTION * step_ns)
    late_ns = LATE_EDGE_FRACTION * step_ns
    resync_ns = resync_after_s * 1e9
    spin_ns = spin_s * 1e9
    pc = time.perf_counter_ns
    written = world.commands_written
    seen = written()
    writing = False  # the last step had the runtime's command in time
    max_lag_ns = 0
    t0 = pc()
    world.clock_edges(t0, step_ns)
    n = 0
    while running(n):
        n += 1
        edge = t0 + n * step_ns
        last_edge = edge - step_ns
        # sample n - 1 is shown from its edge: step n waits for it (the runtime's command of the
        # period comes after its read of n - 1), so the world is never more than one sample ahead
        left = last_edge - pc()
        if left > 0:
            if pacing == "sleep" and left > spin_ns:
                time.sleep((left - spin_ns) * 1e-9)
            while pc() < last_edge:
                pass
        if seen is not None:  # then for the period's command, up to the cut
            cut = edge - lead_ns
            now = written()
            while now == seen and pc() < cut:
                now = written()
            if now == seen:
                # counted while the runtime writes every period: not before its first write or
                # after its last (then every step would count)
                if writing and status is not None:
                    status[STATUS_LATE_COMMANDS] += 1
                writing = False
            else:
                writing = True
            seen = now
        world.service()
        world.step_next()
        world.clock_edge()  # published now, shown from its edge
        lag = pc() - edge  # > 0: the sample came after its edge
        world.service()
        if lag > resync_ns:  # fell far behind (machine stalled): resynchronise, do not burst
            t0 += lag
            world.clock_edges(t0, step_ns)
            if status is not None:
                status[STATUS_RESYNCS] += 1
        if status is not None:
            if lag > max_lag_ns:
                max_lag_ns = lag
                status[STATUS_MAX_LAG_S] = lag * 1e-9
            if lag > late_ns:
                status[STATUS_LATE_EDGES] += 1
            status[STATUS_FAULTS_FIRED] = len(world.faults.fired)
            status[STATUS_T_S] = world.t_s
