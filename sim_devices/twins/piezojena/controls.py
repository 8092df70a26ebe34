"""The piezo amplifier twin's test-only controls (the ``sim_`` prefix: a driver never has them),
a mixin of ``sim_devices.twins.piezojena.twin.PiezoJenaTwin``, whose state they set: a hung
amplifier, raised error bits (raw, OVL, UDL) and their clearing, an unplugged actuator, raw
bytes toward the driver. What the amplifier then answers is the twin's.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any


class TwinControls:
    """``sim_silent``, ``sim_error``, ``sim_overload``, ``sim_underload``, ``sim_clear_errors``,
    ``sim_unplug``, ``sim_inject`` over the twin's channels (``_ch``), dialect (``_d``) and writer."""

    _silent: bool
    _ch: list[Any]
    _d: Any
    channel: int

    if TYPE_CHECKING:  # the twin's own; not defined here, so they never shadow the twin's bases
        def _report_errors(self) -> None: ...
        def _check_open(self) -> None: ...
        def _write(self, data: bytes) -> None: ...

    def sim_silent(self) -> None:
        """From now on answer nothing and report nothing (the amplifier hangs)."""
        self._silent = True

    def sim_error(self, bits: int) -> None:
        """Raise raw error bits of the dialect's word on the stage channel.

        Raises:
            ValueError: bits that are not a 16-bit word other than 0.
        """
        if isinstance(bits, bool) or not isinstance(bits, int) or not 0 < bits <= 0xFFFF:
            raise ValueError(f"bits = {bits!r}: expected error bits in [0x0001, 0xFFFF]")
        self._ch[self.channel].forced |= bits
        self._report_errors()

    def sim_overload(self) -> None:
        """Raise OVL (the loop saturated above its range) on the stage channel."""
        self.sim_error(self._d.ovl)

    def sim_underload(self) -> None:
        """Raise UDL (the loop saturated below its range) on the stage channel."""
        self.sim_error(self._d.udl)

    def sim_clear_errors(self) -> None:
        """Drop the error bits raised by ``sim_error`` / ``sim_overload`` / ``sim_underload``."""
        self._ch[self.channel].forced = 0
        self._report_errors()

    def sim_unplug(self) -> None:
        """Unplug the stage channel's actuator: no voltage, no measuring system, the error reported."""
        ch = self._ch[self.channel]
        ch.plugged = False
        ch.closed = False
        self._report_errors()

    def sim_inject(self, raw: bytes) -> None:
        """Write raw bytes (garbage, partial lines) toward the driver now."""
        self._check_open()
        self._write(bytes(raw))
