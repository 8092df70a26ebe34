"""Seed 003's inner position loop (Fig. 2's PCL as an integral loop) and the force sensor's low-pass.

The controller steps the plant the rig uses (``sim_devices.plants.piezo``) directly, at 10 kHz, on
the first 1 mN step of Fig. 4. The issue observed that the stage command ``x_d + f / k_m`` cancels
the inner loop's gain drop ``k_m / (k_m + k_e)``, so the response got *faster* and barely
overshot as the structure stiffened (112 / 17 / 6 ms), the reverse of Table I's trend. With the
integral loop, tuned once on 72.5 N/m and kept, both rise with stiffness. Figures measured first
(docs/results.md, seed 003) and asserted with a margin.
"""
from __future__ import annotations

import math

import pytest

from controllers.base import Observation
from controllers.env_estimation import EnvEstimationController
from rigutil import ROOT, assert_config_errors
from sim_devices.plants.piezo import PiezoProbePlant

DT_S = 1e-4
K_M = 2000.0
RIG = ROOT / "deploy" / "rigs" / "seed003.toml"


def _first_step(k_e: float, loop: str, *, lowpass_hz: float | None = None) -> tuple[float, float, float]:
    """(overshoot %, 5 % settling s, final error N) of the true force on the 0 -> 1 mN step at 0.16 s."""
    plant = PiezoProbePlant(env_stiffness_N_per_m=k_e, seed=1, force_lowpass_hz=lowpass_hz)
    ctrl = EnvEstimationController(DT_S, probe_stiffness_N_per_m=K_M, position_loop=loop)
    x, f = plant.measure()
    ctrl.reset(Observation(0.0, f, x, 0.0))
    fd = 1e-3
    seen: list[float] = []
    for k in range(int(0.626 / DT_S)):
        t = k * DT_S
        x, f = plant.measure()
        plant.step(ctrl.step(Observation(t, f, x, fd if t >= 0.16 else 0.0)).x_cmd_m)
        if t >= 0.16:
            seen.append(plant.true_env_force_N)
    overshoot = max(0.0, max(seen) - fd) / fd * 100.0
    outside = [i for i, v in enumerate(seen) if abs(v - fd) > 0.05 * fd]
    settling = (outside[-1] + 1) * DT_S if outside else 0.0
    return overshoot, settling, seen[-1] - fd


def test_the_integral_inner_loop_makes_response_and_overshoot_rise_with_stiffness() -> None:
    pcl = {k: _first_step(k, "integral") for k in (72.5, 976.0)}
    ff = {k: _first_step(k, "feedforward") for k in (72.5, 976.0)}
    # measured: integral 87 -> 236 ms, 2.6 -> 82 %; feed-forward 112 -> 6 ms, 0 -> 4 %
    assert pcl[976.0][1] > 2.0 * pcl[72.5][1]
    assert pcl[976.0][0] > pcl[72.5][0] + 40.0
    assert ff[976.0][1] < 0.2 * ff[72.5][1]  # the feed-forward's reversed trend, for contrast
    # the loop still drives the tip error to zero (eq. 6's epsilon -> 0): zero steady-state force error
    for overshoot, settling, err in pcl.values():
        assert abs(err) < 3e-6 and settling < 0.4


def test_position_loop_keys_refuse_bad_values() -> None:
    with pytest.raises(ValueError, match="position_loop = 'pid'.*'feedforward', 'integral'"):
        EnvEstimationController(DT_S, position_loop="pid")
    for bad in (0.0, -5.0, 1.0 / DT_S, math.inf):
        with pytest.raises(ValueError, match="position_loop_ki_per_s"):
            EnvEstimationController(DT_S, position_loop="integral", position_loop_ki_per_s=bad)
    # the integrator's bound applies only when it is used: the serial rig's 20 ms keeps the feed-forward
    assert EnvEstimationController(0.02).position_loop_ki_per_s == 50.0
    with pytest.raises(ValueError, match="position_loop_ki_per_s"):
        EnvEstimationController(0.02, position_loop="integral")


def test_the_rig_names_a_bad_position_loop_key() -> None:
    def loop(value: object):
        return lambda d: d["controllers"]["env_estimation_pcl"].__setitem__("position_loop", value)

    def gain(value: object):
        return lambda d: d["controllers"]["env_estimation_pcl"].__setitem__("position_loop_ki_per_s", value)

    def lowpass(value: object):
        return lambda d: d["scenario"].__setitem__("force_lowpass_hz", value)

    assert_config_errors(RIG, [
        (loop("pi"), "controllers.env_estimation_pcl.position_loop", "'feedforward', 'integral'"),
        (gain(2.0e4), "controllers.env_estimation_pcl.position_loop_ki_per_s", "K_I * dt_s < 1"),
        (lowpass(-1.0), "scenario.force_lowpass_hz", "expected"),
        (lowpass(6000.0), "scenario.force_lowpass_hz", "5000"),
    ])


def test_the_force_lowpass_is_a_first_order_filter_of_the_deflection_force() -> None:
    """A stage step into a stiff contact, without noise: the filtered sensor's output is exactly the
    first-order low-pass (cutoff 100 Hz, one update per period) of the unfiltered one's, it lags it
    while the force rises, and it has no offset once settled."""
    fc = 100.0
    a = 1.0 - math.exp(-2.0 * math.pi * fc * DT_S)
    quiet = dict(env_stiffness_N_per_m=976.0, surface_m=0.0, force_noise_N=0.0, force_resolution_N=0.0,
                 position_noise_m=0.0, seed=1)
    raw = PiezoProbePlant(**quiet)
    lp = PiezoProbePlant(**quiet, force_lowpass_hz=fc)
    y = 0.0
    lags = []
    for _ in range(400):  # 40 ms: 25 time constants
        raw.step(1e-6)
        lp.step(1e-6)
        f_raw, f_lp = raw.measure()[1], lp.measure()[1]
        y += a * (f_raw - y)
        assert f_lp == pytest.approx(y, rel=1e-9, abs=1e-15)
        lags.append(f_raw - f_lp)
    assert max(lags) > 0.3 * raw.measure()[1]  # the filter really delays the rising force
    assert lp.measure()[1] == pytest.approx(raw.measure()[1], rel=1e-6)


def test_the_force_lowpass_refuses_a_cutoff_above_nyquist() -> None:
    with pytest.raises(ValueError, match="force_lowpass_hz"):
        PiezoProbePlant(force_lowpass_hz=6000.0)
    with pytest.raises(ValueError, match="force_lowpass_hz"):
        PiezoProbePlant(force_lowpass_hz=0.0)


def test_the_rig_variant_shows_the_trend_through_the_daq_path(tmp_path) -> None:
    """The rig's ``env_estimation_pcl`` in lockstep through the DAQ and amplifier twins on the stiffest
    structure: slower and overshooting more than the feed-forward, zero steady-state error still
    (measured: 236 ms and 82 % against 6.4 ms and 3.7 %; max steady error 0.69 µN)."""
    from hil.benchmark.micro import run_one

    r = run_one(str(RIG), 976.0, "env_estimation_pcl", str(tmp_path), ("telemetry.enabled=false",))
    assert r["status"] == 0
    assert r["first_response_ms"] > 150.0 and r["first_overshoot_pct"] > 50.0
    assert r["max_abs_ss_error_uN"] < 2.0
