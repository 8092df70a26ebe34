"""EtherCAT facts for one CiA 402 drive in cyclic synchronous position (CSP) mode.

Pure constants and encode/decode, shared by the driver (over pysoem's ``Master`` API) and the
simulated slave. Sources: ``docs/protocols.md`` section 4 (pysoem ``cpysoem.pxd`` AL
state values, SSC CSP mapping, ETG.1000.6 AL status codes as tabulated by SOEM/IgH).

Process image of this rig (packed, little-endian, no padding)::

    outputs (RxPDO 0x1600, SM2)          inputs (TxPDO 0x1A00, SM3)
    byte 0-1  controlword   0x6040 u16   byte 0-1  statusword       0x6041 u16
    byte 2-5  target pos.   0x607A i32   byte 2-5  position actual  0x6064 i32

Working counter of one LRW frame: +1 per slave whose inputs were read, +2 per slave whose
outputs were written, so one slave in OP gives 3 and one in SAFE-OP (inputs only) gives 1; a line
adds its slaves' contributions (two in OP: 6; one in OP and one in SAFE-OP: 4).
"""
from __future__ import annotations

import struct
from typing import Final

# AL (application layer) states, with pysoem's values (EC_STATE_*).
NONE_STATE: Final = 0x00
INIT_STATE: Final = 0x01
PREOP_STATE: Final = 0x02
BOOT_STATE: Final = 0x03
SAFEOP_STATE: Final = 0x04
OP_STATE: Final = 0x08
STATE_ERROR: Final = 0x10  # in AL status: the slave refused or left a state
STATE_ACK: Final = 0x10  # in AL control: acknowledge the error indication
STATE_MASK: Final = 0x0F

AL_STATE_NAMES: Final[dict[int, str]] = {
    NONE_STATE: "NONE",
    INIT_STATE: "INIT",
    PREOP_STATE: "PRE-OP",
    BOOT_STATE: "BOOT",
    SAFEOP_STATE: "SAFE-OP",
    OP_STATE: "OP",
}

# ESM transitions a slave accepts (ETG.1000.6); others are refused with 0x0011.
AL_TRANSITIONS: Final = frozenset(
    {
        (INIT_STATE, PREOP_STATE),
        (INIT_STATE, BOOT_STATE),
        (PREOP_STATE, INIT_STATE),
        (PREOP_STATE, SAFEOP_STATE),
        (SAFEOP_STATE, INIT_STATE),
        (SAFEOP_STATE, PREOP_STATE),
        (SAFEOP_STATE, OP_STATE),
        (OP_STATE, INIT_STATE),
        (OP_STATE, PREOP_STATE),
        (OP_STATE, SAFEOP_STATE),
        (BOOT_STATE, INIT_STATE),
    }
)


def al_state_name(state: int) -> str:
    """Name an AL state value, including the error flag.

    Args:
        state: The AL status byte (state in bits 0-3, error flag 0x10).

    Returns:
        For example ``"SAFE-OP"`` or ``"SAFE-OP + ERROR"``; unknown values as hex.
    """
    name = AL_STATE_NAMES.get(state & STATE_MASK, f"0x{state & STATE_MASK:02X}")
    return f"{name} + ERROR" if state & STATE_ERROR else name


# AL status codes (ETG.1000.6 table 11, texts as in SOEM/IgH).
AL_STATUS_OK: Final = 0x0000
AL_STATUS_UNSPECIFIED: Final = 0x0001
AL_STATUS_INVALID_STATE_CHANGE: Final = 0x0011
AL_STATUS_UNKNOWN_STATE: Final = 0x0012
AL_STATUS_BOOTSTRAP_NOT_SUPPORTED: Final = 0x0013
AL_STATUS_NO_VALID_OUTPUTS: Final = 0x0019
AL_STATUS_SYNC_ERROR: Final = 0x001A
AL_STATUS_SM_WATCHDOG: Final = 0x001B
AL_STATUS_INVALID_OUTPUT_CONFIG: Final = 0x001D
AL_STATUS_INVALID_INPUT_CONFIG: Final = 0x001E
AL_STATUS_INVALID_DC_SYNC: Final = 0x0030  # SOEM ethercatprint.c ec_ALstatuscodelist; SSC ecatslv.c (docs/protocols.md 4.1)
AL_STATUS_DC_SYNC0_CYCLE_TIME: Final = 0x0036

OBJ_IDENTITY: Final = 0x1018  # CoE identity: 1 vendor id, 2 product code, 3 revision, 4 serial (CiA 301)

