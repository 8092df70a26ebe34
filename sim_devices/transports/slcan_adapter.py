"""A USB-CAN adapter of the SLCAN (Lawicel) kind, on a pseudo-terminal, for the twins in real time.

In real-time simulation the twins live in the world process and the drivers in the control
process. The driver reaches them as it would through a USB-CAN adapter: it opens python-can's
``slcan`` interface on ``port_path`` (``can://slcan/dev/pts/N?bitrate=1000000&node=2``). This
adapter holds the pty master, speaks the SLCAN ASCII protocol there, and forwards frames between
the pty and its in-process bus: a channel of ``drivers.cia402.channels.InProcessBus`` shared with
the twins (python-can's ``virtual`` works too), with ``receive_own_messages`` off (else every frame
from the pty would come straight back). The world calls ``service()`` (non-blocking) each step;
the adapter has no thread or clock of its own.

The protocol, as python-can's ``can.interfaces.slcan`` client (4.x) uses it. Every command ends
with CR (0x0D); the adapter answers CR for OK and BEL (0x07) for an error, ``z`` CR / ``Z`` CR for a
transmitted standard / extended frame (Lawicel CAN232/CANUSB):

======================  ==================================================================
``O`` / ``L``           open the channel / open it listen-only (BEL when already open)
``C``                   close the channel (BEL when already closed)
``S0`` .. ``S9``        bitrate 10k 20k 50k 100k 125k 250k 500k 750k 1M 83.3k (closed only)
``sBBBB``               bitrate from SJA1000 BTR0/BTR1 at python-can's 8 MHz CAN clock (closed only)
``tIIILDD..``           standard data frame: 3 hex id, DLC digit, 2 hex per byte (open only)
``TIIIIIIIILDD..``      extended data frame, 8 hex id
``rIIIL`` / ``RIIIIIIIIL``  remote frames
``F``                   status flags ``Fxx`` (open only; reading clears them)
``V`` / ``N``           version ``Vhhss`` / serial number ``Nxxxx``
``Z0`` / ``Z1``         time stamps off / on (closed only): 4 hex digits of ms (0..59999) appended
======================  ==================================================================

At open, python-can writes (without reading any answer): with ``bitrate``, ``C`` (from
``set_bitrate``), ``S8``, an empty line (its "no data bitrate" code), ``O`` (``set_bitrate``'s
reopen), then ``O`` again (``__init__``); without it, only ``O``. So this adapter answers BEL, CR,
nothing, CR, BEL, and ends open. Its ``shutdown`` writes ``C``. python-can never sends ``Z``: it
stamps every received frame itself with ``time.time()``; ``Z1`` is served for other clients. Every
answer line that is not a frame is one ``recv`` returning None for python-can
(``drivers.transport`` drains past them).

Decisions taken here:

* The bitrate table is python-can's (``S7`` = 750 kbit/s, ``S9`` = 83.3 kbit/s; Lawicel's own
  manual has S7 = 800 kbit/s and no S9): this adapter serves that client.
* ``bitrate`` is the simulated network's. Opening at another bitrate is refused with BEL and a
  logged warning naming both (a real adapter would open and see only error frames: either way no
  frame passes). Until an ``S``/``s`` command the adapter is set to the network's bitrate, as an
  adapter set up once and stored.
* An empty line is no command and gets no answer (python-can sends one after ``S8``). Commands this
  adapter does not serve (``M``/``m`` acceptance filters, CAN FD ``d``/``D``/``b``/``B``/``Y``,
  register access, auto-poll) get BEL, so a client relying on them learns it; frames that break the
  format (length, hex, id range, DLC > 8) get BEL too. LF bytes are ignored (CR LF terminals).
* Bus frames arrive at the pty only while the channel is open; frames while closed are dropped.
  Error frames and CAN FD frames on the bus have no SLCAN form here and are dropped and counted.
* What the pty cannot take at once waits in an output buffer of ``MAX_PENDING_BYTES``; frames
  beyond it are dropped and set the data-overrun flag (``F`` bit 3), as an adapter's full USB FIFO;
  answers are never dropped. A frame the bus refuses sets the TX-full flag (bit 1) and gets BEL.
* The pty slave stays open in the adapter, so the master never reads EIO while no client has the
  port open (a client opening it later finds only what the adapter sent while open).
"""
from __future__ import annotations

import logging
import os
import re
from collections import deque
from types import TracebackType
from typing import Final

import can
from sim_devices.transports.pty import open_raw_pty, read_available

log = logging.getLogger(__name__)

