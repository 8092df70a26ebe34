"""EtherCAT CSP axis: protocol golden bytes, the driver against the twin (lockstep), across processes."""
from __future__ import annotations

import logging
import multiprocessing
import os
import secrets
import sys
import time
import types
from collections.abc import Iterator
from multiprocessing.shared_memory import SharedMemory
from typing import Any

import struct

import numpy as np
import pytest

import drivers.profiles.cia402 as p402
from drivers.profiles.cia402 import State
from drivers.errors import DeviceStateError, DriveFaultError, TransportError
from drivers.ethercat import protocol as ecat
from drivers.ethercat.drive import CspAxisDriver
from sim_devices.twins.cia402_machine import Cia402Device
from sim_devices.twins.ethercat.master import LocalWire, NetworkInterfaceNotOpenError, SdoError, SimMaster, WkcError
from sim_devices.twins.ethercat.slave import CspSlaveTwin
from sim_devices.twins.ethercat.shm_wire import ShmWireClient, ShmWireHost

CPM = 1.0e7  # counts per metre
PERIOD_S = 0.001
START_M = 0.02
SPAWN_TIMEOUT_S = 30.0
JOIN_TIMEOUT_S = 10.0
MOVE_TIMEOUT_CYCLES = 500


# ----- protocol tier -----


def test_process_image_golden_bytes() -> None:
    assert ecat.pack_outputs(0x000F, 123456) == bytes.fromhex("0F 00 40 E2 01 00")
    assert ecat.unpack_outputs(bytes.fromhex("0F 00 40 E2 01 00")) == (0x000F, 123456)
    assert ecat.pack_inputs(0x0250, -1) == bytes.fromhex("50 02 FF FF FF FF")
    assert ecat.unpack_inputs(bytes.fromhex("37 12 C0 1D FE FF")) == (0x1237, -123456)
    assert ecat.RXPDO_SIZE == ecat.TXPDO_SIZE == 6
    assert ecat.EXPECTED_WKC_ONE_SLAVE == ecat.expected_wkc(1, 1) == 3
    assert [ecat.slave_wkc(s) for s in (0x08, 0x14, 0x04, 0x02, 0x01, 0x00)] == [3, 1, 1, 0, 0, 0]
    assert ecat.slave_wkc(0x08, has_outputs=False) == 1 and ecat.slave_wkc(0x08, has_inputs=False) == 2


def test_process_image_bad_input() -> None:
    with pytest.raises(ValueError, match="controlword u16.*target i32"):
        ecat.pack_outputs(0x1_0000, 0)
    with pytest.raises(ValueError, match="target=2147483648"):
        ecat.pack_outputs(0x000F, 2**31)
    with pytest.raises(ValueError, match="inputs image of 5 bytes, expected 6"):
        ecat.unpack_inputs(b"\x00" * 5)
    with pytest.raises(ValueError, match="outputs image of 7 bytes, expected 6"):
        ecat.unpack_outputs(b"\x00" * 7)


def test_al_states_and_codes() -> None:
    values = (ecat.INIT_STATE, ecat.PREOP_STATE, ecat.BOOT_STATE, ecat.SAFEOP_STATE, ecat.OP_STATE, ecat.STATE_ERROR)
    assert values == (0x01, 0x02, 0x03, 0x04, 0x08, 0x10)  # pysoem's EC_STATE_* values
    assert ecat.al_state_name(0x14) == "SAFE-OP + ERROR"
    assert ecat.al_state_name(0x08) == "OP"
    assert ecat.al_status_text(0x0011) == "invalid requested state change"
    assert ecat.al_status_text(0x001B) == "sync manager watchdog"
    assert ecat.al_status_text(0x001D) == "invalid output configuration"
    assert ecat.al_status_text(0x001A) == "synchronization error"
    assert ecat.al_status_text(0x0000) == "no error"
    assert ecat.al_status_text(0x0999) == "unknown AL status code 0x0999"
    assert (ecat.INIT_STATE, ecat.OP_STATE) not in ecat.AL_TRANSITIONS


def test_pdo_mapping_entries() -> None:
    assert ecat.RXPDO_ENTRIES == (0x60400010, 0x607A0020)
    assert ecat.TXPDO_ENTRIES == (0x60410010, 0x60640020)
    assert ecat.decode_pdo_entry(0x607A0020) == (0x607A, 0, 32)
    writes = ecat.csp_mapping_writes()
    assert writes[:6] == (
        (0x1C12, 0, b"\x00"),
        (0x1600, 0, b"\x00"),
        (0x1600, 1, bytes.fromhex("1000 4060")),
        (0x1600, 2, bytes.fromhex("2000 7A60")),
        (0x1600, 0, b"\x02"),
        (0x1C12, 1, bytes.fromhex("0016")),
    )
    assert writes[-1] == (0x1C13, 0, b"\x01")
    with pytest.raises(ValueError, match="expected u16 index"):
        ecat.pdo_entry(0x10000, 0, 16)


