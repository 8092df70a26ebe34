"""``hil bench --ray ADDRESS``: the bench's rows as Ray tasks, one CPU each.

``--ray auto`` starts a single-machine Ray cluster for the bench (``--jobs`` CPUs, no dashboard,
every server on loopback) and shuts it down after; any other value is the address of a running
cluster (``ray start --head`` prints it: ``HOST:6379``; a Ray Client ``ray://HOST:10001`` is passed
on to Ray as it is, not tested here), which the bench connects to and leaves running. Each row is one task running the pool's own
worker function (``hil.benchmark.runner.run_job``, after the pool's worker set-up): a normal Ray
task runs in its worker process's main thread, so the run's signal set-up and its shared-memory
rings work as they do in the pool, and the recorded bytes are the pool's.

Decisions taken here:

* The recording travels back as the task's result (the MCAP file's bytes), and the bench writes
  it to ``DIR/runs/`` itself: a remote cluster's nodes do not share the bench's ``/tmp`` or its
  ``DIR``, and one path for every cluster is the one the local test exercises. The worker
  records into a temporary directory of its own node (on ``auto``, inside the bench's own, so a
  killed worker's part-recording goes when the bench ends) and removes it once the bytes are read.
  The cost is a copy through Ray's object store (seed 003 records ~0.9 MB per simulated second).
* The rig file's text travels with the task and is parsed under the bench's path for it
  (``config_from_text``), so a node needs no copy of the rig, and the recording names the same
  ``config_path`` as the pool's. A node does need ``force-hil`` installed, at the bench's
  version (the recording's ``hil.rerun`` metadata names the version that ran it).
* ``num_cpus=1`` and ``max_retries=0``: Ray would otherwise rerun a task whose worker died, and a
  killed worker or node must fail its row, named, as the pool's does (with the first line of
  Ray's error, or the run's own error when the task raised one). Every task is submitted at
  once; the cluster's CPUs decide how many run together (``--jobs`` sizes only the ``auto``
  cluster, and is the worker count ``bench.md`` shows). A returned recording is written to a
  ``.part`` file and renamed, so ``DIR/runs/`` never holds half of one.
* ``auto`` binds to loopback by setting ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` before Ray is
  imported: Ray's switch for a cluster that is this machine only (its servers otherwise listen
  on every interface, and anyone who reaches them can run code here). In a process that had
  imported Ray before, the servers bind as that import decided. An address on loopback (a
  cluster started by hand on this machine, bound so) sets the same switch: Ray would otherwise
  rewrite 127.0.0.1 to the machine's outward address and retry connecting there for ever.
* An address is first probed with a TCP connection (5 s): where nothing listens, Ray's own
  connect retries for minutes, printing warnings, and the bench would sit there.
* Worker logs stay in the cluster's session logs (``log_to_driver=False``) and Ray's own log
  lines below ERROR are not printed: the bench prints its one-line result, as with the pool.
* Stopping (a stop signal, the stall bound, a failed row): the tasks left are cancelled with
  ``force=True`` (their runs are lockstep: no hardware moves). On ``auto`` the bench also
  SIGKILLs the worker processes by the pids they wrote at their start (a worker stopped with
  SIGSTOP answers no cancel) and removes the shared-memory blocks they left, by the bench's
  prefix, once the cluster is shut down (before, the raylet would print a report of each kill). On a remote cluster, disconnecting the driver ends
  the job's workers (Ray's rule), and a killed worker's blocks are removed by its own
  multiprocessing resource tracker.
* The stall bound is the pool's: no row finished for ``stall_timeout_s`` seconds ends the bench,
  naming the rows left. The wait is in steps of at most 0.5 s, and a stop signal's handler only
  notes the signal, which the loop acts on between steps: Ray checks signals inside its wait, and
  an exception raised by a handler there surfaces as a ``SystemError``.
"""
from __future__ import annotations

import dataclasses
import glob
import importlib.util
import ipaddress
import logging
import os
import shutil
import signal
import socket
import tempfile
import time
from collections.abc import Callable, Sequence
from typing import Any

from hil.errors import ConfigError
from hil.tools.progress import Progress

#: what ``--ray`` says when Ray is missing (the extras' install-hint style)
MISSING_RAY = "--ray needs ray, which is not installed: pip install -e '.[ray]'"
#: the ``--ray`` value that starts a local cluster for the bench
AUTO = "auto"
#: Ray's switch for a loopback-only cluster (read when ``ray`` is imported)
_LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
#: the longest single wait, s: a stop signal's handler runs between waits
_WAIT_STEP_S = 0.5
#: how long an address may take to accept a TCP connection, s
_PROBE_S = 5.0
_STOPS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT)


def ray_missing() -> str | None:
    """``MISSING_RAY`` when the ``ray`` package cannot be imported, else None."""
    # found, not imported: ``auto`` must set Ray's loopback switch before the import
    return MISSING_RAY if importlib.util.find_spec("ray") is None else None


