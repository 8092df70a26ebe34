"""Simulated CiA 402 DC motor drive on CANopen: a ``canopen`` ``LocalNode`` with a motor behind it.

The twin owns one python-can bus (in lockstep a ``virtual`` bus on the driver's channel) and a
``canopen.Network`` around it with a ``LocalNode``: canopen's SDO server answers SDO requests
from the object dictionary built here; everything canopen's LocalNode does not do (docs/protocols.md
3.3) is done here: NMT state and its gating, boot-up, SYNC handling, RPDO application on SYNC,
TPDOs on SYNC, the heartbeat producer, EMCY, and the CiA 402 machine of
``sim_devices.twins.cia402_machine`` with a DC motor, gear and belt behind it.

The simulated world drives it with ``advance_to(t_s, external_force_N)``: it services the bus
synchronously (every frame queued so far: SDO answers, NMT, RPDOs, SYNC -> state machine, targets,
TPDOs), then integrates the plant up to ``t_s`` and sends the heartbeats that fall due.

Decisions taken here (the twin's, not the standard's):

* No thread: the twin never calls ``Network.connect()`` (no Notifier) and canopen's ``NmtSlave``
  heartbeat producer (a python-can periodic-send thread on the wall clock) is replaced by
  heartbeats in simulated time; its ``start_heartbeat``/``stop_heartbeat`` are disabled on the
  instance for that reason.
* On SYNC the drive applies the synchronous RPDOs received before it, steps its state machine once, and then
  sends its synchronous TPDOs: the statusword after this cycle's controlword, and position, velocity and
  torque as sampled at the SYNC (before the motion the new targets cause). Transmission types
  1-240 send on every n-th SYNC; 0 is treated as 1. The SYNC is the COB-ID of 0x1005 (0x80 at
  power-up); a 0x1005 write with bit 30 (this node generates SYNC) aborts 0x06090030: the drive is
  no SYNC producer.
* The drive has its own cycle (issue 21): each world step without a SYNC (PRE-OPERATIONAL, an
  SDO-only master, a lost master) steps the CiA 402 machine without a controlword, so the
  automatic transitions (1 after power-up, 14, 12) happen without SYNC; a controlword written by
  SDO, or by an asynchronous RPDO (transmission type 254/255, applied the moment it arrives), steps
  the machine at once with it, in PRE-OPERATIONAL too (canopen's ``BaseNode402`` walks by SDO alone).
* Event-driven TPDOs (254/255): ``sim_devices.twins.cia402.event_pdos``.
* A plain variable's sub-index other than 0 aborts 0x06090011 (canopen's ``LocalNode`` ignores the
  sub-index of a VAR; CiA 301 says the sub-index does not exist).
* Identity 0x1018: vendor id 0 (no vendor CiA assigned: this is no vendor's drive), product code
  0x402, revision 0x00010000, serial number the node id, unless ``identity`` says otherwise;
  0x1008 "force-hil CiA 402 twin".
* ``factory_pdos``: PDOs 3 and 4 valid at power-up with the transmission type 255 (as real drives
  often ship them: TPDO3 statusword + position actual, TPDO4 statusword + velocity actual, RPDO3
  controlword + target position, RPDO4 controlword + target torque); off, all four are not valid
  until the master configures them.
* ``mode_switch_s``: 0x6061 follows an accepted 0x6060 after this long (real drives take a few
  ms; 0: at once).
* PDOs only in OPERATIONAL; SDO in PRE-OPERATIONAL and OPERATIONAL; PDO communication and mapping
  parameters writable only in PRE-OPERATIONAL (0x08000022 otherwise). Leaving OPERATIONAL while the
  power stage is on faults the drive with 0x8130. No SYNC for the window (with 0x1006 set: the longer of
  ``sync_timeout_s`` and 1.5 x 0x1006) or no master heartbeat for the consumer time of 0x1016 acts as 0x6007 says (``watchdogs``).
* An RPDO shorter than its mapping is ignored with EMCY 0x8210.
* Faults: EMCY with the code and error register (bit 0 generic, plus current 0x2xxx, voltage
  0x3xxx, temperature 0x4xxx, communication 0x81xx, profile 0x86xx); the fault reset sends the
  error-reset EMCY 0x0000. Following error (CSP): |target - actual| > 0x6065 at a SYNC faults
  with 0x8611 (0xFFFFFFFF switches it off).
* The plant, the position loop and the torque limit: ``sim_devices.twins.cia402.drive_control``.
  Its substep (``DriveControl.hold``) is made again only when the state, mode, targets or 0x6072
  change, else reused from the world step before (issue 18; ``tests/test_cia402_twin_hold_reuse.py``).
"""
from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import can
import canopen
from canopen.sdo import SdoAbortedError

