"""The DAQ twin's ``nidaqmx.stream_readers`` and ``nidaqmx.stream_writers``: the analog readers and
writers, with nidaqmx's signatures (``stream_readers/_analog_multi_channel_reader.py``,
``_analog_single_channel_reader.py``, ``_channel_reader_base.py``, and the writers' files):
``AnalogMultiChannelReader(task.in_stream).read_one_sample(data, timeout=10)`` and
``.read_many_sample(data, number_of_samples_per_channel=READ_ALL_AVAILABLE, timeout=10.0)``,
``AnalogSingleChannelReader`` alike, ``AnalogMultiChannelWriter(task.out_stream, auto_start=...)
.write_one_sample(data, timeout=10)``, ``AnalogSingleChannelWriter.write_one_sample(data, timeout=10)``.

As nidaqmx's, they fill (or take) the caller's float64 numpy arrays and check their shape when
``verify_array_shape`` is True (the default), raising ``DaqError`` with nidaqmx's code for it
(``DAQmxErrors.UNKNOWN``, -1); a one-sample write starts a task not running unless
``auto_start`` is False. What the twin's task does with the samples is ``SimTask``'s.

Decisions taken here:

* A one-sample read or write on a running on-demand or single-point task goes straight to the
  board (``SimTask._read_into`` / ``_write_values``): no list or array is made per call, as the
  10 kHz path needs; the shape check is one tuple compare.
* The one-sample calls test their checks inline (the shape, a closed task, a board gone) and
  call the raising check only when one fails: one call frame fewer per check per sample.
* Many-sample writes (output waveforms) are refused as ``SimTask.write`` refuses them.
"""
from __future__ import annotations

from types import SimpleNamespace
from typing import Any

from drivers.daqmx import protocol as ch
from sim_devices.twins.daqmx.nidaqmx_names import READ_ALL_AVAILABLE, DaqError
from sim_devices.twins.daqmx.board import _GONE_AT
from sim_devices.twins.daqmx.task import UNSET, SimTask


class _Base:
    def __init__(self, stream: Any) -> None:
        task = getattr(stream, "_task", None)
        if not isinstance(task, SimTask):
            raise DaqError(f"{stream!r}: expected a twin task's in_stream or out_stream", ch.INVALID_TASK)
        self._task: SimTask = task
        self.verify_array_shape = True

    def _verify(self, data: Any, shape: tuple[int, ...], verb: str) -> None:
        if self.verify_array_shape and getattr(data, "shape", None) != shape:
            raise DaqError(f"{verb} cannot be performed because the NumPy array passed into this function is not "
                           f"shaped correctly.\n\nShape of NumPy Array provided: {getattr(data, 'shape', None)}\n"
                           f"Shape of NumPy Array required: {shape}", ch.UNKNOWN, self._task.name)


class AnalogMultiChannelReader(_Base):
    """``nidaqmx.stream_readers.AnalogMultiChannelReader``."""

    def __init__(self, task_in_stream: Any) -> None:
        super().__init__(task_in_stream)

    def read_one_sample(self, data: Any, timeout: float = 10) -> None:
        """One sample per channel into ``data`` (a float64 array of shape (channels,)).

        Raises:
            DaqError: a misshapen array, or what the task's read raises.
        """
        t = self._task
        if self.verify_array_shape and getattr(data, "shape", None) != (len(t._chans),):
            self._verify(data, (len(t._chans),), "Read")  # raises
        t._read_into(data, timeout)

    def read_many_sample(self, data: Any, number_of_samples_per_channel: int = READ_ALL_AVAILABLE,
                         timeout: float = 10.0) -> int:
        """Samples into ``data`` (shape (channels, samples)); returns the samples read per channel.

        Raises:
            DaqError: a misshapen array, or what the task's read raises.
        """
        t, n = self._task, number_of_samples_per_channel
        if n != READ_ALL_AVAILABLE:
            self._verify(data, (len(t._chans), n), "Read")
        rows = t._samples(n, timeout)
        if n == READ_ALL_AVAILABLE:
            self._verify(data, (len(t._chans), len(rows)), "Read")
        for j, r in enumerate(rows):
            data[:, j] = r
        return len(rows)


class AnalogSingleChannelReader(_Base):
    """``nidaqmx.stream_readers.AnalogSingleChannelReader``."""

    def __init__(self, task_in_stream: Any) -> None:
        super().__init__(task_in_stream)

    def read_one_sample(self, timeout: float = 10) -> float:
        """One sample of the task's one channel.

        Raises:
            DaqError: what the task's read raises.
        """
        return float(self._task._samples(1, timeout)[0][0])

    def read_many_sample(self, data: Any, number_of_samples_per_channel: int = READ_ALL_AVAILABLE,
                         timeout: float = 10.0) -> int:
        """Samples into ``data`` (shape (samples,)); returns how many were read.

        Raises:
            DaqError: a misshapen array, or what the task's read raises.
        """
        n = number_of_samples_per_channel
        if n != READ_ALL_AVAILABLE:
            self._verify(data, (n,), "Read")
        rows = self._task._samples(n, timeout)
        if n == READ_ALL_AVAILABLE:
            self._verify(data, (len(rows),), "Read")
        for j, r in enumerate(rows):
            data[j] = r[0]
        return len(rows)


class _Writer(_Base):
    def __init__(self, task_out_stream: Any, auto_start: Any = UNSET) -> None:
        super().__init__(task_out_stream)
        self.auto_start = auto_start

    def _one(self, values: Any) -> int:
        t = self._task
        if t._closed or t._api.board._u32[_GONE_AT]:
            t._check()  # raises
        if t._direction != "ao":
            raise DaqError("Write failed: no output channels in this task", ch.WRITE_NO_OUTPUT_CHANS_IN_TASK, t.name)
        t._write_values(values, self.auto_start is UNSET or bool(self.auto_start))
        return 1


class AnalogMultiChannelWriter(_Writer):
    """``nidaqmx.stream_writers.AnalogMultiChannelWriter``."""

    def write_one_sample(self, data: Any, timeout: float = 10) -> int:
        """One sample per channel from ``data`` (a float64 array of shape (channels,)); returns 1.

        Raises:
            DaqError: a misshapen array, or what the task's write raises.
        """
        if self.verify_array_shape and getattr(data, "shape", None) != (len(self._task._chans),):
            self._verify(data, (len(self._task._chans),), "Write")  # raises
        return self._one(data)


class AnalogSingleChannelWriter(_Writer):
    """``nidaqmx.stream_writers.AnalogSingleChannelWriter``."""

    def write_one_sample(self, data: float, timeout: float = 10) -> int:
        """One sample of the task's one channel; returns 1.

        Raises:
            DaqError: what the task's write raises.
        """
        return self._one((float(data),))


stream_readers = SimpleNamespace(AnalogMultiChannelReader=AnalogMultiChannelReader,
                                 AnalogSingleChannelReader=AnalogSingleChannelReader)
stream_writers = SimpleNamespace(AnalogMultiChannelWriter=AnalogMultiChannelWriter,
                                 AnalogSingleChannelWriter=AnalogSingleChannelWriter)