OK: Final = b"\r"
ERROR: Final = b"\a"
#: python-can's ``slcanBus._BITRATES``, inverted
BITRATE_COMMANDS: Final[dict[str, int]] = {
    "S0": 10_000, "S1": 20_000, "S2": 50_000, "S3": 100_000, "S4": 125_000,
    "S5": 250_000, "S6": 500_000, "S7": 750_000, "S8": 1_000_000, "S9": 83_300,
}
CAN_CLOCK_HZ: Final = 8_000_000  # python-can's slcan BitTiming clock (an SJA1000 with a 16 MHz crystal)
HARDWARE_VERSION: Final = 1
SOFTWARE_VERSION: Final = 0
FLAG_TX_FULL: Final = 0x02
FLAG_DATA_OVERRUN: Final = 0x08
MAX_PENDING_BYTES: Final = 65536  # output buffer towards the pty (about 2700 frames)
MAX_LINE_BYTES: Final = 64  # longer lines without CR are line noise: dropped with BEL
MAX_FRAMES_PER_SERVICE: Final = 4096  # from the bus per service(): a flooding twin cannot hold the world
SIM_COMMAND_LOG_LEN: Final = 64
TIMESTAMP_WRAP_MS: Final = 60_000  # Lawicel time stamps count ms modulo one minute

_FRAME = {  # command letter -> (id hex digits, extended, remote)
    "t": (3, False, False), "T": (8, True, False), "r": (3, False, True), "R": (8, True, True),
}
_HEX = re.compile(r"[0-9A-Fa-f]*")


def btr_bitrate(btr0: int, btr1: int) -> float:
    """The bitrate of SJA1000 bus timing registers at python-can's 8 MHz CAN clock, bit/s.

    Args:
        btr0: SJW (bits 7-6) and BRP (bits 5-0).
        btr1: SAM (bit 7), TSEG2 (bits 6-4), TSEG1 (bits 3-0).

    Returns:
        CAN_CLOCK_HZ / ((BRP + 1) * (1 + TSEG1 + 1 + TSEG2 + 1)).
    """
    brp = (btr0 & 0x3F) + 1
    tseg1 = (btr1 & 0x0F) + 1
    tseg2 = ((btr1 >> 4) & 0x07) + 1
    return CAN_CLOCK_HZ / (brp * (1 + tseg1 + tseg2))


def encode_frame(msg: can.Message, *, timestamp_ms: int | None = None) -> bytes | None:
    """The SLCAN line of a classic CAN frame (with CR), or None for frames SLCAN cannot carry here.

    Args:
        msg: The frame.
        timestamp_ms: Appended as 4 hex digits when given (``Z1``), ms modulo 60000.

    Returns:
        ``t``/``T``/``r``/``R`` line, or None for error frames and CAN FD frames.
    """
    if msg.is_error_frame or msg.is_fd:
        return None
    if msg.is_remote_frame:
        head = f"R{msg.arbitration_id:08X}" if msg.is_extended_id else f"r{msg.arbitration_id:03X}"
        line = f"{head}{msg.dlc:d}"
    else:
        head = f"T{msg.arbitration_id:08X}" if msg.is_extended_id else f"t{msg.arbitration_id:03X}"
        line = f"{head}{len(msg.data):d}{bytes(msg.data).hex().upper()}"
    if timestamp_ms is not None:
        line += f"{timestamp_ms % TIMESTAMP_WRAP_MS:04X}"
    return line.encode("ascii") + OK


def decode_frame(line: str) -> can.Message:
    """The frame of a ``t``/``T``/``r``/``R`` line (without its CR).

    Args:
        line: The command line.

    Returns:
        The frame.

    Raises:
        ValueError: The line breaks the format, naming what is wrong.
    """
    kind = _FRAME.get(line[:1])
    if kind is None:
        raise ValueError(f"{line!r}: not a frame command (expected t, T, r or R)")
    id_len, extended, remote = kind
    head = line[1:1 + id_len]
    dlc_char = line[1 + id_len:2 + id_len]
    if len(head) != id_len or not _HEX.fullmatch(head) or not dlc_char.isdigit():
        raise ValueError(f"{line!r}: expected {line[0]} + {id_len} hex digits of id + a DLC digit")
    can_id, dlc = int(head, 16), int(dlc_char)
    if can_id > (0x1FFFFFFF if extended else 0x7FF):
        raise ValueError(f"{line!r}: id 0x{can_id:X} beyond {'29' if extended else '11'} bits")
    if dlc > 8:
        raise ValueError(f"{line!r}: DLC {dlc}: expected 0..8")
    rest = line[2 + id_len:]
    if remote:
        if rest:
            raise ValueError(f"{line!r}: a remote frame carries no data")
        return can.Message(arbitration_id=can_id, is_extended_id=extended, is_remote_frame=True, dlc=dlc)
    if len(rest) != 2 * dlc or not _HEX.fullmatch(rest):
        raise ValueError(f"{line!r}: expected {2 * dlc} hex digits of data for DLC {dlc}")
    return can.Message(arbitration_id=can_id, is_extended_id=extended, data=bytes.fromhex(rest))


