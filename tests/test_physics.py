"""Tests of sim_devices.plants.physics: the position axis, surfaces, contact, plant and random streams."""
from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest

from sim_devices.plants.physics import (
    ArcSurface,
    Environment,
    FlatSurface,
    ForceAxisPlant,
    PositionAxis,
    SineSurface,
    make_rng,
    surface_from_config,
)

SUBSTEP_S = 1e-4
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _step_response(axis: PositionAxis, t_end_s: float) -> tuple[np.ndarray, np.ndarray]:
    n = round(t_end_s / SUBSTEP_S)
    t = np.empty(n)
    x = np.empty(n)
    for i in range(n):
        axis.step(SUBSTEP_S)
        t[i] = axis.t_s
        x[i] = axis.x_m
    return t, x


def test_axis_step_waits_for_the_delay_then_follows_the_second_order_response() -> None:
    axis = PositionAxis(bandwidth_hz=30.0, damping_ratio=0.9, delay_s=0.002, x0_m=0.01)
    axis.set_target(0.011)
    t, x = _step_response(axis, 0.2)
    assert np.all(x[t <= 0.002 + 1e-12] == 0.01)
    assert x[np.argmin(abs(t - 0.0021))] > 0.01
    wn, z = axis.wn_rad_s, 0.9
    wd = wn * math.sqrt(1.0 - z * z)
    tau = np.clip(t - 0.002, 0.0, None)
    unit = 1.0 - np.exp(-z * wn * tau) * (np.cos(wd * tau) + z / math.sqrt(1 - z * z) * np.sin(wd * tau))
    np.testing.assert_allclose(x, 0.01 + 1e-3 * unit, rtol=0, atol=1e-15)
    assert abs(x[-1] - 0.011) < 1e-9
    assert abs(axis.v_mps) < 1e-6


