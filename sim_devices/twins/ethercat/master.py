"""A master with pysoem's ``Master`` API for a line of simulated CSP drives.

``SimMaster`` offers the subset of ``pysoem.Master`` that ``drivers.ethercat`` uses (open/close,
config_init, config_map, config_dc, state handling for the line and per slave, send/receive
process data, expected_wkc, slaves with input/output/state/write_state/state_check/sdo_read/
sdo_write) and reaches the slave twins only through a wire to the line:

* ``LocalWire`` (``sim_devices.twins.ethercat.local_wire``, re-exported here): same process; every call goes straight to the twins (lockstep: the runtime calls
  ``twin.cycle()`` between ticks itself);
* ``sim_devices.twins.ethercat.shm_wire``: a shared-memory block when the twins run in another process.

The slaves are in ``master.slaves`` in line order, each with its own process image (its outputs
and inputs in the IO map), AL state and mailbox. The exception classes mirror pysoem's names and
attributes, so code written against pysoem handles them the same way.

Decisions taken here (the simulation's, where pysoem/SOEM leave it to the hardware):

* ``config_init`` counts the slaves that answer (a ``sim_disconnect``-ed twin does not) and numbers
  them in line order, as EtherCAT's auto-increment addressing does: a slave missing at
  ``config_init`` shifts the positions of those behind it. The numbering holds until the next
  ``config_init``.
* One ``send_processdata`` is one frame for the whole line: every slave's outputs as the IO map
  holds them (a slave's outputs stay there until they are overwritten, so one driver's outputs go
  out again with another driver's frame). Frames pile up until ``receive_processdata``, which
  collects all of them at once and returns the sum of their working counters, as SOEM's
  ``ecx_receive_processdata_group`` does; the wire answers every frame in flight with the line's
  present inputs, so n frames give n times one frame's working counter.
* ``state_check`` on the master (every slave) returns the OR of the slaves' states once they all
  reached the state or the time is up, as SOEM's broadcast read of the AL status does.
* ``SimSlave.reconfig`` (SOEM's ``ecx_reconfig_slave``) requests INIT with the ACK bit, where SOEM
  writes a plain INIT: the twin ignores requests without ACK while its error flag is set, and a
  slave being reconfigured is often one that left OP with an error.
* ``open(ifname, ifname_red=None)`` takes the interface name as pysoem's does (issue 21: code written
  for pysoem and the twin takes the same arguments); the name is not used.
* ``SimSlave.dc_sync`` writes the ESC's DC registers as SOEM's ``ecx_dcsync0``/``ecx_dcsync01`` do
  (0x0981 = 0, the SYNC0 start 0x0990, the cycle times 0x09A0/0x09A4, then 0x0981 = 0x03, or 0x07
  with SYNC1), so the twin sees what a drive's ESC would; the twin has no system time, so SYNC0
  starts one cycle plus the shift after time 0. ``config_init`` clears 0x0981 on every slave, as
  SOEM's ``ecx_config_init`` does. ``config_dc`` returns True (every twin has DC).
"""
from __future__ import annotations

from operator import attrgetter
from typing import Callable

from drivers.ethercat import protocol as ecat
from sim_devices.twins.ethercat.errors import ConfigMapError, NetworkInterfaceNotOpenError, SdoError, WkcError
from sim_devices.twins.ethercat.local_wire import LocalWire, Wire, as_line

US_PER_S = 1e6
ESC_WD_REGISTERS = {"pdi": 0x0410, "processdata": 0x0420}  # pysoem's set_watchdog types (ESC registers)
ESC_WD_UNIT_S = 40e-9 * (2498 + 2)  # one watchdog count at the ESC's power-up divider 0x0400 = 2498: 100 µs
__all__ = ["ConfigMapError", "LocalWire", "NetworkInterfaceNotOpenError", "SdoError", "SimMaster", "Wire", "WkcError",
           "as_line"]
