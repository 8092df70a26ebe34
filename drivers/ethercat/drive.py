"""Position axis on an EtherCAT CiA 402 drive in cyclic synchronous position (CSP) mode.

The driver talks to an object with pysoem's ``Master`` API (docs/protocols.md 4.1): a real
``pysoem.Master`` from ``from_url("ethercat://eth0?slave=1")``, or the simulated master the
runtime injects for ``sim://ethercat``. It never knows which. Drivers of the slaves on one line
share one master (``drivers.ethercat.master``): ``from_url`` takes it from ``shared_master`` by
interface name, a master object handed to ``__init__`` is shared by every driver given it, and
the master is closed by the ``disable`` of its last driver.

The EtherCAT side of one slave (AL states, process-data frames and their working counter, SDO)
is the base class ``drivers.ethercat.slave_access.SlaveAccess``; this module is the CiA 402 axis on it.

Frame discipline: a process-data cycle is ``send_processdata`` (in ``write``) followed one period
later by ``receive_processdata`` (in ``read``). ``bring_up`` therefore returns with one frame in
flight, and the loop's tick order is read -> step -> write.

Several drivers on one master, per tick: every ``write`` sends one frame for the whole line, with
every slave's outputs as the IO map holds them, so N drivers send N frames a tick. Outputs survive
another driver's exchange: a driver's outputs stay in the IO map until it writes again, so its
slave gets them once more in each other driver's frame (the same target within one SYNC0 period,
which a CSP drive simply takes again). The first ``read`` of the next tick collects every frame in
flight (SOEM sums their working counters) and the other drivers' reads take that result; each
driver checks the working counter against what the whole line should give and, on a shortfall,
reads the AL states to decide whether its own slave is the one missing (only then is it this
driver's error). Several frames a tick work, but each costs a frame time on the wire, and the
slaves see the line's outputs change between the frames of one tick; the production shape is one
exchange per tick for the line (every driver's outputs into the IO map, then one
``send_processdata`` and, a period later, one ``receive_processdata``). These drivers do not
coalesce their frames: that exchange belongs to whatever drives the whole line in one tick.

Decisions taken here:

* ``bring_up`` of the first driver on a line runs ``config_init`` and ``config_map`` for the line with
  every driver's configuration hook attached by then (so the IO map fits every slave's mapping);
  every later ``bring_up`` reconfigures its own slave alone (``slave.reconfig()``), so the mapping,
  limits and mode are written with the settings the driver has at its bring-up. AL state changes
  (SAFE-OP, OP, back to INIT) are requested per slave, never for the line, so one driver's start
  or stop does not move another's slave.
* A working counter shortfall that the AL states put on other slaves is not this driver's error: its
  sample is valid. ``AxisSample.wkc`` is one frame's working counter (the sum over the frames a
  receive collected, divided by their number).
* ``watchdog_s`` (the rig's ``devices.<axis>.watchdog_s``; issue 17, item 13) is written into the
  slave's process-data watchdog (ESC 0x0420, pysoem's ``set_watchdog("processdata", ms)``) after the
  mapping and before SAFE-OP; a slave that refuses it stops the bring-up (``TransportError``): a
  drive without the rig's watchdog would coast for its own time when the master is gone. None (the
  driver used alone, as in the transport tests) leaves the slave's watchdog as it is.
* The process image is laid out from the mapping the drive has after the configuration hook, not
  assumed (issue 21: drives with fixed PDO mappings): ``drivers.ethercat.process_image`` decides
  when a refused mapping write means a fixed mapping and what the other mapped outputs carry;
  ``fixed_mapping`` names the sync managers the drive kept as shipped.
"""
from __future__ import annotations

import logging
import math
import struct
from typing import Any, Callable

import drivers.profiles.cia402 as p402
from drivers.profiles.cia402_walk import walk_to
from drivers.errors import DeviceError, DeviceStateError, DeviceTimeoutError, DriveFaultError, ProtocolError, TransportError
from drivers.ethercat import protocol as ecat
from drivers.ethercat.axis import BAD_MASK, AxisSample, DriveLimits, sample_problem
from drivers.ethercat.master import SharedMaster, shared_master
from drivers.ethercat.process_image import FIXED_MAPPING_ABORTS, sm_mapping_writes
from drivers.ethercat.slave_access import RECEIVE_TIMEOUT_US, SlaveAccess, parse_url

log = logging.getLogger(__name__)

