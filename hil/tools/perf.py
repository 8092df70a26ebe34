"""``hil perf loop``: the rig's loop against a bare reference loop, in the same run, in real time.

The bare loop waits on the same ``RealtimeClock`` (sleep then spin, same real-time setup) and
does no work. The rig's loop is a full run of the rig (devices, controller, supervisor, ring,
sidecar and simulated world processes, recording to a temporary file) at the same rate. Figures
are fractions of the period, so they compare across rates and machines; ratios compare the two
loops measured minutes apart on the same machine, which is what a shared, noisy machine allows.

miss_rate = missed deadlines / (ticks run + missed deadlines). Ratios are taken against floors so
that they say something: a miss rate against one miss in the run (0 vs 0 gives 1.0, not NaN);
lateness against 1 % of the period (``LATENESS_FLOOR_FRACTION``). Lateness is binned at 1 µs, so
without a floor a p99 of 2 µs against 1 µs would read "2x" although both are at the histogram's
resolution and 0.1 % of a 1 kHz period; 1 % of the period is the lateness below which a
force loop cannot tell (a 1 % phase jitter of its sample instant). The raw fractions are printed
and written unfloored.

``--foxglove`` adds a third loop at each rate: the same rig run with the live Foxglove view on a
free loopback port and a Foxglove client (:class:`hil.tools.foxglove_client.ClientProcess`) attached,
subscribed to every channel, for the whole run; its rows sit beside the plain rig run's, with
the same columns and ratios against the bare loop, and the client's message count.

Decisions taken here:

* The rig+Foxglove loop is named ``<rig>+foxglove`` (table and JSON); with ``--foxglove`` the loop
  column widens to fit it, and the JSON row of that loop also carries ``client_messages`` (all
  topics) and ``client_first_tick``. Without ``--foxglove`` the output and JSON are unchanged.
* The client process is started just before the run (the view is served by the sidecar, which
  the run starts); it connects as soon as the view is up, during the rig's bring-up, and the
  printed ``first tick`` says whether it was attached from the loop's first tick (0 or 1) or came
  in late. A client that never connected or received nothing fails the command (exit 1): the
  figures would otherwise claim a measurement that was not made.
* The progress bar is one per rate, advancing as each loop ends, never inside a measured loop: a
  redraw in the bare loop is work the reference does not otherwise do, and the rig's run is one
  blocking call whose process may run no other Python thread in real time. It is closed before
  that rate's rows are printed, so a terminal shows the bar's line and then the rows.
* Runs at one rate are 0.5 s apart (as before), the Foxglove run after the plain rig run.
* ``tick p50 µs`` (JSON ``tick_p50_us``) is the p50 of the clock's execution histogram of the same
  run: wake-up to the tick's sample pushed, the figure the loop publishes as ``exec_us`` (1 µs bins,
  the bin's upper edge). The bare loop's is the clock's own cost per tick, the floor under the rig's.
* Each rate is applied as ``--set rig.rate_hz=...``, so the rig is checked at that rate as its file
  would be (a config error, exit 2); a rig run that ends in a fault raises :class:`PerfRunFault`,
  which ``hil perf loop`` prints as one line naming the rig, its file, the rate and the fault,
  with the run's own exit status (3 a fault, 4 its sidecar), never a traceback: it measured
  nothing, and the status says why as ``hil run``'s would. A Foxglove client that received
  nothing is a RuntimeError (exit 1): the rig ran, the measurement around it failed.
"""
from __future__ import annotations

import dataclasses
import io
import json
import os
import socket
import tempfile
import time
from typing import Any

from hil.runtime.clock import RealtimeClock
from hil.config.load import load_config
from hil.tools.progress import Progress
from hil.system.rt import restore_after_realtime, setup_realtime
from hil.system.rt_throttle import read_rt_throttle, rt_throttle_finding


