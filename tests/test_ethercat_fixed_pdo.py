"""EtherCAT drives with fixed PDO mappings (issue 21, item 2): the twin's read-only vendor mapping, and a
driver that reads the drive's mapping at bring-up and lays its process image out from it.

Before: the driver wrote its own 0x1600/0x1A00/0x1C12/0x1C13 and refused any process image but 6/6
bytes, so a drive with a fixed mapping failed its bring-up. The twin is driven here as pysoem's
example drives a line (SDOs in a config hook), then through the driver, then in a lockstep rig.
"""
from __future__ import annotations

import struct
import threading
import uuid
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

import drivers.profiles.cia402 as p402
import hil
from drivers.errors import TransportError
from drivers.ethercat import protocol as ecat
from drivers.ethercat.axis import DriveLimits
from drivers.ethercat.device import CspDevice
from drivers.ethercat.drive import CspAxisDriver
from drivers.ethercat.process_image import Assignment, MappedImage, MappingError
from sim_devices.twins.base import check_twin_params
from sim_devices.twins.ethercat import process_image as twin_image
from sim_devices.twins.ethercat.kind import EthercatKind
from sim_devices.twins.ethercat.master import LocalWire, SdoError, SimMaster
from sim_devices.twins.ethercat.shm_wire import ShmWireClient, ShmWireHost
from sim_devices.twins.ethercat.slave import CspSlaveTwin

CPM = 1.0e7
PERIOD_S = 0.001
FIXED = ("fixed", "fixed_padded")


class Lockstep:
    def __init__(self, twin: CspSlaveTwin) -> None:
        self.twin, self.t_s = twin, 0.0

    def __call__(self) -> None:
        self.t_s += PERIOD_S
        self.twin.cycle(self.t_s)
        if self.twin.position_demand_m is not None:
            self.twin.position_actual_m = self.twin.position_demand_m


@pytest.fixture
def up() -> Iterator:
    made: list[tuple[CspAxisDriver, Lockstep]] = []

    def up(mapping: str, **kw: object) -> tuple[CspAxisDriver, CspSlaveTwin, Lockstep]:
        twin = CspSlaveTwin(counts_per_m=CPM, pdo_mapping=mapping)
        master = SimMaster(LocalWire(twin))
        master.open("eth0")
        drv = CspAxisDriver(master, counts_per_m=CPM, device="axis", **kw)  # type: ignore[arg-type]
        wait = Lockstep(twin)
        made.append((drv, wait))
        drv.bring_up(wait)
        return drv, twin, wait

    yield up
    for drv, wait in made:
        drv.disable(wait)


@pytest.mark.parametrize("mapping", FIXED)
def test_a_fixed_twin_refuses_mapping_writes_as_a_drive_does(mapping: str) -> None:
    twin = CspSlaveTwin(counts_per_m=CPM, pdo_mapping=mapping)
    master = SimMaster(LocalWire(twin))
    master.open("eth0")
    assert master.config_init() == 1
    slave = master.slaves[0]
    for index, sub, data in ((0x1C12, 0, b"\0"), (0x1600, 1, struct.pack("<I", 0x60400010)), (0x1C13, 1, b"\x00\x1a")):
        with pytest.raises(SdoError) as err:
            slave.sdo_write(index, sub, data)
        assert err.value.abort_code == ecat.SDO_ABORT_READ_ONLY
    rx, tx = twin_image.FIXED_MAPPINGS[mapping]
    assert struct.unpack("<H", slave.sdo_read(0x1C12, 1))[0] == 0x1600
    assert tuple(struct.unpack("<I", slave.sdo_read(0x1A00, k))[0] for k in range(1, len(tx) + 1)) == tx
    assert master.config_map() == twin.rx_size + twin.tx_size  # the SAFE-OP request with its own mapping
    assert master.state_check(ecat.SAFEOP_STATE, 50_000) == ecat.SAFEOP_STATE
    assert (len(slave.output), len(slave.input)) != (ecat.RXPDO_SIZE, ecat.TXPDO_SIZE)
    master.close()


