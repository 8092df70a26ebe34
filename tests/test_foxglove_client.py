"""hil.tools.foxglove_client against a real FoxgloveView (foxglove-sdk server) in the test process."""
from __future__ import annotations

import multiprocessing as mp
import time

import pytest

from hil.tools.foxglove_client import SUBPROTOCOLS, ClientProcess, FoxgloveClient
from hil.telemetry.foxglove_view import FoxgloveView
from hil.wire.schema import EVENT_TOPIC, LOG_TOPIC, STATS_TOPIC, TELEMETRY_TOPIC, TOPICS, encode_json
from rigutil import free_port

FIELDS = ("t", "tick", "f", "fd", "x", "x_cmd", "mode", "contact", "lateness_us")
T0_NS = 1_700_000_000_000_000_000
WAIT_S = 10.0   # bound on every wait; never reached when healthy


def _rows(n: int, first_tick: int = 1) -> list[tuple[float, ...]]:
    return [(k / 1000, float(k), 5.0, 5.0, 1e-3, 2e-3, 1.0, 1.0, 12.5) for k in range(first_tick, first_tick + n)]


def _wait_subscribed(view: FoxgloveView, topics: tuple[str, ...]) -> None:
    # the subscribe is handled on the server's own threads; it exposes no event to wait on
    deadline = time.monotonic() + WAIT_S
    while not all(view.wants(t) for t in topics):
        assert time.monotonic() < deadline, f"the view never saw a subscriber on {topics}"
        time.sleep(0.002)


@pytest.mark.parametrize("keep", [True, False])
def test_client_subscribes_to_all_counts_and_keeps(keep: bool) -> None:
    # one client per view: view.wants() says "some client", so it can only vouch for one
    with FoxgloveView("127.0.0.1:0", rig="unit", fields=FIELDS) as view, \
            FoxgloveClient(view.port, keep=keep) as c:
        assert c.subprotocol == SUBPROTOCOLS[0]   # foxglove-sdk 0.30 takes only the new name
        c.wait_advertised(TOPICS)
        with pytest.raises(ValueError, match=r"cannot subscribe to \['/nope'\]: not advertised; expected one of"):
            c.subscribe(("/nope",))
        c.subscribe_all()
        c.subscribe_all()   # again: no second subscription (the server would refuse a duplicate)
        _wait_subscribed(view, TOPICS)
        view.publish_samples(_rows(25), T0_NS)
        view.publish(STATS_TOPIC, encode_json({"t": 0.025, "ticks": 25}), T0_NS + 25_000_000)
        view.publish(EVENT_TOPIC, encode_json({"t": 0.01, "kind": "mode", "mode": "b"}), T0_NS + 10_000_000)
        for topic, n in ((TELEMETRY_TOPIC, 25), (STATS_TOPIC, 1), (EVENT_TOPIC, 1), (LOG_TOPIC, 1)):
            c.wait_for(topic, n)
        assert c.counts == {TELEMETRY_TOPIC: 25, STATS_TOPIC: 1, EVENT_TOPIC: 1, LOG_TOPIC: 1}
        assert c.first_log_time_ns[TELEMETRY_TOPIC] == T0_NS + 1_000_000
        assert b'"tick":1' in c.first_payload[TELEMETRY_TOPIC]
        if keep:
            tele = c.messages[TELEMETRY_TOPIC]
            assert [lt for lt, _ in tele] == [T0_NS + k * 1_000_000 for k in range(1, 26)]
        else:
            assert c.messages == {}
        with pytest.raises(TimeoutError, match=r"no 26 messages on /telemetry within 0.05 s"):
            c.wait_for(TELEMETRY_TOPIC, 26, timeout_s=0.05)


def test_client_refused_and_bad_port() -> None:
    with pytest.raises(ConnectionRefusedError):
        FoxgloveClient(free_port())
    with pytest.raises(ValueError, match=r"port 0: expected an int in 1\.\.65535"):
        FoxgloveClient(0)
    with pytest.raises(ValueError, match=r"port 70000: expected an int in 1\.\.65535"):
        ClientProcess(70000)
    with pytest.raises(ValueError, match=r"connect_timeout_s 0: expected > 0 s"):
        ClientProcess(8765, connect_timeout_s=0)


def test_client_process_started_before_the_server_counts_everything() -> None:
    port = free_port()
    proc = ClientProcess(port)
    proc.start()   # before the server: it retries until the view is up
    try:
        with pytest.raises(RuntimeError, match="already started"):
            proc.start()
        with FoxgloveView(f"127.0.0.1:{port}", rig="unit", fields=FIELDS) as view:
            _wait_subscribed(view, TOPICS)
            view.publish_samples(_rows(40, first_tick=7), T0_NS)
            view.publish(STATS_TOPIC, encode_json({"t": 0.04, "ticks": 40}), T0_NS + 40_000_000)
            assert proc.wait_for(TELEMETRY_TOPIC, 40) == 40
            assert proc.wait_for(STATS_TOPIC, 1) == 1
            got = proc.stop()
    finally:
        if proc._proc is not None:  # noqa: SLF001 - only when an assertion failed before stop()
            proc.stop()
    assert got.error is None and got.connected
    assert got.counts == {TELEMETRY_TOPIC: 40, STATS_TOPIC: 1}
    assert got.total == 41 and got.first_tick == 7
    assert not mp.active_children()   # reaped
    with pytest.raises(RuntimeError, match="not started"):
        proc.stop()


def test_client_process_outlives_the_server_and_reports() -> None:
    with FoxgloveView("127.0.0.1:0", rig="unit", fields=FIELDS) as view:
        with ClientProcess(view.port) as proc:
            _wait_subscribed(view, TOPICS)
            view.publish_samples(_rows(5), T0_NS)
            assert proc.wait_for(TELEMETRY_TOPIC, 5) == 5
            view.close()   # the run ended: the socket closes under the client
            with pytest.raises(RuntimeError, match="stopped before 6 messages on /telemetry: the server closed"):
                proc.wait_for(TELEMETRY_TOPIC, 6)
            got = proc.stop()
    assert got.error is None and got.counts == {TELEMETRY_TOPIC: 5} and got.first_tick == 1
    assert not mp.active_children()


def test_client_process_that_cannot_connect_says_so() -> None:
    port = free_port()
    proc = ClientProcess(port, connect_timeout_s=0.2)
    proc.start()
    with pytest.raises(RuntimeError, match=rf"could not connect to ws://127\.0\.0\.1:{port} within 0\.2 s"):
        proc.wait_for(TELEMETRY_TOPIC, 1)
    got = proc.stop()
    assert not got.connected and got.total == 0 and "could not connect" in (got.error or "")
    assert not mp.active_children()
