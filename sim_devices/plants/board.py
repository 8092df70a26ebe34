"""Seed 001's writing board as a plant: a pen on a tilted, uneven board under three position axes.

The scene of seed 001 (a manipulator writing on a stiff board), as its rig
(``sim_devices.worlds.writing_board``) and the controller's tests both step it:

* the **force axis** ``x`` moves the pen normal to the board's nominal plane, ``+x`` into it; the
  **motion axes** ``u`` and ``v`` move it in that plane (whoever steps the plant commands them
  along the character's strokes). Each is a ``PositionAxis`` (a drive's inner position loop);
* the **board** (``BoardSurface``): its height along ``x`` under the pen at the axes' *actual*
  ``(u, v)`` is a plane tilted about both in-plane axes plus a few sinusoids of unevenness, so the
  surface moves along ``x`` as fast as the pen really moves across it, lags and delays included;
* the **contact**: ``f = max(0, k p + c p')`` for penetration ``p = x - x_board(u, v) > 0``, else 0
  (``sim_devices.plants.physics.Environment``'s law), with ``p' = x' - grad(x_board) . (u', v')``;
* the **sensor's reading** along the axis is the contact force minus the tool's weight along
  the axis, ``f - m g cos(axis_tilt)`` (seed 001 eqs. 1-2 with the inertial term neglected, as
  the paper does for slow, smooth motion): the raw wrench the method's eqs. 2-3 take. The
  sensor's noise is the world's (``sim_devices.worlds.base.WorldBase._sense``) or the test's.

Sign convention (the runtime's): ``x`` positive into the board, ``f >= 0`` compressive.

Decisions taken here:

* The axes are infinitely stiff against the contact (``PositionAxis``'s assumption), so the
  contact force is an output of the axes' states, evaluated at the end of each ``advance``.
* Integration: ``PositionAxis`` is exact for a piecewise-constant setpoint; ``substep_s`` only
  places where a delayed setpoint takes effect (the rig's world passes one device step when the
  delay is a whole number of them, ``sim_devices.worlds.base.axis_substep_s``).
* Height steps (issue 19: a sheet's edge, a ruler, a seam in the board) are straight edges in the
  board's plane: ``height_m`` is added toward the pen (``x`` falls by it) on the far side of the
  line ``u cos d + v sin d = at_m``, reached linearly over ``width_m`` (a bevelled edge; 0: a
  sharp one, whose slope the contact damper does not see). Assumed forms; the paper names no
  edge. A step at the start point would move ``start_gap_m``, so it is counted from there as
  the waves are: a step the start point is already past is not "felt" at the start.

numpy/stdlib only; never imports ``controllers``.
"""
from __future__ import annotations

import math

from sim_devices.plants.physics import PositionAxis, advance_axis
from sim_devices.plants.surfaces import check_number

#: standard gravity, m/s^2
G0_MPS2 = 9.80665


class BoardSurface:
    """The board's height along ``x`` over the in-plane position ``(u, v)``, m.

    ``x(u, v) = x0 + tan(tilt_u) u + tan(tilt_v) v + sum_i a_i (sin(k_i . (u, v) + phi_i) - sin(phi_i))``
    with ``k_i = 2 pi / wavelength_i (cos d_i, sin d_i)``.
    """

    def __init__(self, x0_m: float, tilt_u_rad: float, tilt_v_rad: float,
                 waves: tuple[tuple[float, float, float, float], ...],
                 steps: tuple[tuple[float, float, float, float], ...] = ()) -> None:
        """Args:
            x0_m: the height at ``(0, 0)``, m.
            tilt_u_rad: slope angle along ``u`` (positive: the board falls away along ``+u``), rad,
                in (-pi/2, pi/2).
            tilt_v_rad: slope angle along ``v``, rad, in (-pi/2, pi/2).
            waves: ``(amplitude m, wavelength m, direction rad, phase rad)`` of each sinusoid.
            steps: ``(at m, height m, direction rad, width m)`` of each height step (module
                docstring): ``height`` toward the pen beyond the edge ``u cos d + v sin d = at``.

        Raises:
            ValueError: a tilt is not in (-pi/2, pi/2), or a step's width is negative.
        """
        for name, tilt in (("tilt_u_rad", tilt_u_rad), ("tilt_v_rad", tilt_v_rad)):
            check_number(name, tilt, -math.pi / 2, math.pi / 2, lo_open=True, hi_open=True)
        self.x0_m = x0_m
        self.slope_u = math.tan(tilt_u_rad)
        self.slope_v = math.tan(tilt_v_rad)
        # (a, k_u, k_v, phase, a sin(phase)): the wave vector and the start point's value
        self._waves = tuple(
            (a, 2.0 * math.pi / lam * math.cos(d), 2.0 * math.pi / lam * math.sin(d), ph, a * math.sin(ph))
            for a, lam, d, ph in waves
        )
        for i, st in enumerate(steps):
            check_number(f"steps.{i}.width_m", st[3], 0.0, math.inf)
        # (at, height, cos d, sin d, width, the start point's value)
        self._steps = tuple((at, h, math.cos(d), math.sin(d), w, self._edge(0.0, at, h, w))
                            for at, h, d, w in steps)

    @staticmethod
    def _edge(c_m: float, at_m: float, height_m: float, width_m: float) -> float:
        """A step's rise toward the pen at coordinate ``c_m`` across its edge, m (>= 0 for height >= 0)."""
        if width_m > 0.0:
            return height_m * min(1.0, max(0.0, (c_m - at_m) / width_m))
        return height_m if c_m >= at_m else 0.0

    def x_m(self, u_m: float, v_m: float) -> float:
        """The board's height under ``(u_m, v_m)``, m."""
        x = self.x0_m + self.slope_u * u_m + self.slope_v * v_m
        for a, ku, kv, ph, a0 in self._waves:
            x += a * math.sin(ku * u_m + kv * v_m + ph) - a0
        for at, h, cd, sd, w, h0 in self._steps:
            x -= self._edge(u_m * cd + v_m * sd, at, h, w) - h0
        return x

    def gradient(self, u_m: float, v_m: float) -> tuple[float, float]:
        """``(dx/du, dx/dv)`` at ``(u_m, v_m)`` (dimensionless)."""
        gu, gv = self.slope_u, self.slope_v
        for a, ku, kv, ph, _a0 in self._waves:
            c = a * math.cos(ku * u_m + kv * v_m + ph)
            gu += c * ku
            gv += c * kv
        for at, h, cd, sd, w, _h0 in self._steps:
            if w > 0.0 and 0.0 <= u_m * cd + v_m * sd - at < w:
                gu -= h / w * cd
                gv -= h / w * sd
        return gu, gv


