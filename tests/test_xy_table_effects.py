"""Seed 000's x-y table: the force axis's smoothed Coulomb friction, torque ripple, actuator lag and
backlash as world keys (the rig format could not express them; the paper names backlash).

Each key: its error on a bad value, and its effect on a known case, on the motor model the drive
twin steps (``sim_devices.plants.dc_motor``) and through the world the rig builds.
"""
from __future__ import annotations

import dataclasses
import io
import math
import tomllib
from pathlib import Path
from typing import Any

import pytest

from hil.config.binding import scenario_for_run
from hil.config.load import parse_config
from hil.launch import EXIT_OK, run
from rigutil import ROOT, assert_config_errors, mcap_finished, read_mcap
from sim_devices.plants.dc_motor import DcMotorAxis
from sim_devices.worlds.registry import make_world

WOOD = ROOT / "deploy" / "rigs" / "seed000.toml"
AXIS = dict(motor_inertia_kgm2=8.0e-6, load_mass_kg=20.0, viscous_Nms_per_rad=0.0, coulomb_Nm=0.0, gear_ratio=10.0,
            pulley_radius_m=0.0127)


def _omega_after(axis: DcMotorAxis, torque_Nm: float, t_s: float, dt_s: float = 1e-5) -> float:
    for _ in range(round(t_s / dt_s)):
        axis.step(torque_Nm, 0.0, dt_s)
    return axis.omega_rad_per_s


def test_the_torque_lag_is_first_order() -> None:
    """A torque step through a lag tau: omega(t) = (T / J)(t - tau (1 - exp(-t / tau)))."""
    tau, t, torque = 0.005, 0.01, 0.1
    lagged = DcMotorAxis(**AXIS)
    lagged.set_drive_imperfections(torque_lag_s=tau)
    rigid = DcMotorAxis(**AXIS)
    expected = torque / lagged.inertia_kgm2 * (t - tau * (1.0 - math.exp(-t / tau)))
    assert _omega_after(lagged, torque, t) == pytest.approx(expected, rel=2e-3)
    assert _omega_after(rigid, torque, t) == pytest.approx(torque / rigid.inertia_kgm2 * t, rel=1e-6)


def test_the_torque_ripple_scales_the_torque_with_the_motor_angle() -> None:
    axis = DcMotorAxis(**AXIS)
    axis.set_drive_imperfections(torque_ripple_fraction=0.1, ripple_cycles_per_rev=4.0)
    axis.theta_rad = math.pi / 8  # sin(4 theta) = 1: the ripple's peak
    axis.step(0.1, 0.0, 1e-6)
    assert axis.omega_rad_per_s == pytest.approx(1.1 * 0.1 / axis.inertia_kgm2 * 1e-6, rel=1e-4)


def test_a_backlash_set_on_a_built_axis_lets_the_motor_turn_before_the_carriage_moves() -> None:
    axis = DcMotorAxis(**AXIS)
    axis.set_transmission(backlash_m=1e-3, belt_stiffness_N_per_m=2e5)
    for _ in range(2000):  # 20 ms of a small torque: the motor crosses half the gap, the carriage waits
        axis.step(0.02, 0.0, 1e-5)
        if axis.position_m >= 0.4e-3:
            break
    assert axis.position_m >= 0.4e-3 and axis.load_position_m == 0.0 and axis.belt_force_N() == 0.0
    with pytest.raises(ValueError, match="at rest"):
        axis.set_transmission(backlash_m=None)


def test_bad_drive_imperfections_are_refused() -> None:
    axis = DcMotorAxis(**AXIS)
    with pytest.raises(ValueError, match="torque_ripple_fraction"):
        axis.set_drive_imperfections(torque_ripple_fraction=1.0, ripple_cycles_per_rev=2.0)
    with pytest.raises(ValueError, match="ripple_cycles_per_rev"):
        axis.set_drive_imperfections(torque_ripple_fraction=0.05)
    with pytest.raises(ValueError, match="torque_lag_s"):
        axis.set_drive_imperfections(torque_lag_s=-1.0)


