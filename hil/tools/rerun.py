"""``hil rerun RUN.mcap [--record PATH] [--set KEY=VALUE]...``: a lockstep run again, from its file.

A recording carries what decides a lockstep run (``hil.telemetry.recorder``: metadata ``hil.rerun`` and
the rig file as the attachment ``rig.toml``): the rig file's text and the overrides it ran with,
the seed, the duration, the injected faults. ``rerun`` rebuilds the config from them and runs it
in lockstep; without new overrides the ``/telemetry`` messages come out byte for byte the same.
With ``--set`` it runs the same scenario with one thing changed (after the recorded overrides).

Decisions taken here:

* A recording of a real-time run is refused: its timing came from the wall clock and its world
  from another process, so nothing repeats it bit for bit; its config may still be run with
  ``hil run``.
* Commands a run received (``hil cmd``) are replayed at the ticks the loop applied them (their
  ``command`` events), accepted or not, as the loop decided them then: in lockstep they arrived
  over zenoh at wall-clock moments, but the tick that took each one is recorded.
* The rerun uses the twins the recording names (``hil.rerun``'s ``twins``: ``"wire"`` or ``"fast"``,
  ``hil run --twins``); a recording made before that key existed ran on the wire twins.
* The default output is ``<RUN>-rerun.mcap`` (``-2``, ``-3``... when taken); recordings are never
  overwritten.
* A stop that did not come from the duration or a recorded command (a Ctrl-C, a SIGTERM: the loop
  records it only as its ``mode`` or ``hold_released`` event "stop requested") is replayed as a
  scripted ``stop`` at that event's tick, the tick at which the loop acted on the signal.
* Every rerun is bounded by the recorded run: a scripted ``stop`` one period after its last
  recorded sample (an identical rerun ends before it; a changed one retracts from there, within
  the retract's own time limit). A rerun of a recording without samples needs a duration.
* A split recording (``[telemetry] split_every_s``, ``hil.telemetry.split``) is rerun from its
  first part, or from any part (the first is found by the parts' ``split_first``); the commands
  and the run's end are read from every part, in order. The rerun is split the same way (the
  key is in the recorded rig), its parts named after the rerun's path.
* ``duration_s`` in the metadata must be null or a finite number of seconds in (0,
  ``MAX_RERUN_DURATION_S``]: NaN, infinities, 1e12, strings are refused naming the key.
* After the rerun its ``/telemetry`` messages are compared with the original's, byte for byte
  (``hil.tools.rerun_compare``), and one line says whether they matched or names the first
  differing tick. Exit status: ``EXIT_DIFFERS`` (5, a status no run uses) when a rerun without
  ``--set`` did not match; otherwise the run's own (0, or 3 for a run that ended in the fault the
  original ended in, since it matched). With ``--set`` the run is meant to differ: the line is
  still printed, the status is the run's. A run that did not finish (exit 2 or 4) is not
  compared: its recording is not a rerun of the whole.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from pathlib import Path
from typing import Any, Sequence

from hil.errors import ConfigError
from hil.system import log as hil_log


#: the longest run a rerun's metadata may ask for, s (11.6 days of loop time)
MAX_RERUN_DURATION_S = 1e6
#: the ``why`` of the loop's events when it acts on a stop request (hil.runtime.loop)
STOP_WHY = "stop requested"
#: ``hil rerun``'s exit status when the rerun's /telemetry messages differ from the original's
EXIT_DIFFERS = 5


class RerunError(ValueError):
    """A file that cannot be rerun, naming it and why."""


def checked_duration(path: str | Path, value: Any) -> float | None:
    """The metadata's ``duration_s``: None, or a finite number of seconds in (0, MAX_RERUN_DURATION_S].

    Raises:
        RerunError: anything else, naming the file, the key and the value.
    """
    if value is None:
        return None
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or not 0.0 < value <= MAX_RERUN_DURATION_S:
        raise RerunError(f"{path}: metadata 'hil.rerun' key duration_s = {value!r}: expected null or a number of "
                         f"seconds above 0 and at most {MAX_RERUN_DURATION_S:g}")
    return float(value)


def read_rerun(path: str | Path) -> tuple[dict[str, Any], str]:
    """(the ``hil.rerun`` record with its values decoded, the rig file's text) of a recording.

    Raises:
        RerunError: not a readable MCAP recording of this runtime, or one without the record.
    """
    from mcap.reader import make_reader

    from hil.telemetry.recorder import RERUN_METADATA, RIG_ATTACHMENT

    try:
        with open(path, "rb") as fh:
            reader = make_reader(fh)
            meta = next((m.metadata for m in reader.iter_metadata() if m.name == RERUN_METADATA), None)
            fh.seek(0)
            text = next((a.data.decode("utf-8") for a in make_reader(fh).iter_attachments() if a.name == RIG_ATTACHMENT),
                        None)
    except OSError as err:
        raise RerunError(f"{path}: cannot read it ({err.strerror or err})") from None
    except Exception as err:  # noqa: BLE001 - the mcap reader's own errors: not an MCAP file
        raise RerunError(f"{path}: expected an MCAP recording of hil run ({type(err).__name__}: {err})") from None
    if meta is None or text is None:
        raise RerunError(f"{path}: expected a recording with its '{RERUN_METADATA}' metadata and '{RIG_ATTACHMENT}' "
                         f"attachment (recordings made before reruns existed have neither)")
    try:
        record = {k: json.loads(v) for k, v in meta.items()}
    except ValueError as err:
        raise RerunError(f"{path}: its '{RERUN_METADATA}' metadata is not JSON ({err})") from None
    return record, text


def default_rerun_path(path: str | Path) -> str:
    """``<RUN>-rerun.mcap``, or with ``-2``, ``-3``... when taken."""
    p = Path(path)
    # names, not with_suffix: a stem with a dot in it ("run-211403.123") would lose its tail
    stem = p.name[: -len(".mcap")] if p.name.endswith(".mcap") else p.name
    out, n = p.with_name(f"{stem}-rerun.mcap"), 1
    while out.exists():
        n += 1
        out = p.with_name(f"{stem}-rerun-{n}.mcap")
    return str(out)


def rerun(path: str, *, record_path: str | None = None, sets: Sequence[str] = (), out: Any = None) -> int:
    """Run a recording's lockstep run again; the exit status (``hil.launch.run``'s, or
    ``EXIT_DIFFERS`` when a rerun without ``sets`` did not match the original: see the decisions).

    ``out``: where the rerun's lines go, default the ``sys.stderr`` of the call (not of the import:
    the command tree imports this module early, and a stream bound then may be closed by the call).

    Raises:
        RerunError: the file cannot be rerun.
        ConfigError: an override the rig refuses.
    """
    import dataclasses

    if out is None:
        out = sys.stderr

    from hil.config.load import config_from_text
    from hil.launch import run
    from sim_devices.faults import parse_fault

    from hil.telemetry.split import recording_parts, split_meta

    first = recording_parts(path)[0]  # a split recording: its first part, wherever it was given
    meta = split_meta(first) or {}
    if meta.get("split_part", "1") != "1":
        raise RerunError(f"{path}: a part of a split recording whose first part {meta.get('split_first')!r} is "
                         "missing beside it (it holds the run's start and its first commands)")
    path = first
    record, text = read_rerun(path)
    if not record.get("lockstep"):
        raise RerunError(f"{path}: a real-time run: nothing repeats it bit for bit (run its rig with hil run instead)")
    cfg = config_from_text(text, f"{path}:rig.toml", [*record.get("overrides", []), *sets])
    # a rerun publishes nothing: it is a file made from a file
    cfg = dataclasses.replace(cfg, telemetry=dataclasses.replace(cfg.telemetry, enabled=False))
    faults = tuple(parse_fault(f) for f in record.get("faults", []))
    duration = checked_duration(path, record.get("duration_s"))
    commands = recorded_commands(path)
    received = len(commands)
    stop_t, last_t = recorded_end(path)
    if duration is None and last_t is None:
        raise RerunError(f"{path}: metadata 'hil.rerun' key duration_s = null and the recording holds no samples: "
                         f"nothing would end a rerun (expected a duration, or a recorded run)")
    stopped_by_command = any(verb == "stop" and t <= stop_t for t, verb, _ in commands) if stop_t is not None else True
    if stop_t is not None and not stopped_by_command and (duration is None or stop_t < duration):
        commands = (*commands, (stop_t, "stop", []))  # a signal's stop, at the tick the loop took it
    if last_t is not None:
        commands = (*commands, (last_t + cfg.period_s, "stop", []))  # the recorded run's ticks bound the rerun
    target = record_path if record_path is not None else default_rerun_path(path)
    hil_log.say(f"rerun: {path} -> {target}" + (f" with {', '.join(sets)}" if sets else "")
                + (f", replaying {received} commands" if received else "")
                + (f", the stop at t = {stop_t:g} s" if len(commands) - received > 1 else ""), out)
    from hil.tools.progress import Progress

    with Progress("hil rerun", duration or last_t or 0.0) as bar:
        status = run(cfg, lockstep=True, duration_s=duration, record_path=target, seed=record.get("seed"),
                     out=out, faults=faults, command_script=commands, progress=bar.update,
                     twins=str(record.get("twins", "wire")))  # a recording from before --twins: the wire twins
    return _compared(path, target, status, sets, out)


def _compared(path: str, target: str, status: int, sets: Sequence[str], out: Any) -> int:
    """Say whether ``target`` matched ``path`` (the /telemetry messages); the rerun's exit status."""
    if status not in (0, 3):
        return status
    from hil.tools.rerun_compare import compare_telemetry

    try:
        same = compare_telemetry(path, target)
    except Exception as err:  # noqa: BLE001 - the mcap reader's errors come in many types
        hil_log.say(f"rerun: {target}: cannot compare it with {path} ({type(err).__name__}: {err})", out,
                    logging.ERROR)
        return status if sets else EXIT_DIFFERS
    hil_log.say(f"rerun: {target} " + same.text() + (f" (expected to differ: {', '.join(sets)})" if sets and
                                                     not same.matched else ""), out,
                logging.INFO if same.matched or sets else logging.ERROR)
    return status if same.matched or sets else EXIT_DIFFERS


