"""Device side of the JR3 PCI receiver: the DSP's sensor map in a shared-memory file.

The file (``/dev/shm/<HIL_SHM_PREFIX>-jr3-<hex>``, ``path``) holds the sensor map as the PCI
slots do: word w at byte 4w, a little-endian u32 whose low half is the word. The driver maps
the same file (``drivers.jr3.device.Jr3ShmTransport(path)``): in lockstep in the same process,
in real time from the control process while the world process owns the twin. The twin has no
clock or thread: the world calls ``advance_to(t_s, wrench_N_Nm)`` and the twin computes every
8 kHz sample up to ``t_s``, executes command word 0 and writes the words once at the end (no
reader can look between two samples of one call in lockstep; in real time the world calls it
often enough that the counters step as the DSP's would).

Modelled, from ``docs/protocols.md`` 1.3: identity words (copyright in the high
bytes, serial, model, software version, units, ADC bits, channels), min/max/default/current full
scales, raw channels 1..6 with raw_time at 1 MHz, decoupled filter0 (offsets removed) and the
cascade filter1..6, count1..6 and count_x, saturation and near-saturation bits from the raw ADC
counts, the commands 0x05nn, 0x06nn, 0x0700, 0x0800, 0x0a00 with their latencies, system_busy,
watchdog and sensor-change bits. Decisions where the documents are silent:

* The filters are first-order low-passes (the order is not documented): filter n is computed
  at 8 kHz / 4^(n-1) from filter n-1, with its cutoff 1/16 of its rate.
* Coupling is the identity (the raw channels are the decoupled values at the max full scale);
  the calibration stream (channel 7), peaks, rate data and load envelopes stay zero.
* Only the all-zero transform is applied (the link list's rotations are not modelled): a
  use_transform of a non-empty list is answered -1, so nothing relies on it silently.
* The upper half of each slot holds the sign extension of its word, so a reader that forgot
  to truncate ``readl`` sees it.
* Saturation bits are not latched (only sensor_change is said to latch): they show the last
  sample of an ``advance_to``.
* The DSP takes a command at the first sample after it is written, applies offsets after 2 ms
  and full scales / transforms after 4 ms of system_busy, then writes 0 (done) or -1 (bad).
* full_scale[] and offsets[] are parameter words the host writes before a command
  (``docs/protocols.md`` 1.1, "Commands"): the twin writes them only when the DSP itself changes
  them (power-up, 0x0800 reset offsets, a completed or refused 0x0a00, 0x0700 with the offsets it
  took), never at a publish, so words written between two publishes are what the command reads.
  Decision (the sources are silent on what a host sees there meanwhile): between the write and
  the command the words hold what the host wrote.
* A refused 0x0a00 (a full scale <= 0 or above max_full_scale) answers -1, the header's
  "negative number on error"; which negative number the DSP uses is not found (1.2).
* The samples are computed on Python floats, not numpy arrays (issue 18): a lockstep world step
  is 8 samples, and numpy's per-call cost on arrays of 8 made the cascade ~670 µs of a seed 000
  tick. Each filter keeps the closed form it had in numpy (per chunk of 32 inputs counted from
  the first of an ``advance_to``, y_k = c^k (y_0 + alpha sum c^-j x_j), summed in order as
  ``np.cumsum`` does), so every word and every filter state is the same float64 to the bit
  (``tests/test_jr3_twin_cascade.py`` runs the numpy form beside it); the plain recurrence
  would round differently and change recorded bytes. With the twin's own noise off (as worlds
  use it: they add theirs to the wrench) the load is held over a call, so one raw count serves
  all its samples and no random numbers are drawn (the generator serves only that noise).
* Cheaper held-load steps (issue 18, seed 000; ``tests/test_jr3_twin_fast_paths.py`` holds them to
  the numpy forms' words): filter 1's alpha * running sums depend on the input alone and are looked
  up per input (``cascade.held_sums``, at most ``_HELD_SUMS_MAX`` kept per step length); only the
  filter-1 outputs filter 2 takes, and the last, are formed; the publish packs each block with
  one ``struct`` (zero words as padding, a slot as its word in a signed 32-bit integer).
"""
from __future__ import annotations

import math
import mmap
import os
import secrets
import struct
from collections.abc import Sequence

import numpy as np

