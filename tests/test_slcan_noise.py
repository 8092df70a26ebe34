"""Issue 17, item 7: the project's SLCAN transport survives line noise; a drive whose link dies stops itself.

python-can's own ``slcan`` reader raised out of ``recv`` on one malformed line and wedged for good on
one non-UTF-8 byte; ``drivers.slcan.SlcanBus`` (what ``can://slcan/...`` opens) counts the bad lines,
resynchronises at the next terminator, and keeps decoding. Everything here runs on a real pty with
the twin's SLCAN adapter on its master side.
"""
from __future__ import annotations

import multiprocessing as mp
import select
import time
import uuid
from collections.abc import Callable, Iterator
from typing import Any

import can
import pytest
from can.interfaces.slcan import slcanBus

from drivers.cia402.device import Cia402CanDriver
from drivers.profiles.cia402 import State
from drivers.slcan import MAX_LINE_BYTES, SlcanBus, parse_line
from drivers.transport import CanAddress, can_bus, open_can_buses
from sim_devices.transports.slcan_adapter import SlcanAdapter
from sim_devices.twins.cia402.twin import Cia402CanTwin

DEADLINE_S = 5.0
NOISE = [
    b"t12",  # cut short: runs into the next line
    b"\r",
    b"t1239AABBCCDDEEFF001122\r",  # DLC 9
    b"tXYZ0\r",
    b"t8000\r",  # id beyond 11 bits
    b"t1232AA\r",  # data shorter than the DLC
    b"\xff\xfe\x80t1230\r",  # non-UTF-8 bytes: what wedged python-can's reader
    b"Q\r",
    b"\x07",
    b"x" * (3 * MAX_LINE_BYTES),  # no terminator at all
    b"\r",
]
GOOD = [can.Message(arbitration_id=0x181 + k, data=bytes([k] * (k % 9)), is_extended_id=False) for k in range(12)]


@pytest.fixture(autouse=True)
def no_shared_bus_left() -> Iterator[None]:
    before = set(open_can_buses())
    yield
    assert set(open_can_buses()) <= before, "a shared CAN bus was left open"


@pytest.fixture
def channel() -> str:
    return f"slcan-noise-{uuid.uuid4().hex}"


@pytest.fixture
def adapter(channel: str) -> Iterator[SlcanAdapter]:
    a = SlcanAdapter(can.Bus(interface="virtual", channel=channel))
    yield a
    a.close()


@pytest.fixture
def peer(channel: str) -> Iterator[can.BusABC]:
    bus = can.Bus(interface="virtual", channel=channel)
    yield bus
    bus.shutdown()


def _until(cond: Callable[[], bool], step: Callable[[], None], what: str) -> None:
    deadline = time.monotonic() + DEADLINE_S
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {DEADLINE_S} s: {what}")
        step()


def _interleaved(adapter: SlcanAdapter, peer: can.BusABC) -> None:
    """Each good frame, then one noise item, in one byte stream on the pty."""
    for k, msg in enumerate(GOOD):
        peer.send(msg)
        adapter.service()  # the frame's line is in the adapter's output before the noise
        adapter.sim_line_noise(NOISE[k % len(NOISE)])


def test_the_grammar_judges_each_line_before_converting_anything() -> None:
    msg = parse_line(b"t1823AABBCC")
    assert isinstance(msg, can.Message) and (msg.arbitration_id, bytes(msg.data)) == (0x182, b"\xaa\xbb\xcc")
    assert isinstance(parse_line(b"T1ABCDE012010204D2"), can.Message)  # with a Z1 time stamp
    assert isinstance(parse_line(b"r7FF4"), can.Message) and parse_line(b"r7FF4").is_remote_frame
    for answer in (b"", b"z", b"Z", b"V0101", b"F00", b"N1234"):
        assert parse_line(answer) is None
    for bad, why in ((b"t1239" + b"00" * 9, "DLC"), (b"tXYZ0", "not hex"), (b"t8000", "out of range"),
                     (b"t1232AA", "characters after the DLC"), (b"t12", "shorter"), (b"Q", "unknown line type"),
                     (b"T2000000000", "out of range"), (b"t1231G0", "not hex"), (b"z\xff", "unknown line type")):
        out = parse_line(bad)
        assert isinstance(out, str) and why in out, (bad, out)


