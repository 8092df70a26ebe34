"""``hil bench``'s outputs: ``bench.md`` (tables, ratios, the paper's figures, findings) and the PNGs.

Decisions taken here:

* Figures are printed to 4 significant digits in SI units (N, %, s), the same for a 20 N arm and
  a 1 mN probe; ``inf`` settling is "never", NaN is "-".
* **Improvement ratio** = baseline's error / method's error, per scenario, for max and RMS; the
  paper's ratio is printed beside it where the paper gives both max errors (seed 002, Table 1).
  "beats" means the method's max *and* RMS are below the baseline's.
* The ratio is taken against the baseline the paper compares against (``[bench] paper_baseline``:
  seeds 001 and 004's fixed-reference impedance), with the k = 0 ``baseline``'s ratio beside it
  when they differ. A baseline that faulted has no figures, so the ratio against it is "-"
  (not infinite: a fault is not a measure of how much better the method is); the method beats
  it when the method itself did not fault, and the comparison says so with the fault's time.
  ``--json`` carries the same ratios on each method's row (``max_ratio``, ``rms_ratio`` against
  the paper's baseline; ``max_ratio_k0``, ``rms_ratio_k0`` against the k = 0 one), per seed.
* Where the paper gives a figure for a row, the row shows it beside ours and its ratio
  (ours / paper); a rig's own ``[bench] notes`` say which assumption decides a difference. The
  report never judges a paper figure "reproduced" by a tolerance: it prints both.
* The summary figure (``hil.benchmark.summary_figure``) is drawn with the PNGs and shown first,
  under its own heading; ``--no-plots`` skips it with them.
"""
from __future__ import annotations

import math
import subprocess
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from hil.config.bench import BenchConfig
from hil.benchmark.metrics import __doc__ as METRICS_DOC
from hil.benchmark.spread import beats
from hil.benchmark.summary_figure import write_summary_figure

#: units of the figures, by row key
UNITS = {"fd_N": "N", "max_err_N": "N", "rms_err_N": "N", "overshoot_pct": "%", "settling_s": "s", "off_contact_pct": "%"}


def fmt(v: Any) -> str:
    """A figure for a table cell."""
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "-"
        if math.isinf(v):
            return "never"
        return f"{v:.4g}"
    return str(v)


def write_plots(rows: Sequence[Mapping[str, Any]], out_dir: str) -> dict[tuple[str, str], str]:
    """One PNG per (rig, scenario): every controller's true force and fd, position below."""
    from hil.tools.plot import plot_runs

    groups: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["rig"], r["scenario"]), []).append(r)
    out: dict[tuple[str, str], str] = {}
    for (rig, scen), rs in groups.items():
        name = f"{rig}-{scen}".replace("/", "_").replace(" ", "_") + ".png"
        path = str(Path(out_dir) / name)
        plot_runs([r["recording"] for r in rs], path, labels=[r["controller"] for r in rs], force="f_true",
                  title=f"{rig} · {scen} · true contact force f_true and fd; position x")
        out[(rig, scen)] = name
    return out


def _fig(r: Mapping[str, Any], name: str) -> str:
    """A figure, with its [min, max] over the seeds when the row ran on several."""
    if int(r.get("seeds") or 1) > 1:
        return f"{fmt(r.get(name))} [{fmt(r.get(name + '_min'))}, {fmt(r.get(name + '_max'))}]"
    return fmt(r.get(name))


def _ratio(a: Any, b: Any) -> float:
    try:
        a, b = float(a), float(b)
    except (TypeError, ValueError):
        return math.nan
    if not (math.isfinite(a) and math.isfinite(b)) or b <= 0.0:
        return math.nan
    return a / b


def _version() -> str:
    try:
        r = subprocess.run(["git", "describe", "--always", "--dirty"], capture_output=True, text=True, timeout=5,
                           cwd=Path(__file__).resolve().parent)
        return r.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _fault_at(r: Mapping[str, Any]) -> float:
    v = r.get("fault_at_s")
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan


