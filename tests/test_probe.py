"""`hil probe URL`: one device by URL, its identity and readings in SI units, or a clear failure."""
from __future__ import annotations

import pytest

from hil.cli import main


@pytest.mark.parametrize("url, identity, reading", [
    ("sim://jr3", "JR3 F/T sensor on sim://jr3: serial_no", "force.z = "),
    ("sim://kwr75", "Kunwei KWR75 F/T sensor on sim://kwr75: model B", "torque.z = "),
    ("sim://cia402", "CiA 402 drive on CANopen on sim://cia402", "position = +0 m, velocity = +0 m/s"),
    ("sim://ethercat", "CiA 402 drive on EtherCAT (CSP) on sim://ethercat", "position = +0 m"),
])
def test_each_twin_answers_with_identity_and_readings(url: str, identity: str, reading: str, capsys) -> None:
    assert main(["probe", url, "--samples", "2"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].startswith(identity)
    assert len(lines) == 3 and all(reading in ln for ln in lines[1:])


@pytest.mark.parametrize("url, code, fragment", [
    ("sim://nope", 2, "no device for 'sim://nope': expected one of sim://kwr75, sim://jr3, sim://ethercat, sim://cia402, sim://piezojena, sim://daqmx, serial:"),
    ("http://example", 2, "expected one of"),
    ("serial://ttyUSB0", 2, "the device path must follow serial://"),
    ("serial:///dev/hil-no-such-port", 3, "did not answer as a device should: probe: cannot open serial port"),
    ("jr3://pci/0000:99:00.0", 3, "did not answer as a device should"),
    ("ethercat://eth0?slave=abc", 2, "slave='abc'"),
])
def test_a_device_that_cannot_be_opened_says_what_was_expected(url: str, code: int, fragment: str, capsys) -> None:
    assert main(["probe", url]) == code
    assert fragment in capsys.readouterr().err
