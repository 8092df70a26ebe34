"""The lean tick's phases (issue 18, items 1 and 3): what each phase now resolves once, or skips on a
quiet tick, still gives bit for bit what the formula it replaced gave.

The force reference's settled profile against ``TaskConfig.fd_at`` on every rig's profile and on
crafted ones; the conditioner's cached axis offset against the dict it mirrors through tares and a
revert; the controller slot's bound ``signals`` and ``step`` through a failure and switches; the
stats window's pre-check against its own ``due``.
"""
from __future__ import annotations

import math
from pathlib import Path

import pytest

from controllers.base import Command, Controller, Observation
from hil.config.load import load_config
from hil.config.model import ForceStep, TaskConfig
from hil.runtime.condition import Conditioner
from hil.runtime.controller_slot import ControllerSlot
from hil.runtime.force_reference import ForceReference
from hil.runtime.sample_row import StatsWindow
from rigutil import ROOT

RIGS = sorted((ROOT / "deploy" / "rigs").glob("*.toml"))


def _bits(a: float, b: float) -> bool:
    return a == b and math.copysign(1.0, a) == math.copysign(1.0, b) or (a != a and b != b)


def _times(ref: ForceReference) -> list[float]:
    """Task times around every entry's start and ramp end and around ``settled_s``, plus a sweep."""
    out = [0.0, 1e-9, 0.0005, 3600.0, 7.2e4]
    for e in ref.task.force:
        for base in (e.t_s, e.t_s + e.ramp_s):
            out += [base + d for d in (-1e-3, -1e-9, 0.0, 1e-12, 1e-9, 1e-3)]
    s = ref.settled_s
    out += [s, math.nextafter(s, -math.inf), math.nextafter(s, math.inf), s + 1e-3, s * 2.0 + 1.0]
    out += [i * 0.0137 for i in range(2000)]
    return out


def _check_profile(task: TaskConfig, t0: float) -> None:
    ref = ForceReference(task)
    ref.start(t0)
    for tau in _times(ref):
        t = t0 + tau
        got = ref.update(t)
        want = task.fd_at(t - t0)  # the formula the tick called every tick before
        assert _bits(got, want), (task.force, tau, got, want)


@pytest.mark.parametrize("path", RIGS, ids=lambda p: p.stem)
def test_the_settled_force_profile_is_fd_at_bit_for_bit_on_every_rig(path: Path) -> None:
    _check_profile(load_config(str(path)).task, 0.0)
    _check_profile(load_config(str(path)).task, 1.234567)  # the approach starts at a loop time of its own


@pytest.mark.parametrize("force", [
    (ForceStep(0.0, 10.0, 0.5),),
    (ForceStep(0.0, 1e-6, 0.0), ForceStep(0.3, 3e-6, 0.0), ForceStep(0.7, 2e-6, 0.0)),  # steps, no ramps
    (ForceStep(0.0, 20.0, 10.0), ForceStep(1.0, 5.0, 0.1)),  # an earlier ramp still running past a later one
    (ForceStep(2.0, 7.3, 1.7), ForceStep(4.0, 0.1, 3.3), ForceStep(4.5, 12.9, 0.0)),
    (ForceStep(1e3, 3.3, 1e3),),  # a long profile: the margin scales with the time
])
def test_the_settled_force_profile_is_fd_at_bit_for_bit_on_crafted_profiles(force: tuple[ForceStep, ...]) -> None:
    _check_profile(TaskConfig(force=force), 0.0)
    _check_profile(TaskConfig(force=force), 9.87654321)


def test_a_manual_ramp_still_replaces_the_settled_profile() -> None:
    ref = ForceReference(TaskConfig(force=(ForceStep(0.0, 10.0, 0.5),)))
    ref.start(0.0)
    assert ref.update(100.0) == ref.settled_fd_N
    ref.set_profile(100.0, 4.0, 1.0)
    assert ref.update(100.5) == 10.0 + (4.0 - 10.0) * 0.5 and ref.update(200.0) == 4.0


def _old_force(cond: Conditioner, values: dict[str, float]) -> float:
    """The formula the conditioner's tick used: the offset looked up in its dict."""
    return cond._sign * (values[cond._key] - cond.offset[cond._key]) - cond._gravity


