"""The JR3 twin's words as the receiver's PCI map holds them: each 16-bit word in a 32-bit slot
(sign-extended), the blocks the twin publishes each step packed by one struct, and the check of
six-axis parameters.

Decisions taken here:

* One precompiled struct per block the twin rewrites every step (raw channels, filters, counts)
  instead of numpy on 6 x 7 values: numpy cost a lockstep tick of seed 000 ~60k instructions more.
"""
from __future__ import annotations

import math
import struct
from collections.abc import Sequence

import numpy as np

from drivers.jr3 import protocol as p

RAW_BLOCK = struct.Struct("<" + "Ii8x" * 7 + "I12x" * 9)
"""Raw channels 0..15 (raw_time, raw_data, two reserved words): 0 the excitation, 1..6 the axes."""
FILTER_BLOCK = struct.Struct("<" + "6i8x" * p.N_FILTERS)
"""filter0..6: fx fy fz mx my mz, v1 v2 zero."""
COUNT_BLOCK = struct.Struct("<10i")
"""count1..6, error_count (0), count_x, warnings, errors."""


def slots(values: Sequence[int] | np.ndarray) -> np.ndarray:
    """Words (int or float counts) as PCI slots, as ``slot`` does one."""
    w = np.asarray(values).astype(np.int64) & 0xFFFF
    return (w | np.where(w & 0x8000, 0xFFFF0000, 0)).astype(np.uint32)


def slot(value: int) -> int:
    """A word as its PCI slot: the low half the word, the upper half its sign extension."""
    w = value & 0xFFFF
    return w | 0xFFFF0000 if w & 0x8000 else w


def six(values: Sequence[float], name: str, lo: float | None = None) -> tuple[float, ...]:
    out = tuple(float(v) for v in values)
    if len(out) != 6 or not all(math.isfinite(v) and (lo is None or v >= lo) for v in out):
        bound = f" >= {lo}" if lo is not None else ""
        raise ValueError(f"JR3 twin {name} = {tuple(values)!r}: expected six finite numbers{bound} (N, N*m)")
    return out
