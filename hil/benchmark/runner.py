"""``hil bench``: every controller of every rig on every scenario of its ``[bench]``, in lockstep.

``hil bench [--rig FILE ...] [--controllers NAMES] [--out DIR] [--json FILE] [--jobs N]`` runs each
rig (default: every ``deploy/rigs/*.toml`` with a ``[bench]`` table) with each controller it has a
``[controllers.<name>]`` table for (``--controllers`` picks some; the rig's baseline is always
run, and so is the ``paper_baseline``) on each scenario of its bench (``hil.config.bench``), records each run to
``DIR/runs/<rig>-<scenario>-<controller>.mcap``, and computes every figure from the recording
(``hil.benchmark.metrics``). It writes ``DIR/bench.md`` (``hil.benchmark.report``), one PNG per scenario,
and with ``--json FILE`` one object per row.

Decisions taken here:

* Runs go to a pool of ``--jobs`` worker processes (default: the machine's cores), started with
  ``spawn``: a forked child would inherit the parent's threads' locks (zenoh's, numpy's) in
  whatever state they were. Telemetry is off in every run: parallel runs would contend for one
  zenoh port and nobody watches a bench.
* Every scenario is checked (``load_config`` with its overrides) before any run starts, so a bad
  ``[bench]`` table is a config error (exit 2), not a failure half an hour in.
* ``DIR`` is the bench's own: a rerun replaces the recordings, PNGs and ``bench.md`` it writes
  there (and nothing else). The recordings stay: each is a ``hil rerun``-able record of its row.
* JSON has no NaN or infinity: a figure that is not defined (no window) or a settling that never
  happened is ``null`` in ``--json`` ("-" and "never" in ``bench.md``).
* A row whose run ended in a fault has no error figures (``hil.benchmark.metrics``: a controller
  cannot win a row by failing early) and says so: its exit status, fault and time are in the row.
* ``--seeds N`` runs each row on N noise seeds (the scenario's seed, then +1, +2, ...): ``bench.md``
  shows each figure's median with its [min, max], and a method beats its baseline only when its
  worst seed beats the baseline's best (``hil.benchmark.spread``), so a win smaller than the
  spread is not called a win. ``--json`` keeps one row per run, with its ``seed``.
* ``--twins fast``: every row on fast twins, none compared with its paper (``hil.benchmark.fast_rows``).
* The exit status is 0 when every run ran to its end without a fault, 5 when some ended in a
  fault and 3 when every one did (bench.md is still written, those rows marked; a bench whose
  every row is a fault measured no controller: ``hil.benchmark.outcome``), 2 for a config error or a
  ``DIR`` another bench is using (an exclusive ``flock`` on ``DIR/.bench.lock``: two benches into
  one ``DIR`` would delete each other's recordings), 1 when a run could not be made (an error
  inside a worker, a worker killed, a recording that ends before its run did: a full disk), named.
* Every wait has a bound: when no run has finished for ``--stall-timeout`` seconds (default 600,
  ~60x the slowest row here) the workers are killed and the bench exits 1 naming the runs left
  (a worker stopped with SIGSTOP or hung would otherwise hang the bench).
* SIGINT, SIGTERM, SIGHUP and SIGQUIT end the bench: the workers are killed (their runs are in
  lockstep: no hardware is moving) and it exits 130 without writing ``bench.md``, so an
  interrupted bench never leaves figures of runs cut short.
"""
from __future__ import annotations

import argparse
import fcntl
import glob
import io
import json
import math
import multiprocessing
import os
import re
import signal
import sys
import time
from collections.abc import Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.benchmark.outcome import EXIT_STATUSES, exit_status
from hil.benchmark.ray_pool import AUTO, ray_missing, run_on_ray
from hil.config.bench import BenchConfig, BenchScenario
from hil.config.load import config_from_text, load_config
from hil.benchmark.fast_rows import fast_notes, mark_report, unpaper_fast_row
from hil.errors import ConfigError
from hil.runtime.fast_devices import check_twins
from hil.tools.progress import Progress
from hil.wire.ring import SHM_PREFIX_ENV

