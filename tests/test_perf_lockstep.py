"""``hil perf lockstep`` and the faster paths it measures (issue 10, part 4).

No timing is asserted (shared machines): the command runs and writes its figures, and every fast
path gives what the path it replaced gave, byte for byte or float for float.
"""
from __future__ import annotations

import io
import json
import math
import random
import types
from pathlib import Path

import numpy as np
import pytest

import hil.telemetry.recorder as recording
from drivers.kwr75 import protocol as kwr75
from hil.cli import main
from hil.tools.perf_lockstep import PARTS, measure
from hil.telemetry.recorder import McapRecorder, read_messages
from hil.wire.schema import number_texts
from rigutil import DEFAULT_RIG, ROOT
from sim_devices.plants.physics import NS_PER_S, PositionAxis, make_rng
from sim_devices.worlds.base import NOISE_BLOCK, WorldBase

FIELDS = ("t", "f", "x", "mode")


def test_perf_lockstep_prints_the_multiple_and_writes_the_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "lockstep.json"
    assert main(["perf", "lockstep", "--rig", str(DEFAULT_RIG), "--seconds", "0.4", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "x real time" in text and "µs per tick (instrumented run): world" in text
    r = json.loads(out.read_text())
    assert {"rig", "rate_hz", "sim_s", "wall_s", "realtime_multiple", "ticks", "cpu_s", "parts_us_per_tick"} <= set(r)
    assert r["rig"] == "default" and r["rate_hz"] == 500.0
    assert r["ticks"] > 0.4 * 500  # the duration, then the safe stop's ticks
    assert r["sim_s"] == pytest.approx(r["ticks"] / r["rate_hz"])
    assert r["realtime_multiple"] == pytest.approx(r["sim_s"] / r["wall_s"])
    assert r["record_bytes"] > 0  # the run recorded
    # the median whole tick (world and recording included), µs: there, and no more than the p99
    assert 0 < r["tick_us_p50"] <= r["tick_us_p99"] < math.inf
    assert "µs per tick (p50 " in text
    parts = r["parts_us_per_tick"]
    assert set(parts) == {*PARTS, "timers", "total"}
    assert all(parts[p] > 0 for p in ("world", "drivers", "controller", "ring", "recording", "timers"))
    assert parts["total"] == pytest.approx(sum(parts[p] for p in (*PARTS, "timers")))


def test_perf_lockstep_refuses_a_hardware_rig(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["perf", "lockstep", "--rig", str(ROOT / "deploy" / "rigs" / "lab-example.toml")]) == 2
    assert "a simulated rig" in capsys.readouterr().err
    with pytest.raises(ValueError, match="seconds = 0"):
        measure(str(DEFAULT_RIG), 0)


def _rows(n: int, seed: int) -> list[tuple[float, ...]]:
    rng = random.Random(seed)
    rows = [(k * 0.002, rng.uniform(-50, 50), rng.choice([1e-5, 0.1 + 0.2, -0.0, 1e20, rng.random()]), 2.0)
            for k in range(n)]
    rows[3] = (rows[3][0], math.nan, math.inf, 2.0)
    return rows


def _record(path: Path, rows: list[tuple[float, ...]], *, batched: bool) -> bytes:
    rec = McapRecorder(str(path), rig="r", controller="c", fields=FIELDS)
    if not batched:
        rec._batch = None  # mcap's add_message, one message at a time
    for k in range(0, len(rows), 37):
        rec.write_samples(rows[k:k + 37], 1_000)
    rec.write_stats({"t": 0.1, "ticks": 3}, 2_000)
    rec.finish()
    return path.read_bytes()


def test_batched_samples_make_the_same_file_as_add_message(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(recording.time, "time_ns", lambda: 1_700_000_000_000_000_000)  # the metadata's times
    monkeypatch.setattr(recording, "CHUNK_SIZE_BYTES", 3000)  # chunks end inside a batch, as add_message ends them
    rows = _rows(300, seed=1)
    fast = _record(tmp_path / "fast.mcap", rows, batched=True)
    slow = _record(tmp_path / "slow.mcap", rows, batched=False)
    assert fast == slow
    got = [json.loads(m.data) for topic, m in read_messages(str(tmp_path / "fast.mcap")) if topic == "/telemetry"]
    assert len(got) == 300 and got[3]["f"] is None and got[3]["x"] is None
    assert [tuple(d[f] for f in FIELDS) for d in got[4:]] == rows[4:]  # every float reads back exactly


def test_a_recorder_without_the_batch_path_still_records(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from hil.telemetry.mcap_batch import BatchAppender

    assert BatchAppender.for_writer(types.SimpleNamespace(), 1 << 20) is None  # an mcap that moved its internals
    from mcap.writer import CompressionType, Writer

    import hil.telemetry.mcap_batch as mb

    w = Writer(io.BytesIO(), chunk_size=1 << 20, compression=CompressionType.NONE)
    assert BatchAppender.for_writer(w, 1 << 20) is not None  # the verified release
    monkeypatch.setattr(mb, "MCAP_RELEASE", "1.7")
    assert BatchAppender.for_writer(w, 1 << 20) is None  # a release it was not checked against
    rows = _rows(20, seed=2)
    _record(tmp_path / "a.mcap", rows, batched=False)
    assert sum(1 for t, _ in read_messages(str(tmp_path / "a.mcap")) if t == "/telemetry") == 20


def test_number_texts_read_back_as_the_same_floats() -> None:
    row = (0.002, 1e-5, 0.1 + 0.2, -0.0, 1e20, 5e-324, math.nan, -math.inf, np.float64(2.5))
    texts = number_texts(row)
    assert texts[6] == texts[7] == "null"
    assert [json.loads(t) for t in texts[:6]] == list(row[:6]) and json.loads(texts[8]) == 2.5


class _BytewiseParser(kwr75.FrameParser):
    """The parser without its whole-frames path: every chunk byte by byte."""

    __slots__ = ()

    def _feed_aligned(self, chunk: bytes | bytearray | memoryview) -> None:
        return None


def test_kwr75_whole_frame_path_parses_as_the_bytewise_one() -> None:
    rng = random.Random(7)
    for _ in range(300):
        fast, slow = kwr75.FrameParser("B"), _BytewiseParser("B")
        for _ in range(4):
            frames = []
            for _ in range(rng.randint(0, 3)):
                w = [rng.uniform(-30, 30) for _ in range(6)]
                w[rng.randrange(6)] = rng.choice([w[0], w[0], w[0], math.nan, 1e6])  # now and then corrupt
                frame = bytearray(kwr75.encode_frame(w, rng.choice([kwr75.CODE_STREAM, kwr75.CODE_ONCE])))
                if rng.random() < 0.05:
                    frame[rng.randrange(kwr75.FRAME_LEN)] = rng.randrange(256)  # line noise
                frames.append(bytes(frame))
            chunk = b"".join(frames)
            if rng.random() < 0.1:
                chunk = chunk[:rng.randint(0, len(chunk))]  # a torn read
            assert fast.feed(chunk) == slow.feed(chunk)
            for name in ("frames_ok", "garbage_bytes", "corrupt_frames", "bytes_in", "last_code", "buffered"):
                assert getattr(fast, name) == getattr(slow, name), name


def test_noise_drawn_in_blocks_is_the_noise_drawn_per_sample() -> None:
    world = types.SimpleNamespace(scenario=types.SimpleNamespace(noise_std_N=0.05), _rng=make_rng(3, "ft-noise"),
                                  _noise_block=[], _noise_at=0)
    blocks = [WorldBase._next_noise(world) for _ in range(NOISE_BLOCK + 5)]  # across a refill
    per_sample = make_rng(3, "ft-noise")
    expected = [per_sample.normal(0.0, 0.05, 6) for _ in range(NOISE_BLOCK + 5)]
    assert all(list(a) == list(b) for a, b in zip(blocks, expected, strict=True))
    world.scenario.noise_std_N = 0.0
    assert WorldBase._next_noise(world) == (0.0,) * 6


def test_exact_axis_steps_match_fixed_sub_steps() -> None:
    exact, fixed = PositionAxis(delay_s=0.002), PositionAxis(delay_s=0.002)
    rng = random.Random(11)
    t_ns = 0
    for k in range(400):
        x = rng.uniform(-1e-3, 1e-3)
        exact.set_target(x)
        fixed.set_target(x)
        # mostly the world's 1 ms; on the sub-step grid, where fixed sub-steps meet each setpoint in time
        t_ns += rng.choice([1_000_000, 1_000_000, 2_000_000, 300_000, 1_700_000])
        exact._run_exact_ns(t_ns)
        fixed._run_until_ns(t_ns, 100_000)
        assert exact._t_ns == fixed._t_ns == t_ns
        assert exact.x_m == pytest.approx(fixed.x_m, rel=1e-12, abs=1e-15)
        assert exact.v_mps == pytest.approx(fixed.v_mps, rel=1e-12, abs=1e-12)
    assert len(exact._coeffs) <= 64
    assert exact.t_s == pytest.approx(t_ns / NS_PER_S)


def test_the_perf_command_leaves_no_recording_behind(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import tempfile

    monkeypatch.setenv("TMPDIR", str(tmp_path))
    monkeypatch.setattr(tempfile, "tempdir", None)  # TMPDIR is read again
    r = measure(str(DEFAULT_RIG), 0.2, parts=False)
    assert "parts_us_per_tick" not in r and r["ticks"] > 0
    assert list(tmp_path.iterdir()) == []
