"""CiA 402 drive profile: states, statusword/controlword coding, transitions, objects, error codes.

Pure data and functions, shared by the master side (EtherCAT CSP driver, later a CANopen driver)
and the device side (the simulated drives in ``sim_devices``). Sources are cited in
``docs/protocols.md`` section 3.2: statusword (mask, value) pairs and the transition
table follow ``canopen/profiles/p402.py``; controlword command masks follow the Beckhoff SSC
``cia402appl.h`` sample; transition numbers are the standard's (0-16).

State machine (transition numbers in brackets, ``*`` = automatic)::

    START --[0*]--> NOT READY TO SWITCH ON --[1*]--> SWITCH ON DISABLED
    SWITCH ON DISABLED --[2 shutdown]--> READY TO SWITCH ON --[3 switch on]--> SWITCHED ON
    SWITCHED ON --[4 enable operation]--> OPERATION ENABLED
    OPERATION ENABLED --[5 disable operation]--> SWITCHED ON --[6 shutdown]--> READY TO SWITCH ON
    READY TO SWITCH ON --[7 disable voltage | quick stop]--> SWITCH ON DISABLED
    OPERATION ENABLED --[8 shutdown]--> READY TO SWITCH ON
    OPERATION ENABLED --[9 disable voltage]--> SWITCH ON DISABLED
    SWITCHED ON --[10 disable voltage | quick stop]--> SWITCH ON DISABLED
    OPERATION ENABLED --[11 quick stop]--> QUICK STOP ACTIVE --[12 disable voltage, or * when
        the quick stop option code 0x605A is 1-4]--> SWITCH ON DISABLED
    any --[13* fault]--> FAULT REACTION ACTIVE --[14*]--> FAULT --[15 fault reset edge]-->
        SWITCH ON DISABLED
    QUICK STOP ACTIVE --[16 enable operation, option codes 5-8 only]--> OPERATION ENABLED

Decisions taken here:

* ``State`` and ``Command`` hash by identity (``object.__hash__``), not by name in Python as
  ``enum.Enum`` does: the twins look them up several times a cycle (issue 18). Members compare by
  identity, so equal ones hash equal; only a set's iteration order changes, never fixed anyway.
* ``decode_controlword`` reads a 16-entry table built from ``COMMAND_MASKS`` (bit 7 handled
  first), the loop's first match; tests/test_cia402_speed.py pins it against the loop.
"""
from __future__ import annotations

import enum
import struct
from dataclasses import dataclass
from typing import Final


class State(enum.Enum):
    """The eight states of the CiA 402 power state machine (value = the standard's name)."""

    __hash__ = object.__hash__  # identity: cheap in the twins' per-cycle lookups (module docstring)

    NOT_READY_TO_SWITCH_ON = "NOT READY TO SWITCH ON"
    SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
    READY_TO_SWITCH_ON = "READY TO SWITCH ON"
    SWITCHED_ON = "SWITCHED ON"
    OPERATION_ENABLED = "OPERATION ENABLED"
    QUICK_STOP_ACTIVE = "QUICK STOP ACTIVE"
    FAULT_REACTION_ACTIVE = "FAULT REACTION ACTIVE"
    FAULT = "FAULT"


# Statusword 0x6041 (mask, value) per state (canopen p402 SW_MASK). The pairs are disjoint, so
# at most one matches; some bit patterns match none and are rejected by decode_statusword.
STATUSWORD_MASKS: Final[dict[State, tuple[int, int]]] = {
    State.NOT_READY_TO_SWITCH_ON: (0x004F, 0x0000),
    State.SWITCH_ON_DISABLED: (0x004F, 0x0040),
    State.READY_TO_SWITCH_ON: (0x006F, 0x0021),
    State.SWITCHED_ON: (0x006F, 0x0023),
    State.OPERATION_ENABLED: (0x006F, 0x0027),
    State.QUICK_STOP_ACTIVE: (0x006F, 0x0007),
    State.FAULT_REACTION_ACTIVE: (0x004F, 0x000F),
    State.FAULT: (0x004F, 0x0008),
}

