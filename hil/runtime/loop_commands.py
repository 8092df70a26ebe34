"""The loop's side of the command mailbox: verbs from ``hil cmd`` applied inside the tick.

The sidecar (``hil.telemetry.command_server.CommandServer``) checks the token and the arguments' form
(``hil.wire.commands``) and puts a request into the command ring; the tick takes it, decides with what the loop knows now (mode,
contact, limits) and answers through the reply ring. No thread of the control process is
involved: the tick looks at the ring once per period (two shared-memory loads when it is empty).

Every command the loop handles, accepted or refused, becomes a ``command`` event in the recording.

Decisions taken here:

* ``set_force FD_N [RAMP_S]`` replaces the rest of the force profile: fd ramps from its present
  value to FD_N over RAMP_S (default ``task.ramp_s``). Accepted in init (it becomes the target of
  the approach), approach and contact; 0 <= FD_N <= ``safety.max_force_N - safety.force_margin_N``
  (a step to just below the limit overshoots it: issue 17, High 3). Its ramp is raised to at least
  ``MIN_RAMP_S_PER_LIMIT`` times the change over ``max_force_N`` (the whole limit in no less than
  a second): a step of 26 N on the default rig overshot by 4.7 N and tripped the limit at a margin
  of 10 %, the same change over 0.5 s stayed 3 N below it. The task's own profile is the rig
  author's and keeps its ramps (seed 003's paper steps fd); the margin alone applies there.
* ``switch_controller NAME`` switches only to one of the rig's own ``[controllers.*]`` variants
  (issue 17, High 5: seed 003's µN controller with its defaults was accepted on 20-40 N rigs),
  which the config checked against the rig as at the start (its class, its command kind, its
  parameters, the raw-force rule); it is built with its table's parameters and reset from the
  measured state (force and position), so it starts from where the axis is. It is given the force it declares
  (``Controller.force_input``), as the tick gives it. Its internal signals are recorded only
  when its signal names equal the run's (the sample width is fixed for the run); otherwise the
  signal columns read NaN from the switch on, and the ``command`` event says so.
* ``tare`` is for free space only (``hil.runtime.tare_guard``): refused in contact, after any
  contact of the run, with the axis in front of where the run started, in the safe stop and
  after a fault; in approach the loop goes back to init, holds still and zeroes again. Its result
  is refused when its offset lies more than ``tare_max_N`` from the first tare's; each result is
  a ``tare`` event with its offset.
* ``stop`` is the same safe stop as SIGTERM.
* ``reset_fault`` resumes a fault held by the ``hold`` action (``[safety.actions]``): control
  restarts bumpless from the command in force and fd ramps back to its target. Refused when no
  fault is held, when the sensor or the axis is lost, or while the cause persists (a device still
  reporting its problem, the force or the measured position beyond its limit), naming it.
* ``stop`` also ends a held fault: the axis then retracts without force feedback (exit 3).

The loop is reached through its public methods and properties only.
"""
from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import Protocol

import controllers
from controllers.base import Controller
from hil.config.model import RigConfig
from hil.config.safety import max_fd_N
from hil.runtime.axes import ForceAxis
from hil.runtime.force_reference import ForceReference
from hil.runtime.modes import MODE_NAMES, Mode
from hil.wire.commands import MSG_COMMAND, MSG_REPLY
from hil.wire.ring import MessageRing

#: commands handled per tick at most, so a flood cannot stretch one tick
MAX_PER_TICK = 4
#: set_force's shortest ramp per change of fd by the whole safety.max_force_N, s
MIN_RAMP_S_PER_LIMIT = 1.0


