"""The driver's PDO variables bound once per mapping: the per-tick reads and writes of a CiA 402 drive's
PDOs without canopen's lookups by name.

canopen's ``PdoMap["Statusword"].raw`` finds the variable by walking the map and comparing names,
formats a debug text and slices the frame, on every access; the control loop does this seven
times a tick. ``PdoBinding`` finds each named variable once (after the driver wrote the mapping)
and reads or writes it in the PDO's current data with one ``struct`` call.

Decisions taken here:

* Bound only where canopen's own path is one byte-aligned slice of the variable's full size with
  a plain ``struct`` (all objects this driver maps); anything else (a bit field, a type without a
  ``struct``) keeps canopen's ``PdoVariable.raw``, so the values are the same either way.
* A frame too short for a bound variable raises canopen's own ``ObjectDictionaryError`` with its
  message ("Mismatch between expected and actual data size"), as ``PdoVariable.raw`` would; the
  driver turns it into the same ``ProtocolError``.
* Writes still go through the object's ``encode_raw`` (its range warning and its ``ValueError``
  for a value that does not fit), then into the PDO's data at the variable's offset, which is
  what canopen's ``PdoVariable.set_data`` does for an aligned variable.
* The binding holds the ``PdoMap`` objects, not their data: canopen replaces a received TPDO's
  ``data`` with each frame, and a read must see the latest one.
"""
from __future__ import annotations

import struct
from typing import Any

from canopen.objectdictionary import ObjectDictionaryError

_SIZE_MISMATCH = "Mismatch between expected and actual data size"  # canopen's ODVariable.decode_raw text


class BoundVariable:
    """One mapped variable of one PDO, read and written at its byte offset."""

    __slots__ = ("_offset", "_pdo", "_size", "_struct", "_var")

    def __init__(self, pdo: Any, var: Any) -> None:
        """Bind ``var`` (a canopen ``PdoVariable``) of ``pdo`` (its ``PdoMap``).

        Raises:
            ValueError: The variable cannot be bound (not byte-aligned, or no plain struct).
        """
        st = var.od.STRUCT_TYPES.get(var.od.data_type)
        if (var.offset % 8 or var.length % 8 or type(st) is not struct.Struct or st.size * 8 != var.length
                or len(var.od) != var.length):
            raise ValueError(f"{var.name}: not a byte-aligned plain variable")
        self._pdo, self._offset, self._size, self._struct, self._var = pdo, var.offset // 8, st.size, st, var

    def get(self) -> int | float:
        """The variable's value in the PDO's last data (``PdoVariable.raw``).

        Raises:
            ObjectDictionaryError: The data is too short for the variable.
        """
        data = self._pdo.data
        if len(data) < self._offset + self._size:
            raise ObjectDictionaryError(_SIZE_MISMATCH)
        return self._struct.unpack_from(data, self._offset)[0]

    def set(self, value: int) -> None:
        """Put ``value`` into the PDO's data (``PdoVariable.raw = value``).

        Raises:
            ValueError: ``value`` does not fit the object's type.
        """
        raw = self._var.od.encode_raw(value)
        self._pdo.data[self._offset:self._offset + len(raw)] = raw


class _Unbound:
    """canopen's own path for a variable ``BoundVariable`` does not take."""

    __slots__ = ("_var",)

    def __init__(self, var: Any) -> None:
        self._var = var

    def get(self) -> int | float:
        """``PdoVariable.raw``.

        Raises:
            ObjectDictionaryError: The data does not fit the variable.
        """
        return self._var.raw

    def set(self, value: int) -> None:
        """``PdoVariable.raw = value``.

        Raises:
            ValueError: ``value`` does not fit the object's type.
        """
        self._var.raw = value


class PdoBinding:
    """Named variables of a node's RPDOs or TPDOs, each found once in the first PDO that maps it."""

    def __init__(self, maps: Any, numbers: tuple[int, ...]) -> None:
        """Bind nothing yet; ``maps`` is canopen's ``node.rpdo`` or ``node.tpdo``, searched in ``numbers``' order."""
        self._maps, self._numbers = maps, numbers
        self._vars: dict[str, BoundVariable | _Unbound] = {}

    def __getitem__(self, name: str) -> BoundVariable | _Unbound:
        """The variable ``name`` as the first of the PDOs maps it.

        Raises:
            KeyError: None of the PDOs maps it.
        """
        found = self._vars.get(name)
        if found is None:
            found = self._find(name)
            self._vars[name] = found
        return found

    def _find(self, name: str) -> BoundVariable | _Unbound:
        for number in self._numbers:
            pdo = self._maps[number]
            try:
                var = pdo[name]
            except KeyError:
                continue
            try:
                return BoundVariable(pdo, var)
            except ValueError:
                return _Unbound(var)
        raise KeyError(name)


__all__ = ["BoundVariable", "PdoBinding"]
