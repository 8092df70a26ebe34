"""``[axes.force]`` and the motion axes ``[axes.<name>]``: which device interface does what.

Decisions taken here:

* An axis names interfaces as ``"<device>/<interface>"`` (``"ft/force.z"``, ``"x/torque"``).
* The force axis's command kind follows from its command interface: ``position`` (and, for the
  piezo's analog path, ``voltage``) take position commands, ``torque`` takes force commands
  through ``transmission_Nm_per_N``. A torque axis also needs the gains of the runtime's own
  position hold (``hold_kp_N_per_m``, ``hold_kd_Ns_per_m``): the runtime holds and retracts a
  torque axis with a PD position loop of its own (hil.runtime.axes), since it cannot command a position.
* Tool gravity (``gravity_N``, the tool's weight along the axis) is removed in one place,
  ``hil.runtime.condition``, and only when the tare is off: with the tare on, the tare has removed it.
* The force axis's position is its command device's (issue 17, Medium 11: another drive's position
  had the supervisor watch the wrong axis). No encoder of its own can be declared on an axis yet,
  so there is no other source to allow.
* A motion axis follows a path (``hil.config.model.PathConfig``: line, sine, points or sum) on a
  position command interface no other axis commands.
* A ``sum`` path's ``parts`` are of the other shapes only (a sum of sums is a sum: one level says
  everything and keeps the messages' keys short); at most ``MAX_PATH_PARTS``. Its peak speed is
  bounded by the parts' speeds added, and that bound is what the 10 m/s limit checks (the true
  peak is not computed: a bound that passes is safe).
* A sine's ``ramp_in_s`` (a gentle start) may be at most the sine's length (``cycles *
  period_s``); its peak speed is checked as ``A (2 pi / period + pi / (2 ramp_in_s))``, the
  envelope's slope included.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

from drivers import registry
from hil.config.model import (COMMAND_KINDS, FORCE_INTERFACES, PATH_SHAPES, DeviceConfig, ForceAxisConfig, MotionAxisConfig,
                              PathConfig, Port)
from hil.config.table import REQUIRED, Table
from hil.errors import ConfigError


def _port(path: str, key: str, text: Any, devices: Mapping[str, DeviceConfig], *, state: bool) -> Port:
    if not isinstance(text, str) or text.count("/") != 1:
        raise ConfigError(path, key, text, "'<device>/<interface>', e.g. 'ft/force.z'")
    dev, iface = text.split("/")
    if dev not in devices:
        raise ConfigError(path, key, text, f"a device of this rig ({', '.join(devices)})")
    d = devices[dev]
    cls = registry.load(d.kind)
    have = cls.state_interfaces if state else cls.active_command_interfaces(d.settings)
    what = "state" if state else "command"
    if iface not in have:
        raise ConfigError(path, key, text, f"a {what} interface of {dev} (a {d.kind} "
                                           f"{'with these settings ' if not state else ''}has {', '.join(have) or 'none'})")
    return Port(dev, iface)


def read_axes(path: str, t: Table, devices: Mapping[str, DeviceConfig]) -> tuple[ForceAxisConfig, tuple[MotionAxisConfig, ...]]:
    """``[axes.force]`` and the motion axes."""
    ft = t.table("force", required=True)
    sensor = _port(path, ft.key("sensor"), ft.take("sensor", REQUIRED), devices, state=True)
    if sensor.interface not in FORCE_INTERFACES:
        raise ConfigError(path, ft.key("sensor"), str(sensor), f"a force interface ({', '.join(FORCE_INTERFACES)})")
    position = _port(path, ft.key("position"), ft.take("position", REQUIRED), devices, state=True)
    if position.interface != "position":
        raise ConfigError(path, ft.key("position"), str(position), "a position state interface ('<device>/position')")
    command = _port(path, ft.key("command"), ft.take("command", REQUIRED), devices, state=False)
    if command.interface not in COMMAND_KINDS:
        raise ConfigError(path, ft.key("command"), str(command), f"one of the interfaces {', '.join(COMMAND_KINDS)}")
    if position.device != command.device:
        raise ConfigError(path, ft.key("position"), str(position),
                          f"'{command.device}/position', the position of the command device {command.device} (the supervisor "
                          f"and the retract judge the axis they move by it)")
    sign = ft.number("sign", 1.0, -1.0, 1.0)
    if sign not in (-1.0, 1.0):
        raise ConfigError(path, ft.key("sign"), sign, "1 or -1")
    torque = command.interface == "torque"
    kw: dict[str, Any] = {}
    for k, lo, hi in (("transmission_Nm_per_N", 0.0, 10.0), ("hold_kp_N_per_m", 0.0, 1.0e9), ("hold_kd_Ns_per_m", 0.0, 1.0e7)):
        if torque:
            kw[k] = ft.number(k, REQUIRED, lo, hi, lo_open=True)
        elif k in ft.data:
            raise ConfigError(path, ft.key(k), ft.data[k], f"no {k} for a {command.interface} command (torque axes only)")
    if torque:
        kw["hold_ki_N_per_m_s"] = ft.number("hold_ki_N_per_m_s", 0.0, 0.0, 1.0e10)
    elif "hold_ki_N_per_m_s" in ft.data:
        raise ConfigError(path, ft.key("hold_ki_N_per_m_s"), ft.data["hold_ki_N_per_m_s"],
                          f"no hold_ki_N_per_m_s for a {command.interface} command (torque axes only)")
    tare = ft.boolean("tare", True)
    gravity = ft.number("gravity_N", 0.0, -1.0e4, 1.0e4)
    if tare and gravity != 0.0:
        raise ConfigError(path, ft.key("gravity_N"), gravity,
                          "0 while the tare is on (the tare already removes the tool's weight; set tare = false)")
    force = ForceAxisConfig(
        sensor=sensor, position=position, command=command, sign=sign, tare=tare, gravity_N=gravity,
        tare_frames=ft.integer("tare_frames", 200, 1, 100_000),
        tare_max_N=ft.number("tare_max_N", 5.0, 0.0, 1.0e4, lo_open=True),
        tare_max_std_N=ft.number("tare_max_std_N", 0.5, 0.0, 1.0e4, lo_open=True), **kw)
    ft.done()
    motion: list[MotionAxisConfig] = []
    used = {str(command): "axes.force.command"}
    for name in list(t.data):
        at = t.table(name)
        cmd = _port(path, at.key("command"), at.take("command", REQUIRED), devices, state=False)
        if cmd.interface != "position":
            raise ConfigError(path, at.key("command"), str(cmd), "a position command interface (motion axes follow a path)")
        if str(cmd) in used:
            raise ConfigError(path, at.key("command"), str(cmd), f"an interface no other axis commands ({used[str(cmd)]} does)")
        used[str(cmd)] = at.key("command")
        pt = at.table("path", required=True)
        p = _read_path(path, pt)
        pt.done()
        at.done()
        motion.append(MotionAxisConfig(name, cmd, p))
    return force, tuple(motion)


#: most parts of a ``sum`` path
MAX_PATH_PARTS = 16


def _read_path(path: str, pt: Table, *, shapes: tuple[str, ...] = PATH_SHAPES) -> PathConfig:
    """``[axes.<name>.path]`` of one shape (``PathConfig``); every key is the shape's own.

    Raises:
        ConfigError: a key missing, unknown or out of range, naming it and what was expected.
    """
    shape = pt.string("shape", "line", shapes)
    start = pt.number("start_s", 0.0, 0.0, 1.0e6)
    if shape == "sum":
        raw = pt.take("parts", REQUIRED)
        if not isinstance(raw, list) or not 1 <= len(raw) <= MAX_PATH_PARTS:
            raise ConfigError(path, pt.key("parts"), raw, f"a list of 1 to {MAX_PATH_PARTS} paths "
                              "{ shape = 'line' | 'sine' | 'points', ... }")
        parts = []
        for i, entry in enumerate(raw):
            et = Table(path, f"{pt.key('parts')}.{i}", entry)
            parts.append(_read_path(path, et, shapes=tuple(s for s in PATH_SHAPES if s != "sum")))
            et.done()
        speed = sum(p.speed_m_per_s for p in parts)
        if speed > 10.0:
            raise ConfigError(path, pt.key("parts"), raw, f"parts whose peak speeds add up to at most 10 m/s "
                              f"(these add up to {speed:.4g} m/s)")
        return PathConfig(shape, speed, sum(p.offset_m(p.end_s) for p in parts), start, parts=tuple(parts))
    if shape == "line":
        accel = pt.number("accel_m_per_s2", None, 0.0, 1.0e3, lo_open=True) if "accel_m_per_s2" in pt.data else None
        return PathConfig(shape, pt.number("speed_m_per_s", REQUIRED, 0.0, 10.0, lo_open=True),
                          pt.number("length_m", REQUIRED, -10.0, 10.0), start, accel)
    if shape == "sine":
        amp = pt.number("amplitude_m", REQUIRED, -10.0, 10.0)
        period = pt.number("period_s", REQUIRED, 1.0e-3, 1.0e6)
        cycles = pt.number("cycles", REQUIRED, 0.5, 1.0e6)
        if abs(cycles * 2.0 - round(cycles * 2.0)) > 1e-9:
            raise ConfigError(path, pt.key("cycles"), cycles, "a whole number of half periods (the path ends at rest where it began)")
        ramp = pt.number("ramp_in_s", 0.0, 0.0, cycles * period)
        speed = 2.0 * math.pi * abs(amp) / period
        bound = speed + (abs(amp) * math.pi / (2.0 * ramp) if ramp > 0.0 else 0.0)
        if bound > 10.0:
            raise ConfigError(path, pt.key("amplitude_m"), amp, f"a peak speed 2 pi amplitude / period (plus the "
                              f"ramp-in's pi amplitude / (2 ramp_in_s)) at most 10 m/s (this one is {bound:.4g} m/s)")
        return PathConfig(shape, bound, 0.0, start, amplitude_m=amp, period_s=period, cycles=cycles, ramp_in_s=ramp)
    times = _number_list(path, pt, "times_s", 0.0, 1.0e6)
    points = _number_list(path, pt, "points_m", -10.0, 10.0)
    if len(times) != len(points) or len(times) < 2:
        raise ConfigError(path, pt.key("points_m"), list(points), f"one displacement per time in times_s "
                          f"({len(times)} given), at least two")
    if times[0] != 0.0 or points[0] != 0.0:
        raise ConfigError(path, pt.key("times_s"), list(times), "a first point at time 0 with displacement 0 "
                          "(a path starts where the axis stands)")
    speed = 0.0
    for i in range(1, len(times)):
        if not times[i] > times[i - 1]:
            raise ConfigError(path, pt.key("times_s"), list(times), f"increasing times (entry {i}: {times[i]:g} s "
                              f"after {times[i - 1]:g} s)")
        speed = max(speed, abs(points[i] - points[i - 1]) / (times[i] - times[i - 1]))
    if speed > 10.0:
        raise ConfigError(path, pt.key("points_m"), list(points), f"segments at most 10 m/s (the fastest is {speed:.4g} m/s)")
    return PathConfig(shape, speed, points[-1], start, times_s=times, points_m=points)


def _number_list(path: str, pt: Table, key: str, lo: float, hi: float) -> tuple[float, ...]:
    raw = pt.take(key, REQUIRED)
    if not isinstance(raw, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in raw):
        raise ConfigError(path, pt.key(key), raw, "a list of numbers")
    for v in raw:
        if not (math.isfinite(float(v)) and lo <= float(v) <= hi):
            raise ConfigError(path, pt.key(key), raw, f"numbers in [{lo:g}, {hi:g}] (found {v!r})")
    return tuple(float(v) for v in raw)
