"""The process image of one CSP drive as the drive's own PDO mapping lays it out (issue 21, item 2).

``CspAxisDriver`` writes this rig's mapping (controlword + target position / statusword + position
actual, ``protocol.csp_mapping_writes``) in PRE-OP, one sync manager at a time; a drive with a fixed
mapping refuses the first write of a sync manager's assignment, and keeps its own. Either way the
driver then reads what the drive has (0x1C12/0x1C13, each assigned 0x16xx/0x1Axx and its entries)
and lays its image out from that: ``MappedImage`` packs the controlword and target position at
their offsets and finds the statusword and position actual at theirs.

Decisions taken here:

* A drive's mapping is taken as fixed for a sync manager when the first write of its assignment
  (0x1C12:00 or 0x1C13:00 = 0) is aborted with 0x06010002 (read-only) or 0x06010000 (unsupported
  access), the codes a CoE slave gives for an object without write access. Any other abort, or an
  abort later in the sequence, is an error as before: a half-written mapping is not a fixed one.
* The objects the driver needs are 0x6040:00 (16 bits) and 0x607A:00 (32 bits) in the outputs,
  0x6041:00 (16 bits) and 0x6064:00 (32 bits) in the inputs. A mapping without one of them, or with
  one at another size, is refused naming the object and the mapping read, so bring-up stops before
  SAFE-OP.
* Every other object mapped in the outputs is sent with the value the drive holds at bring-up, read
  by SDO after the driver's own writes (the mode 0x6060 = CSP, the limits 0x607D/0x6080/0x6072): a
  drive whose outputs carry 0x6072 max torque or 0x6060 then keeps what the driver wrote by SDO
  instead of getting 0 every cycle. One it cannot read stops the bring-up, naming it. Padding
  (index 0) is sent as zeros; inputs other than the statusword and position actual are skipped.
* Sizes are read tolerantly (sub-index 0 as one byte or more, little-endian), as drives differ.
* Only whole-byte entries are served (``protocol.pdo_layout``); a bit-packed mapping is refused.
* This rig's own mapping keeps the one-call structs of ``protocol`` (``RXPDO_STRUCT.pack``,
  ``TXPDO_STRUCT.unpack``): the per-tick cost is unchanged on a drive that takes the driver's mapping.
"""
from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass

from drivers.ethercat import protocol as ecat

#: abort codes of the first assignment write that mean "this drive's mapping is fixed" (module docstring)
FIXED_MAPPING_ABORTS = frozenset({ecat.SDO_ABORT_READ_ONLY, ecat.SDO_ABORT_UNSUPPORTED_ACCESS})
#: (index, subindex) -> (name, struct format) of what the driver commands and reads
NEEDED_OUTPUTS = {(0x6040, 0): ("controlword", "H"), (0x607A, 0): ("target position", "i")}
NEEDED_INPUTS = {(0x6041, 0): ("statusword", "H"), (0x6064, 0): ("position actual value", "i")}
NEEDED_TEXT = ("this CSP driver needs controlword 0x6040:00 (16 bit) and target position 0x607A:00 (32 bit) "
               "in the outputs, statusword 0x6041:00 (16 bit) and position actual 0x6064:00 (32 bit) in the inputs")


class MappingError(ValueError):
    """The drive's mapping cannot carry what the driver needs (the message names what is missing)."""


@dataclass(frozen=True)
class Assignment:
    """What one sync manager's assignment object holds, as read from the drive."""

    assign: int  # 0x1C12 (outputs) or 0x1C13 (inputs)
    pdos: tuple[int, ...]
    entries: tuple[int, ...]

    def describe(self) -> str:
        """``0x1C12 -> 0x1600: 0x6040:00/16, 0x607A:00/32``."""
        entries = ", ".join("padding/%d" % b if i == ecat.PDO_PADDING_INDEX else f"0x{i:04X}:{s:02X}/{b}"
                            for i, s, b in map(ecat.decode_pdo_entry, self.entries))
        return f"0x{self.assign:04X} -> {', '.join(f'0x{p:04X}' for p in self.pdos) or 'nothing'}: {entries or 'no entries'}"


def sm_mapping_writes() -> tuple[tuple[int, tuple[tuple[int, int, bytes], ...]], ...]:
    """``protocol.csp_mapping_writes`` grouped by sync manager: ((0x1C12, writes), (0x1C13, writes))."""
    groups: dict[int, list[tuple[int, int, bytes]]] = {ecat.SM2_PDO_ASSIGN: [], ecat.SM3_PDO_ASSIGN: []}
    for write in ecat.csp_mapping_writes():
        index = write[0]
        outputs = index == ecat.SM2_PDO_ASSIGN or index in ecat.RXPDO_MAPPING_RANGE
        groups[ecat.SM2_PDO_ASSIGN if outputs else ecat.SM3_PDO_ASSIGN].append(write)
    return tuple((assign, tuple(writes)) for assign, writes in groups.items())


