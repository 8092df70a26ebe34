"""The control loop: one tick per period, read -> condition -> step -> supervise -> write -> publish.

The modes and their transitions are ``hil.runtime.modes``; the rig's axes are ``hil.runtime.axes``; the sensor's
tare, sign and gravity ``hil.runtime.condition``. Each phase of the tick is a method below
(``_read``, ``_condition``, ``_step``, ``_supervise``, ``_write``, ``_publish``); the loop's parts
are its own modules: the force reference and its profile (``hil.runtime.force_reference``), the
position command and the runtime's moves of it, retract and lift (``hil.runtime.position``), the
fault policy (``hil.runtime.fault_policy``) and the sample row and messages
(``hil.runtime.sample_row``, in the order of ``hil.wire.schema``).

The force axis takes position commands (a CSP drive) or force commands (a torque drive, through
its transmission); where the runtime itself moves the axis (the hold in init, the retract of a
safe stop or a fault), a torque axis is moved by the runtime's position hold (``hil.runtime.axes``).
Motion axes follow the task's path and hold still once the run stops or faults.

A mode changes for a reason (contact, a stop, a fault, a reset, the tare's end, a lift) in ``hil.runtime.loop_faults``, a
base class of the loop. A controller is given the force it declares (``Controller.force_input``), in one place
(``hil.runtime.controller_slot``); the devices are read and written, and given up when they fail,
by ``hil.runtime.devices``; a simulated world's hooks are ``hil.runtime.world_link``.

The tick never blocks on the network or the disk: samples go into a shared-memory ring and
messages (stats, events) into another; a sidecar drains both.

Decisions taken here:

* One tick, made lean (issue 18: seed 003's 10 kHz tick was ~90 % interpreter overhead): what every
  tick would look up (the clock's and the parts' bound methods, the axis's device names, whether the
  axis takes forces) is resolved once, in ``_bind`` at construction, and a phase that cannot apply to
  this rig is skipped by a flag resolved there (the motion axes' read and write on a rig without
  any, the true force on hardware, the lockstep step in real time). What may change during a run
  (the mode, a held fault, a device given up, the controller switched to) is still read every
  tick, and the supervisor judges the measured state on every tick, in every mode.
* A quiet tick makes no call it does not need (issue 18, second round): the contact state is
  updated here and ``_contact_changed`` called only on a change; the stats window's due time is
  compared before ``due`` is called; the controller's signals are the slot's bound callable (NaNs
  once it failed); the recorded mode is a float kept by ``_set_mode``; the mode sets the tick tests
  are module tuples, not tuples built per tick. The values recorded are the same floats.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Callable

from controllers.base import Controller
from drivers.base import Device
from hil.config.model import RigConfig
from hil.runtime.axes import ForceAxis, MotionAxis
from hil.runtime.clock import Clock
from hil.runtime.condition import Conditioner
from hil.runtime.contact import ContactState
from hil.runtime.controller_slot import ControllerSlot
from hil.runtime.devices import RigDevices
from hil.runtime.escalation import ForceEscalation
from hil.runtime.fault_policy import FaultPolicy
from hil.runtime.force_reference import ForceReference
from hil.runtime.loop_commands import LoopCommands
from hil.runtime.loop_faults import FaultHandling
from hil.runtime.modes import MODE_NAMES, Mode
from hil.runtime.position import PositionCommand
from hil.runtime.safety import Supervisor
from hil.runtime.tare_guard import TareGuard
from hil.runtime.world_link import WorldLink
from hil.runtime.sample_row import Messages, SampleRow, StatsWindow
from hil.wire.ring import MessageRing, SampleRing
from hil.wire.schema import VALID_AXIS, VALID_FT, VALID_MOTION, sample_fields

INIT, APPROACH, CONTACT, RETRACT, STOPPED, FAULT, LIFT = (Mode.INIT, Mode.APPROACH, Mode.CONTACT, Mode.RETRACT,
                                                          Mode.STOPPED, Mode.FAULT, Mode.LIFT)
#: the modes the task runs in, the modes a stop is taken in, the modes the controller steps in: tuples
#: made once (a tuple of names in the tick is built anew each time it is evaluated)
RUNNING, STOPPABLE, CONTROLLED = (APPROACH, CONTACT, LIFT), (INIT, APPROACH, CONTACT, LIFT), (APPROACH, CONTACT)
#: stats are published once per this much loop time, s
STATS_PERIOD_S = 1.0
NAN = math.nan


@dataclass
class LoopResult:
    """How a run ended."""

    ticks: int
    misses: int
    final_mode: str
    fault: str | None
    ring_dropped: int


class ControlLoop(FaultHandling):
    """Runs a controller against the rig's devices on a clock."""

    def __init__(
        self,
        cfg: RigConfig,
        controller: Controller,
        clock: Clock,
        devices: Mapping[str, Device],
        samples: SampleRing,
        messages: MessageRing,
        *,
        after_tick: Callable[[float], None] | None = None,
        f_true: Callable[[], float] | None = None,
        duration_s: float | None = None,
        health: Callable[[], str | None] | None = None,
        context: Callable[[], str] | None = None,
        commands: MessageRing | None = None,
        replies: MessageRing | None = None,
        on_mode: Callable[[str, str], None] | None = None,
        scripted: Sequence[tuple[float, str, list[str]]] = (),
    ) -> None:
        self.cfg = cfg
        self.clock = clock
        self.devices = RigDevices(devices, lambda t, err, name, error: self._enter_fault(t, err, name, error))
        self.samples = samples
        self.messages = Messages(messages)
        self.world = WorldLink(f_true, after_tick, lambda t, err: self._enter_fault(t, err, "world"))
        self.duration_s = duration_s
        self.health = health  # checked once per stats period; a reason string ends the run safely
        self.context = context  # what else was going on, appended to a device fault's reason
        self.on_mode = on_mode  # told of each mode change (rare): the daemon's status for systemd
        self.supervisor = Supervisor(cfg.safety, cfg.period_s)
        self.axis = ForceAxis(cfg.force_axis, cfg.period_s)
        self.axis.max_force_N = cfg.safety.max_force_cmd_N or cfg.safety.max_force_N
        self.motion = tuple(MotionAxis(m) for m in cfg.motion_axes)
        self.cond = Conditioner(cfg.force_axis)
        self.slot = ControllerSlot(controller, self.cond)
        self.force = ForceReference(cfg.task)
        # a drive that refuses larger steps (EtherCAT's max_step_m) bounds the retract's jump back to the axis
        self.position = PositionCommand(cfg.safety, cfg.period_s,
                                        getattr(cfg.devices[cfg.force_axis.command.device].settings, "max_step_m", None))
        self.escalation = ForceEscalation(cfg.safety.max_force_N)
        self.tares = TareGuard(cfg.force_axis, cfg.safety.position_tolerance_m)
        self.faults = FaultPolicy(cfg.safety.actions, cfg.safety.stop_timeout_s)
        self.row = SampleRow(samples, cfg.force_axis.command_kind, self.motion, controller.signal_names)
        self.fields = self.row.fields
        self.mode = INIT
        self._mode_f = float(INIT)  # the mode as recorded, kept by ``_set_mode`` (no conversion per tick)
        self.stop_requested = False
        self._n_signals = len(controller.signal_names)
        self._ok = self.devices.ok  # name -> the device still takes part (``hil.runtime.devices``)
        self._f = 0.0
        self.contact = ContactState(cfg.task)
        self._f_cmd = 0.0  # the actuator force last sent (torque axes), N
        ends = [e for e in [cfg.task.end_s, *(m.path.end_s for m in cfg.motion_axes)] if e is not None]
        self._task_end_s = max(ends) if ends else None
        self._lifts = list(cfg.task.lifts)  # (task time up, task time down) still to come, s
        self.stats = StatsWindow(STATS_PERIOD_S)
        self._first = True
        self._stop_ramp_s = cfg.task.ramp_s
        # scripted: commands to apply at given loop times (a rerun repeats the commands its recording received)
        self.commands = None if commands is None and not scripted else LoopCommands(self, commands, replies, scripted)
        self._bind()

    def _bind(self) -> None:
        """Resolve once what every tick uses and cannot change during a run (see "Decisions taken here")."""
        clock, ax, world = self.clock, self.axis, self.world
        self._wait, self._now, self._tick_done = clock.wait, clock.now_s, clock.tick_done
        self._read_devices, self._write_device, self._readings = self.devices.read, self.devices.write, self.devices.readings
        self._sensor, self._position_device, self._command_device = ax.sensor, ax.position_device, ax.device
        self._torque = ax.kind == "force"
        self._measure, self._axis_values, self._cond_force = ax.measure, ax.values, self.cond.force
        self._push_row, self._stats, self._stats_due = self.row.push, self.stats, self.stats.due
        self._contact_update = self.contact.update
        self._f_true = world.f_true_N if world.simulated else None  # None: recorded as NaN, as the link would
        self._after_tick = world.after_tick if world.steps else None
        self._measured_fault = self.supervisor.measured_fault

    @staticmethod
    def fields_for(cfg: RigConfig, controller: Controller) -> tuple[str, ...]:
        """The sample fields of a run of this rig with this controller, in row order (``hil.wire.schema``)."""
        return sample_fields(cfg.force_axis.command_kind, [m.name for m in cfg.motion_axes], controller.signal_names)

    # -- what the commands (``hil.runtime.loop_commands``) see and do ---------------------------
    def request_stop(self) -> None:
        """Ask for a safe stop; acted on at the next tick (signal handlers set only this flag)."""
        self.stop_requested = True

    @property
    def axis_ok(self) -> bool:
        """The force axis's drive still takes commands."""
        return self._ok[self.axis.device]

    @property
    def fault(self) -> str | None:
        """The first fault's reason, or None."""
        return self.faults.fault

    @property
    def latched(self) -> bool:
        """A held fault: the run waits for ``reset_fault`` or ``stop``."""
        return self.faults.latched

    @property
    def in_contact(self) -> bool:
        """The runtime's contact state."""
        return self.contact.in_contact

    @property
    def fd_target_N(self) -> float:
        """Where fd is heading: the manual ramp's end, or the profile's value now."""
        return self.force.target_N(self.clock.now_s())

    def event(self, t: float, kind: str, **data: object) -> None:
        """Publish one event (rare: a handful per run)."""
        self.messages.event(t, kind, **data)

    def set_force_profile(self, t: float, fd_N: float, ramp_s: float) -> None:
        """From now on, ramp fd from its present value to ``fd_N`` over ``ramp_s`` (the task's
        profile no longer applies: a manual force holds until the next one)."""
        self.force.set_profile(t, fd_N, ramp_s)

    def tare_refusal(self, x: float) -> str | None:
        """Why a tare asked for now is not in free space (``hil.runtime.tare_guard``), or None."""
        return self.tares.start_refusal(self.position.contact_m == self.position.contact_m, x, self.position.home_m)

    def begin_tare(self, t: float) -> None:
        """Zero the sensor again; in approach the loop goes back to init and holds still meanwhile."""
        self.cond.begin_tare()
        if self.mode == APPROACH:
            self.force.zero()
            self._set_mode(t, INIT, "tare requested")

    def switch_controller(self, t: float, f: float, x: float, new: Controller) -> bool:
        """Run ``new`` from now on, reset bumpless from the measured state: the force ``f`` (the one
        it takes) and the position ``x`` (the command in force where the axis reports none).

        Returns:
            Whether its signals are recorded (its signal names are the run's; the sample width
            is fixed for the run, so otherwise the signal columns read NaN from now on).

        Raises:
            Exception: whatever ``new.reset`` raised; the loop keeps its controller then.
        """
        # bumpless from where the axis is (issue 17, High 5): a command leading the axis in contact would press on
        return self.slot.switch(new, t, f, x if x == x else self.position.x_cmd_m, self.force.fd_N, self.position.home_m)

    # -- the run -------------------------------------------------------------------------------
    def run(self) -> LoopResult:
        """Tick until stopped. Returns how it ended; device errors end in ``fault``, never raise."""
        if self.cfg.force_axis.tare:
            self.cond.begin_tare()
        self.clock.start()
        while self.mode != STOPPED and not (self.mode == FAULT and self.faults.done(self.clock.now_s(), self.axis_ok)):
            self.tick()
        self._publish_stats(self.clock.now_s())
        return LoopResult(self.clock.ticks, self.clock.misses, MODE_NAMES[self.mode], self.fault, self.samples.dropped)

    def tick(self) -> None:
        """One period: wait, read, condition, the requests, step, supervise, write, publish."""
        try:
            lateness_s = self._wait()
        except Exception as err:  # noqa: BLE001 - a device clock's timeout is a fault, never out of the loop
            lateness_s = 0.0
            self._enter_fault(self._now(), err, self.cfg.clock if self.cfg.clock in self._ok else "clock")
        t = self._now()
        valid, x = self._read(t)
        valid, f = self._condition(valid)
        if self._first:
            self._first = False
            self._start_checks(t, x)
        self._requests(t, f, x, valid)
        u = self._supervise(t, f, x, valid, self._step(t, f, x))
        self._write(t, u)
        self._publish(t, f, x, valid, lateness_s)

    # -- read ---------------------------------------------------------------------------------
    def _read(self, t: float) -> tuple[int, float]:
        """Every device's reading (``hil.runtime.devices``: a device that fails ends in a fault).

        Returns:
            The ``valid`` bits of the axis and the motion axes, and the force axis's position, m.
        """
        self._read_devices(t)
        pos = self._readings.get(self._position_device)
        if pos is None:
            x, valid = NAN, 0  # a lost axis reads as NaN, never as its last command
            self._measure(NAN, NAN)
        else:
            values = pos.values
            x = values["position"]
            # the device's freshness only: a repeated last value is not valid (issue 17, Medium 8)
            valid = VALID_AXIS if pos.fresh else 0
            self._measure(x, values.get("velocity", NAN))
        if self.motion and self.devices.read_motion(self.motion):
            valid |= VALID_MOTION
        return valid, x

    # -- condition ----------------------------------------------------------------------------
    def _condition(self, valid: int) -> tuple[int, float]:
        """The sensor's reading -> the force along the axis, N (``hil.runtime.condition``).

        Returns:
            ``valid`` with the sensor's bit, and the force.
        """
        sr = self._readings.get(self._sensor)
        if sr is not None and sr.fresh:  # a tick without a new sample keeps the last force
            self._f = self._cond_force(sr.values, True)
            valid |= VALID_FT
        elif not self._ok[self._sensor]:
            self._f = NAN  # a dead sensor reads as NaN, never as its last value
        return valid, self._f

    def _requests(self, t: float, f: float, x: float, valid: int) -> None:
        """The run's duration, the task's end, commands, stop requests, contact."""
        if self.duration_s is not None and t >= self.duration_s:
            self.stop_requested = True
        if self.commands is not None:
            self.commands.due(t, f, x)
        if self._task_end_s is not None and self.mode in RUNNING and t - self.force.task_t0_s >= self._task_end_s:
            self._start_retract(t, "task done")
        if self._lifts and self.mode in RUNNING and not self.stop_requested:
            self._lift_requests(t, f, x)
        if self.stop_requested and self.mode in STOPPABLE:
            self._start_retract(t, "stop requested")
        elif self.stop_requested and self.faults.latched:
            self._release_hold(t, "stop requested")
        # before zeroing (init, a tare running) the static offset would read as contact (issue 20)
        if self.mode != INIT and valid & VALID_FT and self.cond.is_tared:
            change = self._contact_update(t, f)
            if change is not None:
                self._contact_changed(t, change, f, x)

    # -- step ---------------------------------------------------------------------------------
    def _step(self, t: float, f: float, x: float) -> float:
        """The command of this tick: a position (m) or, on a torque axis in a controller mode, a
        force (N). Where the runtime moves the axis it is the position target (``position.x_cmd_m``)."""
        mode = self.mode
        u = self.position.x_cmd_m
        if mode == INIT:
            if self.cond.is_tared:
                self._finish_tare(t, f, x)
        elif mode in CONTROLLED or (mode == RETRACT and self.force.fd_N > 0.0):
            fd = self.force.update(t)
            try:
                cmd = self.slot.step(t, f, x, fd, self.position.home_m)
                if self._torque:
                    self.position.follow(x)  # a bumpless start point for a hold or a retract
                    self.axis.release_hold()
                    return cmd.force_cmd_N if cmd.force_cmd_N is not None else NAN
                return cmd.x_cmd_m if cmd.x_cmd_m is not None else u
            except Exception as err:  # noqa: BLE001
                self._controller_fault(t, err)
                return self._runtime_move(t, x)
        elif mode == RETRACT or (mode == FAULT and not self.faults.hold):
            return self._runtime_move(t, x)
        elif mode == LIFT:
            self.position.lift_step()
        return self._runtime_hold(x)

    def _runtime_move(self, t: float, x: float) -> float:
        """The retract's next position target, as a command for this axis."""
        done = self.position.retract(x)
        if done == "arrived" and self.mode == RETRACT:
            self._set_mode(t, STOPPED, "retracted")
        elif done is not None:
            self.faults.retracted = True
        return self._runtime_hold(x)

    def _runtime_hold(self, x: float) -> float:
        """Hold the position command: the position itself, or the force of the runtime's position hold."""
        if self._torque:
            return self.axis.hold_force(self.position.x_cmd_m, x)
        return self.position.x_cmd_m

    # -- supervise: what is measured, in every mode --------------------------------------------
    def _supervise(self, t: float, f: float, x: float, valid: int, u: float) -> float:
        sup = self.supervisor
        sensor_ok = self._ok[self._sensor]
        x_valid = (valid & VALID_AXIS) != 0
        if self.faults.latched:
            # a held fault must not hold into a new danger: any further limit releases it to the retract
            reason = sup.held_fault(f, sensor_ok, x, x_valid)
            if reason is not None:
                self._release_hold(t, reason)
                u = self._runtime_move(t, x)
        elif self.mode == FAULT:
            # the force is supervised in the fault's retract too: still rising, it escalates (hil.runtime.escalation)
            if not self.faults.hold and sensor_ok and (reason := self.escalation.check(f)) is not None:
                self.event(t, "escalated", reason=reason, action=self.faults.escalate(self.devices.quick_stop))
        else:
            clock = self.clock
            reason = self._measured_fault(f, sensor_ok, x, x_valid, self.axis.v if self._torque else None,
                                          clock.last_gap_s, clock.last_lost)
            if reason is not None:
                self._enter_fault(t, reason)
                u = self._runtime_move(t, x)
        if self._torque:
            return sup.limit_force(u, self._f_cmd)
        # a start refused before any motion holds where it is: not even the workspace clamp moves it
        x_cmd = self.position.x_cmd_m
        return x_cmd if self.faults.hold else sup.limit(u, x_cmd)

    # -- write --------------------------------------------------------------------------------
    def _write(self, t: float, u: float) -> None:
        if self._write_device(t, self._command_device, self._axis_values(u)):
            if self._torque:
                self._f_cmd = u
            else:
                self.position.sent(u)
        if self.motion:
            moving = self.mode in STOPPABLE and not self.faults.hold
            self.devices.write_motion(t, self.motion, self.force.task_time_s(t) if moving else None,
                                      self.supervisor.max_step_m)
        if self.mode == RETRACT and (reason := self.faults.stop_overdue(t)) is not None:
            self.event(t, "fault", reason=reason, device="safety", error="timeout")
            self._set_mode(t, STOPPED, "stop timeout")

    # -- publish ------------------------------------------------------------------------------
    def _publish(self, t: float, f: float, x: float, valid: int, lateness_s: float) -> None:
        f_true = NAN if self._f_true is None else self._f_true(t)
        base = [t, float(self.clock.ticks), f, self.force.fd_N, x, self.position.x_cmd_m, self._mode_f,
                1.0 if self.contact.in_contact else 0.0, f_true, lateness_s * 1e6, float(valid)]
        signals: Sequence[float] = ()
        if self._n_signals:
            try:
                signals = self.slot.signals()
            except Exception as err:  # noqa: BLE001
                self._controller_fault(t, err)  # the slot's signals read NaN from now on
                signals = self.slot.signals()
        self._push_row(base, self._f_cmd, signals)
        if t >= self._stats.next_s and self._stats_due(t):
            self._publish_stats(t)
            if self.health is not None and (reason := self.health()) is not None:
                self._enter_fault(t, reason, "sidecar")
            missed, slots = self.stats.missed(self.clock)
            if self.mode != FAULT and (reason := self.supervisor.miss_rate_fault(missed, slots)) is not None:
                self._enter_fault(t, reason)
        self._tick_done()
        if self._after_tick is not None:
            self._after_tick(t, t + self.clock.period_s)

    def _start_checks(self, t: float, x: float) -> None:
        """First tick: hold where the axis is, and refuse an axis outside its workspace."""
        if x == x:
            self.position.start_at(x)
            reason = self.supervisor.start_position_fault(x)
            if reason is not None:
                self._enter_fault(t, reason, "safety", "limit", retract=False)

    def _publish_stats(self, t: float) -> None:
        self.messages.stats(t, self.clock, self.samples.dropped, self.supervisor.clamped_ticks, MODE_NAMES[self.mode])
