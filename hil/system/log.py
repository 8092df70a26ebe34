"""The one logger of the daemon and the tools: ``hil: <message>``, one line per record, on stderr.

Every line a run writes about itself (the start banner, a fault, the sidecar's own failures,
the tools' errors) goes through the ``hil`` logger (stdlib ``logging``), so a fault reads as one
line with one prefix on a terminal and as one entry in the journal under systemd. The modules
log to ``hil`` or a child of it (``logging.getLogger(__name__)`` inside ``hil.*``); a process
that is the daemon or a tool calls :func:`configure` once, at its start.

Journald: when stderr is the journal's stream (``JOURNAL_STREAM`` names stderr's device and
inode, as systemd sets it for ``StandardError=journal``), each line starts with its syslog
priority (``<3>`` for an error, ``<4>`` a warning, ``<6>`` information, ``<7>`` debug), which
journald strips and keeps as the entry's priority (``SyslogLevelPrefix=`` defaults to yes); on
a terminal or in a file the line is plain. No timestamps: the terminal does not need them and
the journal has its own.

Decisions taken here:

* The handler writes to whatever ``sys.stderr`` is when the line is written, not when it was
  configured: a test's captured stderr, or a stderr replaced after a SIGHUP, gets the line.
* :func:`configure` adds its one handler to the ``hil`` logger (once per process) and leaves
  propagation on: the root logger has no handler in the daemon or a tool (so a record is
  written once, not again by logging's last resort), while a ``caplog`` or an application's own
  root handler still sees every record. An application that wants only its own handling
  calls :func:`unconfigure`.
* A message that already starts with ``hil: `` (the sidecar's older messages, which tests and
  journal filters match) is not prefixed a second time.
* ``HIL_LOG_LEVEL`` (``debug``, ``info``, ``warning``, ``error``; default ``info``) sets the
  level; an unknown value is refused naming it (a typo would otherwise silence a fault).
* Third-party libraries' records (``LIBRARY_LOGGERS``: foxglove-sdk's websocket server, which
  logs "Dropping client ...: handshake failed" at ERROR level for every port scan, health
  check or half-open connection) are routed to the ``hil`` logger's debug level, as
  ``hil: foxglove.websocket.server: ...``: at the default level only what the run says about
  itself reaches the journal; ``HIL_LOG_LEVEL=debug`` shows them. Nothing is lost that a run
  needs: the view's own failures (a port it cannot bind) are exceptions the run reports.
  :func:`quiet_libraries` does it before the library's first record (its Rust side caches
  the level it saw).
"""
from __future__ import annotations

import logging
import os
import sys
from typing import TextIO

#: the logger every line of the daemon and the tools goes through
LOGGER_NAME = "hil"
#: the prefix of every line
PREFIX = "hil: "
#: the levels, for callers that do not import logging
DEBUG, INFO, WARNING, ERROR = logging.DEBUG, logging.INFO, logging.WARNING, logging.ERROR
#: the environment variable that sets the level
LEVEL_ENV = "HIL_LOG_LEVEL"
LEVELS = {"debug": logging.DEBUG, "info": logging.INFO, "warning": logging.WARNING, "error": logging.ERROR}
#: libraries whose own records are noise at the default level (shown only as hil debug lines)
LIBRARY_LOGGERS = ("foxglove",)
#: syslog priorities journald reads from a line's ``<N>`` prefix
_PRIORITY = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3, logging.CRITICAL: 2}


def level_from_env() -> int:
    """The level ``HIL_LOG_LEVEL`` asks for (default INFO).

    Raises:
        ValueError: an unknown level, naming the variable, the value and the known ones.
    """
    text = os.environ.get(LEVEL_ENV, "info").strip().lower() or "info"
    if text not in LEVELS:
        raise ValueError(f"{LEVEL_ENV}={text!r}: expected one of {', '.join(LEVELS)}")
    return LEVELS[text]


def stderr_is_journal(stream: TextIO | None = None) -> bool:
    """Whether ``stream`` (default ``sys.stderr``) is the journal's stream (``JOURNAL_STREAM``)."""
    want = os.environ.get("JOURNAL_STREAM", "")
    if not want:
        return False
    try:
        st = os.fstat((stream or sys.stderr).fileno())
    except (AttributeError, OSError, ValueError):  # a StringIO, a closed stream
        return False
    return want == f"{st.st_dev}:{st.st_ino}"