import drivers.cia402.protocol as cop
import drivers.profiles.cia402 as p402
from sim_devices.plants.dc_motor import DcMotorAxis
from sim_devices.twins.cia402.drive_control import DriveControl
from sim_devices.twins.cia402.event_pdos import EVENT_TYPES, EventTpdos
from sim_devices.twins.cia402.pdo_exchange import MODE_NUMBERS as _MODE_NUMBERS, PdoExchange
from sim_devices.twins.cia402.sim_controls import CanTwinState, SimControls
from sim_devices.twins.cia402.object_dictionary import (PDO_CONFIG, DriveDictionary, error_register,
                                                        factory_pdo_defaults)
from sim_devices.twins.cia402.watchdogs import MasterWatchdog
from sim_devices.twins.cia402_machine import Cia402Device

FAULT_COMMUNICATION = 0x8130
FAULT_FOLLOWING_ERROR = 0x8611
__all__ = ["CanTwinState", "Cia402CanTwin"]
_ABORT_STATE = 0x08000022
_ABORT_RANGE = 0x06090030
_ABORT_NO_SUBINDEX = 0x06090011


class Cia402CanTwin(SimControls, PdoExchange):
    """The device side of one CiA 402 CANopen drive with its motor, gear and belt."""

    def __init__(
        self,
        bus: can.BusABC,
        *,
        node_id: int = 2,
        rated_torque_Nm: float = 0.3,
        motor_inertia_kgm2: float = 2.0e-5,
        load_mass_kg: float = 2.0,
        viscous_Nms_per_rad: float = 1.0e-4,
        coulomb_Nm: float = 0.005,
        gear_ratio: float = 5.0,
        pulley_radius_m: float = 0.0127,
        encoder_counts_per_rev: int = 16384,
        position_loop_hz: float = 40.0,
        quick_stop_option: int = 2,
        quick_stop_s: float = 0.02,
        sync_timeout_s: float = 0.1,
        start_position_m: float = 0.0,
        substep_s: float = 1.0e-4,
        supported_modes: tuple[str, ...] = ("csp", "cst"),
        identity: tuple[int, int, int, int] | None = None,
        factory_pdos: bool = False,
        mode_switch_s: float = 0.0,
    ) -> None:
        """Power up: boot-up frame, NMT PRE-OPERATIONAL, CiA 402 NOT READY TO SWITCH ON.

        Args:
            bus: The twin's bus (owned: ``close`` shuts it down).
            node_id: CANopen node id (1..127).
            rated_torque_Nm: Motor rated torque, N·m (1000 per mille).
            motor_inertia_kgm2: Rotor inertia, kg·m².
            load_mass_kg: Carriage mass moved by the belt, kg.
            viscous_Nms_per_rad: Viscous friction at the motor, N·m·s/rad.
            coulomb_Nm: Coulomb friction at the motor, N·m.
            gear_ratio: Motor turns per pulley turn (> 0).
            pulley_radius_m: Belt pulley radius, m (axis travel per pulley radian).
            encoder_counts_per_rev: Motor encoder counts per motor revolution.
            position_loop_hz: Bandwidth of the drive's CSP position loop, Hz.
            quick_stop_option: 0x605A at power-up (0-8).
            quick_stop_s: QUICK STOP ACTIVE duration with option codes 1-4, s.
            sync_timeout_s: The SYNC window's floor, s: no SYNC for this long, or for 1.5 x 0x1006 when
                longer, is a lost master (``watchdogs``).
            start_position_m: Axis position at power-up, m.
            substep_s: Integration step, s.
            supported_modes: Modes in 0x6502 (``"csp"``, ``"cst"``).
            identity: 0x1018 sub 1-4 (vendor id, product code, revision, serial; u32 each), or None
                for the twin's own (module docstring).
            factory_pdos: PDOs 3 and 4 valid at power-up (module docstring).
            mode_switch_s: How long 0x6061 takes to follow 0x6060, s (>= 0).

        Raises:
            ValueError: A parameter out of range.
        """
        for key, value in (("rated_torque_Nm", rated_torque_Nm), ("motor_inertia_kgm2", motor_inertia_kgm2),
                           ("gear_ratio", gear_ratio), ("pulley_radius_m", pulley_radius_m),
                           ("position_loop_hz", position_loop_hz), ("sync_timeout_s", sync_timeout_s),
                           ("substep_s", substep_s), ("encoder_counts_per_rev", encoder_counts_per_rev)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{key} = {value!r}: expected a finite number > 0")
        for key, value in (("load_mass_kg", load_mass_kg), ("viscous_Nms_per_rad", viscous_Nms_per_rad),
                           ("coulomb_Nm", coulomb_Nm)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{key} = {value!r}: expected a finite number >= 0")
        if not (isinstance(node_id, int) and 1 <= node_id <= 127):
            raise ValueError(f"node_id = {node_id!r}: expected 1..127")
        if not (math.isfinite(mode_switch_s) and mode_switch_s >= 0):
            raise ValueError(f"mode_switch_s = {mode_switch_s!r}: expected a finite number >= 0 s")
        ident = (0, 0x402, 0x00010000, node_id) if identity is None else tuple(identity)
        if len(ident) != 4 or not all(isinstance(v, int) and 0 <= v <= 0xFFFFFFFF for v in ident):
            raise ValueError(f"identity = {identity!r}: expected 4 u32 (vendor id, product code, revision, serial)")
        unknown = set(supported_modes) - set(_MODE_NUMBERS)
        if unknown:
            raise ValueError(f"supported_modes {sorted(unknown)}: expected a subset of {sorted(_MODE_NUMBERS)}")
        self.node_id = node_id
        self.rated_torque_Nm = float(rated_torque_Nm)
        self._permille_Nm = self.rated_torque_Nm / 1000.0
        self.gear_ratio = float(gear_ratio)
        self.pulley_radius_m = float(pulley_radius_m)
        self.encoder_counts_per_rev = int(encoder_counts_per_rev)
        # the motor, gear and pulley: the one model seed 000's axis has (the controller tests step it too)
        self.motor = DcMotorAxis(motor_inertia_kgm2=motor_inertia_kgm2, load_mass_kg=load_mass_kg,
                                 viscous_Nms_per_rad=viscous_Nms_per_rad, coulomb_Nm=coulomb_Nm, gear_ratio=gear_ratio,
                                 pulley_radius_m=pulley_radius_m, start_position_m=start_position_m)
        self.inertia_kgm2 = self.motor.inertia_kgm2
        self.viscous = self.motor.viscous
        self.coulomb = self.motor.coulomb
        self._control = DriveControl(self.motor, position_loop_hz=position_loop_hz,
                                     encoder_counts_per_rev=self.encoder_counts_per_rev,
                                     rated_torque_Nm=self.rated_torque_Nm)
        self.master_watchdog = MasterWatchdog(sync_timeout_s)  # 0x1006 / 0x1016 / 0x6007 (watchdogs.py)
        self._substep_s = float(substep_s)
        self._supported = {_MODE_NUMBERS[m] for m in supported_modes}
        self.device = Cia402Device(quick_stop_option=quick_stop_option, quick_stop_s=quick_stop_s)
        self._t_s = 0.0
        self._bus = bus
        self._network = canopen.Network(bus)  # no connect(): no Notifier thread
        # the drive's dictionary, written once as data in the protocol module the driver shares
        dictionary = cop.canopen_od(cop.drive_objects(node_id, device_type=cop.DEVICE_TYPE_SERVO,
                                                      supported_modes=cop.supported_mode_bits(self._supported),
                                                      identity=ident, device_name="force-hil CiA 402 twin"))
        if factory_pdos:
            factory_pdo_defaults(dictionary, node_id)
        self._node = self._network.create_node(node_id, dictionary)
        self._od = DriveDictionary(dictionary, self._node)
        # canopen's NmtSlave would produce heartbeats from a wall-clock thread: heartbeats come from
        # advance_to in simulated time instead (module docstring)
        self._node.nmt.start_heartbeat = lambda *_a, **_k: None
        self._node.nmt.stop_heartbeat = lambda *_a, **_k: None
        self._node.add_read_callback(self._on_read)
        self._node.add_write_callback(self._on_write)
        self._nmt = cop.HB_BOOTUP
        self._mode = 0
        self._mode_switch_s = float(mode_switch_s)
        self._mode_due: tuple[int, float] | None = None  # (mode, when 0x6061 shows it)
        self._events = EventTpdos()
        self.device.mode_selected = False  # no mode at power-up: statusword bit 12 stays clear
        self._cw = 0
        self._target_counts = self._control.actual_counts()
        self._target_permille = 0
        self._rpdo_rx: dict[int, bytes] = {}
        self._sync_count = 0
        self._hb_next_s: float | None = None
        self._hb_period_s = 0.0
        self._hb_stopped = False
        self._forced_aborts: dict[tuple[int, int], int] = {}
        self._reported = (self.device.state, 0)
        self._hold_key: tuple[Any, ...] | None = None  # what _plant_substep's substep holds
        self._hold: Callable[[float, float], None] | None = None
        self.emcy_sent: list[int] = []
        self._boot()

    # ----- the world's API -----

    @property
    def counts_per_m(self) -> float:
        """Position actual counts per metre of axis travel (the driver's ``counts_per_m``)."""
        return self.encoder_counts_per_rev * self.gear_ratio / (2 * math.pi * self.pulley_radius_m)

    @property
    def torque_Nm(self) -> float:
        """The motor torque the drive applies, N·m."""
        return self._control.torque_Nm

    def advance_to(self, t_s: float, external_force_N: float = 0.0) -> None:
        """Service the bus, then move the plant to ``t_s``.

        Args:
            t_s: Simulated time, s (monotonic).
            external_force_N: Force the world applies to the carriage along +x, N (a surface pressed
                by the axis pushes back with a negative value).
        """
        syncs = self._sync_count
        self.service()
        if self._mode_due is not None and t_s >= self._mode_due[1] - 1e-12:
            self._set_mode(self._mode_due[0])
        watch = self.master_watchdog
        if watch.check(t_s) is not None and self.device.connection_aborted(watch.option, FAULT_COMMUNICATION):
            if watch.option != 1:
                self._emcy(FAULT_COMMUNICATION, error_register(FAULT_COMMUNICATION))  # why it stopped
            self._after_device()
        if self._sync_count == syncs:  # no SYNC stepped the machine: the drive's own cycle does (module docstring)
            self.device.step(None, t_s)
            self._after_device()
        if self._t_s < t_s - 1e-12:
            substep, force_N, h = self._plant_substep(), float(external_force_N), self._substep_s
            while self._t_s < t_s - 1e-12:
                dt = min(h, t_s - self._t_s)
                substep(dt, force_N)
                self._t_s += dt
                # _heartbeats' own test first: a heartbeat falls due once in many substeps
                if self._hb_next_s is not None and self._t_s >= self._hb_next_s - 1e-12:
                    self._heartbeats()
        self._t_s = max(self._t_s, t_s)
        if self._nmt == cop.HB_OPERATIONAL:
            self._send_event_tpdos()

    def service(self) -> None:
        """Handle every frame queued on the twin's bus (non-blocking)."""
        while True:
            msg = self._bus.recv(timeout=0)
            if msg is None:
                return
            if msg.is_error_frame or msg.is_remote_frame:
                continue
            cob, data = msg.arbitration_id, bytes(msg.data)
            self.master_watchdog.heard(cob, self._t_s)
            if cob == cop.COB_NMT:
                self._on_nmt(data)
            elif cob == self._od.stored(cop.OBJ_COB_ID_SYNC, 0) & 0x7FF:
                if self._nmt == cop.HB_OPERATIONAL:
                    self._on_sync()
            elif cob == cop.COB_SDO_RX + self.node_id:
                if self._nmt in (cop.HB_PRE_OPERATIONAL, cop.HB_OPERATIONAL):
                    self._network.notify(cob, bytearray(data), msg.timestamp)
            elif self._nmt == cop.HB_OPERATIONAL:
                for pdo in self._od.pdo_table(cop.OBJ_RPDO_COMM, cop.OBJ_RPDO_MAP):
                    if cob != pdo.cob:
                        continue
                    if pdo.trans in EVENT_TYPES:  # asynchronous: at once
                        if self._apply_rpdo(pdo, data) and pdo.controlword:
                            self.device.step(self._cw, self._t_s)
                            self._after_device()
                    else:
                        self._rpdo_rx[pdo.number] = data

    def close(self) -> None:
        """Shut the twin's bus down. Idempotent."""
        if self._network.bus is not None:
            self._network.disconnect()

    # ----- NMT, SYNC, PDOs -----

    def _boot(self) -> None:
        self._nmt = cop.HB_BOOTUP
        self._send(cop.COB_HEARTBEAT + self.node_id, bytes([cop.HB_BOOTUP]))
        self._nmt = cop.HB_PRE_OPERATIONAL  # CiA 301: INITIALISING ends in PRE-OPERATIONAL by itself
        self._hb_set(self._od.stored(cop.OBJ_HEARTBEAT_TIME, 0))

    def _on_nmt(self, data: bytes) -> None:
        if len(data) != 2 or data[1] not in (0, self.node_id):
            return
        command = data[0]
        was = self._nmt
        if command == cop.NMT_START:
            self._nmt = cop.HB_OPERATIONAL
        elif command == cop.NMT_STOP:
            self._nmt = cop.HB_STOPPED
        elif command == cop.NMT_PRE_OPERATIONAL:
            self._nmt = cop.HB_PRE_OPERATIONAL
        elif command in (cop.NMT_RESET_NODE, cop.NMT_RESET_COMMUNICATION):
            self._od.reset(node=command == cop.NMT_RESET_NODE)
            self.master_watchdog.reset()
            if command == cop.NMT_RESET_NODE:
                self.device.reset()
                self._set_mode(0)
            self._rpdo_rx.clear()
            self._boot()
        if self._nmt != cop.HB_OPERATIONAL:
            self._events.reset()  # the first event TPDO after the next start goes at once (event_pdos)
        if was == cop.HB_OPERATIONAL and self._nmt != cop.HB_OPERATIONAL and self.device.power_on:
            self._fault(FAULT_COMMUNICATION)

    def _heartbeats(self) -> None:
        if self._hb_next_s is None or self._t_s < self._hb_next_s - 1e-12:
            return
        self._hb_next_s += self._hb_period_s
        if not self._hb_stopped:
            self._send(cop.COB_HEARTBEAT + self.node_id, bytes([self._nmt]))

    def _hb_set(self, period_ms: int) -> None:
        self._hb_period_s = period_ms / 1000.0
        self._hb_next_s = self._t_s + self._hb_period_s if period_ms > 0 else None

    # ----- the drive -----

    def _after_device(self) -> None:
        state, code = self.device.state, self.device.error_code
        if (state, code) == self._reported:
            return
        was_state, was_code = self._reported
        self._reported = (state, code)
        if state is p402.State.FAULT_REACTION_ACTIVE and was_state is not p402.State.FAULT_REACTION_ACTIVE:
            self._emcy(code, error_register(code))
        elif was_state is p402.State.FAULT and state is not p402.State.FAULT and was_code:
            self._emcy(0x0000, 0x00)  # error reset

    def _fault(self, code: int) -> None:
        self.device.fault(code)
        self._after_device()

    def _check_following(self) -> None:
        if not (self.device.follows and self._mode == _MODE_NUMBERS["csp"]):
            return
        window = self._od.stored(p402.OBJ_FOLLOWING_ERROR_WINDOW, 0)
        if window != 0xFFFFFFFF and abs(self._target_counts - self._control.actual_counts()) > window:
            self._fault(FAULT_FOLLOWING_ERROR)

    def _plant_substep(self) -> Callable[[float, float], None]:
        # between two services nothing the drive control reads can change (DriveControl.hold); what
        # it holds is the state (follows, quick stop, power on), the mode, the targets and 0x6072, so
        # while those stay the same from one world step to the next the substep made is reused
        raw_limit = self._od.stored(p402.OBJ_MAX_TORQUE, 0)
        key = (self.device.state, self._mode, self._target_counts, self._target_permille, raw_limit)
        if key != self._hold_key:
            self._hold_key = key
            self._hold = self._control.hold(self.device, csp=self._mode == _MODE_NUMBERS["csp"],
                                            cst=self._mode == _MODE_NUMBERS["cst"], target_counts=self._target_counts,
                                            target_permille=self._target_permille,
                                            limit_Nm=raw_limit * self._permille_Nm)
        return self._hold

    # ----- the object dictionary -----

    def _on_read(self, index: int, subindex: int, od: Any) -> int | None:
        forced = self._forced_aborts.get((index, subindex))
        if forced is not None and od is not None:
            raise SdoAbortedError(forced)
        if od is not None and od.subindex != subindex:  # a VAR's sub-index other than 0 (module docstring)
            raise SdoAbortedError(_ABORT_NO_SUBINDEX)
        cpr = self.encoder_counts_per_rev
        if index == p402.OBJ_STATUSWORD:
            return self.device.statusword
        if index == p402.OBJ_ERROR_CODE:
            return self.device.error_code
        if index == cop.OBJ_ERROR_REGISTER:
            return error_register(self.device.error_code) if self.device.error_code else 0
        if index == p402.OBJ_CONTROLWORD:
            return self._cw
        if index == p402.OBJ_MODES_OF_OPERATION_DISPLAY:
            return self._mode
        if index == p402.OBJ_POSITION_ACTUAL:
            return self._control.actual_counts()
        if index == p402.OBJ_VELOCITY_ACTUAL:
            return max(-(2**31), min(2**31 - 1, round(self.motor.omega_rad_per_s / (2 * math.pi) * cpr)))
        if index == cop.OBJ_TORQUE_ACTUAL:
            return max(-(2**15), min(2**15 - 1, round(self._control.torque_Nm / self.rated_torque_Nm * 1000)))
        if index == p402.OBJ_FOLLOWING_ERROR_ACTUAL:
            return self._target_counts - self._control.actual_counts()
        if index == p402.OBJ_TARGET_POSITION:
            return self._target_counts
        if index == p402.OBJ_TARGET_TORQUE:
            return self._target_permille
        return None

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        try:
            self._check_write(index, subindex, od, data)
        finally:
            # canopen stores the value after this callback returns: the next read must see it
            self._od.changed()

    def _check_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        forced = self._forced_aborts.get((index, subindex))
        if forced is not None:
            raise SdoAbortedError(forced)
        if od.subindex != subindex:
            raise SdoAbortedError(_ABORT_NO_SUBINDEX)
        value = od.decode_raw(data)
        if not isinstance(value, int):
            return  # no writable object of this drive holds anything but an integer
        if index in PDO_CONFIG:
            self._events.reset()  # a reconfigured PDO starts afresh (event_pdos)
        if index in PDO_CONFIG and self._nmt != cop.HB_PRE_OPERATIONAL:
            raise SdoAbortedError(_ABORT_STATE)
        if self._od.is_mapping(index):
            self._od.check_mapping(index, subindex, value)
        elif index == p402.OBJ_MODES_OF_OPERATION:
            if value not in self._supported:
                raise SdoAbortedError(_ABORT_RANGE)
            self._select_mode(value)
        elif index == cop.OBJ_COB_ID_SYNC:
            if value & (1 << 30) or value & 0x1FFFF800:
                raise SdoAbortedError(_ABORT_RANGE)  # no SYNC producer, 11-bit COB-IDs only
        elif index == p402.OBJ_QUICK_STOP_OPTION_CODE:
            if not 0 <= value <= 8:
                raise SdoAbortedError(_ABORT_RANGE)
            self.device.quick_stop_option = value
        elif index == cop.OBJ_HEARTBEAT_TIME:
            self._hb_set(value)
        elif index in (cop.OBJ_COMM_CYCLE_PERIOD, cop.OBJ_HEARTBEAT_CONSUMER, cop.OBJ_ABORT_CONNECTION_OPTION):
            try:
                self.master_watchdog.written(index, subindex, value)
            except ValueError:
                raise SdoAbortedError(_ABORT_RANGE) from None
        elif index == p402.OBJ_CONTROLWORD:
            self._cw = value
            self.device.step(value, self._t_s)  # by SDO the command acts at once (module docstring)
            self._after_device()
        elif index == p402.OBJ_TARGET_POSITION:
            self._target_counts = value
        elif index == p402.OBJ_TARGET_TORQUE:
            self._target_permille = value

    def _emcy(self, code: int, register: int) -> None:
        self.emcy_sent.append(code)
        self._send(cop.COB_EMCY + self.node_id, cop.EMCY_STRUCT.pack(code, register, bytes(5)))

    def _send(self, cob: int, data: bytes) -> None:
        self._bus.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))

