"""The services around one run that are not the run's own sequence: the loop's clock, systemd's
notifications, the lockstep service between ticks, and the sidecar process's main.

Split from ``hil.launch`` (which holds the run's sequence and its exit statuses) so that module
keeps room under the house's size limit; nothing here decides a run's outcome.
"""
from __future__ import annotations

import os
import sys
from typing import Any, Callable

from hil.config.model import RigConfig
from hil.runtime.clock import RealtimeClock, VirtualClock
from hil.runtime.rig import Rig
from hil.system import log as hil_log
from hil.system.rt import set_process_name
from hil.telemetry.sidecar import Sidecar, run_sidecar
from hil.telemetry.sidecar_config import SidecarConfig

#: in lockstep the sidecar is drained in-process every this many ticks
LOCKSTEP_DRAIN_TICKS = 250
#: niceness of the sidecar process (and zenoh's threads, which inherit it): on the shared
#: helper core the simulated world's 1 kHz device steps win over MCAP flushes and zenoh
SIDECAR_NICE = 10


def notify(what: str, text: str) -> None:
    """Tell systemd (Type=notify) where the run is; nothing without NOTIFY_SOCKET."""
    try:
        from hil.system import sdnotify
        getattr(sdnotify, what)(text)
    except Exception:  # noqa: BLE001 - readiness reporting must never stop a run
        pass


def mode_status(rig: str) -> Callable[[str, str], None] | None:
    """``systemctl status`` shows the mode: STATUS= on each change (a handful per run, ~50 µs each).
    None without NOTIFY_SOCKET, so a run outside systemd pays nothing."""
    if not os.environ.get("NOTIFY_SOCKET"):
        return None
    from hil.system import sdnotify
    def on_mode(mode: str, why: str) -> None:
        sdnotify.status(f"{rig}: {mode} ({why})")

    return on_mode


def clock_for(cfg: RigConfig, rig: Rig, lockstep: bool) -> Any:
    """The loop's clock: virtual in lockstep; in real time the host's, or the sample clock of the
    device ``rig.clock`` names (ros2_control's blocking hardware pacing its loop)."""
    if lockstep:
        return VirtualClock(cfg.period_s)
    if cfg.clock == "realtime":
        return RealtimeClock(cfg.period_s, cfg.spin_fraction)
    from hil.runtime.clock_device import DeviceClock

    return DeviceClock(cfg.period_s, rig.devices[cfg.clock].sample_clock_waiter(), spin_fraction=cfg.spin_fraction)


def fault_context(clock: Any, rig: Rig) -> Callable[[], str]:
    """What a device fault's reason gets appended: the loop's own timing and the world's."""
    def context() -> str:
        text = ""
        if clock.misses:
            text += f"; the control loop had missed {clock.misses} deadlines (last gap {clock.last_gap_s * 1e3:.1f} ms)"
        return text + rig.world_report()

    return context


def lockstep_service(rig: Rig, sidecar: Sidecar | None, fired: Callable[[Rig, float], None],
                      progress: Callable[[float], None] | None = None) -> Callable[[float], None]:
    """Between lockstep ticks: the world catches up, and every so often the sidecar drains."""
    ticks = 0

    def after_tick(t_next_s: float) -> None:
        nonlocal ticks
        rig.advance(t_next_s)
        if rig.world is not None and len(rig.world.faults.fired) > rig._faults_reported:
            fired(rig, t_next_s)
        ticks += 1
        if ticks % LOCKSTEP_DRAIN_TICKS == 0:
            if sidecar is not None:
                sidecar.drain()
            if progress is not None:
                progress(t_next_s)

    return after_tick


def sidecar_main(cfg: SidecarConfig, stop: Any, cpu: int | None, ready: Any = None) -> None:
    """The sidecar process: named, off the control loop's core, and niced, before zenoh starts."""
    set_process_name("hil-sidecar")
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
        except OSError:
            pass
    try:
        os.nice(SIDECAR_NICE)
    except OSError:
        pass
    hil_log.configure_if_unset()  # its own lines as the parent's: "hil: ...", foxglove-sdk quiet
    try:
        run_sidecar(cfg, stop, ready)
    except Exception as err:  # noqa: BLE001 - one line for the parent and the journal, never a traceback
        text = f"{type(err).__name__}: {err}"
        try:
            if ready is not None and not ready.closed:
                ready.send(f"error: {text}")  # the parent is still waiting: it says why, once
                sys.exit(1)
        except OSError:
            pass
        hil_log.say(f"sidecar: {text}", level=hil_log.ERROR)
        sys.exit(1)
