"""MCAP recorder: full read-back through mcap's reader, and a writer killed mid-run."""
from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import signal
from pathlib import Path

import numpy as np
import pytest
from mcap.exceptions import McapError
from mcap.reader import make_reader

from hil.telemetry.recorder import McapRecorder, read_messages
from hil.wire.schema import EVENT_TOPIC, STATS_TOPIC, TELEMETRY_TOPIC, field_unit, number_texts, telemetry_schema

FIELDS = ("t", "tick", "f", "fd", "x", "x_cmd", "mode", "contact", "f_true", "lateness_us",
          "exec_us", "sigma", "stiffness_N_per_m")
T0_NS = 1_700_000_000_000_000_000
RATE_HZ = 1000.0
CHILD_TIMEOUT_S = 20.0


def _rows(n: int, seed: int, start: int = 0) -> list[tuple[float, ...]]:
    rng = np.random.default_rng(seed)
    data = rng.standard_normal((n, len(FIELDS)))
    ticks = np.arange(start, start + n, dtype=float)
    data[:, 0] = ticks / RATE_HZ
    data[:, 1] = ticks
    return [tuple(r) for r in data.tolist()]


def test_field_units_from_suffixes_and_known_names() -> None:
    assert field_unit("t") == "s" and field_unit("f") == "N" and field_unit("x_cmd") == "m"
    assert field_unit("lateness_us") == "µs" and field_unit("stiffness_N_per_m") == "N/m"
    assert field_unit("torque_Nm") == "N·m" and field_unit("rate_hz") == "Hz"
    assert field_unit("sigma") is None and field_unit("mode") is None
    schema = telemetry_schema(FIELDS)
    assert schema["properties"]["lateness_us"]["title"] == "lateness_us [µs]"
    assert "µs" in schema["properties"]["lateness_us"]["description"]
    assert schema["properties"]["sigma"]["title"] == "sigma"


def test_write_and_read_back_every_sample(tmp_path: Path) -> None:
    path = str(tmp_path / "run.mcap")
    rows = _rows(2500, seed=3)
    rows[17] = rows[17][:5] + (math.nan,) + rows[17][6:]
    stats = [{"ticks": 1000 * k, "misses": k, "lateness_us": {"p50": 10.0, "p99": 40.0,
                                                             "p999": 80.0, "max": 99.5}}
             for k in (1, 2)]
    events = [{"t": 0.5, "kind": "contact", "contact": True},
              {"t": 1.25, "kind": "mode", "mode": "track", "value": math.inf}]
    with McapRecorder(path, rig="bench", controller="variable_damping", fields=FIELDS,
                      metadata={"seed": "3"}) as rec:
        for k in range(0, len(rows), 37):
            rec.write_samples(rows[k:k + 37], T0_NS)
        rec.write_stats(stats[0], T0_NS + 1_000_000_000)
        rec.write_event(events[0], T0_NS + 500_000_000)
        rec.write_stats(stats[1], T0_NS + 2_000_000_000)
        rec.write_event(events[1], T0_NS + 1_250_000_000)
    rec.finish()  # idempotent after the context manager's finish

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == len(rows) + 4 + 2  # each event again on /log (foxglove.Log)
        assert summary.statistics.chunk_count >= 3   # flushed about once per second of t
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta["hil"]["rig"] == "bench"
        assert meta["hil"]["controller"] == "variable_damping"
        assert json.loads(meta["hil"]["fields"]) == list(FIELDS)
        assert meta["hil"]["seed"] == "3" and int(meta["hil"]["start_time_ns"]) > 0

        got: dict[str, list[tuple[int, dict]]] = {}
        schemas = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert channel.message_encoding == "json"
            got.setdefault(channel.topic, []).append((message.log_time,
                                                      json.loads(message.data)))
            schemas[channel.topic] = schema

    tele_schema = json.loads(schemas[TELEMETRY_TOPIC].data)
    assert schemas[TELEMETRY_TOPIC].encoding == "jsonschema"
    assert list(tele_schema["properties"]) == list(FIELDS)
    from hil.wire.schema import INTEGER_FIELDS  # tick, mode, contact, valid: whole numbers, written as integers
    assert all(p["type"] == ["integer" if k in INTEGER_FIELDS else "number", "null"]  # null: not finite
               for k, p in tele_schema["properties"].items())
    assert tele_schema["properties"]["f"]["title"] == "f [N]"

    telemetry = got[TELEMETRY_TOPIC]
    assert len(telemetry) == len(rows)
    for (log_time, msg), row in zip(telemetry, rows):
        assert list(msg) == list(FIELDS)
        assert log_time == T0_NS + round(row[0] * 1e9)
        expected = [None if math.isnan(v) else v for v in row]
        assert [msg[k] for k in FIELDS] == expected   # exact: repr round-trips
    assert telemetry[17][1]["x_cmd"] is None

    assert [m for _, m in got[STATS_TOPIC]] == stats
    assert got[EVENT_TOPIC][0] == (T0_NS + 500_000_000, events[0])
    assert got[EVENT_TOPIC][1][1]["value"] is None   # inf is not JSON


