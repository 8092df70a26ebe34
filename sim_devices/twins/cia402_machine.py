"""The device side of the CiA 402 power state machine, written once for every simulated drive.

A plain class, stepped once per cycle with the controlword the drive received (an EtherCAT
RxPDO, a CANopen RPDO applied on SYNC). It owns the state, the error code and the statusword; the
motion layer of a twin reads ``power_on`` / ``follows`` / ``quick_stopping`` to decide what the
motor does and tells the machine what it saw (``target_reached``, ``internal_limit``,
``following_error``, ``fault(code)``). Tables come from ``drivers.profiles.cia402`` (the shared
protocol module, pinned by the standard's values); the logic here is the device's own.

Decisions taken here (the twin's, not the standard's):

* Automatic transitions (1, 14, and 12 with quick stop option codes 1-4) take one cycle each and
  take precedence over a command received in the same cycle: a drive finishes what it does
  before it looks at the controlword.
* QUICK STOP ACTIVE lasts ``quick_stop_s`` before the automatic 12 with option codes 1-4 (the
  ramp the motor decelerates on); with option code 0 ("disable drive") it ends at the next cycle.
  Option codes 5-8 stay until disable voltage (12) or enable operation (16).
* A fault reset (the 0 -> 1 edge of bit 7) acts only when no fault is still present
  (``sim_refuse_reset``: the cause persists, the drive stays in FAULT, as a real one does).
* The quick-stop input (``sim_quick_stop``) from OPERATION ENABLED is transition 11; from any
  other state with voltage it disables at once (the drive cannot ramp what is not running).
  A dropped enable (``sim_drop_enable``, STO) goes to SWITCH ON DISABLED from any state with
  voltage, without a fault.
* Statusword: the state bits, bit 4 voltage enabled in every state with the power stage supplied
  (READY TO SWITCH ON, SWITCHED ON, OPERATION ENABLED, QUICK STOP ACTIVE), bit 9 remote always,
  bit 10 target reached, bit 11 internal limit, bit 12 drive follows the command (CSx, in
  OPERATION ENABLED only, and only while a cyclic synchronous mode is selected: ``mode_selected``,
  which the twin sets from 0x6061; with no mode a drive follows nothing, issue 21), bit 13 following error (set while the motion layer says so, and kept
  in FAULT when the fault was a following error 0x8611).
* A cycle without a controlword (``step(None, t_s)``: the bus delivered no command, e.g. an
  EtherCAT slave outside OP) runs the automatic transitions and the pending ``sim_`` events but
  decodes no command; the fault-reset edge is then judged against the last controlword received.
* ``communication_lost(code)`` is the drive's reaction to its master going away (the twin decides
  when): with the power stage on, fault with ``code`` (13); from READY TO SWITCH ON or SWITCHED ON,
  fall back to SWITCH ON DISABLED (7, 10) without a fault, since nothing moves there; otherwise
  nothing.
* The statusword's state bits with remote (9) and voltage enabled (4) are one table per state
  (``_BASE_WORD``), and ``step`` looks the command's transition up itself before calling
  ``_command``: the words and the transitions taken are the ones before, with fewer Python calls
  per cycle (issue 18, lockstep speed; pinned bit for bit by tests/test_cia402_speed.py).
"""
from __future__ import annotations

import math

import drivers.profiles.cia402 as p402
from drivers.profiles.cia402 import Command, State

FOLLOWING_ERROR_CODE = 0x8611
_POWER_ON = frozenset({State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE})
_VOLTAGE = frozenset({State.READY_TO_SWITCH_ON, State.SWITCHED_ON, State.OPERATION_ENABLED,
                      State.QUICK_STOP_ACTIVE})
#: per state: its state bits, remote (bit 9) and, with the power stage supplied, voltage enabled (bit 4)
_BASE_WORD: dict[State, int] = {
    state: p402.statusword_for(state) | p402.SW_REMOTE | (p402.SW_VOLTAGE_ENABLED if state in _VOLTAGE else 0)
    for state in State
}
_OPERATION_ENABLED = State.OPERATION_ENABLED
_FAULT_STATES = p402.FAULT_STATES
_AUTOMATIC = p402.AUTOMATIC_TRANSITIONS
_TRANSITIONS = p402.TRANSITIONS
_decode_controlword = p402.decode_controlword
_SW_TARGET_REACHED = p402.SW_TARGET_REACHED
_SW_INTERNAL_LIMIT = p402.SW_INTERNAL_LIMIT
_SW_DRIVE_FOLLOWS_COMMAND = p402.SW_DRIVE_FOLLOWS_COMMAND
_SW_FOLLOWING_ERROR = p402.SW_FOLLOWING_ERROR


