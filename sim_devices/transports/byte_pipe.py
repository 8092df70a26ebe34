"""A connected pair of in-process byte streams: a serial line without a pty, for lockstep.

``byte_pipe(name)`` returns ``(host, device)``. The host end is the port a driver gets in place of
``serial.Serial``: it offers what the serial drivers use (``in_waiting``, ``read(size)``,
``write(data) -> int``, ``reset_input_buffer()``, ``flush()``, ``close()``, ``is_open``, ``port``),
and ``fileno()`` raises, because there is no file descriptor to select on. The device end, held by
a twin, has the same operations. A write is readable by the other end as soon as ``write``
returns, so a lockstep rig needs no waiting at all: what the twin emitted in a world step is in
the driver's ``in_waiting`` on the next poll, and what the driver wrote is in the twin's on its
next ``service()``.

Errors are pyserial's, so a driver's existing handling sees a transport failure
(``serial.SerialException`` is an ``OSError``, which ``Kwr75Driver`` wraps as ``TransportError``)::

    serial.SerialException
    ├── serial.PortNotOpenError
    │   └── PipeClosedError         this end was closed
    ├── PeerClosedError             the other end was closed and nothing is left to read
    └── serial.SerialTimeoutException
                                    a host write that does not fit (it would block for ever)

Decisions taken here:

* Capacity: each direction holds at most ``capacity_bytes`` unread bytes, by default
  ``PIPE_CAPACITY_BYTES`` = 4096, the size of the Linux tty read buffer (a pty reader sees at most
  4095 bytes waiting). That is 146 KWR75 frames, 146 ms of stream, far more than one control
  tick. A pty accepts more than a reader can see at once (about 20 KiB on the kernel this was
  written on, in its flip buffers); the pipe has no such hidden second stage, so a reader sees
  everything that was accepted.
* A full buffer is handled as the two sides of a real line handle it. The device end (a sensor's
  UART, no flow control) writes what fits and returns that count; the rest is lost, as in an
  overrun, and a frame cut by it arrives as garbage. The host end's writes are all or nothing: a
  pyserial port opened without ``write_timeout`` blocks until its bytes are out, which in one
  thread could never end, so a host write that does not fit raises
  ``serial.SerialTimeoutException`` and writes nothing (a command is never half sent).
* Closing: bytes written before an end was closed stay readable by the other end, as with an OS
  pipe or a socket (the twin still reads the stop command a driver writes just before closing its
  port). Once they are read, ``in_waiting`` and ``read`` on the surviving end raise
  ``PeerClosedError``; ``write`` to a closed peer raises it at once. Any use of an end after its
  own ``close()`` raises ``PipeClosedError``, except ``close()`` itself (idempotent) and
  ``is_open``. A pty whose master closes hangs up and drops what was in flight; the pipe keeps
  it because that is deterministic and loses nothing a test might want to see.
* ``fileno()`` raises ``io.UnsupportedOperation``, as a file object without a descriptor does.
* No lock, and still one thread may service the device end while another polls the host end
  (tested): under the GIL each step on a buffer is one C call on a ``bytearray`` (``+=``,
  ``len``, ``bytes()``, ``del buf[:n]``), a reader removes only the bytes it copied (a write
  landing in between stays), a writer's room only grows while it looks, and a reader looks at
  the writer's close before at the bytes, so bytes written before a close are never reported as
  a closed peer. Two writers on the same end at once could overfill it by one write: nobody
  does that (one twin, one driver). The lock it had cost about 2000 instructions per use on
  this interpreter, six uses per KWR75 tick in lockstep (issue 18). A free-threaded Python
  would need it back.
* ``take()`` and ``put()`` are the twin's calls, the device side of a UART: everything waiting
  (``in_waiting`` and ``read`` in one call) and a write that treats a closed peer as a line
  nobody listens on (0 bytes go) instead of an error. ``write`` is ``put`` plus that error, so
  the capacity rule is written once.
* The module imports pyserial (a dependency of the project already) for its exception classes
  only; DESIGN's import table for ``sim_devices`` does not name it, but with pyserial's own
  classes code that catches ``serial.SerialException`` (or ``OSError``, as ``Kwr75Driver`` does)
  treats the pipe exactly as it treats a failing port.
* ``write`` takes any bytes-like object and ``read`` a non-negative ``int`` (not a ``bool``);
  anything else is a ``TypeError``/``ValueError`` naming what was given and what was expected.
"""
from __future__ import annotations

import io
from types import TracebackType

