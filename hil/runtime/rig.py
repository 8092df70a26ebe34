"""Rig assembly: each device opened by its kind, on hardware or on its twin's endpoint.

Nothing here names a device class: ``drivers.registry`` gives each ``[devices.<name>]`` kind its
class, ``Device.open`` opens it on a URL (hardware) or on the endpoint its twin offers
(``sim_devices.twins.base``), and the rig brings every device up and down through the same lifecycle.
The simulated world is built from the scenario the config checked and kept
(``RigConfig.checked_scenario``, ``hil.config.binding``), with the run's seed and ``--fault``
specs added: the rig neither binds nor checks the ``[scenario]`` table again.

In lockstep the world lives in this process and is advanced between ticks; its twins' endpoints
are in-process transports serviced synchronously (a byte pipe, a python-can virtual channel, a
``SimMaster`` on a ``LocalWire``, a shared-memory map). In real time the world runs in its own
process paced by the wall clock, its twins behind OS transports (ptys, shared memory), as
hardware would be.

Decisions taken here:

* Bring-up order: sensors first, then drives (each walked to OPERATION ENABLED holding its
  position), so the last bring-up ends right before the first tick: an enabled drive wants
  cyclic data within its watchdog (a CANopen drive's SYNC timeout, EtherCAT's SM watchdog), and
  a sensor's start (a JR3's command polling) would otherwise run through it with no cyclic data.
  Drives on one CAN bus keep each other alive during their own bring-up (``drivers.transport``).
  A sensor's stale-data watchdog counts from the first read, not from its start. Shutdown in the
  reverse order.
* The limits written into a drive (``AxisLimits``) are the supervisor's widened so only a runtime
  that is dead or wrong meets them: the workspace by the position tolerance, the speed by
  ``DRIVE_SPEED_MARGIN``. They go to the force axis's drive; a motion axis's drive gets none yet
  (its path has no workspace in the config).
* ``twins = "fast"`` (``hil run --twins fast``, lockstep only): the world makes plain models
  instead of wire twins (``sim_devices.fast``) and each device is opened as its fast class on its
  model (``hil.runtime.fast_devices``) instead of its kind's driver; bring-up and the loop are the same.
* The world process is spawned with the stop signals blocked (``hil.system.signals.children_deaf``):
  a group SIGTERM (``timeout -s TERM``) must leave the world running until the daemon's retract
  and disable are done; the daemon ends it through its pipe. A world whose start failed (no fork,
  no interpreter) is a ``TransportError`` (the run's exit 3), and ``close`` then joins nothing.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import time
from typing import Any

from drivers import registry
from drivers.base import AxisLimits, Device
from drivers.errors import DeviceError, TransportError
from hil.config.binding import scenario_for_run
from hil.config.model import RigConfig
from hil.runtime.fast_devices import open_fast
from hil.system.signals import children_deaf
from sim_devices.faults import FaultSpec
from sim_devices.twins.base import open_endpoint
from sim_devices.worlds.base import WorldBase, twins_made
from sim_devices.worlds.process import (STATUS_FAULTS_FIRED, STATUS_LATE_COMMANDS, STATUS_LATE_EDGES, STATUS_MAX_LAG_S,
                                        STATUS_RESYNCS, STATUS_SIZE, run_world_process)
from sim_devices.worlds.registry import make_world

#: how long the real-time world process may take to come up, s
WORLD_START_TIMEOUT_S = 20.0
#: how long the world process may take to end after being told to, s (then it is killed)
WORLD_STOP_TIMEOUT_S = 3.0
#: world lateness below this is not worth naming in a fault, s
WORLD_LAG_REPORT_S = 0.01


def _world_main(*args: Any) -> None:
    """The real-time world process: its errors as one line on stderr (the journal), never a traceback."""
    import sys

    try:
        run_world_process(*args)
    except Exception as err:  # noqa: BLE001
        print(f"hil-world: {type(err).__name__}: {err}", file=sys.stderr, flush=True)
        sys.exit(1)


#: the drive's own speed limit sits this far above the supervisor's, so a healthy run never meets it
DRIVE_SPEED_MARGIN = 1.25


def drive_limits(cfg: RigConfig) -> AxisLimits:
    """The limits written into the force axis's drive: the supervisor's, widened so only a runtime
    that is dead or wrong ever meets them (the workspace by the position tolerance, the speed by a
    margin)."""
    s = cfg.safety
    permille = getattr(cfg.drive.settings, "max_torque_permille", 0) or None
    return AxisLimits(position_min_m=s.x_min_m - s.position_tolerance_m, position_max_m=s.x_max_m + s.position_tolerance_m,
                      max_speed_m_per_s=s.max_speed_m_per_s * DRIVE_SPEED_MARGIN, max_torque_permille=permille)


def _stopped(pid: int) -> bool:
    """The process is stopped or traced (``/proc/<pid>/stat`` state T or t); False where unreadable."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] in ("T", "t")
    except (OSError, IndexError):
        return False


