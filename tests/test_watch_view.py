"""``hil watch`` as a live terminal view: the model and frames, a pty, plain lines, reconnects."""
from __future__ import annotations

import io
import os
import pty
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import pytest

from hil.telemetry.publisher import TelemetryPublisher
from hil.tools.watch import EVENTS_SHOWN, SPARK_CHARS, Panel, mode_name, render, sparkline, watch

RIG = "v1"
WAIT_S = 15.0           # bound on every wait; never reached when healthy
REPUBLISH_S = 0.05


def _free_endpoint() -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _state(t: float, f: float | None, fd: float = 5.0, **kw: Any) -> dict[str, Any]:
    d: dict[str, Any] = {"t": t, "f": f, "fd": fd, "x": 0.0102, "x_cmd": 0.0103,
                         "controller": "variable_damping", "mode": "contact", "contact": True}
    d.update(kw)
    return d


# -- the model and render, from scripted messages ------------------------------------------

def test_sparkline_scales_between_min_and_max() -> None:
    assert sparkline([0, 1, 2, 3, 4, 5, 6, 7], 0.0, 7.0) == SPARK_CHARS
    assert sparkline([-5.0, 100.0], 0.0, 7.0) == "▁█"            # clamped to the scale
    assert sparkline([3.0, None, float("nan"), 3.0], 3.0, 3.0) == "▄  ▄"   # flat: middle
    with pytest.raises(ValueError, match="expected finite lo <= hi"):
        sparkline([1.0], 2.0, 1.0)


def test_render_status_block_and_nan_as_dash() -> None:
    m = Panel(RIG)
    frame = render(m, 100, 30, now=0.0)
    assert f"[waiting for {RIG}]" in frame and "last state never" in frame
    assert "force, last 10 s: —" in frame and "  —" in frame      # no history, no events
    m.on_state(_state(1.5, None, x=float("nan"), mode=2, controller="adaptive"), now=10.0)
    m.on_stats({"ticks": 1500, "misses": 2, "lateness_us": {"p99": 40.4, "max": None}},
               now=10.0)
    frame = render(m, 100, 30, now=10.3)
    lines = frame.split("\n")
    assert lines[0] == f"hil watch  {RIG}  [live]"
    assert "controller adaptive   mode contact   contact yes   t 1.500 s" in frame
    assert "f — N   fd 5.000 N   x — mm   x_cmd 10.3000 mm" in frame
    assert "lateness p99 40 µs   misses 2   ticks 1500   last state 0.3 s ago" in frame
    assert "\x1b" not in frame


def test_mode_names() -> None:
    assert [mode_name(i) for i in range(6)] == ["init", "approach", "contact", "retract",
                                                 "stopped", "fault"]
    assert mode_name("track") == "track" and mode_name(2.0) == "contact"
    assert mode_name(None) == "—" and mode_name(9) == "—" and mode_name(float("nan")) == "—"
    m = Panel(RIG)
    m.on_state(_state(0.1, 1.0, mode=5), now=0.0)
    assert "mode fault" in render(m, 80, 24, now=0.0)


def test_render_force_sparkline_with_fd_marked() -> None:
    m = Panel(RIG)
    # 10 s of a ramp f 0 -> 10 N at 30 Hz; fd steady at 4 N, in the 4th of 8 levels.
    for i in range(301):
        m.on_state(_state(i / 30, 10.0 * i / 300, fd=4.0), now=i / 30)
    frame = render(m, 24, 40, now=10.0).split("\n")
    head = next(i for i, ln in enumerate(frame) if ln.startswith("force, last 10 s"))
    # 20 columns of 0.5 s each: the scale is the first and last column's means.
    assert frame[head] == "force, last 10 s: 0.233 N"[:24]   # cut to the width
    f_row, fd_row = frame[head + 1], frame[head + 2]
    assert f_row.startswith("f   ") and fd_row.startswith("fd  ")
    spark = f_row[4:]
    assert len(spark) == 20 and spark[0] == "▁" and spark[-1] == "█"
    assert list(spark) == sorted(spark, key=SPARK_CHARS.index)   # a ramp never goes down
    assert set(fd_row[4:]) == {"▄"}             # (4 - 0.233) / (9.767 - 0.233) * 7 = 2.8
    wide = render(m, 200, 40, now=10.0)
    assert "force, last 10 s: 0.017 N … 9.983 N" in wide   # 196 bins of 1 or 2 samples


def test_new_run_clears_the_force_history() -> None:
    m = Panel(RIG)
    for i in range(10):
        m.on_state(_state(5.0 + i / 30, 9.0), now=i / 30)
    assert len(m.history) == 10 and m.runs == 1
    m.on_state(_state(0.0, 1.0), now=0.5)       # t went backwards: the rig restarted
    assert list(m.history) == [(0.0, 1.0, 5.0)] and m.runs == 2
    m.on_state(_state(0.1, 1.0), now=10.0)      # after a silence: a new run too
    assert m.runs == 3 and len(m.history) == 1


