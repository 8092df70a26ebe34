"""The edge-paced world (seed 003's DAQ board paces the loop): in real time each step is computed
ahead of its clock edge and published at the edge (``sim_devices.worlds.process``); what a step
computes and publishes is the step's as before, and the noise it draws is the same draws."""
from __future__ import annotations

import multiprocessing as mp
import time
from pathlib import Path
from typing import Any

import numpy as np

from hil.config.binding import scenario_for_run
from hil.config.load import load_config
from sim_devices.plants.piezo import PiezoProbePlant
from sim_devices.twins.daqmx.board import SimDaq
from sim_devices.worlds.process import (STATUS_LATE_COMMANDS, STATUS_LATE_EDGES, STATUS_SIZE, STATUS_T_S,
                                        run_world_process)
from sim_devices.worlds.registry import make_world

ROOT = Path(__file__).resolve().parents[1]
RIG = ROOT / "deploy" / "rigs" / "seed003.toml"
#: every wait on the world process is bounded by this, s
BOUND_S = 20.0


def _scenario() -> Any:
    return scenario_for_run(load_config(str(RIG)), seed=7)


def test_held_edges_publish_what_the_steps_published() -> None:
    """hold_edges + step_next + clock_edge: the same samples, the same counts, as the steps of
    advance_to; before its clock edge a held step's sample is not visible."""
    sc = _scenario()
    plain, held = make_world(sc, realtime=False), make_world(sc, realtime=False)
    try:
        held.hold_edges()
        assert plain.edge_paced and held.edge_paced
        ao = plain.board.channel_index("ao0", "ao")
        for k in range(1, 400):
            volts = 2.0 * np.sin(k / 40.0)  # the runtime's command of the period, on both boards
            plain.board._write_ao(ao, volts)
            held.board._write_ao(ao, volts)
            plain.advance_to(k * sc.step_s)
            before = held.board.sample()
            held.step_next()
            if k > 1:  # before the board's first clock an input reads as set (sim_devices.twins.daqmx.board)
                assert held.board.sample() == before  # staged, not yet the newest sample
            held.clock_edge()
            assert held.board.sample() == plain.board.sample()
            assert held.t_s == plain.t_s and held.state() == plain.state()
        assert held.board.writes() == plain.board.writes() == 399
        held.clock_edge()  # a second edge without a step publishes nothing new
        assert held.board.sample_count == plain.board.sample_count == 399
    finally:
        plain.close()
        held.close()


def test_only_a_stage_that_follows_the_output_waits_for_it() -> None:
    cfg = load_config(str(ROOT / "deploy" / "rigs" / "seed003-serial.toml"))
    serial = make_world(scenario_for_run(cfg, seed=7), realtime=False)
    daq = make_world(_scenario(), realtime=False)
    try:
        assert serial.commands_written() is None  # the amplifier's serial set value drives the stage
        assert daq.commands_written() == 0
    finally:
        serial.close()
        daq.close()


def test_piezo_noise_in_blocks_is_the_draws_one_by_one() -> None:
    plant = PiezoProbePlant(seed=5)
    got = [plant._draw() for _ in range(1000)]  # across several refills
    rng = plant.__class__(seed=5)._rng
    assert got == [float(rng.uniform(-1.0, 1.0)) for _ in range(1000)]


def _start(status: Any) -> tuple[Any, Any, Any, dict[str, Any]]:
    ctx = mp.get_context("spawn")
    stop_r, stop_w = ctx.Pipe(duplex=False)
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=run_world_process, args=(_scenario(), child, stop_r, None, "sleep", status), daemon=True)
    proc.start()
    child.close()
    stop_r.close()
    assert parent.poll(BOUND_S), "the world process did not come up"
    info = parent.recv()
    parent.close()
    return proc, stop_w, ctx, info


