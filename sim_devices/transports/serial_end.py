"""A serial twin's end of its line: a pty (real time) or an in-process byte pipe (lockstep).

The KWR75 and the piezo amplifier twins both speak over one of these; what they share is here:
creating and closing the transport, the driver's end of the pipe (a fresh pipe once the driver
closed its port, after the twin has taken in what it wrote), and non-blocking reads and writes
that turn a full buffer or a closed peer into "nothing moved" rather than an exception.

Decisions taken here:

* ``receive`` and ``write`` are bound per transport when it is made (the pipe end's own ``take``
  and ``put``, or the pty's functions): a twin calls them twice per sensor period, and the
  binding saves a Python call each time (about 700 instructions, issue 18).
"""
from __future__ import annotations

import io
import os
from collections.abc import Callable
from types import TracebackType
from typing import Any

from sim_devices.transports.byte_pipe import BytePipeEnd, byte_pipe
from sim_devices.transports.pty import open_raw_pty, read_available

ENDPOINTS = ("pty", "pipe")


class SerialEnd:
    """One twin's side of its serial line.

    Args:
        endpoint: ``"pty"`` or ``"pipe"``.
        pipe_name: the pipe's port name (``"pipe:kwr75"``), shown by ``port_path``.
        owner: the twin's class name, for messages.
        driver_opener: how the driver opens the pty (for the message when ``client()`` is asked
            of a pty), e.g. ``"Kwr75Driver.from_url"``.

    Raises:
        ValueError: an endpoint not in ``ENDPOINTS``.
    """

    def __init__(self, endpoint: str, pipe_name: str, owner: str, driver_opener: str) -> None:
        if endpoint not in ENDPOINTS:
            raise ValueError(f"endpoint = {endpoint!r}: expected one of {', '.join(map(repr, ENDPOINTS))}")
        self.endpoint = endpoint
        self._pipe_name = pipe_name
        self._owner = owner
        self._opener = driver_opener
        self.is_open = False
        self._host: BytePipeEnd | None = None
        self._dev: BytePipeEnd | None = None
        self._master = self._slave = -1
        self._path = ""
        self._bind()

    def open(self) -> None:
        """Create the pipe or the pty (raw, its slave kept open: ``sim_devices.transports.pty``).

        Raises:
            RuntimeError: already open.
            OSError: no pty can be created.
        """
        if self.is_open:
            raise RuntimeError(f"{self._owner} is already open")
        if self.endpoint == "pipe":
            self._host, self._dev = byte_pipe(self._pipe_name)
            self._path = self._pipe_name
        else:
            self._master, self._slave, self._path = open_raw_pty()
        self._bind()
        self.is_open = True

    def close(self) -> None:
        """Close both pty ends, or the twin's end of the pipe (the driver's end stays with the
        driver, which then reads ``PeerClosedError``); calling it again does nothing."""
        master, slave, self._master, self._slave = self._master, self._slave, -1, -1
        dev, self._dev, self._host = self._dev, None, None
        self.is_open = False
        self._bind()
        for fd in (master, slave):
            if fd >= 0:
                os.close(fd)
        if dev is not None:
            dev.close()

    def check_open(self) -> None:
        if not self.is_open:
            raise RuntimeError(f"{self._owner} is not open: call open() or use it as a context manager")

    @property
    def port_path(self) -> str:
        """The pty slave's path for the driver to open, or the pipe's name."""
        self.check_open()
        return self._path

    @property
    def master_fd(self) -> int:
        """The pty master, for ``select()`` on bytes arriving from the driver.

        Raises:
            io.UnsupportedOperation: for the pipe endpoint, which has no fd.
        """
        self.check_open()
        if self._dev is not None:
            raise io.UnsupportedOperation(
                f"{self._owner}(endpoint='pipe') has no master fd: nothing to select on, call service() directly")
        return self._master

    def client(self, take_in: Callable[[], None]) -> BytePipeEnd:
        """The driver's end of the pipe; once the driver has closed it, ``take_in()`` (the twin
        takes in what the old end wrote) and a fresh pipe, as a port opened again.

        Raises:
            RuntimeError: not open, or a pty (the driver opens ``port_path`` instead).
        """
        self.check_open()
        if self._host is None or self._dev is None:
            raise RuntimeError(f"{self._owner}(endpoint='pty') has no in-process client: open the pty "
                               f"{self._path!r} with pyserial ({self._opener})")
        if not self._host.is_open:
            take_in()
            self._dev.close()
            self._host, self._dev = byte_pipe(self._pipe_name)
            self._bind()
        return self._host

    receive: Callable[[], bytes]
    """Every byte the driver has sent and the twin not yet taken (never blocks; ``b""`` also once
    the driver closed its port after everything it wrote was taken in)."""

    write: Callable[[bytes], int]
    """Send toward the driver; the number of bytes that went (0 when its buffer is full or it has
    closed its port: nobody receives them)."""

    def _bind(self) -> None:
        dev = self._dev
        if dev is not None:
            self.receive, self.write = dev.take, dev.put
        else:
            self.receive, self.write = self._receive_pty, self._write_pty

    def _receive_pty(self) -> bytes:
        return read_available(self._master)

    def _write_pty(self, data: bytes) -> int:
        try:
            return os.write(self._master, data)
        except BlockingIOError:
            return 0


class SerialTwin:
    """What a twin on a ``SerialEnd`` offers the world and the driver, written once: a subclass
    sets ``self._port`` and defines ``open``, ``close`` and ``_receive`` (taking in what the
    driver sent)."""

    _port: SerialEnd

    def open(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def _receive(self) -> Any:
        raise NotImplementedError

    def __enter__(self) -> Any:
        if not self._port.is_open:
            self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    @property
    def port_path(self) -> str:
        """The pty slave's path for the driver to open (``/dev/pts/3``), or the pipe's name."""
        return self._port.port_path

    @property
    def master_fd(self) -> int:
        """The pty master, for ``select()`` on bytes arriving from the driver (``SerialEnd``)."""
        return self._port.master_fd

    def client(self) -> BytePipeEnd:
        """The driver's end of the pipe, a pyserial-like port: the same end until the driver
        closes it, then a fresh pipe (``SerialEnd.client``)."""
        return self._port.client(self._receive)
