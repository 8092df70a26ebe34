"""Issue 17, High 3-5 and Medium 8, 11, 14, 15: the force limit held by command, by the task and in the
retract; the tare only in free space; switching only to the rig's own controllers; validity from
freshness; the force axis's own position; reset_fault while the cause persists; a device clock
that fails.

Lockstep runs of the shipped rigs through their real drivers and twins; each test asserts the
opposite of what the issue observed.
"""
from __future__ import annotations

import dataclasses
import io
import math
import tomllib
from pathlib import Path
from typing import Any

import pytest

import hil.launch
from hil.config.load import parse_config
from hil.config.model import RigConfig
from hil.errors import ConfigError
from hil.launch import EXIT_FAULT, EXIT_OK, run
from hil.runtime.clock_device import DeviceClock
from hil.runtime.escalation import ESCALATE_TICKS
from hil.wire.schema import VALID_AXIS
from rigutil import ROOT, read_mcap
from sim_devices.faults import parse_fault

RIGS = ROOT / "deploy" / "rigs"
#: the simulated rigs whose force axis takes position commands (seed 000's are torque axes)
POSITION_RIGS = ["default", "seed001", "seed002", "seed003-serial", "seed003", "seed004"]
#: the issue's bound on the true force: max_force_N plus 5 %
OVER = 1.05


def _dict(name: str) -> dict[str, Any]:
    return tomllib.loads((RIGS / f"{name}.toml").read_text())


def _cfg(d: dict[str, Any], name: str) -> RigConfig:
    cfg = parse_config(d, str(RIGS / f"{name}.toml"))
    return dataclasses.replace(cfg, telemetry=dataclasses.replace(cfg.telemetry, enabled=False))


def _run(tmp_path: Path, cfg: RigConfig, duration_s: float = 3.0, **kw: Any) -> tuple[int, dict]:
    path = tmp_path / f"run-{len(list(tmp_path.iterdir()))}.mcap"
    status = run(cfg, lockstep=True, duration_s=duration_s, record_path=str(path), out=io.StringIO(), **kw)
    return status, read_mcap(path)


def _events(rec: dict, kind: str) -> list[dict]:
    return [e for e in rec.get("/event", []) if e["kind"] == kind]


def _peak(rec: dict) -> float:
    return max(r["f_true"] for r in rec["/telemetry"] if r["f_true"] is not None)


def _task_at(d: dict[str, Any], fd_N: float) -> None:
    for k in ("force", "fd_N", "ramp_s"):
        d["task"].pop(k, None)
    d["task"]["force"] = [{"t_s": 0.0, "fd_N": fd_N, "ramp_s": 0.5, "hold_s": 2.0}]


# -- High 3: fd just below the limit, by command and by the task ----------------------------------------

@pytest.mark.parametrize("name", POSITION_RIGS)
def test_fd_just_below_the_limit_never_presses_past_it(tmp_path: Path, name: str) -> None:
    d = _dict(name)
    cfg = _cfg(d, name)
    lim, top = cfg.safety.max_force_N, cfg.safety.max_force_N - cfg.safety.force_margin_N
    # by command: just below the limit (the 19.5 N on 20 N, 39.9 N on 40 N) is refused, naming the margin;
    # just below what the margin allows, as a step, is accepted and ramped
    script = ((0.9, "set_force", [repr(0.995 * lim), "0"]), (1.0, "set_force", [repr(0.999 * top), "0"]))
    status, rec = _run(tmp_path, cfg, command_script=script)
    refused, accepted = _events(rec, "command")
    assert not refused["accepted"] and "safety.force_margin_N" in refused["reason"], refused
    assert accepted["accepted"], accepted
    assert _peak(rec) <= OVER * lim, (name, _peak(rec), lim)
    # by the task: just below the limit is a config error naming the margin; just below the margin's bound runs
    high = _dict(name)
    _task_at(high, 0.995 * lim)
    with pytest.raises(ConfigError, match=r"task\.fd_N|task\.force\.0\.fd_N") as err:
        _cfg(high, name)
    assert "safety.force_margin_N" in str(err.value)
    ok = _dict(name)
    _task_at(ok, 0.999 * top)
    status, rec = _run(tmp_path, _cfg(ok, name))
    assert _peak(rec) <= OVER * lim, (name, _peak(rec), lim)


