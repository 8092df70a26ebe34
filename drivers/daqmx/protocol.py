"""What the DAQmx driver and its twin share (the kind's ``protocol.py``): the URL, physical
channel and terminal names, the linear scales between volts and SI units, the ADC's rail, and
the DAQmx error codes the driver tells apart. Pure: nothing here imports nidaqmx.

Sources:

* nidaqmx-python (``ni/nidaqmx-python``): ``generated/nidaqmx/error_codes.py`` (``DAQmxErrors``,
  ``DAQmxWarnings``: every code below), ``generated/nidaqmx/errors.py`` (``DaqError(message,
  error_code, task_name='')`` with ``.error_code``), ``generated/nidaqmx/constants.py``
  (``AcquisitionType.HW_TIMED_SINGLE_POINT = 12522``), ``generated/nidaqmx/task/_task.py``
  (``Task.read``: one sample of N channels without ``number_of_samples_per_channel`` is a list of N
  floats; ``Task.write``: a scalar for one channel), the channel collections
  (``add_ai_voltage_chan(physical_channel, name_to_assign_to_channel, terminal_config, min_val,
  max_val, units, custom_scale_name)``, ``add_ao_voltage_chan(physical_channel, ..., min_val,
  max_val, ...)``) and ``task/_timing.py`` (``cfg_samp_clk_timing(rate, source, active_edge,
  sample_mode, samps_per_chan)``, ``samp_clk_rate``).
* The DAQmx C API's ``DAQmxWaitForNextSampleClock(taskHandle, timeout, *isLate)`` (its binding in
  the ``ni-daqmx-sys`` crate, docs.rs); nidaqmx-python does NOT expose it: neither
  ``task/_task.py`` nor ``_base_interpreter.py`` has a ``wait_for_next_sample_clock`` (read at
  the commits the search index holds), so the driver calls the C function itself on hardware
  (``drivers.daqmx.device``).
* The error texts of -209800..-209802 (a read / write / wait that did not keep up with the sample
  clock): NI's "NI-DAQmx Driver Error Codes" list (web.mst.edu copy).
* ``SAMPLES_NOT_YET_AVAILABLE = -200284`` and ``INVALID_AO_DATA_WRITE = -200561``: also named in
  ni/grpc-device's DAQmx tests.

Decisions taken here:

* A device name is letters, digits and underscores (``Dev1``, ``PXI1Slot2``, ``cDAQ1Mod1``):
  what NI MAX accepts for a name is not documented in the sources read (assumed).
* An analog input is "at its rail" within ``RAIL_LSBS`` codes of the configured range's ends
  (assumed: a 16-bit ADC over the channel's range, as an M/X-series card with the range asked
  for; a card whose gain stage gives a wider range than asked clips later, so this check also
  catches a signal at the asked-for limit, which is what the rig's scale was chosen for).
* The sample clock's rate is coerced to ``TIMEBASE_HZ / divisor`` (assumed: the M-series 20 MHz
  timebase; the twin reports that rate as ``timing.samp_clk_rate`` and the driver refuses a rate
  the timebase cannot make, since the loop's period must be the DAQ's).
"""
from __future__ import annotations

import math
import re
import urllib.parse
from dataclasses import dataclass
from typing import Any

URL_FORM = "daqmx://<device>, e.g. daqmx://Dev1"
_DEVICE_RE = re.compile(r"^[A-Za-z0-9_]+$")
_AI_RE = re.compile(r"^ai([0-9]{1,2})$")
_AO_RE = re.compile(r"^ao([0-9])$")
_RANGE_RE = re.compile(r"^(.*?)([0-9]+)$")

#: ADC and DAC resolution of the card (assumed: NI M/X-series, 16 bits)
ADC_BITS = 16
#: a reading this many ADC codes from a range end is at its rail
RAIL_LSBS = 2
#: the sample clock timebase, Hz (assumed: M-series 20 MHz)
TIMEBASE_HZ = 20.0e6