#: where the rigs live, relative to the project
RIGS_DIR = Path(__file__).resolve().parents[2] / "deploy" / "rigs"  # hil/benchmark/runner.py -> the checkout


@dataclass(frozen=True)
class Job:
    """One run of the bench: a rig file, a scenario, a controller."""

    rig_path: str
    rig: str
    scenario: BenchScenario
    controller: str
    record_path: str
    duration_s: float | None
    settle_s: float
    transient_s: float
    seed: int | None = None  # None: the scenario's own
    twins: str = "wire"  # or "fast": plain-model twins (hil run --twins), no paper comparison


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=-]+", "_", text.replace("/", "_"))


def default_rigs() -> list[str]:
    """Every rig file in ``deploy/rigs`` whose ``[bench]`` table exists, in name order."""
    out = []
    for p in sorted(RIGS_DIR.glob("*.toml")):
        try:
            if load_config(str(p)).bench is not None:
                out.append(str(p))
        except ConfigError:
            continue  # a rig that does not load is `hil check`'s to report, not the bench's
    return out


def plan(rig_paths: Sequence[str], controllers: Sequence[str] | None, out_dir: str, seeds: int = 1,
         twins: str = "wire") -> list[Job]:
    """The bench's runs, every scenario checked first (``twins``: ``"wire"`` or ``"fast"``).

    Raises:
        ConfigError: a rig without ``[bench]``, a controller it does not have, a scenario whose
            overrides do not make a valid rig (named by the rig file, the scenario and the key), or
            ``twins = "fast"`` for a scenario that cannot run on fast twins (``check_twins``).
    """
    jobs: list[Job] = []
    runs = os.path.join(out_dir, "runs")
    cfgs = [(rp, load_config(rp)) for rp in rig_paths]
    known = {c for _rp, cfg in cfgs for c in cfg.controllers}
    unknown = [c for c in controllers or () if c not in known]
    if unknown:
        rp, cfg = cfgs[0]
        raise ConfigError(rp, "--controllers", ",".join(unknown),
                          f"controllers of the rigs benched (this one has {', '.join(cfg.controllers)})")
    for rp, cfg in cfgs:
        b = cfg.bench
        if b is None:
            raise ConfigError(rp, "bench", None, "a [bench] table (the scenarios hil bench runs this rig on)")
        names = list(cfg.controllers) if not controllers else [c for c in controllers if c in cfg.controllers]
        for must in dict.fromkeys((b.ratio_baseline, b.baseline)):
            if must not in names:
                names.insert(0, must)  # the baselines always run: every row is read against them
        for sc in b.scenarios():
            try:
                check_twins(load_config(rp, list(sc.sets)), twins, True)
            except ConfigError as err:
                raise ConfigError(rp, f"bench scenario {sc.name!r}: {err.key}", err.value, err.expected) from None
            base = int(cfg.scenario.get("seed", 1))
            for ctrl in names:
                for k in range(seeds):
                    stem = f"{_slug(cfg.name)}-{_slug(sc.name)}-{_slug(ctrl)}" + (f"-seed{base + k}" if seeds > 1 else "")
                    jobs.append(Job(rp, cfg.name, sc, ctrl, os.path.join(runs, stem + ".mcap"), b.duration_s,
                                    b.settle_s, b.transient_s, base + k if seeds > 1 else None, twins))
    return jobs


