"""Live telemetry beside the recording (issue 18 item 4, issue 20 item 8).

- the live zenoh stream is decimated to ``live_rate_hz`` while the file keeps every sample;
- a late ``hil watch`` sees the events the run published before it joined (``info`` carries them);
- the per-flush fdatasync is off in lockstep, the finished file is still synced.
"""
from __future__ import annotations

import io
import json
import socket
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

import hil.telemetry.recorder as recorder_mod
from hil.config.load import load_config
from hil.telemetry.live import Decimator, EventHistory
from hil.telemetry.publisher import open_session
from hil.telemetry.recorder import McapRecorder
from hil.telemetry.sidecar import Sidecar
from hil.telemetry.sidecar_config import SidecarConfig, sidecar_options
from hil.tools.watch import watch
from hil.wire.commands import COMMAND_RING_CAPACITY, COMMAND_SLOT_SIZE
from hil.wire.keys import TELEMETRY_KEY
from hil.wire.ring import MSG_EVENT, MessageRing, SampleRing
from hil.wire.schema import TELEMETRY_TOPIC

RIG = "liverig"
TOKEN = "7c" * 32
FIELDS = ("t", "tick", "f", "fd", "x", "x_cmd", "mode", "contact", "sigma")
MODES = ("init", "approach", "contact")
WAIT_S = 10.0


def _free_endpoint() -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


class _Rings:
    def __init__(self) -> None:
        self.samples = SampleRing.create(len(FIELDS), 8192)
        self.messages = MessageRing.create(64, 512)
        self.commands = MessageRing.create(COMMAND_RING_CAPACITY, COMMAND_SLOT_SIZE)
        self.replies = MessageRing.create(COMMAND_RING_CAPACITY, COMMAND_SLOT_SIZE)

    def config(self, endpoint: str, **overrides: Any) -> SidecarConfig:
        base: dict[str, Any] = dict(
            rig=RIG, controller="impedance", fields=FIELDS, mode_names=MODES, record_path=None,
            listen=(endpoint,), connect=(), telemetry_enabled=True,
            sample_ring=self.samples.name, sample_capacity=self.samples.capacity,
            message_ring=self.messages.name, message_capacity=self.messages.capacity,
            message_slot_size=512, t0_epoch_ns=1_700_000_000_000_000_000,
            command_ring=self.commands.name, reply_ring=self.replies.name, token=TOKEN)
        base.update(overrides)
        return SidecarConfig(**base)

    def push(self, first: int, n: int, rate_hz: float) -> None:
        for i in range(first, first + n):
            assert self.samples.push((i / rate_hz, float(i), 5.0, 5.0, 1e-4 * i, 1e-4 * i, 2.0, 1.0, 0.0))

    def close(self) -> None:
        for ring in (self.samples, self.messages, self.commands, self.replies):
            ring.close()
            ring.unlink()


@pytest.fixture
def rings() -> Iterator[_Rings]:
    r = _Rings()
    try:
        yield r
    finally:
        r.close()


def test_decimator_keeps_every_sample_at_the_loop_rate_and_every_tenth_below_it() -> None:
    rows = [(k / 10_000,) for k in range(20_000)]
    assert Decimator(None).pick(rows) == list(range(20_000))
    assert Decimator(10_000.0).pick(rows) == list(range(20_000))
    assert Decimator(1000.0).pick(rows) == list(range(0, 20_000, 10))
    d = Decimator(1000.0)  # drained in pieces, as the sidecar sees them: the same samples
    picked = [i + 250 * k for k in range(80) for i in d.pick(rows[250 * k:250 * (k + 1)])]
    assert picked == list(range(0, 20_000, 10))
    with pytest.raises(ValueError, match="live rate"):
        Decimator(0.0)


def test_zenoh_gets_the_decimated_rate_and_the_file_every_sample(rings: _Rings, tmp_path: Path) -> None:
    """Issue 18 item 4: a 10 kHz rig published all 10 000 rows a second; now live_rate_hz of them."""
    endpoint = _free_endpoint()
    path = tmp_path / "live.mcap"
    got: list[float] = []
    all_in = threading.Event()
    matched = threading.Event()
    sidecar = Sidecar(rings.config(endpoint, record_path=str(path), live_rate_hz=1000.0))
    try:
        sub_session = open_session(connect=[endpoint])
        try:
            def on_rows(sample: Any) -> None:
                got.extend(r[0] for r in json.loads(sample.payload.to_bytes())["rows"])
                if got and got[-1] >= 0.4985:   # the last decimated row is t = 0.499 s
                    all_in.set()

            sub = sub_session.declare_subscriber(TELEMETRY_KEY.format(rig=RIG), on_rows)
            listener = sidecar._publisher._telemetry.declare_matching_listener(
                lambda status: matched.set() if status.matching else None)
            if sidecar._publisher._telemetry.matching_status.matching:
                matched.set()
            assert matched.wait(WAIT_S), "the subscriber never matched the publisher"
            for k in range(5):            # 0.5 s of a 10 kHz run, drained as lockstep does
                rings.push(1000 * k, 1000, 10_000.0)
                sidecar.drain()
            assert all_in.wait(WAIT_S), f"only {len(got)} rows arrived"
            listener.undeclare()
            sub.undeclare()
        finally:
            sub_session.close()
    finally:
        sidecar.close()
    assert got == [k / 10_000 for k in range(0, 5000, 10)]
    with open(path, "rb") as f:
        ts = [json.loads(m.data)["t"] for _, _, m in make_reader(f).iter_messages(topics=[TELEMETRY_TOPIC])]
    assert ts == [k / 10_000 for k in range(5000)]


