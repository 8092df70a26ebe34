"""Seed 004's rig: a CSP force axis with a KWR75 pressing on a target that a second CSP drive moves.

In lockstep: both controllers (the paper's eqs. 7-8 and the k = 0 impedance baseline) keep contact
with the receding ramp and the sine; the method's error on the ramp is below the baseline's, and its
steady part is the law's own ``lambda v / k_d`` (the baseline's ``b v``), read from the recordings;
the contact force is the target's spring on the target drive's *measured* position; a fault of the
target drive ends in the safe state. The scenario's and the binding's config errors name the key.

Figures measured when this was written (``hil bench`` on the rig as committed: 10 mm/s for 20 mm,
1e4 N/m): steady ``fd - f_true`` 0.501 N (method, predicted 0.5 N) and 3.001 N (baseline, predicted
3.0 N); max / RMS error in the bench's window 2.64 / 0.44 N against 3.06 / 1.80 N (ramp) and
1.64 / 0.33 N against 1.90 / 1.13 N (sine). The tests run shorter paths (10 mm, one sine cycle).
"""
from __future__ import annotations

import dataclasses
import io
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hil.benchmark.metrics import row_figures
from hil.config.load import load_config, parse_config
from hil.config.model import RigConfig
from hil.tools.recording import Recording, read_recording
from hil.launch import EXIT_FAULT, EXIT_OK, run
from rigutil import ROOT, assert_config_errors
from sim_devices.faults import parse_fault
from sim_devices.worlds.moving_target import TargetScenario

RIG = ROOT / "deploy" / "rigs" / "seed004.toml"
PERIOD_S = 1e-3
#: the target's speed on the ramp, m/s, and where its constant-speed part is (task time, s)
RAMP_V = 0.01
RAMP = {"shape": "line", "speed_m_per_s": RAMP_V, "length_m": 0.01, "start_s": 2.0}
#: one cycle of the bench's sine, ending 0.5 s before the task
SINE = {"shape": "sine", "amplitude_m": 0.002, "period_s": 2.0, "cycles": 1, "start_s": 1.5}


def _dict() -> dict[str, Any]:
    return tomllib.loads(RIG.read_text())


def _cfg(path_table: dict[str, Any], controller: str) -> RigConfig:
    """The rig on a short path, the task ending 1 s after it (the retract from there is short too)."""
    d = _dict()
    d["axes"]["target"]["path"] = dict(path_table)
    d["task"]["force"][0]["hold_s"] = 3.5  # ramp 0.5 s + hold: the task ends at 4 s, the paths by 3.5 s
    cfg = parse_config(d, str(RIG)).with_controller(controller)
    return dataclasses.replace(cfg, telemetry=dataclasses.replace(cfg.telemetry, enabled=False))


def _run(tmp: Path, cfg: RigConfig, name: str, **kw: Any) -> tuple[int, str, Recording]:
    path = tmp / f"{name}.mcap"
    out = io.StringIO()
    status = run(cfg, lockstep=True, record_path=str(path), out=out, **kw)
    return status, out.getvalue(), read_recording(path)


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[str, str], tuple[int, str, Recording]]:
    tmp = tmp_path_factory.mktemp("seed004")
    return {(p, c): _run(tmp, _cfg(table, c), f"{p}-{c}")
            for p, table in (("ramp", RAMP), ("sine", SINE)) for c in ("moving_target", "impedance")}


def _modes(rec: Recording) -> list[tuple[str, str]]:
    return [(e["mode"], e["why"]) for e in rec.events if e["kind"] == "mode"]


def _task_t0(rec: Recording) -> float:
    return next(e["t"] for e in rec.events if e["kind"] == "mode" and e["mode"] == "approach")


def test_the_rig_loads_and_checks() -> None:
    cfg = load_config(RIG)
    assert cfg.rate_hz == 1000 and cfg.scenario["plant"] == "moving_target"
    assert [m.name for m in cfg.motion_axes] == ["target"] and cfg.motion_axes[0].command.device == "target"
    assert {n: d.kind for n, d in cfg.devices.items()} == {"ft": "kwr75", "axis": "ethercat", "target": "ethercat"}
    mt, imp = cfg.controllers["moving_target"].params, cfg.controllers["impedance"].params
    assert imp == {"m": mt["m"], "b": mt["b"], "k": 0.0}  # the k = 0 baseline with the method's m, b
    sc = cfg.checked_scenario  # checked once by the config, kept for the rig
    assert isinstance(sc, TargetScenario) and sc.binding.feed == "target" and sc.binding.drive == "axis"
    b = cfg.bench
    assert b is not None and (b.method, b.baseline) == ("moving_target", "impedance") and not b.paper
    names = [s.name for s in b.scenarios()]
    assert names == ["sine", "ramp", "fast"]
    for s in b.scenarios():  # each is what hil run --set would run
        path = load_config(RIG, list(s.sets)).motion_axes[0].path
        assert path.shape == {"sine": "sine", "ramp": "line", "fast": "sum"}[s.name]
    assert load_config(RIG, list(b.scenarios()[1].sets)).motion_axes == cfg.motion_axes  # the rig's own path is the ramp


