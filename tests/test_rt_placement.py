"""Real time on a loaded host (issue 18): the idle poller backs off while the other cores are busy,
the RT throttle is read and explained, a second real-time rig is refused its held core (naming the
holder), and the simulated world runs at SCHED_FIFO one step below the loop, on its own core."""
from __future__ import annotations

import multiprocessing as mp
import os
import select
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from hil.errors import ConfigError
from hil.system import rt
from hil.system.cores import LOCK_DIR_ENV, WORLD_CPU_ENV, claim_cores, world_cpu_env
from hil.system.rt_throttle import RtThrottle, read_rt_throttle, rt_throttle_finding
from rigutil import DEFAULT_RIG, ROOT

LINE_TIMEOUT_S = 10.0
needs_two_cpus = pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two cores")


def _line(proc: subprocess.Popen, timeout_s: float = LINE_TIMEOUT_S) -> bytes:
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
    return proc.stdout.readline() if ready else b""


# -- the idle poller -------------------------------------------------------------------------------

@needs_two_cpus
def test_the_idle_poller_backs_off_while_another_core_is_busy() -> None:
    cores = sorted(os.sched_getaffinity(0))
    status = rt.start_idle_poller(cores[-1])
    hog = subprocess.Popen(["taskset", "-c", str(cores[0]), sys.executable, "-c", "while 1: pass"])
    try:
        assert status.startswith("ok") and "backs off while the other cores are over 60% busy" in status, status
        proc = rt.idle_poller_process()
        assert proc is not None
        line = _line(proc)
        # before: the poller spun whatever the other cores did, and both vCPUs busy paused the VM
        assert line.startswith(b"backoff "), line
    finally:
        hog.kill()
        hog.wait()
        rt.stop_idle_poller()
    assert rt.idle_poller_process() is None


def _write_stat(fd: int, own: int, busy: int, idle: int) -> None:
    """A /proc/stat of the poller's core (``own``, idle) and one other, fixed width so that the
    poller never reads half a rewrite."""
    other = 0 if own else 1
    text = (f"cpu  {busy:012d} 0 0 {idle:012d} 0 0 0 0 0 0\n"
            f"cpu{other} {busy:012d} 0 0 {idle:012d} 0 0 0 0 0 0\n"
            f"cpu{own} {0:012d} 0 0 {busy + idle:012d} 0 0 0 0 0 0\nintr 0\n")
    os.pwrite(fd, text.encode(), 0)


def _drive(proc: subprocess.Popen, fd: int, own: int, counters: list[int], busy_step: int, idle_step: int) -> bytes:
    """Advance the fake counters until the poller says something (each line is the event waited on)."""
    for _ in range(int(LINE_TIMEOUT_S / 0.02)):
        counters[0] += busy_step
        counters[1] += idle_step
        _write_stat(fd, own, *counters)
        line = _line(proc, 0.02)
        if line:
            return line
    return b""


def test_the_idle_poller_resumes_once_the_other_cores_are_idle(tmp_path: Path) -> None:
    stat = tmp_path / "stat"
    stat.write_bytes(b"")
    fd = os.open(stat, os.O_RDWR)
    counters = [0, 0]
    own = max(os.sched_getaffinity(0))
    _write_stat(fd, own, *counters)
    status = rt.start_idle_poller(own, stat_path=str(stat))
    try:
        assert status.startswith("ok"), status
        proc = rt.idle_poller_process()
        assert proc is not None
        word, frac = _drive(proc, fd, own, counters, 9, 1).split()  # the other core 90 % busy
        assert word == b"backoff" and float(frac) > rt.IDLE_POLL_BUSY_ABOVE, (word, frac)
        word, frac = _drive(proc, fd, own, counters, 1, 9).split()  # ... then 10 %
        assert word == b"spin" and float(frac) < rt.IDLE_POLL_IDLE_BELOW, (word, frac)
        assert proc.poll() is None  # backed off it sleeps; it still ends when told
    finally:
        rt.stop_idle_poller()
        os.close(fd)


