"""The live Foxglove view: a client of our own speaking the Foxglove WebSocket protocol.

The client (``hil.tools.foxglove_client``, on ``websockets``) offers the subprotocols ``foxglove.websocket.v1`` and its renamed
twin ``foxglove.sdk.v1``, the only one foxglove-sdk 0.30 accepts (the messages are the same;
a client that offers only the old name gets HTTP 400). It reads ``serverInfo`` and
``advertise``, subscribes, and decodes binary ``messageData`` frames (opcode 1, subscription
id u32, log time u64, payload; little-endian). It checks the view against what the recorder
writes: the same channels and schemas, the same message bytes, the same log times.
"""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader
from hil.tools.foxglove_client import FoxgloveClient
from hil.telemetry.foxglove_view import FoxgloveView, parse_endpoint
from hil.telemetry.recorder import McapRecorder
from hil.wire.schema import EVENT_TOPIC, LOG_TOPIC, STATS_TOPIC, TELEMETRY_TOPIC, TOPICS, channels, encode_json
from hil.wire.ring import MSG_EVENT, MSG_STATS, MessageRing, SampleRing
from hil.telemetry.sidecar import Sidecar
from hil.telemetry.sidecar_config import SidecarConfig
from rigutil import ROOT, free_port, mcap_finished
from test_processes import Daemon, rig_file, start_daemon

SUBPROTOCOL = "foxglove.sdk.v1"
WAIT_S = 10.0            # bound on every wait for the server; never reached when healthy
FIELDS = ("t", "tick", "f", "fd", "x", "x_cmd", "mode", "contact", "lateness_us")
T0_NS = 1_700_000_000_000_000_000


@pytest.fixture
def client_factory() -> Iterator[Any]:
    made: list[FoxgloveClient] = []

    def make(port: int) -> FoxgloveClient:
        c = FoxgloveClient(port)
        made.append(c)
        assert c.subprotocol == SUBPROTOCOL
        return c

    yield make
    for c in made:
        c.close()


def _wait_subscribed(view: FoxgloveView, topics: tuple[str, ...]) -> None:
    # The subscribe is handled on the server's own threads; it exposes no event to wait on.
    deadline = time.monotonic() + WAIT_S
    while not all(view.wants(t) for t in topics):
        assert time.monotonic() < deadline, f"the view never saw a subscriber on {topics}"
        time.sleep(0.002)


def _mcap(path: Path) -> tuple[dict[str, tuple[str, str, bytes]], dict[str, list[tuple[int, bytes]]]]:
    """(topic -> (schema name, schema encoding, schema bytes), topic -> [(log time, bytes)])."""
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        schemas = {c.topic: (summary.schemas[c.schema_id].name, summary.schemas[c.schema_id].encoding,
                             bytes(summary.schemas[c.schema_id].data)) for c in summary.channels.values()}
        msgs: dict[str, list[tuple[int, bytes]]] = {}
        for _s, channel, m in reader.iter_messages(log_time_order=False):
            msgs.setdefault(channel.topic, []).append((m.log_time, bytes(m.data)))
    return schemas, msgs


def _rows(n: int) -> list[tuple[float, ...]]:
    # a NaN row too: the recording writes null there, and so must the view
    return [(i / 1000, float(i), 5.0 + 0.1 * i, 5.0, 1e-3 * i, float("nan") if i == 3 else 2e-3,
             float(i % 3), float(i % 2), 12.5) for i in range(1, n + 1)]


