"""``hil bench --seeds N``: each row over N noise seeds, its figures as median [min, max], and a win
smaller than the spread not called a win."""
from __future__ import annotations

import json
import math
from pathlib import Path

from hil.benchmark.runner import bench, plan
from hil.benchmark.spread import beats, spread_rows
from rigutil import ROOT

SEED004 = str(ROOT / "deploy" / "rigs" / "seed004.toml")


def _row(ctrl: str, seed: int, max_err: float, rms: float) -> dict:
    return {"rig": "r", "scenario": "s", "controller": ctrl, "seed": seed, "max_err_N": max_err, "rms_err_N": rms,
            "off_contact_pct": 0.0, "overshoot_pct": 1.0, "settling_s": 0.1, "contact_losses": 0, "status": 0}


def test_the_spread_is_the_median_and_its_range() -> None:
    rows = [_row("m", 1, 1.0, 0.5), _row("m", 2, 3.0, 0.7), _row("m", 3, 2.0, 0.6), _row("b", 1, 4.0, 1.0)]
    m, b = spread_rows(rows)
    assert (m["seeds"], m["max_err_N"], m["max_err_N_min"], m["max_err_N_max"]) == (3, 2.0, 1.0, 3.0)
    assert b["seeds"] == 1 and b["max_err_N"] == 4.0 and "max_err_N_min" not in b


def test_a_seed_without_figures_leaves_the_median_undefined() -> None:
    (m,) = spread_rows([_row("m", 1, 1.0, 0.5), _row("m", 2, math.nan, math.nan)])
    assert math.isnan(m["max_err_N"]) and math.isnan(m["max_err_N_max"])


def test_a_win_inside_the_spread_is_no_win() -> None:
    base = spread_rows([_row("b", 1, 2.0, 1.0), _row("b", 2, 3.0, 1.2)])[0]
    clear = spread_rows([_row("m", 1, 1.0, 0.5), _row("m", 2, 1.5, 0.6)])[0]
    overlap = spread_rows([_row("m", 1, 1.0, 0.5), _row("m", 2, 2.5, 0.6)])[0]  # median 1.75 < 2.5, worst 2.5 > best 2.0
    assert beats(base, clear, "max_err_N") and not beats(base, overlap, "max_err_N")
    assert beats({"max_err_N": 2.0}, {"max_err_N": 1.0}, "max_err_N")  # one seed: the plain comparison


def test_plan_runs_each_row_on_each_seed(tmp_path: Path) -> None:
    jobs = plan([SEED004], ["impedance"], str(tmp_path), seeds=3)
    rows = {(j.scenario.name, j.controller) for j in jobs}
    assert len(jobs) == 3 * len(rows) and len({j.record_path for j in jobs}) == len(jobs)
    for row in rows:
        seeds = sorted(j.seed for j in jobs if (j.scenario.name, j.controller) == row)
        assert seeds == [seeds[0], seeds[0] + 1, seeds[0] + 2]
    assert all(j.seed is None for j in plan([SEED004], ["impedance"], str(tmp_path)))  # one seed: the scenario's own


def test_seeds_out_of_range_are_refused(capsys) -> None:  # type: ignore[no-untyped-def]
    from hil.benchmark.runner import main

    try:
        main(["--seeds", "0"])
    except SystemExit as done:
        assert done.code == 2
    assert "expected a whole number of seeds from 1 to 100" in capsys.readouterr().err


def test_a_bench_on_two_seeds_shows_the_spread(tmp_path: Path) -> None:
    rows, md, _wall = bench([SEED004], controllers=["impedance"], out=str(tmp_path / "b"), jobs=2, plots=False, seeds=2)
    # three scenarios (sine, ramp, fast), two controllers (the k = 0 baseline asked for, the paper's
    # baseline run anyway), two seeds
    assert len(rows) == 3 * 2 * 2
    assert {r["controller"] for r in rows} == {"impedance", "fixed_reference"}
    assert len({r["seed"] for r in rows}) == 2
    text = Path(md).read_text()
    line = next(ln for ln in text.splitlines() if ln.startswith("| sine | impedance |"))
    assert line.count("[") >= 2  # max and RMS with their [min, max]
    json.dumps(rows, default=str)
