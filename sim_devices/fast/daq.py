"""The NI DAQ as a fast twin: a board of plain lists with the 16-bit converters, no DAQmx task API.

The wire path (``drivers.daqmx.device`` through ``sim_devices.twins.daqmx.twin.SimNidaqmx`` on a
``SimDaq`` board): the world stages the inputs' volts (``set_ai``), each sample clock (``tick``)
makes them the newest sample, the driver's stream reader reads that sample through each channel's
16-bit converter over the channel's range, and its writer puts the output's volts through the
output's converter onto the board (``ao``), where the world reads them at its next step.

Kept: all of that arithmetic, in the same operations (so the same bits): the converters' clip and
rounding to 2**16 - 1 codes over each channel's [min, max] V, an open (NaN) input read at its low
rail, the sample clock count the driver's freshness comes from, the output held between writes.
The board offers the world the names it uses (``set_ai``, ``ao``, ``tick``, and by index
``channel_index``, ``set_ai_at``, ``ao_at``), so seed 003's world
runs it unchanged.

Dropped: the task API (tasks, channels by name at run time, timing, streams, the shared-memory
block with its sequence locks, the sample history), every fault of the wire twin (``overrun``,
``underflow``, ``late``, ``gone``) and the wait on the sample clock (lockstep has no wall clock).
"""
from __future__ import annotations

import math

from drivers.daqmx import protocol as ch

#: inputs and outputs of the board (the wire twin's board has as many)
N_AI, N_AO = 16, 4
_CODES = 2**ch.ADC_BITS - 1


def quantise(volts: float, lo: float, hi: float) -> float:
    """What a 16-bit converter over [lo, hi] V makes of ``volts`` (clipped; NaN reads as ``lo``)."""
    if volts != volts:
        volts = lo
    span = hi - lo
    return lo + round((min(max(volts, lo), hi) - lo) / span * _CODES) * span / _CODES


def channel_index(name: str, direction: str, n: int) -> int:
    """``ai3`` or ``Dev1/ai3`` -> 3.

    Raises:
        ValueError: not a channel of this direction on the board.
    """
    k = ch.check_channel(name.rpartition("/")[2], direction, "channel")
    if not 0 <= k < n:
        raise ValueError(f"channel = {name!r}: expected {direction}0..{direction}{n - 1}")
    return k


class FastBoard:
    """The world's side of the DAQ (``set_ai``, ``ao``, ``tick``) and the sample the device reads.

    Attributes:
        count: sample clocks so far.
        sample: the newest sample's input volts (before the converters), by input.
        outputs: the output volts (after the converter), by output.
    """

    def __init__(self) -> None:
        self.count = 0
        self._staged = [0.0] * N_AI
        self.sample = [0.0] * N_AI
        self.outputs = [0.0] * N_AO
        self._index: dict[tuple[str, str], int] = {}  # the world names its channels every step

    def _k(self, name: str, direction: str) -> int:
        k = self._index.get((name, direction))
        if k is None:
            k = self._index[(name, direction)] = channel_index(name, direction, N_AI if direction == "ai" else N_AO)
        return k

    def channel_index(self, channel: str, direction: str) -> int:
        """The board index of ``channel`` (``direction`` "ai" or "ao"), for ``set_ai_at`` and ``ao_at``.

        Raises:
            ValueError: not a channel of this direction on the board.
        """
        return self._k(channel, direction)

    def set_ai(self, channel: str, volts: float) -> None:
        """The true volts at an input; sampled at the next ``tick`` (before the first, at once)."""
        self.set_ai_at(self._k(channel, "ai"), volts)

    def set_ai_at(self, k: int, volts: float) -> None:
        """``set_ai`` of input ``k`` (``channel_index``)."""
        self._staged[k] = float(volts)
        if not self.count:
            self.sample[k] = self._staged[k]

    def ao(self, channel: str) -> float:
        """The volts an output drives now."""
        return self.outputs[self._k(channel, "ao")]

    def ao_at(self, k: int) -> float:
        """``ao`` of output ``k`` (``channel_index``)."""
        return self.outputs[k]

    def tick(self) -> None:
        """One sample clock: the inputs staged so far become the newest sample."""
        self.count += 1
        self.sample = list(self._staged)


class FastDaq:
    """What the world holds of a fast DAQ (``board``, as the wire twin's ``DaqmxTwin``) and what its device uses.

    Attributes:
        board: the ``FastBoard``.
        settings: the driver's settings (channels, ranges, scales).
    """

    def __init__(self, settings: object) -> None:
        self.board = FastBoard()
        self.settings = settings
        s = settings
        b = self.board
        self._pos_k = b._k(s.ai_position_channel, "ai")  # type: ignore[attr-defined]
        self._force_k = b._k(s.ai_force_channel, "ai")  # type: ignore[attr-defined]
        self._ao_k = b._k(s.ao_channel, "ao")  # type: ignore[attr-defined]
        self._ai = (s.ai_min_V, s.ai_max_V)  # type: ignore[attr-defined]
        self._ao = (s.ao_min_V, s.ao_max_V)  # type: ignore[attr-defined]

    def read_volts(self) -> tuple[int, float, float]:
        """(sample clocks so far, position monitor V, probe V) as the converters read the newest sample."""
        b, (lo, hi) = self.board, self._ai
        smp = b.sample
        return b.count, quantise(smp[self._pos_k], lo, hi), quantise(smp[self._force_k], lo, hi)

    def write_volts(self, volts: float) -> None:
        """The modulation output's volts through its converter (the caller checked the range).

        Raises:
            ValueError: not finite.
        """
        if not math.isfinite(volts):
            raise ValueError(f"volts = {volts!r}: expected a finite output voltage")
        lo, hi = self._ao
        self.board.outputs[self._ao_k] = quantise(volts, lo, hi)
