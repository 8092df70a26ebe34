"""The force-axis world's step made cheaper without moving a float (issue 18 item 3, lockstep speed).

Each reworked formula is compared bit for bit with the one it replaced (kept here as the
reference), edge values included (NaN, infinities, the bump's edge, the traverse's end), and the
fast worlds of the force-axis rigs are stepped through contact, release and the traverse and
compared with the digest the tree gave before the rework.
"""
from __future__ import annotations

import hashlib
import math
import random
import struct
from pathlib import Path

import pytest

from hil.config.binding import scenario_for_run
from hil.config.load import load_config
from sim_devices.fast.ft import FastKwr75
from sim_devices.faults import FaultSchedule, FaultSpec
from sim_devices.plants.physics import Environment, PositionAxis, advance_axis
from sim_devices.plants.surfaces import ArcSurface, FlatSurface
from sim_devices.plants.target import MovingTargetPlant
from sim_devices.twins.base import TwinHandle
from sim_devices.twins.kwr75.kind import Kwr75Kind
from sim_devices.worlds.base import twins_made
from sim_devices.worlds.force_axis import _Traversed
from sim_devices.worlds.registry import make_world

RIGS = Path(__file__).resolve().parents[1] / "deploy" / "rigs"
#: ``_trace_digest(rig, 3000)`` of the tree before the rework (issue 18's session 5 start)
BEFORE = {"default": "879ae037eaef7a75", "seed002": "ebb4dbecd8821059", "seed002-mm": "b9f560646ad078e0",
          "seed004": "5f3410266156044e"}
EDGES = (0.0, -0.0, 1e-300, -1e-300, 0.02, 0.1, -0.1, 0.12, -0.08, 0.04, 1.0, math.inf, -math.inf, math.nan)


def _bits(v: float) -> bytes:
    return struct.pack("<d", v)


def _same(a: float, b: float) -> bool:
    return _bits(a) == _bits(b) or (math.isnan(a) and math.isnan(b))


def _old_arc_x(sf: ArcSurface, s_m: float) -> float:
    ds = max(-sf.half_width_m, min(sf.half_width_m, s_m - sf.apex_s_m))
    r = sf.radius_m
    return sf.apex_x_m + ds * ds / (r + math.sqrt(max(0.0, r * r - ds * ds)))


def _old_arc_slope(sf: ArcSurface, s_m: float) -> float:
    ds = s_m - sf.apex_s_m
    if abs(ds) > sf.half_width_m:
        return 0.0
    root = math.sqrt(max(0.0, sf.radius_m**2 - ds * ds))
    return ds / root if root > 0.0 else math.copysign(math.inf, ds)


def _old_contact(env: Environment, t_s: float, x_m: float, v_mps: float) -> float:
    feed, start = env.feed_m_per_s, env.feed_start_s
    s = feed * max(0.0, t_s - start)
    p = x_m - env.surface.x_m(s)
    if p <= 0.0:
        return 0.0
    p_dot = v_mps - (0.0 if t_s <= start or feed == 0.0 else env.surface.slope(s) * feed)
    k = env.stiffness_N_per_m if env.stiffness_profile is None else \
        env.stiffness_N_per_m * env.stiffness_profile.factor(s)
    return max(0.0, k * p + env.damping_Ns_per_m * p_dot)


def _samples(rng: random.Random, n: int, scale: float) -> list[float]:
    return list(EDGES) + [rng.uniform(-scale, scale) for _ in range(n)]


@pytest.mark.parametrize("half_width", [None, 0.03])
def test_the_bump_gives_the_old_floats(half_width: float | None) -> None:
    sf = ArcSurface(0.1, apex_s_m=0.02, apex_x_m=-0.001, half_width_m=half_width)
    for s in _samples(random.Random(1), 4000, 0.15):
        assert _same(sf.x_m(s), _old_arc_x(sf, s)), s
        assert _same(sf.slope(s), _old_arc_slope(sf, s)), s


def test_the_traversed_surface_and_the_contact_give_the_old_floats() -> None:
    rng = random.Random(2)
    bump = ArcSurface(0.1, apex_s_m=0.02)
    trav = _Traversed(bump, 0.001 - bump.x_m(0.0), 0.04)
    for s in _samples(rng, 2000, 0.1):
        old = bump.x_m(min(s, 0.04)) + (0.001 - bump.x_m(0.0))
        assert _same(trav.x_m(s), old), s
    for surface, damping in ((trav, 20.0), (FlatSurface(0.0), 0.0)):
        env = Environment(surface, stiffness_N_per_m=1e4, damping_Ns_per_m=damping, feed_m_per_s=1e-3,
                          feed_start_s=3.0)
        for t in _samples(rng, 300, 50.0):
            for x in _samples(rng, 10, 0.003):
                v = rng.choice((0.0, -0.0, rng.uniform(-0.01, 0.01), math.nan))
                assert _same(env.contact_force_N(t, x, v), _old_contact(env, t, x, v)), (t, x, v)


