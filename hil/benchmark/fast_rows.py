"""``hil bench --twins fast``: rows run on fast twins, marked as not comparable with the papers.

Decisions taken here:

* A bench on fast twins (plain models, ``hil run --twins fast``) still runs, and compares none of
  its rows with its paper: each row carries ``twins = "fast"`` and ``paper_comparison =
  "fast twins: not comparable with the paper"`` in ``--json``, no paper figure and no ratio to the
  paper (``paper`` empty, ``paper_max_err_N`` null, so ``bench.md``'s paper columns read "-"), and
  ``bench.md`` says so under its title and in each rig's notes. Chosen over refusing the bench
  outright: a sweep over controllers or scenarios is what fast twins are for, and a method's
  figures against its own baseline on the same twins still mean something; only the paper's
  figures, measured on the real bench, are out of reach of a model without the wire.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

#: what every row of a bench on fast twins says instead of its paper's figures
FAST_NOT_COMPARABLE = "fast twins: not comparable with the paper"


def unpaper_fast_row(row: dict[str, Any]) -> None:
    """A row run on fast twins loses its paper figures and says why (module docstring)."""
    if row.get("twins") == "fast":
        row["paper"], row["paper_max_err_N"], row["paper_comparison"] = {}, None, FAST_NOT_COMPARABLE


def mark_report(path: str) -> None:
    """``bench.md`` says under its title that every row ran on fast twins."""
    p = Path(path)
    lines = p.read_text(encoding="utf-8").split("\n")
    lines[1:1] = ["", f"**{FAST_NOT_COMPARABLE}**: every row ran with --twins fast; no paper figure or ratio is given."]
    p.write_text("\n".join(lines), encoding="utf-8")


def fast_notes(benches: Mapping[str, Any]) -> dict[str, Any]:
    """Each rig's ``BenchConfig`` with its notes opened by the fast twins' mark."""
    head = f"**{FAST_NOT_COMPARABLE}** (every row ran with --twins fast: no paper figure or ratio is given)."
    return {n: dataclasses.replace(b, notes=f"{head}\n\n{b.notes}") for n, b in benches.items()}