@pytest.mark.parametrize("shape", ["ramp", "sine"])
@pytest.mark.parametrize("controller", ["moving_target", "impedance"])
def test_both_controllers_keep_contact_with_the_moving_target(runs, shape: str, controller: str) -> None:
    status, text, rec = runs[(shape, controller)]
    assert status == EXIT_OK, text
    assert _modes(rec) == [("approach", "sensor zeroed"), ("contact", "contact made"), ("retract", "task done"),
                           ("stopped", "retracted")]
    t_done = next(e["t"] for e in rec.events if e["kind"] == "mode" and e["why"] == "task done")
    assert all(e["t"] > t_done for e in rec.events if e["kind"] == "contact_lost")  # only in the retract
    c = rec.columns
    fig = row_figures(c, settle_s=1.0, transient_s=1.4)
    assert fig.contact_losses == 0 and fig.window_s > 2.0
    # the target drive followed its path (measured), and the tool followed the target
    t0 = _task_t0(rec)
    i_end = int(np.searchsorted(c["t"], t0 + 3.9))
    assert c["target_m"][i_end] == pytest.approx(0.01 if shape == "ramp" else 0.0, abs=1e-5)
    assert np.max(c["target_m"]) == pytest.approx(0.01 if shape == "ramp" else 0.002, abs=5e-5)
    assert np.min(c["target_m"]) == pytest.approx(0.0 if shape == "ramp" else -0.002, abs=5e-5)


@pytest.mark.parametrize("shape", ["ramp", "sine"])
def test_the_contact_is_the_targets_spring_on_the_target_drives_measured_position(runs, shape: str) -> None:
    _status, _text, rec = runs[(shape, "moving_target")]
    c = rec.columns
    sc = _dict()["scenario"]
    touching = (c["contact"] > 0.5) & (c["mode"] == 2)
    spring = sc["stiffness_N_per_m"] * (c["x"] - c["target_m"] - sc["start_gap_m"])
    # both positions are the drives' encoders (0.1 µm counts: 1 mN at 1e4 N/m)
    assert np.max(np.abs(c["f_true"][touching] - spring[touching])) < 5e-3


def test_the_method_beats_the_baseline_on_the_ramp_and_its_steady_error_is_lambda_v_over_kd(runs) -> None:
    cfg = load_config(RIG)
    mt = cfg.controllers["moving_target"].params
    figs, steady = {}, {}
    for c in ("moving_target", "impedance"):
        _status, _text, rec = runs[("ramp", c)]
        col = rec.columns
        figs[c] = row_figures(col, settle_s=1.0, transient_s=1.4)
        t0 = _task_t0(rec)
        # the constant-speed part, 0.3 s after the target starts (eq. 8's reference settles in ~50 ms)
        w = (col["t"] >= t0 + 2.3) & (col["t"] < t0 + 3.0)
        steady[c] = float(np.mean(col["fd"][w] - col["f_true"][w]))
    assert figs["moving_target"].max_err_N < figs["impedance"].max_err_N
    assert figs["moving_target"].rms_err_N < 0.5 * figs["impedance"].rms_err_N
    # the controller docstring's prediction eps = lambda v / k_d; the k = 0 baseline's b v
    assert steady["moving_target"] == pytest.approx(PERIOD_S * RAMP_V / mt["kd_m_per_N"], abs=0.02)
    assert steady["impedance"] == pytest.approx(mt["b"] * RAMP_V, abs=0.05)


def test_the_method_beats_the_baseline_on_the_sine(runs) -> None:
    rms = {c: row_figures(runs[("sine", c)][2].columns, settle_s=1.0, transient_s=1.4).rms_err_N
           for c in ("moving_target", "impedance")}
    assert rms["moving_target"] < 0.5 * rms["impedance"]


