"""The live Foxglove view of a real-time run: the recording's channels over the Foxglove WebSocket.

The sidecar owns one :class:`FoxgloveView` when ``[telemetry] foxglove = "host:port"`` is set
(real time only) and hands it every ``/telemetry`` sample, ``/stats`` object and ``/event``
object it records, as the very bytes the MCAP file gets. The channels carry the recording's
topics, schema names, JSON schemas and ``json`` message encoding, so one Foxglove layout
(``deploy/foxglove/hil-layout.json``) serves a live rig and a recorded run alike. Log times
are the recording's too (``t0 + t`` for a sample), and they are what a client's ``messageData``
frame carries as its timestamp.

The server (``foxglove-sdk``, Rust, its own threads outside the GIL) only publishes: no
capabilities are advertised, so there are no services, no client publishing, no parameters
and no playback control; commands go through ``hil cmd`` and its token, never the viewer.

Cost with no client connected: :meth:`FoxgloveView.publish` asks the channel whether anything
is subscribed (a call into Rust, about 1 µs) and returns; nothing is queued or encoded. With a
subscribed client a message is copied into that client's queue and the call returns (about
3-4 µs a message, plus about 5 µs to encode a sample when no recorder shares the encoding:
some 1 % of the sidecar's core at 1 kHz); the server's threads write the socket.

A slow client: each client has a queue of ``MESSAGE_BACKLOG`` data messages; when it is full
the server drops that client's *oldest* message (so a slow viewer sees gaps, never stale
data), and a client so slow that its control queue fills is disconnected. Neither ever blocks
:meth:`FoxgloveView.publish`, so the sidecar keeps draining the rings at its own pace and the
recording is unaffected.

Decisions taken here:

* The channels, their schemas and the sample encoding are the sample schema's
  (``hil.wire.schema.channels`` and ``RowEncoder``), the same the recorder writes;
  ``tests/test_foxglove.py`` holds the live bytes equal to the recorded ones.
* The view has its own ``foxglove.Context``: the SDK's global context would route its channels
  to any other sink opened in the process (and a second view in one process would clash on
  topic names).
* Port 0 is allowed here (an ephemeral port, read back from :attr:`FoxgloveView.port`) for
  tests; the rig config itself requires a port in 1..65535.
* A bracketed IPv6 host (``[::1]:8765``) is accepted; the brackets are stripped for binding.
* ``publish`` on an unknown topic is a ``ValueError``; after ``close()`` it is a silent no-op,
  because the sidecar's last drain may race its own shutdown path and a lost live message at
  the end of a run costs nothing (the recording has it).
* The SDK (0.30) accepts only the WebSocket subprotocol ``foxglove.sdk.v1``, the renamed
  ``foxglove.websocket.v1`` (same messages); a client that offers only the old name is refused
  with HTTP 400. Current Foxglove apps offer both.
* Foxglove's server name is ``hil <rig>``, so the connection dialog says which rig it is.
* Every ``/event`` published is also published on ``/log`` as ``foxglove.Log``
  (``hil.wire.schema.event_log``, as the recorder writes it), so Foxglove's Log panel lists the
  events live; :meth:`FoxgloveView.wants` on ``/event`` is true when either is subscribed, so the
  sidecar encodes an event for a client that watches only the Log panel.
* The end of a run: :meth:`FoxgloveView.close` first sends a status message (``CLOSE_REASON``,
  info level: Foxglove shows it in its problems list) and then stops the server, which sends
  every client a WebSocket close frame. foxglove-sdk 0.30 sends that frame without a status
  code (a client reads 1005, "no status received", never 1006, "abnormal closure"), and its
  Python API offers no way to choose one, so the status message is what says why. The SDK has
  no flush either: the status is given ``CLOSE_GRACE_S`` (50 ms, once per run, in the sidecar's
  shutdown, never in the loop) to leave before ``stop()``, which drops unsent messages.
"""
from __future__ import annotations

import json
import time
from collections.abc import Sequence

import foxglove

