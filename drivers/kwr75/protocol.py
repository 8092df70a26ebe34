"""Kunwei KWR75 six-axis F/T sensor, RS-422 serial protocol: constants, frames, parser.

Pure encode/decode, no I/O; the driver and the twin both build on it. Facts and sources:
``docs/protocols.md`` section 2 (Kunwei KWR75 user manual, sections 4.1-4.5).

Wire format (460800 baud 8N1, no checksum, no counter)::

    byte  0      0x48 (streamed frame) or 0x49 (single-shot reply): the command code echoed
    byte  1      0xAA identification
    bytes 2-25   Fx Fy Fz (kgf) Mx My Mz (kgf*m), float32 little-endian
    bytes 26-27  0x0D 0x0A

Commands are 4 bytes: ``43 AA 0D 0A`` stop, ``48 AA 0D 0A`` stream at 1 kHz,
``49 AA 0D 0A`` one frame (the first 0x49 after power-up gets no reply).

Unit decision: the manual's "kg" and "kg*m" are kilogram-force, so this module converts with
standard gravity, 9.80665 m/s^2, which is the definition of the kilogram-force. The ROS 2
driver (ian-chuang/kwr75_force_sensor_ros2) multiplies by 9.81; the two differ by 0.035 %,
below the sensor's 0.1 %FS precision, so neither choice is measurable, and the defined
constant needs no local-gravity argument.
"""
from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

from drivers.errors import ProtocolError

FRAME_LEN = 28
"""Bytes in one data frame."""

CODE_STOP = 0x43
CODE_STREAM = 0x48
CODE_ONCE = 0x49
ID_BYTE = 0xAA
TERMINATOR = b"\r\n"

CMD_STOP = bytes((CODE_STOP, ID_BYTE)) + TERMINATOR
"""Stop conversion and transmission."""
CMD_START = bytes((CODE_STREAM, ID_BYTE)) + TERMINATOR
"""Convert and send continuously at 1 kHz; frames start with 0x48."""
CMD_ONCE = bytes((CODE_ONCE, ID_BYTE)) + TERMINATOR
"""Send one frame (starting 0x49); the first one after power-up is not answered."""
COMMANDS = (CMD_STOP, CMD_START, CMD_ONCE)

BAUDRATE = 460800
STREAM_RATE_HZ = 1000.0

STANDARD_GRAVITY_M_PER_S2 = 9.80665
KGF_TO_N = STANDARD_GRAVITY_M_PER_S2
"""Newtons per kilogram-force (see the module docstring for why not 9.81)."""
KGFM_TO_NM = STANDARD_GRAVITY_M_PER_S2
"""Newton-metres per kilogram-force-metre."""

OVERLOAD_FACTOR = 3.0
"""The manual's overload rating, 300 % of the range; beyond it a value cannot be real."""

_PAYLOAD = struct.Struct("<6f")
FRAME_STRUCT = struct.Struct("<BB6f2s")
"""One frame as one pack: code, ID byte, Fx Fy Fz Mx My Mz (float32), terminator. ``encode_frame``
without its checks, for a sender that knows its code and six values (the twin, 1000 frames a second)."""
# the same frame as three words and six values (FrameParser._feed_aligned): code and ID
# byte as one little-endian uint16, the terminator as another, so a frame's markers are two compares
_FRAME_WORDS = struct.Struct("<H6fH")
_HEAD_STREAM = CODE_STREAM | ID_BYTE << 8
_HEAD_ONCE = CODE_ONCE | ID_BYTE << 8
_TERM_WORD = int.from_bytes(TERMINATOR, "little")
_FRAME_CODES = (CODE_STREAM, CODE_ONCE)
_CR = TERMINATOR[0]
_LF = TERMINATOR[1]
_TERM_AT = FRAME_LEN - 2


@dataclass(frozen=True, slots=True)
class ModelRange:
    """Rated range of one KWR75 model (manual section 4.1).

    Attributes:
        fxy_N: range of Fx and Fy, N.
        fz_N: range of Fz, N.
        mxy_Nm: range of Mx and My, N*m.
        mz_Nm: range of Mz, N*m.
    """

    fxy_N: float
    fz_N: float
    mxy_Nm: float
    mz_Nm: float

    def as_wrench(self) -> tuple[float, float, float, float, float, float]:
        """Return the range per axis in frame order: Fx Fy Fz (N), Mx My Mz (N*m)."""
        return (self.fxy_N, self.fxy_N, self.fz_N, self.mxy_Nm, self.mxy_Nm, self.mz_Nm)


MODEL_RANGES: Mapping[str, ModelRange] = MappingProxyType({
    "A": ModelRange(fxy_N=50.0, fz_N=50.0, mxy_Nm=2.0, mz_Nm=2.0),
    "B": ModelRange(fxy_N=200.0, fz_N=200.0, mxy_Nm=8.0, mz_Nm=8.0),
    "C": ModelRange(fxy_N=350.0, fz_N=500.0, mxy_Nm=12.0, mz_Nm=12.0),
    "D": ModelRange(fxy_N=500.0, fz_N=700.0, mxy_Nm=18.0, mz_Nm=18.0),
    "E": ModelRange(fxy_N=30.0, fz_N=30.0, mxy_Nm=1.5, mz_Nm=1.5),
    "F": ModelRange(fxy_N=100.0, fz_N=100.0, mxy_Nm=4.0, mz_Nm=4.0),
})


