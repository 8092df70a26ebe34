"""The CANopen side of one ``Cia402CanDriver``: the bus drained into canopen, the RPDOs and the SYNC
that follows them, the PDO mapping written at bring-up, the counters the TPDO and heartbeat
callbacks keep, the EMCY and heartbeat consumer, and SDO transfers with their errors named.

``NodeLink`` is the driver's base class beside ``drivers.base.Device``: the CiA 402 drive
(``drivers.cia402.device``) sits on it. The decisions (no Notifier thread, the SYNC once per tick,
heartbeat loss after 3 x the producer time, EMCY codes) are in that module's docstring.
"""
from __future__ import annotations

import logging
import math
import struct
from collections.abc import Callable
from typing import Any

import can
import canopen
from canopen.emcy import EmcyError
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from drivers.base import WaitCycle
import drivers.cia402.protocol as cop
import drivers.profiles.cia402 as p402
from drivers.cia402.bound_pdos import PdoBinding
from drivers.cia402.sdo import PumpedNode
from drivers.errors import DeviceError, DeviceStateError, DeviceTimeoutError, ProtocolError
from drivers.transport import SharedCanBus

log = logging.getLogger(__name__)

PDO_TIMEOUT_CYCLES = 10  # cycles to wait for the TPDO answering a SYNC during a walk
MAX_DRAIN = 256  # frames handled per drain: a flooding bus cannot hold the tick
HEARTBEAT_LOSS_FACTOR = 3
EMCY_LOG_INTERVAL_S = 1.0  # a repeated EMCY code is logged at most this often (runtime time)


class EmcyLog:
    """Rate-limited EMCY log lines: a new code at once, a repeated one at most every ``EMCY_LOG_INTERVAL_S``."""

    def __init__(self) -> None:
        """Nothing logged yet."""
        self._code: int | None = None
        self._at_s = -math.inf
        self._repeats = 0
        #: log lines written (for tests)
        self.lines = 0

    def log(self, name: str, node_id: int, code: int, now_s: float) -> None:
        """Log the EMCY ``code`` received by ``name`` at ``now_s`` unless it repeats within the interval."""
        if code == self._code and now_s - self._at_s < EMCY_LOG_INTERVAL_S:
            self._repeats += 1
            return
        again = f" (and {self._repeats} more of 0x{self._code:04X} since the last line)" if self._repeats else ""
        log.warning("%s: node %d: EMCY 0x%04X (%s)%s", name, node_id, code, cop.emcy_text(code), again)
        self._code, self._at_s, self._repeats = code, now_s, 0
        self.lines += 1