class _Formatter(logging.Formatter):
    """``hil: <message>``, with the syslog priority first when stderr is the journal."""

    def format(self, record: logging.LogRecord) -> str:
        text = record.getMessage()
        text = text if text.startswith(PREFIX) else PREFIX + text
        if record.exc_info and logging.getLogger(LOGGER_NAME).isEnabledFor(logging.DEBUG):
            text += "\n" + self.formatException(record.exc_info)  # a traceback only when debugging
        if stderr_is_journal():
            text = f"<{_PRIORITY.get(record.levelno, 6)}>" + text
        return text


class StderrHandler(logging.StreamHandler):  # type: ignore[type-arg]
    """A stream handler on the ``sys.stderr`` of the moment (see the decisions)."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)
        self.setFormatter(_Formatter())

    @property  # type: ignore[override]
    def stream(self) -> TextIO:
        return sys.stderr

    @stream.setter
    def stream(self, _value: TextIO) -> None:
        pass

    def handleError(self, record: logging.LogRecord) -> None:
        # stderr gone with the terminal (SIGHUP): the run goes on, without a traceback about it
        pass


class _AsDebug(logging.Handler):
    """A library's records, whatever their level, as ``hil`` debug lines naming the library."""

    def emit(self, record: logging.LogRecord) -> None:
        get().debug("%s: %s", record.name, record.getMessage())


def quiet_libraries(level: int | None = None) -> None:
    """Route the libraries' records to the ``hil`` logger's debug level (see the decisions).

    At any other level the libraries' loggers are set above everything they log, so their
    Rust side does not even format the message.

    Raises:
        ValueError: ``HIL_LOG_LEVEL`` is unknown (when ``level`` is None).
    """
    lvl = level_from_env() if level is None else level
    for name in LIBRARY_LOGGERS:
        lib = logging.getLogger(name)
        lib.propagate = False  # never the root's last-resort handler, which printed them bare
        if not any(isinstance(h, _AsDebug) for h in lib.handlers):
            lib.addHandler(_AsDebug())
        lib.setLevel(logging.DEBUG if lvl <= logging.DEBUG else logging.CRITICAL + 1)


def configure(level: int | None = None) -> logging.Logger:
    """Set up the ``hil`` logger for this process (idempotent) and quiet the libraries.

    Args:
        level: the level; default ``HIL_LOG_LEVEL`` (INFO when unset).

    Returns:
        The ``hil`` logger.

    Raises:
        ValueError: ``HIL_LOG_LEVEL`` is unknown (when ``level`` is None).
    """
    lvl = level_from_env() if level is None else level
    logger = logging.getLogger(LOGGER_NAME)
    if not any(isinstance(h, StderrHandler) for h in logger.handlers):
        logger.addHandler(StderrHandler())
    logger.setLevel(lvl)
    quiet_libraries(lvl)
    _state["configured"] = True
    return logger


def get(name: str | None = None) -> logging.Logger:
    """The ``hil`` logger, or its child ``hil.<name>`` (a name already under ``hil`` is kept)."""
    if not name or name == LOGGER_NAME:
        return logging.getLogger(LOGGER_NAME)
    return logging.getLogger(name if name.startswith(LOGGER_NAME + ".") else f"{LOGGER_NAME}.{name}")


def say(text: str, out: TextIO | None = None, level: int = logging.INFO) -> None:
    """One line: through the ``hil`` logger, or with the same prefix straight to ``out``.

    ``out`` is for callers that asked for a run's lines on a stream of their own (``hil perf``'s
    discarded buffer, a test's); None, or ``sys.stderr`` itself, is the logger. ``text`` is the
    line without the prefix.
    """
    if out is None or out is sys.stderr or out is sys.__stderr__:
        configure_if_unset()
        get().log(level, text)
        return
    try:
        print(PREFIX + text, file=out, flush=True)
    except (OSError, ValueError):  # a closed stream: the run goes on
        pass


def configure_if_unset() -> None:
    """:func:`configure` unless this process has already done it (or :func:`unconfigure`)."""
    if _state["configured"]:
        return
    try:
        configure()
    except ValueError:
        configure(logging.INFO)  # a bad HIL_LOG_LEVEL is refused by the CLI, before a run


def unconfigure() -> None:
    """Remove the ``hil`` handler: the application's own logging set-up takes the records."""
    logger = logging.getLogger(LOGGER_NAME)
    for h in [h for h in logger.handlers if isinstance(h, StderrHandler)]:
        logger.removeHandler(h)
    _state["configured"] = True  # and say() does not put it back


_state = {"configured": False}
