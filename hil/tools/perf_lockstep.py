"""``hil perf lockstep``: how many times faster than real time a rig runs in lockstep, recording.

The rig runs as ``hil run RIG --lockstep --duration S --no-telemetry --record TMP`` would (the
same ``hil.launch.run``, recording to a temporary file that is removed afterwards), and the figure is
``realtime_multiple = sim_s / wall_s``: the loop time simulated over the wall time its ticks took.
A second, instrumented run of the same rig and length then splits the tick into parts (µs of wall
time per tick): the simulated world and its twins (``Rig.advance``), the drivers
(``Device.read`` / ``Device.write``), the controller (``step`` and ``signals``), the sample ring
(``SampleRing.push``), the recording (``Sidecar.drain``, which in lockstep runs in this process
every ``hil.run_services.LOCKSTEP_DRAIN_TICKS`` ticks) and the rest of the loop (conditioning, safety, mode
logic, bookkeeping: the tick's wall time less the named parts).

Decisions taken here:

* ``wall_s`` is the wall time of the ticks alone (``report["loop_wall_s"]`` of ``hil.launch.run``),
  from the first tick to the end of the safe stop: bring-up, imports, opening the recording and
  finishing it after the loop are fixed costs of a run, not of simulated time, and a 20 s run
  would otherwise be measured mostly by them. ``run_wall_s`` (the whole ``run()`` call) is printed
  and written too. Assumed: the issue asks for the simulation's speed.
* ``sim_s`` is the ticks run times the period, so it includes the safe stop's retract after the
  duration (about 1 s on the default rig): those ticks are simulated and timed like the others.
* The multiple comes from the plain run; the parts come from the second run. The parts are
  found by wrapping those methods on their classes for the length of that run only, and restored
  after: the runtime itself carries no timers. Assumed: a benchmark may instrument, the loop may
  not. A timer costs about 0.6 µs a call (7 calls a tick on the default rig), measured on a
  trivial method right after the run: each part is given less its timers' share inside the timed
  span, and ``timers`` (the whole cost of the timers) is its own figure, so ``other`` is the
  loop's own logic (conditioning, safety, modes, the clock, the tick's bookkeeping).
* Telemetry is off (``--no-telemetry``): zenoh would measure the network stack, not the rig.
* ``cpu_s`` (the process's CPU time over the ticks) and ``cpu_multiple`` are written beside the
  wall figures: on a shared machine another busy process steals wall time, rarely CPU time, so
  the two side by side say whether a slow figure was the code or the neighbours.
* ``tick_us_p50`` (and ``tick_us_p99``) are percentiles of the wall time of each whole tick of the
  plain run, world step and recording drains included (``ControlLoop.tick``, whose end steps the
  world): the loop's own execution histogram stops before the world's step, so it would leave out
  most of a lockstep tick. It is timed by wrapping ``tick`` for the plain run: two clock reads
  and an append per tick (~0.2 µs, under 1 % of the default rig's tick), which the multiple
  then includes. Nearest-rank percentiles of the exact times (ns), not the loop histogram's
  1 µs bins; the safe stop's ticks are among them, as in ``sim_s``.
* ``--twins fast`` measures the same runs on the rig's fast twins (``hil.runtime.fast_devices``): the
  ``drivers`` part is then the fast devices' ``read`` and ``write`` (they are ``Device`` subclasses,
  so the same wrappers time them), and ``world`` includes the fast twins' models.
* A rig whose devices are not all simulated is refused with a ``ConfigError`` naming its path:
  lockstep needs the simulated world.
"""
from __future__ import annotations

import contextlib
import dataclasses
import functools
import io
import json
import math
import os
import tempfile
import time
from collections.abc import Callable, Iterator
from typing import Any

from hil.config.load import load_config
from hil.config.model import RigConfig
from hil.errors import ConfigError

#: the simulated seconds a measurement runs by default
DEFAULT_SECONDS = 20.0
#: the parts of a tick, in print order (``other`` is what is left of the tick's wall time)
PARTS = ("world", "drivers", "controller", "ring", "recording", "other")
#: calls of a trivial method timed to find what the part timers cost themselves
CALIBRATION_CALLS = 20_000


def _lockstep_config(rig_path: str) -> RigConfig:
    """The rig's config with telemetry off.

    Raises:
        ConfigError: the config is invalid, or its devices are hardware.
    """
    cfg = load_config(rig_path)
    if not cfg.simulated:
        raise ConfigError(cfg.path, "devices", "hardware URLs",
                          "a simulated rig (every device sim://): lockstep runs the simulated world")
    return dataclasses.replace(cfg, telemetry=dataclasses.replace(cfg.telemetry, enabled=False))


