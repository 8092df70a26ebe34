"""RowEncoder.encode_many (one orjson dump and one split per batch) against the per-value texts.

The reference is the row's :func:`number_texts` put into the text template (``encode_texts``),
which formats each value on its own: the batch's column-wise cuts (the rows' brackets, the
integer fields' ``.0``) must give the same bytes for every value orjson can write.
"""
from __future__ import annotations

import math
import random

import numpy as np
import pytest

from hil.wire.schema import RowEncoder, number_texts

FIELDS = ("t", "tick", "f", "fd", "x", "x_cmd", "mode", "contact", "f_true", "lateness_us", "valid",
          "sigma", "e_f_N")
SPECIALS = (0.0, -0.0, math.nan, math.inf, -math.inf, 1e16, -1e16, 1e16 - 2, 2.0 ** 53, 9999999999999998.0,
            1e15, 0.5, -1.5, 1e-7, 5e-324, 1.7976931348623157e308, 12.0, -3.0)


def _rows(rnd: random.Random, count: int, width: int) -> list[tuple[float, ...]]:
    rows = []
    for k in range(count):
        row = [k * 0.002] + [rnd.uniform(-1e3, 1e3) for _ in range(width - 1)]
        for i in range(width):
            c = rnd.random()
            if c < 0.25:
                row[i] = rnd.choice(SPECIALS)
            elif c < 0.45:
                row[i] = float(rnd.randrange(-10 ** rnd.randrange(1, 17), 10 ** rnd.randrange(1, 17)))
        rows.append(tuple(row))
    return rows


def _reference(enc: RowEncoder, row: tuple[float, ...]) -> bytes:
    return enc.encode_texts(number_texts(row))


@pytest.mark.parametrize("fields", [FIELDS, ("t",), ("t", "tick"), ("t", "a%b", "mode", 'q"x'), ("t", "σ", "valid")])
def test_encode_many_is_the_per_value_encoding(fields: tuple[str, ...]) -> None:
    rnd = random.Random(18)
    enc = RowEncoder(fields)
    for count in (1, 2, 3, 250):
        rows = _rows(rnd, count, len(fields))
        assert enc.encode_many(rows) == [_reference(enc, r) for r in rows]
        assert [enc.encode(r) for r in rows] == [_reference(enc, r) for r in rows]
    assert enc.encode_many([]) == []


def test_encode_many_takes_lists_ints_and_numpy_scalars() -> None:
    enc = RowEncoder(FIELDS)
    rows = _rows(random.Random(3), 20, len(FIELDS))
    want = [_reference(enc, r) for r in rows]
    assert enc.encode_many([list(r) for r in rows]) == want
    assert enc.encode_many([[np.float64(v) for v in r] for r in rows]) == want
    assert enc.encode_many(np.array(rows)) == want
    # a Python int is written as orjson writes it, as the per-row encoding always did
    assert enc.encode((0.5, 7) + (1.0,) * (len(FIELDS) - 2)).startswith(b'{"t":0.5,"tick":7,"f":1.0,')


def test_encode_many_refuses_a_row_of_the_wrong_length() -> None:
    enc = RowEncoder(FIELDS)
    good = (0.0,) * len(FIELDS)
    with pytest.raises(ValueError, match="sample row has 12 values, expected 13"):
        enc.encode_many([good, good[:-1] + (1.0, 2.0)[:0], good])
