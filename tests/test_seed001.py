"""Seed 001's writing rig: a KWR75 and three CSP drives over EtherCAT, the raw wrench to the controller.

The rig file loads with its plant, both controllers and two motion axes; one stroke in lockstep
with the method (and with the baseline) tracks fd on the tilted board while the pen follows the
board's slope; the raw reading carries the tool's weight; the board's height and slope agree; bad
scenario keys are config errors naming the key.
"""
from __future__ import annotations

import dataclasses
import io
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hil.config.load import parse_config
from hil.config.model import RigConfig
from hil.launch import EXIT_OK, run
from rigutil import ROOT, assert_config_errors, mcap_finished, read_mcap
from sim_devices.plants.board import G0_MPS2, BoardSurface
from sim_devices.worlds.writing_board import WAVES

RIG = ROOT / "deploy" / "rigs" / "seed001.toml"
#: one stroke: touch down and settle (0-1.5 s), 20 mm along +u at 10 mm/s (1.5-3.5 s), pen up
STROKE = (1.5, 3.5)
STROKE_M = 0.02


def _dict() -> dict[str, Any]:
    return tomllib.loads(RIG.read_text())


def _one_stroke(d: dict[str, Any]) -> dict[str, Any]:
    times = [0.0, *STROKE]
    d["axes"]["u"]["path"] = {"shape": "points", "times_s": times, "points_m": [0.0, 0.0, STROKE_M]}
    d["axes"]["v"]["path"] = {"shape": "points", "times_s": times, "points_m": [0.0, 0.0, 0.0]}
    d["task"]["force"] = [{"t_s": 0.0, "fd_N": 4.0, "ramp_s": 0.5}, {"t_s": STROKE[1], "fd_N": 0.0, "hold_s": 0.3}]
    return d


def _cfg(d: dict[str, Any], controller: str | None = None) -> RigConfig:
    cfg = parse_config(d, str(RIG))
    if controller is not None:
        cfg = cfg.with_controller(controller)
    return dataclasses.replace(cfg, telemetry=dataclasses.replace(cfg.telemetry, enabled=False))


@pytest.fixture(scope="module")
def stroke_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[int, str, dict[str, np.ndarray]]]:
    """One stroke with each controller: (exit status, output, telemetry columns with task time ``tt``)."""
    tmp = tmp_path_factory.mktemp("seed001")
    out: dict[str, tuple[int, str, dict[str, np.ndarray]]] = {}
    for c in ("adaptive_kalman", "impedance"):
        path = tmp / f"{c}.mcap"
        text = io.StringIO()
        status = run(_cfg(_one_stroke(_dict()), c), lockstep=True, record_path=str(path), out=text)
        assert mcap_finished(path)
        rec = read_mcap(path)
        tel = rec["/telemetry"]
        keys = ("t", "f", "fd", "f_true", "x", "u_m", "v_m", "mode", *(("f_hat_N",) if c == "adaptive_kalman" else ()))
        cols = {k: np.array([r[k] for r in tel], dtype=float) for k in keys}
        t0 = next(e["t"] for e in rec["/event"] if e["kind"] == "mode" and e["mode"] == "approach")
        cols["tt"] = cols["t"] - t0
        out[c] = (status, text.getvalue(), cols)
    return out


def test_the_rig_loads_with_its_plant_controllers_and_motion_axes() -> None:
    cfg = _cfg(_dict())
    assert cfg.scenario["plant"] == "writing_board" and cfg.rate_hz == 1000.0
    assert set(cfg.controllers) == {"adaptive_kalman", "impedance", "fixed_reference"} and cfg.controller == "adaptive_kalman"
    # issue 19: the paper's own baseline (eqs. 17-23) is what the ratio is taken against
    assert cfg.bench is not None and cfg.bench.ratio_baseline == "fixed_reference" and cfg.bench.baseline == "impedance"
    fr = cfg.controllers["fixed_reference"].params
    assert (fr["m"], fr["b"], fr["k"]) == (1.0, 1000.0, 2.0e4)  # the method's own eq. 17 impedance
    assert fr["surface_m"] == cfg.scenario["start_gap_m"] and fr["stiffness_N_per_m"] == cfg.scenario["stiffness_N_per_m"]
    assert [m.name for m in cfg.motion_axes] == ["u", "v"]
    # no tare: the runtime removes the scenario's tool weight (gravity_N) for the supervisor, the contact logic
    # and the baseline; the method takes the raw reading and removes the same weight itself (eqs. 2-3)
    ak, imp = cfg.controllers["adaptive_kalman"].params, cfg.controllers["impedance"].params
    weight = cfg.scenario["tool_mass_kg"] * G0_MPS2 * math.cos(cfg.scenario["axis_tilt_rad"])
    assert not cfg.force_axis.tare and cfg.force_axis.gravity_N == pytest.approx(-weight, abs=1e-5)
    assert ak["tool_mass_kg"] == cfg.scenario["tool_mass_kg"] and ak["axis_tilt_rad"] == cfg.scenario["axis_tilt_rad"]
    assert cfg.controllers["adaptive_kalman"].tool_weight_N == pytest.approx(weight)
    assert cfg.controllers["impedance"].tool_weight_N == 0.0
    assert (imp["m"], imp["b"], imp["k"]) == (ak["m"], ak["b"], 0.0)
    # the two motion paths share their times (they move together) and end with the task
    u, v = (m.path for m in cfg.motion_axes)
    assert u.times_s == v.times_s and u.end_s == pytest.approx(cfg.task.force[-1].t_s)
    assert cfg.bench is not None and (cfg.bench.method, cfg.bench.baseline) == ("adaptive_kalman", "impedance")