# ESC distributed-clock registers SOEM's ecx_dcsync0 writes (ethercattype.h ECT_REG_DC*; docs/protocols.md 4.1)
ESC_REG_DC_ACTIVATION: Final = 0x0981  # bit 0 cyclic unit active, bit 1 SYNC0, bit 2 SYNC1
ESC_REG_DC_START0: Final = 0x0990  # u64, ns
ESC_REG_DC_SYNC0_CYCLE: Final = 0x09A0  # u32, ns
ESC_REG_DC_SYNC1_CYCLE: Final = 0x09A4  # u32, ns
DC_ACTIVATION_SYNC0: Final = 0x03  # cyclic unit + SYNC0, what ecx_dcsync0(act=True) writes

AL_STATUS_TEXTS: Final[dict[int, str]] = {
    AL_STATUS_OK: "no error",
    AL_STATUS_UNSPECIFIED: "unspecified error",
    AL_STATUS_INVALID_STATE_CHANGE: "invalid requested state change",
    AL_STATUS_UNKNOWN_STATE: "unknown requested state",
    AL_STATUS_BOOTSTRAP_NOT_SUPPORTED: "bootstrap not supported",
    0x0017: "invalid sync manager configuration",
    0x0018: "no valid inputs available",
    AL_STATUS_NO_VALID_OUTPUTS: "no valid outputs",
    AL_STATUS_SYNC_ERROR: "synchronization error",
    AL_STATUS_SM_WATCHDOG: "sync manager watchdog",
    AL_STATUS_INVALID_OUTPUT_CONFIG: "invalid output configuration",
    AL_STATUS_INVALID_INPUT_CONFIG: "invalid input configuration",
    AL_STATUS_INVALID_DC_SYNC: "invalid DC SYNC configuration",
    AL_STATUS_DC_SYNC0_CYCLE_TIME: "DC invalid sync0 cycle time",
}


def al_status_text(code: int) -> str:
    """Return the text of an AL status code.

    Args:
        code: The 16-bit AL status code.

    Returns:
        The ETG text, or ``"unknown AL status code 0x...."``.
    """
    return AL_STATUS_TEXTS.get(code, f"unknown AL status code 0x{code:04X}")


# CoE SDO abort codes (CiA 301, used unchanged by CoE; canopen sdo/exceptions.py).
SDO_ABORT_TOGGLE: Final = 0x05030000
SDO_ABORT_TIMEOUT: Final = 0x05040000
SDO_ABORT_UNKNOWN_COMMAND: Final = 0x05040001
SDO_ABORT_UNSUPPORTED_ACCESS: Final = 0x06010000
SDO_ABORT_WRITE_ONLY: Final = 0x06010001
SDO_ABORT_READ_ONLY: Final = 0x06010002
SDO_ABORT_NO_OBJECT: Final = 0x06020000
SDO_ABORT_CANNOT_MAP: Final = 0x06040041
SDO_ABORT_LENGTH: Final = 0x06070010
SDO_ABORT_NO_SUBINDEX: Final = 0x06090011
SDO_ABORT_VALUE_RANGE: Final = 0x06090030
SDO_ABORT_DEVICE_STATE: Final = 0x08000022

SDO_ABORT_TEXTS: Final[dict[int, str]] = {
    SDO_ABORT_TOGGLE: "toggle bit not alternated",
    SDO_ABORT_TIMEOUT: "SDO protocol timed out",
    SDO_ABORT_UNKNOWN_COMMAND: "client/server command specifier not valid or unknown",
    SDO_ABORT_UNSUPPORTED_ACCESS: "unsupported access to an object",
    SDO_ABORT_WRITE_ONLY: "attempt to read a write only object",
    SDO_ABORT_READ_ONLY: "attempt to write a read only object",
    SDO_ABORT_NO_OBJECT: "object does not exist in the object dictionary",
    SDO_ABORT_CANNOT_MAP: "object cannot be mapped to the PDO",
    SDO_ABORT_LENGTH: "data type does not match, length of service parameter does not match",
    SDO_ABORT_NO_SUBINDEX: "subindex does not exist",
    SDO_ABORT_VALUE_RANGE: "value range of parameter exceeded",
    SDO_ABORT_DEVICE_STATE: "data cannot be transferred or stored because of the present device state",
}


