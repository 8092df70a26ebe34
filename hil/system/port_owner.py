"""Who holds a TCP port: the pid and program listening on it, from ``/proc`` (Linux).

A run whose zenoh endpoint is taken used to show zenoh's raw error ("Can not create a new TCP
listener ... Address already in use (os error 98) at /root/.cargo/..."). :func:`taken_port_text`
turns it into a sentence naming the likely owner: the listening socket's inode from
``/proc/net/tcp`` and ``/proc/net/tcp6``, then the process whose ``/proc/<pid>/fd`` holds
``socket:[inode]``.

Decisions taken here:

* Only processes whose ``fd`` directory this user may read are searched (one's own, or all of
  them as root); when the owner is not found the sentence says the port is taken by a process
  this user cannot see, rather than guessing.
* Any socket listening on the port counts, whatever its address: one bound to the wildcard
  (0.0.0.0, ::) holds ``127.0.0.1:P`` too, and a bind refused on one address of a port is
  almost always that.
* zenoh's default port 7447 is also the port of every ``zenohd`` and of the router ROS 2's
  ``rmw_zenoh`` starts (``ros2 run rmw_zenoh_cpp rmw_zenohd``), so the message says so when the
  port is 7447 or the owner is ``zenohd``/``rmw_zenohd``. The default is kept at 7447 all the
  same: ``hil watch`` and ``hil cmd`` connect there without options, a zenoh router on the
  machine then routes the rig's keys to other hosts, and a lab running rmw_zenoh gives the rig
  its own port once (``[telemetry] listen``), which the message tells it to do.
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass

#: zenoh's default port, which zenohd and rmw_zenoh's router listen on too
ZENOH_DEFAULT_PORT = 7447
#: the TCP state LISTEN in /proc/net/tcp
_LISTEN = "0A"
_ZENOH_ROUTERS = ("zenohd", "rmw_zenohd")


@dataclass(frozen=True)
class PortOwner:
    """A process listening on a TCP port.

    Attributes:
        pid: its process id.
        program: its name (``/proc/<pid>/comm``), e.g. ``zenohd``.
        cmdline: its command line, space-joined and cut to 120 characters.
    """

    pid: int
    program: str
    cmdline: str


def _listen_inodes(port: int, proc: str) -> set[int]:
    """Inodes of the sockets listening on ``port`` (any address), from ``/proc/net/tcp{,6}``."""
    inodes: set[int] = set()
    for table in ("tcp", "tcp6"):
        try:
            with open(os.path.join(proc, "net", table)) as fh:
                lines = fh.read().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            cols = line.split()
            if len(cols) < 10 or cols[3] != _LISTEN:
                continue
            _addr, _, port_hex = cols[1].rpartition(":")
            if int(port_hex, 16) == port and cols[9].isdigit():
                inodes.add(int(cols[9]))
    inodes.discard(0)
    return inodes


def port_owner(port: int, *, proc: str = "/proc") -> PortOwner | None:
    """The process listening on TCP ``port``, where this user may see it.

    Args:
        port: the TCP port, 1..65535.
        proc: the proc filesystem's mount point.

    Returns:
        The owner, or None when no listening socket is on the port or its process is not
        readable by this user.
    """
    inodes = _listen_inodes(port, proc)
    if not inodes:
        return None
    wanted = {f"socket:[{i}]" for i in inodes}
    try:
        pids = sorted(int(p) for p in os.listdir(proc) if p.isdigit())
    except OSError:
        return None
    for pid in pids:
        fd_dir = os.path.join(proc, str(pid), "fd")
        try:
            fds = os.listdir(fd_dir)
        except OSError:  # another user's process, or one that just ended
            continue
        for fd in fds:
            try:
                target = os.readlink(os.path.join(fd_dir, fd))
            except OSError:
                continue
            if target in wanted:
                return PortOwner(pid, _read(proc, pid, "comm").strip(),
                                 " ".join(_read(proc, pid, "cmdline").replace("\0", " ").split())[:120])
    return None


def _read(proc: str, pid: int, name: str) -> str:
    try:
        with open(os.path.join(proc, str(pid), name)) as fh:
            return fh.read()
    except OSError:
        return ""


def endpoint_port(endpoint: str) -> int | None:
    """The TCP port of a zenoh endpoint (``tcp/127.0.0.1:7447``, ``tls/[::1]:7447``), else None."""
    m = re.fullmatch(r"(?:tcp|tls)/.*:(\d{1,5})(?:#.*)?", endpoint.strip())
    return int(m.group(1)) if m else None


def is_address_in_use(text: str) -> bool:
    """Whether an error's text is a bind refused because the address is taken."""
    low = text.lower()
    return "address already in use" in low or "os error 98" in low or "eaddrinuse" in low


def taken_port_text(endpoint: str, *, proc: str = "/proc") -> str:
    """One sentence about a taken endpoint: its owner where known, and what to do.

    Args:
        endpoint: the zenoh endpoint (or Foxglove ``host:port``) that could not be listened on.
        proc: the proc filesystem's mount point.

    Returns:
        e.g. ``"tcp/127.0.0.1:7447 is taken by zenohd (pid 812: zenohd -l tcp/0.0.0.0:7447), a
        zenoh router; 7447 is zenoh's default port ..."``.
    """
    port = endpoint_port(endpoint)
    zenoh_endpoint = port is not None
    if port is None:  # the Foxglove view's host:port
        host, sep, tail = endpoint.rpartition(":")
        port = int(tail) if sep and host and tail.isdigit() else None
    if port is None:
        return f"{endpoint} is taken"
    owner = port_owner(port, proc=proc)
    if owner is None:
        text = f"{endpoint} is taken (by a process this user cannot see, or one that has just ended)"
    else:
        text = f"{endpoint} is taken by {owner.program or 'a process'} (pid {owner.pid}: {owner.cmdline or '?'})"
    router = owner is not None and owner.program in _ZENOH_ROUTERS
    if router:
        text += ", a zenoh router"
    if port == ZENOH_DEFAULT_PORT or router:
        text += (f"; {ZENOH_DEFAULT_PORT} is zenoh's default port, where zenohd and ROS 2's rmw_zenoh router "
                 f"listen too")
    if not zenoh_endpoint:
        return text + "; serve the Foxglove view elsewhere: --foxglove HOST:PORT, or [telemetry] foxglove"
    return text + ("; give the rig another endpoint: --listen tcp/127.0.0.1:7450 (and hil watch/cmd "
                   "--connect tcp/127.0.0.1:7450), or [telemetry] listen in the rig file")
