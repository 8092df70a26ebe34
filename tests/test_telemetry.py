"""Zenoh telemetry on loopback, the sidecar in-process and as a process, and ``hil watch``."""
from __future__ import annotations

import io
import json
import multiprocessing as mp
import os
import pty
import queue
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from hil.wire.schema import EVENT_TOPIC, STATS_TOPIC, TELEMETRY_TOPIC
from hil.wire.ring import MSG_EVENT, MSG_STATS, MessageRing, SampleRing
from hil.telemetry.sidecar import Sidecar, StateThrottle, run_sidecar
from hil.telemetry.sidecar_config import SidecarConfig
from hil.wire.schema import number_texts
from hil.telemetry.publisher import TelemetryPublisher, encode_rows, open_session, zenoh_config
from hil.tools.watch import Panel, watch

FIELDS = ("t", "tick", "f", "fd", "x", "x_cmd", "mode", "contact", "f_true", "lateness_us",
          "exec_us", "sigma")
MODES = ("idle", "approach", "track")
RIG = "t1"
T0_NS = 1_700_000_000_000_000_000
RATE_HZ = 500.0
WAIT_S = 15.0           # bound on every wait for zenoh/children; never reached when healthy
REPUBLISH_S = 0.05      # how long to wait on the child's queue before publishing again


def _free_endpoint() -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _sample(i: int, rng: np.random.Generator) -> tuple[float, ...]:
    noise = rng.standard_normal(len(FIELDS) - 8).tolist()
    return (i / RATE_HZ, float(i), 5.0 + 0.01 * i, 5.0, 1e-3 * i, 1e-3 * i + 1e-5,
            float(i % len(MODES)), float(i % 2), *noise)


class Rings:
    """The control-process side: owns both rings for one test."""

    def __init__(self) -> None:
        self.samples = SampleRing.create(len(FIELDS), 4096)
        self.messages = MessageRing.create(64, 512)

    def config(self, **overrides: Any) -> SidecarConfig:
        base: dict[str, Any] = dict(
            rig=RIG, controller="variable_damping", fields=FIELDS, mode_names=MODES,
            record_path=None, listen=(), connect=(), telemetry_enabled=False,
            sample_ring=self.samples.name, sample_capacity=self.samples.capacity,
            message_ring=self.messages.name, message_capacity=self.messages.capacity,
            message_slot_size=512, t0_epoch_ns=T0_NS)
        base.update(overrides)
        return SidecarConfig(**base)

    def close(self) -> None:
        for ring in (self.samples, self.messages):
            ring.close()
            ring.unlink()


@pytest.fixture
def rings() -> Iterator[Rings]:
    r = Rings()
    try:
        yield r
    finally:
        r.close()


def _subscriber(endpoint: str, rig: str, ready: Any, stop: Any, out: Any) -> None:
    session = open_session(connect=[endpoint])
    try:
        subs = [session.declare_subscriber(
            f"hil/{rig}/{name}",
            lambda s, name=name: out.put((name, json.loads(s.payload.to_bytes()))))
            for name in ("telemetry", "state", "stats", "event")]
        ready.set()
        stop.wait(WAIT_S * 2)
        for sub in subs:
            sub.undeclare()
    finally:
        session.close()


@pytest.fixture
def subscriber_process() -> Iterator[tuple[str, Any]]:
    """A zenoh subscriber in another (spawn) process, connected to a fresh loopback port."""
    endpoint = _free_endpoint()
    ctx = mp.get_context("spawn")
    ready, stop, out = ctx.Event(), ctx.Event(), ctx.Queue()
    child = ctx.Process(target=_subscriber, args=(endpoint, RIG, ready, stop, out))
    child.start()
    try:
        assert ready.wait(WAIT_S), "subscriber child did not start"
        yield endpoint, out
    finally:
        stop.set()
        child.join(WAIT_S)
        if child.is_alive():
            child.kill()
            child.join()
        out.cancel_join_thread()
        out.close()


