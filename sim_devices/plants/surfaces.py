"""Surfaces along the force axis, as functions of the traverse coordinate ``s`` (m).

``x`` points into the environment (docs/architecture.md, "Conventions"), so a surface "coming toward the tool" has
a smaller ``x``. Each surface gives ``x_m(s)`` and ``slope(s)`` (dx/ds, which the contact damper
needs for the surface's own velocity). ``surface_from_config`` builds one from a rig config table
with strict validation.

The surface's compliance may vary along the traverse too: a ``StiffnessProfile`` gives the
contact stiffness relative to the scenario's figure (``UniformStiffness``, ``SineStiffness``,
``KnotStiffness``; ``stiffness_profile_from_config``). With ``k_e(s)`` the depth that carries
``fd`` is ``fd / k_e(s)``, so the tool must move at ``feed * (slope + fd * d(1/k_e)/ds)`` and a
conventional impedance's error ``b * v`` gains a term proportional to ``fd`` (issue 10).

Decisions taken here (assumed; no reference file covers a surface's compliance):

* A profile gives a *relative* factor ``r(s) > 0`` on the scenario's ``stiffness_N_per_m``, so a
  rig keeps one stiffness figure (the one its arithmetic is written beside) and the profile only
  says how it varies; no profile means r = 1, computed without the factor
  (``physics.Environment``), so existing runs stay bit-for-bit the same.
* The contact damping does not follow the stiffness: the foam's damper is a separate, assumed
  figure, and tying it to ``k(s)`` would add a second assumption.
* The stiffness is the local one under the tool (a Winkler-like bed), read at the traverse
  coordinate; a sheet's load spreading is the rig's business (its profile's wavelength).
* "compliance_sine" is a sine in ``1 / k_e`` (issue 19, seed 002's mm reading), with the same
  keys as "sine" so a rig switches form by its shape alone; its ``amplitude`` is the compliance's.
* A sine surface's ``phase_rad`` defaults to 0, so existing rigs are the same surface.
* "knots" interpolates linearly between knots and holds the end values outside them (a measured
  profile's ends are the last thing known); "sine" keeps ``1 + a > 0`` by ``a < 1``.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Protocol

import numpy as np


def check_number(name: str, value: object, lo: float, hi: float, *, lo_open: bool = False,
           hi_open: bool = False, expected: str = "") -> float:
    """Return ``value`` as a float or raise ``ValueError`` naming it, its value and the range.

    Args:
        name: parameter or config key name used in the message.
        value: the value to check; bools are rejected although Python treats them as ints.
        lo: lower limit.
        hi: upper limit (may be ``math.inf``).
        lo_open: exclude ``lo``.
        hi_open: exclude ``hi``.
        expected: extra words for the message.

    Returns:
        The value as a float.

    Raises:
        ValueError: not a finite number in the range.
    """
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f"{name} = {value!r}: expected a number")
    v = float(value)
    ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
    if not ok:
        rng = f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
        extra = f" ({expected})" if expected else ""
        raise ValueError(f"{name} = {value!r}: expected a finite value in {rng}{extra}")
    return v



def shaped_table(name: str, d: object, shapes: Mapping[str, tuple[tuple[str, ...], tuple[str, ...]]],
                 expected: str) -> tuple[str, dict[str, object]]:
    """A ``{ shape = ..., <that shape's keys> }`` config table: its shape and keyword arguments.

    Args:
        name: the table's key, for messages (``surface``, ``stiffness_profile``).
        d: the table.
        shapes: shape -> (required keys, optional keys).
        expected: what a table looks like, for the message when ``d`` is not one.

    Raises:
        ValueError: ``<name>.<key> = <value>: expected ...`` for a missing or unknown shape or key.
    """
    if not isinstance(d, Mapping):
        raise ValueError(f"{name} = {d!r}: expected {expected}")
    shape = d.get("shape")
    if shape not in shapes:
        raise ValueError(f"{name}.shape = {shape!r}: expected one of {', '.join(map(repr, shapes))}")
    required, optional = shapes[shape]
    allowed = ("shape", *required, *optional)
    for key in d:
        if key not in allowed:
            raise ValueError(f"{name}.{key} = {d[key]!r}: expected one of {', '.join(allowed)} "
                             f"(unknown key for shape {shape!r})")
    for key in required:
        if key not in d:
            raise ValueError(f"{name}.{key} = (missing): expected it for shape {shape!r}")
    return str(shape), {k: d[k] for k in (*required, *optional) if k in d}


class Surface(Protocol):
    """A surface along the force axis as a function of the traverse coordinate."""

    def x_m(self, s_m: float) -> float:
        """Surface position along the force axis at traverse coordinate ``s_m``, m."""
        ...

    def slope(self, s_m: float) -> float:
        """d x_surface / d s at ``s_m`` (dimensionless)."""
        ...


class FlatSurface:
    """A plane at ``x_m`` along the force axis."""

    def __init__(self, x_m: float = 0.0) -> None:
        """Build a plane.

        Args:
            x_m: surface position, m.

        Raises:
            ValueError: not a finite number.
        """
        self.x0_m = check_number("x_m", x_m, -math.inf, math.inf)

    def x_m(self, s_m: float) -> float:
        """Surface position, m (the same everywhere)."""
        return self.x0_m

    def slope(self, s_m: float) -> float:
        """Zero."""
        return 0.0


class ArcSurface:
    """A convex cylindrical bump of radius ``radius_m`` whose apex is at (``apex_s_m``, ``apex_x_m``).

    The surface comes toward the tool (smaller x) up to the apex, then recedes:
    ``x = apex_x + R - sqrt(R^2 - (s - apex_s)^2)`` for ``|s - apex_s| <= half_width_m``. Outside
    the bump the surface stays at the bump's edge depth (a cylinder segment lying on a plate),
    which leaves a slope kink there; ``half_width_m`` defaults to the radius (a half cylinder,
    whose slope is vertical at the edge, so traverse well inside it).
    """

    def __init__(self, radius_m: float, *, apex_s_m: float = 0.0, apex_x_m: float = 0.0,
                 half_width_m: float | None = None) -> None:
        """Build a bump.

        Args:
            radius_m: cylinder radius, m, > 0.
            apex_s_m: traverse coordinate of the apex, m.
            apex_x_m: force-axis position of the apex, m.
            half_width_m: half chord of the bump, m, in (0, radius_m]; default radius_m.

        Raises:
            ValueError: a parameter is out of range.
        """
        self.radius_m = check_number("radius_m", radius_m, 0.0, math.inf, lo_open=True)
        self.apex_s_m = check_number("apex_s_m", apex_s_m, -math.inf, math.inf)
        self.apex_x_m = check_number("apex_x_m", apex_x_m, -math.inf, math.inf)
        hw = self.radius_m if half_width_m is None else half_width_m
        self.half_width_m = check_number("half_width_m", hw, 0.0, self.radius_m, lo_open=True,
                                   expected="at most radius_m")

    def x_m(self, s_m: float) -> float:
        """Surface position at ``s_m``, m."""
        # the conditionals are max/min's own choices, NaN included (max(a, b) is b if b > a else a):
        # the same floats without the builtin calls, twice per world step (issue 18)
        hw = self.half_width_m
        ds = s_m - self.apex_s_m
        ds = ds if ds < hw else hw
        ds = ds if ds > -hw else -hw
        r = self.radius_m
        q = r * r - ds * ds
        # R - sqrt(R^2 - ds^2) written without the cancellation near the apex
        return self.apex_x_m + ds * ds / (r + math.sqrt(q if q > 0.0 else 0.0))

    def slope(self, s_m: float) -> float:
        """d x / d s at ``s_m``; 0 outside the bump, +-inf at the edge of a half cylinder."""
        ds = s_m - self.apex_s_m
        if abs(ds) > self.half_width_m:
            return 0.0
        q = self.radius_m**2 - ds * ds
        root = math.sqrt(q if q > 0.0 else 0.0)
        return ds / root if root > 0.0 else math.copysign(math.inf, ds)


class SineSurface:
    """``x = mean_x + amplitude * sin(2 pi s / wavelength + phase)``."""

    def __init__(self, amplitude_m: float, wavelength_m: float, *, mean_x_m: float = 0.0,
                 phase_rad: float = 0.0) -> None:
        """Build a sinusoid.

        Args:
            amplitude_m: amplitude, m, >= 0.
            wavelength_m: wavelength along the traverse, m, > 0.
            mean_x_m: mean position, m.
            phase_rad: phase at s = 0, rad (issue 19: a path that starts elsewhere on the wave
                than at a zero crossing, without shifting the path by hand).

        Raises:
            ValueError: a parameter is out of range.
        """
        self.amplitude_m = check_number("amplitude_m", amplitude_m, 0.0, math.inf)
        self.wavelength_m = check_number("wavelength_m", wavelength_m, 0.0, math.inf, lo_open=True)
        self.mean_x_m = check_number("mean_x_m", mean_x_m, -math.inf, math.inf)
        self.phase_rad = check_number("phase_rad", phase_rad, -math.inf, math.inf)

    def x_m(self, s_m: float) -> float:
        """Surface position at ``s_m``, m."""
        return self.mean_x_m + self.amplitude_m * math.sin(2.0 * math.pi * s_m / self.wavelength_m + self.phase_rad)

    def slope(self, s_m: float) -> float:
        """d x / d s at ``s_m``."""
        k = 2.0 * math.pi / self.wavelength_m
        return self.amplitude_m * k * math.cos(k * s_m + self.phase_rad)


#: config keys per shape: (required, optional)
_SHAPE_KEYS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "flat": ((), ("x_m",)),
    "arc": (("radius_m",), ("apex_s_m", "apex_x_m", "half_width_m")),
    "sine": (("amplitude_m", "wavelength_m"), ("mean_x_m", "phase_rad")),
}


def surface_from_config(d: Mapping[str, object]) -> Surface:
    """Build a surface from a rig config table, e.g. ``{shape = "arc", radius_m = 0.1}``.

    Args:
        d: mapping with ``shape`` ("flat" | "arc" | "sine") and that shape's keys:
            flat: ``x_m`` (default 0); arc: ``radius_m``, ``apex_s_m``, ``apex_x_m`` (default 0),
            ``half_width_m`` (default radius_m); sine: ``amplitude_m``, ``wavelength_m``,
            ``mean_x_m`` (default 0), ``phase_rad`` (default 0).

    Returns:
        The surface.

    Raises:
        ValueError: not a mapping, unknown or missing shape or key, or a bad value; the message
            names the key, the value and what was expected.
    """
    shape, kwargs = shaped_table("surface", d, _SHAPE_KEYS, 'a table with a \'shape\' key')
    try:
        if shape == "flat":
            return FlatSurface(**kwargs)  # type: ignore[arg-type]
        if shape == "arc":
            return ArcSurface(**kwargs)  # type: ignore[arg-type]
        return SineSurface(**kwargs)  # type: ignore[arg-type]
    except ValueError as err:
        raise ValueError(f"surface.{err}") from None


# --------------------------------------------------- contact stiffness along the traverse (issue 10)


class StiffnessProfile(Protocol):
    """Relative contact stiffness along the traverse: ``k_e(s) = stiffness_N_per_m * factor(s)``."""

    def factor(self, s_m: float) -> float:
        """Stiffness at traverse coordinate ``s_m`` relative to the scenario's figure (> 0)."""
        ...


class UniformStiffness:
    """The same stiffness everywhere (factor 1)."""

    def factor(self, s_m: float) -> float:
        """One."""
        return 1.0


class SineStiffness:
    """``factor(s) = 1 + amplitude * sin(2 pi s / wavelength + phase)``."""

    def __init__(self, amplitude: float, wavelength_m: float, *, phase_rad: float = 0.0) -> None:
        """Build a sinusoidal variation.

        Args:
            amplitude: relative amplitude, in [0, 1) so the stiffness stays positive.
            wavelength_m: wavelength along the traverse, m, > 0.
            phase_rad: phase at s = 0, rad.

        Raises:
            ValueError: a parameter is out of range.
        """
        self.amplitude = check_number("amplitude", amplitude, 0.0, 1.0, hi_open=True,
                                      expected="a relative variation; 1 would reach zero stiffness")
        self.wavelength_m = check_number("wavelength_m", wavelength_m, 0.0, math.inf, lo_open=True, hi_open=True)
        self.phase_rad = check_number("phase_rad", phase_rad, -math.inf, math.inf)

    def factor(self, s_m: float) -> float:
        """Relative stiffness at ``s_m``."""
        return 1.0 + self.amplitude * math.sin(2.0 * math.pi * s_m / self.wavelength_m + self.phase_rad)


class ComplianceSineStiffness:
    """A sine in the compliance: ``1 / k_e(s) = (1 + amplitude * sin(2 pi s / wavelength + phase)) / k_0``.

    So ``factor(s) = 1 / (1 + amplitude * sin(...))``. The tool's depth under ``fd`` is
    ``fd / k_e(s)``, so a sine in the compliance is a sine in that depth (issue 19: the form a
    foam's varying thickness or density gives, read in the depth the tool must follow), where a
    sine in the stiffness (``SineStiffness``) is one only to first order in the amplitude.
    """

    def __init__(self, amplitude: float, wavelength_m: float, *, phase_rad: float = 0.0) -> None:
        """Build the profile.

        Args:
            amplitude: relative amplitude of the compliance, in [0, 1) so it stays positive.
            wavelength_m: wavelength along the traverse, m, > 0.
            phase_rad: phase at s = 0, rad.

        Raises:
            ValueError: a parameter is out of range.
        """
        self.amplitude = check_number("amplitude", amplitude, 0.0, 1.0, hi_open=True,
                                      expected="a relative variation of the compliance; 1 would reach zero compliance")
        self.wavelength_m = check_number("wavelength_m", wavelength_m, 0.0, math.inf, lo_open=True, hi_open=True)
        self.phase_rad = check_number("phase_rad", phase_rad, -math.inf, math.inf)

    def factor(self, s_m: float) -> float:
        """Relative stiffness at ``s_m``: the inverse of the relative compliance."""
        return 1.0 / (1.0 + self.amplitude * math.sin(2.0 * math.pi * s_m / self.wavelength_m + self.phase_rad))


class KnotStiffness:
    """A piecewise-linear factor through knots ``(s_m[i], factor[i])``, held beyond the end knots."""

    def __init__(self, s_m: list[float] | tuple[float, ...], factor: list[float] | tuple[float, ...]) -> None:
        """Build the profile.

        Args:
            s_m: knot positions along the traverse, m, strictly increasing, at least two.
            factor: relative stiffness at each knot, each in (0, 1e3].

        Raises:
            ValueError: the lists are not lists of numbers, differ in length, have fewer than two
                knots, are not increasing, or a factor is out of range.
        """
        for name, seq in (("s_m", s_m), ("factor", factor)):
            if not isinstance(seq, (list, tuple)) or len(seq) < 2:
                raise ValueError(f"{name} = {seq!r}: expected a list of at least two numbers")
        if len(s_m) != len(factor):
            raise ValueError(f"factor = {list(factor)!r}: expected one value per knot of s_m ({len(s_m)} knots)")
        self.s_m = _numbers("s_m", s_m, -math.inf, math.inf, lo_open=False, what="finite positions, m")
        self.factors = _numbers("factor", factor, 0.0, 1e3, lo_open=True, what="relative stiffnesses in (0, 1e3]")
        for i in range(1, len(self.s_m)):
            if not self.s_m[i] > self.s_m[i - 1]:
                raise ValueError(f"s_m = {list(s_m)!r}: expected strictly increasing knot positions "
                                 f"(s_m[{i}] = {self.s_m[i]!r} is not after s_m[{i - 1}] = {self.s_m[i - 1]!r})")

    def factor(self, s_m: float) -> float:
        """Relative stiffness at ``s_m`` (linear between knots, the end value outside)."""
        return float(np.interp(s_m, self.s_m, self.factors))


def _numbers(name: str, seq: list[float] | tuple[float, ...], lo: float, hi: float, *, lo_open: bool,
             what: str) -> tuple[float, ...]:
    """``seq`` as floats, or a ``ValueError`` naming the list ``name`` (a config key) and its bad entry."""
    out: list[float] = []
    for i, v in enumerate(seq):
        try:
            out.append(check_number(f"{name}[{i}]", v, lo, hi, lo_open=lo_open))
        except ValueError as err:
            raise ValueError(f"{name} = {list(seq)!r}: expected {what} ({err})") from None
    return tuple(out)


class HeldStiffness:
    """A profile held at its value at ``end_m`` beyond it (the feed has stopped there)."""

    def __init__(self, profile: StiffnessProfile, end_m: float) -> None:
        """Wrap ``profile``.

        Args:
            profile: the profile.
            end_m: the traverse's end, m.
        """
        self.profile = profile
        self.end_m = check_number("end_m", end_m, -math.inf, math.inf)

    def factor(self, s_m: float) -> float:
        """The profile's factor at ``min(s_m, end_m)``."""
        return self.profile.factor(min(s_m, self.end_m))


#: config keys per stiffness-profile shape: (required, optional)
_PROFILE_KEYS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "uniform": ((), ()),
    "sine": (("amplitude", "wavelength_m"), ("phase_rad",)),
    "knots": (("s_m", "factor"), ()),
    "compliance_sine": (("amplitude", "wavelength_m"), ("phase_rad",)),
}


