"""One EtherCAT master, many slaves: drivers sharing a line, in lockstep and across processes."""
from __future__ import annotations

import multiprocessing
import os
import secrets
import struct
import sys
import threading
import time
import types
from collections.abc import Iterator, Sequence
from multiprocessing.shared_memory import SharedMemory
from typing import Any

import pytest

from drivers.profiles.cia402 import State
from drivers.errors import DeviceStateError, DriveFaultError, TransportError
from drivers.ethercat import protocol as ecat
from drivers.ethercat.axis import DriveLimits
from drivers.ethercat.drive import CspAxisDriver
from drivers.ethercat.master import SharedMaster, shared_master
from sim_devices.twins.ethercat.master import LocalWire, NetworkInterfaceNotOpenError, SimMaster
from sim_devices.twins.ethercat.slave import CspSlaveTwin
from sim_devices.twins.ethercat.shm_wire import ShmWireClient, ShmWireHost, block_size
from test_ethercat import JOIN_TIMEOUT_S, MOVE_TIMEOUT_CYCLES, SPAWN_TIMEOUT_S, simulation_process, stop_simulation

CPM = 1.0e7  # counts per metre
PERIOD_S = 0.001
STARTS_M = (0.02, 0.05)


class Lockstep:
    """wait_cycle for lockstep: one SYNC0 period for every twin on the line; each axis follows its demand."""

    def __init__(self, twins: Sequence[CspSlaveTwin]) -> None:
        self.twins = tuple(twins)
        self.t_s = 0.0

    def __call__(self) -> None:
        self.t_s += PERIOD_S
        for twin in self.twins:
            twin.cycle(self.t_s)
            twin.position_actual_m = twin.position_demand_m


def make_twins(n: int = 2) -> list[CspSlaveTwin]:
    twins = [CspSlaveTwin(counts_per_m=CPM, name=f"SIM-CSP-{k + 1}") for k in range(n)]
    for twin, start in zip(twins, STARTS_M):
        twin.position_actual_m = start
    return twins


def make_line() -> tuple[list[CspSlaveTwin], SimMaster, Lockstep]:
    """Two twins on one LocalWire, an opened master over it, and the lockstep wait for both."""
    twins = make_twins()
    master = SimMaster(LocalWire(twins))
    master.open("sim")
    return twins, master, Lockstep(twins)


@pytest.fixture
def line() -> Iterator[tuple[list[CspSlaveTwin], SimMaster, list[CspAxisDriver], Lockstep]]:
    twins, master, wait = make_line()
    drivers = [CspAxisDriver(master, slave_index=k, counts_per_m=CPM, device=f"axis{k + 1}", max_step_m=0.002)
               for k in range(2)]
    try:
        yield twins, master, drivers, wait
    finally:
        for driver in drivers:
            driver.disable(wait)
        assert not master.is_open


@pytest.fixture
def up(line: tuple[list[CspSlaveTwin], SimMaster, list[CspAxisDriver], Lockstep]) -> tuple[list[CspSlaveTwin], SimMaster, list[CspAxisDriver], Lockstep]:
    for driver in line[2]:
        driver.bring_up(line[3])
    return line


def tick(drivers: Sequence[CspAxisDriver], wait: Lockstep, targets: Sequence[float | None]) -> list[Any]:
    """One loop tick: read every driver, write each its target (None: hold), let a period pass."""
    samples = [driver.read() for driver in drivers]
    for driver, sample, x in zip(drivers, samples, targets):
        driver.write(sample.position_m if x is None else x)
    wait()
    return samples


# ----- the line in lockstep -----


