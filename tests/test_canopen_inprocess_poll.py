"""The in-process CAN bus answers an empty poll at once (issue 18 item 3).

Every drain of the lockstep twin and driver ends in ``recv(timeout=0)`` on an empty queue; that
went through ``BusABC.recv`` (two clock reads and its loop) for a None. It still returns None,
still refuses a shut-down bus, and a frame queued before the poll is still returned.
"""
from __future__ import annotations

import time
import uuid

import can
import pytest

from drivers.cia402.channels import InProcessBus


def test_an_empty_poll_is_none_without_the_clock(monkeypatch: pytest.MonkeyPatch) -> None:
    channel = f"test-{uuid.uuid4().hex}"
    a, b = InProcessBus(channel), InProcessBus(channel)
    try:
        reads = [0]
        clock = time.time

        def counted() -> float:
            reads[0] += 1
            return clock()

        monkeypatch.setattr(can.bus, "time", counted)
        assert [b.recv(timeout=0) for _ in range(100)] == [None] * 100
        assert reads[0] == 0  # 200 before: BusABC.recv's start and its time left
        a.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
        got = b.recv(timeout=0)
        assert got is not None and got.arbitration_id == 0x123 and b.recv(timeout=0) is None
    finally:
        a.shutdown()
        b.shutdown()
    with pytest.raises(can.CanOperationError, match="recv after shutdown"):
        b.recv(timeout=0)
