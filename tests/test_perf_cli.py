"""The benchmarks run and write the JSON the issues specify (figures are not asserted: shared machines)."""
from __future__ import annotations

import io
import json
import sys
from pathlib import Path

from hil.cli import main
from hil.tools.perf_controllers import CASES, measure
from rigutil import DEFAULT_RIG


def test_controller_benchmark_covers_every_registered_controller(tmp_path: Path) -> None:
    import controllers

    assert {c[0] for c in CASES} == set(controllers.REGISTRY)
    for case in CASES:
        r = measure(*case, steps=200)
        assert r["p50_s"] > 0 and r["p99_s"] >= r["p50_s"]
        assert abs(r["final_force_N"] - r["fd_N"]) < 0.5 * r["fd_N"]  # the loop really was in contact


def test_perf_controllers_json(tmp_path: Path, monkeypatch) -> None:
    import hil.tools.perf_controllers as pc

    monkeypatch.setattr(pc, "STEPS", 300)
    out = tmp_path / "c.json"
    assert main(["perf", "controllers", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())
    assert [r["controller"] for r in rows] == [c[0] for c in CASES]
    assert all(set(r) == {"controller", "period_s", "p50_s", "p99_s"} for r in rows)
    assert {r["controller"]: r["period_s"] for r in rows}["env_estimation"] == 1e-4


def test_perf_loop_json(tmp_path: Path) -> None:
    out = tmp_path / "loop.json"
    assert main(["perf", "loop", "--rates", "500", "--seconds", "1", "--json", str(out), "--rig", str(DEFAULT_RIG)]) == 0
    rows = json.loads(out.read_text())
    assert [(r["rate_hz"], r["loop"]) for r in rows] == [(500.0, "bare"), (500.0, "default")]
    assert all(set(r) == {"rate_hz", "loop", "miss_rate", "p99_frac", "p999_frac", "tick_p50_us"} for r in rows)


def test_perf_loop_of_a_device_paced_rig_names_the_devices_lateness(tmp_path: Path, capsys) -> None:
    out = tmp_path / "loop.json"
    rig = DEFAULT_RIG.parent / "seed003.toml"
    assert main(["perf", "loop", "--rates", "10000", "--seconds", "0.5", "--json", str(out), "--rig", str(rig)]) == 0
    rows = {r["loop"]: r for r in json.loads(out.read_text())}
    assert "device_late" not in rows["bare"]  # the bare loop keeps its own time
    assert isinstance(rows["seed003"]["device_late"], int)  # of the misses, those lost inside the wait
    # the simulated board's own counts, over the loop's run only (before its first tick none count)
    assert isinstance(rows["seed003"]["late_samples"], int) and isinstance(rows["seed003"]["late_commands"], int)
    assert rows["seed003"]["late_samples"] >= 0 and rows["seed003"]["late_commands"] >= 0
    assert "late_samples" not in rows["bare"]
    text = capsys.readouterr().out
    assert "lost while the loop was already waiting for them" in text
    assert "the 2x target" in text  # 10 kHz: issue 18's target, not the 1.5x of the slower rates
    assert "the simulated board published" in text


def test_perf_loop_with_a_foxglove_client_attached(tmp_path: Path, capsys, monkeypatch) -> None:
    out = tmp_path / "loop.json"
    err = _Terminal()
    monkeypatch.setattr(sys, "stderr", err)
    assert main(["perf", "loop", "--foxglove", "--rates", "200", "--seconds", "1", "--json", str(out),
                 "--rig", str(DEFAULT_RIG)]) == 0
    text = capsys.readouterr().out
    lines = text.splitlines()
    assert lines[1].split() == ["rate_hz", "loop", "ticks", "misses", "miss_rate", "p99/T", "p99.9/T", "max/T", "tick", "p50", "µs"]
    by_loop = {ln.split()[1]: ln.split() for ln in lines[2:] if ln.split()[1] in ("bare", "default", "default+foxglove")}
    assert set(by_loop) == {"bare", "default", "default+foxglove"}
    assert all(len(r) == 9 for r in by_loop.values())   # the same columns for every loop
    assert "rig+foxglove/bare: miss_rate" in text and "rig/bare: miss_rate" in text
    client = next(ln for ln in lines if ln.split()[1] == "client").split()
    assert int(client[2]) > 0 and client[3] == "messages"
    rows = json.loads(out.read_text())
    assert [(r["rate_hz"], r["loop"]) for r in rows] == [(200.0, "bare"), (200.0, "default"), (200.0, "default+foxglove")]
    assert rows[2]["client_messages"] == int(client[2]) and "client_messages" not in rows[1]
    bar = err.getvalue()   # one bar for the rate, 0 of 3 loops to all 3
    assert bar.startswith(f"\rhil perf loop 200 Hz [{'.' * 30}]   0%") and bar.endswith(f"[{'#' * 30}] 100%\n")


class _Terminal(io.StringIO):
    """A text stream that says it is a terminal, so the progress bar draws into it."""

    def isatty(self) -> bool:
        return True


def test_perf_controllers_draws_a_bar_per_controller_on_a_terminal(monkeypatch, capsys) -> None:
    import hil.tools.perf_controllers as pc

    monkeypatch.setattr(pc, "STEPS", 300)
    err = _Terminal()
    monkeypatch.setattr(sys, "stderr", err)
    assert main(["perf", "controllers"]) == 0
    drawn = err.getvalue()
    for name, *_ in CASES:
        assert f"\rhil perf controllers {name} [{'#' * 30}] 100%\n" in drawn
    assert "\r" not in capsys.readouterr().out   # the table itself is untouched


def test_perf_loop_on_a_rig_that_faults_is_one_line_and_exit_3(tmp_path: Path, capfd) -> None:
    """Issue 17, Low 16 and issue 20 item 7: ``hil perf loop`` on a rig whose run faults ended in a
    traceback; then in exit 1 without the rig's name. The child processes' stderr is read too (capfd)."""
    rig = tmp_path / "faults.toml"
    # the twin's 1.5 N sensor offset against a 0.1 N tare limit: the run's tare is refused, a fault
    rig.write_text(DEFAULT_RIG.read_text().replace("tare_max_N = 5.0", "tare_max_N = 0.1"))
    assert main(["perf", "loop", "--rates", "200", "--seconds", "1.5", "--rig", str(rig)]) == 3  # the tare: 0.5 s
    text = capfd.readouterr().err
    err = [ln for ln in text.strip().splitlines() if ln.startswith("hil: ")]
    assert "Traceback" not in text and len(err) == 1, text
    assert err[0].startswith(f"hil: perf loop: rig default ({rig}) at 200 Hz ended in a fault: "), err
    assert "tare refused" in err[0]


def test_perf_loop_refuses_rates_the_rig_cannot_run(capsys) -> None:
    assert main(["perf", "loop", "--rates", "0", "--rig", str(DEFAULT_RIG)]) == 2
    assert "--rates '0': expected comma-separated rates" in capsys.readouterr().err