# ----- lockstep rig -----


class Lockstep:
    """wait_cycle for lockstep: one SYNC0 period of virtual time; the axis follows the demand."""

    def __init__(self, twin: CspSlaveTwin) -> None:
        self.twin = twin
        self.t_s = 0.0
        self.history: list[Any] = []

    def __call__(self) -> None:
        self.t_s += PERIOD_S
        self.twin.cycle(self.t_s)
        self.twin.position_actual_m = self.twin.position_demand_m
        self.history.append(self.twin.sim_state)


def make_rig(**driver_kwargs: Any) -> tuple[CspSlaveTwin, SimMaster, CspAxisDriver, Lockstep]:
    twin = CspSlaveTwin(counts_per_m=CPM)
    twin.position_actual_m = START_M
    master = SimMaster(LocalWire(twin))
    master.open("sim")
    driver_kwargs.setdefault("max_step_m", 0.002)
    return twin, master, CspAxisDriver(master, counts_per_m=CPM, **driver_kwargs), Lockstep(twin)


@pytest.fixture
def rig() -> Iterator[tuple[CspSlaveTwin, SimMaster, CspAxisDriver, Lockstep]]:
    twin, master, driver, wait = make_rig()
    try:
        yield twin, master, driver, wait
    finally:
        driver.disable(wait)


@pytest.fixture
def up(rig: tuple[CspSlaveTwin, SimMaster, CspAxisDriver, Lockstep]) -> tuple[CspSlaveTwin, SimMaster, CspAxisDriver, Lockstep]:
    rig[2].bring_up(rig[3])
    return rig


def tick(driver: CspAxisDriver, wait: Lockstep, x_m: float | None = None) -> Any:
    sample = driver.read()
    driver.write(sample.position_m if x_m is None else x_m)
    wait()
    return sample


def test_bring_up_walks_to_operation_enabled_without_moving(rig: Any) -> None:
    twin, _, driver, wait = rig
    driver.bring_up(wait)
    seen: list[State] = []
    for snap in wait.history:
        if not seen or seen[-1] is not snap.cia402_state:
            seen.append(snap.cia402_state)
    assert twin.sim_state.cia402_state is State.OPERATION_ENABLED
    assert seen == [  # history is taken after each cycle: the first one already ran transition 1
        State.SWITCH_ON_DISABLED,
        State.READY_TO_SWITCH_ON,
        State.SWITCHED_ON,
        State.OPERATION_ENABLED,
    ]
    controlwords = [s.controlword for s in wait.history if s.al_state == ecat.OP_STATE]
    assert [c for i, c in enumerate(controlwords) if i == 0 or c != controlwords[i - 1]] == [0x00, 0x06, 0x07, 0x0F]
    assert {s.target_counts for s in wait.history if s.al_state == ecat.OP_STATE} == {round(START_M * CPM)}
    assert twin.sim_state.al_state == ecat.OP_STATE and twin.sim_state.mode_of_operation == p402.CSP
    assert twin.position_demand_m == pytest.approx(START_M, abs=1 / CPM)
    sample = driver.read()
    assert sample.state is State.OPERATION_ENABLED and sample.wkc == 3
    assert sample.statusword & p402.SW_DRIVE_FOLLOWS_COMMAND
    assert sample.position_counts == round(START_M * CPM)


def test_commanded_moves_are_read_back(up: Any) -> None:
    twin, _, driver, wait = up
    targets = [START_M + 0.0005 * k for k in range(1, 9)]
    readings = [tick(driver, wait, x).position_m for x in targets]
    readings += [tick(driver, wait).position_m for _ in range(2)]
    # a command written at tick k is applied in cycle k, whose inputs are latched before the axis
    # moves; the axis position is then latched in cycle k + 1 and read at tick k + 2
    assert readings[2:] == pytest.approx(targets, abs=1 / CPM)
    assert readings[:2] == pytest.approx([START_M, START_M], abs=1 / CPM)
    assert twin.sim_state.target_counts == round(targets[-1] * CPM)


