"""``[bench]`` of a rig file: the scenarios ``hil bench`` runs the rig's controllers on, and the paper's figures.

```toml
[bench]
duration_s = 45.0            # lockstep length of every row, s (omit when the task ends by itself)
settle_s = 1.0               # the metric window starts this long after a plateau or a contact begins
transient_s = 2.0            # overshoot and settling are read within this long of the first contact
baseline = "impedance"       # the [controllers.<name>] of the conventional (k = 0) baseline
method = "variable_damping"  # the [controllers.<name>] of the rig's own paper's method
paper_baseline = "fixed_reference"  # the one the paper compares against (default: baseline)
sweep = { key = "task.fd_N", values = [1.0, 5.0, 10.0, 20.0] }
variants = [ { name = "sine", set = { "axes.target.path" = { shape = "sine", ... } } } ]
notes = "what the simulation shows against the paper, and why (markdown)"

[bench.paper]                # per controller, per metric: one number, or one per scenario
impedance = { max_err_N = [0.32, 0.84, 1.63, 3.73] }
```

Decisions taken here:

* Scenarios are the sweep's values (outer) times the variants (inner); a rig with neither has one
  scenario, ``default``. A sweep scenario is named ``<last part of the key>=<value>``
  (``fd_N=5``), a variant by its ``name``, both joined by ``/``.
* Overrides are ``hil run --set`` strings (``hil.config.overrides``), so a scenario is exactly what
  ``hil run RIG --set ...`` would run, and a bad one is the same config error, found by
  ``check_scenarios`` before anything runs.
* ``baseline`` and ``method`` must name ``[controllers.<name>]`` tables: the bench never invents a
  baseline's parameters (its m, b are the rig's, written beside the method's).
* ``paper_baseline`` (issue 19, item 2) names the controller the rig's paper argues its method
  against (seeds 001 and 004: a fixed-reference impedance, not the k = 0 one); the improvement
  ratio is taken against it, the k = 0 ``baseline`` shown beside. Absent, it is ``baseline``
  (the paper's comparison is the k = 0 law, as seed 002's Table 1). It may not be ``method``: a
  method measured against itself has ratio 1 by construction.
* A paper figure is a number for every scenario or a list with one entry per scenario (``nan``
  is not TOML; a row the paper does not give is left out by giving the controller no entry, or a
  list is not used for that metric).
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from hil.config.table import REQUIRED, Table
from hil.errors import ConfigError

#: the metrics a paper figure may give (the bench's row columns)
PAPER_METRICS = ("max_err_N", "rms_err_N", "overshoot_pct", "settling_s")


@dataclass(frozen=True)
class BenchScenario:
    """One scenario of a rig's bench: its name, its ``--set`` overrides and its index."""

    name: str
    sets: tuple[str, ...]
    index: int
    #: the swept value, when the scenario comes from a sweep
    value: float | None = None


@dataclass(frozen=True)
class BenchConfig:
    """A validated ``[bench]`` table (SI units)."""

    baseline: str
    method: str
    duration_s: float | None = None
    settle_s: float = 1.0
    transient_s: float = 2.0
    sweep_key: str | None = None
    sweep_values: tuple[float, ...] = ()
    variants: tuple[tuple[str, tuple[str, ...]], ...] = ()
    notes: str = ""
    #: controller -> metric -> one figure per scenario (None where the paper gives none)
    paper: Mapping[str, Mapping[str, tuple[float | None, ...]]] = field(default_factory=dict)
    #: the controller the paper compares its method against (None: ``baseline``)
    paper_baseline: str | None = None

    @property
    def ratio_baseline(self) -> str:
        """The controller the improvement ratio is taken against: ``paper_baseline`` or ``baseline``."""
        return self.paper_baseline or self.baseline

    def scenarios(self) -> list[BenchScenario]:
        """The scenarios in bench order (sweep outer, variants inner)."""
        sweep: list[tuple[str, tuple[str, ...], float | None]] = [("", (), None)]
        if self.sweep_key is not None:
            short = self.sweep_key.rsplit(".", 1)[-1]
            sweep = [(f"{short}={v:g}", (f"{self.sweep_key}={format_toml(v)}",), v) for v in self.sweep_values]
        variants: list[tuple[str, tuple[str, ...]]] = list(self.variants) or [("", ())]
        out: list[BenchScenario] = []
        for sname, ssets, value in sweep:
            for vname, vsets in variants:
                name = "/".join(p for p in (sname, vname) if p) or "default"
                out.append(BenchScenario(name, (*ssets, *vsets), len(out), value))
        return out

    def paper_figure(self, controller: str, metric: str, index: int) -> float | None:
        """The paper's figure for a row, or None."""
        per = self.paper.get(controller, {}).get(metric)
        return per[index] if per is not None and index < len(per) else None