def _name(job: Any) -> str:
    return f"{job.rig} / {job.scenario.name} / {job.controller}"


def run_row(run: Callable[..., dict[str, Any]], init: Callable[[str], None], job: Any, rig_text: str,
            shm_prefix: str, pid_dir: str | None) -> tuple[dict[str, Any], bytes]:
    """One row inside a Ray task: the pool's worker set-up and run, the recording's bytes back.

    Args:
        run: the pool's worker function (``run_job(job, rig_text)``).
        init: the pool's worker initialiser (signals, the bench's shared-memory prefix).
        job: the row (``hil.benchmark.runner.Job``); its ``record_path`` is the bench's, on the
            bench's machine.
        rig_text: the rig file's TOML text, parsed under ``job.rig_path``.
        shm_prefix: the bench's shared-memory block prefix.
        pid_dir: where this worker writes its pid while it runs and records its row (``auto``
            only: the bench's machine), or None (the node's temporary directory).

    Returns:
        The row (``recording`` the bench's path) and the MCAP file's bytes.

    Raises:
        Exception: whatever the run raised (it reaches the bench as the row's failure).
    """
    init(shm_prefix)
    mark = os.path.join(pid_dir, str(os.getpid())) if pid_dir else None
    if mark:
        with open(mark, "w", encoding="ascii") as fh:
            fh.write(f"{os.getpid()}\n")
    work = tempfile.mkdtemp(prefix="hil-bench-row-", dir=pid_dir)  # auto: in the bench's own, removed with it
    try:
        here = dataclasses.replace(job, record_path=os.path.join(work, os.path.basename(job.record_path)))
        row = run(here, rig_text)
        with open(here.record_path, "rb") as fh:
            data = fh.read()
        row["recording"] = job.record_path
        return row, data
    finally:
        shutil.rmtree(work, ignore_errors=True)
        if mark:
            try:
                os.unlink(mark)
            except OSError:
                pass


def _probe(address: str) -> bool:
    """Refuse an address where nothing listens, within ``_PROBE_S``; True for a loopback host.

    Raises:
        ConfigError: no TCP connection to the address's host and port (Ray's own connect would
            retry for minutes).
    """
    client = address.startswith("ray://")
    rest = address.removeprefix("ray://")
    host, sep, port_text = rest.rpartition(":")
    if not sep:
        host, port_text = rest, str(10001 if client else 6379)  # Ray's default ports
    expected = f"the address of a running Ray cluster (HOST:6379 or ray://HOST:10001, as `ray start --head` prints) or {AUTO}"
    try:
        port = int(port_text)
        with socket.create_connection((host.strip("[]"), port), timeout=_PROBE_S) as conn:
            return ipaddress.ip_address(conn.getpeername()[0]).is_loopback
    except ValueError:
        raise ConfigError("--ray", "--ray", address, expected + " (the port is not a number)") from None
    except OSError as err:
        raise ConfigError("--ray", "--ray", address, f"{expected} (no answer at {host}:{port_text} within "
                          f"{_PROBE_S:g} s: {err.strerror or err})") from None


def _connect(address: str, workers: int) -> Any:
    """Start (``auto``) or join the cluster; the ``ray`` module.

    Raises:
        ConfigError: ``address`` names no cluster that answers.
    """
    if address == AUTO:
        os.environ.setdefault(_LOOPBACK_ENV, "0")
    elif _probe(address):
        os.environ.setdefault(_LOOPBACK_ENV, "0")
    try:
        import ray
    except ImportError as err:  # found by ray_missing, yet broken
        raise ConfigError("--ray", "--ray", address, f"a ray that imports ({err}): pip install -e '.[ray]'") from None
    quiet = {"log_to_driver": False, "logging_level": logging.ERROR}
    try:
        if address == AUTO:
            ray.init(num_cpus=max(1, workers), include_dashboard=False, **quiet)
        else:
            ray.init(address=address, **quiet)
    except (ConnectionError, ValueError, RuntimeError) as err:
        ray.shutdown()
        first = (str(err).strip().splitlines() or [""])[0]
        raise ConfigError("--ray", "--ray", address, f"the address of a running Ray cluster "
                          f"(HOST:6379 or ray://HOST:10001, as `ray start --head` prints) or {AUTO} ({first})") from None
    return ray


def _failure(ray: Any, job: Any, err: BaseException) -> RuntimeError:
    """The row's failure as the pool words it: the run's own error, or Ray's (a worker or node died)."""
    cause = getattr(err, "cause", None) if isinstance(err, ray.exceptions.RayTaskError) else None
    shown = cause if isinstance(cause, BaseException) else err
    text = (str(shown).strip().splitlines() or [""])[0]
    return RuntimeError(f"bench run {_name(job)} failed: {type(shown).__name__}: {text}")


