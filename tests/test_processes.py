"""The daemon's processes against every signal a terminal or the OS sends (issue 6, holes 3, 4, 10).

`hil run` in real time in its own process group, as a lab starts it; the test waits for its
READY=1 on a real sd_notify socket (the loop is running), finds its children by the names they
give themselves, and then kills, stops or signals one of them. Every wait is bounded; a stopped
child is always resumed or killed before the test ends.
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rigutil import ROOT, mcap_finished, read_mcap

START_TIMEOUT_S = 60.0
#: the issue's bound: a daemon whose sidecar died or stopped exits within this, s
SIDECAR_EXIT_BOUND_S = 10.0


def _children(pid: int) -> dict[str, int]:
    """comm -> pid of the live children of ``pid``."""
    out = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as fh:
                head, rest = fh.read().rsplit(")", 1)
        except OSError:
            continue
        fields = rest.split()
        if int(fields[1]) == pid and fields[0] not in "ZX":
            out[head.split("(", 1)[1]] = int(entry)
    return out


def _state(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0]
    except OSError:
        return "gone"


def _wait_gone(pid: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if _state(pid) in ("gone", "Z", "X"):
            return True
        time.sleep(0.05)  # a grandchild: no wait() to block on; bounded polling of /proc
    return False


#: the timing limits of the rig these tests run: they are about signals and processes, not the
#: host's timing, so a shared CI host's hiccups (the world process a few tens of ms late) must not
#: end a run before the test acts; the drive's own 100 ms watchdog still holds
HOST_TOLERANT = (("stale_after_s = 0.05 ", "stale_after_s = 0.09 "), ("max_miss_rate = 0.3 ", "max_miss_rate = 1.0 "))
#: what a fault caused by the host says (hil/launch.py's attribution); only such a fault is retried
BLAMES_THE_HOST = ("the machine, not the controller, was late", "the control loop stalled", "missed")
START_ATTEMPTS = 3


def rig_file(tmp_path: Path, *replace: tuple[str, str]) -> Path:
    """The default rig with HOST_TOLERANT timing and ``replace`` applied, written to tmp_path."""
    text = (ROOT / "deploy/rigs/default.toml").read_text()
    for old, new in HOST_TOLERANT + replace:
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / "rig.toml"
    path.write_text(text)
    return path


class StartFault(AssertionError):
    """The daemon ended before the test could act."""

    def __init__(self, what: str, status: int | None, stderr: str) -> None:
        super().__init__(f"{what}; exit {status}: {stderr[-800:]}")
        self.stderr = stderr


class Daemon:
    """`hil run` in real time on a rig file, with a notify socket to know when it runs."""

    def __init__(self, tmp_path: Path, rig: Path, *args: str, telemetry: tuple[str, ...] = ("--no-telemetry",)) -> None:
        self.record = tmp_path / "run.mcap"
        if self.record.exists():  # a retried start: the earlier attempt's recording is not this one
            self.record.rename(tmp_path / f"run-{time.monotonic_ns()}.mcap")
        self.sock_path = str(tmp_path / "notify.sock")
        if os.path.exists(self.sock_path):
            os.unlink(self.sock_path)
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(self.sock_path)
        self.token_dir = tmp_path / "tokens"
        env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
                   NOTIFY_SOCKET=self.sock_path, HIL_TOKEN_DIR=str(self.token_dir))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "hil.cli", "run", str(rig), *telemetry, "--record", str(self.record), *args],
            cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
            start_new_session=True)
        self.stderr = ""

    def wait_for(self, text: str) -> None:
        """Until a notify message holds ``text`` (READY=1; STATUS=default: contact (...) ...).

        Raises:
            StartFault: the daemon ended first, or nothing came within START_TIMEOUT_S.
        """
        self.sock.settimeout(0.5)  # bounded slices, to notice a daemon that ended meanwhile
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            try:
                if text in self.sock.recv(4096).decode():
                    return
            except socket.timeout:
                pass
            if self.proc.poll() is not None:
                _, err = self.proc.communicate()
                raise StartFault(f"the daemon ended before {text!r}", self.proc.returncode, err)
        raise StartFault(f"no {text!r} within {START_TIMEOUT_S} s", self.proc.poll(), "")

    def wait_ready(self) -> None:
        self.wait_for("READY=1")

    def child(self, name: str) -> int:
        kids = _children(self.proc.pid)
        assert name in kids, f"no child named {name}: {kids}"
        return kids[name]

    def finish(self, timeout_s: float = 60.0) -> int:
        _, self.stderr = self.proc.communicate(timeout=timeout_s)
        return self.proc.returncode

    def close(self) -> None:
        """A test that failed half-way still ends its daemon: a safe stop first, so it cleans up its
        shared memory, and only then the whole group killed."""
        if self.proc.poll() is None:
            for pid in [self.proc.pid, *_children(self.proc.pid).values()]:
                os.kill(pid, signal.SIGCONT)
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.communicate(timeout=20.0)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.communicate()
        self.sock.close()


def start_daemon(made: list, tmp_path: Path, rig: Path, *args: str, until: str = "READY=1",
                 telemetry: tuple[str, ...] = ("--no-telemetry",), cls: type = None) -> "Daemon":
    """Start a daemon and wait for ``until``; a start ended by a fault that blames the host is
    tried again (at most START_ATTEMPTS), any other early end fails the test."""
    for attempt in range(START_ATTEMPTS):
        d = (cls or Daemon)(tmp_path, rig, *args, telemetry=telemetry)
        made.append(d)
        try:
            d.wait_for(until)
            return d
        except StartFault as fault:
            d.close()
            if attempt + 1 == START_ATTEMPTS or not any(b in fault.stderr for b in BLAMES_THE_HOST):
                raise
    raise AssertionError("unreachable")


@pytest.fixture
def daemon(tmp_path: Path):
    made: list[Daemon] = []

    def start(*args: str, until: str = "READY=1") -> Daemon:
        return start_daemon(made, tmp_path, rig_file(tmp_path), *args, until=until)

    yield start
    for d in made:
        d.close()


def _events(path: Path, kind: str) -> list[dict]:
    return [e for e in read_mcap(path).get("/event", []) if e["kind"] == kind]


def test_children_name_themselves(daemon) -> None:
    d = daemon()
    kids = _children(d.proc.pid)
    assert "hil-sidecar" in kids and "hil-world" in kids
    d.proc.send_signal(signal.SIGTERM)
    assert d.finish() == 0


@pytest.mark.parametrize("sig", [signal.SIGHUP, signal.SIGTSTP, signal.SIGQUIT])
def test_terminal_signals_are_a_safe_stop(daemon, sig: int) -> None:
    d = daemon(until="STATUS=default: contact")
    os.killpg(d.proc.pid, sig)  # as a terminal sends it: to the whole process group
    time.sleep(0.2)
    assert _state(d.proc.pid) != "T"  # Ctrl-Z did not freeze the loop
    assert d.finish() == 0, d.stderr
    assert mcap_finished(d.record)
    modes = [e["mode"] for e in _events(d.record, "mode")]
    assert modes[-1] == "stopped" and "retract" in modes


def test_sidecar_killed_is_exit_4_within_the_bound(daemon) -> None:
    d = daemon()
    os.kill(d.child("hil-sidecar"), signal.SIGKILL)
    t0 = time.monotonic()
    assert d.finish(timeout_s=30.0) == 4, d.stderr
    assert time.monotonic() - t0 < SIDECAR_EXIT_BOUND_S
    assert "sidecar: the recording/telemetry process exited" in d.stderr


def test_sidecar_stopped_is_exit_4_within_the_bound(daemon) -> None:
    d = daemon()
    sidecar = d.child("hil-sidecar")
    os.kill(sidecar, signal.SIGSTOP)
    t0 = time.monotonic()
    assert d.finish(timeout_s=30.0) == 4, d.stderr
    assert time.monotonic() - t0 < SIDECAR_EXIT_BOUND_S
    assert "has not drained its ring" in d.stderr and "killing it" in d.stderr
    assert _wait_gone(sidecar, 5.0)


def test_daemon_killed_leaves_a_finished_recording_that_says_so(daemon) -> None:
    d = daemon()
    sidecar, world = d.child("hil-sidecar"), d.child("hil-world")
    os.kill(d.proc.pid, signal.SIGKILL)
    d.finish()
    assert _wait_gone(sidecar, 20.0) and _wait_gone(world, 20.0)
    assert mcap_finished(d.record)
    (ended,) = _events(d.record, "recording_ended")
    assert ended["clean"] is False and "without a stop" in ended["why"]


def test_world_killed_is_a_device_fault_that_names_the_world(daemon) -> None:
    d = daemon()
    os.kill(d.child("hil-world"), signal.SIGKILL)
    assert d.finish() == 3, d.stderr
    # the whole stderr on failure: beside a CPU hog a fresh-clone run once ended in a fault
    # without these words, and pytest's truncated repr hid which fault it was
    assert "the simulated world process is gone" in d.stderr, d.stderr


def test_world_stopped_is_a_device_fault_that_names_the_world_within_the_bound(daemon) -> None:
    """A world frozen by SIGSTOP cannot report its own lag: the fault says it is stopped, and the
    daemon still ends (the world killed after its stop's bound), exit 3, its recording finished."""
    d = daemon()
    world = d.child("hil-world")
    os.kill(world, signal.SIGSTOP)
    assert d.finish(30.0) == 3, d.stderr
    assert f"the simulated world process (pid {world}) is stopped" in d.stderr, d.stderr
    assert _wait_gone(world, 5.0)
    assert mcap_finished(d.record)


def test_control_process_stalled_is_a_fault_that_says_the_loop_stalled(daemon) -> None:
    d = daemon()
    os.kill(d.proc.pid, signal.SIGSTOP)
    time.sleep(0.3)  # the stall being tested: the control process frozen for 300 ms
    os.kill(d.proc.pid, signal.SIGCONT)
    assert d.finish() == 3, d.stderr
    (fault,) = _events(d.record, "fault")
    # the drive's watchdog (100 ms) tripped too; the reason names the loop as the cause
    assert "stalled" in fault["reason"] or "missed" in fault["reason"], fault
