"""The amplifier on a 10 kHz rig (seed 003): its port is polled at most at 1 kHz, not every tick.

Issue 18 measured the 10 kHz tick; the amplifier, there for set-up and status, was read at the
loop's rate. Lockstep on the twin's byte pipe: one tick advances the twin 100 µs.
"""
from __future__ import annotations

from typing import Any

import pytest

from drivers.piezojena.device import MIN_POLL_S, PiezoJenaDevice
from sim_devices.twins.piezojena.twin import PiezoJenaTwin

PERIOD_S = 1.0e-4


def _run(model: str, ticks: int, **settings: Any) -> tuple[int, list[Any], PiezoJenaDevice]:
    """(polls, readings, device) over ``ticks`` ticks of a 10 kHz loop (a poll sets the next one's time)."""
    s = PiezoJenaDevice.Settings(model=model, period_s=PERIOD_S, position_every_s=0.02, **settings)
    twin = PiezoJenaTwin(model, endpoint="pipe", channel=0)
    twin.open()
    dev = PiezoJenaDevice.open("amp", twin.client(), s)
    k = 0

    def cycle() -> None:
        nonlocal k
        k += 1
        twin.advance_to(k * PERIOD_S)

    try:
        dev.activate(cycle)
        readings: list[Any] = []
        polls = 0
        for _ in range(ticks):
            cycle()
            before = dev._next_poll_s
            readings.append(dev.read(k * PERIOD_S))
            polls += dev._next_poll_s != before
        return polls, readings, dev
    finally:
        dev.close()
        twin.close()


@pytest.mark.parametrize("model", ["nv40", "30dv", "ddrive"])
def test_a_10khz_loop_polls_the_amplifier_at_most_at_1khz(model: str) -> None:
    polls, readings, dev = _run(model, 2000)  # 0.2 s
    assert polls <= 2000 * PERIOD_S / MIN_POLL_S + 1  # the bound: 1 kHz
    assert polls >= 2000 * PERIOD_S / MIN_POLL_S - 1  # and no slower than the derived interval
    fresh = [i for i, r in enumerate(readings) if r.fresh]
    assert len(fresh) >= 5  # the position still comes in (position_every_s = 0.02: ~10 in 0.2 s)
    assert all(r.problem is None for r in readings)
    assert all(not readings[i + 1].fresh for i in fresh if i + 1 < len(readings))  # a repeat is never fresh


def test_poll_every_s_sets_the_interval_and_the_default_is_derived_from_the_line() -> None:
    polls, _, _ = _run("nv40", 1000, poll_every_s=PERIOD_S)
    assert polls == 1000  # every tick, as the driver did before
    polls, _, _ = _run("nv40", 1000, poll_every_s=5e-3)
    assert 19 <= polls <= 21
    s = PiezoJenaDevice.Settings(model="nv40")
    assert PiezoJenaDevice.poll_interval_s(s) == MIN_POLL_S  # 19200 baud: a byte in 0.52 ms, under 1 ms
    with pytest.raises(ValueError, match="poll_every_s"):
        PiezoJenaDevice.Settings(poll_every_s=-1.0)
