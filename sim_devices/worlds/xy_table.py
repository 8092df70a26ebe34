"""Seed 000's x-y table as a world (``plant = "xy_table"``): two CANopen DC motor drives, a JR3, a bumped sheet.

Keys: ``seed``, ``start_gap_m`` (the surface's point under the tool at start lies this far ahead
of the tool), ``surface``, ``stiffness_N_per_m``, ``damping_Ns_per_m``, ``noise_std_N``,
``ft_offset_N``, ``step_s`` (the world's step), ``twins`` (each drive twin's DC motor, gear and
pulley: ``twins.<device>``), ``faults``; and the force axis's transmission and drive effects, each
absent (off) by default: ``coulomb_smoothing_m_per_s`` (the drive twin's Coulomb friction smoothed
as ``tanh(v / v_c)`` instead of stiction), ``torque_ripple_fraction`` with ``ripple_cycles_per_rev``
(commutation ripple, ``tau (1 + r sin(n theta))``), ``torque_lag_s`` (the current loop's first-order
lag), ``backlash_m`` with ``belt_stiffness_N_per_m`` and ``belt_damping_Ns_per_m`` (the belt's
dead zone and compliance between the motor's encoder and the carriage). Devices (the binding): a force sensor with a twin; the
force axis on a ``cia402`` torque drive (CST); one motion axis, the feed, on a second ``cia402``
drive; nothing else.

The force axis's drive (``binding.drive``, CST) moves the carriage that carries the sensor and
the ball-bearing tool along x; the feed drive (``binding.feed``, CSP) moves the sheet's
coordinate y under the tool. Each drive's twin (``sim_devices.twins.cia402.twin``) integrates its own
DC motor, gear and pulley; this world couples them through the contact:

* the surface under the tool is ``x_s(y) = x_tool(0) + start_gap_m + surface(y) - surface(y0)``,
  ``y`` the feed drive's *measured* position (the feed is a real drive the runtime commands), so
  the bumps arrive at the speed the feed really moves;
* the contact force is ``max(0, k p + c p')`` for penetration ``p = x_tool - x_s(y) > 0``, the
  surface never pulls; it acts on the force drive's carriage as ``-f`` and on the sensor as a
  compression along the axis, plus seeded noise;
* one world step (``step_s``, 0.2 ms by default: stiff steel at 1e6 N/m against the carriage's
  reflected mass needs it) advances both twins, services their buses, and gives the sensor one
  sample.

Decisions taken here:

* The tool is rigid on the carriage (the twin models no belt compliance or backlash: the position
  the drive reports is the tool's). Backlash is a known effect of the paper's belts that this
  world leaves out; the rig file says so where it matters.
* The transmission and drive effects act on the force axis only: the feed is a position-controlled
  drive whose own imperfections would only change when the bumps arrive. With a backlash the tool
  rides on the carriage (the load side), the drive's encoder on the motor side, so the backlash is
  inside the control loop as on the paper's belts (seed 000, section 7, names backlash among its
  model's uncertainties); the contact check below still uses the whole moving mass (the carriage
  alone is 20 of its ~25 kg on the shipped rigs, a 10 % difference in the bound).
* Sources of the effects' values: none of them is given by the paper (it only names backlash and
  "unbalanced actuation"); a rig that sets one says "assumed" with its reasoning. Off by default,
  so the shipped rigs' recordings do not change.
* The contact force of a step is computed from the state at the start of the step (explicit
  coupling); the step must be short enough that this stays stable for the configured stiffness
  (``check_scenario`` refuses ``step_s * sqrt(k / m_moving) > MAX_STEP_OMEGA``).
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from sim_devices.faults import FaultSpec
from sim_devices.plants.surfaces import surface_from_config
from sim_devices.twins.base import check_twin_params
from sim_devices.worlds.base import WorldBase
from sim_devices.worlds.parts import (Binding, check_drive_kind, check_no_extras, check_twins_and_sensor, make_bias,
                                      number, surface_table)

#: the coupling step must resolve the contact's natural period this well
MAX_STEP_OMEGA = 0.5


@dataclass(frozen=True)
class XyScenario:
    """A validated ``xy_table`` scenario."""

    seed: int = 1
    start_gap_m: float = 0.002
    surface: Mapping[str, Any] = field(default_factory=lambda: {"shape": "flat"})
    stiffness_N_per_m: float = 3.0e3
    damping_Ns_per_m: float = 0.0
    noise_std_N: float = 0.05
    ft_offset_N: float = 0.0
    step_s: float = 2.0e-4
    twins: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    coulomb_smoothing_m_per_s: float | None = None
    torque_ripple_fraction: float = 0.0
    ripple_cycles_per_rev: float = 0.0
    torque_lag_s: float = 0.0
    backlash_m: float | None = None
    belt_stiffness_N_per_m: float = 2.0e5
    belt_damping_Ns_per_m: float = 300.0
    #: a sensor bias appearing after the tare (``sim_devices.worlds.parts.sensor_bias_table``), None for none
    sensor_bias: Mapping[str, float] | None = None
    injections: tuple[FaultSpec, ...] = ()
    plant: str = "xy_table"
    binding: Binding | None = None


#: key -> (lo, hi) of every number of the table
LIMITS: dict[str, tuple[float, float]] = {
    "start_gap_m": (0.0, 0.1),
    "stiffness_N_per_m": (1.0, 1.0e9),
    "damping_Ns_per_m": (0.0, 1.0e6),
    "noise_std_N": (0.0, 100.0),
    "ft_offset_N": (-1000.0, 1000.0),
    "step_s": (1.0e-5, 1.0e-2),  # the contact check (MAX_STEP_OMEGA) is the bound that matters
    "coulomb_smoothing_m_per_s": (1.0e-7, 1.0),
    "torque_ripple_fraction": (0.0, 0.5),
    "ripple_cycles_per_rev": (0.0, 1000.0),
    "torque_lag_s": (0.0, 0.1),
    "backlash_m": (0.0, 0.01),
    "belt_stiffness_N_per_m": (1.0e2, 1.0e9),
    "belt_damping_Ns_per_m": (0.0, 1.0e5),
}
#: the keys of the force axis's transmission and drive effects (module docstring)
AXIS_EFFECT_KEYS = ("coulomb_smoothing_m_per_s", "torque_ripple_fraction", "ripple_cycles_per_rev", "torque_lag_s",
                    "backlash_m", "belt_stiffness_N_per_m", "belt_damping_Ns_per_m")


def check(d: dict[str, Any], kw: dict[str, Any], injections: tuple[FaultSpec, ...],
          binding: Binding | None) -> XyScenario:
    """The ``xy_table`` scenario of a table (without ``plant``, ``seed`` and ``faults``: ``kw``
    holds the seed, ``injections`` the faults), checked against ``binding`` when given.

    Raises:
        ValueError: ``key = value: expected ...``.
    """
    if "surface" in d:
        kw["surface"] = surface_table(d.pop("surface"))
    tw = d.pop("twins", {})
    if not isinstance(tw, Mapping):
        raise ValueError(f"twins = {tw!r}: expected a table of twin parameters per device")
    kw["twins"] = {k: dict(v) if isinstance(v, Mapping) else v for k, v in tw.items()}
    for k, v in d.items():
        if k not in LIMITS:
            raise ValueError(f"{k} = {v!r}: expected one of plant, seed, surface, twins, faults, sensor_bias, {', '.join(LIMITS)} "
                             f"(unknown key for plant 'xy_table')")
        kw[k] = number(k, v, *LIMITS[k])
    if kw.get("torque_ripple_fraction", 0.0) > 0.0 and kw.get("ripple_cycles_per_rev", 0.0) <= 0.0:
        raise ValueError(f"ripple_cycles_per_rev = {kw.get('ripple_cycles_per_rev', 0.0)!r}: expected a number > 0 "
                         f"(ripple periods per motor revolution) with torque_ripple_fraction = "
                         f"{kw['torque_ripple_fraction']!r}")
    for k in ("belt_stiffness_N_per_m", "belt_damping_Ns_per_m"):
        if k in kw and "backlash_m" not in kw:
            raise ValueError(f"{k} = {kw[k]!r}: expected with backlash_m (the belt's compliance acts only with a "
                             f"backlash; without backlash_m the belt is rigid)")
    if binding is not None:
        _check_binding(binding, kw, injections)
    return XyScenario(injections=injections, binding=binding, **kw)


def _check_binding(b: Binding, kw: dict[str, Any], injections: tuple[FaultSpec, ...]) -> None:
    kinds = check_twins_and_sensor("xy_table", b)
    check_drive_kind("xy_table", b, kinds, ("cia402",))
    if b.feed is None or kinds[b.feed] != "cia402":
        raise ValueError(f"plant = 'xy_table': expected one motion axis on a cia402 drive (the table's other axis), "
                         f"found {b.feed or 'none'}")
    twins = kw.get("twins", {})
    for name in twins:
        if name not in kinds:
            raise ValueError(f"twins.{name} = {twins[name]!r}: expected a device of this rig ({', '.join(kinds)})")
    checked = {}
    for name, (kind, settings) in b.devices.items():
        params = twins.get(name, {})
        if not isinstance(params, Mapping):
            raise ValueError(f"twins.{name} = {params!r}: expected a table of {kind} twin parameters")
        checked[name] = check_twin_params(kind, params, settings, f"twins.{name}")
    kw["twins"] = checked
    # the world couples the contact explicitly once per step: the step must resolve the
    # contact's natural period against the force axis's moving mass
    from sim_devices.twins.cia402.kind import moving_mass_kg

    m = moving_mass_kg(checked[b.drive])
    omega = math.sqrt(kw.get("stiffness_N_per_m", XyScenario.stiffness_N_per_m) / m)
    step = kw.get("step_s", XyScenario.step_s)
    if step * omega > MAX_STEP_OMEGA:
        raise ValueError(f"step_s = {step!r}: expected at most {MAX_STEP_OMEGA / omega:.3g} s for a contact of "
                         f"{kw.get('stiffness_N_per_m', XyScenario.stiffness_N_per_m):g} N/m against the force "
                         f"axis's moving mass {m:.3g} kg")
    check_no_extras("xy_table", b, kinds, injections)


def build(scenario: XyScenario, *, realtime: bool = False) -> XyTableWorld:
    """The world of a checked ``xy_table`` scenario."""
    return XyTableWorld(scenario, realtime=realtime)


class XyTableWorld(WorldBase):
    """Torque-driven force axis + position-driven feed against a surface along the feed."""

    def __init__(self, scenario: XyScenario, *, realtime: bool = False) -> None:
        super().__init__(scenario, realtime=realtime)
        sc = scenario
        self.step_s = sc.step_s
        self.surface = surface_from_config(dict(sc.surface))
        offset = [0.0] * 6
        offset[self.binding.component] = sc.ft_offset_N
        self._make_twins(tuple(offset), dict(sc.twins))
        b = self.binding
        assert b.feed is not None  # checked by check_scenario
        self.x = self.twins[b.drive].twin
        self.y = self.twins[b.feed].twin
        self._x0 = self.x.position_m
        self._y0 = self.y.position_m
        self._s0 = self.surface.x_m(self._y0)
        self._f = 0.0
        self._bias = make_bias(sc.sensor_bias)
        self._apply_axis_effects()

    def _apply_axis_effects(self) -> None:
        """Give the force drive's motor the scenario's transmission and drive effects (none by default)."""
        sc, motor = self.scenario, self.x.motor
        if sc.coulomb_smoothing_m_per_s is not None or sc.backlash_m is not None:
            smooth = (None if sc.coulomb_smoothing_m_per_s is None else
                      sc.coulomb_smoothing_m_per_s * motor.gear_ratio / motor.pulley_radius_m)
            motor.set_transmission(backlash_m=sc.backlash_m, belt_stiffness_N_per_m=sc.belt_stiffness_N_per_m,
                                   belt_damping_Nspm=sc.belt_damping_Ns_per_m, coulomb_smoothing_rad_per_s=smooth)
        if sc.torque_ripple_fraction > 0.0 or sc.torque_lag_s > 0.0:
            motor.set_drive_imperfections(torque_ripple_fraction=sc.torque_ripple_fraction,
                                          ripple_cycles_per_rev=sc.ripple_cycles_per_rev,
                                          torque_lag_s=sc.torque_lag_s)

    def surface_x_m(self) -> float:
        """Where the surface under the tool is now, m."""
        sc = self.scenario
        return self._x0 + sc.start_gap_m + self.surface.x_m(self.y.position_m) - self._s0

    @property
    def f_true_N(self) -> float:
        return self._f

    def _contact(self) -> float:
        sc = self.scenario
        # the tool rides on the carriage: the load side (the motor side too with a rigid belt)
        motor = self.x.motor
        # surface_x_m's sum in its order, with the feed's position read once (twice a world step)
        y_m = self.y.position_m
        p = motor.load_position_m - (self._x0 + sc.start_gap_m + self.surface.x_m(y_m) - self._s0)
        if p <= 0.0:
            return 0.0
        p_dot = motor.load_velocity_m_per_s - self.surface.slope(y_m) * self.y.velocity_m_per_s
        return max(0.0, sc.stiffness_N_per_m * p + sc.damping_Ns_per_m * p_dot)

    def _step(self, tk: float) -> None:
        self.faults.step(tk, self.twins)
        f = self._contact()
        self.x.advance_to(tk, -f)
        self.y.advance_to(tk, 0.0)
        self._f = self._contact()
        self._sense(tk, self._f if self._bias is None else self._f + self._bias.offset_N(tk))
        self.t_s = tk

    def state(self) -> dict[str, Any]:
        """For tests: the plant's signals now."""
        return {"x_m": self.x.position_m, "tool_x_m": self.x.motor.load_position_m, "y_m": self.y.position_m, "surface_x_m": self.surface_x_m(), "f_N": self._f}