def test_view_serves_the_recordings_channels_and_bytes(tmp_path: Path, client_factory) -> None:
    rows = _rows(20)
    stats = {"t": 0.02, "ticks": 20, "lateness_us": {"p50": 3.0, "p99": float("inf")}}
    rec_path = tmp_path / "ref.mcap"
    with McapRecorder(str(rec_path), rig="unit", controller="c", fields=FIELDS) as rec:
        rec.write_samples(rows, T0_NS)
        rec.write_stats(stats, T0_NS + 20_000_000)
    schemas, recorded = _mcap(rec_path)

    with FoxgloveView("127.0.0.1:0", rig="unit", fields=FIELDS) as view:
        assert view.port > 0
        assert not any(view.wants(t) for t in TOPICS)  # nobody yet: publish costs nothing
        view.publish_samples(rows, T0_NS)
        assert view.published[TELEMETRY_TOPIC] == 0
        client = client_factory(view.port)
        client.wait_advertised(TOPICS)
        info = client.server_info
        assert info is not None and info["name"] == "hil unit"
        # publish only: no services, client publishing, parameters or playback control
        assert info["capabilities"] == [] and not info.get("supportedEncodings")
        for topic in TOPICS:
            ch = client.channels[topic]
            name, enc, data = schemas[topic]
            assert (ch["encoding"], ch["schemaName"], ch["schemaEncoding"]) == ("json", name, enc)
            assert ch["schema"].encode() == data   # the recorder's schema, byte for byte
        client.subscribe((TELEMETRY_TOPIC, STATS_TOPIC))
        _wait_subscribed(view, (TELEMETRY_TOPIC, STATS_TOPIC))
        assert not view.wants(EVENT_TOPIC)
        view.publish_samples(rows, T0_NS)
        view.publish(STATS_TOPIC, encode_json(stats), T0_NS + 20_000_000)
        got = client.wait_for(TELEMETRY_TOPIC, len(rows))
        assert got == recorded[TELEMETRY_TOPIC]           # same bytes, same log times
        assert b'"x_cmd":null' in got[2][1]
        assert client.wait_for(STATS_TOPIC, 1) == recorded[STATS_TOPIC]
        assert view.published == {TELEMETRY_TOPIC: 20, STATS_TOPIC: 1, EVENT_TOPIC: 0, LOG_TOPIC: 0}

        with pytest.raises(ValueError, match=r"'/nope' is not served; expected one of"):
            view.publish("/nope", b"{}", 0)
        with pytest.raises(ValueError, match="payload must be bytes"):
            view.publish(STATS_TOPIC, {"t": 1}, 0)  # type: ignore[arg-type]
        with pytest.raises(ValueError, match="has 2 values, expected 9"):
            view.publish_samples([(0.1, 1.0)], T0_NS)
        view.close()
        view.close()  # idempotent
        view.publish(STATS_TOPIC, b"{}", 0)  # a no-op after close
        assert not view.wants(TELEMETRY_TOPIC)
        # the server is gone: the client's socket closes
        with pytest.raises(Exception):
            client.wait_for(TELEMETRY_TOPIC, len(rows) + 1, timeout_s=WAIT_S)


def test_the_schemas_channels_are_the_recorders(tmp_path: Path) -> None:
    specs = channels(FIELDS)
    assert [s.topic for s in specs] == list(TOPICS)
    path = tmp_path / "schemas.mcap"
    with McapRecorder(str(path), rig="schemas", controller="none", fields=FIELDS):
        pass
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    written = {c.topic: (c.message_encoding, summary.schemas[c.schema_id]) for c in summary.channels.values()}
    for s in specs:
        enc, schema = written[s.topic]
        assert (enc, schema.name, schema.encoding, bytes(schema.data)) == (
            s.message_encoding, s.schema_name, s.schema_encoding, s.schema)
    tele = json.loads(specs[0].schema)
    assert tele["title"] == "hil.Telemetry" and list(tele["properties"]) == list(FIELDS)
    assert [s.schema_name for s in specs] == ["hil.Telemetry", "hil.Stats", "hil.Event", "foxglove.Log"]
    with pytest.raises(ValueError, match="must start with 't'"):
        channels(("f", "t"))


@pytest.mark.parametrize("bad", ["8765", "host:", ":8765", "127.0.0.1:70000", "127.0.0.1:x"])
def test_a_bad_endpoint_says_what_is_expected(bad: str) -> None:
    with pytest.raises(ValueError, match=r"expected 'host:port' with a port in 0\.\.65535"):
        parse_endpoint(bad)