def test_render_events_newest_first_with_reason() -> None:
    m = Panel(RIG)
    m.on_event({"t": 0.324, "kind": "contact_made", "f": 1.2, "x": 0.001})
    m.on_event({"t": 2.5, "kind": "fault", "reason": "ft timeout", "device": "ft"})
    m.on_event({"t": 3.0, "kind": "mode", "mode": "retract", "previous": "contact",
                "why": "fault"})
    frame = render(m, 120, 30, now=0.0).split("\n")
    i = frame.index("last events:")
    assert frame[i + 1] == ('  t     3.000 s  mode  fault  mode="retract" '
                            'previous="contact"')
    assert frame[i + 2] == '  t     2.500 s  fault  ft timeout  device="ft"'
    assert frame[i + 3] == '  t     0.324 s  contact_made  f=1.2 x=0.001'
    for k in range(10):
        m.on_event({"t": 10.0 + k, "kind": "info"})
    frame = render(m, 120, 30, now=0.0).split("\n")
    i = frame.index("last events:")
    assert len(frame) == i + 1 + EVENTS_SHOWN and "t    19.000 s  info" in frame[i + 1]
    # A short terminal drops the events first, then the sparkline; never more lines than asked.
    m.on_state(_state(1.0, 5.0), now=0.0)
    assert len(render(m, 120, 24, now=0.0).split("\n")) == 4 + 3 + 1 + EVENTS_SHOWN
    short = render(m, 120, 7, now=0.0).split("\n")
    assert len(short) == 7 and short[-1].startswith("fd  ") and "last events:" not in short
    shorter = render(m, 120, 6, now=0.0).split("\n")
    assert len(shorter) == 6 and not any(ln.startswith("f   ") for ln in shorter)
    assert shorter[-2:] == ["last events:", "  t    19.000 s  info"]
    with pytest.raises(ValueError, match="render size 0x24: expected at least 1x1"):
        render(m, 0, 24)


def test_render_waiting_after_silence() -> None:
    m = Panel(RIG, stale_s=2.0)
    m.on_state(_state(1.0, 5.0), now=100.0)
    assert "[live]" in render(m, 100, 24, now=101.9)
    assert f"[waiting for {RIG} (no state for 2.5 s)]" in render(m, 100, 24, now=102.5)
    frame = render(Panel("ghost"), 100, 24, now=0.0, connect=["tcp/127.0.0.1:1"],
                   no_data_after_s=3.0)
    assert "no data from hil/ghost/* on tcp/127.0.0.1:1: is the daemon running?" in frame


# -- live runs on real zenoh sessions ------------------------------------------------------

class Viewer:
    """``watch`` on a thread, writing to ``out``; ``stop()`` ends it and gives its code."""

    def __init__(self, endpoint: str, out: Any, **kw: Any) -> None:
        self.stop_event = threading.Event()
        self.result: list[int] = []
        self.thread = threading.Thread(target=lambda: self.result.append(
            watch(RIG, connect=[endpoint], out=out, stop=self.stop_event, **kw)))
        self.thread.start()

    def stop(self) -> list[int]:
        self.stop_event.set()
        self.thread.join(WAIT_S)
        assert not self.thread.is_alive()
        return self.result


class PtyOut:
    """A pty: the view writes to the slave end, the test reads the master end."""

    def __init__(self) -> None:
        self.master, slave = pty.openpty()
        self.term = os.fdopen(slave, "w", encoding="utf-8")
        self.seen = b""

    def read(self, timeout_s: float) -> str:
        ready, _, _ = select.select([self.master], [], [], timeout_s)
        if ready:
            self.seen += os.read(self.master, 65536)
        return self.seen.decode("utf-8", "replace")

    def close(self) -> None:
        self.term.close()
        os.close(self.master)


def _until(cond: Callable[[], bool], step: Callable[[], str], what: str) -> None:
    deadline = time.monotonic() + WAIT_S
    while not cond():
        assert time.monotonic() < deadline, f"{what}: {step()[-3000:]}"
        step()


