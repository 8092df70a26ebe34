"""The sample schema: one declaration of what a telemetry sample is, read by every side.

A sample is one row of floats per tick. Its fields, their units, the ``valid`` bits, the JSON
encoding of a row and the MCAP schemas of the four channels are declared here once; the loop
(``hil.runtime.sample_row``) fills rows in this order, the rings carry them by position, the
sidecar builds its state snapshot from :data:`STATE_FIELDS`, and the recorder and the Foxglove
view encode and describe them with :class:`RowEncoder` and :func:`channels`.

The row: :data:`BASE_FIELDS`; ``f_cmd`` on a torque axis; ``<axis>_m`` and ``<axis>_cmd_m`` for each
motion axis; then the controller's signals (:func:`sample_fields`).

JSON (``/telemetry``): a flat object ``{"t": 0.002, "f": 4.9, ...}`` with every field of the run;
schema ``hil.Telemetry`` (jsonschema) lists each field as a number, with its unit in the title and
description where the name carries one (a unit suffix such as ``_s``, ``_N``, ``_us``, or a
well-known runtime field such as ``f``). A non-finite value (NaN, inf) is written as ``null``: JSON
has no NaN and Foxglove's parser rejects the whole message otherwise, so a gap in the plot is the
honest rendering. Numbers are written as orjson writes them (the shortest text that reads back as
the same float: ``1e-05`` is ``0.00001``), by the recorder, the zenoh rows and the Foxglove view
alike (:func:`number_texts`).

Decisions taken here:

* orjson is imported lazily (when a :class:`RowEncoder` is built or :func:`number_texts` first
  runs), not at module level: the control process reads this module for the field names and
  must not load the sidecar's libraries; only the sidecar encodes rows. The encoding stays here
  beside the description, so one module says both what a row holds and how its bytes look.
* A sample's JSON is one orjson dump of the row, split at its commas and put into a per-run
  ``%`` template of the keys (about 1.5 µs a row, a third of ``repr`` per value); messages and
  events stay on ``json`` (a handful a second). The recorder encodes a drain's rows at once
  (:meth:`RowEncoder.encode_many`: one dump and one split per batch, the brackets and the integer
  fields' ``.0`` cut a column at a time by ``bytes.removesuffix`` over ``map``, so no Python
  bytecode runs per value; issue 18 item 3, 51 -> 46 k instructions a row recorded). An orjson
  dump of a dict per row was tried and cost more (building the dict is dearer than the split).
* ``tick``, ``mode``, ``contact`` and ``valid`` (:data:`INTEGER_FIELDS`) are whole numbers in a
  float64 row; :class:`RowEncoder` writes them as JSON integers (``"tick":12``; orjson's
  ``12.0`` with its ``.0`` cut, so a non-integral value, never expected, would still be written
  as it is) and their schema type is ``integer``. Recordings made before carry ``12.0``: every
  reader here takes both (JSON numbers, read as floats). :func:`number_texts` keeps the float
  texts, because the zenoh rows (``hil.telemetry.publisher``) are arrays of numbers of one type.
* ``/log`` carries every event again as Foxglove's ``foxglove.Log`` (its JSON schema's
  properties and required keys, :data:`LOG_SCHEMA`), because Foxglove's Log panel reads only
  that schema; ``/event`` stays the structured record every tool reads. The level follows the
  kind (:func:`event_log`): an event is not a log line, so the mapping is this module's choice.
  ``file`` and ``line`` are required by the schema and mean nothing here: ``""`` and 0.
"""
from __future__ import annotations

import json
import math
import types
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from itertools import repeat
from typing import Any

TELEMETRY_TOPIC = "/telemetry"
"""The MCAP (and Foxglove) channel of the samples, schema ``hil.Telemetry``."""
STATS_TOPIC = "/stats"
"""The channel of the loop's statistics (about 1 Hz), schema ``hil.Stats``."""
EVENT_TOPIC = "/event"
"""The channel of the events, schema ``hil.Event``."""
LOG_TOPIC = "/log"
"""Every event again as a ``foxglove.Log`` message (:func:`event_log`), for Foxglove's Log panel."""
TOPICS = (TELEMETRY_TOPIC, STATS_TOPIC, EVENT_TOPIC, LOG_TOPIC)
"""Every channel of a recording, in the order they are registered."""