# Statusword bits other than the state bits.
# Every mask lies within 0x7F, so a 128-entry table built from the pairs decodes in O(1) (the
# per-tick read path); the exhaustive test checks it against the pairs.
_STATE_BITS: Final = 0x7F
_STATE_BY_LOW_BITS: Final[tuple[State | None, ...]] = tuple(
    next((s for s, (mask, value) in STATUSWORD_MASKS.items() if low & mask == value), None)
    for low in range(_STATE_BITS + 1)
)

SW_VOLTAGE_ENABLED: Final = 0x0010
SW_QUICK_STOP: Final = 0x0020  # 1 = quick stop NOT active
SW_WARNING: Final = 0x0080
SW_REMOTE: Final = 0x0200
SW_TARGET_REACHED: Final = 0x0400
SW_INTERNAL_LIMIT: Final = 0x0800
SW_DRIVE_FOLLOWS_COMMAND: Final = 0x1000  # CSx modes (SSC): the drive follows the cyclic target
SW_FOLLOWING_ERROR: Final = 0x2000  # CSP/PP: following error

FAULT_STATES: Final = frozenset({State.FAULT, State.FAULT_REACTION_ACTIVE})


def decode_statusword(statusword: int) -> State:
    """Decode the state bits of a statusword (0x6041).

    Args:
        statusword: The 16-bit statusword.

    Returns:
        The state whose (mask, value) pair matches.

    Raises:
        ValueError: If the value is not a u16, or its state bits match no CiA 402 state.
    """
    if not 0 <= statusword <= 0xFFFF:
        raise ValueError(f"statusword {statusword!r} out of range: expected a u16 (0..0xFFFF)")
    state = _STATE_BY_LOW_BITS[statusword & _STATE_BITS]
    if state is not None:
        return state
    raise ValueError(
        f"statusword 0x{statusword:04X}: state bits 0x{statusword & 0x6F:02X} match no CiA 402 state"
    )


def statusword_for(state: State) -> int:
    """Return the canonical statusword of a state (only its state bits set).

    Args:
        state: The CiA 402 state.

    Returns:
        The value part of the state's (mask, value) pair; a device ORs further bits in.
    """
    return STATUSWORD_MASKS[state][1]


# Controlword 0x6040 commands, as master-side values (canopen p402 / SSC).
CW_DISABLE_VOLTAGE: Final = 0x0000
CW_QUICK_STOP: Final = 0x0002  # bit 2 (quick stop) is active low
CW_SHUTDOWN: Final = 0x0006
CW_SWITCH_ON: Final = 0x0007  # also "disable operation" (transition 5)
CW_ENABLE_OPERATION: Final = 0x000F
CW_FAULT_RESET: Final = 0x0080  # acts on the 0 -> 1 edge of bit 7 only
CW_FAULT_RESET_BIT: Final = 0x0080
CW_HALT_BIT: Final = 0x0100


class Command(enum.Enum):
    """A device-side decoded controlword command."""

    __hash__ = object.__hash__  # identity, as State's (module docstring)

    SHUTDOWN = "shutdown"
    SWITCH_ON = "switch on"  # same bits as "disable operation"
    ENABLE_OPERATION = "enable operation"
    DISABLE_VOLTAGE = "disable voltage"
    QUICK_STOP = "quick stop"
    FAULT_RESET = "fault reset"


# Device-side command decoding (mask, value) with bit 7 = 0 (SSC masks; disjoint). Order matters
# only for readability: with bit 7 clear exactly one pattern matches every controlword.
COMMAND_MASKS: Final[dict[Command, tuple[int, int]]] = {
    Command.DISABLE_VOLTAGE: (0x0082, 0x0000),
    Command.QUICK_STOP: (0x0086, 0x0002),
    Command.SHUTDOWN: (0x0087, 0x0006),
    Command.SWITCH_ON: (0x008F, 0x0007),
    Command.ENABLE_OPERATION: (0x008F, 0x000F),
}


