"""The Foxglove layouts, one per rig family (issue 20 item 9): each shows what its rigs record.

The old single layout had no ``lift`` state, no ``f_true``, no controller or motion panels, and
one scale for seed003's µN and a 40 N rig. Each family's layout is checked against the fields
its rigs' runs record (``hil.wire.schema.sample_fields`` of the rig and its controller), and the
committed files against the generator's output.
"""
from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import pytest

from hil.tools.foxglove_layouts import FAMILIES, LAYOUT_DIR, SCRIPT_TOPIC, family_of, layout_path, main, rig_fields
from hil.wire.schema import TELEMETRY_TOPIC, TOPICS
from rigutil import ROOT

RIGS = sorted((ROOT / "deploy" / "rigs").glob("*.toml"))


def _leaves(node: Any) -> list[str]:
    return [node] if isinstance(node, str) else _leaves(node["first"]) + _leaves(node["second"])


def _layout(rig: Path) -> dict[str, Any]:
    return json.loads(layout_path(rig).read_text(encoding="utf-8"))


def _paths(layout: dict[str, Any]) -> list[str]:
    return [p["value"] for cfg in layout["configById"].values() for p in cfg.get("paths", [])]


def _script(layout: dict[str, Any]) -> tuple[dict[str, str], set[str]]:
    """The user script's (output field -> recorded field it reads) and its declared output fields."""
    (node,) = layout["userNodes"].values()
    src = node["sourceCode"]
    assert f'export const output = "{SCRIPT_TOPIC}"' in src and f'inputs = ["{TELEMETRY_TOPIC}"]' in src
    reads = dict(re.findall(r'^\s+(\w+): s\(m\["([^"]+)"\], [0-9.e+]+\),$', src, re.M))
    declared = set(re.findall(r"^\s+(\w+): number;$", src, re.M))
    return reads, declared


def test_every_rig_has_a_layout_and_the_files_are_current() -> None:
    assert RIGS
    for rig in RIGS:
        assert layout_path(rig).is_file(), rig.name
    assert main(["--check"]) == 0   # the committed layouts are the generator's output
    assert sorted(p.name for p in LAYOUT_DIR.glob("*.json")) == sorted(f.file_name for f in FAMILIES)
    with pytest.raises(KeyError, match=r"rig 'nope' is in no Foxglove layout family; the families: force-axis"):
        family_of("nope.toml")


@pytest.mark.parametrize("rig", RIGS, ids=lambda p: p.stem)
def test_the_layout_shows_what_the_rig_records(rig: Path) -> None:
    layout, fields = _layout(rig), set(rig_fields(rig))
    assert sorted(_leaves(layout["layout"])) == sorted(layout["configById"])   # every panel placed once
    reads, declared = _script(layout)
    assert set(reads) == declared
    shown: set[str] = set()
    for value in _paths(layout):
        topic, _, field = value.partition(".")
        if topic == SCRIPT_TOPIC:
            assert field in declared, value
            shown.add(reads[field])
        else:
            assert topic in TOPICS, value
            if topic == TELEMETRY_TOPIC:
                shown.add(field)
    family_fields = set().union(*(rig_fields(ROOT / "deploy" / "rigs" / f"{r}.toml") for r in family_of(rig).rigs))
    assert set(reads.values()) <= family_fields          # the script reads only recorded fields
    # every field of the run is drawn (lift among the modes, f_true, the motion axes, the controller's signals),
    # except the bookkeeping ones
    assert fields - {"t", "tick", "valid"} <= shown, sorted(fields - {"t", "tick", "valid"} - shown)
    modes = next(p for p in layout["configById"]["StateTransitions!mode"]["paths"] if p["value"] == "/telemetry.mode")
    assert [s["label"] for s in modes["customStates"]["states"]][-1] == "lift"
    assert layout["configById"]["RosOut!log"]["topicToRender"] == "/log"
    if any(f.endswith("_cmd_m") for f in fields):
        assert "Plot!motion" in layout["configById"]


def test_each_family_has_its_own_units() -> None:
    micro = _layout(ROOT / "deploy/rigs/seed003.toml")["configById"]
    axis = _layout(ROOT / "deploy/rigs/default.toml")["configById"]
    assert micro["Plot!force"]["yAxisLabel"] == "µN" and micro["Plot!position"]["yAxisLabel"] == "µm"
    assert axis["Plot!force"]["yAxisLabel"] == "N" and axis["Plot!position"]["yAxisLabel"] == "mm"
    src = next(iter(_layout(ROOT / "deploy/rigs/seed003.toml")["userNodes"].values()))["sourceCode"]
    assert 'f_uN: s(m["f"], 1000000.0)' in src and 'x_um: s(m["x"], 1000000.0)' in src
    board = _layout(ROOT / "deploy/rigs/seed001.toml")["configById"]
    assert {"u_m [mm]", "v_m [mm]"} <= {p["label"] for p in board["Plot!motion"]["paths"]}
    assert "f_hat_N [N]" in {p["label"] for p in board["Plot!controller_force"]["paths"]}
