"""``tick``, ``mode``, ``contact`` and ``valid`` are written as JSON integers (issue 20 item 9), and
every reader takes both the new recordings and the old ones, which carry them as floats.

A real lockstep run of the default rig; its recording rewritten with those fields as floats
(``12.0``, as every recording before this change) stands for an old one. Both are read by
``hil.read_recording``, drawn by ``hil plot``, measured by the bench's figures, and rerun.
"""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

import hil
from hil.benchmark.metrics import row_figures
from hil.wire.schema import INTEGER_FIELDS
from rigutil import DEFAULT_RIG, ROOT

INTS = ("tick", "mode", "contact", "valid")


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("ints")
    new = d / "new.mcap"
    p = subprocess.run([sys.executable, "-m", "hil.cli", "run", str(DEFAULT_RIG), "--lockstep", "--duration", "2",
                        "--seed", "3", "--no-telemetry", "--record", str(new)],
                       cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, p.stderr
    old = d / "old.mcap"
    _as_floats(new, old)
    return new, old


def _as_floats(src: Path, dst: Path) -> None:
    """A copy of src whose /telemetry integer fields are written as floats, as before the change."""
    with open(src, "rb") as fh, open(dst, "wb") as out:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        w = Writer(out)
        w.start(profile=reader.get_header().profile, library="test")
        sids = {sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
        cids = {cid: w.register_channel(c.topic, c.message_encoding, sids[c.schema_id], dict(c.metadata))
                for cid, c in summary.channels.items()}
        for m in reader.iter_metadata():
            w.add_metadata(m.name, dict(m.metadata))
        for a in reader.iter_attachments():
            w.add_attachment(create_time=a.create_time, log_time=a.log_time, name=a.name,
                             media_type=a.media_type, data=a.data)
        for _s, channel, m in reader.iter_messages(log_time_order=False):
            data = m.data
            if channel.topic == "/telemetry":
                for k in INTS:  # "tick":12, -> "tick":12.0,
                    data = re.sub(rb'("%s":)(-?\d+)([,}])' % k.encode(), rb"\1\2.0\3", data)
            w.add_message(cids[m.channel_id], m.log_time, data, m.publish_time)
        w.finish()


def _samples(path: Path) -> list[bytes]:
    with open(path, "rb") as fh:
        return [bytes(m.data) for _s, _c, m in make_reader(fh).iter_messages(topics=["/telemetry"])]


def test_the_integer_fields_are_written_as_integers(recordings: tuple[Path, Path]) -> None:
    new, old = recordings
    assert set(INTS) == INTEGER_FIELDS
    samples = _samples(new)
    assert samples
    for raw in samples:
        s = json.loads(raw)
        assert all(type(s[k]) is int for k in INTS), raw[:160]   # was 12.0, 1.0, 0.0, 3.0
        assert type(s["t"]) is float or s["t"] == 0
    assert any(json.loads(r)["mode"] == 2 and json.loads(r)["contact"] == 1 for r in samples)
    assert all(b'"tick":' in r and b'.0,"f"' not in r for r in samples)
    assert b'"tick":1.0,' in _samples(old)[0] or b'"tick":0.0,' in _samples(old)[0]  # the old form, for the readers


def test_read_recording_takes_old_and_new_alike(recordings: tuple[Path, Path]) -> None:
    new, old = (hil.read_recording(p) for p in recordings)
    assert new.fields == old.fields
    for name in new.columns:
        np.testing.assert_array_equal(new.columns[name], old.columns[name], err_msg=name)
    assert new.columns["tick"].dtype == float and new.columns["contact"].max() == 1.0
    figs = [row_figures(r.columns, settle_s=0.5, transient_s=1.0) for r in (new, old)]
    assert figs[0] == figs[1] and np.isfinite(figs[0].max_err_N)


def test_hil_plot_draws_old_and_new(recordings: tuple[Path, Path], tmp_path: Path) -> None:
    for path in recordings:
        png = tmp_path / f"{path.stem}.png"
        p = subprocess.run([sys.executable, "-m", "hil.cli", "plot", str(path), "--out", str(png)],
                           cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert p.returncode == 0, p.stderr
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_rerun_of_a_new_recording_matches_it(recordings: tuple[Path, Path], tmp_path: Path) -> None:
    new, old = recordings
    again = tmp_path / "again.mcap"
    p = subprocess.run([sys.executable, "-m", "hil.cli", "rerun", str(new), "--record", str(again)],
                       cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, p.stdout + p.stderr
    assert _samples(again) == _samples(new)
    # an old recording reruns too: the same samples, now with integers
    again_old = tmp_path / "again-old.mcap"
    subprocess.run([sys.executable, "-m", "hil.cli", "rerun", str(old), "--record", str(again_old)],
                   cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert [json.loads(b) for b in _samples(again_old)] == [json.loads(b) for b in _samples(old)]
    assert _samples(again_old) == _samples(new)
