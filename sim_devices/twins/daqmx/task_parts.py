"""The parts of the DAQ twin's ``SimTask`` that nidaqmx hangs off a task: the channel collections,
``timing``, ``in_stream``, ``out_stream`` and ``triggers.start_trigger``, with nidaqmx's
signatures (``generated/nidaqmx/task/_timing.py``, ``_in_stream.py``, ``_out_stream.py``, the
channel collections, ``triggering/_start_trigger.py``). Each holds its task and leaves the
state to it (``sim_devices.twins.daqmx.task``, where the decisions are).
"""
from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

from drivers.daqmx import protocol as ch
from sim_devices.twins.daqmx.board import _GONE_AT
from sim_devices.twins.daqmx.nidaqmx_names import (
    AcquisitionType,
    DaqError,
    Edge,
    TerminalConfiguration,
    TriggerType,
    VoltageUnits,
    mode_value,
)

_HWTSP = AcquisitionType.HW_TIMED_SINGLE_POINT.value
_FINITE = AcquisitionType.FINITE.value
_CONTINUOUS = AcquisitionType.CONTINUOUS.value


class _Unset:
    """nidaqmx's ``NUM_SAMPLES_UNSET`` / ``AUTO_START_UNSET``: an argument not given."""

    def __repr__(self) -> str:
        return "<unset>"


UNSET: Any = _Unset()


class _Chan(SimpleNamespace):
    """A virtual channel: its board index, name, physical channel and range, V."""


class _Channels:
    def __init__(self, task: Any, direction: str, limits: tuple[float, float]) -> None:
        self._task, self._direction, self._limits = task, direction, limits

    def _add(self, physical_channel: str, name: str, lo: float, hi: float) -> _Chan:
        chans = self._task._add(self._direction, physical_channel, name, lo, hi, self._limits)
        return chans[0] if len(chans) == 1 else SimpleNamespace(channels=chans, name=", ".join(c.name for c in chans))

    @property
    def channel_names(self) -> list[str]:
        """The task's channels of this collection, in order."""
        return [c.name for c in self._task._chans]


class _AIChannels(_Channels):
    def add_ai_voltage_chan(self, physical_channel: str, name_to_assign_to_channel: str = "",
                            terminal_config: Any = TerminalConfiguration.DEFAULT, min_val: float = -5.0,
                            max_val: float = 5.0, units: Any = VoltageUnits.VOLTS, custom_scale_name: str = "") -> Any:
        """``AIChannelCollection.add_ai_voltage_chan``: voltage inputs (one, a list or a range)."""
        return self._add(physical_channel, name_to_assign_to_channel, min_val, max_val)


class _AOChannels(_Channels):
    def add_ao_voltage_chan(self, physical_channel: str, name_to_assign_to_channel: str = "", min_val: float = -10.0,
                            max_val: float = 10.0, units: Any = VoltageUnits.VOLTS, custom_scale_name: str = "") -> Any:
        """``AOChannelCollection.add_ao_voltage_chan``: voltage outputs (one, a list or a range)."""
        return self._add(physical_channel, name_to_assign_to_channel, min_val, max_val)


class _Timing:
    def __init__(self, task: Any) -> None:
        self._task = task
        self.samp_clk_rate = 0.0
        self.samp_clk_src = ""
        self.samp_quant_samp_mode: Any = None
        self.samp_quant_samp_per_chan = 0

    def cfg_samp_clk_timing(self, rate: float, source: str = "", active_edge: Any = Edge.RISING,
                            sample_mode: Any = AcquisitionType.FINITE, samps_per_chan: int = 1000) -> None:
        """``Timing.cfg_samp_clk_timing``: finite, continuous or hardware-timed single point."""
        t = self._task
        t._check()
        mode = mode_value(sample_mode)
        if mode not in (_HWTSP, _FINITE, _CONTINUOUS):
            raise DaqError(f"sample_mode = {sample_mode!r}: expected an AcquisitionType", ch.INVALID_ATTRIBUTE_VALUE,
                           t.name)
        if t._direction == "ao" and mode != _HWTSP:
            raise DaqError(f"sample_mode = {sample_mode!r} on an output task: this twin generates on demand or "
                           f"HW_TIMED_SINGLE_POINT only (no output waveforms)", ch.INVALID_ATTRIBUTE_VALUE, t.name)
        if not (isinstance(rate, (int, float)) and math.isfinite(rate) and 0 < rate <= ch.TIMEBASE_HZ / 2):
            raise DaqError(f"Requested sample clock rate {rate!r} is invalid", ch.INVALID_ATTRIBUTE_VALUE, t.name)
        if source not in ("", ch.sample_clock_terminal(t._api.board.device)):
            raise DaqError(f"sample clock source {source!r}: this twin knows the onboard clock and "
                           f"{ch.sample_clock_terminal(t._api.board.device)!r}", ch.INVALID_ATTRIBUTE_VALUE, t.name)
        if mode == _FINITE and not (isinstance(samps_per_chan, int) and samps_per_chan >= 1):
            raise DaqError(f"samps_per_chan = {samps_per_chan!r}: expected a count >= 1 for a finite task",
                           ch.INVALID_ATTRIBUTE_VALUE, t.name)
        self.samp_clk_rate = ch.coerce_rate(float(rate))
        self.samp_clk_src = source
        self.samp_quant_samp_mode = AcquisitionType(mode)
        self.samp_quant_samp_per_chan = int(samps_per_chan)
        t._mode = mode


class _InStream:
    def __init__(self, task: Any) -> None:
        self._task = task
        self.read_all_avail_samp = False

    @property
    def total_samp_per_chan_acquired(self) -> int:
        """Sample clocks since the task started (a finite task stops counting at its samples)."""
        t = self._task
        if t._closed or t._api.board._u32[_GONE_AT]:  # _check's tests inline: read every tick
            t._check()  # raises
        return t._acquired()

    @property
    def avail_samp_per_chan(self) -> int:
        """Samples acquired and not read yet (1 for a running on-demand or single-point task)."""
        t = self._task
        t._check()
        if t._start_count is None:
            return 0
        if t._mode in (_FINITE, _CONTINUOUS):
            return t._acquired() - t._consumed
        return 1


class _OutStream:
    def __init__(self, task: Any) -> None:
        self._task = task

    @property
    def total_samp_per_chan_generated(self) -> int:
        """Samples written per channel since the task was made."""
        self._task._check()
        return self._task._generated


class _StartTrigger:
    def __init__(self, task: Any) -> None:
        self._task = task
        self.trig_type: Any = TriggerType.NONE
        self.dig_edge_src = ""
        self.dig_edge_edge: Any = Edge.RISING

    def cfg_dig_edge_start_trig(self, trigger_source: str, trigger_edge: Any = Edge.RISING) -> None:
        """``StartTrigger.cfg_dig_edge_start_trig``: a terminal of this device (``/Dev1/ai/StartTrigger``)."""
        t = self._task
        t._check()
        if not (isinstance(trigger_source, str) and trigger_source.startswith(f"/{t._api.board.device}/")):
            raise DaqError(f"trigger_source = {trigger_source!r}: expected a terminal of "
                           f"{t._api.board.device} (/{t._api.board.device}/ai/StartTrigger)", ch.INVALID_ATTRIBUTE_VALUE,
                           t.name)
        self.trig_type, self.dig_edge_src, self.dig_edge_edge = TriggerType.DIGITAL_EDGE, trigger_source, trigger_edge

    def disable_start_trig(self) -> None:
        """``StartTrigger.disable_start_trig``."""
        self._task._check()
        self.trig_type, self.dig_edge_src = TriggerType.NONE, ""