def test_noise_between_frames_is_counted_and_every_frame_still_arrives(adapter: SlcanAdapter,
                                                                       peer: can.BusABC) -> None:
    view = can_bus(CanAddress("slcan", adapter.port_path, bitrate=1_000_000), user="noise")
    try:
        real = view.real_bus
        assert isinstance(real, SlcanBus)  # what can://slcan/ opens
        # the client's open sequence is on its way through the pty: a closed adapter drops the
        # bus's frames, so the noise test starts once the adapter has read the open (the twin
        # reads only what the line discipline holds, and a loaded host moves it in late)
        _until(lambda: adapter.is_open, adapter.service, "the channel opened by the client")
        _interleaved(adapter, peer)
        got: list[can.Message] = []

        def drain() -> None:
            adapter.service()
            while (msg := view.recv(timeout=0)) is not None:  # never raises, whatever the line carries
                got.append(msg)

        # a frame right after noise without a terminator is merged into it (a line's only sync is its
        # terminator); every frame after a terminator arrives, the noise's own kinds included
        expected = [m for k, m in enumerate(GOOD) if k == 0 or NOISE[(k - 1) % len(NOISE)][-1:] in (b"\r", b"\a")]
        assert len(expected) >= len(GOOD) - 3
        _until(lambda: len(got) >= len(expected), drain, f"the {len(expected)} good frames; got {len(got)}")
        for _ in range(3):
            drain()
        assert [m.arbitration_id for m in got] == [m.arbitration_id for m in expected]
        assert [bytes(m.data) for m in got] == [bytes(m.data) for m in expected]
        assert real.bad_lines >= 8 and real.last_bad is not None
    finally:
        view.shutdown()


def test_python_cans_own_reader_raises_and_stays_wedged_on_the_same_bytes(adapter: SlcanAdapter,
                                                                          peer: can.BusABC) -> None:
    """The before (what this transport replaces): one non-UTF-8 byte and every later recv raises."""
    stock = slcanBus(adapter.port_path, bitrate=1_000_000, sleep_after_open=0, timeout=0)
    try:
        port = stock.serialPortOrig
        _until(lambda: port.in_waiting >= 4, adapter.service, "the open sequence's answers")
        while stock.recv(timeout=0) is not None or port.in_waiting:
            pass
        adapter.sim_line_noise(b"\xff\r")
        for msg in GOOD[:5]:
            peer.send(msg)
        adapter.service()
        _until(lambda: port.in_waiting >= 2 + sum(6 + 2 * len(m.data) for m in GOOD[:5]), adapter.service,
               "the bytes in the client's pty")
        errors = frames = 0
        for _ in range(40):
            try:
                frames += stock.recv(timeout=0) is not None
            except can.CanError:
                errors += 1
        # every line from the bad byte on raises (its buffer is never cleared), and no frame decodes again
        assert (errors, frames) == (6, 0)
    finally:
        try:
            stock.shutdown()
        except can.CanError:
            pass


# ----- a drive through the adapter in real time: noise mid-run, then the link dies -----

PERIOD_S = 0.005
START_TIMEOUT_S = 10.0
JOIN_TIMEOUT_S = 5.0
WORLD_STEP_S = 0.001


