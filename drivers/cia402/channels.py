"""An in-process CAN bus on python-can's ``BusABC`` that hands frames across without copying them.

``InProcessBus(channel=...)``: every bus made on the same channel (any hashable) in one process
hears the frames the others send, as python-can's ``virtual`` interface does, but a sent
``can.Message`` is appended to each receiver's queue as it is: python-can's ``virtual`` bus
deep-copies it once per receiver (``copy.deepcopy``, ~10 µs a frame on this project's rigs, 71
copies a lockstep tick of seed 000). Lockstep rigs use it between the CANopen twins and the drivers
(``can://inproc/<channel>``, opened by ``drivers.transport``; made by
``sim_devices.twins.cia402.kind``).

What this relies on: a ``can.Message`` is not changed once it is sent. Every sender in this project
builds a new ``Message`` per frame or resends one it never changes (the SYNC frame of
``drivers.transport``), and no receiver writes to a received message: canopen's ``Network.notify``
and the twins read ``arbitration_id``, ``data`` and ``timestamp`` only (canopen copies ``data``
into its own variables). A receiver that must change a frame copies it first.

Decisions taken here:

* Where the class lives: in ``drivers`` under a name the layering lets the twins import
  (``drivers.<kind>.channels``), so the driver side (``drivers.transport``) and the twin side
  import one module and neither imports the other. Not a python-can plugin entry point
  (``[project.entry-points."can.interface"]``): that works only once the package is installed
  (a source checkout run with ``PYTHONPATH`` would not find it), and registers a process-global
  interface name for every python-can user on the machine; the direct import follows the
  ``slcan`` precedent of ``drivers.transport`` (the project's own ``SlcanBus`` class).
* ``timestamp`` is set on the sent message itself (``time.time()``, s, as the ``virtual`` bus
  stamps its copies) unless ``preserve_timestamps``; ``channel`` is set to the bus's channel;
  ``is_rx`` is left as the sender made it (False), since one object goes to every receiver.
* A full receive queue (``rx_queue_size`` > 0) drops its oldest frame, counted in ``overruns``,
  as a CAN controller's receive overrun; the ``virtual`` bus blocks or raises instead. 0 is
  unbounded, as there.
* ``recv`` first takes the frames already queued, without ``BusABC.recv``'s timing and its
  per-frame debug log line (with filters set, the first that matches: ``recv(timeout=0)`` sees every
  queued frame, where ``BusABC.recv`` gives up after the first that does not match). Waiting with
  a timeout goes through ``BusABC.recv`` (a waiting receiver is woken by the sender through a condition, so a
  ``recv(timeout)`` in another thread never polls).
"""
from __future__ import annotations

import collections
import threading
import time
from collections.abc import Hashable
from typing import Any

import can

#: the interface name in this project's ``can://`` URLs for this bus
INTERFACE = "inproc"

_CHANNELS: dict[Hashable, list[InProcessBus]] = {}
_CHANNELS_LOCK = threading.Lock()


class InProcessBus(can.BusABC):
    """One endpoint of an in-process CAN channel (see the module docstring)."""

    def __init__(self, channel: Hashable = "channel-0", *, receive_own_messages: bool = False,
                 rx_queue_size: int = 0, preserve_timestamps: bool = False, **kwargs: Any) -> None:
        """Join ``channel``.

        Args:
            channel: Any hashable; buses on an equal channel hear each other.
            receive_own_messages: Also queue the frames this bus sends.
            rx_queue_size: Frames the receive queue holds (0: unbounded); beyond it the oldest is
                dropped and counted in ``overruns``.
            preserve_timestamps: Keep a sent message's ``timestamp`` instead of stamping it, s.
            **kwargs: ``BusABC``'s (``can_filters``).

        Raises:
            ValueError: ``rx_queue_size`` is negative or not an integer.
            TypeError: ``channel`` is not hashable.
        """
        if isinstance(rx_queue_size, bool) or not isinstance(rx_queue_size, int) or rx_queue_size < 0:
            raise ValueError(f"InProcessBus rx_queue_size = {rx_queue_size!r}: expected an integer >= 0 (0: unbounded)")
        hash(channel)
        self.channel_id = channel
        self.channel_info = f"in-process CAN channel {channel!r}"
        self.receive_own_messages = receive_own_messages
        self.preserve_timestamps = preserve_timestamps
        self.overruns = 0
        self._limit = rx_queue_size
        self._rx: collections.deque[can.Message] = collections.deque()
        self._cond = threading.Condition(threading.Lock())
        self._waiting = 0
        self._open = True
        super().__init__(channel=channel, **kwargs)
        with _CHANNELS_LOCK:
            self._peers = _CHANNELS.setdefault(channel, [])
            self._peers.append(self)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Queue ``msg`` (the object itself) on every other bus of the channel; never blocks.

        Args:
            msg: The frame; not to be changed afterwards (module docstring).
            timeout: Unused: a queue never blocks the sender (a full one drops its oldest frame).

        Raises:
            can.CanOperationError: This bus is shut down.
        """
        if not self._open:
            raise can.CanOperationError(f"{self.channel_info}: send after shutdown()")
        if not self.preserve_timestamps:
            msg.timestamp = time.time()
        msg.channel = self.channel_id
        for bus in self._peers:
            if bus is self and not self.receive_own_messages:
                continue
            q = bus._rx
            if bus._limit and len(q) >= bus._limit:
                q.popleft()
                bus.overruns += 1
            q.append(msg)
            if bus._waiting:  # read after the append: a receiver that set it first is woken
                with bus._cond:
                    bus._cond.notify_all()

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next frame, or None after ``timeout`` s (None: wait for one).

        Raises:
            can.CanOperationError: This bus is shut down.
        """
        q = self._rx
        if q and self._open:
            if self._filters is None:
                return q.popleft()
            while q:  # the frames already here, without BusABC's clock (a timeout of 0 sees them all)
                msg = q.popleft()
                if self._matches_filters(msg):
                    return msg
        if not q and self._open and timeout is not None and timeout <= 0:
            # the poll that ends every drain: BusABC.recv returns None at once here, after two clock reads
            return None
        return super().recv(timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self._open:
            raise can.CanOperationError(f"{self.channel_info}: recv after shutdown()")
        q = self._rx
        if q:
            return q.popleft(), False
        if timeout is not None and timeout <= 0:
            return None, False
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            self._waiting += 1
            try:
                while not q:
                    left = None if deadline is None else deadline - time.monotonic()
                    if (left is not None and left <= 0) or not self._open:
                        return None, False
                    self._cond.wait(left)
                return q.popleft(), False
            finally:
                self._waiting -= 1

    @property
    def pending(self) -> int:
        """Frames waiting in this bus's receive queue."""
        return len(self._rx)

    def shutdown(self) -> None:
        """Leave the channel; calling it again does nothing."""
        super().shutdown()
        if not self._open:
            return
        self._open = False
        with _CHANNELS_LOCK:
            self._peers.remove(self)
            if not self._peers:
                _CHANNELS.pop(self.channel_id, None)
        with self._cond:
            self._cond.notify_all()


def open_channels() -> tuple[Hashable, ...]:
    """The in-process channels with a bus on them now, for leak checks."""
    with _CHANNELS_LOCK:
        return tuple(_CHANNELS)


__all__ = ["INTERFACE", "InProcessBus", "open_channels"]
