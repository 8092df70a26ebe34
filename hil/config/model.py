"""The rig model: the frozen dataclasses a validated rig file is read into (SI units throughout).

What a rig *is* (its devices, axes, task and controllers: read by ``hil.config.devices``,
``hil.config.axes``, ``hil.config.task``, ``hil.config.controllers``) and how it runs (limits,
telemetry: ``hil.config.safety``, ``hil.config.telemetry``), assembled into ``RigConfig`` by
``hil.config.load``. Nothing here reads TOML: these are the values the runtime is given.
"""
from __future__ import annotations

import bisect
import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Mapping

from drivers.base import STATE_INTERFACES
from hil.config.bench import BenchConfig

#: sensor interfaces a force axis may bind, in the order of a wrench
FORCE_INTERFACES = ("force.x", "force.y", "force.z")
#: command interface -> what the controller must command
COMMAND_KINDS = {"position": "position", "voltage": "position", "torque": "force"}
PATH_SHAPES = ("line", "sine", "points", "sum")


@dataclass(frozen=True)
class DeviceConfig:
    """One ``[devices.<name>]`` table."""

    name: str
    kind: str
    url: str
    settings: Any

    @property
    def simulated(self) -> bool:
        return self.url.startswith("sim://")


@dataclass(frozen=True)
class Port:
    """An interface of a device: ``<device>/<interface>``."""

    device: str
    interface: str

    def __str__(self) -> str:
        return f"{self.device}/{self.interface}"


@dataclass(frozen=True)
class ForceAxisConfig:
    """``[axes.force]``: the axis the force is tracked along."""

    sensor: Port
    position: Port
    command: Port
    sign: float = 1.0
    #: N·m at the motor per N along the axis (torque axes)
    transmission_Nm_per_N: float | None = None
    #: the runtime's position hold of a torque axis: N per m of error, N per m/s of speed
    hold_kp_N_per_m: float | None = None
    hold_kd_Ns_per_m: float | None = None
    hold_ki_N_per_m_s: float | None = None
    tare: bool = True
    tare_frames: int = 200
    tare_max_N: float = 5.0
    tare_max_std_N: float = 0.5
    #: the tool's weight along the axis, N, removed when the tare is off
    gravity_N: float = 0.0

    @property
    def command_kind(self) -> str:
        """``"position"`` or ``"force"``: what a controller on this axis must command."""
        return COMMAND_KINDS[self.command.interface]

    @property
    def component(self) -> int:
        """Index of the sensed force in the wrench (force.x = 0)."""
        return STATE_INTERFACES.index(self.sensor.interface)


@dataclass(frozen=True)
class PathConfig:
    """A motion axis's path, as a displacement from where the axis stands at the first tick.

    Times count from the start of the approach; before ``start_s`` the axis holds still.

    * ``line``: ``length_m`` at ``speed_m_per_s``; with ``accel_m_per_s2`` it speeds up and slows
      down at that rate (a trapezoid, or a triangle when the line is too short to reach the
      speed), else it starts and stops at once.
    * ``sine``: ``amplitude_m * sin(2 pi tau / period_s)`` for ``cycles`` periods, then at rest
      at 0 (a whole number of half periods ends where it began, so ``cycles`` is a multiple of
      0.5); ``speed_m_per_s`` is its peak speed, ``2 pi amplitude / period``. With ``ramp_in_s`` > 0
      the amplitude rises as ``(1 - cos(pi tau / ramp_in_s)) / 2`` over that time (a gentle start:
      the velocity starts at 0 and the acceleration has no step), then stays whole.
    * ``points``: straight segments through ``points_m`` (displacements) at ``times_s`` (counted
      from ``start_s``, the first 0 with displacement 0: a path starts where the axis stands);
      ``speed_m_per_s`` is its fastest segment's speed. Two axes given the same ``times_s``
      move together: a planar contour (seed 001's strokes) is one ``points`` path per axis.
    * ``sum``: the displacements of ``parts`` (paths of the other shapes, each with its own
      ``start_s``, counted from this path's) added (issue 19: a sine plus a drift without a
      many-point ``points`` path); ``speed_m_per_s`` is the sum of the parts' (a bound on the
      peak), it ends when its last part does.
    """

    shape: str
    speed_m_per_s: float
    length_m: float
    start_s: float = 0.0
    accel_m_per_s2: float | None = None
    amplitude_m: float = 0.0
    period_s: float = 0.0
    cycles: float = 0.0
    times_s: tuple[float, ...] = ()
    points_m: tuple[float, ...] = ()
    ramp_in_s: float = 0.0
    parts: tuple[PathConfig, ...] = ()

    def _profile(self) -> tuple[float, float, float]:
        """(peak speed m/s, time to reach it s, time at it s) of a line."""
        length = abs(self.length_m)
        v = self.speed_m_per_s
        a = self.accel_m_per_s2
        if a is None:
            return v, 0.0, length / v
        if v * v / a > length:  # a triangle: the peak is below the speed
            v = math.sqrt(a * length)
        t_a = v / a
        return v, t_a, (length - v * t_a) / v

    @property
    def end_s(self) -> float:
        if self.shape == "sum":
            return self.start_s + max(p.end_s for p in self.parts)
        if self.shape == "sine":
            return self.start_s + self.cycles * self.period_s
        if self.shape == "points":
            return self.start_s + self.times_s[-1]
        _v, t_a, t_c = self._profile()
        return self.start_s + 2.0 * t_a + t_c

    def offset_m(self, t_s: float) -> float:
        """Displacement from the start point at task time ``t_s``, m."""
        tau = t_s - self.start_s
        if tau <= 0.0:
            return 0.0
        if self.shape == "sum":
            return sum(p.offset_m(tau) for p in self.parts)
        if self.shape == "sine":
            if tau >= self.cycles * self.period_s:
                return 0.0
            y = self.amplitude_m * math.sin(2.0 * math.pi * tau / self.period_s)
            if tau < self.ramp_in_s:
                y *= 0.5 * (1.0 - math.cos(math.pi * tau / self.ramp_in_s))
            return y
        if self.shape == "points":
            ts, ps = self.times_s, self.points_m
            if tau >= ts[-1]:
                return ps[-1]
            i = bisect.bisect_right(ts, tau) - 1
            return ps[i] + (ps[i + 1] - ps[i]) * (tau - ts[i]) / (ts[i + 1] - ts[i])
        length = abs(self.length_m)
        v, t_a, t_c = self._profile()
        if t_a == 0.0:
            d = min(length, v * tau)
        elif tau < t_a:
            d = 0.5 * v / t_a * tau * tau
        elif tau < t_a + t_c:
            d = 0.5 * v * t_a + v * (tau - t_a)
        elif tau < 2.0 * t_a + t_c:
            left = 2.0 * t_a + t_c - tau
            d = length - 0.5 * v / t_a * left * left
        else:
            d = length
        return math.copysign(d, self.length_m)