def test_the_method_tracks_fd_on_the_tilted_board_and_the_pen_follows_its_slope(stroke_runs) -> None:
    status, text, c = stroke_runs["adaptive_kalman"]
    assert status == EXIT_OK, text
    tt, ft, fd = c["tt"], c["f_true"], c["fd"]
    w = (tt >= STROKE[0] + 0.5) & (tt < STROKE[1])
    err = ft[w] - fd[w]
    assert np.all(fd[w] == 4.0) and ft[w].min() > 2.5  # pressed the whole stroke
    # measured (seed 1): mean -0.31 N (the type-1 error v_s / a1 = 0.26 N of the 3 degree tilt, plus the
    # warp's slope), rms 0.41 N, max 1.03 N, least f_true 2.98 N
    assert -0.45 < err.mean() < -0.1 and np.sqrt(np.mean(err**2)) < 0.6 and np.abs(err).max() < 1.5
    # the pen went 20 mm along u and followed the board down its slope: tan(3 deg) * 20 mm = 1.05 mm
    sc = _dict()["scenario"]
    board = BoardSurface(sc["start_gap_m"], sc["tilt_u_rad"], sc["tilt_v_rad"], WAVES)
    i0, i1 = np.nonzero(w)[0][[0, -1]]
    assert c["u_m"][i1] == pytest.approx(STROKE_M, abs=2e-4) and abs(c["v_m"][i1]) < 1e-6
    drop = board.x_m(c["u_m"][i1], 0.0) - board.x_m(c["u_m"][i0], 0.0)
    assert drop > 0.8e-3
    assert c["x"][i1] - c["x"][i0] == pytest.approx(drop, abs=0.05e-3)  # 4 N / 3e4 N/m changes by far less
    # the task's end: the pen is lifted off the board
    assert c["mode"][-1] == 4.0 and ft[-1] == 0.0


def test_the_weight_is_removed_once_for_each_controller(stroke_runs) -> None:
    for name in ("adaptive_kalman", "impedance"):
        _status, _text, c = stroke_runs[name]
        w = (c["tt"] >= 1.0) & (c["tt"] < STROKE[1]) & (c["f_true"] > 0.0)
        # the recorded (and supervised) force is the contact force: gravity_N put the weight back;
        # the noise's mean over 2500 samples is ~0.014 N
        assert np.mean(c["f"][w] - c["f_true"][w]) == pytest.approx(0.0, abs=0.06)
        free = c["tt"] < 0.2  # the approach in free space: no contact, no weight left in the force
        assert np.mean(c["f"][free]) == pytest.approx(0.0, abs=0.15) and np.all(c["f_true"][free] == 0.0)
    # the method was given the raw reading (contact force minus 1.96 N) and its filter's eq. 11 D g term
    # put the weight back: its estimate is the contact force, not the contact force plus the weight again
    _status, _text, c = stroke_runs["adaptive_kalman"]
    w = (c["tt"] >= 1.0) & (c["tt"] < STROKE[1]) & (c["f_true"] > 0.0)
    assert np.mean(c["f_hat_N"][w] - c["f_true"][w]) == pytest.approx(0.0, abs=0.1)


def test_both_controllers_press_fd_not_fd_plus_weight_on_the_still_board(stroke_runs) -> None:
    for name in ("adaptive_kalman", "impedance"):
        status, text, c = stroke_runs[name]
        assert status == EXIT_OK, text
        w = (c["tt"] >= 1.0) & (c["tt"] < STROKE[0])  # settled, before the stroke moves the pen
        # measured: method 3.99 N, baseline 3.98 N (a baseline given the raw reading would press 5.94 N)
        assert np.mean(c["f_true"][w]) == pytest.approx(4.0, abs=0.2)


