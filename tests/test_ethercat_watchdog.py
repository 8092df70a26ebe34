"""Issue 17, item 13 (EtherCAT): ``devices.<axis>.watchdog_s`` reaches the slave's SM watchdog and the twin honours it.

Before, the rig's ``watchdog_s`` was only checked against the rate: the slave kept whatever
watchdog it had (the twin's constructor value). Now bring-up writes ESC register 0x0420 through
pysoem's ``CdefSlave.set_watchdog``, in lockstep over ``LocalWire`` and across processes over the
shared-memory wire.
"""
from __future__ import annotations

import threading
import uuid
from typing import Any

import pytest

from drivers.errors import TransportError
from drivers.ethercat import protocol as ecat
from drivers.ethercat.device import CspDevice
from drivers.ethercat.drive import CspAxisDriver
from drivers.profiles.cia402 import State
from sim_devices.twins.ethercat.master import LocalWire, SimMaster
from sim_devices.twins.ethercat.shm_wire import ShmWireClient, ShmWireHost
from sim_devices.twins.ethercat.slave import CspSlaveTwin

CPM = 1.0e6
PERIOD_S = 0.001


class Lockstep:
    def __init__(self, twin: CspSlaveTwin) -> None:
        self.twin, self.t_s = twin, 0.0

    def __call__(self) -> None:
        self.t_s += PERIOD_S
        self.twin.cycle(self.t_s)
        self.twin.position_actual_m = self.twin.position_demand_m


def _device(twin: CspSlaveTwin, watchdog_s: float) -> tuple[CspDevice, Lockstep]:
    master = SimMaster(LocalWire(twin))
    master.open("sim")
    dev = CspDevice.from_transport("z", master, CspDevice.Settings(counts_per_m=CPM, watchdog_s=watchdog_s))
    return dev, Lockstep(twin)


@pytest.mark.parametrize("rig_s, twin_s", [(0.02, 1.0), (0.5, 0.1)])
def test_the_rigs_watchdog_is_the_slaves(rig_s: float, twin_s: float) -> None:
    twin = CspSlaveTwin(counts_per_m=CPM, watchdog_s=twin_s)  # the slave's own setting before bring-up
    dev, wait = _device(twin, rig_s)
    try:
        dev.activate(wait)
        assert twin.esc_registers[0x0420] == round(rig_s / 100e-6)  # 100 µs units at the divider 2498
        for _ in range(5):
            dev.read(wait.t_s)
            dev.write({"position": 0.0})
            wait()
        silent = 0
        while twin.sim_state.al_state == ecat.OP_STATE and silent < 2000:  # the master stops sending
            wait()
            silent += 1
        state = twin.sim_state
        assert (state.al_state, state.al_status) == (ecat.SAFEOP_STATE | ecat.STATE_ERROR, ecat.AL_STATUS_SM_WATCHDOG)
        # the rig's time, not the slave's own, to the cycle
        assert silent * PERIOD_S == pytest.approx(rig_s, abs=2 * PERIOD_S)
        assert state.cia402_state in (State.FAULT_REACTION_ACTIVE, State.FAULT) and state.error_code == 0x8130
    finally:
        dev.deactivate(wait)
        dev.close()


def test_a_slave_that_refuses_the_watchdog_stops_the_bring_up_naming_it() -> None:
    twin = CspSlaveTwin(counts_per_m=CPM)
    master = SimMaster(LocalWire(twin))
    master.open("sim")
    twin.register_write = lambda address, data: 1  # type: ignore[method-assign] - a slave without 0x0420
    driver = CspAxisDriver(master, counts_per_m=CPM, watchdog_s=0.05)
    wait = Lockstep(twin)
    try:
        with pytest.raises(TransportError, match=r"setting the SM watchdog to 50 ms \(watchdog_s\) failed: WkcError"):
            driver.bring_up(wait)
    finally:
        driver.disable(wait)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), 7.0])
def test_an_sm_watchdog_the_register_cannot_hold_is_refused(bad: float) -> None:
    master = SimMaster(LocalWire(CspSlaveTwin(counts_per_m=CPM)))
    master.open("sim")
    try:
        with pytest.raises(ValueError, match="watchdog_s = .*16 bits of 100 µs"):
            CspAxisDriver(master, counts_per_m=CPM, watchdog_s=bad)
    finally:
        master.close()


def test_the_register_write_crosses_the_shared_memory_wire() -> None:
    twin = CspSlaveTwin(counts_per_m=CPM, watchdog_s=1.0)
    host = ShmWireHost(twin, name=f"hil_wd_{uuid.uuid4().hex[:12]}")
    stop = threading.Event()

    def serve() -> None:  # the world process's side, serviced as its loop does
        while not stop.wait(0.0005):
            host.service()

    server = threading.Thread(target=serve, name="shm-host")
    server.start()
    client = ShmWireClient(host.name)
    try:
        master = SimMaster(client)
        master.open("shm")
        assert master.config_init() == 1
        master.slaves[0].set_watchdog("processdata", 25.0)
        assert twin.esc_registers[0x0420] == 250 and twin._esc.watchdog_s == pytest.approx(0.025)
        with pytest.raises(AttributeError):
            master.slaves[0].set_watchdog("sm", 25.0)
        master.close()
    finally:
        stop.set()
        server.join(5.0)
        client.close()
        host.close()
    assert not server.is_alive()
