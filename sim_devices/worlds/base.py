"""What every plant's world shares: the twins of the rig's devices bound to the plant, the clock, the faults, the sensor noise.

A world (one per plant, ``sim_devices.worlds.<plant>``, built by
``sim_devices.worlds.registry.make_world`` from a checked scenario) holds the plant and one twin
per device (``sim_devices.twins.base``, by kind), bound by the scenario's ``Binding`` (which
device is the sensor, the force drive, the feed). ``advance_to(t_s)`` moves the world forward in
device steps (``_step``, the plant's own).

Two ways to run it:

- lockstep: the runtime owns the world in its own process and calls ``advance_to`` between ticks;
  the twins' endpoints are in-process transports serviced synchronously, so a run is
  deterministic;
- real time: ``sim_devices.worlds.process.run_world_process`` runs it in its own process, paced
  by the wall clock, the twins behind OS transports (ptys, shared memory), as hardware would be.

Decisions taken here:

* A world built inside ``twins_made("fast")`` (lockstep only: ``hil run --twins fast``) makes each
  device's fast twin (``sim_devices.fast``: a plain model without the wire) instead of its wire
  twin; the plants' worlds step both through the same names. The choice travels in a context
  variable, not an argument, so no plant's ``build`` and not ``make_world`` changes for it.
* The sensor's twin, its kind's ``sense`` and ``publish``, the component and the sign are bound once,
  at the first sample (``_sensor_binding``), not looked up at every world step: a world's twins and
  binding are fixed once it is built (issue 18, lockstep speed).
"""
from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator, Sequence
from contextvars import ContextVar
from typing import Any

from sim_devices.fast.kinds import make_fast_twin
from sim_devices.faults import FaultSchedule
from sim_devices.plants.physics import PositionAxis, make_rng
from sim_devices.twins.base import TwinHandle, make_twin
from sim_devices.worlds.parts import Binding

#: the device step of the force-axis world: KWR75 frame period and slave SYNC0 period, s
DEVICE_STEP_S = 1e-3
#: physics sub-step for stiff contact, s
PHYSICS_SUBSTEP_S = 1e-4
#: sensor samples whose noise is drawn at once (0.1 s at the 1 kHz device step): a real-time world
#: draws a block inside one step, and 1000 samples took 256-837 µs of a 1 ms step on the 2-vCPU VM,
#: 100 take 21-79 µs, at a lower cost per sample (issue 18)
NOISE_BLOCK = 100
_NO_NOISE = (0.0,) * 6
#: which twins a world being built makes: "wire" (``sim_devices.twins``, the protocols) or "fast"
#: (``sim_devices.fast``, plain models). A context variable, set by ``twins_made``, so neither the
#: plants' ``build`` nor ``make_world`` carries an argument only the twins need (decided here).
TWINS: ContextVar[str] = ContextVar("hil_twins", default="wire")


@contextlib.contextmanager
def twins_made(twins: str) -> Iterator[None]:
    """Worlds built inside make ``twins`` ("wire" or "fast") twins.

    Raises:
        ValueError: another value.
    """
    if twins not in ("wire", "fast"):
        raise ValueError(f"twins = {twins!r}: expected 'wire' or 'fast'")
    token = TWINS.set(twins)
    try:
        yield
    finally:
        TWINS.reset(token)


#: the F/T sensor's static offsets off the force axis (N, N, N, N·m, N·m, N·m): a few hundred grams
#: on the off axes; the axis's own is the scenario's ``ft_offset_N``
SENSOR_OFFSET_OFF_AXIS = (0.02 * 9.80665, -0.03 * 9.80665, 0.0, 0.001 * 9.80665, -0.0005 * 9.80665, 0.0002 * 9.80665)


def axis_substep_s(delay_s: float) -> float:
    """The integration step of a ``PositionAxis`` with this setpoint delay: one device step when the
    delay is a whole number of them, else ``PHYSICS_SUBSTEP_S``.

    ``PositionAxis`` is exact for any step (zero-order hold on the delayed setpoint); a sub-step
    only places where a delayed setpoint takes effect (the first step starting at or after
    ``t_set + delay_s``). Setpoints arrive on the device-step grid, so with a delay on that grid a
    whole device step is exact, and ten times cheaper (the world is most of a lockstep tick).
    """
    per = delay_s / DEVICE_STEP_S
    return DEVICE_STEP_S if abs(per - round(per)) < 1e-9 else PHYSICS_SUBSTEP_S


