"""Code written in nidaqmx's documented style (its examples and docstrings), run against the DAQ twin.

``nidaqmx`` below is the twin (``SimNidaqmx``), bound where the documented code says
``import nidaqmx``; with the nidaqmx package installed (the test extra has it) its ``constants``
and ``errors`` are the package's, without it the twin's stand-ins with the same names, values and
signatures (``test_without_nidaqmx_the_twin_has_its_own_names``). Issue 21 listed what such code
met: no context manager, its constants refused, ``Dev1/ai0:1`` refused, on-demand, finite,
continuous and ``READ_ALL_AVAILABLE`` refused, ``read(1)`` on two channels shaped ``[v0, v1]``,
an array write on two channels refused, no stream readers, no ``channel_names`` ...
``DaqError`` not nidaqmx's: each test asserts the documented behaviour instead.

Buffered acquisitions run in lockstep (the board ticked by the test, nothing waits) except one,
where a thread plays the board's clock and the read waits for its samples.
"""
from __future__ import annotations

import os
import subprocess
import sys
import threading

import numpy as np
import pytest

from drivers.daqmx import protocol as ch
from drivers.daqmx.device import DaqmxDevice
from sim_devices.twins.daqmx.board import RING, SimDaq
from sim_devices.twins.daqmx.nidaqmx_names import SOURCE
from sim_devices.twins.daqmx.twin import SimNidaqmx

LSB_V = 20.0 / (2**16 - 1)  # the ±10 V range's 16-bit step
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _clock(board: SimDaq, n: int, start: float = 0.0) -> list[float]:
    """``n`` sample clocks with ai0 = start + k * 0.01 V and ai1 = -ai0; the ai0 values."""
    out = []
    for k in range(n):
        v = start + 0.01 * (board.sample_count + 1)
        board.set_ai("ai0", v)
        board.set_ai("ai1", -v)
        board.tick()
        out.append(v)
    return out


@pytest.fixture
def nidaqmx() -> SimNidaqmx:
    """The twin where the documented code imports nidaqmx (lockstep: the test ticks the board)."""
    board = SimDaq()
    board.set_ai("ai0", 1.5)
    board.set_ai("ai1", -2.5)
    return SimNidaqmx(board)


# -- names ----------------------------------------------------------------------------------------
def test_constants_and_errors_are_nidaqmxs_when_it_is_installed(nidaqmx: SimNidaqmx) -> None:
    real = pytest.importorskip("nidaqmx")
    from nidaqmx.error_codes import DAQmxErrors  # binds DAQmxErrors only: `nidaqmx` stays the twin

    assert SOURCE == "nidaqmx"
    assert nidaqmx.constants is real.constants and nidaqmx.errors.DaqError is real.errors.DaqError
    with nidaqmx.Task() as task:
        with pytest.raises(real.errors.DaqError) as e:
            task.ai_channels.add_ai_voltage_chan("Dev1/ai99")
    assert e.value.error_code == ch.PHYSICAL_CHAN_DOES_NOT_EXIST
    assert e.value.error_type is DAQmxErrors.PHYSICAL_CHAN_DOES_NOT_EXIST
    # the package's own enum member, not a look-alike, is taken
    with nidaqmx.Task() as task:
        task.ai_channels.add_ai_voltage_chan("Dev1/ai0")
        task.timing.cfg_samp_clk_timing(1000.0, sample_mode=real.constants.AcquisitionType.HW_TIMED_SINGLE_POINT)
        assert task.timing.samp_quant_samp_mode is real.constants.AcquisitionType.HW_TIMED_SINGLE_POINT


def test_without_nidaqmx_the_twin_has_its_own_names() -> None:
    code = ("import sys; sys.modules['nidaqmx'] = None\n"  # an import of nidaqmx now fails, as uninstalled
            "from sim_devices.twins.daqmx.board import SimDaq\n"
            "from sim_devices.twins.daqmx.twin import SimNidaqmx\n"
            "from sim_devices.twins.daqmx.nidaqmx_names import SOURCE\n"
            "api = SimNidaqmx(SimDaq())\n"
            "t = api.Task()\n"
            "try:\n"
            "    t.ai_channels.add_ai_voltage_chan('Dev1/ai99')\n"
            "except api.errors.DaqError as e:\n"
            "    print(SOURCE, e.error_code, e.error_type.name, api.constants.AcquisitionType.FINITE.value,\n"
            "          api.constants.READ_ALL_AVAILABLE)\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["twin", str(ch.PHYSICAL_CHAN_DOES_NOT_EXIST), "PHYSICAL_CHAN_DOES_NOT_EXIST",
                                  "10178", "-1"]


