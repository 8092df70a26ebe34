"""The public Python API behind ``hil``'s lazy names: thin adapters over what the commands run.

Each function here is what a ``hil`` verb does, as a call: ``load_config`` is ``hil check``'s
reading, ``run`` is ``hil run``, ``rerun`` ``hil rerun``, ``plot_run`` ``hil plot``, ``bench``
``hil bench``; ``read_recording`` is the reader ``hil plot`` and ``hil bench`` use. They check
their arguments' types first (a wrong type is a ``TypeError`` naming the argument and what was
expected) and otherwise raise what the commands report: ``hil.errors.ConfigError`` for a rig
that is refused, ``hil.tools.recording.RecordingError`` for a file that is not a recording.

Importing this module loads only the config reader; the runtime, the sidecar, matplotlib and
the bench are imported by the call that needs them (``import hil`` loads none of them).
"""
from __future__ import annotations

import dataclasses
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, TextIO

if TYPE_CHECKING:
    from hil.config.model import RigConfig
    from hil.tools.recording import Recording

__all__ = ["load_config", "run", "read_recording", "plot_run", "plot_runs", "rerun", "bench"]


def _sets(sets: Sequence[str]) -> list[str]:
    """``sets`` as a list of ``KEY=VALUE`` strings, or TypeError (a bare string is a mistake)."""
    if isinstance(sets, (str, bytes)) or not all(isinstance(s, str) for s in sets):
        raise TypeError(f"sets = {sets!r}: expected a sequence of 'KEY=VALUE' strings, "
                        f"e.g. ['controller.name=\"impedance\"']")
    return list(sets)


def _path(name: str, value: Any) -> str:
    if not isinstance(value, (str, os.PathLike)):
        raise TypeError(f"{name} = {value!r}: expected a path (str or pathlib.Path)")
    return os.fspath(value)


def load_config(path: str | os.PathLike[str], sets: Sequence[str] = ()) -> RigConfig:
    """Read and check a rig file, with ``--set``-style overrides.

    Args:
        path: the rig's TOML file, e.g. ``deploy/rigs/default.toml``.
        sets: ``KEY=VALUE`` overrides, the value as TOML (``'controller.name="impedance"'``).

    Returns:
        The checked config (``hil.config.model.RigConfig``), what :func:`run` takes.

    Raises:
        ConfigError: the file is missing, not TOML, or a key or an override is refused (named).
        TypeError: ``path`` is not a path or ``sets`` not a sequence of strings.
    """
    from hil.config.load import load_config as _load

    return _load(_path("path", path), _sets(sets))


def run(cfg: RigConfig, *, lockstep: bool = False, duration_s: float | None = None,
        record_path: str | os.PathLike[str] | Literal[False] | None = None, seed: int | None = None,
        telemetry: bool = True, out: TextIO | None = None, twins: str = "wire") -> int:
    """Run a rig until its duration ends or a stop arrives, as ``hil run`` does.

    Args:
        cfg: from :func:`load_config`.
        lockstep: the virtual clock: deterministic, as fast as the machine goes (a simulated rig).
        duration_s: safe stop after this many seconds of loop time; None runs until a stop
            signal (Ctrl-C) or ``hil cmd RIG stop``.
        record_path: the MCAP file to write (it must not exist: recordings are never
            overwritten); None for the default ``<recording.dir>/<rig>-<timestamp>.mcap``;
            False for no recording.
        seed: the simulated world's seed (overrides ``scenario.seed``).
        telemetry: False for no zenoh session (``hil run --no-telemetry``), whatever the rig says.
        out: where the run's lines go (default stderr).
        twins: ``"wire"`` (the twins speak the devices' protocols to the real drivers) or
            ``"fast"`` (plain models without the wire: lockstep sweeps only; ``hil run --twins``).

    Returns:
        The exit status ``hil run`` would have: 0 a normal end, 3 a fault, 4 the recording or
        telemetry sidecar failed (``hil.launch.EXIT_*``).

    Raises:
        ConfigError: the recording cannot be written where asked, or ``twins`` is one the run
            cannot have (``fast`` in real time, on hardware, with faults, or a kind without one),
            before anything starts.
        TypeError: an argument of the wrong type.
    """
    from hil.config.model import RigConfig
    from hil.launch import run as _run

    if not isinstance(cfg, RigConfig):
        raise TypeError(f"cfg = {cfg!r}: expected a RigConfig, from hil.load_config(path)")
    if duration_s is not None and (isinstance(duration_s, bool) or not isinstance(duration_s, (int, float))
                                   or not (duration_s > 0 and math.isfinite(duration_s))):
        raise TypeError(f"duration_s = {duration_s!r}: expected a positive number of seconds, or None")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise TypeError(f"seed = {seed!r}: expected a non-negative integer, or None")
    if not isinstance(lockstep, bool) or not isinstance(telemetry, bool):
        raise TypeError(f"lockstep = {lockstep!r}, telemetry = {telemetry!r}: expected True or False")
    # hil.launch.run's convention: "" the default place, None no recording
    target: str | None
    if record_path is False:
        target = None
    elif record_path is None:
        target = ""
    else:
        target = _path("record_path", record_path)
    if not telemetry and cfg.telemetry.enabled:
        cfg = dataclasses.replace(cfg, telemetry=dataclasses.replace(cfg.telemetry, enabled=False))
    return _run(cfg, lockstep=lockstep, duration_s=None if duration_s is None else float(duration_s),
                record_path=target, seed=seed, out=sys.stderr if out is None else out, twins=twins)