from hil.system.log import quiet_libraries
from hil.wire.schema import EVENT_TOPIC, LOG_TOPIC, TELEMETRY_TOPIC, ChannelSpec, RowEncoder, encode_json, event_log
from hil.wire.schema import number_texts
from hil.wire.schema import channels as _channels

MESSAGE_BACKLOG = 4096
"""Data messages queued per client before the oldest is dropped: about 4 s of samples at 1 kHz."""
CLOSE_REASON = "run ended"
"""The status message every client gets just before the server closes at the end of a run."""
CLOSE_GRACE_S = 0.05
"""Time the server's threads get to send that status before the server stops, s (once per run)."""


def parse_endpoint(endpoint: str) -> tuple[str, int]:
    """Split ``host:port`` (``[v6addr]:port`` too) into the host to bind and the port.

    Args:
        endpoint: e.g. ``"127.0.0.1:8765"``.

    Returns:
        ``(host, port)``.

    Raises:
        ValueError: if it is not ``host:port`` with a port in 0..65535.
    """
    host, sep, port_text = endpoint.rpartition(":") if isinstance(endpoint, str) else ("", "", "")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    if not sep or not host or not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise ValueError(f"Foxglove view endpoint {endpoint!r}: expected 'host:port' with a port "
                         "in 0..65535, e.g. '127.0.0.1:8765'")
    return host, int(port_text)


