"""A piezosystem jena amplifier (NV 40/3 CLE, 30DV50/300, d-Drive) as a rig device (``kind = "piezojena"``).

One channel of the amplifier drives one stage axis: ``position`` in m is both its state (the
amplifier's readback) and its command (the silent ``set``). The serial path is for set-up,
status and slow moves (docs/architecture.md: the 10 kHz path of seed 003 is the analog modulation
input through a DAQ). The command sets are ``drivers.piezojena.protocol``; this module does the
I/O, without ever blocking inside a tick: ``read`` takes the complete lines that arrived, then
sends the next position query (at most one outstanding) and, every ``status_every_s``, a status
query; ``write`` sends ``set``.

Decisions taken here:

* Open loop: the command is still m, mapped linearly to V over [voltage_min_V, voltage_max_V]
  for [0, travel_m] (MM converts V and µm linearly between the limits, docs/protocols.md 5.2); the
  readback (V) is mapped back the same way.
* A target outside [0, travel_m] is a ``ValueError`` and nothing is sent: the supervisor clamps
  before; the device is the last guard.
* The URL's ``model`` option names the amplifier on that port. It replaces the default model of
  settings that do not name one (so ``hil probe serial:///dev/ttyUSB0?model=30dv`` works); a URL
  and settings that name different models are a ``ValueError``. Assumed (no source): the config
  can then say the model either way.
* The XON that ends each answer (and alone acknowledges ``set``, ``cl``, ``setk``) is dropped by
  the splitter; a banner (``AP V...``, ``DSM V...``) is an identity line, kept as ``device``.
* Lines that do not parse are counted (``garbage_lines``) and dropped, not a problem: a line
  error loses at most one reply, and a lost reply is found by the reply timeout (and the query
  it belonged to is dropped at once, since the amplifiers answer in order). Replies beyond those
  asked for (an answer thought lost) are still taken.
* An NV40 ``ERROR`` line stands in for the reply to the oldest outstanding query; that query is
  sent again (as MM does), at most ``MAX_TRIES`` times. Its word for this channel replaces the
  error bits; the 30DV's and d-Drive's unsolicited ``?ERR`` lines do the same whenever they come.
  The error bits stay until a later error line changes them (the NV40's twin reports each change,
  the return to no error included: assumed, the manual was not found, docs/protocols.md 5.5).
* An NV40 ``ErrorCode,<n>`` line (its refusal of a command) answers the oldest outstanding
  query, which is dropped and not sent again (the same bytes would be refused again). At bring-up
  it fails ``activate`` naming the query and the code; in operation it is counted
  (``refused_commands``, ``last_refusal``), not a problem: the query is asked again at its next
  time, and a position that never comes is a reading that is never fresh.
* ``problem`` names every cause at once, joined by "; ": error bits (OVL, UDL, ...), a status
  word without the actuator ready/plugged bit, closed loop lost, NV40 remote control off, and a
  silent amplifier (no reply to a query within ``reply_timeout_s`` of ``now_s``). ``obeys`` is
  False only while the amplifier is silent: an overloaded stage is backed off through normal
  position commands, which need a listening amplifier. While silent the oldest query is retried
  once per ``reply_timeout_s``; any reply ends the silence.
* Bring-up waits are counted in ``wait_cycle()`` calls, ``reply_timeout_s / period_s`` per
  reply (``period_s``: the rig's loop period), never in wall-clock time, so a lockstep bring-up
  is deterministic; nothing waits without a bound.
* ``modulation_input`` (30DV, d-Drive) sends ``modon,1`` at bring-up: their MOD input adds to the
  set value only after it (docs/protocols.md 5.4), and a rig that commands the stage through a DAQ on
  that input would otherwise not move. Off, nothing is sent: a front-panel choice stays.
* ``deactivate`` leaves the stage where it is: a piezo under its amplifier holds the last set
  value (closed loop stays on); the NV40 gets remote control off (``setk,<ch>,0``).
* The line itself (the output queue that never blocks, the splitter, the queries in order) is
  ``drivers.piezojena.link``; this module gives the replies their meaning.
* The port is polled at most every ``poll_every_s`` (``read`` between two polls returns the last
  reading, not fresh): a serial line for set-up and status gains nothing from being read at a
  10 kHz loop's rate, and each poll costs the loop a system call or two. ``poll_every_s = 0``
  (the default) derives it from the line: one byte's time at the dialect's rate, but at least
  ``MIN_POLL_S`` (1 ms: the issue's bound of 1 kHz; a byte at 19200 baud takes 0.52 ms, at
  115200 baud 87 µs, so a poll finds at most a few bytes more than a per-tick one would, and a
  reply is seen at most 1 ms later). A rig whose period is longer polls every tick, as before.
"""
from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import serial

