"""Issue 19 (finding 6): a sensor bias that appears after the tare, on every plant, and seed 003's
surface that drifts or moves (``sim_devices.plants.time_effects``, ``sensor_bias`` and
``surface_motion`` scenario keys).

Each key: its error on a bad value, and its effect on a known case. The bias is checked end to end
through three sensor kinds (KWR75 serial frames, JR3 DSP words, the DAQ's analog input): the
controller tracks the measured force, so after the step the true force settles ``step_N`` below
the reference and the measured-minus-true gap is ``step_N``; before it (and without the key) the
gap is the noise's.
"""
from __future__ import annotations

import dataclasses
import io
import statistics
from pathlib import Path
from typing import Any

import pytest

from hil.config.binding import scenario_for_run
from hil.config.load import load_config
from hil.launch import EXIT_OK, run
from rigutil import ROOT, assert_config_errors, mcap_finished, read_mcap
from sim_devices.plants.time_effects import BiasStep, SurfaceMotion
from sim_devices.worlds.registry import make_world

RIGS = ROOT / "deploy" / "rigs"


def test_a_bias_step_ramps_then_holds() -> None:
    b = BiasStep(at_s=1.0, step_N=2.0, ramp_s=0.5)
    assert [b.offset_N(t) for t in (0.5, 1.0, 1.25, 1.5, 9.0)] == [0.0, 0.0, 1.0, 2.0, 2.0]
    assert BiasStep(at_s=1.0, step_N=-0.5).offset_N(1.0) == -0.5  # a true step: whole at at_s


def test_a_surface_motion_is_a_drift_plus_a_sine_counted_from_its_start() -> None:
    m = SurfaceMotion(drift_m_per_s=1e-6, amplitude_m=2e-7, frequency_hz=5.0, phase_rad=1.0, start_s=0.5)
    assert m.x_m(0.5) == 0.0 and m.x_m(0.2) == 0.0 and m.v_mps(0.2) == 0.0
    assert m.x_m(0.7) == pytest.approx(1e-6 * 0.2)  # one whole period of the sine: only the drift
    assert m.v_mps(0.5 + 1e-9) == pytest.approx(1e-6 + 2e-7 * 2 * 3.141592653589793 * 5.0 * 0.5403023, rel=1e-5)


@pytest.mark.parametrize("kw, words", [
    (dict(drift_m_per_s=2.0), "drift_m_per_s = 2.0: expected"),
    (dict(amplitude_m=1e-6), "frequency_hz = 0.0: expected a frequency > 0 Hz"),
    (dict(start_s=-1.0), "start_s = -1.0"),
])
def test_bad_surface_motions_name_the_parameter(kw: dict[str, Any], words: str) -> None:
    with pytest.raises(ValueError, match=words):
        SurfaceMotion(**kw)


def test_bad_sensor_bias_and_surface_motion_tables_name_the_key() -> None:
    def set_(key: str, v: Any):
        return lambda d: d["scenario"].update({key: v})

    assert_config_errors(RIGS / "default.toml", [
        (set_("sensor_bias", 2.0), "scenario.sensor_bias", "expected a table with at_s, step_N, ramp_s"),
        (set_("sensor_bias", {"at_s": 1.0}), "scenario.sensor_bias.step_N", "missing"),
        (set_("sensor_bias", {"at_s": -1.0, "step_N": 1.0}), "scenario.sensor_bias.at_s", "[0, 1e+06]"),
        (set_("sensor_bias", {"at_s": 1.0, "step_N": 1.0, "when": 2}), "scenario.sensor_bias.when", "unknown key"),
        (set_("surface_motion", {"drift_m_per_s": 1e-6}), "scenario.surface_motion", "unknown key for plant 'force_axis'"),
    ])
    assert_config_errors(RIGS / "seed003.toml", [
        (set_("surface_motion", {"amplitude_m": 1e-7}), "scenario.surface_motion.frequency_hz", "> 0 Hz"),
        (set_("surface_motion", {"drift_um_per_s": 1.0}), "scenario.surface_motion.drift_um_per_s", "unknown key"),
        (set_("sensor_bias", {"at_s": 1.0, "step_N": "1"}), "scenario.sensor_bias.step_N", "expected a number"),
    ])


def _rows(tmp_path: Path, rig: str, sets: list[str], name: str, controller: str | None = None) -> list[dict[str, Any]]:
    cfg = load_config(RIGS / f"{rig}.toml", sets)
    if controller is not None:
        cfg = cfg.with_controller(controller)
    cfg = dataclasses.replace(cfg, telemetry=dataclasses.replace(cfg.telemetry, enabled=False))
    path = tmp_path / f"{name}.mcap"
    status = run(cfg, lockstep=True, record_path=str(path), out=io.StringIO(), duration_s=None)
    assert status == EXIT_OK and mcap_finished(path)
    return read_mcap(path)["/telemetry"]