CONFIG_TIMEOUT_S = 0.5  # wait for INIT/PRE-OP in config_init
_output_of = attrgetter("_output")


class SimSlave:
    """One slave as ``pysoem.CdefSlave`` shows it (the subset the driver uses)."""

    def __init__(self, master: SimMaster, pos: int, identity: tuple[str, int, int]) -> None:
        """Create the proxy (``SimMaster.config_init`` does).

        Args:
            master: The owning master.
            pos: 0-based index in ``master.slaves`` (SOEM position ``pos + 1``).
            identity: (name, vendor id, product code).
        """
        self._master = master
        self._pos = pos
        self.name, self.man, self.id = identity
        self.rev = 1
        self.config_func: Callable[[int], None] | None = None
        self.setup_func: Callable[[SimSlave], None] | None = None
        self.state = ecat.NONE_STATE  # requested state (set) / last read state (after read_state)
        self._al_status = 0
        self._input = b""
        self._output = b""
        self.dc_sync_args: tuple[bool, int, int, int | None] | None = None

    @property
    def al_status(self) -> int:
        """AL status code from the last read_state / state_check."""
        return self._al_status

    #: The slave's inputs in the IO map (updated by receive_processdata), read-only as pysoem's.
    #: Its getter is C (``attrgetter``): a Python property is not specialized by Python 3.11 and the
    #: driver reads this every tick (issue 18, lockstep speed).
    input = property(attrgetter("_input"), doc="The slave's inputs in the IO map (updated by receive_processdata).")

    @property
    def output(self) -> bytes:
        """The slave's outputs in the IO map (sent by send_processdata)."""
        return self._output

    @output.setter
    def output(self, value: bytes) -> None:
        # pysoem memcpy()s without a length check; the twin refuses a wrong size instead
        if not isinstance(value, bytes) or len(value) != len(self._output):
            raise ValueError(
                f"slave {self._pos + 1} output of {len(value) if isinstance(value, bytes) else type(value).__name__}"
                f" bytes, expected bytes of length {len(self._output)} (the mapped RxPDO size)"
            )
        self._output = value

    def sdo_read(self, index: int, subindex: int, size: int = 0, ca: bool = False, *, release_gil: bool | None = None) -> bytes:
        """Read a CoE object.

        Args:
            index: Object index.
            subindex: Subindex.
            size: Buffer size (0 = 256 bytes, as pysoem).
            ca: Complete access (not supported; ignored).
            release_gil: Accepted for API compatibility.

        Returns:
            The object's bytes.

        Raises:
            SdoError: On an abort; WkcError when the slave does not answer.
        """
        master = self._master
        master._check_open()
        try:
            abort, data = master._wire.sdo_read(self._pos, index, subindex, master.sdo_read_timeout / US_PER_S)
        except TimeoutError as err:
            raise WkcError(str(err), wkc=0) from err
        if abort:
            raise SdoError(self._pos + 1, index, subindex, abort, ecat.sdo_abort_text(abort))
        if len(data) > (size or 256):
            raise SdoError(self._pos + 1, index, subindex, ecat.SDO_ABORT_LENGTH, "data container too small for type")
        return data

    def sdo_write(self, index: int, subindex: int, data: bytes, ca: bool = False, *, release_gil: bool | None = None) -> None:
        """Write a CoE object.

        Args:
            index: Object index.
            subindex: Subindex.
            data: The value's bytes.
            ca: Complete access (not supported; ignored).
            release_gil: Accepted for API compatibility.

        Raises:
            SdoError: On an abort; WkcError when the slave does not answer.
        """
        master = self._master
        master._check_open()
        try:
            abort = master._wire.sdo_write(self._pos, index, subindex, bytes(data), master.sdo_write_timeout / US_PER_S)
        except TimeoutError as err:
            raise WkcError(str(err), wkc=0) from err
        if abort:
            raise SdoError(self._pos + 1, index, subindex, abort, ecat.sdo_abort_text(abort))

    def set_watchdog(self, wd_type: str, wd_time_ms: float) -> None:
        """pysoem's ``CdefSlave.set_watchdog``: the PDI or process-data (SM) watchdog time, ms (0: off).

        Raises:
            AttributeError: A type other than "pdi"/"processdata"; ValueError: beyond 16 bits of 100 µs; WkcError.
        """
        master = self._master
        master._check_open()
        if wd_type not in ESC_WD_REGISTERS:
            raise AttributeError(f"watchdog type {wd_type!r}: expected 'pdi' or 'processdata'")
        count = int(wd_time_ms / 1000.0 / ESC_WD_UNIT_S + 1e-9)
        if not 0 <= count <= 0xFFFF:
            raise ValueError(f"watchdog time {wd_time_ms!r} ms: expected 0..{0xFFFF * ESC_WD_UNIT_S * 1000:g} ms")
        self._register_write(ESC_WD_REGISTERS[wd_type], count.to_bytes(2, "little"))

    def _register_write(self, address: int, data: bytes) -> None:
        """FPWR of an ESC register; raises WkcError when the slave does not answer or refuses it."""
        master = self._master
        try:
            status = master._wire.register_write(self._pos, address, data, master.sdo_write_timeout / US_PER_S)
        except TimeoutError as err:
            raise WkcError(str(err), wkc=0) from err
        if status:
            raise WkcError(f"slave {self._pos + 1}: register 0x{address:04X} not written", wkc=0)

    def write_state(self) -> int:
        """Request ``self.state`` for this slave only; returns the working counter (1)."""
        self._master._check_open()
        self._master._wire.request_state(self._pos, self.state)
        return 1

    def state_check(self, expected_state: int, timeout: int = 2000) -> int:
        """Wait up to ``timeout`` µs for this slave to reach ``expected_state``.

        Returns:
            The state found, error bit masked (as SOEM's ecx_statecheck); ``state`` and
            ``al_status`` are updated.
        """
        master = self._master
        master._check_open()
        master._wire.wait_al_state(self._pos, expected_state, timeout / US_PER_S)
        self._read_al()
        return self.state & ecat.STATE_MASK

    def _read_al(self) -> None:
        self.state, self._al_status = self._master._wire.read_al(self._pos)

    def reconfig(self, timeout: int = 500) -> int:
        """Reconfigure this slave alone, as SOEM's ecx_reconfig_slave: INIT, PRE-OP, its config hook, SAFE-OP.

        Args:
            timeout: Per-access timeout, µs (accepted for API compatibility; state waits use
                CONFIG_TIMEOUT_S as SOEM uses EC_TIMEOUTSTATE).

        Returns:
            The state reached (error bit masked); 0 when the slave does not answer.
        """
        master = self._master
        master._check_open()
        wire = master._wire
        for target in (ecat.INIT_STATE | ecat.STATE_ACK, ecat.PREOP_STATE):
            wire.request_state(self._pos, target)
            if wire.wait_al_state(self._pos, target & ecat.STATE_MASK, CONFIG_TIMEOUT_S) & ecat.STATE_MASK != target & ecat.STATE_MASK:
                self._read_al()
                return self.state & ecat.STATE_MASK
        if self.config_func is not None:
            self.config_func(self._pos)
        elif self.setup_func is not None:
            self.setup_func(self)
        wire.request_state(self._pos, ecat.SAFEOP_STATE)
        wire.wait_al_state(self._pos, ecat.SAFEOP_STATE, CONFIG_TIMEOUT_S)
        self._read_al()
        return self.state & ecat.STATE_MASK

    def dc_sync(self, act: bool, sync0_cycle_time: int, sync0_shift_time: int = 0, sync1_cycle_time: int | None = None) -> None:
        """pysoem's ``CdefSlave.dc_sync``: SYNC0 (and SYNC1) on or off, times in ns (module docstring).

        Raises:
            OverflowError: a cycle time outside 0..2^32-1 ns (pysoem's uint32); WkcError: not written.
        """
        self._master._check_open()
        for name, value in (("sync0_cycle_time", sync0_cycle_time), ("sync1_cycle_time", sync1_cycle_time or 0)):
            if not 0 <= int(value) <= 0xFFFFFFFF:
                raise OverflowError(f"{name} = {value!r} ns: expected 0..{0xFFFFFFFF} (uint32)")
        bits = (ecat.DC_ACTIVATION_SYNC0 | (0x04 if sync1_cycle_time is not None else 0)) if act else 0
        start_ns = max(0, int(sync0_cycle_time) + int(sync0_shift_time))
        for address, value, width in ((ecat.ESC_REG_DC_ACTIVATION, 0, 1), (ecat.ESC_REG_DC_START0, start_ns, 8),
                                      (ecat.ESC_REG_DC_SYNC0_CYCLE, int(sync0_cycle_time), 4),
                                      (ecat.ESC_REG_DC_SYNC1_CYCLE, int(sync1_cycle_time or 0), 4),
                                      (ecat.ESC_REG_DC_ACTIVATION, bits, 1)):
            self._register_write(address, value.to_bytes(width, "little"))
        self.dc_sync_args = (act, sync0_cycle_time, sync0_shift_time, sync1_cycle_time)


