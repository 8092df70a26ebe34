"""DeviceClock's sleep before the device's wait (issue 18): a loop paced by a device that spins
until its sample must leave its core idle between ticks, or the kernel's RT budget stops it
~50 ms a second. Paced here by a device that keeps its own perf_counter crystal, as the DAQ twin's
board does across processes."""
from __future__ import annotations

import time
from types import SimpleNamespace

import pytest

from hil.config.load import load_config
from hil.run_services import clock_for
from hil.runtime.clock_device import DeviceClock

PERIOD_S = 2e-3
PERIOD_NS = 2_000_000


class CrystalDevice:
    """Samples every PERIOD_NS from its start on perf_counter; ``wait`` spins to the next one (as
    the twin's wait and DAQmx's poll wait mode do) and records when it was entered."""

    def __init__(self) -> None:
        self.t0_ns = time.perf_counter_ns()
        self.delivered = 0
        self.entered_ns: list[int] = []

    def slot_ns(self, k: int) -> int:
        return self.t0_ns + k * PERIOD_NS

    def wait(self) -> bool:
        now = time.perf_counter_ns()
        self.entered_ns.append(now)
        k = (now - self.t0_ns) // PERIOD_NS + 1  # the next sample clock
        while time.perf_counter_ns() < self.slot_ns(k):
            pass
        late = k - self.delivered > 1
        self.delivered = k
        return late


def test_the_wait_sleeps_to_the_spin_before_the_expected_sample() -> None:
    dev = CrystalDevice()
    c = DeviceClock(PERIOD_S, dev.wait, spin_fraction=0.25)
    c.start()
    expected: list[float | None] = []
    for _ in range(20):
        # the sample the clock's grid expects next, as the clock itself computes it before its sleep
        grid0 = c._grid0_ns
        expected.append(None if grid0 is None else grid0 + (c._samples + 1) * PERIOD_NS)
        c.wait()
        c.tick_done()
    # every call after the first came after the clock's sleep: no earlier than a quarter period
    # before the sample its grid expected. time.sleep never returns early, so this holds on any
    # machine, however late a wake was (the expectation is the clock's, not the test's idea of
    # which slot a delayed wake belonged to: beside a CPU hog that idea was a slot off); without
    # the sleep each call would come right after the previous tick, three quarters of a period
    # earlier.
    for k in range(1, 20):
        due = expected[k]
        assert due is not None
        assert dev.entered_ns[k] >= due - PERIOD_NS // 4 - 1_000, f"call {k} did not sleep first"
        assert due >= dev.slot_ns(1)  # the grid is the device's, not ahead of it


def _recorded_sleeps(monkeypatch: pytest.MonkeyPatch) -> list[float]:
    """Every ``time.sleep`` the clock asks for, s (and slept, so the pacing stays real)."""
    asked: list[float] = []
    real = time.sleep

    def sleep(s: float) -> None:
        asked.append(s)
        real(s)

    monkeypatch.setattr(time, "sleep", sleep)
    return asked


def test_without_a_spin_fraction_the_device_paces_alone(monkeypatch: pytest.MonkeyPatch) -> None:
    dev = CrystalDevice()
    c = DeviceClock(PERIOD_S, dev.wait)
    asked = _recorded_sleeps(monkeypatch)
    c.start()
    for _ in range(5):
        c.wait()
        c.tick_done()
    assert (c.ticks, asked) == (5, [])


@pytest.mark.parametrize("bad", [-0.1, 1.5, float("nan"), "half"])
def test_a_spin_fraction_outside_the_period_is_refused(bad: object) -> None:
    with pytest.raises(ValueError, match=r"spin_fraction = .*: expected None or a fraction of the period in \[0, 1\]"):
        DeviceClock(PERIOD_S, lambda: False, spin_fraction=bad)  # type: ignore[arg-type]


def test_a_device_paced_rig_sleeps_by_its_spin_fraction(monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = load_config("deploy/rigs/seed003.toml", ["rig.spin_fraction=0.3"])
    assert cfg.clock != "realtime"
    dev = CrystalDevice()
    rig = SimpleNamespace(devices={cfg.clock: SimpleNamespace(sample_clock_waiter=lambda: dev.wait)})
    c = clock_for(cfg, rig, lockstep=False)  # type: ignore[arg-type]
    assert isinstance(c, DeviceClock)
    asked = _recorded_sleeps(monkeypatch)
    c.start()
    for _ in range(20):
        c.wait()
        c.tick_done()
    # each tick here is empty, so after every wake the clock sleeps to 0.3 of the rig's period
    # before the next sample: never more than the other 0.7 (a tick the host held up may skip it)
    assert asked, "a device-paced rig never slept between its ticks"
    assert max(asked) <= 0.7 * cfg.period_s + 1e-9