def test_two_drivers_bring_their_own_slaves_up_and_command_them_independently(up: Any) -> None:
    twins, master, drivers, wait = up
    assert [s.name for s in master.slaves] == ["SIM-CSP-1", "SIM-CSP-2"]  # line order
    assert master.expected_wkc == 6
    for twin in twins:
        assert twin.sim_state.al_state == ecat.OP_STATE and twin.sim_state.cia402_state is State.OPERATION_ENABLED
    assert [twin.position_demand_m for twin in twins] == pytest.approx(STARTS_M, abs=1 / CPM)  # enabling never moves
    first = tick(drivers, wait, (None, None))
    assert [s.state for s in first] == [State.OPERATION_ENABLED] * 2
    assert [s.wkc for s in first] == [6, 6]  # one frame's working counter: the whole line in OP
    targets = [(STARTS_M[0] + 0.0005 * k, STARTS_M[1] - 0.0003 * k) for k in range(1, 6)]
    readings = [tick(drivers, wait, x) for x in targets]
    readings += [tick(drivers, wait, (None, None)) for _ in range(2)]
    for axis in range(2):  # a command written at tick k is read back at tick k + 2 (test_ethercat)
        assert [r[axis].position_m for r in readings[2:]] == pytest.approx([x[axis] for x in targets], abs=1 / CPM)
        assert twins[axis].sim_state.target_counts == round(targets[-1][axis] * CPM)


def test_each_write_is_a_frame_for_the_line_and_outputs_survive_other_frames(up: Any) -> None:
    twins, master, drivers, wait = up
    tick(drivers, wait, (None, None))
    for driver in drivers:
        driver.read()
    drivers[0].write(STARTS_M[0] + 0.001)
    drivers[1].write(STARTS_M[1] + 0.001)
    assert master._frames_in_flight == 2  # one frame per driver, each for the whole line
    wait()
    samples = [driver.read() for driver in drivers]  # the first read collects both (SOEM sums)
    assert master._frames_in_flight == 0 and [s.wkc for s in samples] == [6, 6]
    assert [t.sim_state.target_counts for t in twins] == [round((x + 0.001) * CPM) for x in STARTS_M]
    # a driver that skips ticks: its outputs stay in the IO map and go out in the other's frames,
    # so its drive keeps its target and its watchdog is fed
    for _ in range(150):  # longer than the 100 ms SM watchdog
        drivers[0].write(STARTS_M[0] + 0.001)
        wait()
        assert drivers[0].read().wkc == 6
    state = twins[1].sim_state
    assert (state.al_state, state.cia402_state) == (ecat.OP_STATE, State.OPERATION_ENABLED)
    assert state.target_counts == round((STARTS_M[1] + 0.001) * CPM)
    with pytest.raises(TransportError, match="working counter -1, expected 6: no frame came back"):
        drivers[1].read()  # it sent nothing since its last read
    drivers[0].write(STARTS_M[0] + 0.001)
    drivers[1].write(STARTS_M[1] + 0.001)
    wait()


def test_a_drive_fault_reaches_only_its_driver(up: Any) -> None:
    twins, master, drivers, wait = up
    tick(drivers, wait, (None, None))
    twins[1].sim_inject_fault(0x2310)
    tick(drivers, wait, (None, None))  # the frame sent before the fault cycle still reads enabled
    healthy = drivers[0].read()
    assert healthy.problem is None and healthy.wkc == 6
    with pytest.raises(DriveFaultError, match="0x2310: continuous over-current") as info:
        drivers[1].read()
    assert info.value.device == "axis2"
    drivers[1].disable(wait)  # the faulted one is taken down; the other goes on
    assert drivers[1].fault is not None and drivers[1].fault.code == 0x2310
    assert twins[1].sim_state.al_state == ecat.INIT_STATE and master.is_open
    x = STARTS_M[0]
    for _ in range(10):
        x += 0.0002
        drivers[0].write(x)
        wait()
        sample = drivers[0].read()
        assert sample.problem is None and sample.wkc == 3  # slave 2 in INIT adds nothing now
    assert twins[0].position_demand_m == pytest.approx(x)
    assert twins[0].sim_state.cia402_state is State.OPERATION_ENABLED
    drivers[0].write(x)


