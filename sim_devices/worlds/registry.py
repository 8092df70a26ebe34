"""The plants by name: their scenario checks and their worlds, imported lazily.

``check_scenario`` validates a ``[scenario]`` table of a rig config against the rig's binding
(which device plays which part in the plant) and returns a frozen scenario the world is built
from; ``make_world`` builds that world. This is the one place that names the plants: each plant's
module (``sim_devices.worlds.<plant>``) holds its scenario and its world and imports the common
base (``sim_devices.worlds.base``, ``sim_devices.worlds.parts``), never the other way, as
``drivers.registry`` does for the device kinds. Errors are ``ValueError`` messages of the form
``key = value: expected ...`` (``hil.config.load`` turns them into config errors).

Plants (``plant = ...``, default ``"force_axis"``), keys and devices in each module:

* ``force_axis`` (seed 002's arm, the default rig): a position-controlled axis against a surface
  fed under the tool by the scenario (``sim_devices.worlds.force_axis``).
* ``xy_table`` (seed 000): a torque-driven force axis pressing on a surface whose shape runs along
  a real feed drive of the rig (``sim_devices.worlds.xy_table``).
* ``microscale`` (seed 003): a piezo stage carrying a compliant MEMS probe against a sticky
  micro-surface, stepped at 100 µs (``sim_devices.worlds.microscale``).
* ``moving_target`` (seed 004): a CSP force axis pressing on a spring target whose base a second
  CSP drive of the rig moves along the force direction (``sim_devices.worlds.moving_target``).
* ``writing_board`` (seed 001): a pen pressed along a CSP force axis on a tilted, uneven board
  whose height under the tool follows two CSP motion axes of the rig in the board's plane
  (``sim_devices.worlds.writing_board``).

A plant's module offers ``check(table, kw, injections, binding)`` (the table without ``plant``,
``seed`` and ``faults``, which are read here for every plant; ``kw`` holds ``seed``) returning its
scenario, and ``build(scenario, *, realtime)`` returning its world.

Decisions taken here:

* Sensor noise is drawn by the world from one seeded stream ("ft-noise"), the same for every
  sensor kind, so a JR3 and a KWR75 on the same scenario see the same noise.
* ``faults`` are read before the plant's own keys for every plant: the schedule's devices are
  checked against the binding by the plant, which knows its devices.
* ``sensor_bias = { at_s, step_N[, ramp_s] }`` (issue 19: a bias appearing after the tare) is read
  here for every plant too, as ``faults`` are: each world adds it to the force it hands its
  sensor, whatever the sensor's kind, so every plant's scenario carries it as ``sensor_bias``.
"""
from __future__ import annotations

import importlib
from collections.abc import Mapping
from types import ModuleType
from typing import TYPE_CHECKING, Any

from sim_devices.faults import FaultSpec
from sim_devices.worlds.parts import Binding, faults_table, sensor_bias_table

if TYPE_CHECKING:
    from sim_devices.worlds.base import WorldBase

#: plant name -> the module holding its scenario and its world (imported lazily)
PLANTS: dict[str, str] = {
    "force_axis": "sim_devices.worlds.force_axis",
    "xy_table": "sim_devices.worlds.xy_table",
    "microscale": "sim_devices.worlds.microscale",
    "moving_target": "sim_devices.worlds.moving_target",
    "writing_board": "sim_devices.worlds.writing_board",
}


def plant_module(plant: str) -> ModuleType:
    """The module of a plant.

    Raises:
        ValueError: an unknown plant, listing the known ones.
    """
    if plant not in PLANTS:
        raise ValueError(f"plant = {plant!r}: expected one of {', '.join(map(repr, PLANTS))}")
    return importlib.import_module(PLANTS[plant])


def check_scenario(d: Mapping[str, Any], seed: int | None = None, faults: tuple[FaultSpec, ...] = (),
                   binding: Binding | None = None) -> Any:
    """Validate a scenario table; ValueError messages read ``key = value: expected ...``.

    ``faults`` are added to the table's own (``hil run --fault``). With a ``binding`` the plant's
    parts are checked against the rig's devices (kinds, twin parameters, faults).
    """
    d = dict(d)
    module = plant_module(d.pop("plant", "force_axis"))
    kw: dict[str, Any] = {}
    injections: list[FaultSpec] = list(faults)
    if "seed" in d:
        s = d.pop("seed")
        if isinstance(s, bool) or not isinstance(s, int) or s < 0:
            raise ValueError(f"seed = {s!r}: expected a non-negative integer")
        kw["seed"] = s
    if seed is not None:
        kw["seed"] = seed
    if "faults" in d:
        injections.extend(faults_table(d.pop("faults")))
    if "sensor_bias" in d:
        kw["sensor_bias"] = sensor_bias_table(d.pop("sensor_bias"))
    return module.check(d, kw, tuple(injections), binding)


def make_world(scenario: Any, *, realtime: bool = False) -> WorldBase:
    """The world of a checked scenario (``check_scenario(..., binding=...)``)."""
    world: WorldBase = plant_module(scenario.plant).build(scenario, realtime=realtime)
    return world