def test_the_driver_writes_its_mapping_to_a_writable_drive_as_before(up) -> None:
    drv, twin, wait = up("writable")
    assert drv.fixed_mapping == set() and drv._image.own
    assert (drv._image.rx_size, drv._image.tx_size) == (ecat.RXPDO_SIZE, ecat.TXPDO_SIZE)
    drv.read()
    drv.write(0.001)
    wait()
    assert twin.sim_state.target_counts == round(0.001 * CPM)


@pytest.mark.parametrize("mapping", FIXED)
def test_the_driver_adapts_to_a_fixed_mapping_and_commands_through_it(up, mapping: str) -> None:
    limits = DriveLimits(-0.05, 0.05, 0.5, max_torque_permille=1500)
    drv, twin, wait = up(mapping, limits=limits)
    assert drv.fixed_mapping == {ecat.SM2_PDO_ASSIGN, ecat.SM3_PDO_ASSIGN} and not drv._image.own
    assert (drv._image.rx_size, drv._image.tx_size) == (twin.rx_size, twin.tx_size)
    x = 0.0
    for _ in range(50):  # a ramp of 20 µm per cycle: every sample and target through the vendor's offsets
        sample = drv.read()
        assert sample.state is p402.State.OPERATION_ENABLED and sample.problem is None
        assert 0 <= sample.position_counts <= round(x * CPM)  # position actual, one or two cycles behind
        x += 20e-6
        drv.write(x)
        wait()
    assert twin.sim_state.target_counts == round(x * CPM)
    for _ in range(3):  # held: position actual catches up through the vendor's offset
        sample = drv.read()
        drv.write(x)
        wait()
    assert sample.position_counts == round(x * CPM) and sample.position_m == pytest.approx(x)
    assert twin.position_demand_m == pytest.approx(x)
    assert twin.sim_state.mode_of_operation == p402.CSP  # 0x6060 in the outputs holds CSP (fixed) or is SDO's
    if mapping == "fixed":  # 0x6072/0x6080 in the outputs keep what the driver wrote by SDO, not 0
        assert twin._od[(0x6072, 0)].value == 1500
        assert twin._od[(0x6080, 0)].value == round(0.5 * CPM)


def test_a_mapping_without_the_target_position_is_refused_naming_it(monkeypatch: pytest.MonkeyPatch) -> None:
    rx, tx = twin_image.FIXED_MAPPINGS["fixed"]
    monkeypatch.setitem(twin_image.FIXED_MAPPINGS, "fixed", (tuple(e for e in rx if e >> 16 != 0x607A), tx))
    twin = CspSlaveTwin(counts_per_m=CPM, pdo_mapping="fixed")
    master = SimMaster(LocalWire(twin))
    master.open("eth0")
    drv = CspAxisDriver(master, counts_per_m=CPM, device="axis")
    wait = Lockstep(twin)
    try:
        with pytest.raises(TransportError, match=r"no 0x607A:00 \(target position\)") as err:
            drv.bring_up(wait)
        assert "0x1C12 -> 0x1600: 0x6040:00/16, 0x6060:00/8" in str(err.value)
        assert twin.sim_state.al_state & ecat.STATE_MASK != ecat.OP_STATE
    finally:
        drv.disable(wait)


def test_an_object_the_driver_needs_at_another_size_is_refused() -> None:
    outputs = Assignment(0x1C12, (0x1600,), (ecat.pdo_entry(0x6040, 0, 16), ecat.pdo_entry(0x607A, 0, 16)))
    inputs = Assignment(0x1C13, (0x1A00,), ecat.TXPDO_ENTRIES)
    with pytest.raises(MappingError, match=r"0x607A:00 \(target position\) mapped with 16 bits .* expected 32"):
        MappedImage(outputs, inputs, lambda i, s: b"")


