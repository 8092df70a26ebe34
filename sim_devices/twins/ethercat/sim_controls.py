"""The EtherCAT twin's test controls (``sim_`` methods, which drivers never have) and its snapshot.

A mixin of ``CspSlaveTwin`` (``sim_devices.twins.ethercat.slave``), split off along the seam between
the drive and what a test does to it, as the CANopen twin's ``sim_controls`` is.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import drivers.profiles.cia402 as p402
from sim_devices.twins.cia402_machine import Cia402Device


@dataclass(frozen=True, slots=True)
class TwinState:
    """A snapshot of the twin for tests (``CspSlaveTwin.sim_state``)."""

    al_state: int  # with the error flag 0x10
    al_status: int
    cia402_state: p402.State
    error_code: int
    controlword: int
    target_counts: int
    mode_of_operation: int
    connected: bool


class CspSimControls:
    """The ``sim_`` controls of ``CspSlaveTwin`` (its attributes, set by its ``__init__``)."""

    device: Cia402Device
    _sim_following_error: bool
    _sim_internal_limit: bool
    _connected: bool
    _target_counts: int
    al_status: Any  # (AL status with the error flag, AL status code), the twin's property

    def _update_flags(self) -> None:
        raise NotImplementedError

    def _mode(self) -> int:
        raise NotImplementedError

    def sim_inject_fault(self, code: int) -> None:
        """Make the drive fault on its next cycle with ``code`` in 0x603F.

        Args:
            code: A non-zero u16 CiA 402 error code.

        Raises:
            ValueError: If the code is not a non-zero u16.
        """
        self.device.sim_inject_fault(code)

    def sim_quick_stop(self) -> None:
        """The drive's quick-stop input trips: OPERATION ENABLED -> QUICK STOP ACTIVE on the next
        cycle (transition 11), then on to SWITCH ON DISABLED as option code 0x605A says. No fault."""
        self.device.sim_quick_stop()

    def sim_drop_enable(self) -> None:
        """The enable (or STO) input drops: the power stage goes off and the drive falls to SWITCH ON
        DISABLED on the next cycle without a fault, as a drive does when its enable is removed."""
        self.device.sim_drop_enable()

    def sim_following_error(self, on: bool = True) -> None:
        """Set (or clear) statusword bit 13, following error, without faulting: a drive whose
        following-error reaction is configured as a warning.

        Raises:
            ValueError: If ``on`` is not a bool.
        """
        self._sim_following_error = _flag(on)
        self._update_flags()

    def sim_internal_limit(self, on: bool = True) -> None:
        """Set (or clear) statusword bit 11, internal limit active: a limit inside the drive clamps
        the command.

        Raises:
            ValueError: If ``on`` is not a bool.
        """
        self._sim_internal_limit = _flag(on)
        self._update_flags()

    def sim_disconnect(self) -> None:
        """Cut the slave off the line: frames no longer reach it (working counter drops)."""
        self._connected = False

    def sim_reconnect(self) -> None:
        """Put the slave back on the line."""
        self._connected = True

    @property
    def sim_state(self) -> TwinState:
        """Snapshot of AL and CiA 402 state, error code and the last applied outputs."""
        al_state, al_status = self.al_status
        return TwinState(
            al_state=al_state,
            al_status=al_status,
            cia402_state=self.device.state,
            error_code=self.device.error_code,
            controlword=self.device.controlword,
            target_counts=self._target_counts,
            mode_of_operation=self._mode(),
            connected=self._connected,
        )


def _flag(on: object) -> bool:
    if not isinstance(on, bool):
        raise ValueError(f"on = {on!r}: expected True or False")
    return on
