"""One EtherCAT master shared by the drivers of the slaves on its line.

An EtherCAT line is driven by one master: one process image, one frame per cycle for every
slave on it. Several ``CspAxisDriver`` on ``ethercat://eth0?slave=1`` and ``?slave=2`` must therefore
use one ``pysoem.Master``: ``shared_master(ifname, factory)`` returns the ``SharedMaster`` open on
that interface in this process (opening it on first use), reference counted, and closes the
master when the last user releases it. A pysoem-like master object handed to a driver directly
(the simulated ``SimMaster``) is shared the same way through ``SharedMaster.of(master)``.

Each driver attaches a ``LinePort`` for its slave. The port does what must happen once for the
line, and what each driver must be able to check for its own slave alone:

* **Set-up.** ``config_init`` and ``config_map`` are line-wide (they reset and map every slave),
  so they run once, at the first bring-up, with the configuration hook (``config_func``) of every
  port attached by then, so the IO map is laid out for every slave's mapping. Every later
  bring-up reconfigures its slave alone (``slave.reconfig()``, SOEM's ``ecx_reconfig_slave``: INIT,
  PRE-OP, its hook, SAFE-OP), so the slaves already in OP are not touched.
* **Frames.** ``LinePort.send`` is one ``send_processdata``: one frame for the line with every
  slave's outputs as the IO map holds them. ``LinePort.receive`` collects the frames in flight
  (SOEM's ``receive_processdata`` collects all of them and sums their working counters) and keeps
  the result, so a driver whose frame another driver's receive already collected still gets it.
* **Working counter.** The expected value counts every slave on the line by the AL state it is
  expected in (OP: 2 with outputs + 1 with inputs; SAFE-OP: 1 with inputs; else 0). A shortfall is
  attributed by reading the AL states: a driver whose own slave is present and in its expected
  state, with the shortfall explained by the other slaves' states, has a valid sample, so a
  fault on one slave reaches only its driver.

Decisions taken here:

* The registry is per process and weak: a line that no driver and no caller holds any more is
  forgotten (and its master left to the garbage collector, as an un-disabled driver's master
  always was). ``release`` what ``shared_master`` or ``acquire`` gave.
* ``factory`` makes a new, unopened master (``pysoem.Master`` itself); ``shared_master`` opens it on
  ``ifname``. A factory or ``open`` that raises leaves nothing registered.
* ``config_init`` is repeated at each bring-up until ``config_map`` succeeded once (a bring-up that
  failed before it, e.g. on too few slaves, leaves the line unmapped); after that it never runs
  again for this master: it would take the slaves in OP back to INIT.
* A failing hook of another slave fails the ``config_map`` of the driver that ran it, with that
  slave's error: a ``DeviceError`` of its driver as it is, anything else wrapped in a
  ``TransportError`` naming the slave and that driver's device.
* Expectations per slave: the owner (the port whose driver brought the slave up) sets its slave's
  expected AL state with each state change it makes; a shortfall diagnosis may correct what the
  line believes of the *other* slaves (to what it read), never the owner's own expectation, so a
  slave that dropped out keeps failing its own driver's check while the others stop counting it.
  The beliefs are taken with each receive, so a check compares a frame with what was expected
  when it came back.
* One slave, one owner: a second port on a slave already brought up (and not yet detached) is
  refused at ``claim``.
* A hook counts only when it ran in its own driver's bring-up (after ``claim``): one that ran in
  another driver's ``config_map`` ran with the settings its driver had then (a rig device sets the
  drive limits just before its bring-up), so that slave is reconfigured in its own bring-up. The
  price is one INIT -> SAFE-OP round of that slave per later bring-up.
* ``config_dc`` runs once per line, right after its ``config_map`` (SOEM's order: it measures the
  line's propagation delays and sets the slaves' clocks, which a later call would disturb for the
  slaves already in OP); ``dc`` keeps its answer for the drivers' ``dc_sync`` (issue 21).
* Not thread-safe beyond the registry: one thread drives a line (the control loop does).
* Frames are counted by the ports: process data on a shared master goes through them only (a
  ``send_processdata`` or ``receive_processdata`` called on the master directly puts the count off
  and the next check with it).
"""
from __future__ import annotations

import threading
import weakref
from typing import Any, Callable, NamedTuple

from drivers.errors import DeviceError, DeviceStateError, TransportError
from drivers.ethercat import protocol as ecat

#: how long ``slave.reconfig()`` may take per register access, µs (SOEM's EC_TIMEOUTRET3 is 2000)
RECONFIG_TIMEOUT_US = 2000

_LOCK = threading.Lock()
_BY_NAME: weakref.WeakValueDictionary[str, SharedMaster] = weakref.WeakValueDictionary()
_BY_MASTER: weakref.WeakValueDictionary[int, SharedMaster] = weakref.WeakValueDictionary()