def decode_controlword(controlword: int, previous: int = 0) -> Command:
    """Decode a controlword the way a drive does.

    Args:
        controlword: The 16-bit controlword just received.
        previous: The controlword received before it; fault reset needs a 0 -> 1 edge of bit 7.

    Returns:
        The command. Bit 7 set without an edge decodes to the command of the remaining bits
        with bit 7 ignored, so holding 0x80 after a reset does not repeat the reset.

    Raises:
        ValueError: If either value is not a u16.
    """
    if not (0 <= controlword <= 0xFFFF and 0 <= previous <= 0xFFFF):  # one test on the per-cycle path
        for name, value in (("controlword", controlword), ("previous controlword", previous)):
            if not 0 <= value <= 0xFFFF:
                raise ValueError(f"{name} {value!r} out of range: expected a u16 (0..0xFFFF)")
    if controlword & CW_FAULT_RESET_BIT and not previous & CW_FAULT_RESET_BIT:
        return Command.FAULT_RESET
    return _COMMAND_BY_LOW_BITS[controlword & _COMMAND_BITS]


# with bit 7 clear every mask's other bits lie within 0x0F: the first match for each low nibble
_COMMAND_BITS: Final = 0x000F
_COMMAND_BY_LOW_BITS: Final[tuple[Command, ...]] = tuple(
    next(c for c, (mask, value) in COMMAND_MASKS.items() if bits & mask == value) for bits in range(_COMMAND_BITS + 1)
)


# Command-driven transitions: (from, command) -> (to, transition number). A command without an
# entry for the current state is ignored by the drive.
TRANSITIONS: Final[dict[tuple[State, Command], tuple[State, int]]] = {
    (State.SWITCH_ON_DISABLED, Command.SHUTDOWN): (State.READY_TO_SWITCH_ON, 2),
    (State.READY_TO_SWITCH_ON, Command.SWITCH_ON): (State.SWITCHED_ON, 3),
    # "switch on + enable operation" (0x0F) from READY: 3 now, 4 on the next cycle
    (State.READY_TO_SWITCH_ON, Command.ENABLE_OPERATION): (State.SWITCHED_ON, 3),
    (State.SWITCHED_ON, Command.ENABLE_OPERATION): (State.OPERATION_ENABLED, 4),
    (State.OPERATION_ENABLED, Command.SWITCH_ON): (State.SWITCHED_ON, 5),
    (State.SWITCHED_ON, Command.SHUTDOWN): (State.READY_TO_SWITCH_ON, 6),
    (State.READY_TO_SWITCH_ON, Command.DISABLE_VOLTAGE): (State.SWITCH_ON_DISABLED, 7),
    (State.READY_TO_SWITCH_ON, Command.QUICK_STOP): (State.SWITCH_ON_DISABLED, 7),
    (State.OPERATION_ENABLED, Command.SHUTDOWN): (State.READY_TO_SWITCH_ON, 8),
    (State.OPERATION_ENABLED, Command.DISABLE_VOLTAGE): (State.SWITCH_ON_DISABLED, 9),
    (State.SWITCHED_ON, Command.DISABLE_VOLTAGE): (State.SWITCH_ON_DISABLED, 10),
    (State.SWITCHED_ON, Command.QUICK_STOP): (State.SWITCH_ON_DISABLED, 10),
    (State.OPERATION_ENABLED, Command.QUICK_STOP): (State.QUICK_STOP_ACTIVE, 11),
    (State.QUICK_STOP_ACTIVE, Command.DISABLE_VOLTAGE): (State.SWITCH_ON_DISABLED, 12),
    (State.FAULT, Command.FAULT_RESET): (State.SWITCH_ON_DISABLED, 15),
    # 16 is legal only with quick stop option codes 5-8; the device checks that
    (State.QUICK_STOP_ACTIVE, Command.ENABLE_OPERATION): (State.OPERATION_ENABLED, 16),
}