# -- DAQmx error codes (DAQmxErrors in nidaqmx's error_codes.py) -----------------------------------
READ_NOT_COMPLETE_BEFORE_SAMP_CLK = -209800
WRITE_NOT_COMPLETE_BEFORE_SAMP_CLK = -209801
WAIT_FOR_NEXT_SAMP_CLK_DETECTED_MISSED_SAMP_CLK = -209802
WAIT_FOR_NEXT_SAMP_CLK_DETECTED_3_OR_MORE_SAMP_CLKS = -209803
WAIT_FOR_NEXT_SAMPLE_CLOCK_OR_READ_DETECTED_3_OR_MORE_MISSED_SAMP_CLKS = -201027
AI_OVERRUN = -201319
ADC_OVERRUN = -200019
DAC_UNDERFLOW = -200018
DEV_CANNOT_BE_ACCESSED = -201003
DEVICE_REMOVED = -200045
SAMPLES_NOT_YET_AVAILABLE = -200284
INVALID_AO_DATA_WRITE = -200561
PHYSICAL_CHAN_DOES_NOT_EXIST = -200170
MIN_NOT_LESS_THAN_MAX = -200082
INVALID_ATTRIBUTE_VALUE = -200077
INVALID_DEVICE_ID = -200220
INVALID_TASK = -200088
WAIT_FOR_NEXT_SAMP_CLK_NOT_SUPPORTED = -200863
SAMPLES_NO_LONGER_AVAILABLE = -200279
READ_NO_INPUT_CHANS_IN_TASK = -200460
WRITE_NO_OUTPUT_CHANS_IN_TASK = -200459
WAIT_UNTIL_DONE_DOES_NOT_INDICATE_DONE = -200560
WRITE_NUM_CHANS_MISMATCH = -200524
INVALID_NUM_SAMPS_TO_WRITE = -200622
#: nidaqmx's own code for a stream reader's or writer's array of the wrong shape (``DAQmxErrors.UNKNOWN``)
UNKNOWN = -1

#: code -> (DAQmxErrors name, what it means here)
CODES: dict[int, tuple[str, str]] = {
    READ_NOT_COMPLETE_BEFORE_SAMP_CLK: ("READ_NOT_COMPLETE_BEFORE_SAMP_CLK",
                                        "the read did not complete before the next sample clock (AI overrun in HW-timed single point)"),
    WRITE_NOT_COMPLETE_BEFORE_SAMP_CLK: ("WRITE_NOT_COMPLETE_BEFORE_SAMP_CLK",
                                         "the write did not complete before the next sample clock (AO underflow in HW-timed single point)"),
    WAIT_FOR_NEXT_SAMP_CLK_DETECTED_MISSED_SAMP_CLK: ("WAIT_FOR_NEXT_SAMP_CLK_DETECTED_MISSED_SAMP_CLK",
                                                      "one or more sample clocks missed since the last wait"),
    WAIT_FOR_NEXT_SAMP_CLK_DETECTED_3_OR_MORE_SAMP_CLKS: ("WAIT_FOR_NEXT_SAMP_CLK_DETECTED_3_OR_MORE_SAMP_CLKS",
                                                          "three or more sample clocks missed since the last wait"),
    WAIT_FOR_NEXT_SAMPLE_CLOCK_OR_READ_DETECTED_3_OR_MORE_MISSED_SAMP_CLKS: (
        "WAIT_FOR_NEXT_SAMPLE_CLOCK_OR_READ_DETECTED_3_OR_MORE_MISSED_SAMP_CLKS", "three or more sample clocks missed"),
    AI_OVERRUN: ("AI_OVERRUN", "analog input overrun"),
    ADC_OVERRUN: ("ADC_OVERRUN", "ADC conversion before the prior one completed"),
    DAC_UNDERFLOW: ("DAC_UNDERFLOW", "DAC conversion before its data was available"),
    DEV_CANNOT_BE_ACCESSED: ("DEV_CANNOT_BE_ACCESSED", "the device cannot be accessed: removed, unpowered or its driver gone"),
    DEVICE_REMOVED: ("DEVICE_REMOVED", "the device was removed"),
    SAMPLES_NOT_YET_AVAILABLE: ("SAMPLES_NOT_YET_AVAILABLE", "no sample within the timeout"),
    INVALID_AO_DATA_WRITE: ("INVALID_AO_DATA_WRITE", "an analog output value outside the channel's range"),
    PHYSICAL_CHAN_DOES_NOT_EXIST: ("PHYSICAL_CHAN_DOES_NOT_EXIST", "no such physical channel on the device"),
    MIN_NOT_LESS_THAN_MAX: ("MIN_NOT_LESS_THAN_MAX", "a channel's minimum is not below its maximum"),
    INVALID_ATTRIBUTE_VALUE: ("INVALID_ATTRIBUTE_VALUE", "a value the device does not support"),
    INVALID_DEVICE_ID: ("INVALID_DEVICE_ID", "no device of that name"),
    INVALID_TASK: ("INVALID_TASK", "the task was cleared"),
    WAIT_FOR_NEXT_SAMP_CLK_NOT_SUPPORTED: ("WAIT_FOR_NEXT_SAMP_CLK_NOT_SUPPORTED",
                                           "wait for next sample clock needs a hardware-timed single-point task"),
    SAMPLES_NO_LONGER_AVAILABLE: ("SAMPLES_NO_LONGER_AVAILABLE", "the samples asked for were overwritten in the buffer"),
    READ_NO_INPUT_CHANS_IN_TASK: ("READ_NO_INPUT_CHANS_IN_TASK", "a read of a task without input channels"),
    WRITE_NO_OUTPUT_CHANS_IN_TASK: ("WRITE_NO_OUTPUT_CHANS_IN_TASK", "a write to a task without output channels"),
    WAIT_UNTIL_DONE_DOES_NOT_INDICATE_DONE: ("WAIT_UNTIL_DONE_DOES_NOT_INDICATE_DONE",
                                             "the task did not complete within the timeout"),
    WRITE_NUM_CHANS_MISMATCH: ("WRITE_NUM_CHANS_MISMATCH", "the data's channels are not the task's"),
    INVALID_NUM_SAMPS_TO_WRITE: ("INVALID_NUM_SAMPS_TO_WRITE", "a number of samples this task cannot write"),
    UNKNOWN: ("UNKNOWN", "an error nidaqmx raises itself (an array of the wrong shape)"),
}
#: a wait for the next sample clock that says the loop is late (an error unless DAQmx converts
#: late errors to warnings; either way the wait returned after the clock it waited for)
LATE_WAIT_CODES = frozenset({WAIT_FOR_NEXT_SAMP_CLK_DETECTED_MISSED_SAMP_CLK,
                             WAIT_FOR_NEXT_SAMP_CLK_DETECTED_3_OR_MORE_SAMP_CLKS,
                             WAIT_FOR_NEXT_SAMPLE_CLOCK_OR_READ_DETECTED_3_OR_MORE_MISSED_SAMP_CLKS})