class _Seen(io.StringIO):
    """The watch's output; ``found`` is set once every wanted text was written."""

    def __init__(self, wanted: list[str]) -> None:
        super().__init__()
        self.wanted = wanted
        self.found = threading.Event()

    def write(self, s: str) -> int:
        n = super().write(s)
        text = self.getvalue()
        if all(w in text for w in self.wanted):
            self.found.set()
        return n


def test_a_watch_that_joins_late_sees_the_runs_first_events(rings: _Rings) -> None:
    """Issue 20 item 8: events published before the watch joined were lost to it."""
    endpoint = _free_endpoint()
    sidecar = Sidecar(rings.config(endpoint))
    try:
        early = [{"t": 0.0, "kind": "info", "note": "run starts"},
                 {"t": 0.324, "kind": "contact_made", "f": 1.2, "x": 0.001}]
        for e in early:
            assert rings.messages.push(MSG_EVENT, json.dumps(e).encode())
        rings.push(0, 500, 500.0)
        sidecar.drain()          # published with nobody listening: only the history keeps them
        out = _Seen(["contact_made", "run starts", "x 49.9000 mm"])
        stop = threading.Event()
        result: list[int] = []
        viewer = threading.Thread(target=lambda: result.append(
            watch(RIG, connect=[endpoint], out=out, stop=stop, duration_s=WAIT_S)))
        viewer.start()
        try:
            assert out.found.wait(WAIT_S), out.getvalue()
        finally:
            stop.set()
            viewer.join(WAIT_S)
        assert not viewer.is_alive() and result == [0]
        text = out.getvalue()
        assert text.count("contact_made") == 1, text           # not twice (live and history)
        assert text.index("run starts") < text.index("contact_made")
        info = sidecar.info()
        assert [e["kind"] for e in info["events"]] == ["info", "contact_made"]
    finally:
        sidecar.close()


def test_event_history_is_bounded() -> None:
    h = EventHistory(3)
    for k in range(10):
        h.add({"t": k, "kind": "x"})
    assert [e["t"] for e in h.snapshot()] == [7, 8, 9] and h.seen == 10


class _SyncCount:
    """Counts the recorder's fdatasync calls and makes every one (a spy, not a stand-in)."""

    def __init__(self) -> None:
        self.calls = 0
        self._real = recorder_mod._datasync

    def __call__(self, fd: int) -> None:
        self.calls += 1
        self._real(fd)


@pytest.mark.parametrize("sync_flushes", [True, False])
def test_lockstep_recording_syncs_only_the_finished_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                         sync_flushes: bool) -> None:
    """Issue 18 item 3: every periodic flush was fdatasynced, in lockstep too (~10 % of wall time)."""
    spy = _SyncCount()
    monkeypatch.setattr(recorder_mod, "_datasync", spy)
    path = tmp_path / "s.mcap"
    rec = McapRecorder(str(path), rig="r", controller="c", fields=FIELDS, sync_flushes=sync_flushes)
    for k in range(10):    # 10 s at 100 Hz, ten flush points
        rec.write_samples([(j / 100, float(j), 5.0, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0)
                           for j in range(100 * k, 100 * (k + 1))], 0)
    during = spy.calls
    rec.finish()
    assert rec.failure is None
    if sync_flushes:
        assert during >= 10          # real time keeps today's: every flush synced
    else:
        assert during == 0 and spy.calls == 1   # one sync, of the finished file
    with open(path, "rb") as f:
        assert make_reader(f).get_summary().statistics.message_count == 1000


def test_launch_asks_for_unsynced_flushes_only_in_lockstep() -> None:
    cfg = load_config("deploy/rigs/default.toml")
    assert sidecar_options(cfg.telemetry, lockstep=True)["sync_flushes"] is False
    assert sidecar_options(cfg.telemetry, lockstep=False)["sync_flushes"] is True
    assert sidecar_options(cfg.telemetry, lockstep=True)["live_rate_hz"] == 1000.0
