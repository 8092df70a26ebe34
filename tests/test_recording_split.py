"""A recording split every ``[telemetry] split_every_s`` (issue 18 item 4): complete parts, rerunnable.

Before, a run was one file whatever its length, its summary and the recorder's index growing
with it. Now a lockstep run of the default rig with ``split_every_s = 1.7`` (4 s and the safe stop) is three finished
files; every sample is in exactly one of them, in order; ``hil rerun`` given the first part
repeats the run, and its parts hold the same ``/telemetry`` messages.
"""
from __future__ import annotations

import dataclasses
import io
import json
from pathlib import Path

import pytest
from mcap.reader import make_reader

from hil.config.load import load_config
from hil.errors import ConfigError
from hil.launch import run
from hil.telemetry.split import SplitRecorder, part_path, recording_parts
from hil.tools.rerun import rerun
from hil.wire.schema import EVENT_TOPIC, TELEMETRY_TOPIC

RIG = "deploy/rigs/default.toml"


def _telemetry(path: str) -> tuple[list[bytes], dict[str, str]]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None, f"{path} is not finished"
        meta = next(m.metadata for m in reader.iter_metadata() if m.name == "hil")
        f.seek(0)
        data = [m.data for _, _, m in make_reader(f).iter_messages(topics=[TELEMETRY_TOPIC], log_time_order=False)]
    return data, meta


def _lockstep(path: Path, overrides: list[str]) -> int:
    cfg = load_config(RIG, overrides)
    cfg = dataclasses.replace(cfg, telemetry=dataclasses.replace(cfg.telemetry, enabled=False))
    return run(cfg, lockstep=True, duration_s=4.0, record_path=str(path), seed=7, out=io.StringIO())


def test_a_lockstep_run_splits_into_three_complete_rerunnable_parts(tmp_path: Path) -> None:
    whole = tmp_path / "whole.mcap"
    assert _lockstep(whole, []) == 0
    assert recording_parts(whole) == [str(whole)]
    reference, _ = _telemetry(str(whole))

    first = tmp_path / "split.mcap"
    assert _lockstep(first, ["telemetry.split_every_s=1.7"]) == 0
    parts = recording_parts(first)
    assert parts == [str(first), part_path(first, 2), part_path(first, 3)]
    assert sorted(parts) == parts                       # named in order
    assert recording_parts(parts[2]) == parts            # found from any part
    got: list[bytes] = []
    for k, p in enumerate(parts, 1):
        data, meta = _telemetry(p)
        assert meta["split_part"] == str(k) and meta["split_first"] == "split.mcap"
        ts = [json.loads(d)["t"] for d in data]
        assert ts and all(1.7 * (k - 1) <= t < 1.7 * k for t in ts), (k, ts[0], ts[-1])
        with open(p, "rb") as f:   # each part carries what a rerun needs
            reader = make_reader(f)
            assert any(m.name == "hil.rerun" for m in reader.iter_metadata())
            assert any(a.name == "rig.toml" for a in reader.iter_attachments())
        got += data
    assert got == reference          # every message in exactly one part, in order

    out = io.StringIO()
    again = tmp_path / "again.mcap"
    assert rerun(str(first), record_path=str(again), out=out) == 0
    again_parts = recording_parts(again)
    assert len(again_parts) == 3
    assert [d for p in again_parts for d in _telemetry(p)[0]] == reference


def test_events_go_to_the_part_their_time_belongs_to(tmp_path: Path) -> None:
    fields = ("t", "f")
    rec = SplitRecorder(str(tmp_path / "r.mcap"), split_every_s=1.0, rig="r", controller="c", fields=fields)
    rec.write_samples([(k / 10, 1.0) for k in range(15)], 0)       # 0.0 .. 1.4: part 2 is open
    rec.write_event({"t": 0.95, "kind": "late"}, 950_000_000)       # drained after the samples
    rec.write_event({"t": 1.2, "kind": "new"}, 1_200_000_000)
    rec.write_samples([(k / 10, 1.0) for k in range(15, 25)], 0)
    rec.finish()
    assert rec.failure is None and rec.samples_written == 25
    kinds = []
    for p in recording_parts(tmp_path / "r.mcap"):
        with open(p, "rb") as f:
            kinds.append([json.loads(m.data)["kind"] for _, _, m in make_reader(f).iter_messages(topics=[EVENT_TOPIC])])
    assert kinds == [["late"], ["new"], []]


def test_a_taken_part_name_stops_the_recording_not_the_run(tmp_path: Path) -> None:
    (tmp_path / "r.part002.mcap").write_bytes(b"someone else's")
    rec = SplitRecorder(str(tmp_path / "r.mcap"), split_every_s=1.0, rig="r", controller="c", fields=("t", "f"))
    rec.write_samples([(k / 10, 1.0) for k in range(15)], 0)
    assert rec.failure is not None and "part 2" in rec.failure
    rec.finish()
    assert recording_parts(tmp_path / "r.mcap") == [str(tmp_path / "r.mcap")]
    assert len(_telemetry(str(tmp_path / "r.mcap"))[0]) == 10


def test_split_every_s_is_checked() -> None:
    with pytest.raises(ConfigError, match="telemetry.split_every_s"):
        load_config(RIG, ["telemetry.split_every_s=0.1"])


def test_the_recorders_index_grows_by_the_summarys_bytes_not_by_python_objects(tmp_path: Path) -> None:
    """Issue 18 item 4: the writer's and the DataIndex's chunk indexes held ~1.4 kB a recorded second."""
    import gc
    import tracemalloc

    from hil.telemetry.recorder import McapRecorder

    rec = McapRecorder(str(tmp_path / "long.mcap"), rig="r", controller="c", fields=("t", "f"), sync_flushes=False)

    def second(k: int) -> None:
        rec.write_samples([(j / 50, 1.0) for j in range(50 * k, 50 * (k + 1))], 0)

    for k in range(50):
        second(k)
    tracemalloc.start()
    try:
        gc.collect()
        before = tracemalloc.get_traced_memory()[0]
        for k in range(50, 250):
            second(k)
        gc.collect()
        growth = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    rec.finish()
    assert growth / 200 < 300, f"{growth / 200:.0f} B per recorded second"
    with open(tmp_path / "long.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and len(summary.chunk_indexes) == summary.statistics.chunk_count >= 200
        ts = [json.loads(m.data)["t"] for _, _, m in reader.iter_messages(topics=[TELEMETRY_TOPIC])]
    assert ts == [j / 50 for j in range(50 * 250)]


def test_a_rerun_refuses_a_split_recording_without_its_first_part(tmp_path: Path) -> None:
    from hil.tools.rerun import RerunError

    first = tmp_path / "s.mcap"
    assert _lockstep(first, ["telemetry.split_every_s=2.0"]) == 0
    second = part_path(first, 2)
    first.unlink()
    with pytest.raises(RerunError, match="first part 's.mcap' is missing"):
        rerun(second, record_path=str(tmp_path / "x.mcap"), out=io.StringIO())