def row_ratios(rows: Sequence[dict[str, Any]], benches: Mapping[str, BenchConfig]) -> None:
    """On each method row: ``max_ratio``, ``rms_ratio`` against the paper's baseline of the same
    rig, scenario and seed, and ``max_ratio_k0``, ``rms_ratio_k0`` against the k = 0 one (NaN where
    a baseline has no figures)."""
    by = {(r["rig"], r["scenario"], r.get("seed"), r["controller"]): r for r in rows}
    for r in rows:
        b = benches[r["rig"]]
        if r["controller"] != b.method:
            continue
        for suffix, name in (("", b.ratio_baseline), ("_k0", b.baseline)):
            base = by.get((r["rig"], r["scenario"], r.get("seed"), name), {})
            for fig in ("max", "rms"):
                r[f"{fig}_ratio{suffix}"] = _ratio(base.get(f"{fig}_err_N"), r.get(f"{fig}_err_N"))


def comparisons(rows: Sequence[Mapping[str, Any]], bench: BenchConfig) -> list[dict[str, Any]]:
    """Per scenario of one rig: the method against the paper's baseline (and the k = 0 one), ours and the paper's."""
    by = {(r["scenario"], r["controller"]): r for r in rows}
    out = []
    for scen in dict.fromkeys(r["scenario"] for r in rows):
        base, meth = by.get((scen, bench.ratio_baseline)), by.get((scen, bench.method))
        if base is None or meth is None:
            continue
        k0 = by.get((scen, bench.baseline), {})
        pm, pb = meth.get("paper", {}).get("max_err_N"), base.get("paper", {}).get("max_err_N")
        out.append({
            "scenario": scen,
            "max_ratio": _ratio(base["max_err_N"], meth["max_err_N"]),
            "rms_ratio": _ratio(base["rms_err_N"], meth["rms_err_N"]),
            "paper_max_ratio": _ratio(pb, pm),
            # with several seeds: only when the method's worst seed beats the baseline's best (hil.benchmark.spread)
            "beats": beats(base, meth, "max_err_N") and beats(base, meth, "rms_err_N"),
            "max_ratio_k0": _ratio(k0.get("max_err_N"), meth["max_err_N"]),
            "rms_ratio_k0": _ratio(k0.get("rms_err_N"), meth["rms_err_N"]),
            "beats_k0": bool(k0) and beats(k0, meth, "max_err_N") and beats(k0, meth, "rms_err_N"),
            "baseline_fault_at_s": _fault_at(base) if not math.isfinite(_fault_at(meth)) else math.nan,
        })
    return out


