"""``SimTask``: the DAQ twin's ``nidaqmx.Task``, with its channel collections, timing, streams,
triggers and ``control``, over the twin's board (``SimNidaqmx.board``).

What it serves, with nidaqmx's signatures (``generated/nidaqmx/task/_task.py``, ``_timing.py``,
``_in_stream.py``, ``_out_stream.py``, the channel collections, ``triggering/_start_trigger.py``):
``with Task() as task``; ``add_ai_voltage_chan`` / ``add_ao_voltage_chan`` with one channel, a
list (``Dev1/ai0, Dev1/ai2``) or a range (``Dev1/ai0:1``); ``channel_names``,
``number_of_channels``; on-demand I/O (no timing), ``cfg_samp_clk_timing`` with FINITE, CONTINUOUS
or HW_TIMED_SINGLE_POINT; ``read`` with nidaqmx's shapes (no count: a float for one channel, a
list of one per channel for several; a count, ``READ_ALL_AVAILABLE`` included: a list per
channel); ``write`` of a scalar, a list or a numpy array; ``start``, ``stop``, ``close``,
``control(TaskMode...)``, ``is_task_done``, ``wait_until_done``; ``in_stream``
(``total_samp_per_chan_acquired``, ``avail_samp_per_chan``, ``read_all_avail_samp``) and
``out_stream`` (``total_samp_per_chan_generated``), which the stream readers and writers take
(``sim_devices.twins.daqmx.streams``); ``triggers.start_trigger``; and DAQmx's
``wait_for_next_sample_clock`` (which nidaqmx lacks: ``drivers.daqmx.device``).

Decisions taken here (the twin's, where the sources are silent):

* One clock: every timed task samples at the board's sample clock (the world's step) whatever
  ``rate`` it asks; ``timing.samp_clk_rate`` reports the rate asked, coerced to the timebase.
* A buffered (finite, continuous) input task reads the board's ring: the sample clocks since
  its start, at most ``board.RING`` behind (else -200279, as an overwritten DAQmx buffer). In
  lockstep (``realtime`` False) nothing waits: samples that have not come are -200284 at once.
* An on-demand read converts "now": the board's newest sample; an on-demand write is applied at
  once. Both take one sample per channel; more is -200622 (INVALID_NUM_SAMPS_TO_WRITE) for a
  write and -200284 for a read (assumed codes).
* Buffered output (a finite or continuous AO waveform) is not modelled: refused at
  ``cfg_samp_clk_timing`` with -200077, naming it. Outputs are on-demand or HW-timed single point.
* ``is_task_done``: True for a task not running and for a finite one that has all its samples;
  ``wait_until_done`` on a task that never completes by itself (continuous, HW-timed single
  point, running) raises -200560 at once instead of waiting out its timeout.
* A digital-edge start trigger is kept (``trig_type``, ``dig_edge_src``) and the task starts at
  ``start()``: with one board clock, a start shared between tasks changes nothing the twin shows.
* The one-sample read and write (the stream reader's and writer's, 10 kHz in seed 003) test a
  running, open task and the board's fault words inline, one word each, and run the raising
  checks only when a test fails: the same refusals in the same order. A write quantises inline
  without the clip (the value was range-checked just before: NaN cannot pass): the same bits.
* A name given to ``add_*_chan`` names a single channel; for several, ``name0``, ``name1`` ...
  (nidaqmx's rule for a list was not read); without one, a channel is named by its physical name.
"""
from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

import numpy as np

from drivers.daqmx import protocol as ch
from sim_devices.twins.daqmx.board import (
    _CODES,
    _COUNT,
    _GONE_AT,
    _OVERRUN_AT,
    _PERIOD_AT,
    _UNDERFLOW_AT,
    _SAMPLE,
    _SAMPLES,
    _WORLD,
    AI_RANGE_V,
    AO_RANGE_V,
    N_AI,
    _channel_index,
    _quantise,
    _seq_read,
)
from sim_devices.twins.daqmx.nidaqmx_names import READ_ALL_AVAILABLE, AcquisitionType, DaqError, TaskMode
from sim_devices.twins.daqmx.task_parts import (
    _FINITE,
    _HWTSP,
    UNSET,
    _AIChannels,
    _AOChannels,
    _Chan,
    _InStream,
    _OutStream,
    _StartTrigger,
    _Timing,
)

