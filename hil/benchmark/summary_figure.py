"""``hil bench``'s summary figure: one PNG of every rig's errors against its sweep, and the paper's.

``DIR/summary.png`` has one row of panels per rig of the bench:

* **left**, the error against the sweep (or the variants: the bench's scenarios, in their order):
  the max error (solid, filled markers) and the RMS error (dashed, open markers) of every
  controller, and the paper's figures where ``[bench.paper]`` gives them (crosses, the
  controller's colour, "paper" in the legend);
* **right**, the method against the baseline(s): the improvement ratio (the baseline's error /
  the method's, max and RMS) per scenario, against the paper's baseline and, when that is not
  the k = 0 one, against the k = 0 baseline too; the paper's ratio where it gives both max
  errors (``hil.benchmark.report.comparisons``); a line at 1 (above it, the method is better).

Decisions taken here:

* A panel's error axis is logarithmic when its errors span more than a decade (seed 002's
  impedance baseline at 20 N against its method at 1 N), linear otherwise; errors are drawn
  with the SI prefix of the panel's largest error (µN for seed 003, N otherwise), so a µN rig
  never reads "0.00000".
* A row without figures (a run that faulted: NaN) leaves a gap in its line, never a 0.
* matplotlib (the ``[plot]`` extra) is imported only when the figure is drawn; without it the
  figure is skipped with one line on ``out``, as the bench's other figures are.
* Scenarios are categories on the x axis (their names, ``fd_N=10``), not numbers: a variant
  bench (touchdown speeds, surfaces) has no numeric sweep.
"""
from __future__ import annotations

import math
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, TextIO

SUMMARY_PNG = "summary.png"
"""The summary figure's file name in the bench's out dir."""
MISSING_MATPLOTLIB_LINE = ("hil: bench: no summary figure: matplotlib is not installed "
                           "(pip install -e '.[plot]')")
_PREFIXES = ((1.0, ""), (1e-3, "m"), (1e-6, "µ"))
_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf")


