"""Seed 002 read in mm (issue 19, item 3): the compliance-form stiffness profile, a phase on sine
surfaces, the soft touch-down of the adaptive law, and the mm rig itself (lockstep)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from controllers.base import Observation
from controllers.variable_damping import VariableDampingController
from controllers.variable_damping import VariableDampingTouchdownController
from hil.config.load import load_config
from sim_devices.plants.surfaces import (ComplianceSineStiffness, SineStiffness, stiffness_profile_from_config,
                                         surface_from_config)

ROOT = Path(__file__).resolve().parent.parent
MM_RIG = ROOT / "deploy" / "rigs" / "seed002-mm.toml"


def test_the_compliance_form_is_a_sine_in_one_over_k() -> None:
    """1 / k_e = (1 + a sin(2 pi s / L + phase)) / k_0 exactly; the stiffness-form sine is not (to
    second order in a), which is why a rig had to write knots by hand for it."""
    a, lam, ph = 0.3, 0.2, 0.4
    comp = stiffness_profile_from_config({"shape": "compliance_sine", "amplitude": a, "wavelength_m": lam,
                                          "phase_rad": ph})
    assert isinstance(comp, ComplianceSineStiffness)
    stiff = SineStiffness(a, lam, phase_rad=ph)
    s = np.linspace(0.0, 0.4, 41)
    expected = 1.0 + a * np.sin(2 * np.pi * s / lam + ph)
    assert np.allclose([1.0 / comp.factor(x) for x in s], expected, rtol=1e-12)
    assert max(abs(1.0 / stiff.factor(x) - e) for x, e in zip(s, expected)) > 0.05


@pytest.mark.parametrize("table, words", [
    ({"shape": "compliance_sine", "amplitude": 1.0, "wavelength_m": 0.2}, "stiffness_profile.amplitude = 1.0"),
    ({"shape": "compliance_sine", "wavelength_m": 0.2}, "stiffness_profile.amplitude = (missing)"),
    ({"shape": "compliance_sine", "amplitude": 0.1, "wavelength_m": 0.0}, "stiffness_profile.wavelength_m = 0.0"),
    ({"shape": "compliance_sine", "amplitude": 0.1, "wavelength_m": 0.2, "phase": 1.0}, "stiffness_profile.phase = 1.0"),
])
def test_bad_compliance_profiles_name_the_key(table: dict[str, object], words: str) -> None:
    with pytest.raises(ValueError) as exc:
        stiffness_profile_from_config(table)
    assert words in str(exc.value)


def test_a_sine_surface_takes_a_phase() -> None:
    """Before issue 19 a sine surface started at a zero crossing: a path had to be shifted by hand."""
    s = surface_from_config({"shape": "sine", "amplitude_m": 1e-3, "wavelength_m": 0.1, "phase_rad": math.pi / 2})
    assert s.x_m(0.0) == pytest.approx(1e-3)
    assert s.slope(0.0) == pytest.approx(0.0, abs=1e-12)
    assert s.slope(0.025) == pytest.approx(-1e-3 * 2 * math.pi / 0.1)
    flat_start = surface_from_config({"shape": "sine", "amplitude_m": 1e-3, "wavelength_m": 0.1})
    assert flat_start.x_m(0.0) == 0.0  # no phase: the same surface as before
    with pytest.raises(ValueError, match="surface.phase_rad = 'x'"):
        surface_from_config({"shape": "sine", "amplitude_m": 1e-3, "wavelength_m": 0.1, "phase_rad": "x"})


def test_the_touchdown_law_ramps_sigma_in_and_is_the_base_law_after() -> None:
    """Seed 002 Sec. 3: sigma reduced at contact, increased once stable; eq. 35's value after the ramp."""
    kw = {"m": 1000.0, "b": 2.0e5}
    soft = VariableDampingTouchdownController(0.002, sigma_rise_s=10.0, **kw)
    base = VariableDampingController(0.002, **kw)
    for c in (soft, base):
        c.reset(Observation(0.0, 0.0, 0.0, 5.0, 0.0))
    sig_soft, sig_base = [], []
    for i in range(1, 7501):  # 15 s, a constant 0.5 N error
        t = i * 0.002
        for c, out in ((soft, sig_soft), (base, sig_base)):
            c.step(Observation(t, 4.5, 0.0, 5.0, 0.0))
            out.append(c.signals()[0])
    assert sig_soft[0] == pytest.approx(sig_base[0] * 0.002 / 10.0, rel=1e-9)
    assert sig_soft[2499] == pytest.approx(sig_base[2499] * 0.5, rel=1e-9)  # t = 5 s: half-way
    assert sig_soft[-1] == pytest.approx(sig_base[-1], rel=1e-12)
    with pytest.raises(ValueError, match="parameter sigma_rise_s = 0.0"):
        VariableDampingTouchdownController(0.002, sigma_rise_s=0.0)


def test_the_mm_rig_reads_the_paper_in_mm() -> None:
    cfg = load_config(str(MM_RIG))
    for name in ("variable_damping", "variable_damping_touchdown", "impedance"):
        p = cfg.controllers[name].params
        assert p["m"] == 1000.0 and p["b"] == 2.0e5  # the paper's m = 1, b = 200 in N, mm, s
    assert cfg.bench is not None and cfg.bench.method == "variable_damping_touchdown"
    assert cfg.scenario["stiffness_profile"]["shape"] == "compliance_sine"


def _touchdown(tmp_path: Path, controller: str) -> tuple[int, float]:
    """The mm rig at fd = 1 N for 20 s (lockstep): (exit status, the largest true force, N)."""
    import io

    from hil.launch import run
    from hil.tools.recording import read_recording

    cfg = load_config(str(MM_RIG), ["task.fd_N=1.0", f'controller.name="{controller}"', "telemetry.enabled=false"])
    path = tmp_path / f"{controller}.mcap"
    status = run(cfg, lockstep=True, duration_s=20.0, record_path=str(path), out=io.StringIO())
    return status, float(np.max(read_recording(path).columns["f_true"]))


def test_at_1_N_the_soft_touchdown_stays_on_the_sheet(tmp_path: Path) -> None:
    """Issue 19: read in mm, the adaptive law overshot 116 % at 1 N and faulted; from the same start
    (on the sheet) it still swings to 88 % (its slow pair's damping ratio is 0.04), and with the
    touch-down Sec. 3 asks for it overshoots under half as much."""
    from hil.launch import EXIT_OK

    status_plain, peak_plain = _touchdown(tmp_path, "variable_damping")
    status_soft, peak_soft = _touchdown(tmp_path, "variable_damping_touchdown")
    assert peak_plain > 1.7  # fd = 1 N
    assert status_soft == EXIT_OK
    assert peak_soft < 1.5 and (peak_soft - 1.0) < 0.5 * (peak_plain - 1.0)
