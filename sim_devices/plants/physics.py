"""1-D physics of the default rig: a position-controlled arm axis pressing on an unknown surface.

The default rig is seed 002's experiment: the force axis of an industrial arm under position
control (EtherCAT CSP), a KWR75 force sensor, and an unknown curved surface traversed sideways
at constant feed. Along the force axis ``x`` points into the environment (docs/architecture.md, "Conventions").

- ``PositionAxis``: the arm's inner position loop as the force axis sees it, a pure delay
  followed by a second-order response to the setpoint. The arm is treated as infinitely stiff
  against the contact force (an industrial arm's position loop is orders of magnitude stiffer
  than a foam-cushioned surface), so the contact force never moves the axis.
- Surfaces (``sim_devices.plants.surfaces``, re-exported here): flat, a convex cylindrical bump
  (``ArcSurface``), a sinusoid, ``surface_from_config``.
- ``Environment``: the surface moved under the tool at a constant feed, and a Kelvin-Voigt
  (spring-damper) contact that only pushes.
- ``ForceAxisPlant``: axis + environment, the axis integrated exactly between setpoint changes.
- ``advance_axis``: a ``PositionAxis`` integrated to a time in fixed steps (the worlds' drives).
- ``make_rng``: independent, reproducible random streams per named purpose.

Time is kept in integer nanoseconds internally so that delays and sub-steps land exactly on
the control instants (float sums of 1e-4 drift off 2e-3 and would move a setpoint by a sub-step).
"""
from __future__ import annotations

import hashlib
import math
from collections import deque

import numpy as np

from sim_devices.plants.compiled import MIN_COMPILED_STEPS, axis_steps
from sim_devices.plants.surfaces import (ArcSurface, FlatSurface, SineSurface, StiffnessProfile, Surface, check_number,
                                  surface_from_config)

NS_PER_S = 1_000_000_000
#: coarsest plant sub-step, s: coarser would not resolve a stiff contact or the axis delay
MAX_SUBSTEP_S = 1e-2
#: Taylor terms of the matrix exponential after scaling the norm below 0.25 (error < 1e-20)
_TAYLOR_TERMS = 18
#: step lengths whose discretisation an axis keeps (a rig uses one or two: its device step)
_MAX_CACHED_STEPS = 64


def _expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series (small matrices only).

    Args:
        a: square matrix.

    Returns:
        exp(a), accurate to a few ulps for the well-scaled 2x2/3x3 systems used here.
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