def test_axis_bandwidth_is_the_minus_3_db_frequency() -> None:
    axis = PositionAxis(bandwidth_hz=30.0, damping_ratio=0.9, delay_s=0.0)
    w = 2.0 * math.pi * 30.0
    n = round(1.0 / SUBSTEP_S)
    x = np.empty(n)
    for i in range(n):
        axis.set_target(math.sin(w * axis.t_s))
        axis.step(SUBSTEP_S)
        x[i] = axis.x_m
    amplitude = 0.5 * (x[n // 2:].max() - x[n // 2:].min())
    assert amplitude == pytest.approx(1.0 / math.sqrt(2.0), abs=0.01)


def test_axis_is_stable_at_coarse_steps_because_it_is_discretised_exactly() -> None:
    axis = PositionAxis(bandwidth_hz=500.0, delay_s=0.0)
    axis.set_target(1.0)
    for _ in range(100):
        axis.step(0.01)
    assert axis.x_m == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [({"bandwidth_hz": 0.0}, "bandwidth_hz"), ({"damping_ratio": -1.0}, "damping_ratio"),
     ({"delay_s": -0.001}, "delay_s"), ({"x0_m": math.nan}, "x0_m"), ({"delay_s": "2ms"}, "delay_s")],
)
def test_axis_rejects_bad_parameters_by_name(kwargs: dict[str, object], name: str) -> None:
    with pytest.raises(ValueError, match=name):
        PositionAxis(**kwargs)  # type: ignore[arg-type]


def test_axis_rejects_bad_targets_and_steps() -> None:
    axis = PositionAxis()
    with pytest.raises(ValueError, match="x_m = nan"):
        axis.set_target(math.nan)
    with pytest.raises(ValueError, match="dt_s = 0"):
        axis.step(0.0)


def test_arc_comes_toward_the_tool_up_to_the_apex_then_recedes() -> None:
    arc = ArcSurface(0.1, apex_s_m=0.02, apex_x_m=0.005, half_width_m=0.05)
    s = np.linspace(0.0, 0.04, 81)
    x = np.array([arc.x_m(v) for v in s])
    assert arc.x_m(0.02) == 0.005
    assert np.all(np.diff(x[:41]) < 0) and np.all(np.diff(x[40:]) > 0)
    assert arc.x_m(0.0) == pytest.approx(0.005 + 0.1 - math.sqrt(0.1**2 - 0.02**2), abs=1e-15)
    h = 1e-7
    for v in (0.001, 0.015, 0.03):
        assert arc.slope(v) == pytest.approx((arc.x_m(v + h) - arc.x_m(v - h)) / (2 * h), rel=1e-6)
    assert arc.x_m(0.5) == arc.x_m(0.07) and arc.slope(0.5) == 0.0


def test_sine_and_flat_surfaces() -> None:
    sine = SineSurface(0.001, 0.04, mean_x_m=0.002)
    assert sine.x_m(0.01) == pytest.approx(0.003, abs=1e-15)
    assert sine.slope(0.0) == pytest.approx(0.001 * 2 * math.pi / 0.04)
    flat = FlatSurface(0.004)
    assert flat.x_m(123.0) == 0.004 and flat.slope(1.0) == 0.0


def test_surface_from_config_builds_each_shape() -> None:
    arc = surface_from_config({"shape": "arc", "radius_m": 0.5})
    assert isinstance(arc, ArcSurface) and arc.radius_m == 0.5 and arc.half_width_m == 0.5
    sine = surface_from_config({"shape": "sine", "amplitude_m": 1e-3, "wavelength_m": 0.1, "mean_x_m": 0.01})
    assert isinstance(sine, SineSurface) and sine.mean_x_m == 0.01
    assert isinstance(surface_from_config({"shape": "flat"}), FlatSurface)


@pytest.mark.parametrize(
    ("config", "needles"),
    [
        ({"shape": "cone"}, ["surface.shape", "'cone'", "'flat', 'arc', 'sine'"]),
        ({"radius_m": 1.0}, ["surface.shape", "None"]),
        ({"shape": "arc", "radius_m": 0.5, "radius": 1}, ["surface.radius", "unknown key", "apex_s_m"]),
        ({"shape": "arc"}, ["surface.radius_m", "missing"]),
        ({"shape": "arc", "radius_m": -0.5}, ["surface.radius_m", "-0.5", "(0, inf]"]),
        ({"shape": "arc", "radius_m": 0.5, "half_width_m": 0.6}, ["half_width_m", "0.6", "at most radius_m"]),
        ({"shape": "sine", "amplitude_m": 1e-3, "wavelength_m": "10cm"}, ["wavelength_m", "'10cm'", "number"]),
        ({"shape": "flat", "x_m": True}, ["x_m", "True", "number"]),
        ("arc", ["surface", "'arc'", "table"]),
    ],
)
def test_surface_from_config_errors_name_key_value_and_expectation(config: object, needles: list[str]) -> None:
    with pytest.raises(ValueError) as info:
        surface_from_config(config)  # type: ignore[arg-type]
    for needle in needles:
        assert needle in str(info.value)


def test_environment_feed_and_surface_motion() -> None:
    env = Environment(ArcSurface(0.1, apex_s_m=0.02), stiffness_N_per_m=1e4, feed_m_per_s=1e-3, feed_start_s=3.0)
    assert env.s_m(2.0) == 0.0 and env.surface_v_mps(2.0) == 0.0
    assert env.s_m(13.0) == pytest.approx(0.01)
    h = 1e-4
    v_numeric = (env.surface_x_m(13.0 + h) - env.surface_x_m(13.0 - h)) / (2 * h)
    assert env.surface_v_mps(13.0) == pytest.approx(v_numeric, rel=1e-6)
    assert env.surface_v_mps(13.0) < 0.0  # before the apex the surface comes toward the tool


def test_contact_force_is_a_spring_damper_that_never_pulls() -> None:
    env = Environment(SineSurface(1e-3, 0.02), stiffness_N_per_m=1e4, damping_Ns_per_m=500.0, feed_m_per_s=2e-3)
    rng = make_rng(7, "contact_test")
    t = rng.uniform(0.0, 20.0, 5000)
    x = rng.uniform(-3e-3, 3e-3, 5000)
    v = rng.uniform(-0.2, 0.2, 5000)
    forces = np.array([env.contact_force_N(a, b, c) for a, b, c in zip(t, x, v)])
    assert forces.min() >= 0.0
    assert (forces == 0.0).sum() > 1000  # receding fast enough, the damper would pull: clamped
    assert env.contact_force_N(0.0, -1e-3, 1.0) == 0.0  # out of contact: nothing, whatever the speed
    assert env.contact_force_N(0.0, 1e-3, env.surface_v_mps(0.0)) == pytest.approx(10.0)
    with pytest.raises(ValueError, match="stiffness_N_per_m"):
        Environment(FlatSurface(), stiffness_N_per_m=0.0)
    with pytest.raises(ValueError, match="expected a Surface"):
        Environment("flat", stiffness_N_per_m=1e4)  # type: ignore[arg-type]


def _plant_run(splits: list[float]) -> list[tuple[float, float, float, float, bool, float]]:
    env = Environment(ArcSurface(0.1, apex_s_m=0.02), stiffness_N_per_m=1e4, damping_Ns_per_m=20.0,
                      feed_m_per_s=1e-3, feed_start_s=0.01)
    plant = ForceAxisPlant(PositionAxis(x0_m=env.surface_x_m(0.0) - 1e-4), env, substep_s=SUBSTEP_S)
    out = []
    for i, t in enumerate(splits):
        plant.set_target(env.surface_x_m(0.0) + 1e-3 * math.sin(i))
        plant.advance(t)
        out.append((plant.t_s, plant.x_m, plant.v_mps, plant.f_N, plant.in_contact, plant.surface_x_m))
    return out


def plant_force(t_s: float, x_m: float, v_mps: float) -> float:
    env = Environment(ArcSurface(0.1, apex_s_m=0.02), stiffness_N_per_m=1e4, damping_Ns_per_m=20.0,
                      feed_m_per_s=1e-3, feed_start_s=0.01)
    return env.contact_force_N(t_s, x_m, v_mps)


def test_plant_is_deterministic_and_consistent_with_the_environment() -> None:
    times = [0.002 * (i + 1) for i in range(200)] + [0.40037]  # last one ends off the sub-step grid
    first = _plant_run(times)
    assert first == _plant_run(times)
    assert any(row[4] for row in first) and not all(row[4] for row in first)
    assert first[-1][0] == pytest.approx(0.40037, abs=1e-12)
    for t_s, x_m, v_mps, f_N, contact, surface_x_m in first:
        assert f_N >= 0.0
        assert contact == (x_m > surface_x_m)
        assert f_N == plant_force(t_s, x_m, v_mps)


def test_plant_refuses_to_go_back_in_time() -> None:
    plant = ForceAxisPlant(PositionAxis(), Environment(FlatSurface(1.0), stiffness_N_per_m=1e4))
    plant.advance(0.01)
    with pytest.raises(ValueError, match="not before the plant time"):
        plant.advance(0.005)
    with pytest.raises(ValueError, match="substep_s"):
        ForceAxisPlant(PositionAxis(), Environment(FlatSurface(), stiffness_N_per_m=1e4), substep_s=0.1)


def test_rng_streams_are_reproducible_and_independent() -> None:
    a = make_rng(42, "ft_noise").standard_normal(5)
    np.testing.assert_array_equal(a, make_rng(42, "ft_noise").standard_normal(5))
    assert not np.array_equal(a, make_rng(42, "axis_noise").standard_normal(5))
    assert not np.array_equal(a, make_rng(43, "ft_noise").standard_normal(5))
    with pytest.raises(ValueError, match="seed"):
        make_rng(-1, "x")
    with pytest.raises(ValueError, match="stream"):
        make_rng(1, "")


def test_rng_stream_does_not_depend_on_the_python_hash_seed() -> None:
    code = "from sim_devices.plants.physics import make_rng; print(repr(make_rng(42, 'ft_noise').random()))"
    outputs = set()
    for hash_seed in ("1", "2"):
        env = {**os.environ, "PYTHONHASHSEED": hash_seed, "PYTHONPATH": REPO}
        done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                              timeout=60, check=True)
        outputs.add(done.stdout.strip())
    assert outputs == {repr(make_rng(42, "ft_noise").random())}


