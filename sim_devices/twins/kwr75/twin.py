"""Device side of the Kunwei KWR75 serial protocol, served over a pseudo-terminal or a byte pipe.

Two endpoints (docs/architecture.md, "Twins at the wire"). ``endpoint="pty"`` (real time): the driver opens
``port_path`` (the pty slave) as it would ``/dev/ttyUSB0``; the twin holds the master.
``endpoint="pipe"`` (lockstep): ``open()`` makes an in-process ``sim_devices.transports.byte_pipe`` and
``client()`` hands the driver its end, a pyserial-compatible port on which every byte the twin
writes is readable at once and every byte the driver writes is read by the next ``service()``:
no pty, no select, no waiting. The simulation calls ``emit()`` once per 1 ms of simulated time
and ``service()`` whenever it likes, so the twin has no clock or thread of its own and runs the
same in lockstep and in real time. It shares only ``drivers.kwr75.protocol`` with the driver.

Reproduced from the manual: 28-byte frames in kgf and kgf*m with a static offset (the sensor
has no tare), 0x48 stream / 0x43 stop / 0x49 single-shot commands, no reply to the first
0x49 after power-up, and send-only behaviour when wired to an RS-485 receiver. A full pty
buffer loses bytes, as a UART overrun would.

Decisions taken here:

* The endpoint changes only the transport: commands, frames, ``sim_*`` controls and the byte
  counters are the same code for both, so the same emits give byte-identical streams (tested).
* The pipe holds ``byte_pipe.PIPE_CAPACITY_BYTES`` (4096) unread bytes toward the driver; the
  twin's end writes what fits and the rest counts in ``sim_overrun_bytes``, as a full pty does.
  The pty accepts more before it is full (about 20 KiB), so the two agree on the stream only
  while the driver keeps reading, which is how a rig runs.
* ``port_path`` of a pipe is the descriptive ``"pipe:kwr75"``: there is nothing to open by name,
  the driver gets its port from ``client()``. ``client()`` on a pty twin and ``master_fd`` on a
  pipe twin raise, naming what to use instead.
* A driver closing its pipe end is a port being closed, not a fault of the twin: ``service()``
  still acts on the bytes it wrote before closing (its stop command, as the pty master reads
  them), frames emitted meanwhile are lost (``sim_overrun_bytes``), and the next ``client()``
  makes a fresh pipe while the twin keeps its state, as re-opening the pty does.
* ``close()`` closes only the twin's end; the driver's end then raises
  ``byte_pipe.PeerClosedError`` (a ``serial.SerialException``) once it has read what was sent.
* ``emit`` converts the wrench to the frame's kgf values at once (``w / g + offset``, the order
  of operations it always had) and keeps those for the next frame sent, a streamed one or a
  0x49 reply: one step per sensor period instead of a tuple of floats converted again when
  sending. So the wrench's values are numbers (``float``, ``int``, numpy floats), not strings
  that ``float()`` would parse, and ``offset_kgf`` applies from the next ``emit`` on.
* ``_send_frame`` packs with ``protocol.FRAME_STRUCT`` directly, without ``encode_frame``'s
  checks (its code and six values are the twin's own); a value beyond float32 goes to
  ``encode_frame``, which raises its ``ValueError`` naming the wrench, as before.
"""
from __future__ import annotations

import math
import struct
from collections import deque
from collections.abc import Sequence

from drivers.kwr75 import protocol
from sim_devices.transports.serial_end import ENDPOINTS, SerialEnd, SerialTwin

DEFAULT_OFFSET_KGF: tuple[float, ...] = (0.15, -0.12, 0.40, 0.006, -0.004, 0.002)
"""Static offset of an unloaded sensor: Fx Fy Fz in kgf, Mx My Mz in kgf*m (a few hundred grams)."""

SIM_COMMAND_LOG_LEN = 64
"""Commands remembered in ``sim_commands`` (newest last)."""