def sdo_abort_text(code: int) -> str:
    """Return the text of an SDO abort code.

    Args:
        code: The 32-bit abort code.

    Returns:
        The CiA 301 text, or ``"unknown SDO abort code 0x........"``.
    """
    return SDO_ABORT_TEXTS.get(code, f"unknown SDO abort code 0x{code:08X}")


# Process images (see the module docstring).
RXPDO_STRUCT: Final = struct.Struct("<Hi")  # controlword, target position
TXPDO_STRUCT: Final = struct.Struct("<Hi")  # statusword, position actual
RXPDO_SIZE: Final = RXPDO_STRUCT.size  # 6 bytes
TXPDO_SIZE: Final = TXPDO_STRUCT.size  # 6 bytes
I32_MIN: Final = -(2**31)
I32_MAX: Final = 2**31 - 1

# Working counter: +1 inputs read, +2 outputs written (pysoem expected_wkc = 2*outputsWKC + inputsWKC).
WKC_PER_INPUT_SLAVE: Final = 1
WKC_PER_OUTPUT_SLAVE: Final = 2
EXPECTED_WKC_ONE_SLAVE: Final = WKC_PER_OUTPUT_SLAVE + WKC_PER_INPUT_SLAVE  # 3
NO_FRAME: Final = -1  # SOEM EC_NOFRAME: no frame came back within the receive timeout


def expected_wkc(output_slaves: int, input_slaves: int) -> int:
    """Working counter expected for one LRW cycle of a group.

    Args:
        output_slaves: Number of slaves with outputs in the group.
        input_slaves: Number of slaves with inputs in the group.

    Returns:
        ``2 * output_slaves + input_slaves``.
    """
    return WKC_PER_OUTPUT_SLAVE * output_slaves + WKC_PER_INPUT_SLAVE * input_slaves


def slave_wkc(al_state: int, has_outputs: bool = True, has_inputs: bool = True) -> int:
    """What one slave adds to an LRW frame's working counter in an AL state.

    Args:
        al_state: The slave's AL state (error flag ignored; NONE for a slave that does not answer).
        has_outputs: It has outputs mapped (written, +2, in OP only).
        has_inputs: It has inputs mapped (read, +1, in SAFE-OP and OP).

    Returns:
        0, 1, 2 or 3.
    """
    state = al_state & STATE_MASK
    if state == OP_STATE:
        return WKC_PER_OUTPUT_SLAVE * bool(has_outputs) + WKC_PER_INPUT_SLAVE * bool(has_inputs)
    if state == SAFEOP_STATE:
        return WKC_PER_INPUT_SLAVE * bool(has_inputs)
    return 0


def pack_outputs(controlword: int, target_counts: int) -> bytes:
    """Pack the RxPDO image (master -> slave).

    Args:
        controlword: 0x6040, u16.
        target_counts: 0x607A target position in encoder counts, i32.

    Returns:
        Six bytes.

    Raises:
        ValueError: If a value does not fit its type.
    """
    try:
        return RXPDO_STRUCT.pack(controlword, target_counts)
    except struct.error:
        raise ValueError(
            f"outputs controlword={controlword!r}, target={target_counts!r} counts: expected "
            f"controlword u16 (0..0xFFFF) and target i32 ({I32_MIN}..{I32_MAX})"
        ) from None


def unpack_outputs(data: bytes) -> tuple[int, int]:
    """Unpack the RxPDO image.

    Args:
        data: Six bytes.

    Returns:
        (controlword, target position counts).

    Raises:
        ValueError: If the length is not ``RXPDO_SIZE``.
    """
    if len(data) != RXPDO_SIZE:
        raise ValueError(f"outputs image of {len(data)} bytes, expected {RXPDO_SIZE}")
    controlword, target = RXPDO_STRUCT.unpack(data)
    return controlword, target


def pack_inputs(statusword: int, position_counts: int) -> bytes:
    """Pack the TxPDO image (slave -> master).

    Args:
        statusword: 0x6041, u16.
        position_counts: 0x6064 position actual in encoder counts, i32.

    Returns:
        Six bytes.

    Raises:
        ValueError: If a value does not fit its type.
    """
    try:
        return TXPDO_STRUCT.pack(statusword, position_counts)
    except struct.error:
        raise ValueError(
            f"inputs statusword={statusword!r}, position={position_counts!r} counts: expected "
            f"statusword u16 (0..0xFFFF) and position i32 ({I32_MIN}..{I32_MAX})"
        ) from None