def _run_once(cfg: RigConfig, seconds: float, tick_ns: list[int] | None = None, twins: str = "wire") -> dict[str, Any]:
    """One lockstep run recording to a temporary file; the run's report plus ``run_wall_s``.

    Args:
        cfg: the rig's config (telemetry off).
        seconds: loop time to simulate, s.
        tick_ns: if given, receives the wall time of every tick, ns (``ControlLoop.tick`` wrapped).
        twins: ``"wire"`` or ``"fast"`` (``hil run --twins``).

    Raises:
        RuntimeError: the run did not end normally (its status and fault named).
    """
    from hil.launch import run

    report: dict[str, Any] = {}
    with contextlib.ExitStack() as stack, tempfile.TemporaryDirectory(prefix="hil-perf-lockstep-") as d:
        if tick_ns is not None:
            from hil.runtime.loop import ControlLoop

            stack.enter_context(_each_call(ControlLoop, "tick", tick_ns))
        t0 = time.perf_counter()
        status = run(cfg, lockstep=True, duration_s=seconds, record_path=os.path.join(d, "perf.mcap"),
                     out=io.StringIO(), report=report, twins=twins)
        report["run_wall_s"] = time.perf_counter() - t0
        report["record_bytes"] = os.path.getsize(os.path.join(d, "perf.mcap"))
    if status != 0 or "loop_wall_s" not in report:
        raise RuntimeError(f"lockstep run of {cfg.path} ended with status {status}: {report.get('fault')}")
    return report


@contextlib.contextmanager
def _wrapped(cls: type, name: str, record: Callable[[int], None]) -> Iterator[None]:
    """Wrap ``cls.name`` so each call hands its wall time (ns) to ``record``; restored after."""
    own = name in cls.__dict__
    original = getattr(cls, name)
    pc = time.perf_counter_ns

    @functools.wraps(original)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        t0 = pc()
        try:
            return original(*args, **kwargs)
        finally:
            record(pc() - t0)

    setattr(cls, name, wrapper)
    try:
        yield
    finally:
        if own:
            setattr(cls, name, original)
        else:
            delattr(cls, name)


def _each_call(cls: type, name: str, times_ns: list[int]) -> contextlib.AbstractContextManager[None]:
    """Wrap ``cls.name`` so each call appends its wall time (ns) to ``times_ns``; restored after."""
    return _wrapped(cls, name, times_ns.append)


def _percentile_us(times_ns: list[int], q: float) -> float:
    """The ``q`` quantile (0 < q < 1, nearest rank) of ``times_ns``, µs; NaN when empty."""
    if not times_ns:
        return float("nan")
    ordered = sorted(times_ns)
    return ordered[min(len(ordered) - 1, max(0, math.ceil(q * len(ordered)) - 1))] / 1e3


def _timed(cls: type, name: str, bucket: list[int]) -> contextlib.AbstractContextManager[None]:
    """Wrap ``cls.name`` so its calls add their wall time (ns) to ``bucket[0]`` and count
    themselves in ``bucket[1]``; restored after (``_Probe`` measures this same wrapper's cost)."""
    def add(dt_ns: int) -> None:
        bucket[0] += dt_ns
        bucket[1] += 1

    return _wrapped(cls, name, add)


class _Probe:
    """A trivial method to time the timers on."""

    def call(self, x: int) -> int:
        """Return ``x``."""
        return x


def _timer_cost_ns(calls: int = CALIBRATION_CALLS) -> tuple[float, float]:
    """What one timed call costs on top of the call itself, ns: (inside the timed span, outside it)."""
    probe, pc = _Probe(), time.perf_counter_ns
    t0 = pc()
    for i in range(calls):
        probe.call(i)
    plain = (pc() - t0) / calls
    bucket = [0, 0]
    with _timed(_Probe, "call", bucket):
        t0 = pc()
        for i in range(calls):
            probe.call(i)
        wrapped = (pc() - t0) / calls
    inside = bucket[0] / calls
    return max(0.0, inside - plain), max(0.0, wrapped - inside)


def _parts_run(cfg: RigConfig, seconds: float, twins: str = "wire") -> dict[str, float]:
    """The instrumented run: µs of wall time per tick, by part (``PARTS``, ``timers``, ``total``)."""
    import controllers
    from drivers.base import Device
    from hil.runtime.rig import Rig
    from hil.wire.ring import SampleRing
    from hil.telemetry.sidecar import Sidecar

    buckets = {p: [0, 0] for p in PARTS}
    ctrl_cls = controllers.load(cfg.controller_class)
    with contextlib.ExitStack() as stack:
        for cls, name, part in ((Rig, "advance", "world"), (Device, "read", "drivers"), (Device, "write", "drivers"),
                                (ctrl_cls, "step", "controller"), (ctrl_cls, "signals", "controller"),
                                (SampleRing, "push", "ring"), (Sidecar, "drain", "recording")):
            stack.enter_context(_timed(cls, name, buckets[part]))
        report = _run_once(cfg, seconds, twins=twins)
    inside_ns, outside_ns = _timer_cost_ns()
    ticks = max(1, report["ticks"])
    out = {p: max(0.0, buckets[p][0] - buckets[p][1] * inside_ns) / 1e3 / ticks for p in PARTS if p != "other"}
    calls = sum(b[1] for b in buckets.values())
    out["timers"] = calls * (inside_ns + outside_ns) / 1e3 / ticks
    out["total"] = report["loop_wall_s"] * 1e6 / ticks
    out["other"] = out["total"] - out["timers"] - sum(out[p] for p in PARTS if p != "other")
    return out


