"""Seed 002's arm as a world (``plant = "force_axis"``, the default rig): a CSP force axis against a fed surface.

A position-controlled axis (a CSP drive's inner loop: ``axis = { bandwidth_hz, damping_ratio,
delay_s }``) against a surface fed under the tool by the scenario (``feed_m_per_s``,
``feed_start_s``, ``traverse_m``): the arm's other axes are not devices of the rig. The plant is
``sim_devices.plants.physics.ForceAxisPlant``.

Keys: ``seed``, ``start_gap_m``, ``surface``, ``stiffness_N_per_m``, ``damping_Ns_per_m``,
``feed_m_per_s``, ``feed_start_s``, ``traverse_m``, ``noise_std_N``, ``ft_offset_N``, ``axis``,
``faults``, ``sensor_bias`` (``{ at_s, step_N[, ramp_s] }``: a step in the sensor's offset at
world time ``at_s``, N along the axis; read for every plant, ``sim_devices.worlds.registry``),
``stiffness_profile`` (the contact stiffness along the traverse relative to
``stiffness_N_per_m``: ``{ shape = "sine", amplitude, wavelength_m[, phase_rad] }``, the same keys
under ``shape = "compliance_sine"`` for a sine in ``1 / k_e``, or
``{ shape = "knots", s_m = [...], factor = [...] }``,
``sim_devices.plants.surfaces.stiffness_profile_from_config``; absent, the stiffness is uniform).

Devices (the binding): a force sensor with a twin; the force axis on an ``ethercat`` CSP drive;
nothing else.

One world step is 1 ms (the KWR75 streams at 1 kHz and the CSP slave's SYNC0 runs at the same
rate): physics up to the step, slave cycle (newest outputs in, position actual out), then one F/T
sample of the true contact force plus noise.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from sim_devices.faults import FaultSpec
from sim_devices.plants.physics import Environment, ForceAxisPlant, PositionAxis
from sim_devices.plants.surfaces import HeldStiffness, stiffness_profile_from_config, surface_from_config
from sim_devices.worlds.base import PHYSICS_SUBSTEP_S, WorldBase
from sim_devices.worlds.parts import (Binding, axis_table, check_drive_kind, check_no_extras, check_twins_and_sensor,
                                      make_bias, number, surface_table)


@dataclass(frozen=True)
class Scenario:
    """A validated ``force_axis`` scenario."""

    seed: int = 1
    start_gap_m: float = 0.001
    surface: Mapping[str, Any] | None = None
    stiffness_N_per_m: float = 1.0e4
    damping_Ns_per_m: float = 0.0
    feed_m_per_s: float = 1.0e-3
    feed_start_s: float = 3.0
    traverse_m: float = 0.04
    noise_std_N: float = 0.05
    ft_offset_N: float = 1.5
    axis_bandwidth_hz: float = 30.0
    axis_damping_ratio: float = 0.9
    axis_delay_s: float = 0.002
    #: the contact stiffness along the traverse (a validated table), None for uniform
    stiffness_profile: Mapping[str, Any] | None = None
    #: a sensor bias appearing after the tare (``sim_devices.worlds.parts.sensor_bias_table``), None for none
    sensor_bias: Mapping[str, float] | None = None
    #: every fault to fire, from the ``faults`` table and ``hil run --fault``
    injections: tuple[FaultSpec, ...] = ()
    plant: str = "force_axis"
    binding: Binding | None = None


#: key -> (lo, hi) of every number of the table
LIMITS: dict[str, tuple[float, float]] = {
    "start_gap_m": (0.0, 0.1),
    "stiffness_N_per_m": (1.0, 1.0e9),
    "damping_Ns_per_m": (0.0, 1.0e6),
    "feed_m_per_s": (0.0, 1.0),
    "feed_start_s": (0.0, 1.0e6),
    "traverse_m": (0.0, 10.0),
    "noise_std_N": (0.0, 100.0),
    "ft_offset_N": (-1000.0, 1000.0),
}


def check(d: dict[str, Any], kw: dict[str, Any], injections: tuple[FaultSpec, ...],
          binding: Binding | None) -> Scenario:
    """The ``force_axis`` scenario of a table (without ``plant``, ``seed`` and ``faults``: ``kw``
    holds the seed, ``injections`` the faults), checked against ``binding`` when given.

    Raises:
        ValueError: ``key = value: expected ...``.
    """
    if "surface" in d:
        kw["surface"] = surface_table(d.pop("surface"))
    if "stiffness_profile" in d:
        prof = d.pop("stiffness_profile")
        stiffness_profile_from_config(prof)  # its ValueError names stiffness_profile.<key>
        kw["stiffness_profile"] = dict(prof)
    if "axis" in d:
        for k, v in axis_table("axis", d.pop("axis")).items():
            kw[f"axis_{k}"] = v
    for k, v in d.items():
        if k not in LIMITS:
            raise ValueError(f"{k} = {v!r}: expected one of plant, seed, surface, axis, stiffness_profile, faults, sensor_bias, "
                             f"{', '.join(LIMITS)} (unknown key for plant 'force_axis')")
        kw[k] = number(k, v, *LIMITS[k])
    if binding is not None:
        kinds = check_twins_and_sensor("force_axis", binding)
        check_drive_kind("force_axis", binding, kinds, ("ethercat",))
        check_no_extras("force_axis", binding, kinds, injections)
    return Scenario(injections=injections, binding=binding, **kw)


def build(scenario: Scenario, *, realtime: bool = False) -> ForceAxisWorld:
    """The world of a checked ``force_axis`` scenario."""
    return ForceAxisWorld(scenario, realtime=realtime)


class ForceAxisWorld(WorldBase):
    """Seed 002's axis: a position-controlled drive (CSP over EtherCAT) against a fed surface."""

    def __init__(self, scenario: Scenario, *, realtime: bool = False) -> None:
        super().__init__(scenario, realtime=realtime)
        sc = scenario
        surf = dict(sc.surface or {"shape": "flat", "x_m": 0.0})
        self.surface = surface_from_config(surf)
        # the compliance is held past the traverse's end as the surface is (_Traversed)
        profile = (None if sc.stiffness_profile is None
                   else HeldStiffness(stiffness_profile_from_config(sc.stiffness_profile), sc.traverse_m))
        self.env = Environment(
            _Traversed(self.surface, sc.start_gap_m - self.surface.x_m(0.0), sc.traverse_m),
            stiffness_N_per_m=sc.stiffness_N_per_m,
            damping_Ns_per_m=sc.damping_Ns_per_m,
            feed_m_per_s=sc.feed_m_per_s,
            feed_start_s=sc.feed_start_s,
            stiffness_profile=profile,
        )
        self.axis = PositionAxis(
            bandwidth_hz=sc.axis_bandwidth_hz, damping_ratio=sc.axis_damping_ratio, delay_s=sc.axis_delay_s, x0_m=0.0
        )
        self.plant = ForceAxisPlant(self.axis, self.env, substep_s=PHYSICS_SUBSTEP_S)
        # the sensor's static offset: a few hundred grams on the off axes, the scenario's on the axis
        self._make_twins(self._sensor_offset(sc.ft_offset_N))
        self.slave = self.twins[self.binding.drive].twin
        self.slave.position_actual_m = 0.0
        self._bias = make_bias(sc.sensor_bias)

    @property
    def f_true_N(self) -> float:
        return self.plant.f_N

    def _step(self, tk: float) -> None:
        plant, axis, slave = self.plant, self.axis, self.slave
        plant.advance(tk)
        x = axis.x_m  # the plant's (its axis's); the slave's cycle does not move it
        slave.position_actual_m = x
        slave.cycle(tk)
        demand = slave.position_demand_m
        axis.set_target(x if demand is None else demand)
        self.faults.step(tk, self.twins)
        f = plant.f_N
        self._sense(tk, f if self._bias is None else f + self._bias.offset_N(tk))
        self.t_s = tk


class _Traversed:
    """The configured surface, moved so x = 0 is where the axis starts, ending after the traverse.

    Past ``traverse_m`` the tool stands still relative to the surface (the feed has stopped), so
    the profile is held at its last point with zero slope.
    """

    def __init__(self, surface: Any, dx_m: float, traverse_m: float) -> None:
        self._s, self._dx, self._end = surface, dx_m, traverse_m
        self._x_m, self._slope = surface.x_m, surface.slope  # bound once: called every world step

    def x_m(self, s_m: float) -> float:
        end = self._end
        # ``min(s_m, end)``'s own choice (NaN included) without the builtin call
        return self._x_m(end if end < s_m else s_m) + self._dx

    def slope(self, s_m: float) -> float:
        return self._slope(s_m) if s_m < self._end else 0.0
