"""The public Python API (``hil.__init__``, ``docs/api.md``): the documented script runs as written
against a lockstep run of the default rig, ``import hil`` stays light, and bad input is named."""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import hil
from hil.errors import ConfigError
from hil.tools.recording import RecordingError
from rigutil import DEFAULT_RIG, ROOT

API_MD = ROOT / "docs" / "api.md"
#: modules `import hil` must not load: the sidecar's, the plots', the recorder's, numpy
HEAVY = ("zenoh", "mcap", "matplotlib", "foxglove", "orjson", "zstandard", "numpy")


def _script() -> str:
    """The one ``python`` block of docs/api.md: the script the page documents."""
    blocks = re.findall(r"^```python\n(.*?)^```$", API_MD.read_text(encoding="utf-8"), re.S | re.M)
    assert len(blocks) == 1, "docs/api.md: expected exactly one python block (the script this test runs)"
    return blocks[0]


@pytest.fixture(scope="module")
def documented_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """The script run in a fresh directory that sees the repository's deploy/ (as from its top)."""
    work = tmp_path_factory.mktemp("api")
    (work / "deploy").symlink_to(ROOT / "deploy")
    p = subprocess.run([sys.executable, "-c", _script()], cwd=work, capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, p.stdout + p.stderr
    return work, p.stdout


def test_the_documented_script_runs_and_its_recording_has_the_columns(documented_run) -> None:
    work, out = documented_run
    assert out.startswith(f"force-hil {hil.__version__}\n")
    assert (work / "impedance.png").stat().st_size > 0 and (work / "both.png").stat().st_size > 0
    assert "impedance: RMS |f - fd|" in out and "variable_damping: RMS |f - fd|" in out
    rec = hil.read_recording(work / "impedance.mcap")
    assert (rec.rig, rec.controller) == ("default", "impedance")
    assert {"t", "f", "fd", "x", "x_cmd", "mode", "lateness_us"} <= set(rec.fields)
    assert list(rec.columns)[: len(rec.fields)] == [f for f in rec.fields if f in rec.columns]
    n = len(rec)
    assert 2000 <= n <= 3000  # 4 s at 500 Hz, then the retract
    for name in rec.columns:
        col = rec[name]
        assert isinstance(col, np.ndarray) and col.dtype == np.float64 and col.shape == (n,)
    assert rec.t_s is rec.columns["t"] and np.all(np.diff(rec.t_s) > 0)
    assert rec.t_s[-1] > 4.0 and rec.mode_names[int(rec["mode"][-1])] == "stopped"
    assert json.loads(rec.metadata["fields"]) == list(rec.fields)
    assert any(e["kind"] == "contact_made" for e in rec.events)
    assert "contact at " in out and "|f - fd| <= " in out
    with pytest.raises(KeyError, match="'nope': not a column of impedance.mcap; expected one of t, "):
        rec["nope"]


def test_to_pandas_or_an_import_error_naming_pandas(documented_run) -> None:
    rec = hil.read_recording(documented_run[0] / "impedance.mcap")
    try:
        import pandas  # noqa: F401
    except ImportError:
        with pytest.raises(ImportError, match="needs pandas, which is not installed: pip install pandas"):
            rec.to_pandas()
        return
    frame = rec.to_pandas()
    assert list(frame.columns) == list(rec.columns) and len(frame) == len(rec)
    assert np.array_equal(frame["f"].to_numpy(), rec["f"], equal_nan=True)


def test_import_hil_loads_nothing_heavy() -> None:
    code = ("import sys, hil\n"
            "assert hil.__version__ and 'run' in dir(hil) and callable(hil.load_config)\n"
            f"print(sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r}))\n"
            "print(sorted(m for m in sys.modules if m.startswith('hil.')))\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    heavy, hil_modules = p.stdout.splitlines()
    assert heavy == "[]", f"import hil (and a look at its API) loaded {heavy}"
    # resolving hil.load_config loads the API module only: the config reader comes with the call
    assert hil_modules == "['hil.api']"


def test_the_names_are_the_documented_ones() -> None:
    assert set(hil.__all__) == {"load_config", "run", "read_recording", "plot_run", "plot_runs", "rerun", "bench", "__version__"}
    assert re.fullmatch(r"\d+\.\d+\.\d+\S*", hil.__version__)
    with pytest.raises(AttributeError, match="module 'hil' has no attribute 'runn'; the public API is load_config"):
        hil.runn  # noqa: B018


def test_bad_input_is_named(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match=r"missing.mcap: no such file; expected an MCAP recording"):
        hil.read_recording(tmp_path / "missing.mcap")
    text = tmp_path / "notes.mcap"
    text.write_text("not a recording\n")
    with pytest.raises(RecordingError, match="does not start with the MCAP magic bytes"):
        hil.read_recording(text)
    with pytest.raises(TypeError, match=r"path = 3: expected a path"):
        hil.read_recording(3)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="a readable rig config file"):
        hil.load_config(tmp_path / "missing.toml")
    with pytest.raises(TypeError, match="sets = 'controller.name=1': expected a sequence of 'KEY=VALUE' strings"):
        hil.load_config(DEFAULT_RIG, sets="controller.name=1")  # type: ignore[arg-type]
    cfg = hil.load_config(DEFAULT_RIG)
    for bad in ("4", float("nan"), -1.0, True):
        with pytest.raises(TypeError, match=r"duration_s = .*: expected a positive number of seconds, or None"):
            hil.run(cfg, lockstep=True, duration_s=bad, record_path=False)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="cfg = 'deploy/rigs/default.toml': expected a RigConfig"):
        hil.run("deploy/rigs/default.toml", lockstep=True)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="seed = -1: expected a non-negative integer"):
        hil.run(cfg, lockstep=True, seed=-1, record_path=False)
    with pytest.raises(TypeError, match="jobs = 0: expected a whole number"):
        hil.bench(jobs=0)


def test_run_without_a_recording_and_an_existing_path_refused(tmp_path: Path) -> None:
    cfg = hil.load_config(DEFAULT_RIG)
    taken = tmp_path / "taken.mcap"
    taken.write_bytes(b"")
    with pytest.raises(ConfigError, match="taken.mcap"):
        hil.run(cfg, lockstep=True, duration_s=0.2, record_path=taken, telemetry=False)
    assert taken.read_bytes() == b""
    assert hil.run(cfg, lockstep=True, duration_s=0.5, record_path=False, telemetry=False) == 0


def test_run_takes_the_twins_and_the_recording_names_them(tmp_path: Path) -> None:
    cfg = hil.load_config(DEFAULT_RIG)
    with pytest.raises(ConfigError, match="--lockstep as well"):
        hil.run(cfg, twins="fast", duration_s=0.2, record_path=False, telemetry=False)
    with pytest.raises(ConfigError, match="one of"):
        hil.run(cfg, lockstep=True, twins="quick", duration_s=0.2, record_path=False, telemetry=False)
    rec = tmp_path / "fast.mcap"
    assert hil.run(cfg, lockstep=True, twins="fast", duration_s=0.5, record_path=rec, telemetry=False) == 0
    assert json.loads(hil.read_recording(rec).rerun["twins"]) == "fast"