class WritingBoardPlant:
    """The pen's three position axes, the board and the contact of seed 001 (module docstring)."""

    def __init__(self, x_axis: PositionAxis, u_axis: PositionAxis, v_axis: PositionAxis, board: BoardSurface, *,
                 stiffness_N_per_m: float, damping_Ns_per_m: float = 0.0, tool_mass_kg: float = 0.0,
                 axis_tilt_rad: float = 0.0, substep_s: float = 1e-3) -> None:
        """Couple the axes and the board.

        Args:
            x_axis: the force axis (its time is the plant's start time).
            u_axis: the in-plane motion axis along ``u``.
            v_axis: the in-plane motion axis along ``v``.
            board: the board's height over ``(u, v)``.
            stiffness_N_per_m: contact stiffness of the board and the pen, N/m, > 0.
            damping_Ns_per_m: contact damping, N s/m, >= 0 (acts only in contact).
            tool_mass_kg: the tool's mass below the sensor, kg, >= 0.
            axis_tilt_rad: angle between ``+x`` and the downward vertical, rad, in [-pi, pi]; the
                tool's weight pulls it away from the sensor by ``m g cos(axis_tilt)``.
            substep_s: integration step of every axis, s, in (0, 1].

        Raises:
            ValueError: a parameter is out of range, naming it.
        """
        self.x_axis, self.u_axis, self.v_axis = x_axis, u_axis, v_axis
        self.board = board
        self.stiffness_N_per_m = check_number("stiffness_N_per_m", stiffness_N_per_m, 0.0, math.inf, lo_open=True)
        self.damping_Ns_per_m = check_number("damping_Ns_per_m", damping_Ns_per_m, 0.0, math.inf)
        mass = check_number("tool_mass_kg", tool_mass_kg, 0.0, math.inf)
        tilt = check_number("axis_tilt_rad", axis_tilt_rad, -math.pi, math.pi)
        self._h = check_number("substep_s", substep_s, 0.0, 1.0, lo_open=True)
        #: the tool's weight along the axis, N (the sensor reads the contact force minus it)
        self.weight_along_axis_N = mass * G0_MPS2 * math.cos(tilt)
        self._f = self._contact()

    @property
    def t_s(self) -> float:
        """Plant time (the force axis's), s."""
        return self.x_axis.t_s

    @property
    def surface_x_m(self) -> float:
        """The board's height under the pen now, m."""
        return self.board.x_m(self.u_axis.x_m, self.v_axis.x_m)

    @property
    def f_N(self) -> float:
        """True contact force now, N (>= 0)."""
        return self._f

    @property
    def reading_N(self) -> float:
        """What the sensor reads along the axis now, before its noise: contact minus weight, N."""
        return self._f - self.weight_along_axis_N

    def _contact(self) -> float:
        u, v = self.u_axis, self.v_axis
        p = self.x_axis.x_m - self.board.x_m(u.x_m, v.x_m)
        if p <= 0.0:
            return 0.0
        gu, gv = self.board.gradient(u.x_m, v.x_m)
        p_dot = self.x_axis.v_mps - (gu * u.v_mps + gv * v.v_mps)
        return max(0.0, self.stiffness_N_per_m * p + self.damping_Ns_per_m * p_dot)

    def advance(self, t_s: float) -> None:
        """Integrate the three axes up to ``t_s`` (their setpoints held) and evaluate the contact there."""
        for axis in (self.x_axis, self.u_axis, self.v_axis):
            advance_axis(axis, t_s, self._h)
        self._f = self._contact()