class PerfRunFault(RuntimeError):
    """A rig run of ``hil perf loop`` ended in a fault (or failed to start): nothing measured.

    Attributes:
        status: the run's exit status (``hil.launch``: 3 a fault, 4 the sidecar).
    """

    def __init__(self, text: str, status: int) -> None:
        super().__init__(text)
        self.status = status


def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def bare_loop(rate_hz: float, seconds: float, spin_fraction: float) -> dict[str, Any]:
    """The reference: the same clock and real-time setup, no work."""
    clock = RealtimeClock(1.0 / rate_hz, spin_fraction)
    n = int(seconds * rate_hz)
    cpus = os.cpu_count() or 1
    setup_realtime(cpu=cpus - 1 if cpus > 1 else None)
    try:
        clock.start()
        while clock.ticks + clock.misses < n:
            clock.wait()
            clock.tick_done()
    finally:
        restore_after_realtime()
    return {"ticks": clock.ticks, "misses": clock.misses, "period_s": clock.period_s, "lateness_us": clock.lateness.summary(),
            "exec_us": clock.execution.summary()}


def rig_loop(rig_path: str, rate_hz: float, seconds: float, *, foxglove: bool = False) -> dict[str, Any]:
    """A full real-time run of the rig at ``rate_hz`` for ``seconds``.

    Args:
        rig_path: the rig's TOML file.
        rate_hz: the loop rate, Hz.
        seconds: the run's duration, s.
        foxglove: serve the live Foxglove view on a free loopback port, with a client process
            attached to it for the whole run.

    Returns:
        The run's timing report (``hil.launch.run``'s ``report``); with foxglove, also ``client``:
        the :class:`hil.tools.foxglove_client.ClientResult`.

    Raises:
        PerfRunFault: if the run ended in a fault or did not start.
        RuntimeError: if the Foxglove client received nothing.
    """
    from hil.launch import run

    # the rate as an override, checked as the rig file's own would be (a drive's watchdog, a
    # serial line's bytes per cycle): a rate the rig cannot run is a ConfigError, not a fault
    cfg = load_config(rig_path, [f"rig.rate_hz={rate_hz!r}"])
    # the benchmark measures missed deadlines, it must not stop at them: the loop's own timing
    # watchdogs are opened up to just under the drive's (whose 100 ms watchdog still holds)
    devices = {}
    for name, d in cfg.devices.items():  # every sensor's silence limit opened up the same way
        stale = getattr(d.settings, "stale_after_s", None)
        if stale is not None:
            d = dataclasses.replace(d, settings=dataclasses.replace(d.settings, stale_after_s=max(stale, 0.09)))
        devices[name] = d
    cfg = dataclasses.replace(cfg, safety=dataclasses.replace(cfg.safety, max_miss_rate=1.0,
                                                              max_stall_s=max(cfg.safety.max_stall_s, 0.09)),
                              devices=devices)
    view_port = _free_tcp_port() if foxglove else None
    tel = dataclasses.replace(cfg.telemetry, listen=(f"tcp/127.0.0.1:{_free_tcp_port()}",), connect=(),
                              foxglove=f"127.0.0.1:{view_port}" if view_port else None)
    cfg = dataclasses.replace(cfg, telemetry=tel)
    report: dict[str, Any] = {}
    client = None
    if view_port is not None:
        from hil.tools.foxglove_client import ClientProcess

        client = ClientProcess(view_port)
        client.start()
    try:
        with tempfile.TemporaryDirectory(prefix="hil-perf-") as d:
            status = run(cfg, lockstep=False, duration_s=seconds, record_path=os.path.join(d, "perf.mcap"),
                         out=io.StringIO(), report=report)
    finally:
        got = client.stop() if client is not None else None
    if status != 0 or not report:
        why = report.get("fault") or ("the run did not start" if not report else "no fault named")
        ended = "ended in a fault" if status == 3 else f"ended with exit {status}"
        raise PerfRunFault(f"rig {cfg.name} ({rig_path}) at {rate_hz:g} Hz {ended}: {why}: nothing measured",
                           status if status > 1 else 3)
    if got is not None:
        if got.error or not got.total:
            raise RuntimeError(f"rig run at {rate_hz:g} Hz with the Foxglove view: the client on port {view_port} "
                               f"received {got.total} messages ({got.error or 'no error reported'})")
        report["client"] = got
    return report


