"""The loop's contact changes, its safe stop and its faults: a part of ``hil.runtime.loop.ControlLoop``.

``FaultHandling`` is a base class of ``ControlLoop`` holding the methods that change the run's
mode for a reason (contact made or lost, a stop, a fault, a reset of a held fault, the tare's end,
a lift of ``task.lifts``); the tick's
phases stay in ``hil.runtime.loop``. It keeps no state of its own: what it uses is the loop's,
declared below for the type checker.

Decisions taken here:

* ``reset_fault`` (``resume``) is refused while the fault's cause persists (issue 17, Medium 14:
  with the following-error bit still set, each reset gave one tick of control and latched
  again): a device whose reading this tick still reports a problem, the force or the measured
  position still beyond its limit. The refusal names the cause.
"""
from __future__ import annotations

from collections.abc import Callable

from hil.config.model import RigConfig
from hil.runtime.axes import ForceAxis
from hil.runtime.condition import Conditioner
from hil.runtime.contact import ContactState
from hil.runtime.controller_slot import ControllerSlot
from hil.runtime.devices import RigDevices
from hil.runtime.escalation import ForceEscalation
from hil.runtime.fault_policy import OWN_CLASSES, FaultPolicy, describe
from hil.runtime.force_reference import ForceReference
from hil.runtime.modes import MODE_NAMES, Mode, check_transition
from hil.runtime.position import PositionCommand
from hil.runtime.safety import Supervisor
from hil.runtime.sample_row import Messages
from hil.runtime.tare_guard import TareGuard

INIT, APPROACH, CONTACT, RETRACT, STOPPED, FAULT, LIFT = (Mode.INIT, Mode.APPROACH, Mode.CONTACT, Mode.RETRACT,
                                                         Mode.STOPPED, Mode.FAULT, Mode.LIFT)