PIPE_PORT_NAME = "pipe:kwr75"
"""``port_path`` and ``port`` of the pipe endpoint: a description, nothing to open."""

_MAX_CMD_LEN = max(len(c) for c in protocol.COMMANDS)
# bound once: the frame path runs 1000 times a second
_pack_frame = protocol.FRAME_STRUCT.pack
_KGF_TO_N = protocol.KGF_TO_N
_CODE_STREAM = protocol.CODE_STREAM
_ID_BYTE = protocol.ID_BYTE
_TERMINATOR = protocol.TERMINATOR
_FRAME_LEN = protocol.FRAME_LEN


class Kwr75Twin(SerialTwin):
    """A KWR75 on a pty or a byte pipe: streams frames of the simulated wrench, obeys the serial commands."""

    def __init__(self, *, offset_kgf: Sequence[float] = DEFAULT_OFFSET_KGF, send_only: bool = False,
                 endpoint: str = "pty") -> None:
        """Configure the twin; ``open()`` creates the pty or the pipe.

        Args:
            offset_kgf: static offset added to every frame: Fx Fy Fz in kgf, Mx My Mz in kgf*m.
            send_only: RS-485 wiring: ignore every command and stream from ``open()`` on.
            endpoint: ``"pty"`` (a pseudo-terminal, for real time) or ``"pipe"`` (an in-process
                byte pipe, for lockstep; the driver's port comes from ``client()``).

        Raises:
            ValueError: unless offset_kgf is six finite numbers and endpoint one of ENDPOINTS.
        """
        offset = tuple(float(v) for v in offset_kgf)
        if len(offset) != 6 or not all(math.isfinite(v) for v in offset):
            raise ValueError(f"offset_kgf = {tuple(offset_kgf)!r}: expected six finite numbers (kgf, kgf*m)")
        self._port = SerialEnd(endpoint, PIPE_PORT_NAME, "Kwr75Twin", "Kwr75Driver.from_url")
        self.offset_kgf = offset
        self.send_only = bool(send_only)
        self.endpoint = endpoint
        self._cmd = bytearray()
        self._streaming = False
        self._once_armed = False
        # what a zero wrench sends, until the first emit (the formula's -0.0 + 0.0 included)
        self._last_kgf: tuple[float, ...] = tuple(0.0 / _KGF_TO_N + o for o in offset)
        self._drop = 0
        self._corrupt_next = False
        self.sim_frames_sent = 0
        self.sim_bytes_sent = 0
        self.sim_overrun_bytes = 0
        self.sim_bytes_received = 0
        self.sim_commands: deque[bytes] = deque(maxlen=SIM_COMMAND_LOG_LEN)

    # -- lifecycle ---------------------------------------------------------------------------

    def open(self) -> None:
        """Create the pty or the pipe (a power-up: not streaming, 0x49 quirk re-armed).

        Raises:
            RuntimeError: if the twin is already open.
            OSError: if no pty can be created.
        """
        self._port.open()
        self._power_up()

    def _power_up(self) -> None:
        self._cmd.clear()
        self._streaming = self.send_only
        self._once_armed = False

    def close(self) -> None:
        """Close both pty ends, or the twin's end of the pipe; calling it again does nothing."""
        self._streaming = False
        self._port.close()

    @property
    def streaming(self) -> bool:
        """True while the twin sends a frame on every ``emit()``."""
        return self._streaming

    # -- device behaviour --------------------------------------------------------------------

    def service(self) -> None:
        """Read and act on the commands the driver wrote; never blocks.

        Partial commands are kept for the next call; bytes that cannot start a command are
        ignored, as the device ignores line noise.

        Raises:
            RuntimeError: if the twin is not open.
        """
        port = self._port
        if not port.is_open:
            self._check_open()  # raises
        # ``_receive`` inlined: this runs 1000 times a second, nearly always with nothing new
        data = port.receive()
        if data:
            self.sim_bytes_received += len(data)
            self._cmd += data
        buf = self._cmd
        while buf:
            head = bytes(buf[:_MAX_CMD_LEN])
            if head in protocol.COMMANDS:
                del buf[:_MAX_CMD_LEN]
                self.sim_commands.append(head)
                if not self.send_only:
                    self._execute(head)
            elif len(head) < _MAX_CMD_LEN and any(c.startswith(head) for c in protocol.COMMANDS):
                break
            else:
                del buf[:1]

    def emit(self, wrench_N_Nm: Sequence[float]) -> None:
        """One sensor period (1 ms of simulated time): send a frame if streaming.

        The frame carries the wrench converted to kgf and kgf*m plus the static offset. What
        does not fit into the pty or pipe buffer is lost and counted in ``sim_overrun_bytes``.

        Args:
            wrench_N_Nm: Fx Fy Fz in N, Mx My Mz in N*m.

        Raises:
            ValueError: unless six values are given.
            RuntimeError: if the twin is not open.
        """
        if not self._port.is_open:  # checked inline: this runs 1000 times a second
            self._check_open()  # raises
        try:
            a, b, c, d, e, f = wrench_N_Nm
        except ValueError:
            raise ValueError(f"wrench has {len(wrench_N_Nm)} values: expected 6 (Fx Fy Fz Mx My Mz)") from None
        g = _KGF_TO_N
        oa, ob, oc, od, oe, of = self.offset_kgf
        self._last_kgf = (a / g + oa, b / g + ob, c / g + oc, d / g + od, e / g + oe, f / g + of)
        if not self._streaming:
            return
        if self._drop:
            self._drop -= 1
            return
        self._send_frame(_CODE_STREAM)

    # -- test controls -----------------------------------------------------------------------

    def sim_inject(self, raw: bytes) -> None:
        """Write raw bytes (garbage, partial frames) into the stream now."""
        self._check_open()
        self._write(bytes(raw))

    def sim_drop_frames(self, n: int) -> None:
        """Send nothing on the next ``n`` streamed periods (a sensor hiccup)."""
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise ValueError(f"n = {n!r}: expected an integer >= 0")
        self._drop += n

    def sim_corrupt_next_frame(self) -> None:
        """Make the next frame sent carry NaN in Fx (markers intact)."""
        self._corrupt_next = True

    # -- internals ---------------------------------------------------------------------------

    def _receive(self) -> None:
        """Move every command byte waiting on the transport into ``_cmd``."""
        data = self._port.receive()
        self.sim_bytes_received += len(data)
        self._cmd += data

    def _execute(self, cmd: bytes) -> None:
        if cmd == protocol.CMD_START:
            self._streaming = True
        elif cmd == protocol.CMD_STOP:
            self._streaming = False
        elif cmd == protocol.CMD_ONCE:
            # Manual 4.4: the internal refresh starts on the first 0x49 after power-up,
            # replies only from the second one on.
            if self._once_armed:
                self._send_frame(protocol.CODE_ONCE)
            self._once_armed = True

    def _send_frame(self, code: int) -> None:
        fx, fy, fz, mx, my, mz = self._last_kgf
        if self._corrupt_next:
            fx = math.nan
            self._corrupt_next = False
        try:
            frame = _pack_frame(code, _ID_BYTE, fx, fy, fz, mx, my, mz, _TERMINATOR)
        except (OverflowError, struct.error):
            protocol.encode_frame((fx, fy, fz, mx, my, mz), code)  # raises its ValueError naming the wrench
            raise
        n = self._port.write(frame)
        self.sim_bytes_sent += n
        if n == _FRAME_LEN:
            self.sim_frames_sent += 1
        else:
            self.sim_overrun_bytes += _FRAME_LEN - n

    def _write(self, data: bytes) -> int:
        n = self._port.write(data)
        self.sim_bytes_sent += n
        self.sim_overrun_bytes += len(data) - n
        return n

    def _check_open(self) -> None:
        self._port.check_open()
