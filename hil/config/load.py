"""The rig config: one strict, typed TOML file per rig, read into ``hil.config.model``'s frozen dataclasses.

Every error is found before anything starts and raised as ``ConfigError`` naming the file, the
dotted key, the value and what was expected. Unknown keys are errors (a misspelt key silently
ignored is a lab accident waiting to happen).

Sections: ``[rig]`` name and rate; ``[devices.<name>]`` (kind, URL and the kind's settings:
``hil.config.devices``), ``[axes.force]`` and motion axes (``hil.config.axes``), ``[controller]``
and ``[controllers.<name>]`` (``hil.config.controllers``), ``[task]`` (the force profile:
``hil.config.task``); ``[scenario]`` (the simulated world: only allowed when the device URLs are
``sim://``, checked once here and kept: ``hil.config.binding``); ``[telemetry]``
(``hil.config.telemetry``); ``[safety]`` (``hil.config.safety``); ``[recording]``; ``[bench]``
(``hil.config.bench``). ``--set`` overrides: ``hil.config.overrides``.

Decisions taken here:

* Every integer of the document (the overrides' included) is checked before any section is read:
  one that no float holds (more than 308 digits) is refused naming its dotted key, so no section
  reader, scenario or controller ever meets it.
* ``recording.dir`` (and ``--record``) may hold no NUL, at most 4095 bytes, and no part of more
  than 255 bytes (Linux's PATH_MAX and NAME_MAX): refused at load, not when the run creates it.
* ``safety.max_force_N`` may not exceed the force sensor's range along the axis where the kind
  declares one: a classmethod ``force_range_N(settings, component)`` of the device class when it
  has one, else a ``force_range_N`` setting (the DAQ's probe), else the KWR75's rated range of its
  ``model`` (``drivers.kwr75.protocol.MODEL_RANGES``). A JR3 reads its full scales at activation,
  so a rig with one is not checked here.
* A scenario reader (``sim_devices``, another package's code) that fails on a value of a type it
  did not foresee (TypeError, KeyError, OverflowError) is reported as a ``ConfigError`` on
  ``scenario``, with the reader's message: one line, never a traceback. So is a controller whose
  construction overflows on a huge parameter (ArithmeticError), on ``controllers``.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Mapping

from drivers import registry
from hil.config.axes import read_axes
from hil.config.bench import read_bench
from hil.config.binding import check_rig_scenario
from hil.config.controllers import read_controllers
from hil.config.devices import read_devices
from hil.config.model import ControllerChoice, ForceAxisConfig, RigConfig
from hil.config.safety import check_rates, read_safety
from hil.config.table import NAME_RE, REQUIRED, Table
from hil.config.task import read_task
from hil.config.telemetry import read_telemetry
from hil.errors import ConfigError

#: control rates the runtime accepts, Hz (the period must stay above the tick's own cost)
RATE_RANGE_HZ = (1.0, 10_000.0)


#: Linux's limits on a path and on one of its parts, bytes
PATH_MAX_BYTES, NAME_MAX_BYTES = 4095, 255


def _check_numbers(path: str, node: Any, key: str = "") -> None:
    """Refuse any integer of the document that no float holds (a 401-digit ``rate_hz``)."""
    if isinstance(node, dict):
        for k, v in node.items():
            _check_numbers(path, v, f"{key}.{k}" if key else str(k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            _check_numbers(path, v, f"{key}.{i}")
    elif isinstance(node, int) and not isinstance(node, bool):
        try:
            float(node)
        except OverflowError:
            raise ConfigError(path, key, f"{str(node)[:12]}... ({len(str(abs(node)))} digits)",
                              "a number of at most 308 digits (no float holds more)") from None


def check_path_text(path: str, key: str, value: str) -> None:
    """A path the OS can take: no NUL, at most PATH_MAX bytes, no part over NAME_MAX bytes.

    Raises:
        ConfigError: naming the key, the value (shortened) and the limit.
    """
    raw = value.encode("utf-8", "surrogateescape")
    short = value if len(value) <= 80 else f"{value[:60]}... ({len(value)} characters)"
    if "\x00" in value:
        raise ConfigError(path, key, short, "a path without NUL characters")
    if len(raw) > PATH_MAX_BYTES:
        raise ConfigError(path, key, short, f"a path of at most {PATH_MAX_BYTES} bytes")
    longest = max(raw.split(b"/"), key=len)
    if len(longest) > NAME_MAX_BYTES:
        raise ConfigError(path, key, short, f"a path whose every part is at most {NAME_MAX_BYTES} bytes "
                                            f"(one has {len(longest)})")


def _sensor_range_N(cfg: RigConfig) -> float | None:
    """The force sensor's range along the force axis, N, where its kind declares one (else None)."""
    d = cfg.sensor
    component = cfg.force_axis.component
    hook = getattr(registry.load(d.kind), "force_range_N", None)
    if callable(hook):
        return float(hook(d.settings, component))
    declared = getattr(d.settings, "force_range_N", None)
    if isinstance(declared, (int, float)):
        return float(declared)
    if d.kind == "kwr75":
        from drivers.kwr75.protocol import MODEL_RANGES

        r = MODEL_RANGES.get(getattr(d.settings, "model", ""))
        if r is not None:
            return r.fz_N if component == 2 else r.fxy_N
    return None