def test_a_slave_off_the_line_fails_only_its_driver_and_the_other_stops_counting_it(up: Any) -> None:
    twins, master, drivers, wait = up
    tick(drivers, wait, (None, None))
    twins[1].sim_disconnect()
    sample = drivers[0].read()  # 3 of 6 per frame: the AL states put the shortfall on slave 2
    assert sample.problem is None and sample.wkc == 3
    with pytest.raises(TransportError, match=r"working counter 6, expected 12 \(2 frames collected at once\): "
                                             r"slave does not answer"):
        drivers[1].read()
    reads = 0
    real_read_state = master.read_state

    def counting_read_state() -> int:
        nonlocal reads
        reads += 1
        return real_read_state()

    master.read_state = counting_read_state  # type: ignore[method-assign]
    for _ in range(3):  # the line expects nothing of slave 2 now: no more diagnosis needed
        drivers[0].write(STARTS_M[0] + 0.0001)
        wait()
        assert drivers[0].read().wkc == 3
    assert reads == 0
    master.read_state = real_read_state  # type: ignore[method-assign]
    twins[1].sim_reconnect()  # back, still in OP: counted again
    drivers[0].write(STARTS_M[0] + 0.0001)
    drivers[1].write(STARTS_M[1])
    wait()
    assert [driver.read().wkc for driver in drivers] == [6, 6]
    drivers[0].write(STARTS_M[0] + 0.0001)
    drivers[1].write(STARTS_M[1])
    wait()


def test_a_shortfall_on_its_own_slave_is_still_its_drivers_error(up: Any) -> None:
    twins, master, drivers, wait = up
    tick(drivers, wait, (None, None))
    twins[0].sim_disconnect()
    with pytest.raises(TransportError, match=r"axis1: working counter 6, expected 12 .*slave does not answer"):
        drivers[0].read()
    assert drivers[1].read().problem is None
    twins[0].sim_reconnect()
    drivers[1].write(STARTS_M[1])
    wait()


def test_one_driver_per_slave() -> None:
    twins, master, wait = make_line()
    first = CspAxisDriver(master, slave_index=0, counts_per_m=CPM, device="x")
    again = CspAxisDriver(master, slave_index=0, counts_per_m=CPM, device="x-again")
    try:
        first.bring_up(wait)
        with pytest.raises(DeviceStateError, match="slave 1 on EtherCAT master .* is brought up by 'x' already"):
            again.bring_up(wait)
        assert first.read().state is State.OPERATION_ENABLED
        first.write(STARTS_M[0])
    finally:
        again.disable(wait)
        assert twins[0].sim_state.al_state == ecat.OP_STATE  # the refused one did not take it down
        first.disable(wait)
    assert not master.is_open


def test_a_driver_added_later_reconfigures_its_slave_alone() -> None:
    """The line was mapped without the second driver's hook: its slave is configured on its own."""
    twins, master, wait = make_line()
    first = CspAxisDriver(master, slave_index=0, counts_per_m=CPM, device="x")
    drivers = [first]
    try:
        first.bring_up(wait)
        assert twins[1].sim_state.al_state == ecat.SAFEOP_STATE  # unclaimed: left in SAFE-OP by config_map
        sample = first.read()
        assert sample.wkc == 4 and sample.problem is None  # 3 for slave 1 in OP + 1 for slave 2's inputs
        first.write(STARTS_M[0])
        limits = DriveLimits(x_min_m=0.0, x_max_m=0.1, max_speed_m_per_s=0.05)
        for attempt in range(2):  # a new driver, then another after it was disabled (slave in INIT)
            late = CspAxisDriver(master, slave_index=1, counts_per_m=CPM, device="y", limits=limits)
            drivers.append(late)
            late.bring_up(wait)
            assert struct.unpack("<I", twins[1].sdo_read(0x6080, 0)[1])[0] == 500_000  # its own hook ran
            assert twins[0].sim_state.cia402_state is State.OPERATION_ENABLED  # the first never left OP
            assert [d.read().wkc for d in (first, late)] == [6, 6]
            first.write(STARTS_M[0])
            late.write(STARTS_M[1] + 0.0001 * attempt)
            wait()
            late.read()
            late.disable(wait)
            assert twins[1].sim_state.al_state == ecat.INIT_STATE and master.is_open
            first.read()
            first.write(STARTS_M[0])
            wait()
    finally:
        for driver in drivers:
            driver.disable(wait)
    assert not master.is_open


