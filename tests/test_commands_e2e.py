"""Commands with authority end to end: `hil run` in real time, `hil cmd` from other processes.

The daemon listens on a free loopback port with its token in a temporary directory; every
command goes through zenoh to the sidecar, through the shared-memory mailbox to the loop, and
back. The recording then holds every command, accepted or refused.
"""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rigutil import ROOT, free_port, mcap_finished, read_mcap
from test_processes import Daemon

CMD_TIMEOUT_S = 30.0


class ZenohDaemon(Daemon):
    """The daemon of test_processes on a rig file of its own, with telemetry on a free port."""

    def __init__(self, tmp_path: Path, rig: Path) -> None:  # noqa: D107 - replaces Daemon's start
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.token_dir = tmp_path / "tokens"
        self.record = tmp_path / "run.mcap"
        self.sock_path = str(tmp_path / "notify.sock")
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(self.sock_path)
        env = dict(os.environ, PYTHONPATH=str(ROOT), NOTIFY_SOCKET=self.sock_path, HIL_TOKEN_DIR=str(self.token_dir))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "hil.cli", "run", str(rig), "--listen", self.endpoint, "--record", str(self.record)],
            cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
            start_new_session=True)
        self.stderr = ""

    def cmd(self, *words: str, token_dir: Path | None = None) -> subprocess.CompletedProcess[str]:
        # the user's own token directory is searched too: point it at an empty one
        home = self.token_dir.parent / "home"
        env = dict(os.environ, PYTHONPATH=str(ROOT), HIL_TOKEN_DIR=str(token_dir or self.token_dir),
                   HOME=str(home), XDG_STATE_HOME=str(home / "state"))
        return subprocess.run([sys.executable, "-m", "hil.cli", "cmd", "default", *words, "--connect", self.endpoint],
                              env=env, capture_output=True, text=True, timeout=CMD_TIMEOUT_S)


@pytest.fixture
def zdaemon(tmp_path: Path):
    made: list[Daemon] = []

    def start(extra_toml: str = "") -> ZenohDaemon:
        text = (ROOT / "deploy/rigs/default.toml").read_text().replace("\n[telemetry]", "\n" + extra_toml + "\n[telemetry]")
        rig = tmp_path / "rig.toml"
        rig.write_text(text)
        d = ZenohDaemon(tmp_path, rig)
        made.append(d)
        d.wait_for("STATUS=default: contact")
        return d

    yield start
    for d in made:
        d.close()


def _commands(rec: dict) -> list[dict]:
    return [e for e in rec["/event"] if e["kind"] == "command"]


def test_commands_reach_the_loop_and_every_one_is_recorded(zdaemon, tmp_path: Path) -> None:
    d = zdaemon()
    token = (d.token_dir / "default.token").read_text().strip()
    assert oct((d.token_dir / "default.token").stat().st_mode & 0o777) == "0o640"

    r = d.cmd("set_force", "5", "0.2")
    assert r.returncode == 0, r.stderr
    assert "to 5 N over 0.2 s" in r.stdout
    r = d.cmd("tare")
    assert r.returncode == 1 and "tare refused: the rig is in contact" in r.stderr
    r = d.cmd("set_force", "50")
    assert r.returncode == 1 and "safety.max_force_N = 40 N" in r.stderr
    r = d.cmd("set_force", "fast")
    assert r.returncode == 2  # refused locally, never sent
    r = d.cmd("stop", token_dir=tmp_path / "elsewhere")
    assert r.returncode == 2 and "token" in r.stderr
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-m", "hil.cli", "cmd", "default", "stop", "--connect", d.endpoint,
                        "--token", "0" * 64], env=env, capture_output=True, text=True, timeout=CMD_TIMEOUT_S)
    assert r.returncode == 1 and "token is missing or wrong" in r.stderr
    r = d.cmd("switch_controller", "impedance")
    assert r.returncode == 0 and "switched to impedance" in r.stdout, r.stderr
    r = d.cmd("info")
    assert r.returncode == 0
    info = json.loads(r.stdout)
    assert info["rig"] == "default" and info["devices"]["axis"] == "sim://ethercat"
    r = d.cmd("stop")
    assert r.returncode == 0, r.stderr
    assert d.finish() == 0, d.stderr

    assert mcap_finished(d.record)
    rec = read_mcap(d.record)
    cmds = _commands(rec)
    by_loop = [(c["verb"], c["accepted"]) for c in cmds if c["by"] == "loop"]
    assert by_loop == [("set_force", True), ("tare", False), ("set_force", False), ("switch_controller", True),
                       ("stop", True)]
    refused_by_sidecar = [c for c in cmds if c["by"] == "sidecar"]
    assert len(refused_by_sidecar) == 1 and "token" in refused_by_sidecar[0]["reason"]
    raw = d.record.read_bytes()
    assert token.encode() not in raw and b"0" * 64 not in raw  # no token in the recording
    tel = rec["/telemetry"]
    t_set = cmds[0]["t"]
    settled = [r["fd"] for r in tel if t_set + 0.3 < r["t"] < cmds[3]["t"]]
    assert settled and all(abs(fd - 5.0) < 1e-9 for fd in settled)


def test_a_held_fault_is_resumed_by_reset_fault(zdaemon) -> None:
    d = zdaemon('[safety.actions]\nlimit = "hold"\n')
    # freeze the control process for 70 ms: a stall (limit class) shorter than the drive's 100 ms watchdog
    os.kill(d.proc.pid, signal.SIGSTOP)
    time.sleep(0.07)
    os.kill(d.proc.pid, signal.SIGCONT)
    d.wait_for("STATUS=default: fault")
    r = d.cmd("reset_fault")
    assert r.returncode == 0 and "resumed after" in r.stdout, r.stderr
    d.wait_for("STATUS=default: contact (fault reset)")
    r = d.cmd("reset_fault")
    assert r.returncode == 1 and "no held fault" in r.stderr
    assert d.cmd("stop").returncode == 0
    assert d.finish() == 0, d.stderr  # the fault was reset: a clean stop
    rec = read_mcap(d.record)
    (fault,) = [e for e in rec["/event"] if e["kind"] == "fault"]
    assert fault["action"] == "hold" and "stalled" in fault["reason"]