def test_a_fault_of_the_target_drive_ends_in_the_safe_state(tmp_path: Path) -> None:
    at_s = 2.7  # world time: the target is receding
    status, text, rec = _run(tmp_path, _cfg(RAMP, "moving_target"), "fault", duration_s=4.0,
                             faults=(parse_fault(f"target:fault=0x2310@{at_s}"),))
    assert status == EXIT_FAULT, text
    (inj,) = [e for e in rec.events if e["kind"] == "fault_injected"]
    (fault,) = [e for e in rec.events if e["kind"] == "fault"]
    assert fault["device"] == "target" and 0.0 <= fault["t"] - inj["t"] <= 0.01
    c = rec.columns
    after = c["t"] > fault["t"]
    assert np.isnan(c["target_m"][after]).all()  # the faulted drive is given up: no more readings or commands
    assert ("fault", fault["reason"]) in _modes(rec)
    assert c["f_true"][-1] == 0.0 and c["x"][-1] < c["x"][~after][-1] - 0.004  # the force axis retracted off it


def test_config_errors_of_the_rig() -> None:
    csp402 = {"kind": "cia402", "url": "sim://cia402/target", "mode": "csp", "sync_period_s": 0.001}

    def drop_target_axis(d: dict[str, Any]) -> None:
        del d["axes"]["target"]
        d["bench"].pop("variants")  # they move the target axis

    def drop_target(d: dict[str, Any]) -> None:
        drop_target_axis(d)
        del d["devices"]["target"]

    cases = [
        (lambda d: d["scenario"].update(target_speed_m_per_s=0.01), "scenario.target_speed_m_per_s",
         "unknown key for plant 'moving_target'"),
        (lambda d: d["scenario"]["target_axis"].update(bandwidth=30.0), "scenario.target_axis.bandwidth", "unknown key"),
        (lambda d: d["scenario"]["axis"].update(delay_s=0.5), "scenario.axis.delay_s", "a number in [0, 0.1]"),
        (lambda d: d["scenario"].update(start_gap_m=-0.001), "scenario.start_gap_m", "a number in [0, 0.1]"),
        # no target drive: the axis without its device, the device without its axis, neither
        (lambda d: d["devices"].pop("target"), "axes.target.command", "a device of this rig"),
        (drop_target_axis, "scenario.plant", "expected a motion axis on the target's drive"),
        (drop_target, "scenario.plant", "expected a motion axis on the target's drive"),
        # a target drive that is not a CSP EtherCAT slave
        (lambda d: d["devices"].update(target={**csp402, "mode": "cst"}), "axes.target.command",
         "a command interface of target (a cia402 with these settings has torque)"),
        (lambda d: d["devices"].update(target=csp402), "scenario.plant",
         "expected the target's motion axis on an ethercat drive in CSP (device target is a cia402)"),
        (lambda d: d["devices"].update(axis={**csp402, "url": "sim://cia402/axis"}), "scenario.plant",
         "expected the force axis commanding an ethercat drive (CSP; device axis is a cia402)"),
    ]
    assert_config_errors(RIG, cases)


def test_the_papers_fixed_reference_baseline_cannot_follow_the_target(runs, tmp_path: Path) -> None:
    """Issue 19: the bench compared eq. 8 with a k = 0 impedance only; the paper argues it against
    eq. 7 with a fixed x_r (Sec. II). On the 10 mm ramp the fixed reference's force falls by
    k k_e delta / (k + k_e) as the target recedes, and the contact is lost; on the sine it stays on
    with an error that follows the target's position, larger than the method's."""
    cfg = load_config(RIG)
    assert cfg.bench is not None and cfg.bench.ratio_baseline == "fixed_reference"
    fr = cfg.controllers["fixed_reference"].params
    mt = cfg.controllers["moving_target"].params
    assert (fr["m"], fr["b"], fr["k"]) == (mt["m"], mt["b"], mt["k"])
    ramp = _run(tmp_path, _cfg(RAMP, "fixed_reference"), "ramp-fixed")
    assert ramp[0] == EXIT_FAULT and "contact lost" in ramp[1]
    assert runs[("ramp", "moving_target")][0] == EXIT_OK
    sine = _run(tmp_path, _cfg(SINE, "fixed_reference"), "sine-fixed")
    assert sine[0] == EXIT_OK

    def err(rec: Recording) -> float:
        c = rec.columns
        t = c["t"] - _task_t0(rec)
        w = (t > 1.5) & (t < 3.5)
        return float(np.max(np.abs(c["f_true"][w] - c["fd"][w])))

    k, k_e, amp = fr["k"], cfg.scenario["stiffness_N_per_m"], SINE["amplitude_m"]
    assert err(sine[2]) > 0.5 * k * k_e * amp / (k + k_e)  # the quasi-static 1.8 N, less the impedance's lag
    assert err(sine[2]) > err(runs[("sine", "moving_target")][2])
