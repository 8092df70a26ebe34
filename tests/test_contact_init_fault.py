"""A fault that ends ``init`` makes no contact out of the untared force (issue 20 item 9).

Before the tare the force reads the sensor's static offset (about 1.5 N on the default rig,
above its 1 N contact threshold). A drive fault in ``init`` used to end the mode, and the same
tick judged that untared force: a ``contact_made`` event with f = 1.54 N and x = null. Lockstep
runs of the default rig with the drive failing during the tare, then a run without a fault
(contact is still found once the sensor is zeroed).
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

from rigutil import DEFAULT_RIG, ROOT


def _run(out: Path, *fault: str) -> list[dict]:
    p = subprocess.run([sys.executable, "-m", "hil.cli", "run", str(DEFAULT_RIG), "--lockstep", "--duration", "1.5",
                        "--seed", "3", "--no-telemetry", "--record", str(out), *fault],
                       cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert p.returncode == (3 if fault else 0), p.stdout + p.stderr
    with open(out, "rb") as fh:
        return [json.loads(m.data) for _s, _c, m in make_reader(fh).iter_messages(topics=["/event"])]


@pytest.mark.parametrize("fault", ["axis:disconnect@0.05", "axis:fault@0.1", "axis:quick_stop@0.1"])
def test_a_fault_in_init_makes_no_contact(tmp_path: Path, fault: str) -> None:
    events = _run(tmp_path / "run.mcap", "--fault", fault)
    modes = [(e["previous"], e["mode"]) for e in events if e["kind"] == "mode"]
    assert modes[0] == ("init", "fault"), modes          # the fault did end init
    assert [e for e in events if e["kind"] == "contact_made"] == []


def test_contact_is_still_made_after_the_tare(tmp_path: Path) -> None:
    events = _run(tmp_path / "run.mcap")
    made = [e for e in events if e["kind"] == "contact_made"]
    assert made and made[0]["x"] is not None and made[0]["f"] > 1.0
