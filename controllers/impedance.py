"""Conventional position-based impedance control, and the impedance filter it is built on.

The law (shared sign convention: ``x`` into the environment, ``f >= 0`` compressive)::

    m e'' + b e' + k e = fd - f          x_cmd = x_r + e

so a force below the desired one drives the tool further into the surface. With ``k = 0``
("modified impedance") the reference ``x_r`` is the position at ``reset`` and the offset ``e``
integrates the force error until ``f = fd`` for any environment stiffness; with ``k > 0`` the
reference is ``obs.xd_m`` and the steady force against a spring environment of stiffness
``k_e`` with surface at ``x_e`` is ``k_e (fd + k (x_r - x_e)) / (k + k_e)`` (it tracks ``fd``
only if ``x_r`` happens to be at ``x_e + fd / k_e``).

How the papers' symbols map onto this convention:

- seed 000 (Jung, Hsia, Bonitz), eqs. 8-13: ``E = x_e - x`` (their x points away from the
  surface side they subtract from), eq. 9 ``m E'' + b E' + k E - f_e + f_d = 0``; with
  ``e = -E`` that is ``m e'' + b e' + k e = f_d - f_e``, and eq. 13 is our ``k = 0`` case with
  the environment position estimate as the reference (the reset position here).
- seed 004 eqs. 2-6: ``m x'' + b x' + k (x - x_r) = f_d - f_e`` with ``x`` the compliant
  trajectory sent to the inner position loop: the same signs as ours with ``x = x_r + e``;
  it differentiates ``x`` rather than ``e``, which is identical for a constant reference
  and, for a moving ``x_r``, we keep the reference's own motion out of the filter (seed 002 eq. 1
  form) so a reference trajectory is followed without an impedance lag.
- seed 002 eq. 3: ``m e'' + b e' + k e = f - f_d`` with the z axis pointing away from the
  surface (z-up), ``e = x - x_d``: ``e_002 = -e`` here.

Discretisation: exact zero-order hold. The force error sampled at step ``k`` is held over the
coming period and the filter state is propagated with ``exp(A dt)``; the command is the offset
at the end of that period (the position the inner loop should reach next). Exact ZOH keeps the
filter's poles at ``exp(p dt)``, so it is stable for every ``dt`` when ``b > 0`` (semi-implicit
Euler would need ``2 b dt / m + k dt^2 / m < 4``; forward Euler is unstable for ``k = 0`` once
``b dt / m > 2`` and inaccurate well before). ``b = 0`` leaves poles on the unit circle
(``|z| = 1`` for every ``dt``: an undamped filter) and is rejected.
"""
from __future__ import annotations

import math
from typing import ClassVar

import numpy as np

from controllers.base import Command, Controller, Observation, check_range

#: Taylor terms of the matrix exponential after scaling the norm below 0.25 (error < 1e-20)
_TAYLOR_TERMS = 18