def read_assignment(sdo_read: Callable[[int, int], bytes], assign: int) -> Assignment:
    """Read 0x1C12 or 0x1C13, each PDO it assigns and that PDO's entries (raises what ``sdo_read`` raises)."""
    def number(index: int, subindex: int) -> int:
        return int.from_bytes(sdo_read(index, subindex), "little")

    pdos = tuple(number(assign, k) for k in range(1, number(assign, 0) + 1))
    entries = tuple(number(pdo, j) for pdo in pdos for j in range(1, number(pdo, 0) + 1))
    return Assignment(assign, pdos, entries)


class MappedImage:
    """The outputs and inputs of one drive as its mapping lays them out (module docstring)."""

    def __init__(self, outputs: Assignment, inputs: Assignment, held: Callable[[int, int], bytes]) -> None:
        """Lay the image out.

        Args:
            outputs: The drive's 0x1C12 as read.
            inputs: The drive's 0x1C13 as read.
            held: (index, subindex) -> the bytes an output the driver does not command is sent with.

        Raises:
            MappingError: A needed object missing or at another size, or a bit-packed entry.
        """
        self.outputs, self.inputs = outputs, inputs
        self.own = outputs.entries == ecat.RXPDO_ENTRIES and inputs.entries == ecat.TXPDO_ENTRIES
        if self.own:  # this rig's mapping: the one-call structs
            self.pack: Callable[[int, int], bytes] = ecat.RXPDO_STRUCT.pack
            self.unpack: Callable[[bytes], tuple[int, int]] = ecat.TXPDO_STRUCT.unpack
            self.rx_size, self.tx_size = ecat.RXPDO_SIZE, ecat.TXPDO_SIZE
            return
        out_fmt, args, where = "<", [], {}
        for index, subindex, _offset, size in _layout(outputs):
            key = (index, subindex)
            if key in NEEDED_OUTPUTS:
                out_fmt += _needed(NEEDED_OUTPUTS, key, size, outputs)
                where[key] = len(args)
                args.append(0)
            elif index == ecat.PDO_PADDING_INDEX:
                out_fmt += f"{size}x"
            else:
                value = held(index, subindex)
                if len(value) != size:
                    raise MappingError(f"0x{index:04X}:{subindex:02X} mapped with {size} byte(s) in {outputs.describe()} "
                                       f"reads {len(value)} byte(s) by SDO: expected the mapped size")
                out_fmt += f"{size}s"
                args.append(value)
        in_fmt, order = "<", []
        for index, subindex, _offset, size in _layout(inputs):
            key = (index, subindex)
            if key in NEEDED_INPUTS:
                in_fmt += _needed(NEEDED_INPUTS, key, size, inputs)
                order.append(key)
            else:
                in_fmt += f"{size}x"
        for needed, assignment, found in ((NEEDED_OUTPUTS, outputs, where), (NEEDED_INPUTS, inputs, order)):
            missing = [key for key in needed if key not in found]
            if missing:
                index, subindex = missing[0]
                raise MappingError(f"the drive's mapping {assignment.describe()} has no 0x{index:04X}:{subindex:02X} "
                                   f"({needed[missing[0]][0]}): {NEEDED_TEXT}")
        out_struct, in_struct = struct.Struct(out_fmt), struct.Struct(in_fmt)
        self.rx_size, self.tx_size = out_struct.size, in_struct.size
        i_cw, i_target = where[(0x6040, 0)], where[(0x607A, 0)]
        swapped = order[0] != (0x6041, 0)

        def pack(controlword: int, counts: int) -> bytes:
            args[i_cw], args[i_target] = controlword, counts
            return out_struct.pack(*args)

        def unpack(data: bytes) -> tuple[int, int]:
            a, b = in_struct.unpack(data)
            return (b, a) if swapped else (a, b)

        self.pack, self.unpack = pack, unpack

    def describe(self) -> str:
        """Both assignments as read, with the image sizes."""
        return f"outputs {self.outputs.describe()} ({self.rx_size} bytes); inputs {self.inputs.describe()} ({self.tx_size} bytes)"


def _layout(assignment: Assignment) -> tuple[tuple[int, int, int, int], ...]:
    try:
        return ecat.pdo_layout(assignment.entries)
    except ValueError as err:
        raise MappingError(f"{err} in {assignment.describe()}") from None


def _needed(needed: dict[tuple[int, int], tuple[str, str]], key: tuple[int, int], size: int, assignment: Assignment) -> str:
    name, fmt = needed[key]
    if size != struct.calcsize(fmt):
        raise MappingError(f"0x{key[0]:04X}:{key[1]:02X} ({name}) mapped with {size * 8} bits in {assignment.describe()}: "
                           f"expected {struct.calcsize(fmt) * 8}")
    return fmt
