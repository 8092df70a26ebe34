"""Seed 003's devices on fast twins (``--twins fast``): the DAQ and the piezo amplifier without their wires.

``hil.runtime.fast_devices`` opens these on the world's models (``sim_devices.fast.daq``,
``sim_devices.fast.piezo``); each does what its driver does to the numbers the loop sees, and no
I/O. What each model keeps of its wire path is in the model's docstring.

Decisions taken here:

* The DAQ's reading is the driver's: the converters' volts through the rig's scales, ``fresh``
  from the sample clock count, the same rail and range problems; its ``write`` refuses what the
  driver refuses (NaN, volts outside ``[ao_min_V, ao_max_V]``). It offers no ``sample_clock_waiter``:
  fast twins run in lockstep, on the virtual clock.
* The amplifier's reading keeps the driver's schedule, which decides when a position is fresh:
  the port polled every ``poll_interval_s`` (between polls the last reading, not fresh), one
  position query outstanding, sent at most every ``position_every_s``, its reply read at the first
  poll after the world answered it. Status queries are not made: their only effect is a problem
  from an error bit, which a fast amplifier never raises.
* The amplifier's ``activate`` waits one cycle per query of the driver's bring-up (identity,
  status, the loop query where the dialect has one, status, position: five on an NV40, counted on
  seed003 and seed003-serial), so the world runs the same time before the first tick.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, ClassVar

from drivers.base import Device, Reading, WaitCycle
from drivers.daqmx import protocol as ch
from drivers.errors import DeviceError, DeviceStateError
from drivers.piezojena import protocol as pj
from drivers.piezojena.device import PiezoJenaDevice


class FastDaqDevice(Device):
    """An NI DAQ on its fast twin (``sim_devices.fast.daq.FastDaq``): position and probe force in, position out."""

    kind: ClassVar[str] = "daqmx"
    title: ClassVar[str] = "NI-DAQmx analog I/O (fast twin)"
    state_interfaces: ClassVar[tuple[str, ...]] = ("position", "force.x")
    command_interfaces: ClassVar[tuple[str, ...]] = ("position",)

    def __init__(self, name: str, settings: Any, model: Any) -> None:
        super().__init__(name, settings)
        s = self.settings
        self.model = model
        self._pos_k, self._pos_b = s.ai_position_m_per_V, s.ai_position_offset_m
        self._force_k, self._force_b = s.ai_force_N_per_V, s.ai_force_offset_N
        self._ao_k, self._ao_b = s.ao_m_per_V, s.ao_offset_m
        tol = ch.rail_tolerance_V(s.ai_min_V, s.ai_max_V)
        self._rails = (s.ai_min_V + tol, s.ai_max_V - tol)
        self._force_range_N = s.force_range_N
        self._acquired: int | None = None
        self._last_V: float | None = None

    @property
    def identity(self) -> dict[str, str]:
        """The kind, and that it is a fast twin."""
        return {"kind": self.kind, "twins": "fast"}

    def _activate(self, wait_cycle: WaitCycle) -> None:
        self._acquired = self.model.board.count  # the tasks start: samples from the next clock on are new

    def _read(self, now_s: float) -> Reading:
        if self._acquired is None:
            raise DeviceStateError("read() before activate()", device=self.name)
        count, pos_V, force_V = self.model.read_volts()
        fresh = count > self._acquired
        if fresh:
            self._acquired = count
        pos_m, force_N = self._pos_b + self._pos_k * pos_V, self._force_b + self._force_k * force_V
        lo, hi = self._rails  # inside the rails and the range (every healthy tick): nothing to judge
        problem = None if lo < pos_V < hi and lo < force_V < hi and abs(force_N) <= self._force_range_N else \
            ch.reading_problem(self.settings, pos_V, force_V, force_N)
        return Reading({"position": pos_m, "force.x": force_N}, fresh=fresh, problem=problem)

    def write(self, values: Mapping[str, float]) -> None:
        """Command the stage position (m) through the output scale.

        Raises:
            ValueError: an unknown interface, NaN, or volts outside ``[ao_min_V, ao_max_V]``.
            DeviceError: not activated.
        """
        x = values.get("position")
        if x is not None:
            s = self.settings
            v = (x - self._ao_b) / self._ao_k if math.isfinite(x) else math.nan
            if not s.ao_min_V <= v <= s.ao_max_V:
                lo, hi = (self._ao_b + self._ao_k * e for e in (s.ao_min_V, s.ao_max_V))
                raise ValueError(f"{self.name}: position = {x!r} m needs {v:.4g} V on {s.ao_channel}: expected a "
                                 f"position in [{lo:.6g}, {hi:.6g}] m ({s.ao_min_V:g} to {s.ao_max_V:g} V)")
        super().write(values)

    def _write(self, values: Mapping[str, float]) -> None:
        if self._acquired is None:
            raise DeviceStateError("write() before activate()", device=self.name)
        v = (values["position"] - self._ao_b) / self._ao_k
        self.model.write_volts(v)
        self._last_V = v

    def _deactivate(self, wait_cycle: WaitCycle) -> list[DeviceError]:
        if self._last_V is not None:  # the stage holds where it was (the driver writes the last volts again)
            self.model.write_volts(self._last_V)
        self._acquired = None
        return []


class FastPiezoDevice(Device):
    """A piezo amplifier channel on its fast twin (``sim_devices.fast.piezo.FastPiezoAmp``): ``position`` in and out, m."""

    kind: ClassVar[str] = "piezojena"
    title: ClassVar[str] = "piezosystem jena amplifier (fast twin)"
    state_interfaces: ClassVar[tuple[str, ...]] = ("position",)
    command_interfaces: ClassVar[tuple[str, ...]] = ("position",)

    def __init__(self, name: str, settings: Any, model: Any) -> None:
        super().__init__(name, settings)
        s = self.settings
        self.model = model
        self._d = pj.dialect(s.model)
        self._poll_s = PiezoJenaDevice.poll_interval_s(s)
        self._query_every_s = s.position_every_s
        self._next_poll_s = -math.inf
        self._next_query_s = -math.inf
        self._asking = False
        self._position_m = math.nan
        self._between: Reading | None = None

    @property
    def identity(self) -> dict[str, str]:
        """The kind, its model, and that it is a fast twin."""
        return {"kind": self.kind, "model": str(self.settings.model), "twins": "fast"}

    def _activate(self, wait_cycle: WaitCycle) -> None:
        for _ in range(4 + (self._d.loop_cmd == "cloop")):  # one reply a query (module docstring)
            wait_cycle()
        self.model.enabled = True
        self._position_m = self.model.readback_m()  # the bring-up's last query: the position

    def _read(self, now_s: float) -> Reading:
        if not self.model.enabled:
            raise DeviceStateError("read() before activate() or after deactivate()", device=self.name)
        if now_s < self._next_poll_s and self._between is not None:
            return self._between
        self._next_poll_s = now_s + self._poll_s - 1e-9  # as the driver: n periods summed in floating point
        fresh = False
        m = self.model
        if self._asking and m.answer_m is not None:
            self._position_m, fresh, self._asking = m.answer_m, True, False
        if now_s >= self._next_query_s and not self._asking:
            m.ask_position()
            self._asking = True
            self._next_query_s = now_s + self._query_every_s - 1e-9
        r = Reading({"position": self._position_m}, fresh=fresh)
        self._between = Reading(r.values, fresh=False) if fresh else r
        return r

    def write(self, values: Mapping[str, float]) -> None:
        """Send ``set`` for ``values["position"]`` (m).

        Raises:
            ValueError: an unknown interface, or a target not finite or outside [0, travel_m].
            DeviceError: not activated.
        """
        if "position" in values:
            x, travel = values["position"], self.settings.travel_m
            if not (isinstance(x, (int, float)) and not isinstance(x, bool) and 0.0 <= x <= travel):
                raise ValueError(f"{self.name}: position = {x!r} m: expected a target in [0, {travel:g}] m (the "
                                 f"stage's travel; the supervisor clamps before the device, which never sends it)")
        super().write(values)

    def _write(self, values: Mapping[str, float]) -> None:
        if not self.model.enabled:
            raise DeviceStateError("write() before activate() or after deactivate()", device=self.name)
        self.model.set_um(float(values["position"]) * 1e6)

    def _deactivate(self, wait_cycle: WaitCycle) -> list[DeviceError]:
        self.model.enabled = False  # remote control off: the stage holds its last set value
        return []
