"""The KWR75 wire path made cheaper per tick (issue 18) computes what it computed before.

The twin's frames against the formula it had (``encode_frame`` of ``w / g + offset``), the
parser's one-unpack path against its byte-by-byte path, the byte pipe without its lock (its
``take``/``put`` and the closed-peer rules), and the serial end's bound calls across a re-opened
pipe.
"""
from __future__ import annotations

import math
import random
import struct

import numpy as np
import pytest

from drivers.kwr75 import protocol as p
from drivers.kwr75.sensor import Kwr75Driver
from sim_devices.transports.byte_pipe import PeerClosedError, PipeClosedError, byte_pipe
from sim_devices.twins.kwr75.twin import Kwr75Twin

G = p.KGF_TO_N


def _old_frame(w: list[float], offset: tuple[float, ...], code: int = p.CODE_STREAM, corrupt: bool = False) -> bytes:
    """The frame as the twin built it before: floats, then w / g + offset, then encode_frame."""
    a, b, c, d, e, f = tuple(map(float, w))
    oa, ob, oc, od, oe, of = offset
    kgf = [a / G + oa, b / G + ob, c / G + oc, d / G + od, e / G + oe, f / G + of]
    if corrupt:
        kgf[0] = math.nan
    return p.encode_frame(kgf, code)


def _drain(port: object) -> bytes:
    n = port.in_waiting  # type: ignore[attr-defined]
    return port.read(n) if n else b""  # type: ignore[attr-defined]


def test_twin_frames_are_bit_for_bit_the_old_formula() -> None:
    rng = random.Random(18)
    offset = (0.15, -0.12, 0.40, 0.006, -0.004, 0.002)
    with Kwr75Twin(offset_kgf=offset, endpoint="pipe") as twin:
        port = twin.client()
        port.write(p.CMD_START)
        twin.service()
        expected, got = bytearray(), bytearray()
        for i in range(500):
            w = [rng.uniform(-300, 300) for _ in range(3)] + [rng.uniform(-9, 9) for _ in range(3)]
            if i % 7 == 0:
                w[2] = int(w[2])                  # an int is converted as float() converted it
            corrupt = i % 50 == 3
            if corrupt:
                twin.sim_corrupt_next_frame()
            src = np.array(w) if i % 11 == 0 else w   # numpy floats give the same bits
            twin.emit(src)
            expected += _old_frame(w, offset, corrupt=corrupt)
            got += _drain(port)                   # read as the driver does, so nothing overruns
        assert got == expected
        # a 0x49 reply carries the last wrench emitted, also while the stream is stopped
        port.write(p.CMD_STOP + p.CMD_ONCE)          # the first 0x49 after power-up: no reply
        twin.service()
        twin.emit(w := [1.0, -2.0, 30.5, 0.1, -0.2, 0.3])
        assert _drain(port) == b""
        port.write(p.CMD_ONCE)
        twin.service()
        assert _drain(port) == _old_frame(w, offset, code=p.CODE_ONCE)
        assert twin.sim_frames_sent == 501 and twin.sim_bytes_sent == 501 * p.FRAME_LEN


def test_twin_keeps_its_refusals() -> None:
    with Kwr75Twin(endpoint="pipe") as twin:
        port = twin.client()
        port.write(p.CMD_START)
        twin.service()
        with pytest.raises(ValueError, match="wrench has 5 values: expected 6"):
            twin.emit([0.0] * 5)
        with pytest.raises(ValueError, match="cannot be packed as float32"):
            twin.emit([1e40, 0, 0, 0, 0, 0])
        assert _drain(port) == b"" and twin.sim_frames_sent == 0
    with pytest.raises(RuntimeError, match="not open"):
        twin.emit([0.0] * 6)


def test_twin_counts_an_overrun_and_a_closed_driver() -> None:
    with Kwr75Twin(endpoint="pipe") as twin:
        port = twin.client()
        port.write(p.CMD_START)
        twin.service()
        for _ in range(200):                      # 5600 bytes into a 4096-byte pipe nobody reads
            twin.emit([0.0] * 6)
        assert twin.sim_bytes_sent == 4096 and twin.sim_overrun_bytes == 200 * p.FRAME_LEN - 4096
        assert twin.sim_frames_sent == 4096 // p.FRAME_LEN
        port.close()                              # the driver goes: frames fall into nothing
        twin.emit([0.0] * 6)
        assert twin.sim_bytes_sent == 4096 and twin.sim_overrun_bytes == 201 * p.FRAME_LEN - 4096
        again = twin.client()                     # a fresh pipe: the bound calls follow it
        twin.emit([0.0] * 6)
        assert len(_drain(again)) == p.FRAME_LEN


