"""``[telemetry]``: the zenoh endpoints (peer mode, multicast scouting off), TLS and the live Foxglove view.

Decisions taken here:

* A plain listen (``tcp/``, ``udp/``) on every interface (``0.0.0.0``, ``::``) hands the command
  keys and the telemetry to the whole network in clear: it is refused unless the rig sets
  ``telemetry.allow_plain_listen_any = true``. A ``tls/`` or ``quic/`` listen needs the
  ``[telemetry] tls`` table (zenoh cannot listen on them without a certificate), so it is refused
  without one. ``hil run --listen`` is held to the same rule (``check_listen``).
* ``live_rate_hz`` (samples per second of sample time on zenoh and the Foxglove view; the
  recording keeps every sample) defaults to 1000: every rig at or below 1 kHz publishes every
  sample as before, a 10 kHz rig every tenth (the reasons are in ``hil.telemetry.live``). Above
  the rig's rate it simply means every sample, so it is not checked against the rate here.
* ``event_history`` (events kept for ``hil/<rig>/info``, so a late ``hil watch`` sees them)
  defaults to 100 and is at most 10 000 (an answer of about 2 MB).
* ``split_every_s`` (a recording in parts of that much sample time, each a complete file:
  ``hil.telemetry.split``) is 0 (off) by default, so a run is one file as before; otherwise it
  is at least 1 s, the recorder's flush period (a shorter part would be mostly header and summary), and it
  is in seconds like every other time of the rig (``3600`` for an hour).
* These keys live on :class:`TelemetrySettings`, a subclass of the model's ``TelemetryConfig``,
  so the model module stays as it is; readers of the model see a ``TelemetryConfig``.
"""
from __future__ import annotations

import re
from typing import Any, Mapping, Sequence

from dataclasses import dataclass

from hil.config.model import TelemetryConfig
from hil.config.table import Table
from hil.errors import ConfigError
from hil.wire.session import check_tls, listens_to_every_interface, parse_endpoint, read_login


#: the most events ``telemetry.event_history`` may keep
MAX_EVENT_HISTORY = 10_000


@dataclass(frozen=True)
class TelemetrySettings(TelemetryConfig):
    """``[telemetry]`` with the live view's rate and the late joiners' history."""

    #: samples per second of sample time published live (zenoh, Foxglove); the file keeps all
    live_rate_hz: float = 1000.0
    #: events kept for late joiners, answered in ``hil/<rig>/info``
    event_history: int = 100
    #: sample time per recording part, s (``hil.telemetry.split``); None: one file
    split_every_s: float | None = None


def read_telemetry(path: str, tel: Table) -> TelemetrySettings:
    """``[telemetry]``, every endpoint checked for its form (nothing is opened).

    Raises:
        ConfigError: an endpoint of the wrong form, a plain listen on every interface without
            ``telemetry.allow_plain_listen_any``, a ``live_rate_hz`` that is not a positive number of
            Hz (at most 1 MHz), an ``event_history`` outside [0, 10000] or a ``split_every_s`` other than 0
            or in [1, 1e6] s.
    """
    telemetry = TelemetrySettings(
        live_rate_hz=tel.number("live_rate_hz", 1000.0, 0.0, 1e6, lo_open=True),
        event_history=tel.integer("event_history", 100, 0, MAX_EVENT_HISTORY),
        split_every_s=_split_every_s(path, tel),
        enabled=tel.boolean("enabled", True),
        listen=tel.strings("listen", ["tcp/127.0.0.1:7447"]),
        connect=tel.strings("connect", []),
        tls=_tls(path, tel),
        foxglove=_foxglove(path, tel),
        allow_plain_listen_any=tel.boolean("allow_plain_listen_any", False),
        login=_login(path, tel),
    )
    for k, eps in (("listen", telemetry.listen), ("connect", telemetry.connect)):
        for ep in eps:
            try:
                parse_endpoint(ep, listen=k == "listen")
            except ValueError as err:
                raise ConfigError(path, f"telemetry.{k}", ep, f"a zenoh endpoint ({err})") from None
    check_listen(path, "telemetry.listen", telemetry.listen, telemetry.tls, telemetry.allow_plain_listen_any)
    tel.done()
    return telemetry


def _split_every_s(path: str, tel: Table) -> float | None:
    """``telemetry.split_every_s``: 0 (the default) records one file; else at least 1 s."""
    v = tel.number("split_every_s", 0.0, 0.0, 1e6)
    if 0.0 < v < 1.0:
        raise ConfigError(path, "telemetry.split_every_s", v, "0 (one file) or at least 1 s (the recorder's flush "
                                                              "period: a shorter part would be mostly header and summary)")
    return v or None


def check_listen(path: str, key: str, listen: Sequence[str], tls: Mapping[str, Any], allow_plain_any: bool) -> None:
    """Refuse a listen the network can reach without TLS, unless the rig allows it by name.

    Args:
        path: the rig file, for messages.
        key: the key or option named in a refusal (``telemetry.listen``, ``--listen``).
        listen: the listen endpoints (already of the right form).
        tls: the rig's TLS settings (empty: none).
        allow_plain_any: ``telemetry.allow_plain_listen_any``.

    Raises:
        ConfigError: naming the endpoint and what would make it acceptable.
    """
    for ep in listen:
        proto = ep.partition("/")[0]
        if proto in ("tls", "quic") and not tls.get("listen_certificate"):
            raise ConfigError(path, key, ep, "a tls/ or quic/ listen only with telemetry.tls's listen_certificate "
                                             "and listen_private_key")
        if proto in ("tcp", "udp") and listens_to_every_interface(ep) and not allow_plain_any:
            raise ConfigError(path, key, ep, "a loopback listen such as 'tcp/127.0.0.1:7447', or tls/ with a "
                                             "telemetry.tls table: a plain listen on every interface exposes the "
                                             "command keys to the network (telemetry.allow_plain_listen_any = true "
                                             "says it is meant)")


def endpoint_ok(ep: str, *, listen: bool = False) -> bool:
    """Whether ``ep`` is a zenoh endpoint of a form ``hil.wire.session.parse_endpoint`` accepts."""
    try:
        parse_endpoint(ep, listen=listen)
    except ValueError:
        return False
    return True


def _login(path: str, tel: Table) -> str | None:
    """``telemetry.login``: the file is read now, so a missing or open one is found before the start."""
    if "login" not in tel.data:
        return None
    v = tel.string("login", None)
    try:
        read_login(v)
    except ValueError as err:
        raise ConfigError(path, "telemetry.login", v, f"a zenoh login file ({err})") from None
    return v


def _tls(path: str, tel: Table) -> dict[str, Any]:
    if "tls" not in tel.data:
        return {}
    raw = tel.data.pop("tls")
    try:
        return check_tls(raw)
    except (ValueError, TypeError) as err:
        raise ConfigError(path, "telemetry.tls", raw, f"zenoh TLS settings ({err})") from None


def _foxglove(path: str, tel: Table) -> str | None:
    if "foxglove" not in tel.data:
        return None
    v = tel.string("foxglove", None)
    m = re.match(r"^([A-Za-z0-9.:\[\]-]+):(\d{1,5})$", v)
    if not m or not 0 < int(m.group(2)) < 65536:
        raise ConfigError(path, "telemetry.foxglove", v, "'host:port' for the Foxglove WebSocket view, e.g. '127.0.0.1:8765'")
    return v