import serial

PIPE_CAPACITY_BYTES = 4096
"""Default unread bytes each direction holds (the Linux tty read buffer size)."""

_HOST = "host"
_DEVICE = "device"


class PipeClosedError(serial.PortNotOpenError):
    """This end of the pipe was closed; it can no longer be read or written."""

    def __init__(self, message: str) -> None:
        # PortNotOpenError's own __init__ takes no message; skip it so ours names the pipe
        serial.SerialException.__init__(self, message)


class PeerClosedError(serial.SerialException):
    """The other end of the pipe was closed (the device or the driver went away)."""


class _Direction:
    """The bytes travelling one way, and whether their writer has closed."""

    __slots__ = ("buf", "writer_closed")

    def __init__(self) -> None:
        self.buf = bytearray()
        self.writer_closed = False


class BytePipeEnd:
    """One end of a byte pipe; build pairs with ``byte_pipe()``.

    Attributes:
        capacity_bytes: the most unread bytes either direction holds.
    """

    def __init__(self, name: str, role: str, rx: _Direction, tx: _Direction, capacity_bytes: int) -> None:
        """Not for direct use: ``byte_pipe()`` wires two ends to the same two directions."""
        self._name = name
        self._role = role
        self._rx = rx
        self._tx = tx
        self.capacity_bytes = capacity_bytes
        self._open = True

    # -- what pyserial offers -----------------------------------------------------------------

    @property
    def port(self) -> str:
        """The pipe's name, e.g. ``"pipe:kwr75"`` (both ends share it)."""
        return self._name

    @property
    def is_open(self) -> bool:
        """True until ``close()``."""
        return self._open

    @property
    def peer_closed(self) -> bool:
        """True once the other end was closed (bytes it wrote before may still be waiting)."""
        return self._rx.writer_closed

    @property
    def in_waiting(self) -> int:
        """Bytes ready to read now.

        Raises:
            PipeClosedError: if this end is closed.
            PeerClosedError: if the other end is closed and every byte it wrote has been read.
        """
        if not self._open:
            self._check_open()  # raises
        rx = self._rx
        closed = rx.writer_closed  # before the bytes: what was written before a close is counted
        n = len(rx.buf)
        if n == 0 and closed:
            raise self._peer_gone()
        return n

    def read(self, size: int = 1) -> bytes:
        """Take up to ``size`` bytes without waiting (pyserial with ``timeout=0``).

        Args:
            size: most bytes to return, >= 0.

        Returns:
            The oldest unread bytes, possibly fewer than ``size``, ``b""`` when none are waiting.

        Raises:
            TypeError: unless size is an int.
            ValueError: if size is negative.
            PipeClosedError: if this end is closed.
            PeerClosedError: if the other end is closed and every byte it wrote has been read.
        """
        if type(size) is not int and (isinstance(size, bool) or not isinstance(size, int)):
            raise TypeError(f"{self._label()}: read size = {size!r}: expected an int >= 0 (bytes)")
        if size < 0:
            raise ValueError(f"{self._label()}: read size = {size}: expected an int >= 0 (bytes)")
        if not self._open:
            self._check_open()  # raises
        rx = self._rx
        closed = rx.writer_closed  # before the bytes, as in in_waiting
        buf = rx.buf
        if closed and not buf:
            raise self._peer_gone()
        # the usual case takes everything waiting, without a slice's copy; `del` removes only
        # what was copied, so a write from another thread in between stays
        data = bytes(buf) if size >= len(buf) else bytes(buf[:size])
        del buf[:len(data)]
        return data

    def take(self) -> bytes:
        """Everything waiting, in one call: the twin's poll of its end.

        Returns:
            The unread bytes, ``b""`` when there are none, also once the other end has closed
            (nothing more will come, and a device does not fail for it).

        Raises:
            PipeClosedError: if this end is closed.
        """
        if not self._open:
            self._check_open()  # raises
        buf = self._rx.buf
        data = bytes(buf)
        del buf[:len(data)]
        return data

    def write(self, data: bytes | bytearray | memoryview, /) -> int:
        """Send bytes; they are readable by the other end when this returns.

        Args:
            data: any bytes-like object.

        Returns:
            Bytes accepted. The host end accepts all or raises; the device end accepts what fits
            and loses the rest (an overrun).

        Raises:
            TypeError: unless data is bytes-like.
            PipeClosedError: if this end is closed.
            PeerClosedError: if the other end is closed.
            serial.SerialTimeoutException: on the host end, if the bytes do not fit (nothing is
                written).
        """
        n = self.put(data)
        if not n and self._rx.writer_closed:  # put sends nothing to a closed peer: here it is an error
            raise self._peer_gone()
        return n

    def put(self, data: bytes | bytearray | memoryview, /) -> int:
        """``write``, except that a closed peer takes 0 bytes instead of raising: a twin's UART
        sending into a line nobody listens on.

        Returns:
            Bytes accepted (the rules of ``write``); 0 once the other end has closed.

        Raises:
            TypeError: unless data is bytes-like.
            PipeClosedError: if this end is closed.
            serial.SerialTimeoutException: on the host end, if the bytes do not fit.
        """
        if type(data) is bytes:  # a twin's frame or a driver's command: bytes already, 1000 a second
            chunk: bytes | memoryview = data
        else:
            try:
                chunk = memoryview(data).cast("B")
            except TypeError:
                raise TypeError(f"{self._label()}: write({type(data).__name__}): expected bytes-like data "
                                f"(bytes, bytearray, memoryview)") from None
        if not self._open:
            self._check_open()  # raises
        if self._rx.writer_closed:  # the peer's close marks the direction it wrote, our rx
            return 0
        buf = self._tx.buf
        room = self.capacity_bytes - len(buf)  # a reader on another thread only makes it larger
        n = len(chunk)
        if n > room:
            if self._role == _HOST:
                raise serial.SerialTimeoutException(
                    f"{self._label()}: write of {n} bytes does not fit: {len(buf)} of {self.capacity_bytes} "
                    f"bytes are still unread by the device end (is the twin being serviced?)")
            n = max(room, 0)
            buf += chunk[:n]
            return n
        buf += chunk
        return n

    def reset_input_buffer(self) -> None:
        """Discard every unread byte coming in.

        Raises:
            PipeClosedError: if this end is closed.
        """
        self._check_open()
        self._rx.buf.clear()

    def flush(self) -> None:
        """Wait until written bytes are out: they always are, so this only checks the end is open.

        Raises:
            PipeClosedError: if this end is closed.
        """
        self._check_open()

    def fileno(self) -> int:
        """There is no file descriptor behind an in-process pipe.

        Raises:
            io.UnsupportedOperation: always.
        """
        raise io.UnsupportedOperation(
            f"{self._label()} is an in-process byte pipe with no file descriptor: nothing to select on, "
            f"its bytes are readable as soon as they are written")

    def close(self) -> None:
        """Close this end; bytes already written stay readable by the other end. Idempotent."""
        if not self._open:
            return
        self._open = False
        self._tx.writer_closed = True
        # nobody will read them any more
        self._rx.buf.clear()

    def __enter__(self) -> BytePipeEnd:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "open" if self._open else "closed"
        return f"<BytePipeEnd {self._name!r} {self._role} {state}, {len(self._rx.buf)} bytes waiting>"

    # -- internals ----------------------------------------------------------------------------

    def _label(self) -> str:
        return f"{self._name} ({self._role} end)"

    def _peer_gone(self) -> PeerClosedError:
        other = _DEVICE if self._role == _HOST else _HOST
        return PeerClosedError(f"{self._label()}: the {other} end was closed (the other side of the line is gone)")

    def _check_open(self) -> None:
        if not self._open:
            raise PipeClosedError(f"{self._label()} is closed: it cannot be used after close()")


def byte_pipe(name: str, *, capacity_bytes: int = PIPE_CAPACITY_BYTES) -> tuple[BytePipeEnd, BytePipeEnd]:
    """Make a connected pair of byte streams.

    Args:
        name: the pipe's port name in messages and ``port``, e.g. ``"pipe:kwr75"``.
        capacity_bytes: the most unread bytes each direction holds, >= 1.

    Returns:
        ``(host, device)``: the driver's end and the twin's end.

    Raises:
        ValueError: for an empty name or a capacity that is not an integer >= 1.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"name = {name!r}: expected a non-empty string such as 'pipe:kwr75'")
    if isinstance(capacity_bytes, bool) or not isinstance(capacity_bytes, int) or capacity_bytes < 1:
        raise ValueError(f"capacity_bytes = {capacity_bytes!r}: expected an integer >= 1 (bytes)")
    to_device, to_host = _Direction(), _Direction()
    host = BytePipeEnd(name, _HOST, to_host, to_device, capacity_bytes)
    device = BytePipeEnd(name, _DEVICE, to_device, to_host, capacity_bytes)
    return host, device
