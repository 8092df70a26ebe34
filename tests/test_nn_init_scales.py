"""Seed 000's network: the per-layer initial weight scales, the choice the paper leaves open.

The issue observed that one ``init_scale`` for both layers could not be set apart, and that at
0.1 the hidden units are nearly linear and tiny, so the network is mostly its output bias (an
integrator of the force error). These tests pin the keys' errors, that the old single scale is
kept bit for bit (the shipped rigs' recordings depend on it), and the keys' effect.
"""
from __future__ import annotations

import pytest

from controllers.base import Observation
from controllers.nn_impedance import N_INPUTS, NnImpedanceController
from rigutil import ROOT, assert_config_errors

WOOD = ROOT / "deploy" / "rigs" / "seed000.toml"


def test_equal_layer_scales_draw_the_single_scale_weights_bit_for_bit() -> None:
    for s in (0.0, 0.1, 0.7):
        one = NnImpedanceController(init_scale=s, seed=3).weights()
        two = NnImpedanceController(init_scale=9.0, init_scale_hidden=s, init_scale_output=s, seed=3).weights()
        assert one == two


def test_each_layer_takes_its_own_scale() -> None:
    c = NnImpedanceController(init_scale_hidden=1.0, init_scale_output=0.01, n_hidden=32, seed=0)
    w1, w2, b2 = c.weights()
    hidden = [abs(w) for row in w1 for w in row]
    assert len(hidden) == 32 * N_INPUTS
    assert max(hidden) <= 1.0 and max(hidden) > 0.9  # 128 draws span the interval
    assert max(abs(w) for w in (*w2, b2)) <= 0.01
    only_out = NnImpedanceController(init_scale_hidden=0.0, init_scale_output=0.5, seed=0).weights()
    assert all(w == 0.0 for row in only_out[0] for w in row) and any(w != 0.0 for w in only_out[1])


def test_larger_hidden_weights_make_the_hidden_layer_part_of_the_output() -> None:
    """At 0.1 / 0.1 the hidden units' share of phi is small against the bias after the same training;
    at 1.0 for the hidden layer it is not (the network is no longer only an integrator)."""

    def hidden_share(**kw: float) -> float:
        c = NnImpedanceController(force_scale_N=5.0, velocity_scale_mps=0.025, **kw)
        c.reset(Observation(0.0, 0.0, 0.0, 5.0))
        for k in range(1, 200):  # in contact, a force error that changes sign
            f = 5.0 + (2.0 if (k // 25) % 2 else -2.0)
            c.step(Observation(k / 166.0, f, 1e-4 * (k % 7), 5.0))
        w1, w2, b2 = c.weights()
        phi = c.signals()[0]
        return abs(phi - b2) / max(abs(phi), 1e-12)

    assert hidden_share(init_scale=0.1) < 0.5 * hidden_share(init_scale_hidden=1.0, init_scale_output=0.1)


def test_bad_layer_scales_are_refused_naming_the_key() -> None:
    for key in ("init_scale_hidden", "init_scale_output"):
        for bad in (-0.1, 11.0, float("nan")):
            with pytest.raises(ValueError, match=key):
                NnImpedanceController(**{key: bad})

    def set_(key: str, value: object):
        return lambda d: d["controllers"]["nn_impedance"].__setitem__(key, value)

    assert_config_errors(WOOD, [
        (set_("init_scale_hidden", -1.0), "controllers.nn_impedance.init_scale_hidden", "init_scale_hidden"),
        (set_("init_scale_output", 20.0), "controllers.nn_impedance.init_scale_output", "init_scale_output"),
    ])