def run_job(job: Job, rig_text: str | None = None) -> dict[str, Any]:
    """One lockstep run and its row (in a worker process; ``rig_text``: the rig file's text, parsed
    under ``job.rig_path``, where the file is not on the worker's machine: ``hil.benchmark.ray_pool``)."""
    from hil.benchmark.metrics import row_figures
    from hil.tools.recording import read_recording
    from hil.launch import run

    sets = [*job.scenario.sets, f'controller.name="{job.controller}"', "telemetry.enabled=false"]
    cfg = load_config(job.rig_path, sets) if rig_text is None else config_from_text(rig_text, job.rig_path, sets)
    if os.path.lexists(job.record_path):
        os.unlink(job.record_path)  # the bench's own file from an earlier bench into this DIR
    report: dict[str, Any] = {}
    t0 = time.perf_counter()
    status = run(cfg, lockstep=True, duration_s=job.duration_s, record_path=job.record_path, out=io.StringIO(),
                 report=report, seed=job.seed, twins=job.twins)
    wall = time.perf_counter() - t0
    rec = read_recording(job.record_path)
    t = rec.columns["t"]
    ticks = report.get("ticks")
    if isinstance(ticks, int) and len(t) < ticks:
        # the recorder stopped early (a full disk): figures of part of a run would pass for the whole
        raise RuntimeError(f"the recording {job.record_path} holds {len(t)} of the run's {ticks} ticks "
                           "(the recording stopped early: is the disk full?)")
    fig = row_figures(rec.columns, settle_s=job.settle_s, transient_s=job.transient_s)
    sim_s = float(t[-1] - t[0]) if len(t) else 0.0
    return {"rig": job.rig, "scenario": job.scenario.name, "controller": job.controller,
            **fig.as_dict(), "status": status, "fault": report.get("fault"), "ticks": report.get("ticks"),
            "sim_s": sim_s, "wall_s": wall, "recording": job.record_path, "rig_path": job.rig_path,
            "scenario_index": job.scenario.index, "seed": job.seed, "twins": job.twins}


def annotate(rows: list[dict[str, Any]], benches: dict[str, BenchConfig]) -> None:
    """Add the roles (``baseline``, ``paper_baseline``, ``method``), the paper's figures and, on a
    method's row, its improvement ratios (``hil.benchmark.report.row_ratios``) to each row."""
    from hil.benchmark.report import row_ratios

    for r in rows:
        b = benches[r["rig"]]
        r["baseline"] = r["controller"] == b.baseline
        r["paper_baseline"] = r["controller"] == b.ratio_baseline
        r["method"] = r["controller"] == b.method
        i = r["scenario_index"]
        r["paper"] = {m: v for m in ("max_err_N", "rms_err_N", "overshoot_pct", "settling_s")
                      if (v := b.paper_figure(r["controller"], m, i)) is not None}
        r["paper_max_err_N"] = r["paper"].get("max_err_N")
        unpaper_fast_row(r)  # a row on fast twins: no paper figure, so no ratio to it (hil.benchmark.fast_rows)
    row_ratios(rows, benches)


class Interrupted(Exception):
    """A signal asked the bench to stop."""


def _worker_init(shm_prefix: str) -> None:
    # the parent decides: a terminal's Ctrl-C reaches the whole process group, and a worker that
    # safe-stopped its run on it would hand back the figures of a run cut short
    for s in (signal.SIGINT, signal.SIGHUP, signal.SIGQUIT, signal.SIGTSTP):
        signal.signal(s, signal.SIG_IGN)
    # this bench's own block names, so the blocks of a worker it had to kill can be found and removed
    os.environ[SHM_PREFIX_ENV] = shm_prefix


def _remove_blocks(shm_prefix: str) -> None:
    """Shared-memory blocks the killed workers left (their rings), by this bench's prefix."""
    from multiprocessing import resource_tracker

    for p in glob.glob(os.path.join("/dev/shm", glob.escape(shm_prefix) + "-*")):
        try:
            os.unlink(p)
        except OSError:
            continue
        # the workers registered it with the tracker they share with this process: said removed here,
        # so the tracker does not warn at exit of a block it cannot find
        resource_tracker.unregister("/" + os.path.basename(p), "shared_memory")


