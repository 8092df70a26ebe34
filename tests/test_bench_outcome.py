"""The bench's exit status says when any row faulted (issue 19 item 1): 0 none, 5 some, 3 all."""
from __future__ import annotations

import subprocess
import sys

from hil.benchmark.outcome import EXIT_ALL_FAULTED, EXIT_SOME_FAULTED, exit_status


def _row(fault: str | None, status: int = 0, controller: str = "impedance") -> dict[str, object]:
    return {"rig": "r", "scenario": "s", "controller": controller, "status": 3 if fault else status, "fault": fault}


def test_no_faulted_row_is_0() -> None:
    assert exit_status([_row(None), _row(None)]) == (0, None)


def test_some_faulted_rows_are_5_and_named() -> None:
    status, why = exit_status([_row(None), _row("force 100.9 N > 80 N at 12.4 s", controller="nn_impedance")])
    assert status == EXIT_SOME_FAULTED == 5
    assert why is not None and "1 of the 2 runs" in why and "nn_impedance: force 100.9 N" in why


def test_a_row_with_a_non_zero_status_and_no_fault_text_counts() -> None:
    status, why = exit_status([_row(None), _row(None, status=4)])
    assert status == 5 and why is not None and "exit 4" in why


def test_every_faulted_row_is_3() -> None:
    status, why = exit_status([_row("a"), _row("b")])
    assert status == EXIT_ALL_FAULTED == 3 and why is not None and "every one of the 2 runs" in why


def test_the_help_lists_the_statuses() -> None:
    out = subprocess.run([sys.executable, "-m", "hil.cli", "bench", "--help"], capture_output=True, text=True,
                         timeout=60).stdout
    assert "5    every run ran, some ended in a fault" in out