#: the fields every sample carries, before the axis's and the controller's own
BASE_FIELDS = ("t", "tick", "f", "fd", "x", "x_cmd", "mode", "contact", "f_true", "lateness_us", "valid")
#: bits of the sample field ``valid``: the device delivered a fresh reading for this tick
VALID_FT, VALID_AXIS, VALID_MOTION = 1, 2, 4
#: the fields whose values are whole numbers: written as JSON integers (``12``, not ``12.0``)
INTEGER_FIELDS = frozenset({"tick", "mode", "contact", "valid"})
STATE_FIELDS = ("t", "f", "fd", "x", "x_cmd", "mode", "contact")
"""Sample fields the sidecar's state snapshot is built from; a run's fields must include them."""

_UNIT_SUFFIXES: tuple[tuple[str, str], ...] = (
    # Longest first: "_N_per_m" must win over "_m".
    ("_N_per_m_s", "N/(m·s)"), ("_Nm_per_N", "N·m/N"), ("_m_per_s2", "m/s²"), ("_N_per_s", "N/s"),
    ("_N_per_m", "N/m"), ("_Ns_per_m", "N·s/m"), ("_m_per_s", "m/s"), ("_rad_per_s", "rad/s"),
    ("_Nm", "N·m"), ("_mps", "m/s"), ("_hz", "Hz"), ("_us", "µs"), ("_ms", "ms"), ("_ns", "ns"), ("_kg", "kg"),
    ("_rad", "rad"), ("_mm", "mm"), ("_um", "µm"), ("_N", "N"), ("_m", "m"), ("_s", "s"),
    ("_V", "V"), ("_A", "A"),
)
_KNOWN_FIELDS: Mapping[str, tuple[str, str | None]] = types.MappingProxyType({
    "t": ("sample time since the run started", "s"),
    "tick": ("control tick number", None),
    "f": ("measured contact force, compressive positive", "N"),
    "fd": ("desired contact force", "N"),
    "f_true": ("true contact force of the simulated world", "N"),
    "x": ("measured position along the force axis, into the environment positive", "m"),
    "x_cmd": ("commanded position along the force axis", "m"),
    "mode": ("index into the run's mode names (metadata 'mode_names')", None),
    "contact": ("1 while in contact, else 0", None),
})


def sample_fields(force_command_kind: str, motion_axes: Sequence[str],
                  signal_names: Sequence[str]) -> tuple[str, ...]:
    """The sample fields of a run, in row order.

    A controller signal named like a field of the runtime (``contact``: the runtime's contact
    state and a controller's own contact estimate are different signals) is recorded as
    ``ctrl_<name>``.

    Args:
        force_command_kind: what the force axis takes, ``"position"`` or ``"force"`` (a torque
            axis: its actuator force ``f_cmd`` is recorded too).
        motion_axes: the motion axes' names, in the rig's order.
        signal_names: the controller's ``signal_names``.

    Returns:
        The field names.
    """
    axis = ("f_cmd",) if force_command_kind == "force" else ()
    motion = tuple(f for m in motion_axes for f in (f"{m}_m", f"{m}_cmd_m"))
    own = BASE_FIELDS + axis + motion
    return own + tuple(f"ctrl_{n}" if n in own else n for n in signal_names)


def check_fields(fields: Sequence[str]) -> tuple[str, ...]:
    """The fields as a tuple, once checked: ``fields[0]`` is ``"t"`` and no name repeats.

    Raises:
        ValueError: naming what is wrong.
    """
    fields = tuple(fields)
    if not fields or fields[0] != "t":
        raise ValueError(f"recorder fields must start with 't' (sample time, s), got "
                         f"{list(fields)[:3]}")
    if len(set(fields)) != len(fields):
        dup = sorted({f for f in fields if fields.count(f) > 1})
        raise ValueError(f"recorder fields must be unique, duplicated: {dup}")
    return fields


def field_unit(name: str) -> str | None:
    """The SI unit a field's name declares, if any.

    Args:
        name: a telemetry field name such as ``lateness_us`` or ``fd``.

    Returns:
        The unit symbol, or None for dimensionless or unknown fields.
    """
    known = _KNOWN_FIELDS.get(name)
    if known is not None:
        return known[1]
    for suffix, unit in _UNIT_SUFFIXES:
        if name.endswith(suffix) and len(name) > len(suffix):
            return unit
    return None