def _frames(values: list[list[float]], code: int = p.CODE_STREAM) -> bytes:
    return b"".join(p.encode_frame(v, code) for v in values)


def _parse(chunks: list[bytes]) -> tuple[list[tuple[float, ...]], tuple[int, ...]]:
    fp = p.FrameParser("B")
    out: list[tuple[float, ...]] = []
    for c in chunks:
        out += fp.feed(c)
    return out, (fp.frames_ok, fp.garbage_bytes, fp.corrupt_frames, fp.bytes_in, fp.last_code, fp.buffered)


@pytest.mark.parametrize("case", ["healthy", "at_limits", "nan", "beyond", "bad_id", "bad_term", "once"])
def test_parser_aligned_path_equals_byte_path(case: str) -> None:
    lim = p.overload_limits_kgf("B")
    rng = random.Random(case)
    vals = [[rng.uniform(-1, 1) * lm * 0.9 for lm in lim] for _ in range(6)]
    code = p.CODE_ONCE if case == "once" else p.CODE_STREAM
    if case == "at_limits":
        vals[2] = [struct.unpack("<f", struct.pack("<f", lm))[0] for lm in lim]   # float32 of the limit
        vals[3] = [-v for v in vals[2]]
    data = bytearray(_frames(vals, code))
    if case == "nan":
        data[3 * 28 + 2:3 * 28 + 6] = struct.pack("<f", math.nan)
    elif case == "beyond":
        data[4 * 28 + 10:4 * 28 + 14] = struct.pack("<f", lim[2] * 1.001)
    elif case == "bad_id":
        data[2 * 28 + 1] = 0xAB
    elif case == "bad_term":
        data[5 * 28 + 27] = 0x0B
    data = bytes(data)
    whole = _parse([data, data])                       # aligned chunks: the one-unpack path
    bytewise = _parse([data[i:i + 1] for i in range(len(data))] * 2)   # the loop, one byte at a time
    assert whole == bytewise
    if case in ("healthy", "at_limits", "once"):
        assert whole[1][:3] == (12, 0, 0) and whole[1][4] == code


def test_driver_reads_the_twin_through_the_pipe() -> None:
    with Kwr75Twin(endpoint="pipe") as twin:
        ft = Kwr75Driver(twin.client())
        ft.start(now_s=0.0)
        twin.service()
        w = [1.5, -2.5, 40.0, 0.25, -0.5, 0.125]
        twin.emit(w)
        twin.emit(w)
        s = ft.poll(0.002)
        assert s is not None and (s.seq, s.frames) == (2, 2)
        expect = struct.unpack("<6f", _old_frame(w, twin.offset_kgf)[2:26])
        assert s.wrench == tuple(v * G for v in expect)
        assert ft.poll(0.003) is None


def test_byte_pipe_take_put_and_closed_peer() -> None:
    host, dev = byte_pipe("pipe:t", capacity_bytes=8)
    assert dev.take() == b"" and dev.put(b"0123456789") == 8   # what fits goes
    assert host.in_waiting == 8 and host.read(3) == b"012" and host.read(100) == b"34567"
    assert host.write(b"ab") == 2 and dev.take() == b"ab" and dev.take() == b""
    host.write(b"last")
    host.close()
    assert dev.in_waiting == 4                       # written before the close: still there
    assert dev.take() == b"last" and dev.take() == b""    # then nothing, and no error
    assert dev.put(b"x") == 0                         # nobody listens
    with pytest.raises(PeerClosedError):
        dev.write(b"x")
    with pytest.raises(PeerClosedError):
        dev.read(0)                                  # empty and closed: as before, even for size 0
    with pytest.raises(PeerClosedError):
        _ = dev.in_waiting
    dev.close()
    for op in (dev.take, lambda: dev.put(b"x")):
        with pytest.raises(PipeClosedError):
            op()
    with pytest.raises(TypeError):
        byte_pipe("pipe:u")[1].put("text")  # type: ignore[arg-type]


def test_once_reply_before_any_emit_is_the_zero_wrench_frame() -> None:
    offset = (-0.0, 0.1, 0.0, -0.004, 0.0, 0.002)
    with Kwr75Twin(offset_kgf=offset, endpoint="pipe") as twin:
        port = twin.client()
        port.write(p.CMD_ONCE + p.CMD_ONCE)        # the second one is answered
        twin.service()
        assert _drain(port) == _old_frame([0.0] * 6, offset, code=p.CODE_ONCE)
