"""Simulated EtherCAT CiA 402 drive in CSP mode (the slave side).

No software EtherCAT slave exists (docs/protocols.md 4.1), so the twin is emulated at the pysoem API
boundary: ``sim_devices.twins.ethercat.master.SimMaster`` offers the subset of ``pysoem.Master`` the
driver uses and carries the same packed process-image bytes, AL states and CoE SDOs to this
``CspSlaveTwin`` through a wire (``LocalWire`` in the same process, ``sim_devices.twins.ethercat.shm_wire``
across processes); a wire carries a line of such slaves, each with its own process image, AL state
and mailbox. The CiA 402 power state machine (transitions, the fault-reset edge, quick stop and its
ramp, the statusword) is ``sim_devices.twins.cia402_machine.Cia402Device``, the one the CANopen twin uses
too; this module adds the EtherCAT side (ESM, CoE object dictionary over the table of
``sim_devices.twins.ethercat.object_dictionary``, process image, SM watchdog) and the CSP motion
layer (software limits and speed limit in ``sim_devices.twins.ethercat.csp_motion``, following
error).

Decisions taken here (they are the twin's, not the standard's):

* AL requests and SDOs are served at once (LocalWire) or at the next ``ShmWireHost.service()``.
* A slave with its error flag set ignores AL requests until they carry the ACK bit (0x10).
* SAFE-OP -> OP is refused with 0x0019 (no valid outputs) unless process data was received in
  SAFE-OP: the master must cycle process data before requesting OP, as pysoem's example says.
* PRE-OP -> SAFE-OP is refused with 0x001D / 0x001E unless 0x1C12/0x1C13 assign exactly this
  rig's CSP mapping (controlword + target position / statusword + position actual); a drive with
  a fixed mapping has only its own, and goes to SAFE-OP with it.
* Outside OP the drive receives no controlword: ``Cia402Device.step(None, t)`` runs its automatic
  transitions and pending ``sim_`` events only. A cycle outside OP in which the drive took no such
  transition is the master gone (leaving OP, or a sync manager watchdog):
  ``Cia402Device.communication_lost(0x8130)`` faults a drive whose power stage is on (OPERATION
  ENABLED or QUICK STOP ACTIVE) and takes READY TO SWITCH ON or SWITCHED ON back to SWITCH ON
  DISABLED. A quick stop whose ramp ends in the same cycle ends in SWITCH ON DISABLED, no fault.
* The ESC's registers (SM watchdog 0x0420, the DC registers and the OP refusals they decide) are
  ``sim_devices.twins.ethercat.esc_registers``'s; the process image of a fixed PDO mapping
  (``pdo_mapping``) is ``sim_devices.twins.ethercat.process_image``'s.
* The quick stop option code 0x605A lives in the device (``Cia402Device.quick_stop_option``):
  SDO reads and writes of 0x605A reach it; the twin's default is 2 (quick-stop ramp, then SWITCH
  ON DISABLED) and ``quick_stop_ramp_s`` is how long the ramp lasts. The device's rules apply to
  the other codes: 1-4 ramp the same, 0 (disable drive) ends QUICK STOP ACTIVE at the next cycle
  (this twin's own copy used to wait for the ramp there too), 5-8 stay until 12 or 16.
* Statusword bit 12 (drive follows the command) is the device's (set in OPERATION ENABLED) only in
  CSP: with any other mode of operation (0 before the master writes 0x6060) the twin follows
  nothing and clears it. Bit 11 is set while the speed/position limits clamp the target or
  ``sim_internal_limit`` holds it; bit 13 while ``sim_following_error`` holds it, and in FAULT
  after a following error (the device's rule).
* A fault while the drive is already in FAULT REACTION ACTIVE or FAULT keeps the first error code
  (the device's rule; the twin's own copy of the machine used to overwrite it).
* The PDO-mapped objects 0x6040 and 0x607A refuse SDO writes (0x08000022).
* Distributed clocks (issue 21) are checked only in CSP (0x6060 = 8): a drive in another mode
  needs no SYNC0 here.
* The working counter is 3 in OP, 1 in SAFE-OP (inputs only), 0 otherwise or when disconnected.
* ``cycle()`` latches the inputs from ``position_actual_m`` as the simulation set it before the
  call, so position actual lags the command by one period (more with the tick order read ->
  write -> cycle: a command written at tick k is read back at tick k + 2).
* ``cycle()`` sends the statusword ``Cia402Device.step`` returned unless the cycle then changed
  the drive's state or flags (a following error, a limit), when it asks the device again: the
  same word, without computing it twice 1000 times a second (issue 10, lockstep speed).
* ``cycle()`` does ``_update_flags()`` and ``_actual_counts()`` inline (the clamp by comparisons)
  and reads its constants from module bindings, not through ``ecat.``/``p402.``: the same values
  in the same order, half the instructions per cycle (issue 18; tests/test_cia402_speed.py holds
  a trace of the twin and driver taken before the change).
"""
from __future__ import annotations

