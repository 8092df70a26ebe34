"""Device side of a piezosystem jena amplifier (NV 40/3 CLE, 30DV50/300, d-Drive) and its stage.

Two endpoints, as the KWR75's twin (docs/architecture.md, "Twins at the wire"): ``endpoint="pipe"`` (lockstep)
makes an in-process ``sim_devices.transports.byte_pipe`` whose host end ``client()`` hands the driver;
``endpoint="pty"`` (real time) makes a raw pty whose slave ``port_path`` the driver opens with
pyserial. The twin has no clock or thread: ``advance_to(t_s)`` moves its time (the stage, the
30DV's 500 ms buffer) and answers the commands that arrived (``service()``, also callable on its
own). It shares only ``drivers.piezojena.protocol`` with the driver.

The world uses, every step: ``advance_to(t_s)``, then ``target_m`` (where the amplifier drives
the stage: the set value plus the analog modulation input ``modulation_V``, clamped to the
stroke), then writes ``position_m`` (the stage's measured position, from its plant). Standing
alone (nobody writes ``position_m``), ``advance_to`` moves the stage itself with the plant
defaults of ``sim_devices.plants.piezo`` (300 Hz, damping 0.7, 1 mm/s slew).

Decisions taken here:

* Power-up: closed loop (where the actuator can), set value 0 µm, NV40 remote control off on
  every channel, 30DV/d-Drive modulation input off. Assumed: the real amplifiers power up in the
  loop mode stored from before; 0 µm is where the world's stage starts.
* A loop change (``cloop``/``cl``) converts the set value into the new unit so the target stays
  where it is (assumed bumpless); from then ``set`` and the readback use that unit.
* NV40 remote gating: a ``set`` on a channel without ``setk,<ch>,1`` is ignored and the status
  word's remote bit (0x0080) stays clear; that bit is how the error shows (docs/protocols.md 5.2 names
  none on the wire: MM's "First switch remote control to on" is its own message).
* NV40 errors: each change of the error words (to none included) is reported once, by an
  ``ERROR,<w0>,<w1>,<w2>`` line in place of the reply to the next query (MM reads ERROR where the
  reply should be and asks again). 30DV and d-Drive: an unsolicited ``?ERR`` line at each change,
  between whole replies (``?ERR,<bits>``, d-Drive ``?ERR,<ch>,<bits>``).
* Modulation input: 0..10 V adds 0..travel in closed loop and 0..(voltage span) in open loop
  (assumed: piezosystem jena's MOD input; nipiezojenapy drives an NV40/3CLE with 0-10 V). The
  NV40 always adds it; the 30DV/d-Drive only after ``modon,1``. In closed loop a sum outside
  [0, travel] saturates the loop: OVL above, UDL below.
* Readback: closed loop the stage's ``position_m`` (µm), open loop the actuator voltage (the
  clamped set plus modulation, V), 20-bit quantised on the 30DV/d-Drive (span / 2**20), printed
  with three decimals. Only the 30DV buffers it (refreshed every 500 ms of twin time, at a phase
  drawn from ``seed``); the NV40 and d-Drive answer with the value at the query (their rates were
  not found, docs/protocols.md 5.5). Channels other than ``channel`` read back their target.
* ``sim_unplug``: status loses the plugged/ready bit (and closed loop), the NV40 reports 0x0001,
  the d-Drive 32768 (not ready, assumed); the actuator gets no voltage, so the target becomes its
  0 V position. The 30DV and d-Drive ignore unknown commands and bad values (d-Drive: "no response
  even with invalid input"); the NV40 answers them ``ErrorCode,<n>`` and XON, psj-lib's NV-family
  refusal, with the codes ``sim_devices.twins.piezojena.refusals`` decides. The 30DV prints a
  firmware line at power-up (5.4).
* XON (docs/protocols.md 5.4, psj-lib): every answer to a command ends with XON after its line end;
  each command the twin acts on without a text reply (``set``, ``setk``, ``cloop``/``cl`` with a
  value, ``modon``/``sr``/``setf`` with a value) is acknowledged by a bare XON, also when the
  value was ignored (a channel without remote control: assumed, the amplifier took the line).
  Unsolicited ``?ERR`` lines carry no XON: they answer no command. Ignored lines get nothing.
* Banners (5.2, 5.4): the reply to an empty line is ``NV403CLE>`` (NV40; psj-lib tells it from a
  plain NV 40/3 by this text, MM reads whatever comes before ``>``), ``DSM V<version>`` (d-Drive)
  or ``AP V<version>`` (30DV); the rest of the d-Drive and 30DV text is assumed. The 30DV's
  power-up firmware line is the same text (assumed: the manual gives no wording).
* A bare ``stat`` on the d-Drive lists every channel fitted, ``stat,<ch>,<word>`` each, lines
  joined by CR LF so that a reader splitting at LF (psj-lib) finds each, one XON after the last.
* ``setf,[<ch>,]1`` switches the channel's values to scientific notation (``%.6e``, the digits
  assumed), ``setf,..,0`` back to three decimals (5.6); psj-lib sends ``setf,<ch>,1`` at connect.
* NV40 ``ERROR`` (psj-lib's error query, no channel): the error words of every channel now, in
  hexadecimal, and the pending report with it.
* Per world step (10 kHz in seed 003) ``service`` feeds the line splitter only when bytes came
  and ``advance_to`` refreshes only a buffering (30DV) readback: the same answers.
"""
from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass

