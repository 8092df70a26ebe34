"""The simulated world of the default rig: physics plus the twins that speak for it.

One ``SimWorld`` holds the force axis physics (``sim_devices.physics``), the KWR75 twin on a
pseudo-terminal and the CSP slave twin. ``advance_to(t_s)`` moves it forward in 1 ms device steps
(the KWR75 streams at 1 kHz and the slave's SYNC0 runs at the same rate): physics up to the step,
slave cycle (newest outputs in, position actual out), then one F/T frame of the true contact
force plus seeded noise.

Two ways to run it:

- lockstep: the runtime owns the world in its own process and calls ``advance_to`` between ticks
  (the slave is reached through ``LocalWire``), so a run is deterministic;
- real time: ``run_world_process`` runs it in its own process, paced by the wall clock, with the
  slave behind a shared-memory wire, as hardware would be.

Scenario keys (``[scenario]`` of a rig config), SI units:
``seed`` (int; the CLI's --seed overrides it), ``start_gap_m`` (the axis starts at x = 0, this far
in front of the surface point under it), ``surface`` (table, see ``surfaces.surface_from_config``;
the whole profile is shifted so that its point at s = 0 lies at x = start_gap_m), ``stiffness_N_per_m``,
``damping_Ns_per_m``, ``feed_m_per_s``, ``feed_start_s``, ``traverse_m`` (feed stops after this
distance), ``noise_std_N`` (per-component sensor noise), ``ft_offset_N`` (static sensor offset on
the force axis, N), ``axis`` (table: ``bandwidth_hz``, ``damping_ratio``, ``delay_s``), ``faults``
(table, for rehearsing failures: ``ft_silent_at_s`` the sensor stops sending, ``axis_fault_at_s``
with ``axis_fault_code`` the drive faults, default 0x2310 over-current; ``inject``, a list of
``"DEVICE:FAULT[=ARG]@SECONDS"`` strings for any fault of ``sim_devices.faults.CATALOGUE``, as
``hil run --fault`` takes them; simulated time).
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any, Mapping

from drivers.kwr75 import protocol as kwr75_protocol
from sim_devices.ethercat_master import LocalWire
from sim_devices.ethercat_twin import CspSlaveTwin
from sim_devices.faults import FaultSchedule, FaultSpec, make_fault, parse_fault
from sim_devices.kwr75_twin import Kwr75Twin
from sim_devices.physics import Environment, ForceAxisPlant, PositionAxis, make_rng
from sim_devices.surfaces import surface_from_config

#: the device step: KWR75 frame period and slave SYNC0 period, s
DEVICE_STEP_S = 1e-3
#: physics sub-step for stiff contact, s
PHYSICS_SUBSTEP_S = 1e-4


@dataclass(frozen=True)
class Scenario:
    """A validated scenario table."""

    seed: int = 1
    start_gap_m: float = 0.001
    surface: Mapping[str, Any] | None = None
    stiffness_N_per_m: float = 1.0e4
    damping_Ns_per_m: float = 0.0
    feed_m_per_s: float = 1.0e-3
    feed_start_s: float = 3.0
    traverse_m: float = 0.04
    noise_std_N: float = 0.05
    ft_offset_N: float = 1.5
    axis_bandwidth_hz: float = 30.0
    axis_damping_ratio: float = 0.9
    axis_delay_s: float = 0.002
    #: every fault to fire, from the ``faults`` table and ``hil run --fault``
    injections: tuple[FaultSpec, ...] = ()


_LIMITS: dict[str, tuple[float, float]] = {
    "start_gap_m": (0.0, 0.1),
    "stiffness_N_per_m": (1.0, 1.0e9),
    "damping_Ns_per_m": (0.0, 1.0e6),
    "feed_m_per_s": (0.0, 1.0),
    "feed_start_s": (0.0, 1.0e6),
    "traverse_m": (0.0, 10.0),
    "noise_std_N": (0.0, 100.0),
    "ft_offset_N": (-1000.0, 1000.0),
}
_AXIS_LIMITS: dict[str, tuple[float, float]] = {
    "bandwidth_hz": (0.1, 1000.0),
    "damping_ratio": (0.05, 10.0),
    "delay_s": (0.0, 0.1),
}


def _num(key: str, v: Any, lo: float, hi: float) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)) or not lo <= float(v) <= hi:
        raise ValueError(f"{key} = {v!r}: expected a number in [{lo:g}, {hi:g}]")
    return float(v)


def check_scenario(d: Mapping[str, Any], seed: int | None = None, faults: tuple[FaultSpec, ...] = ()) -> Scenario:
    """Validate a scenario table; ValueError messages read ``key = value: expected ...``.

    ``faults`` are added to the table's own (``hil run --fault``).
    """
    d = dict(d)
    kw: dict[str, Any] = {}
    injections: list[FaultSpec] = list(faults)
    if "seed" in d:
        s = d.pop("seed")
        if isinstance(s, bool) or not isinstance(s, int) or s < 0:
            raise ValueError(f"seed = {s!r}: expected a non-negative integer")
        kw["seed"] = s
    if seed is not None:
        kw["seed"] = seed
    if "surface" in d:
        surf = d.pop("surface")
        if not isinstance(surf, Mapping):
            raise ValueError(f"surface = {surf!r}: expected a table such as {{ shape = \"arc\", radius_m = 0.05 }}")
        try:
            surface_from_config(surf)
        except ValueError as err:
            raise ValueError(f"surface = {dict(surf)!r}: expected a valid surface ({err})") from None
        kw["surface"] = dict(surf)
    if "axis" in d:
        ax = d.pop("axis")
        if not isinstance(ax, Mapping):
            raise ValueError(f"axis = {ax!r}: expected a table with bandwidth_hz, damping_ratio, delay_s")
        for k, v in ax.items():
            if k not in _AXIS_LIMITS:
                raise ValueError(f"axis.{k} = {v!r}: expected one of {', '.join(_AXIS_LIMITS)} (unknown key)")
            kw[f"axis_{k}"] = _num(f"axis.{k}", v, *_AXIS_LIMITS[k])
    if "faults" in d:
        fl = d.pop("faults")
        if not isinstance(fl, Mapping):
            raise ValueError(f"faults = {fl!r}: expected a table with ft_silent_at_s, axis_fault_at_s, axis_fault_code")
        known = ("ft_silent_at_s", "axis_fault_at_s", "axis_fault_code", "inject")
        for k, v in fl.items():
            if k not in known:
                raise ValueError(f"faults.{k} = {v!r}: expected one of {', '.join(known)} (unknown key)")
        if "ft_silent_at_s" in fl:
            injections.append(make_fault("ft", "silent", None, _num("faults.ft_silent_at_s", fl["ft_silent_at_s"], 0.0, 1.0e6),
                                         where="faults.ft_silent_at_s"))
        code = fl.get("axis_fault_code", 0x2310)
        if isinstance(code, bool) or not isinstance(code, int) or not 0 < code <= 0xFFFF:
            raise ValueError(f"faults.axis_fault_code = {code!r}: expected a CiA 402 error code in [1, 0xFFFF]")
        if "axis_fault_at_s" in fl:
            injections.append(make_fault("axis", "fault", code, _num("faults.axis_fault_at_s", fl["axis_fault_at_s"], 0.0, 1.0e6),
                                         where="faults.axis_fault_at_s"))
        inject = fl.get("inject", [])
        if not isinstance(inject, list) or not all(isinstance(x, str) for x in inject):
            raise ValueError(f"faults.inject = {inject!r}: expected a list of strings such as [\"axis:quick_stop@2.5\"]")
        for text in inject:
            try:
                injections.append(parse_fault(text))
            except ValueError as err:
                raise ValueError(f"faults.inject = {text!r}: expected a valid fault ({err})") from None
    for k, v in d.items():
        if k not in _LIMITS:
            raise ValueError(f"{k} = {v!r}: expected one of seed, surface, axis, faults, {', '.join(_LIMITS)} (unknown key)")
        kw[k] = _num(k, v, *_LIMITS[k])
    return Scenario(injections=tuple(injections), **kw)


class SimWorld:
    """Physics + KWR75 twin + CSP slave twin, advanced in 1 ms device steps."""

    def __init__(self, scenario: Scenario, *, counts_per_m: float) -> None:
        self.scenario = sc = scenario
        surf = dict(sc.surface or {"shape": "flat", "x_m": 0.0})
        self.surface = surface_from_config(surf)
        self._x_offset_m = sc.start_gap_m
        self.env = Environment(
            _Traversed(self.surface, sc.start_gap_m - self.surface.x_m(0.0), sc.traverse_m),
            stiffness_N_per_m=sc.stiffness_N_per_m,
            damping_Ns_per_m=sc.damping_Ns_per_m,
            feed_m_per_s=sc.feed_m_per_s,
            feed_start_s=sc.feed_start_s,
        )
        self.axis = PositionAxis(
            bandwidth_hz=sc.axis_bandwidth_hz, damping_ratio=sc.axis_damping_ratio, delay_s=sc.axis_delay_s, x0_m=0.0
        )
        self.plant = ForceAxisPlant(self.axis, self.env, substep_s=PHYSICS_SUBSTEP_S)
        self._rng = make_rng(sc.seed, "ft-noise")
        g = kwr75_protocol.KGF_TO_N
        self.ft = Kwr75Twin(offset_kgf=(0.02, -0.03, sc.ft_offset_N / g, 0.001, -0.0005, 0.0002))
        self.ft.open()
        self.slave = CspSlaveTwin(counts_per_m=counts_per_m)
        self.slave.position_actual_m = 0.0
        self.t_s = 0.0
        self._k = 0  # device steps done
        self.faults = FaultSchedule(sc.injections)

    def local_wire(self) -> LocalWire:
        return LocalWire(self.slave)

    @property
    def f_true_N(self) -> float:
        return self.plant.f_N

    def advance_to(self, t_s: float) -> None:
        """Run every device step whose time is <= t_s."""
        k_end = int(math.floor(t_s / DEVICE_STEP_S + 1e-9))
        noise = self.scenario.noise_std_N
        while self._k < k_end:
            self._k += 1
            tk = self._k * DEVICE_STEP_S
            self.plant.advance(tk)
            self.slave.position_actual_m = self.plant.x_m
            self.slave.cycle(tk)
            demand = self.slave.position_demand_m
            self.axis.set_target(self.plant.x_m if demand is None else demand)
            self.faults.step(tk, self.ft, self.slave)
            self.ft.service()
            n = self._rng.normal(0.0, noise, 6) if noise > 0 else (0.0,) * 6
            f = self.plant.f_N
            self.ft.emit((n[0], n[1], f + n[2], 0.0 + 0.01 * n[3], 0.01 * n[4], 0.01 * n[5]))
            self.t_s = tk

    def close(self) -> None:
        self.ft.close()


class _Traversed:
    """The configured surface, moved so x = 0 is where the axis starts, ending after the traverse.

    Past ``traverse_m`` the tool stands still relative to the surface (the feed has stopped), so
    the profile is held at its last point with zero slope.
    """

    def __init__(self, surface: Any, dx_m: float, traverse_m: float) -> None:
        self._s, self._dx, self._end = surface, dx_m, traverse_m

    def x_m(self, s_m: float) -> float:
        return self._s.x_m(min(s_m, self._end)) + self._dx

    def slope(self, s_m: float) -> float:
        return self._s.slope(s_m) if s_m < self._end else 0.0


#: slots of the world process's status array (a shared ``RawArray('d')`` the runtime reads)
STATUS_MAX_LAG_S, STATUS_RESYNCS, STATUS_FAULTS_FIRED, STATUS_T_S, STATUS_SIZE = 0, 1, 2, 3, 4


def run_world_process(
    scenario: Scenario, counts_per_m: float, conn: Connection, stop: Connection, cpu: int | None = None,
    pacing: str = "sleep", status: Any = None,
) -> None:
    """Process main for real-time simulation: the world paced by the wall clock at 1 kHz.

    Sends ``{"ft_port": path, "axis_wire": name}`` through ``conn`` once the twins are up, then
    runs until something arrives on ``stop`` (the read end of a pipe), the pipe's other end is
    closed, or the parent dies. A pipe, not a ``multiprocessing.Event``: an Event's internal lock
    held by a process that is killed or stopped hangs every other user of it for good.

    ``status``, if given, is a shared ``RawArray('d', STATUS_SIZE)`` the world keeps current: its
    worst lateness behind the wall clock (s), how often it resynchronised after falling behind,
    how many scheduled faults have fired, and its time. The runtime reads it to tell a stalled
    simulation apart from a fault of the controller or the loop.

    ``pacing``: "sleep" (default) sleeps to each device step; "spin" busy-waits. Measured on the
    2-vCPU CI VMs, spinning keeps this vCPU at 100 % and the host then steals more from the
    control loop's vCPU (the VM asks for two full cores), so the loop missed more deadlines than
    with sleeping; a late step only delays the twins (``advance_to`` catches up), never the loop.
    Timer slack is cut to 1 ns so a sleep ends near its step rather than up to 50 µs after.
    """
    import ctypes
    import signal

    from sim_devices.shm_wire import ShmWireHost

    pr_set_timerslack, slack_ns = 29, 1
    # behind by more than this, drop the lag instead of catching up: a catch-up burst runs its
    # steps without fresh outputs, and a burst near the slave's 100 ms SM watchdog trips it
    resync_after_s = 0.02
    # the parent coordinates the stop: a terminal's signals reach the whole process group, and a
    # world that died of SIGHUP (or froze on SIGTSTP) would leave its shared memory behind
    for sig in (signal.SIGINT, signal.SIGHUP, signal.SIGQUIT, signal.SIGTSTP, signal.SIGTTIN, signal.SIGTTOU):
        signal.signal(sig, signal.SIG_IGN)
    if pacing not in ("sleep", "spin"):
        raise ValueError(f"pacing = {pacing!r}: expected 'sleep' or 'spin'")
    pr_set_name = 15
    try:  # best effort: the default 50 µs slack would make every step late by up to that much
        libc = ctypes.CDLL(None)
        libc.prctl(pr_set_timerslack, ctypes.c_ulong(slack_ns), 0, 0, 0)
        # /proc/<pid>/comm = hil-world, so ps, top and a test can tell the processes apart
        libc.prctl(pr_set_name, ctypes.c_char_p(b"hil-world"), 0, 0, 0)
    except (OSError, AttributeError):
        pass
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
        except OSError:
            pass
    world = SimWorld(scenario, counts_per_m=counts_per_m)
    host = ShmWireHost(world.slave)
    parent = os.getppid()
    try:
        conn.send({"ft_port": world.ft.port_path, "axis_wire": host.name})
        t0 = time.perf_counter()
        n = 0
        max_lag = 0.0
        while os.getppid() == parent and not stop.poll():
            n += 1
            deadline = t0 + n * DEVICE_STEP_S
            delay = deadline - time.perf_counter()
            if delay > 0:
                if pacing == "sleep":
                    time.sleep(delay)
                else:
                    while time.perf_counter() < deadline:
                        pass
            elif delay < -resync_after_s:  # fell far behind (machine stalled): resynchronise, do not burst
                t0 += -delay
                if status is not None:
                    status[STATUS_RESYNCS] += 1
            if status is not None and -delay > max_lag:
                max_lag = -delay
                status[STATUS_MAX_LAG_S] = max_lag
            host.service()
            world.advance_to(time.perf_counter() - t0)
            host.service()
            if status is not None:
                status[STATUS_FAULTS_FIRED] = len(world.faults.fired)
                status[STATUS_T_S] = world.t_s
    finally:
        host.close()
        world.close()
        conn.close()

