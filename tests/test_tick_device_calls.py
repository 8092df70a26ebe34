"""The 10 kHz tick's device calls and clock, second pass (issue 18, item 1).

Each test asserts the opposite of what the tick did before: the DAQ read its acquired-sample count
on every tick although its own sample clock paced the loop; every read built a new ``Reading``;
the device clock did its histogram and refit bookkeeping between the wake-up and the tick's work.
The DAQ runs against its twin (a board process stepped at 100 µs, through shared memory, as in
real time); the clock against a scripted device.
"""
from __future__ import annotations

import multiprocessing
from collections.abc import Iterator
from multiprocessing.shared_memory import SharedMemory
from typing import Any

import pytest

from drivers.daqmx.device import DaqmxDevice
from hil.runtime.clock_device import DeviceClock
from sim_devices.twins.base import make_twin
from sim_devices.twins.daqmx.twin import attach, run_loopback_board

PERIOD_S = 1e-4


@pytest.fixture
def board_device() -> Iterator[DaqmxDevice]:
    """An activated DAQ on a real-time board process (100 µs sample clock), released afterwards."""
    ctx = multiprocessing.get_context("spawn")
    here, there = ctx.Pipe()
    proc = ctx.Process(target=run_loopback_board, args=(there, PERIOD_S), kwargs={"fixed": {"ai1": 0.5}, "max_s": 20.0},
                       name="daqmx-board")
    proc.start()
    there.close()
    spec = None
    dev = None
    try:
        assert here.poll(10.0), "the board process sent no spec"
        spec = here.recv()
        # a loaded machine can starve the board process: waits bounded by 1 s
        dev = DaqmxDevice.open("daq", attach(spec), DaqmxDevice.Settings(timeout_s=1.0))
        dev.activate(lambda: None)
        yield dev
    finally:
        if dev is not None:
            dev.deactivate(lambda: None)
            dev.close()
        here.send("stop")
        proc.join(5.0)
        if proc.is_alive():
            proc.kill()
            proc.join(5.0)
        here.close()
        if spec is not None:  # a killed board process leaves its block behind
            try:
                shm = SharedMemory(name=spec[1])
            except FileNotFoundError:
                pass
            else:
                shm.close()
                shm.unlink()


def _count_reads(monkeypatch: pytest.MonkeyPatch, dev: DaqmxDevice) -> list[int]:
    """Count reads of the AI task's ``in_stream.total_samp_per_chan_acquired`` (the twin's own property runs)."""
    cls = type(dev._ai.in_stream)
    prop = cls.total_samp_per_chan_acquired
    calls = [0]

    def counted(stream: Any) -> int:
        calls[0] += 1
        return prop.fget(stream)

    monkeypatch.setattr(cls, "total_samp_per_chan_acquired", property(counted))
    return calls


def test_a_daq_paced_by_its_own_clock_takes_freshness_from_the_waits(board_device: DaqmxDevice,
                                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    dev = board_device
    calls = _count_reads(monkeypatch, dev)
    clock = DeviceClock(PERIOD_S, dev.sample_clock_waiter())
    clock.start()
    fresh = []
    for _ in range(200):
        clock.wait()
        fresh.append(dev.read(clock.now_s()).fresh)
        dev.write({"position": 30e-6})
        clock.tick_done()
    assert calls[0] == 0  # before: one DAQmx property call a tick, 200 here
    assert all(fresh)  # every tick after a wait has a new sample
    assert not dev.read(clock.now_s()).fresh  # a second read without a wait is a repeat


def test_a_failed_wait_puts_the_daq_back_on_the_sample_count(board_device: DaqmxDevice,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    dev = board_device
    wait = dev.sample_clock_waiter()
    wait()
    assert dev.read(0.0).fresh
    dev._ai._closed = True  # the twin's task refuses every call from now on, as a released task does
    with pytest.raises(Exception):
        wait()
    dev._ai._closed = False
    calls = _count_reads(monkeypatch, dev)
    dev.read(0.0)
    assert calls[0] == 1  # the waits no longer pace: the count says what is fresh again


def test_the_daq_refills_one_reading_with_this_ticks_values() -> None:
    s = DaqmxDevice.Settings()
    h = make_twin("daq", "daqmx", s, {}, realtime=False, seed=0)
    dev = DaqmxDevice.open("daq", h.endpoint, s)
    try:
        dev.activate(lambda: None)
        board = h.twin.board
        board.set_ai("ai0", 2.0)
        board.set_ai("ai1", 1.0)
        board.tick()
        first = dev.read(0.0)
        got_first = dict(first.values), first.fresh
        board.set_ai("ai0", 4.0)
        board.set_ai("ai1", -1.0)
        board.tick()
        second = dev.read(0.0)
        assert second is first  # before: a new Reading and dict every tick
        assert list(second.values) == ["position", "force.x"]
        assert got_first[1] and second.fresh
        assert got_first[0]["position"] == pytest.approx(40e-6, rel=1e-3)
        assert second.values["position"] == pytest.approx(80e-6, rel=1e-3)  # this tick's, not the last
        assert second.values["force.x"] == pytest.approx(-0.2e-3, rel=1e-3)
        assert not dev.read(0.0).fresh and second.problem is None
    finally:
        dev.deactivate(lambda: None)
        dev.close()
        h.close()


class _Scripted:
    """A device waking the loop at scripted wall-clock times (ns), never late."""

    def __init__(self, wakes: list[int]) -> None:
        self.now_ns = 1_000_000
        self._wakes = iter(wakes)

    def clock_ns(self) -> int:
        return self.now_ns

    def wait(self) -> bool:
        self.now_ns = next(self._wakes)
        return False


def test_the_device_clock_books_lateness_after_the_ticks_work() -> None:
    period_ns = int(PERIOD_S * 1e9)
    wakes = [1_000_000 + k * period_ns + (30_000 if k == 3 else 0) for k in range(1, 7)]
    dev = _Scripted(wakes)
    c = DeviceClock(PERIOD_S, dev.wait, clock_ns=dev.clock_ns)
    c.start()
    for k in range(1, 6):
        late_s = c.wait()
        assert c._lateness.n == k - 1  # before: added between the wake-up and the tick's work
        assert late_s == pytest.approx(30e-6 if k == 3 else 0.0, abs=1e-9)  # what the tick needs, at once
        c.tick_done()
        assert c._lateness.n == k
    assert c.lateness.max_us == pytest.approx(30.0)
    c.wait()  # without tick_done: the next wait or a read of ``lateness`` books it
    assert c.lateness.n == 6