def test_bring_up_refuses_a_drive_in_fault_naming_the_code(rig: Any) -> None:
    """A fault present before the run is not cleared silently: refused, with its code and text."""
    twin, _, driver, wait = rig
    twin.sim_inject_fault(0x4310)
    for _ in range(3):
        wait()
    with pytest.raises(DriveFaultError, match=r"not reset \(clear the cause.*--reset-faults.*0x4310: drive over-temperature"):
        driver.bring_up(wait)
    assert not [s for s in wait.history if s.controlword & 0x80]  # no fault reset was sent
    assert twin.sim_state.cia402_state is State.FAULT and twin.sim_state.error_code == 0x4310
    assert driver.fault_resets == []


def test_bring_up_resets_a_fault_when_asked_and_records_it(rig: Any) -> None:
    twin, _, driver, wait = rig
    twin.sim_inject_fault(0x4310)
    for _ in range(3):
        wait()
    assert twin.sim_state.cia402_state is State.FAULT and twin.sim_state.error_code == 0x4310
    driver.bring_up(wait, reset_faults=True)
    states = [s.cia402_state for s in wait.history]
    assert State.FAULT in states and states[-1] is State.OPERATION_ENABLED
    resets = [s for s in wait.history if s.controlword & 0x80]
    assert resets and resets[0].cia402_state is State.SWITCH_ON_DISABLED  # transition 15
    assert twin.sim_state.error_code == 0
    (reset,) = driver.fault_resets
    assert "reset 1" in reset and "0x4310" in reset
    assert driver.fault is None  # a reset asked for is history, not the run's fault


def test_wrong_al_transitions_are_refused() -> None:
    twin = CspSlaveTwin(counts_per_m=CPM)
    master = SimMaster(LocalWire(twin))
    master.open("sim")
    try:
        assert master.config_init() == 1 and twin.sim_state.al_state == ecat.PREOP_STATE
        slave = master.slaves[0]
        master.state = ecat.OP_STATE  # PRE-OP -> OP skips SAFE-OP
        master.write_state()
        master.read_state()
        assert (slave.state, slave.al_status) == (ecat.PREOP_STATE | ecat.STATE_ERROR, 0x0011)
        master.state = ecat.SAFEOP_STATE  # ignored until the error is acknowledged
        master.write_state()
        assert master.state_check(ecat.SAFEOP_STATE, 1000) == ecat.PREOP_STATE
        master.state = ecat.SAFEOP_STATE | ecat.STATE_ACK
        master.write_state()
        master.config_map()
        assert master.state_check(ecat.SAFEOP_STATE, 1000) == ecat.SAFEOP_STATE
        master.state = ecat.OP_STATE  # no process data yet: no valid outputs
        master.write_state()
        master.read_state()
        assert (slave.state, slave.al_status) == (ecat.SAFEOP_STATE | ecat.STATE_ERROR, 0x0019)
        master.state = ecat.BOOT_STATE | ecat.STATE_ACK  # SAFE-OP -> BOOT is not a transition
        master.write_state()
        master.read_state()
        assert (slave.state, slave.al_status) == (ecat.SAFEOP_STATE | ecat.STATE_ERROR, 0x0011)
    finally:
        master.close()


def test_wrong_cia402_commands_are_ignored(up: Any) -> None:
    twin, master, driver, wait = up
    slave = master.slaves[0]
    hold = twin.sim_state.target_counts

    def command(controlword: int) -> State:
        slave.output = ecat.pack_outputs(controlword, hold)
        master.send_processdata()
        wait()
        master.receive_processdata()
        return p402.decode_statusword(ecat.unpack_inputs(slave.input)[0])

    # quick stop is active low (transition 11); option code 2 decelerates for the twin's 20 ms
    # quick-stop ramp, then the automatic transition 12
    states = [command(0x000B) for _ in range(25)]
    assert states[0] is State.QUICK_STOP_ACTIVE and states[-1] is State.SWITCH_ON_DISABLED
    assert 19 <= states.index(State.SWITCH_ON_DISABLED) <= 21
    assert command(0x000F) is State.SWITCH_ON_DISABLED  # enable operation ignored here
    assert command(0x0007) is State.SWITCH_ON_DISABLED  # switch on ignored here
    assert command(0x0080) is State.SWITCH_ON_DISABLED  # fault reset without a fault: no change
    assert command(0x0006) is State.READY_TO_SWITCH_ON  # shutdown (2)
    slave.sdo_write(p402.OBJ_QUICK_STOP_OPTION_CODE, 0, b"\x06\x00")  # stay in QUICK STOP ACTIVE
    assert [command(c) for c in (0x07, 0x0F, 0x02, 0x02, 0x0F)] == [
        State.SWITCHED_ON,
        State.OPERATION_ENABLED,
        State.QUICK_STOP_ACTIVE,
        State.QUICK_STOP_ACTIVE,
        State.OPERATION_ENABLED,  # transition 16
    ]


