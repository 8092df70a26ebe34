"""The force reference of a run: fd, the task's profile and the manual ramps of ``set_force``.

fd follows the task's profile (``task.force``) in task time, which starts when the approach
does; a ``set_force`` (or the safe stop's ramp to zero) replaces the rest of the profile by a
linear ramp from fd's present value, which holds at its end until the next one. A ``set_force``
accepted in init waits here (``pending``) and becomes the approach's ramp from zero.

Decisions taken here:

* Once every entry of the profile has started and finished its ramp, ``TaskConfig.fd_at`` is one
  constant (each entry's share of its ramp is exactly 1.0, whatever the time): it is computed once,
  at a task time ``settled_s`` a little past the last ramp's end, and used from there on instead of
  walking the profile every tick (issue 18, the lean tick). The margin (1e-6 of the time, and 1e-6 s)
  keeps every share at exactly 1.0 past it despite the rounding of ``t - t0``; before it ``fd_at``
  is called as ever, with the same argument.
"""
from __future__ import annotations

import math

from hil.config.model import TaskConfig


class ForceReference:
    """fd, N, and where it is heading.

    Args:
        task: the rig's task (its force profile, ``fd_at``).

    Attributes:
        fd_N: the desired force of the present tick, N (0 until the approach).
        task_t0_s: loop time of the approach's start, task time 0 (``inf`` before it), s.
        pending: a ``set_force`` given in init, ``(fd_N, ramp_s)``: applied at the approach.
    """

    def __init__(self, task: TaskConfig) -> None:
        self.task = task
        self.fd_N = 0.0
        self.task_t0_s = math.inf
        self.pending: tuple[float, float] | None = None
        self._manual: tuple[float, float, float, float] | None = None  # (from, to, t0, ramp) of set_force
        end = max([e.t_s + max(e.ramp_s, 0.0) for e in task.force], default=0.0)
        #: task time from which the profile's fd is ``settled_fd_N`` (see "Decisions taken here"), s
        self.settled_s = end + 1e-6 * (1.0 + abs(end))
        self.settled_fd_N = task.fd_at(self.settled_s)

    def task_time_s(self, t: float) -> float:
        """Task time at loop time ``t``, s; 0 before the approach."""
        return t - self.task_t0_s if self.task_t0_s != math.inf else 0.0

    def start(self, t: float) -> None:
        """The approach starts at ``t``: task time 0; a ``set_force`` given in init ramps from zero now."""
        self.task_t0_s = t
        self._manual = None
        if self.pending is not None:
            fd, ramp = self.pending
            self.pending = None
            self._manual = (0.0, fd, t, ramp)

    def update(self, t: float) -> float:
        """fd at loop time ``t`` (the profile's, or the manual ramp's), kept as ``fd_N``; N."""
        if self._manual is None:
            tau = t - self.task_t0_s
            self.fd_N = self.settled_fd_N if tau >= self.settled_s else self.task.fd_at(tau)
        else:
            f0, f1, t0, ramp = self._manual
            a = 1.0 if ramp <= 0.0 else min(1.0, (t - t0) / ramp)
            self.fd_N = f0 + (f1 - f0) * a
        return self.fd_N

    def zero(self) -> None:
        """fd is 0 while the runtime moves the axis (a lift, a new tare)."""
        self.fd_N = 0.0

    def target_N(self, now_s: float) -> float:
        """Where fd is heading: the manual ramp's end, or the profile's value now, N."""
        if self._manual is not None:
            return self._manual[1]
        return self.task.fd_at(now_s - self.task_t0_s) if self.task_t0_s != math.inf else self.task.fd_N

    def set_profile(self, t: float, fd_N: float, ramp_s: float) -> None:
        """From ``t`` on, ramp fd from its present value to ``fd_N`` over ``ramp_s`` (the task's
        profile no longer applies: a manual force holds until the next one)."""
        self._manual = (self.fd_N, fd_N, t, ramp_s)
