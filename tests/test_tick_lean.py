"""The lean 10 kHz tick (issue 18, item 1): one tick, its lookups resolved once, nothing rebuilt per tick.

Each test asserts what the lean tick must keep or must no longer do: the command dict is one object
refilled every tick and never carries an earlier tick's value; a phase that cannot apply to the rig
does not run; the supervisor still judges every tick; the histogram is a plain array giving the
same figures as the numpy one it replaced.
"""
from __future__ import annotations

import dataclasses
import math
import random
from array import array
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hil.config.load import load_config
from hil.config.model import RigConfig
from hil.launch import run
from hil.runtime.axes import ForceAxis
from hil.runtime.clock import HIST_BINS, TickHistogram
from hil.runtime.devices import RigDevices
from hil.runtime.safety import Supervisor
from rigutil import ROOT, read_mcap, rig


def _lockstep(cfg: RigConfig, path: Path, duration_s: float) -> dict[str, list[dict[str, Any]]]:
    assert run(cfg, lockstep=True, duration_s=duration_s, record_path=str(path), seed=7) == 0
    return read_mcap(path)


def _same(a: float, b: float) -> bool:
    return a == b or (a != a and b != b)


# -- the command dict --------------------------------------------------------------------------------
@pytest.mark.parametrize("rig_name", ["default", "seed000"])
def test_the_axis_command_is_one_dict_holding_only_this_calls_value(rig_name: str) -> None:
    fa = load_config(str(ROOT / "deploy" / "rigs" / f"{rig_name}.toml")).force_axis
    ax = ForceAxis(fa, 0.002)
    first = ax.values(1.0e-3)
    snapshot = dict(first)
    second = ax.values(-2.0e-3)
    assert second is first  # reused, not rebuilt
    key = "torque" if fa.command.interface == "torque" else fa.command.interface
    assert list(second) == [key]  # exactly the command interface: nothing of another tick's shape
    k = fa.transmission_Nm_per_N if key == "torque" else 1.0
    assert second[key] == pytest.approx(-2.0e-3 * k) and snapshot[key] == pytest.approx(1.0e-3 * k)
    assert ax.values(math.nan)[key] != ax.values(math.nan)[key]  # a NaN is passed on, never the last value