def test_leaving_op_before_the_power_stage_is_on_disables_without_a_fault(up: Any) -> None:
    twin, master, _, wait = up
    slave = master.slaves[0]
    slave.output = ecat.pack_outputs(0x0007, twin.sim_state.target_counts)  # disable operation (5)
    master.send_processdata()
    wait()
    master.receive_processdata()
    assert twin.sim_state.cia402_state is State.SWITCHED_ON
    slave.state = ecat.SAFEOP_STATE  # this slave leaves OP: no more controlwords
    slave.write_state()
    wait()
    assert (twin.sim_state.cia402_state, twin.sim_state.error_code) == (State.SWITCH_ON_DISABLED, 0)  # 10, no fault
    assert twin.device.last_transition == 10


def test_device_cycles_without_a_controlword_and_reacts_to_a_lost_master() -> None:
    """The additions to the shared CiA 402 machine the EtherCAT twin relies on."""
    device = Cia402Device()
    t = iter(k * 0.001 for k in range(1, 100))
    device.step(None, next(t))  # automatic transition 1 needs no controlword
    assert device.state is State.SWITCH_ON_DISABLED and device.controlword == 0
    for controlword in (0x06, 0x07):
        device.step(controlword, next(t))
    device.step(None, next(t))  # no controlword: no command, the last one received is kept
    assert device.state is State.SWITCHED_ON and device.controlword == 0x07
    device.communication_lost(0x8130)
    assert (device.state, device.error_code, device.last_transition) == (State.SWITCH_ON_DISABLED, 0, 10)
    for controlword in (0x06, 0x07, 0x0F):
        device.step(controlword, next(t))
    assert device.state is State.OPERATION_ENABLED
    device.communication_lost(0x8130)
    assert (device.state, device.error_code) == (State.FAULT_REACTION_ACTIVE, 0x8130)
    device.step(None, next(t))  # 14 needs no controlword either
    assert device.state is State.FAULT
    device.step(0x80, next(t))  # the edge is against the last controlword received (0x0F)
    assert (device.state, device.error_code) == (State.SWITCH_ON_DISABLED, 0)
    device.communication_lost(0x8130)  # nothing to react to in SWITCH ON DISABLED
    assert device.state is State.SWITCH_ON_DISABLED
    with pytest.raises(ValueError, match="fault code 0: expected a non-zero u16"):
        device.communication_lost(0)


def test_quick_stop_option_code_reaches_the_device_by_sdo() -> None:
    twin = CspSlaveTwin(counts_per_m=CPM)
    assert twin.sdo_read(p402.OBJ_QUICK_STOP_OPTION_CODE, 0) == (0, b"\x02\x00")
    assert twin.sdo_write(p402.OBJ_QUICK_STOP_OPTION_CODE, 0, b"\x06\x00") == 0
    assert twin.device.quick_stop_option == 6
    assert twin.sdo_read(p402.OBJ_QUICK_STOP_OPTION_CODE, 0) == (0, b"\x06\x00")
    assert twin.sdo_write(p402.OBJ_QUICK_STOP_OPTION_CODE, 0, b"\x09\x00") == ecat.SDO_ABORT_VALUE_RANGE
    assert twin.device.quick_stop_option == 6


def test_quick_stop_option_code_0_disables_at_the_next_cycle(up: Any) -> None:
    twin, master, _, wait = up
    slave = master.slaves[0]
    slave.sdo_write(p402.OBJ_QUICK_STOP_OPTION_CODE, 0, b"\x00\x00")  # disable drive, no ramp
    states = []
    for _ in range(2):
        slave.output = ecat.pack_outputs(0x000B, twin.sim_state.target_counts)  # quick stop (11)
        master.send_processdata()
        wait()
        master.receive_processdata()
        states.append(p402.decode_statusword(ecat.unpack_inputs(slave.input)[0]))
    assert states == [State.QUICK_STOP_ACTIVE, State.SWITCH_ON_DISABLED]


def test_injected_fault_raises_drive_fault_error_with_code_and_text(up: Any) -> None:
    twin, _, driver, wait = up
    tick(driver, wait)
    twin.sim_inject_fault(0x2310)
    tick(driver, wait)  # the frame sent before the fault cycle still reads enabled
    with pytest.raises(DriveFaultError, match=r"FAULT REACTION ACTIVE.*0x2310: continuous over-current") as info:
        driver.read()
    assert info.value.code == 0x2310 and "over-current" in info.value.text
    assert isinstance(info.value, DeviceStateError) and info.value.device == "axis"
    assert driver.fault is info.value


