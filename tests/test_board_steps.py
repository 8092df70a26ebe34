"""Seed 001's writing board gains height steps (issue 19, finding 6: a sheet's edge, a seam): the
``steps`` scenario key and ``sim_devices.plants.board.BoardSurface``'s ``steps``.

Its error on a bad value, and its effect on a known case: the board's height and gradient across a
sharp and a bevelled edge, and the world's true force rising by ``k * height`` when the pen,
pressed at rest, has the edge moved under it (the rig's board, no controller: the axes hold).
"""
from __future__ import annotations

import math
import tomllib
from typing import Any

import pytest

from hil.config.binding import scenario_for_run
from hil.config.load import parse_config
from rigutil import ROOT, assert_config_errors
from sim_devices.plants.board import BoardSurface
from sim_devices.worlds.registry import make_world

RIG = ROOT / "deploy" / "rigs" / "seed001.toml"


def test_a_sharp_step_raises_the_board_beyond_its_edge() -> None:
    flat = BoardSurface(0.001, 0.0, 0.0, ())
    stepped = BoardSurface(0.001, 0.0, 0.0, (), ((0.01, 2e-4, 0.0, 0.0),))
    assert stepped.x_m(0.0099, 0.05) == flat.x_m(0.0099, 0.05) == 0.001
    assert stepped.x_m(0.0101, 0.05) == pytest.approx(0.001 - 2e-4)  # toward the pen: x falls by the height
    assert stepped.gradient(0.0101, 0.0) == (0.0, 0.0)  # a sharp edge has no slope for the damper


def test_a_bevelled_step_along_a_diagonal_has_its_slope_across_the_edge() -> None:
    d = math.pi / 4
    b = BoardSurface(0.0, 0.0, 0.0, (), ((0.0, 1e-4, d, 0.002),))
    c = 0.001  # halfway across the bevel, along the edge's normal
    u = v = c / math.sqrt(2.0)
    assert b.x_m(u, v) == pytest.approx(-0.5e-4)
    gu, gv = b.gradient(u, v)
    assert (gu, gv) == (pytest.approx(-0.05 * math.cos(d)), pytest.approx(-0.05 * math.sin(d)))
    assert b.gradient(0.01, 0.01) == (0.0, 0.0)


def test_a_step_the_start_point_is_past_keeps_the_start_gap() -> None:
    b = BoardSurface(0.001, 0.0, 0.0, (), ((-0.01, 3e-4, 0.0, 0.0),))
    assert b.x_m(0.0, 0.0) == 0.001 and b.x_m(-0.02, 0.0) == pytest.approx(0.001 + 3e-4)


def _dict(**scenario: Any) -> dict[str, Any]:
    d = tomllib.loads(RIG.read_text())
    d["scenario"].update(scenario)
    return d


def test_bad_steps_are_refused_naming_the_key() -> None:
    def set_(v: Any):
        return lambda d: d["scenario"].update(steps=v)

    assert_config_errors(RIG, [
        (set_({"at_m": 0.0}), "scenario.steps", "expected a list of { at_m, height_m, direction_rad, width_m }"),
        (set_([{"at_m": 0.01}]), "scenario.steps.0.height_m", "required"),
        (set_([{"at_m": 0.01, "height_m": 0.05}]), "scenario.steps.0.height_m", "[-0.01, 0.01]"),
        (set_([{"at_m": 0.01, "height_m": 1e-4, "width_m": -1.0}]), "scenario.steps.0.width_m", "[0, 0.1]"),
        (set_([{"at_m": 0.01, "height_m": 1e-4, "rise": 1}]), "scenario.steps.0.rise", "unknown key"),
    ])


def test_the_world_feels_a_step_moved_under_a_pressed_pen() -> None:
    """The same world with and without a 0.1 mm step at u = 0: the pen is pressed 0.2 mm into the
    board at u < 0, then the u axis is moved past the edge (the plant's axes driven directly); the
    contact force rises by k * 0.1 mm (the rig's 3e4 N/m: 3 N) only with the step."""
    forces = {}
    for name, steps in (("flat", []), ("step", [{"at_m": 0.0, "height_m": 1e-4}])):
        d = _dict(tilt_u_rad=0.0, tilt_v_rad=0.0, waves=[], steps=steps, tool_mass_kg=0.0, noise_std_N=0.0,
                  damping_Ns_per_m=0.0, start_gap_m=0.0)
        world = make_world(scenario_for_run(parse_config(d, str(RIG))))
        try:
            p = world.plant
            out = []
            p.x_axis.set_target(2e-4)
            for u in (-0.001, 0.001):
                p.u_axis.set_target(u)
                p.advance(p.t_s + 1.0)  # the 30 Hz inner loops settle well within a second
                out.append(p.f_N)
            forces[name] = out
        finally:
            world.close()
    assert forces["flat"] == [pytest.approx(6.0), pytest.approx(6.0)]
    # the step lies beyond u = 0 and the start point (u = 0) is on its edge: counted from there
    assert forces["step"][1] - forces["step"][0] == pytest.approx(3.0)
