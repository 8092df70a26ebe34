"""hil rerun's verdict: byte for byte, else value for value (a recording by an older release wrote
integers as floats), and any real difference named at its tick; the rerun's default name keeps a
dotted stem (the milliseconds of the default recording name)."""
from __future__ import annotations

import json
from pathlib import Path

from mcap.writer import Writer

from hil.tools.rerun import default_rerun_path
from hil.tools.rerun_compare import compare_telemetry
from hil.wire.schema import TELEMETRY_TOPIC


def _write(path: Path, rows: list[bytes]) -> None:
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema("hil.Sample", "jsonschema", b"{}")
        cid = w.register_channel(TELEMETRY_TOPIC, "json", sid)
        for i, row in enumerate(rows):
            w.add_message(cid, log_time=i, publish_time=i, data=row)
        w.finish()


def _rows(integer: bool, f_at_2: float = 1.5) -> list[bytes]:
    out = []
    for k in range(4):
        tick: float = k if integer else float(k)
        out.append(json.dumps({"t": k * 0.002, "tick": tick, "f": f_at_2 if k == 2 else 1.0}).encode())
    return out


def test_identical_bytes_match_byte_for_byte(tmp_path: Path) -> None:
    _write(tmp_path / "a.mcap", _rows(True))
    _write(tmp_path / "b.mcap", _rows(True))
    c = compare_telemetry(tmp_path / "a.mcap", tmp_path / "b.mcap")
    assert c.matched and c.by_value == 0 and "byte for byte" in c.text()


def test_floats_written_by_an_older_release_match_by_value_and_say_so(tmp_path: Path) -> None:
    _write(tmp_path / "old.mcap", _rows(False))
    _write(tmp_path / "new.mcap", _rows(True))
    c = compare_telemetry(tmp_path / "old.mcap", tmp_path / "new.mcap")
    assert c.matched and c.by_value == 4
    assert "value for value" in c.text() and "older release" in c.text()


def test_a_changed_value_is_a_mismatch_named_at_its_tick(tmp_path: Path) -> None:
    _write(tmp_path / "old.mcap", _rows(False))
    _write(tmp_path / "new.mcap", _rows(True, f_at_2=1.50000001))
    c = compare_telemetry(tmp_path / "old.mcap", tmp_path / "new.mcap")
    assert not c.matched and c.index == 2 and c.tick == 2
    assert "tick 2" in c.text()


def test_the_rerun_name_keeps_a_dotted_stem(tmp_path: Path) -> None:
    rec = tmp_path / "default-20261223-211403.123.mcap"
    assert default_rerun_path(rec) == str(tmp_path / "default-20261223-211403.123-rerun.mcap")
    (tmp_path / "default-20261223-211403.123-rerun.mcap").touch()
    assert default_rerun_path(rec) == str(tmp_path / "default-20261223-211403.123-rerun-2.mcap")
