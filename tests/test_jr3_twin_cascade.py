"""The JR3 twin's filter cascade on Python floats: the same words, to the bit, as the numpy form it
replaced (issue 18 item 3: per-sample numpy on 8-sample arrays cost 672 µs a lockstep tick on seed 000),
and no numpy call on the world's per-step path."""
from __future__ import annotations

import random
from collections.abc import Iterator

import numpy as np
import pytest

from drivers.jr3 import protocol as p
from sim_devices.twins.jr3 import cascade
from sim_devices.twins.jr3 import twin as twin_mod
from sim_devices.twins.jr3.twin import ADC_BITS, SAMPLE_RATE_HZ, Jr3Twin

_ALPHA = cascade.ALPHA
_CHUNK = 32
_POW = (1.0 - _ALPHA) ** np.arange(1, _CHUNK + 1)


def _numpy_lowpass(y0: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The cascade's filter as the twin computed it before (closed form per chunk, ``np.cumsum``)."""
    out = np.empty_like(x, dtype=float)
    y = np.asarray(y0, dtype=float)
    for s in range(0, len(x), _CHUNK):
        xc = x[s:s + _CHUNK]
        cp = _POW[:len(xc), None]
        out[s:s + len(xc)] = cp * (y + _ALPHA * np.cumsum(xc / cp, axis=0))
        y = out[s + len(xc) - 1]
    return out


class NumpyCascadeTwin(Jr3Twin):
    """The twin with its samples computed by the numpy code it had before (the reference)."""

    def _segment(self, n: int) -> None:
        ks = np.arange(self._k + 1, self._k + n + 1)
        self._k += n
        self._count_x = (self._count_x + n) & 0xFFFF
        noise = self._rng.standard_normal((n, 6)) * np.array(self._noise)
        if self._watchdog:
            return
        sat = p.sat_value(ADC_BITS)
        unit = np.array([1.0, 1.0, 1.0, 0.1, 0.1, 0.1])
        load = (np.array(self._wrench) + np.array(self._bias) + noise) / unit
        raw = np.rint(load * p.COUNTS_PER_FULL_SCALE / self._max_fs_words)
        for i in self._saturate:
            raw[:, i] = sat
        raw = np.clip(raw, -sat, sat)
        last = np.abs(raw[-1])
        self._raw = [int(v) for v in raw[-1]]
        self._sat_bits = int(sum(1 << i for i in range(6) if last[i] >= sat))
        self._warnings = int(sum(1 << i for i in range(6) if last[i] >= p.NEAR_SAT_DEFAULT))
        seq = np.clip(np.rint(raw * np.array(self._ratio) - np.array(self._offsets)), -0x8000, 0x7FFF)
        f = np.array(self._filt)
        f[0] = seq[-1]
        seq_ks = ks
        self._counts[0] = (self._counts[0] + n) & 0xFFFF
        for m in range(1, 7):
            if m > 1:
                take = seq_ks % (4 ** (m - 1)) == 0
                seq, seq_ks = seq[take], seq_ks[take]
                if not len(seq):
                    break
                self._counts[m - 1] = (self._counts[m - 1] + len(seq)) & 0xFFFF
            seq = _numpy_lowpass(f[m], seq)
            f[m] = seq[-1]
        self._filt = f.tolist()


@pytest.fixture
def pair(request: pytest.FixtureRequest) -> Iterator[tuple[Jr3Twin, Jr3Twin]]:
    noise = request.param
    a = Jr3Twin(seed=3, noise_std_N_Nm=noise, offset_N_Nm=(0.5, -0.25, 1.0, 0.01, 0.0, -0.02))
    b = NumpyCascadeTwin(seed=3, noise_std_N_Nm=noise, offset_N_Nm=(0.5, -0.25, 1.0, 0.01, 0.0, -0.02))
    try:
        yield a, b
    finally:
        a.close()
        b.close()


def _words(tw: Jr3Twin) -> bytes:
    with open(tw.path, "rb") as fh:
        return fh.read()


def _command(tw: Jr3Twin, code: int, at: int | None = None, values: tuple[int, ...] = ()) -> None:
    if at is not None:
        tw._write_words(at, values)
    tw._slots[p.COMMAND_WORD0] = code


@pytest.mark.parametrize("pair", [(0.0,) * 6, (0.4, 0.4, 0.6, 0.01, 0.01, 0.01)], indirect=True,
                         ids=["noise-free", "noisy"])
def test_scalar_cascade_gives_the_numpy_words_to_the_bit(pair: tuple[Jr3Twin, Jr3Twin]) -> None:
    """Thousands of advances of uneven lengths (1 to 80 samples: chunks of 32 split inside one),
    a reset of offsets, a change of full scales and a saturated axis: every word equal after each."""
    new, ref = pair
    rnd = random.Random(11)
    t = 0.0
    for i in range(1500):
        t += rnd.choice((1, 2, 7, 8, 8, 8, 33, 80)) / SAMPLE_RATE_HZ
        fz = rnd.uniform(-300, 390) if i % 7 else rnd.choice((-900.0, 850.0))  # now and then beyond the ADC
        w = (rnd.uniform(-150, 150), rnd.uniform(-50, 50), fz, rnd.uniform(-9, 9),
             rnd.gauss(0, 0.5), rnd.gauss(0, 0.01))
        if i == 300:
            for tw in pair:
                _command(tw, p.CMD_RESET_OFFSETS)
        if i == 600:
            for tw in pair:
                _command(tw, p.CMD_SET_FULL_SCALES, p.FULL_SCALE, (100, 120, 250, 80, 90, 100))
        if i == 900:
            for tw in pair:
                tw.sim_saturate("fy")
        publish = i % 5 == 0
        for tw in pair:
            tw.advance_to(t, w, publish=publish)
        if publish:
            assert _words(new) == _words(ref), f"words differ after advance {i} (t = {t:.6f} s)"
    for tw in pair:
        tw.publish()
    assert _words(new) == _words(ref)
    assert new._filt == ref._filt  # every filter's state, not only its rounded word
    assert new.sim_commands == ref.sim_commands == [p.CMD_RESET_OFFSETS, p.CMD_SET_FULL_SCALES]


def test_a_world_step_calls_no_numpy(monkeypatch: pytest.MonkeyPatch) -> None:
    """The lockstep path (noise-free twin, no publish) runs on Python floats: with the module's
    numpy made unusable it still computes, and its words then equal a twin's that had numpy."""
    class NoNumpy:
        def __getattr__(self, name: str) -> object:
            raise AssertionError(f"numpy.{name} called on the per-step path")

    with Jr3Twin() as a, Jr3Twin() as b:
        monkeypatch.setattr(twin_mod, "np", NoNumpy())
        for k in range(1, 200):
            a.advance_to(k * 1e-3, (1.0 * k, -2.0, 30.0, 0.1, 0.2, -0.3), publish=False)
        monkeypatch.undo()
        for k in range(1, 200):
            b.advance_to(k * 1e-3, (1.0 * k, -2.0, 30.0, 0.1, 0.2, -0.3), publish=False)
        a.publish()
        b.publish()
        assert _words(a) == _words(b)
        assert a._filt[1][2] != 0.0  # it did compute


def test_the_rounding_without_builtins_is_rint() -> None:
    """The held-load path rounds by adding and taking away 1.5 * 2^52: np.rint's values, ties to even."""
    rnd = random.Random(5)
    values = [k + 0.5 for k in range(-40000, 40000)] + [rnd.uniform(-70000, 70000) for _ in range(20000)]
    values += [0.49999999999999994, -0.49999999999999994, 2.5, -2.5, 32767.5, -32768.5]
    got = [(v + cascade.ROUND) - cascade.ROUND for v in values]
    assert got == np.rint(np.array(values)).tolist()