def _world(conn: Any) -> None:
    """The world process: one twin behind the adapter; ``noise`` injects a burst, ``cut`` stops the adapter."""
    channel = f"slcan-world-{uuid.uuid4().hex}"
    twin = Cia402CanTwin(can.Bus(interface="virtual", channel=channel), node_id=2, coulomb_Nm=0.0, sync_timeout_s=0.5)
    adapter = SlcanAdapter(can.Bus(interface="virtual", channel=channel), bitrate=1_000_000)
    linked = True
    noise = iter(NOISE * 100)
    try:
        conn.send((adapter.port_path, twin.counts_per_m, twin.rated_torque_Nm))
        t0 = time.monotonic()
        while True:
            ready, _, _ = select.select([adapter.master_fd, conn], [], [], WORLD_STEP_S)
            if linked:
                adapter.service()
            else:  # the USB lead is out: nothing crosses, and what the driver sent is lost
                os_read(adapter.master_fd)
            twin.advance_to(time.monotonic() - t0)
            if linked:
                adapter.service()
            if conn in ready:
                request = conn.recv()
                if request == "noise":
                    adapter.sim_line_noise(next(noise))
                elif request == "cut":
                    linked = False
                conn.send({"state": twin.sim_state.cia402_state, "trips": list(twin.master_watchdog.trips),
                           "emcy": list(twin.emcy_sent)})
                if request == "stop":
                    return
    finally:
        adapter.close()
        twin.close()
        conn.close()


def os_read(fd: int) -> None:
    import os

    try:
        while os.read(fd, 65536):
            pass
    except (BlockingIOError, OSError):
        pass


class World:
    def __init__(self) -> None:
        ctx = mp.get_context("fork")
        self._conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_world, args=(child,), daemon=True)
        self.proc.start()
        child.close()
        if not self._conn.poll(START_TIMEOUT_S):
            self.close()
            raise AssertionError("the world process did not start")
        self.port_path, self.counts_per_m, self.rated_Nm = self._conn.recv()

    def ask(self, request: str = "state") -> dict[str, Any]:
        self._conn.send(request)
        assert self._conn.poll(JOIN_TIMEOUT_S), "the world process does not answer"
        return self._conn.recv()

    def close(self) -> None:
        if self.proc.is_alive():
            try:
                self.ask("stop")
            except (OSError, EOFError, AssertionError):
                pass
        self.proc.join(JOIN_TIMEOUT_S)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(JOIN_TIMEOUT_S)
        self._conn.close()


def test_a_drive_reads_through_noise_and_stops_itself_when_the_link_dies() -> None:
    world = World()
    drv = None
    try:
        settings = Cia402CanDriver.Settings(mode="cst", counts_per_m=world.counts_per_m, rated_torque_Nm=world.rated_Nm,
                                            max_torque_Nm=2 * world.rated_Nm, heartbeat_ms=100, sync_period_s=PERIOD_S)
        drv = Cia402CanDriver.from_url("axis", f"can://slcan{world.port_path}?node=2&bitrate=1000000", settings)
        t0 = time.monotonic()
        drv.activate(lambda: time.sleep(PERIOD_S))
        assert world.ask()["state"] is State.OPERATION_ENABLED
        readings = []
        for k in range(80):
            if k % 4 == 0:
                world.ask("noise")  # a burst of line noise every 4 ticks
            readings.append(drv.read(time.monotonic() - t0))  # never raises for the noise
            drv.write({"torque": 0.0})
            time.sleep(PERIOD_S)
        real = drv._bus.real_bus  # type: ignore[attr-defined]
        assert real.bad_lines >= 10
        assert all(r.problem is None and r.obeys for r in readings), [r.problem for r in readings if r.problem]
        assert sum(r.fresh for r in readings) > len(readings) // 4
        # the link dies: the driver can no longer stop the drive, the drive's own watchdog does
        # (0x1016 consumer of the master's heartbeat, 3 x 100 ms; 0x6007 = 3, quick stop)
        world.ask("cut")
        cut_at = time.monotonic()
        _until(lambda: world.ask()["state"] is State.SWITCH_ON_DISABLED, lambda: time.sleep(0.02),
               "the drive stopping itself after its master went silent")
        elapsed = time.monotonic() - cut_at
        last = world.ask()
        assert last["trips"] and "heartbeat of node 127" in last["trips"][0], last["trips"]
        assert 0x8130 in last["emcy"]  # and it says why
        assert elapsed < 2.0
    finally:
        if drv is not None:
            drv.deactivate(lambda: time.sleep(PERIOD_S))  # the walk fails (no link): reported, never raised
            drv.close()
        world.close()
    assert world.proc.exitcode == 0
