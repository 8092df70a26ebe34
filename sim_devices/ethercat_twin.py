"""Simulated EtherCAT CiA 402 drive in CSP mode (the slave side).

No software EtherCAT slave exists (devices.md 4.1), so the twin is emulated at the pysoem API
boundary: ``sim_devices.ethercat_master.SimMaster`` offers the subset of ``pysoem.Master`` the
driver uses and carries the same packed process-image bytes, AL states and CoE SDOs to this
``CspSlaveTwin`` through a wire (``LocalWire`` in the same process, ``sim_devices.shm_wire``
across processes).

Decisions taken here (they are the twin's, not the standard's):

* AL requests and SDOs are served at once (LocalWire) or at the next ``ShmWireHost.service()``.
* A slave with its error flag set ignores AL requests until they carry the ACK bit (0x10).
* SAFE-OP -> OP is refused with 0x0019 (no valid outputs) unless process data was received in
  SAFE-OP: the master must cycle process data before requesting OP, as pysoem's example says.
* PRE-OP -> SAFE-OP is refused with 0x001D / 0x001E unless 0x1C12/0x1C13 assign exactly this
  rig's CSP mapping (controlword + target position / statusword + position actual).
* Leaving OP, or a sync manager watchdog, while the power stage is enabled (OPERATION ENABLED or
  QUICK STOP ACTIVE) faults the drive with 0x8130 (communication lost); from READY TO SWITCH ON or
  SWITCHED ON it falls back to SWITCH ON DISABLED.
* The PDO-mapped objects 0x6040 and 0x607A refuse SDO writes (0x08000022).
* The working counter is 3 in OP, 1 in SAFE-OP (inputs only), 0 otherwise or when disconnected.
* ``cycle()`` latches the inputs from ``position_actual_m`` as the simulation set it before the
  call, so position actual lags the command by one period (more with the tick order read ->
  write -> cycle: a command written at tick k is read back at tick k + 2).
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Callable

from drivers.cia402 import protocol as p402
from drivers.ethercat import protocol as ecat

SIM_VENDOR_ID = 0x00000F0E  # made-up identity: no real vendor uses it for a servo drive
SIM_PRODUCT_CODE = 0x00000402
DEVICE_TYPE_CIA402_SERVO = 0x00020192  # 0x1000: profile 402, servo drive
MAX_PDO_ENTRIES = 8
_ENABLED_STATES = frozenset({p402.State.OPERATION_ENABLED, p402.State.QUICK_STOP_ACTIVE})
_VOLTAGE_STATES = frozenset(
    {p402.State.READY_TO_SWITCH_ON, p402.State.SWITCHED_ON, p402.State.OPERATION_ENABLED, p402.State.QUICK_STOP_ACTIVE}
)
_FAULT_COMMUNICATION_LOST = 0x8130
_FAULT_FOLLOWING_ERROR = 0x8611


@dataclass(frozen=True, slots=True)
class TwinState:
    """A snapshot of the twin for tests (``CspSlaveTwin.sim_state``)."""

    al_state: int  # with the error flag 0x10
    al_status: int
    cia402_state: p402.State
    error_code: int
    controlword: int
    target_counts: int
    mode_of_operation: int
    connected: bool


@dataclass(slots=True)
class _Entry:
    fmt: str  # struct format, "s" = visible string
    access: str  # "ro", "rw" or "pre" (writable in PRE-OP only: PDO mapping/assignment)
    value: int | str


class CspSlaveTwin:
    """The device side: ESM, CoE object dictionary, CiA 402 state machine and CSP following.

    The simulation sets ``position_actual_m`` and then calls ``cycle(t_s)`` once per SYNC0
    period; it moves the axis toward ``position_demand_m``.
    """

    def __init__(
        self,
        *,
        counts_per_m: float,
        following_error_window_m: float = 0.005,
        watchdog_s: float = 0.1,
        name: str = "SIM-CSP",
        quick_stop_ramp_s: float = 0.02,
    ) -> None:
        """Create a powered-up slave in INIT and NOT READY TO SWITCH ON.

        Args:
            counts_per_m: Encoder counts per metre of axis travel (> 0).
            following_error_window_m: |demand - actual| that faults the drive with 0x8611 (> 0).
            watchdog_s: Simulated time without new outputs in OP that trips the SM watchdog (> 0).
            quick_stop_ramp_s: How long QUICK STOP ACTIVE lasts before the automatic transition 12 to
                SWITCH ON DISABLED (option codes 1-4: the quick-stop deceleration), s.
            name: Slave name as pysoem reports it (at most 31 ASCII characters).

        Raises:
            ValueError: If a parameter is out of range.
        """
        for key, value in (
            ("counts_per_m", counts_per_m),
            ("following_error_window_m", following_error_window_m),
            ("watchdog_s", watchdog_s),
        ):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{key} = {value!r}: expected a finite number > 0")
        if not (name.isascii() and 0 < len(name) < 32):
            raise ValueError(f"name = {name!r}: expected 1..31 ASCII characters")
        self.name = name
        self.position_actual_m = 0.0
        self.position_demand_m = 0.0
        self._counts_per_m = float(counts_per_m)
        self._watchdog_s = float(watchdog_s)
        self._al_state = ecat.INIT_STATE
        self._al_error = False
        self._al_status = ecat.AL_STATUS_OK
        self._connected = True
        self._state = p402.State.NOT_READY_TO_SWITCH_ON
        self._error_code = 0
        self._pending_fault: int | None = None
        self._pending_drop: p402.State | None = None  # a state the drive falls to by itself (sim_)
        self._extra_bits = 0  # statusword bits forced on by sim_following_error / sim_internal_limit
        # option codes 1-4 stop on a ramp before disabling (transition 12): the drive stays in QUICK
        # STOP ACTIVE that long, as a real drive does while it decelerates
        self._quick_stop_ramp_s = quick_stop_ramp_s
        self._qs_until_s = 0.0
        self._t_s = 0.0
        self._limited = False  # a limit of the drive's own clamped the target this cycle
        self._prev_demand: tuple[int | None, float] = (None, 0.0)
        self._rx_buffer = ecat.pack_outputs(0, 0)
        self._new_outputs = False
        self._outputs_valid = False
        self._controlword = 0
        self._target_counts = 0
        self._last_output_t_s: float | None = None
        self._follows = False
        self._inputs = ecat.pack_inputs(0, 0)
        self._od = self._build_od(round(following_error_window_m * counts_per_m))
        self._dynamic: dict[tuple[int, int], Callable[[], int]] = {
            (p402.OBJ_ERROR_CODE, 0): lambda: self._error_code,
            (p402.OBJ_CONTROLWORD, 0): lambda: self._controlword,
            (p402.OBJ_STATUSWORD, 0): self._statusword,
            (p402.OBJ_MODES_OF_OPERATION_DISPLAY, 0): lambda: int(self._od[(p402.OBJ_MODES_OF_OPERATION, 0)].value),
            (p402.OBJ_POSITION_ACTUAL, 0): self._actual_counts,
            (p402.OBJ_TARGET_POSITION, 0): lambda: self._target_counts,
            (p402.OBJ_FOLLOWING_ERROR_ACTUAL, 0): lambda: round(
                (self.position_demand_m - self.position_actual_m) * self._counts_per_m
            ),
        }

    def _build_od(self, window_counts: int) -> dict[tuple[int, int], _Entry]:
        od: dict[tuple[int, int], _Entry] = {
            (0x1000, 0): _Entry("I", "ro", DEVICE_TYPE_CIA402_SERVO),
            (0x1008, 0): _Entry("s", "ro", self.name),
            (0x1018, 0): _Entry("B", "ro", 2),
            (0x1018, 1): _Entry("I", "ro", SIM_VENDOR_ID),
            (0x1018, 2): _Entry("I", "ro", SIM_PRODUCT_CODE),
        }
        for mapping, entries in ((ecat.RXPDO_MAPPING, ecat.RXPDO_ENTRIES), (ecat.TXPDO_MAPPING, ecat.TXPDO_ENTRIES)):
            od[(mapping, 0)] = _Entry("B", "pre", len(entries))
            for sub in range(1, MAX_PDO_ENTRIES + 1):
                od[(mapping, sub)] = _Entry("I", "pre", entries[sub - 1] if sub <= len(entries) else 0)
        for assign, pdo in ((ecat.SM2_PDO_ASSIGN, ecat.RXPDO_MAPPING), (ecat.SM3_PDO_ASSIGN, ecat.TXPDO_MAPPING)):
            od[(assign, 0)] = _Entry("B", "pre", 1)
            od[(assign, 1)] = _Entry("H", "pre", pdo)
        for index, info in p402.OBJECTS.items():
            od[(index, 0)] = _Entry(info.fmt, info.access, 0)
        od[(p402.OBJ_QUICK_STOP_OPTION_CODE, 0)].value = 2  # quick-stop ramp, then SWITCH ON DISABLED
        od[(p402.OBJ_FOLLOWING_ERROR_WINDOW, 0)].value = window_counts
        od[(p402.OBJ_SUPPORTED_MODES, 0)].value = p402.SUPPORTED_MODE_CSP_BIT
        # the drive's own limits: unlimited until the master writes them (0x6080 = 0: no limit)
        od[(p402.OBJ_SOFTWARE_POSITION_LIMIT, 0)] = _Entry("B", "ro", 2)
        od[(p402.OBJ_SOFTWARE_POSITION_LIMIT, 1)] = _Entry("i", "rw", ecat.I32_MIN)
        od[(p402.OBJ_SOFTWARE_POSITION_LIMIT, 2)] = _Entry("i", "rw", ecat.I32_MAX)
        od[(p402.OBJ_MAX_MOTOR_SPEED, 0)] = _Entry("I", "rw", 0)
        od[(p402.OBJ_MAX_TORQUE, 0)] = _Entry("H", "rw", 0)
        return od

    # ----- slave interface used by the wires (the ESC and its mailbox) -----

    @property
    def connected(self) -> bool:
        """False after ``sim_disconnect()``: frames pass without reaching the slave."""
        return self._connected

    @property
    def identity(self) -> tuple[str, int, int]:
        """(name, vendor id, product code) as read from the SII by config_init."""
        return self.name, SIM_VENDOR_ID, SIM_PRODUCT_CODE

    @property
    def al_status(self) -> tuple[int, int]:
        """(AL status byte with the error flag, AL status code)."""
        return self._al_state | (ecat.STATE_ERROR if self._al_error else 0), self._al_status

    def al_request(self, requested: int) -> None:
        """Handle a write of the AL control register.

        Args:
            requested: Requested state, optionally ORed with ``STATE_ACK``.
        """
        if not self._connected:
            return
        if self._al_error:
            if not requested & ecat.STATE_ACK:
                return
            self._al_error, self._al_status = False, ecat.AL_STATUS_OK
        target, current = requested & ecat.STATE_MASK, self._al_state
        if target == current:
            return
        if target not in ecat.AL_STATE_NAMES or target == ecat.NONE_STATE:
            self._refuse(ecat.AL_STATUS_UNKNOWN_STATE)
        elif target == ecat.BOOT_STATE and current == ecat.INIT_STATE:
            self._refuse(ecat.AL_STATUS_BOOTSTRAP_NOT_SUPPORTED)
        elif (current, target) not in ecat.AL_TRANSITIONS:
            self._refuse(ecat.AL_STATUS_INVALID_STATE_CHANGE)
        elif (current, target) == (ecat.PREOP_STATE, ecat.SAFEOP_STATE) and not self._mapping_ok():
            pass  # _mapping_ok refused with the configuration code
        elif (current, target) == (ecat.SAFEOP_STATE, ecat.OP_STATE) and not self._outputs_valid:
            self._refuse(ecat.AL_STATUS_NO_VALID_OUTPUTS)
        else:
            self._enter(target)

    def sdo_read(self, index: int, subindex: int) -> tuple[int, bytes]:
        """Serve an SDO upload.

        Args:
            index: Object index.
            subindex: Subindex.

        Returns:
            (abort code, data): abort code 0 and the value's bytes, or an abort code and b"".
        """
        entry = self._od.get((index, subindex))
        if entry is None:
            return self._missing(index), b""
        getter = self._dynamic.get((index, subindex))
        value = getter() if getter is not None else entry.value
        if entry.fmt == "s":
            return 0, str(value).encode("ascii")
        return 0, struct.pack("<" + entry.fmt, value)

    def sdo_write(self, index: int, subindex: int, data: bytes) -> int:
        """Serve an SDO download.

        Args:
            index: Object index.
            subindex: Subindex.
            data: The bytes to write.

        Returns:
            0, or the SDO abort code.
        """
        entry = self._od.get((index, subindex))
        if entry is None:
            return self._missing(index)
        if entry.access == "ro":
            return ecat.SDO_ABORT_READ_ONLY
        if index in (p402.OBJ_CONTROLWORD, p402.OBJ_TARGET_POSITION):
            return ecat.SDO_ABORT_DEVICE_STATE  # carried by the RxPDO
        if entry.access == "pre" and self._al_state != ecat.PREOP_STATE:
            return ecat.SDO_ABORT_DEVICE_STATE
        if len(data) != struct.calcsize("<" + entry.fmt):
            return ecat.SDO_ABORT_LENGTH
        (value,) = struct.unpack("<" + entry.fmt, data)
        if not self._value_ok(index, subindex, value):
            return ecat.SDO_ABORT_VALUE_RANGE
        entry.value = value
        return 0

    def pd_write(self, outputs: bytes) -> None:
        """A frame delivers the outputs (RxPDO image) into the slave's sync manager.

        Args:
            outputs: The RxPDO image.

        Raises:
            ValueError: If the image has the wrong size.
        """
        if len(outputs) != ecat.RXPDO_SIZE:
            raise ValueError(f"outputs image of {len(outputs)} bytes, expected {ecat.RXPDO_SIZE}")
        if self._connected and self._al_state in (ecat.SAFEOP_STATE, ecat.OP_STATE):
            self._rx_buffer = bytes(outputs)
            self._new_outputs = True
            self._outputs_valid = True

    def pd_read(self) -> tuple[int, bytes]:
        """A frame collects the inputs (TxPDO image).

        Returns:
            (working counter this slave contributes, inputs image).
        """
        if not self._connected:
            return 0, self._inputs
        if self._al_state == ecat.OP_STATE:
            return ecat.EXPECTED_WKC_ONE_SLAVE, self._inputs
        if self._al_state == ecat.SAFEOP_STATE:
            return ecat.WKC_PER_INPUT_SLAVE, self._inputs
        return 0, self._inputs

    # ----- the drive's cycle -----

    def cycle(self, t_s: float) -> None:
        """Run one SYNC0 period: watchdog, state machine, CSP demand, inputs.

        Args:
            t_s: Simulated time of this SYNC0 event in seconds (monotonic).
        """
        if self._al_state == ecat.OP_STATE:
            if self._new_outputs or self._last_output_t_s is None:
                self._last_output_t_s = t_s
            elif t_s - self._last_output_t_s > self._watchdog_s:
                self._al_state, self._al_error, self._al_status = ecat.SAFEOP_STATE, True, ecat.AL_STATUS_SM_WATCHDOG
        applied = self._al_state == ecat.OP_STATE
        command: p402.Command | None = None
        if applied:
            controlword, self._target_counts = ecat.unpack_outputs(self._rx_buffer)
            command = p402.decode_controlword(controlword, self._controlword)
            self._controlword = controlword
        self._new_outputs = False
        self._t_s = t_s
        self._step_state_machine(command, applied)
        self._follows = False
        self._limited = False
        if self._state is p402.State.OPERATION_ENABLED and self._mode() == p402.CSP:
            demand_m = self._limit_demand(t_s) / self._counts_per_m
            window_m = int(self._od[(p402.OBJ_FOLLOWING_ERROR_WINDOW, 0)].value) / self._counts_per_m
            if abs(demand_m - self.position_actual_m) > window_m:
                self._fault(_FAULT_FOLLOWING_ERROR)
                self.position_demand_m = self.position_actual_m
            else:
                self.position_demand_m = demand_m
                self._follows = True
        else:
            self.position_demand_m = self.position_actual_m  # not following: hold where it is
            self._prev_demand = (None, t_s)  # a drive enabled again starts its speed limit afresh
        if self._al_state in (ecat.SAFEOP_STATE, ecat.OP_STATE):
            self._inputs = ecat.pack_inputs(self._statusword(), self._actual_counts())

    def _limit_demand(self, t_s: float) -> int:
        """The target as the drive lets it through.

        Position (0x607D): a target outside the software limits is clamped to them and sets
        internal limit (bit 11), as drives do. Speed (0x6080): the demand moves toward the target at
        most 0x6080 counts/s per SYNC0 cycle, a drive's profile generator limiting velocity, without
        bit 11. Decided so because the speed a drive sees depends on when the master's frames
        arrive: a simulated world that stalls and catches up (or a master without distributed
        clocks) delivers several setpoints in one cycle, a jump no runaway made; limiting the
        demand keeps the drive within 0x6080 either way, and the following error (0x6065) still
        trips if the command runs away for real.
        """
        target = self._target_counts
        lo = int(self._od[(p402.OBJ_SOFTWARE_POSITION_LIMIT, 1)].value)
        hi = int(self._od[(p402.OBJ_SOFTWARE_POSITION_LIMIT, 2)].value)
        if lo < hi and not lo <= target <= hi:
            target, self._limited = min(max(target, lo), hi), True
        vmax = int(self._od[(p402.OBJ_MAX_MOTOR_SPEED, 0)].value)
        prev, t_prev = self._prev_demand
        if vmax > 0 and prev is not None and target != prev:
            step = vmax * max(t_s - t_prev, 1e-4)
            if abs(target - prev) > step:
                target = round(prev + math.copysign(step, target - prev))
        self._prev_demand = (target, t_s)
        return target

    def _step_state_machine(self, command: p402.Command | None, applied: bool) -> None:
        state = self._state
        quick_stop_option = int(self._od[(p402.OBJ_QUICK_STOP_OPTION_CODE, 0)].value)
        if self._pending_fault is not None:
            self._fault(self._pending_fault)
            self._pending_fault = None
        elif self._pending_drop is not None:
            if state in _ENABLED_STATES or state in _VOLTAGE_STATES:
                # quick stop (transition 11) only from OPERATION ENABLED; a dropped enable from any
                # state with voltage (transitions 7, 9, 10, 12 as the drive does them itself)
                if self._pending_drop is p402.State.QUICK_STOP_ACTIVE and state is not p402.State.OPERATION_ENABLED:
                    self._state = p402.State.SWITCH_ON_DISABLED
                else:
                    self._state = self._pending_drop
                    self._qs_until_s = self._t_s + self._quick_stop_ramp_s
            self._pending_drop = None
        elif state in p402.AUTOMATIC_TRANSITIONS and (
            state is not p402.State.QUICK_STOP_ACTIVE
            or (quick_stop_option in p402.QUICK_STOP_OPTIONS_TO_DISABLED and self._t_s >= self._qs_until_s)
        ):
            self._state = p402.AUTOMATIC_TRANSITIONS[state][0]
        elif command is not None:
            step = p402.TRANSITIONS.get((state, command))
            if step is None:
                return  # the drive ignores commands that do not apply in this state
            target, number = step
            if number == 16 and quick_stop_option not in p402.QUICK_STOP_OPTIONS_STAY:
                return
            if number == 15:
                self._error_code = 0
            if number == 11:
                self._qs_until_s = self._t_s + self._quick_stop_ramp_s
            self._state = target
        elif not applied and state in _ENABLED_STATES:
            self._fault(_FAULT_COMMUNICATION_LOST)
        elif not applied and state in (p402.State.READY_TO_SWITCH_ON, p402.State.SWITCHED_ON):
            self._state = p402.State.SWITCH_ON_DISABLED

    # ----- test controls -----

    def sim_inject_fault(self, code: int) -> None:
        """Make the drive fault on its next cycle with ``code`` in 0x603F.

        Args:
            code: A non-zero u16 CiA 402 error code.

        Raises:
            ValueError: If the code is not a non-zero u16.
        """
        if not (isinstance(code, int) and 0 < code <= 0xFFFF):
            raise ValueError(f"fault code {code!r}: expected a non-zero u16 CiA 402 error code")
        self._pending_fault = code

    def sim_quick_stop(self) -> None:
        """The drive's quick-stop input trips: OPERATION ENABLED -> QUICK STOP ACTIVE on the next
        cycle (transition 11), then on to SWITCH ON DISABLED as option code 0x605A says. No fault."""
        self._pending_drop = p402.State.QUICK_STOP_ACTIVE

    def sim_drop_enable(self) -> None:
        """The enable (or STO) input drops: the power stage goes off and the drive falls to SWITCH ON
        DISABLED on the next cycle without a fault, as a drive does when its enable is removed."""
        self._pending_drop = p402.State.SWITCH_ON_DISABLED

    def sim_following_error(self, on: bool = True) -> None:
        """Set (or clear) statusword bit 13, following error, without faulting: a drive whose
        following-error reaction is configured as a warning."""
        self._set_bit(p402.SW_FOLLOWING_ERROR, on)

    def sim_internal_limit(self, on: bool = True) -> None:
        """Set (or clear) statusword bit 11, internal limit active: a limit inside the drive clamps
        the command."""
        self._set_bit(p402.SW_INTERNAL_LIMIT, on)

    def _set_bit(self, bit: int, on: bool) -> None:
        if not isinstance(on, bool):
            raise ValueError(f"on = {on!r}: expected True or False")
        self._extra_bits = self._extra_bits | bit if on else self._extra_bits & ~bit

    def sim_disconnect(self) -> None:
        """Cut the slave off the line: frames no longer reach it (working counter drops)."""
        self._connected = False

    def sim_reconnect(self) -> None:
        """Put the slave back on the line."""
        self._connected = True

    @property
    def sim_state(self) -> TwinState:
        """Snapshot of AL and CiA 402 state, error code and the last applied outputs."""
        al_state, al_status = self.al_status
        return TwinState(
            al_state=al_state,
            al_status=al_status,
            cia402_state=self._state,
            error_code=self._error_code,
            controlword=self._controlword,
            target_counts=self._target_counts,
            mode_of_operation=self._mode(),
            connected=self._connected,
        )

    # ----- helpers -----

    def _refuse(self, code: int) -> None:
        self._al_error, self._al_status = True, code

    def _enter(self, target: int) -> None:
        if target != ecat.OP_STATE:
            self._last_output_t_s = None
        if target in (ecat.INIT_STATE, ecat.PREOP_STATE) or self._al_state < ecat.SAFEOP_STATE:
            self._outputs_valid = False
        self._al_state = target

    def _mapping_ok(self) -> bool:
        for assign, expected_pdo, entries, code in (
            (ecat.SM2_PDO_ASSIGN, ecat.RXPDO_MAPPING, ecat.RXPDO_ENTRIES, ecat.AL_STATUS_INVALID_OUTPUT_CONFIG),
            (ecat.SM3_PDO_ASSIGN, ecat.TXPDO_MAPPING, ecat.TXPDO_ENTRIES, ecat.AL_STATUS_INVALID_INPUT_CONFIG),
        ):
            count = int(self._od[(expected_pdo, 0)].value)
            mapped = tuple(int(self._od[(expected_pdo, sub)].value) for sub in range(1, count + 1))
            assigned = self._od[(assign, 0)].value == 1 and self._od[(assign, 1)].value == expected_pdo
            if not assigned or mapped != entries:
                self._refuse(code)
                return False
        return True

    def _value_ok(self, index: int, subindex: int, value: int) -> bool:
        if index == p402.OBJ_MODES_OF_OPERATION:
            return value == p402.CSP
        if index == p402.OBJ_QUICK_STOP_OPTION_CODE:
            return 0 <= value <= 8
        if index in (ecat.RXPDO_MAPPING, ecat.TXPDO_MAPPING) and subindex == 0:
            return value <= MAX_PDO_ENTRIES
        if index in (ecat.SM2_PDO_ASSIGN, ecat.SM3_PDO_ASSIGN):
            allowed = ecat.RXPDO_MAPPING_RANGE if index == ecat.SM2_PDO_ASSIGN else ecat.TXPDO_MAPPING_RANGE
            return value <= 1 if subindex == 0 else value in allowed
        return True

    def _missing(self, index: int) -> int:
        if any(key[0] == index for key in self._od):
            return ecat.SDO_ABORT_NO_SUBINDEX
        return ecat.SDO_ABORT_NO_OBJECT

    def _fault(self, code: int) -> None:
        self._state = p402.State.FAULT_REACTION_ACTIVE  # transition 13
        self._error_code = code

    def _mode(self) -> int:
        return int(self._od[(p402.OBJ_MODES_OF_OPERATION, 0)].value)

    def _actual_counts(self) -> int:
        return max(ecat.I32_MIN, min(ecat.I32_MAX, round(self.position_actual_m * self._counts_per_m)))

    def _statusword(self) -> int:
        state = self._state
        word = p402.statusword_for(state) | p402.SW_REMOTE
        if state in _VOLTAGE_STATES:
            word |= p402.SW_VOLTAGE_ENABLED
        if self._follows:
            word |= p402.SW_DRIVE_FOLLOWS_COMMAND
        if state in p402.FAULT_STATES and self._error_code == _FAULT_FOLLOWING_ERROR:
            word |= p402.SW_FOLLOWING_ERROR
        if self._limited:
            word |= p402.SW_INTERNAL_LIMIT
        return word | self._extra_bits