def _kill_marked(pid_dir: str) -> None:
    """SIGKILL the workers that wrote their pid into ``pid_dir`` (the ``auto`` cluster's, this machine)."""
    for p in glob.glob(os.path.join(pid_dir, "[0-9]*")):
        try:
            pid = int(os.path.basename(p))
            with open(f"/proc/{pid}/cmdline", "rb") as fh:
                if not fh.read().startswith(b"ray::"):
                    continue  # gone, and its pid already someone else's
            os.kill(pid, signal.SIGKILL)
        except (OSError, ValueError):
            continue


def _remove_blocks(shm_prefix: str) -> None:
    """The shared-memory blocks killed workers left, by the bench's prefix (their trackers are gone)."""
    for p in glob.glob(os.path.join("/dev/shm", glob.escape(shm_prefix) + "-*")):
        try:
            os.unlink(p)
        except OSError:
            continue


def _save(path: str, data: bytes) -> None:
    """Write a returned recording whole, or not at all."""
    part = path + ".part"
    with open(part, "wb") as fh:
        fh.write(data)
    os.replace(part, path)


def run_on_ray(jobs: Sequence[Any], address: str, workers: int, progress: Progress | None, *,
               stall_timeout_s: float, run: Callable[..., dict[str, Any]], init: Callable[[str], None],
               interrupted: type[Exception], shm_prefix: str) -> list[dict[str, Any]]:
    """Run the jobs as Ray tasks; rows in the jobs' order, recordings written to their paths.

    Args:
        jobs: the bench's rows (``hil.benchmark.runner.Job``).
        address: ``auto`` or a running cluster's address.
        workers: the ``auto`` cluster's CPUs.
        progress: told the number of rows done.
        stall_timeout_s: the longest time without a row finishing, s.
        run: the pool's worker function.
        init: the pool's worker initialiser.
        interrupted: raised when a stop signal arrives.
        shm_prefix: the bench's shared-memory block prefix.

    Raises:
        ConfigError: ``address`` names no cluster that answers.
        RuntimeError: a row failed (its error, or its worker or node died), named; or no row
            finished for ``stall_timeout_s``.
        Exception: ``interrupted``, when a stop signal arrived (the tasks cancelled first).
    """
    got: list[int] = []

    def _on_signal(signum: int, _frame: Any) -> None:
        # only noted: Ray's wait checks signals from C, and an exception raised there comes out as
        # a SystemError; the loop raises ``interrupted`` after the wait step (<= 0.5 s)
        got.append(signum)

    old = {s: signal.signal(s, _on_signal) for s in _STOPS}
    pid_dir = tempfile.mkdtemp(prefix="hil-bench-ray-") if address == AUTO else None
    rows: list[dict[str, Any] | None] = [None] * len(jobs)
    pending: dict[Any, int] = {}
    ray: Any = None
    clean = False
    try:
        ray = _connect(address, workers)
        if got:
            raise interrupted(signal.Signals(got[0]).name)
        task = ray.remote(num_cpus=1, max_retries=0)(run_row)
        texts: dict[str, str] = {}
        for i, j in enumerate(jobs):
            if j.rig_path not in texts:
                with open(j.rig_path, encoding="utf-8") as fh:
                    texts[j.rig_path] = fh.read()
            if os.path.lexists(j.record_path):
                os.unlink(j.record_path)  # the bench's own file from an earlier bench into this DIR
            pending[task.remote(run, init, j, texts[j.rig_path], shm_prefix, pid_dir)] = i
        deadline = time.monotonic() + stall_timeout_s
        while pending:
            if got:
                raise interrupted(signal.Signals(got[0]).name)
            left_s = deadline - time.monotonic()
            if left_s <= 0.0:
                names = ", ".join(_name(jobs[i]) for i in sorted(pending.values())[:4])
                raise RuntimeError(f"no bench run finished for {stall_timeout_s:g} s (--stall-timeout): a worker "
                                   f"is stopped or hung; runs left: {names}{' ...' if len(pending) > 4 else ''}")
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=min(_WAIT_STEP_S, left_s))
            for ref in ready:
                i = pending.pop(ref)
                try:
                    row, data = ray.get(ref)
                except ray.exceptions.RayError as err:
                    raise _failure(ray, jobs[i], err) from None
                _save(jobs[i].record_path, data)
                rows[i] = row
                deadline = time.monotonic() + stall_timeout_s
                if progress is not None:
                    progress.update(len(jobs) - len(pending))
        clean = True
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if ray is not None and not clean:
            for ref in pending:
                try:
                    ray.cancel(ref, force=True)
                except Exception:  # noqa: BLE001 - a task that already ended cannot be cancelled; the rest still are
                    continue
        if ray is not None:
            ray.shutdown()  # auto: the cluster ends; an address: this driver leaves, the cluster stays
        if pid_dir is not None:
            if not clean:
                # after the shutdown, so the raylet does not report each kill; what is left is a
                # worker that answered nothing (stopped) and still holds its row's blocks
                _kill_marked(pid_dir)
                _remove_blocks(shm_prefix)
            shutil.rmtree(pid_dir, ignore_errors=True)
    return [r for r in rows if r is not None]
