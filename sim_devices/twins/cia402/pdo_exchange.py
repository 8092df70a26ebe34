"""The CANopen twin's PDO exchange: RPDOs applied (on SYNC, or at once when asynchronous), the
CiA 402 machine stepped on SYNC, synchronous TPDOs on SYNC and event-driven ones when due
(``event_pdos``), and the mode of operation 0x6060 -> 0x6061.

A mixin of ``Cia402CanTwin`` (``sim_devices.twins.cia402.twin``), whose module docstring holds the
decisions; split off to keep that module within the project's size limit.
"""
from __future__ import annotations

from collections.abc import Callable
import drivers.cia402.protocol as cop
import drivers.profiles.cia402 as p402
from sim_devices.twins.cia402.event_pdos import EVENT_TYPES, EventTpdos
from sim_devices.twins.cia402.object_dictionary import BoundPdo, DriveDictionary
from sim_devices.twins.cia402.watchdogs import MasterWatchdog
from sim_devices.twins.cia402_machine import Cia402Device

EMCY_PDO_LENGTH = 0x8210
MODE_NUMBERS = {"csp": int(p402.OperationMode.CYCLIC_SYNCHRONOUS_POSITION),
                "cst": int(p402.OperationMode.CYCLIC_SYNCHRONOUS_TORQUE)}


class PdoExchange:
    """RPDOs in, TPDOs out, and what they set; ``Cia402CanTwin`` provides the attributes below."""

    device: Cia402Device
    master_watchdog: MasterWatchdog
    _od: DriveDictionary
    _t_s: float
    _sync_count: int
    _rpdo_rx: dict[int, bytes]
    _supported: set[int]
    _mode: int
    _mode_switch_s: float
    _mode_due: tuple[int, float] | None
    _events: EventTpdos
    _cw: int
    _target_counts: int
    _target_permille: int
    _event_table: tuple[BoundPdo, ...] | None = None  # the TPDO table _event_tpdos was picked from
    _event_tpdos: tuple[BoundPdo, ...] = ()

    _after_device: Callable[[], None]  # Cia402CanTwin's methods
    _check_following: Callable[[], None]
    _emcy: Callable[[int, int], None]
    _send: Callable[[int, bytes], None]
    _on_read: Callable[..., int | None]

    def _value(self, index: int, subindex: int) -> int:
        dynamic = self._on_read(index=index, subindex=subindex, od=None)
        return int(dynamic) if dynamic is not None else self._od.stored(index, subindex)

    def _on_sync(self) -> None:
        self.master_watchdog.synced(self._t_s)
        self._sync_count += 1
        for pdo in self._od.pdo_table(cop.OBJ_RPDO_COMM, cop.OBJ_RPDO_MAP):
            data = self._rpdo_rx.pop(pdo.number, None)
            if data is not None:
                self._apply_rpdo(pdo, data)
        self.device.step(self._cw, self._t_s)
        self._after_device()
        self._check_following()
        value = self._value
        for pdo in self._od.pdo_table(cop.OBJ_TPDO_COMM, cop.OBJ_TPDO_MAP):
            trans = pdo.trans
            every = trans if 1 <= trans <= 240 else 1
            if trans > 240 or self._sync_count % every:
                continue
            self._send(pdo.cob, pdo.encode([value(i, s) for i, s, _b in pdo.entries]))

    def _apply_rpdo(self, pdo: BoundPdo, data: bytes) -> bool:
        """Apply one RPDO's mapped values; False (and EMCY 0x8210) when it is shorter than its mapping."""
        if len(data) < pdo.length:
            self._emcy(EMCY_PDO_LENGTH, 0x11)
            return False
        if pdo.codec is not None:
            for (index, _s, _b), value in zip(pdo.entries, pdo.codec.unpack_from(data)):
                self._apply(index, int(value))
            return True
        offset = 0
        for index, subindex, bits in pdo.entries:
            value = self._od.var(index, subindex).decode_raw(data[offset:offset + bits // 8])
            offset += bits // 8
            self._apply(index, int(value))
        return True

    def _select_mode(self, mode: int) -> None:
        """0x6060 = ``mode`` (accepted): 0x6061 shows it after ``mode_switch_s``."""
        if self._mode_switch_s <= 0:
            self._set_mode(mode)
        elif mode != self._mode and (self._mode_due is None or self._mode_due[0] != mode):
            self._mode_due = (mode, self._t_s + self._mode_switch_s)

    def _set_mode(self, mode: int) -> None:
        self._mode, self._mode_due = mode, None
        self.device.mode_selected = mode in MODE_NUMBERS.values()  # statusword bit 12 (cia402_machine)

    def _send_event_tpdos(self) -> None:
        # every world step: the event-driven ones are picked out once per bound table (a table is
        # rebuilt, a new object, after any change of the PDO configuration)
        table = self._od.pdo_table(cop.OBJ_TPDO_COMM, cop.OBJ_TPDO_MAP)
        if table is not self._event_table:
            self._event_table = table
            self._event_tpdos = tuple(pdo for pdo in table if pdo.trans in EVENT_TYPES)
        for pdo in self._event_tpdos:
            payload = pdo.encode([self._value(i, s) for i, s, _b in pdo.entries])
            if self._events.due(pdo.number, payload, self._t_s, event_timer_ms=pdo.event_timer_ms,
                                inhibit_100us=pdo.inhibit_100us):
                self._send(pdo.cob, payload)

    def _apply(self, index: int, value: int) -> None:
        if index == p402.OBJ_CONTROLWORD:
            self._cw = value
        elif index == p402.OBJ_MODES_OF_OPERATION:
            if value in self._supported:
                self._select_mode(value)  # 0x6061 follows 0x6060 only for a mode the drive accepts
        elif index == p402.OBJ_TARGET_TORQUE:
            self._target_permille = value
        elif index == p402.OBJ_TARGET_POSITION:
            self._target_counts = value

