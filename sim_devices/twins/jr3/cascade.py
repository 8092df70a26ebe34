"""The JR3 twin's filter cascade on Python floats: the first-order filter's closed form per chunk,
which samples each filter of the cascade runs on, and the rounding the twin uses.

``sim_devices.twins.jr3.twin`` computes its samples with these (its module docstring says why on
Python floats and how the numbers stay those of the numpy form it had before).
"""
from __future__ import annotations

import functools
import math

ALPHA = 1.0 - math.exp(-2.0 * math.pi / 16.0)
"""First-order step per update for a cutoff of 1/16 of the update rate."""
CHUNK = 32
"""Samples per closed-form step of ``lowpass`` (c^-32 ~ 3e5 keeps float64 exact enough)."""
C = 1.0 - ALPHA
"""The filter's decay per update, 1 - ALPHA."""
POW = [C ** k for k in range(1, CHUNK + 1)]
"""C^1 .. C^CHUNK (Python's ``**`` gives the floats ``C ** np.arange(1, CHUNK + 1)`` did)."""
ROUND = 1.5 * 2.0 ** 52
"""Added and taken away, rounds a float below 2^51 to an integer, ties to even (IEEE arithmetic)."""


TAKES_PERIOD = 4 ** 6
"""The pattern of which filters run at which sample repeats every 4^6 samples."""


@functools.lru_cache(maxsize=1024)
def filter_takes(k0: int, n: int) -> tuple[tuple[int, ...], ...]:
    """The samples each filter m >= 2 runs on in the ``n`` samples after sample ``k0`` (every
    4^(m-1) samples, on filter m-1's outputs), as indices into filter m-1's outputs there; one
    tuple per filter from filter 2 on, stopping at the first that does not run (cached: a world
    steps by the same ``n`` each time, so a few hundred patterns repeat)."""
    out: list[tuple[int, ...]] = []
    prev = list(range(k0 + 1, k0 + n + 1))
    for q in (4, 16, 64, 256, 1024):
        take = tuple(j for j, k in enumerate(prev) if k % q == 0)
        if not take:
            break
        out.append(take)
        prev = [prev[j] for j in take]
    return tuple(out)


@functools.lru_cache(maxsize=1024)
def held_plan(k0: int, n: int) -> tuple[tuple[tuple[float, float, int], ...], tuple[tuple[tuple[float, int], ...], ...]]:
    """``filter_takes(k0, n)`` as the twin's held-load path walks it (``n`` <= CHUNK): filter 2's
    samples as (c^i, c^(j+1), j) (its own power, filter 1's power at the sample it takes, the
    sample), and for each filter after it its samples as (c^i, j); built once per pattern, so no
    world step zips them again."""
    takes = filter_takes(k0, n)
    first = tuple((POW[i], POW[j], j) for i, j in enumerate(takes[0])) if takes else ()
    return first, tuple(tuple(zip(POW, take)) for take in takes[1:])


def held_sums(x: float, n: int) -> list[float]:
    """alpha * acc_k for k = 1..n of ``lowpass``'s closed form on ``n`` (<= CHUNK) samples of one
    input ``x``: acc_k = acc_(k-1) + x / c^k from 0.0, summed in order, as ``lowpass`` forms them
    (the twin's held-load path looks them up per x: they depend on x alone)."""
    acc, out = 0.0, []
    for c in POW[:n]:
        acc += x / c
        out.append(ALPHA * acc)
    return out


def lowpass(y0: float, x: list[float]) -> list[float]:
    """The first-order filter y_k = y_(k-1) + alpha (x_k - y_(k-1)) over ``x``, from ``y0``.

    Closed form per chunk of ``CHUNK`` inputs counted from the first of ``x``:
    y_k = c^k (y_0 + alpha * sum_(j<=k) c^-j x_j), c = 1 - alpha, summed in order, so each output
    is the float64 value the earlier numpy form (``np.cumsum`` per chunk) gave.
    """
    out: list[float] = []
    y = y0
    alpha, pw = ALPHA, POW
    for s in range(0, len(x), CHUNK):
        acc = 0.0
        for c, v in zip(pw, x[s:s + CHUNK]):
            acc += v / c
            y = c * (y0 + alpha * acc)
            out.append(y)
        y0 = y
    return out


__all__ = ["ALPHA", "CHUNK", "POW", "ROUND", "TAKES_PERIOD", "filter_takes", "held_plan", "held_sums", "lowpass"]
