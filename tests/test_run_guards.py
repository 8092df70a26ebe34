"""A run's file limits and its start's leftovers (issue 17, Low 16 and 18): a start under
``ulimit -f`` is one clear error, a full disk (here: the file-size limit met mid-run, EFBIG, the
same write failure as ENOSPC for the recorder) ends with exit 4 saying so, a failed start leaves
no recording behind, and a world process that could not be started is a device error that
``Rig.close`` does not turn into an AssertionError."""
from __future__ import annotations

import dataclasses
import os
import resource
import socket
import subprocess
import sys
from pathlib import Path

from hil.config.load import load_config
from hil.launch import EXIT_SIDECAR, run
from rigutil import DEFAULT_RIG, ROOT


def _hil_run_under_fsize(tmp_path: Path, limit_bytes: int, duration_s: float) -> subprocess.CompletedProcess:
    def limit() -> None:  # in the child only: this process keeps its own limit
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, resource.RLIM_INFINITY))

    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "hil.cli", "run", str(DEFAULT_RIG), "--lockstep", "--no-telemetry",
                           "--duration", str(duration_s), "--record", str(tmp_path / "run.mcap")],
                          capture_output=True, text=True, env=env, timeout=120, preexec_fn=limit, cwd=tmp_path)


def test_a_start_under_a_small_file_size_limit_is_one_clear_error(tmp_path: Path) -> None:
    p = _hil_run_under_fsize(tmp_path, 200 * 1024, 1.0)
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr and p.stderr.count("\n") == 1, p.stderr
    assert "ulimit -f" in p.stderr and "204800 bytes" in p.stderr
    assert not (tmp_path / "run.mcap").exists()


def test_a_full_disk_mid_run_is_exit_4_and_says_so(tmp_path: Path) -> None:
    # above what the start needs (3.3 MB), below what 60 s of samples take (~5.5 MB)
    p = _hil_run_under_fsize(tmp_path, 3500 * 1024, 60.0)
    assert p.returncode == EXIT_SIDECAR, p.stderr
    assert "File too large (EFBIG)" in p.stderr
    assert "is incomplete: it holds" in p.stderr and "(exit status 4)" in p.stderr, p.stderr


def test_a_failed_start_leaves_no_recording(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("HIL_TOKEN_DIR", str(tmp_path / "tokens"))
    cfg = load_config(DEFAULT_RIG)
    with socket.socket() as busy:  # the rig's telemetry endpoint, taken
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        ep = f"tcp/127.0.0.1:{busy.getsockname()[1]}"
        cfg = dataclasses.replace(cfg, telemetry=dataclasses.replace(cfg.telemetry, enabled=True, listen=(ep,),
                                                                     connect=(), foxglove=None))
        record = tmp_path / "run.mcap"
        import io

        out = io.StringIO()
        assert run(cfg, lockstep=True, duration_s=1.0, record_path=str(record), out=out) == EXIT_SIDECAR
    assert not record.exists(), out.getvalue()
    assert "did not start" in out.getvalue() and "recorded nothing" in out.getvalue()


def _limit_leaving(spare: int) -> int:
    """The RLIMIT_NOFILE that leaves exactly ``spare`` free descriptor numbers: counted from the open
    ones, not their number, since an earlier test's closed descriptors leave holes below the highest."""
    held = {int(fd) for fd in os.listdir("/proc/self/fd")}
    limit = free = 0
    while free < spare or limit in held:
        free += limit not in held
        limit += 1
    return limit


def test_a_world_that_cannot_be_started_is_a_transport_error_not_an_assertion() -> None:
    """Out of file descriptors right at the world's start (its pipes): before, the rig's cleanup
    joined a process that never started and raised AssertionError over the real error."""
    from drivers.errors import TransportError
    from hil.runtime.rig import Rig
    from hil.system.signals import start_resource_tracker

    start_resource_tracker()
    cfg = load_config(DEFAULT_RIG)
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    seen: list[str] = []
    try:
        for spare in range(1, 16):  # fds left: too few to open the rig's pipes ... enough to start
            resource.setrlimit(resource.RLIMIT_NOFILE, (_limit_leaving(spare), hard))
            try:
                rig = Rig(cfg, lockstep=False)
            except TransportError as err:
                seen.append(str(err))
                if "could not be started" in str(err):
                    break
            except OSError as err:  # the pipes before the start: not the case under test
                seen.append(f"{type(err).__name__}: {err}")
            else:
                resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))
                rig.close()
                break
            finally:
                resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))
    finally:
        resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))
    assert any("simulated world process could not be started" in s for s in seen), seen


def test_a_summary_cut_by_the_full_disk_still_counts_the_samples_it_kept(tmp_path: Path) -> None:
    """Beside a CPU hog the full disk once hit inside the summary itself: its last bytes read as
    a footer of 6e15 bytes and the exit's line said "cannot be read back" instead of what the
    file holds. Cut a finished recording inside its summary and the count still comes out."""
    import io
    import struct

    from mcap.reader import make_reader

    from hil.run_guards import recording_shortfall

    record = tmp_path / "run.mcap"
    cfg = load_config(DEFAULT_RIG)
    cfg = dataclasses.replace(cfg, telemetry=dataclasses.replace(cfg.telemetry, enabled=False))
    report: dict = {}
    assert run(cfg, lockstep=True, duration_s=1.0, record_path=str(record), out=io.StringIO(), report=report) == 0
    with open(record, "rb") as fh:
        summary = make_reader(fh).get_summary()
    data = record.read_bytes()
    # the footer (opcode, length, summary_start, summary_offset_start, crc) sits before the 8-byte magic
    start = struct.unpack_from("<Q", data, len(data) - 8 - 29 + 9)[0]
    assert summary is not None and summary.statistics is not None
    held = sum(n for cid, n in summary.statistics.channel_message_counts.items()
               if summary.channels[cid].topic == "/telemetry")
    assert recording_shortfall(str(record), held) is None
    assert 0 < start < len(data) - 37
    for cut in (start + 1, start + 37, len(data) - 9):  # inside the summary, and the footer torn
        torn = tmp_path / f"torn{cut}.mcap"
        torn.write_bytes(data[:cut])
        why = recording_shortfall(str(torn), held + 1)
        assert why is not None and why.startswith(f"it holds {held} of the run's {held + 1} samples"), why
