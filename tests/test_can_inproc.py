"""drivers.cia402.channels: the in-process CAN bus hands frames across without copying them, and the
lockstep CANopen rigs use it (issue 18 item 3: python-can's ``virtual`` bus deep-copied 71 frames a
lockstep tick on seed 000)."""
from __future__ import annotations

import copy
import dataclasses
import io
import threading
import tomllib
import uuid
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from drivers.cia402.channels import InProcessBus, open_channels
from drivers.transport import can_bus, open_can_buses

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(autouse=True)
def nothing_left_open() -> Iterator[None]:
    before_ch, before_bus = set(open_channels()), set(open_can_buses())
    yield
    assert set(open_channels()) - before_ch == set()
    assert set(open_can_buses()) - before_bus == set()


def _channel() -> str:
    return f"t-{uuid.uuid4().hex[:10]}"


def test_a_frame_arrives_as_the_object_sent_to_every_other_bus() -> None:
    ch = _channel()
    a, b, c = (InProcessBus(channel=ch) for _ in range(3))
    try:
        msg = can.Message(arbitration_id=0x181, data=b"\x01\x02", is_extended_id=False)
        a.send(msg)
        got_b, got_c = b.recv(timeout=0), c.recv(timeout=0)
        assert got_b is msg and got_c is msg  # handed across, not deep-copied per receiver
        assert a.recv(timeout=0) is None  # a bus does not hear itself by default
        assert msg.channel == ch and msg.timestamp > 0.0  # stamped once, as the virtual bus stamps its copies
        assert b.recv(timeout=0) is None
    finally:
        for bus in (a, b, c):
            bus.shutdown()


def test_buses_on_other_channels_do_not_hear_each_other_and_shutdown_leaves_the_channel() -> None:
    ch1, ch2 = _channel(), _channel()
    a, b, other = InProcessBus(channel=ch1), InProcessBus(channel=ch1), InProcessBus(channel=ch2)
    a.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
    assert other.recv(timeout=0) is None and b.pending == 1
    for bus in (a, b, other):
        bus.shutdown()
    a.shutdown()  # twice does nothing
    assert ch1 not in open_channels() and ch2 not in open_channels()
    with pytest.raises(can.CanOperationError, match="after shutdown"):
        a.send(can.Message(arbitration_id=0x80))


def test_a_bounded_queue_drops_its_oldest_frame_and_counts_it() -> None:
    ch = _channel()
    tx, rx = InProcessBus(channel=ch), InProcessBus(channel=ch, rx_queue_size=2)
    try:
        for i in range(3):
            tx.send(can.Message(arbitration_id=0x200 + i, is_extended_id=False))
        assert rx.overruns == 1
        assert [rx.recv(timeout=0).arbitration_id for _ in range(2)] == [0x201, 0x202]
    finally:
        tx.shutdown()
        rx.shutdown()
    with pytest.raises(ValueError, match="rx_queue_size = -1: expected an integer >= 0"):
        InProcessBus(channel=ch, rx_queue_size=-1)


def test_a_receiver_waiting_with_a_timeout_is_woken_by_the_send() -> None:
    ch = _channel()
    tx, rx = InProcessBus(channel=ch), InProcessBus(channel=ch)
    got: list[can.Message | None] = []
    waiting = threading.Event()

    def receive() -> None:
        waiting.set()
        got.append(rx.recv(timeout=30.0))

    th = threading.Thread(target=receive)
    th.start()
    try:
        assert waiting.wait(10.0)
        msg = can.Message(arbitration_id=0x701, data=b"\x05", is_extended_id=False)
        tx.send(msg)
        th.join(10.0)
        assert not th.is_alive() and got == [msg]
        assert rx.recv(timeout=0.001) is None  # and a timeout with nothing sent returns None
    finally:
        th.join(10.0)
        tx.shutdown()
        rx.shutdown()


