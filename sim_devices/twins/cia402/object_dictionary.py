"""The CANopen twin's object dictionary as canopen's ``LocalNode`` holds it: the stored values
(read through a cache), the PDO configuration they define, the checks a PDO mapping write must
pass, and the error register (0x1001) an error code sets.

The dictionary itself is data in ``drivers.cia402.protocol`` (the driver builds its own from the
same objects); canopen's SDO server stores what the master writes in ``LocalNode.data_store``.

Decisions taken here:

* The PDO configuration is bound once per change of the stored values (``pdo_table``): each valid
  PDO's COB-ID, transmission record and mapped variables, and, when every mapped object is a
  plain integer, one ``struct.Struct`` for the whole frame. The exchange unpacks a frame with it
  in one call, and packs one with it where no mapped object declares a range, instead of looking
  every entry up per frame; anything else (a range whose breach canopen's ``encode_raw`` logs, a
  value that does not fit, an entry naming no object) takes the per-entry path of canopen's
  ``encode_raw``/``decode_raw``, so what is sent, applied, logged and raised is the same either way.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import canopen
from canopen import objectdictionary as od
from canopen.sdo import SdoAbortedError

import drivers.cia402.protocol as cop

PDO_CONFIG = range(0x1400, 0x1C00)
_ABORT_NO_OBJECT = 0x06020000
_ABORT_NOT_MAPPABLE = 0x06040041
_ABORT_PDO_LENGTH = 0x06040042


@dataclass(frozen=True, slots=True)
class BoundPdo:
    """One valid PDO as the stored values configure it, bound for the per-frame exchange.

    Attributes:
        number: The PDO number (1-4).
        cob: Its 11-bit COB-ID.
        trans: Transmission type (communication record sub-index 2).
        inhibit_100us: Inhibit time (sub-index 3), in 100 µs (TPDOs; 0 for RPDOs).
        event_timer_ms: Event timer (sub-index 5), ms (TPDOs; 0 for RPDOs).
        entries: The mapped (index, subindex, bits).
        length: The bytes the mapping fills (an RPDO shorter than this is refused).
        variables: The mapped objects, or None when an entry names no object of the dictionary.
        codec: The whole frame's struct (module docstring) for decoding, or None for the per-entry path.
        pack: The same struct for encoding where no mapped object declares a range (canopen logs a
            value outside it), else None.
        controlword: The controlword (0x6040) is one of the mapped objects.
    """

    number: int
    cob: int
    trans: int
    inhibit_100us: int
    event_timer_ms: int
    entries: tuple[tuple[int, int, int], ...]
    length: int
    variables: tuple[od.ODVariable, ...] | None
    codec: struct.Struct | None
    pack: struct.Struct | None
    controlword: bool

    def encode(self, values: list[int]) -> bytes:
        """The frame carrying ``values`` (one per entry), as canopen's ``encode_raw`` makes it.

        Raises:
            ValueError: A value does not fit its object's type.
            KeyError: An entry names no object (the per-entry path's lookup).
        """
        if self.pack is not None:
            try:
                return self.pack.pack(*values)
            except struct.error:
                pass  # the per-entry path raises canopen's own error for it
        if self.variables is None:
            raise KeyError(self.entries)
        return b"".join(var.encode_raw(v) for var, v in zip(self.variables, values))


def _bind(number: int, cob: int, record: tuple[int, int, int], entries: tuple[tuple[int, int, int], ...],
          var: Any) -> BoundPdo:
    """A ``BoundPdo`` for ``entries``; ``var(index, subindex)`` looks an object up (KeyError: none)."""
    trans, inhibit, timer = record
    try:
        variables: tuple[od.ODVariable, ...] | None = tuple(var(i, s) for i, s, _b in entries)
    except KeyError:
        variables = None
    codec = None
    ranged = True
    if variables is not None:
        formats = []
        for v, (_i, _s, bits) in zip(variables, entries):
            st = v.STRUCT_TYPES.get(v.data_type)
            # "b"/"B" carry no byte order (one byte has none); 24/40/48/56-bit types are no plain struct
            if (v.data_type not in od.INTEGER_TYPES or type(st) is not struct.Struct or st.size * 8 != bits
                    or not (st.format.startswith("<") or st.format in ("b", "B"))):
                break
            formats.append(st.format.lstrip("<"))
        else:
            codec = struct.Struct("<" + "".join(formats))
            ranged = any(v.min is not None or v.max is not None for v in variables)
    return BoundPdo(number, cob, trans, inhibit, timer, entries, sum(b for _i, _s, b in entries) // 8, variables, codec,
                    None if ranged else codec,
                    any(e[0] == 0x6040 for e in entries))


class DriveDictionary:
    """The drive's object dictionary and the values stored in its ``LocalNode``."""

    def __init__(self, dictionary: od.ObjectDictionary, node: canopen.LocalNode) -> None:
        self._od = dictionary
        self._node = node
        self._stored_cache: dict[tuple[int, int], int] = {}
        self._tables: dict[tuple[int, int], tuple[BoundPdo, ...]] = {}
        self._stored_dirty = False

    def changed(self) -> None:
        """A write or a reset changed the stored values: the next read goes to the data store."""
        self._stored_dirty = True

    def reset(self, *, node: bool) -> None:
        """Drop the stored values a reset restores: the communication area (< 0x2000), or all."""
        for index in list(self._node.data_store):
            if index < 0x2000 or node:
                del self._node.data_store[index]
        self._stored_dirty = True

    def var(self, index: int, subindex: int) -> od.ODVariable:
        """The dictionary's variable at ``index:subindex``.

        Raises:
            KeyError: No such object.
        """
        obj = self._od[index]
        return obj if isinstance(obj, od.ODVariable) else obj[subindex]

    def stored(self, index: int, subindex: int) -> int:
        """The value stored at ``index:subindex`` (its default until written)."""
        # the object dictionary changes only by SDO writes and resets (``Cia402CanTwin._on_write`` and
        # the NMT reset mark the cache dirty); the tick reads it many times per SYNC and substep
        if self._stored_dirty:
            self._stored_cache.clear()
            self._tables.clear()
            self._stored_dirty = False
        key = (index, subindex)
        v = self._stored_cache.get(key)
        if v is None:
            try:
                v = int(self.var(index, subindex).decode_raw(self._node.data_store[index][subindex]))
            except KeyError:
                v = int(self.var(index, subindex).default or 0)
            self._stored_cache[key] = v
        return v

    def pdos(self, comm: int, mapping: int) -> dict[int, tuple[int, tuple[tuple[int, int, int], ...]]]:
        """The valid PDOs of one direction: number -> (COB-ID, mapped (index, subindex, bits))."""
        out = {}
        for n in range(1, 5):
            cob = self.stored(comm + n - 1, 1)
            if cob & cop.PDO_NOT_VALID:
                continue
            count = self.stored(mapping + n - 1, 0)
            entries = tuple(cop.decode_pdo_entry(self.stored(mapping + n - 1, sub)) for sub in range(1, count + 1))
            out[n] = (cob & 0x7FF, entries)
        return out

    def pdo_table(self, comm: int, mapping: int) -> tuple[BoundPdo, ...]:
        """The valid PDOs of one direction, bound (module docstring); rebuilt after a change."""
        if self._stored_dirty:
            self.stored(comm, 1)  # drops every cache
        table = self._tables.get((comm, mapping))
        if table is None:
            tx = comm >= 0x1800
            bound = []
            for n, (cob, entries) in self.pdos(comm, mapping).items():
                trans = self.stored(comm + n - 1, 2)
                # the inhibit time and event timer only where the exchange reads them: event-driven TPDOs
                timed = tx and trans in (254, 255)
                record = (trans, self.stored(comm + n - 1, 3) if timed else 0, self.stored(comm + n - 1, 5) if timed else 0)
                bound.append(_bind(n, cob, record, entries, self.var))
            table = tuple(bound)
            self._tables[(comm, mapping)] = table
        return table

    @staticmethod
    def is_mapping(index: int) -> bool:
        """``index`` is a PDO mapping parameter (0x1600-0x17FF, 0x1A00-0x1BFF)."""
        return 0x1600 <= index < 0x1800 or 0x1A00 <= index < 0x1C00

    def check_mapping(self, index: int, subindex: int, value: int) -> None:
        """Refuse a write of ``value`` to a PDO mapping parameter as CiA 301 says.

        Raises:
            SdoAbortedError: More than 8 entries or 64 bits, or an entry that cannot be mapped.
        """
        if subindex == 0:
            entries = [self.stored(index, sub) for sub in range(1, value + 1)] if value <= 8 else None
            if entries is None or sum(e & 0xFF for e in entries) > 64:
                raise SdoAbortedError(_ABORT_PDO_LENGTH)
        else:
            self._check_mappable(value, tx=index >= 0x1A00)

    def _check_mappable(self, entry: int, *, tx: bool) -> None:
        if entry == 0:
            return
        index, subindex, bits = cop.decode_pdo_entry(entry)
        try:
            var = self.var(index, subindex)
        except KeyError:
            raise SdoAbortedError(_ABORT_NO_OBJECT) from None
        if not var.pdo_mappable or len(var) != bits or (not tx and not var.writable) or (tx and not var.readable):
            raise SdoAbortedError(_ABORT_NOT_MAPPABLE)


#: ``factory_pdos``: PDOs 3 and 4 as a drive may ship them (valid, event-driven, transmission type 255)
FACTORY_PDOS: tuple[tuple[int, int, tuple[tuple[int, int, int], ...]], ...] = (
    (0x1402, 0x1602, ((0x6040, 0, 16), (0x607A, 0, 32))),  # RPDO3: controlword, target position
    (0x1403, 0x1603, ((0x6040, 0, 16), (0x6071, 0, 16))),  # RPDO4: controlword, target torque
    (0x1802, 0x1A02, ((0x6041, 0, 16), (0x6064, 0, 32))),  # TPDO3: statusword, position actual
    (0x1803, 0x1A03, ((0x6041, 0, 16), (0x606C, 0, 32))),  # TPDO4: statusword, velocity actual
)


def factory_pdo_defaults(dictionary: od.ObjectDictionary, node_id: int) -> None:
    """Make PDOs 3 and 4 of ``dictionary`` valid at power-up, mapped as ``FACTORY_PDOS`` (COB-IDs of ``node_id``)."""
    for comm, mapping, entries in FACTORY_PDOS:
        cob = dictionary[comm][1].default & 0x7FF  # the predefined connection set's COB-ID
        dictionary[comm][1].default = cob
        dictionary[comm][2].default = 255
        dictionary[mapping][0].default = len(entries)
        for sub, (index, subindex, bits) in enumerate(entries, start=1):
            dictionary[mapping][sub].default = cop.pdo_entry(index, subindex, bits)


def error_register(code: int) -> int:
    """The error register (0x1001, and an EMCY's second field) for the error ``code``."""
    register = 0x01  # generic error
    register |= {0x2: 0x02, 0x3: 0x04, 0x4: 0x08}.get(code >> 12, 0)
    if code & 0xFF00 == 0x8100:
        register |= 0x10  # communication
    if code & 0xFF00 == 0x8600:
        register |= 0x20  # device profile specific
    return register