def telemetry_schema(fields: Sequence[str]) -> dict[str, Any]:
    """JSON schema of one telemetry message: a flat object of numbers.

    Args:
        fields: the run's sample field names, in order.

    Returns:
        The schema as a dict.
    """
    props: dict[str, Any] = {}
    for name in fields:
        unit = field_unit(name)
        what = _KNOWN_FIELDS[name][0] if name in _KNOWN_FIELDS else name
        props[name] = {
            # null: not finite (JSON has no NaN)
            "type": ["integer" if name in INTEGER_FIELDS else "number", "null"],
            "title": f"{name} [{unit}]" if unit else name,
            "description": (f"{what}, in {unit}" if unit else what)
            + " (null when not finite)",
        }
    return {"title": "hil.Telemetry", "type": "object", "properties": props,
            "required": list(fields)}


_NUMBER_OR_NULL: Mapping[str, Any] = types.MappingProxyType({"type": ["number", "null"]})


def _histogram(what: str) -> dict[str, Any]:
    q = {k: {**_NUMBER_OR_NULL, "title": f"{k} [µs]"} for k in ("p50", "p99", "p999", "max")}
    return {"type": "object", "title": f"{what} [µs]", "description": f"{what} per tick, percentiles over the run so far, µs",
            "properties": q}


STATS_SCHEMA: Mapping[str, Any] = {
    "title": "hil.Stats", "type": "object",
    "description": "the loop's statistics, about once a second of loop time",
    "properties": {
        "t": {**_NUMBER_OR_NULL, "title": "t [s]", "description": "loop time of the report, s"},
        "ticks": {"type": "integer", "title": "ticks", "description": "ticks run so far"},
        "misses": {"type": "integer", "title": "misses", "description": "deadlines missed so far"},
        "period_s": {"type": "number", "title": "period_s [s]", "description": "the loop's period, s"},
        "lateness_us": _histogram("lateness of the tick's start"),
        "exec_us": _histogram("execution time of the tick"),
        "ring_dropped": {"type": "integer", "title": "ring_dropped", "description": "samples the full ring refused"},
        "clamped_ticks": {"type": "integer", "title": "clamped_ticks",
                          "description": "ticks whose command the supervisor clamped"},
        "mode": {"type": "string", "title": "mode", "description": "the loop's mode by name"},
    },
    "required": ["t", "ticks", "misses"],
}
"""``/stats``: what ``hil.runtime.sample_row.Messages.stats`` writes."""

EVENT_SCHEMA: Mapping[str, Any] = {
    "title": "hil.Event", "type": "object",
    "description": "one runtime event: contact, mode changes, faults, commands, recording state",
    "properties": {
        "t": {**_NUMBER_OR_NULL, "title": "t [s]", "description": "loop time of the event, s (absent for the sidecar's own)"},
        "kind": {"type": "string", "title": "kind",
                 "description": "what happened: mode, contact_made, contact_lost, fault, command, telemetry_dropped, ..."},
        "reason": {"type": "string", "title": "reason", "description": "a fault's reason"},
        "mode": {"type": "string", "title": "mode", "description": "the new mode (kind mode)"},
        "previous": {"type": "string", "title": "previous", "description": "the mode before (kind mode)"},
        "why": {"type": "string", "title": "why", "description": "why the mode changed"},
        "device": {"type": "string", "title": "device", "description": "who failed (kind fault)"},
        "f": {**_NUMBER_OR_NULL, "title": "f [N]", "description": "the force at the event, N"},
        "x": {**_NUMBER_OR_NULL, "title": "x [m]", "description": "the position at the event, m"},
    },
    "required": ["kind"],
}
"""``/event``: every event has a ``kind``; the other keys depend on it (listed where common)."""