def test_the_force_margin_is_checked_at_load() -> None:
    d = _dict("default")
    d["safety"]["force_margin_N"] = 40.0
    with pytest.raises(ConfigError, match=r"safety\.force_margin_N = 40.*below safety\.max_force_N = 40 N"):
        _cfg(d, "default")
    d["safety"]["force_margin_N"] = -1.0
    with pytest.raises(ConfigError, match=r"safety\.force_margin_N"):
        _cfg(d, "default")


def test_the_retract_after_a_trip_starts_from_the_measured_position_and_escalates(tmp_path: Path) -> None:
    """seed001 with the margin all but off: the task's step to 19.9 N trips the limit with the arm moving in.

    Before: the retract stepped back from the command (0.47 mm ahead of the arm), force unsupervised in
    fault: 31.3 N true against 20 N. Now the command is behind the arm at the fault's tick, and a force
    still rising escalates to a quick stop within ticks."""
    d = _dict("seed001")
    d["safety"]["force_margin_N"] = 0.02
    # the task steps fd (a command's step is ramped now: test_fd_just_below_the_limit_never_presses_past_it)
    d["task"]["force"] = [{"t_s": 0.0, "fd_N": 4.0, "ramp_s": 0.5}, {"t_s": 1.0, "fd_N": 19.9, "hold_s": 2.0}]
    status, rec = _run(tmp_path, _cfg(d, "seed001"))
    assert status == EXIT_FAULT
    (fault,) = _events(rec, "fault")
    tel = rec["/telemetry"]
    at = next(r for r in tel if r["mode"] == 5.0)
    assert at["x_cmd"] < at["x"]  # moves away from the measured position at once
    before = [r for r in tel if r["t"] < at["t"]][-1]
    assert at["x_cmd"] < before["x_cmd"] - 0.4e-3  # not one retract step back from the leading command
    (esc,) = _events(rec, "escalated")
    assert esc["action"] == "quick_stop" and esc["t"] - fault["t"] <= ESCALATE_TICKS * 0.001 + 1e-9
    assert tel[-1]["t"] <= esc["t"] + 0.001 + 1e-9  # the run ends there: the drives are disabled
    assert _peak(rec) < 25.0  # 31.3 N before


# -- High 4: the tare only in free space ------------------------------------------------------------------

@pytest.mark.parametrize("section, key, value, fragment", [
    ("axes.force", "tare_max_N", 100.0, "a quarter of safety.max_force_N = 40 N"),
    ("task", "contact_threshold_N", 35.0, "a quarter of safety.max_force_N = 40 N"),
])
def test_tare_and_contact_bounds_against_the_limit(section: str, key: str, value: float, fragment: str) -> None:
    d = _dict("default")
    table = d["axes"]["force"] if section == "axes.force" else d["task"]
    table[key] = value
    with pytest.raises(ConfigError) as err:
        _cfg(d, "default")
    assert err.value.key == f"{section}.{key}" and fragment in str(err.value)


def test_tares_during_the_approach_cannot_absorb_a_contact(tmp_path: Path) -> None:
    """The issue's case with the bounds at their largest: `tare` at 1, 2, 3 and 4 s of the approach."""
    d = _dict("default")
    d["axes"]["force"]["tare_max_N"] = 10.0
    d["task"]["contact_threshold_N"] = 10.0
    script = tuple((float(s), "tare", []) for s in (1, 2, 3, 4))
    status, rec = _run(tmp_path, _cfg(d, "default"), duration_s=5.0, command_script=script)
    tares = _events(rec, "tare")
    assert tares[0]["accepted"] and tares[0]["count"] == 1 and math.isfinite(tares[0]["offset_N"])
    assert all(t["accepted"] for t in tares)  # only the first one ran
    cmds = _events(rec, "command")
    assert [c["accepted"] for c in cmds] == [False] * 4, cmds
    assert all("tare refused" in c["reason"] for c in cmds)
    tel = rec["/telemetry"]
    assert max(abs(r["f_true"] - r["f"]) for r in tel if r["valid"] and r["mode"] in (1.0, 2.0)) < 1.0