def shared_master(ifname: str, factory: Callable[[], Any]) -> SharedMaster:
    """The master open on ``ifname`` in this process, one more user; a new one on first use.

    Args:
        ifname: The interface (``eth0``; Windows ``\\Device\\NPF_{...}``), or a simulated line's name.
        factory: Makes a new unopened master with pysoem's ``Master`` API (``pysoem.Master``).

    Returns:
        The shared master, acquired once for the caller (``release()`` it, or hand it to a driver
        and release the caller's reference).

    Raises:
        ValueError: An empty interface name.
        Exception: Whatever ``factory()`` or ``open(ifname)`` raises (pysoem: ``ConnectionError``).
    """
    if not (isinstance(ifname, str) and ifname):
        raise ValueError(f"ifname = {ifname!r}: expected a non-empty interface name")
    with _LOCK:
        line = _BY_NAME.get(ifname)
        if line is not None and not line.closed:
            line._users += 1
            return line
        master = factory()
        master.open(ifname)
        line = SharedMaster(master, ifname)
        line._users = 1
        _BY_NAME[ifname] = line
        _BY_MASTER[id(master)] = line
        return line


class Frame(NamedTuple):
    """What one ``receive_processdata`` collected, with what was expected of the line then.

    Made every tick: a NamedTuple, whose construction is cheaper than a frozen dataclass's.

    Attributes:
        wkc: Its working counter, summed over its frames (or -1, no frame came back).
        frames: Frames it collected (one per ``send_processdata`` since the receive before).
        believed: Per slave, the working counter contribution the line believed it makes.
        owned: Per slave, the contribution its owner expects (None for a slave without one).
        expected: Per slave, one frame's working counter its owner expects: the others as believed,
            itself as owned.
    """

    wkc: int
    frames: int
    believed: tuple[int, ...]
    owned: tuple[int | None, ...]
    expected: tuple[int, ...]


