"""Conditioning: a sensor's reading turned into the force along the axis (docs/architecture.md, "Rigs").

One place does it, for every sensor kind: drivers only convert units. In order:

1. **tare** (when the rig has one): the mean of ``tare_frames`` fresh readings in free space is
   the zero offset, per wrench component; the reading minus the offset. While a tare runs, the
   previous offset (zeros at first) stays in use, so the force is supervised in init too;
2. **component and sign**: the axis's component of the wrench, times ``sign`` (+1 when the
   sensor reads compression positive along the axis);
3. **tool gravity** (tare off only): the tool's weight along the axis, ``gravity_N``, removed.

A controller that removes the tool's weight from the raw wrench itself (seed 001's Kalman filter:
``Controller.force_input = "raw"``, its weight ``tool_weight_N``) runs on a rig with ``tare = false``
and ``gravity_N`` the same weight (``hil.config.load`` checks both): the supervisor, the contact logic
and the recording judge the contact force, and the controller is given the reading with the weight in
it (``with_gravity``; the loop decides which force a controller gets, in one place).

Decisions taken here:

* The tare averages *fresh* readings only (one per tick at most: the newest sample a device
  delivered), so its length in seconds is ``tare_frames`` over the slower of the sensor rate and
  the loop rate. A stale reading (the sensor sent nothing new this tick) is not counted twice.
* The spread is the population standard deviation of the same readings, along the axis.
* The axis component's offset is kept as a float beside ``offset`` (set wherever the dict changes:
  a tare's end, ``revert``), so the tick subtracts it without a dict lookup; ``offset`` is written
  only here.
* ``is_tared`` is a plain attribute, not a property (issue 18, the lean tick): the loop reads it every
  tick, and a property is a call each time. Only this class writes it.
"""
from __future__ import annotations

import math

from hil.config.model import ForceAxisConfig

_COMPONENTS = ("force.x", "force.y", "force.z", "torque.x", "torque.y", "torque.z")


class Conditioner:
    """Tare, component, sign and tool gravity of the force axis's sensor."""

    def __init__(self, axis: ForceAxisConfig) -> None:
        self.axis = axis
        self._key = axis.sensor.interface
        self._sign = axis.sign
        self._gravity = 0.0 if axis.tare else axis.gravity_N
        self.offset = dict.fromkeys(_COMPONENTS, 0.0)
        self._off = 0.0  # ``offset[key]``, the axis component's offset, kept beside the dict for the tick
        self._left = 0
        self._n = 0
        self._sum = dict.fromkeys(_COMPONENTS, 0.0)
        self._sq = dict.fromkeys(_COMPONENTS, 0.0)
        self._std = dict.fromkeys(_COMPONENTS, 0.0)
        #: True once a tare has completed (or the rig has none), and no tare is in progress; read only
        self.is_tared = not axis.tare
        self._prev = dict(self.offset)

    # -- the tare --------------------------------------------------------------------------------
    def begin_tare(self) -> None:
        """Average the next ``tare_frames`` fresh readings into the offset."""
        self._prev = dict(self.offset)  # what ``revert`` goes back to
        self._left = self._n = self.axis.tare_frames
        self._sum = dict.fromkeys(_COMPONENTS, 0.0)
        self._sq = dict.fromkeys(_COMPONENTS, 0.0)
        self.is_tared = False

    def revert(self) -> None:
        """The tare just finished is refused: the offset goes back to what it was before it."""
        self.offset = dict(self._prev)
        self._off = self.offset[self._key]

    @property
    def offset_N(self) -> float:
        """The offset along the axis, N, in the axis's sign."""
        return self._sign * self.offset[self._key]

    @property
    def spread_N(self) -> float:
        """The standard deviation along the axis during the last tare, N."""
        return self._std[self._key]

    def tare_refusal(self) -> str | None:
        """Why the tare just finished must be refused (it would hide a contact or a moving signal), or None."""
        fa = self.axis
        if not fa.tare:
            return None
        offset, std, key = self.offset_N, self.spread_N, "axes.force"
        if abs(offset) > fa.tare_max_N:
            return (f"tare refused: the sensor read {offset:.4g} N along the force axis while being zeroed, "
                    f"more than {key}.tare_max_N = {fa.tare_max_N:g} N (the tool touches something or "
                    f"carries a load: zeroing would hide that force)")
        if std > fa.tare_max_std_N:
            return (f"tare refused: the force along the axis varied by {std:.4g} N (standard deviation) while "
                    f"being zeroed, more than {key}.tare_max_std_N = {fa.tare_max_std_N:g} N (the signal "
                    f"was not settled)")
        return None

    # -- every tick ------------------------------------------------------------------------------
    def with_gravity(self, f_N: float) -> float:
        """``f_N`` with the tool gravity put back: the reading a controller that removes it itself takes."""
        return f_N + self._gravity

    def force(self, values: dict[str, float], fresh: bool) -> float:
        """The force along the axis, N, compression positive; feeds a running tare."""
        if self._left and fresh:
            for k in _COMPONENTS:
                v = values.get(k, math.nan)
                self._sum[k] += v
                self._sq[k] += v * v
            self._left -= 1
            if not self._left:
                n = self._n
                for k in _COMPONENTS:
                    mean = self._sum[k] / n
                    self.offset[k] = mean
                    self._std[k] = math.sqrt(max(0.0, self._sq[k] / n - mean * mean))
                self._off = self.offset[self._key]
                self.is_tared = True
        return self._sign * (values[self._key] - self._off) - self._gravity
