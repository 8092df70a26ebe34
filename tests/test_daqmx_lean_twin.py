"""The DAQ twin's per-sample work made lean without changing a value (issue 18 item 3).

Before: the world's ``set_ai``/``ao`` parsed the channel name on every call, ``tick`` packed the
16 inputs twice, and every read unpacked all 16 inputs for a task that reads two. These tests
run the real twin (a lockstep ``SimDaq`` with ``SimNidaqmx`` tasks and their stream reader)
and check what each of those now does, and that the values are the ones the full paths give.
"""
from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from drivers.daqmx import protocol as ch
from sim_devices.twins.daqmx.board import N_AI, SimDaq
from sim_devices.twins.daqmx.nidaqmx_names import DaqError
from sim_devices.twins.daqmx.streams import AnalogMultiChannelReader
from sim_devices.twins.daqmx.twin import SimNidaqmx


@pytest.fixture
def board() -> Iterator[SimDaq]:
    b = SimDaq()
    yield b
    b.close()


def test_a_channel_name_is_parsed_once_not_per_step(board: SimDaq, monkeypatch: pytest.MonkeyPatch) -> None:
    parsed = [0]
    check = ch.check_channel

    def counted(*args: object, **kwargs: object) -> int:
        parsed[0] += 1
        return check(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(ch, "check_channel", counted)
    for k in range(500):
        board.set_ai("Dev1/ai5", 0.001 * k)  # names no other test uses: a first parse here
        board.set_ai("ai6", -0.001 * k)
        board.ao("ao3")
        board.tick()
    assert parsed[0] <= 3  # 1500 before: one parse per call
    with pytest.raises(DaqError, match="Physical channel specified does not exist"):
        board.set_ai("ai16", 0.0)  # a refusal is not cached: it still names the channel
    with pytest.raises(DaqError, match="Physical channel specified does not exist"):
        board.set_ai("ai16", 0.0)


def test_the_newest_sample_is_the_ring_row_and_a_short_read_its_first_inputs(board: SimDaq) -> None:
    for k in range(1, 40):
        for c in range(N_AI):
            board.set_ai(f"ai{c}", 0.01 * k + 0.1 * c)
        board.tick()
        count, full = board.sample()
        assert count == k and full == board.history(k, k)[0]  # one pack, one copy: the same bytes
        for n in (1, 2, 7, N_AI):
            assert board.sample(n) == (count, full[:n])


def test_the_stream_reader_reads_the_quantised_inputs_of_its_channels() -> None:
    api = SimNidaqmx(SimDaq())
    try:
        board = api.board
        with api.Task() as task:
            task.ai_channels.add_ai_voltage_chan("Dev1/ai3", min_val=-5.0, max_val=5.0)
            task.ai_channels.add_ai_voltage_chan("Dev1/ai1", min_val=-10.0, max_val=10.0)
            reader = AnalogMultiChannelReader(task.in_stream)
            data = np.zeros(2)
            for v3, v1 in ((1.2345678, -3.3), (7.5, 0.0), (-9.0, 12.0), (float("nan"), 2.5e-4)):
                board.set_ai("ai3", v3)
                board.set_ai("ai1", v1)
                board.tick()
                reader.read_one_sample(data)
                # the on-demand read (Task.read) quantises each channel over its own range by the full path
                assert data.tolist() == task.read()
            assert data[0] == -5.0  # NaN reads at the range's low end, as before
    finally:
        api.board.close()
