#!/usr/bin/env python3
"""Benchmark: `dedc-hil sweep` throughput on fig9c (5 s at 1 kHz, J and K of every link drawn
log-uniformly in 0.5x..2x: config/sweeps/fig9c_mismatch_mc.yaml), in one run:

1. batched in-process (the default engine, B members per numpy pass) over N members;
2. the naive loop, one `simulate.run` per member (the `--batch 1` engine), on the first
   M of the same members, and one `dedc-hil simulate` to MCAP + `inspect` per member on a
   few: the ratio to 1 per run;
3. the same N members through a 2-worker Dask LocalCluster on 127.0.0.1 (``--dask``).

Rows are checked equal between the engines (bit for bit) before a figure is printed. The
issue's target (10,000 runs in under 60 s in-process) is extrapolated from the measured rate.

    .venv/bin/python tools/bench/sweep.py [--runs 1000] [--naive 20] [--batch 500] [--dask]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from dedc_hil.analysis.sweep import engines, members  # noqa: E402
from dedc_hil.analysis.sweep.spec import load_spec, member_scenario  # noqa: E402

SPEC = ROOT / "config" / "sweeps" / "fig9c_mismatch_mc.yaml"
TARGET_RUNS, TARGET_S = 10_000, 60.0


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(
        a[k] == b[k] or (isinstance(a[k], float) and math.isnan(a[k]) and math.isnan(b[k]))
        for k in a
    )


def _timed(fn, cpu: dict | None = None):
    """(result, wall seconds); the process's CPU seconds into ``cpu["s"]`` (on a loaded machine
    the CPU time says what a quiet one would take, the wall time what this one took)."""
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    if cpu is not None:
        cpu["s"] = time.process_time() - c0
    return out, time.perf_counter() - t0


def naive_cli(spec, ids) -> float:
    """Seconds per member of `simulate` to MCAP then `inspect` (what a script would do)."""
    from dedc_hil import simulate
    from dedc_hil.analysis.inspect import inspect_log
    from dedc_hil.recorder.writer import McapLog

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        for k in ids:
            path = Path(tmp) / f"{k}.mcap"
            meta = {"version": "bench", "config": "", "scenario": str(k), "mode": "simulate"}
            with McapLog(path, meta) as log:
                simulate.run(member_scenario(spec, k), log)
            inspect_log([path], after_s=spec.metrics.after_s)
        return (time.perf_counter() - t0) / len(ids)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--naive", type=int, default=20)
    ap.add_argument("--cli", type=int, default=3, help="members timed through simulate+inspect")
    ap.add_argument("--batch", type=int, default=500)
    ap.add_argument("--dask", action="store_true")
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args()
    spec = load_spec(SPEC).with_runs(args.runs)
    ids = list(range(args.runs))
    fig: dict = {"runs": args.runs, "batch": args.batch, "cpus": os.cpu_count(),
                 "loadavg": os.getloadavg()[0]}

    cpu_batched, cpu_naive = {}, {}
    rows, t_batched = _timed(
        lambda: [r for c in engines.in_process(spec, engines.chunks(ids, args.batch), args.batch)
                 for r in c],
        cpu_batched,
    )
    fig["batched_s"] = t_batched
    fig["batched_cpu_s"] = cpu_batched["s"]
    fig["batched_runs_per_s"] = args.runs / t_batched
    naive_ids = ids[: args.naive]
    naive, t_naive = _timed(lambda: [members.run_member(spec, k) for k in naive_ids], cpu_naive)
    assert all(_same(a, b) for a, b in zip(naive, rows, strict=False)), "batched != simulate"
    fig["naive_s_per_run"] = t_naive / len(naive_ids)
    fig["naive_cpu_s_per_run"] = cpu_naive["s"] / len(naive_ids)
    fig["extrapolated_10k_cpu_s"] = TARGET_RUNS * cpu_batched["s"] / args.runs
    fig["speedup"] = fig["naive_s_per_run"] * args.runs / t_batched
    fig["cli_s_per_run"] = naive_cli(spec, ids[: args.cli]) if args.cli else None
    fig["extrapolated_10k_s"] = TARGET_RUNS / fig["batched_runs_per_s"]
    fig["target_met"] = fig["extrapolated_10k_s"] < TARGET_S

    if args.dask:
        from distributed import Client, LocalCluster

        with LocalCluster(host="127.0.0.1", n_workers=2, threads_per_worker=1,
                          processes=True, dashboard_address=None) as cluster, Client(cluster) as c:
            work = engines.chunks(ids, args.batch)
            got, t_dask = _timed(
                lambda: [r for ch in engines.dask_cluster(spec, work, args.batch, c) for r in ch]
            )
        by_id = {r["member"]: r for r in got}
        assert all(_same(by_id[r["member"]], r) for r in rows), "dask != in-process"
        fig["dask_s"] = t_dask
        fig["dask_over_in_process"] = t_dask / t_batched

    print(f"sweep bench: {args.runs} fig9c runs (5 s at 1 kHz), batch {args.batch}, "
          f"{fig['cpus']} CPUs, load average {fig['loadavg']:.1f}")
    print("| what | figure |\n|---|---|")
    print(f"| batched in-process | {t_batched:.1f} s, {fig['batched_runs_per_s']:.1f} runs/s "
          f"({fig['batched_cpu_s']:.1f} CPU s) |")
    print(f"| one simulate.run per run ({len(naive_ids)} timed) | "
          f"{fig['naive_s_per_run'] * 1e3:.0f} ms/run ({fig['naive_cpu_s_per_run'] * 1e3:.0f} "
          "CPU ms) |")
    if fig["cli_s_per_run"]:
        print(f"| simulate to MCAP + inspect per run ({args.cli} timed) | "
              f"{fig['cli_s_per_run'] * 1e3:.0f} ms/run |")
    print(f"| batched / naive | {fig['speedup']:.1f}x |")
    print(f"| 10,000 runs in-process, extrapolated | {fig['extrapolated_10k_s']:.0f} s "
          f"(target < {TARGET_S:.0f} s: {'met' if fig['target_met'] else 'NOT met'}); "
          f"{fig['extrapolated_10k_cpu_s']:.0f} CPU s |")
    if args.dask:
        print(f"| 2-worker LocalCluster | {fig['dask_s']:.1f} s, "
              f"{fig['dask_over_in_process']:.2f}x in-process time |")
    if args.json:
        Path(args.json).write_text(json.dumps(fig, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