def measure(rig_path: str, seconds: float = DEFAULT_SECONDS, *, parts: bool = True, twins: str = "wire") -> dict[str, Any]:
    """Run the rig in lockstep for ``seconds`` of loop time, recording; the figures as a dict.

    Args:
        rig_path: the rig's TOML file (every device simulated).
        seconds: loop time to simulate, s (> 0); the safe stop's ticks come on top.
        parts: also make the instrumented run and return ``parts_us_per_tick``.
        twins: ``"wire"`` (the protocol twins) or ``"fast"`` (plain models, ``hil run --twins fast``).

    Returns:
        ``rig``, ``twins``, ``rate_hz``, ``sim_s``, ``wall_s``, ``realtime_multiple``, ``ticks``,
        ``us_per_tick``, ``cpu_s``, ``cpu_multiple``, ``run_wall_s``, ``record_bytes``, ``tick_us_p50`` and
        ``tick_us_p99`` (percentiles of each tick's wall time, world and recording included, µs) and, with ``parts``,
        ``parts_us_per_tick`` (part -> µs per tick: ``PARTS``, ``timers`` and ``total``).

    Raises:
        ConfigError: the rig's config is invalid or not simulated.
        ValueError: ``seconds`` is not a positive number.
        RuntimeError: a run did not end normally.
    """
    if not (isinstance(seconds, (int, float)) and seconds > 0 and seconds < float("inf")):
        raise ValueError(f"seconds = {seconds!r}: expected a positive number of simulated seconds")
    cfg = _lockstep_config(rig_path)
    tick_ns: list[int] = []
    report = _run_once(cfg, seconds, tick_ns, twins)
    sim_s = report["ticks"] * report["period_s"]
    wall_s, cpu_s = report["loop_wall_s"], report["loop_cpu_s"]
    out: dict[str, Any] = {
        "rig": cfg.name, "twins": twins, "rate_hz": cfg.rate_hz, "sim_s": sim_s, "wall_s": wall_s,
        "realtime_multiple": sim_s / wall_s if wall_s > 0 else float("inf"), "ticks": report["ticks"],
        "us_per_tick": wall_s * 1e6 / max(1, report["ticks"]), "cpu_s": cpu_s,
        "cpu_multiple": sim_s / cpu_s if cpu_s > 0 else float("inf"), "run_wall_s": report["run_wall_s"],
        "record_bytes": report["record_bytes"],
        "tick_us_p50": _percentile_us(tick_ns, 0.5), "tick_us_p99": _percentile_us(tick_ns, 0.99),
    }
    if parts:
        out["parts_us_per_tick"] = _parts_run(cfg, seconds, twins)
    return out


def perf_lockstep(rig_path: str, seconds: float = DEFAULT_SECONDS, json_path: str | None = None,
                  *, parts: bool = True, say: Callable[[str], None] = print, twins: str = "wire") -> int:
    """``hil perf lockstep``: print (and optionally write as JSON) the rig's lockstep speed.

    Args:
        rig_path: the rig's TOML file.
        seconds: simulated seconds, s.
        json_path: where to write the figures as JSON, or None.
        parts: also measure the parts of a tick (a second, instrumented run).
        say: where the lines go.
        twins: ``"wire"`` or ``"fast"`` (``hil run --twins``).

    Returns:
        0 (failures raise).

    Raises:
        ConfigError: the rig's config is invalid or not simulated.
        RuntimeError: a run did not end normally.
    """
    r = measure(rig_path, seconds, parts=parts, twins=twins)
    say(f"hil perf lockstep: rig {r['rig']} ({rig_path}), {r['rate_hz']:g} Hz, {twins} twins, recording on, telemetry off, "
        f"{os.cpu_count()} CPUs")
    say(f"{r['sim_s']:.3f} s simulated ({r['ticks']} ticks) in {r['wall_s']:.3f} s of ticks "
        f"({r['run_wall_s']:.3f} s with bring-up and the file's finish): {r['realtime_multiple']:.1f}x real time, "
        f"{r['us_per_tick']:.1f} µs per tick (p50 {r['tick_us_p50']:.1f}, p99 {r['tick_us_p99']:.1f}); "
        f"{r['cpu_s']:.3f} s of CPU ({r['cpu_multiple']:.1f}x)")
    if parts:
        p = r["parts_us_per_tick"]
        say("µs per tick (instrumented run): " + ", ".join(f"{k} {p[k]:.1f}" for k in (*PARTS, "timers", "total")))
    if json_path:
        with open(json_path, "w") as fh:
            json.dump(r, fh, indent=2)
    return 0


__all__ = ["DEFAULT_SECONDS", "PARTS", "measure", "perf_lockstep"]