#: the device is gone (unplugged, powered off): nothing more can be done with it
GONE_CODES = frozenset({DEV_CANNOT_BE_ACCESSED, DEVICE_REMOVED})


def describe(code: int) -> str:
    """``-209800 (READ_NOT_COMPLETE_BEFORE_SAMP_CLK: the read did not ...)`` for a known code."""
    known = CODES.get(code)
    return f"{code}" if known is None else f"{code} ({known[0]}: {known[1]})"


# -- names -------------------------------------------------------------------------------------------
def parse_url(url: str) -> str:
    """The DAQmx device name of ``daqmx://<device>``.

    Raises:
        ValueError: naming what is wrong and the expected form.
    """
    if not isinstance(url, str) or "://" not in url:
        raise ValueError(f"DAQmx URL {url!r}: expected {URL_FORM}")
    parts = urllib.parse.urlsplit(url)
    if parts.scheme == "sim":
        raise ValueError(f"DAQmx URL {url!r}: sim:// is served by the runtime's simulated world, not the driver")
    if parts.scheme != "daqmx":
        raise ValueError(f"DAQmx URL {url!r}: scheme {parts.scheme!r} is not served here; expected {URL_FORM}")
    if parts.path not in ("", "/") or parts.query or parts.fragment:
        raise ValueError(f"DAQmx URL {url!r}: expected only a device name after daqmx:// ({URL_FORM})")
    if not _DEVICE_RE.match(parts.netloc):
        raise ValueError(f"DAQmx URL {url!r}: device name {parts.netloc!r}: expected letters, digits and "
                         f"underscores ({URL_FORM})")
    return parts.netloc


def check_channel(name: str, direction: str, where: str) -> int:
    """The number of an ``ai<n>`` (direction "ai") or ``ao<n>`` ("ao") channel name.

    Raises:
        ValueError: ``<where> = <name>: expected ...``.
    """
    rx = _AI_RE if direction == "ai" else _AO_RE
    m = rx.match(name) if isinstance(name, str) else None
    if m is None:
        form = "ai0 .. ai99" if direction == "ai" else "ao0 .. ao9"
        raise ValueError(f"{where} = {name!r}: expected an analog {'input' if direction == 'ai' else 'output'} "
                         f"channel name {form}")
    return int(m.group(1))


