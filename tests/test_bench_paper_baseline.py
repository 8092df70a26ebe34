"""``[bench] paper_baseline`` (issue 19, item 2): the ratio is taken against the baseline the paper
compares against, with the k = 0 one beside it; the key's errors name it."""
from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from hil.benchmark.report import comparisons, row_ratios
from hil.benchmark.runner import main as bench_main
from hil.config.load import load_config
from hil.errors import ConfigError
from rigutil import DEFAULT_RIG

FIXED = """
[controllers.fixed_reference]
class = "controllers.impedance:FixedReferenceController"
m = 1.0
b = 200.0
k = 2000.0
surface_m = 0.0012             # 0.2 mm past the surface (start_gap_m = 1 mm): a wrong estimate, a steady error
stiffness_N_per_m = 1.0e4
"""

BENCH = """
[bench]
duration_s = 2.5
settle_s = 0.5
baseline = "impedance"
method = "variable_damping"
paper_baseline = "fixed_reference"
"""


def _rig(tmp_path: Path, bench: str = BENCH) -> Path:
    text = DEFAULT_RIG.read_text().replace("[task]", FIXED + "\n[task]", 1)
    p = tmp_path / "pb.toml"
    p.write_text(text + bench)
    return p


@pytest.mark.parametrize("change, words", [
    (('paper_baseline = "fixed_reference"', 'paper_baseline = "nope"'), "a [controllers.<name>] of this rig"),
    (('paper_baseline = "fixed_reference"', 'paper_baseline = "variable_damping"'), "other than the method"),
    (('paper_baseline = "fixed_reference"', "paper_baseline = 3"), "a string"),
])
def test_a_paper_baseline_that_is_no_other_controller_is_refused(tmp_path: Path, change: tuple[str, str],
                                                                 words: str) -> None:
    with pytest.raises(ConfigError) as exc:
        load_config(str(_rig(tmp_path, BENCH.replace(*change))))
    assert exc.value.key == "bench.paper_baseline"
    assert words in str(exc.value) and str(_rig(tmp_path, BENCH.replace(*change))) in str(exc.value)


def test_without_the_key_the_ratio_is_against_the_k0_baseline(tmp_path: Path) -> None:
    b = load_config(str(_rig(tmp_path, BENCH.replace('paper_baseline = "fixed_reference"\n', "")))).bench
    assert b is not None and b.paper_baseline is None and b.ratio_baseline == "impedance"


def _row(ctrl: str, mx: float, rms: float, fault: float = math.nan) -> dict[str, object]:
    return {"rig": "r", "scenario": "s", "controller": ctrl, "seed": None, "max_err_N": mx, "rms_err_N": rms,
            "fault_at_s": fault}


def test_the_ratio_uses_the_named_baseline(tmp_path: Path) -> None:
    """Before issue 19 the ratio was always the k = 0 baseline's: here 2.0 / 1.0, not 4.0 / 1.0."""
    b = load_config(str(_rig(tmp_path))).bench
    assert b is not None
    rows = [_row("variable_damping", 1.0, 0.5), _row("impedance", 2.0, 0.25), _row("fixed_reference", 4.0, 1.0)]
    row_ratios(rows, {"r": b})
    assert rows[0]["max_ratio"] == 4.0 and rows[0]["rms_ratio"] == 2.0
    assert rows[0]["max_ratio_k0"] == 2.0 and rows[0]["rms_ratio_k0"] == 0.5
    (c,) = comparisons(rows, b)
    assert c["max_ratio"] == 4.0 and c["beats"] and c["max_ratio_k0"] == 2.0 and not c["beats_k0"]


def test_a_faulted_paper_baseline_has_no_ratio_but_is_beaten(tmp_path: Path) -> None:
    b = load_config(str(_rig(tmp_path))).bench
    assert b is not None
    rows = [_row("variable_damping", 1.0, 0.5), _row("impedance", 2.0, 1.0),
            _row("fixed_reference", math.nan, math.nan, fault=2.97)]
    (c,) = comparisons(rows, b)
    assert math.isnan(c["max_ratio"]) and c["baseline_fault_at_s"] == 2.97


def test_a_bench_runs_the_paper_baseline_and_reports_its_ratio(tmp_path: Path) -> None:
    out, js = tmp_path / "out", tmp_path / "rows.json"
    # only the method asked for: both baselines run anyway
    status = bench_main(["--rig", str(_rig(tmp_path)), "--controllers", "variable_damping", "--out", str(out),
                         "--json", str(js), "--jobs", "2", "--no-plots"])
    assert status == 0
    rows = {r["controller"]: r for r in json.loads(js.read_text())}
    assert set(rows) == {"variable_damping", "impedance", "fixed_reference"}
    meth, fixed, k0 = rows["variable_damping"], rows["fixed_reference"], rows["impedance"]
    assert fixed["paper_baseline"] and not fixed["baseline"] and k0["baseline"] and not k0["paper_baseline"]
    assert meth["max_ratio"] == pytest.approx(fixed["max_err_N"] / meth["max_err_N"])
    assert meth["rms_ratio"] == pytest.approx(fixed["rms_err_N"] / meth["rms_err_N"])
    assert meth["max_ratio_k0"] == pytest.approx(k0["max_err_N"] / meth["max_err_N"])
    # the fixed reference 0.2 mm past the surface holds a steady error (k k_e dx / (k + k_e) = 0.33 N)
    assert fixed["rms_err_N"] > 0.25 and fixed["rms_err_N"] > 2.0 * meth["rms_err_N"]
    md = (out / "bench.md").read_text()
    assert "the paper's baseline `fixed_reference`" in md and "k = 0: max ratio" in md
    assert "| paper's baseline |" in md and "| k = 0 baseline |" in md
