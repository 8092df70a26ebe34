"""Pseudo-terminals for twins that serve a serial port in real time (the KWR75, the SLCAN adapter).

Decisions taken here:

* Both ends are raw: without raw mode the line discipline maps 0x0D to 0x0A and echoes what the
  driver writes back to it.
* The twin's (master) end is non-blocking; the slave end stays open in the twin, so the master
  never reads EIO when the driver closes its end.
* ``read_available`` asks the line discipline how many bytes it holds (FIONREAD) and reads
  exactly those, never a read that finds nothing. A read or poll of a pty that finds no input
  first waits for the kernel worker still moving the other end's bytes in (``n_tty_read`` and
  ``n_tty_poll`` call ``tty_buffer_flush_work``); with the loop and the world both SCHED_FIFO on
  a 2-core machine that worker waits for a free moment on a core, and seed 003's world process
  (10 kHz) stalled 2.1 ms in its amplifier's read about every 20 ms, each stall a burst of
  samples the loop counted as lost (issue 18). FIONREAD does not wait: bytes still in the
  worker's hands are read at a later step instead.
"""
from __future__ import annotations

import fcntl
import os
import termios
import tty
from array import array

#: the largest single read of bytes the driver wrote
READ_CHUNK_BYTES = 4096


def open_raw_pty() -> tuple[int, int, str]:
    """A raw pty: (master fd, slave fd, the slave's path for the driver to open).

    Raises:
        OSError: no pty can be created.
    """
    master, slave = os.openpty()
    try:
        tty.setraw(master, termios.TCSANOW)
        tty.setraw(slave, termios.TCSANOW)
        os.set_blocking(master, False)
        path = os.ttyname(slave)
    except BaseException:
        os.close(master)
        os.close(slave)
        raise
    return master, slave, path


def read_available(fd: int) -> bytes:
    """What the driver has written to the pty and the line discipline holds (never waits; b"" for nothing).

    Raises:
        OSError: the pty is closed or broken.
    """
    held = array("i", [0])
    fcntl.ioctl(fd, termios.FIONREAD, held, True)
    if held[0] <= 0:
        return b""
    chunks = []
    left = held[0]
    while left > 0:  # the discipline holds at least this much: each read returns at once
        try:
            data = os.read(fd, min(left, READ_CHUNK_BYTES))
        except BlockingIOError:
            break
        if not data:
            break
        chunks.append(data)
        left -= len(data)
    return b"".join(chunks)
