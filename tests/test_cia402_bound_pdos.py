"""The CANopen twin and driver bind their PDOs once per mapping, not per frame (issue 18 item 3).

Before: the twin rebuilt its PDO configuration from the stored values (``DriveDictionary.pdos``,
``stored``, ``var`` per entry) for every SYNC, RPDO and event check, and the driver found each PDO
variable by name (canopen's ``PdoMap.__getitem__``) seven times a tick. These tests count those
lookups over a lockstep run (the real twin and driver on a python-can ``virtual`` channel) and
check that a remapping still takes effect and a short frame is still refused as before.
"""
from __future__ import annotations

import uuid
from collections.abc import Callable, Iterator
from typing import Any

import can
import pytest
from canopen.pdo.base import PdoMap

import drivers.cia402.protocol as cop
from drivers.cia402.device import Cia402CanDriver
from drivers.errors import ProtocolError
from sim_devices.twins.cia402.object_dictionary import DriveDictionary
from sim_devices.twins.cia402.twin import Cia402CanTwin

PERIOD_S = 0.001
NODE = 2


class Pair:
    """Twin and driver on one virtual channel, stepped one lockstep period at a time."""

    def __init__(self, **twin_settings: Any) -> None:
        self.channel = f"test-{uuid.uuid4().hex}"
        self.twin = Cia402CanTwin(can.Bus(interface="virtual", channel=self.channel), node_id=NODE, **twin_settings)
        settings = Cia402CanDriver.Settings(
            mode="csp", node_id=NODE, counts_per_m=self.twin.counts_per_m, rated_torque_Nm=self.twin.rated_torque_Nm,
            max_torque_Nm=2 * self.twin.rated_torque_Nm, heartbeat_ms=50, sync_period_s=PERIOD_S,
            following_error_window_m=0.01)
        self.driver = Cia402CanDriver.from_url("axis", f"can://virtual/{self.channel}?node={NODE}", settings)
        self.t_s = 0.0

    def wait(self) -> None:
        self.t_s += PERIOD_S
        self.twin.advance_to(self.t_s)

    def tick(self, x_m: float) -> Any:
        reading = self.driver.read(self.t_s)
        self.driver.write({"position": x_m})
        self.wait()
        return reading

    def close(self) -> None:
        self.driver.close()
        self.twin.close()


@pytest.fixture
def pair() -> Iterator[Pair]:
    p = Pair()
    p.driver.activate(p.wait)
    yield p
    p.close()


def _counting(fn: Callable[..., Any], counter: list[int]) -> Callable[..., Any]:
    def counted(*args: Any, **kwargs: Any) -> Any:
        counter[0] += 1
        return fn(*args, **kwargs)
    return counted


def test_the_twin_binds_its_pdo_mapping_once_not_per_frame(pair: Pair) -> None:
    od = pair.twin._od
    built, looked_up = [0], [0]
    od.pdos = _counting(od.pdos, built)  # type: ignore[method-assign]
    od.var = _counting(od.var, looked_up)  # type: ignore[method-assign]
    x0 = pair.twin.position_m
    readings = [pair.tick(x0 + 1e-5) for _ in range(200)]
    assert all(r.problem is None and r.fresh for r in readings[1:])
    # 200 SYNCs, 400 RPDOs and 200 event checks used to rebuild the configuration and look up every entry
    assert built[0] == 0 and looked_up[0] == 0
    assert readings[-1].values["position"] == pytest.approx(x0 + 1e-5, abs=5e-6)  # the drive still follows


def test_the_driver_reads_and_writes_its_pdos_without_lookups_by_name(pair: Pair,
                                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    x0 = pair.twin.position_m
    pair.tick(x0)  # the first tick binds each variable: one lookup by name each, once per mapping
    by_name = [0]
    monkeypatch.setattr(PdoMap, "__getitem__", _counting(PdoMap.__getitem__, by_name))
    for _ in range(100):
        r = pair.tick(x0 + 2e-5)
    assert by_name[0] == 0  # it was 7 per tick: controlword, torque, position out; 4 values in
    assert r.problem is None and r.values["position"] == pytest.approx(x0 + 2e-5, abs=5e-6)


def test_a_tpdo_shorter_than_its_mapping_is_still_a_protocol_error(pair: Pair) -> None:
    x0 = pair.twin.position_m
    pair.tick(x0)
    rogue = can.Bus(interface="virtual", channel=pair.channel)
    try:
        rogue.send(can.Message(arbitration_id=cop.COB_TPDO[0] + NODE, data=b"\x37\x02", is_extended_id=False))
        with pytest.raises(ProtocolError, match="a TPDO that does not fit its mapping: Mismatch between expected"):
            pair.tick(x0)
    finally:
        rogue.shutdown()


def test_a_remapped_pdo_is_bound_afresh() -> None:
    twin = Cia402CanTwin(can.Bus(interface="virtual", channel=f"test-{uuid.uuid4().hex}"), node_id=NODE,
                         factory_pdos=True)
    try:
        od: DriveDictionary = twin._od
        (tpdo3,) = [p for p in od.pdo_table(cop.OBJ_TPDO_COMM, cop.OBJ_TPDO_MAP) if p.number == 3]
        assert tpdo3.entries == ((0x6041, 0, 16), (0x6064, 0, 32)) and tpdo3.codec is not None
        assert tpdo3.encode([0x0237, -5]) == b"\x37\x02\xfb\xff\xff\xff"
        sdo = twin._node.sdo  # the LocalNode's own server: the write path an SDO download takes
        sdo[0x1A02][0].raw = 0
        sdo[0x1A02][1].raw = cop.pdo_entry(0x606C, 0, 32)
        sdo[0x1A02][0].raw = 1
        (tpdo3,) = [p for p in od.pdo_table(cop.OBJ_TPDO_COMM, cop.OBJ_TPDO_MAP) if p.number == 3]
        assert tpdo3.entries == ((0x606C, 0, 32),) and tpdo3.encode([-2]) == b"\xfe\xff\xff\xff"
        with pytest.raises(ValueError, match="does not fit"):
            tpdo3.encode([2**40])  # canopen's own refusal, as the per-entry path gave it
    finally:
        twin.close()