def _kill_workers(ex: ProcessPoolExecutor) -> None:
    """Kill the pool's processes and reap them (bounded), then shut the pool down without waiting."""
    procs = list(getattr(ex, "_processes", {}).values())
    for p in procs:
        try:
            p.kill()
        except (OSError, AttributeError):
            pass
    for p in procs:
        p.join(timeout=5.0)
    ex.shutdown(wait=False, cancel_futures=True)


def run_bench(jobs: Sequence[Job], workers: int, progress: Progress | None = None,
              stall_timeout_s: float = 600.0) -> list[dict[str, Any]]:
    """Run the jobs in a process pool; rows in the jobs' order.

    Raises:
        RuntimeError: a run could not be made (the worker's error, with the row named), or no run
            finished for ``stall_timeout_s``.
        Interrupted: a stop signal arrived (the workers are killed first).
    """
    rows: list[dict[str, Any] | None] = [None] * len(jobs)
    ctx = multiprocessing.get_context("spawn")
    shm_prefix = f"{os.environ.get(SHM_PREFIX_ENV, 'hil')}-bench{os.getpid()}"
    ex = ProcessPoolExecutor(max_workers=max(1, min(workers, len(jobs) or 1)), mp_context=ctx,
                             initializer=_worker_init, initargs=(shm_prefix,))
    stops = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT)
    got: list[int] = []

    def _on_signal(signum: int, _frame: Any) -> None:
        got.append(signum)
        raise Interrupted(signal.Signals(signum).name)

    old = {s: signal.signal(s, _on_signal) for s in stops}
    clean = False
    try:
        pending: dict[Future[dict[str, Any]], int] = {ex.submit(run_job, j): i for i, j in enumerate(jobs)}
        done_n = 0
        while pending:
            done, _ = wait(pending, timeout=stall_timeout_s, return_when=FIRST_COMPLETED)
            if not done:
                left = ", ".join(f"{jobs[i].rig} / {jobs[i].scenario.name} / {jobs[i].controller}"
                                 for i in sorted(pending.values())[:4])
                raise RuntimeError(f"no bench run finished for {stall_timeout_s:g} s (--stall-timeout): a worker "
                                   f"is stopped or hung; runs left: {left}{' ...' if len(pending) > 4 else ''}")
            for fut in done:
                i = pending.pop(fut)
                try:
                    rows[i] = fut.result()
                except Exception as err:
                    j = jobs[i]
                    raise RuntimeError(f"bench run {j.rig} / {j.scenario.name} / {j.controller} failed: "
                                       f"{type(err).__name__}: {err}") from err
                done_n += 1
                if progress is not None:
                    progress.update(done_n)
        clean = True
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if clean:
            ex.shutdown(wait=True)
        else:
            _kill_workers(ex)
            _remove_blocks(shm_prefix)
    return [r for r in rows if r is not None]


def _lock_dir(out_dir: str) -> int:
    """An exclusive lock on ``DIR/.bench.lock`` (released when the process ends), or ConfigError."""
    path = os.path.join(out_dir, ".bench.lock")
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
        os.close(fd)
        raise ConfigError(out_dir, "--out", out_dir, f"a directory no other hil bench is writing to "
                          f"(pid {holder} holds {path})") from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return fd


def _json_default(v: Any) -> Any:
    return None


def _clean(v: Any) -> Any:
    """NaN and inf as None (JSON null)."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_clean(x) for x in v]
    return v


JSON_KEYS = ("rig", "scenario", "controller", "fd_N", "max_err_N", "rms_err_N", "overshoot_pct", "settling_s",
             "contact_losses", "paper_max_err_N", "baseline", "method", "paper_baseline", "max_ratio", "rms_ratio")


def json_rows(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows as ``--json`` writes them: the issue's keys first, then the rest."""
    out = []
    for r in rows:
        d = {k: r.get(k) for k in JSON_KEYS}
        d.update({k: v for k, v in r.items() if k not in d})
        out.append(_clean(d))
    return out


DESCRIPTION = "every controller of every rig on every scenario of its [bench], in lockstep"