class SimMaster:
    """A master with the subset of ``pysoem.Master`` the driver uses, over a ``Wire`` to a line of slaves."""

    def __init__(self, wire: Wire) -> None:
        """Create a closed master; call ``open()`` first, as with pysoem.

        Args:
            wire: ``LocalWire`` or ``ShmWireClient``.
        """
        self._wire = wire
        self._open = False
        self._frames_in_flight = 0
        self.slaves: list[SimSlave] = []
        self.state = ecat.NONE_STATE
        self.sdo_read_timeout = 700_000  # µs, pysoem's default
        self.sdo_write_timeout = 700_000
        self.always_release_gil = False

    @property
    def is_open(self) -> bool:
        """True between ``open()`` and ``close()`` (not in pysoem: for tests and diagnostics)."""
        return self._open

    def open(self, ifname: str, ifname_red: str | None = None) -> None:
        """Open the (simulated) interface; ``ifname`` is required, as in pysoem, and not used."""
        self._open = True

    def close(self) -> None:
        """Close the interface and the wire. Idempotent."""
        if self._open:
            self._open = False
            self._wire.close()

    def _check_open(self) -> None:
        if not self._open:
            raise NetworkInterfaceNotOpenError("SimMaster is not open (call open() first, or it was closed)")

    def config_init(self, usetable: bool = False, *, release_gil: bool | None = None) -> int:
        """Find the slaves, reset them to INIT and bring them to PRE-OP (as SOEM does).

        Returns:
            Number of slaves found; 0 (or -1 when no frame came back) if none.
        """
        self._check_open()
        self.slaves = []
        wire = self._wire
        count = wire.slave_count(CONFIG_TIMEOUT_S)
        if count <= 0:
            return count
        for target in (ecat.INIT_STATE | ecat.STATE_ACK, ecat.PREOP_STATE):
            for pos in range(count):
                wire.request_state(pos, target)
            for pos in range(count):
                wire.wait_al_state(pos, target & ecat.STATE_MASK, CONFIG_TIMEOUT_S)
        self.slaves = [SimSlave(self, pos, wire.identity(pos)) for pos in range(count)]
        for pos in range(count):  # SOEM's ecx_set_slaves_to_default: DC activation off (a broadcast, unchecked)
            wire.register_write(pos, ecat.ESC_REG_DC_ACTIVATION, b"\0", CONFIG_TIMEOUT_S)
        self.read_state()
        return count

    def config_map(self) -> int:
        """Call each slave's config hook, size the IO map from its PDO assignment, request SAFE-OP.

        Returns:
            IO map size in bytes (outputs + inputs).

        Raises:
            ConfigMapError: If the PDO assignment cannot be read.
        """
        self._check_open()
        total = 0
        for slave in self.slaves:
            if slave.config_func is not None:
                slave.config_func(slave._pos)
            elif slave.setup_func is not None:
                slave.setup_func(slave)
            try:
                out_size = _mapped_size(slave, ecat.SM2_PDO_ASSIGN)
                in_size = _mapped_size(slave, ecat.SM3_PDO_ASSIGN)
            except (SdoError, WkcError) as err:
                raise ConfigMapError([err]) from err
            slave._output, slave._input = bytes(out_size), bytes(in_size)
            total += out_size + in_size
            self._wire.request_state(slave._pos, ecat.SAFEOP_STATE)  # SOEM's legacy automatic state change
        return total

    def config_dc(self) -> bool:
        """Distributed clocks: every simulated slave has them (True, as pysoem when one is found)."""
        self._check_open()
        return True

    @property
    def expected_wkc(self) -> int:
        """2 x slaves with outputs + slaves with inputs (the whole line in OP)."""
        return ecat.expected_wkc(sum(1 for s in self.slaves if s._output), sum(1 for s in self.slaves if s._input))

    def read_state(self) -> int:
        """Read every slave's AL status into ``slave.state``/``al_status``; returns the lowest state."""
        self._check_open()
        lowest = ecat.OP_STATE
        for slave in self.slaves:
            slave._read_al()
            lowest = min(lowest, slave.state & ecat.STATE_MASK)
        self.state = lowest if self.slaves else ecat.NONE_STATE
        return self.state

    def write_state(self) -> int:
        """Request ``self.state`` for every slave; returns the working counter (slaves reached)."""
        self._check_open()
        for slave in self.slaves:
            self._wire.request_state(slave._pos, self.state)
        return len(self.slaves)

    def state_check(self, expected_state: int, timeout: int = 50_000) -> int:
        """Wait up to ``timeout`` µs until every slave reaches ``expected_state``.

        Returns:
            The OR of the slaves' states, error flag masked off, as SOEM's broadcast read gives it.
        """
        self._check_open()
        for slave in self.slaves:  # each wait returns at once when its slave is there already
            self._wire.wait_al_state(slave._pos, expected_state, timeout / US_PER_S)
        found = 0
        for slave in self.slaves:
            slave._read_al()
            found |= slave.state
        return found & ecat.STATE_MASK

    def send_processdata(self, *, release_gil: bool | None = None) -> int:
        """Send one frame with every slave's outputs; returns > 0."""
        if not self._open:  # _check_open() without its call on the per-tick path
            self._check_open()
        self._wire.send(list(map(_output_of, self.slaves)))  # C-level, no comprehension frame per tick
        self._frames_in_flight += 1
        return 1

    def receive_processdata(self, timeout: int = 2000, *, release_gil: bool | None = None) -> int:
        """Collect every frame sent since the last call (module docstring).

        Returns:
            The sum of their working counters, or -1 (EC_NOFRAME) when none is in flight or none
            came back.
        """
        if not self._open:  # as in send_processdata
            self._check_open()
        frames, self._frames_in_flight = self._frames_in_flight, 0
        if not frames:
            return ecat.NO_FRAME
        wkc, inputs = self._wire.receive()
        if wkc == ecat.NO_FRAME:
            return ecat.NO_FRAME
        for slave, image in zip(self.slaves, inputs):
            if slave._input and len(image) == len(slave._input):
                slave._input = image
        return wkc * frames


def _mapped_size(slave: SimSlave, assign: int) -> int:
    bits = 0
    for k in range(1, ecat.U8.unpack(slave.sdo_read(assign, 0))[0] + 1):
        (pdo,) = ecat.U16.unpack(slave.sdo_read(assign, k))
        for j in range(1, ecat.U8.unpack(slave.sdo_read(pdo, 0))[0] + 1):
            bits += ecat.decode_pdo_entry(ecat.U32.unpack(slave.sdo_read(pdo, j))[0])[2]
    return (bits + 7) // 8