class SlcanAdapter:
    """An SLCAN adapter on a pty, bridging a client (python-can ``slcan``) and an in-process bus."""

    def __init__(self, bus: can.BusABC, *, bitrate: int = 1_000_000, serial_number: str = "HIL0") -> None:
        """Open the pty (raw mode, non-blocking master); the channel is closed until the client opens it.

        Args:
            bus: The adapter's side of the twins' bus (owned: ``close`` shuts it down), e.g.
                ``InProcessBus(channel=..., receive_own_messages=False)`` (``drivers.cia402.channels``).
            bitrate: The simulated network's bitrate, bit/s (one of ``BITRATE_COMMANDS``' values).
            serial_number: Four letters or digits, answered to ``N``.

        Raises:
            ValueError: A bus that receives its own frames, an unknown bitrate, a bad serial number.
            OSError: No pty can be created.
        """
        if getattr(bus, "receive_own_messages", False):
            raise ValueError("bus receives its own messages: every frame from the pty would come back to it; "
                             "expected a bus with receive_own_messages=False")
        if bitrate not in BITRATE_COMMANDS.values():
            raise ValueError(f"bitrate = {bitrate!r} bit/s: expected one of "
                             f"{', '.join(str(v) for v in sorted(BITRATE_COMMANDS.values()))}")
        if not (isinstance(serial_number, str) and len(serial_number) == 4 and serial_number.isalnum()
                and serial_number.isascii()):
            raise ValueError(f"serial_number = {serial_number!r}: expected 4 ASCII letters or digits")
        self.bitrate = int(bitrate)
        self.serial_number = serial_number
        master, slave, path = open_raw_pty()
        self._bus: can.BusABC | None = bus
        self._master, self._slave, self._port_path = master, slave, path
        self._in = bytearray()
        self._out = bytearray()
        self._discarding = False  # inside an over-long line, until its CR
        self._open = False
        self._listen_only = False
        self._set_bitrate: float = self.bitrate
        self._timestamps = False
        self._flags = 0
        self.sim_commands: deque[bytes] = deque(maxlen=SIM_COMMAND_LOG_LEN)  # non-frame command lines
        self.sim_errors = 0  # BEL answers
        self.sim_frames_to_bus = 0
        self.sim_frames_to_host = 0
        self.sim_frames_dropped = 0  # bus frames not delivered: closed channel, no SLCAN form, overrun
        self.sim_overruns = 0

    # ----- lifecycle -----

    @property
    def port_path(self) -> str:
        """The pty slave the client opens (``/dev/pts/N``).

        Raises:
            RuntimeError: The adapter is closed.
        """
        self._check()
        return self._port_path

    @property
    def master_fd(self) -> int:
        """The pty master, for ``select()`` on the client's commands.

        Raises:
            RuntimeError: The adapter is closed.
        """
        self._check()
        return self._master

    @property
    def is_open(self) -> bool:
        """The client has opened the CAN channel (``O`` or ``L``)."""
        return self._open

    def close(self) -> None:
        """Close the pty and shut the bus down. Idempotent."""
        master, slave, bus = self._master, self._slave, self._bus
        self._master = self._slave = -1
        self._bus = None
        self._open = False
        for fd in (master, slave):
            if fd >= 0:
                os.close(fd)
        if bus is not None:
            bus.shutdown()

    def __enter__(self) -> SlcanAdapter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def sim_line_noise(self, data: bytes) -> None:
        """Put ``data`` on the line to the client as it is, after what is pending (noise on a USB-serial lead)."""
        self._out += data
        self._flush()

    # ----- the world's call -----

    def service(self) -> None:
        """Handle the client's commands, forward the bus's frames to the pty; never blocks.

        Raises:
            RuntimeError: The adapter is closed.
        """
        bus = self._check()
        self._flush()
        self._in += read_available(self._master)
        self._commands(bus)
        for _ in range(MAX_FRAMES_PER_SERVICE):
            msg = bus.recv(timeout=0)
            if msg is None:
                break
            self._to_host(msg)
        self._flush()

    # ----- commands -----

    def _commands(self, bus: can.BusABC) -> None:
        buf = self._in
        while True:
            end = buf.find(b"\r")
            if end < 0:
                if len(buf) > MAX_LINE_BYTES:
                    buf.clear()
                    if not self._discarding:
                        self._discarding = True
                        self._error("line noise: no CR within %d bytes", MAX_LINE_BYTES)
                return
            raw = bytes(buf[:end]).replace(b"\n", b"")
            del buf[:end + 1]
            if self._discarding:
                self._discarding = False  # the tail of the over-long line
                continue
            if len(raw) > MAX_LINE_BYTES:
                self._error("line of %d bytes: longer than any command", len(raw))
                continue
            try:
                line = raw.decode("ascii")
            except UnicodeDecodeError:
                self._error("non-ASCII bytes in %r", raw)
                continue
            self._command(line, bus)

    def _command(self, line: str, bus: can.BusABC) -> None:
        if line[:1] in _FRAME:
            self._frame_command(line, bus)
            return
        self.sim_commands.append(line.encode("ascii"))
        if line == "":
            return  # python-can's "no data bitrate" code after S8: no command, no answer
        if line in ("O", "L"):
            if self._open:
                self._error("%s: the channel is already open", line)
            elif self._set_bitrate != self.bitrate:
                log.warning("SLCAN adapter %s: open at %s bit/s refused: the network runs at %d bit/s",
                            self._port_path, f"{self._set_bitrate:.0f}", self.bitrate)
                self._error("%s: bitrate mismatch", line)
            else:
                self._open, self._listen_only = True, line == "L"
                self._answer(OK)
        elif line == "C":
            if not self._open:
                self._error("C: the channel is already closed")
            else:
                self._open = self._listen_only = False
                self._answer(OK)
        elif line in BITRATE_COMMANDS:
            if self._closed_only(line):
                self._set_bitrate = BITRATE_COMMANDS[line]
                self._answer(OK)
        elif line[:1] == "s" and len(line) == 5 and _HEX.fullmatch(line[1:]):
            if self._closed_only(line):
                self._set_bitrate = btr_bitrate(int(line[1:3], 16), int(line[3:5], 16))
                self._answer(OK)
        elif line in ("Z0", "Z1"):
            if self._closed_only(line):
                self._timestamps = line == "Z1"
                self._answer(OK)
        elif line == "F":
            if not self._open:
                self._error("F: the channel is closed")
            else:
                self._answer(f"F{self._flags:02X}".encode("ascii") + OK)
                self._flags = 0
        elif line == "V":
            self._answer(f"V{HARDWARE_VERSION:02d}{SOFTWARE_VERSION:02d}".encode("ascii") + OK)
        elif line == "N":
            self._answer(f"N{self.serial_number}".encode("ascii") + OK)
        else:
            self._error("%r: a command this adapter does not serve", line)

    def _closed_only(self, line: str) -> bool:
        """True while the channel is closed; BEL otherwise (settings change only then)."""
        if self._open:
            self._error("%s: only while the channel is closed", line)
            return False
        return True

    def _frame_command(self, line: str, bus: can.BusABC) -> None:
        if not self._open or self._listen_only:
            self._error("%s: the channel is %s", line[:1], "listen-only" if self._open else "closed")
            return
        try:
            msg = decode_frame(line)
        except ValueError as err:
            self._error("%s", err)
            return
        try:
            bus.send(msg)
        except can.CanError as err:
            self._flags |= FLAG_TX_FULL
            self._error("the bus refused %s: %s", line, err)
            return
        self.sim_frames_to_bus += 1
        self._answer(b"Z\r" if msg.is_extended_id else b"z\r")

    # ----- output -----

    def _to_host(self, msg: can.Message) -> None:
        if not self._open:
            self.sim_frames_dropped += 1  # a closed channel receives nothing
            return
        stamp = int(msg.timestamp * 1000) if self._timestamps else None
        line = encode_frame(msg, timestamp_ms=stamp)
        if line is None:
            self.sim_frames_dropped += 1
            return
        if len(self._out) + len(line) > MAX_PENDING_BYTES:
            self._flags |= FLAG_DATA_OVERRUN
            self.sim_overruns += 1
            self.sim_frames_dropped += 1
            return
        self._out += line
        self.sim_frames_to_host += 1

    def _answer(self, data: bytes) -> None:
        self._out += data

    def _error(self, why: str, *args: object) -> None:
        log.debug("SLCAN adapter: BEL: " + why, *args)
        self.sim_errors += 1
        self._out += ERROR

    def _flush(self) -> None:
        out = self._out
        while out:
            try:
                n = os.write(self._master, out)
            except BlockingIOError:
                return
            del out[:n]

    def _check(self) -> can.BusABC:
        """The bus, while open.

        Raises:
            RuntimeError: The adapter is closed.
        """
        if self._master < 0 or self._bus is None:
            raise RuntimeError("SlcanAdapter is closed: open a new one")
        return self._bus