def test_the_moving_target_contact_and_axis_steps_give_the_old_floats() -> None:
    """``advance_axis``'s fast path and the inlined contact against the properties they stand for."""
    def plant() -> MovingTargetPlant:
        return MovingTargetPlant(PositionAxis(delay_s=0.002), PositionAxis(bandwidth_hz=50.0, delay_s=0.001),
                                 start_gap_m=0.001, stiffness_N_per_m=1e4, damping_Ns_per_m=15.0)

    new, ref = plant(), plant()
    rng = random.Random(3)
    for k in range(1, 1500):
        t = k * 1e-3
        xa, xt = rng.uniform(-0.002, 0.004), rng.uniform(-0.001, 0.001)
        new.axis.set_target(xa)
        new.target_axis.set_target(xt)
        new.advance(t)
        ref.axis.set_target(xa)
        ref.target_axis.set_target(xt)
        for axis in (ref.axis, ref.target_axis):  # the old advance_axis: the properties and the full check
            n = round((t - axis.t_s) / 1e-3)
            if n > 0:
                axis._run_until_ns(axis._t_ns + n * 1_000_000, 1_000_000)
            if t - axis.t_s > 1e-12:
                axis.step(t - axis.t_s)
        p = ref.axis.x_m - ref.target_x_m
        f = 0.0 if p <= 0.0 else max(0.0, ref.stiffness_N_per_m * p
                                     + ref.damping_Ns_per_m * (ref.axis.v_mps - ref.target_axis.v_mps))
        assert (new.axis._t_ns, new.axis.x_m, new.axis.v_mps, new.target_axis.x_m, new.f_N) == \
            (ref.axis._t_ns, ref.axis.x_m, ref.axis.v_mps, ref.target_axis.x_m, f), k


def test_advance_axis_still_refuses_a_bad_step() -> None:
    axis = PositionAxis()
    for bad in (2.0, 1.5, 3, True):  # steps past 1 s, as a float, an int and a bool
        with pytest.raises(ValueError, match="dt_s"):
            advance_axis(axis, 10.0, bad)
    advance_axis(axis, 0.5, 1e-3)
    assert axis._t_ns == 500_000_000


def test_the_fast_sensor_frame_is_the_old_one() -> None:
    ft = FastKwr75((0.2, -0.3, 1.5, 0.01, -0.005, 0.002), "A")
    g = 9.80665

    def old(w: tuple[float, ...]) -> tuple[float, ...] | None:
        f32 = struct.Struct("<6f")
        try:
            kgf = f32.unpack(f32.pack(*(a / g + o for a, o in zip(w, ft._offset_kgf))))
        except (OverflowError, struct.error):
            return None
        for v, lim in zip(kgf, ft._limits_kgf):
            if not abs(v) <= lim:
                return None
        return tuple(v * g for v in kgf)

    rng = random.Random(4)
    for _ in range(3000):
        w = [rng.uniform(-80.0, 80.0) for _ in range(3)] + [rng.uniform(-3.0, 3.0) for _ in range(3)]
        if rng.random() < 0.2:
            w[rng.randrange(6)] = rng.choice([math.nan, math.inf, -math.inf, 1e39, 1e4])
        assert ft._frame(tuple(w)) == old(tuple(w)), w


def test_only_the_twins_that_step_are_stepped_and_a_fault_goes_on() -> None:
    """A KWR75's ``corrupt`` lasts its count of steps; a kind without ``each_step`` is not called."""
    class Twin:
        corrupted = 0

        def sim_corrupt_next_frame(self) -> None:
            self.corrupted += 1

    ft = Twin()
    twins = {"ft": TwinHandle("ft", "kwr75", ft, None, kinder=Kwr75Kind())}
    schedule = FaultSchedule((FaultSpec(0.002, "ft", "corrupt", 3),))
    for k in range(1, 10):
        schedule.step(k * 1e-3, twins)
    assert ft.corrupted == 3 and [s.fault for _, s in schedule.fired] == ["corrupt"]
    assert [twin for _, twin in schedule._each] == [ft]


def _trace_digest(rig: str, steps: int) -> str:
    """Fast world of ``rig`` driven into contact, wobbled and traversed: a digest of what it computes."""
    cfg = load_config(str(RIGS / f"{rig}.toml"))
    with twins_made("fast"):
        world = make_world(scenario_for_run(cfg, 7))
    try:
        b = world.binding
        sensor = world.twins[b.sensor].twin
        drives = [h.twin for n, h in world.twins.items() if n != b.sensor]
        sensor.start()
        world.advance_to(0.01)
        for d in drives:
            d.set_limits(-0.05, 0.05, 0.05)
            d.enable()
        h = hashlib.sha256()
        for k in range(steps):
            for i, d in enumerate(drives):
                x = min(0.003, 1e-6 * k) + 2e-4 * math.sin(k * 0.01 * (i + 1))
                d.target_counts = round(x * d.counts_per_m)
            world.advance_to(0.01 + (k + 1) * 0.002)
            w, fresh = sensor.take()
            vals = [world.f_true_N] + [d.actual_counts for d in drives] + list(w or ()) + [float(fresh)]
            h.update(struct.pack(f"<{len(vals)}d", *vals))
        return h.hexdigest()[:16]
    finally:
        world.close()


@pytest.mark.parametrize("rig", sorted(BEFORE))
def test_the_fast_world_computes_what_it_did(rig: str) -> None:
    assert _trace_digest(rig, 3000) == BEFORE[rig]
