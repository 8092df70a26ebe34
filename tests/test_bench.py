"""``hil bench``: the ``[bench]`` table, the row figures, and a whole bench end to end (lockstep, small)."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from hil.benchmark.runner import main as bench_main
from hil.config.bench import format_toml
from hil.benchmark.metrics import row_figures
from hil.config.load import load_config
from hil.errors import ConfigError
from hil.runtime.modes import Mode
from rigutil import DEFAULT_RIG

BENCH = """
[bench]
duration_s = 2.5
settle_s = 0.5
baseline = "impedance"
method = "variable_damping"
sweep = { key = "task.fd_N", values = [5.0, 10.0] }
notes = "Small bench of the tests."

[bench.paper]
impedance = { max_err_N = [0.84, 1.63] }
variable_damping = { max_err_N = 0.5 }
"""


def _rig(tmp_path: Path, bench: str = BENCH, name: str = "bt.toml") -> Path:
    text = DEFAULT_RIG.read_text().replace("force = [ { t_s = 0.0, fd_N = 10.0, ramp_s = 0.5 } ]",
                                           "fd_N = 10.0\nramp_s = 0.5")
    p = tmp_path / name
    p.write_text(text + bench)
    return p


def test_bench_table_gives_scenarios_and_paper_rows(tmp_path: Path) -> None:
    b = load_config(str(_rig(tmp_path))).bench
    assert b is not None
    sc = b.scenarios()
    assert [s.name for s in sc] == ["fd_N=5", "fd_N=10"]
    assert sc[1].sets == ("task.fd_N=10.0",)
    assert b.paper_figure("impedance", "max_err_N", 1) == 1.63
    assert b.paper_figure("variable_damping", "max_err_N", 0) == 0.5
    assert b.paper_figure("variable_damping", "rms_err_N", 0) is None


def test_variants_times_sweep_in_order(tmp_path: Path) -> None:
    extra = BENCH.replace('notes = ', 'variants = [ { name = "soft", set = { "scenario.stiffness_N_per_m" = 5000.0 } }, '
                          '{ name = "hard", set = { "scenario.stiffness_N_per_m" = 2e4 } } ]\nnotes = ')
    extra = extra.replace("[0.84, 1.63]", "[1, 2, 3, 4]")
    b = load_config(str(_rig(tmp_path, extra))).bench
    assert b is not None
    assert [s.name for s in b.scenarios()] == ["fd_N=5/soft", "fd_N=5/hard", "fd_N=10/soft", "fd_N=10/hard"]
    assert b.scenarios()[3].sets == ("task.fd_N=10.0", "scenario.stiffness_N_per_m=20000.0")


@pytest.mark.parametrize("change, key, words", [
    (('baseline = "impedance"', 'baseline = "nope"'), "bench.baseline", "controllers"),
    (('method = "variable_damping"', 'method = 3'), "bench.method", "string"),
    (("[0.84, 1.63]", "[0.84]"), "bench.paper.impedance.max_err_N", "2 numbers"),
    (("max_err_N = 0.5", "peak_N = 0.5"), "bench.paper.variable_damping.peak_N", "max_err_N"),
    (("values = [5.0, 10.0]", "values = []"), "bench.sweep.values", "non-empty"),
    (("values = [5.0, 10.0]", 'values = [5.0, "x"]'), "bench.sweep.values", "finite numbers"),
    (("duration_s = 2.5", "duration_s = -1"), "bench.duration_s", "[0.01"),
    (("duration_s = 2.5", "duration_s = 2.5\nrepeat = 3"), "bench.repeat", "unknown key"),
    (("duration_s = 2.5\n", ""), "bench.duration_s", "does not end by itself"),
])
def test_bad_bench_tables_name_the_key(tmp_path: Path, change: tuple[str, str], key: str, words: str) -> None:
    with pytest.raises(ConfigError) as exc:
        load_config(str(_rig(tmp_path, BENCH.replace(*change))))
    assert exc.value.key == key
    assert words in str(exc.value)


def test_format_toml_round_trips_through_set() -> None:
    assert format_toml({"shape": "sine", "amplitude_m": 0.002, "cycles": 2}) == \
        '{ shape = "sine", amplitude_m = 0.002, cycles = 2 }'
    assert format_toml([1.0, True, "a\"b"]) == '[1.0, true, "a\\"b"]'
    with pytest.raises(ValueError):
        format_toml(math.nan)


def _cols(f_true: np.ndarray, fd: np.ndarray, contact: np.ndarray, dt: float = 0.01) -> dict[str, np.ndarray]:
    n = len(f_true)
    return {"t": np.arange(n) * dt, "fd": fd, "f_true": f_true, "contact": contact,
            "mode": np.full(n, float(Mode.CONTACT))}


def test_row_figures_on_a_known_trace() -> None:
    n = 400  # 4 s at 100 Hz: fd = 10 N from t = 0, contact from t = 0.5 s
    fd = np.full(n, 10.0)
    contact = np.r_[np.zeros(50), np.ones(n - 50)]
    f = np.where(contact > 0, 10.0, 0.0)
    f[50:60] = 12.0            # 20 % overshoot for 0.1 s after touch-down
    f[200] = 10.5              # inside the window: the max error
    f[201:203] = [9.8, 10.2]
    r = row_figures(_cols(f, fd, contact), settle_s=0.5, transient_s=2.0)
    assert r.fd_N == 10.0
    assert r.overshoot_pct == pytest.approx(20.0)
    assert r.settling_s == pytest.approx(0.1)
    assert r.max_err_N == pytest.approx(0.5)
    window = np.arange(n) >= 100  # contact held 0.5 s (and fd older than that)
    assert r.rms_err_N == pytest.approx(math.sqrt((0.25 + 0.04 + 0.04) / window.sum()))
    assert r.contact_losses == 0


def test_row_figures_count_losses_only_while_tracking() -> None:
    n = 300
    fd = np.r_[np.full(150, 5.0), np.zeros(150)]   # a pen up at 1.5 s
    contact = np.ones(n)
    contact[100:105] = 0.0                         # lost while tracking: counted
    contact[200:] = 0.0                            # lifted with fd = 0: not counted
    f = np.where(contact > 0, fd, 0.0)
    r = row_figures(_cols(f, fd, contact), settle_s=0.2, transient_s=0.5)
    assert r.contact_losses == 1
    assert r.settling_s == 0.0 and r.overshoot_pct == 0.0


def test_row_figures_without_a_window_are_nan() -> None:
    n = 50
    r = row_figures(_cols(np.zeros(n), np.full(n, 5.0), np.zeros(n)), settle_s=0.5, transient_s=1.0)
    assert math.isnan(r.max_err_N) and math.isnan(r.rms_err_N) and math.isnan(r.fd_N)


def test_a_whole_bench_writes_markdown_plots_and_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rig = _rig(tmp_path)
    out = tmp_path / "out"
    js = tmp_path / "rows.json"
    # only the method asked for: the baseline runs anyway
    status = bench_main(["--rig", str(rig), "--controllers", "variable_damping", "--out", str(out),
                         "--json", str(js), "--jobs", "2"])
    assert status == 0, capsys.readouterr().err
    rows = json.loads(js.read_text())
    assert len(rows) == 4
    assert list(rows[0])[:12] == ["rig", "scenario", "controller", "fd_N", "max_err_N", "rms_err_N", "overshoot_pct",
                                  "settling_s", "contact_losses", "paper_max_err_N", "baseline", "method"]
    by = {(r["scenario"], r["controller"]): r for r in rows}
    assert by[("fd_N=10", "impedance")]["baseline"] and not by[("fd_N=10", "impedance")]["method"]
    assert by[("fd_N=10", "impedance")]["paper_max_err_N"] == 1.63
    assert by[("fd_N=5", "variable_damping")]["method"]
    for r in rows:
        assert r["status"] == 0 and r["fd_N"] in (5.0, 10.0)
        assert 0.0 < r["rms_err_N"] <= r["max_err_N"] < 1.0
        assert Path(r["recording"]).is_file()
    md = (out / "bench.md").read_text()
    assert "## default" in md and "Small bench of the tests." in md and "max ratio" in md
    assert "**window**" in md  # the metric definitions
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert pngs == ["default-fd_N=10.png", "default-fd_N=5.png", "summary.png"]
    assert all((out / p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)


def test_a_bad_scenario_is_a_config_error_before_any_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rig = _rig(tmp_path, BENCH.replace("values = [5.0, 10.0]", "values = [5.0, 50.0]"))
    status = bench_main(["--rig", str(rig), "--out", str(tmp_path / "o"), "--jobs", "1"])
    err = capsys.readouterr().err
    assert status == 2
    assert "bench scenario 'fd_N=50': task.fd_N" in err and "max_force_N" in err
    assert not list((tmp_path / "o" / "runs").glob("*.mcap"))


def test_a_rig_without_bench_or_an_unknown_controller_is_refused(tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    assert bench_main(["--rig", str(DEFAULT_RIG), "--out", str(tmp_path / "o")]) == 2
    assert "a [bench] table" in capsys.readouterr().err
    assert bench_main(["--rig", str(_rig(tmp_path)), "--controllers", "nope", "--out", str(tmp_path / "o")]) == 2
    assert "--controllers = 'nope'" in capsys.readouterr().err
    assert bench_main(["--rig", str(_rig(tmp_path)), "--jobs", "0"]) == 2


def test_a_bench_whose_every_run_faults_exits_3(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 17, Low 18: ``hil bench`` exited 0 when every run had faulted; now 3, and says so."""
    rig = _rig(tmp_path, BENCH.replace("values = [5.0, 10.0]", "values = [5.0]").replace("[0.84, 1.63]", "0.84"))
    # the twin's 1.5 N offset against a 0.1 N tare limit: every run's tare is refused, a fault
    rig.write_text(rig.read_text().replace("tare_max_N = 5.0", "tare_max_N = 0.1"))
    js = tmp_path / "rows.json"
    status = bench_main(["--rig", str(rig), "--out", str(tmp_path / "o"), "--json", str(js), "--jobs", "1",
                         "--no-plots"])
    err = capsys.readouterr().err
    assert js.is_file(), err
    rows = json.loads(js.read_text())
    assert rows and all(r["fault"] for r in rows)
    assert status == 3, err
    assert f"every one of the {len(rows)} runs ended in a fault" in err