def test_the_world_process_steps_on_its_edges_and_follows_the_runtimes_writes() -> None:
    """A real world process: it says it is edge-paced, publishes samples, counts no late command
    before the runtime's first write, moves the stage to the commanded modulation, and stops when
    told to within a bound."""
    status = mp.get_context("spawn").RawArray("d", STATUS_SIZE)
    proc, stop_w, _, info = _start(status)
    board = None
    try:
        assert info["edge_paced"] is True
        spec = next(s for s in info["endpoints"].values() if isinstance(s, tuple) and s[0] == "daqmx_shm")
        board = SimDaq.attach(spec[1], spec[2])
        deadline = time.monotonic() + BOUND_S
        while board.sample_count < 500 and time.monotonic() < deadline:
            time.sleep(0.005)
        assert board.sample_count >= 500, "the board published too few samples"
        assert status[STATUS_LATE_COMMANDS] == 0  # nobody writes yet: nothing counts
        x0 = board.sample(1)[1][0]  # the position monitor, V
        ao = board.channel_index("ao0", "ao")
        seen = board.sample_count
        first, writes = seen, 0
        while board.sample_count < first + 2000 and time.monotonic() < deadline:
            n = board.sample_count
            if n != seen:  # one command per sample, as the loop writes
                seen = n
                board._write_ao(ao, 1.0)
                writes += 1
        assert writes > 100, "the world published too few samples to follow"
        x1 = board.sample(1)[1][0]
        assert abs(x1 - x0) > 0.05, (x0, x1)  # the stage went where the modulation input says
        assert 0 <= status[STATUS_LATE_COMMANDS] <= writes
        assert status[STATUS_LATE_EDGES] >= 0 and status[STATUS_T_S] > 0.05
    finally:
        if board is not None:
            board.close()
        stop_w.send(True)
        proc.join(BOUND_S)
        if proc.is_alive():
            proc.kill()
            proc.join(BOUND_S)
        stop_w.close()
    assert proc.exitcode == 0


def test_a_sample_published_before_its_edge_is_shown_from_the_edge() -> None:
    """``SimDaq.clock_edges``: every read of the runtime's side gives the sample before until the
    newest one's edge, then the newest; period 0 shows each sample as it is published."""
    board = SimDaq(shared=True)
    view = SimDaq.attach(board.name)  # the runtime's side
    try:
        board.set_ai_at(0, 1.0)
        board.tick()  # sample 1 at once: no clock yet
        assert view.sample_count == 1 and view.sample(1) == (1, (1.0,))
        now = time.perf_counter_ns()
        period = 10**9  # edge 1 is now, edge 2 a second from now: sample 2 stays hidden here
        board.clock_edges(now - period, period)
        board.set_ai_at(0, 2.0)
        board.tick()
        assert view.sample_count == 1
        assert view.sample(1) == (1, (1.0,)) and view.sample()[1][:2] == (1.0, 0.0)
        assert view.history(1, 1) == [view.sample()[1]]
        try:
            view.history(1, 2)
        except Exception as err:  # noqa: BLE001 - nidaqmx's DaqError, or the twin's stand-in
            assert getattr(err, "error_code", None) == -200284, err
        else:
            raise AssertionError("a hidden sample was read from the ring")
        board.clock_edges(now - 2 * period, period)  # the grid moved back: edge 2 has passed
        assert view.sample_count == 2 and view.sample(1) == (2, (2.0,))
        board.clock_edges(0, 0)  # no clock: as published
        board.set_ai_at(0, 3.0)
        board.tick()
        assert view.sample(1) == (3, (3.0,))
    finally:
        view.close()
        board.close()


def test_a_task_reads_the_sample_of_the_last_edge() -> None:
    """The twin's nidaqmx task (its inline read of the newest sample) holds to the clock too."""
    from sim_devices.twins.daqmx.twin import SimNidaqmx

    board = SimDaq(shared=True)
    api = SimNidaqmx(SimDaq.attach(board.name), realtime=True)
    try:
        board.set_ai_at(0, 1.0)
        board.tick()
        task = api.Task("t")
        task.ai_channels.add_ai_voltage_chan("Dev1/ai0")
        task.start()
        now = time.perf_counter_ns()
        board.clock_edges(now - 10**9, 10**9)
        board.set_ai_at(0, 2.0)
        board.tick()  # sample 2, hidden for a second
        assert abs(task.read() - 1.0) < 1e-3  # the 16-bit code of 1 V
        board.clock_edges(now - 2 * 10**9, 10**9)
        assert abs(task.read() - 2.0) < 1e-3
        task.close()
    finally:
        api.board.close()
        board.close()
