"""The recording's JSON schemas describe its messages: every message of a lockstep run (with a
fault, so NaNs, nulls and fault events are in it) validates against the schema its channel carries
in the file, checked by ``jsonschema`` (a validator this project did not write)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader

from rigutil import DEFAULT_RIG, ROOT


@pytest.fixture(scope="module")
def faulted_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("schemas") / "run.mcap"
    p = subprocess.run([sys.executable, "-m", "hil.cli", "run", str(DEFAULT_RIG), "--lockstep", "--duration", "3",
                        "--seed", "3", "--no-telemetry", "--record", str(out), "--fault", "ft:silent@2"],
                       cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert p.returncode == 3, p.stdout + p.stderr  # the silent sensor is a fault
    return out


def _messages(path: Path) -> dict[str, tuple[dict, list[dict]]]:
    out: dict[str, tuple[dict, list[dict]]] = {}
    with open(path, "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            entry = out.setdefault(channel.topic, (json.loads(schema.data), []))
            entry[1].append(json.loads(message.data))
    return out


def test_every_message_validates_against_its_channels_schema(faulted_run: Path) -> None:
    by_topic = _messages(faulted_run)
    assert set(by_topic) == {"/telemetry", "/stats", "/event", "/log"}
    for topic, (schema, messages) in by_topic.items():
        jsonschema.Draft202012Validator.check_schema(schema)
        validator = jsonschema.Draft202012Validator(schema)
        bad = [(i, e.message) for i, m in enumerate(messages) for e in validator.iter_errors(m)]
        assert bad == [], f"{topic}: {bad[:3]}"
    samples = by_topic["/telemetry"][1]
    assert any(s["f"] is None for s in samples)  # the dead sensor's NaN, written as null and allowed
    assert any(e["kind"] == "fault" for e in by_topic["/event"][1])


def test_stats_and_events_declare_their_properties(faulted_run: Path) -> None:
    by_topic = _messages(faulted_run)
    stats_schema, stats = by_topic["/stats"]
    assert set(stats[0]) <= set(stats_schema["properties"])  # every key a stats message has is described
    event_schema, _events = by_topic["/event"]
    assert {"t", "kind", "reason", "mode"} <= set(event_schema["properties"])


def test_the_validator_refuses_what_the_schema_excludes(faulted_run: Path) -> None:
    """The check can fail: a sample whose force is a string, or a stats message without ticks."""
    by_topic = _messages(faulted_run)
    tel_schema, samples = by_topic["/telemetry"]
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({**samples[0], "f": "4.9"}, tel_schema)
    stats_schema, stats = by_topic["/stats"]
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({k: v for k, v in stats[0].items() if k != "ticks"}, stats_schema)


def test_every_event_is_also_a_foxglove_log_message(faulted_run: Path) -> None:
    """Foxglove's Log panel reads /log: one foxglove.Log per event, same log time, faults as ERROR."""
    with open(faulted_run, "rb") as fh:
        by_topic: dict[str, list[tuple[int, dict]]] = {}
        names: dict[str, str] = {}
        for schema, channel, message in make_reader(fh).iter_messages(topics=["/event", "/log"]):
            by_topic.setdefault(channel.topic, []).append((message.log_time, json.loads(message.data)))
            names[channel.topic] = schema.name
    assert names["/log"] == "foxglove.Log"
    events, logs = by_topic["/event"], by_topic["/log"]
    assert [lt for lt, _ in logs] == [lt for lt, _ in events]
    for (lt, e), (_, log) in zip(events, logs):
        assert log["timestamp"]["sec"] * 1_000_000_000 + log["timestamp"]["nsec"] == lt
        assert e["kind"] in log["message"]
        assert log["level"] == (4 if e["kind"] == "fault" else log["level"])
    assert any(log["level"] == 4 for _, log in logs)  # the silent sensor's fault, as ERROR
