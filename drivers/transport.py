"""Transports from URLs: serial ports through pyserial, CAN buses shared per (interface, channel).

A driver never opens a port from a string itself (docs/architecture.md, "Twins at the
wire"): the runtime turns the URL of a device's config into a transport object here and injects
it.

* ``open_serial(url, **kw)``: ``serial:///dev/ttyUSB0?baudrate=460800``, a device path, or any
  pyserial URL (``loop://``, ``spy:///dev/ttyUSB0?file=log.txt``, ``socket://host:port``) through
  ``serial.serial_for_url``.
* ``can_bus(address)``: one python-can bus per (interface, channel), shared by every driver on it.
  Each caller gets its own ``SharedCanBus``, a ``can.BusABC`` view of the one real bus:
  reference-counted (the real bus is shut down when the last view is), every received frame
  handed to every view (a per-view queue, filled whenever any view drains the real bus, so each
  driver drains its own view without blocking and without a thread), and one SYNC producer per
  bus (``sync_ready``).

One SYNC per cycle (CiA 301: one SYNC producer per network). A driver in cyclic operation joins
the bus's cycle (``join_sync``) and calls ``sync_ready()`` after its RPDOs; the bus sends the SYNC
once every member of this cycle is ready, so it follows the last drive's RPDOs. A driver that reads
without having written calls ``sync_ready(idle=True)``: it counts as ready.

Decisions taken here:

* ``serial://`` is this project's form (the KWR75's ``serial:///dev/ttyUSB0?baudrate=460800``):
  pyserial has no such handler, so it becomes ``serial_for_url(path, baudrate=...)``; its only
  option is ``baudrate``. The URL is split by ``drivers.serial_url``, the one parser of that form. Every other ``scheme://`` goes to pyserial as it is, so its handlers and
  their options (``loop://?logging=debug``) keep working. The keyword arguments are defaults that a
  URL's ``baudrate`` overrides (a driver passes its device's usual rate). ``timeout`` defaults to
  0: reads return what the OS has buffered, as drivers read inside the tick.
* A view does not receive the frames other views send: one process on one CAN controller, as a
  single socket or adapter does not receive its own frames.
* Membership of the cycle is explicit (``join_sync`` / ``leave_sync``; a driver joins when it is
  enabled and leaves when it starts to shut down). A view that is not a member and calls
  ``sync_ready`` gets its SYNC at once: that is a bring-up or shut-down walk, which blocks the loop,
  so no other driver can be ticking to wait for. ``keep_alive()`` sends one SYNC for the members
  while such a walk waits for SDO answers, so drives already enabled do not lose SYNC (a drive's
  SYNC watchdog, the twin's 0x8130) while another drive on the bus is configured.
* Idle readiness never completes a cycle in which another member is ready after a write: that
  readiness is left from the previous tick (the idle driver stopped writing), and the writer's next
  ``sync_ready`` sends the SYNC after its new RPDOs, keeping the SYNC after the last RPDOs of a tick.
  An idle member that writes again in the same cycle is upgraded, not counted twice.
* A member ready a second time in one cycle (a new tick began) means the others missed a whole
  cycle: the SYNC goes out at once and the members that were not ready are *lapsed* (not waited
  for, logged once) until their next ``sync_ready``. A drive left out of the loop thus costs the
  others one tick, not their SYNC.
* Each view's receive queue holds ``RX_QUEUE_FRAMES``; beyond that the oldest frame is dropped and
  counted in ``overruns`` (a CAN controller's receive overrun), so a view nobody drains cannot grow
  without bound.
* The registry key is (interface, channel) with a serial device path resolved (``os.path.realpath``),
  so ``/dev/serial/by-id/...`` and ``/dev/ttyACM0`` are one adapter, not two owners of one port. A
  second user asking for another bitrate is a ``ValueError``.
* python-can's ``slcan`` needs two things for a non-blocking drain. Its serial read timeout (0.001 s
  by default) makes every ``recv(timeout=0)`` on an empty port block that long: the port is opened
  with ``timeout=0``. And its ``recv(timeout=0)`` returns None for every line that is not a frame
  (the adapter's ``z``/CR/BEL answers to each command and transmitted frame), so None does not mean
  empty: the drain goes on while the serial port still has bytes waiting. python-can sleeps
  ``sleep_after_open`` (2 s) after opening the port, for adapters that reboot when it opens; a
  pseudo-terminal (the twin's SLCAN adapter, ``sim_devices.transports.slcan_adapter``) does not, so on
  ``/dev/pts/*`` it is 0.
* ``can://slcan/...`` opens ``drivers.slcan.SlcanBus``, python-can's ``slcan`` client with a reader
  that counts malformed lines and resynchronises instead of raising out of ``recv`` (issue 17,
  item 7); ``can://inproc/<channel>`` opens ``drivers.cia402.channels.InProcessBus``, an in-process
  bus that hands frames across without python-can ``virtual``'s deep copy per receiver (what lockstep
  twins use); every other interface is python-can's own (``virtual`` included).
"""
from __future__ import annotations

