"""Foxglove layouts, one per rig family, generated from the rigs' own sample fields.

``python -m hil.tools.foxglove_layouts`` writes ``deploy/foxglove/hil-layout*.json``; a test holds
the committed files equal to this module's output, and every plotted field to a field the
family's rigs record. :func:`layout_path` names the layout of a rig (by its rig file's name).

A family shares units and panels: the force axis rigs (N, mm), seed003's micro-scale rig (µN,
µm), seed000's x-y table with its feed axis, seed001's writing board with its u-v motion, seed004's
moving target. Each layout has: force (f, fd, f_true, and f_cmd on a torque axis), position (x,
x_cmd), the mode (every mode, ``lift`` too), contact and the events, the motion axes when the
family has them, the controller's signals (force- and length-valued ones in the family's units,
the rest as recorded), the Log panel on ``/log`` and the loop's lateness.

Decisions taken here:

* Foxglove's Plot panel has no scale factor, so the units of a family come from a user script
  (the layout's ``userNodes``): it reads ``/telemetry`` and publishes
  ``/studio_script/hil_display`` with each plotted field multiplied into the family's unit (a
  null, a non-finite value in the recording, becomes NaN: a gap, never a 0). The script runs in
  Foxglove on a live view and on a recording alike; its output fields keep the recorded names
  with the display unit appended (``f_uN``, ``x_mm``).
* The force axis family keeps the file name ``hil-layout.json``, which the docs have always
  pointed at; the others are ``hil-layout-<family>.json``.
* Families are listed here by rig file name, not guessed from a rig's contents: a new rig file
  gets a family by one line here, and the test fails until it has one.
* Signals in N and m are scaled with the force and position; the others (gains, rates, counts,
  flags) are plotted as recorded in a second panel, their units in their labels.
"""
from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.wire.schema import EVENT_TOPIC, LOG_TOPIC, STATS_TOPIC, TELEMETRY_TOPIC, field_unit, sample_fields

LAYOUT_DIR = Path(__file__).resolve().parents[2] / "deploy" / "foxglove"
"""Where the layouts are written (the repository's ``deploy/foxglove``)."""
SCRIPT_TOPIC = "/studio_script/hil_display"
"""The user script's output topic (Foxglove requires the ``/studio_script/`` prefix)."""

MODE_STATES = (("init", "#9e9e9e"), ("approach", "#2196f3"), ("contact", "#4caf50"), ("retract", "#ff9800"),
               ("stopped", "#607d8b"), ("fault", "#f44336"), ("lift", "#9c27b0"))
"""The runtime's modes in index order (``hil.runtime.modes.MODE_NAMES``) and their colours."""
_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf",
            "#bcbd22", "#7f7f7f")
_PREFIX = {1.0: "", 1e3: "m", 1e6: "µ"}
_ASCII = {"": "", "m": "m", "µ": "u"}


@dataclass(frozen=True)
class Family:
    """Rigs that share one layout.

    Attributes:
        name: the family's name (``micro`` ...), in the layout's file name.
        title: what the layout shows, for its panels' titles.
        rigs: the rig files' names (``seed003`` for ``deploy/rigs/seed003.toml``).
        force_scale: display force = recorded force (N) x this: 1 (N) or 1e6 (µN).
        length_scale: display length = recorded length (m) x this: 1e3 (mm) or 1e6 (µm).
    """

    name: str
    title: str
    rigs: tuple[str, ...]
    force_scale: float
    length_scale: float

    @property
    def file_name(self) -> str:
        """The layout's file name in ``deploy/foxglove``."""
        return "hil-layout.json" if self.name == "force-axis" else f"hil-layout-{self.name}.json"


FAMILIES = (
    Family("force-axis", "force axis", ("default", "lab-example", "seed002", "seed002-mm"), 1.0, 1e3),
    Family("micro", "micro-scale axis", ("seed003", "seed003-serial"), 1e6, 1e6),
    Family("xy-table", "x-y table", ("seed000", "seed000-steel"), 1.0, 1e3),
    Family("writing-board", "writing board", ("seed001",), 1.0, 1e3),
    Family("moving-target", "moving target", ("seed004",), 1.0, 1e3),
)
"""Every rig file of ``deploy/rigs`` in exactly one family."""


def family_of(rig_file: str | Path) -> Family:
    """The family of a rig file (by its name, ``seed003.toml`` or a path to it).

    Raises:
        KeyError: naming the rig and the families known, if no family lists it.
    """
    stem = Path(rig_file).stem
    for fam in FAMILIES:
        if stem in fam.rigs:
            return fam
    known = ", ".join(f"{f.name} ({', '.join(f.rigs)})" for f in FAMILIES)
    raise KeyError(f"rig {stem!r} is in no Foxglove layout family; the families: {known}")


def layout_path(rig_file: str | Path) -> Path:
    """The layout file to import in Foxglove for a rig file.

    Raises:
        KeyError: if the rig is in no family (:func:`family_of`).
    """
    return LAYOUT_DIR / family_of(rig_file).file_name


