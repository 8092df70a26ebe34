"""The EtherCAT twin's CSP motion layer between the target the master sends and the demand the
drive follows: the software position limits (0x607D) and the speed limit (0x6080).

Decisions taken here:

* The entries' values are used as they are, without ``int()``: every value the dictionary holds
  for these objects is an int (``build_od``'s, or ``struct.unpack``'s in ``sdo_write``), and the
  call cost 3 of the ~60 Python-level operations per cycle (issue 18, lockstep speed).
"""
from __future__ import annotations

import math

import drivers.profiles.cia402 as p402
from sim_devices.twins.ethercat.object_dictionary import Entry

_copysign = math.copysign


class CspLimits:
    """The drive's own limits on the CSP target, read from its object dictionary every cycle."""

    def __init__(self, od: dict[tuple[int, int], Entry]) -> None:
        # the entries read 1000 times a second, held directly (sdo_write changes an entry's value
        # in place, never the entry)
        self._limit_lo_entry = od[(p402.OBJ_SOFTWARE_POSITION_LIMIT, 1)]
        self._limit_hi_entry = od[(p402.OBJ_SOFTWARE_POSITION_LIMIT, 2)]
        self._max_speed_entry = od[(p402.OBJ_MAX_MOTOR_SPEED, 0)]
        # the last demand let through and its time (None: the speed limit starts afresh)
        self._prev_target: int | None = None
        self._prev_t_s = 0.0
        self.limited = False  # a limit of the drive's own clamped the target this cycle

    def restart(self, t_s: float) -> None:
        """The drive stopped following: when it is enabled again its speed limit starts afresh."""
        self._prev_target, self._prev_t_s = None, t_s

    def limit_demand(self, target: int, t_s: float) -> int:
        """The target as the drive lets it through.

        Position (0x607D): a target outside the software limits is clamped to them and sets
        internal limit (bit 11), as drives do. Speed (0x6080): the demand moves toward the target at
        most 0x6080 counts/s per SYNC0 cycle, a drive's profile generator limiting velocity, without
        bit 11. Decided so because the speed a drive sees depends on when the master's frames
        arrive: a simulated world that stalls and catches up (or a master without distributed
        clocks) delivers several setpoints in one cycle, a jump no runaway made; limiting the
        demand keeps the drive within 0x6080 either way, and the following error (0x6065) still
        trips if the command runs away for real.
        """
        lo: int = self._limit_lo_entry.value  # type: ignore[assignment]  # ints (module docstring)
        hi: int = self._limit_hi_entry.value  # type: ignore[assignment]
        if lo < hi and not lo <= target <= hi:
            target, self.limited = min(max(target, lo), hi), True
        vmax: int = self._max_speed_entry.value  # type: ignore[assignment]
        prev = self._prev_target
        if vmax > 0 and prev is not None and target != prev:
            dt_s = t_s - self._prev_t_s
            if dt_s < 1e-4:  # as max(dt_s, 1e-4), NaN included
                dt_s = 1e-4
            step = vmax * dt_s
            if abs(target - prev) > step:
                target = round(prev + _copysign(step, target - prev))
        self._prev_target, self._prev_t_s = target, t_s
        return target
