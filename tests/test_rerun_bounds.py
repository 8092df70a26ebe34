"""A rerun always ends (issue 17, Medium 9): the stop of a run ended by a signal is replayed at its
tick, every rerun is bounded by the recorded run's ticks, and the metadata's ``duration_s`` is
checked. A rerun runs as ``hil rerun`` in a child process with a time bound, so a rerun that
never ends fails the test instead of hanging it."""
from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from hil.config.load import load_config
from hil.launch import run
from rigutil import DEFAULT_RIG, ROOT, read_mcap
from test_rerun import _telemetry_hash

RERUN_BOUND_S = 90.0


def _rerun(src: Path, out: Path, *extra: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "hil.cli", "rerun", str(src), "--record", str(out), *extra],
                          capture_output=True, text=True, env=env, timeout=RERUN_BOUND_S, cwd=src.parent)


def _stopped_by_ctrl_c(tmp_path: Path, at_s: float = 1.0) -> Path:
    """A lockstep run without a duration, ended by a SIGINT to this process once loop time passes ``at_s``."""
    cfg = load_config(DEFAULT_RIG)
    cfg = dataclasses.replace(cfg, telemetry=dataclasses.replace(cfg.telemetry, enabled=False))
    sent: list[bool] = []

    def progress(t_s: float) -> None:
        if t_s >= at_s and not sent:
            sent.append(True)
            os.kill(os.getpid(), signal.SIGINT)

    record = tmp_path / "ctrl-c.mcap"
    assert run(cfg, lockstep=True, duration_s=None, record_path=str(record), progress=progress) == 0
    return record


def _last_tick(path: Path) -> float:
    return read_mcap(path)["/telemetry"][-1]["tick"]


def _rewrite(src: Path, dst: Path, drop: str = "", **rerun_meta: str) -> Path:
    """``src`` copied record by record with keys of its ``hil.rerun`` metadata replaced (JSON texts),
    leaving out the messages whose text holds ``drop`` (if given)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(src, "rb") as fh, open(dst, "wb") as out:
        reader = make_reader(fh)
        summary = reader.get_summary()
        w = Writer(out)
        w.start(profile="", library="test")
        ids = {}
        for sid, schema in summary.schemas.items():
            ids[sid] = w.register_schema(schema.name, schema.encoding, schema.data)
        chans = {cid: w.register_channel(ch.topic, ch.message_encoding, ids.get(ch.schema_id, 0), ch.metadata)
                 for cid, ch in summary.channels.items()}
        for _s, channel, m in reader.iter_messages(log_time_order=False):
            if drop and drop.encode() in m.data:
                continue
            w.add_message(chans[channel.id], m.log_time, m.data, m.publish_time, m.sequence)
        fh.seek(0)
        for a in make_reader(fh).iter_attachments():
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        fh.seek(0)
        for m in make_reader(fh).iter_metadata():
            meta = dict(m.metadata, **rerun_meta) if m.name == "hil.rerun" else m.metadata
            w.add_metadata(m.name, meta)
        w.finish()
    return dst


def test_a_run_stopped_by_ctrl_c_reruns_to_the_same_tick(tmp_path: Path) -> None:
    a = _stopped_by_ctrl_c(tmp_path)
    retract = [e for e in read_mcap(a)["/event"] if e["kind"] == "mode" and e["mode"] == "retract"]
    assert retract and retract[0]["why"] == "stop requested"
    b = tmp_path / "again.mcap"
    p = _rerun(a, b)
    assert p.returncode == 0, p.stderr
    assert _telemetry_hash(a) == _telemetry_hash(b)
    assert _last_tick(a) == _last_tick(b)
    replayed = [e for e in read_mcap(b)["/event"] if e["kind"] == "command" and e["by"] == "replay"]
    assert [(e["verb"], e["t"]) for e in replayed] == [("stop", retract[0]["t"])]


def test_a_changed_rerun_is_bounded_by_the_recorded_ticks(tmp_path: Path) -> None:
    a = _stopped_by_ctrl_c(tmp_path)
    # ask for an even later stop (a crafted null duration, a stop 10 s in): the recorded run still ends it
    c = _rewrite(a, tmp_path / "crafted.mcap", duration_s="null")
    b = tmp_path / "changed.mcap"
    p = _rerun(c, b, "--set", "task.force.0.fd_N=8.0")
    assert p.returncode == 0, p.stderr
    modes = [e["mode"] for e in read_mcap(b)["/event"] if e["kind"] == "mode"]
    assert modes[-1] == "stopped", modes
    # the recorded run's stop and its last tick bound it; the retract from there has its own limit
    assert _last_tick(b) <= _last_tick(a) + 5.0 / load_config(DEFAULT_RIG).period_s


def test_a_rerun_without_any_recorded_stop_ends_at_the_recorded_ticks(tmp_path: Path) -> None:
    a = _stopped_by_ctrl_c(tmp_path)
    # no duration and no trace of the stop: only the recorded samples say where the run ended
    c = _rewrite(a, tmp_path / "no-stop.mcap", drop="stop requested", duration_s="null")
    assert not [e for e in read_mcap(c)["/event"] if e.get("why") == "stop requested"]
    b = tmp_path / "bounded.mcap"
    p = _rerun(c, b)
    # the crafted file lost the stop the run acted on: the rerun is bounded, but it cannot match (exit 5)
    assert p.returncode == 5 and "did NOT match the original" in p.stderr, p.stderr
    stops = [e for e in read_mcap(b)["/event"] if e["kind"] == "command" and e["verb"] == "stop"]
    period_s = load_config(DEFAULT_RIG).period_s
    assert [round(e["t"] / period_s) for e in stops] == [_last_tick(a) + 1]  # the tick after the recorded last
    assert _last_tick(b) <= _last_tick(a) + 5.0 / period_s  # then the retract, within its own limit


@pytest.mark.parametrize("value", ["NaN", "1e12", "Infinity", "-1", "0", "\"10\"", "true"])
def test_a_crafted_duration_is_refused_naming_it(tmp_path: Path, value: str) -> None:
    cfg = load_config(DEFAULT_RIG)
    cfg = dataclasses.replace(cfg, telemetry=dataclasses.replace(cfg.telemetry, enabled=False))
    a = tmp_path / "a.mcap"
    assert run(cfg, lockstep=True, duration_s=0.5, record_path=str(a)) == 0
    c = _rewrite(a, tmp_path / "crafted.mcap", duration_s=value)
    p = _rerun(c, tmp_path / "out.mcap")
    assert p.returncode == 2, p.stderr
    assert "key duration_s" in p.stderr and "expected null or a number of seconds" in p.stderr, p.stderr
    assert "Traceback" not in p.stderr


def test_a_null_duration_without_samples_is_refused(tmp_path: Path) -> None:
    from hil.telemetry.recorder import McapRecorder

    empty = tmp_path / "empty.mcap"
    McapRecorder(str(empty), rig="default", controller="variable_damping", fields=("t", "f"),
                 rerun={"lockstep": True, "config": DEFAULT_RIG.read_text(), "duration_s": None}).finish()
    p = _rerun(empty, tmp_path / "out.mcap")
    assert p.returncode == 2 and "nothing would end a rerun" in p.stderr, p.stderr