import collections
import logging
import os
import threading
import urllib.parse
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can
import serial

from drivers.cia402 import channels as inproc
from drivers.cia402.protocol import COB_SYNC
from drivers.errors import TransportError
from drivers.slcan import SlcanBus
from drivers.serial_url import baudrate_option, split_serial_url

log = logging.getLogger(__name__)

SERIAL_FORMS = ("serial:///dev/ttyUSB0?baudrate=460800, a device path (/dev/ttyUSB0, COM3), or a pyserial URL "
                "(loop://, spy:///dev/ttyUSB0?file=traffic.txt, socket://host:port)")
CAN_FORM = "can://<interface>/<channel>?node=<1..127>[&bitrate=<bit/s>]"
RX_QUEUE_FRAMES = 4096  # per view; a full queue drops its oldest frame (``overruns``)
MAX_PUMP_FRAMES = 1024  # frames moved from the real bus per drain: a flooding bus cannot hold the tick
PTY_PREFIX = "/dev/pts/"

__all__ = ["CanAddress", "SharedCanBus", "can_bus", "open_can_buses", "open_serial", "parse_can_url"]


# ----- serial -----


def open_serial(url: str, *, device: str | None = None, **kw: Any) -> serial.SerialBase:
    """Open the serial port a URL names.

    Args:
        url: ``serial:///dev/ttyUSB0?baudrate=460800``, a device path (``/dev/ttyUSB0``, ``COM3``),
            or a pyserial URL (``loop://``, ``spy:///dev/ttyUSB0?file=traffic.txt``, ``socket://host:port``).
        device: The device's name in a ``TransportError`` (None: the URL alone names it).
        **kw: Keyword arguments of ``serial.Serial`` (``baudrate`` in bit/s, ``timeout`` in s, ...);
            defaults that the URL's ``baudrate`` overrides. ``timeout`` defaults to 0 (non-blocking reads).

    Returns:
        The opened port.

    Raises:
        ValueError: A malformed URL or an unknown option, naming the expected forms.
        TransportError: The port cannot be opened.
    """
    if not isinstance(url, str) or not url:
        raise ValueError(f"serial URL {url!r}: expected {SERIAL_FORMS}")
    kw.setdefault("timeout", 0)
    target = url
    scheme = url.split("://", 1)[0].lower() if "://" in url else ""
    if scheme == "serial":
        target, options = split_serial_url(url, "serial", SERIAL_FORMS, ("baudrate",))
        if "baudrate" in options:
            kw["baudrate"] = baudrate_option(options["baudrate"], url, "serial", SERIAL_FORMS)
    try:
        return serial.serial_for_url(target, **kw)
    except ValueError as err:  # pyserial: an unknown protocol, a bad option or parameter
        raise ValueError(f"serial URL {url!r}: {err}; expected {SERIAL_FORMS}") from err
    except (serial.SerialException, OSError) as err:
        at = f" at {kw['baudrate']} baud" if "baudrate" in kw else ""
        raise TransportError(f"cannot open serial port {url!r}{at}: {type(err).__name__}: {err}", device=device) from err


# ----- CAN URLs -----


