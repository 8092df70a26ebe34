"""One run of a rig, start to finish: rings, sidecar, devices, loop, safe stop, finished recording.

Exit status: 0 for a normal end (duration reached, a stop signal or ``hil cmd stop``: all a safe
stop), 2 for a config error or a missing extra (before anything starts), 3 when the run ended in
a fault (device, controller, safety limit), 4 when the recording/telemetry sidecar failed (at start:
nothing moved; during the run: a safe stop, since every further sample would be lost) or the
recording lost samples (a full disk, ``ulimit -f``: the run went on; ``hil.run_guards``).

Signals: every catchable signal that would end the process (SIGINT, SIGTERM, SIGHUP, SIGQUIT,
SIGUSR1, SIGALRM, ...) and SIGTSTP mean the same safe stop; SIGTTIN, SIGTTOU, SIGPIPE and SIGXFSZ
are ignored; the children are deaf to a signal sent to the whole group (``hil.system.signals``).

Every wait on a child process has a bound: the sidecar and the simulated world are told to stop
through a pipe (an ``Event``'s lock held by a child that was killed or stopped would hang the
parent), joined for a bounded time, then killed.
"""
from __future__ import annotations

import gc
import json
import multiprocessing as mp
import os
import threading
import time
from pathlib import Path
from typing import Any, Callable, TextIO

import controllers
from drivers.errors import DeviceError
from hil.config.load import check_record_dir
from hil.config.model import RigConfig
from hil.errors import ConfigError
from hil.runtime.loop import MODE_NAMES, ControlLoop
from hil.wire.commands import COMMAND_RING_CAPACITY, COMMAND_SLOT_SIZE
from hil.runtime.fast_devices import check_twins
from hil.runtime.rig import Rig
from hil.wire.ring import MSG_EVENT, MessageRing, SampleRing
from hil.system.cores import CoreClaim, claim_cores, world_cpu_env
from hil.system.rt import restore_after_realtime, setup_realtime
from hil.system.signals import StopSignals, children_deaf, signal_name, start_resource_tracker
from hil.system import log as hil_log
from hil.missing_extras import check_extras
from hil.run_messages import sidecar_failed
from hil.run_guards import check_file_size_limit, drop_unstarted_recording, existed
from hil.telemetry.provenance import rerun_record, run_info
from hil.telemetry.sidecar import Sidecar
from hil.telemetry.sidecar_config import SidecarConfig, sidecar_options
from hil.telemetry.split import split_shortfall
from hil.tools.banner import start_banner
from hil.run_services import clock_for, fault_context, lockstep_service, mode_status, notify, sidecar_main
from sim_devices.faults import FaultSpec

#: samples the ring holds: 16 s at 1 kHz, so a sidecar stalled by a slow disk loses nothing
SAMPLE_RING_CAPACITY = 16_384
MESSAGE_RING_CAPACITY = 256
MESSAGE_SLOT_SIZE = 2048
#: how long the sidecar may take to finish the recording after the stop, s (then it is killed):
#: the daemon must end within 10 s even when its sidecar hangs
SIDECAR_JOIN_TIMEOUT_S = 6.0
#: a sidecar whose consumption of the sample ring has not moved for this long is stalled, s
SIDECAR_STALL_S = 3.0

EXIT_OK, EXIT_CONFIG, EXIT_FAULT, EXIT_SIDECAR = 0, 2, 3, 4
#: how long the sidecar may take to open the file and the zenoh session, s
SIDECAR_START_TIMEOUT_S = 30.0


def _counted_since(before: dict[str, int] | None, now: dict[str, int] | None) -> dict[str, int] | None:
    """The counts of ``now`` less those of ``before`` (the same keys; None when either is)."""
    if before is None or now is None:
        return None
    return {k: v - before.get(k, 0) for k, v in now.items()}