def read_recording(path: str | os.PathLike[str]) -> Recording:
    """A recording's ``/telemetry`` samples as numpy columns, with its events and metadata.

    ``rec["f"]`` is a column by field name, ``rec.fields`` the names in row order, ``rec.t_s``
    the sample times (s since the loop started), ``rec.events`` the ``/event`` objects,
    ``rec.metadata`` the ``hil`` metadata record, ``rec.to_pandas()`` a DataFrame (pandas needed).
    A file cut short (a killed run) is read up to its last complete record.

    Raises:
        RecordingError: the file is missing, not MCAP, or not a recording of ``hil run``.
        TypeError: ``path`` is not a path.
    """
    from hil.tools.recording import read_recording as _read

    return _read(_path("path", path))


def plot_run(path: str | os.PathLike[str], out: str | os.PathLike[str] | None = None, *,
             size_px: tuple[int, int] = (1600, 1000), dpi: float = 100, fields: Sequence[str] = ()) -> Path:
    """Plot a recording to a PNG, as ``hil plot`` does: force, position, mode and lateness.

    Args:
        path: the recording.
        out: the PNG (its path must end in ``.png``; an existing one is replaced); default the
            recording's path with ``.png``.
        size_px: picture (width, height), pixels.
        dpi: dots per inch (the text size relative to the picture).
        fields: more columns to draw in a panel of their own (controller signals, motion axes).

    Returns:
        The path of the PNG written.

    Raises:
        PlotError: the recording is not one of this runtime's, a field is not a column, or the PNG
            cannot be written.
    """
    from hil.tools.plot import plot_run as _plot

    if isinstance(fields, str):
        raise TypeError(f"fields = {fields!r}: expected a sequence of column names, not one string")
    return _plot(_path("path", path), None if out is None else _path("out", out), size_px=size_px, dpi=dpi,
                 fields=tuple(fields))


def plot_runs(paths: Sequence[str | os.PathLike[str]], out: str | os.PathLike[str], *,
              labels: Sequence[str] | None = None, force: str = "f") -> Path:
    """Overlay several recordings, as ``hil plot A.mcap B.mcap`` does: force and fd, position below.

    Args:
        paths: the recordings.
        out: the PNG to write (ending in ``.png``).
        labels: one legend label per recording; default the file names.
        force: ``"f"`` (measured) or ``"f_true"`` (the simulated world's, what the bench judges).

    Returns:
        The path of the PNG written.

    Raises:
        PlotError: no recordings, labels not one per recording, or a file that cannot be read or written.
    """
    from hil.tools.plot import plot_runs as _plot_runs

    if isinstance(paths, (str, os.PathLike)):
        raise TypeError(f"paths = {paths!r}: expected a sequence of recordings, not one path")
    return _plot_runs([_path("paths", p) for p in paths], _path("out", out), labels, force=force)


def rerun(path: str | os.PathLike[str], record_path: str | os.PathLike[str] | None = None,
          sets: Sequence[str] = (), *, out: TextIO | None = None) -> int:
    """Run a lockstep recording's run again from the file alone, as ``hil rerun`` does.

    Without ``sets`` the new recording's ``/telemetry`` messages are byte for byte the old ones.

    Args:
        path: a recording of a lockstep run.
        record_path: the new recording; default ``<RUN>-rerun.mcap`` beside it.
        sets: overrides applied after the recorded ones (``KEY=VALUE``, value as TOML).
        out: where the run's lines go (default stderr).
        twins: ``"wire"`` (the twins speak the devices' protocols to the real drivers) or
            ``"fast"`` (plain models without the wire: lockstep sweeps only; ``hil run --twins``).

    Returns:
        The run's exit status, as :func:`run`'s.

    Raises:
        RerunError: the file cannot be rerun (not a recording, a real-time run).
        ConfigError: an override the rig refuses.
    """
    from hil.tools.rerun import rerun as _rerun

    return _rerun(_path("path", path), record_path=None if record_path is None else _path("record_path", record_path),
                  sets=_sets(sets), out=sys.stderr if out is None else out)


def bench(rigs: Sequence[str | os.PathLike[str]] | None = None, *, out: str | os.PathLike[str] = "bench",
          jobs: int | None = None, controllers: Sequence[str] | None = None,
          plots: bool = True) -> list[dict[str, Any]]:
    """Run ``hil bench``: every controller of each rig on every scenario of its ``[bench]``.

    Args:
        rigs: rig files with a ``[bench]`` table; default every one in ``deploy/rigs``.
        out: the bench's directory (``bench.md``, the PNGs, ``runs/``; locked while it runs).
        jobs: parallel runs; default the machine's cores.
        controllers: ``[controllers.<name>]`` keys to run (the baseline always runs).
        plots: False to skip the PNGs.

    Returns:
        One row per run, as ``hil bench --json`` writes them (figures undefined are None).

    Raises:
        ConfigError: a rig or its ``[bench]`` refused, or ``out`` used by another bench.
        RuntimeError: a run could not be made.
    """
    from hil.benchmark.runner import bench as _bench
    from hil.benchmark.runner import json_rows

    if jobs is not None and (isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1):
        raise TypeError(f"jobs = {jobs!r}: expected a whole number of parallel runs, at least 1, or None")
    paths = None if rigs is None else [_path("rigs[]", r) for r in ([rigs] if isinstance(rigs, (str, os.PathLike)) else rigs)]
    rows, _md, _wall = _bench(paths, controllers=None if controllers is None else list(controllers),
                              out=_path("out", out), jobs=jobs, plots=plots)
    return json_rows(rows)