def _dict(**scenario: Any) -> dict[str, Any]:
    d = tomllib.loads(WOOD.read_text())
    d["scenario"].update(scenario)
    return d


def test_the_world_gives_the_force_drive_the_scenario_effects() -> None:
    cfg = parse_config(_dict(coulomb_smoothing_m_per_s=0.002, torque_ripple_fraction=0.05, ripple_cycles_per_rev=12.0,
                             torque_lag_s=0.002, backlash_m=2e-4, belt_stiffness_N_per_m=1e5), str(WOOD))
    world = make_world(scenario_for_run(cfg))
    try:
        x, y = world.x.motor, world.y.motor
        assert x.backlash_m == 2e-4 and x.belt_stiffness_N_per_m == 1e5
        assert x.coulomb_smoothing_rad_per_s == pytest.approx(0.002 * 10.0 / 0.0127)
        assert (x.torque_ripple_fraction, x.ripple_cycles_per_rev, x.torque_lag_s) == (0.05, 12.0, 0.002)
        # the feed keeps the rigid, stiction, ideal drive
        assert y.backlash_m is None and y.coulomb_smoothing_rad_per_s is None and y.torque_lag_s == 0.0
        assert world.state()["tool_x_m"] == world.state()["x_m"]  # at rest, the carriage where the motor is
    finally:
        world.close()
    plain = make_world(scenario_for_run(parse_config(_dict(), str(WOOD))))
    try:
        m = plain.x.motor
        assert m.backlash_m is None and m.coulomb_smoothing_rad_per_s is None and not m._imperfect
    finally:
        plain.close()


def test_bad_world_effect_keys_are_refused_naming_the_key() -> None:
    def set_(**kw: Any):
        return lambda d: d["scenario"].update(kw)

    assert_config_errors(WOOD, [
        (set_(torque_ripple_fraction=0.7), "scenario.torque_ripple_fraction", "0.5"),
        (set_(torque_ripple_fraction=0.05), "scenario.ripple_cycles_per_rev", "ripple periods per motor revolution"),
        (set_(belt_stiffness_N_per_m=1e5), "scenario.belt_stiffness_N_per_m", "backlash_m"),
        (set_(backlash_m=-1e-3), "scenario.backlash_m", "expected"),
        (set_(torque_lag_s=1.0), "scenario.torque_lag_s", "expected"),
        (set_(coulomb_smoothing_m_per_s=0.0), "scenario.coulomb_smoothing_m_per_s", "expected"),
    ])


def test_a_backlash_changes_the_baseline_run_on_wood(tmp_path: Path) -> None:
    """A short lockstep run of the baseline with and without a 0.5 mm belt backlash: both finish, and
    the encoder (motor side) sits further into the sheet with the gap than without it."""

    def final_x(name: str, **scenario: Any) -> float:
        d = _dict(**scenario)
        d["axes"]["feed"]["path"] = {"shape": "line", "speed_m_per_s": 0.025, "length_m": 0.01, "start_s": 1.5,
                                     "accel_m_per_s2": 0.1}
        d["task"]["force"][0]["hold_s"] = 2.5
        cfg = parse_config(d, str(WOOD)).with_controller("baseline")
        cfg = dataclasses.replace(cfg, telemetry=dataclasses.replace(cfg.telemetry, enabled=False))
        path = tmp_path / f"{name}.mcap"
        status = run(cfg, lockstep=True, record_path=str(path), out=io.StringIO())
        assert status == EXIT_OK and mcap_finished(path)
        pressed = [r["x"] for r in read_mcap(path)["/telemetry"] if r["f_true"] > 3.0]
        return sorted(pressed[-100:])[50]  # the median of the last second pressed on the sheet

    rigid = final_x("rigid")
    gap = final_x("gap", backlash_m=5e-4)
    # pushing, the motor side leads the carriage by half the gap plus the belt's stretch under ~5 N
    assert gap - rigid == pytest.approx(2.5e-4 + 5.0 / 2e5, abs=1e-4)