import math
import struct
from typing import Callable

import drivers.profiles.cia402 as p402
from drivers.ethercat import protocol as ecat
from sim_devices.twins.cia402_machine import FOLLOWING_ERROR_CODE, Cia402Device
from sim_devices.twins.ethercat.csp_motion import CspLimits
from sim_devices.twins.ethercat.esc_registers import EscRegisters
from sim_devices.twins.ethercat.object_dictionary import (
    DEFAULT_QUICK_STOP_OPTION,
    SIM_PRODUCT_CODE,
    SIM_VENDOR_ID,
    build_od,
    mapping_refusal,
    missing_abort,
    value_ok,
)
from sim_devices.twins.ethercat.sim_controls import CspSimControls, TwinState  # noqa: F401 - TwinState re-exported
from sim_devices.twins.ethercat.process_image import PDO_MAPPINGS, FixedImage, install_fixed

_FAULT_COMMUNICATION_LOST = 0x8130
# bound once: cycle() runs 1000 times a simulated second per drive (issue 18, lockstep speed)
_OP, _SAFEOP = ecat.OP_STATE, ecat.SAFEOP_STATE
_WKC_OP, _WKC_SAFEOP = ecat.EXPECTED_WKC_ONE_SLAVE, ecat.WKC_PER_INPUT_SLAVE
_CSP = int(p402.CSP)
_NOT_FOLLOWS = ~p402.SW_DRIVE_FOLLOWS_COMMAND
_OPERATION_ENABLED = p402.State.OPERATION_ENABLED
_I32_MIN, _I32_MAX = ecat.I32_MIN, ecat.I32_MAX


