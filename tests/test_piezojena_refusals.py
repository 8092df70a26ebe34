"""The NV 40/3 twin refuses a bad command with ``ErrorCode,<n>`` and XON, as psj-lib reads the NV
family's refusals; the driver takes the refusal as its query's answer.

Before, the twin ignored a bad command (no reply), so a client waited out its timeout and a
driver on the wrong channel reported a silent amplifier instead of the refusal.
"""
from __future__ import annotations

import pytest

from drivers.errors import DeviceStateError
from drivers.piezojena import protocol as p
from drivers.piezojena.device import PiezoJenaDevice
from sim_devices.twins.piezojena.twin import PiezoJenaTwin

XON = bytes([p.XON])


def _ask(twin: PiezoJenaTwin, port: object, line: str) -> bytes:
    port.write(line.encode("ascii") + b"\r")  # type: ignore[attr-defined]
    twin.service()
    return port.read(4096)  # type: ignore[attr-defined]


@pytest.mark.parametrize("line, code", [
    ("foo,0", 11),          # no such command
    ("set", 17),            # no channel
    ("set,0", 17),          # no value
    ("set,7,1.0", 15),      # a channel not fitted
    ("rk,x", 15),           # a channel that is not a number
    ("set,0,abc", 18),      # a value that is not a number
    ("setk,0,5", 18),       # a switch that is not 0 or 1
    ("rk,0,1", 18),         # a value where the query takes none
])
def test_a_bad_command_gets_the_nv40s_errorcode_reply(line: str, code: int) -> None:
    twin = PiezoJenaTwin("nv40", endpoint="pipe", channels=3)
    twin.open()
    try:
        reply = _ask(twin, twin.client(), line)
        assert reply == f"ErrorCode,{code}\r".encode("ascii") + XON
        text = reply.rstrip(XON).decode("ascii")
        assert int(text.split(",", 1)[1]) == code  # psj-lib's parse: int(parts[1]), decimal
        r = p.parse_reply(p.NV40, text)
        assert r is not None and r.kind == "refused" and r.word == code
    finally:
        twin.close()


def test_known_commands_are_answered_and_unmodelled_ones_ignored() -> None:
    twin = PiezoJenaTwin("nv40", endpoint="pipe", channels=3)
    twin.open()
    try:
        port = twin.client()
        assert _ask(twin, port, "rk,0").startswith(b"rk,0,")
        assert _ask(twin, port, "dspvmin") == b""  # a real command the twin does not model: not refused
    finally:
        twin.close()


def test_the_30dv_and_ddrive_still_ignore_bad_commands() -> None:
    for model in ("30dv", "ddrive"):
        twin = PiezoJenaTwin(model, endpoint="pipe")
        twin.open()
        try:
            port = twin.client()
            twin.service()
            port.read(4096)  # the 30DV's power-up line
            assert _ask(twin, port, "foo,0") == b""
        finally:
            twin.close()


def test_a_driver_on_a_channel_not_fitted_is_told_so_at_bring_up() -> None:
    twin = PiezoJenaTwin("nv40", endpoint="pipe", channels=1, channel=0)
    twin.open()
    dev = PiezoJenaDevice.open("amp", twin.client(), PiezoJenaDevice.Settings(model="nv40", channel=2))
    k = 0

    def cycle() -> None:
        nonlocal k
        k += 1
        twin.advance_to(k * 1e-3)

    try:
        with pytest.raises(DeviceStateError, match=r"refused a command \(waiting for the reply to b'stat,2\\r'\)") as e:
            dev.activate(cycle)
        assert "ErrorCode 15 (unknown channel)" in str(e.value)
        assert k < 10  # told at once, not after reply_timeout_s (500 cycles)
        assert dev.refused_commands >= 1
    finally:
        dev.close()
        twin.close()