# -- tasks and channels ------------------------------------------------------------------------------
def test_a_task_is_a_context_manager_that_closes(nidaqmx: SimNidaqmx) -> None:
    with nidaqmx.Task() as task:
        task.ai_channels.add_ai_voltage_chan("Dev1/ai0")
        assert task.read() == pytest.approx(1.5, abs=LSB_V)
    with pytest.raises(nidaqmx.errors.DaqError) as e:
        task.read()
    assert e.value.error_code == ch.INVALID_TASK


def test_a_channel_range_and_its_names(nidaqmx: SimNidaqmx) -> None:
    with nidaqmx.Task() as task:
        task.ai_channels.add_ai_voltage_chan("Dev1/ai0:1", min_val=-10.0, max_val=10.0)
        assert task.channel_names == ["Dev1/ai0", "Dev1/ai1"]
        assert task.number_of_channels == 2
        task.ai_channels.add_ai_voltage_chan("Dev1/ai3, Dev1/ai5")
        assert task.channel_names[2:] == ["Dev1/ai3", "Dev1/ai5"]
    with nidaqmx.Task() as task:
        task.ao_channels.add_ao_voltage_chan("Dev1/ao0:1", name_to_assign_to_channel="mod")
        assert task.channel_names == ["mod0", "mod1"] and task.number_of_channels == 2
        with pytest.raises(nidaqmx.errors.DaqError) as e:
            task.ao_channels.add_ao_voltage_chan("Dev1/ao3:5")
        assert e.value.error_code == ch.PHYSICAL_CHAN_DOES_NOT_EXIST


# -- on demand --------------------------------------------------------------------------------------
def test_on_demand_reads_have_nidaqmxs_shapes(nidaqmx: SimNidaqmx) -> None:
    with nidaqmx.Task() as task:
        task.ai_channels.add_ai_voltage_chan("Dev1/ai0:1")
        v = task.read()
        assert isinstance(v, list) and v == pytest.approx([1.5, -2.5], abs=LSB_V)
        v1 = task.read(number_of_samples_per_channel=1)
        assert len(v1) == 2 and all(isinstance(row, list) and len(row) == 1 for row in v1)
        assert [v1[0][0], v1[1][0]] == pytest.approx([1.5, -2.5], abs=LSB_V)
    with nidaqmx.Task() as task:
        task.ai_channels.add_ai_voltage_chan("Dev1/ai1")
        assert isinstance(task.read(), float)
        assert task.read(number_of_samples_per_channel=1) == pytest.approx([-2.5], abs=LSB_V)


def test_an_array_write_on_two_channels(nidaqmx: SimNidaqmx) -> None:
    board = nidaqmx.board
    with nidaqmx.Task() as task:
        task.ao_channels.add_ao_voltage_chan("Dev1/ao0:1", min_val=-10.0, max_val=10.0)
        assert task.write(np.array([1.0, 2.0])) == 1
        assert (board.ao("ao0"), board.ao("ao1")) == pytest.approx((1.0, 2.0), abs=LSB_V)
        task.write([[3.0], [-4.0]])
        assert (board.ao("ao0"), board.ao("ao1")) == pytest.approx((3.0, -4.0), abs=LSB_V)
        assert task.out_stream.total_samp_per_chan_generated == 2
        with pytest.raises(nidaqmx.errors.DaqError) as e:
            task.write([1.0, 2.0, 3.0])
        assert e.value.error_code == ch.WRITE_NUM_CHANS_MISMATCH
    with nidaqmx.Task() as task:
        task.ao_channels.add_ao_voltage_chan("Dev1/ao2")
        task.write(0.5)
        assert board.ao("ao2") == pytest.approx(0.5, abs=LSB_V)