from drivers.jr3 import protocol as p
from sim_devices.twins.jr3.cascade import (
    ALPHA,
    CHUNK,
    POW,
    ROUND,
    TAKES_PERIOD,
    filter_takes,
    held_plan,
    held_sums,
    lowpass,
)
from sim_devices.twins.jr3.words import COUNT_BLOCK as _COUNT_BLOCK
from sim_devices.twins.jr3.words import FILTER_BLOCK as _FILTER_BLOCK
from sim_devices.twins.jr3.words import RAW_BLOCK as _RAW_BLOCK
from sim_devices.twins.jr3.words import six as _six
from sim_devices.twins.jr3.words import slot as _slot
from sim_devices.twins.jr3.words import slots as _slots

SAMPLE_RATE_HZ = 8000.0
MAX_FULL_SCALE_N_NM = (200.0, 200.0, 400.0, 12.0, 12.0, 12.0)
"""The default sensor's max full scales, N and N*m (a 67M25-like sensor)."""
MIN_FULL_SCALE_N_NM = (25.0, 25.0, 50.0, 1.5, 1.5, 1.5)
NOISE_STD_N_NM = (0.02, 0.02, 0.03, 0.0008, 0.0008, 0.0008)
SERIAL_NO = 4711
MODEL_NO = 2567
SOFTWARE_VER_NO = 302
ADC_BITS = 16
COPYRIGHT = "(C) JR3 INC TWIN"
CAL_CRC_BAD_AFTER_PLUG_S = 1.0
"""cal_crc_bad after a sensor change, s ("should clear within a couple of seconds")."""

_SIZE = p.SENSOR_WORDS * p.BYTES_PER_WORD
_WORD = struct.Struct("<I")
_BUSY_SAMPLES = round(p.BUSY_TIME_S * SAMPLE_RATE_HZ)
_OFFSET_SAMPLES = round(p.OFFSET_TIME_S * SAMPLE_RATE_HZ)
_UNIT = (1.0, 1.0, 1.0, 0.1, 0.1, 0.1)
"""Word units of the axes: N for forces, dN*m for moments (the twin's units 1)."""
_SAT = float(p.sat_value(ADC_BITS))
_CPFS = p.COUNTS_PER_FULL_SCALE
_NEAR_SAT = p.NEAR_SAT_DEFAULT
_HELD_SUMS_MAX = 4096
"""Held inputs whose running sums a twin keeps per segment length (then it starts afresh: the
world's inputs are a few counts of noise around the load, so a few hundred are in use at a time)."""