@dataclass(frozen=True, slots=True)
class CanAddress:
    """A parsed ``can://`` URL: the bus (interface, channel, bitrate in bit/s) and the node on it."""

    interface: str
    channel: str
    node_id: int | None = None
    bitrate: int | None = None


def parse_can_url(url: str) -> CanAddress:
    """Split ``can://<interface>/<channel>?node=<id>&bitrate=<bit/s>``; opens nothing.

    The channel is the path after the interface: one segment is a name (``can0``, ``bench0``,
    ``COM3``), several are a device path and keep their leading slash (``/dev/ttyACM0``).

    Args:
        url: The URL.

    Returns:
        The address.

    Raises:
        ValueError: Naming what is wrong and the expected form.
    """
    if not isinstance(url, str):
        raise ValueError(f"CAN URL {url!r}: expected {CAN_FORM}")
    parts = urllib.parse.urlsplit(url)
    path = urllib.parse.unquote(parts.path)
    if parts.scheme != "can" or not parts.netloc or path in ("", "/") or parts.fragment:
        raise ValueError(f"CAN URL {url!r}: expected {CAN_FORM}")
    segments = [s for s in path.split("/") if s]
    channel = path if len(segments) > 1 else segments[0]
    query = urllib.parse.parse_qs(parts.query, keep_blank_values=True)
    unknown = sorted(set(query) - {"node", "bitrate"})
    if unknown:
        raise ValueError(f"CAN URL {url!r}: unknown option(s) {', '.join(unknown)}: expected {CAN_FORM}")
    node = bitrate = None
    if "node" in query:
        raw = query["node"][-1]
        if not raw.isdigit() or not 1 <= int(raw) <= 127:
            raise ValueError(f"CAN URL {url!r}: node={raw!r}: expected a node id 1..127 ({CAN_FORM})")
        node = int(raw)
    if "bitrate" in query:
        raw = query["bitrate"][-1]
        if not raw.isdigit() or not 10_000 <= int(raw) <= 1_000_000:
            raise ValueError(f"CAN URL {url!r}: bitrate={raw!r}: expected 10000..1000000 bit/s ({CAN_FORM})")
        bitrate = int(raw)
    return CanAddress(parts.netloc, channel, node, bitrate)


# ----- the shared CAN bus -----


class _Link:
    """The one real bus of an (interface, channel), with its views and its SYNC cycle."""

    def __init__(self, key: tuple[str, str], real: can.BusABC, bitrate: int | None) -> None:
        self.key = key
        self.real = real
        self.bitrate = bitrate
        self.lock = threading.RLock()
        self.views: list[SharedCanBus] = []
        self.members: set[SharedCanBus] = set()
        self.ready: dict[SharedCanBus, bool] = {}  # view -> idle (read without a write)
        self.lapsed: set[SharedCanBus] = set()
        self.syncs_sent = 0
        port = getattr(real, "serialPortOrig", None)  # python-can slcan: see the module docstring
        self.more_waiting: Callable[[], bool] = (lambda: port.in_waiting > 0) if port is not None else (lambda: False)
        self.sync_frame = can.Message(arbitration_id=COB_SYNC, data=b"", is_extended_id=False)

    def pump(self) -> None:
        """Move what the real bus holds into every view's queue (non-blocking, bounded). Lock held."""
        recv, more = self.real.recv, self.more_waiting
        for _ in range(MAX_PUMP_FRAMES):
            msg = recv(timeout=0)
            if msg is None:
                if more():
                    continue  # an slcan answer line, not the end of the data
                return
            self.deliver(msg)

    def deliver(self, msg: can.Message) -> None:
        for view in self.views:
            q = view._rx
            if len(q) >= RX_QUEUE_FRAMES:
                q.popleft()
                view.overruns += 1
            q.append(msg)

    def send_sync(self) -> bool:
        """Send the SYNC and start a new cycle. Lock held."""
        self.real.send(self.sync_frame)
        self.syncs_sent += 1
        self.ready.clear()
        return True


_REGISTRY: dict[tuple[str, str], _Link] = {}
_REGISTRY_LOCK = threading.Lock()


