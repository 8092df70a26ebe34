"""Shared fixtures: every test is checked for leaked threads, child processes and ptys."""
from __future__ import annotations

import multiprocessing
import os
import threading
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_RIG = ROOT / "deploy" / "rigs" / "default.toml"


def _pty_fds() -> set[str]:
    out = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith("/dev/pts/") or target == "/dev/ptmx":
            out.add(f"{fd}->{target}")
    return out


def pytest_addoption(parser: pytest.Parser) -> None:
    """Contract tests (tests/test_contract.py) run against the twins, or against hardware when given."""
    parser.addoption("--device-ft", default=None, metavar="URL",
                     help="run the F/T contract suite against this KWR75, e.g. serial:///dev/ttyUSB0?baudrate=460800")
    parser.addoption("--device-axis", default=None, metavar="URL",
                     help="run the axis contract suite against this drive, e.g. ethercat://eth0?slave=1 "
                          "(it MOVES the axis by 10 µm: clear the workspace)")
    parser.addoption("--device-can-axis", default=None, metavar="URL",
                     help="run the CANopen CiA 402 contract suite against this drive, e.g. can://socketcan/can0?node=2 "
                          "(it MOVES the axis by 10 µm: clear the workspace)")
    parser.addoption("--device-can-counts-per-m", default=None, metavar="N",
                     help="encoder counts per metre of the --device-can-axis drive")
    parser.addoption("--device-jr3", default=None, metavar="URL",
                     help="run the JR3 contract suite against this sensor, e.g. jr3://pci/0000:03:00.0?channel=0 "
                          "(it resets the sensor's DSP offsets to the current reading)")


def _os_children() -> set[int]:
    """Live child processes of this one, however started (multiprocessing, subprocess, ...)."""
    me = str(os.getpid())
    out = set()
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open(f"/proc/{pid}/stat") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if fields[1] == me and fields[0] != "Z":
            out.add(int(pid))
    return out


# every block this test session's processes create (rings, wires, in children too: spawn passes
# the environment on) carries this prefix, so another pytest or daemon on the machine is not
# blamed on a test of this one
SHM_PREFIX = f"hiltest{os.getpid()}"
os.environ["HIL_SHM_PREFIX"] = SHM_PREFIX


def _shm_blocks() -> set[str]:
    try:
        return {n for n in os.listdir("/dev/shm") if n.startswith(SHM_PREFIX + "-")}
    except OSError:
        return set()


@pytest.fixture(autouse=True)
def no_leaks():
    """Fail a test that leaves a thread, a child process, a pty fd or a shared-memory block behind."""
    threads = {t.ident for t in threading.enumerate()}
    ptys = _pty_fds()
    children_before = _os_children()
    shm_before = _shm_blocks()
    yield
    children = multiprocessing.active_children()
    for c in children:
        c.join(2.0)
    alive = [c for c in multiprocessing.active_children()]
    new_threads = [t for t in threading.enumerate() if t.ident not in threads and t.is_alive()]
    for t in new_threads:
        t.join(2.0)
    new_threads = [t for t in new_threads if t.is_alive()]
    leaked_ptys = _pty_fds() - ptys
    problems = []
    # the resource tracker (multiprocessing's own helper, shared by the session) may start lazily
    others = {p for p in _os_children() - children_before if "resource_tracker" not in _cmdline(p)}
    if others:
        problems.append(f"OS child processes left running: {sorted((p, _cmdline(p)) for p in others)}")
    leaked_shm = _shm_blocks() - shm_before
    if leaked_shm:
        problems.append(f"shared-memory blocks left in /dev/shm: {sorted(leaked_shm)}")
    if alive:
        problems.append(f"child processes left running: {alive}")
    if new_threads:
        problems.append(f"threads left running: {new_threads}")
    if leaked_ptys:
        problems.append(f"pty fds left open: {sorted(leaked_ptys)}")
    if problems:
        for c in alive:
            c.kill()
        pytest.fail("; ".join(problems))


def _cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as fh:
            return fh.read().replace(b"\0", b" ").decode(errors="replace").strip()
    except OSError:
        return ""


@pytest.fixture(scope="session", autouse=True)
def token_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Command tokens of the runs a test starts go to a temporary directory, never the user's."""
    d = tmp_path_factory.mktemp("tokens")
    os.environ["HIL_TOKEN_DIR"] = str(d)
    return d


@pytest.fixture
def default_rig_path() -> Path:
    return DEFAULT_RIG
