"""The CiA 402 codec, state machine and EtherCAT twin made cheaper per cycle (issue 18, item 3)
compute what they computed before, bit for bit.

The reference functions below are the formulas as they were before the rework; the trace digest
was taken with the tree before it (the same scenario, the same bytes).
"""
from __future__ import annotations

import hashlib
import itertools

import pytest

import drivers.profiles.cia402 as p402
from drivers.ethercat.axis import DriveLimits
from drivers.ethercat.drive import CspAxisDriver
from drivers.errors import DeviceError
from drivers.profiles.cia402 import Command, State
from sim_devices.twins.cia402_machine import _VOLTAGE, FOLLOWING_ERROR_CODE, Cia402Device
from sim_devices.twins.ethercat.master import LocalWire, SimMaster
from sim_devices.twins.ethercat.slave import CspSlaveTwin

CPM = 1.0e7
PERIOD_S = 0.001


def reference_decode(controlword: int, previous: int = 0) -> Command:
    """``decode_controlword`` as it was: a loop over ``COMMAND_MASKS``."""
    for name, value in (("controlword", controlword), ("previous controlword", previous)):
        if not 0 <= value <= 0xFFFF:
            raise ValueError(f"{name} {value!r} out of range: expected a u16 (0..0xFFFF)")
    if controlword & p402.CW_FAULT_RESET_BIT:
        if not previous & p402.CW_FAULT_RESET_BIT:
            return Command.FAULT_RESET
        controlword &= ~p402.CW_FAULT_RESET_BIT
    for command, (mask, value) in p402.COMMAND_MASKS.items():
        if controlword & mask == value:
            return command
    raise AssertionError("unreachable")


def reference_statusword(dev: Cia402Device) -> int:
    """``Cia402Device.statusword`` as it was."""
    state = dev.state
    word = p402.statusword_for(state) | p402.SW_REMOTE
    if state in _VOLTAGE:
        word |= p402.SW_VOLTAGE_ENABLED
    if dev.target_reached:
        word |= p402.SW_TARGET_REACHED
    if dev.internal_limit:
        word |= p402.SW_INTERNAL_LIMIT
    if state is State.OPERATION_ENABLED and dev.mode_selected:
        word |= p402.SW_DRIVE_FOLLOWS_COMMAND
    if dev.following_error or (state in p402.FAULT_STATES and dev.error_code == FOLLOWING_ERROR_CODE):
        word |= p402.SW_FOLLOWING_ERROR
    return word


def test_decode_controlword_matches_the_mask_loop_for_every_word() -> None:
    for previous in (0x0000, 0x0080, 0x000F, 0xFFFF, 0x7F7F):
        for controlword in range(0x10000):
            assert p402.decode_controlword(controlword, previous) is reference_decode(controlword, previous)


@pytest.mark.parametrize(("controlword", "previous", "message"), [
    (0x1_0000, 0, "controlword 65536 out of range"),
    (-1, 0, "controlword -1 out of range"),
    (0x000F, 0x1_0000, "previous controlword 65536 out of range"),
    (0x1_0000, -1, "controlword 65536 out of range"),  # the controlword is named first, as before
])
def test_decode_controlword_refuses_what_it_refused(controlword: int, previous: int, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        p402.decode_controlword(controlword, previous)
    with pytest.raises(ValueError, match=message):
        reference_decode(controlword, previous)


def test_enum_members_hash_by_identity_and_still_key_the_tables() -> None:
    for member in itertools.chain(State, Command):
        assert hash(member) == object.__hash__(member)
    assert p402.TRANSITIONS[(State.SWITCHED_ON, Command.ENABLE_OPERATION)] == (State.OPERATION_ENABLED, 4)
    assert p402.AUTOMATIC_TRANSITIONS[State.FAULT_REACTION_ACTIVE] == (State.FAULT, 14) and State.FAULT in p402.FAULT_STATES


def test_statusword_matches_the_old_formula_in_every_state_and_flag() -> None:
    dev = Cia402Device()
    for state, target, limit, following, selected, code in itertools.product(
            State, (False, True), (False, True), (False, True), (False, True), (0, FOLLOWING_ERROR_CODE, 0x2310)):
        dev.state, dev.target_reached, dev.internal_limit = state, target, limit
        dev.following_error, dev.mode_selected, dev.error_code = following, selected, code
        assert dev.statusword == dev.current_statusword() == reference_statusword(dev), (state, target, limit)


def _trace() -> str:
    """A bring-up, motion through the drive's limits, faults, resets and a quick stop; every word."""
    twin = CspSlaveTwin(counts_per_m=CPM)
    twin.position_actual_m = 0.02
    master = SimMaster(LocalWire(twin))
    master.open("sim")
    # 0.05 m/s: the speed limit bites on the larger steps below; 0..0.03 m: the position limit too
    driver = CspAxisDriver(master, counts_per_m=CPM, max_step_m=0.004, limits=DriveLimits(0.0, 0.03, 0.05, None),
                           watchdog_s=0.1, sync0_cycle_s=PERIOD_S)
    t = [0.0]
    h = hashlib.sha256()

    def world(lag: float) -> None:
        t[0] += PERIOD_S
        twin.position_actual_m = twin.position_actual_m * lag + twin.position_demand_m * (1.0 - lag)
        twin.cycle(t[0])
        h.update(repr((twin.position_demand_m, twin.pd_read(), twin.sim_state)).encode())

    driver.bring_up(lambda: world(0.0))

    def again(old: CspAxisDriver) -> tuple[CspAxisDriver, float]:
        old.disable(lambda: world(0.5))  # the last driver on the master closes it
        master.open("sim")
        new = CspAxisDriver(master, counts_per_m=CPM, max_step_m=0.004, limits=DriveLimits(0.0, 0.03, 0.05, None),
                            watchdog_s=0.1, sync0_cycle_s=PERIOD_S)
        new.bring_up(lambda: world(0.0), reset_faults=True)
        position_m = new.read().position_m
        new.write(position_m)
        return new, position_m

    events = {150: lambda: twin.sim_internal_limit(True), 160: lambda: twin.sim_internal_limit(False),
              200: lambda: twin.sim_following_error(True), 210: lambda: twin.sim_following_error(False),
              300: lambda: twin.sim_inject_fault(0x2310), 400: twin.sim_quick_stop}
    x = 0.02
    for k in range(500):
        if k in events:
            events[k]()
        try:
            s = driver.read()
            h.update(repr((s.position_m, s.statusword, s.state, s.wkc, s.problem, s.obeys)).encode())
            x = min(0.0305, x + (0.003 if k % 50 == 49 else 0.0001 * ((k * 37) % 11 - 5)))
            driver.write(x)
        except (DeviceError, ValueError) as err:
            h.update(repr(err).encode())
            driver, x = again(driver)
        world(0.5)
        world(0.5)
    driver, x = again(driver)  # in OPERATION ENABLED once more, then no outputs: the SM watchdog trips
    for _ in range(150):
        world(0.5)
    driver.disable(lambda: world(0.5))
    return h.hexdigest()[:16]


def test_ethercat_twin_and_driver_trace_is_the_one_before_the_rework() -> None:
    assert _trace() == "359e9742869e9770"  # taken with the tree before the rework