def test_config_rejects_bad_arguments() -> None:
    with pytest.raises(ValueError, match="mode 'server' is not one of"):
        zenoh_config(mode="server")
    with pytest.raises(ValueError, match="must be a list of strings"):
        zenoh_config(listen="tcp/127.0.0.1:7447")
    with pytest.raises(ValueError, match="'127.0.0.1:7447' is not of the form"):
        zenoh_config(connect=["127.0.0.1:7447"])
    cfg = zenoh_config(listen=["tcp/127.0.0.1:7447"])
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    assert json.loads(cfg.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    with pytest.raises(ValueError, match="cannot be used in a zenoh key"):
        TelemetryPublisher("a/b")


def test_encode_rows_with_shared_texts_matches_plain_encoding() -> None:
    rng = np.random.default_rng(2)
    rows = [_sample(i, rng) for i in range(5)]
    rows[3] = rows[3][:2] + (float("nan"), float("-inf")) + rows[3][4:]
    shared = encode_rows(FIELDS, rows, [number_texts(r) for r in rows])
    plain = encode_rows(FIELDS, rows)
    assert json.loads(shared) == json.loads(plain)
    decoded = json.loads(shared)
    assert decoded["fields"] == list(FIELDS)
    assert decoded["rows"][3][2] is None and decoded["rows"][3][3] is None
    assert decoded["rows"][0] == list(rows[0])


def test_sidecar_config_validation(rings: Rings) -> None:
    with pytest.raises(ValueError, match="must start with 't'"):
        rings.config(fields=("f", "t"))
    with pytest.raises(ValueError, match=r"lacks \['contact'\]"):
        rings.config(fields=tuple(f for f in FIELDS if f != "contact"))
    with pytest.raises(ValueError, match="state_hz = 0"):
        rings.config(state_hz=0.0)
    with pytest.raises(ValueError, match=r"capacity=4096.*expected.*capacity=100"):
        Sidecar(rings.config(sample_capacity=100))
    with pytest.raises(FileNotFoundError, match="hil_gone"):
        Sidecar(rings.config(message_ring="hil_gone"))


def test_other_process_receives_sidecar_telemetry_and_stats(
        rings: Rings, subscriber_process: tuple[str, Any], tmp_path: Path) -> None:
    endpoint, out = subscriber_process
    cfg = rings.config(listen=(endpoint,), telemetry_enabled=True,
                       record_path=str(tmp_path / "run.mcap"))
    rng = np.random.default_rng(5)
    pushed: dict[float, tuple[float, ...]] = {}
    stats = {"ticks": 0, "misses": 0, "lateness_us": {"p50": 9.0, "p99": 31.0, "p999": 64.0,
                                                       "max": 88.0}}
    got: dict[str, list[Any]] = {"telemetry": [], "state": [], "stats": [], "event": []}
    sidecar = Sidecar(cfg)
    try:
        deadline = time.monotonic() + WAIT_S
        i = 0
        # zenoh needs a moment to connect: keep publishing fresh data until all three arrive.
        while not (got["telemetry"] and got["state"] and got["stats"]):
            assert time.monotonic() < deadline, f"subscriber got only {got}"
            for _ in range(25):
                row = _sample(i, rng)
                assert rings.samples.push(row)
                pushed[row[1]] = row
                i += 1
            stats["ticks"] = i
            assert rings.messages.push(MSG_STATS, json.dumps(stats).encode())
            sidecar.drain()
            try:
                name, payload = out.get(timeout=REPUBLISH_S)
                got[name].append(payload)
                while True:
                    name, payload = out.get_nowait()
                    got[name].append(payload)
            except queue.Empty:
                pass
    finally:
        sidecar.close()

    for batch in got["telemetry"]:
        assert batch["fields"] == list(FIELDS)
        for row in batch["rows"]:
            assert tuple(row) == pushed[row[1]]     # exact float round trip through JSON
    for st in got["stats"]:
        assert st["lateness_us"] == stats["lateness_us"] and 0 < st["ticks"] <= i
    state = got["state"][0]
    assert set(state) == {"t", "f", "fd", "x", "x_cmd", "controller", "mode", "contact"}
    source = pushed[round(state["t"] * RATE_HZ)]
    assert state["f"] == source[2] and state["x_cmd"] == source[5]
    assert state["controller"] == "variable_damping"
    assert state["mode"] == MODES[int(source[6])] and state["contact"] is bool(source[7])

    with open(cfg.record_path, "rb") as f:   # and every sample was recorded
        reader = make_reader(f)
        n = sum(1 for _ in reader.iter_messages(topics=[TELEMETRY_TOPIC]))
    assert n == i == sidecar.samples_drained


def test_state_rate_follows_sample_time_in_lockstep() -> None:
    """Lockstep drains seconds of samples at once; state still comes at ~state_hz of t."""
    throttle = StateThrottle(1.0 / 30.0)
    rng = np.random.default_rng(1)
    rows = [_sample(i, rng) for i in range(1000)]          # 2 s at 500 Hz ...
    chosen = [r for k in range(0, 1000, 400) for r in throttle.due(rows[k:k + 400])]
    times = [r[0] for r in chosen]                         # ... drained in three batches
    assert times[0] == 0.0 and 59 <= len(times) <= 61
    assert all(0.03 <= b - a <= 0.036 for a, b in zip(times, times[1:]))
    # After a gap in sample time the grid restarts at the next sample (no burst).
    late = throttle.due([(10.0,), (10.01,), (10.04,)])
    assert [r[0] for r in late] == [10.0, 10.04]


def test_bad_messages_are_counted_not_fatal(rings: Rings, tmp_path: Path) -> None:
    path = str(tmp_path / "bad.mcap")
    sidecar = Sidecar(rings.config(record_path=path))
    try:
        rings.messages.push(MSG_STATS, b"{not json")
        rings.messages.push(99, b"{}")
        rings.messages.push(MSG_EVENT, b"[1, 2]")
        rings.messages.push(MSG_EVENT, b'{"kind": "fault", "code": 7}')
        assert sidecar.drain() == 4
        assert sidecar.bad_messages == 3
    finally:
        sidecar.close()
    with open(path, "rb") as f:
        events = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(
            topics=[EVENT_TOPIC])]
    assert events == [{"kind": "fault", "code": 7}]