def format_toml(v: Any) -> str:
    """A TOML value's text (numbers, strings, booleans, lists, inline tables), for ``--set``."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"{v!r}: TOML has no such number here")
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(format_toml(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{ " + ", ".join(f"{_toml_key(k)} = {format_toml(x)}" for k, x in v.items()) + " }"
    raise ValueError(f"{v!r}: expected a TOML value (number, string, boolean, list, table)")


def _toml_key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() else format_toml(k)


def read_bench(path: str, t: Table, controllers: Mapping[str, Any], task_ends: bool) -> BenchConfig | None:
    """``[bench]``, or None when the rig has none.

    Args:
        path: the rig file, for messages.
        t: the table being read.
        controllers: the rig's ``[controllers.<name>]`` keys.
        task_ends: whether the rig's task ends by itself (a ``hold_s`` or a path's end).

    Raises:
        ConfigError: naming the key, its value and what was expected.
    """
    if not t.data:
        return None
    names = sorted(controllers)
    baseline = t.string("baseline", REQUIRED)
    method = t.string("method", REQUIRED)
    paper_baseline = t.string("paper_baseline", None) if "paper_baseline" in t.data else None
    for key, name in (("baseline", baseline), ("method", method), ("paper_baseline", paper_baseline)):
        if name is not None and name not in controllers:
            raise ConfigError(path, t.key(key), name, f"a [controllers.<name>] of this rig ({', '.join(names)})")
    if paper_baseline is not None and paper_baseline == method:
        raise ConfigError(path, t.key("paper_baseline"), paper_baseline,
                          f"a controller other than the method ({method}): the one the paper compares it against")
    duration = t.number("duration_s", None, 0.01, 1.0e5) if "duration_s" in t.data else None
    if duration is None and not task_ends:
        raise ConfigError(path, t.key("duration_s"), None, "a run length (the rig's task does not end by itself)")
    settle = t.number("settle_s", 1.0, 0.0, 1.0e4)
    transient = t.number("transient_s", 2.0, 1.0e-4, 1.0e4, lo_open=True)
    notes = t.string("notes", "")
    sweep_key, values = None, ()
    if "sweep" in t.data:
        st = t.table("sweep")
        sweep_key = st.string("key", REQUIRED)
        if not sweep_key or any(not p for p in sweep_key.split(".")):
            raise ConfigError(path, st.key("key"), sweep_key, "a dotted key of the rig, as hil run --set takes")
        raw = st.take("values", REQUIRED)
        if (not isinstance(raw, list) or not raw
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in raw)):
            raise ConfigError(path, st.key("values"), raw, "a non-empty list of finite numbers")
        values = tuple(float(v) for v in raw)
        st.done()
    variants: list[tuple[str, tuple[str, ...]]] = []
    if "variants" in t.data:
        raw_v = t.take("variants", None)
        if not isinstance(raw_v, list) or not raw_v:
            raise ConfigError(path, t.key("variants"), raw_v, "a non-empty list of { name, set = { KEY = VALUE } }")
        for i, entry in enumerate(raw_v):
            vt = Table(path, f"{t.key('variants')}.{i}", entry)
            name = vt.string("name", REQUIRED)
            if not name or "/" in name or name in (n for n, _ in variants):
                raise ConfigError(path, vt.key("name"), name, "a unique name without '/'")
            sets = vt.take("set", REQUIRED)
            if not isinstance(sets, dict) or not sets:
                raise ConfigError(path, vt.key("set"), sets, "a table of dotted keys and TOML values")
            try:
                variants.append((name, tuple(f"{k}={format_toml(v)}" for k, v in sets.items())))
            except ValueError as err:  # a value --set cannot carry (nan, inf): one line naming it
                raise ConfigError(path, vt.key("set"), sets, f"dotted keys and finite TOML values ({err})") from None
            vt.done()
    n = max(1, len(values)) * max(1, len(variants))
    paper: dict[str, dict[str, tuple[float | None, ...]]] = {}
    if "paper" in t.data:
        pt = t.table("paper")
        for ctrl in list(pt.data):
            if ctrl not in controllers:
                raise ConfigError(path, pt.key(ctrl), pt.data[ctrl], f"a [controllers.<name>] of this rig ({', '.join(names)})")
            ct = pt.table(ctrl)
            per: dict[str, tuple[float | None, ...]] = {}
            for metric in list(ct.data):
                if metric not in PAPER_METRICS:
                    raise ConfigError(path, ct.key(metric), ct.data[metric], f"one of {', '.join(PAPER_METRICS)}")
                v = ct.take(metric, None)
                if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
                    per[metric] = (float(v),) * n
                elif (isinstance(v, list) and len(v) == n
                      and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)):
                    per[metric] = tuple(float(x) for x in v)
                else:
                    raise ConfigError(path, ct.key(metric), v, f"a number, or a list of {n} numbers (one per scenario)")
            paper[ctrl] = per
        pt.done()
    t.done()
    return BenchConfig(baseline, method, duration, settle, transient, sweep_key, values, tuple(variants), notes, paper,
                       paper_baseline)
