"""The device template (drivers/base.py) and the kind registry (drivers/registry.py)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import pytest

from drivers.base import Device, Reading, setting
from drivers.errors import DeviceError, DeviceTimeoutError
from drivers.registry import load


class Counter(Device):
    """A toy kind: reads a counter, takes a position, can be told to fail."""

    kind = "toy"
    state_interfaces = ("position",)
    command_interfaces = ("position",)

    @dataclass(frozen=True)
    class Settings:
        gain: float = setting(1.0, unit="m", lo=0.0, hi=10.0)
        mode: str = setting("a", choices=("a", "b"))

    def __init__(self, name: str, settings: Any = None, fail: Exception | None = None) -> None:
        super().__init__(name, settings)
        self.fail = fail
        self.written: list[dict] = []
        self.closed_n = 0

    def _activate(self, wait_cycle) -> None:
        wait_cycle()

    def _read(self, now_s: float) -> Reading:
        if self.fail is not None:
            raise self.fail
        return Reading({"position": now_s * self.settings.gain})

    def _write(self, values) -> None:
        self.written.append(dict(values))

    def _deactivate(self, wait_cycle) -> list[DeviceError]:
        if self.fail is not None:
            raise self.fail
        return []

    def _close(self) -> None:
        self.closed_n += 1
        raise OSError("port already gone")  # close never raises anyway


def test_lifecycle_and_interfaces() -> None:
    cycles = []
    d = Counter("x")
    d.activate(lambda: cycles.append(1))
    assert cycles == [1]
    assert d.read(2.0).values == {"position": 2.0}
    d.write({"position": 0.1})
    assert d.written == [{"position": 0.1}]
    with pytest.raises(ValueError, match="x: no command interface 'torque': a toy takes position"):
        d.write({"torque": 1.0})
    assert d.deactivate(lambda: None) == ()
    d.close()
    d.close()
    assert d.closed_n == 1  # idempotent, and a failing close does not raise


def test_errors_are_wrapped_naming_the_device() -> None:
    d = Counter("axis2", fail=ZeroDivisionError("boom"))
    d.activate(lambda: None)
    with pytest.raises(DeviceError, match=r"^axis2: read: ZeroDivisionError: boom$"):
        d.read(0.0)
    (problem,) = d.deactivate(lambda: None)  # never raises: reports
    assert "deactivate: ZeroDivisionError: boom" in str(problem)
    d2 = Counter("ft", fail=DeviceTimeoutError("no frame", device="ft"))
    d2.activate(lambda: None)
    with pytest.raises(DeviceTimeoutError, match="^ft: no frame$"):  # a DeviceError passes as it is
        d2.read(0.0)


def test_settings_are_checked_against_their_metadata() -> None:
    with pytest.raises(ValueError, match=r"gain = 11.0: expected a value in \[0.0, 10.0\] m"):
        Counter("x", Counter.Settings(gain=11.0))
    with pytest.raises(ValueError, match=r"mode = 'c': expected one of 'a', 'b'"):
        Counter("x", Counter.Settings(mode="c"))
    with pytest.raises(ValueError, match="gain = True: expected a finite number"):
        Counter("x", Counter.Settings(gain=True))


def test_activate_after_close_is_refused() -> None:
    d = Counter("x")
    d.close()
    with pytest.raises(DeviceError, match="activate\\(\\) after close\\(\\)"):
        d.activate(lambda: None)


def test_registry_names_the_known_kinds() -> None:
    with pytest.raises(KeyError, match="unknown device kind 'kwr76': expected one of cia402, daqmx, ethercat, jr3, kwr75, piezojena"):
        load("kwr76")