def rig_fields(rig_file: str | Path) -> tuple[str, ...]:
    """The sample fields a run of the rig records (its default controller's signals included).

    Raises:
        hil.errors.ConfigError: if the rig file is not valid.
    """
    import controllers
    from hil.config.load import load_config

    cfg = load_config(rig_file)
    signals = controllers.load(cfg.controller_class).signal_names
    return sample_fields(cfg.force_axis.command_kind, [m.name for m in cfg.motion_axes], signals)


def _scale(fam: Family, name: str) -> float | None:
    """The factor into the family's display unit of a field in N or m; None for any other unit."""
    unit = "N" if name == "f_cmd" else field_unit(name)  # f_cmd: a torque axis's actuator force, N
    return fam.force_scale if unit == "N" else fam.length_scale if unit == "m" else None


def _display(fam: Family, name: str) -> tuple[str, str]:
    """(the script's output field, its unit label) of a scaled field."""
    scale = _scale(fam, name)
    assert scale is not None
    prefix = _PREFIX[scale]
    base = "N" if name == "f_cmd" else field_unit(name)
    stem = name[: -len(f"_{base}")] if name.endswith(f"_{base}") else name
    return f"{stem}_{_ASCII[prefix]}{base}", f"{prefix}{base}"


def _path(value: str, label: str, k: int) -> dict[str, Any]:
    return {"value": value, "label": label, "color": _COLOURS[k % len(_COLOURS)], "enabled": True,
            "timestampMethod": "receiveTime"}


def _plot(title: str, paths: list[dict[str, Any]], unit: str) -> dict[str, Any]:
    return {"foxglovePanelTitle": title, "paths": paths, "showLegend": True, "legendDisplay": "top",
            "showPlotValuesInLegend": True, "showXAxisLabels": True, "showYAxisLabels": True,
            "isSynced": True, "xAxisVal": "timestamp", "followingViewWidth": 10, "yAxisLabel": unit}


def _display_names(fam: Family, scaled: Sequence[str]) -> dict[str, tuple[str, str]]:
    """Each scaled field's (script output field, unit label); a name taken twice (seed004's signal
    ``x_cmd_m`` and the runtime's ``x_cmd``, both ``x_cmd_mm``) gets ``ctrl_`` on the signal."""
    out: dict[str, tuple[str, str]] = {}
    used: set[str] = set()
    for n in scaled:
        name, unit = _display(fam, n)
        if name in used:
            name = f"ctrl_{name}"
        used.add(name)
        out[n] = (name, unit)
    return out


def _scaled_plot(names_out: dict[str, tuple[str, str]], title: str, names: Sequence[str]) -> dict[str, Any]:
    paths, units = [], []
    for k, n in enumerate(names):
        out, unit = names_out[n]
        paths.append(_path(f"{SCRIPT_TOPIC}.{out}", f"{n} [{unit}]", k))
        units.append(unit)
    return _plot(f"{title} [{', '.join(dict.fromkeys(units))}]", paths, "/".join(dict.fromkeys(units)))


def _states(name: str, labels: Sequence[tuple[str, str]]) -> dict[str, Any]:
    return {"value": f"{TELEMETRY_TOPIC}.{name}", "label": name, "enabled": True, "timestampMethod": "receiveTime",
            "customStates": {"type": "discrete", "states": [
                {"value": str(i), "label": label, "color": colour} for i, (label, colour) in enumerate(labels)]}}


def _script(fam: Family, names_out: dict[str, tuple[str, str]]) -> str:
    """The user script: /telemetry -> SCRIPT_TOPIC, each scaled field in the family's unit."""
    outs = [(o, n, _scale(fam, n)) for n, (o, _u) in names_out.items()]
    lines = [
        "// Generated by hil.tools.foxglove_layouts: the recorded SI values in this layout's units.",
        'import { Input } from "./types";',
        "",
        f'export const inputs = ["{TELEMETRY_TOPIC}"];',
        f'export const output = "{SCRIPT_TOPIC}";',
        "",
        "type Output = {",
        *[f"  {o}: number;" for o, _n, _s in outs],
        "};",
        "",
        "// a null (a non-finite value in the recording) stays a gap: null * k would draw a 0",
        "const s = (v: number | null | undefined, k: number): number => (v === null || v === undefined ? NaN : v * k);",
        "",
        f'export default function script(event: Input<"{TELEMETRY_TOPIC}">): Output {{',
        "  const m = event.message as unknown as Record<string, number | null>;",
        "  return {",
        *[f'    {o}: s(m["{n}"], {k!r}),' for o, n, k in outs],
        "  };",
        "}",
        "",
    ]
    return "\n".join(lines)


