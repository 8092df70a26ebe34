"""Driver for the Kunwei KWR75 six-axis F/T sensor over an injected serial transport.

The transport is pyserial-like and the driver uses only ``in_waiting``, ``read(n)``,
``write(b)`` and ``close()`` on it, so the runtime can wrap it (lockstep mode) or swap it for
the twin's pty. ``poll()`` never blocks: it reads what the OS has buffered, parses it and
returns the newest frame, converted to N and N*m, offset included: the sensor has no tare
command, and zeroing is conditioning (``hil.runtime.condition``), done once for every sensor kind.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

from drivers.errors import DeviceStateError, DeviceTimeoutError, TransportError
from drivers.kwr75 import protocol
from drivers.serial_url import baudrate_option, split_serial_url

STALE_AFTER_S = 0.05
"""Default watchdog: 50 frame periods at the sensor's 1 kHz without a frame is a fault."""
MAX_READ_BYTES = 65536
"""Largest read per poll; the rest waits for the next poll (about 2.3 s of stream)."""
URL_FORMS = ("serial:///dev/ttyUSB0?baudrate=460800, a plain device path such as /dev/ttyUSB0, or a pyserial URL "
             "(loop://, socket://host:port, spy://..., rfc2217://host:port)")
_URL_OPTIONS = ("baudrate",)
_KGF_TO_N = protocol.KGF_TO_N  # bound once: poll runs every tick

Wrench = tuple[float, float, float, float, float, float]


class SerialLike(Protocol):
    """The part of ``serial.Serial`` the driver uses."""

    @property
    def in_waiting(self) -> int: ...

    def read(self, size: int = 1) -> bytes: ...

    def write(self, data: bytes, /) -> int | None: ...

    def close(self) -> None: ...


# built every tick: not frozen, whose __init__ costs ~1-3 µs more through object.__setattr__;
# treat as immutable
@dataclass(slots=True)
class FtSample:
    """The newest frame of one poll.

    Attributes:
        seq: frames received so far, this one included.
        wrench: Fx Fy Fz in N, Mx My Mz in N*m, as the sensor sends them (offset included).
        t_rx_s: the ``now_s`` of the poll that received it, s.
        frames: frames received in that poll (more than one means older ones were skipped).
    """

    seq: int
    wrench: Wrench
    t_rx_s: float
    frames: int