#: the modes whose reads take the newest sample (on demand: None)
_ONE_POINT = (None, _HWTSP)


class SimTask:
    """``nidaqmx.Task`` on the twin's board (made by ``SimNidaqmx.Task``)."""

    def __init__(self, api: Any, new_task_name: str = "") -> None:
        """A task on ``api`` (the ``SimNidaqmx`` that made it: its board, faults and waits)."""
        api._check_gone("")
        api._n_tasks += 1
        self._api = api
        self.name = new_task_name or f"_unnamedTask<{api._n_tasks - 1}>"
        self.ai_channels = _AIChannels(self, "ai", AI_RANGE_V)
        self.ao_channels = _AOChannels(self, "ao", AO_RANGE_V)
        self.timing = _Timing(self)
        self.in_stream = _InStream(self)
        self.out_stream = _OutStream(self)
        self.triggers = SimpleNamespace(start_trigger=_StartTrigger(self))
        self._chans: list[_Chan] = []
        self._ranges: list[tuple[int, float, float, float]] = []  # (board index, min V, max V, span V) per channel
        self._ai_span = N_AI
        self._sample_body = _SAMPLE  # what SimDaq.sample(self._ai_span) unpacks
        self._direction: str | None = None
        self._mode: int | None = None  # None: on demand
        self._start_count: int | None = None
        self._delivered: int | None = None  # the newest sample clock a wait or a read returned
        self._consumed = 0  # samples a buffered read took since start
        self._generated = 0
        self._closed = False
        #: test-only: calls of ``read`` and ``write`` (the per-call-allocating API), by name
        self.sim_calls = {"read": 0, "write": 0}

    def __enter__(self) -> SimTask:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    @property
    def channel_names(self) -> list[str]:
        """The virtual channels' names, in the order they were added."""
        return [c.name for c in self._chans]

    @property
    def number_of_channels(self) -> int:
        """How many virtual channels the task holds."""
        return len(self._chans)

    def _check(self) -> None:
        if self._closed:
            raise DaqError("Task specified is invalid or does not exist (it was closed)", ch.INVALID_TASK, self.name)
        self._api._check_gone(self.name)

    def _add(self, direction: str, physical: str, name: str, lo: float, hi: float,
             limits: tuple[float, float]) -> list[_Chan]:
        self._check()
        if self._direction not in (None, direction):
            raise DaqError("a task holds inputs or outputs, not both", ch.INVALID_ATTRIBUTE_VALUE, self.name)
        try:
            names = ch.expand_channels(physical)
        except ValueError as err:
            raise DaqError(str(err), ch.PHYSICAL_CHAN_DOES_NOT_EXIST, self.name) from err
        idx = [_channel_index(n, direction, self._api.board.device) for n in names]
        if not lo < hi:
            raise DaqError(f"Minimum {lo!r} is not less than maximum {hi!r}", ch.MIN_NOT_LESS_THAN_MAX, self.name)
        if lo < limits[0] or hi > limits[1]:
            raise DaqError(f"range [{lo!r}, {hi!r}] V: the device supports [{limits[0]}, {limits[1]}] V",
                           ch.INVALID_ATTRIBUTE_VALUE, self.name)
        dev = self._api.board.device
        new = []
        for j, (n, k) in enumerate(zip(names, idx)):
            full = n if "/" in n else ch.physical_channel(dev, n)
            label = (name if len(names) == 1 else f"{name}{j}") if name else full
            new.append(_Chan(index=k, name=label, min_val=float(lo), max_val=float(hi), physical=full))
        self._direction = direction
        self._chans.extend(new)
        self._ranges = [(c.index, c.min_val, c.max_val, c.max_val - c.min_val) for c in self._chans]
        self._ai_span = max(c.index for c in self._chans) + 1  # the inputs a read unpacks (SimDaq.sample)
        self._sample_body = _SAMPLES[self._ai_span] if 0 < self._ai_span < N_AI else _SAMPLE
        return new

    # -- state ----------------------------------------------------------------------------------
    def start(self) -> None:
        """``Task.start``."""
        self._check()
        if not self._chans:
            raise DaqError("the task has no channels to start", ch.INVALID_ATTRIBUTE_VALUE, self.name)
        if self._start_count is None:
            self._start_count = self._api.board.sample_count
            self._delivered = self._start_count
            self._consumed = 0

    def stop(self) -> None:
        """``Task.stop``."""
        self._check()
        self._start_count = None

    def close(self) -> None:
        """``Task.close`` (the task is unusable afterwards; closing twice does nothing)."""
        if self._closed:
            return
        self._api._check_gone(self.name)
        self._closed = True
        self._start_count = None

    def control(self, action: Any) -> None:
        """``Task.control(TaskMode...)``: start, stop and abort act; verify, commit, (un)reserve check."""
        self._check()
        a = int(getattr(action, "value", action))
        if a == TaskMode.TASK_START.value:
            self.start()
        elif a in (TaskMode.TASK_STOP.value, TaskMode.TASK_ABORT.value):
            self.stop()
        elif a not in {m.value for m in TaskMode}:
            raise DaqError(f"action = {action!r}: expected a TaskMode", ch.INVALID_ATTRIBUTE_VALUE, self.name)
        elif not self._chans:
            raise DaqError("the task has no channels", ch.INVALID_ATTRIBUTE_VALUE, self.name)

    def _acquired(self) -> int:
        if self._start_count is None:
            return 0
        n = self._api.board.sample_count - self._start_count
        return min(n, self.timing.samp_quant_samp_per_chan) if self._mode == _FINITE else n

    def is_task_done(self) -> bool:
        """``Task.is_task_done``: not running, or a finite task with all its samples."""
        self._check()
        if self._start_count is None:
            return True
        return self._mode == _FINITE and self._acquired() >= self.timing.samp_quant_samp_per_chan

    def wait_until_done(self, timeout: float = 10.0) -> None:
        """``Task.wait_until_done``: until a finite task has its samples (at most ``timeout`` s)."""
        self._check()
        if self.is_task_done():
            return
        if self._mode != _FINITE:
            raise DaqError("Wait Until Done did not indicate all samples were acquired: a running "
                           f"{'on-demand' if self._mode is None else AcquisitionType(self._mode).name} task never "
                           f"completes by itself", ch.WAIT_UNTIL_DONE_DOES_NOT_INDICATE_DONE, self.name)
        self._poll(lambda: self._acquired() >= self.timing.samp_quant_samp_per_chan, timeout,
                   ch.WAIT_UNTIL_DONE_DOES_NOT_INDICATE_DONE, "the finite task was not done")

    def _poll(self, done: Callable[[], bool], timeout: float, code: int, what: str) -> None:
        """Until ``done()`` (real time: the board's clock advances in another thread or process)."""
        if not self._api.realtime:
            if not done():
                raise DaqError(f"{what}: in lockstep the board ticks between calls, never during one", code, self.name)
            return
        bound = math.inf if timeout < 0 else timeout  # WAIT_INFINITELY
        t_end = time.perf_counter() + bound
        while not done():
            self._api._check_gone(self.name)
            if time.perf_counter() >= t_end:
                raise DaqError(f"{what} within {timeout:g} s", code, self.name)
            os.sched_yield()

    # -- input ----------------------------------------------------------------------------------
    def _running_input(self) -> None:
        self._check()
        if self._direction != "ai":
            raise DaqError("Read failed: no input channels in this task", ch.READ_NO_INPUT_CHANS_IN_TASK, self.name)
        if self._start_count is None:
            self.start()  # DAQmx starts a measurement task that is read before it is started
        code = self._api._take("overrun")
        if code is not None:
            raise DaqError("Read did not complete before the arrival of the next sample clock", code, self.name)

    def _newest(self, timeout: float) -> tuple[float, ...]:
        """The board's newest AI volts for an on-demand or single-point read (real time: after start)."""
        api = self._api
        board = api.board
        count, ai = _seq_read(board._buf, board._u32, _WORLD, self._sample_body, _COUNT)  # board.sample(self._ai_span)
        period = board._u64[_PERIOD_AT]
        if period and board._hidden(count, period):  # published ahead of its clock edge: not yet
            count, ai = board.sample(self._ai_span)
        if count == self._start_count and api.realtime and self._mode == _HWTSP:
            count, ai = api._wait_beyond(self._start_count, timeout, self)
        if count > self._delivered:  # type: ignore[operator] - set by start(), which every read runs first
            self._delivered = count
        return ai

    def _samples(self, n: Any, timeout: float) -> list[list[float]]:
        """``n`` samples per channel, as rows (one per sample clock) of quantised volts."""
        self._running_input()
        if self._mode in (None, _HWTSP):
            if n not in (UNSET, None, 1, READ_ALL_AVAILABLE):
                raise DaqError(f"number_of_samples_per_channel = {n!r}: an on-demand or single-point task reads one "
                               f"sample per channel", ch.SAMPLES_NOT_YET_AVAILABLE, self.name)
            ai = self._newest(timeout)
            return [[_quantise(ai[c.index], c.min_val, c.max_val) for c in self._chans]]
        assert self._start_count is not None
        finite = self._mode == _FINITE
        total = self.timing.samp_quant_samp_per_chan
        if n in (UNSET, None):
            n = 1
        elif n == READ_ALL_AVAILABLE:
            n = total - self._consumed if finite and not self.in_stream.read_all_avail_samp else \
                self._acquired() - self._consumed
        if not (isinstance(n, int) and n >= 0):
            raise DaqError(f"number_of_samples_per_channel = {n!r}: expected a count or READ_ALL_AVAILABLE",
                           ch.INVALID_ATTRIBUTE_VALUE, self.name)
        if finite and self._consumed + n > total:
            raise DaqError(f"{n} samples asked of a finite task with {total - self._consumed} left",
                           ch.SAMPLES_NOT_YET_AVAILABLE, self.name)
        self._poll(lambda: self._acquired() - self._consumed >= n, timeout, ch.SAMPLES_NOT_YET_AVAILABLE,
                   f"{n} samples per channel were not acquired")
        first = self._start_count + self._consumed + 1
        try:
            rows = self._api.board.history(first, first + n - 1) if n else []
        except DaqError as err:
            raise DaqError(str(err).split("\n")[0], err.error_code, self.name) from None
        self._consumed += n
        return [[_quantise(r[c.index], c.min_val, c.max_val) for c in self._chans] for r in rows]

    def read(self, number_of_samples_per_channel: Any = UNSET, timeout: float = 10.0) -> Any:
        """``Task.read``: without a count one sample (a float, or a list over several channels);
        with one (``READ_ALL_AVAILABLE`` too) a list of samples per channel (a list of lists)."""
        self.sim_calls["read"] += 1
        rows = self._samples(number_of_samples_per_channel, timeout)
        unset = number_of_samples_per_channel is UNSET or number_of_samples_per_channel is None
        if len(self._chans) > 1:
            return list(rows[0]) if unset else [[r[i] for r in rows] for i in range(len(self._chans))]
        return rows[0][0] if unset else [r[0] for r in rows]

    def _read_into(self, data: Any, timeout: float) -> None:
        """One sample per channel into ``data`` (the stream reader's ``read_one_sample``)."""
        api = self._api
        u32 = api.board._u32
        # a running input task with no fault pending passes _running_input's checks, which read
        # one board word each: tested here as words; anything else runs them (and raises there)
        if (self._closed or u32[_GONE_AT] or self._direction != "ai" or self._start_count is None
                or u32[_OVERRUN_AT] > api._served["overrun"]):
            self._running_input()
        if self._mode in _ONE_POINT:
            ai = self._newest(timeout)
            i = 0
            for k, lo, hi, span in self._ranges:  # _quantise inlined (the same operations, so the same bits)
                v = ai[k]
                if v != v:  # NaN
                    v = lo
                # min(max(v, lo), hi) as the comparisons the builtins make (the second argument
                # only when strictly past the first): the same float, without two calls
                if lo > v:  # noqa: PLR1730
                    v = lo
                if hi < v:  # noqa: PLR1730
                    v = hi
                data[i] = lo + round((v - lo) / span * _CODES) * span / _CODES
                i += 1
            return
        data[:] = self._samples(1, timeout)[0]

    # -- output ---------------------------------------------------------------------------------
    def write(self, data: Any, auto_start: Any = UNSET, timeout: float = 10.0) -> int:
        """``Task.write``: one sample per channel (a scalar for one channel; a list, array or
        ``[[v0], [v1]]`` for several); returns the samples written per channel (1)."""
        self._check()
        self.sim_calls["write"] += 1
        if self._direction != "ao":
            raise DaqError("Write failed: no output channels in this task", ch.WRITE_NO_OUTPUT_CHANS_IN_TASK, self.name)
        arr = np.asarray(data, dtype=np.float64)
        n_ch = len(self._chans)
        if arr.ndim == 0 or (arr.ndim == 1 and n_ch == 1):
            arr = arr.reshape(1, -1)
        elif arr.ndim == 1:
            arr = arr.reshape(-1, 1)
        if arr.ndim != 2 or arr.shape[0] != n_ch:
            raise DaqError(f"Write cannot be performed: data of shape {np.shape(data)} for {n_ch} channels",
                           ch.WRITE_NUM_CHANS_MISMATCH, self.name)
        if arr.shape[1] != 1:
            raise DaqError(f"{arr.shape[1]} samples per channel: this twin writes one (on-demand or HW-timed single "
                           f"point)", ch.INVALID_NUM_SAMPS_TO_WRITE, self.name)
        self._write_values(arr[:, 0], auto_start is UNSET or bool(auto_start))
        return 1

    def _write_values(self, values: Any, auto_start: bool) -> None:
        """Apply one sample per channel (volts), refusing any outside its channel's range."""
        values = values.tolist() if hasattr(values, "tolist") else values  # numpy scalars compare slowly
        if self._start_count is None and self._mode is not None:
            if not auto_start:
                raise DaqError("the task is not running and auto_start is False", ch.INVALID_ATTRIBUTE_VALUE, self.name)
            self.start()
        api = self._api
        board = api.board
        if board._u32[_UNDERFLOW_AT] > api._served["underflow"]:  # _take's own test, before it counts one served
            code = api._take("underflow")
            raise DaqError("Write did not complete before the arrival of the next sample clock", code, self.name)
        ranges = self._ranges
        for c, (_, lo, hi, _), v in zip(self._chans, ranges, values):
            if not lo <= v <= hi:
                raise DaqError(f"Attempted writing analog data that is too large or too small: {float(v)!r} V outside "
                               f"[{c.min_val}, {c.max_val}] V on {c.physical}", ch.INVALID_AO_DATA_WRITE, self.name)
        for (k, lo, hi, span), v in zip(ranges, values):
            # _quantise of a value inside [lo, hi] (checked above: NaN is not): its clip and NaN
            # rail change nothing, and span is its (hi - lo), so the same operations, the same bits
            board._write_ao(k, lo + round((v - lo) / span * _CODES) * span / _CODES)
        self._generated += 1

    def wait_for_next_sample_clock(self, timeout: float = 10.0) -> bool:
        """``DAQmxWaitForNextSampleClock``: returns at the first sample clock this task has not
        returned yet (by a wait or a read), True when more than one passed since the last."""
        self._check()
        if self._start_count is None or self._delivered is None or self._mode != _HWTSP:
            raise DaqError("wait for next sample clock needs a running hardware-timed single-point task",
                           ch.WAIT_FOR_NEXT_SAMP_CLK_NOT_SUPPORTED, self.name)
        forced = self._api._take("late") is not None
        if not self._api.realtime:
            return forced  # lockstep: the loop is on a virtual clock, never behind the board
        count = self._api.board.sample_count
        if count <= self._delivered:
            count = self._api._wait_beyond(self._delivered, timeout, self)[0]
        late = count - self._delivered > 1
        self._delivered = count
        return late or forced
