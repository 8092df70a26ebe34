"""The EtherCAT side of one ``CspAxisDriver``: where its slave is, its AL state machine (up to SAFE-OP
with the CSP mapping, SAFE-OP -> OP, requests back down), its process-data frames with their
working counter, and its SDO mailbox with the errors named.

``SlaveAccess`` is the driver's base class: the CiA 402 axis (``drivers.ethercat.drive``) sits on
it, and every state change here is requested for this slave alone, never for the line (the
decisions in ``drivers.ethercat.drive``'s docstring).

Decisions taken here (issue 21):

* Distributed clocks for CSP: after the mapping and before SAFE-OP, the slave's SYNC0 is switched
  on with ``slave.dc_sync(True, sync0_cycle_ns)`` (pysoem; SOEM's ``ecx_dcsync0``), the line's
  ``config_dc`` having run once after ``config_map`` (``drivers.ethercat.master``). A line on which
  ``config_dc`` found no DC-capable slave is refused (``TransportError``): a CSP drive without SYNC0
  refuses OP with AL status 0x0030, and the error says why before that.
* The drive's identity is read at bring-up, in PRE-OP/SAFE-OP where the mailbox works: CoE 0x1018:1
  (vendor id), :2 (product code), :3 (revision). A sub-index the drive aborts is taken from the
  SII, as ``config_init`` read it (pysoem's ``slave.man``, ``.id``, ``.rev``); it is kept in
  ``identity`` as hex strings with the slave's name.
"""
from __future__ import annotations

import struct
import time
import urllib.parse
from typing import Any, Callable

import drivers.profiles.cia402 as p402
from drivers.errors import DeviceError, DeviceStateError, DeviceTimeoutError, ProtocolError, TransportError
from drivers.ethercat import protocol as ecat
from drivers.ethercat.master import Frame, LinePort
from drivers.ethercat.process_image import MappedImage, MappingError, read_assignment

RECEIVE_TIMEOUT_US = 2000  # pysoem's default for receive_processdata
AL_STATE_TIMEOUT_S = 1.0  # state_check for SAFE-OP / INIT
OP_TIMEOUT_CYCLES = 1000  # SAFE-OP -> OP while cycling process data
OP_TIMEOUT_S = 2.0


def parse_url(url: str) -> tuple[str, int]:
    """Split ``ethercat://<interface>?slave=<n>`` into interface name and 1-based slave position.

    Opens nothing, so ``hil check`` can call it before any hardware is touched.

    Raises:
        ValueError: naming what is wrong and the expected form.
    """
    form = "ethercat://<interface>?slave=<position 1..>"
    parts = urllib.parse.urlsplit(url)
    if parts.scheme != "ethercat" or not parts.netloc or parts.path not in ("", "/") or parts.fragment:
        raise ValueError(f"EtherCAT URL {url!r}: expected {form}")
    query = urllib.parse.parse_qs(parts.query, keep_blank_values=True)
    unknown = sorted(set(query) - {"slave"})
    if unknown:
        raise ValueError(f"EtherCAT URL {url!r}: unknown option(s) {', '.join(unknown)}: expected {form}")
    raw = query.get("slave", ["1"])[-1]
    if not raw.isdigit() or int(raw) < 1:
        raise ValueError(f"EtherCAT URL {url!r}: slave={raw!r}: expected a position >= 1 ({form})")
    return urllib.parse.unquote(parts.netloc), int(raw)