class SharedMaster:
    """One opened master with pysoem's ``Master`` API and the ports of the drivers on its line.

    Get one from ``shared_master`` (by interface) or ``SharedMaster.of`` (by master object).
    """

    def __init__(self, master: Any, ifname: str | None = None) -> None:
        """Wrap an opened master (registries only: use ``shared_master`` or ``of``).

        Args:
            master: The master, already opened.
            ifname: The interface it was opened on, if known.
        """
        self.master = master
        self.ifname = ifname
        self._users = 0
        self._closed = False
        self._ports: list[LinePort] = []
        self._mapped = False
        self.dc = False  # config_dc found a DC-capable slave (set in _map)
        self._owners: dict[int, LinePort] = {}
        self._has_out: tuple[bool, ...] = ()
        self._has_in: tuple[bool, ...] = ()
        self._believed: list[int] = []  # per slave: its contribution to a frame's working counter
        self._owned: list[int | None] = []
        # (believed, owned, expected) as tuples, rebuilt when an expectation changes (rare), so a
        # receive takes them as they are instead of copying every tick
        self._snapshot: tuple[tuple[int, ...], tuple[int | None, ...], tuple[int, ...]] = ((), (), ())
        self._sent = 0  # frames sent so far
        self._collected = 0  # frames covered by the last receive
        self._last: Frame | None = None
        self._hook_errors: list[DeviceError] = []

    @classmethod
    def of(cls, master: Any) -> SharedMaster:
        """The shared master around this master object (a new one, with no users, the first time).

        Args:
            master: An opened master with pysoem's ``Master`` API.

        Returns:
            The ``SharedMaster`` every driver given this object shares (not acquired).
        """
        with _LOCK:
            line = _BY_MASTER.get(id(master))
            if line is None or line.master is not master or line.closed:
                line = cls(master)
                _BY_MASTER[id(master)] = line
            return line

    # ----- users -----

    @property
    def name(self) -> str:
        """The interface name, or a description of the master for messages."""
        return self.ifname if self.ifname is not None else f"{type(self.master).__name__} at 0x{id(self.master):x}"

    @property
    def users(self) -> int:
        """References held (drivers and callers of ``shared_master``)."""
        return self._users

    @property
    def closed(self) -> bool:
        """True once the last user released it and the master was closed."""
        return self._closed

    def acquire(self) -> SharedMaster:
        """One more user.

        Returns:
            Itself.

        Raises:
            DeviceStateError: The master was closed (its last user released it).
        """
        with _LOCK:
            if self._closed:
                raise DeviceStateError(f"EtherCAT master {self.name} is closed: open a new one")
            self._users += 1
        return self

    def release(self) -> None:
        """One user fewer; the last one closes the master (idempotent once closed).

        Raises:
            Exception: Whatever the master's ``close()`` raises (the line is forgotten first).
        """
        with _LOCK:
            if self._closed:
                return
            self._users -= 1
            if self._users > 0:
                return
            self._closed = True
            if self.ifname is not None and _BY_NAME.get(self.ifname) is self:
                del _BY_NAME[self.ifname]
            if _BY_MASTER.get(id(self.master)) is self:
                del _BY_MASTER[id(self.master)]
        self.master.close()

    def attach(self, slave_index: int, config_func: Callable[[int], None], *, device: str) -> LinePort:
        """A driver's port for its slave: acquires the master once for it (``LinePort.detach`` releases).

        Args:
            slave_index: 0-based index into ``master.slaves``.
            config_func: The slave's PRE-OP -> SAFE-OP hook (pysoem's ``config_func``, called with
                the slave's index).
            device: The driver's name, for messages.

        Returns:
            The port.

        Raises:
            DeviceStateError: The master was closed.
        """
        self.acquire()
        port = LinePort(self, slave_index, config_func, device)
        self._ports.append(port)
        return port

    # ----- the line -----

    @property
    def expected_wkc(self) -> int:
        """The working counter one frame is expected to come back with (0 before the line is mapped)."""
        return sum(owned if owned is not None else believed for believed, owned in zip(self._believed, self._owned))

    def _refresh(self) -> None:
        believed, owned = tuple(self._believed), tuple(self._owned)
        total = sum(believed)
        expected = tuple(total - b + (b if o is None else o) for b, o in zip(believed, owned))
        self._snapshot = (believed, owned, expected)

    def _contribution(self, k: int, state: int) -> int:
        return ecat.slave_wkc(state, self._has_out[k], self._has_in[k])

    def _hook(self, port: LinePort) -> Callable[[int], None]:
        def config_func(slave_pos: int) -> None:
            if port.detached:
                return  # a hook left on the slave by a driver that is gone configures nothing
            try:
                port._config_func(slave_pos)
            except Exception as err:
                # it may run in another driver's bring_up: name whose slave it was
                error = err if isinstance(err, DeviceError) else TransportError(
                    f"configuring slave {slave_pos + 1} failed: {type(err).__name__}: {err}", device=port.device)
                # pysoem keeps a hook's exception and re-raises it from config_map only: kept here
                # too, so reconfig and any master that swallows it still fail (``_raise_hook_error``)
                self._hook_errors.append(error)
                raise error from err
            port._configured = True

        return config_func

    def _raise_hook_error(self) -> None:
        errors, self._hook_errors = self._hook_errors, []
        if errors:
            raise errors[0]

    def _map(self, caller: LinePort) -> None:
        slaves = self.master.slaves
        for k, slave in enumerate(slaves):
            ports = [p for p in self._ports if p.slave_index == k and not p.detached]
            if caller.slave_index == k:
                ports.insert(0, caller)  # the one bringing its slave up now configures it
            if ports:
                slave.config_func = self._hook(ports[0])
        self._hook_errors.clear()
        try:
            self.master.config_map()
        except BaseException:
            self._hook_errors.clear()
            raise
        self._raise_hook_error()
        self.dc = bool(self.master.config_dc())  # once for the line, after the mapping (SOEM's order)
        self._mapped = True
        self._has_out = tuple(len(s.output) > 0 for s in slaves)
        self._has_in = tuple(len(s.input) > 0 for s in slaves)
        self.master.read_state()
        self._believed = [self._contribution(k, s.state) for k, s in enumerate(slaves)]
        self._owned = [None] * len(slaves)
        for k in self._owners:
            if k < len(slaves):
                self._owned[k] = self._believed[k]
        self._refresh()


