"""The telemetry sidecar: drains the shared-memory rings into MCAP and zenoh.

In real time it is its own process (:func:`run_sidecar`), so the control loop stays the only
busy Python thread of its process; in lockstep the runtime calls :meth:`Sidecar.drain`
synchronously every few hundred ticks. Either way the same object does the work:

- every sample goes to the MCAP ``/telemetry`` channel and, at most ``live_rate_hz`` a second
  of sample time (``hil.telemetry.live``) in batches of at most ``MAX_ROWS_PER_BATCH``, to
  ``hil/<rig>/telemetry`` and the Foxglove view;
- about ``state_hz`` times per second of *sample* time (so lockstep behaves like real time)
  a snapshot of the sample goes to ``hil/<rig>/state``;
- ``MSG_STATS`` / ``MSG_EVENT`` messages (JSON objects) go to ``/stats`` / ``/event`` and to
  ``hil/<rig>/stats`` / ``hil/<rig>/event``; the last ``event_history`` events are kept and
  answered in ``hil/<rig>/info`` for viewers that join late. Their log time is their own ``"t"`` (s of sample
  time) when they carry one, else the time of the newest sample drained so far;
- when a ring has refused pushes since the last drain, a ``telemetry_dropped`` event says how
  many, so a recording with holes says so itself;
- with a command ring and a reply ring (and telemetry on), a :class:`~hil.telemetry.command_server.CommandServer`
  serves ``hil/<rig>/cmd/<verb>`` and ``hil/<rig>/info`` on the publisher's session; the
  verified commands it refuses itself become ``command`` events like the loop's (at most ten
  a second), and every refusal is counted into one ``command_refusals`` event per second
  (``hil.telemetry.refusals``);
- if the recorder fails (a full disk), a ``recording_stopped`` event goes out on zenoh (and
  the Foxglove view) only, the failure is logged at ERROR level, and telemetry goes on;
- with ``cfg.foxglove`` set (real time only), a :class:`~hil.telemetry.foxglove_view.FoxgloveView` serves
  the same ``/telemetry``, ``/stats`` and ``/event`` messages, with the same log times, over the
  Foxglove WebSocket protocol. It is started after zenoh and before the first drain; a port
  already taken fails the start with an ``OSError`` naming the endpoint.

Decisions taken here:

* The view gets exactly what the recorder gets, not the zenoh messages: the zenoh state
  snapshots and row batches are zenoh's own shape, and one Foxglove layout must fit the live
  view and the file. The one exception is ``recording_stopped``, which the file cannot hold.
* The view does not need zenoh: ``telemetry_enabled = false`` (``--no-telemetry``) with
  ``foxglove`` set still serves the view.
* A drain emits only the sidecar events queued when it began (issue 17, High 2): events that
  other threads add meanwhile wait for the next drain, so no stream of them can keep the drain
  from returning to the rings.
"""
from __future__ import annotations

import json
import logging
import math
import os
import signal
from collections import deque
from collections.abc import Mapping, Sequence
from multiprocessing.connection import Connection
from types import FrameType
from typing import Any

from hil.telemetry.command_server import CommandServer
from hil.telemetry.foxglove_view import FoxgloveView
from hil.telemetry.live import Decimator, EventHistory
from hil.telemetry.publisher import TelemetryPublisher
from hil.telemetry.recorder import McapRecorder
from hil.telemetry.sidecar_config import SidecarConfig
from hil.telemetry.split import SplitRecorder
from hil.wire.commands import COMMAND_RING_CAPACITY, COMMAND_SLOT_SIZE
from hil.wire.ring import MSG_EVENT, MSG_STATS, MessageRing, SampleRing
from hil.wire.schema import EVENT_TOPIC, STATE_FIELDS, STATS_TOPIC, TELEMETRY_TOPIC, encode_json, number_texts
from hil.wire.session import read_login

log = logging.getLogger(__name__)

MAX_ROWS_PER_BATCH = 250
"""Rows per telemetry message: bounds a payload (~60 kB at 13 fields) after a long lockstep drain."""


