"""``python -m hil.benchmark.micro``: seed 003's figures from the microscale rig, against the paper's Table I.

Runs ``deploy/rigs/seed003.toml`` in lockstep on the three microstructures of Table I (72.5, 469
and 976 N/m: ``--set scenario.stiffness_N_per_m=...``, the one scenario switch) with each
controller named (default: the paper's procedure, ``env_estimation``, the continuous estimate,
``env_estimation_continuous``, and the paper's procedure with Fig. 2's inner position loop as an
integral loop, ``env_estimation_pcl``), records each run, and computes every figure *from the recording*
(``hil.benchmark.run_figures``): the steady-state error of each positive step on the true contact force, the
first step's overshoot and response time, whether the contact held at f_r = 0, whether the
negative reference broke it, and the pull-off force the measured force shows. It prints a table
and, with ``--json FILE``, writes one object per run.

A benchmark, not a test: it asserts nothing, and its figures are what this simulation gives, set
beside the paper's where the paper has one.
"""
from __future__ import annotations

import argparse
import io
import json
import math
import os
import sys
import tempfile
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

#: seed 003, Table I: stiffness N/m -> (response time s, overshoot %)
TABLE_I = {72.5: (0.150, 20.0), 469.0: (0.192, 25.0), 976.0: (0.386, 65.0)}
RIG = "deploy/rigs/seed003.toml"
CONTROLLERS = ("env_estimation", "env_estimation_continuous", "env_estimation_pcl")


def run_one(rig: str, stiffness: float, controller: str, out_dir: str, extra: Sequence[str] = ()) -> dict[str, Any]:
    """One lockstep run and its figures (computed from its recording)."""
    import numpy as np

    from hil.config.load import load_config
    from hil.benchmark.run_figures import pull_offs, step_figures
    from hil.tools.recording import read_recording
    from hil.launch import run

    # no live telemetry: runs in parallel would contend for one zenoh port, and nobody watches a bench
    sets = [f"scenario.stiffness_N_per_m={stiffness!r}", f'controller.name="{controller}"', "telemetry.enabled=false", *extra]
    cfg = load_config(rig, sets)
    path = os.path.join(out_dir, f"{cfg.name}-{stiffness:g}-{controller}.mcap")
    report: dict[str, Any] = {}
    status = run(cfg, lockstep=True, record_path=path, out=io.StringIO(), report=report)
    rec = read_recording(path)
    c = rec.columns
    t, fd, f, f_true = c["t"], c["fd"], c["f"], c["f_true"]
    steps = step_figures(t, fd, f_true)
    positive = [s for s in steps if s.fd_N > 0.0]
    first = next((s for s in steps if s.fd_from_N == 0.0 and s.fd_N > 0.0), None)
    events = pull_offs(t, f)
    zero = [s for s in steps if s.fd_N == 0.0 and s.fd_from_N > 0.0]
    neg = [s for s in steps if s.fd_N < 0.0]
    held = bool(zero) and not any(zero[0].t_s <= te <= zero[0].end_s for te, _ in events)
    broke = [(te, fo) for te, fo in events if neg and neg[0].t_s <= te <= neg[0].end_s]
    k_hat = c.get("k_hat_e_N_per_m")
    paper = TABLE_I.get(stiffness)
    return {
        "rig": cfg.name, "stiffness_N_per_m": stiffness, "controller": controller, "status": status,
        "ticks": report.get("ticks"), "fault": report.get("fault"),
        "ss_errors_uN": [round(s.ss_error_N * 1e6, 3) for s in positive],
        "max_abs_ss_error_uN": max((abs(s.ss_error_N) * 1e6 for s in positive), default=math.nan),
        "first_overshoot_pct": first.overshoot_pct if first else math.nan,
        "first_response_ms": first.response_s * 1e3 if first else math.nan,
        "overshoots_pct": [round(s.overshoot_pct, 2) for s in positive],
        "held_at_zero": held, "broken_by_negative": bool(broke),
        "pull_off_uN": broke[0][1] * 1e6 if broke else math.nan,
        "k_hat_final_N_per_m": float(k_hat[np.isfinite(k_hat)][-1]) if k_hat is not None and np.isfinite(k_hat).any() else math.nan,
        "paper_response_ms": paper[0] * 1e3 if paper else None, "paper_overshoot_pct": paper[1] if paper else None,
        "recording": path,
    }


def _row(r: dict[str, Any]) -> str:
    pr = f"{r['paper_response_ms']:.0f}" if r["paper_response_ms"] is not None else "-"
    po = f"{r['paper_overshoot_pct']:.0f}" if r["paper_overshoot_pct"] is not None else "-"
    return (f"| {r['stiffness_N_per_m']:g} | {r['controller']} | {r['max_abs_ss_error_uN']:.2f} | "
            f"{r['first_response_ms']:.1f} ({pr}) | {r['first_overshoot_pct']:.1f} ({po}) | "
            f"{'yes' if r['held_at_zero'] else 'NO'} | {'yes' if r['broken_by_negative'] else 'NO'} | "
            f"{r['pull_off_uN']:.1f} | {r['k_hat_final_N_per_m']:.1f} | {r['status']} |")


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hil.benchmark.micro", description=__doc__.splitlines()[0])
    ap.add_argument("--rig", default=RIG)
    ap.add_argument("--controllers", default=",".join(CONTROLLERS), help="comma-separated [controllers.<name>] of the rig")
    ap.add_argument("--stiffness", default="72.5,469,976", help="comma-separated N/m")
    ap.add_argument("--out", default=None, help="directory for the recordings (default: a temporary one)")
    ap.add_argument("--json", default=None, help="write the figures here")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="an override for every run")
    a = ap.parse_args(argv)
    try:
        ks = [float(x) for x in a.stiffness.split(",")]
    except ValueError:
        ap.error(f"--stiffness {a.stiffness!r}: expected comma-separated numbers (N/m)")
    names = [x for x in a.controllers.split(",") if x]
    tmp = None if a.out else tempfile.TemporaryDirectory(prefix="hil-bench-micro-")
    out_dir = a.out or tmp.name  # type: ignore[union-attr]
    os.makedirs(out_dir, exist_ok=True)
    jobs = [(a.rig, k, n, out_dir, tuple(a.set)) for k in ks for n in names]
    try:
        with ProcessPoolExecutor(max_workers=max(1, a.jobs)) as ex:
            rows = list(ex.map(run_one, *zip(*jobs)))
    finally:
        if tmp is not None and a.json is None:
            tmp.cleanup()
    print("| k_e N/m | controller | max \\|ss err\\| µN | response ms (paper) | overshoot % (paper) | held at 0 | "
          "broken by f_r < 0 | pull-off µN | k̂e N/m | exit |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(_row(r))
    if a.json:
        with open(a.json, "w", encoding="utf-8") as fh:
            json.dump(rows, fh, indent=1, default=lambda v: None)
    return 0


if __name__ == "__main__":
    sys.exit(main())
