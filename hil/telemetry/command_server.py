"""Commands with authority: zenoh queryables served by the sidecar, a mailbox to the loop.

A client (``hil cmd``) queries ``hil/<rig>/cmd/<verb>`` (``hil.wire.keys.CMD_KEY``) with a signed
request (``hil.wire.command_auth``: an HMAC made with the rig's token over rig, verb, arguments,
a nonce, a timestamp and this run's id; the token itself never travels). The
:class:`CommandServer` verifies the signature, the rig, the verb, the run id, the timestamp
window and that the nonce is new, then checks the arguments (``hil.wire.commands``), and only a
well-formed, authorized command reaches the control loop, through the command ring; the loop
answers through the reply ring. Every answer is signed (``hil.wire.command_auth.sign_reply``)
so that ``hil cmd`` tells it from an impersonator's.

``hil/<rig>/info`` without a payload answers anyone with the public part of the run's
description (:data:`PUBLIC_INFO_KEYS`, plus ``run_id`` and its ``run_mac``); with a signed
``info`` request it answers with everything (the config text and path, versions, device
URLs, the PIDs).

Zenoh runs every queryable callback of a session on one thread, one after the other. So a
callback only puts the query into a bounded queue (a full queue drops it unanswered and counts
it ``overloaded``); one worker thread verifies and pushes; one answering thread polls the reply
ring and answers parked queries, or times them out. Refusals are counted by reason
(:class:`~hil.telemetry.refusals.RefusalLog`) and summarised once a second; only a *verified*
command's refusal also becomes its own ``command`` event (rate-limited).

Decisions taken here:

* The public info is ``rig``, ``controller``, ``controllers``, ``rate_hz``, ``lockstep``,
  ``state`` and the recent ``events`` with ``events_seen`` (the live state and the events are on
  ``hil/<rig>/state`` and ``hil/<rig>/event`` for anyone anyway; a late ``hil watch`` needs
  them) with ``run_id`` and
  ``run_mac``: what ``hil watch`` and a ``hil cmd`` need to find and verify the rig. The config
  text and path, the device URLs, the versions and the PIDs are for token holders (issue 17,
  Low 18): they map the lab's network and processes for an attacker.
* The queue holds :data:`QUEUE_DEPTH` = 64 queries: at a few hundred microseconds each that is
  well under the 20 ms between drains, and a flood beyond it costs one ``put_nowait`` per query.
* A refusal of an unverified query is never its own event (issue 17, High 2): only counted.
"""
from __future__ import annotations

import itertools
import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from typing import Any

import zenoh

from hil.telemetry.refusals import RefusalLog
from hil.telemetry.token import token_dir
from hil.wire.command_auth import (WINDOW_S, AuthError, NonceMemory, SignedRequest, check_mac, new_run_id,
                                   parse_request, run_mac, sign_reply)
from hil.wire.commands import (MAX_ARG_CHARS, MSG_COMMAND, MSG_REPLY, CommandError, Reply, check_args, compact,
                               decode_reply, encode_request)
from hil.wire.keys import CMD_KEY, INFO_KEY
from hil.wire.ring import MessageRing
from hil.wire.schema import encode_json

log = logging.getLogger(__name__)

TOKEN_REFUSAL = ("refused: this command is not signed with this rig's token (hil cmd finds the "
                 "token in {dir} when run by a member of the daemon's group, or pass --token-file)")
"""The answer to a command whose MAC does not verify; ``{dir}`` says where the token is."""
PUBLIC_INFO_KEYS = ("rig", "controller", "controllers", "rate_hz", "lockstep", "state", "events", "events_seen")
"""What ``hil/<rig>/info`` shows anyone; a signed ``info`` request gets everything."""
QUEUE_DEPTH = 64
"""Queries waiting for the worker; more are dropped unanswered (counted ``overloaded``)."""
_JSON_ENCODING = "application/json"
_STOP = object()


@dataclass
class _Parked:
    query: zenoh.Query
    verb: str
    args: list[str]
    nonce: str
    deadline: float


