"""Rig assembly: drivers on their transports, and the simulated world behind ``sim://`` URLs.

The same driver classes run against hardware and against the twins; only the transport differs:

==================  =======================================  ===========================================
device              hardware                                 simulation
==================  =======================================  ===========================================
KWR75 F/T sensor    ``serial:///dev/ttyUSB0?baudrate=...``   pty served by the twin
CSP axis            ``ethercat://eth0?slave=1`` (pysoem)     ``SimMaster`` over a wire to the slave twin
==================  =======================================  ===========================================

In lockstep the world lives in this process and is advanced between ticks; the pty is made
deterministic by waiting (select, never sleep) until the bytes the twin wrote have crossed it, and
until the twin has read what the driver wrote. In real time the world runs in its own process
paced by the wall clock, the slave behind a shared-memory wire.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import select
import time
from typing import Any

from drivers.errors import DeviceTimeoutError, TransportError
from drivers.ethercat.driver import CspAxisDriver, DriveLimits
from drivers.kwr75.driver import Kwr75Driver
from hil.config import RigConfig
from sim_devices.ethercat_master import SimMaster
from sim_devices.kwr75_twin import Kwr75Twin
from sim_devices.faults import FaultSpec
from sim_devices.world import STATUS_FAULTS_FIRED, STATUS_MAX_LAG_S, STATUS_RESYNCS, STATUS_SIZE, SimWorld, check_scenario, run_world_process

#: how long lockstep waits for bytes to cross a pty before calling the pty broken, s
PTY_CROSSING_TIMEOUT_S = 2.0
#: the most bytes a Linux pty reports as waiting
PTY_IN_WAITING_MAX = 4095
#: how long the real-time world process may take to come up, s
WORLD_START_TIMEOUT_S = 20.0
#: how long the world process may take to end after being told to, s (then it is killed)
WORLD_STOP_TIMEOUT_S = 3.0
#: world lateness below this is not worth naming in a fault, s
WORLD_LAG_REPORT_S = 0.01


class LockstepSerial:
    """A pyserial port on the twin's pty that makes byte arrival deterministic in lockstep.

    Linux moves pty data asynchronously (a work queue pushes the flip buffer), so right after the
    twin writes a frame the driver may not see it yet. ``in_waiting`` therefore first waits until
    every byte the twin reports sent has arrived.
    """

    def __init__(self, port: Any, twin: Kwr75Twin) -> None:
        self._port = port
        self._twin = twin
        self._consumed = 0
        self.written = 0

    @property
    def in_waiting(self) -> int:
        # a pty reports at most 4095 buffered bytes; the driver reads every tick, so it never needs more
        expected = min(self._twin.sim_bytes_sent - self._consumed, PTY_IN_WAITING_MAX)
        deadline = time.monotonic() + PTY_CROSSING_TIMEOUT_S
        while (have := self._port.in_waiting) < expected:
            left = deadline - time.monotonic()
            if left <= 0:
                raise DeviceTimeoutError(
                    f"pty {self._port.port}: {have} of {expected} bytes arrived within {PTY_CROSSING_TIMEOUT_S} s", device="ft"
                )
            select.select([self._port.fileno()], [], [], min(left, 0.05))
        return have

    def read(self, n: int) -> bytes:
        data = self._port.read(n)
        self._consumed += len(data)
        return data

    def write(self, data: bytes) -> int:
        n = self._port.write(data) or 0
        self.written += n
        return n

    def close(self) -> None:
        self._port.close()

    def sync_to_twin(self) -> None:
        """Make the twin read everything the driver wrote so far (commands are tiny and rare)."""
        deadline = time.monotonic() + PTY_CROSSING_TIMEOUT_S
        while self._twin.sim_bytes_received < self.written:
            if time.monotonic() > deadline:
                raise DeviceTimeoutError(f"pty: twin received {self._twin.sim_bytes_received} of {self.written} bytes", device="ft")
            select.select([self._twin.master_fd], [], [], 0.05)
            self._twin.service()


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


def drive_limits(cfg: RigConfig) -> DriveLimits:
    """The limits written into the drive: the supervisor's, widened so only a runtime that is dead
    or wrong ever meets them (the workspace by the position tolerance, the speed by a margin)."""
    s = cfg.safety
    return DriveLimits(x_min_m=s.x_min_m - s.position_tolerance_m, x_max_m=s.x_max_m + s.position_tolerance_m,
                       max_speed_m_per_s=s.max_speed_m_per_s * DRIVE_SPEED_MARGIN,
                       max_torque_permille=cfg.axis.max_torque_permille)


def _open_sim_master(wire: Any) -> SimMaster:
    master = SimMaster(wire)
    master.open("sim0")  # the interface name a pysoem master would open; the twin ignores it
    return master


class Rig:
    """The devices of one rig, opened (``bring_up`` enables them), plus the simulated world if any."""

    def __init__(self, cfg: RigConfig, *, lockstep: bool, seed: int | None = None,
                 faults: tuple[FaultSpec, ...] = ()) -> None:
        self.cfg = cfg
        self.lockstep = lockstep
        self.world: SimWorld | None = None
        self._proc: Any = None
        self._stop: Any = None
        self._serial: LockstepSerial | None = None
        self._closed = False
        self._status: Any = None  # the real-time world's status array (sim_devices.world.STATUS_*)
        self._faults_reported = 0
        self.faults = tuple(faults)
        self.ft: Kwr75Driver
        self.axis: CspAxisDriver
        period = cfg.period_s
        try:
            if not cfg.simulated:
                if lockstep:
                    raise TransportError("--lockstep needs a simulated rig (sim:// devices): hardware runs in real time")
                self.ft = Kwr75Driver.from_url(cfg.ft.url, model=cfg.ft.model, stale_after_s=cfg.ft.stale_after_s)
                self.axis = CspAxisDriver.from_url(cfg.axis.url, counts_per_m=cfg.axis.counts_per_m,
                                                   max_step_m=cfg.axis.max_step_m, limits=drive_limits(cfg))
            elif lockstep:
                import serial

                self.world = SimWorld(check_scenario(cfg.scenario, seed, faults), counts_per_m=cfg.axis.counts_per_m)
                try:
                    port = serial.Serial(self.world.ft.port_path, baudrate=460800, timeout=0)
                except (OSError, serial.SerialException) as err:
                    raise TransportError(f"cannot open the twin's pty {self.world.ft.port_path}: {err}", device="ft") from err
                self._serial = LockstepSerial(port, self.world.ft)
                self.ft = Kwr75Driver(self._serial, model=cfg.ft.model, stale_after_s=cfg.ft.stale_after_s)
                self.axis = CspAxisDriver(_open_sim_master(self.world.local_wire()), counts_per_m=cfg.axis.counts_per_m,
                                          max_step_m=cfg.axis.max_step_m, limits=drive_limits(cfg))
            else:
                from sim_devices.shm_wire import ShmWireClient

                ctx = mp.get_context("spawn")
                # a pipe, not an Event: a world process killed or stopped while holding an Event's
                # lock would hang the parent's set() for good
                stop_r, self._stop = ctx.Pipe(duplex=False)
                parent_conn, child_conn = ctx.Pipe()
                self._status = ctx.RawArray("d", STATUS_SIZE)
                cpu = 0 if (os.cpu_count() or 1) > 1 else None
                self._proc = ctx.Process(
                    target=_world_main,
                    args=(check_scenario(cfg.scenario, seed, faults), cfg.axis.counts_per_m, child_conn, stop_r, cpu,
                          "sleep", self._status),
                    name=f"hil-world-{cfg.name}",
                    daemon=True,
                )
                self._proc.start()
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
                self.ft = Kwr75Driver.from_url(info["ft_port"], model=cfg.ft.model, stale_after_s=cfg.ft.stale_after_s)
                self.axis = CspAxisDriver(_open_sim_master(ShmWireClient(info["axis_wire"])), counts_per_m=cfg.axis.counts_per_m,
                                          max_step_m=cfg.axis.max_step_m, limits=drive_limits(cfg))
            self._period = period
            self._t_world = 0.0
            self._t_origin = 0.0
        except BaseException:
            self.close()
            raise

    def bring_up(self, *, reset_faults: bool = False) -> None:
        """Axis to OPERATION ENABLED (holding its position), sensor streaming.

        Separate from opening so the caller can do its real-time set-up in between: the world
        process is already spawned (it must not inherit SCHED_FIFO), and once the axis is in OP
        the slave's watchdog wants process data within 100 ms, which mlockall alone can eat.
        """
        self.axis.bring_up(self.wait_cycle, reset_faults=reset_faults)
        self.ft.start()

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
        if self._serial is not None:
            self._serial.sync_to_twin()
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
        if lag < WORLD_LAG_REPORT_S and not resyncs:
            return ""
        return (f"; the simulated world itself fell up to {lag * 1e3:.1f} ms behind the wall clock "
                f"(resynchronised {resyncs} times): the machine, not the controller, was late")

    def f_true(self) -> float:
        return self.world.f_true_N if self.world is not None else float("nan")

    # -- the end -------------------------------------------------------------------------------
    def disable(self) -> None:
        """Drive disabled, sensor stopped. Safe to call more than once."""
        try:
            if hasattr(self, "axis"):
                self.axis.disable(self.wait_cycle)
        finally:
            if hasattr(self, "ft"):
                self.ft.close()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self.disable()
        except Exception:  # noqa: BLE001 - closing must go on; the error was reported by disable's caller
            pass
        if self.world is not None:
            self.world.close()
        if self._proc is not None:
            try:
                self._stop.send("stop")  # a few bytes into a pipe: never blocks
            except OSError:
                pass  # the world already exited; its end of the pipe is closed
            self._stop.close()
            self._proc.join(WORLD_STOP_TIMEOUT_S)
            if self._proc.is_alive():
                self._proc.kill()  # SIGKILL ends a stopped (SIGSTOP) process too, where SIGTERM waits
                self._proc.join(WORLD_STOP_TIMEOUT_S)