# Automatic transitions: from -> (to, transition number). 12 applies only with option codes 1-4.
AUTOMATIC_TRANSITIONS: Final[dict[State, tuple[State, int]]] = {
    State.NOT_READY_TO_SWITCH_ON: (State.SWITCH_ON_DISABLED, 1),
    State.FAULT_REACTION_ACTIVE: (State.FAULT, 14),
    State.QUICK_STOP_ACTIVE: (State.SWITCH_ON_DISABLED, 12),
}

# Quick stop option codes 0x605A that end in SWITCH ON DISABLED (1-4) or stay in QUICK STOP
# ACTIVE and allow transition 16 (5-8); 0 disables the drive at once.
QUICK_STOP_OPTIONS_TO_DISABLED: Final = frozenset({0, 1, 2, 3, 4})
QUICK_STOP_OPTIONS_STAY: Final = frozenset({5, 6, 7, 8})

TARGET_STATES: Final = (State.OPERATION_ENABLED, State.SWITCH_ON_DISABLED)

# Master side: the controlword that moves one step toward each target state.
_NEXT_COMMAND: Final[dict[State, dict[State, int]]] = {
    State.OPERATION_ENABLED: {
        State.NOT_READY_TO_SWITCH_ON: CW_DISABLE_VOLTAGE,  # wait for automatic 1
        State.SWITCH_ON_DISABLED: CW_SHUTDOWN,  # 2
        State.READY_TO_SWITCH_ON: CW_SWITCH_ON,  # 3
        State.SWITCHED_ON: CW_ENABLE_OPERATION,  # 4
        State.OPERATION_ENABLED: CW_ENABLE_OPERATION,  # hold
        # via SWITCH ON DISABLED (12) as canopen does: 16 needs option codes 5-8
        State.QUICK_STOP_ACTIVE: CW_DISABLE_VOLTAGE,
        State.FAULT_REACTION_ACTIVE: CW_DISABLE_VOLTAGE,  # wait for automatic 14
        State.FAULT: CW_FAULT_RESET,  # 15
    },
    State.SWITCH_ON_DISABLED: {
        State.NOT_READY_TO_SWITCH_ON: CW_DISABLE_VOLTAGE,  # wait for automatic 1
        State.SWITCH_ON_DISABLED: CW_DISABLE_VOLTAGE,  # hold
        State.READY_TO_SWITCH_ON: CW_DISABLE_VOLTAGE,  # 7
        State.SWITCHED_ON: CW_DISABLE_VOLTAGE,  # 10
        State.OPERATION_ENABLED: CW_DISABLE_VOLTAGE,  # 9
        State.QUICK_STOP_ACTIVE: CW_DISABLE_VOLTAGE,  # 12
        State.FAULT_REACTION_ACTIVE: CW_DISABLE_VOLTAGE,  # wait for automatic 14
        State.FAULT: CW_FAULT_RESET,  # 15
    },
}


def next_command(state: State, target: State, last_controlword: int | None = None) -> int:
    """Return the controlword that moves a drive one step from ``state`` toward ``target``.

    Args:
        state: The drive's present state (decoded from its statusword).
        target: OPERATION ENABLED or SWITCH ON DISABLED.
        last_controlword: The controlword sent last. In FAULT, when it already had bit 7 set, the
            result is 0x0000 so that the following fault reset is a fresh 0 -> 1 edge.

    Returns:
        The controlword to send (a u16).

    Raises:
        ValueError: If ``target`` is not one of the two supported target states.
    """
    try:
        table = _NEXT_COMMAND[target]
    except KeyError:
        allowed = ", ".join(t.value for t in TARGET_STATES)
        raise ValueError(f"target state {target!r} not supported: expected one of {allowed}") from None
    command = table[state]
    if (
        command == CW_FAULT_RESET
        and last_controlword is not None
        and last_controlword & CW_FAULT_RESET_BIT
    ):
        return CW_DISABLE_VOLTAGE
    return command