def test_poller_thresholds_out_of_order_are_refused() -> None:
    with pytest.raises(ValueError, match="idle_below = 0.7, busy_above = 0.5"):
        rt.start_idle_poller(0, busy_above=0.5, idle_below=0.7)


# -- the RT throttle ---------------------------------------------------------------------------------

def _kernel(tmp_path: Path, runtime: str, period: str = "1000000") -> str:
    (tmp_path / "sched_rt_runtime_us").write_text(runtime + "\n")
    (tmp_path / "sched_rt_period_us").write_text(period + "\n")
    return str(tmp_path)


def test_the_rt_throttle_is_read_and_what_it_means_at_the_rate_is_said(tmp_path: Path) -> None:
    t = read_rt_throttle(_kernel(tmp_path, "950000"))
    assert t == RtThrottle(950000, 1000000) and t.limit == 0.95 and abs(t.stop_s - 0.05) < 1e-12
    busy = rt_throttle_finding(t, 10000, load=0.99)
    assert "stopped 50 ms each 1 s, 500 deadlines at 10000 Hz" in busy and "at the limit" in busy, busy
    assert "below the limit" in rt_throttle_finding(t, 500, load=0.6)
    assert "at least 50% of its core" in rt_throttle_finding(t, 500, spin_fraction=0.5)
    assert rt_throttle_finding(read_rt_throttle(_kernel(tmp_path, "-1")), 10000, load=1.0).startswith("off")
    assert rt_throttle_finding(read_rt_throttle(str(tmp_path / "none")), 500).startswith("unknown")
    with pytest.raises(ValueError, match="rate_hz = 0"):
        rt_throttle_finding(t, 0)


def test_setup_realtime_reports_the_rt_throttle() -> None:
    granted = rt.setup_realtime(fifo=False, lock_memory=False, rate_hz=1000.0, spin_fraction=0.5)
    try:
        assert "1000 Hz" in granted["rt_throttle"] or granted["rt_throttle"].startswith(("off", "unknown")), granted
    finally:
        rt.restore_after_realtime()


# -- one core, one loop ------------------------------------------------------------------------------

def test_a_held_core_is_refused_naming_the_holder_and_unset_takes_the_next(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv(LOCK_DIR_ENV, str(tmp_path))
    first = claim_cores("a.toml", "rig-a", None, cores=[0, 1, 2, 3])
    try:
        assert (first.cpu, first.world_cpu) == (3, 2)  # the last core, as before; the world beside it
        with pytest.raises(ConfigError, match=rf"rig.cpu = 3: .*cpu 3 is held by pid {os.getpid()}, rig rig-a"):
            claim_cores("b.toml", "rig-b", 3, cores=[0, 1, 2, 3])
        second = claim_cores("b.toml", "rig-b", None, cores=[0, 1, 2, 3])
        third = claim_cores("c.toml", "rig-c", None, cores=[0, 1, 2, 3])
        assert (second.cpu, third.cpu) == (2, 1)  # never core 0, the sidecars' and the worlds'
        with pytest.raises(ConfigError, match="hold every one: cpu 3 is held by .*rig rig-a; cpu 2 .*rig rig-b; cpu 1"):
            claim_cores("d.toml", "rig-d", None, cores=[0, 1, 2, 3])
        second.release()
        assert claim_cores("d.toml", "rig-d", None, cores=[0, 1, 2, 3]).cpu == 2
    finally:
        first.release()
    with pytest.raises(ConfigError, match=r"rig.cpu = 7: expected one of this machine's cores .*\[0, 1\]"):
        claim_cores("a.toml", "rig-a", 7, cores=[0, 1])
    assert claim_cores("a.toml", "rig-a", None, cores=[0]).cpu is None  # one core: nothing pinned


def test_a_killed_holder_frees_its_core(tmp_path: Path, monkeypatch) -> None:
    env = dict(os.environ, **{LOCK_DIR_ENV: str(tmp_path)})
    code = ("import sys; from hil.system.cores import claim_cores; c = claim_cores('x.toml', 'other', 1, cores=[0, 1]); "
            "print('held', flush=True); sys.stdin.read()")
    holder = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env,
                              cwd=ROOT)
    try:
        assert _line(holder, 30.0) == b"held\n"
        monkeypatch.setenv(LOCK_DIR_ENV, str(tmp_path))
        with pytest.raises(ConfigError, match=rf"cpu 1 is held by pid {holder.pid}, rig other"):
            claim_cores("y.toml", "mine", 1, cores=[0, 1])
        holder.send_signal(signal.SIGKILL)  # no clean-up: the kernel drops the flock
        holder.wait(30.0)
        claim_cores("y.toml", "mine", 1, cores=[0, 1]).release()
    finally:
        if holder.poll() is None:
            holder.kill()
            holder.wait()