def _gap(rows: list[dict[str, Any]], lo: float, hi: float) -> float:
    """Mean measured-minus-true force over the contact ticks of world time [lo, hi], N."""
    return statistics.mean(r["f"] - r["f_true"] for r in rows if lo < r["t"] < hi and r["contact"])


@pytest.mark.parametrize("rig, hold, at_s, step_N, before, after, tol", [
    # KWR75 frames (kgf), the default rig: fd = 10 N from 0.2 s, the feed held off
    ("default", ["task.force=[{ t_s = 0.0, fd_N = 10.0, ramp_s = 0.5, hold_s = 3.0 }]", "scenario.feed_start_s=100.0"],
     2.0, 2.0, (1.0, 1.9), (2.6, 3.1), 0.1),
    # the DAQ's force input (volts), seed 003: 1.5 mN plateau from 0.666 s task time; a 0.2 mN bias at 0.9 s
    ("seed003", [], 0.9, 0.2e-3, (0.75, 0.89), (1.05, 1.16), 0.02e-3),
])
def test_a_bias_after_the_tare_reads_as_force_on_every_sensor_kind(tmp_path: Path, rig: str, hold: list[str],
                                                                    at_s: float, step_N: float, before: tuple[float, float],
                                                                    after: tuple[float, float], tol: float) -> None:
    bias = f"scenario.sensor_bias={{ at_s = {at_s}, step_N = {step_N} }}"
    biased = _rows(tmp_path, rig, [*hold, bias], "biased")
    plain = _rows(tmp_path, rig, hold, "plain")
    assert _gap(biased, *before) == pytest.approx(0.0, abs=tol)
    assert _gap(biased, *after) == pytest.approx(step_N, abs=tol)
    assert _gap(plain, *after) == pytest.approx(0.0, abs=tol)


@pytest.mark.parametrize("rig", ["seed000", "seed001", "seed004"])
def test_a_bias_reaches_the_sensor_twin_of_every_other_plant(rig: str) -> None:
    """The x-y table (a JR3), the writing board and the moving target (KWR75s), at rest off contact:
    the wrench the world hands the sensor twin differs from the same world's without the key by
    ``step_N`` along the axis's sensed component from ``at_s`` on, and by nothing before. (A full
    run of seed 000 takes a minute: its twin's input is checked here, its words by its own tests.)"""
    sets = ["scenario.sensor_bias={ at_s = 0.5, step_N = 3.0 }"]
    worlds = [make_world(scenario_for_run(load_config(RIGS / f"{rig}.toml", s))) for s in (sets, [])]
    try:
        b = worlds[0].binding
        handed: list[list[float]] = [[], []]
        for w, out in zip(worlds, handed):
            kinder = w.twins[b.sensor].kinder
            real = kinder.sense

            def sense(twin: Any, t_s: float, wrench: Any, *, publish: bool, _real: Any = real,
                      _out: list[float] = out) -> None:
                _out.append(wrench[b.component] * b.sign)  # what the world hands the twin, then the twin itself
                _real(twin, t_s, wrench, publish=publish)

            kinder.sense = sense
        seen = []
        for t in (0.4, 0.6):
            for w in worlds:
                w.advance_to(t)
            seen.append([out[-1] for out in handed])
        assert seen[0][0] == seen[0][1]
        assert seen[1][0] - seen[1][1] == pytest.approx(3.0, abs=1e-9)
    finally:
        for w in worlds:
            w.close()


def test_seed003s_surface_moves_with_its_drift_and_sine() -> None:
    sets = ["scenario.surface_motion={ drift_m_per_s = 2e-6, amplitude_m = 1e-7, frequency_hz = 50.0, start_s = 0.1 }"]
    cfg = load_config(RIGS / "seed003.toml", sets)
    world = make_world(scenario_for_run(cfg))
    still = make_world(scenario_for_run(load_config(RIGS / "seed003.toml")))
    try:
        motion = SurfaceMotion(drift_m_per_s=2e-6, amplitude_m=1e-7, frequency_hz=50.0, start_s=0.1)
        for t in (0.05, 0.2, 0.3055):
            world.advance_to(t)
            still.advance_to(t)
            # the step ending at t saw the surface where it was at the step's start
            expected = 12.5e-6 + motion.x_m(round(t / 1e-4) * 1e-4 - 1e-4)
            assert world.plant.true_surface_m == pytest.approx(expected, abs=1e-15)
            assert still.plant.true_surface_m == 12.5e-6
    finally:
        world.close()
        still.close()
