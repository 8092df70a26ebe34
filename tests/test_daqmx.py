"""The DAQmx device (kind ``daqmx``) against its twin ``SimNidaqmx``: lockstep in this process, and
real time against a board in shared memory stepped at 100 µs by a second process."""
from __future__ import annotations

import math
import multiprocessing
import sys
import time
from collections.abc import Iterator
from multiprocessing.shared_memory import SharedMemory

import pytest

from drivers.base import Reading
from drivers.daqmx import protocol as ch
from drivers.daqmx.device import DaqmxDevice, DaqmxError, DaqmxGoneError, parse_url
from drivers.errors import DeviceError, DeviceStateError, TransportError
from hil.runtime.clock_device import DeviceClock
from sim_devices.twins.daqmx.board import SimDaq
from sim_devices.twins.daqmx.nidaqmx_names import DaqError
from sim_devices.twins.daqmx.twin import SimNidaqmx, attach, run_loopback_board
from sim_devices.twins.base import TwinHandle, make_twin

LSB_V = 20.0 / (2**16 - 1)  # the twin's ±10 V 16-bit step


@pytest.fixture
def rig() -> Iterator[tuple[DaqmxDevice, SimDaq, TwinHandle]]:
    """An activated device on a lockstep twin with the default (seed 003) settings."""
    yield from _rig(DaqmxDevice.Settings())


def _rig(settings: DaqmxDevice.Settings) -> Iterator[tuple[DaqmxDevice, SimDaq, TwinHandle]]:
    h = make_twin("daq", "daqmx", settings, {}, realtime=False, seed=0)
    dev = DaqmxDevice.open("daq", h.endpoint, settings)
    try:
        dev.activate(lambda: None)
        yield dev, h.twin.board, h
    finally:
        dev.deactivate(lambda: None)
        dev.close()
        h.close()


def _sample(board: SimDaq, ai0_V: float, ai1_V: float) -> None:
    board.set_ai("ai0", ai0_V)
    board.set_ai("ai1", ai1_V)
    board.tick()