def test_endpoint_forms() -> None:
    assert parse_endpoint("127.0.0.1:8765") == ("127.0.0.1", 8765)
    assert parse_endpoint("[::1]:8765") == ("::1", 8765)


def test_a_taken_port_fails_the_sidecar_naming_the_endpoint(tmp_path: Path) -> None:
    samples = SampleRing.create(len(FIELDS), 256)
    messages = MessageRing.create(16, 512)
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as blocker:
            blocker.bind(("127.0.0.1", 0))
            blocker.listen(1)
            endpoint = f"127.0.0.1:{blocker.getsockname()[1]}"
            cfg = SidecarConfig(
                rig="unit", controller="c", fields=FIELDS, mode_names=("a", "b", "c"),
                record_path=str(tmp_path / "r.mcap"), listen=(), connect=(), telemetry_enabled=False,
                sample_ring=samples.name, sample_capacity=samples.capacity,
                message_ring=messages.name, message_capacity=messages.capacity,
                message_slot_size=512, t0_epoch_ns=T0_NS, foxglove=endpoint)
            with pytest.raises(OSError, match=rf"cannot serve the Foxglove view on {endpoint}: .*"
                                              rf"Address already in use.*listening on {endpoint}"):
                Sidecar(cfg)
        # what it had opened is released: the recording was finished, not left half-written
        assert mcap_finished(tmp_path / "r.mcap")
    finally:
        for ring in (samples, messages):
            ring.close()
            ring.unlink()


def test_the_sidecar_shows_what_it_records(tmp_path: Path, client_factory) -> None:
    samples = SampleRing.create(len(FIELDS), 256)
    messages = MessageRing.create(16, 512)
    port = free_port()
    cfg = SidecarConfig(
        rig="unit", controller="c", fields=FIELDS, mode_names=("a", "b", "c"),
        record_path=str(tmp_path / "r.mcap"), listen=(), connect=(), telemetry_enabled=False,
        sample_ring=samples.name, sample_capacity=samples.capacity,
        message_ring=messages.name, message_capacity=messages.capacity,
        message_slot_size=512, t0_epoch_ns=T0_NS, foxglove=f"127.0.0.1:{port}")
    try:
        sidecar = Sidecar(cfg)
        try:
            client = client_factory(port)
            client.wait_advertised(TOPICS)
            client.subscribe(TOPICS)
            _wait_subscribed(sidecar._view, TOPICS)  # noqa: SLF001 - the test's only way to know
            for row in _rows(30):
                samples.push(row)
            messages.push(MSG_STATS, json.dumps({"t": 0.03, "ticks": 30}).encode())
            messages.push(MSG_EVENT, json.dumps({"t": 0.01, "kind": "mode", "mode": "b"}).encode())
            sidecar.drain()
            live = {t: client.wait_for(t, n) for t, n in ((TELEMETRY_TOPIC, 30), (STATS_TOPIC, 1),
                                                           (EVENT_TOPIC, 1), (LOG_TOPIC, 1))}
        finally:
            sidecar.close()
            sidecar.close()
        _schemas, recorded = _mcap(tmp_path / "r.mcap")
        assert live == {t: recorded[t] for t in TOPICS}
    finally:
        for ring in (samples, messages):
            ring.close()
            ring.unlink()