def test_following_error_faults_the_drive() -> None:
    twin, _, driver, wait = make_rig(max_step_m=None)
    try:
        driver.bring_up(wait)
        tick(driver, wait, START_M + 0.0049)  # inside the 5 mm window
        tick(driver, wait, START_M + 0.0049 + 0.0051)
        with pytest.raises(DriveFaultError, match="following error") as info:
            driver.read()
        assert info.value.code == 0x8611
        assert twin.sim_state.cia402_state is State.FAULT_REACTION_ACTIVE
        assert ecat.unpack_inputs(twin.pd_read()[1])[0] & p402.SW_FOLLOWING_ERROR
        assert twin.position_demand_m == pytest.approx(START_M + 0.0049)  # stopped, not followed
    finally:
        driver.disable(wait)


def test_max_step_refuses_before_sending(up: Any) -> None:
    twin, _, driver, wait = up
    sample = driver.read()
    with pytest.raises(ValueError, match=r"jumps 0.003 m .* at most max_step_m = 0.002 m"):
        driver.write(sample.position_m + 0.003)
    with pytest.raises(ValueError, match="expected a finite number"):
        driver.write(float("nan"))
    wait()
    assert twin.sim_state.target_counts == sample.position_counts  # nothing was sent


def test_command_outside_the_count_range() -> None:
    _, _, driver, wait = make_rig(max_step_m=None)
    try:
        driver.bring_up(wait)
        driver.read()
        with pytest.raises(ValueError, match="300.0 m = 3000000000 counts: outside the i32 range"):
            driver.write(300.0)
    finally:
        driver.disable(wait)


def test_watchdog_takes_the_slave_to_safeop_error_and_faults(up: Any) -> None:
    twin, _, driver, wait = up
    for _ in range(90):  # 90 ms without new outputs: inside the 100 ms watchdog
        wait()
    assert twin.sim_state.al_state == ecat.OP_STATE
    for _ in range(20):
        wait()
    state = twin.sim_state
    assert (state.al_state, state.al_status) == (ecat.SAFEOP_STATE | ecat.STATE_ERROR, 0x001B)
    assert state.cia402_state is State.FAULT and state.error_code == 0x8130
    with pytest.raises(DeviceStateError, match=r"working counter 1, expected 3: slave 1 in SAFE-OP \+ ERROR \(AL status 0x001B: sync manager watchdog\)"):
        driver.read()
    driver.disable(wait)  # acknowledges the AL error on the way down
    assert twin.sim_state.al_state == ecat.INIT_STATE and driver.disable_problems == ()
    assert driver.fault is not None and driver.fault.code == 0x8130


def test_disconnect_drops_the_working_counter_and_reconnect_recovers(up: Any) -> None:
    twin, _, driver, wait = up
    tick(driver, wait)
    twin.sim_disconnect()
    with pytest.raises(TransportError, match="working counter 0, expected 3: slave does not answer"):
        driver.read()
    twin.sim_reconnect()
    driver.write(START_M)
    wait()
    assert tick(driver, wait).wkc == 3


def test_read_without_a_frame_in_flight(up: Any) -> None:
    _, _, driver, wait = up
    tick(driver, wait)
    driver.read()
    with pytest.raises(TransportError, match=r"working counter -1, expected 3: no frame came back"):
        driver.read()


def test_sdo_abort_codes() -> None:
    twin = CspSlaveTwin(counts_per_m=CPM)
    master = SimMaster(LocalWire(twin))
    master.open("sim")
    try:
        master.config_init()
        slave = master.slaves[0]
        cases = [
            (lambda: slave.sdo_read(0x2000, 0), 0x06020000),
            (lambda: slave.sdo_read(0x6060, 5), 0x06090011),
            (lambda: slave.sdo_write(0x6041, 0, b"\x00\x00"), 0x06010002),
            (lambda: slave.sdo_write(0x6060, 0, b"\x08\x00"), 0x06070010),
            (lambda: slave.sdo_write(0x6060, 0, b"\x01"), 0x06090030),  # only CSP here
            (lambda: slave.sdo_write(0x1C12, 1, b"\x00\x1a"), 0x06090030),  # a TxPDO on SM2
        ]
        for call, abort in cases:
            with pytest.raises(SdoError) as info:
                call()
            assert info.value.abort_code == abort and info.value.slave_pos == 1
        assert f"0x{0x06020000:08X}" in str(SdoError(1, 0x2000, 0, 0x06020000, "x"))
        slave.sdo_write(0x6060, 0, b"\x08")
        assert slave.sdo_read(0x6061, 0) == b"\x08"
        assert slave.sdo_read(0x1008, 0) == b"SIM-CSP"
        master.config_map()
        master.state_check(ecat.SAFEOP_STATE, 1000)
        with pytest.raises(SdoError) as info:  # mapping only in PRE-OP
            slave.sdo_write(0x1600, 0, b"\x00")
        assert info.value.abort_code == 0x08000022
        twin.sim_disconnect()
        with pytest.raises(WkcError):
            slave.sdo_read(0x6041, 0)
    finally:
        master.close()
    with pytest.raises(NetworkInterfaceNotOpenError):
        master.send_processdata()


