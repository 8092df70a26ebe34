"""The CANopen twin's watchdogs on its master: SYNC monitoring, the heartbeat consumer, and 0x6007's reaction.

What the master writes at bring-up is what the twin does (issue 17, item 13):

* 0x1006 communication cycle period (µs): SYNC monitoring is on while it is non-zero; no SYNC for
  the window (below) is a lost master. 0 (the power-up value) means the drive does not use SYNC and
  does not monitor it.
* 0x1016:01 heartbeat consumer: (producer node id << 16) | time in ms. Monitoring starts with the
  first heartbeat received from that node after the write (CiA 301 7.2.8.3.2.2); none for the
  consumer time after the last one is a lost master. 0 in either field switches it off.
* 0x6007 abort connection option code: 0 no action, 1 fault (0x8130), 2 disable voltage, 3 quick
  stop; other values are refused with SDO abort 0x06090030 (value range).

Decisions taken here (the twin's, not the standard's):

* The SYNC window is the longer of the twin's ``sync_timeout_s`` and ``SYNC_LOSS_PERIODS`` (1.5)
  times 0x1006, so it follows what the master writes (issue 21): CiA 301 defines no SYNC-timeout
  object a master could write, and 1.5 communication cycle periods is the rule of CANopenNode, the
  open CANopen stack many drives' firmware is built on. The floor (0.1 s by default) is the twin's
  tolerance of a loaded host; without the factor, a rig cycling slower than the floor (0x1006 up
  to 1 s is a valid ``sync_period_s``) had its drive stopped between two SYNCs every cycle.
* One loss is reacted to once: the watchdog latches until a SYNC or a heartbeat arrives again.
* With options 2 and 3 the twin sends EMCY 0x8130 (the drive tells why it stopped, the error
  register's communication bit set) without entering FAULT; with 1 the fault sends it.
* A lost master sends no more SYNCs, so the twin steps its CiA 402 machine itself each world step
  while the loss lasts (``step(None)``), as a drive's own cycle does: a quick stop ramps and ends.
"""
from __future__ import annotations

import drivers.cia402.protocol as cop

ABORT_RANGE = 0x06090030
SYNC_LOSS_PERIODS = 1.5  # the window in communication cycle periods, when longer than the floor (module docstring)


class MasterWatchdog:
    """SYNC and heartbeat-consumer monitoring of one drive's master, as the master configured it."""

    def __init__(self, sync_timeout_s: float) -> None:
        """Power-up: nothing monitored until the master writes 0x1006 / 0x1016.

        Args:
            sync_timeout_s: The SYNC window's floor: no SYNC for this long, or for ``SYNC_LOSS_PERIODS``
                x 0x1006 when that is longer, is a lost master, s.
        """
        self._cycle_us = 0
        self.sync_timeout_s = float(sync_timeout_s)
        self.trips: list[str] = []  #: losses reacted to (for tests)
        self.reset()

    def reset(self) -> None:
        """Power-up values (an NMT reset of communication or node restores them)."""
        self.cycle_us = 0
        self.producer = 0
        self.consumer_s = 0.0
        self.option = 1
        self._last_sync_s: float | None = None
        self._last_hb_s: float | None = None
        self.lost: str | None = None  # why, while the loss lasts

    def written(self, index: int, subindex: int, value: int) -> None:
        """The master wrote ``value`` to ``index:subindex``.

        Raises:
            ValueError: A 0x6007 value this drive does not serve (the twin answers SDO abort 0x06090030).
        """
        if index == cop.OBJ_COMM_CYCLE_PERIOD:
            self.cycle_us = value
        elif index == cop.OBJ_HEARTBEAT_CONSUMER and subindex == 1:
            producer, ms = cop.decode_heartbeat_consumer_entry(value)
            self.producer, self.consumer_s = (producer, ms / 1000.0) if producer and ms else (0, 0.0)
            self._last_hb_s = None  # monitoring starts at the next heartbeat of that node
        elif index == cop.OBJ_ABORT_CONNECTION_OPTION:
            if value not in cop.ABORT_CONNECTION_OPTIONS:
                raise ValueError(f"0x6007 = {value}: expected one of {sorted(cop.ABORT_CONNECTION_OPTIONS)}")
            self.option = value

    def heard(self, cob: int, t_s: float) -> None:
        """A frame with ``cob`` arrived at ``t_s`` (SYNCs count only while OPERATIONAL: ``synced``)."""
        if self.producer and cob == cop.COB_HEARTBEAT + self.producer:
            self._last_hb_s = t_s
            self.lost = None

    def synced(self, t_s: float) -> None:
        """A SYNC was handled at ``t_s``."""
        self._last_sync_s = t_s
        self.lost = None

    @property
    def sync_window_s(self) -> float:
        """No SYNC for this long, with 0x1006 set, is a lost master, s (module docstring)."""
        return self._sync_window_s

    @property
    def cycle_us(self) -> int:
        """0x1006 as written, µs (0: SYNC not monitored)."""
        return self._cycle_us

    @cycle_us.setter
    def cycle_us(self, value: int) -> None:
        self._cycle_us = value
        self._form_window()

    @property
    def sync_timeout_s(self) -> float:
        """The SYNC window's floor, s."""
        return self._sync_timeout_s

    @sync_timeout_s.setter
    def sync_timeout_s(self, value: float) -> None:
        self._sync_timeout_s = value
        self._form_window()

    def _form_window(self) -> None:
        # formed at each write of its terms, not at every world step's check
        self._sync_window_s = max(self._sync_timeout_s, SYNC_LOSS_PERIODS * self._cycle_us * 1e-6)

    def check(self, t_s: float) -> str | None:
        """A new loss at ``t_s`` (its reason, once), or None."""
        if self.lost is not None:
            return None
        why = None
        if self.cycle_us and self._last_sync_s is not None and t_s - self._last_sync_s > self._sync_window_s:
            why = f"no SYNC for {t_s - self._last_sync_s:.3f} s (> {self.sync_window_s:g} s, 0x1006 = {self.cycle_us} µs)"
        elif self.consumer_s and self._last_hb_s is not None and t_s - self._last_hb_s > self.consumer_s:
            why = (f"no heartbeat of node {self.producer} for {t_s - self._last_hb_s:.3f} s "
                   f"(> the consumer time {self.consumer_s * 1000:.0f} ms of 0x1016)")
        if why is not None:
            self.lost = why
            self.trips.append(why)
        return why
