"""Motion-axis path shapes (``hil.config.model.PathConfig``): line, sine, points, and their config errors."""
from __future__ import annotations

import math

import pytest

from hil.config.load import load_config
from hil.errors import ConfigError
from rigutil import ROOT

SEED000 = str(ROOT / "deploy" / "rigs" / "seed000.toml")


def _path(text: str):
    return load_config(SEED000, [f"axes.feed.path={text}"]).motion_axes[0].path


def test_sine_path_offsets_end_and_peak_speed() -> None:
    p = _path('{ shape = "sine", amplitude_m = 0.002, period_s = 4.0, cycles = 1.5, start_s = 1.0 }')
    assert p.offset_m(0.5) == 0.0
    assert p.offset_m(2.0) == pytest.approx(0.002)
    assert p.offset_m(4.0) == pytest.approx(-0.002)
    assert p.end_s == pytest.approx(7.0)
    assert p.offset_m(7.5) == 0.0
    assert p.speed_m_per_s == pytest.approx(2 * math.pi * 0.002 / 4.0)


def test_points_path_interpolates_and_holds_its_last_point() -> None:
    p = _path('{ shape = "points", times_s = [0, 1, 3], points_m = [0, 0.01, -0.01], start_s = 2 }')
    assert p.offset_m(2.5) == pytest.approx(0.005)
    assert p.offset_m(4.0) == pytest.approx(0.0)
    assert p.offset_m(9.0) == pytest.approx(-0.01)
    assert p.end_s == pytest.approx(5.0)
    assert p.speed_m_per_s == pytest.approx(0.01)


def test_line_path_is_unchanged() -> None:
    p = _path('{ shape = "line", speed_m_per_s = 0.01, length_m = -0.02 }')
    assert p.offset_m(1.0) == pytest.approx(-0.01)
    assert p.end_s == pytest.approx(2.0)


@pytest.mark.parametrize("text, key, words", [
    ('{ shape = "sine", amplitude_m = 0.002, period_s = 4.0, cycles = 1.3 }', "cycles", "half periods"),
    ('{ shape = "sine", amplitude_m = 0.002, period_s = 4.0 }', "cycles", "required"),
    ('{ shape = "sine", amplitude_m = 5.0, period_s = 1.0, cycles = 1 }', "amplitude_m", "10 m/s"),
    ('{ shape = "points", times_s = [0, 1], points_m = [0] }', "points_m", "one displacement per time"),
    ('{ shape = "points", times_s = [1, 2], points_m = [0, 1] }', "times_s", "time 0"),
    ('{ shape = "points", times_s = [0, 2, 2], points_m = [0, 0.1, 0.2] }', "times_s", "increasing"),
    ('{ shape = "points", times_s = [0, 1], points_m = [0, "x"] }', "points_m", "list of numbers"),
    ('{ shape = "points", times_s = [0, 0.001], points_m = [0, 1.0] }', "points_m", "10 m/s"),
    ('{ shape = "points", times_s = [0, 1], points_m = [0, 0.1], speed_m_per_s = 1 }', "speed_m_per_s", "unknown key"),
    ('{ shape = "spiral" }', "shape", "'points'"),
])
def test_bad_paths_name_the_key(text: str, key: str, words: str) -> None:
    with pytest.raises(ConfigError) as exc:
        _path(text)
    assert exc.value.key == f"axes.feed.path.{key}"
    assert words in str(exc.value)


def test_a_sum_path_adds_a_sine_and_a_drift_without_points() -> None:
    """Issue 19: a sine plus a drift took a 401-point ``points`` path; a ``sum`` says it in two parts."""
    p = _path('{ shape = "sum", start_s = 1.0, parts = ['
              '{ shape = "sine", amplitude_m = 0.002, period_s = 4.0, cycles = 2 }, '
              '{ shape = "line", speed_m_per_s = 0.001, length_m = 0.01, start_s = 0.5 } ] }')
    assert p.offset_m(0.9) == 0.0
    assert p.offset_m(2.0) == pytest.approx(0.002 + 0.0005)  # a quarter period in, half a second of drift
    assert p.offset_m(4.0) == pytest.approx(-0.002 + 0.0025)
    assert p.end_s == pytest.approx(1.0 + 10.5)  # the line ends last (0.5 s + 10 s after the sum's start)
    assert p.offset_m(20.0) == pytest.approx(0.01)
    assert p.speed_m_per_s == pytest.approx(2 * math.pi * 0.002 / 4.0 + 0.001)


def test_a_sine_with_a_ramp_in_starts_at_rest_and_reaches_its_amplitude() -> None:
    plain = _path('{ shape = "sine", amplitude_m = 0.002, period_s = 1.0, cycles = 4 }')
    gentle = _path('{ shape = "sine", amplitude_m = 0.002, period_s = 1.0, cycles = 4, ramp_in_s = 2.0 }')
    dt = 1e-6
    assert plain.offset_m(dt) / dt == pytest.approx(2 * math.pi * 0.002, rel=1e-3)  # the old sine: full speed at once
    assert abs(gentle.offset_m(dt) / dt) < 1e-6  # the gentle one starts at rest
    assert gentle.offset_m(0.25) == pytest.approx(0.002 * 0.5 * (1 - math.cos(math.pi * 0.125)))
    assert gentle.offset_m(2.25) == pytest.approx(plain.offset_m(2.25))  # whole after the ramp
    assert gentle.speed_m_per_s == pytest.approx(0.002 * (2 * math.pi + math.pi / 4.0))


@pytest.mark.parametrize("text, key, words", [
    ('{ shape = "sum" }', "parts", "required"),
    ('{ shape = "sum", parts = [] }', "parts", "a list of 1 to 16 paths"),
    ('{ shape = "sum", parts = [{ shape = "sum", parts = [] }] }', "parts.0.shape", "'points'"),
    ('{ shape = "sum", parts = [{ shape = "line", speed_m_per_s = 0.01 }] }', "parts.0.length_m", "required"),
    ('{ shape = "sum", parts = [{ shape = "line", speed_m_per_s = 0.01, length_m = 1, lenght = 2 }] }',
     "parts.0.lenght", "unknown key"),
    ('{ shape = "sum", parts = [{ shape = "line", speed_m_per_s = 6, length_m = 1 }, '
     '{ shape = "line", speed_m_per_s = 6, length_m = 1 }] }', "parts", "add up to at most 10 m/s"),
    ('{ shape = "sine", amplitude_m = 0.002, period_s = 1.0, cycles = 1, ramp_in_s = 2.0 }', "ramp_in_s", "[0, 1]"),
    ('{ shape = "sine", amplitude_m = 1.0, period_s = 1.0, cycles = 1, ramp_in_s = 0.1 }', "amplitude_m", "ramp-in"),
])
def test_bad_sum_and_ramp_in_paths_name_the_key(text: str, key: str, words: str) -> None:
    with pytest.raises(ConfigError) as exc:
        _path(text)
    assert exc.value.key == f"axes.feed.path.{key}"
    assert words in str(exc.value)