def test_board_slope_is_the_derivative_of_its_height() -> None:
    board = BoardSurface(1e-3, 0.0524, -0.0349, WAVES)
    assert board.x_m(0.0, 0.0) == pytest.approx(1e-3, abs=1e-15)  # the start gap, exactly
    h = 1e-7
    for u, v in [(0.0, 0.0), (0.013, -0.027), (-0.004, -0.044)]:
        gu, gv = board.gradient(u, v)
        assert gu == pytest.approx((board.x_m(u + h, v) - board.x_m(u - h, v)) / (2 * h), rel=1e-6)
        assert gv == pytest.approx((board.x_m(u, v + h) - board.x_m(u, v - h)) / (2 * h), rel=1e-6)
    flat = BoardSurface(0.0, 0.0524, -0.0349, ())
    assert flat.x_m(0.02, -0.01) == pytest.approx(math.tan(0.0524) * 0.02 + math.tan(-0.0349) * -0.01)


def _set(path: str, value: Any):
    def mutate(d: dict[str, Any]) -> None:
        *parents, last = path.split(".")
        t = d
        for p in parents:
            t = t[p]
        t[last] = value
    return mutate


def _drop_v(d: dict[str, Any]) -> None:
    del d["axes"]["v"], d["devices"]["v"]


def test_bad_scenario_keys_are_config_errors_naming_the_key() -> None:
    assert_config_errors(RIG, [
        (_set("scenario.bogus", 1.0), "scenario.bogus", "unknown key for plant 'writing_board'"),
        (_set("scenario.tilt_u_rad", 0.5), "scenario.tilt_u_rad", "[-0.35, 0.35]"),
        (_set("scenario.noise_std_N", "big"), "scenario.noise_std_N", "a number"),
        (_set("scenario.waves", 3), "scenario.waves", "a list of"),
        (_set("scenario.waves", [{"amplitude_m": 1e-4, "wavelength_m": 0.1, "height_m": 1.0}]),
         "scenario.waves.0.height_m", "unknown key"),
        (_set("scenario.waves", [{"amplitude_m": 1e-4, "wavelength_m": 0.1}, {"amplitude_m": 1e-4}]),
         "scenario.waves.1.wavelength_m", "required"),
        (_set("scenario.axis", {"bandwidth_hz": 30.0, "gain": 2.0}), "scenario.axis.gain", "unknown key"),
        (_set("scenario.axis", {"delay_s": 0.5}), "scenario.axis.delay_s", "[0, 0.1]"),
        (_drop_v, "scenario.plant", "two motion axes named u and v"),
        (lambda d: d["devices"].update(w=dict(d["devices"]["v"], url="sim://ethercat/w")), "scenario.plant",
         "device w has no part in this plant"),
        (_set("scenario.faults", {"inject": ["w:fault@1"]}), "scenario", "no device 'w'"),
    ])


def test_a_controller_removing_the_weight_itself_needs_the_rig_to_hand_it_the_weight() -> None:
    def ax(**kw: Any) -> Any:
        return lambda d: d["axes"]["force"].update(kw)

    assert_config_errors(RIG, [
        # a tare removes the weight already: the method's eqs. 2-3 would remove it twice
        (ax(tare=True, gravity_N=0.0), "axes.force.tare", "removes the tool's weight (1.96133 N)"),
        # no gravity_N: the supervisor and the contact flag would judge the contact force minus the weight
        (ax(gravity_N=0.0), "axes.force.gravity_N", "expected -1.96133 N"),
        (ax(gravity_N=-2.5), "axes.force.gravity_N", "minus the tool weight controllers.adaptive_kalman removes"),
    ])


def test_the_board_takes_u_and_v_by_axis_name_not_by_order() -> None:
    from hil.config.binding import binding
    from sim_devices.worlds.writing_board import board_devices

    d = _dict()
    axes = d["axes"]
    d["axes"] = {"force": axes["force"], "v": axes["v"], "u": axes["u"]}  # [axes.v] written first
    assert board_devices(binding(_cfg(d))) == ("u", "v")
    d["axes"]["u"]["command"], d["axes"]["v"]["command"] = "v/position", "u/position"  # the drives swapped
    d["axes"]["u"]["path"], d["axes"]["v"]["path"] = axes["u"]["path"], axes["v"]["path"]
    assert board_devices(binding(_cfg(d))) == ("v", "u")