def _key(interface: str, channel: str) -> tuple[str, str]:
    if channel.startswith("/"):
        channel = os.path.realpath(channel)  # one adapter under two names is one owner
    return interface, channel


def _open_real(address: CanAddress, key: tuple[str, str]) -> can.BusABC:
    kwargs: dict[str, Any] = {"interface": address.interface, "channel": address.channel}
    if address.bitrate is not None:
        kwargs["bitrate"] = address.bitrate
    if address.interface == "slcan":
        kwargs["timeout"] = 0  # non-blocking serial reads (module docstring)
        if key[1].startswith(PTY_PREFIX):
            kwargs["sleep_after_open"] = 0  # a pty does not reboot when opened
    try:
        if address.interface == "slcan":  # the project's reader, which survives line noise (drivers.slcan)
            del kwargs["interface"]
            return SlcanBus(**kwargs)
        if address.interface == inproc.INTERFACE:  # the project's in-process bus (drivers.cia402.channels)
            del kwargs["interface"]
            kwargs.pop("bitrate", None)  # no wire: a bitrate means nothing to it
            return inproc.InProcessBus(**kwargs)
        return can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError, ImportError) as err:
        raise TransportError(f"cannot open CAN interface {address.interface!r} on channel {address.channel!r}: "
                             f"{type(err).__name__}: {err}") from err


def can_bus(address: CanAddress | str, *, user: str = "") -> SharedCanBus:
    """A view of the shared bus of ``address``'s (interface, channel), opening the bus for its first user.

    Args:
        address: A ``CanAddress`` or a ``can://`` URL (its ``node`` is not used here).
        user: A name for this view in log messages (the device's name).

    Returns:
        A new view; ``shutdown()`` releases it, the last release shuts the real bus down.

    Raises:
        ValueError: A malformed URL, or a bitrate other than the one the bus was opened with.
        TransportError: The interface cannot be opened.
    """
    if isinstance(address, str):
        address = parse_can_url(address)
    key = _key(address.interface, address.channel)
    with _REGISTRY_LOCK:
        link = _REGISTRY.get(key)
        if link is None:
            link = _Link(key, _open_real(address, key), address.bitrate)
            _REGISTRY[key] = link
        elif address.bitrate is not None and link.bitrate is not None and address.bitrate != link.bitrate:
            raise ValueError(f"CAN bus {address.interface}/{address.channel}: bitrate {address.bitrate} bit/s "
                             f"requested, but it is open at {link.bitrate} bit/s: expected one bitrate per bus")
        elif link.bitrate is None:
            link.bitrate = address.bitrate
        view = SharedCanBus(link, user or f"user {len(link.views) + 1}")
        with link.lock:
            link.views.append(view)
        return view


def open_can_buses() -> tuple[tuple[str, str], ...]:
    """The shared buses open now, for leak checks.

    Returns:
        The (interface, channel) key of each.
    """
    with _REGISTRY_LOCK:
        return tuple(_REGISTRY)


