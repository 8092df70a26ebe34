"""The run's controller as the loop holds it: the force it is given, its signals, whether it still works.

A controller is given the force it declares (``Controller.force_input``): the conditioned force,
or the raw reading before the rig's ``gravity_N`` is removed for one that removes the tool's
weight itself (the config matched ``gravity_N`` to its ``tool_weight_N``). :meth:`observation` is
the one place that decides it, for the tick, the start, a lift's end, a resume and a switch of
controller alike.

The controller's own exceptions are not caught here: the loop turns them into a ``controller``
fault (and marks the slot not ``ok``, so its signals read NaN from then on).

Decisions taken here:

* ``signals`` is an attribute holding the callable that gives this tick's signal values, rebound
  whenever what it depends on changes (``ok``, a switch), not a method that decides each call
  (issue 18, the lean tick: two calls a tick fewer). ``step`` likewise uses the controller's bound
  ``step`` and its ``force_input`` resolved at the start and at each switch.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from controllers.base import Command, Controller, Observation
from hil.runtime.condition import Conditioner


class ControllerSlot:
    """The controller of the run, and the one switched to.

    Args:
        controller: the run's first controller (its signal names are the run's signal columns).
        cond: the force axis's conditioner (puts the tool gravity back for a ``"raw"`` controller).

    Attributes:
        ctrl: the controller in force.
        ok: it has raised nothing since it was started (its signals are recorded while True).
        signals_ok: its signal names are the run's (False after a switch to another kind).
    """

    def __init__(self, controller: Controller, cond: Conditioner) -> None:
        self.ctrl = controller
        self._cond = cond
        self.signal_names = tuple(controller.signal_names)
        self._nan = [math.nan] * len(self.signal_names)
        self._ok = True
        self.signals_ok = True
        #: this tick's signal values, or NaNs when it failed or its signals are not the run's (raises
        #: what the controller's ``signals`` raises); rebound by ``_bind``
        self.signals: Callable[[], Sequence[float]] = controller.signals
        self._bind()

    def _bind(self) -> None:
        ctrl = self.ctrl
        self._step = ctrl.step
        self._raw = ctrl.force_input == "raw"
        self.signals = ctrl.signals if self._ok and self.signals_ok else self._nan_signals

    @property
    def ok(self) -> bool:
        """It has raised nothing since it was started (its signals are recorded while True)."""
        return self._ok

    @ok.setter
    def ok(self, value: bool) -> None:
        self._ok = value
        self._bind()

    def observation(self, ctrl: Controller, t: float, f: float, x: float, fd: float, xd: float) -> Observation:
        """What ``ctrl`` is given at ``t``: ``f`` (N), with the tool gravity put back for a ``"raw"`` one."""
        return Observation(t, self._cond.with_gravity(f) if ctrl.force_input == "raw" else f, x, fd, xd)

    def step(self, t: float, f: float, x: float, fd: float, xd: float) -> Command:
        """One step of the controller in force (raises what it raises)."""
        # ``observation``'s rule, inline and resolved in ``_bind``: this runs every tick
        return self._step(Observation(t, self._cond.with_gravity(f) if self._raw else f, x, fd, xd))

    def reset(self, t: float, f: float, x: float, fd: float, xd: float) -> None:
        """Restart the controller in force from this observation (raises what it raises)."""
        self.ctrl.reset(self.observation(self.ctrl, t, f, x, fd, xd))

    def switch(self, new: Controller, t: float, f: float, x: float, fd: float, xd: float) -> bool:
        """Reset ``new`` from this observation, then run it from now on (kept out if its reset raises).

        Returns:
            Whether its signals are recorded (its signal names are the run's).
        """
        new.reset(self.observation(new, t, f, x, fd, xd))
        self.ctrl = new
        self.signals_ok = tuple(new.signal_names) == self.signal_names
        self.ok = True  # rebinds ``step`` and ``signals`` to ``new``
        return self.signals_ok

    def _nan_signals(self) -> Sequence[float]:
        return self._nan
