"""The EtherCAT twin's process image as its PDO mapping lays it out, and the fixed mappings a drive
may ship with (the ``pdo_mapping`` parameter of the ethercat twin kind, issue 21).

A drive with a **writable** mapping (the twin's default) takes whatever 0x1600/0x1A00/0x1C12/0x1C13
the master writes in PRE-OP; the twin then requires this rig's CSP mapping (controlword + target
position / statusword + position actual) before SAFE-OP. A drive with a **fixed** mapping has those
objects read-only, holding its vendor's mapping: the master must read the mapping and lay its
process image out as the drive does.

Decisions taken here (the twin's, where no primary source gives a drive's exact default):

* ``"fixed"`` is the object list docs/protocols.md gives for a Panasonic MINAS-A6 (RxPDO 0x1600:
  0x6040, 0x6060, 0x6071, 0x6072, 0x607A, 0x6080, 0x60B8, 0x60FF, 0x60B0; TxPDO 0x1A00: 0x603F,
  0x6041, 0x6061, 0x6064, 0x606C, 0x6077, 0x60B9, 0x60BA, 0x60FD) in that order, each at its
  object's own size, packed: 25 bytes each way, controlword at byte 0 and target position at byte
  7, statusword at byte 2 and position actual at byte 5. ``"fixed_padded"`` is the layout a pysoem
  user gives for his drive (pysoem issue 74): outputs controlword, target position, target velocity,
  modes of operation and a padding byte; inputs statusword, position actual, position demand
  (0x6062 here: the issue's "demand" object), modes of operation display and a padding byte (its
  manufacturer-specific demand current is left out). Padding is mapped as index 0 with its bit
  length, as ESI files map it.
* A write to a fixed mapping or assignment object answers SDO abort 0x06010002 (attempt to write a
  read-only object): Beckhoff's SSC answers that for an entry without write access, which is how
  it serves a fixed assignment.
* Objects of a fixed mapping the twin does not model (velocity and torque actual, touch probe,
  digital inputs, target velocity and torque, position offset) read 0 and, mapped in the outputs,
  are stored in the object dictionary and otherwise ignored. 0x6060, 0x6072 and 0x6080 mapped in the
  outputs set the drive's mode and limits every cycle, as on a drive where the PDO overwrites the
  SDO-written value: a master must send what it wants there.
* A fixed mapping without the controlword or the target position leaves the drive with 0 for it
  (no command: it stays disabled); one without the statusword or position actual sends none. The
  master has to refuse such a drive; the twin serves it as it is.
* The writable mapping keeps the packed 6-byte images of ``drivers.ethercat.protocol`` and their
  one-call structs: the image a fixed mapping lays out is built once, at construction.
"""
from __future__ import annotations

import struct
from typing import Callable

import drivers.profiles.cia402 as p402
from drivers.ethercat import protocol as ecat
from sim_devices.twins.ethercat.object_dictionary import Entry

PDO_MAPPINGS = ("writable", "fixed", "fixed_padded")


def _e(index: int, bits: int) -> int:
    return ecat.pdo_entry(index, 0, bits) if index else bits  # index 0: padding of ``bits``


#: name -> (RxPDO 0x1600 entries, TxPDO 0x1A00 entries) (module docstring)
FIXED_MAPPINGS: dict[str, tuple[tuple[int, ...], tuple[int, ...]]] = {
    "fixed": (
        tuple(_e(i, b) for i, b in ((0x6040, 16), (0x6060, 8), (0x6071, 16), (0x6072, 16), (0x607A, 32), (0x6080, 32),
                                    (0x60B8, 16), (0x60FF, 32), (0x60B0, 32))),
        tuple(_e(i, b) for i, b in ((0x603F, 16), (0x6041, 16), (0x6061, 8), (0x6064, 32), (0x606C, 32), (0x6077, 16),
                                    (0x60B9, 16), (0x60BA, 32), (0x60FD, 32))),
    ),
    "fixed_padded": (
        tuple(_e(i, b) for i, b in ((0x6040, 16), (0x607A, 32), (0x60FF, 32), (0x6060, 8), (0, 8))),
        tuple(_e(i, b) for i, b in ((0x6041, 16), (0x6064, 32), (0x6062, 32), (0x6061, 8), (0, 8))),
    ),
}
#: objects a fixed mapping maps that the CSP twin's dictionary lacks: index -> (struct format, access)
EXTRA_OBJECTS: dict[int, tuple[str, str]] = {
    0x6062: ("i", "ro"), 0x6071: ("h", "rw"), 0x6077: ("h", "ro"), 0x60B0: ("i", "rw"), 0x60B8: ("H", "rw"),
    0x60B9: ("H", "ro"), 0x60BA: ("i", "ro"), 0x60FD: ("I", "ro"), 0x60FF: ("i", "rw"),
}