def test_wrong_mapping_is_refused_at_safeop() -> None:
    twin = CspSlaveTwin(counts_per_m=CPM)
    master = SimMaster(LocalWire(twin))
    master.open("sim")
    try:
        master.config_init()
        master.slaves[0].sdo_write(0x1600, 0, b"\x01")  # controlword only
        assert master.config_map() == 2 + 6
        assert master.state_check(ecat.SAFEOP_STATE, 1000) == ecat.PREOP_STATE
        assert (master.slaves[0].state, master.slaves[0].al_status) == (ecat.PREOP_STATE | ecat.STATE_ERROR, 0x001D)
    finally:
        master.close()


def test_too_few_slaves(rig: Any) -> None:
    twin, master, driver, wait = rig
    second = CspAxisDriver(master, slave_index=1, counts_per_m=CPM)
    with pytest.raises(TransportError, match=r"found 1 slave\(s\), expected at least 2 \(slave_index 1\)"):
        second.bring_up(wait)
    twin.sim_disconnect()
    third = CspAxisDriver(master, counts_per_m=CPM)
    with pytest.raises(TransportError, match=r"found 0 slave\(s\), expected at least 1"):
        third.bring_up(wait)
    twin.sim_reconnect()
    for failed in (second, third):  # after a failed bring_up, disable releases the shared master
        failed.disable(wait)
        assert master.is_open  # the rig's driver still holds it
    driver.disable(wait)
    assert not master.is_open  # closed with the last driver


def test_disable_walks_down_and_closes(up: Any) -> None:
    twin, master, driver, wait = up
    tick(driver, wait, START_M + 0.001)
    driver.disable(wait)
    state = twin.sim_state
    assert state.cia402_state is State.SWITCH_ON_DISABLED and state.al_state == ecat.INIT_STATE
    assert driver.disable_problems == () and driver.fault is None
    with pytest.raises(NetworkInterfaceNotOpenError):
        master.read_state()
    driver.disable(wait)  # idempotent
    with pytest.raises(DeviceStateError, match="after disable"):
        driver.read()
    with pytest.raises(DeviceStateError, match="after disable"):
        driver.bring_up(wait)


def test_disable_reports_a_faulted_drive_without_raising(up: Any, caplog: pytest.LogCaptureFixture) -> None:
    twin, _, driver, wait = up
    twin.sim_inject_fault(0x4310)
    tick(driver, wait)
    with pytest.raises(DriveFaultError):
        driver.read()
    with caplog.at_level(logging.WARNING, logger="drivers.ethercat.drive"):
        driver.disable(wait)
    assert driver.fault is not None and driver.fault.code == 0x4310
    assert "0x4310: drive over-temperature" in caplog.text
    wait()  # FAULT REACTION ACTIVE -> FAULT (14) on the drive's next cycle
    assert twin.sim_state.cia402_state is State.FAULT and twin.sim_state.al_state == ecat.INIT_STATE


def test_restart_after_fault_resets_it(up: Any) -> None:
    twin, _, driver, wait = up
    twin.sim_inject_fault(0x2310)
    tick(driver, wait)
    with pytest.raises(DriveFaultError):
        driver.read()
    driver.disable(wait)
    master = SimMaster(LocalWire(twin))
    master.open("sim")
    again = CspAxisDriver(master, counts_per_m=CPM)
    try:
        again.bring_up(wait, reset_faults=True)
        assert twin.sim_state.cia402_state is State.OPERATION_ENABLED and twin.sim_state.error_code == 0
    finally:
        again.disable(wait)


