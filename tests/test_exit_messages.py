"""Issue 20 item 7 (and item 9's last clause): exit statuses and messages.

One fault is one line with one prefix (``hil: ``), a taken port names its owner, a missing extra
is exit 2 before anything starts, foxglove-sdk's handshake noise stays out of the daemon's
stderr, and ``hil rerun`` says (and its status says) whether it matched the original.
"""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from hil.cli import main
from hil.system.port_owner import ZENOH_DEFAULT_PORT, port_owner, taken_port_text
from hil.tools.rerun import EXIT_DIFFERS
from rigutil import DEFAULT_RIG, ROOT

PYTHON = sys.executable
WAIT_S = 30.0
LAB_RIG = ROOT / "deploy" / "rigs" / "lab-example.toml"


class PortHolder:
    """A child process listening on a free loopback TCP port, named ``name`` (``/proc/<pid>/comm``)."""

    def __init__(self, name: str = "") -> None:
        code = textwrap.dedent(f"""
            import ctypes, socket, sys
            if {name!r}:
                ctypes.CDLL(None).prctl(15, ctypes.c_char_p({name!r}.encode()), 0, 0, 0)  # PR_SET_NAME
            s = socket.socket()
            s.bind(("127.0.0.1", 0))
            s.listen()
            print(s.getsockname()[1], flush=True)
            sys.stdin.read()  # held until the test closes our stdin
        """)
        self.proc = subprocess.Popen([PYTHON, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()  # the port, once it listens: the event to wait on
        assert line.strip().isdigit(), line
        self.port = int(line)

    def close(self) -> None:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.close()
        self.proc.wait(WAIT_S)
        self.proc.stdout.close()

    def __enter__(self) -> PortHolder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def test_the_owner_of_a_taken_port_is_named_from_proc() -> None:
    with PortHolder() as held:
        owner = port_owner(held.port)
        assert owner is not None and owner.pid == held.proc.pid and owner.program.startswith("python")
        text = taken_port_text(f"tcp/127.0.0.1:{held.port}")
    assert f"is taken by {owner.program} (pid {held.proc.pid}" in text and "--listen tcp/127.0.0.1:7450" in text
    assert "zenoh router" not in text and str(ZENOH_DEFAULT_PORT) not in text.split("--listen")[0]


def test_a_zenohd_holding_the_port_is_called_a_zenoh_router_and_7447_is_explained() -> None:
    with PortHolder("zenohd") as held:
        text = taken_port_text(f"tcp/127.0.0.1:{held.port}")
    assert f"is taken by zenohd (pid {held.proc.pid}" in text and ", a zenoh router" in text
    assert "7447 is zenoh's default port, where zenohd and ROS 2's rmw_zenoh router listen too" in text


def _run_until_not_refused_by_a_core_lock(args: list[str]) -> subprocess.CompletedProcess[str]:
    """``hil ARGS`` in real time; another engineer's run holding the core is retried (bounded)."""
    for _ in range(20):
        p = subprocess.run([PYTHON, "-m", "hil.cli", *args], cwd=ROOT, capture_output=True, text=True, timeout=120)
        if "is held by pid" not in p.stderr:
            return p
        subprocess.run(["sleep", "3"], check=True)  # a lock held by another run has no event to wait on
    pytest.skip("the real-time core stayed held by other runs")


def test_a_taken_zenoh_port_is_one_line_naming_its_owner_and_nothing_recorded(tmp_path: Path) -> None:
    """Before: three lines with two prefixes (``hil-sidecar: ZError ... at /root/.cargo/...``, the
    same error again with "did not start", then "removed ..."). Now one line, with the owner."""
    record = tmp_path / "run.mcap"
    with PortHolder() as held:
        p = _run_until_not_refused_by_a_core_lock(
            ["run", str(DEFAULT_RIG), "--duration", "1", "--listen", f"tcp/127.0.0.1:{held.port}", "--record", str(record)])
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 4, p.stderr
    assert len(lines) == 1 and lines[0].startswith("hil: the recording/telemetry sidecar did not start ("), lines
    assert "Address already in use" in lines[0] and f"Is another run listening on tcp/127.0.0.1:{held.port}? " in lines[0]
    assert f"tcp/127.0.0.1:{held.port} is taken by python" in lines[0] and f"pid {held.proc.pid}" in lines[0]
    assert ".cargo" not in lines[0] and "hil-sidecar" not in p.stderr
    assert f"removed {record}: the run did not start" in lines[0] and not record.exists()


def test_one_fault_is_one_line_with_the_fault_and_the_run(capsys: pytest.CaptureFixture[str]) -> None:
    """Before: "hil: run ended in a fault: ..." and then the run's figures on a second line."""
    status = main(["run", str(DEFAULT_RIG), "--lockstep", "--duration", "2", "--no-record", "--no-telemetry",
                   "--fault", "ft:silent@1"])
    lines = capsys.readouterr().err.strip().splitlines()
    assert status == 3 and len(lines) == 1, lines
    assert lines[0].startswith("hil: run ended in a fault: ft: no KWR75 frame for ") and "; default: " in lines[0]
    assert "ticks, 0 missed deadlines, ended fault" in lines[0]


def test_a_missing_pysoem_is_exit_2_before_anything_starts(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    """Before: the run started its sidecar, then bring-up failed: exit 3, "cannot bring up the rig"."""
    monkeypatch.setitem(sys.modules, "pysoem", None)  # not installed, whatever this machine has
    record = tmp_path / "lab.mcap"
    assert main(["run", str(LAB_RIG), "--duration", "1", "--record", str(record)]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith(f"hil: config error: {LAB_RIG}: devices.axis.url = 'ethercat://")
    assert "pysoem installed" in line and line.endswith("pip install -e '.[ethercat]'")
    assert not record.exists()


def test_probe_of_a_daq_without_nidaqmx_is_exit_2_not_did_not_answer(monkeypatch: pytest.MonkeyPatch,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    """Before: exit 3, "daqmx://Dev1 did not answer as a device should"."""
    monkeypatch.setitem(sys.modules, "nidaqmx", None)
    assert main(["probe", "daqmx://Dev1"]) == 2
    err = capsys.readouterr().err
    assert "did not answer" not in err and "nidaqmx installed" in err and "pip install -e '.[daqmx]'" in err


_VIEW_SCRIPT = """
import socket, sys
from hil.system import log
log.configure_if_unset()  # as the sidecar process does
from hil.telemetry.foxglove_view import FoxgloveView
from websockets.sync.client import connect
view = FoxgloveView("127.0.0.1:0", rig="noise", fields=("t", "f"))
raw = socket.create_connection(("127.0.0.1", view.port), timeout=10)
raw.close()  # a port scan, a health check: dropped without a handshake
# a real client after it: the server has taken the raw one first (one accept loop)
with connect(f"ws://127.0.0.1:{view.port}", subprotocols=["foxglove.sdk.v1"], open_timeout=10) as ws:
    ws.recv(timeout=10)  # serverInfo
view.close()
print("done", file=sys.stderr, flush=True)
"""


@pytest.mark.parametrize("level", ["info", "debug"])
def test_foxgloves_dropped_client_noise_is_debug_only(level: str) -> None:
    """Before: "Dropping client 127.0.0.1:...: handshake failed" on the daemon's stderr, bare.
    The debug run is the control: the same steps do make the SDK say it."""
    env = {**os.environ, "HIL_LOG_LEVEL": level}
    p = subprocess.run([PYTHON, "-c", _VIEW_SCRIPT], cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and p.stderr.rstrip().endswith("done"), p.stderr
    if level == "info":
        assert p.stderr.strip() == "done", p.stderr
    else:
        assert "hil: foxglove.websocket.server: Dropping client 127.0.0.1:" in p.stderr, p.stderr
        assert all(ln.startswith("hil: ") for ln in p.stderr.splitlines()[:-1]), p.stderr


def test_lines_carry_the_journals_priority_when_stderr_is_the_journal(tmp_path: Path) -> None:
    err = tmp_path / "stderr"
    code = "from hil.system import log; log.configure(); log.say('a fault', level=40); log.say('a note')"
    with open(err, "w") as fh:
        st = os.fstat(fh.fileno())
        env = {**os.environ, "JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"}
        subprocess.run([PYTHON, "-c", code], cwd=ROOT, env=env, stderr=fh, check=True, timeout=60)
    assert err.read_text().splitlines() == ["<3>hil: a fault", "<6>hil: a note"]
    p = subprocess.run([PYTHON, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True, timeout=60)
    assert p.stderr.splitlines() == ["hil: a fault", "hil: a note"]  # not the journal: plain


def _record(tmp_path: Path) -> Path:
    out = tmp_path / "a.mcap"
    assert main(["run", str(DEFAULT_RIG), "--lockstep", "--duration", "1", "--no-telemetry", "--record", str(out)]) == 0
    return out


def _with_one_sample_changed(src: Path, dst: Path, index: int) -> None:
    """A copy of ``src`` whose ``index``-th /telemetry message has one byte changed (its force)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(src, "rb") as fh, open(dst, "wb") as out:
        reader = make_reader(fh)
        header = reader.get_header()
        w = Writer(out)
        w.start(profile=header.profile, library=header.library)
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        n = 0
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                          schemas.get(channel.schema_id, 0), channel.metadata)
            data = message.data
            if channel.topic == "/telemetry":
                if n == index:
                    data = data.replace(b'"f":', b'"f": 7e3, "was":', 1)
                n += 1
            w.add_message(channels[channel.id], message.log_time, data, message.publish_time, message.sequence)
        fh.seek(0)
        for m in make_reader(fh).iter_metadata():
            w.add_metadata(m.name, dict(m.metadata))
        fh.seek(0)
        for a in make_reader(fh).iter_attachments():
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        w.finish()


def test_a_rerun_says_it_matched_and_exits_0(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    a = _record(tmp_path)
    capsys.readouterr()
    assert main(["rerun", str(a), "--record", str(tmp_path / "b.mcap")]) == 0
    err = capsys.readouterr().err
    line = err.strip().splitlines()[-1]
    assert line.startswith(f"hil: rerun: {tmp_path / 'b.mcap'} matched the original: ") and line.endswith(
        " /telemetry messages, byte for byte"), err


def test_a_rerun_that_differs_names_the_first_tick_and_exits_5(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    """Before: exit 0 and no word on whether it matched."""
    changed = tmp_path / "changed.mcap"
    _with_one_sample_changed(_record(tmp_path), changed, 123)
    capsys.readouterr()
    assert main(["rerun", str(changed), "--record", str(tmp_path / "b.mcap")]) == EXIT_DIFFERS == 5
    err = capsys.readouterr().err
    assert "did NOT match the original: the /telemetry messages differ from tick 124 on (123 equal before it" in err


def test_a_rerun_with_set_says_it_differs_but_keeps_the_runs_status(tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    a = _record(tmp_path)
    capsys.readouterr()
    assert main(["rerun", str(a), "--record", str(tmp_path / "c.mcap"), "--set", "task.force.0.fd_N=8.0"]) == 0
    err = capsys.readouterr().err
    assert "did NOT match the original" in err and "(expected to differ: task.force.0.fd_N=8.0)" in err


def test_an_unknown_log_level_is_refused_naming_it(monkeypatch: pytest.MonkeyPatch,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("HIL_LOG_LEVEL", "verbose")
    assert main(["check", str(DEFAULT_RIG)]) == 2
    assert capsys.readouterr().err.strip() == "hil: HIL_LOG_LEVEL='verbose': expected one of debug, info, warning, error"


def test_the_exit_statuses_are_in_the_epilogs(capsys: pytest.CaptureFixture[str]) -> None:
    for verb in (["perf"], ["rerun"]):
        with pytest.raises(SystemExit):
            main([*verb, "--help"])
        text = capsys.readouterr().out
        assert "exit status:" in text
    with pytest.raises(SystemExit):
        main(["perf", "--help"])
    assert "3  the rig's run ended in a fault" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["rerun", "--help"])
    assert "5  the rerun (without --set) did not match" in capsys.readouterr().out