def _seeds(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if not 1 <= n <= 100:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a whole number of seeds from 1 to 100")
    return n


def add_arguments(ap: argparse.ArgumentParser) -> None:
    """``[--rig FILE]... [--controllers NAMES] [--out DIR] [--json FILE] [--jobs N] [--no-plots]``."""
    ap.add_argument("--rig", action="append", default=[], metavar="FILE",
                    help="a rig file with a [bench] table (repeatable; default every deploy/rigs/*.toml with one)")
    ap.add_argument("--controllers", default=None, metavar="NAMES",
                    help="comma-separated [controllers.<name>] keys (default all; the baseline always runs)")
    ap.add_argument("--out", default="bench", metavar="DIR", help="where bench.md, the PNGs and the runs go (default ./bench)")
    ap.add_argument("--json", default=None, metavar="FILE", help="write one object per row here")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1, metavar="N", help="parallel runs (default: cores)")
    ap.add_argument("--no-plots", action="store_true", help="skip the PNGs")
    ap.add_argument("--seeds", type=_seeds, default=1, metavar="N",
                    help="run each row on N noise seeds; bench.md shows median [min, max] (default 1)")
    ap.add_argument("--stall-timeout", type=float, default=600.0, metavar="S",
                    help="give up when no run has finished for this long (default 600 s)")
    ap.add_argument("--twins", choices=("wire", "fast"), default="wire",
                    help="wire (default) or fast twins (plain models, hil run --twins): fast rows are not compared with the papers")
    ap.add_argument("--ray", default=None, metavar="ADDRESS",
                    help=f"run the rows as Ray tasks on this cluster ({AUTO}: a local one for the bench; needs the [ray] extra)")


