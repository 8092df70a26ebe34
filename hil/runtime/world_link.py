"""The loop's two hooks into a simulated world: the true contact force it records beside the
measured one, and the lockstep step after each tick. On hardware there is neither.

A hook that raises means the simulated world broke: the loop stops as for a device (a ``world``
fault), and the hooks are not called again in this run.
"""
from __future__ import annotations

import math
from collections.abc import Callable

#: the loop's fault entry for the world: (t, the error)
OnWorldFault = Callable[[float, Exception], None]


class WorldLink:
    """``f_true`` and ``after_tick`` of a simulated rig, each guarded.

    Args:
        f_true: the plant's true contact force now, N (None: not simulated, recorded as NaN).
        after_tick: called with the next tick's time, s, once a tick is done (lockstep), or None.
        on_fault: called with ``(t, err)`` when a hook raises.

    Attributes:
        ok: neither hook has raised.
    """

    def __init__(self, f_true: Callable[[], float] | None, after_tick: Callable[[float], None] | None,
                 on_fault: OnWorldFault) -> None:
        self._f_true = f_true
        self._after_tick = after_tick
        self._on_fault = on_fault
        self.ok = True

    @property
    def simulated(self) -> bool:
        """There is a true contact force to record (a simulated world)."""
        return self._f_true is not None

    @property
    def steps(self) -> bool:
        """There is a world to step after each tick (lockstep)."""
        return self._after_tick is not None

    def f_true_N(self, t: float) -> float:
        """The true contact force, N, or NaN (no world, or it broke)."""
        if self._f_true is None or not self.ok:
            return math.nan
        try:
            return self._f_true()
        except Exception as err:  # noqa: BLE001
            self.ok = False
            self._on_fault(t, err)
            return math.nan

    def after_tick(self, t: float, t_next_s: float) -> None:
        """The tick at ``t`` is done: step the world to ``t_next_s`` (lockstep)."""
        if self._after_tick is None:
            return
        try:
            self._after_tick(t_next_s)
        except Exception as err:  # noqa: BLE001 - the simulated world broke: stop as for a device
            self._on_fault(t, err)
            self.ok = False