def test_every_tick_writes_its_own_command_in_a_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The drive is given, tick by tick, exactly the command the recording shows (no stale value)."""
    sent: list[tuple[int, float]] = []
    original = RigDevices.write

    def spy(self: RigDevices, t: float, name: str, values: dict[str, float]) -> bool:
        if name == "axis":
            sent.append((id(values), values["position"]))
        return original(self, t, name, values)

    monkeypatch.setattr(RigDevices, "write", spy)  # on the class before the run: the loop binds the spy
    tel = _lockstep(rig(), tmp_path / "default.mcap", 1.0)["/telemetry"]
    assert len(sent) == len(tel) > 500
    assert len({i for i, _ in sent}) == 1  # one dict for the whole run
    assert all(_same(v, row["x_cmd"]) for (_, v), row in zip(sent, tel))
    assert len({v for _, v in sent}) > 100  # the command moved: the comparison above means something


# -- phases that cannot apply do not run, the supervisor runs every tick ------------------------------------
def _count_calls(monkeypatch: pytest.MonkeyPatch, cls: type, name: str) -> list[int]:
    calls = [0]
    original = getattr(cls, name)

    def counted(*args: Any, **kwargs: Any) -> Any:
        calls[0] += 1
        return original(*args, **kwargs)

    monkeypatch.setattr(cls, name, counted)
    return calls


def test_a_rig_without_motion_axes_skips_their_phases_and_is_supervised_every_tick(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    writes = _count_calls(monkeypatch, RigDevices, "write_motion")
    reads = _count_calls(monkeypatch, RigDevices, "read_motion")
    judged = _count_calls(monkeypatch, Supervisor, "measured_fault")
    tel = _lockstep(rig(), tmp_path / "default.mcap", 1.0)["/telemetry"]
    assert writes[0] == 0 and reads[0] == 0  # the default rig has no motion axis: the phase is not run
    assert judged[0] == len(tel)  # no fault in this run: the measured state was judged on every tick


def test_a_rig_with_a_motion_axis_runs_its_phases_every_tick(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = load_config(str(ROOT / "deploy" / "rigs" / "seed000.toml"))
    cfg = dataclasses.replace(cfg, telemetry=dataclasses.replace(cfg.telemetry, enabled=False))
    assert cfg.motion_axes
    writes = _count_calls(monkeypatch, RigDevices, "write_motion")
    reads = _count_calls(monkeypatch, RigDevices, "read_motion")
    judged = _count_calls(monkeypatch, Supervisor, "measured_fault")
    tel = _lockstep(cfg, tmp_path / "seed000.mcap", 1.0)["/telemetry"]
    assert writes[0] == reads[0] == judged[0] == len(tel) > 100


# -- the supervisor's every-tick check ---------------------------------------------------------------------
def _reference_measured_fault(sup: Supervisor, f: float, sensor_ok: bool, x: float, x_valid: bool,
                              v: float | None, gap: float, lost: int) -> str | None:
    """The checks one by one, as ``measured_fault`` ran them before it was made lean."""
    reason = sup.force_fault(f) if sensor_ok else None
    if reason is None and x_valid:
        reason = sup.position_fault(x)
    if reason is None and v is not None:
        reason = sup.speed_fault(v)
    if reason is None:
        reason = sup.stall_fault(gap, lost)
    return reason


def test_the_lean_measured_fault_trips_exactly_where_the_single_checks_do() -> None:
    safety = load_config(str(ROOT / "deploy" / "rigs" / "default.toml")).safety
    sup = Supervisor(safety, 0.002)
    lim, lo, hi, stall = safety.max_force_N, safety.x_min_m - safety.position_tolerance_m, \
        safety.x_max_m + safety.position_tolerance_m, safety.max_stall_s
    forces = [0.0, lim, -lim, math.nextafter(lim, math.inf), -math.nextafter(lim, math.inf), math.nan, math.inf]
    positions = [lo, hi, math.nextafter(lo, -math.inf), math.nextafter(hi, math.inf), math.nan, 0.5 * (lo + hi)]
    speeds = [None, 0.0, 1e3, math.nan]
    gaps = [0.002, stall, math.nextafter(stall, math.inf), math.nan]
    tripped = 0
    for f in forces:
        for x in positions:
            for v in speeds:
                for gap in gaps:
                    for sensor_ok in (True, False):
                        for x_valid in (True, False):
                            got = sup.measured_fault(f, sensor_ok, x, x_valid, v, gap, 3)
                            assert got == _reference_measured_fault(sup, f, sensor_ok, x, x_valid, v, gap, 3)
                            tripped += got is not None
    assert tripped > 1000  # the grid does reach every limit


# -- the histogram ----------------------------------------------------------------------------------------
def test_the_histogram_is_a_plain_array_with_the_numpy_histograms_figures() -> None:
    rng = random.Random(18)
    values = [rng.lognormvariate(3.0, 1.2) for _ in range(30_000)] + [-5.0, 0.0, 0.999, 1.0, 19_999.5, 25_000.0, 1e9]
    h = TickHistogram()
    for v in values:
        h.add(v)
    assert isinstance(h.counts, array) and h.counts.itemsize == 8  # not a numpy array: its item access is slow
    ref = np.zeros(HIST_BINS, dtype=np.int64)
    for v in values:
        ref[min(max(int(v), 0), HIST_BINS - 1)] += 1
    assert list(h.counts) == ref.tolist()
    c, top = np.cumsum(ref), max(values)
    expected = {}
    for key, q in (("p50", 0.5), ("p99", 0.99), ("p999", 0.999)):
        i = int(np.searchsorted(c, q * len(values), side="left"))
        expected[key] = min(i + 1.0, top) if i < HIST_BINS - 1 else top
    assert h.summary() == {**expected, "max": top}