class OperationMode(enum.IntEnum):
    """Modes of operation 0x6060 / display 0x6061 (INT8; negative = manufacturer-specific)."""

    NO_MODE = 0
    PROFILE_POSITION = 1
    VELOCITY = 2
    PROFILE_VELOCITY = 3
    PROFILE_TORQUE = 4
    HOMING = 6
    INTERPOLATED_POSITION = 7
    CYCLIC_SYNCHRONOUS_POSITION = 8
    CYCLIC_SYNCHRONOUS_VELOCITY = 9
    CYCLIC_SYNCHRONOUS_TORQUE = 10


CSP: Final = OperationMode.CYCLIC_SYNCHRONOUS_POSITION

# Object indexes.
OBJ_ERROR_CODE: Final = 0x603F
OBJ_CONTROLWORD: Final = 0x6040
OBJ_STATUSWORD: Final = 0x6041
OBJ_QUICK_STOP_OPTION_CODE: Final = 0x605A
OBJ_MODES_OF_OPERATION: Final = 0x6060
OBJ_MODES_OF_OPERATION_DISPLAY: Final = 0x6061
OBJ_POSITION_ACTUAL: Final = 0x6064
OBJ_FOLLOWING_ERROR_WINDOW: Final = 0x6065
OBJ_VELOCITY_ACTUAL: Final = 0x606C
OBJ_TARGET_TORQUE: Final = 0x6071
OBJ_MAX_TORQUE: Final = 0x6072  # u16, per mille of the motor's rated torque
OBJ_SOFTWARE_POSITION_LIMIT: Final = 0x607D  # sub 1 min, sub 2 max: int32 position units
OBJ_MAX_MOTOR_SPEED: Final = 0x6080  # u32, velocity units (here counts/s)
OBJ_TARGET_POSITION: Final = 0x607A
OBJ_INTERPOLATION_PERIOD: Final = 0x60C2
OBJ_FOLLOWING_ERROR_ACTUAL: Final = 0x60F4
OBJ_TARGET_VELOCITY: Final = 0x60FF
OBJ_SUPPORTED_MODES: Final = 0x6502


@dataclass(frozen=True, slots=True)
class ObjectInfo:
    """One CiA 402 object (subindex 0): name, little-endian struct format and access."""

    name: str
    fmt: str  # struct format without byte order: "b" int8, "h" int16, "H" u16, "i" int32, "I" u32
    access: str  # "rw" or "ro"

    @property
    def size(self) -> int:
        """Size of the value in bytes."""
        return struct.calcsize("<" + self.fmt)


# Data types from SSC CiA402Objects / canopen e35.eds (docs/protocols.md 3.2); 0x6060/0x6061 are INT8.
OBJECTS: Final[dict[int, ObjectInfo]] = {
    OBJ_ERROR_CODE: ObjectInfo("error code", "H", "ro"),
    OBJ_CONTROLWORD: ObjectInfo("controlword", "H", "rw"),
    OBJ_STATUSWORD: ObjectInfo("statusword", "H", "ro"),
    OBJ_QUICK_STOP_OPTION_CODE: ObjectInfo("quick stop option code", "h", "rw"),
    OBJ_MODES_OF_OPERATION: ObjectInfo("modes of operation", "b", "rw"),
    OBJ_MODES_OF_OPERATION_DISPLAY: ObjectInfo("modes of operation display", "b", "ro"),
    OBJ_POSITION_ACTUAL: ObjectInfo("position actual value", "i", "ro"),
    OBJ_FOLLOWING_ERROR_WINDOW: ObjectInfo("following error window", "I", "rw"),
    OBJ_VELOCITY_ACTUAL: ObjectInfo("velocity actual value", "i", "ro"),
    OBJ_TARGET_POSITION: ObjectInfo("target position", "i", "rw"),
    OBJ_FOLLOWING_ERROR_ACTUAL: ObjectInfo("following error actual value", "i", "ro"),
    OBJ_SUPPORTED_MODES: ObjectInfo("supported drive modes", "I", "ro"),
}

SUPPORTED_MODE_CSP_BIT: Final = 0x0080  # 0x6502 bit for CSP (canopen p402 SUPPORTED)


