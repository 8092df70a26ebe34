"""Which cores a real-time run takes: the loop's (``rig.cpu``, one lock per core), and the world's.

Several real-time rigs on one machine used to pin their loops to the same last core and starve
each other. A real-time run now claims its control core with a lock file per core,
``hil-cpu<N>.lock`` in ``/dev/shm`` (``HIL_LOCK_DIR`` overrides it), holding ``flock`` for as long
as it runs.

Decisions taken here:

* ``rig.cpu`` set: that core or nothing. A second run asking for a held core is refused before
  anything starts (a config error, exit 2) naming the holder (pid, rig): a core named in the rig
  is a choice the lab made (``isolcpus=``, the IRQs kept off it), and moving the loop silently
  elsewhere would break it. ``rig.cpu`` unset: the last free core, counting down, never the first
  (core 0: the sidecars, the worlds and the OS's housekeeping live there); all of them held is the
  same refusal, naming every holder. Core 0 is not handed out instead: a second run's FIFO loop
  (40) there would preempt the first run's world (39), and the two runs would starve each other
  through the world. While that was the rule here (briefly, on the shared 2-vCPU VM), one run
  saw its world fall 331 ms behind and fault at 0.03 s; one run on a loaded machine does not
  prove the cause, the priorities do. The default on an idle machine is the last core, as before.
* ``flock``, not a pid file: the kernel drops the lock when the process ends however it ends
  (SIGKILL, a crash), so no stale lock ever refuses a run; the file's text (pid, rig) is only
  what the refusal quotes. The files are left in place (unlinking would race a run that opened
  the same name); they are a few bytes each.
* ``/dev/shm``: it is shared by every user and by the service's sandbox (``PrivateTmp=`` hides
  ``/tmp``, and ``/dev/shm`` is where the runs' rings already live), so a service's run and an
  operator's both see the other's lock. A lock file another user left that this user cannot
  write is still locked through a read-only open; only its text is then the other's.
* The world process (real-time simulation) gets a core of its own where there is one: the highest
  core that is neither core 0 nor the loop's; with two cores it shares core 0 with the sidecar,
  as before. Other runs' loop cores are not avoided: testing a lock would take it for a moment,
  and a run claiming that core in that moment would be refused for nothing; a world on another
  run's loop core is one FIFO step below that loop, so it never delays it. It is told through ``HIL_WORLD_CPU`` in its environment
  (set only around its spawn: ``world_cpu_env``), since the world process imports nothing of
  ``hil``.
* Lockstep runs claim nothing: they do not pin.
"""
from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from hil.errors import ConfigError

#: where the per-core lock files live unless HIL_LOCK_DIR says otherwise
LOCK_DIR = "/dev/shm"
LOCK_DIR_ENV = "HIL_LOCK_DIR"
#: the world process's core, read by sim_devices.worlds.process
WORLD_CPU_ENV = "HIL_WORLD_CPU"


def lock_dir() -> Path:
    """The directory of the per-core lock files."""
    return Path(os.environ.get(LOCK_DIR_ENV) or LOCK_DIR)


def _lock_path(cpu: int) -> Path:
    return lock_dir() / f"hil-cpu{cpu}.lock"


def _available() -> list[int]:
    try:
        return sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return list(range(os.cpu_count() or 1))


@dataclass
class CoreClaim:
    """The control core a run holds (``cpu`` None: not pinned) and its lock; ``release`` ends it."""

    cpu: int | None
    world_cpu: int | None = None
    _fd: int | None = field(default=None, repr=False)

    def release(self) -> None:
        """Drop the lock (closing the file drops ``flock``); idempotent."""
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)


def _try_lock(cpu: int, rig: str) -> tuple[int | None, str]:
    """Lock core ``cpu``'s file: (fd, "") when taken, (None, the holder's text) when held."""
    path = _lock_path(cpu)
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        writable = True
    except PermissionError:
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
        writable = False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(fd, 200, 0).decode("utf-8", "replace").strip() or "a run that did not say"
        os.close(fd)
        return None, holder
    if writable:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()}, rig {rig}\n".encode(), 0)
    return fd, ""


def claim_cores(path: str, rig: str, cpu: int | None, *, cores: Sequence[int] | None = None) -> CoreClaim:
    """Claim the control core of a real-time run, and choose the world's.

    Args:
        path: the rig file, for the message.
        rig: the rig's name, written into the lock for whoever is refused.
        cpu: ``rig.cpu``, or None for the last free core.
        cores: the cores this process may use (default: its affinity).

    Returns:
        The claim; ``cpu`` None on a one-core machine (nothing pinned, nothing locked).

    Raises:
        ConfigError: ``rig.cpu`` is not a core of this machine, or the core(s) are held by other runs.
    """
    avail = list(cores) if cores is not None else _available()
    if cpu is not None and cpu not in avail:
        raise ConfigError(path, "rig.cpu", cpu, f"one of this machine's cores this process may use, {avail}")
    if cpu is None and len(avail) < 2:
        return CoreClaim(None)
    wanted = [cpu] if cpu is not None else sorted((c for c in avail if c != avail[0]), reverse=True)
    try:
        lock_dir().mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(path, LOCK_DIR_ENV, str(lock_dir()), f"a directory for the per-core lock files ({err.strerror})") from None
    held: list[str] = []
    for c in wanted:
        try:
            fd, holder = _try_lock(c, rig)
        except OSError as err:
            raise ConfigError(path, "rig.cpu", cpu, f"a core whose lock file {_lock_path(c)} can be opened "
                                                    f"({err.strerror})") from None
        if fd is not None:
            return CoreClaim(c, _world_cpu(avail, c), fd)
        held.append(f"cpu {c} is held by {holder}")
    if cpu is not None:
        raise ConfigError(path, "rig.cpu", cpu, f"a core no other real-time run on this machine holds, but {held[0]}. "
                                                f"Stop that run, or give this rig another core with rig.cpu (two loops "
                                                f"on one core starve each other)")
    raise ConfigError(path, "rig.cpu", "unset (the last free core)",
                      f"a free core for the loop (any but cpu {avail[0]}), but other real-time runs on this machine hold "
                      f"every one: "
                      f"{'; '.join(held)}. Stop one of them (two loops on one core starve each other)")


def _world_cpu(avail: Sequence[int], control: int) -> int | None:
    """The world's core: the highest that is neither the first nor the loop's; else the first."""
    for c in sorted(avail, reverse=True):
        if c not in (avail[0], control):
            return c
    return avail[0] if len(avail) > 1 else None


@contextlib.contextmanager
def world_cpu_env(claim: CoreClaim | None) -> Iterator[None]:
    """``HIL_WORLD_CPU`` set to the claim's world core while the world process is spawned."""
    if claim is None or claim.world_cpu is None:
        yield
        return
    old = os.environ.get(WORLD_CPU_ENV)
    os.environ[WORLD_CPU_ENV] = str(claim.world_cpu)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(WORLD_CPU_ENV, None)
        else:
            os.environ[WORLD_CPU_ENV] = old
