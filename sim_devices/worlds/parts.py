"""What every plant's scenario shares: the binding, a number in a range, an inner-loop table, the
surface and ``faults`` tables, the twins and the sensor.

Errors are ``ValueError`` messages ``key = value: expected ...``, as every scenario checker's
(``hil.config.load`` turns them into config errors naming ``scenario.<key>``).

Decisions taken here:

* The ``faults`` table's ``ft_silent_at_s`` / ``axis_fault_at_s`` name the devices ``ft`` and
  ``axis`` (the default rig's names); ``inject`` takes any device of the rig.
* ``sensor_bias`` (every plant) and ``surface_motion`` (the plants whose surface is one number
  along the axis) are tables of ``sim_devices.plants.time_effects``'s keywords, checked by
  building the effect once, so a table and the effect cannot disagree on a range; absent, the
  world adds nothing (not a zero), so existing runs stay bit-for-bit the same.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from sim_devices.faults import FaultSpec, check_devices, make_fault, parse_fault
from sim_devices.plants.surfaces import surface_from_config
from sim_devices.plants.time_effects import BiasStep, SurfaceMotion

#: the keys of an inner position loop's table (``axis``, ``target_axis``) and their ranges
AXIS_LIMITS: dict[str, tuple[float, float]] = {
    "bandwidth_hz": (0.1, 1000.0),
    "damping_ratio": (0.05, 10.0),
    "delay_s": (0.0, 0.1),
}


@dataclass(frozen=True)
class Binding:
    """Which device of the rig plays which part of the plant.

    Attributes:
        devices: name -> (kind, driver settings) of every device.
        sensor: the force axis's sensor device.
        component: index of the sensed force in its wrench (force.x = 0).
        sign: +1 when the sensor reads compression positive along the axis.
        drive: the force axis's commanded device.
        feed: the first motion axis's device (xy_table's feed), or None.
        motion: every motion axis's device, by axis name (``[axes.<name>]``).
    """

    devices: Mapping[str, tuple[str, Any]]
    sensor: str
    component: int
    sign: float
    drive: str
    feed: str | None = None
    motion: Mapping[str, str] = field(default_factory=dict)

    @property
    def kinds(self) -> dict[str, str]:
        return {n: k for n, (k, _s) in self.devices.items()}


def number(key: str, v: Any, lo: float, hi: float) -> float:
    """``v`` as a float in ``[lo, hi]``, or ValueError naming ``key``."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)) or not lo <= float(v) <= hi:
        raise ValueError(f"{key} = {v!r}: expected a number in [{lo:g}, {hi:g}]")
    return float(v)


def axis_table(key: str, v: Any) -> dict[str, float]:
    """An inner position loop's table (``{ bandwidth_hz, damping_ratio, delay_s }``, each optional)."""
    if not isinstance(v, Mapping):
        raise ValueError(f"{key} = {v!r}: expected a table with {', '.join(AXIS_LIMITS)}")
    out: dict[str, float] = {}
    for k, x in v.items():
        if k not in AXIS_LIMITS:
            raise ValueError(f"{key}.{k} = {x!r}: expected one of {', '.join(AXIS_LIMITS)} (unknown key)")
        out[k] = number(f"{key}.{k}", x, *AXIS_LIMITS[k])
    return out


def surface_table(surf: Any) -> dict[str, Any]:
    """A checked ``surface`` table (``sim_devices.plants.surfaces.surface_from_config``), as a dict."""
    if not isinstance(surf, Mapping):
        raise ValueError(f"surface = {surf!r}: expected a table such as {{ shape = \"arc\", radius_m = 0.05 }}")
    try:
        surface_from_config(surf)
    except ValueError as err:
        raise ValueError(f"surface = {dict(surf)!r}: expected a valid surface ({err})") from None
    return dict(surf)


def faults_table(fl: Any) -> list[FaultSpec]:
    """The faults of a scenario's ``faults`` table (``ft_silent_at_s``, ``axis_fault_at_s``,
    ``axis_fault_code``, ``inject``), in that order."""
    if not isinstance(fl, Mapping):
        raise ValueError(f"faults = {fl!r}: expected a table with ft_silent_at_s, axis_fault_at_s, axis_fault_code, inject")
    known = ("ft_silent_at_s", "axis_fault_at_s", "axis_fault_code", "inject")
    for k, v in fl.items():
        if k not in known:
            raise ValueError(f"faults.{k} = {v!r}: expected one of {', '.join(known)} (unknown key)")
    out: list[FaultSpec] = []
    if "ft_silent_at_s" in fl:
        out.append(make_fault("ft", "silent", None, number("faults.ft_silent_at_s", fl["ft_silent_at_s"], 0.0, 1.0e6),
                              where="faults.ft_silent_at_s"))
    code = fl.get("axis_fault_code", 0x2310)
    if isinstance(code, bool) or not isinstance(code, int) or not 0 < code <= 0xFFFF:
        raise ValueError(f"faults.axis_fault_code = {code!r}: expected a CiA 402 error code in [1, 0xFFFF]")
    if "axis_fault_at_s" in fl:
        out.append(make_fault("axis", "fault", code, number("faults.axis_fault_at_s", fl["axis_fault_at_s"], 0.0, 1.0e6),
                              where="faults.axis_fault_at_s"))
    inject = fl.get("inject", [])
    if not isinstance(inject, list) or not all(isinstance(x, str) for x in inject):
        raise ValueError(f"faults.inject = {inject!r}: expected a list of strings such as [\"axis:quick_stop@2.5\"]")
    for text in inject:
        try:
            out.append(parse_fault(text))
        except ValueError as err:
            raise ValueError(f"faults.inject = {text!r}: expected a valid fault ({err})") from None
    return out


