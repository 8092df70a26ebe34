"""The CANopen twin's SYNC window follows the 0x1006 the driver writes from the rig's ``sync_period_s``
(issue 21 item 1, issue 18 item 2): the longer of the twin's floor and 1.5 communication cycle periods.

Before: the window was the twin's fixed ``sync_timeout_s`` (0.1 s) whatever 0x1006 said, so a rig
cycling slower than that had its drive stopped between two SYNCs. Lockstep: the driver and the twin
on one python-can ``virtual`` channel, one period per ``wait``.
"""
from __future__ import annotations

import uuid

import can
import pytest

import drivers.cia402.protocol as cop
from drivers.cia402.device import Cia402CanDriver
from drivers.profiles.cia402 import State
from sim_devices.twins.cia402.twin import Cia402CanTwin
from sim_devices.twins.cia402.watchdogs import SYNC_LOSS_PERIODS, MasterWatchdog

NODE = 2


def test_the_window_is_the_longer_of_the_floor_and_one_and_a_half_periods() -> None:
    w = MasterWatchdog(sync_timeout_s=0.1)
    w.written(cop.OBJ_COMM_CYCLE_PERIOD, 0, 1000)  # 1 ms: the floor
    assert w.sync_window_s == pytest.approx(0.1)
    w.written(cop.OBJ_COMM_CYCLE_PERIOD, 0, 200_000)  # 200 ms: 1.5 periods
    assert w.sync_window_s == pytest.approx(SYNC_LOSS_PERIODS * 0.2)
    w.synced(1.0)
    assert w.check(1.25) is None  # one period late is not a lost master
    assert "no SYNC for 0.310 s (> 0.3 s, 0x1006 = 200000 µs)" in (w.check(1.31) or "")


@pytest.mark.parametrize("period_s", [0.2, 0.15])
def test_a_rig_cycling_slower_than_the_floor_keeps_its_drive_enabled(period_s: float) -> None:
    channel = f"sw-{uuid.uuid4().hex}"
    twin = Cia402CanTwin(can.Bus(interface="virtual", channel=channel), node_id=NODE, coulomb_Nm=0.0)  # floor 0.1 s
    settings = Cia402CanDriver.Settings(mode="csp", node_id=NODE, counts_per_m=twin.counts_per_m,
                                        rated_torque_Nm=twin.rated_torque_Nm, max_torque_Nm=2 * twin.rated_torque_Nm,
                                        heartbeat_ms=100, sync_period_s=period_s)
    driver = Cia402CanDriver.from_url("axis", f"can://virtual/{channel}?node={NODE}", settings)
    t = [0.0]

    def wait() -> None:
        t[0] += period_s
        twin.advance_to(t[0])

    try:
        driver.activate(wait)
        assert twin.master_watchdog.cycle_us == round(period_s * 1e6)  # what the rig's key made the driver write
        x0 = twin.position_m
        for _ in range(20):  # 3-4 s of a slow rig
            reading = driver.read(t[0])
            assert reading.problem is None
            driver.write({"position": x0})
            wait()
        assert twin.master_watchdog.trips == []
        assert twin.sim_state.cia402_state is State.OPERATION_ENABLED
    finally:
        driver.close()
        twin.close()
