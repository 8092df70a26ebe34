"""The runtime's devices on fast twins (``--twins fast``): ``Device`` subclasses over ``sim_devices.fast``'s models.

Under ``--twins fast`` the world makes each device as a plain model (``sim_devices.fast``) instead
of a twin serving its wire protocol, and the rig opens the device's fast class here on that model
instead of the kind's driver: the same ``Device`` interface (``read`` / ``write`` / ``activate`` /
``deactivate``, the same state and command interfaces, the same settings), with the driver's own
unit conversions and checks where they change what the loop sees. What each model keeps of the
wire path is in its module's docstring.

``check_twins`` is what ``hil.launch.run`` asks before anything starts.

Decisions taken here:

* Lockstep only: a real-time run must exercise the wire (the driver, the transport, the twin in
  its own process), so ``--twins fast`` without ``--lockstep`` is a config error (exit 2).
* Faults (``--fault`` or the scenario's ``faults`` table) with ``--twins fast`` are a config error:
  every fault the twins offer is a fault of the wire or of the device's protocol engine, which a
  fast twin does not have. Refusing says so; ignoring them would make a run that looks faulted and
  is not.
* A fast CSP drive's ``activate`` waits as many cycles as the wire driver's bring-up does
  (``CSP_BRING_UP_CYCLES``, counted on the default rig: the AL states and the CiA 402 walk), doing
  nothing in them: the world runs the same time before the first tick (the surface's feed starts
  at a world time), and the sensor has samples by then, as on the wire. Cheap (seven world steps a
  drive) and without it the tare ends a tick later than on the wire.
* ``identity`` says ``"twins": "fast"`` beside the kind, so the run's info event names the twins
  per device too.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, ClassVar

from drivers.base import AxisLimits, Device, Reading, WaitCycle
from drivers.errors import DeviceError, DeviceStateError, DeviceTimeoutError
from hil.errors import ConfigError
from hil.runtime.fast_micro_devices import FastDaqDevice, FastPiezoDevice
from sim_devices.fast.kinds import fast_refusals

#: wait cycles of the wire CSP driver's bring-up against its twin (AL states, SDO set-up, the CiA
#: 402 walk to OPERATION ENABLED), counted per drive on the default, seed001 and seed004 rigs
CSP_BRING_UP_CYCLES = 7
#: the values ``--twins`` takes
TWINS_CHOICES = ("wire", "fast")
_FT = ("force.x", "force.y", "force.z", "torque.x", "torque.y", "torque.z")


def check_twins(cfg: Any, twins: str, lockstep: bool, faults: tuple[Any, ...] = ()) -> None:
    """Refuse a ``twins`` choice the run cannot have, before anything starts.

    Args:
        cfg: the run's ``RigConfig``.
        twins: ``"wire"`` or ``"fast"``.
        lockstep: the run is in lockstep.
        faults: the run's ``--fault`` specs.

    Raises:
        ConfigError: an unknown value; ``fast`` in real time, on hardware, with faults, or on a rig
            with a device kind that has no fast twin.
    """
    if twins not in TWINS_CHOICES:
        raise ConfigError(cfg.path, "--twins", twins, "one of " + ", ".join(TWINS_CHOICES))
    if twins == "wire":
        return
    if not lockstep:
        raise ConfigError(cfg.path, "--twins", twins, "--lockstep as well: a real-time run exercises the wire "
                          "twins (the drivers, the transports, the world process); fast twins are for lockstep "
                          "sweeps and tuning")
    if not cfg.simulated:
        raise ConfigError(cfg.path, "--twins", twins, "a simulated rig (every device sim://)")
    scenario = getattr(cfg, "checked_scenario", None)
    fired = [f.text for f in faults] + [f.text for f in getattr(scenario, "injections", ())]
    if fired:
        raise ConfigError(cfg.path, "--twins", twins, f"no faults ({', '.join(fired)}): faults are fired by the "
                          "wire twins (run with --twins wire)")
    refused = fast_refusals({n: (d.kind, d.settings) for n, d in cfg.devices.items()})
    if refused:
        raise ConfigError(cfg.path, "--twins", twins, f"devices with fast twins; {'; '.join(refused)} "
                          "(run this rig with --twins wire)")


def open_fast(name: str, kind: str, model: Any, settings: Any, limits: AxisLimits | None = None) -> Device:
    """The fast device of ``kind`` on its world's model (a ``TwinHandle.endpoint`` of a fast world).

    Raises:
        ValueError: a kind without a fast device.
    """
    cls = FAST_DEVICES.get(kind)
    if cls is None:
        raise ValueError(f"devices.{name}.kind = {kind!r}: expected one of {', '.join(FAST_DEVICES)} for --twins fast")
    dev = cls(name, settings, model)
    dev.limits = limits
    return dev


class FastKwr75Device(Device):
    """A KWR75 on its fast twin (``sim_devices.fast.ft.FastKwr75``): the driver's reading, no serial line.

    As ``drivers.kwr75.device.Kwr75Device``: the newest sample in N and N·m, offset included; a
    tick without a new one repeats the last with ``fresh = False`` (NaN before the first); no new
    sample for longer than ``stale_after_s`` raises, counted from the first read.
    """

    kind: ClassVar[str] = "kwr75"
    title: ClassVar[str] = "Kunwei KWR75 F/T sensor (fast twin)"
    state_interfaces: ClassVar[tuple[str, ...]] = _FT
    command_interfaces: ClassVar[tuple[str, ...]] = ()

    def __init__(self, name: str, settings: Any, model: Any) -> None:
        super().__init__(name, settings)
        self.model = model
        self._last = dict.fromkeys(_FT, math.nan)
        self._ref_s: float | None = None

    @property
    def identity(self) -> dict[str, str]:
        """The kind, its model, and that it is a fast twin."""
        return {"kind": self.kind, "model": str(getattr(self.settings, "model", "")), "twins": "fast"}

    def _activate(self, wait_cycle: WaitCycle) -> None:
        self.model.start()

    def _read(self, now_s: float) -> Reading:
        w, fresh = self.model.take()
        if not fresh or w is None:
            if self._ref_s is None:
                self._ref_s = now_s
            elif now_s - self._ref_s > self.settings.stale_after_s:
                raise DeviceTimeoutError(f"no KWR75 sample for {now_s - self._ref_s:.4f} s (stale_after_s = "
                                         f"{self.settings.stale_after_s} s)", device=self.name)
            return Reading(dict(self._last), fresh=False)
        self._ref_s = now_s
        self._last = last = {"force.x": w[0], "force.y": w[1], "force.z": w[2],
                             "torque.x": w[3], "torque.y": w[4], "torque.z": w[5]}
        return Reading(last)

    def _deactivate(self, wait_cycle: WaitCycle) -> list[DeviceError]:
        self.model.stop()
        return []


class FastCspDevice(Device):
    """A CSP drive on its fast twin (``sim_devices.fast.csp.FastCspDrive``): the driver's counts, no EtherCAT.

    As ``drivers.ethercat.device.CspDevice``: ``position`` in and out, m; a command not finite or
    further than ``max_step_m`` from the last is refused (``ValueError``, nothing sent); the rig's
    limits become the drive's own (0x607D, 0x6080) at activation.
    """

    kind: ClassVar[str] = "ethercat"
    title: ClassVar[str] = "CiA 402 drive on EtherCAT (CSP, fast twin)"
    state_interfaces: ClassVar[tuple[str, ...]] = ("position",)
    command_interfaces: ClassVar[tuple[str, ...]] = ("position",)

    def __init__(self, name: str, settings: Any, model: Any) -> None:
        super().__init__(name, settings)
        self.model = model
        self._last_cmd_m = math.nan
        self._cpm = float(settings.counts_per_m)
        self.fault: DeviceError | None = None
        self.fault_resets: list[str] = []
        self._quick_stopped = False

    @property
    def identity(self) -> dict[str, str]:
        """The kind, and that it is a fast twin."""
        return {"kind": self.kind, "twins": "fast"}

    def _activate(self, wait_cycle: WaitCycle) -> None:
        m, lim = self.model, self.limits
        if lim is not None:
            m.set_limits(lim.position_min_m, lim.position_max_m, lim.max_speed_m_per_s)
        for _ in range(CSP_BRING_UP_CYCLES):  # the wire walk's world time (module docstring)
            wait_cycle()
        m.enable()
        self._last_cmd_m = m.actual_counts / self._cpm  # the walk ends holding the position read

    def _read(self, now_s: float) -> Reading:
        m = self.model
        if not m.enabled:
            raise DeviceStateError("read() before activate() or after deactivate()", device=self.name)
        return Reading({"position": m.actual_counts / self._cpm})

    def _write(self, values: Mapping[str, float]) -> None:
        m = self.model
        if not m.enabled:
            raise DeviceStateError("write() before activate() or after deactivate()", device=self.name)
        x = float(values["position"])
        if not math.isfinite(x):
            raise ValueError(f"{self.name}: position command {x!r} m: expected a finite number")
        step = self.settings.max_step_m
        if abs(x - self._last_cmd_m) > step:
            raise ValueError(f"{self.name}: position command {x!r} m jumps {abs(x - self._last_cmd_m):.6g} m from the "
                             f"previous {self._last_cmd_m!r} m: at most max_step_m = {step} m")
        self._last_cmd_m = x
        if not self._quick_stopped:  # a drive in its quick stop takes no more targets (it disables itself)
            m.target_counts = round(x * self._cpm)

    def quick_stop(self) -> None:
        """The drive holds where it stands from now on (the fast twin has no quick-stop ramp)."""
        self._quick_stopped = True
        self.model.target_counts = None

    def _deactivate(self, wait_cycle: WaitCycle) -> list[DeviceError]:
        self.model.disable()
        return []


#: kind -> its fast device class
FAST_DEVICES: dict[str, type[Device]] = {"kwr75": FastKwr75Device, "ethercat": FastCspDevice, "daqmx": FastDaqDevice,
                                         "piezojena": FastPiezoDevice}