def install_fixed(od: dict[tuple[int, int], Entry], mapping: str) -> None:
    """Make ``od``'s mapping and assignment objects read-only, holding the fixed ``mapping``.

    Raises:
        ValueError: A mapping name not in ``FIXED_MAPPINGS``.
    """
    if mapping not in FIXED_MAPPINGS:
        raise ValueError(f"pdo_mapping = {mapping!r}: expected one of {', '.join(PDO_MAPPINGS)}")
    for pdo in (ecat.RXPDO_MAPPING, ecat.TXPDO_MAPPING):
        for key in [k for k in od if k[0] == pdo]:
            del od[key]
    for pdo, entries in zip((ecat.RXPDO_MAPPING, ecat.TXPDO_MAPPING), FIXED_MAPPINGS[mapping]):
        od[(pdo, 0)] = Entry("B", "ro", len(entries))
        for sub, entry in enumerate(entries, start=1):
            od[(pdo, sub)] = Entry("I", "ro", entry)
    for assign, pdo in ((ecat.SM2_PDO_ASSIGN, ecat.RXPDO_MAPPING), (ecat.SM3_PDO_ASSIGN, ecat.TXPDO_MAPPING)):
        od[(assign, 0)] = Entry("B", "ro", 1)
        od[(assign, 1)] = Entry("H", "ro", pdo)
    for index, (fmt, access) in EXTRA_OBJECTS.items():
        od.setdefault((index, 0), Entry(fmt, access, 0))


class FixedImage:
    """A fixed mapping's process image: the outputs unpacked into the drive, the inputs packed from it."""

    def __init__(self, od: dict[tuple[int, int], Entry], mapping: str,
                 value_of: Callable[[int, int], Callable[[], int]]) -> None:
        """Lay the image out from ``FIXED_MAPPINGS[mapping]`` with the formats of ``od``'s entries.

        Args:
            od: The slave's dictionary (``install_fixed`` done).
            mapping: A key of ``FIXED_MAPPINGS``.
            value_of: (index, subindex) -> a function giving the object's present value.
        """
        rx_entries, tx_entries = FIXED_MAPPINGS[mapping]
        rx, self._rx_keys = _layout(od, rx_entries)
        tx, tx_keys = _layout(od, tx_entries)
        self._rx, self._tx = struct.Struct(rx), struct.Struct(tx)
        self.rx_size, self.tx_size = self._rx.size, self._tx.size
        self._od = od
        self._i_cw = _find(self._rx_keys, p402.OBJ_CONTROLWORD)
        self._i_target = _find(self._rx_keys, p402.OBJ_TARGET_POSITION)
        self._i_sw = _find(tx_keys, p402.OBJ_STATUSWORD)
        self._i_pos = _find(tx_keys, p402.OBJ_POSITION_ACTUAL)
        self._getters = [value_of(*key) for key in tx_keys] + [lambda: 0]  # the last: a sink for what is not mapped

    def outputs(self, data: bytes) -> tuple[int, int]:
        """(controlword, target counts) of an outputs image; the other mapped objects go into the dictionary."""
        values = self._rx.unpack(data)
        for k, key in enumerate(self._rx_keys):
            if k != self._i_cw and k != self._i_target:
                self._od[key].value = values[k]
        values += (0,)  # read at index -1 for what is not mapped
        return values[self._i_cw], values[self._i_target]

    def inputs(self, statusword: int, counts: int) -> bytes:
        """The inputs image with ``statusword`` and ``counts``, the other mapped objects as the drive holds them."""
        values = [get() for get in self._getters]
        values[self._i_sw], values[self._i_pos] = statusword, counts
        return self._tx.pack(*values[:-1])


def _find(keys: list[tuple[int, int]], index: int) -> int:
    return keys.index((index, 0)) if (index, 0) in keys else -1  # -1: the sink (FixedImage)


def _layout(od: dict[tuple[int, int], Entry], entries: tuple[int, ...]) -> tuple[str, list[tuple[int, int]]]:
    fmt, keys = "<", []
    for index, subindex, _offset, size in ecat.pdo_layout(entries):
        if index == ecat.PDO_PADDING_INDEX:
            fmt += f"{size}x"  # packs nothing, unpacks nothing
            continue
        fmt += od[(index, subindex)].fmt
        keys.append((index, subindex))
    return fmt, keys
