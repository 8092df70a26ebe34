"""``hil bench --ray``: rows as Ray tasks on a local cluster, against the local pool's bytes, a
stop signal, a killed and a stopped worker, and a missing ``ray``.

Each bench runs as a lab starts it (``hil bench --ray auto`` in its own process group), its
cluster on loopback and its Ray processes tagged by a ``RAY_TMPDIR`` of the test's own (inherited
by every one of them, workers too), so the test finds them in ``/proc`` and checks none is left
when the bench has ended. Every wait is bounded.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from hil.benchmark.ray_pool import MISSING_RAY
from hil.benchmark.runner import main as bench_main
from rigutil import DEFAULT_RIG, ROOT, read_mcap
from test_bench_processes import _alive, _kids, _left_alive

#: a Ray cluster starts in 10-25 s on a loaded 2-core machine
BOUND_S = 150.0
ONE_ROW = """
[bench]
duration_s = 2.0
settle_s = 0.5
baseline = "impedance"
method = "variable_damping"
"""
#: four rows of 20 s simulated (~1.5 s each): long enough to be caught in the middle
FOUR_ROWS = ONE_ROW.replace("duration_s = 2.0", "duration_s = 20.0") + \
    'sweep = { key = "task.fd_N", values = [5.0, 6.0, 7.0, 8.0] }\n'


def _rig(tmp_path: Path, bench: str) -> Path:
    text = DEFAULT_RIG.read_text().replace("force = [ { t_s = 0.0, fd_N = 10.0, ramp_s = 0.5 } ]",
                                           "fd_N = 10.0\nramp_s = 0.5")
    p = tmp_path / "ray.toml"
    p.write_text(text + bench)
    return p


@pytest.fixture
def ray_tag() -> Iterator[str]:
    """A short ``RAY_TMPDIR`` (Ray's socket paths must stay under 108 bytes) that tags the bench's Ray processes."""
    d = tempfile.mkdtemp(prefix="hilray", dir="/tmp")
    yield d
    shutil.rmtree(d, ignore_errors=True)


def _tagged(tag: str) -> list[int]:
    """Live processes whose environment carries ``RAY_TMPDIR=tag``: the cluster's, workers included."""
    want = f"RAY_TMPDIR={tag}".encode()
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/environ", "rb") as fh:
                if want in fh.read().split(b"\0") and _alive(int(entry)):
                    out.append(int(entry))
        except OSError:
            continue
    return out


def _row_workers(tag: str) -> list[int]:
    """The tagged Ray workers running a bench row (Ray titles a busy worker ``ray::<task>``)."""
    out = []
    for pid in _tagged(tag):
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as fh:
                if fh.read().startswith(b"ray::run_row"):
                    out.append(pid)
        except OSError:
            continue
    return out


def _start(rig: Path, out: Path, tag: str, *extra: str) -> subprocess.Popen[str]:
    env = dict(os.environ, RAY_TMPDIR=tag)
    return subprocess.Popen([sys.executable, "-m", "hil.cli", "bench", "--rig", str(rig), "--out", str(out),
                             "--controllers", "impedance", "--ray", "auto", "--jobs", "2", "--no-plots", *extra],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, env=env)


def _rows_running(proc: subprocess.Popen[str], tag: str, n: int) -> tuple[list[int], list[int]]:
    """Wait (bounded) until ``n`` rows run; (their workers, every tagged process seen so far)."""
    seen: set[int] = set()
    deadline = time.monotonic() + BOUND_S
    while time.monotonic() < deadline:
        seen.update(_tagged(tag), _kids(proc.pid))
        if len(busy := _row_workers(tag)) >= n:
            return busy, sorted(seen)
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.1)  # other processes' titles: no event to wait on; bounded polling
    raise AssertionError(f"the bench never ran {n} rows on its Ray cluster")


def _finish(proc: subprocess.Popen[str], tag: str, seen: list[int]) -> tuple[int, str, list[int]]:
    """The bench's status and stderr, and what of its Ray processes outlived it (all killed after)."""
    try:
        _out, err = proc.communicate(timeout=BOUND_S)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    left = _left_alive(sorted(set(seen) | set(_tagged(tag))))
    for k in left:
        os.kill(k, signal.SIGKILL)
    return proc.returncode, err, left


