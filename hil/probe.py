"""``hil probe URL``: open one device by its URL, print its identity and a few readings in SI units.

A bench check before a rig file exists: is the sensor on that port, does the drive answer, what
does it read. ``sim://<kind>`` opens that kind's twin standing alone (no world behind it: the F/T
twins read a fixed wrench, the drives hold still), so the same command shows what a healthy
device prints. Exit status 0 when the device answered, 3 when it did not (the URL and what was
expected named), 2 for a URL this runtime cannot open (the known forms listed).

Decisions taken here:

* A probe never moves anything: drives are brought to OPERATION ENABLED holding their position,
  read, and walked down again; it is the smallest thing that shows a drive answers.
* Twins are stepped in this process between reads (one period of simulated time per wait
  cycle), so a probe of ``sim://`` is deterministic and needs no world process.
"""
from __future__ import annotations

import time
import urllib.parse
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, TextIO

from drivers.errors import DeviceError

PERIOD_S = 0.002
#: a device that has not delivered a reading within this many periods does not answer
ANSWER_CYCLES = 250
#: the wrench a standing-alone F/T twin reads, N and N·m (clearly not zero, clearly not a load)
TWIN_WRENCH = (0.5, -1.0, 2.0, 0.01, -0.02, 0.005)
KNOWN = ("sim://jr3", "sim://kwr75", "sim://cia402", "sim://ethercat", "jr3://pci/<address>", "jr3://dev/jr3",
         "serial:///dev/<port>?baudrate=460800 (KWR75)", "can://socketcan/<if>?node=<n>",
         "can://slcan/<port>?node=<n>", "ethercat://<if>?slave=<n>")
AXES = ("x", "y", "z")


class UnknownUrl(ValueError):
    """A URL this runtime has no device for."""


def _fmt(values: dict[str, float]) -> str:
    unit = {"position": "m", "velocity": "m/s"}
    parts = []
    for k, v in values.items():
        u = unit.get(k) or ("N" if k.startswith("force") else "N·m" if k.startswith("torque") else "")
        parts.append(f"{k} = {v:+.6g} {u}".rstrip())
    return ", ".join(parts)


@contextmanager
def _jr3(url: str) -> Iterator[tuple[str, Callable[[], str], Callable[[], None]]]:
    import os

    from drivers.registry import load

    twin = None
    t = [0.0]
    if url.startswith("sim://"):
        from sim_devices.jr3_twin import Jr3Twin

        twin = Jr3Twin(seed=0)
        url = f"jr3://shm/{os.path.basename(twin.path)}"  # the twin's map, opened as any JR3 map is
    driver: Any = load("jr3").from_url("probe", url)  # type: ignore[attr-defined]

    def cycle() -> None:
        t[0] += PERIOD_S
        if twin is not None:
            twin.advance_to(t[0], TWIN_WRENCH)
        else:
            time.sleep(PERIOD_S)  # hardware: nothing to wait on but its own sample clock

    try:
        driver.activate(cycle)
        ident = ", ".join(f"{k} {v}" for k, v in driver.identity.items())

        def read() -> str:
            for _ in range(ANSWER_CYCLES):
                cycle()
                r = driver.read(t[0])
                if r.fresh:
                    return _fmt(r.values) + (f"  [problem: {r.problem}]" if r.problem else "")
            raise DeviceError(f"no fresh sample within {ANSWER_CYCLES * PERIOD_S:g} s", device="probe")

        yield f"JR3: {ident}", read, cycle
    finally:
        driver.deactivate(cycle)
        driver.close()
        if twin is not None:
            twin.close()


@contextmanager
def _kwr75(url: str) -> Iterator[tuple[str, Callable[[], str], Callable[[], None]]]:
    from drivers.kwr75.driver import Kwr75Driver

    twin = None
    if url.startswith("sim://"):
        from sim_devices.kwr75_twin import Kwr75Twin

        twin = Kwr75Twin()
        twin.open()
        url = twin.port_path
    driver = Kwr75Driver.from_url(url)
    t0 = time.monotonic()

    def cycle() -> None:
        if twin is not None:
            twin.service()
            twin.emit(TWIN_WRENCH)
        time.sleep(PERIOD_S / 2)  # a pty (or a serial port) moves bytes on its own time

    try:
        driver.start()

        def read() -> str:
            for _ in range(ANSWER_CYCLES):
                cycle()
                s = driver.poll(time.monotonic() - t0)
                if s is not None:
                    return _fmt(dict(zip(("force.x", "force.y", "force.z", "torque.x", "torque.y", "torque.z"),
                                         s.wrench)))
            raise DeviceError(f"no KWR75 frame within {ANSWER_CYCLES * PERIOD_S / 2:g} s (is it streaming at "
                              f"the URL's baud rate?)", device="probe")

        yield f"Kunwei KWR75 on {url} (model {driver.model})", read, cycle
    finally:
        driver.close()
        if twin is not None:
            twin.close()


