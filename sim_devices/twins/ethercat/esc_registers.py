"""The EtherCAT twin's ESC registers: the watchdogs and the distributed-clock registers a master writes.

Split out of ``sim_devices.twins.ethercat.slave`` (the drive's application layer) along the chip's
own seam: these are the EtherCAT slave controller's registers, written by FPWR, not CoE objects.

Decisions taken here (the twin's):

* The SM watchdog is register 0x0420 in units of 0x0400's divider (what pysoem's ``set_watchdog``
  writes): the twin's ``watchdog_s`` is only its power-up value, and 0 switches it off. 0x0410 (PDI
  watchdog) is stored and has no effect here.
* Distributed clocks (issue 21): SAFE-OP -> OP in CSP is refused with 0x0030 (invalid DC SYNC
  configuration, SOEM's ``ec_ALstatuscodelist``; Beckhoff's SSC returns it when the sync unit is not
  set up as the drive needs) unless 0x0981 has the cyclic unit and SYNC0 active (0x03, what SOEM's
  ``ecx_dcsync0(act=TRUE)`` writes), and with 0x0036 when SYNC0 is active with a cycle time (0x09A0)
  of 0. The twin is stepped by the simulation, not by SYNC0 edges: the cycle time is checked, not
  used. The DC registers keep their values across AL states, as an ESC's do.
"""
from __future__ import annotations

from drivers.ethercat import protocol as ecat

#: address -> width, bytes
DC_REGISTERS = {ecat.ESC_REG_DC_ACTIVATION: 1, ecat.ESC_REG_DC_START0: 8, ecat.ESC_REG_DC_SYNC0_CYCLE: 4,
                ecat.ESC_REG_DC_SYNC1_CYCLE: 4}
WATCHDOG_REGISTERS = (0x0400, 0x0410, 0x0420)  # divider, PDI watchdog, process-data (SM) watchdog: 2 bytes each


class EscRegisters:
    """The registers as last written, with the SM watchdog time and the DC check they decide."""

    def __init__(self, watchdog_s: float) -> None:
        """Power-up values: divider 2498 (100 µs units), 0x0420 from ``watchdog_s``, DC off.

        Args:
            watchdog_s: The SM watchdog's power-up time, s (> 0).
        """
        self.watchdog_s = float(watchdog_s)
        #: address -> value (0x0981 DC activation, 0x0990 SYNC0 start, 0x09A0/0x09A4 cycle times, ns)
        self.values = {0x0400: 2498, 0x0410: 1000, 0x0420: round(self.watchdog_s / 100e-6),
                       **{reg: 0 for reg in DC_REGISTERS}}

    def write(self, address: int, data: bytes) -> int:
        """An FPWR: 0, or 1 for a register (or width) the twin does not serve (nothing written).

        The SM watchdog time becomes 0x0420 x the divider's unit (40 ns x (0x0400 + 2)); 0 switches it off.
        """
        if len(data) != DC_REGISTERS.get(address, 2 if address in WATCHDOG_REGISTERS else -1):
            return 1
        self.values[address] = int.from_bytes(data, "little")
        if address not in DC_REGISTERS:
            self.watchdog_s = self.values[0x0420] * 40e-9 * (self.values[0x0400] + 2)
        return 0

    def dc_refusal(self) -> int:
        """The AL status code OP in CSP is refused with for the DC registers, or 0 (module docstring)."""
        if self.values[ecat.ESC_REG_DC_ACTIVATION] & ecat.DC_ACTIVATION_SYNC0 != ecat.DC_ACTIVATION_SYNC0:
            return ecat.AL_STATUS_INVALID_DC_SYNC
        return 0 if self.values[ecat.ESC_REG_DC_SYNC0_CYCLE] else ecat.AL_STATUS_DC_SYNC0_CYCLE_TIME
