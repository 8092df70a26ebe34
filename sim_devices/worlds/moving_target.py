"""Seed 004's test bench as a world (``plant = "moving_target"``): a force axis pressing on a target that a second drive moves.

The plant is ``sim_devices.plants.target.MovingTargetPlant`` (the force axis, the target drive and
the spring target between them, seed 004 eq. 4); this world binds it to two CSP drives over
EtherCAT (``sim_devices.twins.ethercat.slave``) and a force sensor (KWR75 or JR3):

* the **force drive** (``binding.drive``) carries the sensor and the tool along ``x`` (into the
  target); its inner position loop is the plant's force axis (the scenario's ``axis`` table);
* the **target drive** (``binding.feed``, the rig's one motion axis, commanded by the runtime
  along its path) carries the target's base along the same direction; its inner loop is the
  plant's target axis (``target_axis``), so the target moves as the second drive really moves.

One world step is 1 ms (the KWR75 frame period and both slaves' SYNC0): both axes are integrated
to the step (``sim_devices.worlds.base.axis_substep_s``) and the contact evaluated there, each
slave's cycle latches its position actual and hands its newest demand to its axis, the faults
fire, and the sensor takes one sample of the true contact force plus noise.

Decisions taken here (the world):

* The target drive's position is the twin's ``position_actual_m`` before the encoder's count
  quantization (``counts_per_m``; 0.1 µm at 1e7 counts/m is 5 mN at 5e4 N/m, a tenth of the
  sensor's noise): the physical position the encoder measures.
* A drive that is not following (not enabled, faulted, quick stop) holds where it stands, as the
  twin reports it; the target then stands still and the force axis's runtime reacts to its own
  drive's or the target drive's fault (every drive of a rig is an ``axis`` fault class).

Keys (SI units; every default is the default rig's, ``sim_devices.worlds.force_axis.Scenario``, except
the stiffness):

* ``seed``; ``start_gap_m``: the target's rest position lies this far in front of the tool when
  both drives stand at their start;
* the target (seed 004, eq. 4, ``f_e = k_e (x - x_e)``): ``stiffness_N_per_m`` (``k_e``),
  ``damping_Ns_per_m`` (an optional contact damping on the relative speed, 0 is the paper's pure
  spring);
* the sensor: ``noise_std_N`` (white noise on every component, from the world's "ft-noise"
  stream), ``ft_offset_N`` (the sensor's static offset along the axis, removed by the tare);
* ``axis = { bandwidth_hz, damping_ratio, delay_s }``: the force axis's drive's inner position
  loop (``sim_devices.plants.physics.PositionAxis``), as the default rig's ``axis`` table;
* ``target_axis = { bandwidth_hz, damping_ratio, delay_s }``: the target drive's inner loop, the
  same model;
* ``faults``, as every plant.

Devices (the binding): a force sensor with a twin (``kwr75`` or ``jr3``) on the force axis; the
force axis commanding an ``ethercat`` drive (CSP); exactly one motion axis, the target's, on a
second ``ethercat`` drive (CSP) whose path moves the target along the force direction; nothing
else.

Decisions taken here (the scenario):

* The target drive's axis is aligned with the force axis: a positive path displacement moves the
  target away from the tool (``x`` into the target, docs/architecture.md, "Conventions"), so ``v > 0`` is a receding
  target (the controller's docstring sign). A drive mounted facing the tool would be a negative
  path; assumed, no ``direction`` key, since the path's sign already says it.
* The target drive is CSP over EtherCAT only: the brief's test bench moves the target with a
  position-controlled drive of the same bus as the arm's interface; a CANopen ``cia402`` drive
  would need its motor model (``twins.<device>``) in this table, which this plant does not have.
* The target drive's inner loop defaults to the force axis's (30 Hz, 0.9, 2 ms): assumed, a
  servo slide's position loop of the same class; the rig file states its own.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from sim_devices.faults import FaultSpec, check_devices
from sim_devices.plants.physics import PositionAxis
from sim_devices.plants.target import MovingTargetPlant
from sim_devices.worlds.base import WorldBase, axis_substep_s
from sim_devices.worlds.parts import Binding, axis_table, check_twins_and_sensor, make_bias, number

#: key -> (lo, hi) of every number of the table
LIMITS: dict[str, tuple[float, float]] = {
    "start_gap_m": (0.0, 0.1),
    "stiffness_N_per_m": (1.0, 1.0e9),
    "damping_Ns_per_m": (0.0, 1.0e6),
    "noise_std_N": (0.0, 100.0),
    "ft_offset_N": (-1000.0, 1000.0),
}
#: the keys of an inner-loop table (``axis``, ``target_axis``) and their ranges, as the default rig's
#: the inner-loop tables: key -> field prefix of ``TargetScenario``
AXIS_TABLES = {"axis": "axis", "target_axis": "target"}


@dataclass(frozen=True)
class TargetScenario:
    """A validated ``moving_target`` scenario (SI units)."""

    seed: int = 1
    start_gap_m: float = 0.001
    #: assumed: the stiffness the moving-target controller's default gains are set for
    stiffness_N_per_m: float = 5.0e4
    damping_Ns_per_m: float = 0.0
    noise_std_N: float = 0.05
    ft_offset_N: float = 1.5
    axis_bandwidth_hz: float = 30.0
    axis_damping_ratio: float = 0.9
    axis_delay_s: float = 0.002
    target_bandwidth_hz: float = 30.0
    target_damping_ratio: float = 0.9
    target_delay_s: float = 0.002
    #: a sensor bias appearing after the tare (``sim_devices.worlds.parts.sensor_bias_table``), None for none
    sensor_bias: Mapping[str, float] | None = None
    #: every fault to fire, from the ``faults`` table and ``hil run --fault``
    injections: tuple[FaultSpec, ...] = ()
    plant: str = "moving_target"
    binding: Any = None


def check_target(d: Mapping[str, Any], kw: dict[str, Any]) -> dict[str, Any]:
    """Validate the plant's own keys of a ``moving_target`` table into ``kw``.

    Args:
        d: the table without ``plant``, ``seed`` and ``faults`` (taken by the caller).
        kw: the fields checked so far (``seed``); filled in place.

    Returns:
        ``kw``.

    Raises:
        ValueError: ``key = value: expected ...``.
    """
    for k, v in d.items():
        if k in AXIS_TABLES:
            for ak, av in axis_table(k, v).items():
                kw[f"{AXIS_TABLES[k]}_{ak}"] = av
        elif k in LIMITS:
            kw[k] = number(k, v, *LIMITS[k])
        else:
            raise ValueError(f"{k} = {v!r}: expected one of plant, seed, faults, sensor_bias, {', '.join(AXIS_TABLES)}, "
                             f"{', '.join(LIMITS)} (unknown key for plant 'moving_target')")
    return kw


def check_target_binding(b: Any, injections: tuple[FaultSpec, ...]) -> None:
    """The devices of a ``moving_target`` rig (module docstring). Raises ValueError naming the device."""
    kinds = check_twins_and_sensor("moving_target", b)
    if kinds[b.drive] != "ethercat":
        raise ValueError(f"plant = 'moving_target': expected the force axis commanding an ethercat drive (CSP; "
                         f"device {b.drive} is a {kinds[b.drive]})")
    if b.feed is None:
        raise ValueError("plant = 'moving_target': expected a motion axis on the target's drive (an [axes.<name>] "
                         "table commanding a second ethercat drive's position), found none")
    if b.feed == b.drive:
        raise ValueError(f"plant = 'moving_target': expected the target on a drive of its own (device {b.feed} is "
                         "the force axis's)")
    if kinds[b.feed] != "ethercat":
        raise ValueError(f"plant = 'moving_target': expected the target's motion axis on an ethercat drive in CSP "
                         f"(device {b.feed} is a {kinds[b.feed]})")
    used = {b.sensor, b.drive, b.feed}
    extra = [n for n in kinds if n not in used]
    if extra:
        raise ValueError(f"plant = 'moving_target': expected no device besides the sensor, the force drive and the "
                         f"target drive (device {extra[0]} has no part in this plant)")
    check_devices(tuple(injections), kinds)


class TargetWorld(WorldBase):
    """A CSP force axis, a CSP target drive and the spring target between them (module docstring)."""

    def __init__(self, scenario: TargetScenario, *, realtime: bool = False) -> None:
        """Build the plant and the twins of the rig's devices.

        Args:
            scenario: a checked scenario with its binding (``check_scenario(..., binding=...)``).
            realtime: make the twins' real-time endpoints (this is the world process).
        """
        super().__init__(scenario, realtime=realtime)
        sc = scenario
        b = self.binding
        assert b.feed is not None  # checked by check_scenario
        axis = PositionAxis(bandwidth_hz=sc.axis_bandwidth_hz, damping_ratio=sc.axis_damping_ratio,
                            delay_s=sc.axis_delay_s, x0_m=0.0)
        target_axis = PositionAxis(bandwidth_hz=sc.target_bandwidth_hz, damping_ratio=sc.target_damping_ratio,
                                   delay_s=sc.target_delay_s, x0_m=0.0)
        self.plant = MovingTargetPlant(axis, target_axis, start_gap_m=sc.start_gap_m,
                                       stiffness_N_per_m=sc.stiffness_N_per_m, damping_Ns_per_m=sc.damping_Ns_per_m,
                                       axis_substep_s=axis_substep_s(sc.axis_delay_s),
                                       target_substep_s=axis_substep_s(sc.target_delay_s))
        self._make_twins(self._sensor_offset(sc.ft_offset_N))
        self.slave = self.twins[b.drive].twin
        self.target_slave = self.twins[b.feed].twin
        self.slave.position_actual_m = axis.x_m
        self.target_slave.position_actual_m = target_axis.x_m
        self._bias = make_bias(sc.sensor_bias)

    @property
    def f_true_N(self) -> float:
        return self.plant.f_N

    def _step(self, tk: float) -> None:
        # the contact depends on the axes' states only, which the slaves' cycles and the faults do
        # not touch: evaluating it before them gives the same force as after
        p = self.plant
        p.advance(tk)
        self._csp_sync(p.axis, self.slave, tk)
        self._csp_sync(p.target_axis, self.target_slave, tk)
        self.faults.step(tk, self.twins)
        self._sense(tk, p.f_N if self._bias is None else p.f_N + self._bias.offset_N(tk))
        self.t_s = tk

    def state(self) -> dict[str, Any]:
        """For tests: the plant's truth now."""
        p = self.plant
        return {"x_m": p.axis.x_m, "target_drive_m": p.target_axis.x_m, "target_x_m": p.target_x_m, "f_N": p.f_N}


def check(d: dict[str, Any], kw: dict[str, Any], injections: tuple[FaultSpec, ...],
          binding: Binding | None) -> TargetScenario:
    """The ``moving_target`` scenario of a table (without ``plant``, ``seed`` and ``faults``: ``kw``
    holds the seed, ``injections`` the faults), checked against ``binding`` when given.

    Raises:
        ValueError: ``key = value: expected ...``.
    """
    kw = check_target(d, kw)
    if binding is not None:
        check_target_binding(binding, injections)
    return TargetScenario(injections=injections, binding=binding, **kw)


def build(scenario: TargetScenario, *, realtime: bool = False) -> TargetWorld:
    """The world of a checked ``moving_target`` scenario."""
    return TargetWorld(scenario, realtime=realtime)