def default_record_path(cfg: RigConfig) -> str:
    """``<dir>/<rig>-<date>-<time>.<ms>.mcap``, with ``-2``, ``-3``... if that name is taken."""
    now = time.time()
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(now)) + f".{int(now * 1000) % 1000:03d}"
    base = Path(cfg.record_dir) / f"{cfg.name}-{stamp}"
    path, n = Path(f"{base}.mcap"), 1  # not with_suffix: it would take ".123", the milliseconds, for a suffix
    while os.path.lexists(path):  # two runs in one millisecond; the recorder's O_EXCL closes the race
        n += 1
        path = Path(f"{base}-{n}.mcap")
    return str(path)


def run(
    cfg: RigConfig,
    *,
    lockstep: bool = False,
    duration_s: float | None = None,
    record_path: str | None = "",
    seed: int | None = None,
    out: TextIO | None = None,
    report: dict[str, Any] | None = None,
    reset_faults: bool = False,
    faults: tuple[FaultSpec, ...] = (),
    command_script: tuple[tuple[float, str, list[str]], ...] = (),
    progress: Callable[[float], None] | None = None, twins: str = "wire",
) -> int:
    """Run ``cfg`` until its duration ends or a stop arrives; return the exit status.

    ``record_path``: "" for the default ``runs/<rig>-<timestamp>.mcap``, None for no recording;
    an existing path is refused (``ConfigError``): recordings are never overwritten.
    ``report``, if given, receives the loop's timing figures (for ``hil perf``; ``loop_wall_s`` and
    ``loop_cpu_s`` are the wall and CPU time of the ticks alone, s).
    ``out``: where the run's lines go; None (or ``sys.stderr``) is the ``hil`` logger (``hil.system.log``).
    ``reset_faults``: reset a drive found in FAULT at bring-up (each reset recorded); without it
    such a drive is refused. ``faults``: simulated faults to fire (``hil run --fault``).
    ``command_script``: (loop time s, verb, args) applied at those ticks as if they had come through
    ``hil cmd`` (``hil rerun`` repeats a recording's). ``progress``: told the loop time now and
    then (lockstep; a progress bar). ``twins``: ``"fast"`` for plain-model twins (``check_twins``).

    Raises:
        ConfigError: the recording cannot be written where asked, faults given for hardware, or a
            hardware device's optional package missing (``hil.missing_extras``).
    """
    check_extras(cfg)  # a missing pysoem/nidaqmx is a set-up error, before anything starts
    check_twins(cfg, twins, lockstep, faults)  # ``twins``: "wire", or "fast" (hil.runtime.fast_devices)
    if faults and not cfg.simulated:
        raise ConfigError(cfg.path, "--fault", faults[0].text, "a simulated rig (sim:// devices): faults are fired by twins")
    if record_path is not None:
        check_record_dir(cfg, None if record_path == "" else record_path)
        if record_path == "":
            record_path = default_record_path(cfg)
        try:
            Path(record_path).parent.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise ConfigError(cfg.path, "recording.dir", str(Path(record_path).parent),
                              f"a directory that can be created ({err.strerror})") from None
    ctrl = controllers.load(cfg.controller_class)(dt_s=cfg.period_s, **cfg.controller_params)
    fields = ControlLoop.fields_for(cfg, ctrl)
    check_file_size_limit(cfg.path, max(SAMPLE_RING_CAPACITY * 8 * (len(fields) + 1), MESSAGE_RING_CAPACITY *
                                        MESSAGE_SLOT_SIZE, COMMAND_RING_CAPACITY * COMMAND_SLOT_SIZE))
    start_resource_tracker()
    rings: list[Any] = []
    try:
        samples = SampleRing.create(len(fields), SAMPLE_RING_CAPACITY)
        rings.append(samples)
        messages = MessageRing.create(MESSAGE_RING_CAPACITY, MESSAGE_SLOT_SIZE)
        rings.append(messages)
        commands = MessageRing.create(COMMAND_RING_CAPACITY, COMMAND_SLOT_SIZE)
        rings.append(commands)
        replies = MessageRing.create(COMMAND_RING_CAPACITY, COMMAND_SLOT_SIZE)
        rings.append(replies)
        return _Run(cfg, ctrl, fields, samples, messages, commands, replies, lockstep=lockstep, duration_s=duration_s,
                    record_path=record_path, seed=seed, out=out, report=report, reset_faults=reset_faults,
                    faults=faults, scripted=command_script, progress=progress, twins=twins).run()
    finally:
        for ring in rings:
            ring.close()
            ring.unlink()