class Kwr75Driver:
    """Streams wrenches from a KWR75.

    Example::

        ft = Kwr75Driver.from_url("serial:///dev/ttyUSB0?baudrate=460800", model="B")
        ft.start()
        sample = ft.poll(now_s)   # once per control tick
        ft.close()
    """

    def __init__(
        self,
        transport: SerialLike,
        *,
        model: str = "B",
        device: str = "ft",
        stale_after_s: float = STALE_AFTER_S,
    ) -> None:
        """Wrap an open transport; nothing is sent until ``start()``.

        Args:
            transport: pyserial-like, already open, reads must not block.
            model: KWR75 model letter "A" to "F"; sets the overload limits for rejecting frames.
            device: the device's name in error messages.
            stale_after_s: raise DeviceTimeoutError when no frame came for longer than this, s.

        Raises:
            ValueError: for an unknown model or a non-positive or non-finite stale_after_s.
        """
        if not (isinstance(stale_after_s, (int, float)) and math.isfinite(stale_after_s) and stale_after_s > 0):
            raise ValueError(f"stale_after_s = {stale_after_s!r}: expected a finite number of seconds > 0")
        self._parser = protocol.FrameParser(model)
        self._transport = transport
        self.model = model
        self.device = device
        self.stale_after_s = float(stale_after_s)
        self._closed = False
        self._watching = False
        self._ref_s: float | None = None
        self.bytes_sent = 0

    @classmethod
    def from_url(cls, url: str, **settings: Any) -> Kwr75Driver:
        """Open the serial port named by a URL (``drivers.transport.open_serial``) and build a driver on it.

        Args:
            url: ``serial:///dev/ttyUSB0?baudrate=460800``, a plain device path, or a pyserial URL
                (``loop://``, ``socket://host:port``, ``spy://...``, ``rfc2217://host:port``). The only
                query option of ``serial://`` is ``baudrate`` (default 460800, the sensor's fixed rate).
            **settings: keyword arguments of the constructor (model, device, stale_after_s).

        Returns:
            A driver on a non-blocking port.

        Raises:
            ValueError: for another scheme, a host part, an unknown or repeated option, or a
                bad baud rate; the message gives the expected URL form.
            TransportError: if the port cannot be opened.
        """
        target, baudrate = parse_url(url)
        # imported here so protocol users and tests need neither pyserial nor python-can
        from drivers.transport import open_serial

        port = open_serial(target, device=settings.get("device", "ft"), baudrate=baudrate, timeout=0)
        try:
            return cls(port, **settings)
        except BaseException:
            port.close()
            raise

    @property
    def transport(self) -> SerialLike:
        """The transport the driver reads and writes."""
        return self._transport

    @property
    def closed(self) -> bool:
        """True after ``close()``."""
        return self._closed

    def start(self, now_s: float | None = None) -> None:
        """Send the stream command and arm the watchdog.

        Args:
            now_s: the time the watchdog counts from, s; None means the next poll's ``now_s``.

        Raises:
            DeviceStateError: if the driver is closed.
            TransportError: if the write fails.
        """
        self._write(protocol.CMD_START)
        self._watching = True
        self._ref_s = now_s

    def stop(self) -> None:
        """Send the stop command and disarm the watchdog (frames in flight still parse).

        Raises:
            DeviceStateError: if the driver is closed.
            TransportError: if the write fails.
        """
        self._write(protocol.CMD_STOP)
        self._watching = False

    def request_once(self) -> None:
        """Ask for a single frame (code 0x49). The first request after power-up gets no reply.

        Raises:
            DeviceStateError: if the driver is closed.
            TransportError: if the write fails.
        """
        self._write(protocol.CMD_ONCE)

    def close(self) -> None:
        """Stop the stream and close the transport; calling it again does nothing.

        A stop command that cannot be written (port already gone) does not make close fail.

        Raises:
            TransportError: if closing the transport itself fails.
        """
        if self._closed:
            return
        self._closed = True
        self._watching = False
        try:
            self._transport.write(protocol.CMD_STOP)
        except OSError:
            pass
        try:
            self._transport.close()
        except OSError as err:
            raise TransportError(f"closing the KWR75 port failed: {err}", device=self.device) from err

    def __enter__(self) -> Kwr75Driver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def poll(self, now_s: float) -> FtSample | None:
        """Read what is buffered and return the newest frame, without blocking.

        Args:
            now_s: the caller's current time, s; stamps the sample and drives the watchdog.

        Returns:
            The newest frame in N and N*m (offset included), or None if no new frame.

        Raises:
            DeviceTimeoutError: if the stream was started and no frame arrived for more than
                ``stale_after_s`` since the last frame (or since start).
            DeviceStateError: if the driver is closed.
            TransportError: if the port fails.
        """
        if self._closed:
            raise DeviceStateError("KWR75 driver is closed", device=self.device)
        t = self._transport
        try:
            # in_waiting only says whether to read: pyserial's socket:// port reports 1 whenever
            # anything is there, and a read with timeout 0 returns what is buffered
            waiting = t.in_waiting
            chunk = t.read(MAX_READ_BYTES) if waiting > 0 else b""
        except OSError as err:
            raise TransportError(f"reading the KWR75 port failed: {err}", device=self.device) from err
        parser = self._parser
        frames = parser.feed(chunk) if chunk else []
        if not frames:
            if self._watching:
                if self._ref_s is None:
                    self._ref_s = now_s
                elif now_s - self._ref_s > self.stale_after_s:
                    raise DeviceTimeoutError(
                        f"no KWR75 frame for {now_s - self._ref_s:.4f} s "
                        f"(stale_after_s = {self.stale_after_s} s, last at t = {self._ref_s:.4f} s)",
                        device=self.device,
                    )
            return None
        self._ref_s = now_s
        g = _KGF_TO_N
        fx, fy, fz, mx, my, mz = frames[-1]
        wrench = (fx * g, fy * g, fz * g, mx * g, my * g, mz * g)
        return FtSample(parser.frames_ok, wrench, now_s, len(frames))

    @property
    def frames_ok(self) -> int:
        """Frames accepted by the parser."""
        return self._parser.frames_ok

    @property
    def garbage_bytes(self) -> int:
        """Bytes discarded as not part of any frame."""
        return self._parser.garbage_bytes

    @property
    def corrupt_frames(self) -> int:
        """Well-framed frames dropped for non-finite or beyond-overload values."""
        return self._parser.corrupt_frames

    @property
    def bytes_received(self) -> int:
        """Bytes read from the transport."""
        return self._parser.bytes_in

    @property
    def last_code(self) -> int:
        """Code byte of the newest frame: 0x48 streamed, 0x49 single reply, 0 before any."""
        return self._parser.last_code

    def _write(self, data: bytes) -> None:
        if self._closed:
            raise DeviceStateError("KWR75 driver is closed", device=self.device)
        try:
            self._transport.write(data)
        except OSError as err:
            raise TransportError(f"writing {data.hex(' ').upper()} to the KWR75 failed: {err}",
                                 device=self.device) from err
        self.bytes_sent += len(data)


def parse_url(url: str) -> tuple[str, int]:
    """Split a serial URL into device path (a pyserial URL whole) and baud rate, without opening anything.

    ``hil check`` calls it so a malformed URL is a config error before any port is opened.

    Raises:
        ValueError: naming what is wrong and the expected form.
    """
    path, options = split_serial_url(url, "KWR75", URL_FORMS, _URL_OPTIONS)
    baudrate = protocol.BAUDRATE
    if "baudrate" in options:
        baudrate = baudrate_option(options["baudrate"], url, "KWR75", URL_FORMS)
    return path, baudrate
