"""DC motor drive on CANopen (CiA 301 + CiA 402), in CST (torque) or CSP (position) mode.

The driver runs on the ``canopen`` library over a python-can bus injected as a transport:
``can://socketcan/can0?node=2`` on a lab PC, ``can://slcan/dev/ttyACM0?bitrate=1000000&node=2``
through an SLCAN adapter, ``can://virtual/bench0?node=2`` against the twin in the same process.

Bring-up (``activate``), all before the loop: NMT enter PRE-OPERATIONAL, SDO checks of 0x1000
(profile 402) and 0x6502 (the mode supported), SDO configuration (heartbeat producer time
0x1017, the PDO mapping of ``protocol.RPDO_LAYOUT`` / ``TPDO_LAYOUT`` through canopen's
``PdoMap.save``, mode 0x6060 checked in 0x6061, following error window 0x6065, max torque
0x6072), NMT start, then the CiA 402 walk to OPERATION ENABLED (``drivers.profiles.cia402_walk``) over
SYNC-driven PDO cycles. Per tick: ``read`` drains the bus without blocking and decodes the TPDOs,
EMCYs and heartbeats it finds; ``write`` puts the command into the RPDOs, sends them and marks the
drive ready for the SYNC.

The bus: ``from_url`` takes a view of the shared bus of its (interface, channel) from
``drivers.transport.can_bus``, so several drives on one CAN bus or one SLCAN adapter share one
python-can bus and one SYNC producer (``SharedCanBus.sync_ready``: the SYNC follows the last drive's
RPDOs). A plain ``can.BusABC`` given to the constructor is this driver's alone, and it sends its own
SYNC as before.

Decisions taken here:

* **No Notifier thread, ever.** ``canopen.Network.connect()`` starts a ``can.Notifier`` thread,
  and canopen's SDO client blocks on a queue that thread fills. In real time the control loop
  must stay the only busy Python thread, and in lockstep the twin must be serviced by the same
  thread that waits for its answer. So the network is built around the injected bus without
  ``connect()``, and every frame reaches canopen through ``Network.notify`` from this thread:
  ``_drain`` (``drivers.cia402.node_link``) reads ``bus.recv(timeout=0)`` until the bus is empty.
  The SDO client is canopen's own (expedited and segmented transfers, abort decoding), with one
  method replaced: ``read_response`` drains the bus and calls ``wait_cycle`` between looks instead
  of blocking (``drivers.cia402.sdo.PumpedSdoClient``). Configuration thus works alike in lockstep (``wait_cycle`` advances the
  simulated world, which answers) and in real time (``wait_cycle`` sleeps a period). Stopping a
  notifier after configuration was the alternative; it would leave a thread during configuration,
  which the lockstep twin cannot be serviced from deterministically.
* SDO and cycle bounds are counted in ``wait_cycle`` calls (``SDO_TIMEOUT_S`` and
  ``STEP_TIMEOUT_S`` divided by ``sync_period_s``), so lockstep runs do not depend on the
  machine's speed.
* The master sends one SYNC per tick, after the RPDOs (``write``). A tick without a ``write``
  (the runtime stops commanding a drive that left OPERATION ENABLED) sends the SYNC from
  ``read`` instead, so a drive no longer commanded still reports its state. On a shared bus both
  are ``sync_ready`` calls (the read's with ``idle=True``) and the bus sends the SYNC once per
  cycle; the driver joins the bus's cycle when it reaches OPERATION ENABLED and leaves it when
  ``deactivate`` starts, so its bring-up and shut-down walks (which block the loop) get their SYNC
  at once. While such a walk waits for an SDO answer, each wait cycle sends one SYNC for the
  drives already in the cycle (``SharedCanBus.keep_alive``), so their SYNC watchdogs do not trip
  while another drive on the bus is configured; a plain bus has no others and sends none.
* Both targets are mapped in every mode (RPDO1 controlword, mode, target torque; RPDO2 target
  position); the unused one holds a safe value: target torque 0 in CSP, and in CST the target
  position follows position actual (a drive that falls back to a position mode holds where it is).
* Velocity units: 0x606C in position units (counts) per second, the usual default of drives set
  up with counts; torque objects in per mille of ``rated_torque_Nm`` (CiA 402).
* Heartbeat consumer: no heartbeat for 3 x the producer time (``heartbeat_ms``) is a
  ``DeviceTimeoutError`` naming the node. Time is the runtime's ``now_s`` (``read``'s argument),
  not frame timestamps: the virtual bus stamps frames with the wall clock, lockstep time is virtual.
  A heartbeat reporting another NMT state than OPERATIONAL is a ``DeviceStateError``.
* EMCY: an error EMCY is a ``Reading.problem`` naming the code (the supervisor faults on it);
  the statusword reaching FAULT then raises ``DriveFaultError`` with the EMCY's code, so no SDO
  read of 0x603F is needed inside the tick. An error-reset EMCY (0x0000) clears it.
* ``reset_faults`` is a constructor argument (the runtime's ``--reset-faults``), since
  ``Device.activate`` takes only ``wait_cycle``; each reset is kept in ``fault_resets``.
* Drive-side watchdogs (issue 17, item 13), written in PRE-OPERATIONAL before the PDO mapping:
  0x1006 communication cycle period = ``sync_period_s`` (the drive's SYNC monitoring runs against it;
  CiA 301 defines no SYNC-timeout object, so the timeout itself is the drive's own rule), 0x1016:01
  heartbeat consumer of this master (node ``master_node_id``, default 127) with 3 x ``heartbeat_ms``,
  the same rule the driver applies to the drive's heartbeat, and 0x6007 abort connection option =
  ``abort_connection_option`` (default 3, quick stop: the stop a drive can make alone when its
  master is gone, as the SLCAN link dying mid-run). The master's heartbeat (COB 0x700 + id, state
  OPERATIONAL) goes out every ``heartbeat_ms / 2`` counted in cycles (the SYNCs this driver readies),
  from NMT start on, so lockstep runs stay deterministic and a stalled loop stops it: the consumer
  time spans 6 of them, so a loop that skips missed deadlines keeps the drive enabled down to a
  sixth of its rate. While a bring-up blocks the loop, the same heartbeat goes with the SYNCs it keeps
  for the drives already enabled (``NodeLink._keep_alive``): they consume the one master's heartbeat.
* EMCY log lines are rate-limited (``node_link.EmcyLog``): a new code is logged at once, a repeated
  one at most once per ``EMCY_LOG_INTERVAL_S`` of the runtime's time with the count since.
* NMT commands are sent as frames (``NodeLink._nmt``), not through canopen's ``NmtMaster.send_command``,
  whose log line looks the last heartbeat's state up by name: one heartbeat with an unknown state
  byte (line noise) made every later command raise ``KeyError`` before sending, the NMT stop of the
  safe stop included (found by ``tests/fuzz_parsers.py``).
* Bring-up for real drives (issue 21): the identity 0x1018 sub 1-4 is read after 0x1000 and kept in
  ``identity`` (sub 1 is mandatory in CiA 301; a drive that aborts sub 2-4 with 0x06090011 or
  0x06020000 gets those left out); PDOs 3 and 4 of both directions are written not valid
  (COB-ID bit 31), since drives often ship them valid and an unconfigured TPDO would flood the bus
  and an RPDO would take foreign frames; in CSP and CST 0x60C2 interpolation time period is written
  as ``sync_period_s`` (value x 10^index, ``protocol.interpolation_period``; a drive without 0x60C2,
  abort 0x06020000, is taken as timing its interpolation from 0x1006 and logged); 0x6061 is polled,
  once per wait cycle, until it shows the mode written to 0x6060, bounded by ``MODE_SWITCH_TIMEOUT_S``
  (canopen's ``BaseNode402.TIMEOUT_SWITCH_OP_MODE``), since drives take a few ms to switch.
* The node id comes from the URL's ``node=`` when given (it is part of the address, as ``slave=``
  is for EtherCAT); ``Settings.node_id`` is used otherwise.
"""
from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import can
import canopen
from canopen import objectdictionary as od
from canopen.emcy import EmcyError
from canopen.objectdictionary import ObjectDictionaryError