class PositionAxis:
    """The arm's inner position loop seen from the force axis.

    The position follows the setpoint given ``delay_s`` earlier through the unit-gain lag
    ``x'' = wn^2 (r - x) - 2 z wn x'``, integrated exactly (zero-order hold on the delayed
    setpoint, which is piecewise constant), so it is stable and exact for any step size.
    ``bandwidth_hz`` is the -3 dB bandwidth of that lag; ``wn`` is derived from it.

    A setpoint takes effect at the first step that starts at or after ``t_set + delay_s``;
    with the delay and the control period multiples of the step size this is exact.
    """

    def __init__(self, *, bandwidth_hz: float = 30.0, damping_ratio: float = 0.9,
                 delay_s: float = 0.002, x0_m: float = 0.0) -> None:
        """Build an axis at rest at ``x0_m`` with its setpoint there.

        Args:
            bandwidth_hz: -3 dB bandwidth of the position response, Hz, in (0, 1e4].
            damping_ratio: damping ratio of the second-order response, in (0, 10].
            delay_s: pure transport delay of the setpoint (bus cycle + drive), s, in [0, 1].
            x0_m: initial position and setpoint, m.

        Raises:
            ValueError: a parameter is out of range.
        """
        self.bandwidth_hz = check_number("bandwidth_hz", bandwidth_hz, 0.0, 1e4, lo_open=True)
        self.damping_ratio = check_number("damping_ratio", damping_ratio, 0.0, 10.0, lo_open=True)
        self.delay_s = check_number("delay_s", delay_s, 0.0, 1.0)
        x0 = check_number("x0_m", x0_m, -math.inf, math.inf)
        z = self.damping_ratio
        # The -3 dB bandwidth of a unit-gain second-order lag is wn times this factor.
        bw_per_wn = math.sqrt(1.0 - 2.0 * z * z + math.sqrt(4.0 * z**4 - 4.0 * z * z + 2.0))
        #: natural frequency of the lag, rad/s
        self.wn_rad_s = 2.0 * math.pi * self.bandwidth_hz / bw_per_wn
        self._delay_ns = round(self.delay_s * NS_PER_S)
        self._t_ns = 0
        self._x = x0
        self._v = 0.0
        self._target = x0
        self._active_target = x0
        self._pending: deque[tuple[int, float]] = deque()
        self._coeffs: dict[int, tuple[float, float, float, float]] = {}

    @property
    def t_s(self) -> float:
        """Axis time, s (starts at 0)."""
        return self._t_ns / NS_PER_S

    @property
    def x_m(self) -> float:
        """Actual position, m."""
        return self._x

    @property
    def v_mps(self) -> float:
        """Actual velocity, m/s."""
        return self._v

    @property
    def target_m(self) -> float:
        """Latest setpoint given to ``set_target``, m."""
        return self._target

    @property
    def active_target_m(self) -> float:
        """Setpoint the lag is currently following (the delayed one), m."""
        return self._active_target

    def set_target(self, x_m: float) -> None:
        """Give a new position setpoint now; it takes effect ``delay_s`` later.

        Args:
            x_m: position setpoint, m.

        Raises:
            ValueError: ``x_m`` is not a finite number.
        """
        # a float that is finite passes without the full check (called twice per ms in a world)
        x = x_m if type(x_m) is float and x_m - x_m == 0.0 else check_number("x_m", x_m, -math.inf, math.inf)
        self._target = x
        self._pending.append((self._t_ns + self._delay_ns, x))

    def step(self, dt_s: float) -> None:
        """Advance by ``dt_s``.

        Args:
            dt_s: step, s, in (0, 1].

        Raises:
            ValueError: ``dt_s`` is out of range or rounds to 0 ns.
        """
        dt_ns = round(check_number("dt_s", dt_s, 0.0, 1.0, lo_open=True) * NS_PER_S)
        if dt_ns < 1:
            raise ValueError(f"dt_s = {dt_s!r}: expected at least 1 ns")
        self._step_ns(dt_ns)

    def _step_ns(self, dt_ns: int) -> None:
        self._run_until_ns(self._t_ns + dt_ns, dt_ns)

    def _run_until_ns(self, t_to_ns: int, h_ns: int) -> None:
        """Take steps of ``h_ns`` (the last one shorter if needed) up to ``t_to_ns``."""
        # One tight loop per call: the plant takes ~20 sub-steps per control period.
        pending = self._pending
        t, x, v, r = self._t_ns, self._x, self._v, self._active_target
        coeffs = self._coeffs.get(h_ns) or self._discretise(h_ns)
        steps = axis_steps()
        while t < t_to_ns:
            while pending and pending[0][0] <= t:
                r = pending.popleft()[1]
            h = h_ns
            p11, p12, p21, p22 = coeffs
            if t_to_ns - t < h_ns:
                h = t_to_ns - t
                p11, p12, p21, p22 = self._coeffs.get(h) or self._discretise(h)
            elif steps is not None:  # the steps before the next setpoint change (or the end), compiled
                stop = pending[0][0] if pending and pending[0][0] < t_to_ns else t_to_ns
                n = min(-(-(stop - t) // h_ns), (t_to_ns - t) // h_ns)
                if n >= MIN_COMPILED_STEPS:
                    t, x, v = steps(t, n, h_ns, x, v, r, p11, p12, p21, p22)
                    continue
            # Propagating the error x - r (not x) keeps rest at a setpoint and the steady state exact.
            d = x - r
            x = r + (p11 * d + p12 * v)
            v = p21 * d + p22 * v
            t += h
        self._t_ns, self._x, self._v, self._active_target = t, x, v, r

    def _run_exact_ns(self, t_to_ns: int) -> None:
        """Advance to ``t_to_ns`` in one exact step per interval of constant delayed setpoint.

        The lag is linear and driven by a piecewise-constant setpoint, so a step of any length is
        exact: stepping from one setpoint change to the next gives the trajectory of fixed
        sub-steps up to rounding, in a few operations (the world's 1 ms device step is one
        cached step instead of ten sub-steps).
        """
        pending = self._pending
        t, x, v, r = self._t_ns, self._x, self._v, self._active_target
        coeffs = self._coeffs
        while t < t_to_ns:
            while pending and pending[0][0] <= t:
                r = pending.popleft()[1]
            end = pending[0][0] if pending and pending[0][0] < t_to_ns else t_to_ns
            h = end - t
            p11, p12, p21, p22 = coeffs.get(h) or self._discretise(h)
            d = x - r
            x = r + (p11 * d + p12 * v)
            v = p21 * d + p22 * v
            t = end
        self._t_ns, self._x, self._v, self._active_target = t, x, v, r

    def _discretise(self, dt_ns: int) -> tuple[float, float, float, float]:
        wn, z = self.wn_rad_s, self.damping_ratio
        a = np.array([[0.0, 1.0], [-wn * wn, -2.0 * z * wn]])
        e = _expm(a * (dt_ns / NS_PER_S))
        c = (float(e[0, 0]), float(e[0, 1]), float(e[1, 0]), float(e[1, 1]))
        if len(self._coeffs) < _MAX_CACHED_STEPS:  # a caller at arbitrary times must not grow it for ever
            self._coeffs[dt_ns] = c
        return c


def advance_axis(axis: PositionAxis, t_s: float, h_s: float) -> None:
    """Integrate ``axis`` up to ``t_s`` in steps of ``h_s`` (a shorter last one).

    ``PositionAxis`` is exact for any step (zero-order hold on the delayed setpoint); the step
    only places where a delayed setpoint takes effect (the first step starting at or after
    ``t_set + delay_s``).
    """
    # ``axis._t_ns / NS_PER_S`` is ``axis.t_s``; a float step in (0, 1] passes without the full check
    n = round((t_s - axis._t_ns / NS_PER_S) / h_s)
    if n > 0:  # n steps of h_s in one call: the floats of n ``axis.step(h_s)``, checked once
        h_ns = round((h_s if type(h_s) is float and 0.0 < h_s <= 1.0 else
                      check_number("dt_s", h_s, 0.0, 1.0, lo_open=True)) * NS_PER_S)
        if h_ns < 1:
            raise ValueError(f"dt_s = {h_s!r}: expected at least 1 ns")
        axis._run_until_ns(axis._t_ns + n * h_ns, h_ns)
    rest = t_s - axis._t_ns / NS_PER_S
    if rest > 1e-12:
        axis.step(rest)


class Environment:
    """A surface fed under the tool at constant speed, with a spring-damper contact that only pushes.

    ``s(t) = feed * max(0, t - feed_start)``; the contact force is
    ``max(0, k p + c p')`` for penetration ``p = x - x_surface(t) > 0`` and 0 otherwise, so the
    surface never pulls (no adhesion) and the damper cannot make a receding contact pull.
    With a ``stiffness_profile`` the spring is the one under the tool, ``k = k0 * factor(s(t))``
    (a Winkler-like bed: each point of the path has its own compliance), so a tool held still
    while the feed moves it onto a softer spot sees the force drop at once.
    """

    def __init__(self, surface: Surface, *, stiffness_N_per_m: float, damping_Ns_per_m: float = 0.0,
                 feed_m_per_s: float = 0.0, feed_start_s: float = 0.0,
                 stiffness_profile: StiffnessProfile | None = None) -> None:
        """Build an environment around ``surface``.

        Args:
            surface: the surface shape.
            stiffness_N_per_m: contact stiffness, N/m, > 0.
            damping_Ns_per_m: contact damping, N s/m, >= 0.
            feed_m_per_s: traverse speed, m/s (sign gives the direction).
            feed_start_s: time the traverse starts, s, >= 0.
            stiffness_profile: the stiffness relative to ``stiffness_N_per_m`` along ``s``
                (``sim_devices.plants.surfaces``); None is uniform, computed without the factor so a
                run without one is bit-for-bit the same as before profiles existed.

        Raises:
            ValueError: a parameter is out of range, ``surface`` has no ``x_m``/``slope`` or
                ``stiffness_profile`` no ``factor``.
        """
        if not (callable(getattr(surface, "x_m", None)) and callable(getattr(surface, "slope", None))):
            raise ValueError(f"surface = {surface!r}: expected a Surface (x_m(s_m) and slope(s_m))")
        self.surface = surface
        self.stiffness_N_per_m = check_number("stiffness_N_per_m", stiffness_N_per_m, 0.0, math.inf, lo_open=True)
        self.damping_Ns_per_m = check_number("damping_Ns_per_m", damping_Ns_per_m, 0.0, math.inf)
        self.feed_m_per_s = check_number("feed_m_per_s", feed_m_per_s, -math.inf, math.inf)
        self.feed_start_s = check_number("feed_start_s", feed_start_s, 0.0, math.inf)
        if stiffness_profile is not None and not callable(getattr(stiffness_profile, "factor", None)):
            raise ValueError(f"stiffness_profile = {stiffness_profile!r}: expected a StiffnessProfile (factor(s_m))")
        self.stiffness_profile = stiffness_profile

    def s_m(self, t_s: float) -> float:
        """Traverse coordinate at ``t_s``, m."""
        return self.feed_m_per_s * max(0.0, t_s - self.feed_start_s)

    def surface_x_m(self, t_s: float) -> float:
        """Surface position under the tool at ``t_s``, m."""
        return self.surface.x_m(self.s_m(t_s))

    def surface_v_mps(self, t_s: float) -> float:
        """Surface velocity along the force axis under the tool at ``t_s``, m/s."""
        if t_s <= self.feed_start_s or self.feed_m_per_s == 0.0:
            return 0.0
        return self.surface.slope(self.s_m(t_s)) * self.feed_m_per_s

    def stiffness_at_N_per_m(self, t_s: float) -> float:
        """Contact stiffness under the tool at ``t_s``, N/m."""
        if self.stiffness_profile is None:
            return self.stiffness_N_per_m
        return self.stiffness_N_per_m * self.stiffness_profile.factor(self.s_m(t_s))

    def penetration_m(self, t_s: float, x_m: float) -> float:
        """Tool position minus surface position, m (> 0 in contact)."""
        return x_m - self.surface_x_m(t_s)

    def contact_force_N(self, t_s: float, x_m: float, v_mps: float) -> float:
        """Compressive contact force on the tool at ``t_s``, N (always >= 0).

        Args:
            t_s: time, s.
            x_m: tool position, m.
            v_mps: tool velocity, m/s.

        Returns:
            ``max(0, k p + c p')`` in contact, else 0.
        """
        # ``surface_x_m``, ``surface_v_mps`` and ``stiffness_at_N_per_m`` inlined on one ``s``: the same
        # floats, one traverse coordinate instead of three (this runs every device step)
        # ``a if a > 0.0 else 0.0`` is ``max(0.0, a)`` (NaN included) without the builtin call
        feed, start = self.feed_m_per_s, self.feed_start_s
        since = t_s - start
        s = feed * (since if since > 0.0 else 0.0)
        surface = self.surface
        p = x_m - surface.x_m(s)
        if p <= 0.0:
            return 0.0
        p_dot = v_mps - (0.0 if t_s <= start or feed == 0.0 else surface.slope(s) * feed)
        k = self.stiffness_N_per_m if self.stiffness_profile is None else \
            self.stiffness_N_per_m * self.stiffness_profile.factor(s)
        f = k * p + self.damping_Ns_per_m * p_dot
        return f if f > 0.0 else 0.0


class ForceAxisPlant:
    """A ``PositionAxis`` pressing on an ``Environment``.

    The plant's clock is the axis's clock. ``advance(t)`` integrates the axis exactly up to ``t``
    and evaluates the contact there; the same sequence of calls gives the same floats.

    Decisions taken here:

    * The axis is stepped from one change of its delayed setpoint to the next in one exact step
      each (``PositionAxis._run_exact_ns``), not in fixed sub-steps: the lag is linear under a
      piecewise-constant setpoint and the contact force does not act back on the axis (the arm is
      treated as infinitely stiff), so sub-steps changed only the rounding (about 1e-16
      relative) and cost ten times the work at the world's 1 ms step (issue 10, lockstep speed).
    * ``substep_s`` is still checked and kept: it is the resolution the contact model is meant
      for, and a plant whose contact acted back on the axis would have to step at it.
    """

    def __init__(self, axis: PositionAxis, env: Environment, *, substep_s: float = 1e-4) -> None:
        """Couple ``axis`` and ``env``.

        Args:
            axis: the position axis (its current time is the plant's start time).
            env: the environment.
            substep_s: sub-step of the contact model, s, in (0, 1e-2] (see the class docstring).

        Raises:
            ValueError: ``substep_s`` is out of range.
        """
        self.axis = axis
        self.env = env
        self.substep_s = check_number("substep_s", substep_s, 0.0, MAX_SUBSTEP_S, lo_open=True)
        self._substep_ns = max(1, round(self.substep_s * NS_PER_S))
        self._f = env.contact_force_N(axis.t_s, axis.x_m, axis.v_mps)

    @property
    def t_s(self) -> float:
        """Plant time, s."""
        return self.axis.t_s

    @property
    def x_m(self) -> float:
        """Tool position, m."""
        return self.axis.x_m

    @property
    def v_mps(self) -> float:
        """Tool velocity, m/s."""
        return self.axis.v_mps

    @property
    def f_N(self) -> float:
        """True contact force at ``t_s``, N (>= 0)."""
        return self._f

    @property
    def in_contact(self) -> bool:
        """Whether the tool penetrates the surface."""
        return self.env.penetration_m(self.t_s, self.x_m) > 0.0

    @property
    def surface_x_m(self) -> float:
        """Surface position under the tool now, m."""
        return self.env.surface_x_m(self.t_s)

    def set_target(self, x_m: float) -> None:
        """Give the axis a position setpoint now (see ``PositionAxis.set_target``)."""
        self.axis.set_target(x_m)

    def advance(self, t_to_s: float) -> None:
        """Integrate up to ``t_to_s``.

        Args:
            t_to_s: time to advance to, s, not before ``t_s``.

        Raises:
            ValueError: ``t_to_s`` is not finite or lies in the past.
        """
        # a finite float passes without the full check (twice per ms in a world)
        ok = type(t_to_s) is float and t_to_s - t_to_s == 0.0
        t_to_ns = round((t_to_s if ok else check_number("t_to_s", t_to_s, -math.inf, math.inf)) * NS_PER_S)
        axis = self.axis
        if t_to_ns < axis._t_ns:
            raise ValueError(f"t_to_s = {t_to_s!r}: expected a time not before the plant time {self.t_s!r} s")
        axis._run_exact_ns(t_to_ns)
        self._f = self.env.contact_force_N(axis._t_ns / NS_PER_S, axis._x, axis._v)


def make_rng(seed: int, stream: str) -> np.random.Generator:
    """An independent, reproducible random generator for one named purpose.

    The stream name is hashed with BLAKE2b (stable across runs and Python versions, unlike
    ``hash()``) into the spawn key of a ``SeedSequence`` built from ``seed``, so streams with
    different names never overlap and adding a stream does not shift the others.

    Args:
        seed: run seed, an int >= 0.
        stream: purpose, e.g. ``"ft_noise"``; non-empty.

    Returns:
        A PCG64 ``numpy.random.Generator``.

    Raises:
        ValueError: ``seed`` is not a non-negative int or ``stream`` is not a non-empty str.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed = {seed!r}: expected an int >= 0")
    if not isinstance(stream, str) or not stream:
        raise ValueError(f"stream = {stream!r}: expected a non-empty name")
    digest = hashlib.blake2b(stream.encode("utf-8"), digest_size=16).digest()
    key = tuple(int.from_bytes(digest[i:i + 4], "little") for i in range(0, 16, 4))
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(int(seed), spawn_key=key)))


__all__ = ["ArcSurface", "Environment", "FlatSurface", "ForceAxisPlant", "PositionAxis", "SineSurface", "Surface",
           "advance_axis", "make_rng", "surface_from_config"]
