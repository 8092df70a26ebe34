"""Impedance control with a fixed reference from estimates of the environment: the papers' own baseline.

Seed 001 (Sec. 3.1-3.2) and seed 004 (Sec. II) both argue for their methods against the same
conventional law: a position-based impedance with a stiffness ``k > 0`` towards a reference
position the user computes from what is known of the environment, a surface position
``x_e_hat`` and a stiffness ``k_e_hat``. This module is that law. (The k = 0 impedance of
``controllers.impedance``, which integrates the force error, is neither paper's comparison.)

The law (shared sign convention: ``x`` into the environment, ``f >= 0`` compressive)::

    m e'' + b e' + k e = fd - f                  (001 eq. 17 with x_dc -> e; 004 eq. 2)
    x_r = x_home + surface_m + fd / k_e_hat      (001 eq. 22; 004 eq. 6's x_r = x'_e, see D2)
    x_cmd = x_r + e

Against a spring ``f = k_e (x - x_e)`` the steady force error is (001 eq. 21, 004 eq. 6)::

    fd - f = k (fd + k_e x_e - k_e x_r) / (k + k_e)

zero only when ``x_r = x_e + fd / k_e`` (001 eq. 22); with estimates off by ``dx_e`` and
``dk_e`` it is 001 eq. 23's error, and on a target moving by ``delta`` it falls by
``k k_e delta / (k + k_e)`` (004's "force tracking error will occur").

Symbols: 001 writes ``X_dc = X_d - X_c`` and ``E = F_d - F_c``; its steady state (eq. 19)
``E = k_d (x_d - x_c)`` gives eq. 21 only with the offset read as ``x_c - x_d`` (derived here by
solving eqs. 19-20: the sign as printed gives a different, non-matching expression), so its
``x_dc`` is our ``e = x_cmd - x_r`` and its ``k_d`` our ``k``. 004's ``x`` is the commanded
trajectory (``x_d = x``, eq. 2) and ``x_r`` its reference: the same as ours.

Decisions taken here (the papers are silent or ambiguous):

* D1 Reference frame: ``surface_m`` is the estimated surface position measured from the
  axis's start (``obs.xd_m``, the home position the runtime passes every step), so a rig
  writes its estimate as it writes ``start_gap_m``. The estimates are parameters, never read
  from the scenario: a lab knows the surface only as well as it measured it.
* D2 The ``fd / k_e_hat`` term: 004 eq. 6 replaces ``x_r`` by the estimate ``x'_e`` alone and
  then says force tracking is exact for a constant ``delta x_e``; with ``x_r = x'_e`` eq. 6's
  steady state is ``f = k_e (fd + k delta x_e) / (k + k_e)``, not ``fd``, even with
  ``delta x_e = 0``. Exact tracking needs ``x_r = x_e + fd / k_e`` (001 eq. 22, the same law),
  so both rigs use it; ``stiffness_N_per_m = inf`` drops the term (004 eq. 6 as printed).
* D3 Filter form: the reference's motion (``fd`` ramps move ``x_r``) is kept out of the
  filter (001 eq. 17 filters ``x_dc``, not ``x``); for 004's eq. 2, which filters ``x``, the
  two differ only while ``fd`` changes.
* D4 Start, bumpless: the first step after ``reset`` sets ``e`` so that ``x_cmd`` starts at the
  position measured at ``reset`` (at rest), so a start or a pen-down from a lift does not jump
  to ``x_r``. It is the first step's reference, not the reset's: the runtime restarts a
  controller after a lift with ``xd_m`` = the lifted position, while every step has the home
  position (``hil.runtime.loop``, ``_lift_requests``). The filter then carries the
  tool to ``x_r`` with its own poles (``k / b``: 20 s^-1 with seed 001's gains), slowing as it
  nears it, which is a soft touch-down when ``x_r`` is only ``fd / k_e_hat`` past the surface.
* D5 Discretisation: ``controllers.impedance.ImpedanceFilter`` (exact zero-order hold).

Signals: ``e_m``, ``e_dot_mps`` (the filter's state) and ``x_r_m`` (the reference).
"""
from __future__ import annotations

import math
from typing import ClassVar

from controllers.base import Command, Controller, Observation, check_range
from controllers.impedance import ImpedanceFilter

#: the widest estimate of the surface's distance from the start accepted, m
MAX_SURFACE_M = 10.0


class FixedReferenceController(Controller):
    """Conventional impedance with a fixed reference from environment estimates (seed 001 eqs. 17-23, seed 004 eqs. 2-6).

    See the module docstring for the law, the mapping of the papers' symbols and the decisions.
    """

    name: ClassVar[str] = "fixed_reference"
    command_kind: ClassVar[str] = "position"
    signal_names: ClassVar[tuple[str, ...]] = ("e_m", "e_dot_mps", "x_r_m")

    def __init__(self, dt_s: float, *, m: float = 1.0, b: float = 1000.0, k: float = 2.0e4,
                 surface_m: float = 0.0, stiffness_N_per_m: float = math.inf) -> None:
        """Build the controller.

        Args:
            dt_s: control period, s.
            m: target inertia, kg, > 0.
            b: target damping, N s/m, > 0.
            k: target stiffness towards ``x_r``, N/m, > 0 (k = 0 is ``controllers.impedance``'s law).
            surface_m: the estimated surface position from the axis's start, m (D1).
            stiffness_N_per_m: the estimated environment stiffness ``k_e_hat``, N/m, > 0;
                ``inf`` leaves out the ``fd / k_e_hat`` term (D2).

        Raises:
            ValueError: a parameter out of range, naming it, its value and the range.
        """
        super().__init__(dt_s)
        self.k = check_range("k", k, 0.0, math.inf, lo_open=True, hi_open=True,
                             why="a fixed reference acts through k; k = 0 is the 'impedance' controller")
        self.filter = ImpedanceFilter(self.dt_s, m, b, self.k)
        self.m, self.b = self.filter.m, self.filter.b
        self.surface_m = check_range("surface_m", surface_m, -MAX_SURFACE_M, MAX_SURFACE_M)
        self.stiffness_N_per_m = check_range("stiffness_N_per_m", stiffness_N_per_m, 0.0, math.inf, lo_open=True,
                                             why="inf leaves out the fd / k_e term")
        self._compliance = 0.0 if math.isinf(self.stiffness_N_per_m) else 1.0 / self.stiffness_N_per_m
        self.x_r_m = 0.0
        self._x0_m = math.nan  # the position at reset, taken up by the first step (D4)

    def reference_m(self, obs: Observation) -> float:
        """``x_r = x_home + surface_m + fd / k_e_hat`` for this observation, m."""
        return obs.xd_m + self.surface_m + obs.fd_N * self._compliance

    def reset(self, obs: Observation) -> None:
        """Forget the state; the first step starts at rest where the axis is now (D4)."""
        self.filter.reset()
        self.x_r_m = self.reference_m(obs)
        self._x0_m = obs.x_m

    def step(self, obs: Observation) -> Command:
        """Hold ``fd - f`` over this period and command ``x_r + e`` at its end."""
        self.x_r_m = self.reference_m(obs)
        if self._x0_m == self._x0_m:  # the first step after reset (a NaN position starts at e = 0)
            self.filter.e_m = self._x0_m - self.x_r_m
            self._x0_m = math.nan
        e = self.filter.step(obs.fd_N - obs.f_N)
        return Command(x_cmd_m=self.x_r_m + e)

    def signals(self) -> tuple[float, ...]:
        """``(e_m, e_dot_mps, x_r_m)``."""
        return (self.filter.e_m, self.filter.e_dot_mps, self.x_r_m)