class Jr3Twin:
    """A JR3 channel's DSP serving its sensor map in a shared-memory file."""

    def __init__(self, *, seed: int = 0, noise_std_N_Nm: Sequence[float] = NOISE_STD_N_NM,
                 max_full_scale_N_Nm: Sequence[float] = MAX_FULL_SCALE_N_NM,
                 offset_N_Nm: Sequence[float] = (0.0,) * 6) -> None:
        """Create the file and power the DSP up (offsets set from ``offset_N_Nm``).

        Args:
            seed: the noise generator's seed.
            noise_std_N_Nm: white noise per axis, N and N*m (zeros: noise-free).
            max_full_scale_N_Nm: the sensor's max full scales (also the initial full scales).
            offset_N_Nm: a static bias of the unloaded sensor, N and N*m (the DSP's offsets
                start at zero, so it shows in the data until offsets are reset).

        Raises:
            ValueError: a sequence that is not six finite numbers (full scales > 0).
        """
        self._noise = _six(noise_std_N_Nm, "noise_std_N_Nm", lo=0.0)
        self._noisy = any(v > 0.0 for v in self._noise)
        max_fs = _six(max_full_scale_N_Nm, "max_full_scale_N_Nm", lo=1e-9)
        self._bias = _six(offset_N_Nm, "offset_N_Nm")
        self._rng = np.random.default_rng(seed)
        # units 1: N and dN*m; the words are integers in those units
        self._max_fs_words = np.array([round(v if i < 3 else v * 10) for i, v in enumerate(max_fs)], dtype=np.int64)
        self._max_fs_f = [float(v) for v in self._max_fs_words]
        name = f"{os.environ.get('HIL_SHM_PREFIX', 'hil')}-jr3-{secrets.token_hex(6)}"
        self._path = f"/dev/shm/{name}"
        fd = os.open(self._path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o600)
        try:
            os.ftruncate(fd, _SIZE)
            self._mm: mmap.mmap | None = mmap.mmap(fd, _SIZE)
        except BaseException:
            os.close(fd)
            os.unlink(self._path)
            raise
        os.close(fd)
        self._slots = np.frombuffer(self._mm, dtype="<u4")
        self._raw_slots = self._slots[p.RAW_CHANNELS:p.RAW_CHANNELS + 16 * p.RAW_CHANNEL_WORDS].reshape(16, p.RAW_CHANNEL_WORDS)
        self._filter_slots = self._slots[p.FILTER0:p.FILTER0 + p.N_FILTERS * p.FILTER_WORDS].reshape(p.N_FILTERS, p.FILTER_WORDS)
        self._k = 0  # samples computed so far
        self._t_s = 0.0
        self._wrench: tuple[float, ...] = (0.0,) * 6
        self._fs_words = self._max_fs_words.copy()
        # plain lists, not arrays: the cascade runs on scalars (see "Decisions taken here")
        self._offsets = [0.0] * 6  # counts at the current full scale
        self._ratio = [1.0] * 6  # max full scale / full scale: raw counts -> data counts
        self._filt = [[0.0] * 6 for _ in range(p.N_FILTERS)]
        self._sat_bits = 0
        self._counts = [0] * 6
        self._count_x = 0
        self._errors = 0
        self._warnings = 0
        self._pending: tuple[int, int] | None = None  # (code, due sample)
        self._frozen = False
        self._watchdog = 0
        self._saturate: set[int] = set()
        self._crc_bad_until = -1  # sample until which cal_crc_bad shows
        self._busy_until = -1  # sample until which system_busy shows
        self._raw = [0.0] * 6  # the last sample's raw counts (integral floats)
        self._held_sums: dict[int, dict[float, list[float]]] = {}  # n -> x -> held_sums(x, n)
        self.sim_commands: list[int] = []
        self._write_static()
        self._write_dynamic()

    # -- lifecycle -----------------------------------------------------------------------------
    @property
    def path(self) -> str:
        """The shared-memory file, for ``Jr3ShmTransport(path)``."""
        return self._path

    @property
    def t_s(self) -> float:
        """The time of the last sample computed, s."""
        return self._t_s

    def close(self) -> None:
        """Unmap and unlink the file; calling it again does nothing."""
        mm, self._mm = self._mm, None
        if mm is None:
            return
        del self._slots, self._filter_slots, self._raw_slots
        mm.close()
        try:
            os.unlink(self._path)
        except FileNotFoundError:
            pass

    def __enter__(self) -> Jr3Twin:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the simulated world's side --------------------------------------------------------------
    def advance_to(self, t_s: float, wrench_N_Nm: Sequence[float] | None = None, *, publish: bool = True) -> None:
        """Compute every 8 kHz sample up to ``t_s`` with ``wrench_N_Nm`` applied (held from now on).

        Args:
            t_s: the world's time, s (earlier than the last sample: nothing happens).
            wrench_N_Nm: Fx Fy Fz in N, Mx My Mz in N*m on the sensor; None keeps the last one.
            publish: write the words into the map now. A lockstep world that advances in several
                steps between two reads of the map publishes once, at its last step (``publish()``):
                nobody reads the map in between, and writing it costs more than the samples.

        Raises:
            ValueError: a wrench that is not six finite numbers.
            RuntimeError: the twin is closed.
        """
        if self._mm is None:
            raise RuntimeError("Jr3Twin is closed")
        if wrench_N_Nm is not None:
            w = tuple(map(float, wrench_N_Nm))
            # x - x is 0.0 for a finite x and NaN otherwise: one sum checks all six (else the full check raises)
            if len(w) != 6 or (w[0] - w[0]) + (w[1] - w[1]) + (w[2] - w[2]) + (w[3] - w[3]) + (w[4] - w[4]) \
                    + (w[5] - w[5]) != 0.0:
                w = _six(wrench_N_Nm, "wrench_N_Nm")
            self._wrench = w
        n = int(math.floor(t_s * SAMPLE_RATE_HZ + 1e-9)) - self._k
        if n <= 0:
            return
        if self._frozen:  # the DSP stopped: nothing moves, commands are not taken
            self._k += n
            self._t_s = self._k / SAMPLE_RATE_HZ
            return
        self._take_command()
        if self._pending is None:  # no command completes in between: one segment (_run's first case)
            self._segment(n)
        else:
            self._run(n)
        self._t_s = self._k / SAMPLE_RATE_HZ
        if publish:
            self._write_dynamic()

    def publish(self) -> None:
        """Write the dynamic words (data, counters, errors) into the map (see ``advance_to``)."""
        self._write_dynamic()

    # -- test controls -------------------------------------------------------------------------
    def sim_saturate(self, axis: int | str, on: bool = True) -> None:
        """Hold an axis's raw ADC at its saturation value (``fx_sat`` .. ``mz_sat``), or release it."""
        i = p.AXES.index(axis) if isinstance(axis, str) else int(axis)
        if not 0 <= i < 6:
            raise ValueError(f"axis {axis!r}: expected 0..5 or one of {', '.join(p.AXES)}")
        (self._saturate.add if on else self._saturate.discard)(i)

    def sim_watchdog(self, clock_lost: bool = True) -> None:
        """The sensor stops sending: watch_dog (data line bad), and watch_dog2 (data and clock not
        received) when ``clock_lost``; samples and count1..6 stop, count_x goes on."""
        self._watchdog = p.WATCH_DOG | (p.WATCH_DOG2 if clock_lost else 0)

    def sim_reconnect(self) -> None:
        """The sensor is back after a watchdog: data resumes (sensor_change latches, as a plug-in)."""
        if self._watchdog:
            self._watchdog = 0
            self.sim_sensor_change()

    def sim_sensor_change(self) -> None:
        """A sensor is plugged in: sensor_change latches, system_busy for 4 ms, cal_crc_bad for 1 s."""
        self._errors |= p.SENSOR_CHANGE
        self._busy_until = self._k + _BUSY_SAMPLES
        self._crc_bad_until = self._k + round(CAL_CRC_BAD_AFTER_PLUG_S * SAMPLE_RATE_HZ)
        self._write_dynamic()

    def sim_clear_sensor_change(self) -> None:
        """Clear the sensor_change latch (the reset the user must do; its command is not documented)."""
        self._errors &= ~p.SENSOR_CHANGE
        self._write_dynamic()

    def sim_freeze(self, frozen: bool = True) -> None:
        """The DSP stops: no word changes and no command is taken until unfrozen."""
        self._frozen = frozen

    # -- the DSP ---------------------------------------------------------------------------------
    def _run(self, n: int) -> None:
        """Compute ``n`` samples, in segments between two command completions."""
        while n > 0:
            seg = n
            if self._pending is not None:
                seg = min(n, self._pending[1] - 1 - self._k)
                if seg <= 0:  # the command completes at this sample, before its data
                    self._complete(self._pending[0])
                    self._pending = None
                    continue
            self._segment(seg)
            n -= seg

    def _segment(self, n: int) -> None:
        """Compute ``n`` samples on Python floats, each filter's arithmetic that of ``lowpass``
        (inlined here: this runs for every world step)."""
        k0 = self._k
        self._k = k0 + n
        self._count_x = (self._count_x + n) & 0xFFFF
        noise = (self._rng.standard_normal((n, 6)) * self._noise).tolist() if self._noisy else None
        if self._watchdog:  # no sensor data: nothing but the DSP's idle counter moves
            return
        sat = _SAT
        takes = filter_takes(k0 % TAKES_PERIOD, n)
        counts = self._counts
        counts[0] = (counts[0] + n) & 0xFFFF
        for m, take in enumerate(takes, start=2):
            counts[m - 1] = (counts[m - 1] + len(take)) & 0xFFFF
        f, ratio, offsets, mfs, saturate = self._filt, self._ratio, self._offsets, self._max_fs_f, self._saturate
        alpha, pw, chunk = ALPHA, POW, CHUNK
        f0, f1, f2 = f[0], f[1], f[2]
        held = noise is None and n <= chunk
        sums = self._held_sums.get(n) if held else None
        if held and (sums is None or len(sums) > _HELD_SUMS_MAX):
            sums = self._held_sums[n] = {}
        # held: filter 2 is formed with filter 1, then filters 3..6 (below); else filters 2..6 on lists
        take2, plan = held_plan(k0 % TAKES_PERIOD, n) if held else ((), ())
        f_loop = f[3:] if held else f[2:]
        last = n - 1
        c_last = pw[last] if held else 0.0
        sat_bits = warnings = 0
        raws = self._raw
        for a, (w, b, unit) in enumerate(zip(self._wrench, self._bias, _UNIT)):
            if noise is None:  # the load is held over the segment: one raw count for all its samples
                # np.rint then np.clip, on floats without builtin calls: clipping first to the
                # integral bounds gives the same, and adding and taking away 1.5 * 2^52 rounds to
                # the nearest integer, ties to even (|value| < 2^51), as rint does
                if a in saturate:
                    raw = sat
                else:
                    r = (w + b) / unit * _CPFS / mfs[a]
                    raw = (((sat if r > sat else -sat if r < -sat else r) + ROUND) - ROUND)
                q = raw * ratio[a] - offsets[a]
                x = ((32767.0 if q > 32767.0 else -32768.0 if q < -32768.0 else q) + ROUND) - ROUND
                seq = None
            else:
                seq_raw = [sat if a in saturate else min(max(float(round((w + b + row[a]) / unit * _CPFS / mfs[a])), -sat), sat)
                           for row in noise]
                raw = seq_raw[-1]
                seq = [float(min(max(round(r * ratio[a] - offsets[a]), -0x8000), 0x7FFF)) for r in seq_raw]
                x = seq[-1]
            raws[a] = raw  # a float count: the publish makes it an int
            if raw >= _NEAR_SAT or raw <= -_NEAR_SAT:  # abs(raw) >= near-sat (< sat) without the builtin
                warnings |= 1 << a
                if raw >= sat or raw <= -sat:
                    sat_bits |= 1 << a
            f0[a] = x
            # filter 1, on every sample
            y1 = f1[a]
            if sums is not None:
                # alpha * running sums of a held x, looked up (module docstring); filter 1's outputs
                # formed only where filter 2 takes them, and the last (nothing read the others)
                sx = sums.get(x)
                if sx is None:
                    sx = sums[x] = held_sums(x, n)
                f1[a] = c_last * (y1 + sx[last])
                if not take2:
                    continue
                y0 = y = f2[a]
                acc, out = 0.0, []
                for c, c1, j in take2:
                    acc += c1 * (y1 + sx[j]) / c
                    y = c * (y0 + alpha * acc)
                    out.append(y)
                f2[a] = y
                # filters 3..6 on what each takes of the filter before (filter 3 every other step)
                for fm, pairs in zip(f_loop, plan):
                    y0 = y = fm[a]
                    acc, new = 0.0, []
                    for c, j in pairs:
                        acc += out[j] / c
                        y = c * (y0 + alpha * acc)
                        new.append(y)
                    out = new
                    fm[a] = y
                continue
            out = lowpass(y1, [x] * n if seq is None else seq)
            f1[a] = out[-1]
            # the next filters, each on the samples it takes of the filter before
            for fm, take in zip(f_loop, takes):
                y0 = y = fm[a]
                if len(take) <= chunk:
                    acc, new = 0.0, []
                    for c, j in zip(pw, take):
                        acc += out[j] / c
                        y = c * (y0 + alpha * acc)
                        new.append(y)
                    out = new
                else:
                    out = lowpass(y0, [out[j] for j in take])
                    y = out[-1]
                fm[a] = y
        self._sat_bits, self._warnings = sat_bits, warnings

    def _take_command(self) -> None:
        code = _WORD.unpack_from(self._mm, p.COMMAND_WORD0 * p.BYTES_PER_WORD)[0] & 0xFFFF  # once a world step
        if code == 0 or code & 0x8000 or self._pending is not None:
            return
        self.sim_commands.append(code)
        base = code & 0xFF00
        if base in (p.CMD_SET_FULL_SCALES, p.CMD_USE_TRANSFORM):
            self._busy_until = self._k + _BUSY_SAMPLES
            self._pending = (code, self._k + _BUSY_SAMPLES)
        else:
            self._pending = (code, self._k + _OFFSET_SAMPLES)

    def _complete(self, code: int) -> None:
        base, arg = code & 0xFF00, code & 0xFF
        ok = True
        if code == p.CMD_RESET_OFFSETS:
            self._offsets = [o + v for o, v in zip(self._offsets, self._filt[0])]
            self._write_offsets()
        elif code == p.CMD_SET_OFFSETS:
            self._offsets = [float(p.to_s16(int(v))) for v in self._slots[p.OFFSETS:p.OFFSETS + 6]]
        elif base == p.CMD_USE_OFFSET and arg < 16:
            self._slots[p.OFFSET_NUM] = arg  # one offset set is modelled: choosing one keeps it
        elif base == p.CMD_USE_TRANSFORM and arg < 16:
            link = int(self._slots[p.TRANSFORMS + 16 * arg]) & 0xFFFF
            ok = link == 0
            if ok:
                self._slots[p.TRANSFORM_NUM] = arg
        elif code == p.CMD_SET_FULL_SCALES:
            new = np.array([p.to_s16(int(v)) for v in self._slots[p.FULL_SCALE:p.FULL_SCALE + 6]], dtype=np.int64)
            ok = bool(np.all(new > 0) and np.all(new <= self._max_fs_words))
            if ok:  # offsets are counts of the full scale: keep what they mean
                self._offsets = (np.array(self._offsets) * self._fs_words / new).tolist()
                self._filt = (np.array(self._filt) * self._fs_words / new).tolist()
                self._fs_words = new
                self._ratio = (self._max_fs_words / new).tolist()
                self._write_offsets()  # rescaled to the new full scale
        else:
            ok = False
        if not ok and code == p.CMD_SET_FULL_SCALES:
            self._write_words(p.FULL_SCALE, self._fs_words)  # the DSP keeps its full scales
        self._slots[p.COMMAND_WORD0] = _slot(0 if ok else -1)

    def _write_words(self, at: int, values: Sequence[int] | np.ndarray) -> None:
        self._slots[at:at + len(values)] = _slots(values)

    def _write_offsets(self) -> None:
        """Write the DSP's offsets into offsets[] (only when the DSP changed them: see the module)."""
        self._write_words(p.OFFSETS, np.clip(np.rint(np.array(self._offsets)), -0x8000, 0x7FFF))

    def _write_static(self) -> None:
        s = self._write_words
        s(p.COPYRIGHT, p.encode_copyright(COPYRIGHT))
        s(p.DEFAULT_FS, self._max_fs_words)
        min_fs = [round(v if i < 3 else v * 10) for i, v in enumerate(MIN_FULL_SCALE_N_NM)]
        s(p.MIN_FULL_SCALE, min_fs)
        s(p.MAX_FULL_SCALE, self._max_fs_words)
        s(p.FULL_SCALE, self._fs_words)
        self._write_offsets()
        s(p.NEAR_SAT_VALUE, (p.NEAR_SAT_DEFAULT, p.to_s16(p.sat_value(ADC_BITS))))
        s(p.EEPROM_VER_NO, (1, SOFTWARE_VER_NO, 45, 2024, SERIAL_NO, MODEL_NO, 120, 2024, 1, ADC_BITS, 0x3F, 0))

    def _error_word(self) -> int:
        """The errors word the receiver shows at this step (watchdog, saturation, busy, CRC)."""
        k, errors = self._k, self._errors | self._watchdog | (0 if self._watchdog else self._sat_bits)
        if k < self._busy_until:
            errors |= p.SYSTEM_BUSY
        return errors | p.CAL_CRC_BAD if k < self._crc_bad_until else errors

    def _write_dynamic(self) -> None:
        if self._mm is None:
            return
        k = self._k
        errors = self._error_word()
        raw_time = _slot(round(k * 1e6 / SAMPLE_RATE_HZ) & 0xFFFF)
        # each block packed by one struct (module docstring): numpy on these 6 x 7 values cost a
        # lockstep tick ~60k instructions more
        mm, t, r = self._mm, raw_time, self._raw
        _RAW_BLOCK.pack_into(mm, p.RAW_CHANNELS * p.BYTES_PER_WORD, t, 10000, t, int(r[0]), t, int(r[1]), t,
                             int(r[2]), t, int(r[3]), t, int(r[4]), t, int(r[5]), t, t, t, t, t, t, t, t, t)
        # full_scale[] and offsets[] are not rewritten here: they are the host's parameters.
        # np.rint then np.clip to s16 as before: clipping first to the integral bounds gives the
        # same, and the 1.5 * 2^52 trick rounds ties to even as rint does
        _FILTER_BLOCK.pack_into(mm, p.FILTER0 * p.BYTES_PER_WORD, *[
            int(((32767.0 if v > 32767.0 else -32768.0 if v < -32768.0 else v) + ROUND) - ROUND)
            for row in self._filt for v in row])
        _COUNT_BLOCK.pack_into(mm, p.COUNT1 * p.BYTES_PER_WORD, *[
            (w - 0x10000 if w & 0x8000 else w) for w in (*self._counts, 0, self._count_x, self._warnings, errors & 0xFFFF)])