def test_filters_apply_through_busabc() -> None:
    ch = _channel()
    tx = InProcessBus(channel=ch)
    rx = InProcessBus(channel=ch, can_filters=[{"can_id": 0x181, "can_mask": 0x7FF}])
    try:
        tx.send(can.Message(arbitration_id=0x701, is_extended_id=False))
        tx.send(can.Message(arbitration_id=0x181, is_extended_id=False))
        assert rx.recv(timeout=0).arbitration_id == 0x181
    finally:
        tx.shutdown()
        rx.shutdown()


def test_the_driver_side_opens_it_from_a_can_url() -> None:
    ch = _channel()
    twin_side = InProcessBus(channel=ch)
    view = can_bus(f"can://inproc/{ch}?node=2", user="axis")
    try:
        assert isinstance(view.real_bus, InProcessBus)
        twin_side.send(can.Message(arbitration_id=0x182, data=b"\x27\x00", is_extended_id=False))
        assert view.recv(timeout=0).data == b"\x27\x00"
        view.send(can.Message(arbitration_id=0x202, data=b"\x0f\x00", is_extended_id=False))
        assert twin_side.recv(timeout=0).arbitration_id == 0x202
    finally:
        view.shutdown()
        twin_side.shutdown()


def test_seed000_in_lockstep_copies_no_can_frame(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The rig's CANopen twins and drivers talk over the in-process bus: a short lockstep run
    deep-copies no ``can.Message`` (python-can's ``virtual`` copied each frame per receiver)."""
    from hil.config.load import parse_config
    from hil.launch import EXIT_OK, run

    copies = [0]
    original = can.Message.__deepcopy__

    def counting(self: can.Message, memo: dict) -> can.Message:  # type: ignore[type-arg]
        copies[0] += 1
        return original(self, memo)

    monkeypatch.setattr(can.Message, "__deepcopy__", counting)
    assert copy.deepcopy(can.Message(arbitration_id=1)) is not None and copies[0] == 1  # the counter counts
    copies[0] = 0
    path = ROOT / "deploy" / "rigs" / "seed000.toml"
    cfg = parse_config(tomllib.loads(path.read_text()), str(path))
    cfg = dataclasses.replace(cfg, telemetry=dataclasses.replace(cfg.telemetry, enabled=False))
    status = run(cfg, lockstep=True, duration_s=0.3, record_path=str(tmp_path / "r.mcap"), out=io.StringIO())
    assert status == EXIT_OK
    assert copies[0] == 0


def test_the_slcan_adapter_bridges_the_in_process_bus_to_a_pty() -> None:
    """The real-time path: the twins' in-process channel reaches python-can's ``slcan`` client
    through the twin-side SLCAN adapter, both ways."""
    import time

    from sim_devices.transports.slcan_adapter import SlcanAdapter

    ch = _channel()
    adapter = SlcanAdapter(InProcessBus(channel=ch), bitrate=1_000_000)
    twin_side = InProcessBus(channel=ch)
    client = can.Bus(interface="slcan", channel=adapter.port_path, sleep_after_open=0, bitrate=1_000_000)
    try:
        client.send(can.Message(arbitration_id=0x602, data=b"\x40\x41\x60\x00", is_extended_id=False))
        deadline = time.monotonic() + 5.0  # a pty hands bytes over asynchronously: bounded wait
        got = None
        while got is None and time.monotonic() < deadline:
            adapter.service()
            got = twin_side.recv(timeout=0)
        assert got is not None and got.arbitration_id == 0x602 and bytes(got.data) == b"\x40\x41\x60\x00"
        twin_side.send(can.Message(arbitration_id=0x582, data=b"\x4b\x41\x60\x00\x27\x00", is_extended_id=False))
        adapter.service()
        back = None
        while time.monotonic() < deadline:
            back = client.recv(timeout=0.2)  # past the adapter's z answer to the client's frame
            if back is not None and back.arbitration_id == 0x582:
                break
        assert back is not None and bytes(back.data) == b"\x4b\x41\x60\x00\x27\x00"
    finally:
        client.shutdown()
        adapter.close()
        twin_side.shutdown()
