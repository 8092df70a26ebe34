"""Where a run came from: what ``hil/<rig>/info`` answers with, and what decides a lockstep run.

Both are made in the control process before the sidecar starts and handed to it in its
``SidecarConfig``: the info for the zenoh queryable, the rerun record for the recording (MCAP
metadata ``hil.rerun`` and the rig file as the attachment ``rig.toml``; ``hil rerun`` reads it
back). Nothing here imports zenoh or mcap: the control process builds these. ``cfg`` is the
run's ``hil.config.model.RigConfig``, typed ``Any`` here so that this package does not import
the config (the config's telemetry section imports ``hil.telemetry.publisher``).
"""
from __future__ import annotations

import os
import platform
from collections.abc import Sequence
from pathlib import Path
from typing import Any

#: the distributions whose versions ``run_info`` reports
REPORTED_DISTRIBUTIONS = ("force-hil", "numpy", "eclipse-zenoh", "mcap", "python-can", "canopen")


def run_info(cfg: Any, lockstep: bool) -> dict[str, Any]:
    """What ``hil/<rig>/info`` answers with: the config, versions, devices (JSON-able)."""
    try:
        text = Path(cfg.path).read_text()
    except OSError:
        text = None
    from importlib.metadata import PackageNotFoundError, version

    versions = {"python": platform.python_version()}
    for dist in REPORTED_DISTRIBUTIONS:
        try:  # the installed distributions' versions (zenoh's module has no __version__)
            versions[dist] = version(dist)
        except PackageNotFoundError:
            versions[dist] = "not installed"
    return {"rig": cfg.name, "config_path": cfg.path, "config": text, "rate_hz": cfg.rate_hz,
            "controller": cfg.controller, "controllers": sorted(cfg.controllers), "lockstep": lockstep, "versions": versions,
            "devices": {n: d.url for n, d in cfg.devices.items()},
            "kinds": {n: d.kind for n, d in cfg.devices.items()}, "control_pid": os.getpid()}


def project_version() -> str:
    """``git describe --always --dirty`` of the checkout the runtime runs from, else the installed
    distribution's version."""
    import subprocess

    root = Path(__file__).resolve().parents[2]  # hil/telemetry/provenance.py -> the checkout
    if (root / ".git").exists():
        try:
            p = subprocess.run(["git", "-C", str(root), "describe", "--always", "--dirty", "--tags"],
                               capture_output=True, text=True, timeout=5)
            if p.returncode == 0 and p.stdout.strip():
                return p.stdout.strip()
        except (OSError, subprocess.SubprocessError):
            pass
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("force-hil")
    except PackageNotFoundError:
        return "unknown"


def rerun_record(cfg: Any, lockstep: bool, seed: int | None, duration_s: float | None,
                 faults: Sequence[str], twins: str = "wire") -> dict[str, Any]:
    """What decides a lockstep run, recorded with it (MCAP metadata ``hil.rerun`` and the rig file
    as an attachment; ``hil rerun`` reads it back):
    the rig file's text and the overrides, the controller and its parameters, the seed, the
    duration, the injected faults (their ``--fault`` texts), the twins (``"wire"``, or ``"fast"``:
    plain models, ``hil run --twins fast``), the project's version."""
    return {"config": cfg.source, "config_path": cfg.path, "overrides": list(cfg.overrides), "lockstep": lockstep,
            "seed": seed, "duration_s": duration_s, "faults": list(faults), "twins": twins,
            "controller": cfg.controller, "controller_params": dict(cfg.controller_params),
            "version": _version_once(), "plant_backend": _plant_backend()}


def _plant_backend() -> str:
    """What the simulated plants run on (``sim_devices.plants.compiled``): a rerun is bit-identical
    only on the same backend."""
    from sim_devices.plants.compiled import backend

    return backend()


#: the project's version, asked once per process (``git describe`` takes a few ms)
_VERSION: list[str] = []


def _version_once() -> str:
    if not _VERSION:
        _VERSION.append(project_version())
    return _VERSION[0]