def unpack_inputs(data: bytes) -> tuple[int, int]:
    """Unpack the TxPDO image.

    Args:
        data: Six bytes.

    Returns:
        (statusword, position actual counts).

    Raises:
        ValueError: If the length is not ``TXPDO_SIZE``.
    """
    if len(data) != TXPDO_SIZE:
        raise ValueError(f"inputs image of {len(data)} bytes, expected {TXPDO_SIZE}")
    statusword, position = TXPDO_STRUCT.unpack(data)
    return statusword, position


# PDO mapping and assignment.
RXPDO_MAPPING: Final = 0x1600
TXPDO_MAPPING: Final = 0x1A00
SM2_PDO_ASSIGN: Final = 0x1C12  # outputs
SM3_PDO_ASSIGN: Final = 0x1C13  # inputs
RXPDO_MAPPING_RANGE: Final = range(0x1600, 0x1800)
TXPDO_MAPPING_RANGE: Final = range(0x1A00, 0x1C00)


def pdo_entry(index: int, subindex: int, bits: int) -> int:
    """Encode one PDO mapping entry.

    Args:
        index: Object index (u16).
        subindex: Object subindex (u8).
        bits: Bit length (u8).

    Returns:
        ``index << 16 | subindex << 8 | bits``, e.g. 0x60400010 for 6040:00, 16 bit.

    Raises:
        ValueError: If a field is out of range.
    """
    if not (0 <= index <= 0xFFFF and 0 <= subindex <= 0xFF and 0 < bits <= 0xFF):
        raise ValueError(f"PDO entry ({index!r}, {subindex!r}, {bits!r}): expected u16 index, u8 subindex, 1..255 bits")
    return index << 16 | subindex << 8 | bits


def decode_pdo_entry(entry: int) -> tuple[int, int, int]:
    """Split a PDO mapping entry.

    Args:
        entry: The u32 mapping value.

    Returns:
        (index, subindex, bits).
    """
    return entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF


RXPDO_ENTRIES: Final = (pdo_entry(0x6040, 0, 16), pdo_entry(0x607A, 0, 32))
TXPDO_ENTRIES: Final = (pdo_entry(0x6041, 0, 16), pdo_entry(0x6064, 0, 32))

PDO_PADDING_INDEX: Final = 0x0000  # a mapping entry of index 0 is padding (its bit length only), as ESI files map it


def pdo_layout(entries: tuple[int, ...]) -> tuple[tuple[int, int, int, int], ...]:
    """Where each entry of a PDO mapping sits in the packed process image.

    Args:
        entries: The mapping entries in order (``pdo_entry`` values), of every PDO an SM assigns.

    Returns:
        (index, subindex, byte offset, byte size) per entry; padding has index ``PDO_PADDING_INDEX``.

    Raises:
        ValueError: An entry that is not a whole number of bytes (bit-packed entries are not served
            here), naming it.
    """
    out, offset = [], 0
    for entry in entries:
        index, subindex, bits = decode_pdo_entry(entry)
        if bits % 8:
            raise ValueError(f"PDO entry 0x{entry:08X} (0x{index:04X}:{subindex:02X}) of {bits} bits: expected a "
                             f"whole number of bytes")
        out.append((index, subindex, offset, bits // 8))
        offset += bits // 8
    return tuple(out)


U8: Final = struct.Struct("<B")
U16: Final = struct.Struct("<H")
U32: Final = struct.Struct("<I")


def csp_mapping_writes() -> tuple[tuple[int, int, bytes], ...]:
    """The SDO writes that install this rig's CSP mapping (in PRE-OP, before SAFE-OP).

    The usual CoE order: clear the assignment, clear the mapping, write the entries, set the
    entry count, then assign the PDO to its sync manager.

    Returns:
        (index, subindex, data) tuples to send in order.
    """
    writes: list[tuple[int, int, bytes]] = []
    for assign, mapping, entries in (
        (SM2_PDO_ASSIGN, RXPDO_MAPPING, RXPDO_ENTRIES),
        (SM3_PDO_ASSIGN, TXPDO_MAPPING, TXPDO_ENTRIES),
    ):
        writes.append((assign, 0, U8.pack(0)))
        writes.append((mapping, 0, U8.pack(0)))
        writes.extend((mapping, sub, U32.pack(entry)) for sub, entry in enumerate(entries, start=1))
        writes.append((mapping, 0, U8.pack(len(entries))))
        writes.append((assign, 1, U16.pack(mapping)))
        writes.append((assign, 0, U8.pack(1)))
    return tuple(writes)
