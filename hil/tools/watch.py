"""``hil watch``: a live terminal view of a rig's state, loop stats and events over zenoh.

On a terminal the view is redrawn in place with ANSI escapes (cursor home, each line cleared
to its end, then clear to the end of the screen), at most every :data:`REDRAW_PERIOD_S`: a
status block, a force sparkline over the last :data:`SPARK_WINDOW_S` of sample time, and the
last :data:`EVENTS_SHOWN` events. On anything else (a pipe, a log file, a test's StringIO) it
prints one status line a second and one line per event, as before.

The frame is computed by pure code: :class:`Panel` is the model, fed with decoded messages and
the wall time they arrived at, and :func:`render` turns it into the frame's text for a given
terminal size, so tests check frames without a terminal.

Reconnects: the viewer's zenoh session is a peer that *connects* to the rig's endpoints; when
the rig goes away zenoh keeps the session and retries the configured endpoints in the
background (checked by test: a new publisher on the same port is seen again). The view only
has to notice the silence ("waiting for <rig>") and the state coming back.

Decisions taken here:
    - "The rig is gone" means no ``state`` for :data:`STALE_S` (state comes at ~30 Hz of
      sample time, so 2 s of silence is far beyond jitter); before any state it is waiting too.
      Plain output prints one ``waiting for <rig>`` line per silence and one ``<rig> is back``.
    - zenoh's connect retry is tightened to 250 ms initial, 1 s max (its default backs off to
      4 s), so a restarted rig shows within about a second of it listening again.
    - A new run is detected by the state's ``t`` going backwards (or state returning after a
      silence): the force history is cleared so the sparkline never mixes two runs. Events are
      kept (the fault that ended the previous run is worth seeing).
    - The sparkline bins the window into one column per character (the mean of the samples in
      that bin; an empty bin is a space). f and fd share one scale, min to max of both over the
      window, so fd is "marked" as a second sparkline row under f in the same scale, with the
      scale's limits printed. A flat signal (max == min) draws the middle block.
    - Non-finite numbers (NaN, inf, JSON null) are shown as "—". A numeric ``mode`` (a sample's
      mode index) is shown by its name from :data:`hil.runtime.modes.MODE_NAMES`.
    - An event line shows its time, kind and ``reason`` (or ``why``), then its other fields
      compactly, cut to the terminal width.
    - A terminal reporting size 0x0 (a fresh pty) is drawn as 80x24. Lines are cut to the width
      and auto-wrap is turned off while the view runs, so a resize never scrolls the frame;
      when the height is short, events go first, then the sparkline.
    - No alternate screen: the last frame stays on the terminal after exit, with the cursor
      below it and visible again, auto-wrap back on and attributes reset.
    - ``render`` takes an optional ``now`` (monotonic s) so it stays pure in tests; None reads
      the clock.
    - Positions (x, x_cmd) are shown in mm with four decimals (0.1 µm): the rigs' travel is
      millimetres (seed 003's microscale contact is tens of µm, still four significant digits).
    - A late joiner (issue 20, item 8): the view asks ``hil/<rig>/info`` when it starts, again
      every :data:`INFO_RETRY_S` until a rig answers, and whenever a new run is seen. The answer
      carries the latest state (taken only before any live state arrived) and the rig's recent
      events, which are merged in before the live ones; an event already received live (the
      same JSON object) is not shown twice. The query never blocks the redraw: its replies are
      polled like the subscribers.
"""
from __future__ import annotations

import json
import math
import os
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from typing import Any, TextIO

import zenoh

from hil.telemetry.publisher import zenoh_config
from hil.tools.watch_panel import (EVENTS_SHOWN, HISTORY_MAX, STALE_S, Panel, _finite, _mm, _num,  # noqa: F401
                                   mode_name)
from hil.wire.keys import EVENT_KEY, INFO_KEY, STATE_KEY, STATS_KEY

NO_DATA_TIMEOUT_S = 3.0
"""Wall time without any message before the view says nothing is arriving."""
REDRAW_PERIOD_S = 0.1
"""Wall time between polls of the subscribers (and terminal redraws): at most 10 Hz."""
PLAIN_LINE_PERIOD_S = 1.0
"""Wall time between status lines when the output is not a terminal."""
SPARK_WINDOW_S = 10.0
"""Sample time covered by the force sparkline, s."""
SPARK_CHARS = "▁▂▃▄▅▆▇█"
DEFAULT_SIZE = (80, 24)
"""Terminal size (columns, lines) used when the terminal reports none."""
RETRY = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}
"""zenoh ``connect/retry`` of the viewer's session."""
INFO_RETRY_S = 1.0
"""Wall time between ``info`` queries until a rig answers one."""
INFO_TIMEOUT_S = 2.0
"""How long one ``info`` query waits for its answer, s."""