@needs_two_cpus
@pytest.mark.parametrize("asked", ["rig.cpu", "unset"])
def test_a_second_realtime_rig_is_refused_before_anything_starts(tmp_path: Path, asked: str, monkeypatch) -> None:
    cores = sorted(os.sched_getaffinity(0))
    monkeypatch.setenv(LOCK_DIR_ENV, str(tmp_path))
    claims = [claim_cores("other.toml", "other", c, cores=cores) for c in cores[1:]]
    try:
        env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        extra = ["--set", f"rig.cpu={cores[-1]}"] if asked == "rig.cpu" else []
        done = subprocess.run([sys.executable, "-m", "hil.cli", "run", str(DEFAULT_RIG), "--duration", "1",
                               "--no-telemetry", "--no-record", *extra], cwd=tmp_path, env=env, capture_output=True,
                              text=True, timeout=120)
    finally:
        for c in claims:
            c.release()
    assert done.returncode == 2, done.stderr
    assert f"cpu {cores[-1]} is held by pid {os.getpid()}, rig other" in done.stderr, done.stderr
    assert "real-time setup" not in done.stderr and "Traceback" not in done.stderr  # nothing was brought up


# -- the world process -------------------------------------------------------------------------------

def _world_setup(cpu: int | None, q: "mp.Queue") -> None:
    from sim_devices.worlds.process import _realtime

    report = _realtime(cpu)
    q.put((report, os.sched_getscheduler(0), os.sched_getparam(0).sched_priority, sorted(os.sched_getaffinity(0))))


@needs_two_cpus
def test_the_world_runs_fifo_one_below_the_loop_on_the_core_it_is_given(tmp_path: Path, monkeypatch) -> None:
    from sim_devices.worlds.process import WORLD_RT_PRIORITY

    assert WORLD_RT_PRIORITY == rt.RT_PRIORITY - 1
    cores = sorted(os.sched_getaffinity(0))
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    monkeypatch.setenv(LOCK_DIR_ENV, str(tmp_path))
    monkeypatch.delenv(WORLD_CPU_ENV, raising=False)
    claim = claim_cores("w.toml", "w", None, cores=cores)
    try:
        with world_cpu_env(claim):
            assert os.environ[WORLD_CPU_ENV] == str(claim.world_cpu)
            p = ctx.Process(target=_world_setup, args=(None, q))
            p.start()
        assert WORLD_CPU_ENV not in os.environ  # only around the spawn
        report, policy, prio, affinity = q.get(timeout=60.0)
        p.join(30.0)
    finally:
        claim.release()
    assert affinity == [claim.world_cpu] and report["affinity"] == f"ok (cpu {claim.world_cpu})"
    if report["sched_fifo"].startswith("ok"):
        assert (policy, prio) == (os.SCHED_FIFO, WORLD_RT_PRIORITY)  # before: SCHED_OTHER, an ordinary process
    else:
        assert report["sched_fifo"].startswith("refused: ")  # attempted and reported, never required


def test_rig_cpu_is_read_and_a_bad_one_is_refused_naming_the_key() -> None:
    from hil.config.load import load_config

    assert load_config(DEFAULT_RIG).cpu is None  # default: as before, the last free core
    assert load_config(DEFAULT_RIG, ["rig.cpu=1"]).cpu == 1
    for bad in ("-1", "1.5", '"last"', "true"):
        with pytest.raises(ConfigError, match=r"rig\.cpu = .*expected an integer in \[0, 4095\]"):
            load_config(DEFAULT_RIG, [f"rig.cpu={bad}"])