def stiffness_profile_from_config(d: Mapping[str, object]) -> StiffnessProfile:
    """Build a stiffness profile from a rig config table.

    ``{ shape = "sine", amplitude = 0.3, wavelength_m = 0.02 }`` or
    ``{ shape = "knots", s_m = [0.0, 0.02, 0.04], factor = [1.0, 0.7, 1.0] }`` or
    ``{ shape = "compliance_sine", amplitude = 0.1, wavelength_m = 0.2 }`` (a sine in ``1 / k_e``) or
    ``{ shape = "uniform" }``; the factor multiplies the scenario's ``stiffness_N_per_m``.

    Args:
        d: mapping with ``shape`` and that shape's keys: sine: ``amplitude`` (relative, [0, 1)),
            ``wavelength_m``, ``phase_rad`` (default 0); knots: ``s_m`` (increasing, m) and
            ``factor`` (> 0, one per knot).

    Returns:
        The profile.

    Raises:
        ValueError: not a mapping, unknown or missing shape or key, or a bad value; the message
            reads ``stiffness_profile.<key> = <value>: expected ...``.
    """
    shape, kwargs = shaped_table("stiffness_profile", d, _PROFILE_KEYS,
                                 'a table such as { shape = "sine", amplitude = 0.3, wavelength_m = 0.02 }')
    try:
        if shape == "uniform":
            return UniformStiffness()
        if shape == "sine":
            return SineStiffness(**kwargs)  # type: ignore[arg-type]
        if shape == "compliance_sine":
            return ComplianceSineStiffness(**kwargs)  # type: ignore[arg-type]
        return KnotStiffness(**kwargs)  # type: ignore[arg-type]
    except ValueError as err:
        raise ValueError(f"stiffness_profile.{err}") from None