def test_each_bring_up_configures_its_slave_with_the_settings_it_has_then() -> None:
    """The first bring-up maps the line with every driver's hook; a later one configures its own slave again."""
    twins, master, wait = make_line()
    x = CspAxisDriver(master, slave_index=0, counts_per_m=CPM, device="x")
    y = CspAxisDriver(master, slave_index=1, counts_per_m=CPM, device="y")
    max_speed = lambda: struct.unpack("<I", twins[1].sdo_read(0x6080, 0)[1])[0]  # noqa: E731
    try:
        x.bring_up(wait)  # y's hook ran in here, without limits
        assert max_speed() == 0
        # the rig's device hands the limits over just before its bring-up (drivers/ethercat/device.py)
        y._limits = DriveLimits(x_min_m=0.0, x_max_m=0.1, max_speed_m_per_s=0.05)
        y.bring_up(wait)
        assert max_speed() == 500_000  # 0.05 m/s at 1e7 counts/m, written in y's own bring-up
        assert twins[0].sim_state.cia402_state is State.OPERATION_ENABLED  # x's slave was not touched
        assert [d.read().wkc for d in (x, y)] == [6, 6]
        x.write(STARTS_M[0])
        y.write(STARTS_M[1])
        wait()
    finally:
        y.disable(wait)
        x.disable(wait)
    assert not master.is_open


def test_a_failing_hook_of_another_slave_names_that_slave_and_the_line_maps_again_later() -> None:
    twins, master, wait = make_line()
    first = CspAxisDriver(master, slave_index=0, counts_per_m=CPM, device="x")
    bad = CspAxisDriver(master, slave_index=1, counts_per_m=CPM, device="y",
                        limits=DriveLimits(x_min_m=0.1, x_max_m=0.0, max_speed_m_per_s=0.05))
    try:
        with pytest.raises(TransportError, match=r"y: configuring slave 2 failed: ValueError: software position "
                                                 r"limits \[1000000, 0\] counts") as info:
            first.bring_up(wait)  # the line is mapped in the first bring_up, with every hook
        assert info.value.device == "y"
        bad.disable(wait)
        first.bring_up(wait)  # still unmapped: config_init and config_map again, without the gone hook
        assert first.read().wkc == 4 and twins[0].sim_state.cia402_state is State.OPERATION_ENABLED
        first.write(STARTS_M[0])
    finally:
        bad.disable(wait)
        first.disable(wait)
    assert not master.is_open


def test_config_init_numbers_the_slaves_that_answer() -> None:
    twins = make_twins(3)
    twins[0].sim_disconnect()
    master = SimMaster(LocalWire(twins))
    master.open("sim")
    try:
        assert master.config_init() == 2
        assert [s.name for s in master.slaves] == ["SIM-CSP-2", "SIM-CSP-3"]  # positions shift past it
    finally:
        master.close()


def test_line_arguments_are_checked() -> None:
    twin = CspSlaveTwin(counts_per_m=CPM)
    with pytest.raises(ValueError, match="a line of no slaves"):
        LocalWire([])
    with pytest.raises(ValueError, match="slave 1 of the line is str: expected a CspSlaveTwin"):
        LocalWire([twin, "twin"])  # type: ignore[list-item]
    with pytest.raises(ValueError, match="slave 1 of the line is the same twin as an earlier one"):
        ShmWireHost([twin, twin])
    with pytest.raises(ValueError, match="slaves = 0: expected 1..64"):
        block_size(0)
    with pytest.raises(ValueError, match="ifname = '': expected a non-empty interface name"):
        shared_master("", SimMaster)


# ----- the shared master -----


