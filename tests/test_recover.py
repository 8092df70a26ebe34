"""``hil recover``: a recording cut by a real SIGKILL, torn tails, bad inputs."""
from __future__ import annotations

import json
import multiprocessing as mp
import os
import signal
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np
import pytest
from mcap.exceptions import McapError
from mcap.reader import make_reader

from hil.telemetry.recorder import McapRecorder, read_messages
from hil.wire.schema import EVENT_TOPIC, STATS_TOPIC, TELEMETRY_TOPIC
from hil.telemetry.mcap_index import NotMcapError
from hil.tools.recover import default_out_path, recover, recover_cli

FIELDS = ("t", "tick", "f", "fd", "x", "mode", "lateness_us")
T0_NS = 1_700_000_000_000_000_000
RATE_HZ = 1000.0
CHILD_TIMEOUT_S = 20.0


def _rows(start: int, n: int) -> list[tuple[float, ...]]:
    rng = np.random.default_rng(start)
    data = rng.standard_normal((n, len(FIELDS)))
    ticks = np.arange(start, start + n, dtype=float)
    data[:, 0] = ticks / RATE_HZ
    data[:, 1] = ticks
    return [tuple(r) for r in data.tolist()]


def _record_until_killed(path: str, conn: Connection) -> None:
    rec = McapRecorder(path, rig="kill", controller="c", fields=FIELDS, metadata={"k": "v"})
    told = False
    tick = 0
    # As fast as the machine goes (a lockstep run's sidecar), until the parent's SIGKILL;
    # bounded so a lost parent does not leave it spinning for ever.
    while tick < 2_000_000:
        rec.write_samples(_rows(tick, 20), T0_NS)
        tick += 20
        if tick % 1000 == 0:
            rec.write_stats({"ticks": tick}, T0_NS + tick * 1_000_000 - 500_000)
        if not told and tick >= 3000:   # flush points at t >= ~1 s and ~2 s are behind us
            conn.send(tick)
            told = True
    conn.send(-1)
    mp.Event().wait()


def _messages(path: Path) -> list[tuple]:
    return [(t, m.channel_id, m.log_time, m.publish_time, m.sequence, m.data)
            for t, m in read_messages(str(path))]