def test_an_image_with_position_before_statusword_and_padding_decodes_both() -> None:
    outputs = Assignment(0x1C12, (0x1600,), (8, ecat.pdo_entry(0x607A, 0, 32), ecat.pdo_entry(0x6040, 0, 16)))
    inputs = Assignment(0x1C13, (0x1A00,), (ecat.pdo_entry(0x6064, 0, 32), 8, ecat.pdo_entry(0x6041, 0, 16)))
    image = MappedImage(outputs, inputs, lambda i, s: b"")
    assert image.pack(0x000F, -5) == b"\0" + struct.pack("<iH", -5, 0x000F)
    assert image.unpack(struct.pack("<ixH", 1234, 0x0627)) == (0x0627, 1234)


def _run(tmp_path: Path, mapping: str, monkeypatch: pytest.MonkeyPatch) -> np.ndarray:
    # the default rig's force-axis world passes its twins no table: the kind's default is the way in
    monkeypatch.setattr(EthercatKind, "default_pdo_mapping", mapping)
    cfg = hil.load_config("deploy/rigs/default.toml")
    path = tmp_path / f"{mapping}.mcap"
    assert hil.run(cfg, lockstep=True, duration_s=1.5, record_path=path, seed=7, telemetry=False) == 0
    rec = hil.read_recording(path)
    return np.column_stack([rec["f"], rec["x"]])


def test_a_lockstep_rig_on_a_fixed_mapping_drive_runs_as_on_a_writable_one(tmp_path: Path,
                                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    writable, fixed = _run(tmp_path, "writable", monkeypatch), _run(tmp_path, "fixed", monkeypatch)
    assert len(fixed) == len(writable) > 500
    np.testing.assert_array_equal(fixed, writable)  # the drive's layout changes nothing the loop sees
    assert np.nanmax(fixed[:, 0]) > 1.0  # it reached the surface and pressed


def test_a_pdo_mapping_the_twin_does_not_know_is_refused_naming_it() -> None:
    settings = CspDevice.Settings()
    assert check_twin_params("ethercat", {"pdo_mapping": "fixed"}, settings, "twins.axis") == {"pdo_mapping": "fixed"}
    with pytest.raises(ValueError, match=r"twins.axis.pdo_mapping = 'vendor': expected one of 'writable', 'fixed'"):
        check_twin_params("ethercat", {"pdo_mapping": "vendor"}, settings, "twins.axis")
    with pytest.raises(ValueError, match=r"twins.axis.mapping = 'fixed': expected pdo_mapping"):
        check_twin_params("ethercat", {"mapping": "fixed"}, settings, "twins.axis")


def test_the_driver_adapts_to_a_fixed_mapping_across_the_shared_memory_wire() -> None:
    twin = CspSlaveTwin(counts_per_m=CPM, pdo_mapping="fixed_padded")
    host = ShmWireHost(twin, name=f"hil_fixed_{uuid.uuid4().hex[:12]}")
    stop, cycled = threading.Event(), threading.Event()

    def serve() -> None:  # the world process's side: service the block, cycle the drive
        t_s = 0.0
        while not stop.wait(0.0005):
            host.service()
            t_s += PERIOD_S
            twin.cycle(t_s)
            twin.position_actual_m = twin.position_demand_m
            host.service()
            cycled.set()

    def wait_cycle() -> None:  # two whole cycles: the first may have begun before the frame was sent
        for _ in range(2):
            cycled.clear()
            assert cycled.wait(5.0), "the host stopped cycling"

    server = threading.Thread(target=serve, name="shm-host")
    server.start()
    client = ShmWireClient(host.name)
    drv = None
    try:
        master = SimMaster(client)
        master.open("shm")
        drv = CspAxisDriver(master, counts_per_m=CPM, device="axis")
        drv.bring_up(wait_cycle)
        assert drv.fixed_mapping == {ecat.SM2_PDO_ASSIGN, ecat.SM3_PDO_ASSIGN}
        for _ in range(5):
            drv.read()
            drv.write(0.0005)
            wait_cycle()
        assert twin.sim_state.target_counts == round(0.0005 * CPM)
        assert twin.sim_state.cia402_state is p402.State.OPERATION_ENABLED
    finally:
        if drv is not None:
            drv.disable(wait_cycle)
        stop.set()
        server.join(5.0)
        client.close()
        host.close()
    assert not server.is_alive()