@dataclass(frozen=True)
class MotionAxisConfig:
    """``[axes.<name>]`` other than ``force``: a device interface following a path."""

    name: str
    command: Port
    path: PathConfig


@dataclass(frozen=True)
class ForceStep:
    """One entry of the force profile: at ``t_s`` ramp to ``fd_N`` over ``ramp_s``."""

    t_s: float
    fd_N: float
    ramp_s: float
    hold_s: float | None = None


@dataclass(frozen=True)
class TaskConfig:
    """Desired force profile and the contact logic around it."""

    force: tuple[ForceStep, ...] = (ForceStep(0.0, 10.0, 0.5),)
    contact_threshold_N: float = 1.0  # contact made above it, lost below half of it ...
    contact_lost_after_s: float = 0.0  # ... for this long (an adhesive contact held at fd = 0 reads ~0 N plus noise)
    allow_pull: bool = False
    #: planned lifts off the surface (a pen up): (up, down) in task time, s, in order, disjoint
    lifts: tuple[tuple[float, float], ...] = ()
    #: how far a lift backs the axis off from its last command, m
    lift_m: float = 0.0

    @property
    def fd_N(self) -> float:
        """The first entry's force (the shorthand ``task.fd_N``)."""
        return self.force[0].fd_N

    @property
    def ramp_s(self) -> float:
        """The first entry's ramp: also the ramp of a safe stop and of ``set_force``'s default."""
        return self.force[0].ramp_s

    @property
    def end_s(self) -> float | None:
        """When the profile ends (its last hold), in task time; None when it holds for ever."""
        last = self.force[-1]
        return None if last.hold_s is None else last.t_s + last.ramp_s + last.hold_s

    def fd_at(self, t_s: float) -> float:
        """The profile's fd at task time ``t_s`` (0 before the first entry)."""
        fd = 0.0
        for step in self.force:
            if t_s < step.t_s:
                break
            a = 1.0 if step.ramp_s <= 0.0 else min(1.0, (t_s - step.t_s) / step.ramp_s)
            fd = fd + (step.fd_N - fd) * a
        return fd


@dataclass(frozen=True)
class ControllerChoice:
    """A controller a rig can run: its variant name, its class and parameters."""

    name: str
    #: what ``controllers.load`` takes: a registered name, or a ``"package.module:Class"`` spec (``class =``)
    cls_name: str
    params: Mapping[str, Any]
    #: the tool weight the controller removes from the raw wrench itself (``Controller.tool_weight_N``), N
    tool_weight_N: float = 0.0


#: fault classes: limit (force, position, speed, stall, contact loss: the supervisor's own), and
#: the part that failed
FAULT_CLASSES = ("limit", "ft", "axis", "controller", "sidecar", "world")
#: retract at a bounded speed and end the run (exit 3); quick stop and disable the drive and end
#: the run; hold position, the fault latched until `hil cmd RIG reset_fault` resumes or `stop` ends
FAULT_ACTIONS = ("retract", "quick_stop", "hold")


