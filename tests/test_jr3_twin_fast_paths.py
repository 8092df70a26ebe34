"""The JR3 twin's cheaper lockstep paths (issue 18 item 3, seed 000): the held-load cascade that
looks filter 1's running sums up and forms only the outputs filter 2 takes, and the publish packed
by ``struct`` instead of numpy. Both must give the words and filter states the numpy forms gave,
to the bit."""
from __future__ import annotations

import random

import numpy as np
import pytest
from test_jr3_twin_cascade import NumpyCascadeTwin, _command, _words

from drivers.jr3 import protocol as p
from sim_devices.twins.jr3 import twin as twin_mod
from sim_devices.twins.jr3.twin import SAMPLE_RATE_HZ, Jr3Twin
from sim_devices.twins.jr3.words import slot as _slot


class NumpyPublishTwin(NumpyCascadeTwin):
    """The reference twin: the numpy cascade, and the numpy publish the twin had before."""

    def _write_dynamic(self) -> None:
        if self._mm is None:
            return
        k = self._k
        errors = self._error_word()
        raw_time = _slot(round(k * 1e6 / SAMPLE_RATE_HZ) & 0xFFFF)
        rv = self._raw_slots
        rv[:, 0] = raw_time
        rv[:, 2:] = 0
        rv[7:, 1] = 0
        rv[0, 1] = 10000
        rv[1:7, 1] = [_slot(int(v)) for v in self._raw]
        w = np.clip(np.rint(np.array(self._filt)), -0x8000, 0x7FFF).astype(np.int64) & 0xFFFF
        fv = self._filter_slots
        fv[:, :6] = w | np.where(w & 0x8000, 0xFFFF0000, 0)
        fv[:, 6:] = 0
        self._slots[p.COUNT1:p.COUNT1 + 10] = [_slot(v) for v in (*self._counts, 0, self._count_x, self._warnings, errors)]


def _world_wrench(rnd: random.Random, fx_N: float) -> tuple[float, ...]:
    """What a world senses: a load on x and a few counts of noise on every axis (inputs repeat)."""
    n = [rnd.gauss(0.0, 0.05) for _ in range(6)]
    return (fx_N + n[0], n[1], n[2], 0.01 * n[3], 0.01 * n[4], 0.01 * n[5])


def test_world_steps_give_the_numpy_words_and_states_to_the_bit() -> None:
    """A world's 1 ms steps (8 samples), now and then 7 or 9, published every sixth, through a
    reset of offsets, a change of full scales, saturation, a watchdog and a sensor change."""
    offset = (0.8, 0.02, -0.03, 0.001, -0.0005, 0.0002)
    new, ref = Jr3Twin(offset_N_Nm=offset, noise_std_N_Nm=(0.0,) * 6), \
        NumpyPublishTwin(offset_N_Nm=offset, noise_std_N_Nm=(0.0,) * 6)
    try:
        pair = (new, ref)
        rnd = random.Random(4)
        k = 0
        for i in range(6000):
            k += rnd.choice((8,) * 20 + (7, 9))
            fx = 5.0 + 3.0 * np.sin(i / 300.0) if i < 4000 else 250.0  # then beyond the ADC on x
            w = _world_wrench(rnd, fx)
            if i == 700:
                for tw in pair:
                    _command(tw, p.CMD_RESET_OFFSETS)
            if i == 2000:
                for tw in pair:
                    _command(tw, p.CMD_SET_FULL_SCALES, p.FULL_SCALE, (100, 120, 250, 80, 90, 100))
            if i == 3000:
                for tw in pair:
                    tw.sim_saturate("fz")
            if i == 4500:
                for tw in pair:
                    tw.sim_watchdog(True)
            if i == 4700:
                for tw in pair:
                    tw.sim_reconnect()
            publish = i % 6 == 0
            for tw in pair:
                tw.advance_to(k / SAMPLE_RATE_HZ, w, publish=publish)
            if publish:
                assert _words(new) == _words(ref), f"words differ after step {i}"
        assert new._filt == ref._filt
        assert new._counts == ref._counts and new._counts[0] > 0x8000  # the counters wrapped past the sign bit
        assert new._held_sums  # the lookup was used
    finally:
        new.close()
        ref.close()


def test_the_publish_packs_the_numpy_words() -> None:
    """Negative, rounding-tie, clipped and saturated values, counters with the sign bit set and
    every error bit: the packed words equal the numpy form's."""
    new, ref = Jr3Twin(), NumpyPublishTwin()
    try:
        rnd = random.Random(9)
        for case in range(200):
            filt = [[rnd.choice((rnd.uniform(-40000.0, 40000.0), rnd.randint(-33000, 33000) + 0.5, -0.0, 0.0,
                                 32767.5, -32768.5, 1e6, -1e6)) for _ in range(6)] for _ in range(p.N_FILTERS)]
            raw = [float(rnd.randint(-32767, 32767)) for _ in range(6)]
            counts = [rnd.randint(0, 0xFFFF) for _ in range(6)]
            for tw in (new, ref):
                tw._filt = [list(row) for row in filt]
                tw._raw = list(raw)
                tw._counts = list(counts)
                tw._count_x = rnd.randint(0, 0xFFFF) if tw is new else new._count_x
                tw._warnings = tw._sat_bits = case & 0x3F
                tw._errors = (case * 2654435761) & 0xFFFF
                tw._busy_until = tw._crc_bad_until = tw._k + (case & 1)
                tw.publish()
            assert _words(new) == _words(ref), f"case {case}"
    finally:
        new.close()
        ref.close()


def test_the_running_sums_kept_are_bounded(monkeypatch: pytest.MonkeyPatch) -> None:
    """Inputs that never repeat do not grow the lookup past its bound, and the words stay right."""
    monkeypatch.setattr(twin_mod, "_HELD_SUMS_MAX", 16)
    new, ref = Jr3Twin(noise_std_N_Nm=(0.0,) * 6), NumpyPublishTwin(noise_std_N_Nm=(0.0,) * 6)
    try:
        for i in range(1, 400):
            w = (0.37 * i, -0.21 * i, 0.5 * i, 0.01 * i, -0.003 * i, 0.002 * i)
            for tw in (new, ref):
                tw.advance_to(i * 1e-3, w)
            assert all(len(d) <= 16 + 6 for d in new._held_sums.values())  # one segment past the bound
        assert sum(len(d) for d in new._held_sums.values()) > 0
        assert _words(new) == _words(ref)
        assert new._filt == ref._filt
    finally:
        new.close()
        ref.close()
