"""The force axis's position command where the runtime moves the axis: the hold, the retract, the lift.

``x_cmd_m`` is the position commanded or held: on a position axis the command last sent, on a
torque axis the target of the runtime's position hold (``hil.runtime.axes``), or its measured
position while the controller drives it (a bumpless start point for a hold or a retract). It is
written only through the named moves below; others only read it.

The retract goes back to where the run started or ``safety.retract_m`` off the first contact,
whichever is further out, never beyond ``safety.x_min_m``, at ``safety.retract_speed_m_per_s``;
a lift (``task.lifts``) goes ``task.lift_m`` back from where it was, at the same speed.

Decisions taken here:

* ``x_cmd_m`` is a plain attribute, not a property (issue 18, the lean 10 kHz tick): the tick reads it
  three times, and a property is a call each time. Assigning it from outside is a bug; the named
  moves below are its only writers (``sent`` and ``follow``, once a tick each, assign it directly
  rather than through ``_set``: one call less per tick).

* The retract starts from the measured position, not from the last command (issue 17, High 3): a
  position axis in contact lags its command (seed 001: 0.47 mm), so stepping back from the command
  drove the tool further in for ~45 ticks. Each tick the retract's command is at most the
  measured position minus one step, so it moves away at once, and stays behind the axis while
  it follows. Where the drive refuses a step larger than ``max_jump_m`` (an EtherCAT drive's
  ``max_step_m``) the command jumps back to the measured position in steps of that size.
* A retract never moves into the environment (+x): its target is fixed at its first tick at no
  further in than where it starts (``home_m`` can lie ahead of an axis that is lifted or pushed
  back; going there would be an approach, not a retract).
"""
from __future__ import annotations

import math

from hil.config.model import SafetyConfig

NAN = math.nan
#: the retract has arrived when within this distance of its target, m
RETRACT_TOLERANCE_M = 1e-6


class PositionCommand:
    """The position command of the force axis and the runtime's moves of it.

    Args:
        safety: the rig's safety limits (retract distance and speed, ``x_min_m``).
        period_s: the loop's period, s.

    Attributes:
        x_cmd_m: the position commanded or held, m (NaN before the axis reported one); read only.
        home_m: where the axis stood at the first tick (NaN if it reported no position), m.
        contact_m: where the first contact was made (NaN before it), m.
        lift_target_m: the present lift's target, m.
    """

    def __init__(self, safety: SafetyConfig, period_s: float, max_jump_m: float | None = None) -> None:
        self.safety = safety
        self.step_m = safety.retract_speed_m_per_s * period_s  # a runtime move per tick, m
        self.max_jump_m = max_jump_m if max_jump_m is not None else math.inf  # the drive's largest step, m
        self.x_cmd_m = NAN  # the position commanded or held, m (NaN before the axis reported one); see ``_set``
        self.home_m = NAN
        self.contact_m = NAN
        self.lift_target_m = NAN
        self._retract_target_m = NAN

    def _set(self, x_m: float) -> None:
        self.x_cmd_m = x_m

    # -- what the loop tells it ------------------------------------------------------------------
    def start_at(self, x_m: float) -> None:
        """First tick: hold where the axis stands, which is also the retract's home."""
        self._set(x_m)
        self.home_m = x_m

    def follow(self, x_m: float) -> None:
        """A torque axis driven by its controller: the measured position is the start of a later hold."""
        self.x_cmd_m = x_m

    def sent(self, x_m: float) -> None:
        """A position axis took ``x_m``."""
        self.x_cmd_m = x_m

    def contact_made(self, x_m: float) -> None:
        """The first contact's position is kept for the retract's target."""
        if self.contact_m != self.contact_m:
            self.contact_m = x_m

    # -- the runtime's moves ---------------------------------------------------------------------
    def retract_target_m(self, start_m: float = NAN) -> float:
        """The retract's target, m (fixed at its first use; never further in than ``start_m``)."""
        if self._retract_target_m != self._retract_target_m:
            tgt = self.home_m
            if self.contact_m == self.contact_m:
                tgt = min(tgt, self.contact_m - self.safety.retract_m)
            if start_m == start_m:
                tgt = min(tgt, start_m)
            self._retract_target_m = max(tgt, self.safety.x_min_m)
        return self._retract_target_m

    def retract(self, x_m: float) -> str | None:
        """One tick of the retract: the command moves one step away from the measured position
        ``x_m`` (or from the command when that is further out) towards its target.

        Returns:
            None while moving; ``"arrived"`` once the command and the axis (``x_m``) are there;
            ``"nothing"`` when there is nothing to retract (the axis never reported a position).
        """
        cur, step = self.x_cmd_m, self.step_m
        if cur == cur and x_m == x_m and x_m < cur:
            cur = max(x_m, cur - max(self.max_jump_m - step, 0.0))  # a command leading the axis would press on
        target = self.retract_target_m(cur)
        if cur != cur or target != target:
            return "nothing"
        nxt = max(target, cur - step) if cur > target else min(target, cur + step)
        self._set(nxt)
        if abs(nxt - target) <= RETRACT_TOLERANCE_M and abs(x_m - target) <= 10 * step + RETRACT_TOLERANCE_M:
            return "arrived"
        return None

    def start_lift(self, x_m: float, lift_m: float, torque_axis: bool) -> None:
        """A lift starts: its target is ``lift_m`` back from the last command (a position axis) or
        from the axis itself (a torque axis, whose hold then starts there)."""
        start = self.x_cmd_m if not torque_axis and self.x_cmd_m == self.x_cmd_m else x_m
        if torque_axis:
            self._set(x_m)
        self.lift_target_m = max(start - lift_m, self.safety.x_min_m)

    def lift_step(self) -> None:
        """One tick of a lift: the command moves one step towards the lift's target."""
        cur, tgt = self.x_cmd_m, self.lift_target_m
        if cur == cur and tgt == tgt:
            step = self.step_m
            self._set(max(tgt, cur - step) if cur > tgt else min(tgt, cur + step))