def model_range(model: str) -> ModelRange:
    """Look up a model's rated range.

    Args:
        model: model letter, "A" to "F".

    Returns:
        The model's range.

    Raises:
        ValueError: for an unknown model, naming the models that exist.
    """
    try:
        return MODEL_RANGES[model]
    except (KeyError, TypeError):
        raise ValueError(
            f"KWR75 model {model!r} is unknown: expected one of {', '.join(MODEL_RANGES)}"
        ) from None


def overload_limits_kgf(model: str) -> tuple[float, ...]:
    """Largest believable magnitude per axis, in device units.

    Args:
        model: model letter, "A" to "F".

    Returns:
        Six limits, ``OVERLOAD_FACTOR`` times the range: Fx Fy Fz in kgf, Mx My Mz in kgf*m.

    Raises:
        ValueError: for an unknown model.
    """
    rng = model_range(model).as_wrench()
    return tuple(OVERLOAD_FACTOR * r / KGF_TO_N for r in rng)


def encode_frame(wrench_kgf: Sequence[float], code: int = CODE_STREAM) -> bytes:
    """Build one 28-byte data frame, as the sensor sends it.

    Non-finite values are encoded as they are (the twin uses them to corrupt frames).

    Args:
        wrench_kgf: Fx Fy Fz in kgf, Mx My Mz in kgf*m.
        code: 0x48 for a streamed frame, 0x49 for a single-shot reply.

    Returns:
        The frame bytes.

    Raises:
        ValueError: if the code is not 0x48/0x49, the wrench does not have six values, or a
            value does not fit in a float32.
    """
    if code not in _FRAME_CODES:
        raise ValueError(f"KWR75 frame code 0x{code:02X}: expected 0x48 (stream) or 0x49 (single)")
    if len(wrench_kgf) != 6:
        raise ValueError(f"KWR75 wrench has {len(wrench_kgf)} values: expected 6 (Fx Fy Fz Mx My Mz)")
    try:
        # the whole frame in one pack: a twin sends 1000 a second
        return FRAME_STRUCT.pack(code, ID_BYTE, *wrench_kgf, TERMINATOR)
    except (OverflowError, struct.error) as err:
        raise ValueError(f"KWR75 wrench {tuple(wrench_kgf)!r} cannot be packed as float32: {err}") from err


def decode_frame(frame: bytes | bytearray | memoryview) -> tuple[float, ...]:
    """Check one frame's framing and return its six values.

    Only the framing is checked; the values are returned as they are, NaN included (the
    parser judges the values).

    Args:
        frame: exactly 28 bytes.

    Returns:
        Fx Fy Fz in kgf, Mx My Mz in kgf*m.

    Raises:
        ProtocolError: naming the length, byte or terminator that is wrong and what was expected.
    """
    if len(frame) != FRAME_LEN:
        raise ProtocolError(f"KWR75 frame has {len(frame)} bytes: expected {FRAME_LEN}")
    if frame[0] not in _FRAME_CODES:
        raise ProtocolError(
            f"KWR75 frame byte 0 is 0x{frame[0]:02X}: expected 0x48 (stream) or 0x49 (single)"
        )
    if frame[1] != ID_BYTE:
        raise ProtocolError(f"KWR75 frame byte 1 is 0x{frame[1]:02X}: expected 0xAA")
    if frame[_TERM_AT] != _CR or frame[_TERM_AT + 1] != _LF:
        raise ProtocolError(
            f"KWR75 frame bytes 26-27 are {bytes(frame[_TERM_AT:]).hex(' ').upper()}: expected 0D 0A"
        )
    return _PAYLOAD.unpack_from(frame, 2)


