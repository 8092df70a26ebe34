"""Seed 002's own rig (deploy/rigs/seed002.toml): a surface whose height and compliance vary.

The mechanism the rig is built for (issue 10): on a surface of stiffness ``k_e(s)`` the depth
that carries ``fd`` is ``fd / k_e(s)``, so over a stiffness change the tool must travel
``fd * Delta(1/k_e)``, and the conventional k = 0 impedance (``b e' = fd - f``) pays for it with
a force-error integral of exactly ``b * fd * Delta(1/k_e)``: an error proportional to ``fd``.
Shown on a flat surface with a stiffness gradient, two short lockstep runs read from their
recordings. The rig's Table 1 sweep is ``hil bench``'s (its figures are in the rig's notes).
"""
from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hil.config.load import load_config
from hil.runtime.modes import Mode
from hil.tools.recording import read_recording
from hil.launch import EXIT_OK, run
from rigutil import ROOT, assert_config_errors
from sim_devices.plants.physics import Environment, FlatSurface
from sim_devices.plants.surfaces import (HeldStiffness, KnotStiffness, SineStiffness, UniformStiffness,
                                  stiffness_profile_from_config)

RIG = ROOT / "deploy" / "rigs" / "seed002.toml"
DEFAULT = ROOT / "deploy" / "rigs" / "default.toml"
K0_N_PER_M = 1.54e4  # the rig's stiffness_N_per_m
B_NS_PER_M = 200.0  # the rig's b (Sec. 4.2)
#: a flat sheet whose stiffness halves over the first 2 mm of a 3 mm traverse, no sensor noise
GRADIENT = ('scenario.surface={shape="flat"}', "scenario.noise_std_N=0.0", "scenario.feed_start_s=1.5",
            "scenario.traverse_m=0.003", 'scenario.stiffness_profile={shape="knots", s_m=[0.0, 0.002], factor=[1.0, 0.5]}',
            "telemetry.enabled=false")
GRADIENT_RUN_S = 4.5  # the gradient is crossed from ~1.5 s to ~3.5 s of world time


def test_the_rig_loads_with_its_bench_and_the_papers_table() -> None:
    cfg = load_config(RIG)
    assert cfg.rate_hz == 500 and cfg.controller == "variable_damping"
    assert cfg.controllers["impedance"].params == {"m": 1.0, "b": 200.0, "k": 0.0}
    assert cfg.controllers["variable_damping"].params == {"m": 1.0, "b": 200.0}
    assert cfg.scenario["stiffness_profile"]["shape"] == "knots"
    b = cfg.bench
    assert b is not None and (b.baseline, b.method) == ("impedance", "variable_damping")
    assert b.sweep_key == "task.fd_N" and b.sweep_values == (1.0, 5.0, 10.0, 20.0)
    # Table 1, once per variant (the paper's conditions, and the harder "bias" row measured against it)
    assert b.paper["impedance"]["max_err_N"] == (0.32, 0.32, 0.84, 0.84, 1.63, 1.63, 3.73, 3.73)
    assert b.paper["variable_damping"]["max_err_N"] == (0.07, 0.07, 0.27, 0.27, 0.55, 0.55, 1.18, 1.18)
    assert "reproduce" in b.notes
    assert [v for v, _ in b.variants] == ["paper", "bias"]
    for sc in b.scenarios():  # every sweep value is a valid run of the rig
        cfg_sc = load_config(RIG, list(sc.sets))
        assert cfg_sc.task.fd_N == sc.value
        assert ("sensor_bias" in cfg_sc.scenario) == sc.name.endswith("/bias")


def _set(key: str, value: Any) -> Any:
    def mutate(d: dict[str, Any]) -> None:
        d["scenario"][key] = value
    return mutate


def test_profile_config_errors_name_the_key() -> None:
    sine = {"shape": "sine", "amplitude": 0.3, "wavelength_m": 0.02}
    assert_config_errors(RIG, [
        (_set("stiffness_profile", 0.3), "scenario.stiffness_profile", "expected a table"),
        (_set("stiffness_profile", {"shape": "zigzag"}), "scenario.stiffness_profile.shape", "'sine', 'knots', 'compliance_sine'"),
        (_set("stiffness_profile", {**sine, "amplitude": 1.0}), "scenario.stiffness_profile.amplitude", "[0, 1)"),
        (_set("stiffness_profile", {**sine, "wavelength_m": 0.0}), "scenario.stiffness_profile.wavelength_m", "(0, inf)"),
        (_set("stiffness_profile", {**sine, "wavelenght_m": 0.02}), "scenario.stiffness_profile.wavelenght_m",
         "unknown key for shape 'sine'"),
        (_set("stiffness_profile", {"shape": "sine", "amplitude": 0.3}), "scenario.stiffness_profile.wavelength_m",
         "expected it for shape 'sine'"),
        (_set("stiffness_profile", {"shape": "knots", "s_m": [0.0, 0.0], "factor": [1.0, 1.0]}),
         "scenario.stiffness_profile.s_m", "strictly increasing"),
        (_set("stiffness_profile", {"shape": "knots", "s_m": [0.0, 0.01], "factor": [1.0, -0.5]}),
         "scenario.stiffness_profile.factor", "factor[1] = -0.5"),
        (_set("stiffness_profile", {"shape": "knots", "s_m": [0.0, 0.01, 0.02], "factor": [1.0, 0.5]}),
         "scenario.stiffness_profile.factor", "one value per knot"),
        (_set("stiffness_profile", {"shape": "knots", "s_m": [0.0], "factor": [1.0]}),
         "scenario.stiffness_profile.s_m", "at least two"),
    ])


