"""The twin's end of a pty reads only what the line discipline holds (issue 18): a read that finds
nothing waits in the kernel for the worker still moving the driver's bytes in, which stalled the
10 kHz world 2 ms at a time. So an empty pty costs no read at all, and a full one exactly the
reads its bytes need."""
from __future__ import annotations

import os

import pytest

import sim_devices.transports.pty as pty_mod
from sim_devices.transports.pty import open_raw_pty, read_available


@pytest.fixture()
def pty_pair():
    master, slave, _ = open_raw_pty()
    try:
        yield master, slave
    finally:
        os.close(master)
        os.close(slave)


def _counting_reads(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    asked: list[int] = []
    real = os.read

    def read(fd: int, n: int) -> bytes:
        asked.append(n)
        return real(fd, n)

    monkeypatch.setattr(pty_mod.os, "read", read)
    return asked


def test_nothing_written_is_no_read(pty_pair, monkeypatch: pytest.MonkeyPatch) -> None:
    master, _ = pty_pair
    asked = _counting_reads(monkeypatch)
    assert read_available(master) == b""
    assert asked == []  # the old loop read until EAGAIN: one empty read per call


def test_what_was_written_comes_in_the_reads_it_needs(pty_pair, monkeypatch: pytest.MonkeyPatch) -> None:
    master, slave = pty_pair
    data = bytes(range(256)) * 40  # more than one chunk
    os.write(slave, data)
    asked = _counting_reads(monkeypatch)
    got = b""
    for _ in range(100):  # the kernel's worker moves the bytes in at its own pace: bounded retries
        got += read_available(master)
        if len(got) == len(data):
            break
        os.sched_yield()
    assert got == data
    assert sum(asked) == len(data)  # no read asked for more than was held, none found nothing
    assert max(asked) <= pty_mod.READ_CHUNK_BYTES
