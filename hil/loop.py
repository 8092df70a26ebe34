"""The control loop: one tick per period, read -> condition -> step -> supervise -> write -> publish.

Modes (the sample field ``mode`` holds the index into ``MODE_NAMES``):

- ``init``: the axis holds still while the F/T sensor's static offset is averaged out (the KWR75
  has no tare command, so zeroing happens in software, in free space, before any motion);
- ``approach``: the controller runs with fd ramping up from 0 over ``task.ramp_s`` until the
  contact force crosses ``task.contact_threshold_N``;
- ``contact``: force tracking;
- ``retract``: a safe stop: fd ramps to zero over ``task.ramp_s`` with the controller still in the
  loop, then the supervisor drives the axis off the surface to ``retract_m`` above the first
  contact point (or back home) at ``retract_speed_m_per_s``;
- ``stopped``: done; the loop returns and the caller disables the drive;
- ``fault``: a device failed (sensor silent, drive fault, over-force). If the axis still obeys it
  retracts without force feedback, then the loop ends with the fault recorded.

The tick never blocks on the network or the disk: samples go into a shared-memory ring and
messages (stats, events) into another; a sidecar drains both.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Callable, Protocol

from controllers.base import Controller, Observation
from drivers.errors import DeviceError
from hil.clock import Clock
from hil.config import RigConfig
from hil.ring import MSG_EVENT, MSG_STATS, MessageRing, SampleRing
from hil.safety import Supervisor

MODE_NAMES = ("init", "approach", "contact", "retract", "stopped", "fault")
INIT, APPROACH, CONTACT, RETRACT, STOPPED, FAULT = range(6)
#: the fields every sample carries, before the controller's own signals
BASE_FIELDS = ("t", "tick", "f", "fd", "x", "x_cmd", "mode", "contact", "f_true", "lateness_us", "valid")
#: bits of the sample field ``valid``: the device delivered a fresh reading for this tick
VALID_FT, VALID_AXIS = 1, 2
#: the retract has arrived when within this distance of its target, m
RETRACT_TOLERANCE_M = 1e-6
#: stats are published once per this much loop time, s
STATS_PERIOD_S = 1.0
#: a fault's reason is cut to this length so its event always fits a message slot
MAX_REASON_CHARS = 500
NAN = math.nan
#: the fault class (``safety.actions`` key) of each device name a fault names
_FAULT_CLASS = {"ft": "ft", "axis": "axis", "controller": "controller", "sidecar": "sidecar", "world": "world"}


class AxisLike(Protocol):
    def read(self) -> object: ...
    def write(self, x_cmd_m: float) -> None: ...


class FtLike(Protocol):
    def poll(self, now_s: float) -> object | None: ...
    def begin_tare(self, n_frames: int) -> None: ...
    @property
    def is_tared(self) -> bool: ...
    @property
    def zero_offset(self) -> tuple[float, ...]: ...
    @property
    def tare_std(self) -> tuple[float, ...]: ...


@dataclass
class LoopResult:
    """How a run ended."""

    ticks: int
    misses: int
    final_mode: str
    fault: str | None
    ring_dropped: int


class ControlLoop:
    """Runs a controller against an F/T sensor and a position axis on a clock."""

    def __init__(
        self,
        cfg: RigConfig,
        controller: Controller,
        clock: Clock,
        ft: FtLike,
        axis: AxisLike,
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
    ) -> None:
        self.cfg = cfg
        self.ctrl = controller
        self.clock = clock
        self.ft = ft
        self.axis = axis
        self.samples = samples
        self.messages = messages
        self.after_tick = after_tick
        self.f_true = f_true
        self.duration_s = duration_s
        self.health = health  # checked once per stats period; a reason string ends the run safely
        self.context = context  # what else was going on, appended to a device fault's reason
        self.on_mode = on_mode  # told of each mode change (rare): the daemon's status for systemd
        self.supervisor = Supervisor(cfg.safety, cfg.period_s)
        self.fields = self.fields_for(controller)
        self.mode = INIT
        self.fault: str | None = None
        self.stop_requested = False
        self._n_signals = len(controller.signal_names)
        self._signal_names = tuple(controller.signal_names)
        self._f = 0.0
        self._contact = False
        self._x_home = NAN
        self._x_contact = NAN
        self._x_cmd = NAN
        self._fd = 0.0
        # the force profile: fd ramps from _fd_from at _fd_t0 to _fd_to over _fd_ramp_s
        self._fd_from, self._fd_to = 0.0, cfg.task.fd_N
        self._fd_t0, self._fd_ramp_s = 0.0, cfg.task.ramp_s
        self._mode_t0 = 0.0
        self._retract_target = NAN
        self._axis_ok = True
        self._ft_ok = True
        self._next_stats_s = STATS_PERIOD_S
        self._stop_t = math.inf
        self._retracted = False
        self._fault_t = math.inf
        self._controller_ok = True
        self._signals_ok = True  # the controller's signals fit this run's columns (False after a switch to another kind)
        self._world_ok = True
        self._first = True
        self._window = (0, 0)  # (misses, deadlines) at the start of this stats period
        self._hold = False  # the axis holds its last command (a refused start, a held fault, a quick stop)
        self._latched = False  # a held fault: the run waits for reset_fault or stop
        self._actions = cfg.safety.actions
        # read every tick: taken out of the config once
        self._ft_sign = cfg.ft.sign
        self._ft_component = cfg.ft.component
        self._stop_timeout_s = cfg.safety.stop_timeout_s
        self.messages_dropped = 0
        self.commands = None if commands is None else LoopCommands(self, commands, replies)

    @staticmethod
    def fields_for(controller: Controller) -> tuple[str, ...]:
        """The sample fields of a run with this controller, in row order."""
        return BASE_FIELDS + tuple(controller.signal_names)

    # -- requests from outside the tick (signal handlers set only this flag) -----------------
    def request_stop(self) -> None:
        """Ask for a safe stop; acted on at the next tick."""
        self.stop_requested = True

    # -- the run -------------------------------------------------------------------------------
    def run(self) -> LoopResult:
        """Tick until stopped. Returns how it ended; device errors end in ``fault``, never raise."""
        self.ft.begin_tare(self.cfg.ft.tare_frames)
        self.clock.start()
        while self.mode not in (STOPPED,) and not (self.mode == FAULT and self._fault_done()):
            self.tick()
        self._publish_stats(self.clock.now_s())
        return LoopResult(self.clock.ticks, self.clock.misses, MODE_NAMES[self.mode], self.fault, self.samples.dropped)

    def tick(self) -> None:
        lateness_s = self.clock.wait()
        t = self.clock.now_s()
        sup = self.supervisor
        valid = 0
        # -- read: any exception of a device ends in a safe stop, never in a dead loop ------------
        x = NAN  # a lost axis reads as NaN, never as its last command
        if self._axis_ok:
            try:
                a = self.axis.read()
                x = a.position_m  # type: ignore[attr-defined]
                valid |= VALID_AXIS
                if a.problem is not None:  # type: ignore[attr-defined]
                    # a drive that left OPERATION ENABLED takes no more commands: sending it more
                    # could re-enable it (transition 16), so it is given up like a lost one
                    self._axis_ok = a.obeys  # type: ignore[attr-defined]
                    self._enter_fault(t, a.problem, "axis", "DriveStateError")  # type: ignore[attr-defined]
            except Exception as err:  # noqa: BLE001
                self._axis_ok = False
                self._enter_fault(t, err, "axis")
        if self._ft_ok:
            try:
                s = self.ft.poll(t)
                if s is not None:
                    self._f = self._ft_sign * s.wrench[self._ft_component]  # type: ignore[attr-defined]
                    valid |= VALID_FT
            except Exception as err:  # noqa: BLE001
                self._ft_ok = False
                self._f = NAN  # a dead sensor reads as NaN, never as its last value
                self._enter_fault(t, err, "ft")
        if self._first:
            self._first = False
            self._start_checks(t, x)
        f = self._f
        if self.duration_s is not None and t >= self.duration_s:
            self.stop_requested = True
        if self.commands is not None and self.commands.pending():
            self.commands.handle(t, f, x)
        if self.stop_requested and self.mode in (INIT, APPROACH, CONTACT):
            self._start_retract(t, "stop requested")
        elif self.stop_requested and self._latched:
            self._release_hold(t, "stop requested")
        if self.mode != INIT and valid & VALID_FT:  # before zeroing, the static offset would read as contact
            self._update_contact(t, f, x)

        # -- step -------------------------------------------------------------------------------
        x_cmd = self._x_cmd
        mode = self.mode
        if mode == INIT:
            if self.ft.is_tared:
                self._finish_tare(t, f, x)
        elif mode in (APPROACH, CONTACT) or (mode == RETRACT and self._fd > 0.0):
            self._fd = self._fd_profile(t)
            try:
                cmd = self.ctrl.step(Observation(t, f, x, self._fd, self._x_home))
                x_cmd = cmd.x_cmd_m if cmd.x_cmd_m is not None else x_cmd
            except Exception as err:  # noqa: BLE001
                self._controller_ok = False
                self._enter_fault(t, err, "controller")
                x_cmd = self._retract_step(t, x)
        elif mode == RETRACT or (mode == FAULT and not self._hold):
            x_cmd = self._retract_step(t, x)

        # -- supervise: what is measured, in every mode --------------------------------------------
        if self._latched:
            # a held fault must not hold into a new danger: any further limit releases it to the retract
            reason = (sup.force_fault(f) if self._ft_ok else None) or (sup.position_fault(x) if valid & VALID_AXIS else None)
            if reason is not None:
                self._release_hold(t, reason)
                x_cmd = self._retract_step(t, x)
        elif self.mode != FAULT:
            reason = sup.force_fault(f) if self._ft_ok else None
            if reason is None and valid & VALID_AXIS:
                reason = sup.position_fault(x)
            if reason is None:
                reason = sup.stall_fault(self.clock.last_gap_s, self.clock.last_lost)
            if reason is not None:
                self._enter_fault(t, reason)
                x_cmd = self._retract_step(t, x)
        # a start refused before any motion holds where it is: not even the workspace clamp moves it
        x_cmd = self._x_cmd if self._hold else sup.limit(x_cmd, self._x_cmd)
        # -- write --------------------------------------------------------------------------------
        if self._axis_ok:
            try:
                self.axis.write(x_cmd)
                self._x_cmd = x_cmd
            except Exception as err:  # noqa: BLE001
                self._axis_ok = False
                self._enter_fault(t, err, "axis")
        if t >= self._stop_t + self._stop_timeout_s and self.mode == RETRACT:
            self.fault = f"safe stop not finished within safety.stop_timeout_s = {self._stop_timeout_s:g} s"
            self._event(t, "fault", reason=self.fault, device="safety", error="timeout")
            self._set_mode(t, STOPPED, "stop timeout")

        # -- publish ------------------------------------------------------------------------------
        row = [t, float(self.clock.ticks), f, self._fd, x, self._x_cmd, float(self.mode), float(self._contact),
               self._f_true_or_nan(t), lateness_s * 1e6, float(valid)]
        if self._n_signals:
            row.extend(self._signals_or_nan(t))
        self.samples.push(row)
        if t >= self._next_stats_s:
            self._next_stats_s += STATS_PERIOD_S
            self._publish_stats(t)
            if self.health is not None and (reason := self.health()) is not None:
                self._enter_fault(t, reason, "sidecar")
            c = self.clock
            missed, slots = c.misses - self._window[0], (c.ticks + c.misses) - self._window[1]
            self._window = (c.misses, c.ticks + c.misses)
            if self.mode != FAULT and (reason := sup.miss_rate_fault(missed, slots)) is not None:
                self._enter_fault(t, reason)
        self.clock.tick_done()
        if self.after_tick is not None:
            try:
                self.after_tick(t + self.clock.period_s)
            except Exception as err:  # noqa: BLE001 - the simulated world broke: stop as for a device
                self._enter_fault(t, err, "world")
                self._world_ok = False

    def _start_checks(self, t: float, x: float) -> None:
        """First tick: hold where the axis is, and refuse an axis outside its workspace."""
        if x == x:
            self._x_cmd = self._x_home = x
            reason = self.supervisor.start_position_fault(x)
            if reason is not None:
                self._enter_fault(t, reason, "safety", "limit", retract=False)

    def _finish_tare(self, t: float, f: float, x: float) -> None:
        """The sensor is zeroed: refuse a tare that would hide a contact or a moving signal."""
        cfg = self.cfg.ft
        offset = self._ft_sign * self.ft.zero_offset[self._ft_component]
        std = self.ft.tare_std[self._ft_component]
        if abs(offset) > cfg.tare_max_N:
            self._enter_fault(t, f"tare refused: the sensor read {offset:.3f} N along the force axis while being zeroed, "
                                 f"more than devices.ft.tare_max_N = {cfg.tare_max_N:g} N (the tool touches something or "
                                 f"carries a load: zeroing would hide that force)", "ft", "limit", retract=False)
            return
        if std > cfg.tare_max_std_N:
            self._enter_fault(t, f"tare refused: the force along the axis varied by {std:.3f} N (standard deviation) while "
                                 f"being zeroed, more than devices.ft.tare_max_std_N = {cfg.tare_max_std_N:g} N (the signal "
                                 f"was not settled)", "ft", "limit", retract=False)
            return
        self._set_mode(t, APPROACH, "sensor zeroed")
        self._fd_from, self._fd_t0 = 0.0, t
        try:
            self.ctrl.reset(Observation(t, f, x, 0.0, x))
        except Exception as err:  # noqa: BLE001 - a controller bug is a fault like any other
            self._controller_ok = False
            self._enter_fault(t, err, "controller")

    def _f_true_or_nan(self, t: float) -> float:
        if self.f_true is None or not self._world_ok:
            return NAN
        try:
            return self.f_true()
        except Exception as err:  # noqa: BLE001
            self._world_ok = False
            self._enter_fault(t, err, "world")
            return NAN

    def _signals_or_nan(self, t: float) -> tuple[float, ...] | list[float]:
        if self._controller_ok and self._signals_ok:
            try:
                return self.ctrl.signals()
            except Exception as err:  # noqa: BLE001
                self._controller_ok = False
                self._enter_fault(t, err, "controller")
        return [NAN] * self._n_signals

    # -- pieces of the tick --------------------------------------------------------------------
    def _fd_profile(self, t: float) -> float:
        ramp = self._fd_ramp_s
        a = 1.0 if ramp <= 0.0 else min(1.0, (t - self._fd_t0) / ramp)
        return self._fd_from + (self._fd_to - self._fd_from) * a

    def set_force_profile(self, t: float, fd_N: float, ramp_s: float) -> None:
        """From now on, ramp fd from its present value to ``fd_N`` over ``ramp_s``."""
        self._fd_from, self._fd_to, self._fd_t0, self._fd_ramp_s = self._fd, fd_N, t, ramp_s

    def _update_contact(self, t: float, f: float, x: float) -> None:
        thr = self.cfg.task.contact_threshold_N
        if not self._contact and f > thr:
            self._contact = True
            if self._x_contact != self._x_contact:
                self._x_contact = x
            self._event(t, "contact_made", f=f, x=x)
            if self.mode == APPROACH:
                self._set_mode(t, CONTACT, "contact made")
        elif self._contact and f < 0.5 * thr:
            self._contact = False
            self._event(t, "contact_lost", f=f, x=x)
            # in contact mode the task expects contact: losing it is a fault, not a planned pen-up
            # or pull-off (those happen in the safe stop's ramp-down, or in a task that plans them)
            if self.mode == CONTACT and self.cfg.safety.contact_loss_is_fault:
                self._enter_fault(t, f"contact lost while tracking fd = {self._fd:.3f} N (f = {f:.3f} N, below half of "
                                     f"task.contact_threshold_N = {thr:g} N)", "safety", "contact_lost")

    def _start_retract(self, t: float, why: str) -> None:
        if self.mode == INIT:
            self._set_mode(t, STOPPED, why)
            return
        self.set_force_profile(t, 0.0, self.cfg.task.ramp_s)
        self._stop_t = t
        self._set_mode(t, RETRACT, why)

    def _retract_target_m(self) -> float:
        if self._retract_target != self._retract_target:
            tgt = self._x_home
            if self._x_contact == self._x_contact:
                tgt = min(tgt, self._x_contact - self.cfg.safety.retract_m)
            self._retract_target = max(tgt, self.cfg.safety.x_min_m)
        return self._retract_target

    def _retract_step(self, t: float, x: float) -> float:
        target = self._retract_target_m()
        step = self.cfg.safety.retract_speed_m_per_s * self.cfg.period_s
        cur = self._x_cmd
        if cur != cur or target != target:  # the axis never reported a position: nothing to retract
            self._retracted = True
            return cur
        nxt = max(target, cur - step) if cur > target else min(target, cur + step)
        if abs(nxt - target) <= RETRACT_TOLERANCE_M and abs(x - target) <= 10 * step + RETRACT_TOLERANCE_M:
            if self.mode == RETRACT:
                self._set_mode(t, STOPPED, "retracted")
            else:
                self._retracted = True
        return nxt

    def _fault_done(self) -> bool:
        # a retract that cannot finish (the axis no longer follows) ends after the stop timeout;
        # a held fault ends only when reset_fault resumes or a stop releases it
        if not self._axis_ok:
            return True
        if self._latched:
            return False
        return self._retracted or self.clock.now_s() >= self._fault_t + self._stop_timeout_s

    def _release_hold(self, t: float, why: str) -> None:
        """A held fault ends in the retract after all (a stop, or a new limit while holding)."""
        self._latched = self._hold = False
        self._fault_t = t  # the retract gets its own stop timeout
        self._event(t, "hold_released", why=why)

    def resume(self, t: float, f: float) -> tuple[bool, str]:
        """``reset_fault`` of a held fault: control resumes from the present command (bumpless)."""
        if not self._latched:
            return False, "no held fault to reset (only faults whose safety.actions entry is \"hold\" latch)"
        if not (self._ft_ok and self._axis_ok):
            return False, f"cannot resume: the {'sensor' if not self._ft_ok else 'axis'} is lost; stop the run"
        reason = self.supervisor.force_fault(f)
        if reason is not None:
            return False, f"cannot resume: {reason}"
        try:
            self.ctrl.reset(Observation(t, f, self._x_cmd, self._fd, self._x_home))
        except Exception as err:  # noqa: BLE001 - a controller that cannot restart keeps the hold
            return False, f"cannot resume: the controller could not restart: {type(err).__name__}: {err}"
        was = self.fault
        self._latched = self._hold = self._retracted = False
        self.fault = None
        self._controller_ok = True
        self._fault_t = math.inf
        self.set_force_profile(t, self._fd_to, self.cfg.task.ramp_s)
        self._set_mode(t, CONTACT if self._contact else APPROACH, "fault reset")
        return True, f"resumed after: {was}"

    def _enter_fault(self, t: float, err: Exception | str, device: str = "", error: str | None = None,
                     *, retract: bool = True) -> None:
        """Record the first fault; the axis retracts without force feedback if it still obeys.

        ``retract=False``: the axis holds where it is and the run ends (a start refused before
        any motion must not move the axis either).
        """
        if self.mode == FAULT:
            return
        text = str(err)
        if isinstance(err, Exception) and not isinstance(err, DeviceError):
            text = f"{device}: {type(err).__name__}: {err}"  # a driver or controller bug: say where
        elif not isinstance(err, Exception) and device and not text.startswith(f"{device}:"):
            text = f"{device}: {text}"
        if self.context is not None and device in ("ft", "axis", "world"):
            try:
                text += self.context()
            except Exception:  # noqa: BLE001 - context is diagnosis only
                pass
        text = text[:MAX_REASON_CHARS]
        self.fault = text
        self._fault_t = t
        action = self._actions.get(_FAULT_CLASS.get(device, "limit"), "retract") if retract else "hold-start"
        if not retract:
            self._retracted = self._hold = True
        elif action == "hold" and self._axis_ok:
            self._latched = self._hold = True
        elif action == "quick_stop" and self._axis_ok:
            try:
                self.axis.quick_stop()  # type: ignore[attr-defined]
                self._retracted = self._hold = True  # the drive stops itself; the run ends
            except Exception:  # noqa: BLE001 - no quick stop to be had: the retract it is
                action = "retract"
        self._event(t, "fault", reason=text, device=device or "safety", action=action,
                    error=error or (type(err).__name__ if isinstance(err, Exception) else "limit"))
        self._set_mode(t, FAULT, text)

    def _set_mode(self, t: float, mode: int, why: str) -> None:
        old = self.mode
        self.mode = mode
        self._mode_t0 = t
        self._event(t, "mode", mode=MODE_NAMES[mode], previous=MODE_NAMES[old], why=why)
        if self.on_mode is not None:
            try:
                self.on_mode(MODE_NAMES[mode], why)
            except Exception:  # noqa: BLE001 - reporting a mode must never break the tick
                pass

    def _event(self, t: float, kind: str, **data: object) -> None:
        # rare (a handful per run): JSON here costs ~15 µs, acceptable off the steady path
        msg = {"t": t, "kind": kind, **data}
        try:
            if not self.messages.push(MSG_EVENT, json.dumps(msg, default=str).encode()):
                self.messages_dropped += 1
        except ValueError:  # larger than a message slot: counted, never raised into the tick
            self.messages_dropped += 1

    def _publish_stats(self, t: float) -> None:
        c = self.clock
        msg = {
            "t": t,
            "ticks": c.ticks,
            "misses": c.misses,
            "period_s": c.period_s,
            "lateness_us": c.lateness.summary(),
            "exec_us": c.execution.summary(),
            "ring_dropped": self.samples.dropped,
            "clamped_ticks": self.supervisor.clamped_ticks,
            "mode": MODE_NAMES[self.mode],
        }
        self.messages.push(MSG_STATS, json.dumps(msg).encode())


from hil.loop_commands import LoopCommands  # noqa: E402 - it imports this module's names