from drivers.piezojena import protocol as p
from sim_devices.plants.piezo import STAGE_BANDWIDTH_HZ, STAGE_DAMPING_RATIO, STAGE_MAX_SPEED_MPS
from sim_devices.transports.serial_end import SerialEnd, SerialTwin
from sim_devices.twins.piezojena.controls import TwinControls
from sim_devices.twins.piezojena.refusals import nv40_refusal
from sim_devices.twins.piezojena.refusals import number as _number

PIPE_PORT_NAME = "pipe:piezojena"
#: the standing-alone stage model's integration step, s
STAGE_STEP_S = 1e-4
#: full scale of the modulation input, V
MODULATION_FULL_SCALE_V = 10.0
#: what the twin answers to ``rgver`` and ``ktemp`` and prints at power-up
RGVER = 3
KTEMP_C = 25.0
NV40_NAME = "NV403CLE"
BANNER_30DV = f"30DV50/300 AP V{RGVER}.00 (twin)"
BANNER_DDRIVE = f"d-Drive DSM V{RGVER}.00 (twin)"
SIM_COMMAND_LOG_LEN = 64


@dataclass
class _Channel:
    """One amplifier channel: loop, set value (µm closed loop, V open loop), flags."""

    closed: bool
    set_value: float = 0.0
    remote: bool = False
    modon: bool = False
    plugged: bool = True
    forced: int = 0
    reported: int = 0
    sr_V_per_ms: float = 0.0
    sci: bool = False


