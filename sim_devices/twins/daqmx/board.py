"""The DAQ board's state: ``SimDaq``, one block the world writes and the twin's tasks read.

The board (assumed: an NI M/X-series card, 16 AI and 4 AO channels, 16-bit converters):

* the world sets each input's true volts (``set_ai``), reads each output (``ao``) and calls
  ``tick()`` once per sample clock (one world step); an input read is what the ADC makes of it
  at the clock: clipped at the channel's configured range and quantised to 16 bits over it;
* an output holds the volts last written, quantised to 16 bits over its range; a value outside
  the range is refused (DAQmx -200561);
* faults (the world's controls): ``sim_overrun`` (the next read raises -209800, or the code
  given), ``sim_underflow`` (the next write raises -209801, or the code given), ``sim_late(n)``
  (the next n waits report late), ``sim_gone`` (every call raises -201003 from then on).

Block layout (little-endian, ``BLOCK_SIZE`` bytes)::

    0     4s, u32, u32, u32     magic b"HDAQ", version, AI channels, AO channels   host, once
    64    u32                   world seq (odd while writing)                      world
    72    u64                   sample clocks so far                               world
    80    f64 x 16              AI volts of the last sample clock                  world
    216   u64, u64              the clock's edge 0 and period, ns (0: none)        world
    256   u32 x 6               overrun req, overrun code, underflow req,          world
                                underflow code, late req, gone
    320   u32                   output seq (odd while writing)                     runtime
    328   u64                   writes so far                                      runtime
    336   f64 x 4               AO volts                                           runtime
    512   f64 x 16 x RING       the AI volts of sample clock n at row n % RING     world

The ring is the board's acquisition buffer, which buffered (finite, continuous) tasks read: row
n is written before the counter says n, and a reader that finds the counter ``RING`` or more past
the first row it read has read overwritten rows (DAQmx -200279).

The clock (real time only, ``clock_edges``): sample n is the runtime's from edge 0 + n periods
(``time.perf_counter_ns``, CLOCK_MONOTONIC, the same in every process), so the world may publish
it before its edge; until then every read of the runtime's side gives sample n - 1 (its ring row),
the world publishing at most one sample ahead. Period 0 (lockstep, and before the world's loop)
shows each sample as it is published.

A fault request is a counter the world raises; each ``SimNidaqmx`` keeps how many it has served.
Each side writes only its own region, under a sequence lock (odd while writing; the reader
retries), relying on stores becoming visible in program order (x86-64 TSO), as
``sim_devices.twins.ethercat.shm_wire`` does; the runtime attaches without registering the block with
multiprocessing's resource tracker, so only the world unlinks it.

Decisions taken here (the twin's, where the sources are silent):

* Before the first ``tick`` the inputs read as set, so a world's initial state is visible at
  bring-up; from then on ``set_ai`` takes effect at the next ``tick``.
* The 16-bit codes span the range with both ends exact (``2**16 - 1`` steps): a clipped input
  reads exactly at its range end.
* Per-sample work kept lean (lockstep runs 10 kHz rigs as fast as the machine goes): a channel
  name is parsed once per name (``_channel_index`` is cached; a refusal is not; the world looks
  its channels up once, ``channel_index``, then calls ``set_ai_at`` / ``ao_at``); the staged
  inputs are a float64 ``array`` whose bytes ``tick`` copies into the ring row and, inside the
  same sequence lock, to the newest sample (no pack of 16 arguments; the counter is one store
  through a u64 view; the block is little-endian, so a big-endian host is refused at import);
  and ``sample(n)`` unpacks only the first ``n`` inputs for a task whose highest channel is
  ``n - 1``. The bytes in the block and every value read are the same as before.
"""
from __future__ import annotations

import functools
import math
import os
import secrets
import struct
import sys
import time
from array import array
from multiprocessing.shared_memory import SharedMemory
from typing import Any

from drivers.daqmx import protocol as ch
from sim_devices.twins.ethercat.shm_wire import _attach_untracked

MAGIC = b"HDAQ"
LAYOUT_VERSION = 3
N_AI = 16
N_AO = 4
#: sample clocks the acquisition buffer holds (assumed: 0.1 s at 10 kHz; a DAQmx buffer is set per task)
RING = 1024
_RING = 512
BLOCK_SIZE = _RING + RING * N_AI * 8
AI_RANGE_V = (-10.0, 10.0)
AO_RANGE_V = (-10.0, 10.0)
SEQLOCK_RETRIES = 100