LOG_SCHEMA: Mapping[str, Any] = {
    "title": "foxglove.Log", "type": "object", "description": "A log message",
    "properties": {
        "timestamp": {"type": "object", "title": "time", "description": "Timestamp of log message",
                      "properties": {"sec": {"type": "integer", "minimum": 0},
                                     "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}},
        "level": {"title": "foxglove.LogLevel", "description": "Log level",
                  "oneOf": [{"title": name, "const": i} for i, name in
                            enumerate(("UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL"))]},
        "message": {"type": "string", "description": "Log message"},
        "name": {"type": "string", "description": "Process or node name"},
        "file": {"type": "string", "description": "Filename"},
        "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
    },
    "required": ["timestamp", "level", "message", "name", "file", "line"],
}
"""``/log``: Foxglove's own ``foxglove.Log`` JSON schema (its required fields), so its Log panel reads it."""

LOG_INFO, LOG_WARNING, LOG_ERROR = 2, 3, 4
"""``foxglove.LogLevel`` values used for events."""
_ERROR_KINDS = frozenset({"fault", "escalated", "recording_stopped", "telemetry_dropped"})
_WARNING_KINDS = frozenset({"contact_lost", "refused", "command_refusals", "disabled"})
_EVENT_WORDS = ("mode", "previous", "why", "reason", "device", "error", "verb", "by", "accepted", "f", "x")


def event_log(d: Mapping[str, Any], log_time_ns: int, rig: str) -> dict[str, Any]:
    """One event as a ``foxglove.Log`` message (:data:`LOG_SCHEMA`).

    The level follows the kind (faults and a stopped recording are errors, a lost contact or a
    refused command a warning, the rest info); the message is the kind and the event's other
    keys as ``key=value`` in a fixed order (the known keys first, then the rest by name).

    Args:
        d: the event as ``/event`` holds it.
        log_time_ns: its log time, ns since the Unix epoch (the timestamp).
        rig: the rig's name (the Log message's ``name``: who logged it).

    Returns:
        The Log message as a dict, for :func:`encode_json`.
    """
    kind = str(d.get("kind", "event"))
    level = LOG_ERROR if kind in _ERROR_KINDS else LOG_WARNING if kind in _WARNING_KINDS else LOG_INFO
    keys = [k for k in _EVENT_WORDS if k in d] + sorted(k for k in d if k not in _EVENT_WORDS and k not in ("t", "kind"))
    words = [kind] + [f"{k}={_log_value(d[k])}" for k in keys]
    t = d.get("t")
    if isinstance(t, (int, float)) and math.isfinite(t):
        words.insert(0, f"t={t:.6f} s")
    sec, nsec = divmod(max(int(log_time_ns), 0), 1_000_000_000)
    return {"timestamp": {"sec": sec, "nsec": nsec}, "level": level, "message": " ".join(words),
            "name": f"hil {rig}", "file": "", "line": 0}


def _log_value(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}" if math.isfinite(v) else "null"
    if isinstance(v, str):
        return v if v and " " not in v else json.dumps(v)
    return json.dumps(v, default=str, separators=(",", ":"))


@dataclass(frozen=True)
class ChannelSpec:
    """One channel of a recording (and of the live Foxglove view).

    Attributes:
        topic: the topic name (``/telemetry``, ``/stats``, ``/event``, ``/log``).
        message_encoding: the message encoding (``json``).
        schema_name: the schema's name (``hil.Telemetry`` ...).
        schema_encoding: the schema's encoding (``jsonschema``).
        schema: the schema's bytes.
    """

    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema: bytes


def channels(fields: Sequence[str]) -> tuple[ChannelSpec, ...]:
    """The channels of a run with these sample fields, one per topic of :data:`TOPICS`, in that order.

    Raises:
        ValueError: if fields is not a valid field list (:func:`check_fields`).
    """
    fields = check_fields(fields)
    return (
        ChannelSpec(TELEMETRY_TOPIC, "json", "hil.Telemetry", "jsonschema",
                    json.dumps(telemetry_schema(fields)).encode()),
        ChannelSpec(STATS_TOPIC, "json", "hil.Stats", "jsonschema", json.dumps(STATS_SCHEMA).encode()),
        ChannelSpec(EVENT_TOPIC, "json", "hil.Event", "jsonschema", json.dumps(EVENT_SCHEMA).encode()),
        ChannelSpec(LOG_TOPIC, "json", "foxglove.Log", "jsonschema", json.dumps(LOG_SCHEMA).encode()),
    )


# -- the JSON encoding -----------------------------------------------------------------------------
def _finite_or_none(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _finite_or_none(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite_or_none(x) for x in v]
    return v


def encode_json(d: Any) -> bytes:
    """Compact JSON bytes; NaN and infinities become null (JSON has neither).

    Args:
        d: a JSON-serializable value.

    Returns:
        UTF-8 bytes.

    Raises:
        TypeError: if d holds something JSON cannot represent.
    """
    try:
        return json.dumps(d, separators=(",", ":"), allow_nan=False).encode()
    except ValueError:
        return json.dumps(_finite_or_none(d), separators=(",", ":")).encode()


def _number_bytes(dumps: Callable[[Any], bytes], row: Sequence[float]) -> list[bytes]:
    """The JSON text of each value of a sample, as bytes (``number_texts``)."""
    try:
        # orjson writes the shortest text that reads back as the same float, and null for NaN
        # and infinities; no value's text holds a comma, so the array's split is the values
        text = dumps(row)
    except TypeError:  # a value orjson does not take as it is (a numpy scalar): as floats
        text = dumps([float(v) for v in row])
    return text[1:-1].split(b",") if len(row) else []


def number_texts(row: Sequence[float]) -> tuple[str, ...]:
    """The JSON text of each value of a sample: the shortest text that reads back as the same
    float (orjson's), ``null`` if not finite.

    The sidecar computes this once per sample and hands it to both the recorder and the
    publisher, because float formatting is most of the cost of either encoding. The recorder's
    own encoding of a row (without texts) is byte-for-byte the same.

    Args:
        row: one sample.

    Returns:
        One JSON number (or ``null``) per value.
    """
    import orjson  # lazily: see the module's docstring

    return tuple(b.decode() for b in _number_bytes(orjson.dumps, row))


class RowEncoder:
    """The ``/telemetry`` JSON of a run's samples: a flat object, the fields in order.

    One ``%`` template per run, filled with orjson's texts of the values: one C-level dump and one
    C-level format per row, the cheapest JSON encoder measured here.

    Args:
        fields: the run's sample field names (:func:`check_fields`).

    Attributes:
        fields: the field names.
        text_template: the row's JSON with a ``%s`` per value (``%`` in a name doubled).

    Raises:
        ValueError: if fields is not a valid field list.
    """

    def __init__(self, fields: Sequence[str]) -> None:
        import orjson  # lazily: see the module's docstring

        self.fields = check_fields(fields)
        self._dumps = orjson.dumps
        self._ints = tuple(i for i, f in enumerate(self.fields) if f in INTEGER_FIELDS)
        keys = [json.dumps(f).replace("%", "%%") for f in self.fields]
        self.text_template = "{" + ",".join(f"{k}:%s" for k in keys) + "}"
        self._bytes_template = self.text_template.encode()

    def encode(self, row: Sequence[float]) -> bytes:
        """One row's JSON bytes."""
        return self.encode_many((row,))[0]

    def encode_many(self, rows: Sequence[Sequence[float]]) -> list[bytes]:
        """The JSON bytes of each row, the same as :meth:`encode` of each.

        One orjson dump and one split for the whole batch, and the integer fields' ``.0`` cut a
        column at a time: the per-row work left is one slice and one ``%`` format.

        Raises:
            ValueError: if a row does not have one value per field.
        """
        n = len(self.fields)
        if len(rows) == 0:  # len: a numpy array of rows has no truth value
            return []
        try:
            text = self._dumps(rows)
        except TypeError:  # a value orjson does not take as it is (a numpy scalar): as floats
            text = self._dumps([[float(v) for v in row] for row in rows])
        if set(map(len, rows)) != {n}:
            bad = next(len(row) for row in rows if len(row) != n)
            raise ValueError(f"sample row has {bad} values, expected {n} ({', '.join(self.fields)})")
        # "[[a,b],[c,d]]" -> a, b], [c, d: no value's text holds a comma or a bracket, so the
        # first and last columns' brackets are the rows' own; the cuts are C calls per column
        values = text[2:-2].split(b",")
        values[0::n] = map(bytes.removeprefix, values[0::n], repeat(b"["))
        values[n - 1::n] = map(bytes.removesuffix, values[n - 1::n], repeat(b"]"))
        for i in self._ints:
            values[i::n] = map(bytes.removesuffix, values[i::n], repeat(b".0"))
        flat = tuple(values)
        template = self._bytes_template
        return [template % flat[k:k + n] for k in range(0, len(flat), n)]

    def encode_texts(self, texts: Sequence[str]) -> bytes:
        """One row's JSON bytes from its :func:`number_texts`, already computed (the same bytes)."""
        if self._ints:
            texts = list(texts)
            for i in self._ints:
                v = texts[i]
                if v.endswith(".0"):
                    texts[i] = v[:-2]
        return (self.text_template % tuple(texts)).encode()
