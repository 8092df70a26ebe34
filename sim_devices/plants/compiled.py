"""The plants' compiled inner loops: numba when chosen and installed, else the Python they replace.

``backend()`` names the backend of this process (``"python"`` or ``"numba"``), chosen once from
the environment variable ``HIL_PLANT_BACKEND``; a recording names it (``hil.telemetry.provenance``),
since a rerun repeats a run bit for bit only on the backend it ran on. ``axis_steps()`` is the one
compiled kernel: ``n`` fixed steps of a ``PositionAxis`` (``sim_devices.plants.physics``) under one
held setpoint, or None on the Python backend (the caller then runs its own loop).

Decisions taken here:

* ``HIL_PLANT_BACKEND`` is ``python`` (the default), ``numba`` or ``auto`` (numba when it can be
  imported). The default is Python because compiling does not pay on these plants (measured on
  the 2-core VM under load from other work, so noisy): the shipped rigs' axis delays lie on the
  1 ms device grid, so each device step is one exact axis step of four multiplications
  (``sim_devices.worlds.base.axis_substep_s``) and the kernel is never called (a numba call with
  seven floats costs 0.44 µs, the Python step 0.27 µs); with a delay off the grid (ten 0.1 ms
  sub-steps per device step, the kernel running five at a time) a 1 ms advance of one axis went
  from 4.49 to 4.25 µs, while importing numba and loading the cached kernel costs ~1.4 s per
  process. The pure-Python gains are kept on both backends (``advance_axis`` runs its steps in
  one call; ``Environment.contact_force_N`` computes the traverse coordinate once).
* ``numba`` asked for but not importable is an error naming the variable, not a silent fallback:
  the recording would otherwise name a backend that did not run.
* The kernel is compiled with ``cache=True`` (a compile costs more than a 4 s lockstep run spends
  in its plants; the cache lives in ``__pycache__``) and without ``fastmath``: LLVM then keeps
  IEEE order and does not fuse multiply-adds, so both backends give the same floats for the same steps
  (``tests/test_plant_backend.py`` checks it when numba is installed; seed 004 with its axis delay
  moved off the grid recorded the same /telemetry bytes on both).
* ``piezo_steps()``: seed 003's ``PiezoProbePlant.step`` loop (ten 10 µs sub-steps per 0.1 ms
  period) compiled, on the numba backend only; compiled lazily, so only a process with a piezo
  plant pays for it. It passes two float64 vectors, not twenty floats (unboxing dominated: 6.7 µs
  a step that way against 2.0-2.2 µs with vectors, the Python loop 7.7-10 µs; measured on the
  loaded 2-core VM, noisy). It pays in a process only after ~0.8 s of numba import and cache
  load, i.e. beyond ~150 000 periods (15 s simulated at 10 kHz), so the default stays Python.
* numba is not in the ``[test]`` extra: it adds numba and llvmlite (a 3.8 MB wheel and ~210 MB
  installed, together) to every CI install for a path no shipped rig takes; its tests skip, saying why, when it is absent, and the
  ``[fast]`` extra installs it.
"""
from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

#: the environment variable that chooses the backend, and its values
ENV = "HIL_PLANT_BACKEND"
CHOICES = ("python", "numba", "auto")
#: fewer fixed steps than this are run in Python even on the numba backend (the call costs more)
MIN_COMPILED_STEPS = 4

_CHOSEN: list[tuple[str, Callable[..., tuple[int, float, float]] | None]] = []


def _choose() -> tuple[str, Callable[..., tuple[int, float, float]] | None]:
    """The backend and its kernel, from ``HIL_PLANT_BACKEND`` (once per process).

    Raises:
        ValueError: the variable holds something else than ``CHOICES``.
        RuntimeError: ``numba`` is asked for and cannot be imported.
    """
    if _CHOSEN:
        return _CHOSEN[0]
    want = os.environ.get(ENV, "python").strip().lower() or "python"
    if want not in CHOICES:
        raise ValueError(f"{ENV} = {want!r}: expected one of {', '.join(CHOICES)}")
    kernel = None
    if want != "python":
        try:
            kernel = _compile()
        except ImportError as err:
            if want == "numba":
                raise RuntimeError(f"{ENV} = numba: numba cannot be imported ({err}); install the extra "
                                   f"(pip install -e '.[fast]') or set {ENV}=python") from err
    _CHOSEN.append(("numba" if kernel is not None else "python", kernel))
    return _CHOSEN[0]


def backend() -> str:
    """``"python"`` or ``"numba"``: what the plants of this process run on.

    Raises:
        ValueError: ``HIL_PLANT_BACKEND`` holds an unknown value.
        RuntimeError: ``numba`` is asked for and cannot be imported.
    """
    return _choose()[0]


def axis_steps() -> Callable[..., tuple[int, float, float]] | None:
    """The compiled ``steps(t_ns, n, h_ns, x, v, r, p11, p12, p21, p22) -> (t_ns, x, v)``, or None
    on the Python backend (see ``python_axis_steps`` for what it computes).

    Raises:
        ValueError: ``HIL_PLANT_BACKEND`` holds an unknown value.
        RuntimeError: ``numba`` is asked for and cannot be imported.
    """
    return _choose()[1]