def test_constructor_validation() -> None:
    master = SimMaster(LocalWire(CspSlaveTwin(counts_per_m=CPM)))
    with pytest.raises(ValueError, match="counts_per_m = 0: expected a finite number > 0"):
        CspAxisDriver(master, counts_per_m=0)
    with pytest.raises(ValueError, match="max_step_m = -1"):
        CspAxisDriver(master, counts_per_m=CPM, max_step_m=-1)
    with pytest.raises(ValueError, match="slave_index = -1"):
        CspAxisDriver(master, counts_per_m=CPM, slave_index=-1)
    with pytest.raises(ValueError, match="watchdog_s = 0"):
        CspSlaveTwin(counts_per_m=CPM, watchdog_s=0)
    with pytest.raises(ValueError, match="fault code 0: expected a non-zero u16"):
        CspSlaveTwin(counts_per_m=CPM).sim_inject_fault(0)
    with pytest.raises(ValueError, match="quick_stop_ramp_s = -0.1: expected a finite number >= 0 s"):
        CspSlaveTwin(counts_per_m=CPM, quick_stop_ramp_s=-0.1)
    with pytest.raises(ValueError, match="on = 1: expected True or False"):
        CspSlaveTwin(counts_per_m=CPM).sim_following_error(1)  # type: ignore[arg-type]
    with pytest.raises(DeviceStateError, match=r"write\(\) before bring_up"):
        CspAxisDriver(master, counts_per_m=CPM).write(0.0)