class CspSlaveTwin(CspSimControls):
    """The device side: ESM, CoE object dictionary, CiA 402 state machine and CSP following.

    The simulation sets ``position_actual_m`` and then calls ``cycle(t_s)`` once per SYNC0
    period; it moves the axis toward ``position_demand_m``. ``device`` is the drive's CiA 402
    state machine (``sim_devices.twins.cia402_machine.Cia402Device``).
    """

    def __init__(
        self,
        *,
        counts_per_m: float,
        following_error_window_m: float = 0.005,
        watchdog_s: float = 0.1,
        name: str = "SIM-CSP",
        quick_stop_ramp_s: float = 0.02,
        pdo_mapping: str = "writable",
    ) -> None:
        """Create a powered-up slave in INIT and NOT READY TO SWITCH ON.

        Args:
            counts_per_m: Encoder counts per metre of axis travel (> 0).
            following_error_window_m: |demand - actual| that faults the drive with 0x8611 (> 0).
            watchdog_s: Simulated time without new outputs in OP that trips the SM watchdog (> 0).
            quick_stop_ramp_s: How long QUICK STOP ACTIVE lasts before the automatic transition 12 to
                SWITCH ON DISABLED (option codes 1-4: the quick-stop deceleration), s (>= 0).
            name: Slave name as pysoem reports it (at most 31 ASCII characters).
            pdo_mapping: ``"writable"`` (the master writes this rig's mapping), or a fixed mapping the
                drive ships with (``process_image.FIXED_MAPPINGS``: read-only mapping objects).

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
        if not (isinstance(quick_stop_ramp_s, (int, float)) and math.isfinite(quick_stop_ramp_s) and quick_stop_ramp_s >= 0):
            raise ValueError(f"quick_stop_ramp_s = {quick_stop_ramp_s!r}: expected a finite number >= 0 s")
        if not (name.isascii() and 0 < len(name) < 32):
            raise ValueError(f"name = {name!r}: expected 1..31 ASCII characters")
        if pdo_mapping not in PDO_MAPPINGS:
            raise ValueError(f"pdo_mapping = {pdo_mapping!r}: expected one of {', '.join(PDO_MAPPINGS)}")
        self.name = name
        self.position_actual_m = 0.0
        self.position_demand_m = 0.0
        self._counts_per_m = float(counts_per_m)
        self._esc = EscRegisters(watchdog_s)
        #: ESC watchdog and DC registers as last written (``esc_registers.EscRegisters.values``)
        self.esc_registers = self._esc.values
        self._al_state = ecat.INIT_STATE
        self._al_error = False
        self._al_status = ecat.AL_STATUS_OK
        self._connected = True
        # option codes 1-4 stop on a ramp before disabling (transition 12): the drive stays in QUICK
        # STOP ACTIVE that long, as a real drive does while it decelerates
        self.device = Cia402Device(quick_stop_option=DEFAULT_QUICK_STOP_OPTION, quick_stop_s=quick_stop_ramp_s)
        self._sim_following_error = False  # statusword bit 13 held by sim_following_error
        self._sim_internal_limit = False  # statusword bit 11 held by sim_internal_limit
        self.pdo_mapping = pdo_mapping
        self._new_outputs = False
        self._outputs_valid = False
        self._target_counts = 0
        self._last_output_t_s: float | None = None
        self._od = build_od(self.name, round(following_error_window_m * counts_per_m))
        if pdo_mapping != "writable":
            install_fixed(self._od, pdo_mapping)
        # the entries cycle() reads 1000 times a second, held directly (sdo_write changes an
        # entry's value in place, never the entry)
        self._mode_entry = self._od[(p402.OBJ_MODES_OF_OPERATION, 0)]
        self._window_entry = self._od[(p402.OBJ_FOLLOWING_ERROR_WINDOW, 0)]
        self._limits = CspLimits(self._od)
        self._dynamic: dict[tuple[int, int], Callable[[], int]] = {
            (p402.OBJ_ERROR_CODE, 0): lambda: self.device.error_code,
            (p402.OBJ_CONTROLWORD, 0): lambda: self.device.controlword,
            (p402.OBJ_STATUSWORD, 0): self._statusword,
            (p402.OBJ_QUICK_STOP_OPTION_CODE, 0): lambda: self.device.quick_stop_option,
            (p402.OBJ_MODES_OF_OPERATION_DISPLAY, 0): lambda: int(self._od[(p402.OBJ_MODES_OF_OPERATION, 0)].value),
            (p402.OBJ_POSITION_ACTUAL, 0): self._actual_counts,
            (p402.OBJ_TARGET_POSITION, 0): lambda: self._target_counts,
            (p402.OBJ_FOLLOWING_ERROR_ACTUAL, 0): lambda: round(
                (self.position_demand_m - self.position_actual_m) * self._counts_per_m
            ),
            (0x6062, 0): lambda: max(ecat.I32_MIN, min(ecat.I32_MAX, round(self.position_demand_m * self._counts_per_m))),
        }
        # the writable mapping keeps the one-call structs (process_image's decisions)
        self._rx_unpack, self._tx_pack = ecat.RXPDO_STRUCT.unpack, ecat.TXPDO_STRUCT.pack
        self.rx_size, self.tx_size = ecat.RXPDO_SIZE, ecat.TXPDO_SIZE
        if pdo_mapping != "writable":
            image = FixedImage(self._od, pdo_mapping, self._value_of)
            self._rx_unpack, self._tx_pack, self.rx_size, self.tx_size = image.outputs, image.inputs, image.rx_size, image.tx_size
        self._rx_buffer = bytes(self.rx_size)
        self._inputs = bytes(self.tx_size)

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
        elif (current, target) == (ecat.SAFEOP_STATE, ecat.OP_STATE) and self._mode() == p402.CSP and self._esc.dc_refusal():
            self._refuse(self._esc.dc_refusal())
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
            return missing_abort(self._od, index), b""
        value = self._value_of(index, subindex)()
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
            return missing_abort(self._od, index)
        if entry.access == "ro":
            return ecat.SDO_ABORT_READ_ONLY
        if index in (p402.OBJ_CONTROLWORD, p402.OBJ_TARGET_POSITION):
            return ecat.SDO_ABORT_DEVICE_STATE  # carried by the RxPDO
        if entry.access == "pre" and self._al_state != ecat.PREOP_STATE:
            return ecat.SDO_ABORT_DEVICE_STATE
        if len(data) != struct.calcsize("<" + entry.fmt):
            return ecat.SDO_ABORT_LENGTH
        (value,) = struct.unpack("<" + entry.fmt, data)
        if not value_ok(index, subindex, value):
            return ecat.SDO_ABORT_VALUE_RANGE
        if index == p402.OBJ_QUICK_STOP_OPTION_CODE:
            self.device.quick_stop_option = int(value)  # the device owns it (module docstring)
        entry.value = value
        return 0

    def register_write(self, address: int, data: bytes) -> int:
        """An ESC register write (FPWR): the watchdogs and the DC registers ``dc_sync`` writes.

        Returns 0, or 1 for a register this twin does not serve (``EscRegisters.write``).
        """
        return self._esc.write(address, data)

    def pd_write(self, outputs: bytes) -> None:
        """A frame delivers the outputs (RxPDO image) into the slave's sync manager.

        Args:
            outputs: The RxPDO image.

        Raises:
            ValueError: If the image has the wrong size.
        """
        if len(outputs) != self.rx_size:
            raise ValueError(f"outputs image of {len(outputs)} bytes, expected {self.rx_size}")
        al_state = self._al_state
        if self._connected and (al_state == _SAFEOP or al_state == _OP):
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
        al_state = self._al_state
        if al_state == _OP:
            return _WKC_OP, self._inputs
        if al_state == _SAFEOP:
            return _WKC_SAFEOP, self._inputs
        return 0, self._inputs

    # ----- the drive's cycle -----

    def cycle(self, t_s: float) -> None:
        """Run one SYNC0 period: watchdog, state machine, CSP demand, inputs.

        Args:
            t_s: Simulated time of this SYNC0 event in seconds (monotonic).
        """
        al_state = self._al_state
        if al_state == _OP:
            if self._new_outputs or self._last_output_t_s is None:
                self._last_output_t_s = t_s
            elif self._esc.watchdog_s > 0 and t_s - self._last_output_t_s > self._esc.watchdog_s:  # 0x0420 = 0: off
                self._al_state, self._al_error, self._al_status = ecat.SAFEOP_STATE, True, ecat.AL_STATUS_SM_WATCHDOG
                al_state = _SAFEOP
        applied = al_state == _OP
        controlword: int | None = None
        if applied:  # the buffer always holds rx_size bytes (pd_write checks them)
            controlword, self._target_counts = self._rx_unpack(self._rx_buffer)
        self._new_outputs = False
        device = self.device
        before = device.state
        limit_before, following_before = device.internal_limit, device.following_error
        word = device.step(controlword, t_s)  # the statusword after the cycle, with these flags
        stepped = device.state
        if not applied and stepped is before:
            device.communication_lost(_FAULT_COMMUNICATION_LOST)
        limits = self._limits
        limits.limited = False
        mode = self._mode_entry.value  # an int, as every value of the dictionary (csp_motion)
        actual_m = self.position_actual_m
        if device.state is _OPERATION_ENABLED and mode == _CSP:  # device.follows
            demand_m = limits.limit_demand(self._target_counts, t_s) / self._counts_per_m
            window_m = self._window_entry.value / self._counts_per_m  # type: ignore[operator]
            if abs(demand_m - actual_m) > window_m:
                device.fault(FOLLOWING_ERROR_CODE)
                self.position_demand_m = actual_m
            else:
                self.position_demand_m = demand_m
        else:
            self.position_demand_m = actual_m  # not following: hold where it is
            limits.restart(t_s)  # a drive enabled again starts its speed limit afresh
        # as _update_flags(): the device ORs the motion layer's and sim_'s flags into the statusword
        device.internal_limit = limits.limited or self._sim_internal_limit
        device.following_error = self._sim_following_error
        if al_state == _SAFEOP or al_state == _OP:
            # the word step() returned holds unless the cycle changed the state or a flag since
            # (the device's statusword costs about 1 µs; this runs 1000 times a second)
            if (device.state is not stepped or device.internal_limit != limit_before
                    or device.following_error != following_before):
                word = device.current_statusword()
            if mode != _CSP:
                word &= _NOT_FOLLOWS  # as _statusword(): bit 12 in CSx only
            # as _actual_counts(), clamped by comparisons (both in range by construction)
            counts = round(actual_m * self._counts_per_m)
            if counts > _I32_MAX:
                counts = _I32_MAX
            elif counts < _I32_MIN:
                counts = _I32_MIN
            self._inputs = self._tx_pack(word, counts)

    def _update_flags(self) -> None:
        # the device ORs its flags into the statusword; they are the motion layer's and sim_'s
        self.device.internal_limit = self._limits.limited or self._sim_internal_limit
        self.device.following_error = self._sim_following_error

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
        code = 0 if self.pdo_mapping != "writable" else mapping_refusal(self._od)
        if code:
            self._refuse(code)
        return not code

    def _value_of(self, index: int, subindex: int) -> Callable[[], int]:
        """A function giving the present value of an object (computed by the drive, or as stored)."""
        getter = self._dynamic.get((index, subindex))
        if getter is not None:
            return getter
        entry = self._od[(index, subindex)]
        return lambda: entry.value  # type: ignore[return-value]

    def _mode(self) -> int:
        return int(self._mode_entry.value)

    def _actual_counts(self) -> int:
        return max(ecat.I32_MIN, min(ecat.I32_MAX, round(self.position_actual_m * self._counts_per_m)))

    def _statusword(self) -> int:
        word = self.device.statusword
        if self._mode() != p402.CSP:
            word &= ~p402.SW_DRIVE_FOLLOWS_COMMAND  # bit 12 means "follows" in CSx only (module docstring)
        return word