@pytest.mark.parametrize("profile", [None, "sine"])
def test_contact_force_computes_the_floats_of_its_parts(profile: str | None) -> None:
    """``contact_force_N`` evaluates the traverse coordinate once (issue 18, lockstep speed): the
    same floats as the composition of ``surface_x_m``, ``surface_v_mps`` and ``stiffness_at_N_per_m``."""
    from sim_devices.plants.surfaces import SineStiffness

    env = Environment(SineSurface(0.002, 0.05), stiffness_N_per_m=4000.0, damping_Ns_per_m=25.0, feed_m_per_s=0.01,
                      feed_start_s=0.5, stiffness_profile=SineStiffness(0.3, 0.02) if profile else None)
    rng = np.random.default_rng(3)
    for t, x, v in zip(rng.uniform(0.0, 3.0, 3000), rng.uniform(-0.003, 0.004, 3000), rng.normal(0, 0.01, 3000)):
        t, x, v = float(t), float(x), float(v)
        p = x - env.surface_x_m(t)
        want = 0.0 if p <= 0.0 else max(0.0, env.stiffness_at_N_per_m(t) * p + env.damping_Ns_per_m * (v - env.surface_v_mps(t)))
        assert env.contact_force_N(t, x, v) == want
    assert env.contact_force_N(0.2, 0.003, 0.0) > 0.0  # before the feed starts, in contact