CIA402_STEP_TIMEOUT_CYCLES = 500  # one CiA 402 transition (canopen allows 0.4-0.8 s): counted in cycles
FAULT_RESET_ATTEMPTS = 3
SM_WATCHDOG_MAX_S = 0xFFFF * 100e-6  # ESC register 0x0420: 16 bits of 100 µs (the power-up divider)
INSTALL_HINT = "pip install -e '.[ethercat]'"


# compared by identity in read(): a State in a set is hashed by Enum.__hash__, in Python
_OPERATION_ENABLED = p402.State.OPERATION_ENABLED
_QUICK_STOPPING = frozenset({p402.State.OPERATION_ENABLED, p402.State.QUICK_STOP_ACTIVE})


class CspAxisDriver(SlaveAccess):
    """One CiA 402 drive on an EtherCAT master, commanded in CSP."""

    def __init__(
        self,
        master: Any,
        *,
        slave_index: int = 0,
        counts_per_m: float,
        device: str = "axis",
        max_step_m: float | None = None,
        limits: DriveLimits | None = None,
        watchdog_s: float | None = None,
        sync0_cycle_s: float = 0.001,
    ) -> None:
        """Wrap an opened master, shared with the other drivers given the same one.

        Args:
            master: An object with pysoem's ``Master`` API, already ``open()``-ed, or a
                ``SharedMaster`` (the driver acquires its own reference: release the caller's).
            slave_index: 0-based index into ``master.slaves`` (SOEM position ``slave_index + 1``).
            counts_per_m: Encoder counts per metre (> 0; from the rig config).
            device: Name used in error messages.
            max_step_m: If given (> 0), ``write`` refuses a command further than this from the
                previous one.
            limits: If given, written into the drive at bring-up (CiA 402 0x607D, 0x6080, 0x6072)
                so the drive keeps to them even if the runtime dies.
            watchdog_s: If given, the slave's process-data (SM) watchdog time, written at bring-up
                (ESC register 0x0420 through pysoem's ``set_watchdog``): no outputs for this long in
                OP and the slave leaves OP by itself.
            sync0_cycle_s: The SYNC0 period written with ``dc_sync`` at bring-up, s (the loop's
                period; 1 µs .. 4.29 s, the ESC's u32 of ns).

        Raises:
            ValueError: If a parameter is out of range.
            DeviceStateError: A ``SharedMaster`` that was closed already.
        """
        if not (isinstance(counts_per_m, (int, float)) and math.isfinite(counts_per_m) and counts_per_m > 0):
            raise ValueError(f"counts_per_m = {counts_per_m!r}: expected a finite number > 0")
        if not (isinstance(slave_index, int) and slave_index >= 0):
            raise ValueError(f"slave_index = {slave_index!r}: expected an int >= 0")
        if max_step_m is not None and not (math.isfinite(max_step_m) and max_step_m > 0):
            raise ValueError(f"max_step_m = {max_step_m!r}: expected None or a finite number > 0")
        if watchdog_s is not None and not (math.isfinite(watchdog_s) and 0 < watchdog_s <= SM_WATCHDOG_MAX_S):
            raise ValueError(f"watchdog_s = {watchdog_s!r}: expected None or 0 < s <= {SM_WATCHDOG_MAX_S} "
                             f"(16 bits of 100 µs in ESC register 0x0420)")
        if not (isinstance(sync0_cycle_s, (int, float)) and math.isfinite(sync0_cycle_s) and 1e-6 <= sync0_cycle_s <= 4.29):
            raise ValueError(f"sync0_cycle_s = {sync0_cycle_s!r}: expected 1e-6 <= s <= 4.29 (ESC 0x09A0: u32 of ns)")
        self._watchdog_s = watchdog_s
        self._sync0_cycle_s = float(sync0_cycle_s)
        self.identity: dict[str, str] = {}
        self._slave_index = slave_index
        self._counts_per_m = float(counts_per_m)
        self._limits = limits
        self._device = device
        self._max_step_m = max_step_m
        self._slave: Any = None
        self._image = None  # the process image as the drive's mapping lays it out, from bring-up
        #: the sync managers (0x1C12, 0x1C13) whose mapping the drive kept as it ships (fixed)
        self.fixed_mapping: set[int] = set()
        line = master if isinstance(master, SharedMaster) else SharedMaster.of(master)
        self._port = line.attach(slave_index, self._configure_slave, device=device)
        self._master = line.master
        self._enabled = False
        self._closed = False
        self._last_cw = 0
        self._last_cmd_m = 0.0
        self._fault_code: int | None = None
        self.fault: DriveFaultError | None = None
        self.disable_problems: tuple[DeviceError, ...] = ()
        #: one text per fault reset done at bring-up (only with reset_faults)
        self.fault_resets: list[str] = []
        self._reset_faults = False
        self._run_cw = p402.CW_ENABLE_OPERATION  # the controlword every cyclic write carries

    @classmethod
    def from_url(
        cls, url: str, *, counts_per_m: float, device: str = "axis", max_step_m: float | None = None,
        limits: DriveLimits | None = None, watchdog_s: float | None = None, sync0_cycle_s: float = 0.001,
    ) -> CspAxisDriver:
        """Open a real EtherCAT interface with pysoem.

        Drivers on the same interface share one ``pysoem.Master`` (``shared_master``).

        Args:
            url: ``ethercat://<interface>?slave=<n>``; ``n`` is the 1-based position on the line as
                SOEM numbers slaves (default 1). The interface may be percent-encoded.
            counts_per_m: Encoder counts per metre.
            device: Name used in error messages.
            max_step_m: See ``__init__``.
            limits: See ``__init__``.
            watchdog_s: See ``__init__``.
            sync0_cycle_s: See ``__init__``.

        Returns:
            A driver over the interface's opened ``pysoem.Master``.

        Raises:
            ValueError: If the URL is malformed.
            TransportError: If pysoem is missing or the interface cannot be opened.
        """
        ifname, position = parse_url(url)
        try:
            import pysoem  # optional extra: imported only when real hardware is asked for
        except ImportError as err:
            raise TransportError(f"{url}: pysoem is not installed ({INSTALL_HINT})", device=device) from err
        try:
            line = shared_master(ifname, pysoem.Master)
        except (ConnectionError, OSError) as err:
            raise TransportError(
                f"{url}: cannot open interface {ifname!r}: {err} (SOEM needs root or CAP_NET_RAW)", device=device
            ) from err
        try:
            return cls(line, slave_index=position - 1, counts_per_m=counts_per_m, device=device, max_step_m=max_step_m,
                       limits=limits, watchdog_s=watchdog_s, sync0_cycle_s=sync0_cycle_s)
        finally:
            line.release()  # the driver holds its own reference

    # ----- start -----

    def bring_up(self, wait_cycle: Callable[[], None], *, reset_faults: bool = False) -> None:
        """Configure the slave, take it to OP and the drive to OPERATION ENABLED.

        Holds target position = position actual throughout, so enabling never moves the axis.
        Returns with one frame in flight: the next call is ``read()``. After a failure, call
        ``disable()`` to release the slave and the master (closed with its last driver).

        Args:
            wait_cycle: Called between process-data cycles: sleeps one period in real time, or
                advances the simulated world one period in lockstep.
            reset_faults: A drive found in FAULT is reset (at most FAULT_RESET_ATTEMPTS times,
                each recorded in ``fault_resets``). Without it a faulted drive is refused: a fault
                present before the run is a cause someone must look at, not something to clear
                silently.

        Raises:
            TransportError: Too few slaves, or the drive's PDO mapping lacks an object the driver
                needs (``drivers.ethercat.process_image``).
            DeviceStateError: A state was refused, or another driver has this slave up;
                DeviceTimeoutError: not reached in time.
            DriveFaultError: The drive is in FAULT and ``reset_faults`` is False, or it stays in
                FAULT after fault resets.
        """
        self._reset_faults = reset_faults
        if self._closed:
            raise DeviceStateError("bring_up() after disable()", device=self._device)
        self._to_safe_op()
        mode = p402.unpack_object(p402.OBJ_MODES_OF_OPERATION_DISPLAY, self._sdo_read(p402.OBJ_MODES_OF_OPERATION_DISPLAY))
        if mode != p402.CSP:
            raise DeviceStateError(f"modes of operation display 0x6061 = {mode}, expected {int(p402.CSP)} (CSP)", device=self._device)
        counts = self._go_op(wait_cycle)
        counts = self._walk(wait_cycle, counts)
        self._last_cmd_m = counts / self._counts_per_m
        self._put(p402.CW_ENABLE_OPERATION, counts)
        wait_cycle()
        self._enabled = True

    def _configure_slave(self, slave_pos: int) -> None:
        # pysoem calls this in PRE-OP, inside config_map (PRE-OP -> SAFE-OP hook) or slave.reconfig,
        # with the 0-based index; on a shared line possibly in another driver's bring_up, so the
        # slave is the one given, not adopted (a driver never brought up leaves it alone at disable)
        slave = self._master.slaves[slave_pos]
        for assign, writes in sm_mapping_writes():  # a fixed mapping refuses the first (process_image)
            try:
                slave.sdo_write(*writes[0])
            except Exception as err:
                if getattr(err, "abort_code", None) not in FIXED_MAPPING_ABORTS:
                    raise self._sdo_error("write", writes[0][0], writes[0][1], err) from err
                self.fixed_mapping.add(assign)
                continue
            self.fixed_mapping.discard(assign)
            for index, subindex, data in writes[1:]:
                self._sdo_write(index, subindex, data, slave)
        if self._limits is not None:
            for index, subindex, data in self._limits.writes(self._counts_per_m):
                self._sdo_write(index, subindex, data, slave)
        self._sdo_write(p402.OBJ_MODES_OF_OPERATION, 0, p402.pack_object(p402.OBJ_MODES_OF_OPERATION, p402.CSP), slave)

    def _walk(self, wait_cycle: Callable[[], None], counts: int) -> int:
        # the walk is drivers/profiles/cia402_walk.py's (written once for every bus); here one exchange is
        # one process-data frame, holding target = actual so enabling never moves the axis
        held = [counts]

        def exchange(controlword: int) -> int:
            frame, statusword, held[0] = self._exchange(controlword, held[0], wait_cycle)
            self._check_frame(frame)
            return statusword

        try:
            result = walk_to(p402.State.OPERATION_ENABLED, exchange, max_cycles=CIA402_STEP_TIMEOUT_CYCLES,
                             reset_faults=self._reset_faults, device=self._device, last_controlword=self._last_cw,
                             fault_code=self._error_code, max_resets=FAULT_RESET_ATTEMPTS)
        except DriveFaultError as err:
            self.fault = err
            raise
        self.fault_resets.extend(result.resets)
        self._fault_code = None
        self.fault = None  # a fault reset on request is history (kept in fault_resets), not a fault
        return held[0]

    def _error_code(self) -> int | None:
        """0x603F by SDO, or None when it cannot be read (diagnosis only)."""
        try:
            return p402.unpack_object(p402.OBJ_ERROR_CODE, self._sdo_read(p402.OBJ_ERROR_CODE))
        except (DeviceError, ValueError) as err:
            log.warning("%s: cannot read error code 0x603F: %s", self._device, err)
            return None

    # ----- per tick -----

    def read(self) -> AxisSample:
        """Collect the frame in flight and decode it (non-blocking).

        Returns:
            The sample.

        Raises:
            DeviceStateError: Not brought up, or the slave left OP (working counter too low).
            TransportError: Working counter too low and the slave does not answer.
            ProtocolError: Inputs that do not decode.
            DriveFaultError: The statusword says FAULT or FAULT REACTION ACTIVE.
        """
        if not self._enabled:
            raise DeviceStateError("read() before bring_up() or after disable()", device=self._device)
        wkc = self._check_frame(self._port.receive(RECEIVE_TIMEOUT_US))
        data = self._slave.input
        try:
            statusword, counts = self._image.unpack(data)
            state = p402.decode_statusword(statusword)
        except (struct.error, ValueError) as err:
            raise ProtocolError(f"inputs {data.hex(' ')}: {err}", device=self._device) from err
        if state is _OPERATION_ENABLED and not statusword & BAD_MASK:  # the per-tick path first
            return AxisSample(counts / self._counts_per_m, counts, statusword, state, wkc)
        if state in p402.FAULT_STATES:
            raise self._fault_error(state, statusword)
        return AxisSample(counts / self._counts_per_m, counts, statusword, state, wkc,
                          sample_problem(state, statusword), state is p402.State.OPERATION_ENABLED)

    def write(self, x_cmd_m: float) -> None:
        """Send a position command (non-blocking).

        Args:
            x_cmd_m: Target position in metres (the supervisor has already limited it).

        Raises:
            DeviceStateError: Not brought up.
            ValueError: Not finite, outside the i32 count range, or further than ``max_step_m``
                from the previous command (nothing is sent then).
        """
        if not self._enabled:
            raise DeviceStateError("write() before bring_up() or after disable()", device=self._device)
        x = float(x_cmd_m)
        if not math.isfinite(x):
            raise ValueError(f"{self._device}: position command {x_cmd_m!r} m: expected a finite number")
        if self._max_step_m is not None and abs(x - self._last_cmd_m) > self._max_step_m:
            raise ValueError(
                f"{self._device}: position command {x!r} m jumps {abs(x - self._last_cmd_m):.6g} m from the "
                f"previous {self._last_cmd_m!r} m: at most max_step_m = {self._max_step_m} m"
            )
        counts = round(x * self._counts_per_m)
        try:
            self._slave.output = self._image.pack(self._run_cw, counts)
        except struct.error:
            raise ValueError(
                f"{self._device}: position command {x!r} m = {counts} counts: outside the i32 range of 0x607A"
            ) from None
        self._port.send()
        self._last_cw = self._run_cw
        self._last_cmd_m = x

    def quick_stop(self) -> None:
        """From the next ``write`` on, send the quick-stop command (transition 11): the drive
        decelerates on its own quick-stop ramp and, with option codes 1-4, disables itself.
        ``disable`` then keeps the quick stop going instead of cutting the power stage."""
        self._run_cw = p402.CW_QUICK_STOP

    # ----- stop -----

    def disable(self, wait_cycle: Callable[[], None]) -> None:
        """Walk the drive to SWITCH ON DISABLED, the slave to SAFE-OP and INIT, and release the master.

        The master is closed when this is the last driver on it; the other slaves on the line are
        not touched.

        Idempotent and never raises: a faulted drive is left in FAULT (its power stage is off)
        and reported in ``fault``; other problems are logged and kept in ``disable_problems``.

        Args:
            wait_cycle: As for ``bring_up``.
        """
        if self._closed:
            return
        self._enabled = False
        problems: list[DeviceError] = []
        try:
            if self._slave is not None:
                try:
                    self._walk_down(wait_cycle)
                except DeviceError as err:
                    problems.append(err)
                for target in (ecat.SAFEOP_STATE, ecat.INIT_STATE):
                    try:
                        self._request_al(target)
                    except DeviceError as err:
                        problems.append(err)
        finally:
            self._closed = True
            try:
                self._port.detach()  # the last driver on the master closes it
            except Exception as err:  # a close failure must not hide the shutdown report
                problems.append(TransportError(f"close failed: {type(err).__name__}: {err}", device=self._device))
        if self.fault is not None:
            log.warning("%s", self.fault)
        for problem in problems:
            log.warning("disable: %s", problem)
        self.disable_problems = tuple(problems)

    def _walk_down(self, wait_cycle: Callable[[], None]) -> None:
        self._port.receive(RECEIVE_TIMEOUT_US)  # the frame in flight, if any
        if self._image is None or len(self._slave.input) != self._image.tx_size:
            return  # never mapped (bring_up failed before the image was laid out): no frame ever reached the drive
        statusword, counts = self._image.unpack(self._slave.input)
        target = p402.State.SWITCH_ON_DISABLED
        quick_cycles = CIA402_STEP_TIMEOUT_CYCLES // 2
        for _ in range(CIA402_STEP_TIMEOUT_CYCLES):
            try:
                state = p402.decode_statusword(statusword)
            except ValueError as err:
                raise ProtocolError(str(err), device=self._device) from err
            if state is target:
                return
            if state in p402.FAULT_STATES:
                self._fault_error(state, statusword)  # records it in self.fault
                return
            controlword = p402.next_command(state, target, self._last_cw)
            if self._run_cw == p402.CW_QUICK_STOP and state in _QUICK_STOPPING and quick_cycles > 0:
                # let the drive finish its quick-stop ramp (it disables itself with option codes
                # 1-4); only a drive that stays in QUICK STOP ACTIVE gets the disable-voltage
                quick_cycles -= 1
                controlword = p402.CW_QUICK_STOP
            frame, statusword, counts = self._exchange(controlword, counts, wait_cycle)
            self._check_frame(frame)
        raise DeviceTimeoutError(
            f"CiA 402 state {p402.decode_statusword(statusword).value} after {CIA402_STEP_TIMEOUT_CYCLES} cycles, "
            f"expected {target.value}",
            device=self._device,
        )

    # ----- faults -----

    def _fault_error(self, state: p402.State, statusword: int, detail: str = "") -> DriveFaultError:
        if self._fault_code is None:
            try:
                self._fault_code = p402.unpack_object(p402.OBJ_ERROR_CODE, self._sdo_read(p402.OBJ_ERROR_CODE))
            except (DeviceError, ValueError) as err:
                log.warning("%s: cannot read error code 0x603F: %s", self._device, err)
        code = self._fault_code
        text = p402.error_text(code) if code is not None else "error code 0x603F unavailable"
        message = f"drive in {state.value} (statusword 0x{statusword:04X}){' ' + detail if detail else ''}"
        self.fault = DriveFaultError(message, code=code or 0, text=text, device=self._device)
        return self.fault