def check_twins_and_sensor(plant: str, binding: Any) -> dict[str, str]:
    """Every device of the rig has a twin and the force axis's sensor is a force sensor; the kinds by device."""
    from sim_devices.twins.base import kind_class, twin_kinds

    kinds: dict[str, str] = binding.kinds
    have = twin_kinds()
    for name, kind in kinds.items():
        if kind not in have:
            raise ValueError(f"plant = {plant!r}: expected devices with simulated twins ({', '.join(have)}); "
                             f"device {name} is a {kind}")
    if not kind_class(kinds[binding.sensor]).sensor:
        sensors = [k for k in have if kind_class(k).sensor]
        raise ValueError(f"plant = {plant!r}: expected a force sensor of kind {' or '.join(sensors)} on the force "
                         f"axis (device {binding.sensor} is a {kinds[binding.sensor]})")
    return kinds


def check_drive_kind(plant: str, b: Binding, kinds: Mapping[str, str], allowed: tuple[str, ...]) -> None:
    """The force axis commands a drive of an ``allowed`` kind, or ValueError naming the device."""
    if kinds[b.drive] not in allowed:
        raise ValueError(f"plant = {plant!r}: expected the force axis commanding a {' or '.join(allowed)} drive "
                         f"(device {b.drive} is a {kinds[b.drive]})")


def check_no_extras(plant: str, b: Binding, kinds: Mapping[str, str], injections: tuple[FaultSpec, ...]) -> None:
    """No device is besides the sensor, the force drive and the feed, and every fault names a
    device of the rig that has that fault; else ValueError naming the device."""
    extra = len(b.devices) - 2 - (1 if b.feed else 0)
    if extra:
        used = {b.sensor, b.drive, b.feed}
        name = next(n for n in b.devices if n not in used)
        raise ValueError(f"plant = {plant!r}: expected no device besides the sensor, the force drive and the feed "
                         f"(device {name} has no part in this plant)")
    check_devices(injections, kinds)


#: the keys of a ``sensor_bias`` and a ``surface_motion`` table (``sim_devices.plants.time_effects``)
SENSOR_BIAS_KEYS = ("at_s", "step_N", "ramp_s")
SURFACE_MOTION_KEYS = ("drift_m_per_s", "amplitude_m", "frequency_hz", "phase_rad", "start_s")


def _effect_table(key: str, v: Any, keys: tuple[str, ...], cls: Any) -> dict[str, float]:
    if not isinstance(v, Mapping):
        raise ValueError(f"{key} = {v!r}: expected a table with {', '.join(keys)}")
    for k, x in v.items():
        if k not in keys:
            raise ValueError(f"{key}.{k} = {x!r}: expected one of {', '.join(keys)} (unknown key)")
    try:
        cls(**v)
    except TypeError:  # a required keyword missing
        missing = [k for k in keys if k not in v][0]
        raise ValueError(f"{key}.{missing} = (missing): expected it in the {key} table") from None
    except ValueError as err:
        raise ValueError(f"{key}.{err}") from None
    return {k: float(x) for k, x in v.items()}


def sensor_bias_table(v: Any) -> dict[str, float]:
    """A checked ``sensor_bias = { at_s, step_N[, ramp_s] }`` table (``BiasStep``'s keywords).

    Raises:
        ValueError: ``sensor_bias.<key> = <value>: expected ...``.
    """
    return _effect_table("sensor_bias", v, SENSOR_BIAS_KEYS, BiasStep)


def surface_motion_table(v: Any) -> dict[str, float]:
    """A checked ``surface_motion = { drift_m_per_s, amplitude_m, frequency_hz, phase_rad, start_s }``
    table (``SurfaceMotion``'s keywords, each optional).

    Raises:
        ValueError: ``surface_motion.<key> = <value>: expected ...``.
    """
    return _effect_table("surface_motion", v, SURFACE_MOTION_KEYS, SurfaceMotion)


def make_bias(spec: Mapping[str, float] | None) -> BiasStep | None:
    """The bias of a checked ``sensor_bias`` table, or None without one."""
    return None if spec is None else BiasStep(**spec)