def expand_channels(spec: str) -> list[str]:
    """The physical channels of a DAQmx channel list: ``Dev1/ai0:2, Dev1/ai5`` -> ``Dev1/ai0`` ... ``Dev1/ai5``.

    A range ``<prefix><n>:<m>`` counts up or down from ``n`` to ``m``, both included; the names are
    not checked here (the board does, with DAQmx's error).

    Raises:
        ValueError: an empty list or item, or a range that is not ``<prefix><n>:<m>``.
    """
    out: list[str] = []
    for item in (spec.split(",") if isinstance(spec, str) else [None]):
        item = item.strip() if isinstance(item, str) else ""
        if not item:
            raise ValueError(f"physical channel list {spec!r}: expected names such as Dev1/ai0, Dev1/ai0:1")
        head, sep, last = item.partition(":")
        if not sep:
            out.append(item)
            continue
        m = _RANGE_RE.match(head)
        if m is None or not last.isdigit():
            raise ValueError(f"physical channel range {item!r}: expected <device>/ai<n>:<m> (Dev1/ai0:1)")
        a, b = int(m.group(2)), int(last)
        step = 1 if b >= a else -1
        out.extend(f"{m.group(1)}{k}" for k in range(a, b + step, step))
    return out


def physical_channel(device: str, channel: str) -> str:
    """``Dev1/ai0``: the physical channel DAQmx takes."""
    return f"{device}/{channel}"


def sample_clock_terminal(device: str) -> str:
    """``/Dev1/ai/SampleClock``: the AI sample clock as a timing source for another task."""
    return f"/{device}/ai/SampleClock"


def coerce_rate(rate_hz: float) -> float:
    """The sample clock rate a ``TIMEBASE_HZ`` timebase makes for ``rate_hz`` (nearest divisor)."""
    divisor = max(1, round(TIMEBASE_HZ / rate_hz))
    return TIMEBASE_HZ / divisor


# -- scales ------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class LinearScale:
    """``si = offset + per_V * volts`` (m or N; ``per_V`` never 0).

    Attributes:
        per_V: SI units per volt (m/V, N/V).
        offset: the SI value at 0 V.
    """

    per_V: float
    offset: float = 0.0

    def to_si(self, volts: float) -> float:
        """Volts -> m or N."""
        return self.offset + self.per_V * volts

    def to_volts(self, value: float) -> float:
        """m or N -> volts."""
        return (value - self.offset) / self.per_V


def rail_tolerance_V(min_V: float, max_V: float) -> float:
    """How close to a range end a reading is clipped: ``RAIL_LSBS`` codes of the ADC, V."""
    return RAIL_LSBS * (max_V - min_V) / (2**ADC_BITS - 1)


def rail(volts: float, min_V: float, max_V: float) -> float | None:
    """The range end a reading sits at (``min_V`` or ``max_V``), or None inside the range."""
    tol = rail_tolerance_V(min_V, max_V)
    if math.isnan(volts):
        return None
    if volts >= max_V - tol:
        return max_V
    if volts <= min_V + tol:
        return min_V
    return None


def reading_problem(settings: Any, pos_V: float, force_V: float, force_N: float) -> str | None:
    """What is wrong with one AI sample (a channel at its rail, the force beyond the probe's
    range), or None; the driver and its fast twin both judge a sample by this.

    Args:
        settings: the DAQ device's settings (channel names, AI range, ``force_range_N``).
        pos_V: the position monitor's volts.
        force_V: the force channel's volts.
        force_N: the force those volts scale to, N.
    """
    s = settings
    for chan, v in ((s.ai_position_channel, pos_V), (s.ai_force_channel, force_V)):
        end = rail(v, s.ai_min_V, s.ai_max_V)
        if end is not None:
            problem = f"{chan} at its {end:+g} V rail: reading clipped"
            if chan == s.ai_force_channel:
                problem += f" (a force at or beyond the probe's range ±{s.force_range_N:g} N)"
            return problem
    if not abs(force_N) <= s.force_range_N:
        return f"force.x = {force_N:.4g} N on {s.ai_force_channel}: beyond the probe's range ±{s.force_range_N:g} N"
    return None