class StateThrottle:
    """Picks the samples that become state snapshots: one per ``period_s`` of sample time.

    Sample time, not wall time, so a lockstep drain of several seconds of samples yields the
    same snapshots as real time would.

    Args:
        period_s: sample time between snapshots.
    """

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self._next_t: float | None = None

    def due(self, rows: Sequence[Sequence[float]]) -> list[Sequence[float]]:
        """The rows (``row[0]`` = t in s) at which a snapshot is due, in order.

        Args:
            rows: consecutive samples, oldest first.

        Returns:
            The chosen rows.
        """
        chosen = []
        nxt = self._next_t
        for row in rows:
            t = row[0]
            if nxt is not None and t < nxt:
                continue
            chosen.append(row)
            # Stay on the grid unless the run jumped ahead (then restart from this sample).
            nxt = nxt + self.period_s if nxt is not None and t < nxt + self.period_s \
                else t + self.period_s
        self._next_t = nxt
        return chosen


class Sidecar:
    """Drains one run's rings into its recorder and publisher.

    Args:
        cfg: the run's sidecar configuration; the rings must already exist.

    Raises:
        FileNotFoundError: if a ring does not exist.
        ValueError: if a ring's geometry differs from cfg.
        zenoh.ZError: if the zenoh session cannot be opened.
        OSError: if the Foxglove view cannot listen on ``cfg.foxglove`` (the message names it).
    """

    def __init__(self, cfg: SidecarConfig) -> None:
        self.cfg = cfg
        self.samples_drained = 0
        self.messages_drained = 0
        self.bad_messages = 0
        self._closed = False
        self._last_t = 0.0
        self._state_throttle = StateThrottle(1.0 / cfg.state_hz)
        self._live = Decimator(cfg.live_rate_hz)
        self._history = EventHistory(cfg.event_history)
        self._state_idx = tuple(cfg.fields.index(f) for f in STATE_FIELDS)
        self._dropped_seen = [0, 0]
        # sample time 0 on the wall clock: the config's estimate until the run's "info" event
        # (pushed just before the loop's first tick) gives the real one
        self._t0_ns = cfg.t0_epoch_ns
        self._recorder: McapRecorder | SplitRecorder | None = None
        self._publisher: TelemetryPublisher | None = None
        self._server: CommandServer | None = None
        self._view: FoxgloveView | None = None
        self._command_rings: list[MessageRing] = []
        # filled from zenoh's and the command server's threads; deque appends are atomic
        self._pending_events: deque[dict[str, Any]] = deque()
        self._controller = cfg.controller
        self._latest_state: dict[str, Any] | None = None
        self._samples = SampleRing.attach(cfg.sample_ring, len(cfg.fields), cfg.sample_capacity)
        try:
            self._messages = MessageRing.attach(cfg.message_ring, cfg.message_capacity,
                                                cfg.message_slot_size)
            if cfg.record_path is not None:
                meta = {"mode_names": json.dumps(list(cfg.mode_names)), "t0_epoch_ns": str(cfg.t0_epoch_ns)}
                if cfg.split_every_s is not None:
                    self._recorder = SplitRecorder(
                        cfg.record_path, split_every_s=cfg.split_every_s, rig=cfg.rig, controller=cfg.controller,
                        fields=cfg.fields, metadata=meta, rerun=cfg.rerun, sync_flushes=cfg.sync_flushes)
                else:
                    self._recorder = McapRecorder(
                        cfg.record_path, rig=cfg.rig, controller=cfg.controller, fields=cfg.fields,
                        metadata=meta, rerun=cfg.rerun, sync_flushes=cfg.sync_flushes)
            if cfg.telemetry_enabled:
                self._publisher = TelemetryPublisher(cfg.rig, listen=cfg.listen, connect=cfg.connect,
                                                     tls=cfg.tls or None,
                                                     login=read_login(cfg.login) if cfg.login else None)
                if cfg.command_ring is not None and cfg.reply_ring is not None:
                    for name in (cfg.command_ring, cfg.reply_ring):
                        self._command_rings.append(MessageRing.attach(
                            name, COMMAND_RING_CAPACITY, COMMAND_SLOT_SIZE))
                    assert cfg.token is not None  # checked by SidecarConfig
                    self._server = CommandServer(
                        self._publisher.session, cfg.rig, cfg.token, *self._command_rings,
                        info=self.info, on_event=self.report_event,
                        reply_timeout_s=cfg.reply_timeout_s)
            if cfg.foxglove is not None:
                self._view = FoxgloveView(cfg.foxglove, rig=cfg.rig, fields=cfg.fields)
        except BaseException:
            self._release()
            raise

    def info(self) -> dict[str, Any]:
        """The ``hil/<rig>/info`` object: the run's description, latest state, this pid.

        Returns:
            ``cfg.info`` plus ``rig``, ``controller``, ``state`` (the latest
            ``hil/<rig>/state`` snapshot, None before the first sample), ``events`` (the last
            ``cfg.event_history`` events, oldest first, as published on ``hil/<rig>/event``),
            ``events_seen`` (all events so far) and ``sidecar_pid``.
        """
        return {**self.cfg.info, "rig": self.cfg.rig, "controller": self._controller,
                "state": self._latest_state, "events": self._history.snapshot(),
                "events_seen": self._history.seen, "sidecar_pid": os.getpid()}

    def report_event(self, event: Mapping[str, Any]) -> None:
        """Queue an event of the sidecar's own for the next drain (thread-safe).

        It is recorded and published like the loop's events; without a ``"t"`` it gets the
        newest sample time.

        Args:
            event: a JSON-able event object with a ``"kind"``.
        """
        self._pending_events.append(dict(event))

    def _log_time_ns(self, t_s: float) -> int:
        return self._t0_ns + round(t_s * 1e9)

    def drain(self) -> int:
        """Take everything pending and record/publish it.

        Returns:
            The number of samples and messages taken.

        Raises:
            RuntimeError: after ``close()``.
        """
        if self._closed:
            raise RuntimeError("Sidecar.drain() after close()")
        rows = self._samples.pop()
        messages = self._messages.pop()
        for kind, payload in messages:
            if kind == MSG_EVENT and b'"t0_epoch_ns"' in payload:
                try:
                    self._t0_ns = int(json.loads(payload)["t0_epoch_ns"])
                except (ValueError, KeyError, TypeError):
                    pass  # a malformed message is counted when it is handled below
        if rows:
            # Formatting the floats is most of either encoding's cost: do it once for both.
            sinks = sum((self._recorder is not None, self._publisher is not None,
                         self._view is not None and self._view.wants(TELEMETRY_TOPIC)))
            texts = [number_texts(r) for r in rows] if sinks > 1 else None
            self._record("write_samples", rows, self._t0_ns, texts)
            # live viewers get the decimated stream, the file every sample
            keep = self._live.pick(rows)
            live_rows, live_texts = rows, texts
            if len(keep) != len(rows):
                live_rows = [rows[i] for i in keep]
                live_texts = None if texts is None else [texts[i] for i in keep]
            if self._view is not None and live_rows:
                self._view.publish_samples(live_rows, self._t0_ns, live_texts)
            if self._publisher is not None:
                for k in range(0, len(live_rows), MAX_ROWS_PER_BATCH):
                    end = k + MAX_ROWS_PER_BATCH
                    self._publisher.publish_samples(self.cfg.fields, live_rows[k:end],
                                                    None if live_texts is None else live_texts[k:end])
                for row in self._state_throttle.due(rows):
                    self._publisher.publish_state(self.state_of(row))
            self._last_t = rows[-1][0]
            self._latest_state = self.state_of(rows[-1])
        for kind, payload in messages:
            self._handle_message(kind, payload)
        summary = self._server.refusals.summary() if self._server is not None else None
        if summary is not None:
            self._pending_events.append(summary)
        # only what was queued when this drain began: a flood of events cannot keep it here
        for _ in range(len(self._pending_events)):
            event = self._pending_events.popleft()
            t = event.setdefault("t", self._last_t)
            t_s = t if isinstance(t, (int, float)) and math.isfinite(t) else self._last_t
            self._emit(MSG_EVENT, event, self._log_time_ns(t_s))
        self._report_drops()
        self._check_recorder()
        self.samples_drained += len(rows)
        self.messages_drained += len(messages)
        return len(rows) + len(messages)

    def state_of(self, row: Sequence[float]) -> dict[str, Any]:
        """The ``hil/<rig>/state`` snapshot of one sample.

        Args:
            row: one sample of the run's fields.

        Returns:
            ``{"t", "f", "fd", "x", "x_cmd", "controller", "mode", "contact"}`` with the mode by
            name (``"mode<i>"`` when the index has no name).
        """
        t, f, fd, x, x_cmd, mode, contact = (row[i] for i in self._state_idx)
        names = self.cfg.mode_names
        i = int(mode) if math.isfinite(mode) else -1
        return {"t": t, "f": f, "fd": fd, "x": x, "x_cmd": x_cmd,
                "controller": self._controller,
                "mode": names[i] if 0 <= i < len(names) else f"mode{i}",
                "contact": bool(contact)}

    def _handle_message(self, kind: int, payload: bytes) -> None:
        try:
            d = json.loads(payload)
        except ValueError as err:
            self.bad_messages += 1
            log.warning("sidecar: message of kind %d is not JSON (%s): %r", kind, err,
                        payload[:80])
            return
        if not isinstance(d, dict) or kind not in (MSG_STATS, MSG_EVENT):
            self.bad_messages += 1
            log.warning("sidecar: dropped message of kind %d: expected kind %d (stats) or %d "
                        "(event) holding a JSON object, got %s", kind, MSG_STATS, MSG_EVENT,
                        type(d).__name__)
            return
        t = d.get("t")
        t_s = t if isinstance(t, (int, float)) and math.isfinite(t) else self._last_t
        self._emit(kind, d, self._log_time_ns(t_s))

    def _emit(self, kind: int, d: dict[str, Any], log_time_ns: int) -> None:
        if kind == MSG_STATS:
            self._record("write_stats", d, log_time_ns)
            self._show(STATS_TOPIC, d, log_time_ns)
            if self._publisher is not None:
                self._publisher.publish_stats(d)
        else:
            self._follow_controller(d)
            self._history.add(d)
            self._record("write_event", d, log_time_ns)
            self._show(EVENT_TOPIC, d, log_time_ns)
            if self._publisher is not None:
                self._publisher.publish_event(d)

    def _show(self, topic: str, d: Mapping[str, Any], log_time_ns: int) -> None:
        """Publish a stats or event object on the Foxglove view, encoded as the recorder does."""
        if self._view is not None and self._view.wants(topic):
            try:
                payload = encode_json(d)
            except TypeError:
                return  # the recorder has already refused it; the view shows what the file holds
            self._view.publish(topic, payload, log_time_ns)

    def _follow_controller(self, d: Mapping[str, Any]) -> None:
        """After the loop reports a switch it made, state and info name the new controller."""
        if (d.get("kind") == "command" and d.get("verb") == "switch_controller"
                and d.get("accepted") is True and d.get("by") == "loop"):
            args = d.get("args")
            if isinstance(args, list) and args and isinstance(args[0], str):
                self._controller = args[0]

    def _record(self, method: str, *args: Any) -> None:
        if self._recorder is None:
            return
        try:
            getattr(self._recorder, method)(*args)
        except OSError as err:
            # a recorder that raises (rather than setting .failure) is stopped the same way
            self._stop_recording(f"{type(err).__name__}: {err}")

    def _check_recorder(self) -> None:
        failure = getattr(self._recorder, "failure", None)
        if self._recorder is not None and failure is not None:
            self._stop_recording(str(failure))

    def _stop_recording(self, failure: str) -> None:
        """The recording cannot go on: say so on zenoh and in the journal, keep telemetry."""
        recorder, self._recorder = self._recorder, None
        if recorder is None:
            return
        # the sidecar process's ``hil`` logger (hil.system.log, set up by hil.launch) writes this
        # to stderr, which is the journal under systemd; its text keeps its own "hil: " prefix
        log.error("hil: sidecar: %s; telemetry goes on", failure)
        stopped = {"t": self._last_t, "kind": "recording_stopped", "reason": failure}
        self._history.add(stopped)
        if self._publisher is not None:
            self._publisher.publish_event(stopped)
        self._show(EVENT_TOPIC, stopped, self._log_time_ns(self._last_t))
        try:
            recorder.finish()
        except Exception as err:  # noqa: BLE001 - what was written stays readable up to its last chunk
            log.error("hil: sidecar: finishing %s after its failure: %s", self.cfg.record_path,
                      err)

    def _report_drops(self) -> None:
        for i, (ring, what) in enumerate(((self._samples, "samples"),
                                          (self._messages, "messages"))):
            total = ring.dropped
            if total > self._dropped_seen[i]:
                event = {"t": self._last_t, "kind": "telemetry_dropped", "ring": what,
                         "count": total - self._dropped_seen[i], "total": total}
                self._dropped_seen[i] = total
                self._emit(MSG_EVENT, event, self._log_time_ns(self._last_t))

    def close(self) -> None:
        """Stop serving commands, drain what is left, finish the MCAP file, close the Foxglove
        view, zenoh and the rings (idempotent)."""
        if self._closed:
            return
        try:
            if self._server is not None:
                self._server.close()  # its last refusals are drained below
                summary = self._server.refusals.summary(force=True)
                if summary is not None:
                    self._pending_events.append(summary)
        finally:
            try:
                self.drain()
            finally:
                self._closed = True
                self._release()

    def _release(self) -> None:
        try:
            if self._server is not None:
                self._server.close()
            if self._recorder is not None:
                self._recorder.finish()
        finally:
            try:
                if self._view is not None:
                    self._view.close()
            finally:
                try:
                    if self._publisher is not None:
                        self._publisher.close()
                finally:
                    self._samples.close()
                    for ring in (getattr(self, "_messages", None), *self._command_rings):
                        if ring is not None:
                            ring.close()

    def __enter__(self) -> Sidecar:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def run_sidecar(cfg: SidecarConfig, stop: Connection, ready: Connection | None = None) -> None:
    """Main of the sidecar process: drain every ``batch_period_s`` until told to stop.

    The parent holds the write end of ``stop`` (a ``multiprocessing.Pipe(duplex=False)``) and
    sends any small message to end the run: unlike an ``Event``, whose lock a SIGKILLed or
    SIGSTOPped sidecar can take with it (so the parent's ``set()`` hangs), a send of a few
    bytes into a pipe never blocks, and the parent's death is an EOF here.

    SIGINT, SIGHUP, SIGQUIT, SIGTSTP, SIGTTIN and SIGTTOU are ignored: a Ctrl-C, a closed
    terminal, a Ctrl-\\ or a Ctrl-Z reaches
    the whole process group, and the parent coordinates the stop, so the recording is finished
    rather than cut or frozen while the loop runs. SIGTERM ends the loop and the file is still
    finished. If the parent ends without a stop message (EOF on ``stop``, or ``os.getppid()``
    changes), a ``recording_ended`` event with ``"clean": false`` is recorded and published
    before the file is finished.

    Args:
        cfg: the run's sidecar configuration.
        stop: read end of the stop pipe.
        ready: if given, the write end of a pipe: ``"ready"`` is sent once the rings are
            attached, the file is open, zenoh is up and the Foxglove view listens (SIGINT
            etc. already ignored), then it is closed.
    """
    for signum in (signal.SIGINT, signal.SIGHUP, signal.SIGQUIT, signal.SIGTSTP, signal.SIGTTIN, signal.SIGTTOU):
        signal.signal(signum, signal.SIG_IGN)
    terminated: list[int] = []

    def _on_term(signum: int, _frame: FrameType | None) -> None:
        terminated.append(signum)

    signal.signal(signal.SIGTERM, _on_term)
    parent = os.getppid()
    sidecar = Sidecar(cfg)
    try:
        if ready is not None:
            ready.send("ready")
            ready.close()
        while True:
            orphaned = False
            if stop.poll(cfg.batch_period_s):
                try:
                    stop.recv()
                    break   # told to stop: the loop has sent its last events
                except (EOFError, OSError):
                    orphaned = True
            sidecar.drain()
            if terminated:
                log.warning("sidecar: SIGTERM, finishing the recording")
                break
            if orphaned or os.getppid() != parent:
                log.warning("sidecar: parent process %d is gone, finishing the recording",
                            parent)
                sidecar.report_event({
                    "kind": "recording_ended", "clean": False,
                    "why": f"the control process (pid {parent}) ended without a stop: the "
                           "recording ends here without a safe stop"})
                break
    finally:
        sidecar.close()