class Rig:
    """The devices of one rig, opened (``bring_up`` enables them), plus the simulated world if any."""

    def __init__(self, cfg: RigConfig, *, lockstep: bool, seed: int | None = None,
                 faults: tuple[FaultSpec, ...] = (), twins: str = "wire") -> None:
        self.cfg = cfg
        if twins != "wire" and (twins != "fast" or not lockstep):  # hil.launch.run says why first (check_twins)
            raise ValueError(f"twins = {twins!r}: expected 'wire', or 'fast' in lockstep")
        self.twins = twins  # "wire" or "fast" (hil.runtime.fast_devices)
        self.lockstep = lockstep
        self.world: WorldBase | None = None
        self.devices: dict[str, Device] = {}
        self._proc: Any = None
        self._stop: Any = None
        self._closed = False
        self._status: Any = None  # the real-time world's status array (sim_devices.worlds.process.STATUS_*)
        self._edge_paced = False  # the real-time world publishes at its clock edges (world_timing)
        self._faults_reported = 0
        self.faults = tuple(faults)
        self._period = cfg.period_s
        self._t_world = 0.0
        self._t_origin = 0.0
        self._brought_up: list[str] = []
        try:
            if not cfg.simulated:
                if lockstep:
                    raise TransportError("--lockstep needs a simulated rig (sim:// devices): hardware runs in real time")
                endpoints: dict[str, Any] = {n: d.url for n, d in cfg.devices.items()}
            elif lockstep:
                with twins_made(twins):
                    self.world = make_world(scenario_for_run(cfg, seed, faults))
                endpoints = self.world.endpoints
            else:
                endpoints = {n: open_endpoint(spec) for n, spec in self._spawn_world(seed, faults).items()}
            limits = drive_limits(cfg)
            for name, dcfg in cfg.devices.items():
                lim = limits if name == cfg.force_axis.command.device else None
                if self.world is not None and twins == "fast":  # the fast device on its world's model
                    self.devices[name] = open_fast(name, dcfg.kind, endpoints[name], dcfg.settings, lim)
                    continue
                cls = registry.load(dcfg.kind)
                self.devices[name] = cls.open(name, endpoints[name], dcfg.settings, limits=lim)
        except BaseException:
            self.close()
            raise

    def _spawn_world(self, seed: int | None, faults: tuple[FaultSpec, ...]) -> dict[str, Any]:
        cfg = self.cfg
        ctx = mp.get_context("spawn")
        # a pipe, not an Event: a world process killed or stopped while holding an Event's
        # lock would hang the parent's set() for good
        stop_r, self._stop = ctx.Pipe(duplex=False)
        parent_conn, child_conn = ctx.Pipe()
        self._status = ctx.RawArray("d", STATUS_SIZE)
        cpu = 0 if (os.cpu_count() or 1) > 1 else None
        self._proc = ctx.Process(
            target=_world_main,
            args=(scenario_for_run(cfg, seed, faults), child_conn, stop_r, cpu, "sleep", self._status),
            name=f"hil-world-{cfg.name}",
            daemon=True,
        )
        try:
            with children_deaf():  # a signal to the whole group is the daemon's to handle, not the world's
                self._proc.start()
        except OSError as err:  # no fork (process limit), no interpreter to exec: one line, not a traceback
            parent_conn.close()
            raise TransportError(f"simulated world process could not be started ({type(err).__name__}: {err})") from None
        finally:
            child_conn.close()
            stop_r.close()
        try:
            if not parent_conn.poll(WORLD_START_TIMEOUT_S):
                raise TransportError(f"simulated world did not come up within {WORLD_START_TIMEOUT_S} s")
            info = parent_conn.recv()
        except EOFError:
            raise TransportError(f"simulated world process exited at start (status {self._proc.exitcode})") from None
        finally:
            parent_conn.close()
        self._edge_paced = bool(info.get("edge_paced"))
        return dict(info["endpoints"])

    # -- roles -----------------------------------------------------------------------------------
    @property
    def drive(self) -> Device:
        """The force axis's commanded device."""
        return self.devices[self.cfg.force_axis.command.device]

    def _order(self) -> list[str]:
        """Sensors (devices without command interfaces) first, then drives."""
        names = list(self.devices)
        return [n for n in names if not self.devices[n].command_interfaces] + \
               [n for n in names if self.devices[n].command_interfaces]

    def bring_up(self, *, reset_faults: bool = False) -> None:
        """Every drive to OPERATION ENABLED (holding its position), every sensor delivering.

        Separate from opening so the caller can do its real-time set-up in between: the world
        process is already spawned (it must not inherit SCHED_FIFO), and once a drive is in OP
        its watchdog wants process data within 100 ms, which mlockall alone can eat.

        Raises:
            DeviceError: naming the device that could not come up.
        """
        for name in self._order():
            dev = self.devices[name]
            dev.reset_faults = reset_faults
            self._brought_up.append(name)
            dev.activate(self.wait_cycle)

    def fault_resets(self) -> list[tuple[str, str]]:
        """(device, text) of every fault reset done at bring-up (``--reset-faults``)."""
        return [(n, text) for n, d in self.devices.items() for text in getattr(d, "fault_resets", ())]

    # -- time between ticks ----------------------------------------------------------------------
    def wait_cycle(self) -> None:
        """One period of device time outside the loop (bring-up, disable)."""
        if self.world is not None:
            self._advance_abs(self._t_world + self._period)
        else:
            time.sleep(self._period)

    def start_loop(self) -> None:
        """Align loop time with world time (lockstep: the world already ran the bring-up cycles).

        The loop's first tick has t = one period and must read the world as it is now, so loop
        time 0 lies one period back.
        """
        self._t_origin = self._t_world - self._period

    def advance(self, t_s: float) -> None:
        """Lockstep only: let the world catch up with the loop's time ``t_s``."""
        if self.world is not None:
            self._advance_abs(self._t_origin + t_s)

    def _advance_abs(self, t_world_s: float) -> None:
        if self.world is None:
            return
        self._t_world = t_world_s
        self.world.advance_to(t_world_s)

    def fired_faults(self) -> list[tuple[float, FaultSpec]]:
        """Scheduled faults that fired since the last call, with their world time (s).

        In real time the world process only counts them; their time is then the scheduled one.
        """
        if self.world is not None:
            fired = self.world.faults.fired
        elif self._status is not None:
            n = int(self._status[STATUS_FAULTS_FIRED])
            specs = sorted(self.faults, key=lambda f: f.t_s)
            fired = [(spec.t_s, spec) for spec in specs[:n]]
        else:
            return []
        new = fired[self._faults_reported:]
        self._faults_reported = len(fired)
        return list(new)

    def world_report(self) -> str:
        """How far the real-time world process fell behind the wall clock ("" when it kept up or
        there is none): a simulation that stalled must not read as a controller's fault."""
        if self._status is None:
            return ""
        lag = self._status[STATUS_MAX_LAG_S]
        resyncs = int(self._status[STATUS_RESYNCS])
        alive = self._proc is not None and self._proc.is_alive()
        if not alive:
            return f"; the simulated world process is gone (exit status {self._proc.exitcode if self._proc else None})"
        if _stopped(self._proc.pid):  # it cannot say so itself: its status stands still
            return (f"; the simulated world process (pid {self._proc.pid}) is stopped (a SIGSTOP, a terminal's "
                    f"job control, a debugger): the machine, not the controller, was late")
        if lag < WORLD_LAG_REPORT_S and not resyncs:
            return ""
        return (f"; the simulated world itself fell up to {lag * 1e3:.1f} ms behind the wall clock "
                f"(resynchronised {resyncs} times): the machine, not the controller, was late")

    def world_timing(self) -> dict[str, int] | None:
        """An edge-paced real-time world's counts so far (``sim_devices.worlds.process``):
        ``late_samples``, its samples published over half a step after their clock edge, and
        ``late_commands``, the runtime's commands that came after the world had begun the step
        (they reach the next one); None for a lockstep world or none."""
        if self._status is None or not self._edge_paced:
            return None
        return {"late_samples": int(self._status[STATUS_LATE_EDGES]),
                "late_commands": int(self._status[STATUS_LATE_COMMANDS])}

    def f_true(self) -> float:
        return self.world.f_true_N if self.world is not None else float("nan")

    # -- the end -------------------------------------------------------------------------------
    def disable(self) -> dict[str, list[str]]:
        """Every device brought down (drives disabled, sensors stopped), in the reverse order of
        bring-up. Never raises; safe to call more than once.

        Returns:
            device name -> the problems met (only devices that had any).
        """
        problems: dict[str, list[str]] = {}
        for name in reversed(self._brought_up):
            found = self.devices[name].deactivate(self.wait_cycle)
            if found:
                problems[name] = [str(p) for p in found]
        self._brought_up.clear()
        return problems

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self.disable()
        except Exception:  # noqa: BLE001 - closing must go on
            pass
        for dev in self.devices.values():
            dev.close()
        if self.world is not None:
            self.world.close()
        if self._proc is not None and self._proc.pid is None:  # its start failed: nothing to join
            self._stop.close()
        elif self._proc is not None:
            try:
                self._stop.send("stop")  # a few bytes into a pipe: never blocks
            except OSError:
                pass  # the world already exited; its end of the pipe is closed
            self._stop.close()
            self._proc.join(WORLD_STOP_TIMEOUT_S)
            if self._proc.is_alive():
                self._proc.kill()  # SIGKILL ends a stopped (SIGSTOP) process too, where SIGTERM waits
                self._proc.join(WORLD_STOP_TIMEOUT_S)