def test_shared_master_is_one_per_interface_and_closes_with_its_last_user() -> None:
    made: list[SimMaster] = []

    def factory() -> SimMaster:
        made.append(SimMaster(LocalWire(CspSlaveTwin(counts_per_m=CPM))))
        return made[-1]

    name = f"test-eth-{secrets.token_hex(4)}"
    a = shared_master(name, factory)
    b = shared_master(name, factory)
    assert a is b and len(made) == 1 and made[0].is_open and a.users == 2
    assert SharedMaster.of(made[0]) is a  # the object and the interface name lead to the same line
    a.release()
    assert made[0].is_open
    b.release()
    assert not made[0].is_open and a.closed
    with pytest.raises(DeviceStateError, match="is closed"):
        a.acquire()
    c = shared_master(name, factory)  # a new one after the last user closed the old
    assert c is not a and len(made) == 2
    c.release()

    def broken() -> SimMaster:
        raise ConnectionError("could not open interface")

    with pytest.raises(ConnectionError):
        shared_master(name, broken)
    d = shared_master(name, factory)  # nothing was left registered by the failure
    assert d.users == 1 and len(made) == 3
    d.release()


def test_two_urls_on_one_interface_share_one_pysoem_master(monkeypatch: pytest.MonkeyPatch) -> None:
    twins = make_twins()
    made: list[Any] = []

    class Master(SimMaster):
        def __init__(self) -> None:
            super().__init__(LocalWire(twins))
            made.append(self)

    monkeypatch.setitem(sys.modules, "pysoem", types.SimpleNamespace(Master=Master))
    ifname = f"enp{secrets.randbelow(10_000)}s0"  # this process's registry: a name no other test uses
    wait = Lockstep(twins)
    x = CspAxisDriver.from_url(f"ethercat://{ifname}?slave=1", counts_per_m=CPM, device="x")
    y = CspAxisDriver.from_url(f"ethercat://{ifname}?slave=2", counts_per_m=CPM, device="y")
    try:
        assert len(made) == 1 and x._master is y._master is made[0]
        x.bring_up(wait)
        y.bring_up(wait)
        samples = tick((x, y), wait, (STARTS_M[0] + 0.0002, STARTS_M[1] - 0.0002))
        assert [s.wkc for s in samples] == [6, 6]
        x.read()
        y.read()
        x.write(STARTS_M[0])
        y.write(STARTS_M[1])
        wait()
        x.disable(wait)
        assert made[0].is_open and twins[1].sim_state.cia402_state is State.OPERATION_ENABLED
        assert y.read().problem is None
        y.write(STARTS_M[1])
        wait()
    finally:
        x.disable(wait)
        y.disable(wait)
    assert not made[0].is_open
    with pytest.raises(NetworkInterfaceNotOpenError):
        made[0].read_state()


# ----- across processes over shared memory -----


def test_two_slaves_across_processes_over_one_shared_memory_block() -> None:
    ctx = multiprocessing.get_context("spawn")
    name = f"hil_ecat_line_{os.getpid()}_{secrets.token_hex(4)}"
    ready, stop = ctx.Event(), ctx.Event()
    proc = ctx.Process(target=simulation_process, args=(name, ready, stop, STARTS_M), daemon=True)
    proc.start()
    master: SimMaster | None = None
    drivers: list[CspAxisDriver] = []

    def wait() -> None:
        time.sleep(PERIOD_S)  # the real-time runtime sleeps one period between cycles

    try:
        assert ready.wait(SPAWN_TIMEOUT_S), "simulation process did not start"
        client = ShmWireClient(name)
        assert client.slaves == 2
        master = SimMaster(client)
        master.open("shm")
        drivers = [CspAxisDriver(master, slave_index=k, counts_per_m=CPM, device=f"axis{k + 1}", max_step_m=0.001)
                   for k in range(2)]
        for driver in drivers:
            driver.bring_up(wait)
        assert [s.name for s in master.slaves] == ["SIM-CSP-1", "SIM-CSP-2"]
        assert [d.read().state for d in drivers] == [State.OPERATION_ENABLED] * 2
        targets = (STARTS_M[0] + 0.0005, STARTS_M[1] - 0.0004)  # opposite ways: each its own command
        for _ in range(MOVE_TIMEOUT_CYCLES):
            for driver, target in zip(drivers, targets):
                driver.write(target)
            wait()
            samples = [d.read() for d in drivers]
            if [s.position_counts for s in samples] == [round(t * CPM) for t in targets]:
                break
        else:
            pytest.fail(f"axes did not reach {targets} m: at {[s.position_m for s in samples]} m")
        assert [s.wkc for s in samples] == [6, 6] and all(s.problem is None for s in samples)
        for driver, target in zip(drivers, targets):
            driver.write(target)
        wait()
        drivers[0].disable(wait)
        assert master.is_open and drivers[0].disable_problems == ()
        sample = drivers[1].read()
        assert sample.state is State.OPERATION_ENABLED and sample.problem is None
        drivers[1].write(targets[1])
        wait()
        drivers[1].disable(wait)
        assert drivers[1].disable_problems == () and drivers[1].fault is None
        assert not master.is_open  # closed with the last driver
    finally:
        for driver in drivers:
            driver.disable(wait)
        if not drivers and master is not None:
            master.close()
        left_behind = stop_simulation(proc, stop, name)
    assert proc.exitcode == 0
    assert not left_behind, "the host did not unlink its block"