def _num(v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return math.nan
    return float(v)


def _prefix(values: Sequence[float]) -> tuple[float, str]:
    """The SI prefix for errors up to max(values), N: (divide by, prefix)."""
    top = max((abs(v) for v in values if math.isfinite(v)), default=1.0)
    for scale, name in _PREFIXES:
        if top >= scale:
            return scale, name
    return _PREFIXES[-1]


def _controllers(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The rig's controllers: method first, then the baselines, then the rest, as they come."""
    names = list(dict.fromkeys(r["controller"] for r in rows))
    rank = {c: (0 if any(r["controller"] == c and r.get("method") for r in rows) else
                1 if any(r["controller"] == c and (r.get("baseline") or r.get("paper_baseline")) for r in rows) else 2)
            for c in names}
    return sorted(names, key=lambda c: (rank[c], names.index(c)))


def _error_panel(ax: Any, rig: str, rows: Sequence[Mapping[str, Any]], scens: list[str]) -> None:
    xs = list(range(len(scens)))
    by = {(r["scenario"], r["controller"]): r for r in rows}
    errs = [_num(r.get(k)) for r in rows for k in ("max_err_N", "rms_err_N")]
    errs += [_num(v) for r in rows for k, v in (r.get("paper") or {}).items() if k in ("max_err_N", "rms_err_N")]
    scale, prefix = _prefix(errs)
    for k, ctrl in enumerate(_controllers(rows)):
        colour = _COLOURS[k % len(_COLOURS)]
        for key, style, fill, what in (("max_err_N", "-", colour, "max"), ("rms_err_N", "--", "none", "RMS")):
            ys = [_num(by.get((s, ctrl), {}).get(key)) / scale for s in scens]
            ax.plot(xs, ys, style, color=colour, marker="o", markerfacecolor=fill, label=f"{ctrl} {what}")
            paper = [_num((by.get((s, ctrl), {}).get("paper") or {}).get(key)) / scale for s in scens]
            if any(math.isfinite(p) for p in paper):
                ax.plot(xs, paper, linestyle="none", color=colour, marker="x", markersize=9,
                        label=f"{ctrl} {what}, paper")
    finite = [e / scale for e in errs if math.isfinite(e) and e > 0]
    if finite and max(finite) > 10 * min(finite):
        ax.set_yscale("log")
    ax.set_xticks(xs, scens, rotation=20, fontsize=8)
    ax.set_ylabel(f"error [{prefix}N]")
    ax.set_title(f"{rig}: force error against the sweep", fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=2)


def _ratio_panel(ax: Any, rig: str, comps: Sequence[Mapping[str, Any]], bench: Any, scens: list[str]) -> None:
    xs = list(range(len(scens)))
    by = {c["scenario"]: c for c in comps}
    two = bench.ratio_baseline != bench.baseline
    lines = [("max_ratio", "-", "o", f"max: {bench.ratio_baseline} / {bench.method}"),
             ("rms_ratio", "--", "s", f"RMS: {bench.ratio_baseline} / {bench.method}")]
    if two:
        lines += [("max_ratio_k0", "-", "^", f"max: {bench.baseline} (k = 0) / {bench.method}"),
                  ("rms_ratio_k0", "--", "v", f"RMS: {bench.baseline} (k = 0) / {bench.method}")]
    for k, (key, style, marker, label) in enumerate(lines):
        ys = [_num(by.get(s, {}).get(key)) for s in scens]
        ax.plot(xs, ys, style, marker=marker, color=_COLOURS[k % len(_COLOURS)], label=label)
    paper = [_num(by.get(s, {}).get("paper_max_ratio")) for s in scens]
    if any(math.isfinite(p) for p in paper):
        ax.plot(xs, paper, linestyle="none", marker="x", markersize=9, color="black", label="max, paper")
    ax.axhline(1.0, color="grey", linewidth=0.8)
    ax.set_xticks(xs, scens, rotation=20, fontsize=8)
    ax.set_ylabel("improvement ratio (baseline / method)")
    ax.set_title(f"{rig}: method against the baseline{'s' if two else ''}", fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)


def write_summary_figure(rows: Sequence[Mapping[str, Any]], benches: Mapping[str, Any], out_dir: str,
                         compare: Callable[[Sequence[Mapping[str, Any]], Any], list[dict[str, Any]]],
                         *, out: TextIO = sys.stderr) -> str | None:
    """Draw ``DIR/summary.png`` (see the module docstring).

    Args:
        rows: the bench's rows (one per rig, scenario and controller: ``spread_rows``), with their
            ``max_err_N``, ``rms_err_N``, ``paper`` and role flags.
        benches: rig name -> its ``BenchConfig`` (method, baselines).
        out_dir: the bench's out dir.
        compare: ``hil.benchmark.report.comparisons`` (passed in: the report imports this module).
        out: where the one line goes when matplotlib is absent.

    Returns:
        The figure's path, or None when it was skipped (no matplotlib, or no rows).

    Raises:
        OSError: if the PNG cannot be written.
    """
    if not rows:
        return None
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        print(MISSING_MATPLOTLIB_LINE, file=out)
        return None

    rigs = list(dict.fromkeys(r["rig"] for r in rows))
    fig = Figure(figsize=(13.0, 3.8 * len(rigs)), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(rigs), 2, squeeze=False)
    for i, rig in enumerate(rigs):
        rr = [r for r in rows if r["rig"] == rig]
        scens = [s for _i, s in sorted({(int(r.get("scenario_index") or 0), r["scenario"]) for r in rr})]
        scens = list(dict.fromkeys(scens))
        _error_panel(axes[i][0], rig, rr, scens)
        bench = benches.get(rig)
        if bench is not None:
            _ratio_panel(axes[i][1], rig, compare(rr, bench), bench, scens)
        else:
            axes[i][1].set_axis_off()
    fig.suptitle("hil bench: error (max, RMS) against the sweep, the method against the baseline(s), "
                 "the paper's figures as crosses", fontsize=11)
    path = Path(out_dir) / SUMMARY_PNG
    # the rigs in the PNG's own text too (a tEXt chunk), so a reader (or a test) can tell what it shows
    fig.savefig(path, dpi=100, metadata={"Title": "hil bench summary", "Description": "rigs: " + ", ".join(rigs)})
    return str(path)