# -- finite and continuous ------------------------------------------------------------------------------
def test_a_finite_acquisition_reads_all_its_samples(nidaqmx: SimNidaqmx) -> None:
    C = nidaqmx.constants
    with nidaqmx.Task() as task:
        task.ai_channels.add_ai_voltage_chan("Dev1/ai0:1")
        task.timing.cfg_samp_clk_timing(1000.0, sample_mode=C.AcquisitionType.FINITE, samps_per_chan=50)
        task.start()
        assert not task.is_task_done()
        sent = _clock(nidaqmx.board, 60)  # ten more than the task takes
        task.wait_until_done(timeout=1.0)
        assert task.is_task_done() and task.in_stream.total_samp_per_chan_acquired == 50
        data = task.read(number_of_samples_per_channel=C.READ_ALL_AVAILABLE)
        assert len(data) == 2 and len(data[0]) == 50
        assert data[0] == pytest.approx(sent[:50], abs=LSB_V) and data[1] == pytest.approx([-v for v in sent[:50]],
                                                                                            abs=LSB_V)
        task.stop()


def test_a_continuous_acquisition_reads_what_is_available(nidaqmx: SimNidaqmx) -> None:
    C = nidaqmx.constants
    board = nidaqmx.board
    with nidaqmx.Task() as task:
        task.ai_channels.add_ai_voltage_chan("Dev1/ai0")
        task.timing.cfg_samp_clk_timing(10000.0, sample_mode=C.AcquisitionType.CONTINUOUS)
        task.control(C.TaskMode.TASK_START)
        first = _clock(board, 30)
        assert task.read(number_of_samples_per_channel=C.READ_ALL_AVAILABLE) == pytest.approx(first, abs=LSB_V)
        more = _clock(board, 5)
        assert task.in_stream.avail_samp_per_chan == 5
        assert task.read(number_of_samples_per_channel=2) == pytest.approx(more[:2], abs=LSB_V)
        assert task.read(number_of_samples_per_channel=C.READ_ALL_AVAILABLE) == pytest.approx(more[2:], abs=LSB_V)
        assert not task.is_task_done()
        with pytest.raises(nidaqmx.errors.DaqError) as e:
            task.wait_until_done(timeout=0.1)  # a continuous task never completes by itself
        assert e.value.error_code == ch.WAIT_UNTIL_DONE_DOES_NOT_INDICATE_DONE
        _clock(board, RING + 1)
        with pytest.raises(nidaqmx.errors.DaqError) as e:
            task.read(number_of_samples_per_channel=C.READ_ALL_AVAILABLE)
        assert e.value.error_code == ch.SAMPLES_NO_LONGER_AVAILABLE
        task.control(C.TaskMode.TASK_STOP)
        assert task.is_task_done()


def test_a_read_waits_for_samples_the_boards_clock_brings() -> None:
    board = SimDaq()
    nidaqmx = SimNidaqmx(board, realtime=True)
    stop = threading.Event()

    def clock() -> None:  # the DAQ's sample clock, in another thread; bounded by the test's stop
        while not stop.wait(1e-4):
            board.set_ai("ai0", 0.01 * (board.sample_count + 1))
            board.tick()

    t = threading.Thread(target=clock, name="daq-clock")
    try:
        with nidaqmx.Task() as task:
            task.ai_channels.add_ai_voltage_chan("Dev1/ai0")
            task.timing.cfg_samp_clk_timing(10000.0, sample_mode=nidaqmx.constants.AcquisitionType.FINITE,
                                            samps_per_chan=20)
            task.start()
            t.start()
            data = task.read(number_of_samples_per_channel=nidaqmx.constants.READ_ALL_AVAILABLE, timeout=10.0)
            assert len(data) == 20 and all(b > a for a, b in zip(data, data[1:]))  # 20 clocks, in order
            task.wait_until_done(timeout=10.0)
    finally:
        stop.set()
        if t.is_alive():
            t.join(timeout=5.0)
    assert not t.is_alive()