from drivers.base import Device, Reading, WaitCycle, setting
import drivers.cia402.protocol as cop
import drivers.profiles.cia402 as p402
from drivers.profiles.cia402_walk import walk_to
from drivers.cia402.node_link import EmcyLog, NodeLink
from drivers.cia402.sdo import PumpedNode
from drivers.errors import DeviceError, DeviceStateError, DriveFaultError, ProtocolError, TransportError
from drivers.transport import CanAddress, SharedCanBus, can_bus, parse_can_url

log = logging.getLogger(__name__)

SDO_TIMEOUT_S = 0.3  # canopen's SdoClient.RESPONSE_TIMEOUT
STEP_TIMEOUT_S = 0.8  # one CiA 402 transition (canopen allows 0.4-0.8 s)
MODE_SWITCH_TIMEOUT_S = 0.5  # 0x6061 following 0x6060 (canopen's BaseNode402.TIMEOUT_SWITCH_OP_MODE)
_INT16 = (-(2**15), 2**15 - 1)
_INT32 = (-(2**31), 2**31 - 1)
_MODES = {"csp": p402.OperationMode.CYCLIC_SYNCHRONOUS_POSITION, "cst": p402.OperationMode.CYCLIC_SYNCHRONOUS_TORQUE}
_LEFT_ENABLED_WHY = {
    p402.State.QUICK_STOP_ACTIVE: "a quick stop (the drive's quick-stop input or a quick-stop command)",
    p402.State.SWITCH_ON_DISABLED: "the enable was dropped (STO, an enable input, or a disable from another master)",
    p402.State.READY_TO_SWITCH_ON: "the power stage was switched off (a shutdown from another master)",
    p402.State.SWITCHED_ON: "operation was disabled (a disable-operation from another master, or halt logic)",
    p402.State.NOT_READY_TO_SWITCH_ON: "the drive restarted",
}
_BAD_BITS = ((p402.SW_FOLLOWING_ERROR, "following error (statusword bit 13)"),
             (p402.SW_INTERNAL_LIMIT, "internal limit active (statusword bit 11: a limit in the drive clamps the command)"))
