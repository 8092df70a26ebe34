"""NI-DAQmx analog I/O as a rig device (``kind = "daqmx"``): seed 003's fast analog path.

Seed 003 (Sec. V-VI) closed its impedance force loop at 10 kHz on a dSPACE 1104: an analog output
to the piezo amplifier's modulation input, analog inputs of the amplifier's position monitor and
of a FemtoTools FT-S270 probe (2 mN range, 0.4 µN resolution). On NI hardware the equivalent is
DAQmx hardware-timed single-point (HWTSP) I/O, where the DAQ's sample clock paces the loop: this
device runs an AI task (position monitor, probe) and an AO task (modulation input) clocked from
the AI's sample clock, and ``sample_clock_waiter()`` gives the loop the wait on that clock
(``hil.runtime.clock_device.DeviceClock``).

The DAQmx API comes in as an object with the ``nidaqmx`` module's shape: the real package, imported
when a ``daqmx://<device>`` URL is opened (``pip install '.[daqmx]'``), or the twin's
``sim_devices.twins.daqmx.twin.SimNidaqmx`` (``from_transport``). Only this subset is used:
``Task()``, ``task.ai_channels.add_ai_voltage_chan``, ``task.ao_channels.add_ao_voltage_chan``,
``task.timing.cfg_samp_clk_timing(rate, source=..., sample_mode=...)``,
``task.timing.samp_clk_rate``, ``task.in_stream.total_samp_per_chan_acquired``, ``start``,
``stop``, ``close``, ``stream_readers.AnalogMultiChannelReader(task.in_stream).read_one_sample``,
``stream_writers.AnalogMultiChannelWriter(task.out_stream).write_one_sample``,
``constants.AcquisitionType.HW_TIMED_SINGLE_POINT``, ``errors.DaqError`` (``.error_code``), and
``task.wait_for_next_sample_clock(timeout)`` where the API has it (the twin does; nidaqmx-python
does not, see ``_wait_for_next_sample_clock``). Sources of each fact: ``drivers.daqmx.protocol``.

Decisions taken here:

* Channels: the AI task holds the position monitor, then the probe (``read`` returns them in
  that order); the AO task the modulation input, clocked from ``/<dev>/ai/SampleClock`` so an
  output updates on the same clock edge an input is sampled. The AO task starts first, armed
  for the AI's clock, then the AI task (assumed: NI's usual order for a task that takes another's
  clock, so the first edge is not missed).
* ``activate`` writes nothing: the AO keeps the level it had until the loop's first ``write``
  (a DAQ's DAC holds its last value; guessing a "hold" level from the position monitor would move
  the stage if the amplifier's own set value is not the rig's ``ao_offset_m``).
* ``fresh``: the AI task's ``in_stream.total_samp_per_chan_acquired``, read before each ``read``,
  grew since the last one (assumed readable in HWTSP; the twin serves it). Where this DAQ's own
  ``sample_clock_waiter`` paces the loop, the waits say it instead, with no DAQmx call (on hardware
  a ctypes call, on the twin ~1 µs; issue 18): a wait that returned (on time or late) means a
  clock edge no earlier read got (in HWTSP a wait and a read both take the newest clock; the twin
  does the same). A wait that raised anything but a late error puts ``read`` back on the count.
  Lockstep takes no waiter (its clock is virtual): its bytes do not change.
* ``read`` refills one ``Reading`` kept by the device rather than building one a tick: every
  consumer (``RigDevices``, the probe, the tests) takes what it needs before the next ``read``, so
  a reading is valid until then. The scales' factors are plain floats applied in
  ``LinearScale``'s order (the same bits).
* Every tick reads and writes through nidaqmx's stream reader and writer into two float64 arrays
  made at ``activate``: nidaqmx's ``Task.read`` asks DAQmx for the channels to read and their
  type (attribute calls) and builds a numpy array and a list at every call, ``Task.write`` the
  channels to write and a numpy array (nidaqmx 1.7.0 ``task/_task.py``); ``python -m hil.benchmark.daq_calls`` gives
  the figures on the twin, and with ``--hardware Dev1`` on a DAQ. The hot path
  calls them inside its own ``try`` rather than through ``_call``, for the same errors.
* A DAQ that coerces ``sample_rate_hz`` (``timing.samp_clk_rate`` differs by more than 1 ppm) is
  refused at ``activate``: the loop's period must be the DAQ's. ``check_rig_rate`` is the
  config-time check that the rig's rate equals ``sample_rate_hz``.
* ``write`` refuses a position whose volts fall outside ``[ao_min_V, ao_max_V]`` with a
  ``ValueError`` (the supervisor clamps before; a value out there is a wiring or scale bug), as
  it refuses NaN.
* A wait that DAQmx answers with a late error (-209802, -209803, -201027) counts as late, not as
  a failure: the clock it waited for has come, and ``DeviceClock`` counts the miss.
* ``deactivate`` writes the last commanded position's volts once more before stopping the tasks,
  so the stage holds where it was. 0 V would be a command too: the amplifier would drive the
  stage to the 0 V position (0 µm) at full slew, through whatever the probe touches.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from drivers.base import Device, Reading, WaitCycle, setting
from drivers.daqmx import protocol as ch
from drivers.daqmx.protocol import parse_url
from drivers.errors import DeviceError, DeviceStateError, DeviceTimeoutError, TransportError

__all__ = ["DaqmxDevice", "DaqmxError", "DaqmxGoneError", "SIM_DEVICE_NAME", "parse_url"]

#: the device name a twin's API is opened with (``from_transport``)
SIM_DEVICE_NAME = "Dev1"
#: relative difference between the asked and the DAQ's sample rate that is refused
RATE_TOLERANCE = 1e-6


class DaqmxError(DeviceError):
    """A DAQmx call failed; ``code`` is the DAQmx error code, ``call`` what was called."""

    def __init__(self, message: str, *, code: int, call: str, device: str | None = None) -> None:
        super().__init__(message, device=device)
        self.code = code
        self.call = call


class DaqmxGoneError(DaqmxError, TransportError):
    """The DAQ device is gone (DAQmx -201003 / -200045): removed, unpowered, driver lost."""


class DaqmxDevice(Device):
    """An NI DAQ in hardware-timed single point: stage position and probe force in, position out."""

    kind: ClassVar[str] = "daqmx"
    title: ClassVar[str] = "NI-DAQmx analog I/O"
    url_schemes: ClassVar[tuple[str, ...]] = ("daqmx",)
    url_forms: ClassVar[tuple[str, ...]] = ("daqmx://Dev1",)
    state_interfaces: ClassVar[tuple[str, ...]] = ("position", "force.x")
    command_interfaces: ClassVar[tuple[str, ...]] = ("position",)

    @dataclass(frozen=True)
    class Settings:
        """Config keys of a DAQmx device (``[devices.<name>]``); defaults are seed 003's rig."""

        sample_rate_hz: float = setting(10000.0, unit="Hz", lo=1.0, hi=1.0e6,
                                        doc="the sample clock, one loop tick per clock (seed 003 Sec. VI: 10 kHz); "
                                            "the runtime requires it to equal the rig's rate")
        ao_channel: str = setting("ao0", doc="the output to the amplifier's modulation input (assumed ao0)")
        ao_min_V: float = setting(0.0, unit="V", lo=-10.0, hi=10.0,
                                  doc="lowest output (assumed: the MOD input's 0-10 V)")
        ao_max_V: float = setting(10.0, unit="V", lo=-10.0, hi=10.0, doc="highest output (assumed: 10 V)")
        ao_m_per_V: float = setting(20.0e-6, unit="m/V", lo=1.0e-9, hi=1.0e-2,
                                    doc="stage travel per output volt (assumed: 200 µm / 10 V, seed 003 Sec. V travel)")
        ao_offset_m: float = setting(0.0, unit="m", lo=-1.0, hi=1.0, doc="the stage position at 0 V out")
        ai_position_channel: str = setting("ai0", doc="the amplifier's position monitor (assumed ai0)")
        ai_position_m_per_V: float = setting(20.0e-6, unit="m/V", lo=1.0e-9, hi=1.0e-2,
                                             doc="position per monitor volt (assumed: 0-10 V over 200 µm)")
        ai_position_offset_m: float = setting(0.0, unit="m", lo=-1.0, hi=1.0, doc="the position at 0 V monitor")
        ai_force_channel: str = setting("ai1", doc="the FT-S270's analog output (assumed ai1)")
        ai_force_N_per_V: float = setting(2.0e-4, unit="N/V", lo=1.0e-9, hi=1.0e3,
                                          doc="probe force per volt (assumed: ±10 V over ±2 mN)")
        ai_force_offset_N: float = setting(0.0, unit="N", lo=-10.0, hi=10.0, doc="the force at 0 V")
        ai_min_V: float = setting(-10.0, unit="V", lo=-10.0, hi=10.0, doc="the inputs' range, low end (assumed ±10 V)")
        ai_max_V: float = setting(10.0, unit="V", lo=-10.0, hi=10.0, doc="the inputs' range, high end")
        force_range_N: float = setting(2.0e-3, unit="N", lo=1.0e-9, hi=1.0e4,
                                       doc="the probe's range: beyond it a reading is a problem (seed 003 Sec. V: 2 mN)")
        timeout_s: float = setting(0.1, unit="s", lo=1.0e-4, hi=10.0,
                                   doc="the bound of every DAQmx wait and read (assumed: 1000 sample clocks)")

        def __post_init__(self) -> None:
            ch.check_channel(self.ao_channel, "ao", "ao_channel")
            ch.check_channel(self.ai_position_channel, "ai", "ai_position_channel")
            ch.check_channel(self.ai_force_channel, "ai", "ai_force_channel")
            if self.ai_position_channel == self.ai_force_channel:
                raise ValueError(f"ai_force_channel = {self.ai_force_channel!r}: expected another input than "
                                 f"ai_position_channel")
            for lo_key, hi_key in (("ao_min_V", "ao_max_V"), ("ai_min_V", "ai_max_V")):
                lo, hi = getattr(self, lo_key), getattr(self, hi_key)
                if isinstance(lo, (int, float)) and isinstance(hi, (int, float)) and not lo < hi:
                    raise ValueError(f"{hi_key} = {hi!r}: expected a value above {lo_key} = {lo!r}")

    def __init__(self, name: str, settings: Any = None, *, api: Any, device: str) -> None:
        """Keep the DAQmx API and the device name; the tasks are made at ``activate``.

        Args:
            name: The device's name in the rig.
            settings: ``DaqmxDevice.Settings``.
            api: An object with the ``nidaqmx`` module's shape (the package, or ``SimNidaqmx``).
            device: The DAQmx device name (``Dev1``).
        """
        super().__init__(name, settings)
        s = self.settings
        self._api = api
        self._device = device
        self._from_transport = False
        self._ao_scale = ch.LinearScale(s.ao_m_per_V, s.ao_offset_m)
        self._pos_scale = ch.LinearScale(s.ai_position_m_per_V, s.ai_position_offset_m)
        self._force_scale = ch.LinearScale(s.ai_force_N_per_V, s.ai_force_offset_N)
        tol = ch.rail_tolerance_V(s.ai_min_V, s.ai_max_V)
        self._rails = (s.ai_min_V + tol, s.ai_max_V - tol)  # inside both: not clipped (read every tick)
        self._force_range_N = s.force_range_N
        self._ai: Any = None
        self._ao: Any = None
        self._reader: Any = None
        self._writer: Any = None
        self._in = np.zeros(2)  # position monitor, probe: V, filled in place each tick
        self._out = np.zeros(1)  # modulation input: V
        self._daq_error: Any = getattr(getattr(api, "errors", None), "DaqError", None)
        self._acquired = 0
        self._last_V: float | None = None
        # the per-tick arithmetic's constants, as LinearScale applies them (si = offset + per_V * V)
        self._pos_k, self._pos_b = s.ai_position_m_per_V, s.ai_position_offset_m
        self._force_k, self._force_b = s.ai_force_N_per_V, s.ai_force_offset_N
        self._ao_k, self._ao_b = s.ao_m_per_V, s.ao_offset_m
        self._timeout_s = s.timeout_s
        self._reading = Reading({"position": math.nan, "force.x": math.nan})  # refilled by each read
        self._paced = False  # the loop waits on this DAQ's sample clock: freshness from the waits
        self._clocks_waited = 0  # sample clocks the waiter returned for since activate
        self._clocks_read = 0  # ... of which the last read had seen

    @classmethod
    def from_url(cls, name: str, url: str, settings: Any = None) -> DaqmxDevice:
        """The DAQ of ``daqmx://<device>``, through the nidaqmx package (imported here).

        Raises:
            ValueError: a malformed URL.
            DeviceError: nidaqmx is not installed.
        """
        device = parse_url(url)
        return cls(name, settings, api=_import_nidaqmx(name), device=device)

    @classmethod
    def from_transport(cls, name: str, api: Any, settings: Any = None) -> DaqmxDevice:
        """A DAQ behind an object with nidaqmx's API (the twin's ``SimNidaqmx``), device ``Dev1``."""
        dev = cls(name, settings, api=api, device=SIM_DEVICE_NAME)
        dev._from_transport = True
        return dev

    @classmethod
    def position_range_m(cls, settings: Any) -> tuple[float, float]:
        """The positions the analog output reaches: its volt range through ``ao_m_per_V``, m."""
        s = settings if settings is not None else cls.Settings()
        a, b = (s.ao_offset_m + v * s.ao_m_per_V for v in (s.ao_min_V, s.ao_max_V))
        return (min(a, b), max(a, b))

    @staticmethod
    def check_rig_rate(settings: Any, rate_hz: float, where: str = "devices.<name>") -> None:
        """The rig's loop rate must be the DAQ's sample clock (one tick per sample).

        Raises:
            ValueError: ``<where>.sample_rate_hz = ...: expected ...``.
        """
        if not math.isclose(settings.sample_rate_hz, rate_hz, rel_tol=RATE_TOLERANCE):
            raise ValueError(f"{where}.sample_rate_hz = {settings.sample_rate_hz!r}: expected the rig's rate_hz = "
                             f"{rate_hz!r} (the DAQ's sample clock paces the loop, one tick per sample)")

    @property
    def identity(self) -> dict[str, str]:
        """What ``hil probe`` prints."""
        return {"kind": self.kind, "device": self._device}

    # -- DAQmx calls ------------------------------------------------------------------------------
    def _call(self, what: str, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        """``fn(*args, **kwargs)``, a DaqError turned into a DaqmxError naming the call and its code."""
        try:
            return fn(*args, **kwargs)
        except self._api.errors.DaqError as err:
            raise self._error(what, err) from err

    def _error(self, what: str, err: Any) -> DaqmxError:
        code = int(getattr(err, "error_code", 0))
        first = str(err).strip().splitlines()[0] if str(err).strip() else ""
        cls = DaqmxGoneError if code in ch.GONE_CODES else DaqmxError
        return cls(f"{what}: DAQmx error {ch.describe(code)}{': ' + first if first else ''}", code=code, call=what,
                   device=self.name)

    # -- lifecycle --------------------------------------------------------------------------------
    def _activate(self, wait_cycle: WaitCycle) -> None:
        s, api, dev = self.settings, self._api, self._device
        hwtsp = api.constants.AcquisitionType.HW_TIMED_SINGLE_POINT
        self._ai = self._call("Task (AI)", api.Task)
        for chan in (s.ai_position_channel, s.ai_force_channel):
            self._call(f"add_ai_voltage_chan({ch.physical_channel(dev, chan)})", self._ai.ai_channels.add_ai_voltage_chan,
                       ch.physical_channel(dev, chan), min_val=s.ai_min_V, max_val=s.ai_max_V)
        self._call("cfg_samp_clk_timing (AI)", self._ai.timing.cfg_samp_clk_timing, s.sample_rate_hz, sample_mode=hwtsp)
        actual = float(self._call("timing.samp_clk_rate (AI)", getattr, self._ai.timing, "samp_clk_rate"))
        if not math.isclose(actual, s.sample_rate_hz, rel_tol=RATE_TOLERANCE):
            raise DeviceError(f"sample_rate_hz = {s.sample_rate_hz!r}: the DAQ's sample clock runs at {actual!r} Hz "
                              f"instead; expected a rate its timebase divides exactly (the loop's period is the DAQ's)",
                              device=self.name)
        self._ao = self._call("Task (AO)", api.Task)
        self._call(f"add_ao_voltage_chan({ch.physical_channel(dev, s.ao_channel)})",
                   self._ao.ao_channels.add_ao_voltage_chan, ch.physical_channel(dev, s.ao_channel),
                   min_val=s.ao_min_V, max_val=s.ao_max_V)
        self._call("cfg_samp_clk_timing (AO)", self._ao.timing.cfg_samp_clk_timing, s.sample_rate_hz,
                   source=ch.sample_clock_terminal(dev), sample_mode=hwtsp)
        self._reader = self._call("AnalogMultiChannelReader", api.stream_readers.AnalogMultiChannelReader,
                                  self._ai.in_stream)
        self._writer = self._call("AnalogMultiChannelWriter", api.stream_writers.AnalogMultiChannelWriter,
                                  self._ao.out_stream)
        self._call("start (AO)", self._ao.start)
        self._call("start (AI)", self._ai.start)
        self._acquired = int(self._call("in_stream.total_samp_per_chan_acquired", getattr, self._ai.in_stream,
                                        "total_samp_per_chan_acquired"))
        self._clocks_waited = self._clocks_read = 0

    def _read(self, now_s: float) -> Reading:
        if self._ai is None:
            raise DeviceStateError("read() before activate()", device=self.name)
        buf = self._in
        if self._paced:  # the waits say it (see "Decisions taken here")
            acquired = self._clocks_waited
            last = self._clocks_read
        else:
            try:
                acquired = self._ai.in_stream.total_samp_per_chan_acquired
            except self._daq_error as err:
                raise self._error("in_stream.total_samp_per_chan_acquired", err) from err
            last = self._acquired
        try:
            self._reader.read_one_sample(buf, timeout=self._timeout_s)
        except self._daq_error as err:
            raise self._error("read_one_sample (AI)", err) from err
        pos_V, force_V = buf.tolist()  # Python floats, as float(buf[i]) gave, in one call
        fresh = acquired > last
        if fresh:
            if self._paced:
                self._clocks_read = acquired
            else:
                self._acquired = acquired
        pos_m, force_N = self._pos_b + self._pos_k * pos_V, self._force_b + self._force_k * force_V
        lo, hi = self._rails  # inside the rails and the range (every healthy tick): nothing to judge
        problem = None if lo < pos_V < hi and lo < force_V < hi and abs(force_N) <= self._force_range_N else \
            ch.reading_problem(self.settings, pos_V, force_V, force_N)
        r = self._reading
        values = r.values
        values["position"] = pos_m
        values["force.x"] = force_N
        r.fresh = fresh
        r.problem = problem
        return r

    def write(self, values: Mapping[str, float]) -> None:
        """Command the stage position (m) through the output scale.

        Raises:
            ValueError: an unknown interface, NaN, or a position whose volts fall outside
                ``[ao_min_V, ao_max_V]`` (the supervisor clamps before).
            DeviceError: the DAQ cannot be written.
        """
        x = values.get("position")
        if x is not None:
            s = self.settings
            v = (x - self._ao_b) / self._ao_k if math.isfinite(x) else math.nan  # LinearScale.to_volts
            if not s.ao_min_V <= v <= s.ao_max_V:
                lo, hi = self._ao_scale.to_si(s.ao_min_V), self._ao_scale.to_si(s.ao_max_V)
                raise ValueError(f"{self.name}: position = {x!r} m needs {v:.4g} V on {s.ao_channel}: expected a "
                                 f"position in [{lo:.6g}, {hi:.6g}] m ({s.ao_min_V:g} to {s.ao_max_V:g} V)")
        super().write(values)

    def _write(self, values: Mapping[str, float]) -> None:
        if self._ao is None:
            raise DeviceStateError("write() before activate()", device=self.name)
        v = (values["position"] - self._ao_b) / self._ao_k  # LinearScale.to_volts, inlined
        self._out[0] = v
        try:
            self._writer.write_one_sample(self._out, timeout=self._timeout_s)
        except self._daq_error as err:
            raise self._error("write_one_sample (AO)", err) from err
        self._last_V = v

    def sample_clock_waiter(self) -> Callable[[], bool]:
        """The wait on the DAQ's sample clock for ``hil.runtime.clock_device.DeviceClock`` (after ``activate``).

        The callable blocks until the next sample clock (at most ``timeout_s``) and returns True
        when the loop was late: one or more sample clocks passed since the previous wait. From
        this call on, ``read`` takes its freshness from these waits (see "Decisions taken here").

        Raises:
            DeviceStateError: before ``activate``.
        """
        if self._ai is None:
            raise DeviceStateError("sample_clock_waiter() before activate()", device=self.name)
        task, timeout_s = self._ai, self.settings.timeout_s
        self._paced = True
        self._clocks_read = self._clocks_waited

        def wait_for_sample() -> bool:
            try:
                late = _wait_for_next_sample_clock(task, timeout_s)
                self._clocks_waited += 1
                return late
            except self._api.errors.DaqError as err:
                if int(getattr(err, "error_code", 0)) in ch.LATE_WAIT_CODES:
                    self._clocks_waited += 1  # the clock came, late: its sample is new
                    return True
                self._unpace()
                if int(getattr(err, "error_code", 0)) == ch.SAMPLES_NOT_YET_AVAILABLE:
                    raise DeviceTimeoutError(f"wait_for_next_sample_clock: no sample clock within {timeout_s:g} s "
                                             f"(DAQmx error {ch.describe(ch.SAMPLES_NOT_YET_AVAILABLE)})",
                                             device=self.name) from err
                raise self._error("wait_for_next_sample_clock", err) from err
            except BaseException:
                self._unpace()
                raise

        return wait_for_sample

    def _unpace(self) -> None:
        """The waits no longer pace the loop (one raised): ``read`` goes back to the acquired count."""
        self._paced = False
        try:  # the count from here on, so the next read is fresh only for a newer sample
            self._acquired = int(self._ai.in_stream.total_samp_per_chan_acquired)
        except Exception:  # noqa: BLE001 - a DAQ that cannot say fails the next read, which reports it
            pass

    def _deactivate(self, wait_cycle: WaitCycle) -> list[DeviceError]:
        problems: list[DeviceError] = []
        steps: list[tuple[str, Callable[[], Any]]] = []
        if self._ao is not None and self._last_V is not None:
            last = self._last_V
            self._out[0] = last
            steps.append(("write_one_sample (AO, hold)",
                          lambda: self._writer.write_one_sample(self._out, timeout=self.settings.timeout_s)))
        for label, task in (("AI", self._ai), ("AO", self._ao)):
            if task is not None:
                steps.append((f"stop ({label})", task.stop))
        for what, fn in steps:
            try:
                self._call(what, fn)
            except DaqmxGoneError as err:
                # a device that is gone fails every further call the same way: one report is enough
                self._ai = self._ao = self._reader = self._writer = None
                return [*problems, err]
            except DeviceError as err:
                problems.append(err)
        problems += self._close_tasks()
        return problems

    def _close_tasks(self) -> list[DeviceError]:
        problems: list[DeviceError] = []
        for label, task in (("AI", self._ai), ("AO", self._ao)):
            if task is None:
                continue
            try:
                self._call(f"close ({label})", task.close)
            except DeviceError as err:
                problems.append(err)
        self._ai = self._ao = self._reader = self._writer = None
        return problems

    def _close(self) -> None:
        self._close_tasks()
        closer = getattr(self._api, "close", None) if self._from_transport else None
        if callable(closer):
            closer()  # a twin's API holds its board's shared memory: released with the device


def _import_nidaqmx(device: str) -> Any:
    """The nidaqmx package, or a DeviceError telling how to install it."""
    try:
        import nidaqmx
        import nidaqmx.constants
        import nidaqmx.errors
        import nidaqmx.stream_readers
        import nidaqmx.stream_writers
    except ImportError as err:
        raise DeviceError(f"a daqmx:// URL needs the nidaqmx package: pip install '.[daqmx]' ({err})",
                          device=device) from err
    return nidaqmx


def _wait_for_next_sample_clock(task: Any, timeout_s: float) -> bool:
    """``DAQmxWaitForNextSampleClock`` on ``task``: True when late.

    The twin's tasks (and a nidaqmx that adds it) have ``wait_for_next_sample_clock``; the
    nidaqmx-python releases read have no such method, so on hardware this calls the C function
    through the library nidaqmx loaded (``nidaqmx._lib.lib_importer``, private) with the task's
    handle (``Task._handle``). A negative status is raised as nidaqmx's ``DaqError``; a positive
    one (a late error converted to a warning) reads as late. Not run here: no NI library or
    hardware on the machines this was written on.
    """
    method = getattr(task, "wait_for_next_sample_clock", None)
    if method is not None:
        return bool(method(timeout=timeout_s))
    import ctypes

    from nidaqmx._lib import c_bool32, lib_importer  # type: ignore[import-not-found]
    from nidaqmx.errors import DaqError  # type: ignore[import-not-found]

    cfunc = lib_importer.windll.DAQmxWaitForNextSampleClock
    is_late = c_bool32()
    status = cfunc(task._handle, ctypes.c_double(timeout_s), ctypes.byref(is_late))
    if status < 0:
        raise DaqError(f"DAQmxWaitForNextSampleClock returned {status}", status)
    return bool(is_late.value) or status > 0