class PiezoJenaTwin(TwinControls, SerialTwin):
    """A piezosystem jena amplifier and its stage on a pty or a byte pipe."""

    def __init__(self, model: str = "nv40", *, channels: int = 3, travel_m: float = 200e-6, endpoint: str = "pipe",
                 seed: int = 0, channel: int = 0, voltage_min_V: float = -20.0, voltage_max_V: float = 130.0,
                 closed_loop_capable: bool = True) -> None:
        """Configure the twin; ``open()`` creates the pipe or the pty (a power-up).

        Args:
            model: ``"nv40"``, ``"30dv"`` or ``"ddrive"`` (``drivers.piezojena.protocol.DIALECTS``).
            channels: channels fitted (nv40 1..3, ddrive 1..6; a 30DV has one whatever is given).
            travel_m: the stage's closed-loop travel, m.
            endpoint: ``"pipe"`` (lockstep, ``client()``) or ``"pty"`` (real time, ``port_path``).
            seed: picks the phase of the 30DV's 500 ms buffer refresh.
            channel: the channel whose stage the world drives (``target_m``, ``position_m``).
            voltage_min_V, voltage_max_V: the actuator's voltage limits, V.
            closed_loop_capable: the actuator has a measuring system (False: open-loop only).

        Raises:
            ValueError: naming the argument out of range.
        """
        self._d = p.dialect(model)
        n = 1 if model == "30dv" else channels
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= self._d.channels:
            raise ValueError(f"channels = {channels!r}: expected 1..{self._d.channels} for a {model}")
        if isinstance(channel, bool) or not isinstance(channel, int) or not 0 <= channel < n:
            raise ValueError(f"channel = {channel!r}: expected 0..{n - 1} (the channels fitted)")
        if not (isinstance(travel_m, (int, float)) and math.isfinite(travel_m) and 0 < travel_m <= 0.01):
            raise ValueError(f"travel_m = {travel_m!r}: expected a travel in (0, 0.01] m")
        if not (math.isfinite(voltage_min_V) and math.isfinite(voltage_max_V) and voltage_min_V < voltage_max_V):
            raise ValueError(f"voltage_max_V = {voltage_max_V!r}: expected finite limits with voltage_min_V = "
                             f"{voltage_min_V!r} below it")
        self._port = SerialEnd(endpoint, PIPE_PORT_NAME, "PiezoJenaTwin", "PiezoJenaDevice.from_url")
        self.model = model
        self.endpoint = endpoint
        self.travel_m = float(travel_m)
        self.voltage_min_V = float(voltage_min_V)
        self.voltage_max_V = float(voltage_max_V)
        self.closed_loop_capable = bool(closed_loop_capable)
        self.channel = channel
        self._n = n
        self._span_V = self.voltage_max_V - self.voltage_min_V
        self.mess_phase_s = random.Random(seed).random() * p.MESS_REFRESH_30DV_S if self._d.mess_refresh_s else 0.0
        self._silent = False
        self._modulation_V = 0.0
        self.sim_commands: deque[str] = deque(maxlen=SIM_COMMAND_LOG_LEN)
        self.sim_bytes_received = 0
        self.sim_bytes_sent = 0
        self.sim_overrun_bytes = 0
        self._power_up()

    # -- lifecycle ---------------------------------------------------------------------------
    def _power_up(self) -> None:
        sr = STAGE_MAX_SPEED_MPS / (1e3 * self.travel_m / self._span_V)  # the plant's slew as V/ms
        self._ch = [_Channel(closed=self.closed_loop_capable, sr_V_per_ms=sr) for _ in range(self._n)]
        self._lines = p.LineSplitter(keep_empty=True, split_lf=False)
        self._nv40_pending = False
        self._silent = False
        self._t = 0.0
        self._x = self._v = 0.0
        self._sp = self.target_m
        self._external = False
        self._mess = self._readback(self.channel)
        self._next_refresh_s = self.mess_phase_s if self.mess_phase_s > 0 else p.MESS_REFRESH_30DV_S

    def open(self) -> None:
        """Create the pipe or the pty: a power-up (the 30DV prints its firmware line).

        Raises:
            RuntimeError: the twin is already open.
            OSError: no pty can be created.
        """
        self._port.open()
        self._power_up()
        if self._d is p.DV30:
            self._write(BANNER_30DV.encode("ascii") + self._d.reply_end + p.ACK)

    def close(self) -> None:
        """Close the pty, or the twin's end of the pipe; calling it again does nothing."""
        self._port.close()

    # -- the stage, for the world ------------------------------------------------------------
    @property
    def t_s(self) -> float:
        """The twin's time, s (the last ``advance_to``)."""
        return self._t

    @property
    def modulation_V(self) -> float:
        """The analog modulation input, V (0..10 V full scale)."""
        return self._modulation_V

    @modulation_V.setter
    def modulation_V(self, value: float) -> None:
        v = float(value)
        if not math.isfinite(v):
            raise ValueError(f"modulation_V = {value!r}: expected a finite voltage")
        self._modulation_V = v

    def _unclamped(self, c: int) -> float:
        """The channel's set value plus modulation, in its loop's unit (µm or V), before clamping."""
        ch = self._ch[c]
        mod = 0.0
        if c == self.channel and (self._d is p.NV40 or ch.modon):
            frac = self._modulation_V / MODULATION_FULL_SCALE_V
            mod = frac * (self.travel_m * 1e6 if ch.closed else self._span_V)
        return ch.set_value + mod

    def _target(self, c: int) -> float:
        ch = self._ch[c]
        if not ch.plugged:
            return self._volts_to_m(0.0)
        if ch.closed:
            return min(max(self._unclamped(c) * 1e-6, 0.0), self.travel_m)
        return self._volts_to_m(min(max(self._unclamped(c), self.voltage_min_V), self.voltage_max_V))

    @property
    def target_m(self) -> float:
        """Where the amplifier drives the stage now, m (set value plus modulation, clamped to the stroke)."""
        return self._target(self.channel)

    @property
    def position_m(self) -> float:
        """The stage's measured position, m (the world writes it; standing alone the twin moves it)."""
        return self._x

    @position_m.setter
    def position_m(self, value: float) -> None:
        v = float(value)
        if not math.isfinite(v):
            raise ValueError(f"position_m = {value!r}: expected a finite position in m")
        self._external = True  # from now on the world's plant moves the stage, not the twin's model
        self._x = v

    @property
    def closed_loop(self) -> bool:
        """The stage channel is in closed loop."""
        return self._ch[self.channel].closed

    @property
    def remote(self) -> bool:
        """The stage channel is under remote control (NV40; always True elsewhere)."""
        return self._ch[self.channel].remote or self._d is not p.NV40

    @property
    def error_bits(self) -> int:
        """The stage channel's error word now."""
        return self._bits(self.channel)

    def advance_to(self, t_s: float) -> None:
        """Move the twin's time to ``t_s``: the stage (standing alone), the 30DV buffer, then ``service()``.

        Raises:
            ValueError: a time before the twin's own.
            RuntimeError: the twin is not open.
        """
        if not t_s >= self._t - 1e-12:
            raise ValueError(f"t_s = {t_s!r}: expected a time at or after the twin's t = {self._t!r} s")
        t = self._t
        while not self._external and t < t_s - 1e-12:
            h = min(STAGE_STEP_S, t_s - t)
            t += h
            self._step_stage(h)
            self._refresh_mess(t)
        if t_s > self._t:  # max(self._t, t_s), without the call
            self._t = t_s
        if self._d.mess_refresh_s:  # only the 30DV buffers its readback
            self._refresh_mess(self._t)  # with the world's position_m: the one it wrote last
        self.service()

    def _refresh_mess(self, t: float) -> None:
        """The 30DV's buffer takes the readback at each refresh time up to ``t``."""
        period = self._d.mess_refresh_s
        while period and t >= self._next_refresh_s - 1e-12:
            self._mess = self._readback(self.channel)
            self._next_refresh_s += period

    def _step_stage(self, h: float) -> None:
        """Semi-implicit Euler of the slew-limited second-order stage (``plants_piezo`` defaults)."""
        w = 2.0 * math.pi * STAGE_BANDWIDTH_HZ
        ch = self._ch[self.channel]
        dmax = ch.sr_V_per_ms * 1e3 * self.travel_m / self._span_V * h
        self._sp += min(max(self.target_m - self._sp, -dmax), dmax)
        self._v += h * (w * w * (self._sp - self._x) - 2.0 * STAGE_DAMPING_RATIO * w * self._v)
        self._x += h * self._v

    # -- the amplifier -----------------------------------------------------------------------
    def service(self) -> None:
        """Read the commands the driver wrote and answer the complete ones; never blocks.

        Raises:
            RuntimeError: the twin is not open.
        """
        self._check_open()
        data = self._receive()
        for line in self._lines.feed(data) if data else ():  # most steps nothing came
            self.sim_commands.append(line)
            if not self._silent:
                cmd = p.parse_command(self._d, line)
                code = nv40_refusal(cmd, self._n) if self._d is p.NV40 else 0
                if code:
                    self._write(p.refusal_line(code) + p.ACK)  # in place of the reply: no pending ERROR line
                elif cmd is not None:
                    self._execute(cmd)
                    self._report_errors()
        self._report_errors()

    def _execute(self, cmd: p.Command) -> None:
        d = self._d
        if cmd.name == "":
            banner = NV40_NAME + ">" if d is p.NV40 else BANNER_30DV if d is p.DV30 else BANNER_DDRIVE
            self._answer(banner.encode("ascii") + d.reply_end)
            return
        if d is p.NV40 and cmd.name == d.error_tag and cmd.channel is None:
            self._nv40_pending = False
            self._answer(p.error_line(d, 0, tuple(self._bits(i) for i in range(self._n)) + (0,) * (3 - self._n)))
            return
        if d is p.DDRIVE and cmd.name == d.status_cmd and cmd.channel is None:
            lines = [p.status_reply(d, i, self._status(i))[:-len(d.reply_end)] for i in range(self._n)]
            self._answer(b"\r\n".join(lines) + b"\r\n")
            return
        c = 0 if not d.channel_first else cmd.channel
        if c is None or not 0 <= c < self._n:
            return
        ch, args, name = self._ch[c], cmd.args, cmd.name
        if name == "set" and len(args) == 1:
            v = _number(args[0])
            if v is not None and (ch.remote or d is not p.NV40) and ch.plugged:
                ch.set_value = v
            self._ack()
        elif name == d.remote_cmd and d.remote_cmd and len(args) == 1 and args[0] in ("0", "1"):
            ch.remote = args[0] == "1"
            self._ack()
        elif name == d.loop_cmd and len(args) == 1 and args[0] in ("0", "1"):
            self._set_loop(c, args[0] == "1")
            self._ack()
        elif name == d.loop_cmd and not args:
            self._answer(p.reply(d, name, c, "1" if ch.closed else "0"))
        elif name == d.position_cmd and not args:
            v = self._mess if d.mess_refresh_s and c == self.channel else self._readback(c)
            self._answer(p.reply(d, name, c, f"{v:.6e}" if ch.sci else p.format_value(v)))
        elif name == "setf" and d is not p.NV40 and len(args) == 1 and args[0] in ("0", "1"):
            ch.sci = args[0] == "1"
            self._ack()
        elif name == d.status_cmd and not args:
            self._answer(p.status_reply(d, c, self._status(c)))
        elif name == "rgver" and not args and d is not p.NV40:
            self._answer(p.reply(d, name, c, str(RGVER)))
        elif name == "ktemp" and not args and d is not p.NV40:
            self._answer(p.reply(d, name, c, p.format_value(KTEMP_C)))
        elif name == "sr" and d is not p.NV40:
            if args and (v := _number(args[0])) is not None and 2e-7 <= v <= 500.0:
                ch.sr_V_per_ms = v
                self._ack()
            elif not args:
                self._answer(p.reply(d, name, c, p.format_value(ch.sr_V_per_ms)))
        elif name == "modon" and d is not p.NV40:
            if len(args) == 1 and args[0] in ("0", "1"):
                ch.modon = args[0] == "1"
                self._ack()
            elif not args:
                self._answer(p.reply(d, name, c, "1" if ch.modon else "0"))

    def _set_loop(self, c: int, closed: bool) -> None:
        ch = self._ch[c]
        closed = closed and ch.plugged and self.closed_loop_capable
        if closed == ch.closed:
            return
        if ch.closed:  # the set value alone (no modulation) as m, clamped as the loop clamps it
            m = min(max(ch.set_value * 1e-6, 0.0), self.travel_m)
        else:
            m = self._volts_to_m(min(max(ch.set_value, self.voltage_min_V), self.voltage_max_V))
        ch.closed = closed
        ch.set_value = m * 1e6 if closed else self.voltage_min_V + m / self.travel_m * self._span_V

    def _volts_to_m(self, v: float) -> float:
        return (v - self.voltage_min_V) / self._span_V * self.travel_m

    def _readback(self, c: int) -> float:
        """What the position query reads now: µm (closed loop) or V (open loop), quantised."""
        ch, d = self._ch[c], self._d
        if not ch.plugged:
            return 0.0
        m = self._x if c == self.channel else self._target(c)
        if ch.closed:
            return p.quantise(m * 1e6, self.travel_m * 1e6, d.readback_bits)
        v = self.voltage_min_V + self._target(c) / self.travel_m * self._span_V
        return p.quantise(v, self._span_V, d.readback_bits)

    def _status(self, c: int) -> int:
        ch, d = self._ch[c], self._d
        word = 0
        if ch.plugged:
            if d is p.NV40:
                word = 0x0001 | 0x0002 | 0x0004 | d.st_ready | (d.st_sensor if self.closed_loop_capable else 0)
            else:  # plugged, capacitive sensor (bits 2,1 = 10) or open-loop system, piezo voltage on
                word = d.st_ready | 0x0040 | (0x0004 if self.closed_loop_capable else d.st_open_loop_system)
            word |= d.st_closed_loop if ch.closed else 0
        if d.st_remote and ch.remote:
            word |= d.st_remote
        return word

    def _bits(self, c: int) -> int:
        ch, d = self._ch[c], self._d
        bits = ch.forced
        if not ch.plugged:
            return bits | d.unplugged
        if ch.closed:
            u = self._unclamped(c) * 1e-6
            bits |= d.ovl if u > self.travel_m else d.udl if u < 0.0 else 0
        return bits

    def _report_errors(self) -> None:
        """Report each change of the error words (NV40: on the next query; else unsolicited)."""
        if self._silent:
            return
        for c, ch in enumerate(self._ch):
            bits = self._bits(c)
            if bits == ch.reported:
                continue
            ch.reported = bits
            if self._d is p.NV40:
                self._nv40_pending = True
            else:
                self._write(p.error_line(self._d, c, tuple(self._bits(i) for i in range(self._n))))

    def _answer(self, line: bytes) -> None:
        """A text answer to a command, ended by XON (an NV40's pending ERROR line in its place)."""
        if self._nv40_pending:
            self._nv40_pending = False
            words = tuple(self._ch[i].reported for i in range(self._n)) + (0,) * (3 - self._n)
            line = p.error_line(self._d, self.channel, words)
        self._write(line + p.ACK)

    def _ack(self) -> None:
        """The bare XON that acknowledges a command without a text reply."""
        self._write(p.ACK)

    # -- internals ---------------------------------------------------------------------------
    def _receive(self) -> bytes:
        data = self._port.receive()
        self.sim_bytes_received += len(data)
        return data

    def _write(self, data: bytes) -> None:
        n = self._port.write(data)
        self.sim_bytes_sent += n
        self.sim_overrun_bytes += len(data) - n

    def _check_open(self) -> None:
        self._port.check_open()