class SlaveAccess:
    """One slave on a shared EtherCAT line, as its driver reaches it.

    The subclass sets the attributes below in its ``__init__`` (``_slave`` once ``_to_safe_op``
    has found it).
    """

    _master: Any  # pysoem's ``Master`` API
    _port: LinePort
    _slave: Any  # pysoem's ``CdefSlave`` API, None before bring-up
    _slave_index: int
    _device: str
    _last_cw: int
    _watchdog_s: float | None  # the SM watchdog to write at bring-up, s (None: the slave's own)
    _sync0_cycle_s: float  # the SYNC0 period written with dc_sync at bring-up, s
    identity: dict[str, str]  # read at bring-up (module docstring); {} before
    _image: MappedImage | None  # the drive's process image (``_read_image``), None before

    def _to_safe_op(self) -> None:
        """Claim the slave, map the line (or reconfigure this slave alone) and request SAFE-OP.

        Raises:
            TransportError: Too few slaves, or a PDO mapping without what the driver needs.
            DeviceStateError: SAFE-OP was refused, or another driver has this slave up;
                DeviceTimeoutError: not reached in time.
        """
        port = self._port
        port.claim()
        found = port.init()
        if found <= self._slave_index:
            raise TransportError(
                f"config_init found {max(found, 0)} slave(s), expected at least {self._slave_index + 1} "
                f"(slave_index {self._slave_index})",
                device=self._device,
            )
        self._slave = self._master.slaves[self._slave_index]
        what = "config_map"
        try:
            port.map()
            if not port.configured:  # mapped before this bring-up: this slave alone, with today's settings
                what = f"reconfig of slave {self._slave_index + 1}"
                port.reconfigure()
        except DeviceError:
            raise
        except Exception as err:
            raise TransportError(f"{what} failed: {type(err).__name__}: {err}", device=self._device) from err
        self._read_image()
        self._set_sm_watchdog()
        self._read_identity()
        self._sync_dc()
        self._request_al(ecat.SAFEOP_STATE)

    def _read_image(self) -> None:
        """Lay the process image out from the mapping the drive has (``drivers.ethercat.process_image``).

        Raises:
            TransportError: A mapping without what the driver needs, or an IO map of other sizes.
        """
        try:
            image = MappedImage(read_assignment(self._sdo_read, ecat.SM2_PDO_ASSIGN),
                                read_assignment(self._sdo_read, ecat.SM3_PDO_ASSIGN), self._sdo_read)
        except MappingError as err:
            raise TransportError(str(err), device=self._device) from None
        sizes = (len(self._slave.output), len(self._slave.input))
        if sizes != (image.rx_size, image.tx_size):
            raise TransportError(f"process image outputs/inputs {sizes[0]}/{sizes[1]} bytes in the IO map, expected "
                                 f"{image.rx_size}/{image.tx_size} as the drive's mapping lays it out: {image.describe()}",
                                 device=self._device)
        self._image = image

    def _read_identity(self) -> None:
        """The drive's vendor id, product code and revision (module docstring)."""
        ident = {"name": str(getattr(self._slave, "name", ""))}
        for sub, key, sii in ((1, "vendor_id", "man"), (2, "product_code", "id"), (3, "revision", "rev")):
            try:
                value = ecat.U32.unpack(self._sdo_read(ecat.OBJ_IDENTITY, sub))[0]
            except (DeviceError, struct.error):  # optional sub-index, or a short reply: the SII's
                value = int(getattr(self._slave, sii, 0))
            ident[key] = f"0x{value:08X}"
        self.identity = ident

    def _sync_dc(self) -> None:
        """SYNC0 on at ``_sync0_cycle_s`` (module docstring).

        Raises:
            TransportError: no DC on the line, or pysoem/the slave refused the registers, naming the time.
        """
        cycle_ns = round(self._sync0_cycle_s * 1e9)
        if not self._port.line.dc:
            raise TransportError(f"config_dc found no slave with distributed clocks: CSP needs SYNC0 "
                                 f"({cycle_ns} ns) on slave {self._slave_index + 1}", device=self._device)
        try:
            self._slave.dc_sync(True, cycle_ns)
        except Exception as err:  # noqa: BLE001 - pysoem raises OverflowError, WkcError
            raise TransportError(f"dc_sync(True, {cycle_ns} ns) (sync0_cycle_s) failed: {type(err).__name__}: {err}",
                                 device=self._device) from err

    def _set_sm_watchdog(self) -> None:
        """The rig's ``watchdog_s`` into the slave's process-data watchdog (before OP, where it counts).

        Raises:
            TransportError: pysoem or the slave refused it, naming the time.
        """
        if self._watchdog_s is None:
            return
        try:
            self._slave.set_watchdog("processdata", self._watchdog_s * 1000.0)
        except Exception as err:  # noqa: BLE001 - pysoem raises AttributeError, WkcError, OverflowError
            raise TransportError(f"setting the SM watchdog to {self._watchdog_s * 1000.0:g} ms (watchdog_s) failed: "
                                 f"{type(err).__name__}: {err}", device=self._device) from err

    def _go_op(self, wait_cycle: Callable[[], None]) -> int:
        # SAFE-OP ignores outputs but the slave wants valid process data before OP (pysoem example)
        _, _, counts = self._exchange(p402.CW_DISABLE_VOLTAGE, 0, wait_cycle)
        self._slave.state = ecat.OP_STATE
        self._slave.write_state()  # this slave only: the others on the line keep their state
        started = time.monotonic()
        for cycle in range(OP_TIMEOUT_CYCLES):
            _, _, counts = self._exchange(p402.CW_DISABLE_VOLTAGE, counts, wait_cycle)
            self._master.read_state()
            state = self._slave.state
            if state & ecat.STATE_ERROR:
                raise DeviceStateError(f"OP refused: {self._al_report(state)}, expected OP", device=self._device)
            if state == ecat.OP_STATE:
                self._port.expect(ecat.OP_STATE)
                return counts
            if time.monotonic() - started > OP_TIMEOUT_S:
                break
        raise DeviceTimeoutError(
            f"AL state {self._al_report(self._slave.state)} after {cycle + 1} cycles "
            f"({time.monotonic() - started:.3f} s), expected OP",
            device=self._device,
        )

    def _request_al(self, target: int) -> None:
        # this slave only (pysoem's CdefSlave.write_state/state_check): the line's others stay put
        self._master.read_state()
        slave = self._slave
        ack = ecat.STATE_ACK if slave.state & ecat.STATE_ERROR else 0
        slave.state = target | ack
        slave.write_state()
        found = slave.state_check(target, round(AL_STATE_TIMEOUT_S * 1e6))
        self._master.read_state()
        state = slave.state
        if found == target and state == target:
            self._port.expect(target)
        if found != target or state != target:
            error = DeviceTimeoutError if found != target and not state & ecat.STATE_ERROR else DeviceStateError
            raise error(
                f"AL state {self._al_report(state)} after {AL_STATE_TIMEOUT_S} s, expected {ecat.al_state_name(target)}",
                device=self._device,
            )

    def _al_report(self, state: int) -> str:
        code = self._slave.al_status
        return f"{ecat.al_state_name(state)} (AL status 0x{code:04X}: {ecat.al_status_text(code)})"

    # ----- process data -----

    def _put(self, controlword: int, counts: int) -> None:
        if self._image is None:  # laid out in _to_safe_op, before any frame
            raise DeviceStateError("process data before the process image was laid out", device=self._device)
        try:
            self._slave.output = self._image.pack(controlword, counts)
        except struct.error as err:
            raise ValueError(f"outputs controlword={controlword!r}, target={counts!r} counts: {err}") from None
        self._port.send()
        self._last_cw = controlword

    def _exchange(self, controlword: int, counts: int, wait_cycle: Callable[[], None]) -> tuple[Frame | None, int, int]:
        self._put(controlword, counts)
        wait_cycle()
        frame = self._port.receive(RECEIVE_TIMEOUT_US)
        try:
            statusword, position = self._image.unpack(self._slave.input)  # type: ignore[union-attr]
        except (struct.error, ValueError) as err:
            raise ProtocolError(f"inputs {self._slave.input.hex(' ')}: {err}", device=self._device) from err
        return frame, statusword, position

    def _check_frame(self, frame: Frame | None) -> int:
        """One frame's working counter if this slave was in it as expected; raises otherwise."""
        if frame is None:
            raise self._wkc_error(ecat.NO_FRAME, self._port.line.expected_wkc)
        wkc, frames = frame.wkc, frame.frames
        if wkc == frame.expected[self._slave_index] * frames:  # the per-tick path: one comparison
            return wkc // frames
        if not self._port.accounts_for(frame):
            raise self._wkc_error(wkc, self._port.expected_wkc(frame), frames)
        return wkc // frames if wkc >= 0 else wkc

    def _wkc_error(self, wkc: int, expected: int, frames: int = 1) -> DeviceError:
        message = f"working counter {wkc}, expected {expected}"
        if frames > 1:
            message += f" ({frames} frames collected at once)"
        try:
            self._master.read_state()
            state = self._slave.state
        except Exception:  # diagnosis only; the working counter is the error
            state = ecat.NONE_STATE
        if state == ecat.OP_STATE or state == ecat.NONE_STATE:
            lost = "no frame came back" if wkc == ecat.NO_FRAME else "slave does not answer"
            return TransportError(f"{message}: {lost}", device=self._device)
        return DeviceStateError(f"{message}: slave {self._slave_index + 1} in {self._al_report(state)}", device=self._device)

    # ----- mailbox -----

    def _sdo_read(self, index: int, subindex: int = 0) -> bytes:
        try:
            return bytes(self._slave.sdo_read(index, subindex))
        except Exception as err:
            raise self._sdo_error("read", index, subindex, err) from err

    def _sdo_write(self, index: int, subindex: int, data: bytes, slave: Any = None) -> None:
        try:
            (self._slave if slave is None else slave).sdo_write(index, subindex, data)
        except Exception as err:
            raise self._sdo_error("write", index, subindex, err) from err

    def _sdo_error(self, op: str, index: int, subindex: int, err: Exception) -> DeviceError:
        where = f"SDO {op} 0x{index:04X}:{subindex:02X}"
        abort = getattr(err, "abort_code", None)
        if abort is not None:
            return DeviceError(f"{where} aborted with 0x{abort:08X} ({ecat.sdo_abort_text(abort)})", device=self._device)
        if hasattr(err, "wkc"):
            return DeviceTimeoutError(f"{where}: no reply (working counter {err.wkc})", device=self._device)
        return TransportError(f"{where}: {type(err).__name__}: {err}", device=self._device)