_HEADER = struct.Struct("<4sIII")
_WORLD = 64
_COUNT = 72
_AI = 80
_EDGE0 = 216
_PERIOD = 224
_FAULTS = 256
_OUT = 320
_WRITES = 328
_AO = 336
_SAMPLE = struct.Struct(f"<Q{N_AI}d")
_OUTPUT = struct.Struct(f"<Q{N_AO}d")
_ROW = struct.Struct(f"<{N_AI}d")
#: the count and the first n inputs of the newest sample, by n
_SAMPLES = {n: struct.Struct(f"<Q{n}d") for n in range(1, N_AI + 1)}
_COUNT_ONLY = struct.Struct("<Q")
_ROW_BYTES = _ROW.size
if sys.byteorder != "little":  # the staged inputs are copied as native float64s (SimDaq._publish)
    raise ImportError("sim_devices.twins.daqmx.board: the block layout is little-endian; this host is not")
_F_OVERRUN, _F_OVERRUN_CODE, _F_UNDERFLOW, _F_UNDERFLOW_CODE, _F_LATE, _F_GONE = range(6)
_FAULT_INDEX = {"overrun": _F_OVERRUN, "underflow": _F_UNDERFLOW, "late": _F_LATE}
#: fault words as indices of the block's u32 view (the tasks' per-sample checks read one word each)
_GONE_AT = _FAULTS // 4 + _F_GONE
_OVERRUN_AT = _FAULTS // 4 + _F_OVERRUN
_UNDERFLOW_AT = _FAULTS // 4 + _F_UNDERFLOW
#: the clock's period as an index of the block's u64 view (the tasks test it on every read)
_PERIOD_AT = _PERIOD // 8
_CODES = 2**ch.ADC_BITS - 1

def _daq_error(message: str, code: int) -> Exception:
    """nidaqmx's ``DaqError`` (or the twin's stand-in), imported when first raised: the world
    process, which owns a board but raises none, never pays nidaqmx's import."""
    from sim_devices.twins.daqmx.nidaqmx_names import DaqError

    return DaqError(message, code)


def _quantise(volts: float, lo: float, hi: float) -> float:
    """What a 16-bit converter over [lo, hi] makes of ``volts`` (clipped at the ends)."""
    if math.isnan(volts):
        volts = lo  # an open input floats to a rail; NaN never comes out of a DAQ
    code = round((min(max(volts, lo), hi) - lo) / (hi - lo) * _CODES)
    return lo + code * (hi - lo) / _CODES


@functools.lru_cache(maxsize=256)  # the world names its channels every step; a refusal is not cached
def _channel_index(name: str, direction: str, device: str) -> int:
    """``ai3`` / ``Dev1/ai3`` -> 3 on this board, or a DaqError as DAQmx gives."""
    dev, _, chan = name.rpartition("/")
    if dev and dev != device:
        raise _daq_error(f"Device identifier is invalid: {dev!r} (this board is {device!r})", ch.INVALID_DEVICE_ID)
    try:
        k = ch.check_channel(chan, direction, "channel")
    except ValueError:
        k = -1
    if not 0 <= k < (N_AI if direction == "ai" else N_AO):
        raise _daq_error(f"Physical channel specified does not exist on this device: {name!r}", ch.PHYSICAL_CHAN_DOES_NOT_EXIST)
    return k