def test_pty_view_draws_in_place_and_restores_the_terminal() -> None:
    endpoint = _free_endpoint()
    term = PtyOut()
    try:
        with TelemetryPublisher(RIG, listen=[endpoint]) as pub:
            viewer = Viewer(endpoint, term.term)
            try:
                def step() -> str:
                    pub.publish_state(_state(1.0, 4.5, mode="approach", controller="ptyview"))
                    pub.publish_stats({"ticks": 7, "misses": 0, "lateness_us": {"p99": 33}})
                    return term.read(REPUBLISH_S)
                _until(lambda: "lateness p99 33 µs" in term.read(0) and "[live]" in
                       term.read(0), step, "live frame on the pty")
            finally:
                result = viewer.stop()
        text = term.read(0.2)
        while (more := term.read(0.05)) != text:
            text = more
    finally:
        term.close()
    assert result == [0]
    assert text.startswith("\x1b[?25l\x1b[?7l\x1b[H\x1b[2J")        # set up once
    assert "\x1b[H\x1b[2Khil watch  v1  [" in text and "\x1b[J" in text
    assert "controller ptyview   mode approach   contact yes" in text
    assert "f   " in text and text.endswith("\x1b[0m\x1b[?7h\x1b[?25h")   # cursor back


def test_plain_output_when_not_a_terminal() -> None:
    endpoint = _free_endpoint()
    out = io.StringIO()
    with TelemetryPublisher(RIG, listen=[endpoint]) as pub:
        viewer = Viewer(endpoint, out)
        try:
            def step() -> str:
                pub.publish_state(_state(2.0, 4.5, controller="plain"))
                pub.publish_event({"t": 2.0, "kind": "contact_made", "f": 4.5})
                time.sleep(REPUBLISH_S)   # the publisher has no event to wait on
                return out.getvalue()
            _until(lambda: "contact_made" in out.getvalue() and "controller plain" in
                   out.getvalue(), step, "plain lines")
        finally:
            assert viewer.stop() == [0]
    text = out.getvalue()
    assert "\x1b" not in text and "▁" not in text
    lines = text.splitlines()
    assert any(ln.startswith("hil/v1  controller plain  mode contact") for ln in lines)
    assert any(ln.startswith("event t 2.000 s  contact_made") for ln in lines)


@pytest.mark.parametrize("tty", [True, False], ids=["pty", "plain"])
def test_view_follows_a_restarted_rig(tty: bool) -> None:
    endpoint = _free_endpoint()
    term = PtyOut() if tty else None
    out = io.StringIO()
    stream: Any = term.term if term else out

    def text(timeout_s: float = 0.0) -> str:
        return term.read(timeout_s) if term else out.getvalue()

    try:
        viewer = Viewer(endpoint, stream, stale_s=0.5)
        try:
            with TelemetryPublisher(RIG, listen=[endpoint]) as pub:
                def first() -> str:
                    pub.publish_state(_state(3.0, 4.0, controller="first"))
                    return text(REPUBLISH_S) if term else (time.sleep(REPUBLISH_S) or text())
                _until(lambda: "controller first" in text(), first, "first rig")
            mark = len(text())
            # The rig is gone: the view says so and keeps running.
            _until(lambda: f"waiting for {RIG}" in text()[mark:],
                   lambda: text(REPUBLISH_S) if term else (time.sleep(REPUBLISH_S) or text()),
                   "waiting")
            mark = len(text())
            with TelemetryPublisher(RIG, listen=[endpoint]) as pub:   # the same port again
                def second() -> str:
                    pub.publish_state(_state(0.1, 1.0, controller="second"))
                    return text(REPUBLISH_S) if term else (time.sleep(REPUBLISH_S) or text())
                _until(lambda: "controller second" in text()[mark:], second, "restarted rig")
                if term:
                    _until(lambda: "[live]" in text()[text().rfind("controller second") - 200:],
                           second, "live again")
        finally:
            assert viewer.stop() == [0]
    finally:
        if term:
            term.close()
    if not tty:
        assert f"{RIG} is back" in out.getvalue()


def test_ctrl_c_exits_0_and_restores_the_cursor() -> None:
    endpoint = _free_endpoint()
    master, slave = pty.openpty()
    code = ("import sys\nfrom hil.tools.watch import watch\nprint('ready', file=sys.stderr, "
            f"flush=True)\nsys.exit(watch({RIG!r}, connect=[{endpoint!r}]))\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=slave, stderr=subprocess.PIPE,
                            cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    os.close(slave)
    seen = b""
    try:
        assert proc.stderr is not None and proc.stderr.readline() == b"ready\n"
        deadline = time.monotonic() + WAIT_S
        while b"waiting for v1" not in seen:        # the view is up and drawing
            assert time.monotonic() < deadline, seen
            ready, _, _ = select.select([master], [], [], 0.1)
            if ready:
                seen += os.read(master, 65536)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(WAIT_S) == 0
        while True:
            ready, _, _ = select.select([master], [], [], 0.2)
            if not ready:
                break
            try:
                chunk = os.read(master, 65536)
            except OSError:          # EIO: the child's end is closed
                break
            if not chunk:
                break
            seen += chunk
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if proc.stderr is not None:
            proc.stderr.close()
        os.close(master)
    assert seen.endswith(b"\x1b[0m\x1b[?7h\x1b[?25h")
