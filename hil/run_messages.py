"""The one line a run says when its recording/telemetry sidecar does not start.

A start that fails used to print three lines with two prefixes: the sidecar's own
``hil-sidecar: ZError: ... Address already in use (os error 98) at /root/.cargo/...``, the
parent's "did not start (the same text again). Is another run listening on ...?" and "removed
...: the run did not start". Now the sidecar only hands its error to the parent (the ready
pipe), and the parent says one line: what failed, the likely owner of a taken port
(``hil.system.port_owner``), and what became of the recording.

Decisions taken here:

* The error itself is still quoted (what the line said before), but when a taken port is
  recognised it is cut at its first `` at /`` (zenoh's Rust source location, which tells a
  user nothing) and before the Foxglove view's own "Is another run ..." question, which the
  line asks once, answered with the owner; any other error is quoted whole.
* The same rule elsewhere in a run (``hil.launch``): a fault is said in the line that gives the
  run's figures ("run ended in a fault: ...; <rig>: N ticks, ..."), not on a line of its own
  before them; a child process that has handed its error to the parent does not print it too.
* When the error is a taken address, every listen endpoint the rig asked for (and the
  Foxglove view's) whose port is held by a listening socket is named, each with its owner;
  when none can be told apart, the question names them all as before.
"""
from __future__ import annotations

from typing import Any

from hil.system.port_owner import endpoint_port, is_address_in_use, port_owner, taken_port_text


def _endpoints(cfg: Any) -> list[str]:
    tel = cfg.telemetry
    return [*(tel.listen if tel.enabled else ()), *([tel.foxglove] if tel.foxglove else [])]


def _port_of(endpoint: str) -> int | None:
    port = endpoint_port(endpoint)
    if port is None:
        host, sep, tail = endpoint.rpartition(":")
        port = int(tail) if sep and host and tail.isdigit() else None
    return port


def sidecar_failed(cfg: Any, record_path: str | None, detail: str, removed: bool = False) -> str:
    """The line (without the ``hil: `` prefix) for a sidecar that did not start.

    Args:
        cfg: the rig (``hil.config.model.RigConfig``).
        record_path: where it was to record, or None.
        detail: the sidecar's own error (``"ZError: ..."``), or why it did not answer.
        removed: whether the unstarted recording was removed (then the line says so).

    Returns:
        One line.
    """
    eps = _endpoints(cfg)
    tail = f"; removed {record_path}: the run did not start, it recorded nothing" if removed else ""
    if is_address_in_use(detail):
        taken = [ep for ep in eps if (p := _port_of(ep)) is not None and port_owner(p) is not None]
        if len(taken) != 1:  # a socket on several (or none seen): name what could be meant
            taken = [ep for ep in eps if ep.replace("tcp/", "").replace("tls/", "") in detail] or taken or eps[:1]
        detail = detail.split(" at /", 1)[0].split(". Is another run", 1)[0]  # no Rust source path, no repeat
        if taken:
            said = "; ".join(taken_port_text(ep) for ep in taken)
            return (f"the recording/telemetry sidecar did not start ({detail}). Is another run listening on "
                    f"{', '.join(taken)}? {said}{tail}")
    endpoints = ", ".join(eps) or "its endpoints"
    return (f"the recording/telemetry sidecar did not start ({detail}). Is another run listening on "
            f"{endpoints}, or is {record_path} not writable?{tail}")