@dataclass(frozen=True)
class SafetyConfig:
    """Limits the supervisor enforces on every command, every tick of the loop."""

    max_force_N: float = 50.0
    x_min_m: float = -0.02
    x_max_m: float = 0.05
    max_speed_m_per_s: float = 0.05
    retract_m: float = 0.005
    retract_speed_m_per_s: float = 0.01
    stop_timeout_s: float = 5.0
    #: how far a measured position may lie outside [x_min_m, x_max_m] before it is a fault, m
    position_tolerance_m: float = 0.001
    #: how far outside the workspace an axis may *start* (its sensor's noise at a travel's end), m
    start_tolerance_m: float = 0.0
    #: the longest gap between two ticks before the loop calls itself stalled (a fault), s
    max_stall_s: float = 0.05
    #: the largest share of deadlines a second may miss before it is a fault
    max_miss_rate: float = 0.1
    #: losing contact in contact mode (not in a planned ramp-down) is a fault
    contact_loss_is_fault: bool = True
    #: the largest actuator force a force-commanding controller may send, N (0: max_force_N)
    max_force_cmd_N: float = 0.0
    #: the fastest a commanded actuator force may change, N/s
    max_force_rate_N_per_s: float = 1.0e4
    #: a desired force (task or ``set_force``) must stay this far below max_force_N, N (the rig's
    #: default: a tenth of max_force_N): the overshoot of a step must not trip the limit
    force_margin_N: float = 5.0
    #: per fault class (FAULT_CLASSES), what the supervisor does: FAULT_ACTIONS
    actions: Mapping[str, str] = field(default_factory=lambda: dict.fromkeys(FAULT_CLASSES, "retract"))


@dataclass(frozen=True)
class TelemetryConfig:
    """zenoh endpoints (peer mode, multicast scouting off)."""

    enabled: bool = True
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    #: zenoh TLS settings (``hil.wire.session.TLS_KEYS``: certificate paths, enable_mtls), empty for none
    tls: Mapping[str, Any] = field(default_factory=dict)
    #: ``host:port`` of the live Foxglove WebSocket view (real time, served by the sidecar), None: off
    foxglove: str | None = None
    #: a plain (tcp/udp) listen on every interface (0.0.0.0, ::) is refused unless this is true
    allow_plain_listen_any: bool = False
    #: a file with the daemon's zenoh usrpwd login (one user:password line, mode 0600), None: no login
    login: str | None = None


@dataclass(frozen=True)
class RigConfig:
    """A whole rig: everything the daemon needs, validated."""

    path: str
    name: str
    rate_hz: float
    devices: Mapping[str, DeviceConfig]
    force_axis: ForceAxisConfig
    motion_axes: tuple[MotionAxisConfig, ...]
    controller: str  # the variant a run uses (a key of ``controllers``)
    controllers: Mapping[str, ControllerChoice]
    task: TaskConfig
    safety: SafetyConfig
    telemetry: TelemetryConfig
    #: the ``[scenario]`` table as written (the simulated world), empty for hardware
    scenario: Mapping[str, Any] = field(default_factory=dict)
    #: the scenario as ``hil.config.binding.check_rig_scenario`` checked it against the rig's devices
    #: (a ``sim_devices.worlds`` scenario with its ``Binding``), without the run's seed and
    #: ``--fault`` injections (``hil.config.binding.scenario_for_run`` adds those); None for hardware
    checked_scenario: Any = None
    record_dir: str = "runs"
    spin_fraction: float = 0.5  # of the period the real-time clock spins before each deadline (a device clock: each expected sample)
    #: what paces the loop in real time: "realtime" (the host's clock) or a device whose hardware
    #: clock does (a DAQ's sample clock: ``Device.sample_clock_waiter``)
    clock: str = "realtime"
    #: ``rig.cpu``: the control loop's core in real time; None: the last core no other run holds
    cpu: int | None = None
    #: the rig file's TOML text and the ``--set`` overrides applied to it (what a rerun needs)
    source: str = ""
    overrides: tuple[str, ...] = ()
    #: ``[bench]``: what ``hil bench`` runs this rig on (``hil.config.bench``), or None
    bench: BenchConfig | None = None

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def simulated(self) -> bool:
        return any(d.simulated for d in self.devices.values())

    @property
    def controller_class(self) -> str:
        """What ``controllers.load`` takes for the run's controller (a name or a ``module:Class`` spec)."""
        return self.controllers[self.controller].cls_name

    @property
    def controller_params(self) -> Mapping[str, Any]:
        """The run's controller's parameters."""
        return self.controllers[self.controller].params

    @property
    def sensor(self) -> DeviceConfig:
        """The force axis's sensor device."""
        return self.devices[self.force_axis.sensor.device]

    @property
    def drive(self) -> DeviceConfig:
        """The force axis's commanded device."""
        return self.devices[self.force_axis.command.device]

    def with_controller(self, name: str) -> "RigConfig":
        """The same rig running another of its controllers."""
        if name not in self.controllers:
            raise KeyError(f"no controller {name!r} in this rig: expected one of {', '.join(self.controllers)}")
        return dataclasses.replace(self, controller=name)