class WorldBase:
    """What every plant's world shares: the twins by device name, the fault schedule, the clock."""

    step_s: float = DEVICE_STEP_S
    #: the world's device step is a sample clock that paces the control loop (a DAQ board's):
    #: such a world also has ``hold_edges()``, ``clock_edges()``, ``step_next()``, ``clock_edge()``
    #: and ``commands_written()`` (``sim_devices.worlds.microscale``), and in real time
    #: ``run_world_process`` computes each step ahead of its clock edge, shown from the edge
    edge_paced: bool = False

    def __init__(self, scenario: Any, *, realtime: bool) -> None:
        b = scenario.binding
        if b is None:
            raise ValueError("scenario: expected a binding of the rig's devices (check_scenario(..., binding=...))")
        self.scenario = scenario
        self.binding: Binding = b
        self.realtime = realtime
        self.twins: dict[str, TwinHandle] = {}
        self.t_s = 0.0
        self._k = 0  # device steps done
        self.faults = FaultSchedule(scenario.injections)
        self._rng = make_rng(scenario.seed, "ft-noise")
        self._noise_block: list[list[float]] = []  # drawn ahead, consumed in order (_next_noise)
        self._noise_at = 0
        self._shared: dict[str, Any] = {}  # what the twins of this world share (their CAN bus)
        self._sensor: tuple[Any, Any, Any, int, float] | None = None  # _sensor_binding, bound at the first sample

    def _make_twins(self, offset_N_Nm: tuple[float, ...], params: dict[str, Any] | None = None) -> None:
        make = make_fast_twin if TWINS.get() == "fast" else make_twin
        try:
            for name, (kind, settings) in self.binding.devices.items():
                self.twins[name] = make(name, kind, settings, (params or {}).get(name, {}), realtime=self.realtime,
                                             seed=self.scenario.seed,
                                             offset_N_Nm=offset_N_Nm if name == self.binding.sensor else (0.0,) * 6,
                                             shared=self._shared)
        except BaseException:
            self.close()
            raise

    def _sensor_offset(self, ft_offset_N: float) -> tuple[float, ...]:
        """The sensor twin's static offsets: ``SENSOR_OFFSET_OFF_AXIS`` with ``ft_offset_N`` on the axis."""
        offset = list(SENSOR_OFFSET_OFF_AXIS)
        offset[self.binding.component] = ft_offset_N
        return tuple(offset)

    @staticmethod
    def _csp_sync(axis: PositionAxis, slave: Any, t_s: float) -> None:
        """A CSP drive's exchange at ``t_s`` after its axis was integrated there: the slave's cycle
        latches the axis's position, and its newest demand becomes the axis's setpoint."""
        x = axis.x_m  # the slave's cycle does not move the axis
        slave.position_actual_m = x
        slave.cycle(t_s)
        demand = slave.position_demand_m
        axis.set_target(x if demand is None else demand)

    @property
    def endpoints(self) -> dict[str, Any]:
        """Device name -> the endpoint its driver opens."""
        return {n: h.endpoint for n, h in self.twins.items()}

    def service(self) -> None:
        """Real time: move bytes between the twins and their OS transports (non-blocking)."""
        for h in self.twins.values():
            if h.service is not None:
                h.service()

    def _sensor_binding(self) -> tuple[Any, Any, Any, int, float]:
        """(kind's ``sense``, kind's ``publish``, the sensor's twin, component, sign), bound once."""
        if self._sensor is None:
            h = self.twins[self.binding.sensor]
            assert h.kinder is not None
            self._sensor = (h.kinder.sense, h.kinder.publish, h.twin, self.binding.component, self.binding.sign)
        return self._sensor

    def _sense(self, t_s: float, f_N: float) -> None:
        """One sensor sample: the contact force along the axis as the sensor's component, plus noise."""
        sense, _, twin, component, sign = self._sensor or self._sensor_binding()
        n = self._next_noise()
        w = [n[0], n[1], n[2], 0.01 * n[3], 0.01 * n[4], 0.01 * n[5]]
        w[component] += sign * f_N
        # in lockstep a memory map is written once per advance (advance_to): nobody reads it in between
        sense(twin, t_s, w, publish=self.realtime)

    def _next_noise(self) -> Sequence[float]:
        """The next sample's six noise values, N (drawn ``NOISE_BLOCK`` samples at a time).

        One ``normal`` call for a block of samples gives the same numbers, in the same order, as
        one call per sample (numpy fills the array from the generator in order), at a fraction
        of the cost per sample; nothing else draws from this world's noise stream.
        """
        noise = self.scenario.noise_std_N
        if not noise > 0:
            return _NO_NOISE
        block = self._noise_block
        if self._noise_at >= len(block):
            block = self._noise_block = self._rng.normal(0.0, noise, (NOISE_BLOCK, 6)).tolist()
            self._noise_at = 0
        self._noise_at += 1
        return block[self._noise_at - 1]

    @property
    def f_true_N(self) -> float:
        raise NotImplementedError

    def advance_to(self, t_s: float) -> None:
        """Run every device step whose time is <= t_s."""
        h_s = self.step_s
        k_end = int(math.floor(t_s / h_s + 1e-9))
        k = self._k
        if k >= k_end:
            return
        step = self._step
        while k < k_end:
            k += 1
            self._k = k
            step(k * h_s)
        if not self.realtime:
            _, publish, twin, _, _ = self._sensor or self._sensor_binding()
            publish(twin)

    def _step(self, tk: float) -> None:
        raise NotImplementedError

    def close(self) -> None:
        for h in self.twins.values():
            h.close()