from drivers.base import Device, Reading, WaitCycle, check_settings, setting
from drivers.errors import DeviceError, DeviceStateError, DeviceTimeoutError, TransportError
from drivers.piezojena import protocol as p
from drivers.piezojena.link import URL_FORMS, Link, parse_url
from drivers.transport import open_serial

__all__ = ["PiezoJenaDevice", "URL_FORMS", "parse_url"]

#: the model the settings name when none is configured
DEFAULT_MODEL = "nv40"
#: an NV40 query answered with ERROR is sent again at most this often
MAX_TRIES = 3
#: the shortest derived poll interval of the port, s (at most 1 kHz)
MIN_POLL_S = 1.0e-3
_MODELS = tuple(p.DIALECTS)


class PiezoJenaDevice(Device):
    """One channel of a piezosystem jena amplifier on a serial port (position in m, both ways)."""

    kind: ClassVar[str] = "piezojena"
    title: ClassVar[str] = "piezosystem jena piezo amplifier"
    url_schemes: ClassVar[tuple[str, ...]] = ("serial", "")  # "": a bare device path
    url_forms: ClassVar[tuple[str, ...]] = tuple(f"serial:///dev/ttyUSB0?model={m}" for m in _MODELS)
    state_interfaces: ClassVar[tuple[str, ...]] = ("position",)
    command_interfaces: ClassVar[tuple[str, ...]] = ("position",)

    @dataclass(frozen=True)
    class Settings:
        """Config keys of a piezosystem jena amplifier channel (``[devices.<name>]``).

        Decisions taken here: ``travel_m`` defaults to seed 003's PXY D12 (200 µm; the stage's
        datasheet was not found, docs/protocols.md 5.1); the voltage limits to MM's defaults (-20 and
        130 V, 5.2); ``reply_timeout_s`` to MM's answer timeout (0.5 s, 5.2).
        """

        model: str = setting(DEFAULT_MODEL, choices=_MODELS, doc="the amplifier: nv40 (NV 40/3 CLE), 30dv "
                             "(30DV50/300), ddrive (d-Drive)")
        channel: int = setting(0, lo=0, hi=5, doc="the channel on the wire: nv40 0..2, ddrive 0..5, ignored for 30dv")
        closed_loop: bool = setting(True, doc="closed loop (set in µm); open loop: m mapped linearly to V")
        modulation_input: bool = setting(False, doc="30dv/ddrive: switch the analog MOD input on at bring-up "
                                         "(modon,1; the nv40 always adds it); false leaves it as it is")
        travel_m: float = setting(200e-6, unit="m", lo=1e-6, hi=0.01, doc="the stage's closed-loop travel")
        voltage_min_V: float = setting(-20.0, unit="V", lo=-1000.0, hi=1000.0, doc="the lowest actuator voltage")
        voltage_max_V: float = setting(130.0, unit="V", lo=-1000.0, hi=1000.0, doc="the highest actuator voltage")
        reply_timeout_s: float = setting(0.5, unit="s", lo=0.01, hi=10.0, doc="a query unanswered this long: silent")
        status_every_s: float = setting(0.1, unit="s", lo=0.001, hi=60.0, doc="how often stat is polled in operation")
        position_every_s: float = setting(0.0, unit="s", lo=0.0, hi=60.0, doc="the shortest time between two "
                                          "position queries (0: as soon as the last is answered); an amplifier beside "
                                          "a fast DAQ, there for set-up and status, needs no position at the loop's rate")
        poll_every_s: float = setting(0.0, unit="s", lo=0.0, hi=1.0, doc="the shortest time between two polls of "
                                      "the port (0: derived from the line, one byte's time but at least 1 ms)")
        period_s: float = setting(0.001, unit="s", lo=1e-4, hi=1.0, doc="the rig's loop period: bring-up waits "
                                  "count reply_timeout_s / period_s wait cycles")

        def __post_init__(self) -> None:
            check_settings(self)
            n = p.DIALECTS[self.model].channels
            if isinstance(self.channel, bool) or not isinstance(self.channel, int):
                raise ValueError(f"channel = {self.channel!r}: expected an integer channel")
            if self.model != "30dv" and not 0 <= self.channel < n:
                raise ValueError(f"channel = {self.channel!r}: expected 0..{n - 1} for a {self.model} "
                                 f"(its channels 1-{n} are 0-{n - 1} on the wire)")
            for key in ("closed_loop", "modulation_input"):
                if not isinstance(getattr(self, key), bool):
                    raise ValueError(f"{key} = {getattr(self, key)!r}: expected true or false")
            if not self.voltage_min_V < self.voltage_max_V:
                raise ValueError(f"voltage_max_V = {self.voltage_max_V!r}: expected more than voltage_min_V = "
                                 f"{self.voltage_min_V!r} V")

    def __init__(self, name: str, port: Any, settings: Any = None) -> None:
        """Wrap an opened port (pyserial, a twin's pty or its in-process pipe); nothing is sent yet.

        Args:
            name: The device's name in the rig.
            port: pyserial-like (``in_waiting``, ``read``, ``write``, ``close``), reads not blocking;
                owned from now on.
            settings: ``PiezoJenaDevice.Settings``.
        """
        super().__init__(name, settings)
        s = self.settings
        self._d = p.dialect(s.model)
        self._ch = 0 if s.model == "30dv" else s.channel
        self._port = port
        self._link = Link(port, name)
        self._asked = self._link.asked
        self._send = self._link.send
        self._got: dict[str, int] = {}
        self._last: dict[str, p.Reply] = {}
        self._errors = 0
        self._status: int | None = None
        self._position_m = math.nan
        self._fresh = False
        self._silent_since: float | None = None
        self._next_status_s: float | None = None
        self._query_every_s = self.settings.position_every_s
        self._next_query_s = -math.inf
        self._wait_cycles = max(1, math.ceil(s.reply_timeout_s / s.period_s))
        self._poll_s = self.poll_interval_s(s)
        self._next_poll_s = -math.inf
        self._between: Reading | None = None  # the last reading, not fresh: what a tick between polls returns
        self._identity = {"kind": self.kind, "model": f"{s.model} ({self._d.title})"}
        if s.model != "30dv":
            self._identity["channel"] = str(s.channel)
        self._identity["loop"] = "closed" if s.closed_loop else "open"
        self._identity["travel"] = f"{s.travel_m * 1e6:g} µm"
        self.garbage_lines = 0
        self.last_garbage = ""
        self.refused_commands = 0
        self.last_refusal = ""
        self._refused: str | None = None  # the kind of the last query refused

    # -- opening -----------------------------------------------------------------------------
    @classmethod
    def from_url(cls, name: str, url: str, settings: Any = None) -> PiezoJenaDevice:
        """Open ``serial:///dev/ttyUSB0?model=nv40`` (or a bare path, or a pyserial URL such as ``loop://`` or
        ``socket://host:port``) through ``drivers.transport.open_serial``, at the dialect's rate, 8N1, XON/XOFF.

        Raises:
            ValueError: a malformed URL, or a URL naming another model than the settings.
            TransportError: the port cannot be opened.
        """
        path, model = parse_url(url)
        s = settings if settings is not None else cls.Settings()
        if model is not None and model != s.model:
            if s.model != DEFAULT_MODEL:
                raise ValueError(f"{name}: URL {url!r} names model {model!r} but the settings say model = "
                                 f"{s.model!r}: expected one model")
            s = dataclasses.replace(s, model=model)
        d = p.dialect(s.model)
        port = open_serial(path, device=name, baudrate=d.baudrate, bytesize=serial.EIGHTBITS, parity=serial.PARITY_NONE,
                           stopbits=serial.STOPBITS_ONE, xonxoff=True, timeout=0, write_timeout=0)
        try:
            return cls(name, port, s)
        except BaseException:
            port.close()
            raise

    @classmethod
    def from_transport(cls, name: str, port: Any, settings: Any = None) -> PiezoJenaDevice:
        """Wrap a twin's lockstep endpoint (a pyserial-compatible in-process pipe)."""
        return cls(name, port, settings)

    @classmethod
    def min_period_s(cls, settings: Any) -> float:
        """The shortest loop period this serial path allows, s.

        One cycle puts a ``set``, a position query and its reply on the line (10 bits per byte at
        the dialect's rate), with the longest value these settings can carry. The status poll
        (every ``status_every_s``) comes on top. On a 30DV the readback is the interface buffer,
        which the amplifier refreshes only every 500 ms: position feedback is 2 Hz whatever the
        period (docs/protocols.md 5.4).
        """
        s = settings if settings is not None else cls.Settings()
        d = p.dialect(s.model)
        values = (s.travel_m * 1e6, s.voltage_min_V, s.voltage_max_V)
        longest = max((p.format_value(v) for v in values), key=len)
        return p.cycle_bytes(d, longest) * p.BITS_PER_BYTE / d.baudrate

    @staticmethod
    def poll_interval_s(settings: Any) -> float:
        """How often the port is polled in operation, s: ``poll_every_s``, or derived from the line."""
        if settings.poll_every_s > 0.0:
            return float(settings.poll_every_s)
        return max(MIN_POLL_S, p.BITS_PER_BYTE / p.dialect(settings.model).baudrate)

    @property
    def bytes_sent(self) -> int:
        """Bytes the port took so far."""
        return self._link.bytes_sent

    @property
    def bytes_received(self) -> int:
        """Bytes read from the port so far."""
        return self._link.bytes_received

    @classmethod
    def position_range_m(cls, settings: Any) -> tuple[float, float]:
        """The positions ``write`` takes: [0, travel_m], m (in open loop too: mapped onto the voltages)."""
        s = settings if settings is not None else cls.Settings()
        return 0.0, s.travel_m

    @property
    def identity(self) -> dict[str, str]:
        """What ``hil probe`` prints (the amplifier's own name or version once activated)."""
        return dict(self._identity)

    @property
    def error_bits(self) -> int:
        """The amplifier's current error bits for this channel (the dialect's word)."""
        return self._errors

    @property
    def status_word(self) -> int | None:
        """The last status word read, None before the first."""
        return self._status

    @property
    def transport(self) -> Any:
        """The port the device reads and writes."""
        return self._port

    # -- the lifecycle -----------------------------------------------------------------------
    def write(self, values: Mapping[str, float]) -> None:
        """Send ``set`` for ``values["position"]`` (m).

        Raises:
            ValueError: an unknown interface, or a target that is not finite or outside [0, travel_m].
            DeviceError: the port cannot be written.
        """
        if "position" in values:
            m = values["position"]
            travel = self.settings.travel_m
            if isinstance(m, bool) or not isinstance(m, numbers.Real) or not (0.0 <= m <= travel):
                raise ValueError(f"{self.name}: position = {m!r} m: expected a target in [0, {travel:g}] m (the "
                                 f"stage's travel; the supervisor clamps before the device, which never sends it)")
        super().write(values)

    def _activate(self, wait_cycle: WaitCycle) -> None:
        d, ch, s = self._d, self._ch, self.settings
        if d.identify_cmd == "":
            self._identity["device"] = self._ask(p.identify_query(d, ch), "identity", wait_cycle).text
        else:
            r = self._ask(p.identify_query(d, ch), "version", wait_cycle)
            self._identity["version"] = f"rgver {r.value:g}"
        if d.remote_cmd:
            self._send(p.remote_command(d, ch, True))
        word = self._ask(p.status_query(d, ch), "status", wait_cycle).word
        if not word & d.st_ready or self._errors & d.unplugged:
            raise DeviceStateError(f"actuator not plugged on channel {ch}: status 0x{word:04X} lacks 0x{d.st_ready:04X}"
                                   + (f"; {p.describe_errors(d, self._errors)}" if self._errors else ""),
                                   device=self.name)
        if s.closed_loop and ((d.st_sensor and not word & d.st_sensor) or word & d.st_open_loop_system):
            raise DeviceStateError(f"closed loop refused: status 0x{word:04X} says the actuator on channel {ch} is "
                                   f"open-loop only (no measuring system)", device=self.name)
        self._send(p.loop_command(d, ch, s.closed_loop))
        if d.loop_cmd == "cloop":
            loop = self._ask(p.loop_query(d, ch), "loop", wait_cycle)
            if bool(loop.value) != s.closed_loop:
                why = "the actuator is open-loop only (no measuring system)" if s.closed_loop else "it stays closed"
                raise DeviceStateError(f"{'closed' if s.closed_loop else 'open'} loop refused: the amplifier reads "
                                       f"back {loop.text!r}: {why}", device=self.name)
        word = self._ask(p.status_query(d, ch), "status", wait_cycle).word
        if bool(word & d.st_closed_loop) != s.closed_loop:
            raise DeviceStateError(f"{'closed' if s.closed_loop else 'open'} loop refused: status 0x{word:04X} "
                                   f"after {p.loop_command(d, ch, s.closed_loop)!r}", device=self.name)
        if d.st_remote and not word & d.st_remote:
            raise DeviceStateError(f"remote control did not turn on: status 0x{word:04X} lacks 0x{d.st_remote:04X}",
                                   device=self.name)
        if s.modulation_input and d is not p.NV40:
            self._send(p.command(d, "modon", ch, "1"))
        self._ask(p.position_query(d, ch), "position", wait_cycle)
        self._asked.clear()  # every bring-up query was answered; operation times its own

    def _read(self, now_s: float) -> Reading:
        if now_s < self._next_poll_s and self._between is not None:
            return self._between
        self._next_poll_s = now_s + self._poll_s - 1e-9  # 1 ns: n periods summed in floating point
        self._fresh = False
        self._pump(now_s)
        s, d, ch = self.settings, self._d, self._ch
        if self._asked and self._asked[0].sent_s is None:
            for a in self._asked:
                a.sent_s = now_s
        head = self._asked[0] if self._asked else None
        if head is not None and head.sent_s is not None and now_s - head.sent_s > s.reply_timeout_s:
            if self._silent_since is None:
                self._silent_since = head.sent_s
            self._asked.clear()  # retried below, once per reply_timeout_s while the silence lasts
        problems = []
        if self._errors:
            problems.append(f"{d.title} channel {ch} reports {p.describe_errors(d, self._errors)}")
        if self._status is not None:
            problems.extend(self._status_problems(self._status))
        if self._silent_since is not None:
            problems.append(f"the amplifier is silent: no reply within reply_timeout_s = {s.reply_timeout_s:g} s "
                            f"to a query sent at t = {self._silent_since:.4f} s")
        if now_s >= self._next_query_s and not self._link.asking("position"):
            self._send(p.position_query(d, ch), "position", now_s)
            self._next_query_s = now_s + self._query_every_s - 1e-9
        if self._next_status_s is None:
            self._next_status_s = now_s + s.status_every_s
        elif now_s >= self._next_status_s and not self._link.asking("status"):
            self._send(p.status_query(d, ch), "status", now_s)
            self._next_status_s = now_s + s.status_every_s
        r = Reading({"position": self._position_m}, fresh=self._fresh, problem="; ".join(problems) or None,
                    obeys=self._silent_since is None)
        self._between = Reading(r.values, fresh=False, problem=r.problem, obeys=r.obeys) if r.fresh else r
        return r

    def _write(self, values: Mapping[str, float]) -> None:
        if "position" in values:
            self._send(p.set_command(self._d, self._ch, self._to_device(float(values["position"]))))

    def _deactivate(self, wait_cycle: WaitCycle) -> list[DeviceError]:
        if self._d.remote_cmd:
            self._send(p.remote_command(self._d, self._ch, False))
        for _ in range(self._wait_cycles):
            if not self._link.tx:
                break
            wait_cycle()
            self._link.flush()
        if self._link.tx:
            return [TransportError(f"{len(self._link.tx)} bytes never left for the amplifier (XOFF held?)", device=self.name)]
        return []

    def _close(self) -> None:
        self._port.close()

    # -- internals ---------------------------------------------------------------------------
    def _to_device(self, m: float) -> float:
        """m -> µm (closed loop) or V (open loop, linear over the voltage limits)."""
        s = self.settings
        if s.closed_loop:
            return m * 1e6
        return s.voltage_min_V + m / s.travel_m * (s.voltage_max_V - s.voltage_min_V)

    def _to_m(self, value: float) -> float:
        """µm (closed loop) or V (open loop) -> m."""
        s = self.settings
        if s.closed_loop:
            return value * 1e-6
        return (value - s.voltage_min_V) / (s.voltage_max_V - s.voltage_min_V) * s.travel_m

    def _status_problems(self, word: int) -> list[str]:
        d, out = self._d, []
        if not word & d.st_ready:
            out.append(f"actuator not plugged or not ready (status 0x{word:04X} lacks 0x{d.st_ready:04X})")
        if self.settings.closed_loop and not word & d.st_closed_loop:
            out.append(f"closed loop lost (status 0x{word:04X} lacks 0x{d.st_closed_loop:04X})")
        if d.st_remote and not word & d.st_remote:
            out.append(f"remote control off (status 0x{word:04X} lacks 0x{d.st_remote:04X}): set commands are ignored")
        return out

    def _ask(self, query: bytes, kind: str, wait_cycle: WaitCycle) -> p.Reply:
        """Send a bring-up query and wait, in wait cycles, for its reply."""
        before = self._got.get(kind, 0)
        self._refused = None
        self._send(query, kind, None)
        cycles, tries = 0, 1
        while cycles < self._wait_cycles:
            wait_cycle()
            cycles += 1
            self._pump(None)
            if self._got.get(kind, 0) > before:
                return self._last[kind]
            if self._refused == kind:
                raise DeviceStateError(f"the amplifier refused a command (waiting for the reply to {query!r}): "
                                       f"{self.last_refusal}: is this a {self._d.title} with channel {self._ch} "
                                       f"fitted?", device=self.name)
            again = next((a.tries for a in self._asked if a.kind == kind), tries)
            if again != tries:  # answered with ERROR and sent again: a fresh wait for the new try
                cycles, tries = 0, again
        raise DeviceTimeoutError(f"no reply to {query!r} within reply_timeout_s = {self.settings.reply_timeout_s:g} s "
                                 f"({self._wait_cycles} wait cycles of period_s = {self.settings.period_s:g} s): "
                                 f"is a {self._d.title} on this port at {self._d.baudrate} baud?", device=self.name)

    def _pump(self, now_s: float | None) -> None:
        """Read every byte waiting, act on each complete line, send what is queued."""
        for line in self._link.read_lines():
            self._line(line, now_s)
        self._link.flush()

    def _line(self, line: str, now_s: float | None) -> None:
        d, ch = self._d, self._ch
        r = p.parse_reply(d, line)
        if r is None:
            self.garbage_lines += 1
            self.last_garbage = line
            if self._asked:
                self._asked.popleft()  # most likely its garbled reply
            return
        self._silent_since = None
        if r.kind == "refused":
            self.refused_commands += 1
            self.last_refusal = f"ErrorCode {r.word} ({p.REFUSALS.get(r.word, 'a code not known here')})"
            if self._asked:  # a refused set / setk (no query of its own) takes the oldest query's place
                self._refused = self._asked.popleft().kind
            return
        if r.kind == "error":
            bits = p.error_bits(d, r, ch)
            if bits is not None:
                self._errors = bits
            if d is p.NV40 and self._asked:
                a = self._asked.popleft()
                if a.tries < MAX_TRIES:
                    self._send(a.data, a.kind, now_s, tries=a.tries + 1)
            return
        if r.kind == "other" or (d.channel_first and r.kind != "identity" and r.channel != ch):
            return
        for i, a in enumerate(self._asked):
            if a.kind == r.kind:
                for _ in range(i + 1):
                    self._asked.popleft()
                break
        self._got[r.kind] = self._got.get(r.kind, 0) + 1
        self._last[r.kind] = r
        if r.kind == "position":
            self._position_m = self._to_m(r.value)
            self._fresh = True
        elif r.kind == "status":
            self._status = r.word
        elif r.kind == "identity":  # the NV40's prompt, or a 30DV's power-up / a d-Drive's banner
            self._identity["device"] = r.text