def test_precomputed_texts_give_identical_messages(tmp_path: Path) -> None:
    rows = _rows(50, seed=4)
    rows[7] = (rows[7][0], math.inf) + rows[7][2:]
    payloads = []
    for name, texts in (("plain", None), ("texts", [number_texts(r) for r in rows])):
        path = str(tmp_path / f"{name}.mcap")
        with McapRecorder(path, rig="r", controller="c", fields=FIELDS) as rec:
            rec.write_samples(rows, T0_NS, texts)
        payloads.append([m.data for _, m in read_messages(path)])
    assert payloads[0] == payloads[1] and len(payloads[0]) == 50
    assert json.loads(payloads[1][7])["tick"] is None


def test_bad_fields_and_rows_are_rejected(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="must start with 't'"):
        McapRecorder(str(tmp_path / "a.mcap"), rig="r", controller="c", fields=("f", "t"))
    with pytest.raises(ValueError, match=r"duplicated: \['f'\]"):
        McapRecorder(str(tmp_path / "b.mcap"), rig="r", controller="c", fields=("t", "f", "f"))
    with McapRecorder(str(tmp_path / "c.mcap"), rig="r", controller="c",
                      fields=("t", "f")) as rec:
        with pytest.raises(ValueError, match=r"has 3 values, expected 2 \(t, f\)"):
            rec.write_samples([(0.0, 1.0, 2.0)], T0_NS)
    with pytest.raises(ValueError, match="is finished"):
        rec.write_samples([(0.0, 1.0)], T0_NS)


def _write_until_killed(path: str, n_before_pause: int, paused: mp.Event) -> None:
    rec = McapRecorder(path, rig="kill", controller="c", fields=FIELDS)
    rows = _rows(n_before_pause, seed=11)
    for k in range(0, n_before_pause, 20):       # a sidecar's 20 ms batches at 1 kHz
        rec.write_samples(rows[k:k + 20], T0_NS)
    paused.set()
    # Block forever, as a run would between two drains; the parent SIGKILLs us here.
    mp.Event().wait()


def test_killed_writer_leaves_readable_chunks(tmp_path: Path) -> None:
    path = str(tmp_path / "killed.mcap")
    n = 3500
    ctx = mp.get_context("spawn")
    paused = ctx.Event()
    child = ctx.Process(target=_write_until_killed, args=(path, n, paused))
    child.start()
    try:
        assert paused.wait(CHILD_TIMEOUT_S), "writer child never got going"
        os.kill(child.pid, signal.SIGKILL)
        child.join(CHILD_TIMEOUT_S)
        assert child.exitcode == -signal.SIGKILL
    finally:
        if child.is_alive():
            child.kill()
            child.join()

    with open(path, "rb") as f:   # no summary: mcap's seeking reader cannot use this file
        with pytest.raises(McapError):
            make_reader(f).get_summary()
    expected = _rows(n, seed=11)
    recovered = [json.loads(m.data) for topic, m in read_messages(path)
                 if topic == TELEMETRY_TOPIC]
    # At most about one second (1000 samples at 1 kHz) was still in the unflushed chunk.
    assert len(recovered) >= n - 1000 - 20
    assert [tuple(m[k] for k in FIELDS) for m in recovered] == expected[:len(recovered)]

    # A kill in the middle of writing a chunk leaves a torn record: still readable up to it.
    data = Path(path).read_bytes()
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(data[:len(data) * 6 // 10])   # inside the last complete chunk
    torn_rows = [json.loads(m.data) for topic, m in read_messages(str(torn))
                 if topic == TELEMETRY_TOPIC]
    assert 0 < len(torn_rows) < len(recovered)
    assert [tuple(m[k] for k in FIELDS) for m in torn_rows] == expected[:len(torn_rows)]


def test_existing_file_is_never_overwritten(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    path.write_bytes(b"an earlier run")
    with pytest.raises(FileExistsError, match=rf"recording {path} already exists: recordings "
                                              "are never overwritten"):
        McapRecorder(str(path), rig="r", controller="c", fields=FIELDS)
    assert path.read_bytes() == b"an earlier run"
    # /dev/full exists too: refused before a byte is written, whatever the device does
    with pytest.raises(FileExistsError, match="/dev/full"):
        McapRecorder("/dev/full", rig="r", controller="c", fields=FIELDS)
    with McapRecorder(str(tmp_path / "new.mcap"), rig="r", controller="c", fields=FIELDS) as rec:
        assert rec.failure is None
