"""The rig's devices as the loop sees them: each one's reading this tick, whether it still takes
part, and the class its faults belong to (``hil.runtime.fault_policy``).

A device that raises, or reports a problem, is given up here and its fault handed to the loop;
it is never read or written again in this run (a drive that left OPERATION ENABLED takes no more
commands: sending it more could re-enable it, CiA 402 transition 16).

Decisions taken here:

* Each device's ``read`` and ``write`` are bound once, when the rig's devices are handed over, not
  looked up on every tick (issue 18: at 10 kHz the lookups were a measurable part of the tick). A
  wrapper a benchmark puts on a device class before the run (``hil perf lockstep``) is what gets
  bound, so it still sees every call.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

from drivers.base import Device
from hil.runtime.axes import MotionAxis

#: the loop's fault entry: (t, error or reason, device name, error name or None)
OnFault = Callable[[float, "Exception | str", str, "str | None"], None]


class RigDevices:
    """Reads and writes the rig's devices, giving up on one that fails.

    Args:
        devices: name -> device, in the rig's order (the order they are read in).
        on_fault: called with ``(t, err, device, error)`` when a device fails.

    Attributes:
        by_name: the devices.
        ok: name -> the device still takes part (is read, and written if it takes commands).
        fault_class: name -> ``"ft"`` (a sensor) or ``"axis"`` (a drive).
        readings: name -> this tick's reading (absent for a device that failed).
    """

    def __init__(self, devices: Mapping[str, Device], on_fault: OnFault) -> None:
        self.by_name = dict(devices)
        self._on_fault = on_fault
        self.fault_class = {n: "ft" if not d.command_interfaces else "axis" for n, d in self.by_name.items()}
        self.ok = dict.fromkeys(self.by_name, True)
        self.readings: dict[str, Any] = {}
        # (name, bound read, the error class of its problems), in the rig's order
        self._reads = tuple((n, d.read, "DriveStateError" if d.command_interfaces else "DeviceStateError")
                            for n, d in self.by_name.items())
        self._writes = {n: d.write for n, d in self.by_name.items()}

    def read(self, t: float) -> None:
        """Every device that still takes part is read; any exception ends in a fault, never in a dead loop."""
        readings, ok = self.readings, self.ok
        for name, read, problem_class in self._reads:
            if not ok[name]:
                readings.pop(name, None)
                continue
            try:
                r = read(t)
            except Exception as err:  # noqa: BLE001
                ok[name] = False
                readings.pop(name, None)
                self._on_fault(t, err, name, None)
                continue
            readings[name] = r
            if r.problem is not None:
                ok[name] = r.obeys
                self._on_fault(t, r.problem, name, problem_class)

    def write(self, t: float, name: str, values: dict[str, float]) -> bool:
        """Send ``values`` to device ``name`` if it still takes part; True if it took them."""
        if not self.ok[name]:
            return False
        try:
            self._writes[name](values)
        except Exception as err:  # noqa: BLE001
            self.ok[name] = False
            self._on_fault(t, err, name, None)
            return False
        return True

    def read_motion(self, motion: Sequence[MotionAxis]) -> bool:
        """Each motion axis's measured position from this tick's readings (NaN for a lost one).

        Returns:
            Whether every motion axis delivered a fresh reading.
        """
        fresh = True
        for m in motion:
            mr = self.readings.get(m.device)
            m.x_m = mr.values.get("position", float("nan")) if mr is not None else float("nan")
            fresh = fresh and mr is not None and mr.fresh
        return fresh

    def write_motion(self, t: float, motion: Sequence[MotionAxis], task_t_s: float | None, max_step_m: float) -> None:
        """Each motion axis follows the task's path (``task_t_s`` not None) or holds still.

        The path starts where the axis stands; the command moves at most ``max_step_m`` per tick.
        """
        for m in motion:
            if not self.ok[m.device]:
                continue
            if m.start_m != m.start_m:
                m.start_m = m.cmd_m = m.x_m  # the path starts where the axis stands
            if task_t_s is not None and m.start_m == m.start_m:
                target = m.target_m(task_t_s)
                m.cmd_m = min(target, m.cmd_m + max_step_m) if target > m.cmd_m else max(target, m.cmd_m - max_step_m)
            if m.cmd_m != m.cmd_m:
                continue  # the axis never reported a position: nothing to command
            self.write(t, m.device, {"position": m.cmd_m})

    def quick_stop(self) -> None:
        """Every drive that still takes part stops itself (``safety.actions`` ``quick_stop``)."""
        for name, dev in self.by_name.items():
            if dev.command_interfaces and self.ok[name]:
                dev.quick_stop()

    def problem_now(self) -> str | None:
        """The first device whose reading this tick reports a problem, as ``"<name>: <problem>"``, or None."""
        for name, r in self.readings.items():
            if r.problem is not None:
                text = str(r.problem)
                return text if text.startswith(f"{name}:") else f"{name}: {text}"
        return None

    def lost(self) -> list[str]:
        """The devices given up, in the rig's order."""
        return [n for n, ok in self.ok.items() if not ok]