class FaultHandling:
    """Contact, the safe stop and faults of the control loop (the loop's own attributes)."""

    cfg: RigConfig
    mode: Mode
    axis: ForceAxis
    cond: Conditioner
    contact: ContactState
    slot: ControllerSlot
    devices: RigDevices
    faults: FaultPolicy
    force: ForceReference
    position: PositionCommand
    supervisor: Supervisor
    escalation: ForceEscalation
    messages: Messages
    tares: TareGuard
    _lifts: list[tuple[float, float]]
    context: Callable[[], str] | None
    on_mode: Callable[[str, str], None] | None
    _f: float
    _mode_f: float
    _stop_ramp_s: float

    # what the loop gives (``hil.runtime.loop.ControlLoop``)
    @property
    def axis_ok(self) -> bool:
        raise NotImplementedError

    @property
    def fd_target_N(self) -> float:
        raise NotImplementedError

    def event(self, t: float, kind: str, **data: object) -> None:
        raise NotImplementedError

    def set_force_profile(self, t: float, fd_N: float, ramp_s: float) -> None:
        raise NotImplementedError

    def _controller_fault(self, t: float, err: Exception) -> None:
        self.slot.ok = False
        self._enter_fault(t, err, "controller")

    # -- contact, the safe stop and faults -----------------------------------------------------
    def _contact_changed(self, t: float, change: str, f: float, x: float) -> None:
        """Act on a change of ``ContactState.update`` (``"made"`` or ``"lost"``); the loop judges the
        contact only on a tared force (untared, a fault ended init or a tare runs: the static offset is
        no contact) and calls this only when the state changed (issue 18: no call on a quiet tick)."""
        if change == "made":
            self.position.contact_made(x)
            self.event(t, "contact_made", f=f, x=x)
            if self.mode == APPROACH:
                self._set_mode(t, CONTACT, "contact made")
        elif change == "lost":
            self.event(t, "contact_lost", f=f, x=x)
            # in contact mode the task expects contact: losing it is a fault, not a planned pen-up
            # or pull-off (those happen in the safe stop's ramp-down, or in a task that plans them)
            if self.mode == CONTACT and self.cfg.safety.contact_loss_is_fault:
                thr = self.contact.threshold_N
                self._enter_fault(t, f"contact lost while tracking fd = {self.force.fd_N:.4g} N (f = {f:.4g} N, below half of "
                                     f"task.contact_threshold_N = {thr:g} N)", "safety", "contact_lost")

    def _start_retract(self, t: float, why: str) -> None:
        if self.mode == INIT:
            self._set_mode(t, STOPPED, why)
            return
        self.set_force_profile(t, 0.0, self._stop_ramp_s)
        self.faults.stop_t = t
        self._set_mode(t, RETRACT, why)

    def _release_hold(self, t: float, why: str) -> None:
        """A held fault ends in the retract after all (a stop, or a new limit while holding)."""
        self.faults.release(t)
        self.escalation.arm(self._f)
        self.event(t, "hold_released", why=why)

    def resume(self, t: float, f: float, x: float) -> tuple[bool, str]:
        """``reset_fault`` of a held fault: control resumes from the present command (bumpless);
        refused while the fault's cause persists, naming it."""
        if not self.faults.latched:
            return False, "no held fault to reset (only faults whose safety.actions entry is \"hold\" latch)"
        lost = self.devices.lost()
        if lost:
            return False, f"cannot resume: device {lost[0]} is lost; stop the run"
        cause = self.devices.problem_now() or self.supervisor.force_fault(f)
        if cause is None and x == x:
            cause = self.supervisor.position_fault(x)
        if cause is not None:
            return False, f"cannot resume: the cause persists: {cause}"
        try:
            self.slot.reset(t, f, self.position.x_cmd_m, self.force.fd_N, self.position.home_m)
        except Exception as err:  # noqa: BLE001 - a controller that cannot restart keeps the hold
            return False, f"cannot resume: the controller could not restart: {type(err).__name__}: {err}"
        target = self.fd_target_N
        was = self.faults.clear()
        self.slot.ok = True
        self.set_force_profile(t, target, self._stop_ramp_s)
        self._set_mode(t, CONTACT if self.contact.in_contact else APPROACH, "fault reset")
        return True, f"resumed after: {was}"

    def _enter_fault(self, t: float, err: Exception | str, device: str = "", error: str | None = None,
                     *, retract: bool = True) -> None:
        """Record the first fault; the axis retracts without force feedback if it still obeys
        (or holds, or quick stops: ``hil.runtime.fault_policy``).

        ``retract=False``: the axis holds where it is and the run ends (a start refused before
        any motion must not move the axis either).
        """
        if self.mode == FAULT:
            return
        self.escalation.arm(self._f)
        context = self.context if device in self.devices.fault_class or device == "world" else None
        text = describe(err, device, context)
        cls = self.devices.fault_class.get(device) or OWN_CLASSES.get(device, "limit")
        action = self.faults.enter(t, text, cls, retract=retract, axis_ok=self.axis_ok, quick_stop=self.devices.quick_stop)
        self.event(t, "fault", reason=text, device=device or "safety", action=action,
                   error=error or (type(err).__name__ if isinstance(err, Exception) else "limit"))
        self._set_mode(t, FAULT, text)

    def _set_mode(self, t: float, mode: Mode, why: str) -> None:
        old = self.mode
        check_transition(old, mode)
        self.mode = mode
        self._mode_f = float(mode)
        self.event(t, "mode", mode=MODE_NAMES[mode], previous=MODE_NAMES[old], why=why)
        if self.on_mode is not None:
            try:
                self.on_mode(MODE_NAMES[mode], why)
            except Exception:  # noqa: BLE001 - reporting a mode must never break the tick
                pass

    # -- the task's own mode changes: the tare's end, the lifts -----------------------------------
    def _lift_requests(self, t: float, f: float, x: float) -> None:
        """``task.lifts``: lift at a span's start (controller paused), approach again at its end."""
        task_t = t - self.force.task_t0_s
        up, down = self._lifts[0]
        if self.mode != LIFT and task_t >= up - 1e-9:
            # from the last command (a position axis) or the axis itself (a torque axis's hold), back lift_m
            self.position.start_lift(x, self.cfg.task.lift_m, self.axis.kind == "force")
            self.force.zero()
            self._set_mode(t, LIFT, f"task.lifts: up at {up:g} s")
        elif self.mode == LIFT and task_t >= down - 1e-9:
            self._lifts.pop(0)
            try:
                self.slot.reset(t, f, x, 0.0, x)
            except Exception as err:  # noqa: BLE001 - a controller that cannot restart is a fault like any other
                self._controller_fault(t, err)
                return
            self._set_mode(t, APPROACH, f"task.lifts: down at {down:g} s")

    def _finish_tare(self, t: float, f: float, x: float) -> None:
        """The sensor is zeroed: refuse a tare that would hide a contact or a moving signal."""
        fa = self.cfg.force_axis
        refusal = self.cond.tare_refusal() or self.tares.result_refusal(self.cond.offset_N)
        if refusal is not None and not self.tares.count:  # nothing zeroed the sensor: the start is refused
            self._enter_fault(t, refusal, self.axis.sensor, "limit", retract=False)
            return
        if fa.tare:
            found_N = self.cond.offset_N
            if refusal is not None:
                self.cond.revert()  # a later tare refused: the run goes on with the offset it had
            else:
                self.tares.accepted(found_N)
            self.event(t, "tare", accepted=refusal is None, offset_N=found_N, in_use_N=self.cond.offset_N,
                       spread_N=self.cond.spread_N, reason=refusal or "", count=self.tares.count)
        self._set_mode(t, APPROACH, "sensor zeroed" if fa.tare else "no tare (raw wrench)")
        self.force.start(t)
        try:
            self.slot.reset(t, f, x, 0.0, x)
        except Exception as err:  # noqa: BLE001 - a controller bug is a fault like any other
            self._controller_fault(t, err)