@pytest.mark.parametrize(
    ("url", "match"),
    [
        ("serial:///dev/ttyUSB0", "expected ethercat://<interface>"),
        ("ethercat://", "expected ethercat://<interface>"),
        ("ethercat://eth0?slave=0", "slave='0': expected a position >= 1"),
        ("ethercat://eth0?slave=x", "slave='x'"),
        ("ethercat://eth0?slaves=1", "unknown option"),
    ],
)
def test_from_url_rejects_bad_urls(url: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        CspAxisDriver.from_url(url, counts_per_m=CPM)


def test_from_url_without_pysoem(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pysoem", None)  # makes `import pysoem` raise ImportError
    with pytest.raises(TransportError, match=r"pysoem is not installed \(pip install -e '\.\[ethercat\]'\)"):
        CspAxisDriver.from_url("ethercat://eth0?slave=1", counts_per_m=CPM)


def test_from_url_opens_the_interface(monkeypatch: pytest.MonkeyPatch) -> None:
    twin = CspSlaveTwin(counts_per_m=CPM)
    opened: list[str] = []

    class Master(SimMaster):
        def __init__(self) -> None:
            super().__init__(LocalWire(twin))

        def open(self, ifname: str = "sim", ifname_red: str | None = None) -> None:
            if ifname == "missing0":
                raise ConnectionError(f"could not open interface {ifname}")
            opened.append(ifname)
            super().open(ifname)

    monkeypatch.setitem(sys.modules, "pysoem", types.SimpleNamespace(Master=Master))
    wait = Lockstep(twin)
    driver = CspAxisDriver.from_url("ethercat://enp3s0?slave=2", counts_per_m=CPM)
    try:
        assert opened == ["enp3s0"]
        with pytest.raises(TransportError, match=r"found 1 slave\(s\), expected at least 2"):
            driver.bring_up(wait)  # slave=2 is the second slave on the line
    finally:
        driver.disable(wait)
    with pytest.raises(TransportError, match="cannot open interface 'missing0'.*CAP_NET_RAW"):
        CspAxisDriver.from_url("ethercat://missing0", counts_per_m=CPM)


# ----- across processes over shared memory -----


def simulation_process(name: str, ready: Any, stop: Any, starts_m: tuple[float, ...] = (0.0,)) -> None:
    """The simulation side: a line of twins (named SIM-CSP-1, ...) starting at ``starts_m`` behind
    one host block, a 1 kHz loop in which each axis follows its demand."""
    # watchdog generous: the test process runs on a loaded CI core
    twins = [CspSlaveTwin(counts_per_m=CPM, watchdog_s=1.0, name=f"SIM-CSP-{k + 1}") for k in range(len(starts_m))]
    for twin, start in zip(twins, starts_m):
        twin.position_actual_m = start
    host = ShmWireHost(twins, name=name)
    try:
        ready.set()
        t_s, deadline = 0.0, time.perf_counter()
        while not stop.is_set():
            host.service()
            for twin in twins:
                twin.cycle(t_s)
                twin.position_actual_m = twin.position_demand_m
            t_s += PERIOD_S
            deadline = max(deadline + PERIOD_S, time.perf_counter())  # late: skip, no catch-up burst
            stop.wait(max(0.0, deadline - time.perf_counter()))
    finally:
        host.close()


def test_across_processes_over_shared_memory() -> None:
    ctx = multiprocessing.get_context("spawn")
    name = f"hil_ecat_{os.getpid()}_{secrets.token_hex(4)}"
    ready, stop = ctx.Event(), ctx.Event()
    proc = ctx.Process(target=simulation_process, args=(name, ready, stop), daemon=True)
    proc.start()
    master: SimMaster | None = None
    driver: CspAxisDriver | None = None

    def wait() -> None:
        time.sleep(PERIOD_S)  # the real-time runtime sleeps one period between cycles

    try:
        assert ready.wait(SPAWN_TIMEOUT_S), "simulation process did not start"
        master = SimMaster(ShmWireClient(name))
        master.open("shm")
        driver = CspAxisDriver(master, counts_per_m=CPM, max_step_m=0.001)
        driver.bring_up(wait)
        assert driver.read().state is State.OPERATION_ENABLED
        for target in (0.0005, 0.0010, 0.0002):
            for _ in range(MOVE_TIMEOUT_CYCLES):
                driver.write(target)
                wait()
                sample = driver.read()
                if sample.position_counts == round(target * CPM):
                    break
            else:
                pytest.fail(f"axis did not reach {target} m: at {sample.position_m} m")
            assert sample.wkc == 3 and sample.state is State.OPERATION_ENABLED
        driver.write(target)
        wait()
        driver.disable(wait)
        assert driver.disable_problems == () and driver.fault is None
    finally:
        if driver is not None:
            driver.disable(wait)
        elif master is not None:
            master.close()
        left_behind = stop_simulation(proc, stop, name)
    assert proc.exitcode == 0
    assert not left_behind, "the host did not unlink its block"


def stop_simulation(proc: Any, stop: Any, name: str) -> bool:
    """Stop the simulation process (terminate it if it does not stop) and remove its block if it left one.

    Returns:
        Whether a block named ``name`` was left behind (the host must unlink it itself).
    """
    stop.set()
    proc.join(JOIN_TIMEOUT_S)
    if proc.is_alive():
        proc.terminate()
        proc.join(JOIN_TIMEOUT_S)
    try:
        leftover = SharedMemory(name=name)
    except FileNotFoundError:
        return False
    leftover.close()
    leftover.unlink()
    return True


def test_shm_client_rejects_a_missing_block() -> None:
    with pytest.raises(FileNotFoundError):
        ShmWireClient(f"hil_ecat_missing_{secrets.token_hex(4)}")


# ----- the drive's own limits (CiA 402 0x607D, 0x6080) -----


def test_limits_are_written_into_the_drive_and_it_keeps_to_them() -> None:
    """A drive that holds its own limits outlives a dead or wrong runtime without exceeding them."""
    from drivers.ethercat.axis import DriveLimits

    limits = DriveLimits(x_min_m=0.019, x_max_m=0.0205, max_speed_m_per_s=0.05)
    twin, _, driver, wait = make_rig(limits=limits)
    try:
        driver.bring_up(wait)
        read = lambda index, sub: struct.unpack("<i" if sub else "<I", bytes(twin.sdo_read(index, sub)[1]))[0]
        assert (read(0x607D, 1), read(0x607D, 2)) == (190_000, 205_000)
        assert read(0x6080, 0) == 500_000  # 0.05 m/s at 1e7 counts/m
        sample = tick(driver, wait)
        assert sample.problem is None
        # within the speed limit: 0.04 mm per 1 ms cycle is 0.04 m/s
        for k in range(1, 6):
            sample = tick(driver, wait, START_M + k * 4e-5)
        assert twin.position_demand_m == pytest.approx(START_M + 5 * 4e-5)
        # a command beyond the software limit: the drive clamps it and says so (bit 11)
        x = START_M + 5 * 4e-5
        for _ in range(40):
            x = min(x + 4e-5, 0.0210)
            sample = tick(driver, wait, x)
        assert twin.position_demand_m == pytest.approx(0.0205)
        sample = driver.read()
        assert sample.problem is not None and "internal limit active" in sample.problem and sample.obeys
        driver.write(sample.position_m)
        wait()
    finally:
        driver.disable(wait)


def test_the_drive_speed_limit_clamps_a_jump() -> None:
    from drivers.ethercat.axis import DriveLimits

    twin, _, driver, wait = make_rig(limits=DriveLimits(x_min_m=0.0, x_max_m=0.05, max_speed_m_per_s=0.01))
    try:
        driver.bring_up(wait)
        tick(driver, wait)
        tick(driver, wait, START_M + 0.001)  # 1 mm in one 1 ms cycle: 1 m/s asked, 0.01 m/s allowed
        assert twin.position_demand_m == pytest.approx(START_M + 1e-5, abs=2e-7)
        # the demand then goes on toward the target at 0.01 m/s, one cycle at a time: a profile
        # generator limiting velocity (no bit 11: see CspLimits.limit_demand (sim_devices.twins.ethercat.csp_motion))
        steps = []
        for _ in range(5):
            sample = tick(driver, wait, START_M + 0.001)
            steps.append(twin.position_demand_m)
        assert np.allclose(np.diff(steps), 1e-5, atol=2e-7)
        assert not sample.statusword & 0x0800
    finally:
        driver.disable(wait)