@pytest.mark.timeout(120)
def test_a_realtime_run_serves_samples_that_match_its_recording(tmp_path: Path, client_factory) -> None:
    port = free_port()
    rig = rig_file(tmp_path, ('listen = ["tcp/127.0.0.1:7447"]',
                              f'listen = ["tcp/127.0.0.1:7447"]\nfoxglove = "127.0.0.1:{port}"'))
    made: list[Daemon] = []
    try:
        d = start_daemon(made, tmp_path, rig)
        client = client_factory(port)
        client.wait_advertised(TOPICS)
        tele = json.loads(client.channels[TELEMETRY_TOPIC]["schema"])
        client.subscribe(TOPICS)
        live = client.wait_for(TELEMETRY_TOPIC, 500, timeout_s=30.0)
        client.wait_for(STATS_TOPIC, 1, timeout_s=30.0)   # about 1 Hz
        client.close()
        d.proc.send_signal(signal.SIGTERM)
        assert d.finish() == 0, d.stderr
    finally:
        for m in made:
            m.close()
    assert mcap_finished(d.record)
    schemas, recorded = _mcap(d.record)
    assert json.loads(schemas[TELEMETRY_TOPIC][2]) == tele
    by_tick = {int(json.loads(data)["tick"]): (lt, data) for lt, data in recorded[TELEMETRY_TOPIC]}
    ticks = [int(json.loads(data)["tick"]) for _lt, data in live]
    assert ticks == list(range(ticks[0], ticks[0] + len(ticks)))   # none lost, in order
    for (lt, data), tick in zip(live, ticks):
        assert by_tick[tick] == (lt, data)      # same JSON bytes and log time as the file's row
    assert set(json.loads(live[0][1])) == set(tele["properties"])
    stats = client.messages[STATS_TOPIC]
    assert all(s in recorded[STATS_TOPIC] for s in stats)
    assert all(e in recorded[EVENT_TOPIC] for e in client.messages.get(EVENT_TOPIC, []))


def test_a_taken_foxglove_port_stops_hil_run_naming_it(tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as blocker:
        blocker.bind(("127.0.0.1", 0))
        blocker.listen(1)
        endpoint = f"127.0.0.1:{blocker.getsockname()[1]}"
        rig = rig_file(tmp_path, ('listen = ["tcp/127.0.0.1:7447"]',
                                  f'listen = ["tcp/127.0.0.1:7447"]\nfoxglove = "{endpoint}"'))
        env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
                   HIL_TOKEN_DIR=str(tmp_path / "tokens"))
        done = subprocess.run(
            [sys.executable, "-m", "hil.cli", "run", str(rig), "--no-telemetry",
             "--record", str(tmp_path / "x.mcap"), "--duration", "1"],
            cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 4, done.stderr
    assert f"cannot serve the Foxglove view on {endpoint}" in done.stderr
    assert "Address already in use" in done.stderr
    assert "Traceback" not in done.stderr and "real-time setup" not in done.stderr


def test_a_client_watching_only_the_log_panel_gets_the_events_as_foxglove_log(client_factory) -> None:
    """Foxglove's Log panel subscribes to /log alone: the event still reaches it, as foxglove.Log."""
    with FoxgloveView("127.0.0.1:0", rig="unit", fields=FIELDS) as view:
        client = client_factory(view.port)
        client.wait_advertised(TOPICS)
        assert client.channels[LOG_TOPIC]["schemaName"] == "foxglove.Log"
        client.subscribe((LOG_TOPIC,))
        _wait_subscribed(view, (LOG_TOPIC,))
        assert view.wants(EVENT_TOPIC)   # so the sidecar encodes the event for the Log panel
        event = {"t": 0.5, "kind": "fault", "reason": "force over 40 N", "device": "safety"}
        view.publish(EVENT_TOPIC, encode_json(event), T0_NS + 500_000_000)
        ((log_time, data),) = client.wait_for(LOG_TOPIC, 1)
    log = json.loads(data)
    assert log_time == T0_NS + 500_000_000
    assert log["timestamp"] == {"sec": 1_700_000_000, "nsec": 500_000_000}
    assert log["level"] == 4 and log["name"] == "hil unit"   # ERROR: a fault
    assert log["message"].startswith("t=0.500000 s fault reason=\"force over 40 N\" device=safety")
    assert view.published[EVENT_TOPIC] == 0   # nobody subscribed /event itself
