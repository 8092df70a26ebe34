"""The papers' own baseline (issue 19, item 2): impedance towards a fixed reference from estimates.

Seed 001 eqs. 17-23 and seed 004 eqs. 2-6: ``m e'' + b e' + k e = fd - f``, ``x_cmd = x_r + e``,
``x_r = x_home + surface_m + fd / k_e_hat``. The law is checked by hand on known inputs, and in
closed loop against a spring (the steady error of 001 eq. 21 / 004 eq. 6).
"""
from __future__ import annotations

import math

import pytest

from controllers.base import Observation
from controllers.impedance import FixedReferenceController
from controllers.impedance import ImpedanceFilter


def test_one_step_is_the_equation_by_hand() -> None:
    """x_r = home + surface + fd / k_e_hat; the offset is one ZOH step of m e'' + b e' + k e = fd - f."""
    dt, m, b, k = 1e-3, 1.0, 1000.0, 2.0e4
    c = FixedReferenceController(dt, m=m, b=b, k=k, surface_m=0.001, stiffness_N_per_m=3.0e4)
    home, fd, f = 0.002, 4.0, 1.0
    x_r = home + 0.001 + fd / 3.0e4
    c.reset(Observation(0.0, 0.0, x_r, 0.0, home))  # the axis stands at the reference: e starts at 0
    cmd = c.step(Observation(dt, f, x_r, fd, home))
    (_p11, _p12), (_p21, _p22), (g1, _g2) = ImpedanceFilter(dt, m, b, k).coefficients
    assert c.x_r_m == pytest.approx(x_r, rel=1e-12)
    assert cmd.x_cmd_m == pytest.approx(x_r + g1 * (fd - f), rel=1e-12)
    # g1 is the ZOH integral of the impulse response: for small dt about (fd - f) dt^2 / (2 m)
    assert g1 == pytest.approx(dt * dt / (2 * m), rel=0.5)


def test_the_start_is_bumpless_from_a_lifted_position() -> None:
    """The runtime restarts a controller after a lift with xd = the lifted position, then steps with
    xd = home: the first command is where the axis stands, not a jump to x_r."""
    c = FixedReferenceController(1e-3, surface_m=0.001, stiffness_N_per_m=3.0e4)
    lifted = -0.002
    c.reset(Observation(0.0, 0.0, lifted, 0.0, lifted))
    cmd = c.step(Observation(1e-3, 0.0, lifted, 0.0, 0.0))
    x_r = 0.001  # fd = 0: home + surface_m
    (p11, _p12), _row1, _g = ImpedanceFilter(1e-3, c.m, c.b, c.k).coefficients
    # one period of the filter from rest at e = lifted - x_r: 22 um towards x_r, not the 3 mm jump
    assert cmd.x_cmd_m == pytest.approx(x_r + p11 * (lifted - x_r), rel=1e-12)
    assert abs(cmd.x_cmd_m - lifted) < 5e-5


def test_infinite_stiffness_estimate_drops_the_fd_term() -> None:
    """004 eq. 6 as printed: x_r = x'_e alone."""
    c = FixedReferenceController(1e-3, k=1000.0, b=300.0, surface_m=0.001, stiffness_N_per_m=math.inf)
    assert c.reference_m(Observation(0.0, 0.0, 0.0, 10.0, 0.0)) == pytest.approx(0.001)


def _settle(c: FixedReferenceController, k_e: float, x_e: float, fd: float, n: int = 20000) -> float:
    """Closed loop on an ideal axis against f = k_e (x - x_e): the last force, N."""
    dt = c.dt_s
    x, f = 0.0, 0.0
    c.reset(Observation(0.0, 0.0, x, fd, 0.0))
    for i in range(n):
        x = c.step(Observation(i * dt, f, x, fd, 0.0)).x_cmd_m or 0.0
        f = max(0.0, k_e * (x - x_e))
    return f


@pytest.mark.parametrize("dx_e", [0.0, 2.0e-4, -2.0e-4])
def test_steady_error_is_eq_21(dx_e: float) -> None:
    """fd - f = k (fd + k_e x_e - k_e x_r) / (k + k_e): zero with exact estimates (eq. 22), and the
    error eq. 23 names when the surface is dx_e off its estimate (the k = 0 law would have none)."""
    k, k_e, fd, x_e_hat = 2.0e4, 3.0e4, 4.0, 0.001
    c = FixedReferenceController(1e-3, m=1.0, b=1000.0, k=k, surface_m=x_e_hat, stiffness_N_per_m=k_e)
    x_e = x_e_hat + dx_e
    f = _settle(c, k_e, x_e, fd)
    x_r = x_e_hat + fd / k_e
    assert fd - f == pytest.approx(k * (fd + k_e * x_e - k_e * x_r) / (k + k_e), abs=1e-6)
    if dx_e != 0.0:
        assert abs(fd - f) > 1.0  # 1.2 N for 0.2 mm: the fixed reference does not adapt


@pytest.mark.parametrize("kw, words", [
    ({"k": 0.0}, "parameter k = 0.0"),
    ({"b": 0.0}, "parameter b = 0.0"),
    ({"stiffness_N_per_m": 0.0}, "parameter stiffness_N_per_m = 0.0"),
    ({"surface_m": 20.0}, "parameter surface_m = 20.0"),
    ({"surface_m": True}, "expected a number"),
])
def test_bad_parameters_name_themselves(kw: dict[str, float], words: str) -> None:
    with pytest.raises(ValueError, match=words):
        FixedReferenceController(1e-3, **kw)