def recorded_commands(path: str | Path) -> tuple[tuple[float, str, list[str]], ...]:
    """(loop time, verb, args) of every command the run's loop took (its ``command`` events)."""
    from hil.wire.schema import EVENT_TOPIC
    from mcap.reader import make_reader

    from hil.telemetry.split import recording_parts

    out: list[tuple[float, str, list[str]]] = []
    for part in recording_parts(path):
        with open(part, "rb") as fh:
            for _schema, _channel, message in make_reader(fh).iter_messages(topics=[EVENT_TOPIC]):
                e = json.loads(message.data)
                if e.get("kind") == "command" and e.get("by") in ("loop", "replay"):
                    out.append((float(e["t"]), str(e["verb"]), [str(a) for a in e.get("args", [])]))
    return tuple(out)


def recorded_end(path: str | Path) -> tuple[float | None, float | None]:
    """(loop time of the first stop request the loop acted on, loop time of the last sample);
    each None when the recording has none.

    Raises:
        RerunError: an event or sample time that is not a finite number >= 0.
    """
    from hil.wire.schema import EVENT_TOPIC, TELEMETRY_TOPIC
    from mcap.reader import make_reader

    from hil.telemetry.split import recording_parts

    stop_t: float | None = None
    last: bytes | None = None
    for part in recording_parts(path):
        with open(part, "rb") as fh:
            for _schema, channel, message in make_reader(fh).iter_messages(topics=[EVENT_TOPIC, TELEMETRY_TOPIC]):
                if channel.topic == TELEMETRY_TOPIC:
                    last = message.data  # decoded once, at the end
                    continue
                if stop_t is None:
                    try:
                        e = json.loads(message.data)
                    except ValueError as err:
                        raise RerunError(f"{part}: an event is not JSON ({err})") from None
                    if isinstance(e, dict) and e.get("kind") in ("mode", "hold_released") and e.get("why") == STOP_WHY:
                        stop_t = _loop_time(part, e.get("t"))
    if last is None:
        return stop_t, None
    try:
        sample = json.loads(last)
    except ValueError as err:
        raise RerunError(f"{path}: its last sample is not JSON ({err})") from None
    return stop_t, _loop_time(path, sample.get("t") if isinstance(sample, dict) else None)


