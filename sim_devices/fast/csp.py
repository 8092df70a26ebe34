"""A CSP drive on EtherCAT as a fast twin: the target in encoder counts, the drive's own limits, no process image.

The wire path (``drivers.ethercat.drive`` against ``sim_devices.twins.ethercat.slave``): the driver
packs the controlword and the target in counts into the RxPDO and sends the frame; the slave's
next SYNC0 cycle takes the target through its software position limits (0x607D) and speed limit
(0x6080) as the demand the axis follows, and latches the position actual in counts into the TxPDO
that the driver's next read collects. The world (``WorldBase._csp_sync``) sets
``position_actual_m``, calls ``cycle`` and hands ``position_demand_m`` to its axis; this model
offers the same three names, so every world that drives a CSP axis runs it unchanged.

Kept: the target rounded to whole counts (``round(x * counts_per_m)``, the driver's), the actual
position latched in whole counts at each cycle and read back as counts / counts_per_m, the timing
(a target written at one tick takes effect at the next cycle; the position read is the one the
last cycle latched: a command is read back two ticks later, as on the wire), the limits 0x607D
(clamped) and 0x6080 (the demand moves at most that many counts/s per cycle) as the driver writes
them from the rig's limits, and holding the actual position while not enabled.

Dropped: the CiA 402 state machine and its statusword (the fast drive is OPERATION ENABLED from
``enable`` to ``disable``), the EtherCAT AL states, working counters and the SM watchdog, SDO, the
following-error fault (0x8611) and the quick-stop ramp (a quick stop holds the position at once),
and every fault of the wire twin.
"""
from __future__ import annotations

import math


class FastCspDrive:
    """The drive side the world steps, and the target and position the runtime's fast device uses.

    Attributes:
        position_actual_m: set by the world before each ``cycle``, m.
        position_demand_m: what the axis follows after a ``cycle``, m.
        enabled: following targets (between ``enable`` and ``disable``).
        target_counts: the newest target written, counts (None: none yet, hold).
        actual_counts: the position latched at the last cycle, counts.
    """

    def __init__(self, counts_per_m: float) -> None:
        """Args:
            counts_per_m: encoder counts per metre (the device's setting).

        Raises:
            ValueError: not a finite positive number.
        """
        if not (math.isfinite(counts_per_m) and counts_per_m > 0):
            raise ValueError(f"counts_per_m = {counts_per_m!r}: expected a finite number > 0")
        self.counts_per_m = float(counts_per_m)
        self.position_actual_m = 0.0
        self.position_demand_m = 0.0
        self.enabled = False
        self.target_counts: int | None = None
        self.actual_counts = 0
        self._lo: int | None = None
        self._hi: int | None = None
        self._vmax = 0  # counts/s, 0: no speed limit (0x6080 unwritten)
        self._prev: int | None = None
        self._t_prev = 0.0

    def set_limits(self, x_min_m: float, x_max_m: float, max_speed_m_per_s: float) -> None:
        """The limits the driver writes at bring-up (0x607D:1/2, 0x6080), in counts as it rounds them."""
        c = self.counts_per_m
        self._lo, self._hi = math.floor(x_min_m * c), math.ceil(x_max_m * c)
        self._vmax = math.ceil(max_speed_m_per_s * c)

    def enable(self) -> None:
        """OPERATION ENABLED, holding where the axis stands until the first target."""
        self.enabled = True
        self.target_counts = None
        self._prev = None
        # the walk to OPERATION ENABLED ends with the position read: the axis as it stands now
        self.actual_counts = round(self.position_actual_m * self.counts_per_m)

    def disable(self) -> None:
        """Power stage off: the axis holds where it is."""
        self.enabled = False
        self.target_counts = None

    def cycle(self, t_s: float) -> None:
        """One SYNC0 period at world time ``t_s``: the newest target becomes the demand, the actual is latched."""
        target = self.target_counts
        if not self.enabled or target is None:
            self.position_demand_m = self.position_actual_m
            self._prev = None  # enabled again, the speed limit starts afresh (the wire twin's rule)
        else:
            lo, hi = self._lo, self._hi
            if lo is not None and hi is not None and lo < hi and not lo <= target <= hi:
                target = min(max(target, lo), hi)
            prev, vmax = self._prev, self._vmax
            if vmax > 0 and prev is not None and target != prev:
                step = vmax * max(t_s - self._t_prev, 1e-4)
                if abs(target - prev) > step:
                    target = round(prev + math.copysign(step, target - prev))
            self._prev, self._t_prev = target, t_s
            self.position_demand_m = target / self.counts_per_m
        self.actual_counts = round(self.position_actual_m * self.counts_per_m)