def limit_writes(min_counts: int, max_counts: int, max_speed_counts_per_s: int,
                 max_torque_permille: int | None = None) -> tuple[tuple[int, int, bytes], ...]:
    """The SDO writes that put the runtime's limits into the drive itself.

    A drive that holds its own software position limits (0x607D), maximum motor speed (0x6080)
    and, where given, maximum torque (0x6072) keeps to them even when the runtime above it is dead
    or wrong.

    Args:
        min_counts: lowest allowed position, counts (int32).
        max_counts: highest allowed position, counts (int32, > min_counts).
        max_speed_counts_per_s: highest allowed speed, counts/s (u32, > 0).
        max_torque_permille: highest torque, per mille of rated (u16, > 0), or None to leave it.

    Returns:
        (index, subindex, data) tuples to send in order.

    Raises:
        ValueError: a value out of its type's range, or min >= max.
    """
    if not -(2**31) <= min_counts < max_counts <= 2**31 - 1:
        raise ValueError(f"software position limits [{min_counts}, {max_counts}] counts: expected int32 min < max")
    if not 0 < max_speed_counts_per_s <= 2**32 - 1:
        raise ValueError(f"max motor speed {max_speed_counts_per_s} counts/s: expected a u32 > 0")
    writes = [(OBJ_SOFTWARE_POSITION_LIMIT, 1, struct.pack("<i", min_counts)),
              (OBJ_SOFTWARE_POSITION_LIMIT, 2, struct.pack("<i", max_counts)),
              (OBJ_MAX_MOTOR_SPEED, 0, struct.pack("<I", max_speed_counts_per_s))]
    if max_torque_permille is not None:
        if not 0 < max_torque_permille <= 0xFFFF:
            raise ValueError(f"max torque {max_torque_permille} per mille: expected a u16 > 0")
        writes.append((OBJ_MAX_TORQUE, 0, struct.pack("<H", max_torque_permille)))
    return tuple(writes)


def pack_object(index: int, value: int) -> bytes:
    """Encode a value for an SDO write of a CiA 402 object (subindex 0).

    Args:
        index: Object index, one of ``OBJECTS``.
        value: The integer value.

    Returns:
        The little-endian bytes of the object's data type.

    Raises:
        ValueError: If the index is unknown or the value does not fit the data type.
    """
    info = _object(index)
    try:
        return struct.pack("<" + info.fmt, value)
    except struct.error as err:
        raise ValueError(f"0x{index:04X} ({info.name}) = {value!r}: does not fit type '{info.fmt}': {err}") from err


def unpack_object(index: int, data: bytes) -> int:
    """Decode the bytes of an SDO read of a CiA 402 object (subindex 0).

    Args:
        index: Object index, one of ``OBJECTS``.
        data: The bytes read.

    Returns:
        The integer value.

    Raises:
        ValueError: If the index is unknown or the length does not match the data type.
    """
    info = _object(index)
    if len(data) != info.size:
        raise ValueError(f"0x{index:04X} ({info.name}): {len(data)} bytes read, expected {info.size}")
    return int(struct.unpack("<" + info.fmt, data)[0])


def _object(index: int) -> ObjectInfo:
    try:
        return OBJECTS[index]
    except KeyError:
        raise ValueError(f"object 0x{index:04X} is not a known CiA 402 object") from None


# A few CiA 402 / CiA 301 error codes (0x603F, EMCY). Texts after the standard's names.
ERROR_CODES: Final[dict[int, str]] = {
    0x0000: "no error",
    0x2310: "continuous over-current (device output side)",
    0x3210: "DC link over-voltage",
    0x4310: "drive over-temperature",
    0x8130: "life guard error or heartbeat error (communication lost)",
    0x8611: "following error",
}


def error_text(code: int) -> str:
    """Return the text of a CiA 402 error code.

    Args:
        code: The 16-bit error code (0x603F).

    Returns:
        The standard's text, or a generic text naming the code's class for unknown codes.
    """
    try:
        return ERROR_CODES[code]
    except KeyError:
        return f"unknown error code 0x{code:04X} (class 0x{code & 0xFF00:04X})"