def _figures(rate_hz: float, name: str, r: dict[str, Any]) -> dict[str, Any]:
    period_us = r["period_s"] * 1e6
    total = r["ticks"] + r["misses"]
    return {
        "rate_hz": rate_hz,
        "loop": name,
        "ticks": r["ticks"],
        "misses": r["misses"],
        "miss_rate": r["misses"] / total if total else 0.0,
        "p99_frac": r["lateness_us"]["p99"] / period_us,
        "p999_frac": r["lateness_us"]["p999"] / period_us,
        "max_frac": r["lateness_us"]["max"] / period_us,
        # the tick's own time (wake-up to the sample pushed), the clock's execution histogram of the same run
        "tick_p50_us": r["exec_us"]["p50"],
        # a device-paced loop only: the misses that were the device's lateness, not the loop's (hil.runtime.clock_device)
        **({"device_late": r["device_late"]} if r.get("device_late") is not None else {}),
        # an edge-paced simulated world only: its late samples and the commands it had to step without
        **(dict(r["world_timing"]) if r.get("world_timing") else {}),
    }


#: lateness ratios are taken against at least this fraction of the period (see the module docstring)
LATENESS_FLOOR_FRACTION = 0.01
#: the rig/bare target on miss rate and p99: 1.5x up to 1 kHz (the loop's own issue), 2x above it
#: (issue 18's 10 kHz rig, whose clock is a simulated board in another process)
RATIO_TARGET, RATIO_TARGET_FAST, FAST_RATE_HZ = 1.5, 2.0, 1000.0


def ratio_target(rate_hz: float) -> float:
    """The rig/bare target at ``rate_hz`` (``RATIO_TARGET`` up to ``FAST_RATE_HZ``, then ``RATIO_TARGET_FAST``)."""
    return RATIO_TARGET if rate_hz <= FAST_RATE_HZ else RATIO_TARGET_FAST


def _ratio(a: float, b: float, floor: float) -> float:
    return max(a, floor) / max(b, floor)


def _row_text(rate: float, f: dict[str, Any], width: int) -> str:
    return (f"{rate:8g} {f['loop']:>{width}} {f['ticks']:7d} {f['misses']:6d} {f['miss_rate']:10.5f} "
            f"{f['p99_frac']:8.4f} {f['p999_frac']:8.4f} {f['max_frac']:8.4f} {f['tick_p50_us']:12.1f}")


def _ratio_text(rate: float, f: dict[str, Any], bare: dict[str, Any], width: int, what: str) -> str:
    n = bare["ticks"] + bare["misses"]
    miss_ratio = _ratio(f["miss_rate"], bare["miss_rate"], 1.0 / max(n, 1))
    p99_ratio = _ratio(f["p99_frac"], bare["p99_frac"], LATENESS_FLOOR_FRACTION)
    p999_ratio = _ratio(f["p999_frac"], bare["p999_frac"], LATENESS_FLOOR_FRACTION)
    target = ratio_target(rate)
    verdict = "within" if miss_ratio <= target and p99_ratio <= target else "NOT within"
    return (f"{rate:8g} {'ratio':>{width}}   {what}: miss_rate {miss_ratio:.2f}x, p99 {p99_ratio:.2f}x, "
            f"p99.9 {p999_ratio:.2f}x  ({verdict} the {target:g}x target)")