def test_a_tare_moving_the_offset_beyond_tare_max_from_the_first_is_refused() -> None:
    from hil.runtime.tare_guard import TareGuard

    d = _dict("default")
    cfg = _cfg(d, "default")
    g = TareGuard(cfg.force_axis, cfg.safety.position_tolerance_m)
    assert g.result_refusal(1.5) is None
    g.accepted(1.5)
    assert g.result_refusal(1.5 + 4.9) is None
    reason = g.result_refusal(1.5 + 5.1)
    assert reason is not None and "from the run's first tare (1.5 N)" in reason and "tare_max_N = 5 N" in reason


# -- High 5: switch_controller only to the rig's own variants, from the measured state -----------------------

def test_switch_controller_only_to_the_rigs_own_variants(tmp_path: Path) -> None:
    script = ((2.0, "switch_controller", ["env_estimation"]), (2.2, "switch_controller", ["impedance"]))
    status, rec = _run(tmp_path, _cfg(_dict("default"), "default"), duration_s=4.0, command_script=script)
    bad, good = _events(rec, "command")
    assert not bad["accepted"] and "not one of this rig's controllers" in bad["reason"]
    assert "impedance, variable_damping" in bad["reason"]
    assert good["accepted"] and status == EXIT_OK
    assert _peak(rec) < 0.5 * 40.0  # env_estimation's defaults drove 18.4 N against fd = 10 N


# -- Medium 8: validity from freshness only --------------------------------------------------------------------

def test_a_silent_position_device_is_not_valid(tmp_path: Path) -> None:
    status, rec = _run(tmp_path, _cfg(_dict("seed003-serial"), "seed003-serial"), duration_s=2.5,
                       faults=(parse_fault("amp:silent@1.0"),))
    after = [r for r in rec["/telemetry"] if r["t"] > 1.0 + 0.05]
    assert after, "the run ended at the fault"
    frozen = [r for r in after if r["x"] == after[0]["x"]]
    assert frozen and not any(int(r["valid"]) & VALID_AXIS for r in frozen)


# -- Medium 11: the force axis's position is its command device's ----------------------------------------------

def test_the_force_axis_position_must_be_its_command_devices() -> None:
    d = _dict("seed004")
    d["axes"]["force"]["position"] = "target/position"
    with pytest.raises(ConfigError) as err:
        _cfg(d, "seed004")
    assert err.value.key == "axes.force.position" and "'axis/position'" in str(err.value)


# -- Medium 14: reset_fault while the cause persists -----------------------------------------------------------

def test_reset_fault_is_refused_while_the_cause_persists(tmp_path: Path) -> None:
    d = _dict("default")
    d["safety"]["actions"] = {"axis": "hold"}
    script = ((2.7, "reset_fault", []), (2.9, "reset_fault", []))
    status, rec = _run(tmp_path, _cfg(d, "default"), duration_s=3.5, command_script=script,
                       faults=(parse_fault("axis:following_error@2.5"),))
    cmds = _events(rec, "command")
    assert [c["accepted"] for c in cmds] == [False, False], cmds
    assert all("the cause persists" in c["reason"] and "axis" in c["reason"] for c in cmds)
    assert len(_events(rec, "fault")) == 1 and not [e for e in _events(rec, "mode") if e["why"] == "fault reset"]


# -- Medium 15: an exception in the device clock's wait --------------------------------------------------------

def test_a_failing_device_clock_ends_in_the_safe_stop(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """seed003's DAQ paces the loop (its sample clock, through the real driver and twin); the DAQ goes away."""
    def device_clock(cfg: RigConfig, rig: Any, lockstep: bool) -> DeviceClock:
        return DeviceClock(cfg.period_s, rig.devices[cfg.clock].sample_clock_waiter())

    monkeypatch.setattr(hil.launch, "clock_for", device_clock)
    status, rec = _run(tmp_path, _cfg(_dict("seed003"), "seed003"), duration_s=1.0, faults=(parse_fault("daq:gone@0.5"),))
    assert status == EXIT_FAULT
    first = _events(rec, "fault")[0]
    assert first["device"] == "daq" and "-201003" in first["reason"], first
    assert _events(rec, "disabled")  # the rig was brought down, the recording finished