def _loop_time(path: str | Path, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= value <= MAX_RERUN_DURATION_S:
        raise RerunError(f"{path}: a recorded time t = {value!r}: expected a number of seconds from 0 to "
                         f"{MAX_RERUN_DURATION_S:g}")
    return float(value)


DESCRIPTION = "repeat a lockstep run from its recording"
EXIT_STATUSES = """exit status:
  0  the rerun ended normally and its /telemetry messages matched the original's, byte for byte
  2  a file or override that cannot be rerun, before anything starts
  3  the rerun ended in a fault, and matched the original (which ended in it too)
  4  the recording failed (the sidecar, a full disk): not compared
  5  the rerun (without --set) did not match: the line names the first differing tick"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    """``RUN.mcap [--record PATH] [--set KEY=VALUE]...``."""
    p.add_argument("recording", help="a recording of hil run --lockstep (MCAP)")
    p.add_argument("--record", default=None, metavar="PATH", help="where the rerun's recording goes")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="change one dotted key of the rig (value as TOML: controller.name=\"impedance\")")


def main(argv: Sequence[str] | None = None) -> int:
    """``hil rerun`` as a command: exit 0 a normal end that matched, 2 a file or override that cannot
    be rerun, 5 a rerun that did not match (``EXIT_STATUSES``)."""
    p = argparse.ArgumentParser(prog="hil rerun", description=DESCRIPTION, epilog=EXIT_STATUSES,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    args = p.parse_args(argv)
    try:
        return rerun(args.recording, record_path=args.record, sets=args.sets)
    except RerunError as err:
        hil_log.say(f"rerun: {err}", level=logging.ERROR)
        return 2
    except ConfigError as err:
        hil_log.say(f"config error: {err}", level=logging.ERROR)
        return 2