@pytest.mark.parametrize("ending", ["stop", "sigterm"])
def test_sidecar_process_end_to_end(rings: Rings, tmp_path: Path, ending: str) -> None:
    path = str(tmp_path / "sidecar.mcap")
    cfg = rings.config(record_path=path)
    ctx = mp.get_context("spawn")
    stop_r, stop = ctx.Pipe(duplex=False)
    ready, ready_w = ctx.Pipe(duplex=False)
    child = ctx.Process(target=run_sidecar, args=(cfg, stop_r, ready_w))
    child.start()
    stop_r.close()
    ready_w.close()
    rng = np.random.default_rng(9)
    rows = [_sample(i, rng) for i in range(3000)]
    try:
        assert ready.poll(WAIT_S) and ready.recv() == "ready", "sidecar process did not come up"
        # A terminal Ctrl-C reaches the sidecar too; it must keep going and finish the file.
        os.kill(child.pid, signal.SIGINT)
        for k, row in enumerate(rows):
            assert rings.samples.push(row)
            if k in (1000, 2500):
                rings.messages.push(MSG_STATS, json.dumps({"t": row[0], "ticks": k}).encode())
        rings.messages.push(MSG_EVENT, json.dumps({"kind": "stop"}).encode())
        if ending == "stop":
            stop.send("stop")
        else:
            child.terminate()
        child.join(WAIT_S)
        assert child.exitcode == 0
    finally:
        stop.close()
        ready.close()
        if child.is_alive():
            child.kill()
            child.join()
    assert rings.samples.pending == 0 and rings.samples.dropped == 0

    with open(path, "rb") as f:
        reader = make_reader(f)     # the summary exists: the file was finished
        assert reader.get_summary() is not None
        by_topic: dict[str, list[Any]] = {}
        for _, channel, m in reader.iter_messages(log_time_order=False):
            by_topic.setdefault(channel.topic, []).append((m.log_time, json.loads(m.data)))
    telemetry = by_topic[TELEMETRY_TOPIC]
    assert [tuple(d[k] for k in FIELDS) for _, d in telemetry] == rows
    assert [d["ticks"] for _, d in by_topic[STATS_TOPIC]] == [1000, 2500]
    assert by_topic[STATS_TOPIC][0][0] == T0_NS + round(rows[1000][0] * 1e9)
    assert by_topic[EVENT_TOPIC][-1][1] == {"kind": "stop"}


ORPHAN_SCRIPT = """
import multiprocessing as mp, os, sys
from hil.wire.ring import MessageRing, SampleRing
from hil.telemetry.sidecar import run_sidecar
from hil.telemetry.sidecar_config import SidecarConfig

if __name__ == "__main__":
    fields = ("t", "f", "fd", "x", "x_cmd", "mode", "contact")
    samples, messages = SampleRing.create(len(fields), 256), MessageRing.create(8, 128)
    cfg = SidecarConfig(rig="orphan", controller="c", fields=fields, mode_names=("m",),
                        record_path=sys.argv[1], listen=(), connect=(), telemetry_enabled=False,
                        sample_ring=samples.name, sample_capacity=256,
                        message_ring=messages.name, message_capacity=8,
                        message_slot_size=128, t0_epoch_ns=0)
    ctx = mp.get_context("spawn")
    stop_r, stop_w = ctx.Pipe(duplex=False)
    ready_r, ready_w = ctx.Pipe(duplex=False)
    ctx.Process(target=run_sidecar, args=(cfg, stop_r, ready_w)).start()
    assert ready_r.poll(15) and ready_r.recv() == "ready"
    for i in range(200):
        samples.push((i / 100, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0))
    os._exit(0)   # die without setting stop, as a crashed control process would
"""


def test_sidecar_finishes_the_file_when_its_parent_dies(tmp_path: Path) -> None:
    script = tmp_path / "orphan.py"
    script.write_text(ORPHAN_SCRIPT)
    path = tmp_path / "orphan.mcap"
    repo = str(Path(__file__).resolve().parent.parent)
    # The sidecar inherits the script's stdout, so this returns only once the sidecar is gone.
    proc = subprocess.run([sys.executable, str(script), str(path)], cwd=repo,
                          env={**os.environ, "PYTHONPATH": repo}, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None    # finished, not cut
        rows = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=[TELEMETRY_TOPIC])]
    assert [r["t"] for r in rows] == [i / 100 for i in range(200)]