class FoxgloveView:
    """A publish-only Foxglove WebSocket server with the recording's channels.

    Args:
        endpoint: ``host:port`` to listen on (port 0: any free port, see :attr:`port`).
        rig: the rig's name, shown as the server's name.
        fields: the run's sample field names (the ``/telemetry`` schema and encoding).
        channels: the channels to serve; ``hil.wire.schema.channels(fields)`` if None.

    Attributes:
        endpoint: the endpoint as given.
        fields: the run's sample field names.
        port: the port actually listened on.
        published: messages handed to a subscribed channel so far, by topic.

    Raises:
        ValueError: if endpoint is not ``host:port`` or fields are invalid.
        OSError: if the server cannot listen there (the port is taken, the address is not
            local); the message names the endpoint.
    """

    def __init__(self, endpoint: str, *, rig: str, fields: Sequence[str],
                 channels: Sequence[ChannelSpec] | None = None) -> None:
        host, port = parse_endpoint(endpoint)
        self.endpoint = endpoint
        self.fields = tuple(fields)
        self._n = len(self.fields)
        self._rows = RowEncoder(self.fields)  # the recording's encoding: the test holds them byte-equal
        self._closed = False
        self.rig = rig
        specs = tuple(channels) if channels is not None else _channels(fields)
        self.published = {s.topic: 0 for s in specs}
        quiet_libraries()  # foxglove-sdk's "Dropping client ...: handshake failed" is debug noise (hil.system.log)
        self._context = foxglove.Context()
        self._channels: dict[str, foxglove.Channel] = {}
        try:
            self._server = foxglove.start_server(
                name=f"hil {rig}", host=host, port=port, context=self._context,
                capabilities=[], supported_encodings=[], services=[],
                message_backlog_size=MESSAGE_BACKLOG)
        except RuntimeError as err:  # the SDK's FoxgloveError is a RuntimeError
            raise OSError(f"cannot serve the Foxglove view on {endpoint}: {err}. Is another "
                          f"run (or another Foxglove server) listening on {endpoint}?") from None
        try:
            for s in specs:
                self._channels[s.topic] = foxglove.Channel(
                    s.topic, message_encoding=s.message_encoding, context=self._context,
                    schema=foxglove.Schema(name=s.schema_name, encoding=s.schema_encoding,
                                           data=s.schema))
        except BaseException:
            self.close()
            raise
        self.port: int = self._server.port

    def wants(self, topic: str) -> bool:
        """Whether a client is subscribed to topic now (so encoding a message is worth it).

        Args:
            topic: one of the served topics.

        Returns:
            True if some client would receive a message published there; False after close.
        """
        if self._closed:
            return False
        if topic == EVENT_TOPIC and self._has_sinks(LOG_TOPIC):
            return True  # the Log panel's copy is made from the event
        return self._has_sinks(topic)

    def _has_sinks(self, topic: str) -> bool:
        channel = self._channels.get(topic)
        return channel is not None and channel.has_sinks()

    def publish(self, topic: str, payload: bytes, log_time_ns: int) -> None:
        """Send one message to the clients subscribed to topic; never waits for a client.

        Args:
            topic: one of the served topics.
            payload: the message as the recording holds it (JSON bytes).
            log_time_ns: its log time, ns since the Unix epoch (the recording's).

        Raises:
            ValueError: if topic is not served or payload is not bytes.
        """
        if self._closed:
            return
        channel = self._channels.get(topic)
        if channel is None:
            raise ValueError(f"FoxgloveView.publish: topic {topic!r} is not served; expected "
                             f"one of {sorted(self._channels)}")
        if not isinstance(payload, (bytes, bytearray, memoryview)):
            raise ValueError(f"FoxgloveView.publish: payload must be bytes (the recorded JSON "
                             f"message), got {type(payload).__name__}")
        if topic == EVENT_TOPIC and self._has_sinks(LOG_TOPIC):
            self._publish_log(bytes(payload), int(log_time_ns))
        if not channel.has_sinks():
            return  # nobody subscribed: skip the copy into Rust
        channel.log(bytes(payload), log_time=int(log_time_ns))
        self.published[topic] += 1

    def _publish_log(self, event: bytes, log_time_ns: int) -> None:
        """The event again on ``/log`` as ``foxglove.Log`` (events are rare: decoding is cheap here)."""
        try:
            d = json.loads(event)
        except ValueError:
            return  # not JSON: the recording's /event has the same bytes, and no /log entry either
        if isinstance(d, dict):
            self._channels[LOG_TOPIC].log(encode_json(event_log(d, log_time_ns, self.rig)), log_time=log_time_ns)
            self.published[LOG_TOPIC] = self.published.get(LOG_TOPIC, 0) + 1

    def publish_samples(self, rows: Sequence[Sequence[float]], t0_ns: int,
                        texts: Sequence[Sequence[str]] | None = None) -> None:
        """Publish samples on ``/telemetry``, one message each, encoded as the recording's.

        Nothing is encoded while no client is subscribed to ``/telemetry``.

        Args:
            rows: samples of ``len(fields)`` floats; ``row[0]`` is the sample time t in s.
            t0_ns: epoch of t = 0, in ns (log time = t0_ns + t).
            texts: optionally ``hil.wire.schema.number_texts(row)`` of every row, already computed.

        Raises:
            ValueError: if a row or texts does not match the fields.
        """
        if not self.wants(TELEMETRY_TOPIC):
            return
        if texts is None:
            texts = [number_texts(r) for r in rows]
        elif len(texts) != len(rows):
            raise ValueError(f"publish_samples got {len(texts)} texts for {len(rows)} rows")
        encode, n = self._rows.encode_texts, self._n
        log = self._channels[TELEMETRY_TOPIC].log
        for row, text in zip(rows, texts):
            if len(text) != n:
                raise ValueError(f"sample row has {len(text)} values, expected {n} "
                                 f"({', '.join(self.fields)})")
            log(encode(text), log_time=t0_ns + round(row[0] * 1e9))
        self.published[TELEMETRY_TOPIC] += len(rows)

    def close(self) -> None:
        """Stop the server and close the channels (idempotent): clients get a status message saying
        the run ended (:data:`CLOSE_REASON`), then a WebSocket close frame."""
        if self._closed:
            return
        self._closed = True
        try:
            server = getattr(self, "_server", None)
            if server is not None:
                try:
                    server.publish_status(CLOSE_REASON, foxglove.websocket.StatusLevel.Info, id="hil-run-ended")
                    # the SDK has no flush and stop() drops what its writer threads have not sent yet
                    time.sleep(CLOSE_GRACE_S)
                finally:
                    server.stop()
        finally:
            for channel in self._channels.values():
                channel.close()

    def __enter__(self) -> FoxgloveView:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