def main(argv: Sequence[str] | None = None) -> int:
    """``hil bench``; returns the exit status."""
    ap = argparse.ArgumentParser(prog="hil bench", description=DESCRIPTION, epilog=EXIT_STATUSES,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(ap)
    a = ap.parse_args(argv)
    if a.jobs < 1:
        print(f"hil: bench: --jobs {a.jobs}: expected at least 1", file=sys.stderr)
        return 2
    if not a.stall_timeout > 0.0:
        print(f"hil: bench: --stall-timeout {a.stall_timeout}: expected a number of seconds > 0", file=sys.stderr)
        return 2
    if a.ray is not None and (missing := ray_missing()) is not None:
        print(f"hil: bench: {missing}", file=sys.stderr)
        return 2
    names = [c for c in (a.controllers or "").split(",") if c] or None
    try:
        rigs = a.rig or default_rigs()
        if not rigs:
            print(f"hil: bench: no rig with a [bench] table in {RIGS_DIR}", file=sys.stderr)
            return 2
        os.makedirs(os.path.join(a.out, "runs"), exist_ok=True)
    except ConfigError as err:
        print(f"hil: config error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"hil: bench: --out {a.out}: cannot write there ({err.strerror or err})", file=sys.stderr)
        return 2
    return _bench(a, rigs, names)


def bench(rigs: Sequence[str] | None = None, *, controllers: Sequence[str] | None = None, out: str = "bench",
          jobs: int | None = None, plots: bool = True, stall_timeout_s: float = 600.0,
          progress: Progress | None = None, seeds: int = 1, ray: str | None = None,
          twins: str = "wire") -> tuple[list[dict[str, Any]], str, float]:
    """Run a bench into ``out``, its directory locked: (the rows, the path of ``bench.md``, wall time s).

    ``rigs`` default every ``deploy/rigs/*.toml`` with a ``[bench]`` table; ``controllers`` their
    ``[controllers.<name>]`` keys (default all; the baseline always runs); ``jobs`` the parallel
    runs (default the machine's cores); ``ray`` a Ray cluster's address, or ``auto`` for a local
    one, to run the rows on instead of the local pool (``hil.benchmark.ray_pool``); ``twins`` the
    twins every row runs on (``"fast"``: no row is compared with its paper).

    Raises:
        ConfigError: no rig with a bench, a bad ``[bench]`` table, or ``out`` in use by another bench.
        OSError: ``out`` cannot be written.
        RuntimeError: a run could not be made, or no run finished for ``stall_timeout_s``.
        Interrupted: a stop signal arrived (no ``bench.md`` written).
    """
    from hil.benchmark.report import write_plots, write_report
    from hil.benchmark.spread import spread_rows

    workers = jobs if jobs is not None else (os.cpu_count() or 1)
    rigs = list(rigs) if rigs else default_rigs()
    if not rigs:
        raise ConfigError(str(RIGS_DIR), "[bench]", "none", "at least one rig file with a [bench] table")
    os.makedirs(os.path.join(out, "runs"), exist_ok=True)
    lock = _lock_dir(out)
    try:
        planned = plan(rigs, controllers, out, seeds, twins)
        benches = {c.name: c.bench for c in (load_config(r) for r in rigs)}
        benches = fast_notes(benches) if twins == "fast" else benches  # each rig's notes say so
        t0 = time.perf_counter()
        if ray is None:
            rows = run_bench(planned, workers, progress, stall_timeout_s=stall_timeout_s)
        else:
            rows = run_on_ray(planned, ray, workers, progress, stall_timeout_s=stall_timeout_s, run=run_job,
                              init=_worker_init, interrupted=Interrupted,
                              shm_prefix=f"{os.environ.get(SHM_PREFIX_ENV, 'hil')}-bench{os.getpid()}")
        wall = time.perf_counter() - t0
        annotate(rows, benches)  # type: ignore[arg-type]
        shown = spread_rows(rows)  # one row per rig, scenario and controller: medians and spreads over the seeds
        pictures = write_plots(shown, out) if plots else {}
        md = write_report(shown, benches, pictures, out, wall_s=wall, workers=workers)  # type: ignore[arg-type]
        if twins == "fast":
            mark_report(md)
    finally:
        os.close(lock)  # the flock goes with it
    return rows, md, wall


def _bench(a: argparse.Namespace, rigs: list[str], names: list[str] | None) -> int:
    """The bench of ``hil bench``'s arguments, its errors as exit statuses."""
    if a.json:
        # checked now, not after the runs: figures that cannot be written are a bench wasted
        parent = os.path.dirname(os.path.abspath(a.json))
        if (not os.path.isdir(parent) or not os.access(parent, os.W_OK) or os.path.isdir(a.json)
                or (os.path.exists(a.json) and not os.access(a.json, os.W_OK))):
            print(f"hil: bench: --json {a.json}: expected a file that can be written (in an existing, "
                  "writable directory)", file=sys.stderr)
            return 2
    try:
        n_jobs = len(plan(rigs, names, a.out, a.seeds, a.twins))
    except ConfigError as err:
        print(f"hil: config error: {err}", file=sys.stderr)
        return 2
    with Progress("bench", n_jobs) as prog:
        try:
            rows, md, wall = bench(rigs, controllers=names, out=a.out, jobs=a.jobs, plots=not a.no_plots,
                                   stall_timeout_s=a.stall_timeout, progress=prog, seeds=a.seeds, ray=a.ray,
                                   twins=a.twins)
        except ConfigError as err:
            print(f"hil: config error: {err}", file=sys.stderr)
            return 2
        except RuntimeError as err:
            print(f"hil: {err}", file=sys.stderr)
            return 1
        except Interrupted as sig:
            print(f"hil: bench: stopped by {sig}: the runs were killed and no bench.md written", file=sys.stderr)
            return 130
    if a.json:
        with open(a.json, "w", encoding="utf-8") as fh:
            json.dump(json_rows(rows), fh, indent=1, default=_json_default)
    print(f"hil: bench: {len(rows)} runs in {wall:.1f} s ({f'ray {a.ray}' if a.ray else f'{a.jobs} jobs'}): {md}")
    status, why = exit_status(rows)
    if why is not None:
        print(f"hil: bench: {why}", file=sys.stderr)
    return status