_BAD_MASK = p402.SW_FOLLOWING_ERROR | p402.SW_INTERNAL_LIMIT


__all__ = ["CanAddress", "Cia402CanDriver", "build_object_dictionary", "parse_url"]


def parse_url(url: str) -> CanAddress:
    """Split ``can://<interface>/<channel>?node=<id>&bitrate=<bit/s>``; opens nothing.

    The parser lives in ``drivers.transport`` (``parse_can_url``); this name stays for callers of
    the driver module.

    Args:
        url: The URL.

    Returns:
        The address.

    Raises:
        ValueError: Naming what is wrong and the expected form.
    """
    return parse_can_url(url)


def build_object_dictionary(node_id: int) -> od.ObjectDictionary:
    """The master's view of a CiA 402 drive: the dictionary of ``drivers.cia402.protocol.drive_objects``
    (the one the twin serves), holding every object this driver reads, writes or maps."""
    return cop.canopen_od(cop.drive_objects(node_id))


class Cia402CanDriver(Device, NodeLink):
    """One CiA 402 drive on a CANopen bus, commanded in CST (torque) or CSP (position)."""

    kind: ClassVar[str] = "cia402"
    title: ClassVar[str] = "CiA 402 drive on CANopen"
    url_schemes: ClassVar[tuple[str, ...]] = ("can",)
    url_forms: ClassVar[tuple[str, ...]] = ("can://socketcan/<if>?node=<n>", "can://slcan/<port>?node=<n>")
    # position (m) and velocity (m/s) of the axis; torque actual is a motor torque, not one of the
    # wrench components torque.x..z a rig binds to a sensor, so it is kept in ``torque_actual_Nm``
    state_interfaces: ClassVar[tuple[str, ...]] = ("position", "velocity")
    command_interfaces: ClassVar[tuple[str, ...]] = ("position", "torque")

    @dataclass(frozen=True)
    class Settings:
        """Config keys of a CiA 402 CAN drive (``[devices.<name>]``)."""

        mode: str = setting("csp", choices=("csp", "cst"), doc="cst: torque commands; csp: position commands")
        node_id: int = setting(2, lo=1, hi=127, doc="CANopen node id (the URL's node= wins)")
        counts_per_m: float = setting(1.0e6, unit="counts/m", lo=1e-9, hi=1e12, doc="position actual counts per metre of axis")
        rated_torque_Nm: float = setting(1.0, unit="N·m", lo=1e-6, hi=1e4, doc="the motor's rated torque (1000 per mille)")
        max_torque_Nm: float = setting(1.0, unit="N·m", lo=1e-6, hi=1e4, doc="written to 0x6072; commands clamped to it")
        heartbeat_ms: int = setting(100, unit="ms", lo=1, hi=10_000, doc="producer heartbeat time 0x1017; lost after 3x")
        sync_period_s: float = setting(0.001, unit="s", lo=1e-4, hi=1.0, doc="the loop period (one SYNC per tick)")
        following_error_window_m: float = setting(0.005, unit="m", lo=1e-9, hi=10.0, doc="0x6065 (CSP)")
        abort_connection_option: int = setting(3, lo=1, hi=3, doc="0x6007, what the drive does when the master's "
                                               "heartbeat or SYNC stops: 1 fault, 2 disable voltage, 3 quick stop")
        master_node_id: int = setting(127, lo=1, hi=127, doc="node id of this master's own heartbeat, which the "
                                      "drive consumes (0x1016)")

        def __post_init__(self) -> None:
            if self.max_torque_Nm > 32.767 * self.rated_torque_Nm:
                raise ValueError(f"max_torque_Nm = {self.max_torque_Nm!r}: more than 32767 per mille of "
                                 f"rated_torque_Nm = {self.rated_torque_Nm!r}")

    def __init__(self, name: str, settings: Any = None, *, bus: can.BusABC, node_id: int | None = None,
                 reset_faults: bool = False) -> None:
        """Wrap an opened python-can bus.

        Args:
            name: The device's name in the rig.
            settings: ``Cia402CanDriver.Settings`` (defaults when None).
            bus: The opened bus (owned from now on: ``close`` shuts it down). A ``SharedCanBus``
                view (``drivers.transport.can_bus``) shares the bus and its SYNC with the other drives
                on it; any other bus is this driver's alone and it sends its own SYNC.
            node_id: The node id (``settings.node_id`` when None).
            reset_faults: Reset a drive found in FAULT at bring-up (each reset in ``fault_resets``).

        Raises:
            ValueError: A setting or the node id out of range.
        """
        super().__init__(name, settings)
        s = self.settings
        self.node_id = s.node_id if node_id is None else node_id
        if not (isinstance(self.node_id, int) and 1 <= self.node_id <= 127):
            raise ValueError(f"{name}: node id {self.node_id!r}: expected 1..127")
        if s.master_node_id == self.node_id:
            raise ValueError(f"{name}: master_node_id = {s.master_node_id}: the drive's own node id; expected "
                             f"another node id 1..127 for the master's heartbeat")
        self.mode = _MODES[s.mode]
        self.reset_faults = reset_faults
        self.fault_resets: list[str] = []
        self.sdo_timeout_cycles = max(1, math.ceil(SDO_TIMEOUT_S / s.sync_period_s))
        self.step_timeout_cycles = max(10, math.ceil(STEP_TIMEOUT_S / s.sync_period_s))
        self.mode_switch_cycles = max(10, math.ceil(MODE_SWITCH_TIMEOUT_S / s.sync_period_s))
        self._interpolation = cop.interpolation_period(s.sync_period_s)  # refused here, not at bring-up
        self._identity: dict[str, str] = {}
        self._max_torque_permille = round(s.max_torque_Nm / s.rated_torque_Nm * 1000)
        self._bus = bus
        self._shared: SharedCanBus | None = bus if isinstance(bus, SharedCanBus) else None
        self._network = canopen.Network(bus)  # no connect(): no Notifier thread (module docstring)
        self._node = PumpedNode(self.node_id, build_object_dictionary(self.node_id), self)
        self._network.add_node(self._node)
        self._wait_cycle: WaitCycle | None = None
        self._run_cw = p402.CW_ENABLE_OPERATION
        self._last_cw = p402.CW_DISABLE_VOLTAGE
        self._target_counts = 0
        self._target_permille = 0
        self._tpdo1_seen = 0
        self._started_tpdo = -1  # _tpdo1_seen at NMT start (-1: not started)
        self._tpdo1_used = 0
        self._tpdo2_seen = 0
        self._hb_seen = 0
        self._hb_used = 0
        self._hb_state: int | None = None
        self._hb_at_s: float | None = None
        self._emcy: list[EmcyError] = []
        self._emcy_active: EmcyError | None = None
        self._wrote = True
        self._enabled = False
        #: the last torque actual 0x6077, N·m (NaN before the first TPDO)
        self.torque_actual_Nm = math.nan
        # the master's heartbeat every heartbeat_ms / 2, counted in cycles (module docstring)
        self._master_hb_every = max(1, math.floor(s.heartbeat_ms / 2000.0 / s.sync_period_s))
        self._master_hb_cycles = -1  # -1: not producing (before NMT start)
        self._keepalive_cycles = 0  # wait cycles of this bring-up that kept the others' SYNC (node_link)
        self._emcy_log = EmcyLog()
        self._node.emcy.add_callback(self._emcy.append)
        self._node.nmt.add_heartbeat_callback(self._on_heartbeat)

    @classmethod
    def active_command_interfaces(cls, settings: Any) -> tuple[str, ...]:
        """A CST drive takes torque, a CSP drive position (``write`` refuses the other)."""
        return ("torque",) if settings.mode == "cst" else ("position",)

    @classmethod
    def from_url(cls, name: str, url: str, settings: Any = None, *, reset_faults: bool = False) -> Cia402CanDriver:
        """Take a view of the shared bus a ``can://`` URL names (``drivers.transport.can_bus``).

        Drives with the same interface and channel (``?node=2`` and ``?node=3``) share one python-can
        bus and one SYNC producer.

        Args:
            name: The device's name in the rig.
            url: ``can://socketcan/can0?node=2``, ``can://slcan/dev/ttyACM0?bitrate=1000000&node=2``,
                ``can://virtual/bench0?node=2``.
            settings: ``Cia402CanDriver.Settings``.
            reset_faults: See ``__init__``.

        Returns:
            The driver (not yet activated).

        Raises:
            ValueError: A malformed URL, or a bitrate other than the shared bus's.
            TransportError: The interface cannot be opened.
        """
        address = parse_url(url)
        try:
            bus = can_bus(address, user=name)
        except TransportError as err:
            raise TransportError(f"{url}: {err}", device=name) from err
        try:
            return cls(name, settings, bus=bus, node_id=address.node_id, reset_faults=reset_faults)
        except Exception:
            bus.shutdown()
            raise

    @property
    def identity(self) -> dict[str, str]:
        """What ``hil probe`` prints: the kind, and once activated the node and 0x1018's identity (hex)."""
        return {"kind": self.kind, **self._identity}

    # ----- bring-up -----

    def _activate(self, wait_cycle: WaitCycle) -> None:
        self._wait_cycle = wait_cycle
        s = self.settings
        node = self._node
        self._drain()
        self._nmt(cop.NMT_PRE_OPERATIONAL)
        device_type = self._sdo_read(cop.OBJ_DEVICE_TYPE)
        if device_type & cop.DEVICE_TYPE_PROFILE_MASK != cop.PROFILE_402:
            raise DeviceStateError(f"node {self.node_id}: device type 0x1000 = 0x{device_type:08X}: not a CiA 402 "
                                   f"drive (expected profile {cop.PROFILE_402} in the low 16 bits)", device=self.name)
        self._identity = {"node_id": str(self.node_id), **self._read_identity()}
        supported = self._sdo_read(p402.OBJ_SUPPORTED_MODES)
        bit = cop.SUPPORTED_MODE_BITS[int(self.mode)]
        if not supported & bit:
            raise DeviceStateError(f"node {self.node_id}: supported drive modes 0x6502 = 0x{supported:08X} lacks "
                                   f"{s.mode.upper()} (bit 0x{bit:04X})", device=self.name)
        self._sdo_write(cop.OBJ_HEARTBEAT_TIME, s.heartbeat_ms)
        self._write_watchdogs()
        self._map_pdos()
        self._disable_unused_pdos()
        self._sdo_write(p402.OBJ_MAX_TORQUE, self._max_torque_permille)
        if self.mode == p402.CSP:
            self._sdo_write(p402.OBJ_FOLLOWING_ERROR_WINDOW, round(s.following_error_window_m * s.counts_per_m))
        self._write_interpolation_period()
        self._sdo_write(p402.OBJ_MODES_OF_OPERATION, int(self.mode))
        self._await_mode()
        statusword = self._sdo_read(p402.OBJ_STATUSWORD)
        self._target_counts = self._sdo_read(p402.OBJ_POSITION_ACTUAL)  # enabling never moves the axis
        self._target_permille = 0
        self._rpdo("Controlword", p402.CW_DISABLE_VOLTAGE)  # ``last_controlword`` of the walk below
        self._rpdo("Modes of operation", int(self.mode))
        self._nmt(cop.NMT_START)
        self._start_master_heartbeat()  # the drive's consumer (0x1016) monitors from the first one on
        self._drain()
        # heartbeats from before the start said PRE-OPERATIONAL: history now. Some may still be in
        # flight (an adapter's latency, a late twin), so the state is forgotten again at the first
        # TPDO: a node sends PDOs only in OPERATIONAL, and CAN keeps frames in order, so every
        # heartbeat before that TPDO predates the start
        self._hb_state = None
        self._started_tpdo = self._tpdo1_seen
        result = walk_to(p402.State.OPERATION_ENABLED, self._exchange, max_cycles=self.step_timeout_cycles,
                         reset_faults=self.reset_faults, device=f"{self.name}: node {self.node_id}",
                         statusword=statusword, last_controlword=self._last_cw, fault_code=self._fault_code)
        self.fault_resets.extend(result.resets)
        self._emcy_active = None  # faults reset on request are history (in fault_resets)
        self._run_cw = p402.CW_ENABLE_OPERATION
        self._enabled = True
        self._wrote = True
        if self._shared is not None:
            self._shared.join_sync()  # from now on the bus's SYNC waits for this drive's RPDOs

    # ----- per tick -----

    def _read(self, now_s: float) -> Reading:
        if not self._enabled:
            raise DeviceStateError("read() before activate() or after deactivate()", device=self.name)
        if not self._wrote:
            self._sync_ready(idle=True)  # the SYNC a write would have sent (module docstring)
        self._wrote = False
        self._drain()
        problem = self._check_emcy_and_heartbeat(now_s)
        fresh = self._tpdo1_seen != self._tpdo1_used
        self._tpdo1_used = self._tpdo1_seen
        if self._tpdo_vars is None:
            self._bind_pdos()
        tpdo = self._tpdo_vars
        try:
            statusword = int(tpdo["Statusword"].get())
            counts = int(tpdo["Position actual value"].get())
            velocity = int(tpdo["Velocity actual value"].get())
            torque = int(tpdo["Torque actual value"].get())
        except ObjectDictionaryError as err:  # a TPDO of another length than its mapping (line noise, a rogue node)
            raise ProtocolError(f"node {self.node_id}: a TPDO that does not fit its mapping: {err}",
                                device=self.name) from err
        self.torque_actual_Nm = torque * self.settings.rated_torque_Nm / 1000.0
        try:
            state = p402.decode_statusword(statusword)
        except ValueError as err:
            raise ProtocolError(f"node {self.node_id}: {err}", device=self.name) from err
        if state in p402.FAULT_STATES:
            code = int(self._emcy_active.code) if self._emcy_active is not None else 0
            text = cop.emcy_text(code) if self._emcy_active is not None else "no EMCY received"
            raise DriveFaultError(f"node {self.node_id}: drive in {state.value} (statusword 0x{statusword:04X})",
                                  code=code, text=text, device=self.name)
        cpm = self.settings.counts_per_m
        values = {"position": counts / cpm, "velocity": velocity / cpm}
        if self.mode != p402.CSP:
            self._target_counts = counts
        obeys = state is p402.State.OPERATION_ENABLED
        if not obeys:
            why = _LEFT_ENABLED_WHY.get(state, "unknown cause")
            problem = (f"node {self.node_id}: drive left OPERATION ENABLED without a fault: now {state.value} "
                       f"(statusword 0x{statusword:04X}): {why}")
        elif statusword & _BAD_MASK:
            bits = "; ".join(text for bit, text in _BAD_BITS if statusword & bit)
            problem = f"node {self.node_id}: drive reports {bits} (statusword 0x{statusword:04X})"
        return Reading(values, fresh=fresh, problem=problem, obeys=obeys)

    def write(self, values: Mapping[str, float]) -> None:
        """This tick's command: ``position`` (m) in CSP, ``torque`` (N·m at the motor) in CST.

        Raises:
            ValueError: An unknown name, the other mode's interface, or a value that is not finite.
            DeviceError: The bus cannot be written.
        """
        wanted = "position" if self.mode == p402.CSP else "torque"
        for k in values:
            if k in self.command_interfaces and k != wanted:
                raise ValueError(f"{self.name}: command interface {k!r} unused in mode {self.settings.mode}: "
                                 f"a {self.settings.mode.upper()} drive takes {wanted!r}")
        super().write(values)

    def _write(self, values: Mapping[str, float]) -> None:
        if not self._enabled:
            raise DeviceStateError("write() before activate() or after deactivate()", device=self.name)
        s = self.settings
        if "position" in values:
            x = float(values["position"])
            if not math.isfinite(x):
                raise ValueError(f"position command {values['position']!r} m: expected a finite number")
            counts = round(x * s.counts_per_m)
            if not _INT32[0] <= counts <= _INT32[1]:
                raise ValueError(f"position command {x!r} m = {counts} counts: outside the i32 range of 0x607A")
            self._target_counts = counts
        if "torque" in values:
            tau = float(values["torque"])
            if not math.isfinite(tau):
                raise ValueError(f"torque command {values['torque']!r} N·m: expected a finite number")
            permille = round(tau / s.rated_torque_Nm * 1000.0)
            limit = self._max_torque_permille
            self._target_permille = max(-limit, min(limit, permille))
        self._put(self._run_cw)
        self._wrote = True

    def quick_stop(self) -> None:
        """From the next ``write`` on, send the quick-stop command (transition 11)."""
        self._run_cw = p402.CW_QUICK_STOP

    # ----- stop -----

    def _deactivate(self, wait_cycle: WaitCycle) -> list[DeviceError]:
        self._wait_cycle = wait_cycle
        self._enabled = False
        if self._shared is not None:
            self._shared.leave_sync()  # the walk down blocks the loop: its SYNCs go at once
        problems: list[DeviceError] = []
        try:
            self._drain()
            try:
                statusword = int(self._node.tpdo[1]["Statusword"].raw) if self._tpdo1_seen else None
            except ObjectDictionaryError:
                statusword = None  # a malformed last TPDO: the walk reads the state afresh
            self._target_permille = 0
            walk_to(p402.State.SWITCH_ON_DISABLED, self._exchange, max_cycles=self.step_timeout_cycles,
                    device=f"{self.name}: node {self.node_id}", statusword=statusword, last_controlword=self._last_cw,
                    fault_code=self._fault_code)
        except DeviceError as err:
            problems.append(err)
        try:
            self._nmt(cop.NMT_STOP)
        except Exception as err:  # noqa: BLE001 - reported, never raised
            problems.append(TransportError(f"node {self.node_id}: NMT stop: {type(err).__name__}: {err}", device=self.name))
        for problem in problems:
            log.warning("deactivate: %s", problem)
        return problems

    def _close(self) -> None:
        self._network.disconnect()  # stops nothing but the bus: there is no notifier