def _expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series (small matrices only).

    Args:
        a: square matrix.

    Returns:
        exp(a).
    """
    norm = float(np.abs(a).sum(axis=1).max())
    squarings = max(0, math.ceil(math.log2(norm / 0.25))) if norm > 0.25 else 0
    scaled = a / (2.0**squarings)
    result = np.eye(a.shape[0])
    term = np.eye(a.shape[0])
    for n in range(1, _TAYLOR_TERMS):
        term = term @ scaled / n
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


class ImpedanceFilter:
    """``m e'' + b e' + k e = u`` discretised by exact zero-order hold at period ``dt_s``.

    State ``(e, e')``; ``step(u)`` holds ``u`` over one period and returns the new ``e``.
    """

    def __init__(self, dt_s: float, m: float, b: float, k: float) -> None:
        """Discretise the filter for ``dt_s``.

        Args:
            dt_s: period, s.
            m: target inertia, kg, > 0.
            b: target damping, N s/m, > 0 (see the module docstring for b = 0).
            k: target stiffness, N/m, >= 0.

        Raises:
            ValueError: a parameter is out of range or the discretised filter is not stable.
        """
        self.m = check_range("m", m, 0.0, math.inf, lo_open=True, hi_open=True)
        self.b = check_range("b", b, 0.0, math.inf, hi_open=True)
        self.k = check_range("k", k, 0.0, math.inf, hi_open=True)
        self.dt_s = check_range("dt_s", dt_s, 1e-6, 1.0)
        if self.b <= 0.0:
            raise ValueError(
                f"parameter b = {b!r}: the discretised impedance filter is stable only for b > 0 "
                f"(its poles exp(p*dt_s) lie on the unit circle when b = 0, for any dt_s = {dt_s!r})")
        aug = np.zeros((3, 3))
        aug[0, 1] = 1.0
        aug[1, 0] = -self.k / self.m
        aug[1, 1] = -self.b / self.m
        aug[1, 2] = 1.0 / self.m
        ex = _expm(aug * self.dt_s)
        self._p11, self._p12 = float(ex[0, 0]), float(ex[0, 1])
        self._p21, self._p22 = float(ex[1, 0]), float(ex[1, 1])
        self._g1, self._g2 = float(ex[0, 2]), float(ex[1, 2])
        self.e_m = 0.0
        self.e_dot_mps = 0.0

    @property
    def coefficients(self) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
        """``(Phi row 0, Phi row 1, Gamma)`` of ``[e, e']_{k+1} = Phi [e, e']_k + Gamma u_k``."""
        return (self._p11, self._p12), (self._p21, self._p22), (self._g1, self._g2)

    def reset(self) -> None:
        """Zero the state."""
        self.e_m = 0.0
        self.e_dot_mps = 0.0

    def step(self, u_N: float) -> float:
        """Hold ``u_N`` over one period; return the offset at its end, m."""
        e, v = self.e_m, self.e_dot_mps
        self.e_m = self._p11 * e + self._p12 * v + self._g1 * u_N
        self.e_dot_mps = self._p21 * e + self._p22 * v + self._g2 * u_N
        return self.e_m


class ImpedanceController(Controller):
    """Position-based impedance control (conventional baseline; ``k = 0`` is seed 000's modified impedance).

    ``m e'' + b e' + k e = fd - f``, ``x_cmd = x_r + e``; ``x_r`` is the position at
    ``reset`` when ``k = 0`` and ``obs.xd_m`` when ``k > 0``. Exact zero-order-hold
    discretisation (module docstring). Signals: offset ``e_m``, its rate ``e_dot_mps``, and the
    reference ``x_r_m``.
    """

    name = "impedance"
    command_kind = "position"
    signal_names = ("e_m", "e_dot_mps", "x_r_m")

    def __init__(self, dt_s: float, *, m: float = 1.0, b: float = 200.0, k: float = 0.0) -> None:
        """Build the controller (state is set by ``reset``).

        Args:
            dt_s: control period, s.
            m: target inertia, kg, > 0.
            b: target damping, N s/m, > 0.
            k: target stiffness, N/m, >= 0.

        Raises:
            ValueError: a parameter is out of range or the discretised filter is unstable.
        """
        super().__init__(dt_s)
        self.filter = ImpedanceFilter(self.dt_s, m, b, k)
        self.m, self.b, self.k = self.filter.m, self.filter.b, self.filter.k
        self._x_r = 0.0

    def reset(self, obs: Observation) -> None:
        """Zero the offset and take the reference from ``obs`` (``x_m`` if k = 0, else ``xd_m``)."""
        self.filter.reset()
        self._x_r = obs.x_m if self.k == 0.0 else obs.xd_m

    def step(self, obs: Observation) -> Command:
        """Hold ``fd - f`` over this period and command ``x_r + e`` at its end."""
        if self.k > 0.0:
            self._x_r = obs.xd_m
        e = self.filter.step(obs.fd_N - obs.f_N)
        return Command(x_cmd_m=self._x_r + e)

    def signals(self) -> tuple[float, ...]:
        """``(e_m, e_dot_mps, x_r_m)``."""
        return (self.filter.e_m, self.filter.e_dot_mps, self._x_r)


# ------------------------------------------------------------------------------------------------
# Impedance control with a fixed reference from estimates of the environment: the papers' own baseline.
#
# Seed 001 (Sec. 3.1-3.2) and seed 004 (Sec. II) both argue for their methods against the same
# conventional law: a position-based impedance with a stiffness ``k > 0`` towards a reference
# position the user computes from what is known of the environment, a surface position
# ``x_e_hat`` and a stiffness ``k_e_hat``. This module is that law. (The k = 0 impedance of
# ``controllers.impedance``, which integrates the force error, is neither paper's comparison.)
#
# The law (shared sign convention: ``x`` into the environment, ``f >= 0`` compressive)::
#
#     m e'' + b e' + k e = fd - f                  (001 eq. 17 with x_dc -> e; 004 eq. 2)
#     x_r = x_home + surface_m + fd / k_e_hat      (001 eq. 22; 004 eq. 6's x_r = x'_e, see D2)
#     x_cmd = x_r + e
#
# Against a spring ``f = k_e (x - x_e)`` the steady force error is (001 eq. 21, 004 eq. 6)::
#
#     fd - f = k (fd + k_e x_e - k_e x_r) / (k + k_e)
#
# zero only when ``x_r = x_e + fd / k_e`` (001 eq. 22); with estimates off by ``dx_e`` and
# ``dk_e`` it is 001 eq. 23's error, and on a target moving by ``delta`` it falls by
# ``k k_e delta / (k + k_e)`` (004's "force tracking error will occur").
#
# Symbols: 001 writes ``X_dc = X_d - X_c`` and ``E = F_d - F_c``; its steady state (eq. 19)
# ``E = k_d (x_d - x_c)`` gives eq. 21 only with the offset read as ``x_c - x_d`` (derived here by
# solving eqs. 19-20: the sign as printed gives a different, non-matching expression), so its
# ``x_dc`` is our ``e = x_cmd - x_r`` and its ``k_d`` our ``k``. 004's ``x`` is the commanded
# trajectory (``x_d = x``, eq. 2) and ``x_r`` its reference: the same as ours.
#
# Decisions taken here (the papers are silent or ambiguous):
#
# * D1 Reference frame: ``surface_m`` is the estimated surface position measured from the
#   axis's start (``obs.xd_m``, the home position the runtime passes every step), so a rig
#   writes its estimate as it writes ``start_gap_m``. The estimates are parameters, never read
#   from the scenario: a lab knows the surface only as well as it measured it.
# * D2 The ``fd / k_e_hat`` term: 004 eq. 6 replaces ``x_r`` by the estimate ``x'_e`` alone and
#   then says force tracking is exact for a constant ``delta x_e``; with ``x_r = x'_e`` eq. 6's
#   steady state is ``f = k_e (fd + k delta x_e) / (k + k_e)``, not ``fd``, even with
#   ``delta x_e = 0``. Exact tracking needs ``x_r = x_e + fd / k_e`` (001 eq. 22, the same law),
#   so both rigs use it; ``stiffness_N_per_m = inf`` drops the term (004 eq. 6 as printed).
# * D3 Filter form: the reference's motion (``fd`` ramps move ``x_r``) is kept out of the
#   filter (001 eq. 17 filters ``x_dc``, not ``x``); for 004's eq. 2, which filters ``x``, the
#   two differ only while ``fd`` changes.
# * D4 Start, bumpless: the first step after ``reset`` sets ``e`` so that ``x_cmd`` starts at the
#   position measured at ``reset`` (at rest), so a start or a pen-down from a lift does not jump
#   to ``x_r``. It is the first step's reference, not the reset's: the runtime restarts a
#   controller after a lift with ``xd_m`` = the lifted position, while every step has the home
#   position (``hil.runtime.loop``, ``_lift_requests``). The filter then carries the
#   tool to ``x_r`` with its own poles (``k / b``: 20 s^-1 with seed 001's gains), slowing as it
#   nears it, which is a soft touch-down when ``x_r`` is only ``fd / k_e_hat`` past the surface.
# * D5 Discretisation: ``controllers.impedance.ImpedanceFilter`` (exact zero-order hold).
#
# Signals: ``e_m``, ``e_dot_mps`` (the filter's state) and ``x_r_m`` (the reference).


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