_HOME = "\x1b[H"
_CLEAR_EOL = "\x1b[K"
_CLEAR_EOS = "\x1b[J"
_CLEAR_LINE = "\x1b[2K"
_SETUP = "\x1b[?25l\x1b[?7l\x1b[H\x1b[2J"      # hide cursor, no auto-wrap, clear screen
_RESTORE = "\x1b[0m\x1b[?7h\x1b[?25h"          # attributes, auto-wrap, cursor back


def sparkline(values: Sequence[float | None], lo: float, hi: float) -> str:
    """Values as block characters scaled between lo and hi.

    Args:
        values: one value per character; None draws a space.
        lo: the value drawn as the lowest block.
        hi: the value drawn as the full block; hi == lo draws every value as the middle block.

    Returns:
        A string of ``len(values)`` characters from ``▁▂▃▄▅▆▇█`` and spaces.

    Raises:
        ValueError: if hi < lo or either is not finite.
    """
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi < lo:
        raise ValueError(f"sparkline scale lo={lo!r} hi={hi!r}: expected finite lo <= hi")
    top = len(SPARK_CHARS) - 1
    out = []
    for v in values:
        if v is None or not math.isfinite(v):
            out.append(" ")
        elif hi == lo:
            out.append(SPARK_CHARS[top // 2])
        else:
            k = round((min(max(v, lo), hi) - lo) / (hi - lo) * top)
            out.append(SPARK_CHARS[k])
    return "".join(out)


def _bins(history: Sequence[tuple[float, float | None, float | None]], columns: int,
          window_s: float) -> tuple[list[float | None], list[float | None]]:
    """f and fd means per column over the last window_s of sample time (the newest on the right)."""
    if not history or columns <= 0:
        return [], []
    t_end = history[-1][0]
    t_start = t_end - window_s
    sums = [[0.0, 0, 0.0, 0] for _ in range(columns)]
    for t, f, fd in history:
        if t < t_start:
            continue
        k = min(columns - 1, int((t - t_start) / window_s * columns))
        if f is not None:
            sums[k][0] += f
            sums[k][1] += 1
        if fd is not None:
            sums[k][2] += fd
            sums[k][3] += 1
    fs = [s[0] / s[1] if s[1] else None for s in sums]
    fds = [s[2] / s[3] if s[3] else None for s in sums]
    return fs, fds


def _ago(dt: float) -> str:
    return f"{dt:.1f} s ago" if dt < 60 else f"{dt / 60:.1f} min ago"


def _event_text(d: Mapping[str, Any]) -> str:
    reason = d.get("reason", d.get("why"))
    rest = {k: v for k, v in d.items() if k not in ("t", "kind", "reason", "why")}
    text = f"t {_num(d.get('t'), '.3f'):>9} s  {d.get('kind', '?')}"
    if reason is not None:
        text += f"  {reason}"
    if rest:
        text += "  " + " ".join(f"{k}={json.dumps(v, separators=(',', ':'))}"
                                for k, v in rest.items())
    return text


def render(model: Panel, width: int, height: int, now: float | None = None,
           connect: Sequence[str] = (), no_data_after_s: float | None = None) -> str:
    """The terminal frame for a model, as plain text lines (no escapes).

    Args:
        model: what to show.
        width: terminal columns; every line is cut to it.
        height: terminal lines; the frame has at most this many (events go first, then the
            sparkline, when it is short).
        now: monotonic wall time, s, for ages and staleness (None: read the clock).
        connect: the endpoints watched, named in the "no data" line.
        no_data_after_s: if set and nothing at all arrived, the "is the daemon running?"
            line is shown (the caller decides when the wait has been long enough).

    Returns:
        The frame, lines joined by "\\n", without a trailing newline.

    Raises:
        ValueError: if width or height is below 1.
    """
    if width < 1 or height < 1:
        raise ValueError(f"render size {width}x{height}: expected at least 1x1 characters")
    now = time.monotonic() if now is None else now
    s = model.state or {}
    st = model.stats or {}
    lat = st.get("lateness_us")
    lat = lat if isinstance(lat, Mapping) else {}
    if model.live(now):
        status = "live"
    elif model.last_state_at is None:
        status = f"waiting for {model.rig}"
    else:
        status = f"waiting for {model.rig} (no state for {now - model.last_state_at:.1f} s)"
    contact = s.get("contact")
    age = "never" if model.last_state_at is None else _ago(now - model.last_state_at)
    head = [f"hil watch  {model.rig}  [{status}]"]
    if no_data_after_s is not None and not model.received:
        head.append(f"no data from hil/{model.rig}/* on {', '.join(connect)}: "
                    "is the daemon running?")
    head += [
        f"controller {s.get('controller', '—')}   mode {mode_name(s.get('mode'))}   contact "
        f"{'—' if contact is None else ('yes' if contact else 'no')}   "
        f"t {_num(s.get('t'), '.3f')} s",
        f"f {_num(s.get('f'), '.3f')} N   fd {_num(s.get('fd'), '.3f')} N   "
        f"x {_mm(s.get('x'))} mm   x_cmd {_mm(s.get('x_cmd'))} mm",
        f"loop  lateness p99 {_num(lat.get('p99'), '.0f')} µs   misses "
        f"{_num(st.get('misses'), 'd')}   ticks {_num(st.get('ticks'), 'd')}   "
        f"last state {age}",
    ]
    label = 4
    fs, fds = _bins(list(model.history), max(1, width - label), SPARK_WINDOW_S)
    known = [v for v in (*fs, *fds) if v is not None]
    if known:
        lo, hi = min(known), max(known)
        spark = [f"force, last {SPARK_WINDOW_S:g} s: {lo:.3f} N … {hi:.3f} N",
                 "f   " + sparkline(fs, lo, hi), "fd  " + sparkline(fds, lo, hi)]
    else:
        spark = [f"force, last {SPARK_WINDOW_S:g} s: —"]
    events = ["last events:"] + [f"  {_event_text(e)}" for e in reversed(model.events)]
    if len(model.events) == 0:
        events.append("  —")
    lines = head
    room = height - len(lines)
    if room >= len(spark):
        lines = lines + spark
        room -= len(spark)
    if room >= 2:
        lines = lines + events[:room]
    return "\n".join(ln[:width] for ln in lines[:height])


def _drain(sub: Any, handle: Any, now: float) -> int:
    n = 0
    while (sample := sub.try_recv()) is not None:
        try:
            d = json.loads(sample.payload.to_bytes())
        except ValueError:
            continue
        if isinstance(d, dict):
            handle(d, now)
            n += 1
    return n


class _InfoAsker:
    """Asks ``hil/<rig>/info`` without blocking and hands the answers to the panel."""

    def __init__(self, session: zenoh.Session, rig: str) -> None:
        self._session = session
        self._key = INFO_KEY.format(rig=rig)
        self._pending: Any = None
        self._asked_at: float | None = None
        self._runs = 0

    def poll(self, panel: Panel, now: float) -> None:
        while self._pending is not None:
            try:
                reply = self._pending.try_recv()
            except zenoh.ZError:  # every reply is in (or the query timed out): nothing more comes
                self._pending = None
                break
            if reply is None:
                break
            ok = getattr(reply, "ok", None)
            if ok is None:
                continue  # an error reply: ask again later
            try:
                d = json.loads(ok.payload.to_bytes())
            except ValueError:
                continue
            if isinstance(d, dict):
                panel.on_info(d, now)
                self._runs = panel.runs
        answered = panel.info is not None and self._runs == panel.runs
        if answered or (self._asked_at is not None and now - self._asked_at < INFO_RETRY_S):
            return
        self._asked_at = now
        self._pending = self._session.get(self._key, timeout=INFO_TIMEOUT_S)


def _size(out: TextIO) -> tuple[int, int]:
    try:
        cols, lines = os.get_terminal_size(out.fileno())
    except (AttributeError, OSError, ValueError):
        return DEFAULT_SIZE
    return (cols or DEFAULT_SIZE[0], lines or DEFAULT_SIZE[1])


def watch(rig: str, *, connect: Sequence[str], duration_s: float | None = None,
          out: TextIO = sys.stdout, no_data_timeout_s: float = NO_DATA_TIMEOUT_S,
          stop: threading.Event | None = None, stale_s: float = STALE_S,
          login: tuple[str, str] | None = None) -> int:
    """Show a rig's live state, stats and events until Ctrl-C, ``duration_s`` or ``stop``.

    Args:
        rig: rig name.
        connect: zenoh endpoints to connect to (the daemon's listen endpoints or a router).
        duration_s: stop after this much wall time; None runs until Ctrl-C.
        out: where to draw; ANSI redraw when it is a terminal, plain lines otherwise.
        no_data_timeout_s: wall time after which, if nothing arrived, say so (once).
        stop: optional event that ends the view when set (for embedding and tests).
        stale_s: wall time without state after which the view says it waits for the rig.
        login: ``(user, password)`` for a router that authenticates (``--login FILE``), or None.

    Returns:
        0 on Ctrl-C, on ``stop``, or after ``duration_s`` if anything arrived; 1 if
        ``duration_s`` ran out without a single message.

    Raises:
        ValueError: if connect is empty or malformed, or duration_s or stale_s is not positive.
    """
    if not connect or isinstance(connect, str):
        raise ValueError(f"watch needs a list of zenoh endpoints to connect to, e.g. "
                         f"['tcp/127.0.0.1:7447'], got {connect!r}")
    if duration_s is not None and not duration_s > 0:
        raise ValueError(f"duration_s = {duration_s!r}: expected > 0 or None")
    if not stale_s > 0:
        raise ValueError(f"stale_s = {stale_s!r}: expected > 0 s")
    panel = Panel(rig, stale_s=stale_s)
    tty = bool(getattr(out, "isatty", lambda: False)())
    cfg = zenoh_config(connect=connect, login=login)
    cfg.insert_json5("connect/retry", json.dumps(RETRY))
    session = zenoh.open(cfg)
    subs: list[zenoh.Subscriber[Any]] = []
    set_up = False
    try:
        subs = [session.declare_subscriber(STATE_KEY.format(rig=rig)),
                session.declare_subscriber(STATS_KEY.format(rig=rig)),
                session.declare_subscriber(EVENT_KEY.format(rig=rig))]
        asker = _InfoAsker(session, rig)
        start = time.monotonic()
        next_plain = start
        warned = False
        was_live = False
        last_frame = ""
        if tty:
            out.write(_SETUP)
            set_up = True
        while True:
            now = time.monotonic()
            _drain(subs[0], panel.on_state, now)
            _drain(subs[1], panel.on_stats, now)
            _drain(subs[2], panel.on_event, now)
            asker.poll(panel, now)
            no_data = not panel.received and now - start >= no_data_timeout_s
            live = panel.live(now)
            if tty:
                panel.unprinted_events.clear()
                cols, rows = _size(out)
                frame = render(panel, cols, rows, now=now, connect=connect,
                               no_data_after_s=no_data_timeout_s if no_data else None)
                # Redraw on change, and at least once a second so a terminal scribbled on
                # (a stray write, a resize) is put right without waiting for news.
                if frame != last_frame or now >= next_plain:
                    next_plain = now + PLAIN_LINE_PERIOD_S
                    out.write(_HOME + "".join(f"{_CLEAR_LINE}{ln}{_CLEAR_EOL}\r\n"
                                              for ln in frame.split("\n")) + _CLEAR_EOS)
                    out.flush()
                    last_frame = frame
            else:
                for e in panel.unprinted_events:
                    out.write(panel.event_line(e) + "\n")
                panel.unprinted_events.clear()
                if was_live and not live:
                    out.write(f"waiting for {rig}: no state for {stale_s:g} s\n")
                elif live and not was_live and panel.runs > 1:
                    out.write(f"{rig} is back\n")
                if (panel.state is not None or panel.stats is not None) and now >= next_plain:
                    out.write(f"{panel.state_line()} | {panel.stats_line()}\n")
                    next_plain = now + PLAIN_LINE_PERIOD_S
                if no_data and not warned:
                    out.write(f"no data from hil/{rig}/* on {', '.join(connect)}: "
                              "is the daemon running?\n")
                    warned = True
                out.flush()
            was_live = live
            if duration_s is not None and now - start >= duration_s:
                return 0 if panel.received else 1
            if stop is not None:
                if stop.wait(REDRAW_PERIOD_S):
                    return 0
            else:
                time.sleep(REDRAW_PERIOD_S)
    except KeyboardInterrupt:
        return 0
    finally:
        if set_up:
            try:
                out.write(_RESTORE)
                out.flush()
            except (OSError, ValueError):
                pass    # the terminal went away (hangup): nothing left to restore
        for sub in subs:
            sub.undeclare()
        session.close()