@pytest.mark.parametrize("rig_name", ["default", "seed001", "seed003"])
def test_the_cached_axis_offset_is_the_offset_dicts_through_tares_and_a_revert(rig_name: str) -> None:
    axis = load_config(str(ROOT / "deploy" / "rigs" / f"{rig_name}.toml")).force_axis
    cond = Conditioner(axis)
    comps = ("force.x", "force.y", "force.z", "torque.x", "torque.y", "torque.z")

    def reading(i: int) -> dict[str, float]:
        return {k: 0.1 * j + 1.7e-3 * math.sin(0.37 * i + j) + (3.21 if k == cond._key else 0.0)
                for j, k in enumerate(comps)}

    i = 0
    for phase in ("first", "again", "revert", "after"):
        if phase in ("first", "again"):
            cond.begin_tare()
        if phase == "revert":
            cond.revert()
        for _ in range(axis.tare_frames + 5):
            v = reading(i)
            got = cond.force(v, True)
            # the formula with the offset in use after this reading (a tare that ends on it applies
            # its offset at once, as before)
            assert _bits(got, _old_force(cond, v)), (phase, i)
            i += 1
        assert cond.is_tared


class _Ctrl(Controller):
    signal_names = ("a", "b")

    def __init__(self, dt_s: float, k: float, raw: bool = False, names: tuple[str, ...] = ("a", "b")) -> None:
        super().__init__(dt_s)
        self.k, self.seen, self.signal_names = k, [], names  # type: ignore[misc]
        self.force_input = "raw" if raw else "conditioned"  # type: ignore[misc]

    def reset(self, obs: Observation) -> None:
        self.seen.append(("reset", obs.f_N))

    def step(self, obs: Observation) -> Command:
        self.seen.append(("step", obs.f_N))
        return Command(x_cmd_m=self.k * obs.f_N)

    def signals(self) -> tuple[float, ...]:
        return (self.k, float(len(self.seen)))


def test_the_slots_bound_signals_and_step_follow_a_failure_and_each_switch() -> None:
    cfg = load_config(str(ROOT / "deploy" / "rigs" / "seed001.toml"))  # gravity_N set, no tare
    cond = Conditioner(cfg.force_axis)
    first = _Ctrl(0.001, 2.0)
    slot = ControllerSlot(first, cond)
    assert slot.step(0.0, 1.5, 0.0, 1.0, 0.0).x_cmd_m == 3.0 and slot.signals() == (2.0, 1.0)
    slot.ok = False  # the loop's controller fault
    assert all(v != v for v in slot.signals()) and len(slot.signals()) == 2
    slot.ok = True  # a resume
    assert slot.signals() == (2.0, 1.0)
    raw = _Ctrl(0.001, 1.0, raw=True)
    assert slot.switch(raw, 0.0, 1.5, 0.0, 1.0, 0.0)
    assert slot.step(0.0, 1.5, 0.0, 1.0, 0.0).x_cmd_m == cond.with_gravity(1.5)  # the raw force, gravity back
    assert raw.seen == [("reset", cond.with_gravity(1.5)), ("step", cond.with_gravity(1.5))]
    assert slot.signals() == (1.0, 2.0) and len(first.seen) == 1
    other = _Ctrl(0.001, 5.0, names=("c",))
    assert not slot.switch(other, 0.0, 1.5, 0.0, 1.0, 0.0)  # not the run's columns: NaN
    assert slot.step(0.0, 1.0, 0.0, 1.0, 0.0).x_cmd_m == 5.0
    assert all(v != v for v in slot.signals())
    assert slot.switch(_Ctrl(0.001, 7.0), 0.0, 1.5, 0.0, 1.0, 0.0) and slot.signals() == (7.0, 1.0)


def test_the_loops_stats_precheck_agrees_with_due_on_every_tick() -> None:
    for period_s in (0.002, 0.001, 1e-4, 0.006):
        a, b = StatsWindow(1.0), StatsWindow(1.0)
        for k in range(int(3.5 / period_s)):
            t = k * period_s
            assert (t >= a.next_s and a.due(t)) == b.due(t)
        assert a.next_s == b.next_s == 4.0