class Cia402Device:
    """The drive's CiA 402 state machine (transitions 0-16)."""

    def __init__(self, *, quick_stop_option: int = 2, quick_stop_s: float = 0.02) -> None:
        """Power up in NOT READY TO SWITCH ON (transition 0 has happened).

        Args:
            quick_stop_option: Quick stop option code 0x605A (0-8).
            quick_stop_s: How long QUICK STOP ACTIVE lasts with option codes 1-4, s (>= 0).

        Raises:
            ValueError: A parameter out of range.
        """
        self.quick_stop_option = quick_stop_option  # checked by the setter
        if not (math.isfinite(quick_stop_s) and quick_stop_s >= 0):
            raise ValueError(f"quick_stop_s = {quick_stop_s!r}: expected a finite number >= 0 s")
        self.quick_stop_s = float(quick_stop_s)
        self.state = State.NOT_READY_TO_SWITCH_ON
        self.error_code = 0
        self.controlword = 0
        #: the number of the last transition taken (None before the first)
        self.last_transition: int | None = None
        #: flags the motion layer sets each cycle
        self.target_reached = False
        self.internal_limit = False
        self.following_error = False
        #: a cyclic synchronous mode is selected (0x6061): statusword bit 12 needs it (the EtherCAT
        #: twin runs CSP from power-up and leaves it True; the CANopen twin sets it from its mode)
        self.mode_selected = True
        self._t_s = 0.0
        self._qs_until_s = 0.0
        self._pending_fault: int | None = None
        self._pending_drop: State | None = None
        self._fault_present = False  # sim_refuse_reset: the cause is still there

    # ----- configuration -----

    @property
    def quick_stop_option(self) -> int:
        """Quick stop option code 0x605A (0-8)."""
        return self._quick_stop_option

    @quick_stop_option.setter
    def quick_stop_option(self, value: int) -> None:
        if not (isinstance(value, int) and 0 <= value <= 8):
            raise ValueError(f"quick stop option code 0x605A = {value!r}: expected 0..8")
        self._quick_stop_option = value

    # ----- what the motion layer reads -----

    @property
    def power_on(self) -> bool:
        """The power stage drives the motor (OPERATION ENABLED or QUICK STOP ACTIVE)."""
        return self.state in _POWER_ON

    @property
    def follows(self) -> bool:
        """The drive follows its cyclic targets (OPERATION ENABLED)."""
        return self.state is _OPERATION_ENABLED

    @property
    def quick_stopping(self) -> bool:
        """The drive decelerates on its quick-stop ramp (QUICK STOP ACTIVE)."""
        return self.state is State.QUICK_STOP_ACTIVE

    @property
    def statusword(self) -> int:
        """The statusword 0x6041 of the present state and flags."""
        return self.current_statusword()

    def current_statusword(self) -> int:
        """The statusword 0x6041 of the present state and flags, as ``statusword``.

        A method beside the property for the per-cycle callers (``step``, the twins' cycles): a
        property read is not specialized by Python 3.11's interpreter, a method call is.
        """
        state = self.state
        word = _BASE_WORD[state]
        if self.target_reached:
            word |= _SW_TARGET_REACHED
        if self.internal_limit:
            word |= _SW_INTERNAL_LIMIT
        if state is _OPERATION_ENABLED and self.mode_selected:
            word |= _SW_DRIVE_FOLLOWS_COMMAND
        if self.following_error or (state in _FAULT_STATES and self.error_code == FOLLOWING_ERROR_CODE):
            word |= _SW_FOLLOWING_ERROR
        return word

    # ----- the cycle -----

    def step(self, controlword: int | None, t_s: float) -> int:
        """Run one cycle with the controlword received.

        Args:
            controlword: The controlword 0x6040 received this cycle (u16), or None when none
                arrived this cycle (automatic transitions and pending events only).
            t_s: Simulated time of this cycle, s (monotonic; times the quick-stop ramp).

        Returns:
            The statusword after the cycle.

        Raises:
            ValueError: A controlword that is not a u16.
        """
        command: Command | None = None
        if controlword is not None:
            command = _decode_controlword(controlword, self.controlword)
            self.controlword = controlword
        self._t_s = t_s
        state = self.state
        if self._pending_fault is not None:
            self.fault(self._pending_fault)
            self._pending_fault = None
        elif self._pending_drop is not None:
            drop, self._pending_drop = self._pending_drop, None
            if drop is State.QUICK_STOP_ACTIVE and state is State.OPERATION_ENABLED:
                self._go(State.QUICK_STOP_ACTIVE, 11)
            elif state in _VOLTAGE:
                self._go(State.SWITCH_ON_DISABLED, {State.READY_TO_SWITCH_ON: 7, State.SWITCHED_ON: 10,
                                                     State.OPERATION_ENABLED: 9}.get(state, 12))
        elif state in _AUTOMATIC and self._automatic_due(state):
            to, number = _AUTOMATIC[state]
            self._go(to, number)
        elif command is not None:
            step = _TRANSITIONS.get((state, command))
            if step is not None:  # a command that does not apply in this state is ignored
                self._command(step)
        return self.current_statusword()

    def fault(self, code: int) -> None:
        """The drive detected a fault: transition 13 to FAULT REACTION ACTIVE with ``code`` in 0x603F.

        Args:
            code: A non-zero u16 error code.

        Raises:
            ValueError: A code that is not a non-zero u16.
        """
        if not (isinstance(code, int) and 0 < code <= 0xFFFF):
            raise ValueError(f"fault code {code!r}: expected a non-zero u16 CiA 402 error code")
        if self.state in p402.FAULT_STATES:
            return  # the first fault's code stays in 0x603F
        self.error_code = code
        self._go(State.FAULT_REACTION_ACTIVE, 13)

    def communication_lost(self, code: int) -> None:
        """The drive's master is gone: fault with the power stage on, fall back to SWITCH ON DISABLED before it.

        Args:
            code: The non-zero u16 error code of the fault (e.g. 0x8130, communication lost).

        Raises:
            ValueError: A code that is not a non-zero u16.
        """
        if not (isinstance(code, int) and 0 < code <= 0xFFFF):
            raise ValueError(f"fault code {code!r}: expected a non-zero u16 CiA 402 error code")
        state = self.state
        if state in _POWER_ON:
            self.fault(code)
        elif state is State.READY_TO_SWITCH_ON:
            self._go(State.SWITCH_ON_DISABLED, 7)
        elif state is State.SWITCHED_ON:
            self._go(State.SWITCH_ON_DISABLED, 10)

    def connection_aborted(self, option: int, code: int) -> bool:
        """The master is gone and 0x6007 says what to do: 1 ``communication_lost``, 2 disable voltage, 3 quick stop.

        Options 2 and 3 act on the next cycle (``step``), as the quick-stop and enable inputs do.

        Returns:
            True when the drive had voltage and so reacted (option 0 never does).
        """
        had_voltage = self.state in _VOLTAGE
        if option == 1:
            self.communication_lost(code)
        elif option in (2, 3) and had_voltage:
            self._pending_drop = State.SWITCH_ON_DISABLED if option == 2 else State.QUICK_STOP_ACTIVE
        return had_voltage and option != 0

    def reset(self) -> None:
        """The device restarts (an NMT reset node): NOT READY TO SWITCH ON, a fault still present kept."""
        self.state = State.NOT_READY_TO_SWITCH_ON
        self.controlword = 0
        self.last_transition = 0
        self._pending_drop = None
        if self._fault_present:
            self._pending_fault = self.error_code or FOLLOWING_ERROR_CODE
        else:
            self.error_code = 0

    def _automatic_due(self, state: State) -> bool:
        if state is not State.QUICK_STOP_ACTIVE:
            return True
        option = self._quick_stop_option
        if option == 0:
            return True
        return option in p402.QUICK_STOP_OPTIONS_TO_DISABLED and self._t_s >= self._qs_until_s

    def _command(self, step: tuple[State, int]) -> None:
        to, number = step
        if number == 16 and self._quick_stop_option not in p402.QUICK_STOP_OPTIONS_STAY:
            return
        if number == 15:
            if self._fault_present:
                return  # the cause is still there: the reset does not act
            self.error_code = 0
        self._go(to, number)

    def _go(self, to: State, number: int) -> None:
        if to is State.QUICK_STOP_ACTIVE:
            self._qs_until_s = self._t_s + self.quick_stop_s
        self.state = to
        self.last_transition = number

    # ----- test controls -----

    def sim_inject_fault(self, code: int, *, persistent: bool = False) -> None:
        """Fault on the next cycle with ``code``.

        Args:
            code: A non-zero u16 error code.
            persistent: The cause stays: fault resets do not act until ``sim_refuse_reset(False)``.

        Raises:
            ValueError: A code that is not a non-zero u16.
        """
        if not (isinstance(code, int) and 0 < code <= 0xFFFF):
            raise ValueError(f"fault code {code!r}: expected a non-zero u16 CiA 402 error code")
        self._pending_fault = code
        if persistent:
            self._fault_present = True

    def sim_refuse_reset(self, on: bool = True) -> None:
        """A fault cause that is (or no longer is) present: fault resets do not act while it is."""
        self._fault_present = bool(on)

    def sim_quick_stop(self) -> None:
        """The quick-stop input trips (on the next cycle)."""
        self._pending_drop = State.QUICK_STOP_ACTIVE

    def sim_drop_enable(self) -> None:
        """The enable (STO) input drops (on the next cycle): SWITCH ON DISABLED, no fault."""
        self._pending_drop = State.SWITCH_ON_DISABLED