def _finished_messages(path: Path) -> list[tuple]:
    """Through the seeking reader, which needs the summary and the chunk indexes."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None
        return [(c.topic, m.channel_id, m.log_time, m.publish_time, m.sequence, m.data)
                for _s, c, m in reader.iter_messages(log_time_order=False)]


def _meta_and_schemas(path: Path) -> tuple[dict, dict, dict]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        schemas = {k: (s.name, s.encoding, s.data) for k, s in summary.schemas.items()}
        channels = {k: (c.topic, c.message_encoding, c.schema_id)
                    for k, c in summary.channels.items()}
        return meta, schemas, channels


def test_recording_cut_by_sigkill_is_recovered_whole(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    ctx = mp.get_context("spawn")
    parent_conn, child_conn = ctx.Pipe(duplex=False)
    child = ctx.Process(target=_record_until_killed, args=(str(path), child_conn))
    child.start()
    try:
        assert parent_conn.poll(CHILD_TIMEOUT_S), "recorder child never flushed two chunks"
        assert parent_conn.recv() >= 3000
        os.kill(child.pid, signal.SIGKILL)
        child.join(CHILD_TIMEOUT_S)
        assert child.exitcode == -signal.SIGKILL
    finally:
        if child.is_alive():
            child.kill()
            child.join()
        parent_conn.close()
        child_conn.close()

    with open(path, "rb") as f:
        with pytest.raises(McapError):
            make_reader(f).get_summary()
    cut = _messages(path)
    ticks = [json.loads(m[5])["tick"] for m in cut if m[0] == TELEMETRY_TOPIC]
    assert len(ticks) >= 2000 and ticks == list(range(len(ticks)))

    report = recover(str(path))
    out = Path(report.out_path)
    assert out == tmp_path / "killed.recovered.mcap"
    assert _finished_messages(out) == cut                # every message, bytes and times equal
    assert report.messages[TELEMETRY_TOPIC] == len(ticks)
    assert report.messages[STATS_TOPIC] == sum(1 for m in cut if m[0] == STATS_TOPIC)
    assert not report.had_summary
    assert report.first_log_time_ns == T0_NS
    assert report.last_log_time_ns == max(m[2] for m in cut)
    with open(out, "rb") as f:
        stats = make_reader(f).get_summary().statistics
    assert stats.message_count == len(cut) and stats.chunk_count >= 2
    meta, schemas, channels = _meta_and_schemas(out)
    assert meta["hil"]["rig"] == "kill" and meta["hil"]["k"] == "v"
    assert json.loads(meta["hil"]["fields"]) == list(FIELDS)
    # events are also written as foxglove.Log on /log, for Foxglove's Log panel
    assert [s[0] for s in schemas.values()] == ["hil.Telemetry", "hil.Stats", "hil.Event", "foxglove.Log"]
    assert [c[0] for c in channels.values()] == [TELEMETRY_TOPIC, STATS_TOPIC, EVENT_TOPIC, "/log"]
    # the readable prefix is copied byte for byte; only the tail past it was dropped
    data, rec = path.read_bytes(), out.read_bytes()
    keep = len(data) - report.unreadable_bytes
    assert rec[:keep] == data[:keep]


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("fin") / "run.mcap"
    with McapRecorder(str(path), rig="r", controller="c", fields=FIELDS) as rec:
        for k in range(0, 3500, 20):
            rec.write_samples(_rows(k, 20), T0_NS)
            if k % 1000 == 0:
                rec.write_event({"kind": "mode", "k": k}, T0_NS + k * 1_000_000)
    return path


def test_finished_file_is_copied(finished: Path, tmp_path: Path) -> None:
    out = tmp_path / "copy.mcap"
    report = recover(str(finished), str(out))
    assert report.had_summary and report.unreadable_bytes == 0 and report.why_unreadable is None
    assert _finished_messages(out) == _finished_messages(finished)
    assert _meta_and_schemas(out) == _meta_and_schemas(finished)
    with open(finished, "rb") as a, open(out, "rb") as b:
        assert make_reader(a).get_summary().statistics == make_reader(b).get_summary().statistics


def test_torn_tails_at_many_offsets(finished: Path, tmp_path: Path) -> None:
    data = finished.read_bytes()
    with open(finished, "rb") as f:
        summary = make_reader(f).get_summary()
    full = _finished_messages(finished)
    c0, c1 = summary.chunk_indexes[0], summary.chunk_indexes[1]
    data_end = summary.chunk_indexes[-1].chunk_start_offset + summary.chunk_indexes[-1].chunk_length
    offsets = {
        "inside the first chunk": c0.chunk_start_offset + 100,
        "right after the first chunk": c0.chunk_start_offset + c0.chunk_length,
        "inside a message index": c0.chunk_start_offset + c0.chunk_length + 30,
        "at a chunk boundary": c1.chunk_start_offset,
        "inside the second chunk": c1.chunk_start_offset + c1.chunk_length // 2,
        "inside the summary": data_end + summary.chunk_indexes[-1].message_index_length + 200,
        "one byte short": len(data) - 1,
    }
    for what, cut_at in offsets.items():
        torn = tmp_path / f"torn{cut_at}.mcap"
        torn.write_bytes(data[:cut_at])
        report = recover(str(torn))
        got = _finished_messages(Path(report.out_path))
        assert got == _messages(torn), what
        assert got == full[:len(got)], what
        assert not report.had_summary, what
        ticks = [json.loads(m[5])["tick"] for m in got if m[0] == TELEMETRY_TOPIC]
        assert ticks == list(range(len(ticks))), what
    assert len(_finished_messages(tmp_path / f"torn{offsets['one byte short']}.recovered.mcap")) \
        == len(full)


def test_power_loss_zeros_and_a_corrupt_chunk(finished: Path, tmp_path: Path) -> None:
    data = finished.read_bytes()
    with open(finished, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    end1 = chunks[1].chunk_start_offset + chunks[1].chunk_length + chunks[1].message_index_length
    # a power loss can leave the file's new size with zeroed blocks where data never landed
    zeros = tmp_path / "zeros.mcap"
    zeros.write_bytes(data[:end1] + bytes(8192))
    report = recover(str(zeros))
    assert report.unreadable_bytes == 8192 and "opcode 0x00" in report.why_unreadable
    assert _finished_messages(Path(report.out_path)) == _messages(zeros)
    # a chunk whose bytes changed is dropped with everything after it, not half-trusted
    bad = bytearray(data[:end1])
    bad[chunks[1].chunk_start_offset + chunks[1].chunk_length - 50] ^= 0xFF
    corrupt = tmp_path / "corrupt.mcap"
    corrupt.write_bytes(bytes(bad))
    report = recover(str(corrupt))
    assert report.unreadable_bytes == end1 - chunks[1].chunk_start_offset
    assert "offset" in report.why_unreadable
    got = _finished_messages(Path(report.out_path))
    assert got and max(m[2] for m in got) <= chunks[0].message_end_time


def test_not_mcap_and_nothing_to_recover(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    text = tmp_path / "notes.mcap"
    text.write_text("hello, this is not a recording\n")
    with pytest.raises(NotMcapError, match=rf"{text}: not an MCAP file: expected the MCAP magic"):
        recover(str(text))
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(NotMcapError, match=rf"{empty}: not an MCAP file.*has 0 bytes"):
        recover(str(empty))
    magic_only = tmp_path / "magic.mcap"
    magic_only.write_bytes(b"\x89MCAP0\r\n\x01\x10")
    with pytest.raises(NotMcapError, match="no complete MCAP header record.*nothing to recover"):
        recover(str(magic_only))
    assert not any(p.name.endswith(".recovered.mcap") for p in tmp_path.iterdir())
    assert recover_cli(str(text)) == 2
    err = capsys.readouterr().err
    assert err.startswith("hil: recover: ") and str(text) in err and err.count("\n") == 1
    assert recover_cli(str(tmp_path / "missing.mcap")) == 2
    assert "No such file" in capsys.readouterr().err


def test_existing_output_is_refused(finished: Path, tmp_path: Path,
                                    capsys: pytest.CaptureFixture) -> None:
    src = tmp_path / "run.mcap"
    src.write_bytes(finished.read_bytes())
    taken = Path(default_out_path(str(src)))
    assert taken == tmp_path / "run.recovered.mcap"
    taken.write_bytes(b"precious")
    with pytest.raises(FileExistsError, match=rf"{taken} already exists: recover never overwrites"):
        recover(str(src))
    assert taken.read_bytes() == b"precious"
    with pytest.raises(FileExistsError):
        recover(str(src), str(src))   # the input itself, above all
    assert recover_cli(str(src), str(taken)) == 2
    assert str(taken) in capsys.readouterr().err
    out = tmp_path / "elsewhere.mcap"
    assert recover_cli(str(src), str(out)) == 0
    line = capsys.readouterr().out
    assert line.count("\n") == 1 and str(out) in line and "3508 messages" in line  # 3500 samples, 4 events and their 4 /log twins
    assert "already finished" in line
