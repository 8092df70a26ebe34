"""piezosystem jena amplifier command sets: three ASCII dialects as data, encoders and parsers (no I/O).

Shared by the driver (``drivers.piezojena.device``) and the twin (``sim_devices.twins.piezojena.twin``),
so the two cannot disagree about a command, a reply or a flag. Facts from
docs/protocols.md section 5:

===========  ========  ====================  =====================  =====================
dialect      baud      command               reply (terminator)     errors
===========  ========  ====================  =====================  =====================
``nv40``     19200     ``rk,<ch>`` CR        ``rk,<ch>,<v>`` CR     ``ERROR,<w0>,<w1>,<w2>``
``30dv``     115200    ``mess`` CR           ``mess,<v>`` CR LF     ``?ERR,<bits>`` (unsolicited)
``ddrive``   115200    ``mess,<ch>`` CR      ``mess,<ch>,<v>`` CR   ``?ERR,<ch>,<bits>`` (unsolicited)
===========  ========  ====================  =====================  =====================

All: 8N1 with XON/XOFF, ``set`` silent with ``%.3f`` (µm in closed loop, V in open loop),
replies echo the command name first (5.2, 5.4).

Decisions taken here:

* Reply lines end at CR or LF (CR LF counts once); empty lines and the XON/XOFF bytes 0x11/0x13
  are dropped: the 30DV ends replies with CR LF, the NV40 and the d-Drive with CR (5.4: MM's
  d-Drive adapter reads CR LF while the EPICS driver sets CR), and one splitter takes all three.
  A line longer than ``MAX_LINE_CHARS`` without a terminator is line noise and dropped.
* NV40 identification: the empty command, answered with the device name followed by ``>`` and
  CR (5.2: MM ``GetDevice`` reads up to ``">\\r"``); assumed one line. 30DV: ``rgver`` ->
  ``rgver,<n>``; d-Drive: ``rgver,<ch>`` -> ``rgver,<ch>,<n>`` (5.4: replies echo the command).
* Loop readback: NV40 ``cloop,<ch>`` (5.2). The 30DV and d-Drive read it from the status
  register's bit 7 (5.4 table 8), since the reply form of a bare ``cl`` is not documented.
* The d-Drive's unsolicited error line carries its channel, ``?ERR,<ch>,<bits>``: assumed, the
  30DV manual's channel form (``?ERR,Kanal,error``, 5.4) for a multi-channel amplifier, with the
  d-Drive's own bits (MM ``Piezosystem_dDrive.h``). A 30DV line may carry a channel as well.
* NV40 error words: an ``ERROR`` line takes the place of the reply to a query (MM reads it where
  the reply should be and asks again), one word per channel (MM reads ``dest[ch+1]``).
* NV40 error words are hexadecimal, four digits (``ERROR,0000,2000,0000``); the status word stays
  decimal (5.2: psj-lib, piezosystem jena's own library, reads the ``ERROR`` words with
  ``int(x, 16)``; MM's ``atoi`` only logs them; the status word only MM reads, with ``atoi``).
  The width of four digits is assumed (a 16-bit word).
* Every answer to a command ends with XON (0x11) after its line end, and a command without a
  text reply is answered by a bare XON (5.4: psj-lib reads every answer up to XON). The splitter
  drops XON, so a reader ending lines at CR/LF and one reading up to XON both work; a port opened
  with ``xonxoff=True`` never even sees it.
* Identification banners: the reply to an empty line names the family, ``NV403CLE>`` (NV 40/3
  CLE), ``DSM V<version>`` (d-Drive), ``AP V<version>`` (30DV) (5.2, 5.4: psj-lib's tests for
  each family); ``parse_reply`` takes a banner as an ``identity`` reply.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

#: the longest line kept without a terminator; longer ones are line noise
MAX_LINE_CHARS = 128
#: software flow control bytes (XON, XOFF): never data
XON, XOFF = 0x11, 0x13
#: bits of the 30DV / d-Drive DAC and ADC (psj-lib: 20-bit)
READBACK_BITS = 20
#: the 30DV moves a new measurement into its interface buffer this often, s (5.4, note *1 to mess)
MESS_REFRESH_30DV_S = 0.5
#: bits per byte on the line: start, 8 data, stop (8N1)
BITS_PER_BYTE = 10
#: what ends every answer to a command, and alone acknowledges a command without a text reply
ACK = bytes([XON])
#: the text in a banner (the reply to an empty line) that names each family (psj-lib's tests)
BANNER_TAGS = {"nv40": "NV403CLE>", "30dv": "AP V", "ddrive": "DSM V"}


@dataclass(frozen=True, slots=True)
class Flag:
    """One bit of an error or status word: its value, short name and what it means."""

    bit: int
    name: str
    text: str


@dataclass(frozen=True, slots=True)
class Dialect:
    """One amplifier's command set.

    Attributes:
        model: the ``model`` setting that selects it.
        title: what the amplifier is called.
        baudrate: the line's rate, bit/s.
        channels: channels on the wire (0-based), 1 for the single-channel 30DV.
        channel_first: commands carry the channel right after their name.
        reply_end: what the amplifier ends its lines with.
        position_cmd: the position (CL) / voltage (OL) query.
        status_cmd, status_reply: the status query and its reply's name.
        loop_cmd: the open/closed loop command.
        remote_cmd: the remote-control command (NV40 only), or "".
        identify_cmd: what identification sends ("" is the NV40's empty command).
        error_tag: first field of an error line.
        errors: the error word's flags.
        ovl, udl, unplugged: error bits for overload, underload, a missing actuator (0: none).
        st_ready: status bit present while an actuator is plugged (and ready).
        st_closed_loop: status bit set in closed loop.
        st_sensor: status bit set when a measuring system is present (0: no such bit).
        st_open_loop_system: status bit set for an open-loop-only actuator (0: no such bit).
        st_remote: status bit of remote control (0: no such bit).
        readback_bits: ADC resolution of the readback over the span, or 0 for none modelled.
        mess_refresh_s: interface buffer refresh period, s, or 0 for a live readback.
    """

    model: str
    title: str
    baudrate: int
    channels: int
    channel_first: bool
    reply_end: bytes
    position_cmd: str
    status_cmd: str
    status_reply: str
    loop_cmd: str
    remote_cmd: str
    identify_cmd: str
    error_tag: str
    errors: tuple[Flag, ...]
    ovl: int
    udl: int
    unplugged: int
    st_ready: int
    st_closed_loop: int
    st_sensor: int
    st_open_loop_system: int
    st_remote: int
    readback_bits: int
    mess_refresh_s: float


NV40 = Dialect(
    model="nv40", title="NV 40/3 CLE", baudrate=19200, channels=3, channel_first=True, reply_end=b"\r",
    position_cmd="rk", status_cmd="stat", status_reply="STATUS", loop_cmd="cloop", remote_cmd="setk",
    identify_cmd="", error_tag="ERROR",
    errors=(Flag(0x0001, "not plugged", "actuator not plugged"),
            Flag(0x0002, "short circuit", "actuator short circuit"),
            Flag(0x1000, "UDL", "underload: the closed loop saturates below its range"),
            Flag(0x2000, "OVL", "overflow: the closed loop saturates above its range"),
            Flag(0x4000, "wrong actuator", "actuator ID data do not match"),
            Flag(0x8000, "temperature", "temperature too high")),
    ovl=0x2000, udl=0x1000, unplugged=0x0001,
    st_ready=0x8000, st_closed_loop=0x0008, st_sensor=0x0010, st_open_loop_system=0, st_remote=0x0080,
    readback_bits=0, mess_refresh_s=0.0,
)
DV30 = Dialect(
    model="30dv", title="30DV50/300", baudrate=115200, channels=1, channel_first=False, reply_end=b"\r\n",
    position_cmd="mess", status_cmd="stat", status_reply="stat", loop_cmd="cl", remote_cmd="",
    identify_cmd="rgver", error_tag="?ERR",
    errors=(Flag(0x01, "I2C", "I2C bus error"),
            Flag(0x04, "temperature", "temperature out of range"),
            Flag(0x08, "OVL", "overload in closed loop"),
            Flag(0x10, "UDL", "underload in closed loop")),
    ovl=0x08, udl=0x10, unplugged=0,
    st_ready=0x0001, st_closed_loop=0x0080, st_sensor=0, st_open_loop_system=0x0010, st_remote=0,
    readback_bits=READBACK_BITS, mess_refresh_s=MESS_REFRESH_30DV_S,
)
DDRIVE = Dialect(
    model="ddrive", title="d-Drive", baudrate=115200, channels=6, channel_first=True, reply_end=b"\r",
    position_cmd="mess", status_cmd="stat", status_reply="stat", loop_cmd="cl", remote_cmd="",
    identify_cmd="rgver", error_tag="?ERR",
    errors=(Flag(1, "I2C", "I2C bus error"),
            Flag(4, "temperature", "temperature out of range"),
            Flag(8, "OVL", "overload in closed loop"),
            Flag(16, "UDL", "underload in closed loop"),
            Flag(32, "DSP", "DSP communication error"),
            Flag(32768, "not ready", "amplifier module not ready")),
    ovl=8, udl=16, unplugged=32768,
    st_ready=0x0001, st_closed_loop=0x0080, st_sensor=0, st_open_loop_system=0x0010, st_remote=0,
    readback_bits=READBACK_BITS, mess_refresh_s=0.0,
)
#: model setting -> dialect
DIALECTS: dict[str, Dialect] = {d.model: d for d in (NV40, DV30, DDRIVE)}


def dialect(model: str) -> Dialect:
    """The dialect of a ``model`` setting.

    Raises:
        ValueError: an unknown model, listing the known ones.
    """
    try:
        return DIALECTS[model]
    except (KeyError, TypeError):
        raise ValueError(f"model = {model!r}: expected one of {', '.join(map(repr, DIALECTS))}") from None


# -- host side: commands -----------------------------------------------------------------------

def format_value(value: float) -> str:
    """A value as the amplifiers read and write it: three decimals (MM ``%.3lf``).

    Raises:
        ValueError: a value that is not finite.
    """
    if not math.isfinite(value):
        raise ValueError(f"value {value!r}: expected a finite number")
    text = f"{value:.3f}"
    return "0.000" if text == "-0.000" else text


def command(d: Dialect, name: str, channel: int | None, *values: str) -> bytes:
    """``name[,<ch>][,values...]`` CR; the channel only where the dialect carries one."""
    fields = [name]
    if d.channel_first and channel is not None:
        fields.append(str(channel))
    fields.extend(values)
    return (",".join(fields) + "\r").encode("ascii")


def set_command(d: Dialect, channel: int, value: float) -> bytes:
    """The silent ``set``: µm in closed loop, V in open loop, three decimals."""
    return command(d, "set", channel, format_value(value))


def position_query(d: Dialect, channel: int) -> bytes:
    """``rk,<ch>`` (NV40) or ``mess[,<ch>]`` (30DV, d-Drive)."""
    return command(d, d.position_cmd, channel)


def status_query(d: Dialect, channel: int) -> bytes:
    """``stat[,<ch>]``."""
    return command(d, d.status_cmd, channel)


def loop_command(d: Dialect, channel: int, closed: bool) -> bytes:
    """``cloop,<ch>,<0|1>`` (NV40) or ``cl[,<ch>],<0|1>``: silent."""
    return command(d, d.loop_cmd, channel, "1" if closed else "0")


def loop_query(d: Dialect, channel: int) -> bytes:
    """``cloop,<ch>`` (the NV40's readback; the others read status bit 7)."""
    return command(d, d.loop_cmd, channel)


def remote_command(d: Dialect, channel: int, on: bool) -> bytes:
    """``setk,<ch>,<0|1>`` (NV40), silent; b"" for the dialects without remote control."""
    return command(d, d.remote_cmd, channel, "1" if on else "0") if d.remote_cmd else b""


def identify_query(d: Dialect, channel: int) -> bytes:
    """The empty command (NV40) or ``rgver[,<ch>]``."""
    return b"\r" if d.identify_cmd == "" else command(d, d.identify_cmd, channel)


def cycle_bytes(d: Dialect, longest_value: str) -> int:
    """Bytes one control cycle puts on the line: a ``set`` and its XON, a position query and its reply and XON.

    Args:
        d: the dialect.
        longest_value: the longest value text the cycle carries (e.g. ``"200.000"``).
    """
    ch = d.channels - 1
    set_len = len(command(d, "set", ch, longest_value))
    query_len = len(position_query(d, ch))
    reply_len = len(reply(d, d.position_cmd, ch, longest_value))
    return set_len + query_len + reply_len + 2 * len(ACK)


# -- host side: replies ------------------------------------------------------------------------

class LineSplitter:
    """Bytes in, complete reply lines out (CR, LF or CR LF ends a line; XON/XOFF dropped).

    Attributes:
        dropped_chars: characters dropped as an overlong line without a terminator.
    """

    def __init__(self, *, keep_empty: bool = False, split_lf: bool = True) -> None:
        """Args:
            keep_empty: return empty lines (the twin: the NV40's empty command is a command).
            split_lf: LF ends a line too (the driver); else LF is dropped (the twin, whose
                commands end at CR whether or not the host adds LF).
        """
        self._buf = bytearray()
        self._keep_empty = keep_empty
        self._split_lf = split_lf
        self._after_cr = False  # the last byte ended a line at CR: an LF now is its CR LF
        self.dropped_chars = 0

    def feed(self, data: bytes) -> list[str]:
        """The lines completed by ``data``, oldest first (non-ASCII bytes become U+FFFD)."""
        out: list[str] = []
        buf = self._buf
        for b in data:
            if b == XON or b == XOFF:
                continue
            if b == 0x0A:
                if not self._split_lf or self._after_cr:
                    self._after_cr = False
                    continue
            elif b != 0x0D:
                self._after_cr = False
                if len(buf) >= MAX_LINE_CHARS:
                    self.dropped_chars += len(buf)
                    buf.clear()
                buf.append(b)
                continue
            self._after_cr = b == 0x0D
            line = buf.decode("ascii", errors="replace")
            buf.clear()
            if line or self._keep_empty:
                out.append(line)
        return out

    @property
    def pending(self) -> int:
        """Characters of a line not yet terminated."""
        return len(self._buf)


@dataclass(frozen=True, slots=True)
class Reply:
    """One parsed line from an amplifier.

    Attributes:
        kind: ``"position"``, ``"status"``, ``"loop"``, ``"identity"``, ``"version"``, ``"error"``,
            ``"refused"`` (an NV40 ``ErrorCode``: ``word`` its code) or ``"other"`` (a well-formed
            reply to something the driver does not ask).
        channel: the channel it names, None where the dialect names none.
        value: the number it carries (position µm / V, version, loop 0/1), NaN if none.
        word: the status word, or the error bits for ``channel`` (NV40: see ``words``).
        words: an NV40 ``ERROR`` line's word per channel.
        text: the line as received.
    """

    kind: str
    channel: int | None
    value: float = math.nan
    word: int = 0
    words: tuple[int, ...] = ()
    text: str = ""


def _int(text: str) -> int:
    v = int(text.strip())
    if v < 0:
        raise ValueError(text)
    return v


def _hex(text: str) -> int:
    t = text.strip()
    if not t or t[0] in "+-" or t.lower().startswith("0x"):
        raise ValueError(text)
    return int(t, 16)


def _num(text: str) -> float:
    v = float(text.strip())
    if not math.isfinite(v):
        raise ValueError(text)
    return v


def parse_reply(d: Dialect, line: str) -> Reply | None:
    """Parse one line from the amplifier; None for a line that is not one of the dialect's.

    Fields are comma separated and may carry blanks (MM splits on ``" ,"``).
    """
    text = line.strip()
    if not text:
        return None
    if d.identify_cmd == "" and text.endswith(">") and "," not in text and len(text) > 1:
        return Reply("identity", None, text=text[:-1].strip())
    if d.identify_cmd and BANNER_TAGS[d.model] in text and "," not in text:
        return Reply("identity", None, text=text)
    f = [p.strip() for p in text.split(",")]
    head, rest = f[0], f[1:]
    try:
        if d is NV40 and head == REFUSAL_TAG:
            return Reply("refused", None, word=_int(rest[0]), text=text) if len(rest) == 1 else None
        if head == d.error_tag:
            if d is NV40:
                words = tuple(_hex(x) for x in rest)
                return Reply("error", None, words=words, text=text) if words else None
            if len(rest) == 1:
                return Reply("error", None, word=_int(rest[0]), text=text)
            if len(rest) == 2:
                return Reply("error", _int(rest[0]), word=_int(rest[1]), text=text)
            return None
        ch: int | None = None
        if d.channel_first:
            if not rest:
                return None
            ch, rest = _int(rest[0]), rest[1:]
        if len(rest) != 1:
            return None
        if head == d.position_cmd:
            return Reply("position", ch, value=_num(rest[0]), text=text)
        if head == d.status_reply:
            return Reply("status", ch, word=_int(rest[0]), text=text)
        if head == d.loop_cmd:
            v = _int(rest[0])
            return Reply("loop", ch, value=float(v), text=text) if v in (0, 1) else None
        if d.identify_cmd and head == d.identify_cmd:
            return Reply("version", ch, value=_num(rest[0]), text=text)
        if head.isalpha() and head.islower():
            return Reply("other", ch, text=text)
    except ValueError:
        return None
    return None


def error_bits(d: Dialect, r: Reply, channel: int) -> int | None:
    """The error bits an ``error`` reply gives ``channel``, or None if it says nothing of it."""
    if d is NV40:
        return r.words[channel] if channel < len(r.words) else None
    if r.channel is None or d is DV30:
        return r.word
    return r.word if r.channel == channel else None


def describe_errors(d: Dialect, bits: int) -> str:
    """``"0x2000 overflow (OVL): ..."`` for each set bit; unknown bits by value."""
    parts, known = [], 0
    for flag in d.errors:
        if bits & flag.bit:
            known |= flag.bit
            parts.append(f"{flag.name} ({flag.text})")
    if bits & ~known:
        parts.append(f"unknown error bits 0x{bits & ~known:X}")
    return f"error 0x{bits:04X}: " + ", ".join(parts)


# -- device side: commands in, replies out (the twin) ------------------------------------------

@dataclass(frozen=True, slots=True)
class Command:
    """One command line received by an amplifier.

    Attributes:
        name: the command (``""`` for the NV40's empty command).
        channel: the channel it names (None where the dialect names none, or none given).
        args: the values after the channel.
    """

    name: str
    channel: int | None
    args: tuple[str, ...]


def parse_command(d: Dialect, line: str) -> Command | None:
    """Parse one command line; None for a line without a valid channel where one is needed."""
    f = [p.strip() for p in line.strip().split(",")]
    name, rest = f[0], f[1:]
    if not name:
        return Command("", None, ()) if not rest else None
    ch: int | None = None
    if d.channel_first:
        if not rest:
            return Command(name, None, ())
        try:
            ch = _int(rest[0])
        except ValueError:
            return None
        rest = rest[1:]
    return Command(name, ch, tuple(rest))


def reply(d: Dialect, name: str, channel: int | None, value: str) -> bytes:
    """An echo-style reply ``name[,<ch>],value`` with the dialect's line end."""
    fields = [name] + ([str(channel)] if d.channel_first and channel is not None else []) + [value]
    return ",".join(fields).encode("ascii") + d.reply_end


def status_reply(d: Dialect, channel: int, word: int) -> bytes:
    """``STATUS,<ch>,<w>`` (NV40) or ``stat[,<ch>],<w>``."""
    return reply(d, d.status_reply, channel, str(word))


#: the NV40's reply to a command it refuses, ``ErrorCode,<n>`` (psj-lib ``nv_family_device.py``:
#: ``_handle_error`` and ``ERROR_MAP``, decimal ``int(...)``): its codes, what psj-lib names them
REFUSAL_TAG = "ErrorCode"
REFUSALS = {11: "unknown command", 15: "unknown channel", 16: "unknown channel", 17: "parameter missing",
            18: "admissible parameter range exceeded", 25: "actuator not connected"}


def refusal_line(code: int) -> bytes:
    """``ErrorCode,<code>`` with the NV40's line end."""
    return f"{REFUSAL_TAG},{code}".encode("ascii") + NV40.reply_end


def error_line(d: Dialect, channel: int, words: tuple[int, ...]) -> bytes:
    """The error line: ``ERROR,<w0>,<w1>,<w2>`` (NV40, every channel, hexadecimal), ``?ERR,<bits>`` (30DV),
    ``?ERR,<ch>,<bits>`` (d-Drive), both decimal."""
    if d is NV40:
        return (",".join([d.error_tag, *(f"{w:04X}" for w in words)])).encode("ascii") + d.reply_end
    return reply(d, d.error_tag, channel, str(words[channel]))


def quantise(value: float, span: float, bits: int) -> float:
    """``value`` on a grid of ``span / 2**bits`` (no grid for ``bits`` 0)."""
    if bits <= 0:
        return value
    q = span / (1 << bits)
    return round(value / q) * q