class SharedCanBus(can.BusABC):
    """One user's view of a shared CAN bus (built by ``can_bus``): its own receive queue, one SYNC per cycle."""

    def __init__(self, link: _Link, name: str) -> None:
        """Attach a view to a link (``can_bus`` does this; not for direct use).

        Args:
            link: The shared real bus.
            name: The view's name in log messages.
        """
        self._link = link
        self.name = name
        self._rx: collections.deque[can.Message] = collections.deque()
        #: frames dropped from this view's full receive queue
        self.overruns = 0
        self.channel_info = f"shared {link.key[0]} {link.key[1]} ({name})"
        super().__init__(channel=link.key[1])

    # ----- python-can -----

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send a frame on the real bus (the other views do not receive it).

        Raises:
            can.CanOperationError: The view is shut down, or the real bus refuses the frame.
        """
        if self._is_shutdown:
            raise can.CanOperationError(f"{self.channel_info}: send after shutdown()")
        link = self._link
        with link.lock:
            link.real.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._is_shutdown:
            raise can.CanOperationError(f"{self.channel_info}: recv after shutdown()")
        link, rx = self._link, self._rx
        with link.lock:
            if not rx:
                link.pump()
            if not rx and timeout != 0:  # a blocking receive: wait on the real bus itself
                msg = link.real.recv(timeout)
                if msg is not None:
                    link.deliver(msg)
            return (rx.popleft() if rx else None), False

    def shutdown(self) -> None:
        """Release this view; the last one shuts the real bus down. Idempotent."""
        if self._is_shutdown:
            return
        super().shutdown()
        link = self._link
        with _REGISTRY_LOCK:
            with link.lock:
                self._leave_locked()
                if self in link.views:
                    link.views.remove(self)
                self._rx.clear()
                last = not link.views
            if last:
                _REGISTRY.pop(link.key, None)
        if last:
            link.real.shutdown()

    # ----- the SYNC cycle -----

    def join_sync(self) -> None:
        """Take part in the bus's cycle: from now on a SYNC waits for this view's ``sync_ready``."""
        link = self._link
        with link.lock:
            link.members.add(self)

    def leave_sync(self) -> None:
        """Leave the cycle (``shutdown`` does it too). Idempotent."""
        with self._link.lock:
            self._leave_locked()

    def _leave_locked(self) -> None:
        link = self._link
        link.members.discard(self)
        link.lapsed.discard(self)
        link.ready.pop(self, None)
        # the others may all be ready now: their SYNC waits for their next sync_ready (no SYNC from here:
        # a view that leaves is shutting down or starting a walk that sends its own)

    def sync_ready(self, *, idle: bool = False) -> bool:
        """This view's RPDOs of the cycle are sent (``idle``: it reads without having written).

        Args:
            idle: The user wrote nothing this tick; it counts as ready.

        Returns:
            True when this call sent the SYNC.

        Raises:
            can.CanOperationError: The view is shut down, or the SYNC cannot be sent.
        """
        if self._is_shutdown:
            raise can.CanOperationError(f"{self.channel_info}: sync_ready after shutdown()")
        link = self._link
        with link.lock:
            if self not in link.members:
                return link.send_sync()  # a walk outside the cycle (module docstring)
            if self in link.lapsed:
                link.lapsed.discard(self)
                log.info("%s: %s takes part in the SYNC cycle again", link.real.channel_info, self.name)
            prev = link.ready.get(self)
            if prev is None or (prev and not idle):
                link.ready[self] = idle  # first readiness of the cycle, or an idle view that wrote after all
            else:
                missing = link.members - link.ready.keys() - link.lapsed
                if missing:
                    link.lapsed |= missing
                    log.warning("%s: no sync_ready for a whole cycle from %s: the SYNC no longer waits for them",
                                link.real.channel_info, ", ".join(sorted(v.name for v in missing)))
                return link.send_sync()
            if link.members - link.lapsed - link.ready.keys():
                return False
            if idle and any(not was_idle for view, was_idle in link.ready.items() if view is not self):
                return False  # a writer's readiness left from the last tick: its next write sends the SYNC
            return link.send_sync()

    def keep_alive(self) -> bool:
        """From a view outside the cycle that waits (an SDO exchange of a walk): one SYNC for the members.

        Returns:
            True when a SYNC was sent (the bus has members and this view is not one).

        Raises:
            can.CanOperationError: The view is shut down, or the SYNC cannot be sent.
        """
        if self._is_shutdown:
            raise can.CanOperationError(f"{self.channel_info}: keep_alive after shutdown()")
        link = self._link
        with link.lock:
            if self in link.members or not link.members:
                return False
            return link.send_sync()

    # ----- state, for tests and telemetry -----

    @property
    def users(self) -> int:
        """Views of this bus open now."""
        with self._link.lock:
            return len(self._link.views)

    @property
    def syncs_sent(self) -> int:
        """SYNC frames this bus has sent (from every view)."""
        return self._link.syncs_sent

    @property
    def in_sync_cycle(self) -> bool:
        """This view is a member of the cycle."""
        with self._link.lock:
            return self in self._link.members

    @property
    def real_bus(self) -> can.BusABC:
        """The shared python-can bus (do not receive from it: the views would miss those frames)."""
        return self._link.real