class _Run:
    """``run`` with its rings made (they outlive everything in here, so the sidecar can drain them)."""

    def __init__(self, cfg: RigConfig, ctrl: Any, fields: tuple[str, ...], samples: SampleRing, messages: MessageRing,
                 commands: MessageRing, replies: MessageRing, *, lockstep: bool, duration_s: float | None,
                 record_path: str | None, seed: int | None, out: TextIO | None, report: dict[str, Any] | None,
                 reset_faults: bool, faults: tuple[FaultSpec, ...],
                 scripted: tuple[tuple[float, str, list[str]], ...] = (),
                 progress: Callable[[float], None] | None = None, twins: str = "wire") -> None:
        self.cfg, self.ctrl, self.fields = cfg, ctrl, fields
        self.scripted, self.progress, self.twins = scripted, progress, twins
        self.samples, self.messages, self.commands, self.replies = samples, messages, commands, replies
        self.lockstep, self.duration_s, self.record_path, self.seed = lockstep, duration_s, record_path, seed
        self.out, self.report, self.reset_faults, self.faults = out, report, reset_faults, faults
        self.sidecar: Sidecar | None = None
        self.proc: Any = None
        self.stop_w: Any = None
        self.stalled = False
        self.start_failed = False
        self.start_failure = ""  # said once, with what became of the recording, by _stop_sidecar
        self.record_was_there = True
        self.expected_samples = 0
        self.status = EXIT_OK

    def _say(self, text: str, level: int = hil_log.INFO) -> None:  # the level: the journal's priority
        hil_log.say(text.removeprefix(hil_log.PREFIX), self.out, level)  # never raises: stderr may be gone (SIGHUP)

    def _event(self, d: dict[str, Any]) -> None:
        self.messages.push(MSG_EVENT, json.dumps(d, default=str).encode()[: self.messages.max_payload])

    def _sidecar_config(self) -> SidecarConfig:
        cfg = self.cfg
        token = None
        if cfg.telemetry.enabled:
            from hil.telemetry.token import TokenError, load_or_create_token, token_dir

            try:
                token = load_or_create_token(cfg.name)
            except (TokenError, OSError) as err:  # before anything starts: a config error
                raise ConfigError(cfg.path, "HIL_TOKEN_DIR", str(token_dir()),
                                  f"a directory where the command token can be kept ({err}); or run with "
                                  f"--no-telemetry") from None
        return SidecarConfig(
            rig=cfg.name, controller=cfg.controller, fields=self.fields, mode_names=MODE_NAMES,
            record_path=self.record_path, listen=tuple(cfg.telemetry.listen), connect=tuple(cfg.telemetry.connect),
            telemetry_enabled=cfg.telemetry.enabled, sample_ring=self.samples.name, sample_capacity=SAMPLE_RING_CAPACITY,
            message_ring=self.messages.name, message_capacity=MESSAGE_RING_CAPACITY,
            message_slot_size=MESSAGE_SLOT_SIZE, t0_epoch_ns=time.time_ns(),
            command_ring=self.commands.name if token else None, reply_ring=self.replies.name if token else None,
            token=token, tls=dict(cfg.telemetry.tls), login=cfg.telemetry.login, foxglove=None if self.lockstep else cfg.telemetry.foxglove,
            rerun=rerun_record(cfg, self.lockstep, self.seed, self.duration_s, [f.text for f in self.faults], self.twins),
            info=run_info(cfg, self.lockstep), **sidecar_options(cfg.telemetry, lockstep=self.lockstep))

    def _start_sidecar(self, scfg: SidecarConfig) -> bool:
        self.record_was_there = existed(self.record_path)
        if self.lockstep:
            try:
                self.sidecar = Sidecar(scfg)
            except Exception as err:  # noqa: BLE001 - zenoh and file errors come in many types
                self.start_failed, self.start_failure = True, f"{type(err).__name__}: {err}"
                return False
            return True
        ctx = mp.get_context("spawn")
        stop_r, self.stop_w = ctx.Pipe(duplex=False)
        ready_r, ready_w = ctx.Pipe(duplex=False)
        cpu = 0 if (os.cpu_count() or 1) > 1 else None
        self.proc = ctx.Process(target=sidecar_main, args=(scfg, stop_r, cpu, ready_w),
                                name=f"hil-sidecar-{self.cfg.name}", daemon=False)
        with children_deaf():  # it ends when told (the pipe), never by a signal to the whole group
            self.proc.start()
        stop_r.close()
        ready_w.close()
        said = f"it did not answer within {SIDECAR_START_TIMEOUT_S:g} s"
        try:
            if ready_r.poll(SIDECAR_START_TIMEOUT_S):
                said = ready_r.recv()
        except (EOFError, OSError):
            said = "it exited before it was up"
        finally:
            ready_r.close()
        if said != "ready":
            self.start_failed, self.start_failure = True, said.removeprefix("error: ")
        return said == "ready"

    def run(self) -> int:
        status = self._run()  # the sidecar's end (after the loop's status) can still make a normal end exit 4
        return self.status if status == EXIT_OK else status

    def _run(self) -> int:
        cfg = self.cfg
        stopper = StopSignals()
        granted: dict[str, str] = {}
        rig: Rig | None = None
        cores = CoreClaim(None)  # lockstep pins nothing
        try:
            stopper.install()
            if not self.lockstep:  # a core another run holds is refused before anything starts
                cores = claim_cores(cfg.path, cfg.name, cfg.cpu)
            if not self._start_sidecar(self._sidecar_config()):
                return EXIT_SIDECAR
            try:
                with world_cpu_env(cores):  # the world process's own core, where there is one
                    rig = Rig(cfg, lockstep=self.lockstep, seed=self.seed, faults=self.faults, twins=self.twins)
                if not self.lockstep:
                    # after the world process is spawned (it must not inherit SCHED_FIFO), before
                    # bring-up: once the axis is in OP its watchdog allows 100 ms without process data
                    granted = setup_realtime(cpu=cores.cpu, rate_hz=cfg.rate_hz, spin_fraction=cfg.spin_fraction)
                    self._say("hil: real-time setup: " + ", ".join(f"{k} {v}" for k, v in granted.items()))
                rig.bring_up(reset_faults=self.reset_faults)
            except DeviceError as err:
                self._say(f"hil: {cfg.path}: cannot bring up the rig: {err}", hil_log.ERROR)
                self._event({"t": 0.0, "kind": "fault", "reason": str(err)[:500], "device": err.device or "",
                             "error": type(err).__name__})
                if rig is not None:
                    rig.close()  # disables whatever came up
                self._event({"t": 0.0, "kind": "disabled", "device": cfg.force_axis.command.device, "problems": [],
                             "fault": None, "bring_up_failed": True})
                return EXIT_FAULT
            for device, reset in rig.fault_resets():
                self._say(f"hil: {device}: {reset} (--reset-faults)")
                self._event({"t": 0.0, "kind": "fault_reset", "device": device, "reason": reset})
            return self._loop(rig, stopper, granted)
        finally:
            stopper.uninstall()
            if granted:
                restore_after_realtime()  # also stops the idle poller
            if rig is not None:
                rig.close()
            self._stop_sidecar()
            cores.release()

    def _loop(self, rig: Rig, stopper: StopSignals, granted: dict[str, str]) -> int:
        cfg = self.cfg
        clock = clock_for(cfg, rig, self.lockstep)
        after_tick = lockstep_service(rig, self.sidecar, self._fired_events, self.progress) if self.lockstep else None
        health = None if self.proc is None else self._sidecar_health()
        loop = ControlLoop(cfg, self.ctrl, clock, rig.devices, self.samples, self.messages,
                           after_tick=after_tick, f_true=rig.f_true if rig.world is not None else None,
                           duration_s=self.duration_s, health=health, context=fault_context(clock, rig),
                           commands=self.commands, replies=self.replies,
                           on_mode=None if self.lockstep else mode_status(cfg.name), scripted=self.scripted)
        self._rig, self._loop_obj = rig, loop
        stopper.target = loop
        if stopper.requested:
            loop.request_stop()
        # the loop must be the only Python thread of its process in real time (docs/architecture.md)
        self._event({"t": 0.0, "kind": "info", "rig": cfg.name, "controller": cfg.controller, "rate_hz": cfg.rate_hz,
                     "lockstep": self.lockstep, "realtime": granted, "python_threads": threading.active_count(),
                     "faults": [f.text for f in self.faults], "reset_faults": self.reset_faults,
                     # what each device said it is at bring-up (0x1018, the ESC's ids, a model string)
                     "identity": {n: dict(getattr(d, "identity", {}) or {}) for n, d in rig.devices.items()},
                     "t0_epoch_ns": time.time_ns()})  # sample time 0, for log times
        if not self.lockstep:
            for line in start_banner(cfg, self.record_path):
                self._say(line)
        notify("ready", f"{cfg.name}: running at {cfg.rate_hz:g} Hz")
        rig.start_loop()
        if self.lockstep:
            # the heap made so far (modules, the rig, the twins) out of the collector's reach: the
            # collector stays on for a long sweep's garbage, but its full passes no longer walk
            # every object of the process (real time disables it: hil.system.rt.setup_realtime)
            gc.freeze()
        wall0, cpu0 = time.perf_counter(), time.process_time()
        world0 = rig.world_timing()  # the world's counts before the loop's first tick
        try:
            result = loop.run()
        finally:
            if self.lockstep:
                gc.unfreeze()
        self.expected_samples = result.ticks - result.ring_dropped
        if stopper.received is not None:  # which signal it was: the mode event says only "stop requested"
            self._say(f"hil: {signal_name(stopper.received)}: safe stop")
            self._event({"t": clock.now_s(), "kind": "stop_signal", "signal": signal_name(stopper.received)})
        # the ticks alone, for `hil perf lockstep`: wall time, and this process's CPU time
        loop_wall_s, loop_cpu_s = time.perf_counter() - wall0, time.process_time() - cpu0
        notify("stopping", f"{cfg.name}: {result.final_mode}")
        if self.report is not None:
            self.report.update(ticks=clock.ticks, misses=clock.misses, period_s=clock.period_s,
                               lateness_us=clock.lateness.summary(), exec_us=clock.execution.summary(),
                               final_mode=result.final_mode, fault=result.fault, realtime=granted,
                               loop_wall_s=loop_wall_s, loop_cpu_s=loop_cpu_s,
                               device_late=getattr(clock, "device_late", None),
                               world_timing=_counted_since(world0, rig.world_timing()))
        status = EXIT_OK
        found = rig.disable()
        drive = cfg.force_axis.command.device
        axis_fault = getattr(rig.drive, "fault", None)
        problems = found.get(drive, [])
        self._event({"t": clock.now_s(), "kind": "disabled", "device": drive, "problems": problems,
                     "fault": str(axis_fault) if axis_fault else None,
                     "others": {n: p for n, p in found.items() if n != drive}})
        for name, items in found.items():
            for p in items:
                self._say(f"hil: disabling {name}: {p}")
        fault_text = ""  # the fault and the run's figures in one line: one fault, one line
        if result.fault is not None:
            fault_text = f"run ended in a fault: {result.fault}; "
            status = EXIT_SIDECAR if result.fault.startswith("sidecar:") else EXIT_FAULT
        self._say(f"hil: {fault_text}{cfg.name}: {result.ticks} ticks, {result.misses} missed deadlines, "
                  f"ended {result.final_mode}, ring dropped {result.ring_dropped}"
                  + (f", recording {self.record_path}" if self.record_path else ""), hil_log.ERROR if fault_text else hil_log.INFO)
        self.status = status
        return status

    def _fired_events(self, rig: Rig, t_loop_s: float) -> None:
        for t_world, spec in rig.fired_faults():
            self._event({"t": t_loop_s, "kind": "fault_injected", "fault": spec.text, "device": spec.device,
                         "world_t": t_world})

    def _sidecar_health(self) -> Callable[[], str | None]:
        """Once a second: is the sidecar alive, and is it still draining the rings?"""
        proc, samples = self.proc, self.samples
        last = [samples.consumed, time.monotonic()]

        def check() -> str | None:
            if self.faults:
                self._fired_events(self._rig, self._loop_obj.clock.now_s())
            if not proc.is_alive():
                return f"sidecar: the recording/telemetry process exited (status {proc.exitcode})"
            now, consumed = time.monotonic(), samples.consumed
            if consumed != last[0] or not samples.pending:
                last[0], last[1] = consumed, now
            elif now - last[1] > SIDECAR_STALL_S:
                self.stalled = True
                return (f"sidecar: the recording/telemetry process (pid {proc.pid}) has not drained its ring for "
                        f"{now - last[1]:.1f} s (stopped or hung): samples from here on are not recorded")
            return None

        return check

    def _stop_sidecar(self) -> None:
        self._end_sidecar()
        if self.start_failed:
            removed = drop_unstarted_recording(self.record_path, self.record_was_there)
            self._say(sidecar_failed(self.cfg, self.record_path, self.start_failure, removed), hil_log.ERROR)
        elif self.status == EXIT_OK and self.record_path and self.expected_samples:
            short = split_shortfall(self.record_path, self.expected_samples)  # every part of a split one
            if short is not None:  # a full disk or a file-size limit cut it: the sidecar went on without it
                self._say(f"hil: the recording {self.record_path} is incomplete: {short} (exit status {EXIT_SIDECAR})",
                          hil_log.ERROR)
                self.status = EXIT_SIDECAR

    def _end_sidecar(self) -> None:
        if self.sidecar is not None:
            self.sidecar.close()
        proc = self.proc
        if proc is None or proc.pid is None:  # never started (its start raised): nothing to stop
            return
        try:
            self.stop_w.send("stop")  # a few bytes into a pipe: never blocks, even on a stopped child
        except OSError:
            pass  # the sidecar is gone and its end of the pipe with it
        self.stop_w.close()
        proc.join(0.5 if self.stalled else SIDECAR_JOIN_TIMEOUT_S)
        if proc.is_alive():
            self._say(f"hil: the sidecar (pid {proc.pid}) did not finish the recording in time; killing it "
                      f"(the recording ends at its last flushed chunk: `hil recover` finishes it)")
            proc.kill()  # SIGKILL: SIGTERM would wait on a stopped process
            proc.join(SIDECAR_JOIN_TIMEOUT_S)
        if proc.exitcode != 0 and self.status == EXIT_OK and not self.start_failed:
            self._say(f"hil: the recording/telemetry sidecar failed (exit status {proc.exitcode}): "
                      f"the recording may be incomplete")
            self.status = EXIT_SIDECAR


__all__ = ["run", "EXIT_OK", "EXIT_CONFIG", "EXIT_FAULT", "EXIT_SIDECAR"]
