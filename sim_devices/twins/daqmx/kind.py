"""The DAQ's twin in a world: ``SimNidaqmx`` on a board in this process (lockstep) or on a board
in shared memory (real time); its faults.

The world does not feed this twin through ``sense(wrench)``: it writes the board directly,
``handle.twin.board`` (``sim_devices.twins.daqmx.board.SimDaq``): ``set_ai(channel, volts)`` for the
position monitor and the probe, ``ao(channel)`` for the modulation input, ``tick()`` once per
sample clock (one world step). The volts are the driver's scales (``Settings.ai_*``, ``ao_*``).

Decisions taken here:

* Real time needs no ``service``: the world process writes the shared block itself at every
  ``set_ai`` / ``tick``, and the runtime reads it in place. Closing the handle unlinks the block.
* ``sense`` (for completeness; the seed-003 world does not call it) puts the wrench's force x on
  the probe's input through the force scale and leaves the clock to the world's ``tick``.
* Standing alone (``hil probe sim://daqmx``) the inputs read ``ALONE_POSITION_M`` and
  ``ALONE_FORCE_N`` through the scales, and the board ticks at ``sample_rate_hz`` with the time
  given (at most ``ALONE_MAX_TICKS`` per call, so a long pause is not replayed clock by clock).
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from sim_devices.twins.base import TwinHandle, TwinKind

#: a stage standing alone: 20 µm into its 200 µm travel (1 V on the monitor with the default scale)
ALONE_POSITION_M = 20.0e-6
#: a probe standing alone: 0.1 mN, clearly not zero and clearly inside its 2 mN range
ALONE_FORCE_N = 0.1e-3
ALONE_MAX_TICKS = 10_000


@dataclass
class DaqmxTwin:
    """What the world holds of a DAQ twin.

    Attributes:
        board: the board the world writes (``set_ai``, ``ao``, ``tick``, the ``sim_`` faults).
        settings: the driver's settings (channels and scales) the twin was made for.
    """

    board: Any
    settings: Any


class DaqmxKind(TwinKind):
    """An NI DAQ in hardware-timed single point behind ``SimNidaqmx`` (nidaqmx's API)."""

    kind = "daqmx"
    sensor = True
    faults = {
        "overrun": ("none", None, "the DAQ's next analog read fails late (DAQmx -209800, HW-timed single-point overrun)"),
        "underflow": ("none", None, "the DAQ's next analog write fails late (DAQmx -209801, HW-timed single-point underflow)"),
        "late": ("count", 1, "the next ARG waits for the DAQ's sample clock report late (default 1)"),
        "gone": ("none", None, "the DAQ is removed: every DAQmx call fails (-201003) from then on"),
    }

    def __init__(self) -> None:
        self._alone_ticks = 0

    def make(self, name: str, settings: Any, params: dict[str, Any], *, realtime: bool, seed: int,
             offset_N_Nm: tuple[float, ...], shared: dict[str, Any]) -> TwinHandle:
        from sim_devices.twins.daqmx.board import SimDaq

        board = SimDaq(shared=realtime)
        tw = DaqmxTwin(board, settings)
        if realtime:  # the world owns the board; the runtime's SimNidaqmx (and nidaqmx's import) is attach's
            return TwinHandle(name, self.kind, tw, ("daqmx_shm", board.name, board.device), closers=[board.close],
                              kinder=self)
        from sim_devices.twins.daqmx.twin import SimNidaqmx

        return TwinHandle(name, self.kind, tw, SimNidaqmx(board), closers=[board.close], kinder=self)

    def sense(self, twin: Any, t_s: float, wrench: Sequence[float], *, publish: bool) -> None:
        s = twin.settings
        twin.board.set_ai(s.ai_force_channel, (float(wrench[0]) - s.ai_force_offset_N) / s.ai_force_N_per_V)

    def step_alone(self, twin: Any, t_s: float) -> None:
        s, board = twin.settings, twin.board
        board.set_ai(s.ai_position_channel, (ALONE_POSITION_M - s.ai_position_offset_m) / s.ai_position_m_per_V)
        board.set_ai(s.ai_force_channel, (ALONE_FORCE_N - s.ai_force_offset_N) / s.ai_force_N_per_V)
        due = int(math.floor(t_s * s.sample_rate_hz + 1e-9))
        n = min(max(due - self._alone_ticks, 0), ALONE_MAX_TICKS)
        for _ in range(n):
            board.tick()
        self._alone_ticks = max(self._alone_ticks, due)

    def alone_settings(self, settings_cls: type) -> Any:
        """The driver's defaults: seed 003's channels and scales, which ``step_alone`` uses too."""
        return settings_cls()

    def fire(self, twin: Any, fault: str, arg: int | None) -> None:
        board = twin.board
        if fault == "overrun":
            board.sim_overrun()
        elif fault == "underflow":
            board.sim_underflow()
        elif fault == "late":
            board.sim_late(int(arg or 1))
        elif fault == "gone":
            board.sim_gone()
        else:
            raise NotImplementedError(f"a {self.kind} has no fault {fault!r}")
