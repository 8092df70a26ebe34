"""What the sidecar process is given: one frozen, picklable configuration that crosses a ``spawn``.

It is checked when built, in the parent, so a bad value fails there with its name rather than in
the child where no one sees it.
"""
from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from hil.telemetry.live import DEFAULT_EVENT_HISTORY, DEFAULT_LIVE_RATE_HZ
from hil.wire.schema import STATE_FIELDS


@dataclass(frozen=True)
class SidecarConfig:
    """Everything the sidecar process needs; picklable, so it crosses a ``spawn``.

    Attributes:
        rig: rig name (zenoh keys, metadata).
        controller: controller name (state, metadata).
        fields: sample field names; ``fields[0]`` is ``"t"`` and ``STATE_FIELDS`` are present.
        mode_names: names of the values of the ``mode`` field (an index).
        record_path: MCAP output path, or None for no recording.
        listen: zenoh endpoints to listen on.
        connect: zenoh endpoints to connect to.
        telemetry_enabled: publish over zenoh at all.
        sample_ring: name of the :class:`SampleRing`.
        sample_capacity: its capacity in samples.
        message_ring: name of the :class:`MessageRing`.
        message_capacity: its capacity in messages.
        message_slot_size: its slot size in bytes.
        t0_epoch_ns: Unix time in ns of sample time t = 0.
        state_hz: rate of ``hil/<rig>/state`` snapshots per second of sample time.
        batch_period_s: wall time between drains in :func:`run_sidecar`.
        command_ring: name of the command ring (``hil.wire.commands``), or None for no commands.
        reply_ring: name of the reply ring; given together with command_ring.
        token: the rig's command token; required with the rings. Never published or recorded.
        info: JSON-able description of the run for ``hil/<rig>/info`` (rig config text and
            path, versions, devices); the sidecar adds the latest state and its pid.
        tls: zenoh TLS settings (``hil.wire.session.TLS_KEYS``), empty for none.
        reply_timeout_s: how long the loop has to answer a command.
        foxglove: ``host:port`` the live Foxglove WebSocket view listens on, or None (off).
        sync_flushes: fdatasync the recording at every periodic flush (real time); False in
            lockstep, where only the finished file is synced (``McapRecorder``).
        live_rate_hz: samples per second of sample time published live (zenoh, Foxglove);
            None publishes every sample. The recording keeps every sample either way.
        event_history: events kept for late joiners, answered in ``hil/<rig>/info``.
        split_every_s: sample time per recording part (``hil.telemetry.split``), None: one file.
    """

    rig: str
    controller: str
    fields: tuple[str, ...]
    mode_names: tuple[str, ...]
    record_path: str | None
    listen: tuple[str, ...]
    connect: tuple[str, ...]
    telemetry_enabled: bool
    sample_ring: str
    sample_capacity: int
    message_ring: str
    message_capacity: int
    message_slot_size: int
    t0_epoch_ns: int
    state_hz: float = 30.0
    batch_period_s: float = 0.02
    command_ring: str | None = None
    reply_ring: str | None = None
    token: str | None = field(default=None, repr=False)
    info: Mapping[str, Any] = field(default_factory=dict)
    tls: Mapping[str, str | bool] = field(default_factory=dict)
    #: the zenoh usrpwd login file (``hil.wire.session.read_login``), or None
    login: str | None = None
    reply_timeout_s: float = 2.0
    foxglove: str | None = None
    #: what decides the run (``hil.telemetry.provenance.rerun_record``): recorded as metadata and an attachment
    rerun: Mapping[str, Any] = field(default_factory=dict)
    sync_flushes: bool = True
    live_rate_hz: float | None = None
    event_history: int = DEFAULT_EVENT_HISTORY
    split_every_s: float | None = None

    def __post_init__(self) -> None:
        for name in ("fields", "mode_names", "listen", "connect"):
            value = getattr(self, name)
            if isinstance(value, str):
                raise ValueError(f"SidecarConfig.{name} must be a sequence of str, got the "
                                 f"string {value!r}")
            object.__setattr__(self, name, tuple(value))
        if not self.fields or self.fields[0] != "t":
            raise ValueError(f"SidecarConfig.fields must start with 't' (sample time, s), got "
                             f"{list(self.fields)[:3]}")
        missing = [f for f in STATE_FIELDS if f not in self.fields]
        if missing:
            raise ValueError(f"SidecarConfig.fields lacks {missing}: the state snapshot needs "
                             f"all of {list(STATE_FIELDS)}")
        if not (self.state_hz > 0 and math.isfinite(self.state_hz)):
            raise ValueError(f"SidecarConfig.state_hz = {self.state_hz!r}: expected > 0")
        if not (self.batch_period_s > 0 and math.isfinite(self.batch_period_s)):
            raise ValueError(f"SidecarConfig.batch_period_s = {self.batch_period_s!r}: "
                             "expected > 0")
        if (self.command_ring is None) != (self.reply_ring is None):
            raise ValueError("SidecarConfig.command_ring and reply_ring go together: got "
                             f"command_ring={self.command_ring!r}, reply_ring={self.reply_ring!r}")
        if self.command_ring is not None and not (isinstance(self.token, str) and self.token):
            raise ValueError("SidecarConfig.token is required with command_ring: expected the "
                             "rig's command token (hil.telemetry.token.load_or_create_token)")
        for name in ("info", "tls"):
            value = getattr(self, name)
            if not isinstance(value, Mapping):
                raise ValueError(f"SidecarConfig.{name} = {value!r}: expected a mapping")
            # a plain dict pickles across the spawn; a check now beats a failure in the child
            object.__setattr__(self, name, dict(value))
        try:
            json.dumps(self.info)
        except (TypeError, ValueError) as err:
            raise ValueError(f"SidecarConfig.info must be JSON-able: {err}") from None
        if not (self.reply_timeout_s > 0 and math.isfinite(self.reply_timeout_s)):
            raise ValueError(f"SidecarConfig.reply_timeout_s = {self.reply_timeout_s!r}: "
                             "expected > 0")
        if self.live_rate_hz is not None and not (self.live_rate_hz > 0 and math.isfinite(self.live_rate_hz)):
            raise ValueError(f"SidecarConfig.live_rate_hz = {self.live_rate_hz!r}: expected > 0 or None")
        if self.split_every_s is not None and not (self.split_every_s > 0 and math.isfinite(self.split_every_s)):
            raise ValueError(f"SidecarConfig.split_every_s = {self.split_every_s!r}: expected > 0 s or None")
        if isinstance(self.event_history, bool) or not isinstance(self.event_history, int) or self.event_history < 0:
            raise ValueError(f"SidecarConfig.event_history = {self.event_history!r}: expected an integer >= 0")


def sidecar_options(telemetry: Any, *, lockstep: bool) -> dict[str, Any]:
    """The recording and live-view fields of a :class:`SidecarConfig` from a rig's ``[telemetry]``.

    Args:
        telemetry: the rig's telemetry config (``hil.config.telemetry.TelemetrySettings``; a
            plain ``TelemetryConfig`` gets the defaults).
        lockstep: whether the run is lockstep (then the periodic flushes are not synced).

    Returns:
        ``sync_flushes``, ``live_rate_hz``, ``event_history`` and ``split_every_s`` keyword arguments.
    """
    return {"sync_flushes": not lockstep,
            "live_rate_hz": getattr(telemetry, "live_rate_hz", DEFAULT_LIVE_RATE_HZ),
            "event_history": getattr(telemetry, "event_history", DEFAULT_EVENT_HISTORY),
            "split_every_s": getattr(telemetry, "split_every_s", None)}