class SimDaq:
    """The board's state in a block of the ``_Layout`` above: the world's side and the twin's."""

    def __init__(self, device: str = "Dev1", *, shared: bool = False, _attach: str | None = None) -> None:
        """A board in this process (lockstep) or in a new shared-memory block (``shared``).

        Args:
            device: The DAQmx device name the tasks address (``Dev1``).
            shared: Create the block in shared memory (the world process, real time).

        Raises:
            ValueError: A device name DAQmx would not take.
        """
        ch.parse_url(f"daqmx://{device}")
        self.device = device
        self._shm: SharedMemory | None = None
        self._owner = _attach is None
        if _attach is not None:
            self._shm = _attach_untracked(_attach)
            buf: Any = self._shm.buf
            magic, version, n_ai, n_ao = _HEADER.unpack_from(buf, 0)
            if (magic, version, n_ai, n_ao) != (MAGIC, LAYOUT_VERSION, N_AI, N_AO):
                self._shm.close()
                raise ValueError(f"shared memory {_attach!r} is not a DAQ board of layout {LAYOUT_VERSION}")
        elif shared:
            name = f"{os.environ.get('HIL_SHM_PREFIX', 'hil')}-daqmx-{secrets.token_hex(6)}"
            self._shm = SharedMemory(name=name, create=True, size=BLOCK_SIZE)
            buf = self._shm.buf
            buf[:BLOCK_SIZE] = bytes(BLOCK_SIZE)
        else:
            buf = memoryview(bytearray(BLOCK_SIZE))
        if self._owner:
            _HEADER.pack_into(buf, 0, MAGIC, LAYOUT_VERSION, N_AI, N_AO)
        self._buf = buf
        self._u32 = buf.cast("I")  # the sequence words and fault counters, one aligned store each
        # the staged inputs as float64s in the block's byte order: a tick copies their bytes into
        # the ring row and the newest sample (what _ROW.pack_into of their values would write)
        self._staged = array("d", bytes(_ROW.size))
        self._staged_bytes = memoryview(self._staged).cast("B")
        self._u64 = buf.cast("Q")  # the sample counter and the writes counter, one aligned store each
        self._f64 = buf.cast("d")  # an output's volts, one aligned store
        self._world_seq = 0
        self._out_seq = 0
        self._shadow: list[Any] | None = None  # [writes, AO volts...] as this view last wrote them
        self._ticked = 0  # the world's own count of its ticks (only the world ticks)

    @classmethod
    def attach(cls, name: str, device: str = "Dev1") -> SimDaq:
        """The runtime's view of a board the world process created (not unlinked by this side).

        Raises:
            FileNotFoundError: No block of that name.
            ValueError: The block is not a DAQ board.
        """
        return cls(device, _attach=name)

    @property
    def name(self) -> str | None:
        """The shared-memory block's name (None for a board in this process)."""
        return None if self._shm is None else self._shm.name

    def close(self) -> None:
        """Release the block (the creating side also unlinks it). Idempotent."""
        shm, self._shm = self._shm, None
        if shm is None:
            return
        # views of the mapping must go before it closes; later calls see an empty board
        self._u32.release()
        self._u64.release()
        self._f64.release()
        self._buf = memoryview(bytearray(BLOCK_SIZE))
        self._u32 = self._buf.cast("I")
        self._u64 = self._buf.cast("Q")
        self._f64 = self._buf.cast("d")
        self._shadow = None
        shm.close()
        if self._owner:
            try:
                shm.unlink()
            except FileNotFoundError:
                pass

    # -- the world's side ------------------------------------------------------------------------
    def channel_index(self, channel: str, direction: str) -> int:
        """The board index of ``channel`` (``ai0`` or ``Dev1/ai0``; ``direction`` "ai" or "ao"),
        for ``set_ai_at`` and ``ao_at``.

        Raises:
            DaqError: not a channel of this board (DAQmx's code).
        """
        return _channel_index(channel, direction, self.device)

    def set_ai(self, channel: str, volts: float) -> None:
        """The true volts at an input (``ai0`` or ``Dev1/ai0``); sampled at the next ``tick``."""
        self.set_ai_at(_channel_index(channel, "ai", self.device), volts)

    def set_ai_at(self, k: int, volts: float) -> None:
        """``set_ai`` of input ``k`` (``channel_index``): the world's per-step call, no name to look up."""
        self._staged[k] = float(volts)
        if not self._ticked:
            self._publish(0)

    def ao(self, channel: str) -> float:
        """The volts an output (``ao0``) drives now."""
        return self.outputs()[1][_channel_index(channel, "ao", self.device)]

    def ao_at(self, k: int) -> float:
        """``ao`` of output ``k`` (``channel_index``)."""
        return _seq_read(self._buf, self._u32, _OUT, _OUTPUT, _WRITES)[1][k]

    def writes(self) -> int:
        """Output writes so far (the runtime's count; one aligned load, no sequence lock: the
        counter only grows, and an aligned 8-byte load is never torn on x86-64)."""
        return self._u64[_WRITES // 8]

    def clock_edges(self, edge0_ns: int, period_ns: int) -> None:
        """From now on sample n is shown from ``edge0_ns + n * period_ns`` (``perf_counter_ns``;
        period 0: at once): the world may publish a sample before its edge."""
        self._u64[_EDGE0 // 8] = edge0_ns
        self._u64[_PERIOD_AT] = period_ns  # after edge 0: a reader that sees the period sees both

    def _hidden(self, count: int, period: int) -> bool:
        """Sample ``count`` was published before its clock edge, which has not come yet (``period``:
        the block's, read by the caller, which tests it first: 0 in lockstep, no clock read then)."""
        return time.perf_counter_ns() < self._u64[_EDGE0 // 8] + count * period

    def tick(self) -> None:
        """One sample clock: the inputs set so far become the newest sample."""
        self._ticked += 1
        self._publish(self._ticked)

    def sim_overrun(self, code: int = ch.READ_NOT_COMPLETE_BEFORE_SAMP_CLK) -> None:
        """The next read raises DAQmx ``code`` (default -209800, HWTSP's AI overrun)."""
        self._fault(_F_OVERRUN_CODE, code & 0xFFFFFFFF)
        self._fault(_F_OVERRUN, self._faults()[_F_OVERRUN] + 1)

    def sim_underflow(self, code: int = ch.WRITE_NOT_COMPLETE_BEFORE_SAMP_CLK) -> None:
        """The next write raises DAQmx ``code`` (default -209801, HWTSP's AO underflow)."""
        self._fault(_F_UNDERFLOW_CODE, code & 0xFFFFFFFF)
        self._fault(_F_UNDERFLOW, self._faults()[_F_UNDERFLOW] + 1)

    def sim_late(self, n: int = 1) -> None:
        """The next ``n`` waits for the sample clock report late."""
        if not (isinstance(n, int) and n >= 1):
            raise ValueError(f"n = {n!r}: expected a count >= 1")
        self._fault(_F_LATE, self._faults()[_F_LATE] + n)

    def sim_gone(self) -> None:
        """The device is removed: every DAQmx call raises -201003 from now on."""
        self._fault(_F_GONE, 1)

    def _publish(self, count: int) -> None:
        u32, buf, staged = self._u32, self._buf, self._staged_bytes
        row = _RING + (count % RING) * _ROW_BYTES
        buf[row:row + _ROW_BYTES] = staged
        self._world_seq = (self._world_seq + 1) & 0xFFFFFFFF
        u32[_WORLD // 4] = self._world_seq  # odd: writing
        self._u64[_COUNT // 8] = count
        buf[_AI:_AI + _ROW_BYTES] = staged  # the newest sample: the same bytes as the ring row
        self._world_seq = (self._world_seq + 1) & 0xFFFFFFFF
        u32[_WORLD // 4] = self._world_seq

    def _fault(self, index: int, value: int) -> None:
        self._u32[_FAULTS // 4 + index] = value & 0xFFFFFFFF

    def _faults(self) -> tuple[int, ...]:
        return struct.unpack_from("<6I", self._buf, _FAULTS)

    def _fault_word(self, index: int) -> int:
        return int(self._u32[_FAULTS // 4 + index])

    # -- reads of either side, consistent under the sequence locks -------------------------------
    @property
    def sample_count(self) -> int:
        """Sample clocks so far (the counter alone: read every tick, so not the whole sample)."""
        count = _seq_read(self._buf, self._u32, _WORLD, _COUNT_ONLY, _COUNT)[0]
        period = self._u64[_PERIOD_AT]
        return count - 1 if period and self._hidden(count, period) else count

    def sample(self, channels: int = N_AI) -> tuple[int, tuple[float, ...]]:
        """(sample clocks so far, the AI volts of the newest one: its first ``channels`` inputs).

        A task reads up to its highest input only: a shorter unpack, the same values.
        """
        body = _SAMPLES[channels] if 0 < channels < N_AI else _SAMPLE
        got = _seq_read(self._buf, self._u32, _WORLD, body, _COUNT)
        period = self._u64[_PERIOD_AT]
        if period and self._hidden(got[0], period):  # before its edge: the one before, from the ring
            count = got[0] - 1
            return count, _ROW.unpack_from(self._buf, _RING + (count % RING) * _ROW_BYTES)[:len(got[1])]
        return got

    def history(self, first: int, last: int) -> list[tuple[float, ...]]:
        """The AI volts of sample clocks ``first`` .. ``last`` (both included) from the ring.

        Raises:
            DaqError: -200279 (SAMPLES_NO_LONGER_AVAILABLE) when a row asked for was overwritten,
                -200284 (SAMPLES_NOT_YET_AVAILABLE) when ``last`` has not come yet.
        """
        if last > self.sample_count:
            raise _daq_error(f"sample clock {last} has not come yet", ch.SAMPLES_NOT_YET_AVAILABLE)
        rows = [_ROW.unpack_from(self._buf, _RING + (n % RING) * _ROW.size) for n in range(first, last + 1)]
        if self.sample_count - first >= RING:
            raise _daq_error(f"Attempted to read samples that are no longer available: sample clock {first} was "
                           f"overwritten (the buffer holds {RING})", ch.SAMPLES_NO_LONGER_AVAILABLE)
        return rows

    def outputs(self) -> tuple[int, tuple[float, ...]]:
        """(writes so far, the AO volts)."""
        return _seq_read(self._buf, self._u32, _OUT, _OUTPUT, _WRITES)

    def _write_ao(self, k: int, volts: float) -> None:
        # one view writes the outputs (it keeps the sequence word too): its copy is the block's
        if self._shadow is None:
            writes, ao = self.outputs()
            self._shadow = [writes, *ao]
        values = self._shadow
        values[0] += 1
        values[k + 1] = volts
        u32 = self._u32
        self._out_seq = (self._out_seq + 1) & 0xFFFFFFFF
        u32[_OUT // 4] = self._out_seq  # odd: writing
        # the counter and the one output that changed, each one store: the bytes _OUTPUT.pack_into
        # of the shadow would write (the other outputs' bytes are already the shadow's)
        self._u64[_WRITES // 8] = values[0]
        self._f64[_AO // 8 + k] = volts
        self._out_seq = (self._out_seq + 1) & 0xFFFFFFFF
        u32[_OUT // 4] = self._out_seq


def _seq_read(buf: Any, u32: Any, seq_at: int, body: struct.Struct, body_at: int) -> tuple[int, tuple[float, ...]]:
    # one aligned 4-byte load per sequence word (a u32 view); struct.pack_into of the writer's
    # sequence would zero the word first, which a reader could see, so writers store through it too
    i = seq_at // 4
    seq = u32[i]  # the first try outside the loop: in lockstep, and nearly always in real time, the only one
    if not seq & 1:
        values = body.unpack_from(buf, body_at)
        if u32[i] == seq:
            return values[0], values[1:]  # a u64 unpacks as an int
    for _ in range(SEQLOCK_RETRIES - 1):
        seq = u32[i]
        if seq & 1:
            continue
        values = body.unpack_from(buf, body_at)
        if u32[i] == seq:
            return int(values[0]), values[1:]
    # the writer was preempted inside its few stores: the values are at most one update apart
    values = body.unpack_from(buf, body_at)
    return int(values[0]), values[1:]


def run_loopback_board(conn: Any, period_s: float = 1e-4, loop: tuple[str, str] = ("ao0", "ai0"),
                       fixed: dict[str, float] | None = None, max_s: float = 30.0) -> None:
    """A stand-alone real-time board for tests and benchmarks (run it in its own process).

    Creates a shared board, sends its spec ``("daqmx_shm", name, "Dev1")`` over ``conn``, then
    every ``period_s`` (sleeping between steps, catching up in a burst when late, as the world
    process does) copies the output ``loop[0]`` to the input ``loop[1]``, holds the ``fixed``
    inputs and ticks, until ``conn`` receives anything or closes, the parent dies, or ``max_s``
    passes. Unlinks the board on the way out.
    """
    import ctypes

    try:  # 1 ns timer slack, as the world process: the default 50 µs would make every step late
        ctypes.CDLL(None).prctl(29, ctypes.c_ulong(1), 0, 0, 0)
    except (OSError, AttributeError):
        pass
    board = SimDaq(shared=True)
    parent = os.getppid()
    try:
        for chan, v in (fixed or {}).items():
            board.set_ai(chan, v)
        conn.send(("daqmx_shm", board.name, board.device))
        t0 = time.perf_counter()
        n = 0
        while os.getppid() == parent and not conn.poll() and n * period_s < max_s:
            n += 1
            delay = t0 + n * period_s - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            board.set_ai(loop[1], board.ao(loop[0]))
            board.tick()
    except (EOFError, BrokenPipeError, OSError):
        pass
    finally:
        board.close()
        conn.close()