# -- URL and settings --------------------------------------------------------------------------------
def test_url_names_the_device() -> None:
    assert parse_url("daqmx://Dev1") == "Dev1"
    assert parse_url("daqmx://PXI1Slot2") == "PXI1Slot2"
    DaqmxDevice.check_url("daqmx://cDAQ1Mod1")
    for bad, why in (("daqmx://Dev-1", "letters, digits and underscores"), ("daqmx://", "letters"),
                     ("daqmx://Dev1/ai0", "only a device name"), ("daqmx://Dev1?x=1", "only a device name"),
                     ("serial:///dev/ttyUSB0", "scheme 'serial'"), ("Dev1", "expected daqmx://<device>")):
        with pytest.raises(ValueError, match=why):
            parse_url(bad)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"sample_rate_hz": 0.0}, r"sample_rate_hz = 0.0: expected a value in \[1.0, 1000000.0\] Hz"),
    ({"ao_max_V": 12.0}, r"ao_max_V = 12.0: expected a value in \[-10.0, 10.0\] V"),
    ({"ao_min_V": 5.0, "ao_max_V": 5.0}, "ao_max_V = 5.0: expected a value above ao_min_V = 5.0"),
    ({"ai_min_V": 1.0, "ai_max_V": -1.0}, "ai_max_V = -1.0: expected a value above ai_min_V = 1.0"),
    ({"ao_m_per_V": 0.0}, r"ao_m_per_V = 0.0: expected a value in \[1e-09, 0.01\] m/V"),
    ({"ao_channel": "ai0"}, "ao_channel = 'ai0': expected an analog output channel name ao0 .. ao9"),
    ({"ai_force_channel": "ai"}, "ai_force_channel = 'ai': expected an analog input channel name"),
    ({"ai_force_channel": "ai0"}, "ai_force_channel = 'ai0': expected another input than ai_position_channel"),
    ({"force_range_N": -1.0}, r"force_range_N = -1.0: expected a value in \[1e-09, 10000.0\] N"),
    ({"timeout_s": 0.0}, r"timeout_s = 0.0: expected a value in \[0.0001, 10.0\] s"),
])
def test_settings_out_of_range_are_refused_naming_the_key(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        DaqmxDevice("daq", DaqmxDevice.Settings(**kwargs), api=SimNidaqmx(SimDaq()), device="Dev1")


def test_the_rigs_rate_must_be_the_sample_rate() -> None:
    DaqmxDevice.check_rig_rate(DaqmxDevice.Settings(), 10000.0)
    with pytest.raises(ValueError, match=r"devices.daq.sample_rate_hz = 10000.0: expected the rig's rate_hz = 5000.0"):
        DaqmxDevice.check_rig_rate(DaqmxDevice.Settings(), 5000.0, "devices.daq")


def test_a_sample_rate_the_daq_coerces_is_refused_at_activate() -> None:
    s = DaqmxDevice.Settings(sample_rate_hz=30000.0)  # 20 MHz / 667 = 29985.0 Hz
    h = make_twin("daq", "daqmx", s, {}, realtime=False, seed=0)
    dev = DaqmxDevice.open("daq", h.endpoint, s)
    try:
        with pytest.raises(DeviceError, match=r"daq: sample_rate_hz = 30000.0: the DAQ's sample clock runs at "
                                              r"29985.0\d* Hz instead"):
            dev.activate(lambda: None)
    finally:
        assert dev.deactivate(lambda: None) == ()
        dev.close()
        h.close()


def test_a_hardware_url_without_nidaqmx_says_how_to_install_it(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "nidaqmx", None)  # import nidaqmx raises ImportError
    with pytest.raises(DeviceError, match=r"daq: a daqmx:// URL needs the nidaqmx package: pip install '\.\[daqmx\]'"):
        DaqmxDevice.open("daq", "daqmx://Dev1")
    with pytest.raises(ValueError, match="device name 'Dev 1'"):
        DaqmxDevice.open("daq", "daqmx://Dev 1")  # the URL is checked before the import


# -- scales, rails, range -----------------------------------------------------------------------------
def test_inputs_are_scaled_to_position_and_force(rig: tuple[DaqmxDevice, SimDaq, TwinHandle]) -> None:
    dev, board, _ = rig
    _sample(board, 1.5, -2.5)  # 30 µm, -0.5 mN with the seed 003 scales
    r = dev.read(0.0)
    assert r.values["position"] == pytest.approx(30e-6, abs=20e-6 * LSB_V)
    assert r.values["force.x"] == pytest.approx(-0.5e-3, abs=2e-4 * LSB_V)
    assert r.fresh and r.problem is None


def test_offsets_and_scales_apply_both_ways() -> None:
    s = DaqmxDevice.Settings(ao_m_per_V=10e-6, ao_offset_m=5e-6, ai_position_m_per_V=40e-6, ai_position_offset_m=-2e-6,
                             ai_force_N_per_V=1e-4, ai_force_offset_N=1e-5, ao_min_V=-5.0, ao_max_V=5.0)
    for dev, board, _ in _rig(s):
        _sample(board, 0.5, 1.0)
        r = dev.read(0.0)
        assert r.values["position"] == pytest.approx(-2e-6 + 40e-6 * 0.5, abs=40e-6 * LSB_V)
        assert r.values["force.x"] == pytest.approx(1e-5 + 1e-4, abs=1e-4 * LSB_V)
        dev.write({"position": 25e-6})
        assert board.ao("ao0") == pytest.approx((25e-6 - 5e-6) / 10e-6, abs=10.0 / (2**16 - 1))
        dev.write({"position": 0.0})
        assert board.ao("ao0") == pytest.approx(-0.5, abs=10.0 / (2**16 - 1))


def test_the_first_read_after_activate_is_not_fresh_and_a_repeat_is_not(rig: tuple[DaqmxDevice, SimDaq, TwinHandle]) -> None:
    dev, board, _ = rig
    assert not dev.read(0.0).fresh  # no sample clock since the task started
    board.tick()
    assert dev.read(0.0).fresh
    assert not dev.read(0.0).fresh
    board.tick()
    board.tick()
    assert dev.read(0.0).fresh


@pytest.mark.parametrize(("ai0", "ai1", "problem"), [
    (1.0, 12.0, "ai1 at its +10 V rail: reading clipped"),
    (1.0, -30.0, "ai1 at its -10 V rail: reading clipped"),
    (10.0, 0.0, "ai0 at its +10 V rail: reading clipped"),
    (1.0, 10.0 - 3 * LSB_V, None),  # three codes below the end: a real reading
])
def test_an_input_at_its_rail_is_a_problem(rig: tuple[DaqmxDevice, SimDaq, TwinHandle], ai0: float, ai1: float,
                                           problem: str | None) -> None:
    dev, board, _ = rig
    _sample(board, ai0, ai1)
    r = dev.read(0.0)
    if problem is None:
        assert r.problem is None
    else:  # the force input's rail also names the probe's range
        assert r.problem is not None and r.problem.startswith(problem)
        assert ("the probe's range" in r.problem) is problem.startswith("ai1")
    assert r.obeys


def test_a_force_beyond_the_probes_range_is_a_problem() -> None:
    for dev, board, _ in _rig(DaqmxDevice.Settings(force_range_N=1e-3)):
        _sample(board, 1.0, 4.9)  # 0.98 mN
        assert dev.read(0.0).problem is None
        _sample(board, 1.0, -5.5)  # -1.1 mN, inside the ADC's range
        r = dev.read(0.0)
        assert r.problem == "force.x = -0.0011 N on ai1: beyond the probe's range ±0.001 N"
        assert r.values["force.x"] == pytest.approx(-1.1e-3, abs=1e-6)


def test_a_position_outside_the_outputs_range_is_a_value_error(rig: tuple[DaqmxDevice, SimDaq, TwinHandle]) -> None:
    dev, board, _ = rig
    dev.write({"position": 50e-6})
    for bad in (201e-6, -1e-6, math.nan):
        with pytest.raises(ValueError, match=r"daq: position = .* m needs .* V on ao0: expected a position in "
                                             r"\[0, 0.0002\] m \(0 to 10 V\)"):
            dev.write({"position": bad})
    assert board.ao("ao0") == pytest.approx(2.5, abs=LSB_V)  # nothing of the refused ones reached the DAQ
    with pytest.raises(ValueError, match="no command interface 'torque'"):
        dev.write({"torque": 1.0})


def test_read_and_write_before_activate_are_refused() -> None:
    board = SimDaq()
    dev = DaqmxDevice.open("daq", SimNidaqmx(board))
    with pytest.raises(DeviceStateError, match=r"daq: read\(\) before activate\(\)"):
        dev.read(0.0)
    with pytest.raises(DeviceStateError, match=r"daq: write\(\) before activate\(\)"):
        dev.write({"position": 1e-6})
    with pytest.raises(DeviceStateError, match="sample_clock_waiter"):
        dev.sample_clock_waiter()
    dev.close()


# -- faults -------------------------------------------------------------------------------------------
def test_an_overrun_is_a_device_error_naming_the_call_and_code(rig: tuple[DaqmxDevice, SimDaq, TwinHandle]) -> None:
    dev, board, h = rig
    h.kinder.fire(h.twin, "overrun", None)
    with pytest.raises(DaqmxError, match=r"^daq: read_one_sample \(AI\): DAQmx error -209800 \(READ_NOT_COMPLETE_BEFORE_SAMP_CLK") as e:
        dev.read(0.0)
    assert e.value.code == -209800 and e.value.call == "read_one_sample (AI)" and e.value.device == "daq"
    board.tick()
    assert dev.read(0.0).problem is None  # one fault, one failed read


def test_an_underflow_is_a_device_error_naming_the_call_and_code(rig: tuple[DaqmxDevice, SimDaq, TwinHandle]) -> None:
    dev, board, h = rig
    h.kinder.fire(h.twin, "underflow", None)
    with pytest.raises(DaqmxError, match=r"^daq: write_one_sample \(AO\): DAQmx error -209801 \(WRITE_NOT_COMPLETE_BEFORE_SAMP_CLK") as e:
        dev.write({"position": 10e-6})
    assert e.value.code == -209801
    board.sim_underflow(ch.DAC_UNDERFLOW)
    with pytest.raises(DaqmxError, match=r"DAQmx error -200018 \(DAC_UNDERFLOW"):
        dev.write({"position": 10e-6})
    dev.write({"position": 10e-6})
    assert board.ao("ao0") == pytest.approx(0.5, abs=LSB_V)


def test_a_device_gone_fails_every_call_and_is_reported_once_at_deactivate() -> None:
    s = DaqmxDevice.Settings()
    h = make_twin("daq", "daqmx", s, {}, realtime=False, seed=0)
    dev = DaqmxDevice.open("daq", h.endpoint, s)
    try:
        dev.activate(lambda: None)
        dev.write({"position": 40e-6})
        h.kinder.fire(h.twin, "gone", None)
        for call in (lambda: dev.read(0.0), lambda: dev.write({"position": 40e-6}), dev.sample_clock_waiter()):
            with pytest.raises(DaqmxGoneError, match=r"^daq: .*DAQmx error -201003 \(DEV_CANNOT_BE_ACCESSED") as e:
                call()
            assert isinstance(e.value, TransportError) and e.value.code == ch.DEV_CANNOT_BE_ACCESSED
        problems = dev.deactivate(lambda: None)
        assert len(problems) == 1 and "write_one_sample (AO, hold)" in str(problems[0])
    finally:
        dev.close()
        dev.close()  # idempotent, never raises
        h.close()


def test_deactivate_holds_the_last_position_then_releases_the_tasks() -> None:
    s = DaqmxDevice.Settings()
    h = make_twin("daq", "daqmx", s, {}, realtime=False, seed=0)
    board = h.twin.board
    dev = DaqmxDevice.open("daq", h.endpoint, s)
    try:
        dev.activate(lambda: None)
        assert board.outputs()[0] == 0  # activate writes nothing: the DAC keeps its level
        dev.write({"position": 40e-6})
        writes = board.outputs()[0]
        assert dev.deactivate(lambda: None) == ()
        assert board.outputs()[0] == writes + 1  # the hold was written once more ...
        assert board.ao("ao0") == pytest.approx(2.0, abs=LSB_V)  # ... at the last position, not 0 V
        with pytest.raises(DeviceStateError, match="before activate"):
            dev.read(0.0)
    finally:
        dev.close()
        h.close()


def test_waits_in_lockstep_never_block_and_report_late_when_told(rig: tuple[DaqmxDevice, SimDaq, TwinHandle]) -> None:
    dev, board, h = rig
    wait = dev.sample_clock_waiter()
    assert wait() is False
    h.kinder.fire(h.twin, "late", 2)
    assert [wait(), wait(), wait()] == [True, True, False]


def test_a_late_error_from_the_wait_counts_as_late() -> None:
    class LateTask:
        def __init__(self, code: int) -> None:
            self.code = code

        def wait_for_next_sample_clock(self, timeout: float) -> bool:
            raise DaqError("late", self.code)

    board = SimDaq()
    dev = DaqmxDevice.open("daq", SimNidaqmx(board))
    dev.activate(lambda: None)
    try:
        for code in sorted(ch.LATE_WAIT_CODES):
            dev._ai, real = LateTask(code), dev._ai
            try:
                assert dev.sample_clock_waiter()() is True
            finally:
                dev._ai = real
        dev._ai, real = LateTask(ch.SAMPLES_NOT_YET_AVAILABLE), dev._ai
        try:
            with pytest.raises(TimeoutError, match="daq: wait_for_next_sample_clock: no sample clock within 0.1 s"):
                dev.sample_clock_waiter()()
        finally:
            dev._ai = real
    finally:
        dev.deactivate(lambda: None)
        dev.close()


# -- the twin's API fidelity --------------------------------------------------------------------------
def test_the_twin_refuses_what_daqmx_refuses() -> None:
    api = SimNidaqmx(SimDaq())
    t = api.Task()
    cases = [
        (lambda: t.ai_channels.add_ai_voltage_chan("Dev1/ai16"), ch.PHYSICAL_CHAN_DOES_NOT_EXIST),
        (lambda: t.ai_channels.add_ai_voltage_chan("Dev2/ai0"), ch.INVALID_DEVICE_ID),
        (lambda: t.ai_channels.add_ai_voltage_chan("Dev1/ai0", min_val=1.0, max_val=1.0), ch.MIN_NOT_LESS_THAN_MAX),
        (lambda: t.ai_channels.add_ai_voltage_chan("Dev1/ai0", min_val=-20.0, max_val=20.0), ch.INVALID_ATTRIBUTE_VALUE),
        (lambda: t.wait_for_next_sample_clock(), ch.WAIT_FOR_NEXT_SAMP_CLK_NOT_SUPPORTED),
    ]
    out = api.Task()
    out.ao_channels.add_ao_voltage_chan("Dev1/ao0")
    # output waveforms are not modelled: refused by name, not served wrongly
    cases.append((lambda: out.timing.cfg_samp_clk_timing(1000.0, sample_mode=api.constants.AcquisitionType.FINITE),
                  ch.INVALID_ATTRIBUTE_VALUE))
    for fn, code in cases:
        with pytest.raises(DaqError) as e:
            fn()
        assert e.value.error_code == code
    ao = api.Task()
    ao.ao_channels.add_ao_voltage_chan("Dev1/ao1", min_val=0.0, max_val=5.0)
    ao.timing.cfg_samp_clk_timing(10000.0, source="/Dev1/ai/SampleClock",
                                  sample_mode=api.constants.AcquisitionType.HW_TIMED_SINGLE_POINT)
    ao.start()
    with pytest.raises(DaqError) as e:
        ao.write(5.5)
    assert e.value.error_code == ch.INVALID_AO_DATA_WRITE
    ao.write(1.0)
    assert api.board.ao("ao1") == pytest.approx(1.0, abs=5.0 / (2**16 - 1))
    ao.close()
    with pytest.raises(DaqError) as e:
        ao.write(1.0)
    assert e.value.error_code == ch.INVALID_TASK


def test_the_twins_adc_is_16_bits_over_the_channels_range() -> None:
    board = SimDaq()
    api = SimNidaqmx(board)
    t = api.Task()
    t.ai_channels.add_ai_voltage_chan("Dev1/ai3", min_val=-1.0, max_val=1.0)
    t.timing.cfg_samp_clk_timing(1000.0, sample_mode=api.constants.AcquisitionType.HW_TIMED_SINGLE_POINT)
    t.start()
    lsb = 2.0 / (2**16 - 1)
    for v in (0.123456, -0.5, 0.99999):
        board.set_ai("ai3", v)
        board.tick()
        got = t.read()
        assert abs(got - v) <= lsb / 2 and round((got + 1.0) / lsb) == pytest.approx((got + 1.0) / lsb, abs=1e-6)
    board.set_ai("ai3", 3.0)
    board.tick()
    assert t.read() == 1.0  # clipped at the range's end
    assert t.in_stream.total_samp_per_chan_acquired == 4
    t.close()


def test_alone_the_twin_reads_a_plausible_stage_and_probe() -> None:
    s = DaqmxDevice.Settings()
    h = make_twin("daq", "daqmx", s, {}, realtime=False, seed=0)
    dev = DaqmxDevice.open("daq", h.endpoint, h.kinder.alone_settings(DaqmxDevice.Settings))
    try:
        dev.activate(lambda: None)
        h.kinder.step_alone(h.twin, 0.01)
        r = dev.read(0.01)
        assert r == Reading({"position": pytest.approx(20e-6, abs=20e-6 * LSB_V),
                             "force.x": pytest.approx(0.1e-3, abs=2e-4 * LSB_V)})
        assert h.twin.board.sample_count == 100  # 10 ms at 10 kHz
        assert set(h.kinder.faults) == {"overrun", "underflow", "late", "gone"} and h.kinder.sensor
    finally:
        dev.deactivate(lambda: None)
        dev.close()
        h.close()


def test_attach_refuses_what_is_not_a_daq_board() -> None:
    with pytest.raises(ValueError, match=r"expected \('daqmx_shm', <block name>, <device>\)"):
        attach(("ethercat_shm", "x"))  # type: ignore[arg-type]
    with pytest.raises(FileNotFoundError):
        attach(("daqmx_shm", "hil-daqmx-no-such-block", "Dev1"))


# -- real time: a second process steps the board at 100 µs ---------------------------------------------
def test_shared_memory_round_trip_paced_by_the_daqs_sample_clock() -> None:
    """The runtime side writes the stage position; the board process loops the output back to
    the position monitor at every 100 µs sample clock; a DeviceClock paced by the twin's wait
    runs the loop and counts the samples it slept past."""
    ctx = multiprocessing.get_context("spawn")
    here, there = ctx.Pipe()
    proc = ctx.Process(target=run_loopback_board, args=(there, 1e-4),
                       kwargs={"fixed": {"ai1": 0.5}, "max_s": 20.0}, name="daqmx-board")
    proc.start()
    there.close()
    spec = None
    dev = None
    try:
        assert here.poll(10.0), "the board process sent no spec"
        spec = here.recv()
        # a loaded CI machine can starve the board process: bound the waits by 1 s, not 0.1 s
        dev = DaqmxDevice.open("daq", attach(spec), DaqmxDevice.Settings(timeout_s=1.0))
        dev.activate(lambda: None)
        clock = DeviceClock(1e-4, dev.sample_clock_waiter())
        clock.start()
        for _ in range(1000):
            clock.wait()
            r = dev.read(clock.now_s())
            dev.write({"position": 30e-6})
            clock.tick_done()
        assert r.fresh and r.problem is None
        assert r.values["position"] == pytest.approx(30e-6, abs=20e-6 * LSB_V)  # out and back in
        assert r.values["force.x"] == pytest.approx(0.1e-3, abs=2e-4 * LSB_V)
        assert clock.now_s() >= 1000 * 1e-4
        # how often the loop was late is the host's business (beside a CPU hog a 10 kHz loop in a
        # test process is late on most ticks): what the clock must never do is count more lost
        # samples than sample clocks have passed
        assert 0 <= clock.misses <= round(clock.now_s() / 1e-4)
        # faults cross the processes in the block: fire them from a second view, as the world would
        world = SimDaq.attach(spec[1])
        try:
            before, passed_from = clock.misses, world.sample_count
            # the loop stalls (the point of the test) until 50 sample clocks have passed unseen:
            # judged by the board's own count, not by a sleep a starved board may not fill
            deadline = time.monotonic() + 10.0
            while world.sample_count - passed_from < 50 and time.monotonic() < deadline:
                time.sleep(0.001)
            assert world.sample_count - passed_from >= 50, "the board process made no sample clocks for 10 s"
            clock.wait()
            assert clock.last_lost >= 30 and clock.misses - before == clock.last_lost
            world.sim_late(3)
            assert [dev.sample_clock_waiter()() for _ in range(3)] == [True, True, True]
            world.sim_overrun()
            with pytest.raises(DaqmxError, match=r"daq: read_one_sample \(AI\): DAQmx error -209800"):
                dev.read(clock.now_s())
            assert dev.read(clock.now_s()).problem is None
        finally:
            world.close()
        assert dev.deactivate(lambda: None) == ()
    finally:
        if dev is not None:
            dev.close()
        here.send("stop")
        proc.join(5.0)
        if proc.is_alive():
            proc.kill()
            proc.join(5.0)
        here.close()
        if spec is not None:  # a board process that was killed leaves its block: remove it
            try:
                shm = SharedMemory(name=spec[1])
            except FileNotFoundError:
                pass
            else:
                shm.close()
                shm.unlink()
    assert proc.exitcode == 0
