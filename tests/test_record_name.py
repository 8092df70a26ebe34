"""The default recording name keeps its milliseconds, and unit-bearing signals name their unit
(issue 20 item 9)."""
from __future__ import annotations

import dataclasses
import re
import time
from pathlib import Path

from hil.config.load import load_config
from hil.launch import default_record_path
from hil.wire.schema import telemetry_schema
from rigutil import DEFAULT_RIG


def test_the_default_recording_name_keeps_its_milliseconds(tmp_path: Path) -> None:
    cfg = dataclasses.replace(load_config(DEFAULT_RIG), record_dir=str(tmp_path))
    before = time.time()
    first = Path(default_record_path(cfg))
    assert first.parent == tmp_path
    m = re.fullmatch(rf"{re.escape(cfg.name)}-(\d{{8}})-(\d{{6}})\.(\d{{3}})\.mcap", first.name)
    assert m is not None, first.name        # with_suffix used to turn "...-211403.123" into "...-211403.mcap"
    stamp = time.mktime(time.strptime(m[1] + m[2], "%Y%m%d%H%M%S")) + int(m[3]) / 1000
    assert before - 1.0 <= stamp <= time.time() + 1.0
    first.write_bytes(b"")                  # taken: the next one in the same millisecond gets -2
    second = Path(default_record_path(cfg))
    assert second != first and second.suffix == ".mcap"


def test_a_velocity_signal_has_its_unit_in_the_title() -> None:
    rho = telemetry_schema(["t", "rho_mps"])["properties"]["rho_mps"]
    assert rho["title"] == "rho_mps [m/s]" and "m/s" in rho["description"]
