"""Seed 003's lean DAQ path (issue 18): the board's stores, the twin's one-sample read and write,
and the world's indexed calls give the same bits as the formulas they replaced, and still refuse
what they refused."""
from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from drivers.daqmx import protocol as ch
from sim_devices.fast.daq import FastBoard
from sim_devices.twins.daqmx import board as bd
from sim_devices.twins.daqmx.board import SimDaq, _quantise
from sim_devices.twins.daqmx.twin import SimNidaqmx

#: volts that probe the converters' edges: the rails, beyond them, signed zeros, NaN, odd codes
VOLTS = [0.0, -0.0, 1e-300, -1e-300, 10.0, -10.0, 10.5, -11.0, 3.3333333, -7.123456789, 9.99999, math.nan,
         1.0 / 3.0, 5e-5, 2.5e-4 + 1e-12]


def _tasks(api: SimNidaqmx) -> tuple:
    hwtsp = api.constants.AcquisitionType.HW_TIMED_SINGLE_POINT
    ai = api.Task()
    ai.ai_channels.add_ai_voltage_chan("Dev1/ai0", min_val=-10.0, max_val=10.0)
    ai.ai_channels.add_ai_voltage_chan("Dev1/ai1", min_val=-2.0, max_val=3.0)
    ai.timing.cfg_samp_clk_timing(10000.0, sample_mode=hwtsp)
    ao = api.Task()
    ao.ao_channels.add_ao_voltage_chan("Dev1/ao0", min_val=0.0, max_val=10.0)
    ao.timing.cfg_samp_clk_timing(10000.0, source="/Dev1/ai/SampleClock", sample_mode=hwtsp)
    return ai, ao


def test_tick_writes_the_bytes_the_struct_pack_wrote() -> None:
    board = SimDaq()
    values = [float(i) * 0.37 - 2.0 for i in range(bd.N_AI)]
    for k, v in enumerate(values):
        board.set_ai_at(k, v)
    for n in range(1, 2 * bd.RING + 3):
        for k in (0, 1, n % bd.N_AI):
            values[k] = values[k] * -1.0001 + 1e-7 * n
            board.set_ai_at(k, values[k])
        board.tick()
        row = bd._RING + (n % bd.RING) * bd._ROW.size
        assert bytes(board._buf[row:row + bd._ROW.size]) == bd._ROW.pack(*values)
        assert bytes(board._buf[bd._COUNT:bd._AI + bd._ROW.size]) == bd._SAMPLE.pack(n, *values)
    assert board.sample() == (n, tuple(values))
    assert board.sample_count == n


def test_set_ai_by_name_and_index_agree() -> None:
    a, b = SimDaq(), SimDaq()
    a.set_ai("Dev1/ai3", 1.25)
    b.set_ai_at(b.channel_index("ai3", "ai"), 1.25)
    assert bytes(a._buf) == bytes(b._buf)
    fa, fb = FastBoard(), FastBoard()
    fa.set_ai("ai2", -0.5)
    fb.set_ai_at(fb.channel_index("Dev1/ai2", "ai"), -0.5)
    fa.tick(), fb.tick()
    assert fa.sample == fb.sample
    fa.outputs[1] = 2.0
    assert fa.ao_at(fa.channel_index("ao1", "ao")) == fa.ao("ao1") == 2.0


def test_write_stores_the_bytes_the_struct_pack_wrote_and_quantises_as_before() -> None:
    board = SimDaq()
    api = SimNidaqmx(board)
    _, ao = _tasks(api)
    w = api.stream_writers.AnalogMultiChannelWriter(ao.out_stream)
    out = np.zeros(1)
    n = 0
    for v in [x for x in VOLTS if not math.isnan(x) and 0.0 <= x <= 10.0] + [i * 0.0123457 for i in range(800)]:
        out[0] = v
        w.write_one_sample(out)
        n += 1
        want = _quantise(v, 0.0, 10.0)
        got = board.ao_at(board.channel_index("ao0", "ao"))
        assert struct.pack("<d", got) == struct.pack("<d", want)
        assert bytes(board._buf[bd._WRITES:bd._WRITES + bd._OUTPUT.size]) == bd._OUTPUT.pack(n, want, 0.0, 0.0, 0.0)
        assert board.ao("ao0") == got


def test_read_one_sample_quantises_as_before() -> None:
    board = SimDaq()
    api = SimNidaqmx(board)
    ai, _ = _tasks(api)
    r = api.stream_readers.AnalogMultiChannelReader(ai.in_stream)
    data = np.zeros(2)
    for v in VOLTS:
        board.set_ai_at(0, v)
        board.set_ai_at(1, -v if v == v else v)
        board.tick()
        r.read_one_sample(data)
        for got, (x, lo, hi) in zip(data.tolist(), ((v, -10.0, 10.0), (-v if v == v else v, -2.0, 3.0))):
            assert struct.pack("<d", got) == struct.pack("<d", _quantise(x, lo, hi))


def test_lean_checks_still_refuse() -> None:
    board = SimDaq()
    api = SimNidaqmx(board)
    ai, ao = _tasks(api)
    r = api.stream_readers.AnalogMultiChannelReader(ai.in_stream)
    w = api.stream_writers.AnalogMultiChannelWriter(ao.out_stream)
    data, out = np.zeros(2), np.full(1, 1.0)
    r.read_one_sample(data)
    w.write_one_sample(out)
    board.sim_overrun()
    with pytest.raises(api.errors.DaqError) as e:
        r.read_one_sample(data)
    assert e.value.error_code == ch.READ_NOT_COMPLETE_BEFORE_SAMP_CLK
    r.read_one_sample(data)  # served once
    board.sim_underflow()
    with pytest.raises(api.errors.DaqError) as e:
        w.write_one_sample(out)
    assert e.value.error_code == ch.WRITE_NOT_COMPLETE_BEFORE_SAMP_CLK
    w.write_one_sample(out)
    out[0] = 10.5
    with pytest.raises(api.errors.DaqError) as e:
        w.write_one_sample(out)
    assert e.value.error_code == ch.INVALID_AO_DATA_WRITE and "Dev1/ao0" in str(e.value)
    with pytest.raises(api.errors.DaqError) as e:
        r.read_one_sample(np.zeros(3))
    assert e.value.error_code == ch.UNKNOWN
    ai.stop()
    ai.close()
    with pytest.raises(api.errors.DaqError) as e:
        r.read_one_sample(data)
    assert e.value.error_code == ch.INVALID_TASK
    board.sim_gone()
    for call in (lambda: w.write_one_sample(np.full(1, 1.0)),
                 lambda: ao.out_stream.total_samp_per_chan_generated):
        with pytest.raises(api.errors.DaqError) as e:
            call()
        assert e.value.error_code == ch.DEV_CANNOT_BE_ACCESSED


def test_shared_board_closes_with_its_views() -> None:
    board = SimDaq(shared=True)
    try:
        peer = SimDaq.attach(board.name)
        board.set_ai_at(1, 0.25)
        board.tick()
        assert peer.sample(2) == (1, (0.0, 0.25))
        peer.close()
    finally:
        board.close()
    board.set_ai_at(0, 1.0)
    board.tick()  # a closed board is an empty one in this process: its stores still work
    assert board.sample()[1][0] == 1.0