def python_axis_steps(t_ns: int, n: int, h_ns: int, x: float, v: float, r: float, p11: float, p12: float,
                      p21: float, p22: float) -> tuple[int, float, float]:
    """``n`` steps of ``h_ns`` ns of the lag ``x'' = wn^2 (r - x) - 2 z wn x'`` under the held
    setpoint ``r`` (m), from position ``x`` (m) and velocity ``v`` (m/s), with the step's exact
    discretisation ``p11 .. p22``; the error ``x - r`` is propagated (``PositionAxis``'s form).

    Returns:
        The time (ns), position (m) and velocity (m/s) after the steps.
    """
    for _ in range(n):
        d = x - r
        x = r + (p11 * d + p12 * v)
        v = p21 * d + p22 * v
    return t_ns + n * h_ns, x, v


#: ``python_piezo_steps``' parameter vector: what ``PiezoProbePlant.step`` holds for a period
PIEZO_PARAMS = ("target", "h", "dmax", "k_m", "d_m", "m_m", "k_e", "d_e", "x_e", "w2_s", "c_s", "pull_off")
#: its state vector, read and written in place (in contact: 1.0 or 0.0)
PIEZO_STATE = ("sp", "xs", "vs", "xp", "vp", "contact", "f_e")


def python_piezo_steps(n: int, p: Any, s: Any, events: Any) -> int:
    """``n`` sub-steps of ``sim_devices.plants.piezo.PiezoProbePlant.step``'s loop, the same
    operations in the same order (that module's docstring says what they model), on the parameters
    ``p`` (``PIEZO_PARAMS``) from the state ``s`` (``PIEZO_STATE``, updated in place).

    Vectors, not arguments, because a numba call's cost is mostly unboxing: with twenty floats
    passed and eight returned the compiled step cost 6.7 µs against the Python loop's 10.2; with
    two float64 arrays, 2.0-2.2 µs (measured on the 2-core VM under load from other work, noisy).
    ``min``/``max`` are written as the comparisons Python's builtins make (the first argument
    unless the second is strictly past it), so a compiled copy picks the same float, signed zeros
    included. The tension at each contact break goes into ``events`` (at least ``n`` long).

    Returns:
        How many contact breaks were written to ``events``.
    """
    target, h, dmax, k_m, d_m, m_m = p[0], p[1], p[2], p[3], p[4], p[5]
    k_e, d_e, x_e, w2_s, c_s, pull_off = p[6], p[7], p[8], p[9], p[10], p[11]
    sp, xs, vs, xp, vp = s[0], s[1], s[2], s[3], s[4]
    contact = s[5] != 0.0
    f_e = 0.0
    n_events = 0
    for _ in range(n):
        d = target - sp
        if -dmax > d:  # noqa: PLR1730 - the comparisons, not the builtins (docstring)
            d = -dmax
        if dmax < d:  # noqa: PLR1730
            d = dmax
        sp += d
        if not contact and xp >= x_e:
            contact = True
        if contact:
            f_e = k_e * (xp - x_e) + d_e * vp
            if f_e <= -pull_off:
                events[n_events] = f_e
                n_events += 1
                contact = False
                f_e = 0.0
        else:
            f_e = 0.0
        a_s = w2_s * (sp - xs) - c_s * vs
        a_p = (k_m * (xs - xp) + d_m * (vs - vp) - f_e) / m_m
        vs += h * a_s
        vp += h * a_p
        xs += h * vs
        xp += h * vp
    s[0], s[1], s[2], s[3], s[4] = sp, xs, vs, xp, vp
    s[5] = 1.0 if contact else 0.0
    s[6] = f_e
    return n_events


#: the compiled piezo step per backend name (a test may switch the backend within a process)
_PIEZO: dict[str, Callable[[int, Any, Any, Any], int] | None] = {}


def piezo_steps() -> Callable[[int, Any, Any, Any], int] | None:
    """``python_piezo_steps`` compiled on the numba backend (compiled at the first call of a
    process, from the disk cache after the first), or None on the Python backend.

    Raises:
        ValueError: ``HIL_PLANT_BACKEND`` holds an unknown value.
        RuntimeError: ``numba`` is asked for and cannot be imported.
    """
    name = backend()
    if name not in _PIEZO:
        kernel = None
        if name != "python":
            import numba  # the backend is numba only when it imported (``_choose``)

            kernel = numba.njit(cache=True, fastmath=False, nogil=False)(python_piezo_steps)
        _PIEZO[name] = kernel
    return _PIEZO[name]


def _compile() -> Callable[..., tuple[int, float, float]]:
    """``python_axis_steps`` compiled by numba (cached on disk).

    Raises:
        ImportError: numba is not installed or does not load.
    """
    import numba

    return numba.njit(cache=True, fastmath=False, nogil=False)(python_axis_steps)


__all__ = ["CHOICES", "ENV", "MIN_COMPILED_STEPS", "PIEZO_PARAMS", "PIEZO_STATE", "axis_steps", "backend", "piezo_steps",
           "python_axis_steps", "python_piezo_steps"]