def _check_sensor_range(cfg: RigConfig) -> None:
    rng = _sensor_range_N(cfg)
    if rng is not None and cfg.safety.max_force_N > rng:
        d = cfg.sensor
        raise ConfigError(cfg.path, "safety.max_force_N", cfg.safety.max_force_N,
                          f"at most the range of devices.{d.name} ({d.kind}) along {cfg.force_axis.sensor}, "
                          f"{rng:g} N: a force beyond it cannot be measured, so the limit would never trip")


def parse_config(data: Mapping[str, Any], path: str = "<config>") -> RigConfig:
    """Validate an already-parsed TOML document.

    Raises:
        ConfigError: on the first problem, naming the file, the key, the value and what was expected.
    """
    _check_numbers(path, data)
    top = Table(path, "", data)
    rig = top.table("rig", required=True)
    name = rig.string("name", REQUIRED)
    if not NAME_RE.match(name):
        raise ConfigError(path, "rig.name", name, "1-64 characters of letters, digits, '_' or '-' (it becomes a zenoh key and a file name)")
    rate_hz = rig.number("rate_hz", 500.0, *RATE_RANGE_HZ)
    spin_fraction = rig.number("spin_fraction", 0.5, 0.0, 0.9)
    clock = rig.string("clock", "realtime")
    # the loop's core in real time; unset: the last free one (hil.system.cores says why a held one is refused)
    cpu = rig.integer("cpu", None, 0, 4095) if "cpu" in rig.data else None
    rig.done()
    period_s = 1.0 / rate_hz

    devices = read_devices(path, top.table("devices", required=True), period_s)
    force, motion = read_axes(path, top.table("axes", required=True), devices)
    try:
        chosen, choices = read_controllers(path, top, period_s, force.command_kind)
    except ArithmeticError as err:  # a controller's own arithmetic on a huge parameter (1e308)
        raise ConfigError(path, "controllers", "...", f"parameters each controller can be built with, within its "
                                                      f"arithmetic ({type(err).__name__}: {err})") from None

    _check_raw_force(path, force, choices)

    tt = top.table("task")
    task = read_task(path, tt)
    tt.done()

    safety = read_safety(path, top.table("safety"), task, shorthand="force" not in data.get("task", {}))
    check_rates(path, period_s, devices, force, safety)

    telemetry = read_telemetry(path, top.table("telemetry"))

    rec = top.table("recording")
    record_dir = rec.string("dir", "runs")
    check_path_text(path, "recording.dir", record_dir)
    rec.done()

    sim = [d for d in devices.values() if d.simulated]
    scenario: dict[str, Any] = {}
    if sim and len(sim) != len(devices):
        real = next(d for d in devices.values() if not d.simulated)
        raise ConfigError(path, f"devices.{real.name}.url", real.url,
                          "every device simulated (sim://) or every device real: a mixed rig is not supported yet")
    if "scenario" in top.data:
        sc = top.table("scenario")
        scenario = sc.rest()
        if not sim:
            raise ConfigError(path, "scenario", "...", "no [scenario] table unless every device is simulated (sim://)")
    elif sim:
        raise ConfigError(path, "scenario", None, "a [scenario] table (the simulated world) since a device URL is sim://")
    task_ends = task.end_s is not None or any(m.path.end_s is not None for m in motion)
    bench = read_bench(path, top.table("bench"), choices, task_ends)
    top.done()
    cfg = RigConfig(path=path, name=name, rate_hz=rate_hz, devices=devices, force_axis=force, motion_axes=motion,
                    controller=chosen.name, controllers=choices, task=task, safety=safety, telemetry=telemetry,
                    scenario=scenario, record_dir=record_dir, spin_fraction=spin_fraction, clock=clock, bench=bench, cpu=cpu)
    _check_clock(cfg)
    _check_sensor_range(cfg)
    if scenario:
        try:
            checked = check_rig_scenario(cfg)
        except (TypeError, KeyError, OverflowError) as err:
            # a scenario reader of sim_devices met a value of a type it did not foresee (a list as a
            # surface's shape): still one line naming the table, never a traceback
            raise ConfigError(path, "scenario", "...", f"a [scenario] the simulated world can read "
                                                       f"({type(err).__name__}: {err})") from None
        cfg = dataclasses.replace(cfg, checked_scenario=checked)
    return cfg


