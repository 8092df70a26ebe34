"""The amplifier's serial line as the driver sees it: its URL, bytes out without blocking, complete
lines in, and the queries waiting for their replies (``drivers.piezojena.device`` gives the replies
their meaning).

Decisions taken here:

* Writes never block: bytes the port does not take at once (XOFF held) wait in an output queue
  sent first on the next call; more than ``MAX_PENDING_TX_BYTES`` waiting is a ``TransportError``.
* A read takes at most ``MAX_READ_BYTES``; ``in_waiting`` only says whether to read (pyserial's
  ``socket://`` port reports 1 whenever anything is there, and a read with timeout 0 returns
  what is buffered).
* The XON that ends each answer is dropped by the splitter (``protocol.LineSplitter``).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

import serial

from drivers.errors import TransportError
from drivers.piezojena import protocol as p
from drivers.serial_url import split_serial_url

__all__ = ["Asked", "Link", "MAX_PENDING_TX_BYTES", "MAX_READ_BYTES", "URL_FORMS", "parse_url"]

URL_FORMS = ("serial:///dev/ttyUSB0?model=nv40 (or 30dv, ddrive), a plain device path such as /dev/ttyUSB0, "
             "or a pyserial URL (loop://, socket://host:port, spy://..., rfc2217://host:port)")
#: the URL's options
_URL_OPTIONS = ("model",)

#: the most bytes kept waiting for a port that does not take them (XOFF held)
MAX_PENDING_TX_BYTES = 1024
#: the largest read per poll, bytes
MAX_READ_BYTES = 65536


@dataclass(slots=True)
class Asked:
    """A query waiting for its reply: its kind, bytes, when it was sent (s) and how often."""

    kind: str
    data: bytes
    sent_s: float | None
    tries: int = 1


class Link:
    """One amplifier port: the output queue, the line splitter and the queries asked, in order.

    Attributes:
        asked: the queries sent and not answered yet, oldest first (the amplifiers answer in order).
        tx: the bytes waiting for the port.
        bytes_sent: bytes the port took so far.
        bytes_received: bytes read so far.
    """

    def __init__(self, port: Any, device: str) -> None:
        """Args:
            port: pyserial-like (``in_waiting``, ``read``, ``write``, ``close``), reads not blocking.
            device: the device's name, for errors.
        """
        self.port = port
        self._device = device
        self._lines = p.LineSplitter()
        self.tx = bytearray()
        self.asked: deque[Asked] = deque()
        self.bytes_sent = 0
        self.bytes_received = 0

    def asking(self, kind: str) -> bool:
        """A query of ``kind`` waits for its reply."""
        return any(a.kind == kind for a in self.asked)

    def read_lines(self) -> list[str]:
        """Send what is queued, then every complete line that arrived.

        Raises:
            TransportError: the port cannot be read or written.
        """
        self.flush()
        try:
            n = self.port.in_waiting
            data = self.port.read(MAX_READ_BYTES) if n > 0 else b""
        except OSError as err:
            raise TransportError(f"reading the amplifier's port failed: {err}", device=self._device) from err
        self.bytes_received += len(data)
        return self._lines.feed(data) if data else []

    def send(self, data: bytes, kind: str | None = None, now_s: float | None = None, *, tries: int = 1) -> None:
        """Queue ``data`` (a query of ``kind`` when given, sent at ``now_s``) and send what the port takes.

        Raises:
            TransportError: the port cannot be written, or too many bytes wait for it.
        """
        if not data:
            return
        self.tx += data
        if kind is not None:
            self.asked.append(Asked(kind, data, now_s, tries))
        self.flush()

    def flush(self) -> None:
        """Send what the port takes now.

        Raises:
            TransportError: the port cannot be written, or more than ``MAX_PENDING_TX_BYTES`` wait.
        """
        if not self.tx:
            return
        port = self.port
        try:
            queued = getattr(port, "out_waiting", 0)
            if queued + len(self.tx) > MAX_PENDING_TX_BYTES:
                n = 0  # the port holds bytes already (XOFF): a write now could spin in pyserial
            else:
                n = port.write(bytes(self.tx))
        except serial.SerialTimeoutException:
            n = 0  # a pipe with no room: nothing was written
        except OSError as err:
            raise TransportError(f"writing {bytes(self.tx)!r} to the amplifier failed: {err}",
                                 device=self._device) from err
        n = len(self.tx) if n is None else n
        del self.tx[:n]
        self.bytes_sent += n
        if len(self.tx) > MAX_PENDING_TX_BYTES:
            raise TransportError(f"{len(self.tx)} bytes wait for the amplifier's port (more than "
                                 f"{MAX_PENDING_TX_BYTES}): XOFF held or the line stuck", device=self._device)


def parse_url(url: str) -> tuple[str, str | None]:
    """Split a serial URL into the device path (a pyserial URL whole) and the model it names (None: not named).

    ``hil check`` calls it, so a malformed URL is a config error before any port is opened.

    Raises:
        ValueError: naming what is wrong and the expected form.
    """
    path, options = split_serial_url(url, "piezojena", URL_FORMS, _URL_OPTIONS)
    model = options.get("model")
    if model is not None and model not in p.DIALECTS:
        raise ValueError(f"piezojena URL {url!r}: model={model!r}: expected one of {', '.join(p.DIALECTS)}")
    return path, model
