"""A real-time run of the default rig as a lab would start it: `hil run` in its own process.

A zenoh subscriber in another process receives telemetry, stats and events over loopback; a
SIGTERM (or a Ctrl-C's SIGINT) mid-run is a safe stop with exit status 0 and leaves a finished
MCAP file holding every sample of the run.
"""
from __future__ import annotations

import json
import multiprocessing as mp
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rigutil import ROOT, free_port, mcap_finished, read_mcap
from test_processes import rig_file

START_TIMEOUT_S = 60.0
EVENT_TIMEOUT_S = 60.0


def _subscriber(endpoint: str, rig: str, q: "mp.Queue", stop: "mp.synchronize.Event") -> None:
    from hil.telemetry.publisher import open_session

    counts = {"telemetry_rows": 0, "stats": [], "events": [], "state": 0}
    said = set()

    def on_sample(sample) -> None:
        key = str(sample.key_expr)
        data = json.loads(sample.payload.to_bytes())
        if key.endswith("/telemetry"):
            counts["telemetry_rows"] += len(data["rows"])
            counts["fields"] = data["fields"]
        elif key.endswith("/stats"):
            counts["stats"].append(data)
            if "stats" not in said:
                said.add("stats")
                q.put(("stats", None))
        elif key.endswith("/event"):
            counts["events"].append(data)
        elif key.endswith("/state"):
            counts["state"] += 1
            counts["last_state"] = data
            # the contact_made event itself happens before this subscriber is up; state says it too
            if data.get("mode") == "contact" and "contact" not in said:
                said.add("contact")
                q.put(("contact", None))

    session = open_session(connect=[endpoint])
    try:
        sub = session.declare_subscriber(f"hil/{rig}/**", on_sample)
        q.put(("ready", None))
        stop.wait(120.0)
        sub.undeclare()
    finally:
        session.close()
    q.put(("report", counts))


def _wait_line(proc: subprocess.Popen, needle: str, timeout_s: float, seen: list[str]) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        r, _, _ = select.select([proc.stderr], [], [], 0.5)
        if r:
            line = proc.stderr.readline()
            if not line:
                break
            seen.append(line)
            if needle in line:
                return
        if proc.poll() is not None:
            break
    raise AssertionError(f"daemon never printed {needle!r}; it said: {''.join(seen)}")


def _get(q: "mp.Queue", want: set[str], timeout_s: float) -> None:
    import queue

    deadline = time.monotonic() + timeout_s
    got: set[str] = set()
    while not want <= got:
        try:
            kind, _ = q.get(timeout=max(0.1, deadline - time.monotonic()))
        except queue.Empty:
            raise AssertionError(f"the subscriber never reported {sorted(want - got)} within {timeout_s} s") from None
        got.add(kind)


@pytest.mark.timeout(240)
@pytest.mark.parametrize("stop_signal", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_realtime_run_publishes_over_zenoh_and_a_stop_signal_is_a_safe_stop(tmp_path: Path, stop_signal: int) -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    record = tmp_path / "rt.mcap"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "run", str(rig_file(tmp_path)), "--listen", endpoint,
         "--record", str(record)],
        cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    stop = ctx.Event()
    sub = None
    lines: list[str] = []
    try:
        _wait_line(proc, "real-time setup", START_TIMEOUT_S, lines)
        sub = ctx.Process(target=_subscriber, args=(endpoint, "default", q, stop))
        sub.start()
        _get(q, {"ready"}, 30.0)
        _get(q, {"contact", "stats"}, EVENT_TIMEOUT_S)
        proc.send_signal(stop_signal)
        _, err = proc.communicate(timeout=60.0)
        lines.append(err)
        assert proc.returncode == 0, "".join(lines)
        said = "".join(lines)
        # the start-up report reads the kernel's RT throttle; the world says its own FIFO setup (issue 18)
        assert "rt_throttle " in said and "hil-world: real-time: " in said, said
        one_core = len(os.sched_getaffinity(0)) < 2  # nothing pinned, no poller
        assert one_core or "idle_poll off" in said or "backs off while the other cores are over" in said, said
        stop.set()
        kind, report = q.get(timeout=30.0)
        while kind != "report":
            kind, report = q.get(timeout=30.0)
        sub.join(30.0)
    finally:
        stop.set()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if sub is not None:
            sub.join(10.0)
            if sub.is_alive():
                sub.kill()
                sub.join()
        q.close()
        q.join_thread()

    assert report["telemetry_rows"] > 100
    assert {"t", "f", "fd", "x", "x_cmd"} <= set(report["fields"])
    stats = report["stats"][0]
    assert {"ticks", "misses", "lateness_us"} <= set(stats)
    assert {"p50", "p99", "p999", "max"} <= set(stats["lateness_us"])
    zenoh_modes = [e.get("mode") for e in report["events"] if e.get("kind") == "mode"]
    assert "retract" in zenoh_modes  # the safe stop, announced live
    assert report["state"] > 0 and {"t", "f", "fd", "x", "x_cmd", "controller", "mode"} <= set(report["last_state"])

    assert mcap_finished(record)
    rec = read_mcap(record)
    tel = rec["/telemetry"]
    ticks = np.array([r["tick"] for r in tel])
    assert np.array_equal(ticks, np.arange(1, len(tel) + 1))
    assert tel[-1]["mode"] == 4  # stopped
    (info,) = [e for e in rec["/event"] if e["kind"] == "info"]
    assert info["python_threads"] == 1  # the control loop is alone in its process
    assert info["realtime"]  # the real-time setup was attempted and reported
    modes = [e for e in rec["/event"] if e["kind"] == "mode"]
    assert [m["mode"] for m in modes][-2:] == ["retract", "stopped"]
    assert modes[-1]["why"] == "retracted"  # not the stop timeout
    disabled = rec["/event"][-1]
    assert disabled["kind"] == "disabled" and disabled["problems"] == [] and disabled["fault"] is None
    (made, *_) = [e for e in rec["/event"] if e["kind"] == "contact_made"]
    assert tel[-1]["x"] < made["x"] - 0.004  # backed off the surface
    assert len(tel) >= report["telemetry_rows"]


def test_realtime_run_with_a_taken_endpoint_stops_before_bring_up(tmp_path: Path) -> None:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as blocker:
        blocker.bind(("127.0.0.1", 0))
        blocker.listen(1)
        endpoint = f"tcp/127.0.0.1:{blocker.getsockname()[1]}"
        env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        done = subprocess.run(
            [sys.executable, "-m", "hil.cli", "run", str(ROOT / "deploy/rigs/default.toml"), "--listen", endpoint,
             "--record", str(tmp_path / "x.mcap"), "--duration", "1"],
            cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120,
        )
    assert done.returncode == 4, done.stderr
    assert f"Is another run listening on {endpoint}" in done.stderr
    assert "Address already in use" in done.stderr  # the sidecar's own reason, in one line
    assert "Traceback" not in done.stderr and "may be incomplete" not in done.stderr
    assert "real-time setup" not in done.stderr  # nothing was brought up