class FrameParser:
    """Incremental frame parser: feed it arbitrary chunks, get the complete frames back.

    It locks on the markers (0x48|0x49, 0xAA at the start, 0x0D 0x0A at offset 26) and,
    while locked, takes 28 bytes at a time, so float bytes that equal a marker never break
    it. After garbage it searches for the next start marker whose terminator is in place.
    A frame with correct markers whose values are non-finite or beyond the overload of the
    model range is counted corrupt and dropped; because such a frame may be a false lock
    (the protocol has no checksum), the search restarts inside it rather than after it.

    At most ``FRAME_LEN - 1`` bytes are kept between feeds.

    Attributes:
        frames_ok: frames accepted so far.
        garbage_bytes: bytes discarded because they were not part of any frame.
        corrupt_frames: well-framed frames dropped for their values.
        bytes_in: bytes fed so far.
        last_code: code byte of the last accepted frame (0x48 or 0x49), 0 before the first.
    """

    __slots__ = ("_buf", "_bounds", "frames_ok", "garbage_bytes", "corrupt_frames", "bytes_in", "last_code")

    def __init__(self, model: str = "B") -> None:
        """Create a parser that rejects values beyond the given model's overload.

        Args:
            model: KWR75 model letter, "A" to "F".

        Raises:
            ValueError: for an unknown model.
        """
        # each axis's (-limit, limit), negated once here rather than twice a frame
        self._bounds = tuple(b for lim in overload_limits_kgf(model) for b in (-lim, lim))
        self._buf = bytearray()
        self.frames_ok = 0
        self.garbage_bytes = 0
        self.corrupt_frames = 0
        self.bytes_in = 0
        self.last_code = 0

    @property
    def buffered(self) -> int:
        """Bytes held back for the next feed (a partial frame), at most ``FRAME_LEN - 1``."""
        return len(self._buf)

    def reset(self) -> None:
        """Forget any partial frame; counters are kept."""
        self._buf.clear()

    def feed(self, chunk: bytes | bytearray | memoryview) -> list[tuple[float, ...]]:
        """Parse a chunk together with what was held back from earlier feeds.

        Args:
            chunk: bytes as read from the port, any length.

        Returns:
            The accepted frames in arrival order, each six values: Fx Fy Fz in kgf,
            Mx My Mz in kgf*m.
        """
        buf = self._buf
        if not buf and chunk and not len(chunk) % FRAME_LEN:
            aligned = self._feed_aligned(chunk)
            if aligned is not None:
                return aligned
        buf += chunk
        self.bytes_in += len(chunk)
        n = len(buf)
        out: list[tuple[float, ...]] = []
        n0, l0, n1, l1, n2, l2, n3, l3, n4, l4, n5, l5 = self._bounds
        unpack_from = _PAYLOAD.unpack_from
        i = 0
        # Bytes before `done` already count as a frame or corrupt frame: skipping back over
        # them while re-searching a corrupt frame must not count them as garbage again.
        done = 0
        while n - i >= FRAME_LEN:
            if (buf[i + 1] == ID_BYTE and buf[i] in _FRAME_CODES
                    and buf[i + _TERM_AT] == _CR and buf[i + _TERM_AT + 1] == _LF):
                v = unpack_from(buf, i + 2)
                fx, fy, fz, mx, my, mz = v
                # NaN fails every comparison, so this also rejects non-finite values.
                if (n0 <= fx <= l0 and n1 <= fy <= l1 and n2 <= fz <= l2
                        and n3 <= mx <= l3 and n4 <= my <= l4 and n5 <= mz <= l5):
                    out.append(v)
                    self.last_code = buf[i]
                    i += FRAME_LEN
                    done = i
                    continue
                self.corrupt_frames += 1
                done = i + FRAME_LEN
            j = self._next_start(i + 1)
            self.garbage_bytes += max(0, j - max(i, done))
            i = j
        if i < n and not (buf[i] in _FRAME_CODES and (i + 1 == n or buf[i + 1] == ID_BYTE)):
            j = self._next_start(i + 1)
            self.garbage_bytes += max(0, j - max(i, done))
            i = j
        if i:
            del buf[:i]
        self.frames_ok += len(out)
        return out

    def _feed_aligned(self, chunk: bytes | bytearray | memoryview) -> list[tuple[float, ...]] | None:
        """The frames of a chunk of whole frames, all well framed and within the overload, with
        nothing held back: what ``feed`` returns for it, in one ``iter_unpack``. None (nothing
        counted) when any frame is not so: ``feed`` then takes the chunk byte by byte.

        This is the stream of a healthy sensor read every tick; ``feed``'s own loop costs about
        twice as much per frame. It stays a method of its own (one call more per tick) because
        tests/test_perf_lockstep.py turns it off in a subclass to compare against the loop.
        """
        n0, l0, n1, l1, n2, l2, n3, l3, n4, l4, n5, l5 = self._bounds
        out: list[tuple[float, ...]] = []
        head = 0
        for head, fx, fy, fz, mx, my, mz, term in _FRAME_WORDS.iter_unpack(chunk):
            # NaN fails every comparison, so this also rejects non-finite values.
            if not ((head == _HEAD_STREAM or head == _HEAD_ONCE) and term == _TERM_WORD
                    and n0 <= fx <= l0 and n1 <= fy <= l1 and n2 <= fz <= l2
                    and n3 <= mx <= l3 and n4 <= my <= l4 and n5 <= mz <= l5):
                return None
            out.append((fx, fy, fz, mx, my, mz))
        self.bytes_in += len(chunk)
        self.frames_ok += len(out)
        self.last_code = head & 0xFF
        return out

    def _next_start(self, pos: int) -> int:
        """Index of the first possible frame start at or after ``pos`` (len(buf) if none).

        A possible start is a code byte followed by 0xAA, or a code byte as the last byte.
        """
        buf = self._buf
        n = len(buf)
        p = pos
        while True:
            p = buf.find(ID_BYTE, p + 1)
            if p < 0:
                break
            if buf[p - 1] in _FRAME_CODES:
                return p - 1
        if n > pos and buf[n - 1] in _FRAME_CODES:
            return n - 1
        return n

