"""The live view ends a run with a status message and a WebSocket close frame (issue 20 item 9).

A real ``websockets`` client on loopback, connected to the Foxglove view, reads until the socket
ends: the end must reach it as a close frame (foxglove-sdk 0.30 sends one without a status code:
1005, "no status received"), never as a dropped TCP connection (1006, "abnormal closure"), and
just before it a ``status`` message saying the run ended, which Foxglove shows.
"""
from __future__ import annotations

import json
import signal
from pathlib import Path

import pytest
from websockets.exceptions import ConnectionClosed
from websockets.frames import CloseCode
from websockets.sync.client import ClientConnection, connect

from hil.telemetry.foxglove_view import CLOSE_REASON, FoxgloveView
from rigutil import free_port
from test_processes import Daemon, rig_file, start_daemon

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
WAIT_S = 30.0   # bound on every wait; never reached when healthy


def _read_until_closed(ws: ClientConnection) -> tuple[list[dict], ConnectionClosed]:
    """The JSON text frames received until the server ended the connection, and how it ended."""
    texts: list[dict] = []
    while True:
        try:
            frame = ws.recv(timeout=WAIT_S)
        except ConnectionClosed as closed:
            return texts, closed
        if isinstance(frame, str):
            texts.append(json.loads(frame))


def _assert_closed_cleanly(texts: list[dict], closed: ConnectionClosed) -> None:
    assert closed.rcvd is not None, f"the server dropped the socket without a close frame: {closed!r}"
    assert closed.rcvd.code != CloseCode.ABNORMAL_CLOSURE, closed
    status = [m for m in texts if m.get("op") == "status"]
    assert status and status[-1]["message"] == CLOSE_REASON, texts[-3:]


def test_closing_the_view_says_so_and_sends_a_close_frame() -> None:
    view = FoxgloveView("127.0.0.1:0", rig="unit", fields=("t", "tick", "f"))
    try:
        with connect(f"ws://127.0.0.1:{view.port}", subprotocols=SUBPROTOCOLS, open_timeout=WAIT_S) as ws:
            assert json.loads(ws.recv(timeout=WAIT_S))["op"] == "serverInfo"   # the session is up
            view.close()
            texts, closed = _read_until_closed(ws)
    finally:
        view.close()
    _assert_closed_cleanly(texts, closed)


@pytest.mark.timeout(120)
def test_the_end_of_a_realtime_run_reaches_the_client_as_a_close_frame(tmp_path: Path) -> None:
    port = free_port()
    rig = rig_file(tmp_path, ('listen = ["tcp/127.0.0.1:7447"]',
                              f'listen = ["tcp/127.0.0.1:7447"]\nfoxglove = "127.0.0.1:{port}"'))
    made: list[Daemon] = []
    try:
        d = start_daemon(made, tmp_path, rig)
        with connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, open_timeout=WAIT_S) as ws:
            assert json.loads(ws.recv(timeout=WAIT_S))["op"] == "serverInfo"
            d.proc.send_signal(signal.SIGTERM)
            texts, closed = _read_until_closed(ws)
        assert d.finish() == 0, d.stderr
    finally:
        for m in made:
            m.close()
    _assert_closed_cleanly(texts, closed)
