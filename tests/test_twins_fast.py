"""``--twins fast`` (issue 18 item 3): the rig's sensors and drives as plain models without the wire.

A fast run of the default rig and of seed001 ends as the wire run does (same controller, same mode,
the same force); the recording names the twins and ``hil rerun`` repeats it byte for byte; a
real-time run, a run with faults and a rig whose kinds have no fast twin are refused (exit 2);
``hil bench --twins fast`` keeps its rows away from the papers' figures; ``hil perf lockstep
--twins fast`` measures the fast twins.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import pytest

from hil.cli import main
from hil.tools.recording import read_recording
from rigutil import DEFAULT_RIG, ROOT

SEED001 = ROOT / "deploy" / "rigs" / "seed001.toml"
SEED002 = ROOT / "deploy" / "rigs" / "seed002.toml"
SEED003_SERIAL = ROOT / "deploy" / "rigs" / "seed003-serial.toml"
#: |f_fast - f_wire| allowed on every tick, N. Measured before it was written (4 s lockstep runs of
#: default, seed001, seed002, seed002-mm, seed004, seed003 and seed003-serial): 0 N and 0 m on every
#: tick, the /telemetry messages identical. The fast twins keep every numeric step of the wire path
#: (the KWR75's float32 kgf frame values, whole encoder counts, the DAQ's 16-bit converters, the
#: amplifier's three-decimal µm, the one-period delays, the bring-up's wait cycles), and what they
#: drop (framing, state machines, faults) changes no number of a run without faults. So the
#: tolerance is none: a difference is a fast twin that left its wire path.
FORCE_TOLERANCE_N = 0.0
#: the sensor noise of each rig's scenario, N (its force must rise well above it for the comparison to mean much)
FORCE_NOISE_N = {"default": 0.05, "seed001": 0.7071, "seed003-serial": 4e-6}


def _run(tmp_path: Path, name: str, rig: Path, twins: str, seconds: str = "3") -> Path:
    out = tmp_path / f"{name}.mcap"
    status = main(["run", str(rig), "--lockstep", "--duration", seconds, "--no-telemetry", "--record", str(out),
                   "--twins", twins])
    assert status == 0
    return out


def _meta(path: Path, name: str) -> dict[str, str]:
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        return next(m.metadata for m in make_reader(fh).iter_metadata() if m.name == name)


def _telemetry_hash(path: Path) -> tuple[str, int]:
    from mcap.reader import make_reader

    h, n = hashlib.sha256(), 0
    with open(path, "rb") as fh:
        for _schema, _channel, message in make_reader(fh).iter_messages(topics=["/telemetry"]):
            h.update(message.data)
            n += 1
    return h.hexdigest(), n


@pytest.mark.parametrize("rig", [DEFAULT_RIG, SEED001, SEED003_SERIAL], ids=["default", "seed001", "seed003-serial"])
def test_a_fast_run_ends_as_the_wire_run_with_the_same_force(tmp_path: Path, rig: Path) -> None:
    wire, fast = _run(tmp_path, "wire", rig, "wire"), _run(tmp_path, "fast", rig, "fast")
    mw, mf = _meta(wire, "hil.rerun"), _meta(fast, "hil.rerun")
    assert json.loads(mw["twins"]) == "wire" and json.loads(mf["twins"]) == "fast"
    assert json.loads(mw["controller"]) == json.loads(mf["controller"])
    assert json.loads(mw["controller_params"]) == json.loads(mf["controller_params"])
    w, f = read_recording(wire).columns, read_recording(fast).columns
    assert len(w["t"]) == len(f["t"]) > 0
    assert w["mode"][-1] == f["mode"][-1]  # the same end: the safe stop's mode after the duration
    assert max(w["f"]) > 5 * FORCE_NOISE_N[rig.stem]  # in contact: a force is compared, not noise around zero
    worst = max(abs(a - b) for a, b in zip(w["f"], f["f"]))
    assert worst <= FORCE_TOLERANCE_N
    assert max(abs(a - b) for a, b in zip(w["x"], f["x"])) <= 0.0


def test_the_fast_kwr75_reads_what_the_frames_carry_and_drops_what_they_cannot() -> None:
    from drivers.kwr75.protocol import KGF_TO_N, decode_frame, encode_frame, overload_limits_kgf
    from sim_devices.fast.ft import FastKwr75

    offset = (0.2, -0.3, 1.5, 0.01, -0.005, 0.002)
    model = FastKwr75(offset, "B")
    model.sense((1.0,) * 6)
    assert model.take() == (None, False)  # not started: the sensor streams nothing
    model.start()
    wrenches = [(0.1 * k, -0.37 * k, 3.3 + k / 7, 0.011 * k, -0.0023 * k, 0.0007 * k) for k in range(1, 6)]
    for w in wrenches:
        model.sense(w)
    got, fresh = model.take()
    w = wrenches[-1]  # the newest sample, as the driver keeps the newest frame of its read
    kgf = [w[i] / KGF_TO_N + offset[i] / KGF_TO_N for i in range(6)]
    assert fresh and got == tuple(v * KGF_TO_N for v in decode_frame(encode_frame(kgf)))
    assert model.take() == (got, False)  # nothing new: the last values, not fresh
    over = overload_limits_kgf("B")[2] * KGF_TO_N * 1.01
    model.sense((0.0, 0.0, 5.0, 0.0, 0.0, 0.0))
    model.sense((0.0, 0.0, over, 0.0, 0.0, 0.0))  # beyond the overload: the driver's parser drops it
    model.sense((0.0, 0.0, float("nan"), 0.0, 0.0, 0.0))  # not finite: dropped too
    got2, fresh2 = model.take()
    assert fresh2 and abs(got2[2] - (5.0 + offset[2])) < 1e-5  # the newest frame that could be carried


def test_a_fast_recording_reruns_byte_for_byte_on_fast_twins(tmp_path: Path) -> None:
    a = _run(tmp_path, "a", DEFAULT_RIG, "fast", seconds="1.5")
    b = tmp_path / "b.mcap"
    assert main(["rerun", str(a), "--record", str(b)]) == 0
    assert json.loads(_meta(b, "hil.rerun")["twins"]) == "fast"  # the rerun ran on the twins the file names
    assert _telemetry_hash(a) == _telemetry_hash(b)


def test_fast_twins_in_real_time_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "rt.mcap"
    status = main(["run", str(DEFAULT_RIG), "--duration", "1", "--no-telemetry", "--record", str(out), "--twins", "fast"])
    assert status == 2
    err = capsys.readouterr().err
    assert "--twins" in err and "--lockstep" in err
    assert not out.exists()  # refused before anything started: no recording left behind


def test_fast_twins_with_faults_are_refused(capsys: pytest.CaptureFixture[str]) -> None:
    status = main(["run", str(DEFAULT_RIG), "--lockstep", "--duration", "1", "--no-telemetry", "--no-record",
                   "--twins", "fast", "--fault", "ft:drop=10@0.5"])
    assert status == 2
    assert "ft:drop=10@0.5" in capsys.readouterr().err


def test_a_kind_without_a_fast_twin_is_named(capsys: pytest.CaptureFixture[str]) -> None:
    from sim_devices.fast.kinds import FAST_KINDS

    rig = ROOT / "deploy" / "rigs" / "seed000.toml"  # a JR3 and two CiA 402 drives on CAN
    if {"jr3", "cia402"} <= set(FAST_KINDS):
        pytest.skip("every kind of seed000 has a fast twin")
    status = main(["run", str(rig), "--lockstep", "--duration", "1", "--no-telemetry", "--no-record", "--twins", "fast"])
    assert status == 2
    err = capsys.readouterr().err
    assert "no fast twin for this kind" in err and ("jr3" in err or "cia402" in err)


def test_a_bench_on_fast_twins_gives_no_paper_figure(tmp_path: Path) -> None:
    from hil.benchmark.runner import annotate, plan, run_job
    from hil.config.load import load_config

    jobs = plan([str(SEED002)], ["variable_damping"], str(tmp_path), twins="fast")
    assert jobs and all(j.twins == "fast" for j in jobs)
    job = dataclasses.replace(jobs[0], duration_s=1.0)  # one short row: the row's marks, not its figures
    (tmp_path / "runs").mkdir()
    row = run_job(job)
    assert row["twins"] == "fast" and row["status"] == 0
    wire_row = {**row, "twins": "wire"}
    benches = {"seed002": load_config(str(SEED002)).bench}
    annotate([row, wire_row], benches)
    assert wire_row["paper"]  # the same row on the wire twins is read against Table 1 ...
    assert row["paper"] == {} and row["paper_max_err_N"] is None  # ... on fast twins it is not
    assert row["paper_comparison"] == "fast twins: not comparable with the paper"
    from hil.benchmark.fast_rows import fast_notes, mark_report
    from hil.benchmark.report import write_report

    md = write_report([row], fast_notes(benches), {}, str(tmp_path), wall_s=1.0, workers=1)
    mark_report(md)
    text = Path(md).read_text(encoding="utf-8")
    assert text.splitlines()[2].startswith("**fast twins: not comparable with the paper**")  # under the title
    assert text.count("fast twins: not comparable with the paper") == 2  # and in the rig's section


def test_perf_lockstep_measures_the_fast_twins(tmp_path: Path) -> None:
    out = tmp_path / "perf.json"
    assert main(["perf", "lockstep", "--rig", str(DEFAULT_RIG), "--seconds", "0.5", "--json", str(out),
                 "--twins", "fast"]) == 0
    r = json.loads(out.read_text())
    assert r["twins"] == "fast" and r["ticks"] > 0 and r["realtime_multiple"] > 0