class NodeLink:
    """One drive node on a CANopen bus, as its driver reaches it.

    The subclass sets the attributes below in its ``__init__``.
    """

    name: str
    settings: Any  # ``Cia402CanDriver.Settings``
    node_id: int
    mode: p402.OperationMode
    sdo_timeout_cycles: int
    mode_switch_cycles: int
    _interpolation: tuple[int, int]
    _bus: can.BusABC
    _shared: SharedCanBus | None
    _network: canopen.Network
    _node: PumpedNode
    _wait_cycle: WaitCycle | None
    _last_cw: int
    _target_counts: int
    _target_permille: int
    _tpdo1_seen: int
    _started_tpdo: int
    _tpdo2_seen: int
    _hb_seen: int
    _hb_used: int
    _hb_state: int | None
    _hb_at_s: float | None
    _emcy: list[EmcyError]
    _emcy_active: EmcyError | None
    _emcy_log: EmcyLog
    _master_hb_every: int
    _master_hb_cycles: int
    _keepalive_cycles: int
    #: the per-tick PDO variables, bound by ``_map_pdos`` (None: not yet)
    _rpdo_vars: PdoBinding | None = None
    _tpdo_vars: PdoBinding | None = None

    # ----- bring-up -----

    def _map_pdos(self) -> None:
        """Write the PDO mapping of ``protocol.RPDO_LAYOUT`` / ``TPDO_LAYOUT`` (canopen's ``PdoMap.save``)."""
        node = self._node
        for maps, layout, cob_base in ((node.rpdo, cop.RPDO_LAYOUT, cop.COB_RPDO), (node.tpdo, cop.TPDO_LAYOUT, cop.COB_TPDO)):
            for number, entries in layout:
                pdo = maps[number]
                pdo.clear()
                for index, subindex, bits in entries:
                    pdo.add_variable(index, subindex, bits)
                pdo.cob_id = cob_base[number - 1] + self.node_id
                pdo.trans_type = cop.PDO_SYNC_EVERY
                pdo.enabled = True
                self._sdo(f"save of {pdo.name}", pdo.save)
        node.tpdo[1].add_callback(self._on_tpdo1)
        node.tpdo[2].add_callback(self._on_tpdo2)
        self._bind_pdos()

    def _bind_pdos(self) -> None:
        """Bind the per-tick PDO variables afresh (``drivers.cia402.bound_pdos``): the mapping changed."""
        numbers = tuple(n for n, _entries in cop.RPDO_LAYOUT)
        self._rpdo_vars = PdoBinding(self._node.rpdo, numbers)
        self._tpdo_vars = PdoBinding(self._node.tpdo, tuple(n for n, _entries in cop.TPDO_LAYOUT))

    def _read_identity(self) -> dict[str, str]:
        """0x1018 sub 1-4 as hex texts (``identity``); sub 2-4 left out where the drive has none."""
        out = {}
        for sub, key in enumerate(cop.IDENTITY_NAMES, start=1):
            try:
                out[key] = f"0x{self._sdo_read(cop.OBJ_IDENTITY, sub):08X}"
            except DeviceError as err:
                code = getattr(err.__cause__, "code", None)
                if sub == 1 or code not in (0x06090011, 0x06020000):
                    raise  # the vendor id is mandatory (CiA 301)
        return out

    def _disable_unused_pdos(self) -> None:
        """PDOs 3 and 4 of both directions not valid (COB-ID bit 31; ``drivers.cia402.device`` docstring)."""
        used = {n for n, _e in cop.RPDO_LAYOUT} | {n for n, _e in cop.TPDO_LAYOUT}
        for comm, cob_base in ((cop.OBJ_RPDO_COMM, cop.COB_RPDO), (cop.OBJ_TPDO_COMM, cop.COB_TPDO)):
            for n in range(1, cop.PDO_COUNT + 1):
                if n not in used:
                    self._sdo_write(comm + n - 1, cop.PDO_NOT_VALID | (cob_base[n - 1] + self.node_id), subindex=1)

    def _write_interpolation_period(self) -> None:
        """0x60C2:01/02 = the SYNC period (``drivers.cia402.device`` docstring); a drive without 0x60C2 is logged."""
        value, index = self._interpolation
        try:
            self._sdo_write(cop.OBJ_INTERPOLATION_PERIOD, value, subindex=1)
        except DeviceError as err:
            if getattr(err.__cause__, "code", None) != 0x06020000:
                raise
            log.info("%s: node %d has no 0x60C2 interpolation time period: its interpolation follows 0x1006",
                     self.name, self.node_id)
            return
        self._sdo_write(cop.OBJ_INTERPOLATION_PERIOD, index, subindex=2)

    def _await_mode(self) -> None:
        """Poll 0x6061 once per wait cycle until it shows ``mode``, at most ``mode_switch_cycles`` cycles.

        Raises:
            DeviceStateError: 0x6061 still shows another mode after the bound.
        """
        display = self._sdo_read(p402.OBJ_MODES_OF_OPERATION_DISPLAY)
        for _ in range(self.mode_switch_cycles):
            if display == self.mode:
                return
            self._keep_alive()
            self._cycle()
            display = self._sdo_read(p402.OBJ_MODES_OF_OPERATION_DISPLAY)
        if display != self.mode:
            raise DeviceStateError(f"node {self.node_id}: modes of operation display 0x6061 = {display} after "
                                   f"{self.mode_switch_cycles} cycles, expected {int(self.mode)} "
                                   f"({self.settings.mode.upper()}, written to 0x6060)", device=self.name)

    def _write_watchdogs(self) -> None:
        """0x1006, 0x1016:01 and 0x6007 from the rig's values (``drivers.cia402.device`` docstring)."""
        s = self.settings
        self._sdo_write(cop.OBJ_COMM_CYCLE_PERIOD, round(s.sync_period_s * 1e6))
        consumer_ms = min(0xFFFF, HEARTBEAT_LOSS_FACTOR * s.heartbeat_ms)
        self._sdo_write(cop.OBJ_HEARTBEAT_CONSUMER, cop.heartbeat_consumer_entry(s.master_node_id, consumer_ms),
                        subindex=1)
        self._sdo_write(cop.OBJ_ABORT_CONNECTION_OPTION, s.abort_connection_option)

    def _nmt(self, command: int) -> None:
        """Send the NMT ``command`` to this node (a frame on COB 0; ``drivers.cia402.device`` docstring)."""
        self._network.send_message(cop.COB_NMT, bytes([command, self.node_id]))

    def _start_master_heartbeat(self) -> None:
        self._master_hb_cycles = 0
        self._send_master_heartbeat()

    def _send_master_heartbeat(self) -> None:
        msg = can.Message(arbitration_id=cop.COB_HEARTBEAT + self.settings.master_node_id,
                          data=bytes([cop.HB_OPERATIONAL]), is_extended_id=False)
        self._bus.send(msg)

    def _exchange(self, controlword: int) -> int:
        """One walk cycle: RPDOs with ``controlword`` and held targets, SYNC, the TPDO1 answering it."""
        seen = self._tpdo1_seen
        self._put(controlword)
        for _ in range(PDO_TIMEOUT_CYCLES):
            self._cycle()
            self._drain()
            if self._tpdo1_seen != seen:
                if self._tpdo2_seen and self.mode == p402.CSP:
                    self._target_counts = int(self._node.tpdo[2]["Position actual value"].raw)  # hold
                return int(self._node.tpdo[1]["Statusword"].raw)
        raise DeviceTimeoutError(f"node {self.node_id}: no TPDO1 (statusword) within {PDO_TIMEOUT_CYCLES} cycles "
                                 f"after SYNC", device=self.name)

    def _fault_code(self) -> int | None:
        if self._emcy_active is not None:
            return int(self._emcy_active.code)
        try:
            return self._sdo_read(p402.OBJ_ERROR_CODE)
        except DeviceError as err:
            log.warning("%s", err)
            return None

    def _check_emcy_and_heartbeat(self, now_s: float) -> str | None:
        for emcy in self._emcy:
            if emcy.code & 0xFF00 == 0:
                self._emcy_active = None  # error reset
            else:
                self._emcy_active = emcy
                self._emcy_log.log(self.name, self.node_id, emcy.code, now_s)
        self._emcy.clear()
        if self._hb_seen != self._hb_used or self._hb_at_s is None:
            self._hb_used, self._hb_at_s = self._hb_seen, now_s
        limit_s = HEARTBEAT_LOSS_FACTOR * self.settings.heartbeat_ms / 1000.0
        if now_s - self._hb_at_s > limit_s:
            raise DeviceTimeoutError(f"node {self.node_id}: heartbeat lost: none for {now_s - self._hb_at_s:.3f} s "
                                     f"(> 3 x the producer time {self.settings.heartbeat_ms} ms of 0x1017)", device=self.name)
        if self._hb_state is not None and self._hb_state != cop.HB_OPERATIONAL:
            name = cop.NMT_STATE_NAMES.get(self._hb_state, f"0x{self._hb_state:02X}")
            raise DeviceStateError(f"node {self.node_id}: heartbeat reports NMT state {name}, expected OPERATIONAL "
                                   f"(PDOs stop outside it)", device=self.name)
        if self._emcy_active is not None:
            e = self._emcy_active
            return (f"node {self.node_id}: EMCY 0x{e.code:04X} ({cop.emcy_text(e.code)}), error register "
                    f"0x{e.register:02X}")
        return None

    # ----- bus -----

    def _drain(self) -> int:
        """Hand every frame the bus holds to canopen (non-blocking). Returns the count."""
        n = 0
        notify = self._network.notify
        while n < MAX_DRAIN:
            msg = self._bus.recv(timeout=0)
            if msg is None:
                break
            n += 1
            if msg.is_error_frame or msg.is_remote_frame:
                continue
            try:
                notify(msg.arbitration_id, msg.data, msg.timestamp)
            except (struct.error, ValueError, KeyError) as err:
                raise ProtocolError(f"node {self.node_id}: frame 0x{msg.arbitration_id:03X} "
                                    f"[{bytes(msg.data).hex(' ')}]: {type(err).__name__}: {err}", device=self.name) from err
        return n

    def _cycle(self) -> None:
        if self._wait_cycle is None:
            raise DeviceStateError("a blocking exchange outside activate()/deactivate()", device=self.name)
        self._wait_cycle()

    def _rpdo(self, name: str, value: int) -> None:
        if self._rpdo_vars is None:
            self._bind_pdos()
        self._rpdo_vars[name].set(value)

    def _put(self, controlword: int) -> None:
        self._rpdo("Controlword", controlword)
        self._rpdo("Target torque", self._target_permille if self.mode != p402.CSP else 0)
        self._rpdo("Target position", self._target_counts)
        self._node.rpdo[1].transmit()
        self._node.rpdo[2].transmit()
        self._sync_ready()
        self._last_cw = controlword

    def _sync_ready(self, *, idle: bool = False) -> None:
        """This drive's RPDOs are out: its own SYNC on a plain bus, the shared bus's SYNC cycle otherwise.

        Also the master's heartbeat, every ``_master_hb_every`` cycles once it is started.
        """
        if self._master_hb_cycles >= 0:
            self._master_hb_cycles += 1
            if self._master_hb_cycles >= self._master_hb_every:
                self._master_hb_cycles = 0
                self._send_master_heartbeat()
        if self._shared is None:
            self._network.sync.transmit()
        else:
            self._shared.sync_ready(idle=idle)

    def _keep_alive(self) -> None:
        # the drives already in the cycle also consume this master's heartbeat (0x1016): a bring-up
        # that blocks the loop longer than their consumer time (identity, PDO and 0x60C2 writes,
        # the mode poll) must keep it going for them, one per ``_master_hb_every`` cycles, as it
        # keeps their SYNC going
        if self._shared is not None and self._shared.keep_alive():
            self._keepalive_cycles += 1
            if self._keepalive_cycles >= self._master_hb_every:
                self._keepalive_cycles = 0
                self._send_master_heartbeat()

    def _on_tpdo1(self, _pdo: Any) -> None:
        if self._tpdo1_seen == self._started_tpdo:
            self._hb_state = None  # the first TPDO after the start (see Cia402CanDriver._activate)
        self._tpdo1_seen += 1

    def _on_tpdo2(self, _pdo: Any) -> None:
        self._tpdo2_seen += 1

    def _on_heartbeat(self, state: int) -> None:
        self._hb_seen += 1
        self._hb_state = state

    def _sdo(self, what: str, fn: Callable[[], Any]) -> Any:
        try:
            return fn()
        except SdoAbortedError as err:
            index, subindex = self._node.sdo.last_object
            if f"0x{index:04X}:{subindex:02X}" not in what:
                what = f"{what}, at 0x{index:04X}:{subindex:02X}"
            raise DeviceError(f"node {self.node_id}: SDO {what} aborted with 0x{err.code:08X} "
                              f"({cop.sdo_abort_text(err.code)})", device=self.name) from err
        except SdoCommunicationError as err:
            raise DeviceTimeoutError(f"node {self.node_id}: SDO {what}: no response within {self.sdo_timeout_cycles} "
                                     f"cycles ({err})", device=self.name) from err

    def _sdo_read(self, index: int, subindex: int = 0) -> int:
        var = self._node.sdo[index] if subindex == 0 else self._node.sdo[index][subindex]
        return int(self._sdo(f"read 0x{index:04X}:{subindex:02X} ({var.od.name})", lambda: var.raw))

    def _sdo_write(self, index: int, value: int, subindex: int = 0) -> None:
        var = self._node.sdo[index] if subindex == 0 else self._node.sdo[index][subindex]

        def put() -> None:
            var.raw = value

        self._sdo(f"write 0x{index:04X}:{subindex:02X} ({var.od.name}) = {value}", put)