def test_a_row_on_ray_records_the_pools_bytes(tmp_path: Path, ray_tag: str) -> None:
    rig = _rig(tmp_path, ONE_ROW)
    pool_out, ray_out = tmp_path / "pool", tmp_path / "ray"
    assert bench_main(["--rig", str(rig), "--controllers", "impedance", "--out", str(pool_out), "--jobs", "1",
                       "--no-plots", "--json", str(tmp_path / "pool.json")]) == 0
    proc = _start(rig, ray_out, ray_tag, "--json", str(tmp_path / "ray.json"))
    seen: list[int] = []
    deadline = time.monotonic() + BOUND_S
    while proc.poll() is None and time.monotonic() < deadline:
        seen = sorted(set(seen) | set(_tagged(ray_tag)) | set(_kids(proc.pid)))
        time.sleep(0.1)  # collecting the cluster's pids while it lives: bounded polling
    status, err, left = _finish(proc, ray_tag, seen)
    assert status == 0, err
    assert "Traceback" not in err
    assert seen and left == []  # the cluster was there, and none of it outlived the bench
    name = "runs/default-default-impedance.mcap"
    pool_rec, ray_rec = read_mcap(pool_out / name), read_mcap(ray_out / name)
    assert len(pool_rec["/telemetry"]) > 500
    assert ray_rec["/telemetry"] == pool_rec["/telemetry"]  # the same messages, in the same order
    (pool_row,), (ray_row,) = (json.loads((tmp_path / f).read_text()) for f in ("pool.json", "ray.json"))
    assert ray_row["recording"] == str(ray_out / name)  # returned to the bench's own DIR
    for k in ("wall_s", "recording"):
        pool_row.pop(k), ray_row.pop(k)
    assert ray_row == pool_row
    assert (ray_out / "bench.md").exists() and not list((ray_out / "runs").glob("*.part"))


def test_ctrl_c_cancels_the_ray_tasks_and_writes_no_report(tmp_path: Path, ray_tag: str) -> None:
    out = tmp_path / "out"
    proc = _start(_rig(tmp_path, FOUR_ROWS), out, ray_tag)
    _busy, seen = _rows_running(proc, ray_tag, 1)
    os.killpg(proc.pid, signal.SIGINT)  # a terminal's Ctrl-C reaches the whole group
    status, err, left = _finish(proc, ray_tag, seen)
    assert status == 130, err
    assert "stopped by SIGINT" in err and "Traceback" not in err
    assert not (out / "bench.md").exists()
    assert left == []


@pytest.mark.parametrize("how", ["kill", "stop"])
def test_a_killed_or_stopped_ray_worker_fails_the_bench_naming_it(tmp_path: Path, ray_tag: str, how: str) -> None:
    out = tmp_path / "out"
    row_dirs = set(Path(tempfile.gettempdir()).glob("hil-bench-*"))
    proc = _start(_rig(tmp_path, FOUR_ROWS), out, ray_tag, "--stall-timeout", "4")
    busy, seen = _rows_running(proc, ray_tag, 1 if how == "kill" else 2)
    if how == "kill":
        os.kill(busy[0], signal.SIGKILL)
    else:
        for k in busy:
            os.kill(k, signal.SIGSTOP)
    status, err, left = _finish(proc, ray_tag, seen)
    assert status == 1, err
    if how == "kill":
        assert "bench run default / fd_N=" in err and "failed: WorkerCrashedError" in err
    else:
        assert "no bench run finished for 4 s" in err and "runs left: default / fd_N=" in err
    assert "Traceback" not in err
    assert not (out / "bench.md").exists()
    assert left == []  # a stopped worker included: the bench killed it
    assert set(Path(tempfile.gettempdir()).glob("hil-bench-*")) <= row_dirs  # nor its part-recording


def test_ray_not_installed_is_one_clear_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # what an import of a missing package finds
    rig = _rig(tmp_path, ONE_ROW)
    assert bench_main(["--rig", str(rig), "--out", str(tmp_path / "out"), "--ray", "auto"]) == 2
    err = capsys.readouterr().err
    assert err == f"hil: bench: {MISSING_RAY}\n"
    assert "pip install -e '.[ray]'" in err
    assert not (tmp_path / "out").exists()


def test_an_address_where_nothing_listens_is_refused_at_once(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import socket

    with socket.socket() as s:  # a port that was free a moment ago: nothing listens there
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rig = _rig(tmp_path, ONE_ROW)
    assert bench_main(["--rig", str(rig), "--out", str(tmp_path / "out"), "--ray", f"127.0.0.1:{port}"]) == 2
    err = capsys.readouterr().err
    assert f"--ray = '127.0.0.1:{port}'" in err and "no answer" in err and "ray start --head" in err
    assert not list((tmp_path / "out").glob("runs/*.mcap"))