class CommandServer:
    """Serves ``hil/<rig>/cmd/<verb>`` and ``hil/<rig>/info`` on an open zenoh session.

    Args:
        session: the open session (the sidecar's publisher's); it outlives the server.
        rig: rig name.
        token: the rig's command token (the HMAC key; never sent).
        command_ring: attached command ring; this server is its only producer.
        reply_ring: attached reply ring; this server is its only consumer.
        info: returns the JSON-able full info object; called on the worker thread.
        on_event: receives the server's events (a verified command it refused, as
            ``{"kind": "command", "verb", "args", "accepted": False, "reason", "by": "sidecar"}``);
            called on the server's threads, so it must be thread-safe.
        reply_timeout_s: how long the loop has to answer a command.
        token_location: where ``hil cmd`` finds the token, for the refusal text (default:
            ``hil.telemetry.token.token_dir()`` of this process).
        poll_s: wait between polls of the reply ring while commands are pending.
        run_id: this run's id (default: a fresh random one).
        window_s: the timestamp window either side of this host's clock, s.

    Raises:
        ValueError: on a bad rig name, empty token or non-positive timeout.
        zenoh.ZError: if the queryables cannot be declared.
    """

    def __init__(self, session: zenoh.Session, rig: str, token: str,
                 command_ring: MessageRing, reply_ring: MessageRing, *,
                 info: Callable[[], Mapping[str, Any]], on_event: Callable[[dict[str, Any]], None],
                 reply_timeout_s: float = 2.0, token_location: str | None = None,
                 poll_s: float = 0.005, run_id: str | None = None,
                 window_s: float = WINDOW_S) -> None:
        if not isinstance(rig, str) or not rig or any(c in rig for c in "/*$?#"):
            raise ValueError(f"rig name {rig!r} cannot be used in a zenoh key: expected a "
                             "non-empty name without '/', '*', '$', '?' or '#'")
        if not isinstance(token, str) or not token:
            raise ValueError("CommandServer needs the rig's command token: got an empty one")
        if not (isinstance(reply_timeout_s, (int, float)) and 0 < reply_timeout_s < math.inf):
            raise ValueError(f"reply_timeout_s = {reply_timeout_s!r}: expected a number > 0")
        if token_location is None:
            token_location = str(token_dir())
        self.rig = rig
        self.run_id = new_run_id() if run_id is None else run_id
        self.refusals = RefusalLog()
        self._token = token
        self._run_mac = run_mac(token, rig, self.run_id)
        self._window_ns = int(window_s * 1e9)
        self._nonces = NonceMemory(window_s)
        self._commands = command_ring
        self._replies = reply_ring
        self._info = info
        self._on_event = on_event
        self._timeout_s = float(reply_timeout_s)
        self._poll_s = poll_s
        self._token_refusal = TOKEN_REFUSAL.format(dir=token_location)
        self._prefix = CMD_KEY.format(rig=rig, verb="")
        self._ids = itertools.count(1)
        self._inbox: queue.Queue[Any] = queue.Queue(QUEUE_DEPTH)
        self._cond = threading.Condition()
        self._parked: dict[int, _Parked] = {}
        self._closed = False
        self._queryables: list[zenoh.Queryable[None]] = []
        self._thread = threading.Thread(target=self._answer_loop, name=f"hil-cmd-{rig}",
                                        daemon=True)
        self._worker = threading.Thread(target=self._work, name=f"hil-cmd-in-{rig}", daemon=True)
        self._thread.start()
        self._worker.start()
        try:
            self._queryables.append(session.declare_queryable(
                CMD_KEY.format(rig=rig, verb="*"), self._on_command))
            self._queryables.append(session.declare_queryable(
                INFO_KEY.format(rig=rig), self._on_info))
        except BaseException:
            self.close()
            raise

    # --- zenoh callbacks (one zenoh thread): enqueue, never work -------------------------------

    def _enqueue(self, query: zenoh.Query, kind: str) -> None:
        try:
            self._inbox.put_nowait((kind, query))
        except queue.Full:
            self.refusals.count("overloaded")
            query.drop()  # unanswered: the cheapest answer to a flood

    def _on_command(self, query: zenoh.Query) -> None:
        self._enqueue(query, "cmd")

    def _on_info(self, query: zenoh.Query) -> None:
        self._enqueue(query, "info")

    def _work(self) -> None:
        while True:
            item = self._inbox.get()
            if item is _STOP:
                break
            kind, query = item
            try:
                if self._closed:
                    self._refuse(query, "", None, "shutting_down",
                                 "refused: the sidecar is shutting down")
                elif kind == "info":
                    self._info_query(query)
                else:
                    self._command(query)
            except Exception:  # noqa: BLE001 - a raising handler would leave the client hanging
                log.exception("commands: handling %s failed", query.key_expr)
                self._answer(query, False, "the sidecar failed handling this query (see its log)")
        while True:  # what arrived after the stop: answered, not left hanging
            try:
                item = self._inbox.get_nowait()
            except queue.Empty:
                break
            if item is not _STOP:
                self._answer(item[1], False, "refused: the sidecar is shutting down")

    # --- verification ----------------------------------------------------------------------

    def _verify(self, query: zenoh.Query, verb: str) -> SignedRequest | None:
        """The verified request, or None after refusing it (counted, never its own event)."""
        payload = query.payload.to_bytes() if query.payload is not None else None
        try:
            req = parse_request(payload)
        except AuthError as err:
            self._refuse(query, verb, None, err.key, str(err))
            return None
        try:
            check_mac(self._token, req)
        except AuthError as err:
            self._refuse(query, verb, req.nonce, err.key, self._token_refusal)
            return None
        now_ns = time.time_ns()
        checks = (
            (req.rig == self.rig, "wrong_rig", f"refused: signed for rig {req.rig!r}, this is "
                                               f"{self.rig!r}"),
            (req.verb == verb, "wrong_verb", f"refused: signed for {req.verb!r}, sent to "
                                             f"{self._prefix}{verb}"),
            (req.run == self.run_id, "wrong_run", f"refused: signed for run {req.run!r}, this "
                                                  f"run is {self.run_id!r} (ask info again)"),
            (abs(now_ns - req.ts_ns) <= self._window_ns, "stale",
             f"refused: the request's timestamp is {(now_ns - req.ts_ns) / 1e9:.1f} s from the "
             f"rig's clock: expected within {self._window_ns / 1e9:g} s (a replay, or clocks "
             "not in sync)"),
        )
        for good, key, reason in checks:
            if not good:
                self._refuse(query, verb, req.nonce, key, reason)
                return None
        if not self._nonces.admit(req.nonce, now_ns):
            self._refuse(query, verb, req.nonce, "replayed",
                         "refused: this request's nonce was used before (a replay)")
            return None
        return req

    def _controllers(self) -> Collection[str]:
        """The rig's controller variants (the ``controllers`` of its info), for switch_controller."""
        try:
            names = self._info().get("controllers", ())
        except Exception:  # noqa: BLE001 - the registry's names still apply
            return ()
        return tuple(n for n in names if isinstance(n, str))

    def _command(self, query: zenoh.Query) -> None:
        verb = str(query.key_expr)[len(self._prefix):]
        if "*" in verb:
            # a wildcard probe (e.g. a monitoring tool's get on hil/**) is not a command
            self.refusals.count("wildcard")
            query.reply_err(compact({"ok": False, "reason": "a command names one verb: "
                                      f"{self._prefix}<verb>"}), encoding=_JSON_ENCODING)
            query.drop()
            return
        req = self._verify(query, verb)
        if req is None:
            return
        try:
            args = check_args(verb, list(req.args), self._controllers())
        except CommandError as err:
            self._refuse(query, verb, req.nonce, "bad_arguments", f"refused: {err}",
                         args=list(req.args))
            return
        rid = next(self._ids)
        with self._cond:
            if self._closed:
                refusal = "refused: the sidecar is shutting down"
            else:
                # parked before the push, so a fast loop's reply always finds its query
                self._parked[rid] = _Parked(query, verb, list(args), req.nonce,
                                            time.monotonic() + self._timeout_s)
                refusal = ""
        if refusal:
            self._refuse(query, verb, req.nonce, "shutting_down", refusal, args=list(args))
            return
        if self._commands.push(MSG_COMMAND, encode_request(rid, verb, args)):
            with self._cond:
                self._cond.notify()
            return
        with self._cond:
            parked = self._parked.pop(rid, None)
        if parked is not None:
            self._refuse(query, verb, req.nonce, "mailbox_full",
                         "refused: the control loop's command mailbox is full "
                         f"({self._commands.capacity} commands pending): is the loop running?",
                         args=list(args))

    def public_info(self, full: Mapping[str, Any]) -> dict[str, Any]:
        """What an unauthenticated ``info`` shows of the full info object (see the decisions)."""
        shown = {k: full[k] for k in PUBLIC_INFO_KEYS if k in full}
        return {**shown, "rig": self.rig, "run_id": self.run_id, "run_mac": self._run_mac,
                "auth": "hmac-sha256/1", "full": False}

    def _info_query(self, query: zenoh.Query) -> None:
        req = None
        if query.payload is not None and len(query.payload.to_bytes()):
            req = self._verify(query, "info")
            if req is None:
                return
        try:
            full = dict(self._info())
            obj = ({**full, "rig": self.rig, "run_id": self.run_id, "run_mac": self._run_mac,
                    "auth": "hmac-sha256/1", "full": True} if req is not None
                   else self.public_info(full))
            payload = encode_json(obj)  # a NaN force becomes null
        except Exception as err:  # noqa: BLE001 - the client gets the error instead of silence
            log.exception("commands: building %s failed", INFO_KEY.format(rig=self.rig))
            query.reply_err(f"the sidecar could not build its info: {type(err).__name__}: {err}")
        else:
            query.reply(INFO_KEY.format(rig=self.rig), payload, encoding=_JSON_ENCODING)
        query.drop()

    # --- answering -----------------------------------------------------------------------------

    def _refuse(self, query: zenoh.Query, verb: str, nonce: str | None, key: str, reason: str,
                *, args: list[str] | None = None) -> None:
        """Count a refusal; a verified command's (``args`` given) is also its own event."""
        self.refusals.count(key)
        if args is not None and self.refusals.may_report():
            # reported first: once the client has its answer, the event is already on its way
            self._report(verb, args, reason)
        self._answer(query, False, reason, verb, nonce)

    def _report(self, verb: str, args: list[str], reason: str) -> None:
        event = {"kind": "command", "verb": verb[:MAX_ARG_CHARS],
                 "args": [self._safe(a) for a in args[:8]], "accepted": False,
                 "reason": self._scrub(reason, args), "by": "sidecar"}
        try:
            self._on_event(event)
        except Exception:  # noqa: BLE001 - reporting must not break answering
            log.exception("commands: on_event failed")

    def _secret(self, text: str) -> bool:
        """Whether an argument holds the token or a sizeable piece of it (a pasting slip)."""
        return self._token in text or (len(text) >= 16 and text in self._token)

    def _safe(self, arg: object) -> str:
        text = arg if isinstance(arg, str) else repr(arg)
        return "<redacted>" if self._secret(text) else text[:MAX_ARG_CHARS]

    def _scrub(self, reason: str, args: list[str]) -> str:
        """The reason with any secret argument it quotes (arity messages do) taken out."""
        reason = reason.replace(self._token, "<redacted>")
        for a in args:
            if isinstance(a, str) and self._secret(a):
                reason = reason.replace(a, "<redacted>")
        return reason

    def _answer(self, query: zenoh.Query, ok: bool, reason: str, verb: str = "",
                nonce: str | None = None) -> None:
        body: dict[str, Any] = ({"ok": ok, "reason": reason} if nonce is None
                                else sign_reply(self._token, self.rig, verb, nonce, self.run_id, ok,
                                                reason))
        try:
            query.reply(query.key_expr, compact(body), encoding=_JSON_ENCODING)
        except zenoh.ZError as err:  # the querier may be gone
            log.warning("commands: could not answer %s: %s", query.key_expr, err)
        finally:
            query.drop()

    def _answer_loop(self) -> None:
        while True:
            with self._cond:
                while not self._parked and not self._closed:
                    self._cond.wait()
                if self._closed:
                    break
            self._collect()
            with self._cond:
                if self._parked and not self._closed:
                    self._cond.wait(self._poll_s)
        self._collect()
        with self._cond:
            left, self._parked = list(self._parked.values()), {}
        for p in left:
            self._answer(p.query, False, "the sidecar closed before the control loop answered",
                         p.verb, p.nonce)

    def _collect(self) -> None:
        """Answer the parked queries the loop replied to, and those whose time is up."""
        answered: list[tuple[_Parked, Reply]] = []
        for kind, payload in self._replies.pop():
            try:
                if kind != MSG_REPLY:
                    raise ValueError(f"message kind {kind}, expected {MSG_REPLY}")
                reply = decode_reply(payload)
            except ValueError as err:
                log.warning("commands: dropped a bad reply from the loop: %s", err)
                continue
            with self._cond:
                parked = self._parked.pop(reply.id, None)
            if parked is None:
                log.warning("commands: the loop answered command %d after its query timed out "
                            "(ok=%s, %s)", reply.id, reply.ok, reply.reason)
            else:
                answered.append((parked, reply))
        for parked, reply in answered:
            self._answer(parked.query, reply.ok, reply.reason, parked.verb, parked.nonce)
        now = time.monotonic()
        with self._cond:
            late = [rid for rid, p in self._parked.items() if p.deadline <= now]
            expired = [self._parked.pop(rid) for rid in late]
        for p in expired:
            self._refuse(p.query, p.verb, p.nonce, "loop_timeout",
                         f"the control loop did not answer within {self._timeout_s:g} s",
                         args=p.args)

    def close(self) -> None:
        """Undeclare the queryables; answer what is still queued or parked (idempotent)."""
        with self._cond:
            if self._closed:
                return
            self._closed = True
            self._cond.notify_all()
        try:
            for q in self._queryables:
                q.undeclare()
        finally:
            self._queryables.clear()
            try:
                self._inbox.put(_STOP, timeout=5.0)
            except queue.Full:
                log.warning("commands: the worker's queue stayed full at close")
            self._worker.join(5.0)
            self._thread.join(5.0)


__all__ = ["CommandServer", "PUBLIC_INFO_KEYS", "QUEUE_DEPTH", "TOKEN_REFUSAL"]