class CommandTarget(Protocol):
    """What the commands see of the loop (``hil.runtime.loop.ControlLoop``): its public surface only."""

    cfg: RigConfig
    mode: Mode
    axis: ForceAxis
    force: ForceReference

    @property
    def latched(self) -> bool: ...

    @property
    def in_contact(self) -> bool: ...

    def event(self, t: float, kind: str, **data: object) -> None: ...

    def request_stop(self) -> None: ...

    def set_force_profile(self, t: float, fd_N: float, ramp_s: float) -> None: ...

    def switch_controller(self, t: float, f: float, x: float, new: Controller) -> bool: ...

    def begin_tare(self, t: float) -> None: ...

    def resume(self, t: float, f: float, x: float) -> tuple[bool, str]: ...

    def tare_refusal(self, x: float) -> str | None: ...


class LoopCommands:
    """Takes requests from the command ring and answers on the reply ring, inside the tick."""

    def __init__(self, loop: CommandTarget, requests: MessageRing | None, replies: MessageRing | None,
                 scripted: Sequence[tuple[float, str, list[str]]] = ()) -> None:
        self.loop = loop
        self.requests = requests
        self.replies = replies
        self.replies_dropped = 0
        #: (loop time, verb, args) to apply at given times: a rerun repeats the commands its recording received
        self._scripted = sorted(scripted, key=lambda c: c[0])

    def due(self, t: float, f: float, x: float) -> None:
        """This tick's commands: the scripted ones due by ``t`` (``by="replay"``), then the ring's."""
        while self._scripted and self._scripted[0][0] <= t + 1e-9:
            _t, verb, args = self._scripted.pop(0)
            self.apply(t, f, x, verb, list(args), by="replay")
        requests = self.requests  # ``pending()``, inline: this runs every tick
        if requests is not None and requests.pending:
            self.handle(t, f, x)

    def pending(self) -> int:
        return self.requests.pending if self.requests is not None else 0

    def apply(self, t: float, f: float, x: float, verb: str, args: list[str], *, cid: int = -1,
              by: str = "loop") -> tuple[bool, str]:
        """Decide one command now and record its ``command`` event; (accepted, what or why not).

        ``by``: who handled it, recorded in the event (``loop`` for the ring's, ``replay`` for a
        rerun's scripted commands).
        """
        handler = getattr(self, f"_do_{verb}", None)
        if handler is None:
            ok, reason = False, f"unknown verb {verb!r}"
        else:
            try:
                ok, reason = handler(t, f, x, args)
            except (ValueError, IndexError) as err:
                ok, reason = False, f"bad arguments {args!r}: {err}"
        self.loop.event(t, "command", id=cid, verb=verb, args=args, accepted=ok, reason=reason, by=by)
        return ok, reason

    def handle(self, t: float, f: float, x: float) -> None:
        if self.requests is None:
            return
        for kind, payload in self.requests.pop(MAX_PER_TICK):
            if kind != MSG_COMMAND:
                continue
            try:
                req = json.loads(payload)
                cid, verb, args = int(req["id"]), str(req["verb"]), [str(a) for a in req["args"]]
            except (ValueError, KeyError, TypeError):
                self.loop.event(t, "command", verb="?", args=[], accepted=False, by="loop",
                                 reason=f"malformed request {payload[:80]!r}")
                continue
            ok, reason = self.apply(t, f, x, verb, args, cid=cid)
            if self.replies is not None:
                body = json.dumps({"id": cid, "ok": ok, "reason": reason}).encode()
                try:
                    if not self.replies.push(MSG_REPLY, body[: self.replies.max_payload]):
                        self.replies_dropped += 1
                except ValueError:
                    self.replies_dropped += 1

    # -- the verbs: each returns (accepted, what was done or why not) -------------------------
    def _mode_name(self) -> str:
        return MODE_NAMES[self.loop.mode]

    def _do_stop(self, t: float, f: float, x: float, args: list[str]) -> tuple[bool, str]:
        if self.loop.latched:
            self.loop.request_stop()
            return True, "the held fault ends in a retract"
        if self.loop.mode not in (Mode.INIT, Mode.APPROACH, Mode.CONTACT, Mode.LIFT):
            return False, f"nothing to stop: the rig is in {self._mode_name()}"
        self.loop.request_stop()
        return True, "safe stop started"

    def _do_set_force(self, t: float, f: float, x: float, args: list[str]) -> tuple[bool, str]:
        loop = self.loop
        fd = float(args[0])
        ramp = float(args[1]) if len(args) > 1 else loop.cfg.task.ramp_s
        sf = loop.cfg.safety
        top = max_fd_N(sf)
        lo = -top if loop.cfg.task.allow_pull else 0.0
        if not (math.isfinite(fd) and lo <= fd <= top):
            what = f"{lo:g} <= fd <= {top:g} N" + ("" if loop.cfg.task.allow_pull else " (no pulling)")
            return False, (f"fd = {fd:g} N: expected {what}: safety.max_force_N = {sf.max_force_N:g} N less "
                           f"safety.force_margin_N = {sf.force_margin_N:g} N")
        if not (math.isfinite(ramp) and 0.0 <= ramp <= 600.0):
            return False, f"ramp = {ramp:g} s: expected 0 to 600 s"
        shortest = MIN_RAMP_S_PER_LIMIT * abs(fd - loop.force.fd_N) / sf.max_force_N
        if fd * fd > loop.force.fd_N * loop.force.fd_N and ramp < shortest:  # only a rising force overshoots
            ramp = shortest
        if loop.mode == Mode.INIT:
            loop.force.pending = (fd, ramp)
            return True, f"fd will ramp to {fd:g} N over {ramp:g} s once the sensor is zeroed"
        if loop.mode not in (Mode.APPROACH, Mode.CONTACT):
            return False, f"the rig is in {self._mode_name()}: the force can be set in init, approach or contact"
        loop.set_force_profile(t, fd, ramp)
        return True, f"fd ramps from {loop.force.fd_N:g} to {fd:g} N over {ramp:g} s"

    def _do_switch_controller(self, t: float, f: float, x: float, args: list[str]) -> tuple[bool, str]:
        loop = self.loop
        (name,) = args
        choice = loop.cfg.controllers.get(name)
        if choice is None:
            return False, (f"{name!r} is not one of this rig's controllers: expected one of "
                           f"{', '.join(sorted(loop.cfg.controllers))} (its [controllers.*] tables, checked at the start)")
        cls = controllers.load(choice.cls_name)
        kind = loop.axis.kind
        if cls.command_kind != kind:
            return False, f"{name} commands {cls.command_kind}; this rig's force axis takes {kind} commands"
        if loop.mode not in (Mode.INIT, Mode.APPROACH, Mode.CONTACT):
            return False, f"the rig is in {self._mode_name()}: controllers are switched in init, approach or contact"
        params = dict(choice.params)
        try:
            new = cls(dt_s=loop.cfg.period_s, **params)
            same = loop.switch_controller(t, f, x, new)  # reset from the measured state, given the force it takes
        except Exception as err:  # noqa: BLE001 - a controller that cannot start is refused, not a fault
            return False, f"{name} could not start: {type(err).__name__}: {err}"
        return True, (f"switched to {name} ({'rig parameters' if params else 'its defaults'})"
                      + ("" if same else f"; its signals are not recorded (the run's columns are {loop.cfg.controller}'s)"))

    def _do_tare(self, t: float, f: float, x: float, args: list[str]) -> tuple[bool, str]:
        loop = self.loop
        if loop.mode not in (Mode.INIT, Mode.APPROACH) or loop.in_contact:
            why = "in contact" if loop.in_contact else f"in {self._mode_name()}"
            return False, f"tare refused: the rig is {why}; the sensor is zeroed in free space only"
        if not loop.cfg.force_axis.tare:
            return False, "tare refused: this rig has no tare (axes.force.tare = false: its controller takes the raw wrench)"
        refusal = loop.tare_refusal(x)
        if refusal is not None:
            return False, refusal
        loop.begin_tare(t)
        return True, f"zeroing over {loop.cfg.force_axis.tare_frames} readings; the axis holds still"

    def _do_reset_fault(self, t: float, f: float, x: float, args: list[str]) -> tuple[bool, str]:
        return self.loop.resume(t, f, x)
