"""The bench's exit status from its rows, and the epilog that documents it.

Decisions taken here:

* A row that ended in a fault is a measured outcome, not a failed bench (seed 000's network on
  steel faults, the paper's baseline loses seed 004's ramp): the bench still writes every figure
  and bench.md. But a script running the bench must be able to tell, from the status alone,
  whether every row ran to its end, so "some rows faulted" has a status of its own (5), beside
  "every row faulted" (3: no controller was measured at all). ``make bench`` accepts 5 and says so.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

EXIT_SOME_FAULTED = 5
EXIT_ALL_FAULTED = 3

EXIT_STATUSES = """exit status:
  0    every run ran to its end without a fault (bench.md and --json written)
  1    a run could not be made (a worker's error, a worker killed, a recording cut short), named
  2    a config error, a bad option, or DIR in use by another bench (nothing run)
  3    every run ended in a fault (bench.md written, every row marked: no controller was measured)
  5    every run ran, some ended in a fault (bench.md written, those rows marked)
  130  stopped by a signal (the runs killed, no bench.md)"""


def _faulted(rows: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    return [r for r in rows if r.get("status") != 0 or r.get("fault")]


def _name(row: Mapping[str, Any]) -> str:
    what = row.get("fault") or f"exit {row.get('status')}"
    return f"{row.get('rig')} {row.get('scenario')} {row.get('controller')}: {what}"


def exit_status(rows: Sequence[Mapping[str, Any]]) -> tuple[int, str | None]:
    """The bench's exit status for its finished rows, and the line that explains it (None for 0).

    Args:
        rows: the bench's rows (each with ``status`` and ``fault``, as ``hil.benchmark.runner``
            makes them).

    Returns:
        (status, message): 0 and None when no row faulted; 3 when every row did; 5 when some did.
    """
    faulted = _faulted(rows)
    if not rows or not faulted:
        return 0, None
    if len(faulted) == len(rows):
        return EXIT_ALL_FAULTED, (f"every one of the {len(rows)} runs ended in a fault (first: "
                                  f"{_name(faulted[0])}); exit {EXIT_ALL_FAULTED}")
    shown = "; ".join(_name(r) for r in faulted[:3]) + ("; ..." if len(faulted) > 3 else "")
    return EXIT_SOME_FAULTED, (f"{len(faulted)} of the {len(rows)} runs ended in a fault, their rows marked "
                               f"in bench.md ({shown}); exit {EXIT_SOME_FAULTED}")