def perf_loop(rig_path: str, rates: list[float], seconds: float, json_path: str | None, *, foxglove: bool = False) -> int:
    """``hil perf loop``: print (and optionally write) the bare loop against the rig's, per rate.

    Args:
        rig_path: the rig's TOML file.
        rates: loop rates, Hz.
        seconds: duration of each loop at each rate, s.
        json_path: where to write the rows as JSON, or None.
        foxglove: also run the rig with the live Foxglove view and a client attached.

    Returns:
        0 (failures raise).

    Raises:
        ConfigError: if the rig's config is invalid.
        PerfRunFault: if a rig run ended in a fault (its ``status`` is the run's exit status).
        RuntimeError: if a rig run's Foxglove client received nothing.
    """
    cfg = load_config(rig_path)
    rows: list[dict[str, Any]] = []
    fox_name = f"{cfg.name}+foxglove"
    width = max(10, len(fox_name)) if foxglove else 10
    print(f"hil perf loop: rig {cfg.name} ({rig_path}), {seconds:g} s per loop and rate, {os.cpu_count()} CPUs, "
          f"spin {cfg.spin_fraction:g} of the period" + (", Foxglove client attached to the third loop" if foxglove else ""))
    print(f"{'rate_hz':>8} {'loop':>{width}} {'ticks':>7} {'misses':>6} {'miss_rate':>10} {'p99/T':>8} {'p99.9/T':>8} {'max/T':>8} {'tick p50 µs':>12}")
    n_loops = 3 if foxglove else 2
    for rate in rates:
        fox: dict[str, Any] | None = None
        client: Any = None
        with Progress(f"hil perf loop {rate:g} Hz", n_loops) as bar:
            bar.update(0)
            bare = _figures(rate, "bare", bare_loop(rate, seconds, cfg.spin_fraction))
            bar.update(1)
            time.sleep(0.5)
            rig = _figures(rate, cfg.name, rig_report := rig_loop(rig_path, rate, seconds))
            bar.update(2)
            if foxglove:
                time.sleep(0.5)
                report = rig_loop(rig_path, rate, seconds, foxglove=True)
                client = report["client"]
                fox = _figures(rate, fox_name, report)
                fox["client_messages"] = client.total
                fox["client_first_tick"] = client.first_tick
                bar.update(3)
        for f in (bare, rig, *([fox] if fox else [])):
            rows.append(f)
            print(_row_text(rate, f, width))
        print(_ratio_text(rate, rig, bare, width, "rig/bare"))
        load = rig_report["loop_cpu_s"] / max(rig_report["loop_wall_s"], 1e-9)  # the loop's share of its core
        print(f"{rate:8g} {'throttle':>{width}}   RT throttle {rt_throttle_finding(read_rt_throttle(), rate, load=load)}")
        if rig.get("device_late") is not None:  # a device-paced rig: whose lateness the misses were
            print(f"{rate:8g} {'device':>{width}}   of the rig's {rig['misses']} misses, {rig['device_late']} were slots "
                  f"lost while the loop was already waiting for them (the device late, or the loop's core "
                  f"stalled inside the wait)")
        if rig.get("late_samples") is not None:  # the simulated board's own count (sim_devices.worlds.process)
            print(f"{rate:8g} {'world':>{width}}   the simulated board published {rig['late_samples']} samples over "
                  f"half a period late; {rig['late_commands']} of the loop's commands came after the world had "
                  f"begun the step (they reached the next one)")
        if fox is not None:
            print(_ratio_text(rate, fox, bare, width, "rig+foxglove/bare"))
            by_topic = ", ".join(f"{t} {n}" for t, n in sorted(client.counts.items()))
            print(f"{rate:8g} {'client':>{width}}   {client.total} messages received ({by_topic}), "
                  f"first /telemetry tick {client.first_tick}")
    if json_path:
        keys = ("rate_hz", "loop", "miss_rate", "p99_frac", "p999_frac", "tick_p50_us", "device_late", "late_samples",
                "late_commands")
        extra = ("client_messages", "client_first_tick")
        with open(json_path, "w") as fh:
            json.dump([{k: r[k] for k in (*keys, *extra) if k in r} for r in rows], fh, indent=2)
    return 0