def test_panel_renders_state_stats_and_events() -> None:
    panel = Panel("lab")
    assert "mode —" in panel.state_line() and "ticks —" in panel.stats_line()
    panel.on_state({"t": 1.5, "f": 5.0123, "fd": 5.0, "x": 0.0102, "x_cmd": 0.0103,
                    "controller": "adaptive", "mode": "track", "contact": True})
    panel.on_stats({"ticks": 1500, "misses": 2,
                    "lateness_us": {"p50": 11.2, "p99": 40.0, "p999": 95.0, "max": None}})
    for k in range(7):
        panel.on_event({"t": 0.1 * k, "kind": "contact", "contact": k % 2 == 0})
    lines = panel.lines()
    assert "controller adaptive  mode track  contact yes" in lines[0]
    assert "f 5.012 N" in lines[0] and "x 10.2000 mm" in lines[0]
    assert "ticks 1500  misses 2  lateness p50 11  p99 40  p99.9 95  max — µs" in lines[1]
    assert len(lines) == 8 and "t 0.200 s  contact" in lines[3] and "t 0.600" in lines[7]


def test_watch_shows_live_data_and_stops() -> None:
    endpoint = _free_endpoint()
    out = io.StringIO()
    stop = threading.Event()
    result: list[int] = []
    with TelemetryPublisher(RIG, listen=[endpoint]) as pub:
        viewer = threading.Thread(
            target=lambda: result.append(watch(RIG, connect=[endpoint], out=out, stop=stop)))
        viewer.start()
        try:
            deadline = time.monotonic() + WAIT_S
            while "event t 2.000 s  fault" not in out.getvalue():
                assert time.monotonic() < deadline, out.getvalue()
                pub.publish_state({"t": 2.0, "f": 4.5, "fd": 5.0, "x": 0.001, "x_cmd": 0.002,
                                   "controller": "baseline", "mode": "track", "contact": True})
                pub.publish_stats({"ticks": 42, "misses": 1, "lateness_us": {
                    "p50": 10, "p99": 20, "p999": 30, "max": 40}})
                pub.publish_event({"t": 2.0, "kind": "fault", "code": 3})
                stop.wait(REPUBLISH_S)
            while "ticks 42" not in out.getvalue():
                assert time.monotonic() < deadline, out.getvalue()
                pub.publish_stats({"ticks": 42, "misses": 1, "lateness_us": {
                    "p50": 10, "p99": 20, "p999": 30, "max": 40}})
                stop.wait(REPUBLISH_S)
        finally:
            stop.set()
            viewer.join(WAIT_S)
    assert result == [0]
    text = out.getvalue()
    assert "\x1b[" not in text                    # not a tty: plain lines
    assert "controller baseline  mode track" in text and "max 40 µs" in text
    assert "no data" not in text


def test_watch_redraws_in_place_on_a_terminal() -> None:
    endpoint = _free_endpoint()
    master, slave = pty.openpty()
    term = os.fdopen(slave, "w", encoding="utf-8")
    stop = threading.Event()
    result: list[int] = []
    seen = b""
    with TelemetryPublisher(RIG, listen=[endpoint]) as pub:
        viewer = threading.Thread(
            target=lambda: result.append(watch(RIG, connect=[endpoint], out=term, stop=stop)))
        viewer.start()
        try:
            deadline = time.monotonic() + WAIT_S
            # Two redraws with data, each from the cursor's home position over the last one.
            while seen.count(b"controller pty") < 2 or seen.count(b"\x1b[H") < 2:
                assert time.monotonic() < deadline, seen
                pub.publish_state({"t": 1.0, "f": 1.0, "fd": 1.0, "x": 0.0, "x_cmd": 0.0,
                                   "controller": "pty", "mode": "idle", "contact": False})
                ready, _, _ = select.select([master], [], [], REPUBLISH_S)
                if ready:
                    seen += os.read(master, 65536)
        finally:
            stop.set()
            viewer.join(WAIT_S)
            term.close()
            os.close(master)
    assert result == [0]
    assert b"\x1b[2K" in seen and b"contact no" in seen


def test_watch_says_when_nothing_arrives() -> None:
    endpoint = _free_endpoint()   # nobody listens here
    out = io.StringIO()
    code = watch("ghost", connect=[endpoint], duration_s=0.6, no_data_timeout_s=0.2, out=out)
    assert code == 1
    assert f"no data from hil/ghost/* on {endpoint}: is the daemon running?" in out.getvalue()
    with pytest.raises(ValueError, match="list of zenoh endpoints"):
        watch("ghost", connect=[])
