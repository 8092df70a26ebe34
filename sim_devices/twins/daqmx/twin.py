"""The DAQ's twin: ``SimNidaqmx``, an object with the ``nidaqmx`` module's shape, over ``SimDaq``,
a board's state that the world writes.

No software DAQmx device exists to talk to, so the twin is emulated at the nidaqmx API boundary,
as the EtherCAT twin is at pysoem's: ``SimNidaqmx`` offers ``Task()`` (``SimTask``,
``sim_devices.twins.daqmx.task``: the channel collections, timing, streams, triggers, reads and
writes in nidaqmx's shapes), ``stream_readers`` and ``stream_writers`` (the analog readers and
writers, ``sim_devices.twins.daqmx.streams``), ``constants`` and ``errors`` (nidaqmx's own when it
is installed: ``sim_devices.twins.daqmx.nidaqmx_names``), with the codes of
``drivers.daqmx.protocol``. Code written for nidaqmx runs against it with ``nidaqmx`` bound to a
``SimNidaqmx`` (tests/test_nidaqmx_contract.py).

Two endpoints, one block layout (``sim_devices.twins.daqmx.board``): in lockstep the board is a
``bytearray`` in the runtime's process and ``wait_for_next_sample_clock`` returns False at once
(the loop runs on a virtual clock); in real time the world process owns a shared-memory block
(``SimDaq(shared=True)``) and the runtime attaches (``attach(("daqmx_shm", name, device))``);
there a wait polls the world's sample counter until it advances (at most the timeout) and reports
late when more than one sample clock passed since the last one it returned, as DAQmx does.

How good a clock that is: the world process steps at 100 µs by sleeping between steps, so the
twin's "sample clock" has the jitter of ``time.sleep`` on the machine: on a 2-vCPU VM a sleep
overshoots by tens of µs typically and by a millisecond and more at its tail (docs/architecture.md,
"Two processes, and a third in simulation"), and a late world step is followed by catch-up steps in a burst. A loop paced by it
sees those bursts as late waits; a DAQ's counter clock (ns jitter) would not cause them.
Measured on the 2-vCPU machine this was written on (``run_loopback_board`` in its own process, a
loop of wait, read, write on the other side, 3 runs of 20 000 clocks): the gap between the loop's
wakes p50 100 µs, p99 109-127 µs, p99.9 151-448 µs, max 1.8-4.4 ms; 0.1-0.4 % of waits late.

Decisions taken here (the twin's, where the sources are silent):

* A single-point or on-demand ``read`` returns the newest sample without waiting (a
  single-point read before the first clock after ``start`` waits for it in real time, at most
  its timeout); buffered reads are ``SimTask``'s; ``in_stream
  .total_samp_per_chan_acquired`` counts the sample clocks since ``start``.
* A wait returns at the first sample clock the task has not returned yet, by a wait *or a read*:
  a clock that came while the loop was busy and whose sample the loop's read already took is
  not waited for again (else the next read would repeat it). It is late when more than one clock
  passed since the last one returned. DAQmx's own rule for a read between waits is not in the
  sources read.
* A wait timeout is DAQmx -200284 (SAMPLES_NOT_YET_AVAILABLE); the code DAQmx uses there is not
  in the sources read.
"""
from __future__ import annotations

import os
import time
from typing import Any

from drivers.daqmx import protocol as ch
from sim_devices.twins.daqmx import nidaqmx_names
from sim_devices.twins.daqmx.board import (  # noqa: F401 - run_loopback_board: re-exported
    _F_GONE,
    _F_LATE,
    _F_OVERRUN,
    _F_OVERRUN_CODE,
    _F_UNDERFLOW,
    _F_UNDERFLOW_CODE,
    _FAULT_INDEX,
    SimDaq,
    run_loopback_board,
)
from sim_devices.twins.daqmx.nidaqmx_names import DaqError
from sim_devices.twins.daqmx.streams import stream_readers, stream_writers
from sim_devices.twins.daqmx.task import SimTask

#: a real-time wait polls this long with yields before it sleeps between polls, s
SPIN_S = 0.002
POLL_SLEEP_S = 50e-6


class SimNidaqmx:
    """A module-shaped stand-in for ``nidaqmx`` over a ``SimDaq`` board."""

    def __init__(self, board: SimDaq, *, realtime: bool = False) -> None:
        """Args:
            board: The board the tasks address.
            realtime: Waits follow the board's sample counter (another process ticks it);
                False: lockstep, waits never block.
        """
        self.board = board
        self.realtime = realtime
        self.constants = nidaqmx_names.constants
        self.errors = nidaqmx_names.errors
        self.stream_readers = stream_readers
        self.stream_writers = stream_writers
        self._n_tasks = 0
        f = board._faults()
        # faults requested before this API was attached are the board's past, not pending
        self._served = {"overrun": f[_F_OVERRUN], "underflow": f[_F_UNDERFLOW], "late": f[_F_LATE]}

    def Task(self, new_task_name: str = "") -> SimTask:  # noqa: N802 - nidaqmx's name
        """``nidaqmx.Task()``."""
        return SimTask(self, new_task_name)

    def close(self) -> None:
        """Release the board view of a real-time endpoint (the world's board is not unlinked)."""
        if self.realtime:
            self.board.close()

    def _check_gone(self, task_name: str) -> None:
        if self.board._fault_word(_F_GONE):
            raise DaqError("Device cannot be accessed. Possible causes: device is no longer present in the system",
                           ch.DEV_CANNOT_BE_ACCESSED, task_name)

    def _take(self, fault: str) -> int | None:
        """Serve one pending request of ``fault``: its DAQmx code (late: 0), or None."""
        board = self.board
        if board._fault_word(_FAULT_INDEX[fault]) <= self._served[fault]:
            return None
        self._served[fault] += 1
        if fault == "late":
            return 0
        raw = board._fault_word(_F_OVERRUN_CODE if fault == "overrun" else _F_UNDERFLOW_CODE)
        return raw - 2**32 if raw >= 2**31 else raw

    def _wait_beyond(self, count: int, timeout: float, task: SimTask) -> tuple[int, tuple[float, ...]]:
        """Poll the board until its sample counter passes ``count`` (at most ``timeout`` s)."""
        t_end = time.perf_counter() + timeout
        t_spin = time.perf_counter() + SPIN_S
        while True:
            got = self.board.sample()
            if got[0] > count:
                return got
            now = time.perf_counter()
            if now >= t_end:
                self._check_gone(task.name)
                raise DaqError(f"no sample clock within {timeout:g} s", ch.SAMPLES_NOT_YET_AVAILABLE, task.name)
            if now < t_spin:
                os.sched_yield()
            else:
                time.sleep(POLL_SLEEP_S)


def attach(spec: tuple[str, str, str]) -> SimNidaqmx:
    """The runtime's ``SimNidaqmx`` on the world's board: ``("daqmx_shm", block name, device)``.

    Raises:
        ValueError: Not a DAQ board spec, or the block is not a DAQ board.
        FileNotFoundError: No such block.
    """
    if not (isinstance(spec, tuple) and len(spec) == 3 and spec[0] == "daqmx_shm"):
        raise ValueError(f"spec {spec!r}: expected ('daqmx_shm', <block name>, <device>)")
    return SimNidaqmx(SimDaq.attach(spec[1], spec[2]), realtime=True)