def _rig_section(rig: str, rows: Sequence[Mapping[str, Any]], bench: BenchConfig,
                 plots: Mapping[tuple[str, str], str]) -> list[str]:
    rig_path = rows[0].get("rig_path", "")
    paper_base = (f"the paper's baseline `{bench.ratio_baseline}`, k = 0 baseline `{bench.baseline}`"
                  if bench.ratio_baseline != bench.baseline else f"baseline `{bench.baseline}`")
    lines = [f"## {rig}", "", f"`{rig_path}`: {paper_base}, method `{bench.method}`; "
             f"window from the first contact + {bench.settle_s:g} s to the task's end, transient read over "
             f"{bench.transient_s:g} s.", ""]
    lines += ["| scenario | controller | role | fd N | max err N | RMS err N | off contact % | overshoot % | settling s | "
              "contact losses | paper (ours / paper) | exit |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        role = "method" if r["method"] else ""
        if r.get("paper_baseline") and not r["baseline"]:
            role = "paper's baseline"
        elif r["baseline"]:
            role = "baseline" if bench.ratio_baseline == bench.baseline else "k = 0 baseline"
        paper = "; ".join(f"{k} {fmt(v)} {UNITS.get(k, '')} ({fmt(_ratio(r.get(k), v))}x)"
                          for k, v in r.get("paper", {}).items()) or "-"
        exit_ = str(r["status"]) + (f": {r['fault']}" if r.get("fault") else "")
        fault_at = r.get("fault_at_s")
        if isinstance(fault_at, float) and math.isfinite(fault_at):
            exit_ = f"fault at {fault_at:.3g} s (no figures); " + exit_
        lines.append(f"| {r['scenario']} | {r['controller']} | {role} | {fmt(r['fd_N'])} | {_fig(r, 'max_err_N')} | "
                     f"{_fig(r, 'rms_err_N')} | {_fig(r, 'off_contact_pct')} | {_fig(r, 'overshoot_pct')} | "
                     f"{_fig(r, 'settling_s')} | {_fig(r, 'contact_losses')} | {paper} | {exit_} |")
    comp = comparisons(rows, bench)
    if comp:
        two = bench.ratio_baseline != bench.baseline
        lines += ["", f"Method against {'the paper' + chr(39) + 's ' if two else ''}baseline (improvement ratio = "
                  f"`{bench.ratio_baseline}`'s error / `{bench.method}`'s"
                  + (f"; beside it the k = 0 `{bench.baseline}`'s" if two else "") + "):", "",
                  "| scenario | max ratio | RMS ratio | paper's max ratio | method beats baseline (max and RMS) |"
                  + (" k = 0: max ratio | k = 0: RMS ratio | beats k = 0 |" if two else ""),
                  "|---|---|---|---|---|" + ("---|---|---|" if two else "")]
        for c in comp:
            extra = (f" {fmt(c['max_ratio_k0'])} | {fmt(c['rms_ratio_k0'])} | {fmt(bool(c['beats_k0']))} |"
                     if two else "")
            won = fmt(bool(c["beats"]))
            if math.isfinite(c["baseline_fault_at_s"]):  # no ratio, but the method stayed on where the baseline failed
                won = f"yes: the baseline faulted at {c['baseline_fault_at_s']:.3g} s, the method did not"
            lines.append(f"| {c['scenario']} | {fmt(c['max_ratio'])} | {fmt(c['rms_ratio'])} | "
                         f"{fmt(c['paper_max_ratio'])} | {won} |" + extra)
    for scen in dict.fromkeys(r["scenario"] for r in rows):
        if (rig, scen) in plots:
            lines += ["", f"![{rig} {scen}]({plots[(rig, scen)]})"]
    if bench.notes.strip():
        lines += ["", "### What the simulation shows", "", bench.notes.strip()]
    return lines + [""]


def write_report(rows: Sequence[Mapping[str, Any]], benches: Mapping[str, BenchConfig],
                 plots: Mapping[tuple[str, str], str], out_dir: str, *, wall_s: float, workers: int) -> str:
    """Write ``DIR/bench.md``; return its path."""
    rigs = list(dict.fromkeys(r["rig"] for r in rows))
    sim = sum(float(r.get("sim_s") or 0.0) for r in rows)
    lines = ["# hil bench", "",
             f"{len(rows)} lockstep runs of {len(rigs)} rigs ({sim:.1f} s simulated) in {wall_s:.1f} s wall on "
             f"{workers} jobs; {time.strftime('%Y-%m-%d %H:%M:%S %Z')}; version {_version()}.", "",
             "## Metrics", ""]
    doc = (METRICS_DOC or "").split("Decisions taken here:")[0]
    lines += [ln[0:] for ln in doc.splitlines()[2:]]
    lines += [""]
    # with the PNGs (not under --no-plots): every rig's errors against its sweep, and the paper's
    summary = write_summary_figure(rows, benches, out_dir, comparisons) if plots else None
    if summary is not None:
        lines += ["## Summary", "", f"![every rig's error against its sweep, and the paper's]({Path(summary).name})", ""]
    for rig in rigs:
        lines += _rig_section(rig, [r for r in rows if r["rig"] == rig], benches[rig], plots)
    path = Path(out_dir) / "bench.md"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return str(path)
