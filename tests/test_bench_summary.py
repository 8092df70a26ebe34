"""``hil bench``'s summary figure (issue 20 item 5): one PNG of every rig's error against its sweep,
the method against its baseline and the paper's figures; skipped with one line without matplotlib."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from PIL import Image

from hil.benchmark.runner import main as bench_main
from rigutil import DEFAULT_RIG, ROOT

BENCH = """
[bench]
duration_s = 2.0
settle_s = 0.5
baseline = "impedance"
method = "variable_damping"
sweep = { key = "task.fd_N", values = [5.0, 10.0] }

[bench.paper]
impedance = { max_err_N = [0.84, 1.63] }
variable_damping = { max_err_N = 0.5 }
"""


def _rig(tmp_path: Path, name: str) -> Path:
    text = DEFAULT_RIG.read_text().replace("force = [ { t_s = 0.0, fd_N = 10.0, ramp_s = 0.5 } ]",
                                           "fd_N = 10.0\nramp_s = 0.5")
    assert 'name = "default"' in text
    p = tmp_path / f"{name}.toml"
    p.write_text(text.replace('name = "default"', f'name = "{name}"', 1) + BENCH)
    return p


def test_the_bench_writes_one_summary_figure_naming_its_rigs(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    rigs = [_rig(tmp_path, "bench-a"), _rig(tmp_path, "bench-b")]
    status = bench_main([arg for r in rigs for arg in ("--rig", str(r))] + ["--out", str(out), "--jobs", "2"])
    assert status == 0, capsys.readouterr().err
    png = out / "summary.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with Image.open(png) as im:
        assert im.text["Description"] == "rigs: bench-a, bench-b"
        assert im.size[1] > im.size[0] * 0.4   # one row of panels per rig: two rows
    md = (out / "bench.md").read_text()
    assert "## Summary" in md and "(summary.png)" in md
    assert md.index("## Summary") < md.index("## bench-a")


def test_without_plots_there_is_no_summary(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    rig = _rig(tmp_path, "bench-a")
    assert bench_main(["--rig", str(rig), "--out", str(out), "--no-plots", "--controllers", "impedance"]) == 0, \
        capsys.readouterr().err
    assert not (out / "summary.png").exists() and "## Summary" not in (out / "bench.md").read_text()


def test_without_matplotlib_the_figure_is_skipped_with_one_line(tmp_path: Path) -> None:
    # a fresh interpreter where matplotlib cannot be imported (as on `pip install .` without [plot])
    code = (
        "import sys; sys.modules['matplotlib'] = None\n"
        "from hil.benchmark.summary_figure import write_summary_figure\n"
        "rows = [{'rig': 'r', 'scenario': 's', 'controller': 'c', 'max_err_N': 1.0, 'rms_err_N': 0.5}]\n"
        f"print(write_summary_figure(rows, {{}}, {json.dumps(str(tmp_path))}, lambda rr, b: []))\n"
    )
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "None"
    assert p.stderr.strip().splitlines() == ["hil: bench: no summary figure: matplotlib is not installed "
                                             "(pip install -e '.[plot]')"]
    assert not (tmp_path / "summary.png").exists()
