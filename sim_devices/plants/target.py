"""Seed 004's test bench as a plant: a force axis pressing on a spring target that a second drive moves.

The scene of seed 004, as its rig (``sim_devices.worlds.moving_target``) and the controller's
tests both step it:

* the **force axis** carries the sensor and the tool along ``x`` (into the target); its inner
  position loop is a ``PositionAxis``;
* the **target drive** carries the target's base along the same direction, its inner loop a
  ``PositionAxis`` too; whoever steps the plant commands it along the target's path;
* the **target** is seed 004's linear spring (eq. 4) ``f_e = k_e (x - x_e)`` with an optional
  damper, compressive only: ``f = max(0, k_e p + c p')`` for ``p = x - x_e > 0``, else 0, where
  ``x_e = x_target + start_gap_m`` and ``x_target`` is the target drive's *actual* position, so
  the target moves as the second drive really moves, lag and delay included.

Sign convention (the runtime's): ``x`` positive into the target, ``f >= 0`` compressive.

Decisions taken here:

* Both drives are infinitely stiff against the contact (``PositionAxis``'s assumption: an
  industrial position loop is far stiffer than the target's spring), so the contact force moves
  neither: the spring is the only compliance between them.
* The contact is evaluated at the end of each ``advance`` from both axes' states (nothing
  integrates the force: with rigid axes it is an output, exact at the sample instants). The
  contact damper acts on the relative speed ``x' - x_target'``; the target's spring is massless
  (assumed: the paper's eq. 4 has no target dynamics).
* The paper's ideal inner loop (``x_d = x``) is a ``PositionAxis`` of 10 kHz without delay: it
  settles to the setpoint within one 1 ms step to the last bit (measured: the error after a
  1 ms step is 0.0 m).

numpy/stdlib only; never imports ``controllers``.
"""
from __future__ import annotations

import math

from sim_devices.plants.physics import PositionAxis, advance_axis
from sim_devices.plants.surfaces import check_number


class MovingTargetPlant:
    """A force axis, a target drive and the spring target between them (module docstring)."""

    def __init__(self, axis: PositionAxis, target_axis: PositionAxis, *, start_gap_m: float = 0.001,
                 stiffness_N_per_m: float = 5.0e4, damping_Ns_per_m: float = 0.0,
                 axis_substep_s: float = 1e-3, target_substep_s: float = 1e-3) -> None:
        """Couple the two axes through the target.

        Args:
            axis: the force axis's inner position loop (its time is the plant's start time).
            target_axis: the target drive's inner position loop.
            start_gap_m: the target's rest position lies this far in front of the tool when both
                axes stand at 0, m, >= 0.
            stiffness_N_per_m: the target's stiffness ``k_e``, N/m, > 0.
            damping_Ns_per_m: contact damping on the relative speed, N s/m, >= 0 (0 is the
                paper's pure spring, eq. 4).
            axis_substep_s: integration step of ``axis``, s, in (0, 1] (``PositionAxis`` is exact
                for any step; the step only places where a delayed setpoint takes effect).
            target_substep_s: integration step of ``target_axis``, s, in (0, 1].

        Raises:
            ValueError: a parameter is out of range, naming it.
        """
        self.axis = axis
        self.target_axis = target_axis
        self.start_gap_m = check_number("start_gap_m", start_gap_m, 0.0, math.inf)
        self.stiffness_N_per_m = check_number("stiffness_N_per_m", stiffness_N_per_m, 0.0, math.inf, lo_open=True)
        self.damping_Ns_per_m = check_number("damping_Ns_per_m", damping_Ns_per_m, 0.0, math.inf)
        self._h = (check_number("axis_substep_s", axis_substep_s, 0.0, 1.0, lo_open=True),
                   check_number("target_substep_s", target_substep_s, 0.0, 1.0, lo_open=True))
        self._f = self._contact()

    @property
    def t_s(self) -> float:
        """Plant time (the force axis's), s."""
        return self.axis.t_s

    @property
    def target_x_m(self) -> float:
        """Where the target's rest position is now (the target drive's position + the start gap), m."""
        return self.target_axis.x_m + self.start_gap_m

    @property
    def f_N(self) -> float:
        """True contact force now, N (>= 0)."""
        return self._f

    def _contact(self) -> float:
        # the axes' states read directly (``x_m``, ``v_mps``, ``target_x_m`` are these fields) and
        # ``f if f > 0.0 else 0.0`` for ``max(0.0, f)``: the same floats, once per world step
        axis, target = self.axis, self.target_axis
        p = axis._x - (target._x + self.start_gap_m)
        if p <= 0.0:
            return 0.0
        f = self.stiffness_N_per_m * p + self.damping_Ns_per_m * (axis._v - target._v)
        return f if f > 0.0 else 0.0

    def advance(self, t_s: float) -> None:
        """Integrate both axes up to ``t_s`` (their setpoints held) and evaluate the contact there."""
        advance_axis(self.axis, t_s, self._h[0])
        advance_axis(self.target_axis, t_s, self._h[1])
        self._f = self._contact()