def test_shm_line_keeps_each_slaves_state_mailbox_and_image_apart() -> None:
    """Per-slave AL requests, mailboxes and images through one block (the host on a thread here)."""
    twins = make_twins()
    host = ShmWireHost(twins)
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            host.service()
            stop.wait(PERIOD_S)

    server = threading.Thread(target=serve, name="shm-host")
    server.start()
    client = ShmWireClient(host.name)
    master = SimMaster(client)
    master.open("shm")
    try:
        assert master.config_init() == 2
        assert [s.name for s in master.slaves] == ["SIM-CSP-1", "SIM-CSP-2"]
        assert master.slaves[1].sdo_read(0x1008, 0) == b"SIM-CSP-2"  # each slave its own mailbox
        master.slaves[0].sdo_write(0x6060, 0, b"\x08")
        assert master.slaves[0].sdo_read(0x6061, 0) == b"\x08" and master.slaves[1].sdo_read(0x6061, 0) == b"\x00"
        master.config_map()
        assert master.state_check(ecat.SAFEOP_STATE, 500_000) == ecat.SAFEOP_STATE
        slave = master.slaves[1]
        slave.state = ecat.INIT_STATE  # one slave's AL request leaves the other alone
        slave.write_state()
        assert slave.state_check(ecat.INIT_STATE, 500_000) == ecat.INIT_STATE
        assert [t.sim_state.al_state for t in twins] == [ecat.SAFEOP_STATE, ecat.INIT_STATE]
        assert master.state_check(ecat.SAFEOP_STATE, 1000) == ecat.SAFEOP_STATE | ecat.INIT_STATE  # SOEM's OR
        master.slaves[0].output = ecat.pack_outputs(0x0006, 1234)
        master.send_processdata()
        deadline = time.monotonic() + JOIN_TIMEOUT_S
        while twins[0].sim_state.al_state != ecat.SAFEOP_STATE or not twins[0]._outputs_valid:
            assert time.monotonic() < deadline, "outputs never reached slave 1"
            time.sleep(PERIOD_S)
        assert master.receive_processdata() == 1  # slave 1 in SAFE-OP adds its inputs, slave 2 nothing
        with pytest.raises(ValueError, match="outputs of slave 2: 2 bytes, expected 0 or 6"):
            client.send([bytes(6), bytes(2)])
    finally:
        master.close()
        stop.set()
        server.join(JOIN_TIMEOUT_S)
        host.close()
    assert client.name == "<closed>"


def test_shm_client_rejects_a_block_of_another_layout() -> None:
    name = f"hil_ecat_bad_{os.getpid()}_{secrets.token_hex(4)}"
    block = SharedMemory(name=name, create=True, size=1024)
    try:
        block.buf[:16] = struct.pack("<4sIII", b"HECW", 1, 1, 1024)  # the one-slave layout of version 1
        with pytest.raises(ValueError, match="version 1, 1 slave.*expected b'HECW' version 3"):
            ShmWireClient(name)
    finally:
        block.close()
        block.unlink()