def build_layout(fam: Family, fields: Sequence[str]) -> dict[str, Any]:
    """The layout of a family whose rigs record these fields.

    Args:
        fam: the family.
        fields: the union of its rigs' sample fields, in row order.

    Returns:
        The Foxglove layout as a dict (``configById``, ``layout``, ``userNodes`` ...).
    """
    has = set(fields)
    force = [n for n in ("f", "fd", "f_true", "f_cmd") if n in has]
    motion = [n for n in fields if n.endswith("_m") and n[: -2] + "_cmd_m" in has] + \
             [n for n in fields if n.endswith("_cmd_m") and n[: -6] + "_m" in has]
    own = set(force) | {"t", "tick", "x", "x_cmd", "mode", "contact", "lateness_us", "valid"} | set(motion)
    signals = [n for n in fields if n not in own]
    sig_scaled = [n for n in signals if _scale(fam, n) is not None]
    sig_raw = [n for n in signals if _scale(fam, n) is None]
    scaled = force + ["x", "x_cmd"] + sorted(motion, key=fields.index) + sig_scaled
    names_out = _display_names(fam, scaled)
    panels: dict[str, Any] = {
        "Plot!force": _scaled_plot(names_out, "Force", force),
        "Plot!position": _scaled_plot(names_out, "Position along the force axis", ["x", "x_cmd"]),
        "StateTransitions!mode": {
            "foxglovePanelTitle": "Mode, contact and events", "isSynced": True, "xAxisRange": 10, "showPoints": True,
            "paths": [_states("mode", MODE_STATES), _states("contact", (("free", "#9e9e9e"), ("contact", "#4caf50"))),
                      {"value": f"{EVENT_TOPIC}.kind", "label": "event", "enabled": True,
                       "timestampMethod": "receiveTime"}]},
        "RosOut!log": {"foxglovePanelTitle": "Events (Log)", "topicToRender": LOG_TOPIC, "minLogLevel": 1,
                       "searchTerms": [], "nameFilter": {}},
        "Plot!lateness": _plot("Loop lateness [µs]", [
            _path(f"{TELEMETRY_TOPIC}.lateness_us", "lateness per tick [µs]", 4),
            _path(f"{STATS_TOPIC}.lateness_us.p99", "p99 over the stats period [µs]", 5),
            _path(f"{STATS_TOPIC}.lateness_us.max", "max over the stats period [µs]", 6)], "µs"),
    }
    if motion:
        panels["Plot!motion"] = _scaled_plot(names_out, f"Motion of the {fam.title}", sorted(motion, key=fields.index))
    sig_force = [n for n in sig_scaled if _scale(fam, n) == fam.force_scale and field_unit(n) == "N"]
    sig_length = [n for n in sig_scaled if n not in sig_force]
    if sig_force:  # one unit per panel: a force and a length never share an axis
        panels["Plot!controller_force"] = _scaled_plot(names_out, "Controller's forces", sig_force)
    if sig_length:
        panels["Plot!controller_length"] = _scaled_plot(names_out, "Controller's positions", sig_length)
    if sig_raw:
        panels["Plot!controller_state"] = _plot("Controller signals, as recorded", [
            _path(f"{TELEMETRY_TOPIC}.{n}", f"{n} [{field_unit(n)}]" if field_unit(n) else n, k)
            for k, n in enumerate(sig_raw)], "")
    left = ["Plot!force", "Plot!position"] + (["Plot!motion"] if motion else [])
    middle = [p for p in ("Plot!controller_force", "Plot!controller_length", "Plot!controller_state") if p in panels]
    right = ["StateTransitions!mode", "RosOut!log", "Plot!lateness"]
    columns = [c for c in (left, middle, right) if c]
    return {
        "configById": panels,
        "globalVariables": {},
        "userNodes": {"hil-display-units": {"name": f"hil {fam.title}: display units",
                                            "sourceCode": _script(fam, names_out)}},
        "playbackConfig": {"speed": 1},
        "layout": _split("row", [_split("column", c) for c in columns]),
    }


def _split(direction: str, items: Sequence[Any]) -> Any:
    """A mosaic tree splitting items evenly along direction."""
    if len(items) == 1:
        return items[0]
    return {"direction": direction, "splitPercentage": round(100 / len(items)), "first": items[0],
            "second": _split(direction, items[1:])}


def family_fields(fam: Family, rigs_dir: Path) -> tuple[str, ...]:
    """The union of the sample fields of a family's rigs, in first-seen row order."""
    seen: dict[str, None] = {}
    for rig in fam.rigs:
        seen.update(dict.fromkeys(rig_fields(rigs_dir / f"{rig}.toml")))
    return tuple(seen)


def render(fam: Family, rigs_dir: Path) -> str:
    """The layout file's text for a family (sorted keys off: Foxglove keeps the panels' order)."""
    return json.dumps(build_layout(fam, family_fields(fam, rigs_dir)), indent=2, ensure_ascii=False) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Write every family's layout into ``deploy/foxglove``; ``--check`` only compares.

    Returns:
        0 when written (or up to date with ``--check``), 1 when ``--check`` finds a stale file.
    """
    args = list(sys.argv[1:] if argv is None else argv)
    rigs_dir = LAYOUT_DIR.parent / "rigs"
    stale = []
    for fam in FAMILIES:
        text, path = render(fam, rigs_dir), LAYOUT_DIR / fam.file_name
        if "--check" in args:
            if not path.exists() or path.read_text(encoding="utf-8") != text:
                stale.append(path.name)
        else:
            path.write_text(text, encoding="utf-8")
            print(f"wrote {path}")
    if stale:
        print(f"stale Foxglove layouts: {', '.join(stale)}; run python -m hil.tools.foxglove_layouts",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