def test_profiles_and_the_environment() -> None:
    assert UniformStiffness().factor(0.3) == 1.0
    sine = SineStiffness(0.3, 0.02)
    assert sine.factor(0.005) == pytest.approx(1.3) and sine.factor(0.015) == pytest.approx(0.7)
    knots = KnotStiffness([0.0, 0.01], [1.0, 0.5])
    assert (knots.factor(-1.0), knots.factor(0.005), knots.factor(1.0)) == (1.0, 0.75, 0.5)
    held = HeldStiffness(stiffness_profile_from_config({"shape": "knots", "s_m": [0.0, 0.02], "factor": [1.0, 2.0]}), 0.01)
    assert held.factor(0.05) == pytest.approx(1.5)
    env = Environment(FlatSurface(), stiffness_N_per_m=1e4, feed_m_per_s=1e-3, stiffness_profile=knots)
    assert env.contact_force_N(5.0, 1e-3, 0.0) == pytest.approx(0.75 * 1e4 * 1e-3)  # s = 5 mm
    plain = Environment(FlatSurface(), stiffness_N_per_m=1e4, feed_m_per_s=1e-3)
    assert plain.stiffness_profile is None and plain.stiffness_at_N_per_m(5.0) == 1e4
    with pytest.raises(ValueError, match="stiffness_profile"):
        Environment(FlatSurface(), stiffness_N_per_m=1e4, stiffness_profile="soft")  # type: ignore[arg-type]


def test_the_default_rig_keeps_a_uniform_stiffness() -> None:
    assert "stiffness_profile" not in load_config(DEFAULT).scenario  # its figures cannot move


def _gradient_run(tmp_path: Path, controller: str, fd_N: float) -> dict[str, np.ndarray]:
    cfg = load_config(RIG, [*GRADIENT, f"task.fd_N={fd_N}", f'controller.name="{controller}"'])
    path = tmp_path / f"{controller}-{fd_N:g}.mcap"
    assert run(cfg, lockstep=True, duration_s=GRADIENT_RUN_S, record_path=str(path), out=io.StringIO()) == EXIT_OK
    return read_recording(path).columns


def _error_over_the_gradient(cols: dict[str, np.ndarray]) -> tuple[float, float]:
    """(max |f_true - fd|, integral of fd - f_true) from 1.2 s (settled, before the feed) to the stop."""
    t, f, fd, mode = (np.asarray(cols[k], dtype=float) for k in ("t", "f_true", "fd", "mode"))
    w = (t >= 1.2) & (mode == float(Mode.CONTACT))  # the run's end retracts: not tracking
    dt = float(np.median(np.diff(t)))
    return float(np.abs(f[w] - fd[w]).max()), float(np.sum(fd[w] - f[w]) * dt)


@pytest.fixture(scope="module")
def gradient_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[str, float], tuple[float, float]]:
    tmp = tmp_path_factory.mktemp("seed002")
    return {(c, fd): _error_over_the_gradient(_gradient_run(tmp, c, fd))
            for c, fd in (("impedance", 2.0), ("impedance", 10.0), ("variable_damping", 10.0))}


def test_on_a_stiffness_gradient_the_conventional_error_grows_with_fd(gradient_runs) -> None:
    """Halving k_e needs fd / k0 more depth: the k = 0 impedance's error integral is b fd / k0."""
    for fd in (2.0, 10.0):
        max_err, integral = gradient_runs[("impedance", fd)]
        assert integral == pytest.approx(B_NS_PER_M * fd * (1.0 / (0.5 * K0_N_PER_M) - 1.0 / K0_N_PER_M), rel=0.02)
    # measured 0.0252 and 0.1266 N: proportional to fd (no height change, so no b * v_surface term)
    ratio = gradient_runs[("impedance", 10.0)][0] / gradient_runs[("impedance", 2.0)][0]
    assert ratio == pytest.approx(5.0, rel=0.05)
    assert gradient_runs[("impedance", 10.0)][0] > 0.1


def test_the_adaptive_law_integrates_the_depth_change_away(gradient_runs) -> None:
    """The variable-damping law's integral term carries the extra depth: no net force-error integral."""
    max_err, integral = gradient_runs[("variable_damping", 10.0)]
    assert abs(integral) < 0.05 * gradient_runs[("impedance", 10.0)][1]
    assert math.isfinite(max_err) and max_err < gradient_runs[("impedance", 10.0)][0]