class LinePort:
    """One driver's place on a shared master: its slave, its set-up, its frames, its checks."""

    def __init__(self, line: SharedMaster, slave_index: int, config_func: Callable[[int], None], device: str) -> None:
        """Made by ``SharedMaster.attach``.

        Args:
            line: The shared master.
            slave_index: 0-based index into ``master.slaves``.
            config_func: The slave's PRE-OP -> SAFE-OP hook.
            device: The driver's name, for messages.
        """
        self.line = line
        self.slave_index = slave_index
        self.device = device
        self._config_func = config_func
        self._pending = False  # a frame sent by this port that it has not received yet
        self._configured = False  # its hook ran since its claim (in this bring-up)
        self.detached = False

    # ----- set-up -----

    def init(self) -> int:
        """``config_init`` for the line unless it is mapped already.

        Returns:
            Slaves on the line (0, or -1 when no frame came back, if none).
        """
        line = self.line
        if line._mapped:
            return len(line.master.slaves)
        return int(line.master.config_init())

    def map(self) -> None:
        """``config_map`` for the line unless it is mapped already (the hooks of every port run)."""
        if not self.line._mapped:
            self.line._map(self)

    @property
    def configured(self) -> bool:
        """This port's hook configured its slave since ``claim`` (in ``config_map`` or ``reconfigure``)."""
        return self._configured

    def reconfigure(self) -> int:
        """Configure this slave alone: INIT, PRE-OP, this port's hook, SAFE-OP (``slave.reconfig``).

        Returns:
            The state the slave reached (SAFE-OP when it worked).

        Raises:
            DeviceError: The hook failed (even where the master would swallow it).
        """
        line = self.line
        slave = line.master.slaves[self.slave_index]
        self._configured = False
        slave.config_func = line._hook(self)
        line._hook_errors.clear()
        try:
            state = int(slave.reconfig(RECONFIG_TIMEOUT_US))
        except BaseException:
            line._hook_errors.clear()
            raise
        line._raise_hook_error()
        self.expect(state)
        return state

    def claim(self) -> None:
        """Become the slave's owner: its driver's bring-up starts (a hook that ran before counts no more).

        Raises:
            DeviceStateError: Another port's driver has this slave up.
        """
        owner = self.line._owners.get(self.slave_index)
        if owner is not None and owner is not self and not owner.detached:
            raise DeviceStateError(
                f"slave {self.slave_index + 1} on EtherCAT master {self.line.name} is brought up by "
                f"{owner.device!r} already: expected one driver per slave", device=self.device
            )
        self.line._owners[self.slave_index] = self
        self._configured = False

    def expect(self, al_state: int) -> None:
        """The owner took its slave to ``al_state``: frames are checked against it from now on.

        Args:
            al_state: The AL state (error flag ignored).
        """
        line, k = self.line, self.slave_index
        if not line._mapped or k >= len(line._believed):
            return
        contribution = line._contribution(k, al_state)
        line._believed[k] = contribution
        if line._owners.get(k) is self:
            line._owned[k] = contribution
        line._refresh()

    def detach(self) -> None:
        """Give up the slave and release the master (the last user closes it). Idempotent.

        Raises:
            Exception: Whatever the master's ``close()`` raises.
        """
        if self.detached:
            return
        self.detached = True
        line, k = self.line, self.slave_index
        if line._owners.get(k) is self:
            del line._owners[k]
            if k < len(line._owned):
                line._owned[k] = None
                line._refresh()
        line._ports.remove(self)
        line.release()

    # ----- frames -----

    def send(self) -> None:
        """One frame for the line with every slave's outputs (``send_processdata``)."""
        line = self.line
        line.master.send_processdata()
        line._sent += 1
        self._pending = True

    def receive(self, timeout_us: int) -> Frame | None:
        """Collect this port's last frame.

        Receives every frame in flight if there are any (the newest inputs), else gives the result
        of the receive that already collected this port's frame.

        Args:
            timeout_us: ``receive_processdata`` timeout, µs.

        Returns:
            The frame, or None if this port has sent nothing since its last receive.
        """
        if not self._pending:
            return None
        self._pending = False
        line = self.line
        if line._sent > line._collected or line._last is None:
            wkc = int(line.master.receive_processdata(timeout_us))
            frames, line._collected = line._sent - line._collected, line._sent
            line._last = tuple.__new__(Frame, (wkc, max(frames, 1), *line._snapshot))  # skips Frame's Python __new__
        return line._last

    def expected_wkc(self, frame: Frame) -> int:
        """The working counter ``frame`` should have had for this port's slave to be in it as expected."""
        k = self.slave_index
        return frame.expected[k] * frame.frames if k < len(frame.expected) else 0

    def accounts_for(self, frame: Frame) -> bool:
        """Whether a working counter shortfall (or excess) lies with other slaves only.

        Reads the AL states; the line's beliefs about the other slaves follow what was read.

        Args:
            frame: A frame whose working counter differs from ``expected_wkc(frame)``.

        Returns:
            True when this slave answered in its expected state and the others' states explain the
            working counter; False when this slave is (or may be) the cause.
        """
        line, k = self.line, self.slave_index
        if frame.wkc < 0 or k >= len(frame.believed):
            return False
        line.master.read_state()
        slaves = line.master.slaves
        observed = [line._contribution(j, s.state) for j, s in enumerate(slaves)]
        for j, contribution in enumerate(observed):
            if j != k:
                line._believed[j] = contribution
        line._refresh()
        own = frame.owned[k] if frame.owned[k] is not None else frame.believed[k]
        return observed[k] == own and frame.wkc == (sum(observed) - observed[k] + own) * frame.frames