def _check_raw_force(path: str, force: ForceAxisConfig, choices: Mapping[str, ControllerChoice]) -> None:
    """A controller that removes the tool's weight itself (seed 001) needs the rig to hand it the weight.

    The runtime removes ``gravity_N`` for the supervisor, the contact logic and the recording, and
    gives such a controller the reading before that removal: so the rig must run without a tare
    (a tare would have removed the weight already, and the controller would remove it twice) and
    ``gravity_N`` must be the controller's weight (the reading is contact force minus weight, so
    ``gravity_N = -weight``), else the force limits and the contact flag judge the wrong force.
    """
    for name, c in choices.items():
        if c.tool_weight_N == 0.0:
            continue
        if force.tare:
            raise ConfigError(path, "axes.force.tare", True, f"false: controllers.{name} removes the tool's weight "
                              f"({c.tool_weight_N:.6g} N) from the raw wrench itself, which a tare would already have removed")
        if not math.isclose(force.gravity_N, -c.tool_weight_N, rel_tol=1e-6, abs_tol=1e-9):
            raise ConfigError(path, "axes.force.gravity_N", force.gravity_N,
                              f"{-c.tool_weight_N:.6g} N, minus the tool weight controllers.{name} removes itself, so the "
                              "supervisor and the contact logic judge the contact force (the reading is contact force "
                              "minus weight)")


def _check_clock(cfg: RigConfig) -> None:
    """``rig.clock``: the host's clock, or a device of the rig that can pace the loop."""
    if cfg.clock == "realtime":
        return
    if cfg.clock not in cfg.devices:
        raise ConfigError(cfg.path, "rig.clock", cfg.clock,
                          f"'realtime' or the name of a device of this rig whose clock paces the loop ({', '.join(cfg.devices)})")
    d = cfg.devices[cfg.clock]
    if not hasattr(registry.load(d.kind), "sample_clock_waiter"):
        raise ConfigError(cfg.path, "rig.clock", cfg.clock,
                          f"'realtime' or a device with a hardware sample clock (device {cfg.clock} is a {d.kind}, which has none)")


def load_config(path: str | Path, overrides: Sequence[str] = ()) -> RigConfig:
    """Read and validate a rig config file, with ``--set KEY=VALUE`` overrides (``hil.config.overrides``)."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as err:
        raise ConfigError(str(p), "<file>", str(p), f"a readable rig config file ({err.strerror})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ConfigError(str(p), "<file>", "...", f"valid TOML ({err})") from None
    return config_from_text(text, str(p), overrides)


def config_from_text(text: str, path: str, overrides: Sequence[str] = ()) -> RigConfig:
    """A rig config from its TOML text (a file's, or the one a recording carries) and overrides.

    The result keeps the text and the overrides (``source``, ``overrides``): a recording carries
    them, so ``hil rerun`` rebuilds the same config from the file alone.
    """
    from hil.config.overrides import OverrideError, apply_sets

    try:
        data = tomllib.loads(text)
    except ValueError as err:  # TOMLDecodeError, and int()'s 4300-digit limit that tomllib lets through
        raise ConfigError(path, "<file>", "...", f"valid TOML ({err})") from None
    try:
        apply_sets(data, overrides)
    except OverrideError as err:
        which, _, why = str(err).partition(": ")  # "--set 'KEY=VALUE': why"
        raise ConfigError(path, "--set", which.removeprefix("--set ").strip("'\""), why) from None
    return dataclasses.replace(parse_config(data, path), source=text, overrides=tuple(overrides))


def check_record_dir(cfg: RigConfig, record_path: str | None = None) -> None:
    """Whether recordings can be written where this run would put them, creating nothing.

    ``hil check`` and ``hil run`` call it before anything starts: the directory must exist and be
    writable, or its nearest existing ancestor must be a writable directory (``hil run`` creates
    the rest). An explicit ``record_path`` that exists is refused: recordings are never overwritten.

    Raises:
        ConfigError: naming ``recording.dir`` (or the path) and what is wrong.
    """
    import os

    if record_path is not None:
        check_path_text(cfg.path, "--record", record_path)
    else:
        check_path_text(cfg.path, "recording.dir", cfg.record_dir)
    if record_path is not None and os.path.lexists(record_path):
        raise ConfigError(cfg.path, "--record", record_path, "a path that does not exist yet (recordings are never overwritten)")
    target = Path(record_path).parent if record_path is not None else Path(cfg.record_dir)
    key, value = ("--record", record_path) if record_path is not None else ("recording.dir", cfg.record_dir)
    probe = target if str(target) else Path(".")
    try:
        _check_dir(cfg, key, value, target, probe)
    except OSError as err:  # ENAMETOOLONG, ELOOP, EACCES on a part: one line naming the key
        raise ConfigError(cfg.path, key, value, f"a directory that can be created ({err.strerror})") from None


def _check_dir(cfg: RigConfig, key: str, value: str, target: Path, probe: Path) -> None:
    """``check_record_dir``'s walk up to the nearest existing ancestor (OSError left to it)."""
    import os

    while not probe.exists():
        if probe.is_symlink():  # a dangling link: mkdir would fail on it
            raise ConfigError(cfg.path, key, value, f"a directory that can be created ({probe} is a broken symbolic link)")
        parent = probe.parent
        if parent == probe:
            break
        probe = parent
    if not probe.is_dir():
        raise ConfigError(cfg.path, key, value, f"a directory that can be created ({probe} exists and is not a directory)")
    if not os.access(probe, os.W_OK | os.X_OK):
        what = "writable" if probe == target else f"creatable ({probe} is not writable by this user)"
        raise ConfigError(cfg.path, key, value, f"a directory that is {what}")