@contextmanager
def _cia402(url: str) -> Iterator[tuple[str, Callable[[], str], Callable[[], None]]]:
    from drivers.registry import load

    kind: Any = load("cia402")
    twin = bus = None
    t = [0.0]
    if url.startswith("sim://"):
        import can

        from sim_devices.canopen_twin import Cia402CanTwin

        channel = f"probe-{uuid.uuid4().hex}"
        bus = can.Bus(interface="virtual", channel=channel)
        twin = Cia402CanTwin(bus)
        settings = kind.Settings(counts_per_m=twin.counts_per_m)
        driver = kind.from_url("probe", f"can://virtual/{channel}?node=2", settings)
    else:
        driver = kind.from_url("probe", url)

    def cycle() -> None:
        t[0] += PERIOD_S
        if twin is not None:
            twin.advance_to(t[0])
        else:
            time.sleep(PERIOD_S)

    try:
        driver.activate(cycle)

        def read() -> str:
            cycle()
            r = driver.read(t[0])
            return _fmt(r.values) + (f"  [problem: {r.problem}]" if r.problem else "")

        yield f"CiA 402 drive on CANopen, {url} (mode {driver.settings.mode})", read, cycle
    finally:
        driver.deactivate(cycle)
        driver.close()
        if twin is not None:
            twin.close()
        if bus is not None:
            bus.shutdown()


@contextmanager
def _ethercat(url: str) -> Iterator[tuple[str, Callable[[], str], Callable[[], None]]]:
    from drivers.ethercat.driver import CspAxisDriver

    twin = None
    counts_per_m = 1.0e7
    if url.startswith("sim://"):
        from sim_devices.ethercat_master import LocalWire, SimMaster
        from sim_devices.ethercat_twin import CspSlaveTwin

        twin = CspSlaveTwin(counts_per_m=counts_per_m)
        master = SimMaster(LocalWire(twin))
        master.open("sim0")
        driver = CspAxisDriver(master, counts_per_m=counts_per_m)
    else:
        driver = CspAxisDriver.from_url(url, counts_per_m=counts_per_m)
    t = [0.0]

    def cycle() -> None:
        t[0] += PERIOD_S
        if twin is not None:
            twin.cycle(t[0])
            twin.position_actual_m = twin.position_demand_m
        else:
            time.sleep(PERIOD_S)

    try:
        driver.bring_up(cycle)

        def read() -> str:
            s = driver.read()
            driver.write(s.position_m)  # hold: the next frame in flight
            cycle()
            return (f"position = {s.position_m:+.6g} m ({s.position_counts} counts at {counts_per_m:g}/m), "
                    f"{s.state.value}, statusword 0x{s.statusword:04X}" + (f"  [problem: {s.problem}]" if s.problem else ""))

        yield f"CiA 402 drive on EtherCAT (CSP), {url}", read, cycle
    finally:
        driver.disable(cycle)


def _opener(url: str) -> Callable[[str], Any]:
    parts = urllib.parse.urlsplit(url)
    if parts.scheme == "sim":
        table = {"jr3": _jr3, "kwr75": _kwr75, "cia402": _cia402, "ethercat": _ethercat}
        if parts.netloc in table and parts.path in ("", "/") and not parts.query:
            return table[parts.netloc]
    elif parts.scheme == "jr3":
        return _jr3
    elif parts.scheme == "serial" or (not parts.scheme and url.startswith("/dev/")):
        return _kwr75
    elif parts.scheme == "can":
        return _cia402
    elif parts.scheme == "ethercat":
        return _ethercat
    raise UnknownUrl(f"no device for {url!r}: expected one of {', '.join(KNOWN)}")


def probe(url: str, *, samples: int = 3, out: TextIO, err: TextIO) -> int:
    """Open the device at ``url``, print its identity and ``samples`` readings; the exit status.

    Returns:
        0 the device answered, 2 an unknown URL, 3 the device did not answer (or failed).
    """
    try:
        opener = _opener(url)
    except UnknownUrl as e:
        print(f"hil probe: {e}", file=err)
        return 2
    try:
        with opener(url) as (identity, read, _cycle):
            print(identity, file=out)
            for _ in range(samples):
                print("  " + read(), file=out)
    except ValueError as e:  # a malformed URL, found by the driver's own parser
        print(f"hil probe: {url}: {e}", file=err)
        return 2
    except (DeviceError, OSError) as e:
        print(f"hil probe: {url} did not answer as a device should: {e}", file=err)
        return 3
    return 0


__all__ = ["probe", "KNOWN"]
