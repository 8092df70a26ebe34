"""``python -m hil.benchmark.daq_calls``: µs per DAQmx read and write call on seed 003's DAQ path.

Seed 003 runs its loop at 10 kHz (100 µs a tick), and the DAQ is read and written once a tick.
This measures what one call costs, on the twin (``SimNidaqmx`` over an in-process board, what
lockstep runs) and, with ``--hardware Dev1``, on an NI DAQ through nidaqmx:

* ``task.read`` / ``task.write``: nidaqmx's ``Task`` methods (a new list or numpy array per call);
* ``read_one_sample`` / ``write_one_sample``: nidaqmx's ``AnalogMultiChannelReader`` and
  ``AnalogMultiChannelWriter`` into preallocated float64 arrays (what the driver uses);
* ``device.read`` / ``device.write``: the driver's whole call (``DaqmxDevice``), scales and checks
  included;
* ``amp.read @10kHz``: seed 003's other device on the same tick, the amplifier's driver
  (``PiezoJenaDevice``, NV 40/3 on its twin's byte pipe), read every 100 µs tick: µs per tick,
  its polls of the serial port included (the twin's own time between ticks is not counted).

A benchmark, not a test: it asserts nothing and prints figures (the median of ``--repeats``
batches of ``--calls`` calls each, and the best batch), which are noisy on a shared machine.
Times are the calling thread's CPU time (``time.thread_time_ns``) over a batch: time the thread
spends preempted by other processes is not counted, cache and frequency effects of their load
are. ``amp.read`` is timed per tick on the wall clock (the twin runs between two reads).

Decisions taken here:

* The board is not ticked between calls: a read's cost does not depend on whether its sample is
  new, and a tick would add the world's cost to the figure.
* The twin's calls are timed on a board in this process (lockstep): the real-time endpoint adds
  only the shared-memory mapping, the same loads and stores.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any


def _per_call_us(fn: Callable[[], Any], calls: int, repeats: int) -> tuple[float, float]:
    """(median, best) over ``repeats`` batches of µs per call of ``fn``."""
    fn()  # warm: first-call caches (lru_cache of channel names, numpy's dispatch)
    batches = []
    for _ in range(repeats):
        t0 = time.thread_time_ns()
        for _ in range(calls):
            fn()
        batches.append((time.thread_time_ns() - t0) / calls / 1e3)
    return statistics.median(batches), min(batches)


def _tasks(api: Any, device: str) -> tuple[Any, Any]:
    """An AI task of two channels and an AO task of one, hardware-timed single point at 10 kHz."""
    hwtsp = api.constants.AcquisitionType.HW_TIMED_SINGLE_POINT
    ai = api.Task()
    ai.ai_channels.add_ai_voltage_chan(f"{device}/ai0", min_val=-10.0, max_val=10.0)
    ai.ai_channels.add_ai_voltage_chan(f"{device}/ai1", min_val=-10.0, max_val=10.0)
    ai.timing.cfg_samp_clk_timing(10000.0, sample_mode=hwtsp)
    ao = api.Task()
    ao.ao_channels.add_ao_voltage_chan(f"{device}/ao0", min_val=0.0, max_val=10.0)
    ao.timing.cfg_samp_clk_timing(10000.0, source=f"/{device}/ai/SampleClock", sample_mode=hwtsp)
    ao.start()
    ai.start()
    return ai, ao


def measure(api: Any, device: str, calls: int, repeats: int) -> dict[str, tuple[float, float]]:
    """µs per call (median, best) of each way to read and write, on ``api`` (nidaqmx or the twin's).

    Raises:
        Exception: whatever ``api`` raises (a DaqError on hardware that refuses the tasks).
    """
    import numpy as np

    out: dict[str, tuple[float, float]] = {}
    ai, ao = _tasks(api, device)
    try:
        out["task.read"] = _per_call_us(lambda: ai.read(timeout=0.1), calls, repeats)
        out["task.write"] = _per_call_us(lambda: ao.write(1.0, timeout=0.1), calls, repeats)
        readers = getattr(api, "stream_readers", None)
        writers = getattr(api, "stream_writers", None)
        if readers is not None and writers is not None:
            r = readers.AnalogMultiChannelReader(ai.in_stream)
            w = writers.AnalogMultiChannelWriter(ao.out_stream)
            buf_in, buf_out = np.zeros(2), np.ones(1)
            out["read_one_sample"] = _per_call_us(lambda: r.read_one_sample(buf_in, timeout=0.1), calls, repeats)
            out["write_one_sample"] = _per_call_us(lambda: w.write_one_sample(buf_out, timeout=0.1), calls, repeats)
    finally:
        for t in (ai, ao):
            t.close()
    return out


def measure_device(calls: int, repeats: int) -> dict[str, tuple[float, float]]:
    """µs per call of the driver's ``read`` and ``write`` on the twin (seed 003's settings)."""
    from drivers.daqmx.device import DaqmxDevice
    from sim_devices.twins.daqmx.board import SimDaq
    from sim_devices.twins.daqmx.twin import SimNidaqmx

    board = SimDaq()
    board.set_ai("ai0", 1.0)
    board.set_ai("ai1", 0.5)
    dev = DaqmxDevice.from_transport("daq", SimNidaqmx(board))
    dev.activate(lambda: None)
    try:
        cmd = {"position": 20.0e-6}
        return {"device.read": _per_call_us(lambda: dev.read(0.0), calls, repeats),
                "device.write": _per_call_us(lambda: dev.write(cmd), calls, repeats)}
    finally:
        dev.deactivate(lambda: None)
        dev.close()


def measure_amplifier(ticks: int, repeats: int) -> dict[str, tuple[float, float]]:
    """µs per tick of the amplifier driver's ``read`` on a 10 kHz loop (seed 003's settings)."""
    from drivers.piezojena.device import PiezoJenaDevice
    from sim_devices.twins.piezojena.twin import PiezoJenaTwin

    period = 1.0e-4
    twin = PiezoJenaTwin("nv40", endpoint="pipe", channel=0)
    twin.open()
    dev = PiezoJenaDevice.open("amp", twin.client(), PiezoJenaDevice.Settings(period_s=period, position_every_s=0.02))
    k = 0

    def cycle() -> None:
        nonlocal k
        k += 1
        twin.advance_to(k * period)

    try:
        dev.activate(cycle)
        batches = []
        for _ in range(repeats):
            spent = 0
            for _ in range(ticks):
                cycle()
                t0 = time.perf_counter_ns()  # wall time: a CPU-time clock read costs as much as the call
                dev.read(k * period)
                spent += time.perf_counter_ns() - t0
            batches.append(spent / ticks / 1e3)
        return {"amp.read @10kHz": (statistics.median(batches), min(batches))}
    finally:
        dev.close()
        twin.close()


def main(argv: Sequence[str] | None = None) -> int:
    """Print µs per call for each way to read and write the DAQ.

    Raises:
        SystemExit: bad arguments (argparse).
    """
    ap = argparse.ArgumentParser(prog="python -m hil.benchmark.daq_calls", description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=20000, help="calls per batch (default 20000)")
    ap.add_argument("--repeats", type=int, default=5, help="batches (default 5)")
    ap.add_argument("--hardware", metavar="DEVICE", help="also time an NI DAQ of this name through nidaqmx (Dev1)")
    args = ap.parse_args(argv)
    if args.calls < 1 or args.repeats < 1:
        ap.error(f"--calls = {args.calls}, --repeats = {args.repeats}: expected both >= 1")
    from sim_devices.twins.daqmx.board import SimDaq
    from sim_devices.twins.daqmx.twin import SimNidaqmx

    failed = ""
    rows = [("twin", k, v) for k, v in measure(SimNidaqmx(SimDaq()), "Dev1", args.calls, args.repeats).items()]
    rows += [("twin", k, v) for k, v in measure_device(args.calls, args.repeats).items()]
    rows += [("twin", k, v) for k, v in measure_amplifier(args.calls, args.repeats).items()]
    if args.hardware:
        import nidaqmx
        import nidaqmx.stream_readers
        import nidaqmx.stream_writers

        try:
            rows += [(args.hardware, k, v) for k, v in measure(nidaqmx, args.hardware, args.calls, args.repeats).items()]
        except Exception as err:  # noqa: BLE001 - no NI-DAQmx library, no such device: say which, after the twin's
            failed = (f"--hardware {args.hardware}: {type(err).__name__}: {str(err).splitlines()[0]} (expected an NI "
                      f"DAQ of that name and NI-DAQmx installed)")
    print(f"{'on':<8} {'call':<18} {'µs/call p50':>12} {'best':>8}   ({args.repeats} x {args.calls} calls; noisy on a shared host)")
    for where, call, (med, best) in rows:
        print(f"{where:<8} {call:<18} {med:>12.2f} {best:>8.2f}")
    if failed:
        print(failed, file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