# -- stream readers and writers -------------------------------------------------------------------------
def test_stream_readers_and_writers_fill_and_take_arrays(nidaqmx: SimNidaqmx) -> None:
    C = nidaqmx.constants
    with nidaqmx.Task() as ai, nidaqmx.Task() as ao:
        ai.ai_channels.add_ai_voltage_chan("Dev1/ai0:1")
        ai.timing.cfg_samp_clk_timing(10000.0, sample_mode=C.AcquisitionType.HW_TIMED_SINGLE_POINT)
        ao.ao_channels.add_ao_voltage_chan("Dev1/ao0")
        ao.timing.cfg_samp_clk_timing(10000.0, source="/Dev1/ai/SampleClock",
                                      sample_mode=C.AcquisitionType.HW_TIMED_SINGLE_POINT)
        reader = nidaqmx.stream_readers.AnalogMultiChannelReader(ai.in_stream)
        writer = nidaqmx.stream_writers.AnalogMultiChannelWriter(ao.out_stream, auto_start=True)
        ao.start()
        ai.start()
        buf, out = np.zeros(2), np.array([2.25])
        for k in range(3):
            writer.write_one_sample(out)
            nidaqmx.board.set_ai("ai0", nidaqmx.board.ao("ao0") + k)
            nidaqmx.board.tick()
            ai.wait_for_next_sample_clock(timeout=1.0)
            reader.read_one_sample(buf)
            assert buf == pytest.approx([2.25 + k, -2.5], abs=LSB_V)
        with pytest.raises(nidaqmx.errors.DaqError) as e:
            reader.read_one_sample(np.zeros(3))
        assert "not shaped correctly" in str(e.value)
        with pytest.raises(nidaqmx.errors.DaqError):
            writer.write_one_sample(np.zeros(2))
    with nidaqmx.Task() as task:
        task.ai_channels.add_ai_voltage_chan("Dev1/ai0:1")
        task.timing.cfg_samp_clk_timing(1000.0, sample_mode=C.AcquisitionType.CONTINUOUS)
        task.start()
        sent = _clock(nidaqmx.board, 8)
        data = np.zeros((2, 8))
        assert nidaqmx.stream_readers.AnalogMultiChannelReader(task.in_stream).read_many_sample(
            data, number_of_samples_per_channel=8, timeout=1.0) == 8
        assert data[0] == pytest.approx(sent, abs=LSB_V) and data[1] == pytest.approx([-v for v in sent], abs=LSB_V)


def test_triggers_and_control(nidaqmx: SimNidaqmx) -> None:
    C = nidaqmx.constants
    with nidaqmx.Task() as ao:
        ao.ao_channels.add_ao_voltage_chan("Dev1/ao0")
        ao.triggers.start_trigger.cfg_dig_edge_start_trig("/Dev1/ai/StartTrigger", trigger_edge=C.Edge.RISING)
        assert ao.triggers.start_trigger.trig_type == C.TriggerType.DIGITAL_EDGE
        with pytest.raises(nidaqmx.errors.DaqError) as e:
            ao.triggers.start_trigger.cfg_dig_edge_start_trig("/Dev7/ai/StartTrigger")
        assert e.value.error_code == ch.INVALID_ATTRIBUTE_VALUE
        ao.triggers.start_trigger.disable_start_trig()
        assert ao.triggers.start_trigger.trig_type == C.TriggerType.NONE
        ao.control(C.TaskMode.TASK_VERIFY)
        ao.control(C.TaskMode.TASK_COMMIT)
        assert ao.is_task_done()
        ao.control(C.TaskMode.TASK_START)
        ao.control(C.TaskMode.TASK_ABORT)
        assert ao.is_task_done()


# -- the driver on the fast path ---------------------------------------------------------------------------
def test_the_driver_reads_and_writes_through_the_stream_reader_and_writer(nidaqmx: SimNidaqmx) -> None:
    dev = DaqmxDevice.from_transport("daq", nidaqmx)
    dev.activate(lambda: None)
    try:
        buf_in, buf_out = dev._in, dev._out
        for k in range(5):
            dev.write({"position": (10 + k) * 1e-6})
            nidaqmx.board.set_ai("ai0", nidaqmx.board.ao("ao0"))
            nidaqmx.board.tick()
            r = dev.read(0.0)
            assert r.values["position"] == pytest.approx((10 + k) * 1e-6, abs=2 * 20e-6 * LSB_V)
            assert type(r.values["position"]) is float and type(r.values["force.x"]) is float
        # the preallocated arrays are the ones filled; Task.read / Task.write were never called
        assert dev._in is buf_in and dev._out is buf_out
        assert dev._ai.sim_calls == {"read": 0, "write": 0} and dev._ao.sim_calls == {"read": 0, "write": 0}
    finally:
        dev.deactivate(lambda: None)
        dev.close()
